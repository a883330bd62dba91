"""``pitfleet reproduce``: every suite of :mod:`pitfleet.experiments.suites` as cells, one JSON row per cell.

A reproduction folder ``OUT`` holds one row file per suite (``OUT/<suite>.jsonl``, written row by row through
:class:`~pitfleet.experiments.rows.RowFile`: locked, resumable, a kill loses only the cells still running), the
training cells' run folders (``OUT/runs/<suite>/<cell>/``, resumed from their last checkpoint), and the report
(``OUT/report.md``, ``OUT/report.html``, ``OUT/figures/``; :mod:`pitfleet.experiments.report`).

A row is keyed by its cell's name and attempt: ``cell``, ``attempt``, then ``suite``, ``status`` (``ok`` or
``failed``), ``error``, ``params`` (the cell's whole configuration, its budget included), ``seeds``, ``wall_s``,
the result fields (``kpis`` of a shift, ``shifts`` of a level or of a final checkpoint's test sets, ``curves``
and ``evaluations`` of a training run, the measurements of a scaling cell), ``revision`` and ``grid``. With
``resume``, a cell whose latest attempt is ``ok`` is kept; a failed cell runs again as the next attempt (its
failed row stays, the report reads the latest). A cell that reads another's work (``after``: a final checkpoint's
evaluation and its training run) starts once that one has finished.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pitfleet.errors import ConfigError, PitfleetError
from pitfleet.experiments.suites import BUDGETS, COMPARISON_SUITES, SUITES, Budget, Cell, suite_cells

ROW_KEY = ("cell", "attempt")
"""the fields that identify a reproduction row"""
LOCK_NAME = ".reproduce.lock"
"""held by the process that runs a reproduction in a folder"""
MAX_CELLS = 200_000
"""the most cells one reproduction plans (the full budget has about 10,000)"""
MAX_WORKERS = 64
"""the most local processes (or Ray CPUs of a local instance) a reproduction uses"""
MAX_MINES = 32
"""the most ``--mine`` files (each adds its cells to three suites)"""


STATUSES = ("ok", "failed")
"""the ``status`` of a row"""
SHIFT_KPIS = ("tons_delivered", "wait_min_per_cycle", "cycles", "upper_bound_tons")
"""the KPIs of a shift the report needs: a finite number in every ok row (``wait_min_per_cycle`` null in a shift of
no cycle)"""
SHIFT_OPTIONAL = ("task_completion", "truck_utilisation", "shovel_utilisation", "match_factor_observed",
                  "litres_per_ton", "co2_kg_per_ton")
"""KPIs of a shift that may be null (no value)"""
MARKUP = "|`*[]<>\\"
"""characters a mine file's label (its name in cells and the report) may not hold: Markdown's tables, code, emphasis
and links, and HTML"""
KPI_MAX = 1e12
"""the largest value of a shift KPI the rows may hold (every one is 0 or more): a larger one is a damaged row, and
would overflow the report's means"""
SCALE_KPIS = ("train_ms_per_step", "infer_mean_ms", "infer_p95_ms", "peak_rss_mb")
"""the measurements of a scaling cell the report needs"""


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _row_problem(row: Any, suite: str) -> str | None:
    """What is wrong with one parsed row (``field: problem``), or None."""
    if not isinstance(row, dict):
        return "the line is not a JSON object"
    if not isinstance(row.get("cell"), str) or not row["cell"]:
        return "cell: missing or not text"
    attempt = row.get("attempt")
    if not isinstance(attempt, int) or isinstance(attempt, bool) or attempt < 0:
        return "attempt: missing or not a whole number >= 0"
    if row.get("suite") != suite:
        return f"suite: {row.get('suite')!r}, not {suite!r} (the file's)"
    if row.get("status") not in STATUSES:
        return f"status: {row.get('status')!r}, not one of {', '.join(STATUSES)}"
    params = row.get("params")
    if not isinstance(params, dict):
        return "params: missing or not a JSON object"
    if params.get("budget") not in BUDGETS:
        return f"params.budget: {params.get('budget')!r} is not a budget"
    if not isinstance(row.get("grid"), dict):
        return "grid: missing or not a JSON object"
    if row["status"] != "ok":
        return None
    kind = params.get("kind")
    if kind == "shift":
        return _kpis_problem(row.get("kpis"), "kpis")
    if kind in ("level", "final"):
        shifts = row.get("shifts")
        if not isinstance(shifts, list) or not shifts:
            return "shifts: missing or not a list of shifts"
        return next((p for i, s in enumerate(shifts) if (p := _kpis_problem(s, f"shifts[{i}]"))), None)
    if kind == "train":
        if not isinstance(row.get("curves"), dict):
            return "curves: missing or not a JSON object"
        evals = row.get("evaluations")
        if not isinstance(evals, list) or not evals:
            return "evaluations: missing or not a list"
        for i, ev in enumerate(evals):
            if not isinstance(ev, dict) or not _number(ev.get("length")) or not isinstance(ev.get("shifts"), list):
                return f"evaluations[{i}]: not an evaluation (length and shifts)"
            problem = next((p for j, s in enumerate(ev["shifts"])
                            if (p := _kpis_problem(s, f"evaluations[{i}].shifts[{j}]"))), None)
            if problem:
                return problem
        return None
    if kind == "scale":
        for name in SCALE_KPIS:
            if not _number(row.get(name)):
                return f"{name}: {row.get(name)!r}, not a finite number"
        for name in ("train_ms_per_step_ci", "infer_mean_ms_ci", "cpu_pct"):
            if row.get(name) is not None and not isinstance(row[name], (int, float)):
                return f"{name}: {row[name]!r}, not a number or null"
        return None
    if kind == "study":
        return _study_problem(row, params)
    return f"params.kind: {kind!r} is not a cell kind"


