"""The learning study (issue 13, "the bar"): learned dispatchers against every heuristic, per difficulty.

A study is a grid of **cells** (a difficulty at a fleet size: ``simple-6``, ``moderate-10``, ``difficult-16``),
**recipes** (an algorithm and a few :class:`~pitfleet.learn.LearnConfig` settings, :data:`RECIPES`) and
**training seeds**. Each run trains on the training test sets (1-6) for a budget of wall minutes or env steps
(one torch thread), its periodic greedy evaluation (which picks ``best.pt``) runs on the **selection grid**
(test sets 1-6 x shift seeds 10-19: training layouts, unseen shifts), and ``best.pt`` and ``last.pt`` are then
evaluated greedily on the **report grid** (test sets 7-12 x shift seeds 0-9, 8-hour shifts) together with every
heuristic of :mod:`pitfleet.dispatch` on the same shifts (common random numbers; the heuristics run once per
cell, on both grids: the selection grid gives the levels of time-to-quality).

A study folder holds ``study.json`` (the protocol), one folder per cell with its runs (``<recipe>-seed<S>/``,
resumable run folders of ``pitfleet train``), each run's evaluation rows (``<recipe>-seed<S>.jsonl``) and the
heuristics' rows (``heuristics-select.jsonl``, ``heuristics-report.jsonl``), all written row by row through
:class:`~pitfleet.experiments.rows.RowFile` (resumable, locked), and ``traces/``, the shift traces of a
suggesting dispatcher's answers that its runs' evaluations share (:mod:`pitfleet.learn.traces`; a cache: removing
it costs time, not results). :func:`run_study` with ``resume`` keeps
finished runs and rows, continues unfinished runs from their last checkpoint and runs what is missing;
:func:`study_report` turns the folder into the tables of ``docs/results/learning.md``.

The entry point is ``scripts/learning_study.py`` (``run``, ``run --dry-run``, ``report``). The same items run as
the ``learning`` suite of ``pitfleet reproduce`` (one cell each, through :func:`run_item`, in ``OUT/learning/``);
:func:`report_from_rows` gives that suite's rows the report :func:`study_report` gives the folder.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pitfleet.dispatch.rollout import LOOKAHEAD_DISPATCHERS
from pitfleet.errors import ConfigError, PitfleetError
from pitfleet.experiments.stats import mean_ci
from pitfleet.experiments.suites import dispatcher_s_per_truck_hour

if TYPE_CHECKING:
    from pitfleet.learn.config import LearnConfig

STUDY_FILE = "study.json"
"""the protocol of a study folder (what a resumed study must match)"""
LOCK_NAME = ".study.lock"
"""held by the process that runs a study in a folder (a second one is refused naming the first's pid)"""
MAX_RUNS = 1000
"""the most training runs one study plans (22 runs of 15 minutes are the full study's 2.75 hours)"""
MAX_WORKERS = 64
"""the most processes ``run_study`` starts (each training run uses one torch thread and one core)"""
MAX_RECIPE_FILE_BYTES = 1024 * 1024
"""the largest ``--recipe-file`` TOML (a recipe of every setting is under 4 kB)"""
NOT_WORSE_PCT = -1.0
"""the bar: the CI of the difference to the cell's best heuristic lies above this percentage of its tons"""
PROTOCOL_KEYS = ("seed", "steps", "max_minutes", "eval_test_sets", "eval_seeds", "eval_hours", "threads", "device")
"""LearnConfig settings the study sets itself; a recipe may not set them"""
TRACES = "traces"
"""each cell's folder of shift traces (``pitfleet.learn.traces``): the runs' evaluations and the report grid's
evaluation of their checkpoints share them, so a suggesting dispatcher's answers are asked once per shift"""
DEFAULT_EXCLUDED = LOOKAHEAD_DISPATCHERS
"""dispatchers left out of the default heuristics of every budget but ``full``: the rollouts (``rollout``,
``rollout_auction``) take seconds per shift (far more than the other heuristics) and count as heuristics where
they decide within the real-time budget (p99 <= 50 ms per decision; docs/results/rollout.md); the ``full``
budget, the bar's, includes them; name them in ``heuristics`` elsewhere"""


# Rough costs for the dry run's estimate (docs/results/benchmarks.md): a trained policy runs an 8-hour shift at
# 10 trucks in about 0.5 s, a heuristic in about 0.2 s (0.55 s at 16 trucks on the loaded 2-core machine);
# training makes about 100 env steps/s at 10 trucks.
EST_LEARNED_S_PER_TRUCK_HOUR = 0.01
EST_HEURISTIC_S_PER_TRUCK_HOUR = 0.003
EST_TRAIN_STEPS_PER_S = 100.0


def heuristic_s_per_truck_hour(name: str) -> float:
    """A heuristic's estimated seconds of one core per truck per shift-hour in the study (the rollouts' measured
    figures, :data:`EST_HEURISTIC_S_PER_TRUCK_HOUR` for the others)."""
    return dispatcher_s_per_truck_hour(name) if name in LOOKAHEAD_DISPATCHERS else EST_HEURISTIC_S_PER_TRUCK_HOUR

_CELL = re.compile(r"([a-z]+)-([0-9]+)", re.ASCII)
_NAME = re.compile(r"[A-Za-z0-9_.+]{1,64}", re.ASCII)


@dataclass(frozen=True)
class Cell:
    """A difficulty at a fleet size, written ``difficulty-trucks`` (``moderate-10``)."""

    difficulty: str
    trucks: int

    @property
    def name(self) -> str:
        """``difficulty-trucks``."""
        return f"{self.difficulty}-{self.trucks}"

    @classmethod
    def parse(cls, text: str, setting: str = "--cells") -> Cell:
        """A cell from ``difficulty-trucks``; a bad name is one :class:`ConfigError` naming ``setting``."""
        from pitfleet.mine import DIFFICULTIES
        from pitfleet.mine.limits import MAX_TRUCKS

        match = _CELL.fullmatch(text.strip())
        if match is None or match.group(1) not in DIFFICULTIES:
            raise ConfigError(f"{setting}: {text!r} is not a cell; write difficulty-trucks with a difficulty of "
                              f"{', '.join(DIFFICULTIES)}, e.g. moderate-10")
        trucks = int(match.group(2))
        if not 1 <= trucks <= MAX_TRUCKS:
            raise ConfigError(f"{setting}: {text!r} has {trucks} trucks; give 1 to {MAX_TRUCKS}")
        return cls(match.group(1), trucks)


@dataclass(frozen=True)
class Recipe:
    """An algorithm and the LearnConfig settings that differ from ``pitfleet train``'s defaults.

    Attributes:
        name: how rows, run folders and tables name it (letters, digits, ``_ . +``).
        settings: LearnConfig fields, ``algo`` included (not the protocol's :data:`PROTOCOL_KEYS`).
        about: one line for the tables' notes.
    """

    name: str
    settings: Mapping[str, Any]
    about: str = ""


_PRIOR = {"prior": "sptf", "prior_beta": 5.0, "prior_margin": 1.0, "eps_start": 0.3, "eps_anneal_steps": 10_000}
_PAPER = {"prior": "none", "prior_margin": 0.0, "eps_start": 1.0, "eps_anneal_steps": 50_000,
          "action_head": "per_action"}
"""``pitfleet.learn.config.RECIPES["paper"]``, written out so the study's protocol file names every setting"""
RECIPES: dict[str, Recipe] = {r.name: r for r in (
    Recipe("qmix", {"algo": "qmix"}, "pitfleet train --algo qmix: the defaults of this revision"),
    Recipe("gmm_qmix", {"algo": "qmix_gmm"}, "pitfleet train --algo qmix_gmm: the defaults of this revision"),
    Recipe("qmix_plain", {"algo": "qmix", **_PAPER}, "the paper's QMIX (no residual prior: --recipe paper)"),
    Recipe("gmm_qmix_plain", {"algo": "qmix_gmm", **_PAPER},
           "the paper's GMM-QMIX (no residual prior: --recipe paper)"),
    Recipe("qmix_prior", {"algo": "qmix", **_PRIOR}, "QMIX + residual prior on sptf, beta 5, margin 1"),
    Recipe("gmm_qmix_prior", {"algo": "qmix_gmm", **_PRIOR}, "GMM-QMIX + residual prior on sptf, beta 5, margin 1"),
)}
"""the built-in recipes; ``--recipe-file`` adds more"""


@dataclass(frozen=True)
class Budget:
    """What a study trains and evaluates, before ``cells``/``recipes``/``seeds`` select a subset.

    Attributes:
        name: ``tiny``, ``screen`` or ``full``.
        minutes: wall minutes per run (0: none; then ``steps`` bounds it).
        steps: env steps per run (0: none; then ``minutes`` bounds it).
        cells: the cells.
        recipes: the recipes.
        seeds: training seeds per (cell, recipe): 0..seeds-1.
        claim_cell, claim_recipes, claim_seeds: the recipes that claim to beat the heuristic get ``claim_seeds``
            seeds on ``claim_cell``.
        train_sets: test sets trained on.
        select_sets, select_seeds: the selection grid (the runs' periodic evaluation, which picks best.pt).
        report_sets, report_seeds: the report grid.
        hours: shift length of both grids.
        overrides: LearnConfig settings under every recipe (the tiny budget's small networks).
        excluded: dispatchers left out of the default heuristics (:data:`DEFAULT_EXCLUDED` but at ``full``,
            where ``rollout`` is one: it decides within the real-time budget at the study's fleet sizes).
    """

    name: str
    minutes: float
    steps: int
    cells: tuple[str, ...]
    recipes: tuple[str, ...]
    seeds: int
    claim_cell: str = ""
    claim_recipes: tuple[str, ...] = ()
    claim_seeds: int = 0
    train_sets: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    select_sets: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    select_seeds: tuple[int, ...] = tuple(range(10, 20))
    report_sets: tuple[int, ...] = (7, 8, 9, 10, 11, 12)
    report_seeds: tuple[int, ...] = tuple(range(10))
    hours: float = 8.0
    overrides: Mapping[str, Any] = field(default_factory=dict)
    excluded: tuple[str, ...] = DEFAULT_EXCLUDED


_TINY_NETS = {"hours": 0.5, "n_envs": 1, "buffer_mb": 4.0, "batch_size": 2, "window": 8, "burn_in": 2,
              "updates_per_round": 1, "hidden": 8, "site_head_width": 8, "mixer_embed": 8, "eval_every": 10**9,
              "gmm_fit_after": 20, "gmm_samples": 20, "gmm_refit_every": 0}
BUDGETS: dict[str, Budget] = {b.name: b for b in (
    Budget("tiny", minutes=0.0, steps=60, cells=("simple-3",), recipes=("qmix_plain",), seeds=1,
           train_sets=(1,), select_sets=(1,), select_seeds=(10,), report_sets=(7,), report_seeds=(0,), hours=1.0,
           overrides=_TINY_NETS),
    Budget("smoke", minutes=0.0, steps=300, cells=("simple-5",), recipes=("qmix", "gmm_qmix"), seeds=2,
           train_sets=(1, 2), select_sets=(1,), select_seeds=(10,), report_sets=(7, 8), report_seeds=(0, 1),
           hours=2.0, overrides=_TINY_NETS),
    Budget("small", minutes=1.0, steps=0, cells=("simple-6", "moderate-10", "difficult-16"),
           recipes=("qmix", "gmm_qmix"), seeds=2, select_sets=(1, 3, 5), select_seeds=(10,),
           report_sets=(7, 8, 9, 10, 11, 12), report_seeds=(0, 1), hours=4.0,
           overrides={"eval_every": 2000, "gmm_fit_after": 2000}),
    Budget("screen", minutes=10.0, steps=0, cells=("difficult-16",), recipes=("qmix_plain", "qmix_prior"), seeds=3,
           select_seeds=(10, 11), report_seeds=(0, 1)),
    Budget("full", minutes=15.0, steps=0, cells=("simple-6", "moderate-10", "difficult-16"),
           recipes=("qmix", "gmm_qmix"), seeds=3, claim_cell="difficult-16", claim_recipes=("qmix", "gmm_qmix"),
           claim_seeds=5, excluded=()),
)}
"""``tiny`` (the test's: one cell of 3 trucks, 60 steps, half-hour training episodes and 1-hour evaluation
shifts, 1 test set, 1 seed, a few seconds), ``smoke`` (``make demo``'s: simple at 5 trucks, the default QMIX and
GMM-QMIX recipes with tiny networks, 2 seeds of 300 steps, 2-hour shifts on test sets 7-8 x seeds 0-1),
``small`` (a preview of the bar: its three cells, the default recipes, 2 seeds of 1 minute each, 4-hour shifts,
selection on test sets 1,3,5 x seed 10 and report on 7-12 x seeds 0-1), ``screen`` (the issue's screening
protocol: difficult at 16 trucks, plain QMIX against QMIX with the prior, 10-minute runs, 3 seeds, selection
on seeds 10-11 and report on seeds 0-1) and ``full`` (the bar: three cells, the default recipes of QMIX and
GMM-QMIX, 15-minute runs, 3 seeds, 5 on difficult; 22 runs)"""


@dataclass(frozen=True)
class StudyRun:
    """One training run of a study."""

    cell: Cell
    recipe: str
    seed: int

    @property
    def folder(self) -> str:
        """The run folder's name inside its cell's folder: ``<recipe>-seed<S>``."""
        return f"{self.recipe}-seed{self.seed}"


@dataclass(frozen=True)
class StudyPlan:
    """A checked study: every run's settings were validated when it was made (see :func:`plan_study`)."""

    budget: Budget
    cells: tuple[Cell, ...]
    recipes: dict[str, Recipe]
    runs: tuple[StudyRun, ...]
    heuristics: tuple[str, ...]
    minutes: float
    steps: int

    def protocol(self) -> dict[str, Any]:
        """What every invocation on one study folder must share (``study.json``); ``minutes`` and ``steps`` may
        change on resume."""
        b = self.budget
        return {"budget": b.name, "train_sets": list(b.train_sets), "select_sets": list(b.select_sets),
                "select_seeds": list(b.select_seeds), "report_sets": list(b.report_sets),
                "report_seeds": list(b.report_seeds), "hours": b.hours, "overrides": dict(b.overrides),
                "heuristics": list(self.heuristics)}

    def config(self, run: StudyRun) -> LearnConfig:
        """The LearnConfig of a run (budget overrides, then the recipe, then the protocol)."""
        return _run_config(self, self.recipes[run.recipe], run.seed)

    def estimate(self, root: Path | None = None) -> list[dict[str, Any]]:
        """Rough cost of each item (seconds of one core), the heuristics of each cell first; see the EST_ constants.

        With ``root`` (a study folder), a cell whose selection rows are there and choose a prior that is no
        lookahead costs no lookahead for its first run.
        """
        b = self.budget
        select, report = len(b.select_sets) * len(b.select_seeds), len(b.report_sets) * len(b.report_seeds)
        items = []
        for cell in self.cells:
            per = sum(heuristic_s_per_truck_hour(n) for n in self.heuristics)
            heur = per * (select + report) * cell.trucks * b.hours
            items.append({"item": f"{cell.name} heuristics", "shifts": len(self.heuristics) * (select + report),
                          "est_s": heur})
        paid: set[str] = set()
        for run in self.runs:
            shift_s = EST_LEARNED_S_PER_TRUCK_HOUR * run.cell.trucks * b.hours
            cfg = self.config(run)
            if self.minutes:
                train_s = self.minutes * 60.0
                if self.steps:
                    train_s = min(train_s, self._steps_s(cfg, select, shift_s))
            else:
                train_s = self._steps_s(cfg, select, shift_s)
            lookaheads = [n for n in cfg.prior_candidates if n in LOOKAHEAD_DISPATCHERS]
            if lookaheads and root is not None and run.cell.name not in paid:
                levels = _select_levels(root, self, run) or {}
                if all(n in levels for n in cfg.prior_candidates):
                    chosen = max(cfg.prior_candidates, key=lambda n: levels[n])  # as select_prior chooses
                    if chosen not in LOOKAHEAD_DISPATCHERS:
                        lookaheads = []
            first_s = 0.0
            if lookaheads and run.cell.name not in paid:
                # a lookahead prior: the cell's first run asks it on the selection grid and on the report grid
                # (later runs replay the traces it leaves)
                paid.add(run.cell.name)
                per = max(map(heuristic_s_per_truck_hour, lookaheads))
                first_s = (select + report) * per * run.cell.trucks * b.hours
            items.append({"item": f"{run.cell.name} {run.folder}", "shifts": 2 * report,
                          "est_s": train_s + 2 * report * shift_s + first_s})
        return items

    def _steps_s(self, cfg: LearnConfig, select: int, shift_s: float) -> float:
        evaluations = 1 + self.steps // max(1, cfg.eval_every)
        return self.steps / EST_TRAIN_STEPS_PER_S + evaluations * select * shift_s


def _run_config(plan: StudyPlan, recipe: Recipe, seed: int) -> LearnConfig:
    from pitfleet.learn.config import MAX_STEPS, config_from_dict

    b = plan.budget
    bad = sorted(set(recipe.settings) & set(PROTOCOL_KEYS))
    if bad:
        raise ConfigError(f"recipe {recipe.name}: {bad[0]} is set by the study (--minutes, --steps, --seeds and the "
                          f"budget's grids); remove it from the recipe")
    base = config_from_dict(dict(b.overrides), source=f"budget {b.name}")
    cfg = config_from_dict(dict(recipe.settings), base, source=f"recipe {recipe.name}")
    if "prior_candidates" not in recipe.settings and "prior_candidates" not in b.overrides:
        # A lookahead the budget leaves out of its heuristics, or the study's --heuristics leave out, is left out
        # of the default candidates too: a candidate without the cell's heuristic rows is simulated by every run
        # on the whole selection grid (a lookahead: seconds a shift, most of a run's budget), and its prior makes
        # every training step and decision cost a lookahead.
        cfg = replace(cfg, prior_candidates=tuple(
            n for n in cfg.prior_candidates
            if n not in LOOKAHEAD_DISPATCHERS or (n not in b.excluded and n in plan.heuristics)))
    return config_from_dict({"seed": seed, "steps": plan.steps or MAX_STEPS, "max_minutes": plan.minutes,
                             "eval_test_sets": list(b.select_sets), "eval_seeds": list(b.select_seeds),
                             "eval_hours": b.hours, "threads": 1, "device": "cpu"}, cfg,
                            source=f"study ({recipe.name}, seed {seed})")


def load_recipes(path: str | Path) -> dict[str, Recipe]:
    """Recipes from a TOML file: one table per recipe, ``[name]`` with LearnConfig settings (``algo`` included).

    Raises:
        ConfigError: the file cannot be read, is not TOML, or a recipe's name is not a plain name.
    """
    import tomllib

    from pitfleet.mine.files import FileRefusedError, read_bounded_text

    path = Path(path)
    try:
        data = tomllib.loads(read_bounded_text(path, MAX_RECIPE_FILE_BYTES))
    except FileNotFoundError:
        raise ConfigError(f"--recipe-file: {path} does not exist; give a TOML file of [recipe] tables") from None
    except FileRefusedError as err:
        raise ConfigError(f"--recipe-file: {path} {err.problem}; give a TOML file") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"--recipe-file: {path} is not UTF-8 TOML ({err}); fix the file") from None
    except OSError as err:
        raise ConfigError(f"--recipe-file: {path} cannot be read ({err.strerror or err}); give a readable file") \
            from None
    recipes = {}
    for name, settings in data.items():
        if not isinstance(settings, dict):
            raise ConfigError(f"--recipe-file: {name} in {path} is not a table; write [{name}] and its settings")
        recipes[name] = Recipe(name, settings, f"from {path.name}")
    return recipes


