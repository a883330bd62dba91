"""Rollout against sptf: tons on paired shifts and the rollout's decision time, one core.

Cells: moderate test sets 7-8 x seeds 0-1 with 10 trucks and difficult test sets 7-8 x seeds 0-1 with 16
trucks, 2-hour shifts (common random numbers: both dispatchers face the same shift seed). Each setting is
``horizon_min:forks:top_k[:margin]`` (top_k ``all`` = every candidate; margin in payloads, default the
dispatcher's); ``--base auction`` looks ahead over ``auction`` (the ``rollout_auction`` dispatcher) instead of
``sptf``, and the rows then also hold ``auction``'s tons on the same shift. Prints one JSON row per setting
and cell, then a summary row per setting and fleet size: mean paired difference in tons against ``sptf`` (%), and
the time of one ``decide`` call (mean, p95, p99 over every call of those shifts, ms; one call decides every
truck free at that moment).

    python benchmarks/rollout.py [--settings 30:2:3,15:2:2] [--cells moderate:7:0:10,...] [--hours 2] [--base auction]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np

from _common import add_json_option, emit, git_revision, use_json
from pitfleet.dispatch import Rollout, make_dispatcher
from pitfleet.mine import preset
from pitfleet.sim import Decision, SimConfig, SimView, simulate

DEFAULT_CELLS = ",".join(f"{mine}:{ts}:{seed}:{trucks}" for mine, trucks in (("moderate", 10), ("difficult", 16))
                         for ts in (7, 8) for seed in (0, 1))


class Timed:
    """A dispatcher wrapper that records the wall time of every ``decide`` call."""

    def __init__(self, inner: Rollout) -> None:
        self.inner = inner
        self.name = inner.name
        self.times_s: list[float] = []
        self.trucks = 0

    def reset(self, rng: np.random.Generator) -> None:
        self.inner.reset(rng)

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        start = time.perf_counter()
        out = self.inner.decide(view, trucks)
        self.times_s.append(time.perf_counter() - start)
        self.trucks += len(trucks)
        return out


def setting(text: str) -> dict:
    horizon, forks, top_k, *margin = text.split(":")
    out = {"horizon_min": float(horizon), "forks": int(forks), "top_k": None if top_k == "all" else int(top_k)}
    return {**out, "margin": float(margin[0])} if margin else out


def stats_ms(times_s: list[float]) -> dict:
    ms = np.asarray(times_s) * 1000.0
    return {"decide_calls": len(ms), "mean_ms": round(float(ms.mean()), 2),
            "p95_ms": round(float(np.percentile(ms, 95)), 2), "p99_ms": round(float(np.percentile(ms, 99)), 2)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", default="30:2:3", help="horizon_min:forks:top_k, comma separated")
    parser.add_argument("--cells", default=DEFAULT_CELLS, help="difficulty:test_set:seed:trucks, comma separated")
    parser.add_argument("--hours", type=float, default=2.0)
    parser.add_argument("--base", choices=("sptf", "auction"), default="sptf", help="the rule looked ahead over")
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    revision = git_revision()
    for text in args.settings.split(","):
        kwargs = {**setting(text), "base": args.base}
        by_fleet: dict[int, tuple[list[float], list[float], int]] = {}
        for cell in args.cells.split(","):
            difficulty, test_set, seed, trucks = cell.split(":")
            mine = preset(difficulty, int(test_set)).with_fleet_size(int(trucks))
            config = SimConfig(hours=args.hours, seed=int(seed))
            base = simulate(mine, make_dispatcher("sptf"), config).tons_delivered
            extra = ({"auction_t": round(simulate(mine, make_dispatcher("auction"), config).tons_delivered, 1)}
                     if args.base == "auction" else {})
            dispatcher = Timed(Rollout(**kwargs))
            start = time.perf_counter()
            tons = simulate(mine, dispatcher, config).tons_delivered
            wall = time.perf_counter() - start
            diff = 100.0 * (tons / base - 1.0)
            diffs, times, free = by_fleet.setdefault(int(trucks), ([], [], 0))
            diffs.append(diff)
            times.extend(dispatcher.times_s)
            by_fleet[int(trucks)] = (diffs, times, free + dispatcher.trucks)
            emit({"bench": "rollout", "revision": revision, "setting": text, "base": args.base, "cell": cell,
                  "hours": args.hours, "sptf_t": round(base, 1), **extra, "rollout_t": round(tons, 1),
                  "diff_pct": round(diff, 2),
                  "wall_s": round(wall, 1), "fallbacks": dispatcher.inner.fallbacks, **stats_ms(dispatcher.times_s)})
        for trucks, (diffs, times, free) in by_fleet.items():
            emit({"bench": "rollout_summary", "revision": revision, "setting": text, "base": args.base,
                  "trucks": trucks,
                  "cells": len(diffs), "mean_diff_pct": round(float(np.mean(diffs)), 2),
                  "trucks_per_call": round(free / len(times), 2), **stats_ms(times)})


if __name__ == "__main__":
    main()