STUDY_ROW_KPIS = ("tons_delivered", "upper_bound_tons")
"""the KPIs of a learning-study shift row the report needs"""


def _study_problem(row: Mapping[str, Any], params: Mapping[str, Any]) -> str | None:
    """What is wrong with an ok row of the learning suite (its study rows, as the study's report reads them)."""
    if not isinstance(row.get("protocol"), dict):
        return "protocol: missing or not a JSON object"
    for name in ("report_sets", "report_seeds", "select_sets", "select_seeds"):
        value = row["protocol"].get(name)
        if not isinstance(value, list) or not all(isinstance(v, int) for v in value):
            return f"protocol.{name}: missing or not a list of whole numbers"
    if not isinstance(params.get("cell"), str) or params.get("item") not in ("heuristics", "run"):
        return "params: not a learning-study item (cell, and item heuristics or run)"
    rows = row.get("rows")
    if params["item"] == "heuristics":
        if not isinstance(rows, dict):
            return "rows: missing or not a JSON object of select and report rows"
        lists = [(f"rows.{g}", rows.get(g)) for g in ("select", "report")]
    else:
        if not isinstance(params.get("recipe"), str) or not isinstance(params.get("seed"), int):
            return "params: a run's recipe and seed are missing"
        if not isinstance(row.get("metrics"), dict):
            return "metrics: missing or not a JSON object"
        lists = [("rows", rows)]
    for where, shifts in lists:
        if not isinstance(shifts, list):
            return f"{where}: missing or not a list of shift rows"
        for i, shift in enumerate(shifts):
            if not isinstance(shift, dict) or not isinstance(shift.get("policy"), str):
                return f"{where}[{i}]: not a shift row with its policy"
            if not isinstance(shift.get("test_set"), int) or not isinstance(shift.get("seed"), int):
                return f"{where}[{i}]: test_set or seed missing"
            for name in STUDY_ROW_KPIS:
                if not _number(shift.get(name)):
                    return f"{where}[{i}].{name}: {shift.get(name)!r}, not a finite number"
    return None


