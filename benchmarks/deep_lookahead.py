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
in for running the baseline again. Cells are preset shifts (difficulty, test set, seed, trucks), each listed
once. Progress is counted in shifts: one nested 8-hour shift at 16 trucks shows none for some 20-30 minutes.
Prints one JSON row per setting and shift, then one summary row per setting (the mean paired difference in %,
its 95% t-interval over shifts, and the median wall time of a shift).

    python benchmarks/deep_lookahead.py --settings 20:4:2,nested --cells difficult:1:10:16,... [--hours 8] \
        [--baseline-rows rows.jsonl] [--rows evaluate-rows.jsonl] [--json rows.jsonl]
"""

from __future__ import annotations

import json
import math
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from _common import add_json_option, append_rows, emit, git_revision, rows_file, use_json
from pitfleet.cli.args import Parser
from pitfleet.dispatch import Rollout
from pitfleet.errors import PitfleetError
from pitfleet.experiments.evaluate import evaluate_policy
from pitfleet.experiments.stats import mean_ci
from pitfleet.mine.limits import MAX_TRUCKS
from pitfleet.mine.presets import DIFFICULTIES, N_TEST_SETS
from pitfleet.progress import progress_bar

MAX_CELLS = 120
"""most shifts one invocation runs (a nested shift of 8 hours at 16 trucks takes some 20-30 minutes)"""
MAX_SETTINGS = 12
"""most planners one invocation runs"""
MAX_SEED = 2**32 - 1
"""largest shift seed"""
MAX_ROWS_BYTES = 64 * 2**20
"""largest ``--baseline-rows`` file read"""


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


_NUMBER = re.compile(r"[0-9]+(\.[0-9]+)?")
"""a plain decimal number (no sign, exponent or other digits than 0-9)"""


def make(setting: str) -> Rollout:
    """The planner of one ``--settings`` entry (``nested``, or ``H:F:K[:margin]`` over ``auction``)."""
    if setting == "nested":
        return NestedRollout()
    parts = setting.split(":")
    if len(parts) not in (3, 4) or not all(_NUMBER.fullmatch(p) for p in parts if p != "all"):
        raise ValueError(f"--settings: {setting!r} is not H:F:K[:margin] (numbers, K may be all) or nested")
    horizon, forks, top_k, *margin = parts
    if not (forks.isascii() and forks.isdigit()) or not (top_k == "all" or (top_k.isascii() and top_k.isdigit())):
        raise ValueError(f"--settings: {setting!r}: forks and top_k are whole numbers (top_k may be all)")
    kwargs = {"horizon_min": float(horizon), "forks": int(forks), "top_k": None if top_k == "all" else int(top_k),
              "base": "auction"}
    return Rollout(**kwargs, **({"margin": float(margin[0])} if margin else {}))  # type: ignore[arg-type]


def label(setting: str) -> str:
    """The policy name of a setting's ``--rows`` rows (``rollout_auction`` for the baseline)."""
    return "rollout_over_rollout_auction" if setting == "nested" else f"lookahead {setting}"


def shift_tons(planner: Rollout, cell: tuple[str, int, int, int], hours: float, rows: Path | None = None,
               name: str = "", revision: str = "") -> tuple[float, float]:
    """Tons of one shift and its wall seconds; with ``rows``, its ``pitfleet evaluate`` row (policy ``name``,
    with ``wall_s`` and ``revision``) is appended there."""
    mine, test_set, seed, trucks = cell
    start = time.perf_counter()
    row = evaluate_policy(planner, mines=[mine], test_sets=[test_set], seeds=[seed], hours=hours, trucks=trucks,
                          name=planner.name)[0]
    wall = time.perf_counter() - start
    if rows is not None:
        append_rows(rows, [{**row, "policy": name, "wall_s": round(wall, 1), "revision": revision}])
    return float(row["tons_delivered"]), wall


def parse_cells(text: str) -> list[tuple[str, int, int, int]]:
    """``difficulty:test_set:seed:trucks`` entries, comma separated, each a preset shift (checked here, before
    any shift runs)."""
    cells: list[tuple[str, int, int, int]] = []
    for entry in text.split(","):
        parts = entry.split(":")
        if len(parts) != 4 or not all(p.isascii() and p.isdigit() for p in parts[1:]):
            raise ValueError(f"--cells: {entry!r} is not difficulty:test_set:seed:trucks")
        mine, test_set, seed, trucks = parts[0], int(parts[1]), int(parts[2]), int(parts[3])
        if mine not in DIFFICULTIES:
            raise ValueError(f"--cells: {entry!r}: the difficulty must be one of {', '.join(DIFFICULTIES)}")
        if not 1 <= test_set <= N_TEST_SETS:
            raise ValueError(f"--cells: {entry!r}: the test set must be 1..{N_TEST_SETS}")
        if seed > MAX_SEED:
            raise ValueError(f"--cells: {entry!r}: the seed must be 0..{MAX_SEED}")
        if not 1 <= trucks <= MAX_TRUCKS:
            raise ValueError(f"--cells: {entry!r}: the trucks must be 1..{MAX_TRUCKS}")
        cell = (mine, test_set, seed, trucks)
        if cell in cells:
            raise ValueError(f"--cells: {entry!r} is listed twice; list each shift once (a repeat is not a new shift)")
        cells.append(cell)
    if len(cells) > MAX_CELLS:
        raise ValueError(f"--cells: give 1 to {MAX_CELLS} shifts, got {len(cells)}")
    return cells


