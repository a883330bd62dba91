"""Coordination experiment: QMIX, VDN and independent DQN on the two-shovel toy mine.

Trains each learner for --steps env steps on --seeds seeds (agent ids on: the trucks start side by side
and see the same thing, so only an id can tell them apart at the first decision), then evaluates the best
checkpoint greedily on 20 one-hour shifts (seeds 1000..1019) against random, greedy and sptf on the same
seeds. Prints one JSON row per (policy, training seed).

    python scripts/coordination.py [--steps 30000] [--seeds 0,1,2]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from pitfleet.dispatch import make_dispatcher
from pitfleet.learn import LearnedPolicy, train
from pitfleet.learn.toy import coordination_config, coordination_mine
from pitfleet.sim import SimConfig, simulate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--algos", default="qmix,vdn,dqn")
    parser.add_argument("--eval-seeds", type=int, default=20, help="1-hour evaluation shifts (seeds 1000...)")
    args = parser.parse_args()
    mine = coordination_mine(2)
    eval_seeds = range(1000, 1000 + args.eval_seeds)
    for name in ("random", "greedy", "sptf"):
        tons = [simulate(mine, make_dispatcher(name), SimConfig(hours=1, seed=s)).tons_delivered for s in eval_seeds]
        print(json.dumps({"policy": name, "tons_mean": round(float(np.mean(tons)), 1)}), flush=True)
    for algo in args.algos.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            cfg = coordination_config(algo, seed, args.steps)
            with tempfile.TemporaryDirectory() as tmp:
                t = time.perf_counter()
                train(cfg, {None: mine}, Path(tmp) / "run", train_sets=[None], progress=False, log=lambda _: None)
                wall = time.perf_counter() - t
                policy = LearnedPolicy.load(Path(tmp) / "run" / "checkpoints" / "best.pt")
                env = policy.make_env(mine, 1.0)
                tons = [policy.run_episode(env, s).tons_delivered for s in eval_seeds]
            print(json.dumps({"policy": algo, "seed": seed, "steps": args.steps, "train_s": round(wall, 1),
                              "tons_mean": round(float(np.mean(tons)), 1)}), flush=True)


if __name__ == "__main__":
    main()