def _kpis_problem(kpis: Any, where: str) -> str | None:
    if not isinstance(kpis, dict):
        return f"{where}: missing or not a JSON object"
    for name in SHIFT_KPIS:
        if name == "wait_min_per_cycle" and kpis.get(name) is None and kpis.get("cycles") == 0:
            continue  # a shift of no cycle (slow trucks, long repairs) has no waiting per cycle
        if not _number(kpis.get(name)):
            return f"{where}.{name}: {kpis.get(name)!r}, not a finite number"
    for name in SHIFT_OPTIONAL:
        value = kpis.get(name)
        if value is not None and (not isinstance(value, (int, float)) or isinstance(value, bool)):
            return f"{where}.{name}: {value!r}, not a number or null"
    for name in (*SHIFT_KPIS, *SHIFT_OPTIONAL):
        value = kpis.get(name)
        if value is not None and not (_number(value) and 0 <= value <= KPI_MAX):
            return f"{where}.{name}: {value!r} is out of range (0 to {KPI_MAX:.0e}, no shift has it)"
    return None


def check_rows(path: Path, suite: str, grid: Mapping[str, Any] | None = None, *, who: str = "DIR",
               resuming: bool = False) -> list[dict[str, Any]]:
    """Every row of one suite file, each checked: the one row validator of ``reproduce --resume`` and ``report``.

    Args:
        path: ``<suite>.jsonl``.
        suite: its suite.
        grid: the ``grid`` field every row must carry (``--resume``: this run's); None: the first row's.
        who: the flag the error names (``--out`` or ``DIR``).
        resuming: a cut-off last line is skipped (the resumed run drops it and runs its cell again) and an empty
            file is allowed; otherwise both are errors.

    Raises:
        PitfleetError: one line naming the file, the line number and the field, and what to do.
    """
    import json

    from pitfleet.console import printable

    shown = printable(str(path))
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    cut = end < len(data) and bool(data[end:].strip())
    lines = data[:end].split(b"\n")[:-1]
    if cut and not resuming:
        raise PitfleetError(f"{who}: line {len(lines) + 1} of {shown} is cut off (a run stopped mid-write); "
                            "run pitfleet reproduce with --resume on this folder to finish it")
    rows: list[dict[str, Any]] = []
    first: tuple[int, Any] | None = None
    seen: dict[tuple[str, int], int] = {}
    fix = "remove that line, then run pitfleet reproduce with --resume on this folder (it runs that cell again)"
    for number, raw in enumerate(lines, 1):
        if not raw.strip():
            continue
        try:
            row = json.loads(raw)
        except ValueError:
            raise PitfleetError(f"{who}: line {number} of {shown} is not JSON; {fix}") from None
        problem = _row_problem(row, suite)
        if problem:
            raise PitfleetError(f"{who}: line {number} of {shown}: {problem}; {fix}")
        key = (row["cell"], row["attempt"])
        if key in seen:
            raise PitfleetError(f"{who}: line {number} of {shown} repeats the row of line {seen[key]} ({key[0]}, "
                                f"attempt {key[1]}); {fix}")
        seen[key] = number
        expected = grid if grid is not None else (first[1] if first else None)
        if expected is not None and row["grid"] != expected:
            theirs, ours = row["grid"].get("budget"), expected.get("budget")
            where = "this run's" if grid is not None else f"line {first[0]}'s" if first else ""
            differ = sorted(k for k in set(row["grid"]) | set(expected) if row["grid"].get(k) != expected.get(k))
            what = (f"budget {theirs!r}, not {ours!r} ({where})" if theirs != ours else
                    f"{', '.join(differ)} other than {where}")
            if grid is not None:
                edited = (" (a --mine file edited since those rows were made is another mine: restore its contents)"
                          if "mines" in differ else "")
                advice = (f"pass --budget {theirs} to continue that reproduction, or give another --out"
                          if theirs != ours and theirs in BUDGETS else
                          f"continue it with the --suites and --mine it was started with{edited}, or give another "
                          "--out")
            else:
                advice = "rows of two reproductions are mixed; keep one reproduction's rows in a folder"
            raise PitfleetError(f"{who}: line {number} of {shown} holds rows of another grid (grid: {what}); "
                                f"{advice}")
        if first is None:
            first = (number, row["grid"])
        rows.append(row)
    if not rows and not resuming:
        raise PitfleetError(f"{who}: {shown} holds no rows; remove it, or run pitfleet reproduce with --resume on "
                            "this folder")
    return rows


