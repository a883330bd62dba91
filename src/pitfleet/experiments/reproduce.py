"""``pitfleet reproduce``: every suite of :mod:`pitfleet.experiments.suites` as cells, one JSON row per cell.

A reproduction folder ``OUT`` holds one row file per suite (``OUT/<suite>.jsonl``, written row by row through
:class:`~pitfleet.experiments.rows.RowFile`: locked, resumable, a kill loses only the cells still running), the
training cells' run folders (``OUT/runs/<suite>/<cell>/``, resumed from their last checkpoint), and the report
(``OUT/report.md``, ``OUT/report.html``, ``OUT/figures/``; :mod:`pitfleet.experiments.report`).

A row is keyed by its cell's name and attempt: ``cell``, ``attempt``, then ``suite``, ``status`` (``ok`` or
``failed``), ``error``, ``params`` (the cell's whole configuration, its budget included), ``seeds``, ``wall_s``,
the result fields (``kpis`` of a shift, ``shifts`` of a level, ``curves`` and ``evaluations`` of a training run,
the measurements of a scaling cell), ``revision`` and ``grid``. With ``resume``, a cell whose latest attempt is
``ok`` is kept; a failed cell runs again as the next attempt (its failed row stays, the report reads the latest).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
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
    if len(mine_list) > MAX_MINES:
        raise ConfigError(f"--mine: {len(mine_list)} mines given, at most {MAX_MINES}; split the reproduction")
    if len(set(mine_list)) != len(mine_list):
        raise ConfigError("--mine: a mine is listed twice; list each once")
    from pitfleet.mine import DIFFICULTIES, resolve_mine

    for spec in mine_list:
        resolve_mine(spec, 1 if spec in DIFFICULTIES else None)  # a bad file fails here, before any work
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


def _seeds(cell: Cell, b: Budget) -> dict[str, Any]:
    params = cell.params
    if params["kind"] == "shift":
        return {"shift": params["seed"]}
    if params["kind"] == "level":
        return {"shift": list(b.train_eval_seeds)}
    if params["kind"] == "train":
        return {"train": params["seed"], "shift": list(b.train_eval_seeds)}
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


def describe(budgets: Sequence[str] | None = None, suites: Sequence[str] | None = None, workers: int = 2) -> str:
    """``--list``: every suite's cells and rough cost at each budget."""
    lines = []
    for name in budgets or BUDGETS:
        p = plan(name, suites)
        total = p.est_s()
        lines.append(f"budget {name} ({p.budget.about}); meant to take {p.budget.claimed}:")
        for suite in p.suites:
            lines.append(f"  {suite:<12} {len(p.cells[suite]):>7,} cells  ~{p.est_s(suite) / 60:8.1f} core-min")
        lines.append(f"  {'total':<12} {p.total():>7,} cells  ~{total / 60:8.1f} core-min, ~{total / 60 / workers:.1f} "
                     f"min of wall time at --workers {workers} (rough: see EST_* in pitfleet.experiments.suites)")
    return "\n".join(lines)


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
        progress: show cells done, running and failed, and the ETA, on stderr.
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
    from pitfleet.experiments.rows import RowFile
    from pitfleet.progress import MAX_INTERVAL_S, PlainProgress, progress_bar

    say = log or (lambda line: print(f"pitfleet: {line}", file=sys.stderr))
    if not 1 <= workers <= MAX_WORKERS:
        raise ConfigError(f"--workers: must be 1 to {MAX_WORKERS}, got {workers}")
    root = Path(out)
    if root.exists() and not root.is_dir():
        raise PitfleetError(f"--out: {root} is a file; give a folder for the reproduction")
    if not root.parent.is_dir():
        raise PitfleetError(f"--out: folder {root.parent} does not exist; create it first")
    root.mkdir(exist_ok=True)
    revision = git_revision()
    with ExclusiveLock(root / LOCK_NAME, f"reproduction {root}"), contextlib.ExitStack() as stack:
        held = [s for s in p.suites if (root / f"{s}.jsonl").exists()]
        if held and not resume:
            raise PitfleetError(f"--out: {root} holds rows of a reproduction ({held[0]}.jsonl); pass --resume to "
                                "continue it, or give another --out")
        files: dict[str, RowFile] = {}
        for suite in p.suites:
            files[suite] = stack.enter_context(RowFile(
                root / f"{suite}.jsonl", ROW_KEY, suite_grid(p, suite), resume=resume,
                extra={"revision": revision}, what=f"suite {suite}", note=say))
        todo: list[dict[str, Any]] = []
        attempts: dict[tuple[str, str], int] = {}
        kept = 0
        for suite, cells in p.cells.items():
            latest: dict[str, dict[str, Any]] = {}
            for (name, attempt), row in files[suite].rows.items():
                if name not in latest or attempt > latest[name]["attempt"]:
                    latest[name] = row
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
        release = [path for f in files.values() for path in f.held_files()] + [root / LOCK_NAME]
        runner = make_backend(backend, workers, ray_address, release)
        bar = progress_bar("cells") if progress else PlainProgress("cells", io.StringIO(), MAX_INTERVAL_S)
        with bar as shown:
            job = shown.add_task("reproduce", total=p.total(), completed=kept)

            def show() -> None:
                shown.update(job, completed=state["done"],
                             description=f"{state['running']} running, {state['failed']} failed")

            def started(cell: dict[str, Any]) -> None:
                state["running"] += 1
                show()

            def finished(cell: dict[str, Any], result: dict[str, Any]) -> None:
                key = (cell["suite"], cell["name"])
                c = by_name[key]
                row = {"cell": c.name, "attempt": attempts[key], "suite": c.suite, "status": result["status"],
                       "error": result.get("error"), "params": c.params, "seeds": _seeds(c, p.budget),
                       **{k: v for k, v in result.items() if k not in ("status", "error")}}
                files[c.suite].write(row)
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


__all__ = ["LOCK_NAME", "MAX_CELLS", "MAX_MINES", "MAX_WORKERS", "ROW_KEY", "Outcome", "Plan", "describe", "plan",
           "reproduce", "suite_grid"]
