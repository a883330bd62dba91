"""Lookaheads deeper than ``rollout_auction`` (most over the real-time budget): is there a better policy to distil?

``rollout_auction`` (10 minutes, 2 forks, 2 candidates over ``auction``) is the best dispatcher that decides
within the service's budget on difficult at 16 trucks. A learned dispatcher could beat it by distilling a
slower planner that beats it. This probe runs such planners on paired shifts (common random numbers: the same
mine, test set and shift seed) and prints, per shift, their tons against ``rollout_auction``'s:

- ``H:F:K[:margin]`` settings: the same lookahead over ``auction`` with a horizon of H minutes, F re-seeded
  forks and K candidate sites (margin in payloads, default the dispatcher's);
- ``nested``: a rollout over ``rollout_auction`` (its forks follow ``rollout_auction`` instead of ``auction``;
  one step of policy improvement over it).

Each shift is run with :func:`pitfleet.experiments.evaluate.evaluate_policy`, as ``pitfleet evaluate`` runs it,
so ``--baseline-rows`` (``pitfleet evaluate --json`` rows of ``rollout_auction`` on the same shifts) can stand
in for running the baseline again. Prints one JSON row per setting and shift, then one summary row per setting
(the mean paired difference in %, its 95% t-interval over shifts, and the median wall time of a shift).

    python benchmarks/deep_lookahead.py --settings 20:4:2,nested --cells difficult:1:10:16,... [--hours 8] \
        [--baseline-rows rows.jsonl]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from _common import add_json_option, emit, git_revision, use_json
from pitfleet.dispatch import Rollout
from pitfleet.errors import PitfleetError
from pitfleet.experiments.evaluate import evaluate_policy
from pitfleet.experiments.stats import mean_ci
from pitfleet.progress import progress_bar

MAX_CELLS = 120
"""most shifts one invocation runs (a nested shift of 8 hours at 16 trucks takes the better part of an hour)"""


class NestedRollout(Rollout):
    """A rollout over ``rollout_auction``: the candidates are tried on forks that ``rollout_auction`` decides."""

    def __init__(self) -> None:
        super().__init__(base="auction")
        self.name = "rollout_over_rollout_auction"
        self._base = Rollout(base="auction")  # type: ignore[assignment]  # it decides like the base rules

    def reset(self, rng: np.random.Generator) -> None:
        """Take the shift's policy generator; the inner lookahead's forks are seeded from it too."""
        super().reset(rng)
        self._base.reset(np.random.default_rng(int(rng.integers(0, 2**63 - 1))))  # type: ignore[attr-defined]


def make(setting: str) -> Rollout:
    """The planner of one ``--settings`` entry (``nested``, or ``H:F:K[:margin]`` over ``auction``)."""
    if setting == "nested":
        return NestedRollout()
    parts = setting.split(":")
    if len(parts) not in (3, 4):
        raise ValueError(f"--settings: {setting!r} is not H:F:K[:margin] or nested")
    horizon, forks, top_k, *margin = parts
    kwargs = {"horizon_min": float(horizon), "forks": int(forks), "top_k": None if top_k == "all" else int(top_k),
              "base": "auction"}
    return Rollout(**kwargs, **({"margin": float(margin[0])} if margin else {}))  # type: ignore[arg-type]


def shift_tons(planner: Rollout, cell: tuple[str, int, int, int], hours: float) -> tuple[float, float]:
    """Tons of one shift and its wall seconds."""
    mine, test_set, seed, trucks = cell
    start = time.perf_counter()
    row = evaluate_policy(planner, mines=[mine], test_sets=[test_set], seeds=[seed], hours=hours, trucks=trucks,
                          name=planner.name)[0]
    return float(row["tons_delivered"]), time.perf_counter() - start


def parse_cells(text: str) -> list[tuple[str, int, int, int]]:
    """``difficulty:test_set:seed:trucks`` entries, comma separated."""
    cells = []
    for entry in text.split(","):
        parts = entry.split(":")
        if len(parts) != 4 or not all(p.isdigit() for p in parts[1:]):
            raise ValueError(f"--cells: {entry!r} is not difficulty:test_set:seed:trucks")
        cells.append((parts[0], int(parts[1]), int(parts[2]), int(parts[3])))
    if not 1 <= len(cells) <= MAX_CELLS:
        raise ValueError(f"--cells: give 1 to {MAX_CELLS} shifts, got {len(cells)}")
    return cells


def baseline_rows(path: str | None, hours: float) -> dict[tuple, float]:
    """``rollout_auction``'s tons per (difficulty, test set, seed, trucks) from ``pitfleet evaluate --json`` rows."""
    if path is None:
        return {}
    out = {}
    for number, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            if row["policy"] == "rollout_auction" and float(row["hours"]) == hours:
                out[(row["mine"], int(row["test_set"]), int(row["seed"]), int(row["trucks"]))] = \
                    float(row["tons_delivered"])
        except (ValueError, KeyError, TypeError) as error:
            raise ValueError(f"--baseline-rows: line {number} is not a row of pitfleet evaluate --json "
                             f"({error})") from None
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", default="20:4:2", help="H:F:K[:margin] or nested, comma separated")
    parser.add_argument("--cells", required=True, help="difficulty:test_set:seed:trucks, comma separated")
    parser.add_argument("--hours", type=float, default=8.0)
    parser.add_argument("--baseline-rows", help="pitfleet evaluate --json rows of rollout_auction on these shifts")
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    try:
        cells = parse_cells(args.cells)
        planners = {text: make(text) for text in args.settings.split(",")}
        known = baseline_rows(args.baseline_rows, args.hours)
        if not 0 < args.hours <= 24:
            raise ValueError(f"--hours: must be in (0, 24], got {args.hours:g}")
    except (ValueError, OSError, PitfleetError) as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    revision = git_revision()
    missing = [cell for cell in cells if cell not in known]
    with progress_bar("shifts") as bar:
        task = bar.add_task("", total=len(missing) + len(cells) * len(planners))
        baseline = dict(known)
        for cell in missing:
            bar.update(task, description=f"rollout_auction {':'.join(map(str, cell))}")
            baseline[cell] = shift_tons(Rollout(base="auction"), cell, args.hours)[0]
            bar.update(task, advance=1)
        for text, planner in planners.items():
            run_setting(bar, task, text, planner, cells, baseline, args.hours, revision)


def run_setting(bar: Any, task: Any, text: str, planner: Rollout, cells: list[tuple[str, int, int, int]],
                baseline: dict[tuple, float], hours: float, revision: str) -> None:
    """Run one planner on every shift; emit its rows and its summary row."""
    diffs, walls = [], []
    for cell in cells:
        bar.update(task, description=f"{text} {':'.join(map(str, cell))}")
        tons, wall = shift_tons(planner, cell, hours)
        bar.update(task, advance=1)
        diff = 100.0 * (tons / baseline[cell] - 1.0)
        diffs.append(diff)
        walls.append(wall)
        emit({"bench": "deep_lookahead", "revision": revision, "setting": text, "cell": ":".join(map(str, cell)),
              "hours": hours, "rollout_auction_t": round(baseline[cell], 1), "planner_t": round(tons, 1),
              "diff_pct": round(diff, 2), "wall_s": round(wall, 1)})
    mean, half = mean_ci(diffs)
    emit({"bench": "deep_lookahead_summary", "revision": revision, "setting": text, "hours": hours,
          "shifts": len(diffs), "mean_diff_pct": round(mean, 2),
          "ci95_pct": round(half, 2) if math.isfinite(half) else None,
          "median_wall_s": round(float(np.median(walls)), 1)})


if __name__ == "__main__":
    main()