@dataclass
class Plan:
    """What a reproduction runs: the budget, the suites and every suite's cells."""

    budget: Budget
    suites: tuple[str, ...]
    mines: tuple[str, ...]
    cells: dict[str, list[Cell]]

    def total(self) -> int:
        """Cells of every suite."""
        return sum(len(c) for c in self.cells.values())

    def est_s(self, suite: str | None = None) -> float:
        """Rough cost in seconds of one core (all suites, or one)."""
        names = [suite] if suite else list(self.suites)
        return sum(c.est_s for name in names for c in self.cells[name])

    def wall_s(self, workers: int) -> float:
        """Rough wall time in seconds at ``workers`` processes: the cost spread over them, and never less than
        the longest cell (one cell runs on one worker), as the run's ETA counts it
        (:class:`~pitfleet.experiments.eta.CostEta`)."""
        return _wall_s([c.est_s for name in self.suites for c in self.cells[name]], workers)


def plan(budget: str = "smoke", suites: Sequence[str] | None = None, mines: Sequence[str] | None = None) -> Plan:
    """Check the settings and expand every suite's grid (nothing runs).

    Args:
        budget: a name of :data:`~pitfleet.experiments.suites.BUDGETS`.
        suites: suite names (default: all of :data:`~pitfleet.experiments.suites.SUITES`).
        mines: mine files (or presets) the comparison suites run on instead of the presets.

    Raises:
        ConfigError: an unknown budget or suite, a suite listed twice, too many mines or cells.
        MineError: a mine file that does not load.
    """
    if budget not in BUDGETS:
        raise ConfigError(f"--budget: unknown budget {budget!r}; use one of {', '.join(BUDGETS)}")
    chosen = tuple(suites) if suites else SUITES
    for name in chosen:
        if name not in SUITES:
            raise ConfigError(f"--suites: unknown suite {name!r}; use some of {', '.join(SUITES)} (comma-separated)")
    if len(set(chosen)) != len(chosen):
        raise ConfigError("--suites: a suite is listed twice; list each once")
    chosen = tuple(s for s in SUITES if s in chosen)  # the report's order
    mine_list = tuple(mines or ())
    if mine_list and not any(s in COMPARISON_SUITES for s in chosen):
        raise ConfigError(f"--mine: has no effect on --suites {','.join(chosen)} (only {', '.join(COMPARISON_SUITES)} "
                          "run on --mine files); add one of those to --suites, or drop --mine")
    if len(mine_list) > MAX_MINES:
        raise ConfigError(f"--mine: {len(mine_list)} mines given, at most {MAX_MINES}; split the reproduction")
    if len(set(mine_list)) != len(mine_list):
        raise ConfigError("--mine: a mine is listed twice; list each once")
    from pitfleet.console import printable
    from pitfleet.experiments.suites import mine_labels
    from pitfleet.mine import DIFFICULTIES, resolve_mine

    labels = mine_labels(mine_list)
    for spec, label in labels.items():
        odd = sorted({c for c in label if c in MARKUP or not c.isprintable()})
        if odd:
            raise ConfigError(f"--mine {printable(spec)}: its name holds {printable(''.join(odd))!r}, which the "
                              "report's tables and links cannot show; rename the file (or its folder)")
        clash = next((o for o, other in labels.items() if o != spec and other == label), None)
        if clash is not None:
            raise ConfigError(f"--mine: {spec} and {clash} have the same label {label!r} in the report; "
                              "give each mine file a distinct path")

    for spec in mine_list:
        try:
            resolve_mine(spec, 1 if spec in DIFFICULTIES else None)  # a bad file fails here, before any work
        except PitfleetError as err:
            raise ConfigError(f"--mine {spec}: {err}") from None
    b = BUDGETS[budget]
    cells = {s: suite_cells(s, b, mine_list if s in COMPARISON_SUITES else None) for s in chosen}
    total = sum(len(c) for c in cells.values())
    if total > MAX_CELLS:
        raise ConfigError(f"--budget: {total:,} cells, more than {MAX_CELLS:,}; use fewer --suites or --mine")
    return Plan(b, chosen, mine_list, cells)


