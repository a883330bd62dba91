"""Greedy evaluation with a suggesting dispatcher: played with the dispatcher, and replayed from its trace.

What a training run's periodic evaluation costs when the policy is anchored to a suggesting dispatcher
(``prior = "suggest"``): the first evaluation plays every shift and asks the dispatcher at each decision; a
later one of a policy that still acts as its prior replays each shift from the first's trace
(``Runner.evaluate``), without asking it. The policy is the untrained suggestion-prior QMIX network (it acts as
its dispatcher). One row per dispatcher and cell: wall seconds per shift each way (median of ``--repeat``
replays; the played evaluation runs once), their ratio, whether both gave the same tons on every shift, and
the traces' pickled size.

    python benchmarks/replay_eval.py [--dispatchers auction,rollout] [--cells moderate:10,difficult:16]
        [--test-sets 7,8] [--seeds 0] [--hours 8] [--repeat 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import pickle
import time

import torch

from _common import add_json_option, emit, git_revision, median_time, use_json
from pitfleet.dispatch import make_dispatcher
from pitfleet.env import MineDispatchEnv
from pitfleet.learn import LearnConfig, Learner
from pitfleet.learn.runner import Runner, ShiftTrace
from pitfleet.mine import preset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dispatchers", default="auction,rollout")
    parser.add_argument("--cells", default="moderate:10,difficult:16", help="difficulty:trucks, comma separated")
    parser.add_argument("--test-sets", default="7,8")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--hours", type=float, default=8.0)
    parser.add_argument("--repeat", type=int, default=3)
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    if not 1 <= args.repeat <= 20 or not 0 < args.hours <= 24:
        parser.error("--repeat: 1 to 20; --hours: above 0, at most 24")
    torch.set_num_threads(1)
    revision = git_revision()
    test_sets = [int(t) for t in args.test_sets.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    for name in args.dispatchers.split(","):
        for cell in args.cells.split(","):
            emit({"bench": "replay_eval", "revision": revision, "dispatcher": name, "cell": cell,
                  "test_sets": test_sets, "seeds": seeds, "hours": args.hours,
                  **measure(name, cell, test_sets, seeds, args.hours, args.repeat)})


def measure(name: str, cell: str, test_sets: list[int], seeds: list[int], hours: float, repeat: int) -> dict:
    """One cell's row: the played evaluation once, then ``repeat`` replays of it."""
    cfg = LearnConfig(prior="suggest", suggest=name, seed=0)
    difficulty, trucks = cell.split(":")
    mines = {t: preset(difficulty, t).with_fleet_size(int(trucks)) for t in test_sets}
    env_cfg = cfg.env_config(hours=hours)

    def make_env(slot: int, test_set: int | None) -> MineDispatchEnv:
        return MineDispatchEnv(mines[test_set or test_sets[0]], env_cfg, suggest=make_dispatcher(name))

    learner = Learner(cfg, make_env(0, None).spec, torch.device("cpu"))
    runner = Runner(cfg, learner.agent, make_env, torch.device("cpu"))
    keys: list[int | None] = [t for t in test_sets for _ in seeds]
    shift_seeds = [s for _ in test_sets for s in seeds]
    traces: dict[tuple[int, int | None], ShiftTrace] = {}
    start = time.perf_counter()
    played = runner.evaluate(shift_seeds, keys, traces)
    played_s = time.perf_counter() - start
    replay_s, replayed = median_time(lambda: runner.evaluate(shift_seeds, keys, traces), repeat)
    n = len(keys)
    return {"shifts": n, "played_s_per_shift": round(played_s / n, 3),
            "replayed_s_per_shift": round(replay_s / n, 3), "speedup": round(played_s / replay_s, 1),
            "same_tons": [r.tons for r in played] == [r.tons for r in replayed],
            "replayed_shifts": runner.replayed,
            "trace_kb_per_shift": round(sum(len(pickle.dumps(t)) for t in traces.values()) / 1024 / n, 1)}

if __name__ == "__main__":
    main()