def parse_settings(text: str) -> dict[str, Rollout]:
    """The ``--settings`` entries, each once, at most :data:`MAX_SETTINGS`."""
    entries = text.split(",")
    if len(entries) > MAX_SETTINGS:
        raise ValueError(f"--settings: give 1 to {MAX_SETTINGS} settings, got {len(entries)}")
    planners: dict[str, Rollout] = {}
    for entry in entries:
        if entry in planners:
            raise ValueError(f"--settings: {entry!r} is listed twice; list each setting once")
        planners[entry] = make(entry)
    return planners


def _regular_file(path: str, option: str) -> Path:
    """``path`` if it is a regular file of at most :data:`MAX_ROWS_BYTES`, to read whole (a FIFO or a device
    would hang or fill memory)."""
    file = Path(path)
    if not file.is_file():
        raise ValueError(f"{option}: {path} is not a file; give a JSON-lines rows file")
    if file.stat().st_size > MAX_ROWS_BYTES:
        raise ValueError(f"{option}: {path} is larger than {MAX_ROWS_BYTES // 2**20} MiB; give the rows of these "
                         "shifts only")
    return file


def baseline_rows(path: str | None, hours: float) -> dict[tuple, float]:
    """``rollout_auction``'s tons per (difficulty, test set, seed, trucks) from ``pitfleet evaluate --json`` rows of
    ``hours``-hour preset shifts (rows of other policies, lengths or mine files are left out)."""
    if path is None:
        return {}
    file = _regular_file(path, "--baseline-rows")
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"--baseline-rows: cannot read {path} ({type(error).__name__}); give a UTF-8 "
                         "JSON-lines file") from None
    out: dict[tuple, float] = {}
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        where = f"--baseline-rows: {path} line {number}"
        try:
            row = json.loads(line)
        except (ValueError, RecursionError):
            raise ValueError(f"{where} is not JSON; give pitfleet evaluate --json rows") from None
        if not isinstance(row, dict):
            raise ValueError(f"{where} is not a JSON object; give pitfleet evaluate --json rows")
        if row.get("policy") != "rollout_auction" or row.get("mine") not in DIFFICULTIES:
            continue
        fields = {name: row.get(name) for name in ("test_set", "seed", "trucks")}
        if any(isinstance(v, bool) or not isinstance(v, int) for v in fields.values()):
            raise ValueError(f"{where}: test_set, seed and trucks must be whole numbers")
        row_hours, tons = row.get("hours"), row.get("tons_delivered")
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (row_hours, tons)):
            raise ValueError(f"{where}: hours and tons_delivered must be numbers")
        assert isinstance(tons, (int, float))  # for the type checker: checked just above
        if not (math.isfinite(tons) and tons > 0):
            raise ValueError(f"{where}: tons_delivered must be a finite number above 0, got {tons!r}")
        if row_hours != hours:
            continue
        key = (row["mine"], fields["test_set"], fields["seed"], fields["trucks"])
        if key in out and out[key] != float(tons):
            raise ValueError(f"{where}: a second rollout_auction row of shift {key} with other tons "
                             f"({tons} against {out[key]}); keep one row per shift")
        out[key] = float(tons)
    return out


def main() -> None:
    parser = Parser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", default="20:4:2", help="H:F:K[:margin] or nested, comma separated")
    parser.add_argument("--cells", required=True, help="difficulty:test_set:seed:trucks, comma separated")
    parser.add_argument("--hours", type=float, default=8.0)
    parser.add_argument("--baseline-rows", help="pitfleet evaluate --json rows of rollout_auction on these shifts")
    parser.add_argument("--rows", help="also append each shift's pitfleet evaluate row here (policies rollout_auction, "
                        "'lookahead H:F:K', rollout_over_rollout_auction), for pitfleet report's paired tables")
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    rows = None if args.rows is None else rows_file(parser, "--rows", args.rows)
    try:
        if not 0 < args.hours <= 24:
            raise ValueError(f"--hours: must be in (0, 24], got {args.hours:g}")
        cells = parse_cells(args.cells)
        planners = parse_settings(args.settings)
        known = baseline_rows(args.baseline_rows, args.hours)
    except (ValueError, OSError, PitfleetError) as error:
        parser.error(str(error))
    revision = git_revision()
    missing = [cell for cell in cells if cell not in known]
    with progress_bar("shifts") as bar:
        task = bar.add_task("", total=len(missing) + len(cells) * len(planners))
        baseline = dict(known)
        for cell in missing:
            bar.update(task, description=f"rollout_auction {':'.join(map(str, cell))}")
            baseline[cell] = shift_tons(Rollout(base="auction"), cell, args.hours, rows, "rollout_auction",
                                        revision)[0]
            bar.update(task, advance=1)
        for text, planner in planners.items():
            run_setting(bar, task, text, planner, cells, baseline, args.hours, revision, rows)


def run_setting(bar: Any, task: Any, text: str, planner: Rollout, cells: list[tuple[str, int, int, int]],
                baseline: dict[tuple, float], hours: float, revision: str, rows: Path | None = None) -> None:
    """Run one planner on every shift; emit its rows and its summary row (and append its evaluate rows to
    ``rows``)."""
    diffs, walls = [], []
    for cell in cells:
        bar.update(task, description=f"{text} {':'.join(map(str, cell))}")
        tons, wall = shift_tons(planner, cell, hours, rows, label(text), revision)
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