def suite_grid(p: Plan, suite: str) -> dict[str, Any]:
    """The settings a suite's rows carry (a resumed folder must have been started with the same)."""
    from pitfleet.experiments.rows import file_digest
    from pitfleet.mine import DIFFICULTIES

    mines = [[m, file_digest(m) if m not in DIFFICULTIES and Path(m).is_file() else None] for m in p.mines]
    return {"budget": p.budget.name, "suite": suite, "cells": [c.name for c in p.cells[suite]],
            "mines": mines if suite in COMPARISON_SUITES else []}


def strict_json(value: Any) -> Any:
    """``value`` with every NaN or infinity replaced by None (rows are strict JSON; a reader takes null as no value)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value


def _seeds(cell: Cell, b: Budget) -> dict[str, Any]:
    params = cell.params
    if params["kind"] == "shift":
        return {"shift": params["seed"]}
    if params["kind"] == "level":
        return {"shift": list(b.train_eval_seeds)}
    if params["kind"] == "train":
        return {"train": params["seed"], "shift": list(b.train_eval_seeds)}
    if params["kind"] == "final":
        return {"train": params["seed"], "shift": list(params["seeds"])}
    if params["kind"] == "study":
        from pitfleet.experiments.learning import BUDGETS as STUDY_BUDGETS

        study = STUDY_BUDGETS[params["study"]]
        shift = {"select": list(study.select_seeds), "report": list(study.report_seeds)}
        return {"train": params["seed"], "shift": shift} if params["item"] == "run" else {"shift": shift}
    return {"train": 0, "shift": 0}


@dataclass
class Outcome:
    """What a reproduction did."""

    out: Path
    total: int
    kept: int
    ran: int
    failed: list[str]
    """``suite/cell: error`` of every cell whose latest attempt failed"""
    report: Path | None


def _study_line(budget: str) -> str:
    """What the learning suite runs at a study budget, in one line of ``--list``."""
    from pitfleet.experiments.learning import plan_study

    study = plan_study(budget)
    length = " and ".join(x for x in (f"{study.minutes:g} min" if study.minutes else "",
                                      f"{study.steps:,} steps" if study.steps else "") if x)
    recipes = ", ".join(f"{name} x {sum(r.recipe == name for r in study.runs)}" for name in study.recipes)
    return (f"(study {budget}: each cell's heuristics and each run of {length} on "
            f"{', '.join(c.name for c in study.cells)}; runs {recipes})")


def describe(budgets: Sequence[str] | None = None, suites: Sequence[str] | None = None, workers: int = 2,
             mines: Sequence[str] | None = None) -> str:
    """``--list``: every suite's cells and rough cost at each budget (on ``mines`` where the comparison suites run on
    mine files, as :func:`plan` builds them)."""
    lines = []
    plural = "s" if workers != 1 else ""
    for name in budgets or BUDGETS:
        p = plan(name, suites, mines)
        total = p.est_s()
        lines.append(f"budget {name} ({p.budget.about}); meant to take {p.budget.claimed}:")
        for suite in p.suites:
            lines.append(f"  {suite:<12} {len(p.cells[suite]):>7,} cells  ~{p.est_s(suite) / 60:8.1f} core-min")
            if suite == "learning":
                lines.append(f"  {'':<12} {_study_line(p.budget.learning_study)}")
        lines.append(f"  {'total':<12} {p.total():>7,} cells  ~{total / 60:8.1f} core-min, "
                     f"~{p.wall_s(workers) / 60:.1f} min of wall time at {workers} worker{plural} "
                     "(rough: see EST_* in pitfleet.experiments.suites)")
    return "\n".join(lines)


def _wall_s(costs: Sequence[float], workers: int) -> float:
    """Rough wall time of cells of these costs at ``workers`` processes: the cost spread over them, and never
    less than the longest cell."""
    return max(sum(costs) / max(1, workers), max(costs, default=0.0))


def latest_attempts(rows: Iterable[Mapping[str, Any]]) -> dict[str, Mapping[str, Any]]:
    """Each cell's row of its latest attempt (the one a resumed run keeps when its ``status`` is ``ok``)."""
    latest: dict[str, Mapping[str, Any]] = {}
    for row in rows:
        name = str(row["cell"])
        if name not in latest or int(row["attempt"]) > int(latest[name]["attempt"]):
            latest[name] = row
    return latest