def plan_study(budget: str = "screen", *, cells: Sequence[str] | None = None, recipes: Sequence[str] | None = None,
               seeds: Sequence[int] | None = None, minutes: float | None = None, steps: int | None = None,
               heuristics: Sequence[str] | None = None, extra_recipes: Mapping[str, Recipe] | None = None
               ) -> StudyPlan:
    """The runs of a study, every setting checked before anything runs.

    Args:
        budget: a name of :data:`BUDGETS`.
        cells: cells (``difficulty-trucks``) instead of the budget's.
        recipes: recipe names instead of the budget's.
        seeds: training seeds of every (cell, recipe) instead of the budget's counts.
        minutes: wall minutes per run (replaces the budget's budget; with ``steps`` too, whichever comes first).
        steps: env steps per run.
        heuristics: the dispatchers evaluated (default: every dispatcher but the budget's ``excluded``);
            ``random`` is always added (time-to-quality needs it).
        extra_recipes: recipes beside :data:`RECIPES` (e.g. of :func:`load_recipes`).

    Returns:
        The plan.

    Raises:
        ConfigError: an unknown budget, cell, recipe or dispatcher; a recipe setting that LearnConfig refuses
            or that the study sets itself; more than :data:`MAX_RUNS` runs.
    """
    from pitfleet.dispatch import dispatcher_names, make_dispatcher

    if budget not in BUDGETS:
        raise ConfigError(f"--budget: unknown budget {budget!r}; use one of {', '.join(BUDGETS)}")
    b = BUDGETS[budget]
    known = {**RECIPES, **(extra_recipes or {})}
    for name in known:
        if not _NAME.fullmatch(name):
            raise ConfigError(f"recipe {name!r}: a recipe name is 1 to 64 letters, digits or _ . +; rename it")
    chosen_cells = tuple(Cell.parse(c) for c in (cells or b.cells))
    if len({c.name for c in chosen_cells}) != len(chosen_cells):
        raise ConfigError("--cells: a cell is listed twice; list each cell once")
    chosen = list(recipes or b.recipes)
    for name in chosen:
        if name not in known:
            raise ConfigError(f"--recipes: unknown recipe {name!r}; use one of {', '.join(known)} or define it in "
                              "--recipe-file")
    if len(set(chosen)) != len(chosen):
        raise ConfigError("--recipes: a recipe is listed twice; list each recipe once")
    from pitfleet.learn.config import MAX_MINUTES, MAX_STEPS

    if minutes is not None and not 0 < minutes <= MAX_MINUTES:  # NaN fails too
        raise ConfigError(f"--minutes: must be positive and at most {MAX_MINUTES:,.0f} (a year), got {minutes!r}")
    if steps is not None and not 1 <= steps <= MAX_STEPS:
        raise ConfigError(f"--steps: must be 1 to {MAX_STEPS:,}, got {steps!r}")
    run_minutes = minutes if minutes is not None else (0.0 if steps is not None else b.minutes)
    run_steps = steps if steps is not None else (0 if minutes is not None else b.steps)
    names = list(heuristics) if heuristics is not None else [n for n in dispatcher_names()
                                                             if n not in b.excluded]
    for name in names:
        make_dispatcher(name, "--heuristics")  # an unknown name fails here
    if "random" not in names:
        names.append("random")
    if len(set(names)) != len(names):
        raise ConfigError("--heuristics: a dispatcher is listed twice; list each once")
    runs: list[StudyRun] = []
    for cell in chosen_cells:
        for name in chosen:
            if seeds is not None:
                cell_seeds = list(seeds)
            else:
                count = b.claim_seeds if cell.name == b.claim_cell and name in b.claim_recipes else b.seeds
                cell_seeds = list(range(count))
            runs.extend(StudyRun(cell, name, s) for s in cell_seeds)
            if len(runs) > MAX_RUNS:
                raise ConfigError(f"--seeds: more than {MAX_RUNS:,} runs (cells x recipes x seeds); split the study")
    plan = StudyPlan(b, chosen_cells, {n: known[n] for n in chosen}, tuple(runs), tuple(names), float(run_minutes),
                     int(run_steps))
    for name in chosen:  # every recipe's settings, before anything runs
        plan.config(StudyRun(chosen_cells[0], name, 0))
    return plan


