"""``pitfleet evaluate``: one shift per (policy, mine, test set, seed), every policy on the same seeds.

Common random numbers: a seed fixes spawn points, service-time draws, breakdowns and closures, so the
difference between two policies on one (mine, test set, seed) is due to the policies alone, and paired
differences give tight confidence intervals.

With a :class:`~pitfleet.experiments.rows.RowFile`, each row is written as its shift finishes, a resumed run
runs only the rows the file lacks, and the finished file lists the rows in task order, so it is the same
whatever the worker count and however often the run was interrupted. Workers die with the parent (see
:mod:`pitfleet.experiments.workers`); Ctrl-C stops them and raises :class:`EvaluationInterrupted`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pitfleet._lru import LRUCache
from pitfleet.errors import PitfleetError
from pitfleet.experiments.policies import ResolvedPolicy, is_checkpoint, resolve_policy
from pitfleet.experiments.rows import RowFile, file_digest
from pitfleet.experiments.stats import mean_ci
from pitfleet.experiments.workers import run_in_processes


@dataclass(frozen=True)
class EvalTask:
    """One shift to run."""

    policy: str
    mine: str
    """preset name or mine file path"""
    test_set: int | None
    seed: int
    hours: float
    trucks: int | None
    traces: str | None = None
    """a folder of shift traces a checkpoint that reads a dispatcher's suggestions replays from and adds to
    (:mod:`pitfleet.learn.traces`); None plays every shift anew. It never changes a row."""


EVAL_CACHE_SIZE = 64
"""mines (with their router and throughput bound) and loaded policies a process keeps between shifts, least
recently used first out: more than the 36 (difficulty, test set) presets, so a preset grid builds each once"""
_CACHE: LRUCache[Any] = LRUCache(EVAL_CACHE_SIZE)


def _mine_and_bound(spec: str, test_set: int | None, trucks: int | None, hours: float):
    from pitfleet.dispatch import upper_bound_tons
    from pitfleet.mine import resolve_mine
    from pitfleet.mine.routing import Router

    key = (spec, test_set, trucks)
    if key not in _CACHE:
        mine = resolve_mine(spec, test_set)
        if trucks is not None:
            mine = mine.with_fleet_size(trucks)
        router = Router(mine)
        _CACHE[key] = (mine, router, upper_bound_tons(mine, 1.0, router))
    mine, router, per_hour = _CACHE[key]
    return mine, router, per_hour * hours


def run_task(task: EvalTask) -> dict[str, Any]:
    """Run one shift; the result row (JSON-ready)."""
    if is_checkpoint(task.policy):
        cache_key = ("policy", task.policy)
        if cache_key not in _CACHE:
            _CACHE[cache_key] = resolve_policy(task.policy)
        policy = _CACHE[cache_key]
    else:
        policy = resolve_policy(task.policy)
    traces = None
    if task.traces is not None and policy.learned is not None and policy.learned.suggest:
        from pitfleet.learn.traces import TraceStore

        store_key = ("traces", task.traces)
        if store_key not in _CACHE:
            _CACHE[store_key] = TraceStore(task.traces)
        traces = _CACHE[store_key]
    return _shift_row(policy, task, traces)


def _shift_row(policy: ResolvedPolicy, task: EvalTask, traces: Any = None) -> dict[str, Any]:
    """Run the shift of ``task`` with a resolved policy; the result row, named ``task.policy`` (``traces``: see
    :meth:`ResolvedPolicy.run`)."""
    mine, router, bound = _mine_and_bound(task.mine, task.test_set, task.trucks, task.hours)
    result = policy.run(mine, task.hours, task.seed, router, traces)
    row: dict[str, Any] = {"policy": task.policy, "mine": task.mine, "mine_name": mine.name,
                           "test_set": task.test_set, "seed": task.seed, "hours": task.hours,
                           "trucks": result.trucks}
    row.update(result.row_values())  # the KPIs of ShiftResult.KPIS, with the names of `pitfleet simulate --json`
    util = list(result.shovel_utilisation.values())
    row["shovel_utilisation"] = float(np.mean(util)) if util else None
    row["upper_bound_tons"] = bound
    row["pct_of_upper_bound"] = 100.0 * result.tons_delivered / bound if bound > 0 else None
    return row


def evaluate_policy(policy: Any, mines: Sequence[str] = ("moderate",), test_sets: Iterable[int] | None = None,
                    seeds: Iterable[int] = range(10), hours: float = 8.0, trucks: int | None = None,
                    name: str | None = None, env_config: Any = None) -> list[dict[str, Any]]:
    """Evaluate any policy from Python, in this process, on the rows ``pitfleet evaluate`` writes.

    ``policy`` is what :func:`resolve_policy` takes: a dispatcher name, a checkpoint path, a loaded
    ``LearnedPolicy``, a dispatcher object (``reset(rng)``, ``decide(view, trucks)``) or an env policy
    (``reset(n_agents)``, ``act(obs, masks) -> actions``: e.g. an outside learner's agent, run through the env
    with the learners' settings or ``env_config``). Shifts use the same seeds (common random numbers) as every
    other policy's, so the rows pair with ``pitfleet evaluate``'s rows of the same grid.

    Args:
        policy: the policy.
        mines: presets or mine files.
        test_sets: preset test sets (default: the evaluation sets 7-12); ignored for mine files.
        seeds: shift seeds.
        hours: shift length.
        trucks: fleet size (default: each mine's own).
        name: the rows' ``policy`` field (default: the name the policy resolves to).
        env_config: the env settings of an env policy object.

    Returns:
        One row per (mine, test set, seed), in that order.
    """
    from pitfleet.mine.presets import EVAL_TEST_SETS

    resolved = resolve_policy(policy, name, env_config=env_config)
    label = name or resolved.name
    sets = list(EVAL_TEST_SETS if test_sets is None else test_sets)
    tasks = make_tasks([label], mines, sets, seeds, hours, trucks)
    return [_shift_row(resolved, task) for task in tasks]


EVAL_KEY = ("policy", "mine", "test_set", "seed")
"""the fields that identify an evaluation row"""


class EvaluationInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped :func:`evaluate`: its workers are stopped and the rows written so far are kept.

    Attributes:
        kept: rows done (resumed and new); in ``path`` when a row file was given.
        total: rows of the whole grid.
        path: the row file, or None.
    """

    def __init__(self, kept: int, total: int, path: Path | None) -> None:
        self.kept, self.total, self.path = kept, total, path
        if path is None:
            text = f"interrupted after {kept:,} of {total:,} shifts; nothing kept (give --json FILE to keep rows)"
        else:
            text = (f"interrupted: {kept:,} of {total:,} rows kept in {path}; run the same command with --resume "
                    "to run the rest")
        super().__init__(text)


def task_key(task: EvalTask) -> tuple[Any, ...]:
    """The key (:data:`EVAL_KEY`) of the row a task gives."""
    return (task.policy, task.mine, task.test_set, task.seed)


def evaluation_grid(policies: Sequence[str], mines: Sequence[str], test_sets: Sequence[int] | None,
                    seeds: Sequence[int], hours: float, trucks: int | None) -> dict[str, Any]:
    """The settings an evaluation's rows carry (see :class:`~pitfleet.experiments.rows.RowFile`).

    A checkpoint or a mine file is identified by its name and the SHA-256 of its contents, so a file changed
    between an interrupted run and its resumption is refused; the order of the policies and mines does not count.
    """
    from pitfleet.mine import DIFFICULTIES

    def identity(spec: str) -> list[Any]:
        is_file = spec not in DIFFICULTIES and Path(spec).is_file()
        return [spec, file_digest(spec) if is_file else None]

    return {"hours": float(hours), "trucks": trucks, "policies": sorted(identity(p) for p in policies),
            "mines": sorted(identity(m) for m in mines), "test_sets": sorted(test_sets or []),
            "seeds": sorted(seeds)}


def evaluate(tasks: Sequence[EvalTask], workers: int = 1,
             progress: Callable[[int, int], None] | None = None,
             out: RowFile | None = None) -> list[dict[str, Any]]:
    """Run every task (in ``workers`` processes); rows come back in task order.

    Args:
        tasks: the shifts to run.
        workers: processes; 1 runs in this process. Workers die with this process (SIGKILL included) and do not
            hold the row file's lock.
        progress: called with (done, total) after each shift (done counts the rows ``out`` already held).
        out: the row file: each row is written there as soon as it is done, the rows it already holds (a
            resumed file, :data:`EVAL_KEY`) are not run again, and a complete run leaves them in task order.

    Returns:
        One row per task, in task order (as written to ``out``, when given).

    Raises:
        EvaluationInterrupted: on Ctrl-C (SIGINT), once the workers are stopped; the rows written are kept.
        PitfleetError: ``out`` holds a row of a key that is not among the tasks.
    """
    keys = [task_key(task) for task in tasks]
    if len(set(keys)) != len(keys):
        raise ValueError("evaluate() got the same (policy, mine, test set, seed) twice")
    done: dict[tuple[Any, ...], dict[str, Any]] = {}
    if out is not None:
        wanted = set(keys)
        stray = next((key for key in out.rows if key not in wanted), None)
        if stray is not None:
            raise PitfleetError(f"{out.what}: {out.path} holds a row ({dict(zip(EVAL_KEY, stray, strict=True))}) "
                                "outside this grid; pass --force to replace it, or write to another file")
        done.update(out.rows)
    todo = [task for task, key in zip(tasks, keys, strict=True) if key not in done]
    if progress and done:
        progress(len(done), len(tasks))

    def finished(task: EvalTask, row: dict[str, Any]) -> None:
        done[task_key(task)] = out.write(row) if out is not None else row
        if progress:
            progress(len(done), len(tasks))

    try:
        if workers <= 1 or len(todo) <= 1:
            for task in todo:
                finished(task, run_task(task))
        else:
            run_in_processes(run_task, todo, workers, finished, release=out.held_files() if out else ())
    except EvaluationInterrupted:
        raise
    except KeyboardInterrupt:
        raise EvaluationInterrupted(len(done), len(tasks), out.path if out is not None else None) from None
    if out is not None:
        out.finish(keys)
    return [done[key] for key in keys]


def make_tasks(policies: Iterable[str], mines: Iterable[str], test_sets: Iterable[int] | None,
               seeds: Iterable[int], hours: float, trucks: int | None, traces: str | None = None) -> list[EvalTask]:
    """Every (mine, test set, seed, policy); test sets apply to presets only (``traces``: see ``EvalTask``)."""
    from pitfleet.mine import DIFFICULTIES

    out = []
    for mine in mines:
        sets: list[int | None] = list(test_sets or [1]) if mine in DIFFICULTIES else [None]
        for test_set in sets:
            for seed in seeds:
                for policy in policies:
                    out.append(EvalTask(policy, mine, test_set, seed, hours, trucks, traces))
    return out


SUMMARY_KPIS = ("tons_delivered", "cycles", "wait_min_per_cycle", "truck_utilisation", "shovel_utilisation",
                "litres_per_ton", "co2_kg_per_ton", "pct_of_upper_bound")


def summarise(rows: Sequence[dict[str, Any]], group: Sequence[str] = ("mine", "policy")) -> list[dict[str, Any]]:
    """Mean and 95% CI half-width of the summary KPIs per group; keys ``<kpi>`` and ``<kpi>_ci``."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(row[g] for g in group), []).append(row)
    out = []
    for key, members in groups.items():
        summary: dict[str, Any] = dict(zip(group, key, strict=True))
        summary["runs"] = len(members)
        for kpi in SUMMARY_KPIS:
            mean, half = mean_ci([m[kpi] for m in members if m.get(kpi) is not None])
            summary[kpi], summary[f"{kpi}_ci"] = mean, half
        out.append(summary)
    return out


def paired_difference(rows: Sequence[dict[str, Any]], policy: str, baseline: str, kpi: str = "tons_delivered",
                      mine: str | None = None) -> tuple[float, float, int]:
    """Mean and 95% CI half-width of ``policy - baseline`` over matched (mine, test set, seed); and the pairs."""
    base = {(r["mine"], r["test_set"], r["seed"]): r[kpi] for r in rows
            if r["policy"] == baseline and (mine is None or r["mine"] == mine)}
    diffs = [r[kpi] - base[(r["mine"], r["test_set"], r["seed"])] for r in rows
             if r["policy"] == policy and (mine is None or r["mine"] == mine)
             and (r["mine"], r["test_set"], r["seed"]) in base and r[kpi] is not None]
    mean, half = mean_ci(diffs)
    return mean, half, len(diffs)


def paired_text(rows: Sequence[dict[str, Any]], policy: str, baseline: str, mine: str | None = None) -> str:
    """``+1,234 ± 567 **beats**`` (or ``worse``, or nothing when the CI straddles 0): tons against a baseline."""
    if policy == baseline:
        return "-"
    diff, half, _ = paired_difference(rows, policy, baseline, mine=mine)
    mark = " **beats**" if diff - half > 0 else (" worse" if diff + half < 0 else "")
    return f"{diff:+,.0f} ± {half:,.0f}{mark}"


def default_workers() -> int:
    """Processes to use: the CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)