def describe_left(p: Plan, out: str | Path, workers: int = 2) -> str:
    """``--list --resume``: what a resumed run of ``p`` into ``out`` still has to do, suite by suite.

    A cell counts as done when its latest attempt in ``out``'s rows is ``ok`` (as :func:`reproduce` keeps it); the
    learning suite's cells count by its rows too (a study run stopped half-way is counted whole). Nothing is
    locked or written.

    Raises:
        PitfleetError: ``out`` is not a folder of a reproduction, its rows are of other settings (another
            ``--budget`` or ``--mine``), or one of its rows files is damaged.
    """
    from pitfleet.console import printable
    from pitfleet.experiments.rows import read_jsonl

    root = Path(out)
    if not root.is_dir():
        raise PitfleetError(f"--out: {printable(str(root))} is not a folder; --list --resume needs the folder of a "
                            "reproduction")
    if not any((root / f"{s}.jsonl").is_file() for s in p.suites):
        raise PitfleetError(f"--out: {printable(str(root))} holds no rows of these suites; drop --resume to see "
                            "the whole plan")
    check_out(p, root, True)  # rows of another budget or mine are refused as a resumed run refuses them
    plural = "s" if workers != 1 else ""
    lines = [f"budget {p.budget.name} in {printable(str(root))}: what --resume still runs"]
    left: list[float] = []
    for suite in p.suites:
        path = root / f"{suite}.jsonl"
        latest = latest_attempts(read_jsonl(path, "--out", label=f"{suite}.jsonl"))  # rows check_out has checked
        done = {name for name, r in latest.items() if r.get("status") == "ok"}  # what reproduce keeps
        todo = [c for c in p.cells[suite] if c.name not in done]
        left += [c.est_s for c in todo]
        lines.append(f"  {suite:<12} {len(todo):>7,} of {len(p.cells[suite]):>7,} cells left  "
                     f"~{sum(c.est_s for c in todo) / 60:8.1f} core-min")
    wall = _wall_s(left, workers)
    lines.append(f"  {'total':<12} {len(left):>7,} of {p.total():>7,} cells left  ~{sum(left) / 60:8.1f} core-min, "
                 f"~{wall / 60:.1f} min of wall time at {workers} worker{plural} (rough)")
    return "\n".join(lines)