# -- running ---------------------------------------------------------------------------------------------------


def _say(message: str) -> None:
    print(message, flush=True)


def run_study(plan: StudyPlan, out: str | Path, *, workers: int = 2, resume: bool = False,
              log: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Run a study into a folder: the heuristics of each cell, then each run (train, then evaluate).

    Args:
        plan: the study (:func:`plan_study`).
        out: its folder (created if missing; its parent must exist).
        workers: processes at once (each run trains with one torch thread); 1 runs everything here.
        resume: continue a study already in ``out``: finished runs and rows are kept, unfinished runs go on from
            their last checkpoint, missing ones run. The folder's protocol (``study.json``) must match.
        log: receives one line per item started and finished (default: print).

    Returns:
        One summary per item (``item``, ``status``: ``ran``, ``kept``, ``resumed``, and ``wall_s``).

    Raises:
        PitfleetError: ``out`` is a file or its parent is missing; it holds a study and ``resume`` is not given;
            its protocol differs from the plan's.
        OutputLockedError: another process runs a study in ``out``.
    """
    from pitfleet._io import ExclusiveLock
    from pitfleet.experiments.workers import run_in_processes

    say = log or _say
    root = Path(out)
    _check_workers(workers)
    if root.exists() and not root.is_dir():
        raise PitfleetError(f"DIR: {root} is a file; give a folder for the study")
    if not root.parent.is_dir():
        raise PitfleetError(f"DIR: folder {root.parent} does not exist; create it first")
    root.mkdir(exist_ok=True)
    with ExclusiveLock(root / LOCK_NAME, f"study {root}"):
        resumed = prepare_study(plan, root, resume)
        jobs: list[tuple[Any, ...]] = [("heuristics", str(root), plan, cell) for cell in plan.cells]
        jobs += [("run", str(root), plan, run, resumed) for run in plan.runs]
        results: list[dict[str, Any]] = []

        def finished(job: tuple[Any, ...], result: dict[str, Any]) -> None:
            results.append(result)
            say(f"{result['item']}: {result['status']} in {result['wall_s'] / 60:.1f} min "
                f"({len(results)} of {len(jobs)} done)")

        for job in jobs:
            say(f"queued {_job_name(job)}")
        if workers <= 1:
            for job in jobs:
                finished(job, run_job(job))
        else:
            # Each cell's heuristics first, on every worker: a run's prior selection reads the cell's selection
            # rows, and a run started beside them would simulate every candidate itself (a lookahead: seconds a
            # shift, half an hour of a 15-minute run's core).
            for job in (job for job in jobs if job[0] == "heuristics"):
                finished(job, run_job(job, workers))
            run_in_processes(run_job, [job for job in jobs if job[0] == "run"], workers, finished,
                             release=[root / LOCK_NAME], window=workers)
    return results


def prepare_study(plan: StudyPlan, root: Path, resume: bool, *, who: str = "DIR") -> bool:
    """Write a study folder's protocol (``study.json``) and cell folders, or check those of a study it holds.

    The caller holds the folder's lock (:data:`LOCK_NAME`). Returns whether the folder held a study already.

    Raises:
        PitfleetError: the folder holds a study and ``resume`` is not given, or one of another protocol.
    """
    from pitfleet._io import atomic_write_text

    resumed = check_study(plan, root, resume, who=who)
    if not resumed:
        atomic_write_text(root / STUDY_FILE, json.dumps(plan.protocol(), indent=1) + "\n")
    for cell in plan.cells:
        (root / cell.name).mkdir(exist_ok=True)
    return resumed


def check_study(plan: StudyPlan, root: Path, resume: bool, *, who: str = "DIR") -> bool:
    """Whether ``root`` holds a study (``study.json``) that ``plan`` may continue; writes nothing.

    Raises:
        PitfleetError: it holds a study and ``resume`` is not given, or one of another protocol.
    """
    manifest = root / STUDY_FILE
    protocol = plan.protocol()
    resumed = manifest.exists()
    if resumed:
        if not resume:
            raise PitfleetError(f"{who}: {root} holds a study; pass --resume to continue it, or give another folder")
        try:
            old = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise PitfleetError(f"{who}: {manifest} cannot be read ({err}); give another folder") from None
        if not isinstance(old, dict):
            raise PitfleetError(f"{who}: {manifest} is not a study's protocol (not a JSON object); give another "
                                "folder")
        differ = sorted(k for k in protocol if old.get(k) != protocol[k])
        if differ:
            flag = "--resume" if who == "DIR" else who
            was = old.get(differ[0])
            if differ[0] == "heuristics" and isinstance(was, list) and all(isinstance(n, str) for n in was):
                # the exact value, random where it was: a study started before its budget's default changed
                # (full took in rollout) goes on with it
                fix = f"to continue it, pass --heuristics {','.join(was)}"
            elif differ[0] == "budget" and isinstance(was, str):
                fix = f"to continue it, pass --budget {was}"
            else:
                fix = "resume with the same --budget and --heuristics"
            raise PitfleetError(f"{flag}: {root} was started with another {differ[0]} "
                                f"({was!r}, now {protocol[differ[0]]!r}); {fix}, or give another folder")
    return resumed


def study_items(plan: StudyPlan) -> list[Cell | StudyRun]:
    """The items of a study in the order they run: each cell's heuristics, then each run."""
    return [*plan.cells, *plan.runs]


def item_name(item: Cell | StudyRun) -> str:
    """An item's name as ``pitfleet reproduce`` keys its row: ``<cell>/heuristics`` or ``<cell>/<recipe>/seed<S>``."""
    if isinstance(item, Cell):
        return f"{item.name}/heuristics"
    return f"{item.cell.name}/{item.recipe}/seed{item.seed}"


def run_item(root: Path, plan: StudyPlan, item: Cell | StudyRun, *, resumed: bool = True,
             log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run one item of a study into its folder (prepared by :func:`prepare_study`) and return its rows.

    The one runner of :func:`run_study` and of the ``learning`` suite of ``pitfleet reproduce``: a cell's
    heuristics on both grids, or one run trained (continued from its last checkpoint when ``resumed``, kept when
    finished) and evaluated. Rows are written row by row through :class:`~pitfleet.experiments.rows.RowFile`.

    Returns:
        ``study_status`` (``ran``, ``kept``, ``resumed``), ``protocol`` (:meth:`StudyPlan.protocol`) and the
        item's rows: ``rows`` (``select`` and ``report`` lists of a cell's heuristics; the list of a run's
        evaluation rows), and for a run ``metrics`` (its ``wall_s`` and ``eval_tons`` curves, which
        time-to-quality reads), so that :func:`report_from_rows` rebuilds the report from these results alone.
        ``log`` receives the training run's lines (default: none).
    """
    from pitfleet.learn.plot import read_metrics

    result: dict[str, Any] = {"protocol": plan.protocol()}
    if isinstance(item, Cell):
        result["study_status"] = _heuristics(root, plan, item)
        result["rows"] = {g: _read_rows(root / item.name / f"heuristics-{g}.jsonl") for g in ("select", "report")}
        return result
    result["study_status"] = _train_and_evaluate(root, plan, item, resumed=resumed, log=log)
    result["rows"] = _read_rows(root / item.cell.name / f"{item.folder}.jsonl")
    try:
        metrics = read_metrics(root / item.cell.name / item.folder)
    except PitfleetError:
        metrics = {}
    result["metrics"] = {k: [[float(a), float(b)] for a, b in metrics.get(k, [])] for k in ("wall_s", "eval_tons")}
    return result


def _job_name(job: tuple[Any, ...]) -> str:
    if job[0] == "heuristics":
        return f"{job[3].name} heuristics"
    return f"{job[3].cell.name} {job[3].folder}"


def run_job(job: tuple[Any, ...], workers: int = 1) -> dict[str, Any]:
    """One item of a study: a cell's heuristics (their shifts in ``workers`` processes), or one run trained and
    evaluated (in a worker process)."""
    start = time.perf_counter()
    kind, root, plan = job[0], Path(job[1]), job[2]
    if kind == "heuristics":
        status = _heuristics(root, plan, job[3], workers)
    else:
        status = _train_and_evaluate(root, plan, job[3], resumed=job[4])
    return {"item": _job_name(job), "status": status, "wall_s": time.perf_counter() - start}


def study_cell(params: Mapping[str, Any], root: Path) -> dict[str, Any]:
    """One cell of ``pitfleet reproduce``'s ``learning`` suite (``params``: ``study`` budget, ``item``
    ``heuristics`` or ``run``, ``cell``, and a run's ``recipe`` and ``seed``): :func:`run_item` in ``root``."""
    plan = plan_study(str(params["study"]))
    cell = Cell.parse(str(params["cell"]))
    item: Cell | StudyRun = cell if params["item"] == "heuristics" else StudyRun(cell, str(params["recipe"]),
                                                                                   int(params["seed"]))
    return run_item(root, plan, item)


def _revision() -> str:
    from pitfleet._io import git_revision

    return git_revision()


def _heuristics(root: Path, plan: StudyPlan, cell: Cell, workers: int = 1) -> str:
    from pitfleet.experiments.evaluate import EVAL_KEY, evaluate, evaluation_grid, make_tasks
    from pitfleet.experiments.rows import RowFile

    b, names = plan.budget, list(plan.heuristics)
    ran = 0
    for grid_name, sets, seeds in (("select", b.select_sets, b.select_seeds),
                                   ("report", b.report_sets, b.report_seeds)):
        tasks = make_tasks(names, [cell.difficulty], sets, seeds, b.hours, cell.trucks)
        grid = evaluation_grid(names, [cell.difficulty], list(sets), list(seeds), b.hours, cell.trucks)
        path = root / cell.name / f"heuristics-{grid_name}.jsonl"
        with RowFile(path, EVAL_KEY, grid, resume=True, what=f"study rows {cell.name}",
                     extra={"cell": cell.name, "grid_name": grid_name, "revision": _revision()}) as rows:
            ran += len(tasks) - len(rows.rows)
            evaluate(tasks, workers, out=rows)
    return "ran" if ran else "kept"


def _train_and_evaluate(root: Path, plan: StudyPlan, run: StudyRun, resumed: bool,
                        log: Callable[[str], None] | None = _say) -> str:
    from pitfleet.dispatch import make_dispatcher
    from pitfleet.experiments.gmm_sweep import run_finished
    from pitfleet.experiments.training import training_mines
    from pitfleet.learn import train
    from pitfleet.learn.run_dir import holds_run

    b, cfg = plan.budget, plan.config(run)
    run_dir = root / run.cell.name / run.folder
    status = "kept"
    if not (resumed and run_finished(run_dir, cfg)):
        again = resumed and (run_dir / "checkpoints" / "last.pt").is_file()
        mines, select_mines = training_mines(run.cell.difficulty, list(b.train_sets), list(b.select_sets),
                                             run.cell.trucks)
        tag = f"{run.cell.name} {run.folder}"
        # a run folder of this study stopped before its first checkpoint starts again; in a new study a folder
        # that already holds a run is refused by train() (nothing of a user's is replaced)
        train(cfg, mines, run_dir, train_sets=list(b.train_sets), eval_mines=select_mines, resume=again,
              force=resumed and not again and holds_run(run_dir), progress=False, mine_spec=run.cell.difficulty,
              make_dispatcher=make_dispatcher, prior_levels=_select_levels(root, plan, run),
              trace_dir=root / run.cell.name / TRACES,
              log=(lambda line: log(f"{tag}: {line}")) if log is not None else (lambda _line: None))
        status = "resumed" if again else "ran"
    _evaluate_run(root, plan, run, replace_rows=status != "kept")
    return status


def _select_levels(root: Path, plan: StudyPlan, run: StudyRun) -> dict[str, float] | None:
    """Each heuristic's mean tons on the selection grid from the cell's rows, when they cover it (the run's
    prior selection then needs no shift of its own); None otherwise."""
    b = plan.budget
    path = root / run.cell.name / "heuristics-select.jsonl"
    if not path.is_file():
        return None
    grid = {(t, s) for t in b.select_sets for s in b.select_seeds}
    tons: dict[str, dict[tuple[int, int], float]] = {}
    for row in _read_rows(path):
        tons.setdefault(str(row["policy"]), {})[(int(row["test_set"]), int(row["seed"]))] = float(row["tons_delivered"])
    return {name: float(np.mean([by[k] for k in sorted(grid)])) for name, by in tons.items() if set(by) >= grid}


def _evaluate_run(root: Path, plan: StudyPlan, run: StudyRun, replace_rows: bool) -> None:
    from pitfleet.experiments.evaluate import EVAL_KEY, _shift_row, make_tasks, task_key
    from pitfleet.experiments.policies import resolve_policy
    from pitfleet.experiments.rows import RowFile, file_digest
    from pitfleet.learn import LearnedPolicy
    from pitfleet.learn.traces import TraceStore

    b = plan.budget
    traces = TraceStore(root / run.cell.name / TRACES)
    run_dir = root / run.cell.name / run.folder
    checkpoints = {kind: run_dir / "checkpoints" / f"{kind}.pt" for kind in ("best", "last")}
    grid = {"hours": b.hours, "trucks": run.cell.trucks, "mine": run.cell.difficulty,
            "test_sets": list(b.report_sets), "seeds": list(b.report_seeds),
            **{kind: file_digest(path) for kind, path in checkpoints.items()}}
    path = root / run.cell.name / f"{run.folder}.jsonl"
    order = []
    with RowFile(path, EVAL_KEY, grid, resume=not replace_rows, force=replace_rows, what=f"study rows {run.folder}",
                 extra={"cell": run.cell.name, "recipe": run.recipe, "train_seed": run.seed,
                        "revision": _revision()}) as rows:
        for kind, checkpoint in checkpoints.items():
            label = f"{run.recipe}/seed{run.seed}/{kind}"
            learned = LearnedPolicy.load(checkpoint)
            policy = resolve_policy(learned, name=label)
            gate = {"prior_gate": learned.cfg.prior_gate} if learned.cfg.prior != "none" else {}
            for task in make_tasks([label], [run.cell.difficulty], b.report_sets, b.report_seeds, b.hours,
                                   run.cell.trucks):
                order.append(task_key(task))
                if task_key(task) not in rows:
                    rows.write({**_shift_row(policy, task, traces), "checkpoint": kind, **gate})
        rows.finish(order)


# -- the report ------------------------------------------------------------------------------------------------


@dataclass
class LearnerRow:
    """One recipe's checkpoint kind in one cell, over its training seeds.

    Attributes:
        recipe, checkpoint: the recipe and ``best`` or ``last``.
        seeds: the training seeds with a complete report grid.
        seed_tons: each seed's mean tons over the report grid.
        tons, tons_sd: mean and standard deviation (ddof 1) of ``seed_tons``.
        diff, diff_ci: the t-interval over seeds of each seed's mean paired difference to the best heuristic
            (mean, 95% half-width; NaN half-width with one seed).
        diff_pct, diff_ci_pct: the same in percent of the best heuristic's tons.
        pooled, pooled_ci, pairs: the pooled shift-level paired difference (every seed's shifts), its half-width
            and the number of pairs.
        not_worse: the interval's lower end lies above :data:`NOT_WORSE_PCT` of the heuristic's tons (None: one
            seed, no interval).
        beats: the interval's lower end lies above 0 (None: one seed).
        gates: each seed's ``prior_gate`` as its rows record it (``gate_candidates`` picks ``best.pt``'s);
            empty when the rows do not record one.
    """

    recipe: str
    checkpoint: str
    seeds: list[int]
    seed_tons: list[float]
    tons: float
    tons_sd: float
    diff: float
    diff_ci: float
    diff_pct: float
    diff_ci_pct: float
    pooled: float
    pooled_ci: float
    pairs: int
    not_worse: bool | None
    beats: bool | None
    gates: list[float] = field(default_factory=list)


@dataclass
class QualityTime:
    """Time-to-quality of one run, from its metrics.csv (its greedy evaluations on the selection grid)."""

    recipe: str
    seed: int
    steps: int
    wall_min: float
    passes_random_min: float | None
    """wall minutes until an evaluation first exceeded ``random``'s tons on the selection grid (None: never)"""
    reaches_best_min: float | None
    """wall minutes until an evaluation first reached the best heuristic's tons there (None: never)"""


@dataclass
class CellReport:
    """The report of one cell."""

    cell: str
    trucks: int
    shifts: int
    """shifts of the report grid"""
    heuristics: list[dict[str, Any]]
    """per heuristic: ``policy``, ``tons``, ``ci`` (95% over shifts), ``shifts``; best first"""
    best_heuristic: str
    best_tons: float
    upper_bound_tons: float
    """mean of the rows' ``upper_bound_tons`` (the LP bound of ``pitfleet evaluate``'s "% of bound")"""
    learners: list[LearnerRow]
    quality_times: list[QualityTime]
    random_select_tons: float
    best_select_tons: float
    incomplete: list[str]
    """runs left out of the tables: fewer rows than the report grid has (still running, or interrupted)"""
    revisions: list[str]


@dataclass
class StudyReport:
    """A study folder's results."""

    path: str
    protocol: dict[str, Any]
    cells: list[CellReport]

    def to_json(self) -> str:
        """The report as JSON (NaN written as null)."""
        return json.dumps(_nan_to_none(asdict(self)), indent=1)

    def to_markdown(self) -> str:
        """The report as markdown tables, one section per cell."""
        return report_markdown(self)


def _nan_to_none(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _nan_to_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nan_to_none(v) for v in value]
    return value


def _read_rows(path: Path) -> list[dict[str, Any]]:
    from pitfleet.experiments.rows import read_jsonl

    return read_jsonl(path, "report", fix="remove it or rerun the study with --resume")


def study_report(out: str | Path) -> StudyReport:
    """The report of a study folder: per cell, learners against the heuristics, CIs, the bar, time-to-quality.

    The best heuristic of a cell is the heuristic of most mean tons on the report grid; each learner's difference
    to it is paired shift by shift (same test set and seed). Only runs whose rows cover the report grid count.

    Raises:
        PitfleetError: ``out`` holds no study, or a row file is damaged.
    """
    root = Path(out)
    manifest = root / STUDY_FILE
    if not manifest.is_file():
        raise PitfleetError(f"DIR: {root} holds no study ({STUDY_FILE} is missing); give a folder written by "
                            "learning_study.py run")
    try:
        protocol = json.loads(manifest.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise PitfleetError(f"DIR: {manifest} cannot be read ({err}); rerun the study") from None
    if not isinstance(protocol, dict):
        raise PitfleetError(f"DIR: {manifest} is not a study's protocol (not a JSON object); rerun the study")
    cells = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and _CELL.fullmatch(p.name)):
        runs: dict[str, list[dict[str, Any]]] = {}
        for path in sorted(folder.glob("*-seed*.jsonl")):
            runs[path.stem] = _read_rows(path)
        metrics: dict[str, dict[str, list[tuple[float, float]]]] = {}
        for run_dir in sorted(p for p in folder.iterdir() if p.is_dir() and "-seed" in p.name):
            metrics[run_dir.name] = _run_metrics(run_dir)
        report = cell_report(folder.name, protocol, _read_rows(folder / "heuristics-report.jsonl"),
                             _read_rows(folder / "heuristics-select.jsonl"), runs, metrics)
        if report is not None:
            cells.append(report)
    return StudyReport(str(root), protocol, _ordered(cells))


def _ordered(cells: list[CellReport]) -> list[CellReport]:
    order = {"simple": 0, "moderate": 1, "difficult": 2}
    return sorted(cells, key=lambda c: (order.get(c.cell.split("-")[0], 9), c.trucks, c.cell))


def _run_metrics(run_dir: Path) -> dict[str, list[tuple[float, float]]]:
    from pitfleet.learn.plot import read_metrics

    try:
        metrics = read_metrics(run_dir)
    except PitfleetError:
        return {}
    return {k: [(float(a), float(b)) for a, b in metrics.get(k, [])] for k in ("wall_s", "eval_tons")}


def report_from_rows(results: Sequence[Mapping[str, Any]], path: str = "") -> StudyReport:
    """The report of a study from the results of :func:`run_item` (the rows of ``pitfleet reproduce``'s
    ``learning`` suite), with the numbers :func:`study_report` gives for the folder those items ran in.

    Args:
        results: one result per item; each has ``params`` (``cell``, ``item``, a run's ``recipe`` and ``seed``)
            besides :func:`run_item`'s fields.
        path: what the report names as its folder.

    Raises:
        PitfleetError: the results are of two protocols.
    """
    protocol: dict[str, Any] | None = None
    per: dict[str, dict[str, Any]] = {}
    for result in results:
        params = result["params"]
        if protocol is None:
            protocol = dict(result["protocol"])
        elif result["protocol"] != protocol:
            raise PitfleetError("DIR: the learning suite's rows hold two study protocols; keep one reproduction's "
                                "rows in a folder")
        cell = per.setdefault(str(params["cell"]), {"report": [], "select": [], "runs": {}, "metrics": {}})
        if params["item"] == "heuristics":
            cell["report"], cell["select"] = result["rows"]["report"], result["rows"]["select"]
        else:
            name = f"{params['recipe']}-seed{params['seed']}"
            cell["runs"][name] = result["rows"]
            cell["metrics"][name] = {k: [(float(a), float(b)) for a, b in v]
                                     for k, v in (result.get("metrics") or {}).items()}
    cells = []
    for name, cell in sorted(per.items()):
        report = cell_report(name, protocol or {}, cell["report"], cell["select"], dict(sorted(cell["runs"].items())),
                             dict(sorted(cell["metrics"].items())))
        if report is not None:
            cells.append(report)
    return StudyReport(path, protocol or {}, _ordered(cells))


def _by_policy(rows: Sequence[dict[str, Any]]) -> dict[str, dict[tuple[int, int], float]]:
    out: dict[str, dict[tuple[int, int], float]] = {}
    for row in rows:
        out.setdefault(row["policy"], {})[(row["test_set"], row["seed"])] = float(row["tons_delivered"])
    return out


def cell_report(name: str, protocol: Mapping[str, Any], report_rows: Sequence[dict[str, Any]],
                select_rows: Sequence[dict[str, Any]], runs: Mapping[str, Sequence[dict[str, Any]]],
                metrics: Mapping[str, Mapping[str, Sequence[tuple[float, float]]]]) -> CellReport | None:
    """The report of one cell from its rows: the heuristics' on the report and selection grids, each run's
    evaluation rows (``runs``, by ``<recipe>-seed<S>``) and each run's ``wall_s`` and ``eval_tons`` curves
    (``metrics``, by the same names). None while no heuristic covers the report grid."""
    if not report_rows:
        return None
    grid = {(t, s) for t in protocol["report_sets"] for s in protocol["report_seeds"]}
    heur = _by_policy(report_rows)
    heuristics: list[dict[str, Any]] = []
    for policy, tons in heur.items():
        mean, half = mean_ci(list(tons.values()))
        heuristics.append({"policy": policy, "tons": mean, "ci": half, "shifts": len(tons)})
    heuristics.sort(key=lambda h: -float(h["tons"]))
    complete = [h for h in heuristics if h["shifts"] == len(grid)]
    if not complete:
        return None
    best = str(complete[0]["policy"])
    best_tons = float(complete[0]["tons"])
    base = heur[best]
    select = _by_policy(select_rows)
    random_select = float(np.mean(list(select["random"].values()))) if select.get("random") else math.nan
    best_select = float(np.mean(list(select[best].values()))) if select.get(best) else math.nan
    learners: list[LearnerRow] = []
    times: list[QualityTime] = []
    incomplete: list[str] = []
    revisions = {str(r.get("revision")) for r in report_rows}
    per: dict[tuple[str, str], dict[int, dict[tuple[int, int], float]]] = {}
    gates: dict[tuple[str, str], dict[int, float]] = {}
    for stem, rows in runs.items():
        recipe, _, seed_text = stem.rpartition("-seed")
        if not seed_text.isdigit():
            continue
        seed = int(seed_text)
        revisions |= {str(r.get("revision")) for r in rows}
        for kind in ("best", "last"):
            mine = [r for r in rows if r.get("checkpoint") == kind]
            tons = {(r["test_set"], r["seed"]): float(r["tons_delivered"]) for r in mine}
            if set(tons) != grid:
                incomplete.append(f"{stem}/{kind}")
                continue
            per.setdefault((recipe, kind), {})[seed] = tons
            recorded = {float(r["prior_gate"]) for r in mine if r.get("prior_gate") is not None}
            if len(recorded) == 1:
                gates.setdefault((recipe, kind), {})[seed] = recorded.pop()
    for (recipe, kind), seeds in sorted(per.items()):
        row = _learner_row(recipe, kind, seeds, base, best_tons)
        kept = gates.get((recipe, kind), {})
        if set(kept) == set(seeds):
            row.gates = [kept[s] for s in sorted(seeds)]
        learners.append(row)
    for run_name, curves in metrics.items():
        qt = _quality_time(run_name, curves, random_select, best_select)
        if qt is not None:
            times.append(qt)
    bounds = [float(r["upper_bound_tons"]) for r in report_rows if r.get("policy") == best
              and r.get("upper_bound_tons") is not None]
    return CellReport(name, int(report_rows[0]["trucks"]), len(grid), heuristics, best, best_tons,
                      float(np.mean(bounds)) if bounds else math.nan, learners, times, random_select, best_select,
                      incomplete, sorted(revisions))


def _learner_row(recipe: str, kind: str, seeds: dict[int, dict[tuple[int, int], float]],
                 base: dict[tuple[int, int], float], best_tons: float) -> LearnerRow:
    order = sorted(seeds)
    seed_tons = [float(np.mean(list(seeds[s].values()))) for s in order]
    seed_diffs = [float(np.mean([seeds[s][k] - base[k] for k in seeds[s]])) for s in order]
    pooled_diffs = [seeds[s][k] - base[k] for s in order for k in sorted(seeds[s])]
    diff, half = mean_ci(seed_diffs)
    pooled, pooled_half = mean_ci(pooled_diffs)
    low = diff - half
    have_ci = math.isfinite(half)
    return LearnerRow(recipe, kind, order, seed_tons, float(np.mean(seed_tons)),
                      float(np.std(seed_tons, ddof=1)) if len(seed_tons) > 1 else math.nan, diff, half,
                      100.0 * diff / best_tons, 100.0 * half / best_tons, pooled, pooled_half, len(pooled_diffs),
                      bool(low > NOT_WORSE_PCT / 100.0 * best_tons) if have_ci else None,
                      bool(low > 0) if have_ci else None)


def _quality_time(name: str, metrics: Mapping[str, Sequence[tuple[float, float]]], random_level: float,
                  best_level: float) -> QualityTime | None:
    recipe, _, seed = name.rpartition("-seed")
    if not seed.isdigit():
        return None
    wall = dict(metrics.get("wall_s", []))
    evals = metrics.get("eval_tons", [])
    if not wall:
        return None

    def first(level: float) -> float | None:
        if not math.isfinite(level):
            return None
        for step, tons in evals:
            if tons >= level:
                return wall[step] / 60.0
        return None

    passes = None
    if math.isfinite(random_level):
        passes = next((wall[step] / 60.0 for step, tons in evals if tons > random_level), None)
    last_step = max(wall)
    return QualityTime(recipe, int(seed), int(last_step), wall[last_step] / 60.0, passes, first(best_level))


def _num(value: float, fmt: str = ",.0f") -> str:
    return "-" if value is None or not math.isfinite(value) else format(value, fmt)


def _pm(value: float, spread: float, what: str = "", fmt: str = ",.0f", sign: bool = False) -> str:
    """``value ± spread`` (``± spread`` left out when it is NaN: one seed or one shift)."""
    text = _num(value, ("+" if sign else "") + fmt)
    return text + (f" ± {_num(spread, fmt)}{what}" if math.isfinite(spread) else "")


def _verdict(value: bool | None) -> str:
    return "n/a (1 seed)" if value is None else ("**yes**" if value else "no")


def protocol_line(protocol: Mapping[str, Any]) -> str:
    """The sentence that opens a study's report: its budget, grids and shifts."""
    p = protocol
    return (f"Study `{p.get('budget')}`: report grid test sets {_span(p['report_sets'])} x shift seeds "
            f"{_span(p['report_seeds'])}, selection grid test sets {_span(p['select_sets'])} x seeds "
            f"{_span(p['select_seeds'])}, {p['hours']:g}-hour shifts, paired on common random numbers.")


def cell_heading(cell: CellReport) -> tuple[str, str]:
    """A cell's heading and the sentence under it (its best heuristic, shifts and revisions)."""
    return (f"{cell.cell} ({cell.trucks} trucks)",
            f"Best heuristic: `{cell.best_heuristic}` ({cell.best_tons:,.0f} t); {cell.shifts} shifts per "
            f"policy; rows of revision {', '.join(cell.revisions)}.")


CELL_HEADER = ("policy", "tons", "Δ vs best heuristic, t over seeds (95%)", "Δ %", "pooled shift-level Δ (95%)",
               "> -1%", "> 0")
"""the columns of a cell's final table (:func:`cell_table`)"""
QUALITY_HEADER = ("recipe", "seed", "steps", "wall min", "steps/s", "passes random (min)",
                  "reaches best heuristic (min)")
"""the columns of a cell's time-to-quality table (:func:`quality_table`)"""


def cell_table(cell: CellReport) -> list[list[str]]:
    """The rows of a cell's final table (:data:`CELL_HEADER`): each learner's mean ± sd over seeds, its
    difference to the best heuristic (t-interval over seeds, percent, pooled shift-level) and the bar's verdicts;
    then each heuristic (mean ± 95% CI over shifts) and the LP upper bound."""
    rows = []
    for row in cell.learners:
        seeds = f"{len(row.seeds)} seed{'s' if len(row.seeds) != 1 else ''}"
        if row.gates:
            seeds += "; gate " + ", ".join(f"{g:g}" for g in row.gates)
        rows.append([f"{row.recipe} ({row.checkpoint}, {seeds})", _pm(row.tons, row.tons_sd, " sd"),
                     _pm(row.diff, row.diff_ci, sign=True), f"{_pm(row.diff_pct, row.diff_ci_pct, '', '.2f', True)}%",
                     f"{_pm(row.pooled, row.pooled_ci, sign=True)} ({row.pairs} pairs)", _verdict(row.not_worse),
                     _verdict(row.beats)])
    for h in cell.heuristics:
        rows.append([str(h["policy"]), _pm(h["tons"], h["ci"], " CI"), "", "", "", "", ""])
    rows.append(["upper bound (`upper_bound_tons`, LP)", _num(cell.upper_bound_tons), "", "", "", "", ""])
    return rows


def quality_caption(cell: CellReport) -> str:
    """The sentence above a cell's time-to-quality table."""
    return (f"Time-to-quality (greedy evaluations on the selection grid; `random` there "
            f"{_num(cell.random_select_tons)} t, `{cell.best_heuristic}` {_num(cell.best_select_tons)} t):")


def quality_table(cell: CellReport) -> list[list[str]]:
    """The rows of a cell's time-to-quality table (:data:`QUALITY_HEADER`), one per run."""
    rows = []
    for qt in cell.quality_times:
        rate = qt.steps / (60.0 * qt.wall_min) if qt.wall_min > 0 else math.nan
        rows.append([qt.recipe, str(qt.seed), f"{qt.steps:,}", f"{qt.wall_min:.1f}", _num(rate),
                     _num(qt.passes_random_min, '.1f') if qt.passes_random_min is not None else 'never',
                     _num(qt.reaches_best_min, '.1f') if qt.reaches_best_min is not None else 'never'])
    return rows


def report_markdown(report: StudyReport) -> str:
    """Markdown of a study's report: per cell the final table, then time-to-quality (see :class:`CellReport`)."""
    def md(cells: Sequence[str]) -> str:
        return "|" + "|".join(f" {c} " if c else " " for c in cells) + "|"

    lines = [protocol_line(report.protocol), ""]
    for cell in report.cells:
        heading, about = cell_heading(cell)
        lines += [f"### {heading}", "", about, "", md(CELL_HEADER), "|---|---:|---:|---:|---:|---|---|"]
        lines += [md(r) for r in cell_table(cell)]
        if cell.incomplete:
            lines += ["", f"Left out (rows incomplete): {', '.join(cell.incomplete)}."]
        if cell.quality_times:
            lines += ["", quality_caption(cell), "", md(QUALITY_HEADER), "|---|---:|---:|---:|---:|---:|---:|"]
            lines += [md(r) for r in quality_table(cell)]
        lines.append("")
    return "\n".join(lines)


def _span(values: Sequence[int]) -> str:
    values = list(values)
    if values and values == list(range(values[0], values[0] + len(values))) and len(values) > 1:
        return f"{values[0]}-{values[-1]}"
    return ",".join(str(v) for v in values)


def _check_workers(workers: int) -> None:
    if not 1 <= workers <= MAX_WORKERS:
        raise ConfigError(f"--workers: must be 1 to {MAX_WORKERS}, got {workers}")


def items_left(plan: StudyPlan, root: str | Path) -> dict[str, float]:
    """What a resumed study in ``root`` still costs, item by item (seconds of one core; 0 for a finished item).

    A cell's heuristics are finished when both grids' rows are all there; a run when it reached its length
    (``metrics.csv``) and its report rows are all there. A run stopped part-way costs its estimate less the wall
    time it trained (none when it has no checkpoint yet: it starts again). Nothing is locked or written.

    Raises:
        PitfleetError: ``root`` is not a study of this protocol (as ``--resume`` refuses it), or a rows file is
            damaged.
    """
    from pitfleet.console import printable
    from pitfleet.experiments.gmm_sweep import run_finished
    from pitfleet.learn.plot import read_metrics

    folder = Path(root)
    if folder.exists() and not folder.is_dir():
        raise PitfleetError(f"DIR: {printable(str(folder))} is a file; give the folder of a study")
    if not (folder / STUDY_FILE).is_file():
        raise PitfleetError(f"DIR: {printable(str(folder))} holds no study (no {STUDY_FILE}); drop --resume to "
                            "see the whole plan")
    check_study(plan, folder, True)
    b = plan.budget
    report = len(b.report_sets) * len(b.report_seeds)
    left: dict[str, float] = {}
    for item in plan.estimate(folder):
        left[item["item"]] = float(item["est_s"])
    for cell in plan.cells:  # the shifts each heuristic still lacks, at that heuristic's cost
        cost = 0.0
        for grid, sets, seeds in (("select", b.select_sets, b.select_seeds), ("report", b.report_sets, b.report_seeds)):
            path = folder / cell.name / f"heuristics-{grid}.jsonl"
            held = {(r.get("policy"), r.get("test_set"), r.get("seed")) for r in _read_rows(path)} if path.is_file() \
                else set()
            for name in plan.heuristics:
                missing = sum((name, t, s) not in held for t in sets for s in seeds)
                cost += missing * heuristic_s_per_truck_hour(name) * cell.trucks * b.hours
        left[f"{cell.name} heuristics"] = cost
    for run in plan.runs:
        name, run_dir = f"{run.cell.name} {run.folder}", folder / run.cell.name / run.folder
        rows = folder / run.cell.name / f"{run.folder}.jsonl"
        if run_finished(run_dir, plan.config(run)):
            if rows.is_file() and len(_read_rows(rows)) >= 2 * report:
                left[name] = 0.0
            else:  # only the report grid's evaluation is left
                left[name] = 2 * report * EST_LEARNED_S_PER_TRUCK_HOUR * run.cell.trucks * b.hours
        elif (run_dir / "checkpoints" / "last.pt").is_file() and (run_dir / "metrics.csv").is_file():
            # resumed from its last checkpoint; a run stopped before its first one starts again from nothing
            try:
                walls = [w for _, w in read_metrics(run_dir).get("wall_s", [])]
            except PitfleetError:
                walls = []
            if walls:
                left[name] = max(0.0, left[name] - walls[-1])
    return left


def describe_plan(plan: StudyPlan, workers: int = 2, root: str | Path | None = None) -> str:
    """The dry run's text: every item and its rough cost, and the total wall time at ``workers`` processes;
    with ``root`` (``--list --resume``), what a resumed study there still costs (:func:`items_left`).

    Raises:
        ConfigError: ``workers`` is not 1 to :data:`MAX_WORKERS` (as :func:`run_study` refuses it).
        PitfleetError: ``root`` is not a study of this protocol.
    """
    _check_workers(workers)
    left = items_left(plan, root) if root is not None else None
    b = plan.budget
    budget = " and ".join(x for x in (f"{plan.minutes:g} min" if plan.minutes else "",
                                      f"{plan.steps:,} steps" if plan.steps else "") if x)
    lines = [f"budget {b.name}: {len(plan.cells)} cells, {len(plan.runs)} runs of {budget} each; "
             f"heuristics {', '.join(plan.heuristics)}"]
    items = plan.estimate()
    if left is not None:
        for item in items:
            item["est_s"] = left[item["item"]]
    for item in items:
        done = "  done" if left is not None and item["est_s"] == 0 else ""
        lines.append(f"  {item['item']:<40} {item['shifts']:>6} shifts  ~{item['est_s'] / 60:7.1f} min{done}")
    total = sum(i["est_s"] for i in items)
    # as run_study runs them: each cell's heuristics on every worker, then the runs
    heuristics = [i["est_s"] for i in items[:len(plan.cells)]]
    wall = sum(heuristics) / workers + makespan([i["est_s"] for i in items[len(plan.cells):]], workers)
    what = "left " if left is not None else ""
    lines.append(f"total {what}~{total / 3600:.2f} core-hours, ~{wall / 3600:.2f} h of wall time at "
                 f"--workers {workers} (rough: see EST_* in pitfleet.experiments.learning)")
    return "\n".join(lines)


def makespan(costs: Sequence[float], workers: int) -> float:
    """Wall time of items run in this order on ``workers`` processes, each item starting on the first one free
    (as :func:`run_study` hands them out): never less than the longest item, nor than the total over the
    workers.

    Raises:
        ConfigError: ``workers`` is not 1 to :data:`MAX_WORKERS`.
    """
    _check_workers(workers)
    free = [0.0] * workers
    for cost in costs:
        i = free.index(min(free))
        free[i] += cost
    return max(free)


__all__ = [
    "BUDGETS",
    "CELL_HEADER",
    "QUALITY_HEADER",
    "RECIPES",
    "Budget",
    "Cell",
    "CellReport",
    "LearnerRow",
    "QualityTime",
    "Recipe",
    "StudyPlan",
    "StudyReport",
    "StudyRun",
    "cell_heading",
    "cell_report",
    "cell_table",
    "check_study",
    "describe_plan",
    "item_name",
    "load_recipes",
    "makespan",
    "plan_study",
    "prepare_study",
    "protocol_line",
    "quality_caption",
    "quality_table",
    "report_from_rows",
    "report_markdown",
    "run_item",
    "run_job",
    "run_study",
    "study_cell",
    "study_items",
    "study_report",
]
