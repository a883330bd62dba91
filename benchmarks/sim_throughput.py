"""Simulator throughput: 8-hour shifts of the moderate preset at 10, 30 and 100 trucks, one core.

Prints one JSON object per line: {"trucks", "hours", "policy", "wall_s", "events_per_s", "truck_hours_per_s",
...}; wall_s is the median over --repeat runs of a whole shift (engine set-up and route computation included,
a fresh router each run). The last rows time ``pitfleet simulate`` as a whole process.

    python benchmarks/sim_throughput.py [--repeat 5] [--policies greedy,random] [--modes dispatch,grid]
"""

from __future__ import annotations

import argparse
import subprocess
import sys

from _common import ROOT, add_json_option, emit, git_revision, median_time, use_json
from pitfleet.dispatch import make_dispatcher
from pitfleet.mine import preset
from pitfleet.sim import SimConfig, simulate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--policies", default="greedy,random")
    parser.add_argument("--hours", type=float, default=8.0)
    parser.add_argument("--modes", default="dispatch", help="dispatch, grid or both (comma separated)")
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    revision = git_revision()
    cases = [(m, p) for m in args.modes.split(",") for p in args.policies.split(",")]
    for mode, policy in cases:
        for trucks in (10, 30, 100):
            mine = preset("moderate", 1).with_fleet_size(trucks)
            config = SimConfig(hours=args.hours, seed=0, mode=mode)
            wall, result = median_time(
                lambda m=mine, p=policy, c=config: simulate(m, make_dispatcher(p), c), args.repeat
            )
            emit({
                "bench": "sim_throughput", "revision": revision, "mine": "moderate-1", "mode": mode, "policy": policy,
                "trucks": trucks, "hours": args.hours, "wall_s": round(wall, 4),
                "events": result.events, "events_per_s": round(result.events / wall),
                "truck_hours_per_s": round(trucks * args.hours / wall, 1),
                "tons_delivered": round(result.tons_delivered, 1),
            })
    command = [sys.executable, "-m", "pitfleet.cli", "simulate", "--mine", "moderate", "--trucks", "100",
               "--hours", str(args.hours)]
    wall, _ = median_time(lambda: subprocess.run(command, cwd=ROOT, capture_output=True, check=True), args.repeat)
    emit({"bench": "sim_process", "revision": revision, "command": "pitfleet simulate --mine moderate --trucks 100",
          "hours": args.hours, "wall_s": round(wall, 4)})


if __name__ == "__main__":
    main()
