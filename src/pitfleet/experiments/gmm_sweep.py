"""``pitfleet gmm sweep``: one GMM-QMIX run per (component count K, seed), resumable, plotted together."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pitfleet.errors import PitfleetError
from pitfleet.experiments.training import training_mines

if TYPE_CHECKING:
    from pitfleet.learn import LearnConfig


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: its component count, seed and folder (``OUT/k<K>-seed<S>``)."""

    k: int
    seed: int
    run_dir: Path


@dataclass(frozen=True)
class SweepRow:
    """The greedy evaluation tons of one component count, over the seeds that evaluated at least once.

    Attributes:
        k: the component count.
        runs: runs with at least one evaluation.
        best_mean: mean over those runs of their best evaluation (None if no run evaluated).
        final_mean: mean over those runs of their last evaluation (None if no run evaluated).
    """

    k: int
    runs: int
    best_mean: float | None
    final_mean: float | None


@dataclass(frozen=True)
class SweepResult:
    """What a sweep left: its runs, the PNG of their curves, and one row per component count."""

    runs: list[SweepRun]
    plot: Path
    rows: list[SweepRow]


def run_finished(run_dir: Path, cfg: LearnConfig) -> bool:
    """Whether a run reached its step count or its time budget (judged from its metrics.csv)."""
    from pitfleet.learn.plot import read_metrics

    if not (run_dir / "checkpoints" / "last.pt").is_file():
        return False
    try:
        metrics = read_metrics(run_dir)
    except PitfleetError:
        return False
    steps = [s for s, _ in metrics.get("wall_s", [])]
    walls = [w for _, w in metrics.get("wall_s", [])]
    if not steps:
        return False
    return steps[-1] >= cfg.steps or bool(cfg.max_minutes and walls[-1] >= cfg.max_minutes * 60)


def gmm_sweep(mine_spec: str, ks: Sequence[int], seeds: Sequence[int], out: str | Path, *,
              base: LearnConfig | None = None, trucks: int | None = None, steps: int | None = None,
              minutes: float | None = None, resume: bool = False,
              on_run: Callable[[SweepRun, str], None] | None = None) -> SweepResult:
    """Train one ``qmix_gmm`` run per component count and seed into ``out``, then plot them together.

    Args:
        mine_spec: a preset (trained on its training test sets, evaluated on ``base.eval_test_sets``) or a
            mine file.
        ks: the component counts.
        seeds: the seeds of each component count.
        out: the folder of the runs (``k<K>-seed<S>``) and of ``sweep.png`` (created if missing; its parent
            must exist).
        base: the settings every run shares (default: the defaults).
        trucks: rescale every fleet to this many trucks.
        steps: env steps per run (overrides ``base.steps``).
        minutes: wall-time budget per run (overrides ``base.max_minutes``).
        resume: keep the runs already in ``out`` (a finished one is not trained again, an unfinished one goes on
            from its last checkpoint) and train the missing ones.
        on_run: called before each run with the run and what happens to it: ``kept``, ``resuming`` or
            ``training into``.

    Returns:
        The runs, the plot and one summary row per component count.

    Raises:
        PitfleetError: ``out`` is a file or its parent folder does not exist; without ``resume``, a run folder
            of the sweep already holds a run (nothing is trained);
            a setting of a run is invalid (before any run trains).
    """
    from pitfleet._io import ExclusiveLock
    from pitfleet.dispatch import make_dispatcher
    from pitfleet.learn import LearnConfig, train
    from pitfleet.learn.config import config_from_dict
    from pitfleet.learn.plot import plot_runs, read_metrics
    from pitfleet.learn.run_dir import LOCK_NAME, holds_run
    from pitfleet.learn.train import check_memory_first, prior_levels
    from pitfleet.mine import DIFFICULTIES, TRAIN_TEST_SETS

    base = base or LearnConfig()
    out = Path(out)
    ks = sorted(set(ks))
    if mine_spec in DIFFICULTIES:
        train_sets: list[int | None] = list(TRAIN_TEST_SETS)
        eval_sets: list[int | None] = list(base.eval_test_sets)
    else:
        train_sets = eval_sets = [None]
    mines, eval_mines = training_mines(mine_spec, train_sets, eval_sets, trucks)
    if out.exists() and not out.is_dir():
        raise PitfleetError(f"out: {out} is a file, not a folder; give a folder for the sweep")
    if not out.parent.is_dir():  # the sweep's folder may be created, a missing parent is refused
        raise PitfleetError(f"out: folder {out.parent} does not exist; create it first (mkdir -p {out.parent}) "
                            "or put the sweep into an existing folder")
    if not resume:  # never replace a user's runs: refuse before training anything
        taken = [out / f"k{k}-seed{s}" for k in ks for s in seeds if holds_run(out / f"k{k}-seed{s}")]
        if taken:
            raise PitfleetError(f"out: {taken[0]} already holds a run; use `resume` to keep it and train the "
                                "missing ones, or another `out`")
    configs = []
    for k in ks:  # every config first: a bad value fails before any run trains
        for seed in seeds:
            values: dict[str, object] = {"algo": "qmix_gmm", "gmm_k": k, "seed": seed}
            if steps is not None:
                values["steps"] = steps
            if minutes is not None:
                values["max_minutes"] = minutes
            configs.append((SweepRun(k, seed, out / f"k{k}-seed{seed}"), config_from_dict(values, base,
                                                                                           source="gmm sweep")))
    out.mkdir(exist_ok=True)
    # Every run of the sweep chooses its prior among the same candidates on the same evaluation grid (only
    # gmm_k, seed and the budget differ): the candidates' shifts run once, for the first run that chooses, and
    # the others are given their tons (with the default candidates' lookaheads, minutes per selection).
    levels: dict[str, float] | None = None
    for run, cfg in configs:
        if resume and run_finished(run.run_dir, cfg):
            if on_run:
                on_run(run, "kept")
            continue
        again = resume and (run.run_dir / "checkpoints" / "last.pt").is_file()
        if on_run:
            on_run(run, "resuming" if again else "training into")
        if levels is None and not again and cfg.prior != "none" and cfg.prior_candidates:
            check_memory_first(cfg, mines[train_sets[0]])  # a fleet too big is refused before any shift runs
            if run.run_dir.is_dir():  # a folder another process writes is refused before the shifts, as train() would
                with ExclusiveLock(run.run_dir / LOCK_NAME, f"run folder {run.run_dir}"):
                    pass
            levels = prior_levels(cfg, eval_mines, make_dispatcher, print, progress=True)
        # a folder that holds a run without checkpoints (stopped before its first evaluation) starts again
        train(cfg, mines, run.run_dir, train_sets=train_sets, eval_mines=eval_mines, progress=True,
              mine_spec=mine_spec, resume=again, force=resume and not again, make_dispatcher=make_dispatcher,
              prior_levels=levels)
    runs = [run for run, _ in configs]
    plot = plot_runs([run.run_dir for run in runs], out / "sweep.png")
    rows = []
    for k in ks:
        best, final = [], []
        for run in runs:
            if run.k != k:
                continue
            evals = [v for _, v in read_metrics(run.run_dir).get("eval_tons", [])]
            if evals:
                best.append(max(evals))
                final.append(evals[-1])
        rows.append(SweepRow(k, len(best), float(np.mean(best)) if best else None,
                             float(np.mean(final)) if final else None))
    return SweepResult(runs, plot, rows)