def check_out(p: Plan, out: str | Path, resume: bool) -> Path:
    """Check ``--out`` before any work, and create it (the CLI calls this before its banner; :func:`reproduce`
    too, and again under the lock).

    Raises:
        PitfleetError: ``out`` is a file or its parent is missing; it holds rows (of any suite) and ``resume`` is
            not given; a row it holds is damaged or of other settings (:func:`check_rows`), or a suite this run
            leaves out holds rows of another budget (the report would mix them); a folder stands where a file of
            the report goes, or a file where its figures go.
    """
    from pitfleet.experiments.rows import grid_record

    root = Path(out)
    if root.exists() and not root.is_dir():
        raise PitfleetError(f"--out: {root} is a file; give a folder for the reproduction")
    if not root.parent.is_dir():
        raise PitfleetError(f"--out: folder {root.parent} does not exist; create it first")
    from pitfleet.experiments.report import check_report_paths

    check_report_paths(root, "--out")  # where the report goes, before the run rather than after it
    held = [s for s in p.suites if (root / f"{s}.jsonl").exists()]
    others = [s for s in SUITES if s not in p.suites and (root / f"{s}.jsonl").exists()]
    if (held or others) and not resume:
        raise PitfleetError(f"--out: {root} holds rows of a reproduction ({(held or others)[0]}.jsonl); pass "
                            "--resume to continue it, or give another --out")
    for suite in held:  # the one row validator (report's too): a bad row is one line naming file, line, field
        check_rows(root / f"{suite}.jsonl", suite, grid_record(suite_grid(p, suite)), who="--out", resuming=True)
    for suite in others:  # suites this run leaves out: the report reads their rows with this run's, of one budget
        budgets = sorted({str(r["params"]["budget"]) for r in check_rows(root / f"{suite}.jsonl", suite,
                                                                         who="--out", resuming=True)})
        if budgets and budgets != [p.budget.name]:
            raise PitfleetError(f"--out: {root / suite}.jsonl holds rows of budget {budgets[0]!r}, not "
                                f"{p.budget.name!r}; pass --budget {budgets[0]} to continue that reproduction, "
                                "or give another --out")
    if "learning" in p.suites:
        from pitfleet.experiments import learning
        from pitfleet.experiments.suites import STUDY_FOLDER

        folder = root / STUDY_FOLDER
        if folder.exists() and not folder.is_dir():
            raise PitfleetError(f"--out: {folder} is a file, where the learning study's folder goes; move it away")
        if folder.is_dir():  # a study of another protocol is refused here, before any work
            learning.check_study(learning.plan_study(p.budget.learning_study), folder, True, who="--out")
    try:
        root.mkdir(exist_ok=True)
    except OSError as err:
        raise PitfleetError(f"--out: cannot create folder {root} ({err.strerror or err}); give a folder you can "
                            "write to") from None
    return root


def _prepare_study(p: Plan, root: Path, stack: Any) -> list[Path]:
    """The learning suite's study folder (``OUT/learning/``), locked for the run as ``learning_study.py run``
    locks it, its protocol written or checked; the lock files the workers must not hold."""
    if "learning" not in p.suites:
        return []
    from pitfleet._io import ExclusiveLock
    from pitfleet.experiments import learning
    from pitfleet.experiments.suites import STUDY_FOLDER

    folder = root / STUDY_FOLDER
    folder.mkdir(exist_ok=True)  # check_out refused a file there
    stack.enter_context(ExclusiveLock(folder / learning.LOCK_NAME, f"study {folder}"))
    # a study folder of this reproduction's budget is continued whether or not --resume is given (as the training
    # cells' run folders are): reproduce refuses a folder with rows unless --resume, and a finished item's row
    # is what --resume keeps; a folder of another protocol is refused
    learning.prepare_study(learning.plan_study(p.budget.learning_study), folder, True, who="--out")
    return [folder / learning.LOCK_NAME]


