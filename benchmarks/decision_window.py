"""Effect of the env's decision window: steps per shift and trucks deciding per step.

8-hour shifts of the moderate preset (test set 1, 10 trucks) under uniformly random legal actions (NOOP
included), for decision windows of 0, 30 and 120 s; one JSON row per window, means over --seeds shifts.

    python benchmarks/decision_window.py [--seeds 5]
"""

from __future__ import annotations

import argparse

import numpy as np

from _common import add_json_option, emit, git_revision, use_json
from pitfleet.env import EnvConfig, MineDispatchEnv
from pitfleet.mine import preset
from pitfleet.mine.routing import Router


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    mine = preset("moderate", 1).with_fleet_size(10)
    router = Router(mine)
    for window in (0.0, 30.0, 120.0):
        steps, per_step, tons, planned = [], [], [], []
        for seed in range(args.seeds):
            env = MineDispatchEnv(mine, EnvConfig(hours=8, decision_window_s=window, episode_limit=None), router)
            env.reset(seed)
            rng = np.random.default_rng(seed)
            n = deciders = ahead = 0
            while True:
                masks = env.get_avail_actions()
                deciders += len(env.deciding) + len(env.planning)
                actions = [int(rng.choice(np.flatnonzero(m))) for m in masks]
                ahead += sum(1 for i in env.planning if actions[i] != 0)
                _, done, _, _ = env.step(actions)
                n += 1
                if done:
                    break
            steps.append(n)
            per_step.append(deciders / n)
            tons.append(env.kpis().tons_delivered)
            planned.append(ahead)
        emit({"bench": "decision_window", "revision": git_revision(), "mine": "moderate-1", "trucks": 10,
              "hours": 8, "decision_window_s": window, "seeds": args.seeds, "steps": float(np.mean(steps)),
              "deciding_per_step": round(float(np.mean(per_step)), 3),
              "plans_made": float(np.mean(planned)), "tons_delivered": round(float(np.mean(tons)), 1)})


if __name__ == "__main__":
    main()