def reproduce(p: Plan, out: str | Path, *, workers: int = 1, backend: str = "local", ray_address: str | None = None,
              resume: bool = False, progress: bool = True, report: bool = True,
              log: Callable[[str], None] | None = None) -> Outcome:
    """Run a plan's cells into ``out`` and write the report.

    Args:
        p: the plan (:func:`plan`).
        out: the folder (created if missing; its parent must exist).
        workers: processes (local) or CPUs of a local Ray instance.
        backend: ``local`` or ``ray``.
        ray_address: a Ray cluster to join (``backend`` ``ray``).
        resume: keep the rows the folder holds and run only the cells they lack or that failed.
        progress: show cells done, running and failed, and the ETA (weighed by each cell's estimated cost, at the
            rate the finished cells measured: :class:`~pitfleet.experiments.eta.CostEta`), on stderr.
        report: write ``report.md`` and ``report.html`` at the end.
        log: receives one-line notes (default: stderr).

    Raises:
        PitfleetError: ``out`` is a file or its parent is missing; it holds rows and ``resume`` is not given;
            its rows are of other settings.
        OutputLockedError: another process runs a reproduction in ``out``.
    """
    import contextlib
    import io

    from pitfleet._io import ExclusiveLock, git_revision
    from pitfleet.experiments.backends import make_backend
    from pitfleet.experiments.eta import CostEta
    from pitfleet.experiments.rows import RowFile
    from pitfleet.progress import MAX_INTERVAL_S, PlainProgress, progress_bar

    say = log or (lambda line: print(f"pitfleet: {line}", file=sys.stderr))
    if not 1 <= workers <= MAX_WORKERS:
        raise ConfigError(f"--workers: must be 1 to {MAX_WORKERS}, got {workers}")
    root = check_out(p, out, resume)
    revision = git_revision()
    with ExclusiveLock(root / LOCK_NAME, f"reproduction {root}"), contextlib.ExitStack() as stack:
        check_out(p, root, resume)  # again, under the lock
        study_lock = _prepare_study(p, root, stack)
        files: dict[str, RowFile] = {}
        for suite in p.suites:
            files[suite] = stack.enter_context(RowFile(
                root / f"{suite}.jsonl", ROW_KEY, suite_grid(p, suite), resume=resume,
                extra={"revision": revision}, what=f"suite {suite}", note=say))
        todo: list[dict[str, Any]] = []
        attempts: dict[tuple[str, str], int] = {}
        kept = 0
        for suite, cells in p.cells.items():
            latest = latest_attempts(files[suite].rows.values())
            for cell in cells:
                last = latest.get(cell.name)
                if last is not None and last.get("status") == "ok":
                    kept += 1
                    continue
                attempts[(suite, cell.name)] = 0 if last is None else int(last["attempt"]) + 1
                todo.append(cell.to_dict())
        by_name = {(s, c.name): c for s, cells in p.cells.items() for c in cells}
        failed: dict[tuple[str, str], str] = {}
        state = {"done": kept, "running": 0, "failed": 0}
        if kept:
            say(f"{kept:,} of {p.total():,} cells kept from before in {root}")
        release = [path for f in files.values() for path in f.held_files()] + [root / LOCK_NAME, *study_lock]
        runner = make_backend(backend, workers, ray_address, release)
        # the ETA weighs each cell by its estimated cost, at the rate this run measures (pitfleet.experiments.eta)
        eta = CostEta((((c["suite"], c["name"]), float(c["est_s"])) for c in todo), workers)
        bar = progress_bar("cells") if progress else PlainProgress("cells", io.StringIO(), MAX_INTERVAL_S)
        with bar as shown:
            job = shown.add_task("reproduce", total=p.total(), completed=kept, eta=eta.remaining_s)

            def show() -> None:
                shown.update(job, completed=state["done"],
                             description=f"{state['running']} running, {state['failed']} failed")

            def started(cell: dict[str, Any]) -> None:
                eta.start((cell["suite"], cell["name"]))
                state["running"] += 1
                show()

            def finished(cell: dict[str, Any], result: dict[str, Any]) -> None:
                key = (cell["suite"], cell["name"])
                c = by_name[key]
                row = {"cell": c.name, "attempt": attempts[key], "suite": c.suite, "status": result["status"],
                       "error": result.get("error"), "params": c.params, "seeds": _seeds(c, p.budget),
                       **{k: v for k, v in result.items() if k not in ("status", "error")}}
                files[c.suite].write(strict_json(row))
                eta.finish(key, ok=result["status"] == "ok")
                state["done"] += 1
                state["running"] = max(0, state["running"] - 1)
                if result["status"] != "ok":
                    state["failed"] += 1
                    failed[key] = str(result.get("error"))
                    say(f"cell {c.suite}/{c.name} failed: {result.get('error')}")
                show()

            runner.run(todo, str(root), started, finished)
        for suite, cells in p.cells.items():
            index = {c.name: i for i, c in enumerate(cells)}
            rows = files[suite].rows
            files[suite].finish(sorted(rows, key=lambda k: (index.get(k[0], len(index)), k[1])))
    written = None
    if report:
        from pitfleet.experiments.report import write_report

        written = write_report(root)
    return Outcome(root, p.total(), kept, len(todo), [f"{s}/{n}: {e}" for (s, n), e in failed.items()], written)


__all__ = [
    "LOCK_NAME",
    "MAX_CELLS",
    "MAX_MINES",
    "MAX_WORKERS",
    "ROW_KEY",
    "Outcome",
    "Plan",
    "check_rows",
    "describe",
    "plan",
    "reproduce",
    "suite_grid",
]
