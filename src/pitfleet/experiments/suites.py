"""The suites of ``pitfleet reproduce``: each a grid of cells, each cell one JSON row.

A **cell** is one unit of work with JSON-ready parameters: a shift of one dispatcher (``dispatchers``,
``robustness``, ``fleet``), one training run trained in stages to a few lengths and evaluated at each
(``training``, ``gmm``), one resource measurement (``scaling``), or one item of the learning study of
:mod:`pitfleet.experiments.learning` (``learning``: a cell's heuristics or one training run, run by
:func:`~pitfleet.experiments.learning.run_item` into ``OUT/learning/`` at the budget's ``learning_study``,
the row holding that item's study rows). A **budget** (:data:`BUDGETS`) sets how
big every grid is. :func:`suite_cells` expands a suite's grid; :func:`execute_cell` runs one cell (in whatever
process a backend chose) and returns its result, which :mod:`pitfleet.experiments.reproduce` writes as a row.

Everything here reuses the experiment code of :mod:`pitfleet.experiments.evaluate` (a shift and its KPIs),
:func:`pitfleet.learn.train` (a resumable run folder) and :mod:`pitfleet.learn.gmm_report` (component phases).

Task completion (the paper's Table 1 does not define it): ``task_completion`` is the share of the LP upper
bound's tons that a shift delivered, ``tons_delivered / upper_bound_tons`` (``pitfleet.dispatch.upper_bound_tons``,
the mine's throughput bound with unlimited trucks' coordination), a number in 0..1 (the ``% of bound`` of
``pitfleet evaluate`` divided by 100).
"""

from __future__ import annotations

import itertools
import math
import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pitfleet.errors import ConfigError

SUITES = ("dispatchers", "training", "scaling", "gmm", "robustness", "fleet", "learning")
"""every suite, in the order they run and the report shows them"""
COMPARISON_SUITES = ("dispatchers", "robustness", "fleet")
"""the suites ``--mine FILE`` runs on the user's mines instead of the presets"""
STUDY_FOLDER = "learning"
"""the learning suite's study folder inside a reproduction's folder (``OUT/learning/``: what
``scripts/learning_study.py report`` reads too)"""
LEARNED_ALGOS = ("qmix", "qmix_gmm", "vdn", "dqn")
"""the learners of the training suite (the paper's QMIX, GMM-QMIX, VDN and DQN)"""
SCALING_ALGOS = ("qmix", "qmix_gmm")

# Costs for --list and the ETA of pitfleet reproduce (seconds of one worker): fitted to the per-cell ``wall_s`` of
# the committed small run, docs/results/data/reproduce-small/ (revision 6230243, 2 workers on the loaded 2-core
# development machine; the dispatchers', fleet and scaling constants refitted to its rerun at bee71a5, 2026-12-24,
# on a quieter machine); tests/experiments/test_reproduce_costs.py holds each suite's estimate to that run. Its rows
# record each cell's wall seconds, and a training row its curve of wall seconds per step, which separate training
# from the evaluation shifts; they do not separate a training run's start-up from its later work, nor a shift's
# set-up from its simulation, so those splits come from a tiny run and are rougher. Cells of kinds that run has
# no rows of (final checkpoints) keep older, unchecked constants; rollout's is measured separately (below).
EST_SHIFT_OVERHEAD_S = 0.01
"""a dispatcher shift's own set-up (the mine, the LP bound); the small run's shifts fit about 0 on top of their
truck-hours"""
EST_FLEET_SET_S = 0.01
"""a shift whose cell sets the fleet size (the fleet suite, the small budgets): the resized mine's set-up (refitted
to the committed small run of 2026-12-24, whose 120 fleet shifts took 10.8 s in all)"""
EST_HEURISTIC_S_PER_TRUCK_HOUR = 0.001
"""a heuristic dispatcher's shift, per truck per shift-hour (refitted to the committed small run of 2026-12-24:
its 972 dispatcher shifts took 82 s, half of what the earlier, busier run's 0.0019 gave)"""
EST_FAULT_COST_PER_SCALE = 0.5
"""a robustness shift with faults ``scale`` times as frequent costs ``1 + 0.5 * (scale - 1)`` fault-free shifts"""
EST_LEARNED_S_PER_TRUCK_HOUR = 0.015
"""a trained policy's shift, per truck per shift-hour (the training rows' wall seconds less their training)"""
EST_TRAIN_STEPS_PER_S = 135.0
"""env steps per second of a training run (the small run's training curves: about 10,700 steps in 73-95 s)"""
EST_GMM_STUDY_STEPS_PER_S = 80.0
"""env steps per second of the K study's GMM-QMIX runs (the small run's gmm curves: 65-93 steps/s, slower than the
training suite's GMM-QMIX at the same settings; not explained, only measured)"""
EST_TRAIN_START_S = 15.0
"""a training cell's own start and finish (environments, the prior's and the gate's choice, checkpoints): the tiny
run's training cells, whose few steps cost little, took 16-20 s"""
EST_SCALE_START_S = 5.0
"""a scaling cell's start (the tiny budget's scaling cells of 40 steps took 4.4-5.5 s)"""
EST_SCALE_MS_PER_STEP = 8.0
EST_SCALE_MS_PER_STEP_PER_TRUCK = 1.1
"""a scaling cell's training step: ``8 + 1.1 * trucks`` ms (the committed small run of 2026-12-24: 10-14 s at 5
trucks, 45 s at 50, 108-168 s at 100, for about 1,000-1,500 steps)"""
EST_ROLLOUT_S_PER_TRUCK_HOUR = 0.16
"""the rollout dispatcher (10:2:2): 60 shifts of 8 hours at 10 trucks took 6 min 20 s at 2 workers on 2026-12-24
(`pitfleet evaluate --policy rollout --workers 2`), 12.7 s a shift; the learning study's estimate uses it too"""
EST_ROLLOUT_AUCTION_S_PER_TRUCK_HOUR = 0.15
"""the rollout_auction dispatcher (10:2:2 over auction): difficult-16's selection grid, 60 shifts of 8 hours at 16
trucks, took 9 min at 2 workers on 2026-12-24 (`pitfleet evaluate --policy rollout_auction --workers 2`; rows in
docs/results/data/rollout-auction-select-difficult16-2026-12-24.jsonl), 18 s a shift"""
EST_CELL_OVERHEAD_S = 0.5
"""a learning-study cell's own start on top of the study's estimate"""
EST_FINAL_CELL_S = 4.5
"""a final-checkpoint evaluation's own start (load the checkpoint, build its environment): its 1-hour, 2-truck
tiny cells took 4.8-5.8 s each for 4 shifts (2 workers on the loaded 2 cores)"""

_TINY_NETS: dict[str, Any] = {"n_envs": 1, "buffer_mb": 4.0, "batch_size": 2, "window": 8, "burn_in": 2,
                              "updates_per_round": 1, "hidden": 8, "site_head_width": 8, "mixer_embed": 8,
                              "hypernet_embed": 8, "eval_every": 10**9, "gmm_fit_after": 20, "gmm_samples": 200,
                              "gmm_refit_every": 0}
"""the tiny and smoke budgets' networks: small enough that a run of a few hundred steps takes a second or two,
with the GMM fitted after 20 truck observations so GMM-QMIX really uses its mixture"""
_SMALL_NETS: dict[str, Any] = {"n_envs": 4, "buffer_mb": 64.0, "eval_every": 10**9, "gmm_fit_after": 2000,
                               "gmm_refit_every": 0}


@dataclass(frozen=True)
class Budget:
    """How big every suite's grid is.

    Attributes:
        name: ``tiny``, ``smoke``, ``small`` or ``full``.
        about: one line for ``--list``.
        hours: shift length of every evaluation shift.
        difficulties: the presets of the comparison suites.
        test_sets: preset test sets of the dispatchers suite.
        seeds: shift seeds of the comparison suites.
        trucks: fleet size of the comparison suites (None: each mine's own).
        rollout: whether the slow ``rollout`` dispatcher is among the dispatchers.
        train_cells: ``(difficulty, trucks)`` of the training suite.
        train_seeds: training seeds per learner.
        train_lengths: env steps at which each run is evaluated (it trains to the last).
        train_hours: shift length of a training episode.
        train_eval_sets, train_eval_seeds: the grid each checkpoint (and each dispatcher, as its level) runs on.
            Each learner's final checkpoint also runs on the dispatchers suite's ``test_sets`` x ``seeds``
            (``final_algos``, ``final_sets``), the shifts of the dispatchers' rows (common random numbers).
        overrides: LearnConfig settings of every run.
        scaling_difficulties, scaling_trucks, scaling_steps, scaling_decisions: the scaling suite.
        gmm_cell, gmm_ks, gmm_seeds, gmm_steps: the K study.
        robust_policies, robust_scales, robust_sets: the robustness suite (fault rates times each scale).
        fleet_policies, fleet_sizes, fleet_difficulty: the fleet-size sweep.
    """

    name: str
    about: str
    hours: float
    difficulties: tuple[str, ...]
    test_sets: tuple[int, ...]
    seeds: tuple[int, ...]
    trucks: int | None
    rollout: bool
    train_cells: tuple[tuple[str, int], ...]
    train_seeds: tuple[int, ...]
    train_lengths: tuple[int, ...]
    train_hours: float
    train_eval_sets: tuple[int, ...]
    train_eval_seeds: tuple[int, ...]
    overrides: Mapping[str, Any]
    scaling_difficulties: tuple[str, ...]
    scaling_trucks: tuple[int, ...]
    scaling_steps: int
    scaling_decisions: int
    gmm_cell: tuple[str, int]
    gmm_ks: tuple[int, ...]
    gmm_seeds: tuple[int, ...]
    gmm_steps: int
    robust_policies: tuple[str, ...]
    robust_scales: tuple[float, ...]
    robust_sets: tuple[int, ...]
    fleet_policies: tuple[str, ...]
    fleet_sizes: tuple[int, ...]
    fleet_difficulty: str
    claimed: str = ""
    """the wall time the budget is meant to stay under, as ``--list`` states it"""
    train_sets: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    """the test sets training episodes are drawn from"""
    learning_study: str = "tiny"
    """the budget of :data:`pitfleet.experiments.learning.BUDGETS` the ``learning`` suite runs"""
    overrides_extra: Mapping[str, Any] = field(default_factory=dict)
    final_algos: tuple[str, ...] = LEARNED_ALGOS
    """the learners whose final checkpoints the training suite evaluates on the dispatchers suite's test sets and
    shift seeds (the paper's Fig. 8)"""
    final_sets: tuple[int, ...] = ()
    """those test sets (empty: the dispatchers suite's ``test_sets``)"""


_ALL = ("simple", "moderate", "difficult")
_FEW = ("greedy", "sptf", "shortest_queue", "auction", "adaptive_routing")
BUDGETS: dict[str, Budget] = {b.name: b for b in (
    Budget("tiny", "what the tests run: 1-hour shifts, 2 trucks, a few hundred training steps", hours=1.0,
           difficulties=_ALL, test_sets=(1, 7), seeds=(0, 1), trucks=2, rollout=False,
           train_cells=(("simple", 2),), train_seeds=(0,), train_lengths=(60, 120), train_hours=0.5,
           train_eval_sets=(7,), train_eval_seeds=(0, 1), overrides=_TINY_NETS,
           scaling_difficulties=("simple",), scaling_trucks=(2, 5), scaling_steps=40, scaling_decisions=100,
           gmm_cell=("simple", 2), gmm_ks=(3, 4, 5), gmm_seeds=(0,), gmm_steps=80,
           robust_policies=("greedy", "sptf"), robust_scales=(1.0, 4.0), robust_sets=(1,),
           fleet_policies=("greedy", "sptf"), fleet_sizes=(1, 2, 4), fleet_difficulty="simple",
           claimed="under 60 s", train_sets=(1,), learning_study="tiny", final_algos=("qmix", "qmix_gmm")),
    Budget("smoke", "make demo: 2-hour shifts, 5 trucks, all 12 test sets, 2 seeds; 2 training seeds of 400 steps",
           hours=2.0, difficulties=_ALL, test_sets=tuple(range(1, 13)), seeds=(0, 1), trucks=5, rollout=False,
           train_cells=(("simple", 5),), train_seeds=(0, 1), train_lengths=(150, 400), train_hours=1.0,
           train_eval_sets=(7,), train_eval_seeds=(0, 1), overrides=_TINY_NETS,
           scaling_difficulties=("simple",), scaling_trucks=(5, 10, 20), scaling_steps=100, scaling_decisions=300,
           gmm_cell=("simple", 5), gmm_ks=(3, 4, 5), gmm_seeds=(0,), gmm_steps=200,
           robust_policies=("greedy", "sptf", "auction"), robust_scales=(1.0, 4.0), robust_sets=(1,),
           fleet_policies=("greedy", "sptf", "auction"), fleet_sizes=(2, 4, 8, 12, 16), fleet_difficulty="moderate",
           claimed="under 5 minutes on 2 cores", learning_study="smoke", final_algos=("qmix", "qmix_gmm")),
    Budget("small", "8-hour shifts, each mine's fleet, 12 test sets x 3 seeds; 2 training seeds to 10,000 steps",
           hours=8.0, difficulties=_ALL, test_sets=tuple(range(1, 13)), seeds=(0, 1, 2), trucks=None,
           rollout=False, train_cells=(("moderate", 10),), train_seeds=(0, 1), train_lengths=(2000, 5000, 10_000),
           train_hours=2.0, train_eval_sets=(7, 8, 9), train_eval_seeds=(0, 1), overrides=_SMALL_NETS,
           scaling_difficulties=("moderate",), scaling_trucks=(5, 10, 20, 50, 100), scaling_steps=1000,
           scaling_decisions=1000, gmm_cell=("moderate", 10), gmm_ks=(3, 4, 5), gmm_seeds=(0, 1), gmm_steps=5000,
           robust_policies=_FEW, robust_scales=(1.0, 2.0, 4.0), robust_sets=(7, 8, 9),
           fleet_policies=_FEW, fleet_sizes=(4, 6, 8, 10, 12, 16, 20, 24), fleet_difficulty="moderate",
           claimed="under 1 hour on 2 cores", learning_study="small"),
    Budget("full", "the publication setting: 8-hour shifts, 12 test sets x 10 seeds, every dispatcher with "
           "rollout, 3 difficulties x 5 training seeds to 100,000 steps", hours=8.0, difficulties=_ALL,
           test_sets=tuple(range(1, 13)), seeds=tuple(range(10)), trucks=None, rollout=True,
           train_cells=(("simple", 6), ("moderate", 10), ("difficult", 16)), train_seeds=(0, 1, 2, 3, 4),
           train_lengths=(10_000, 30_000, 100_000), train_hours=2.0, train_eval_sets=tuple(range(7, 13)),
           train_eval_seeds=tuple(range(10)), overrides={"gmm_fit_after": 20_000},
           scaling_difficulties=_ALL, scaling_trucks=(5, 10, 20, 50, 100), scaling_steps=3000,
           scaling_decisions=2000, gmm_cell=("moderate", 10), gmm_ks=(3, 4, 5), gmm_seeds=(0, 1, 2),
           gmm_steps=50_000, robust_policies=_FEW, robust_scales=(1.0, 2.0, 4.0), robust_sets=tuple(range(7, 13)),
           fleet_policies=_FEW, fleet_sizes=(4, 6, 8, 10, 12, 16, 20, 24, 32), fleet_difficulty="difficult",
           claimed="days of one core (the total below)", learning_study="full"),
)}
"""the budgets; ``pitfleet reproduce --list`` prints each suite's cells and estimated cost at each"""

FAULT_DEFAULTS = {"truck_mtbf_h": 60.0, "truck_mttr_h": 1.0, "shovel_mtbf_h": 80.0, "shovel_mttr_h": 1.0,
                  "closure_rate_per_h": 0.1, "closure_duration_min": 30.0}
"""the fault rates of a scenario mine whose own mine has none (the moderate preset's; closures as a tenth of the
difficult preset's... per hour): the robustness suite scales these, or the mine's own where it has them"""


@dataclass(frozen=True)
class Cell:
    """One unit of work of a suite.

    Attributes:
        suite: the suite's name.
        name: unique within the suite, e.g. ``greedy/simple/7/0``; the rows' key.
        params: JSON-ready parameters (what :func:`execute_cell` reads).
        est_s: rough cost in seconds of one core.
    """

    suite: str
    name: str
    params: dict[str, Any]
    est_s: float
    after: tuple[str, ...] = ()
    """cells of the same suite this one reads the work of (a final-checkpoint evaluation its training run): a
    backend starts it once those have finished in the same run (or were kept from before)"""

    def to_dict(self) -> dict[str, Any]:
        """The cell as plain data (what goes to a worker)."""
        return {"suite": self.suite, "name": self.name, "params": self.params, "est_s": self.est_s,
                "after": list(self.after)}


def dispatchers(budget: Budget) -> list[str]:
    """The dispatchers of the comparison suites at a budget: every dispatcher, the rollouts only if it allows."""
    from pitfleet.dispatch import LOOKAHEAD_DISPATCHERS, dispatcher_names

    return [n for n in dispatcher_names() if budget.rollout or n not in LOOKAHEAD_DISPATCHERS]


def dispatcher_s_per_truck_hour(policy: str) -> float:
    """The estimated seconds of one core a dispatcher's shift takes per truck per shift-hour (see the EST_ figures)."""
    return {"rollout": EST_ROLLOUT_S_PER_TRUCK_HOUR,
            "rollout_auction": EST_ROLLOUT_AUCTION_S_PER_TRUCK_HOUR}.get(policy, EST_HEURISTIC_S_PER_TRUCK_HOUR)


def _shift_cost(policy: str, trucks: int, hours: float, fault_scale: float = 1.0, resized: bool = False) -> float:
    """A dispatcher shift: its set-up (more when the cell sets the fleet size), its truck-hours (more with faults)."""
    per = dispatcher_s_per_truck_hour(policy)
    faults = 1.0 + EST_FAULT_COST_PER_SCALE * max(0.0, fault_scale - 1.0)
    return EST_SHIFT_OVERHEAD_S + (EST_FLEET_SET_S if resized else 0.0) + per * trucks * hours * faults


def _fleet(spec: str, trucks: int | None) -> int:
    if trucks:
        return trucks
    from pitfleet.mine import resolve_mine

    return int(resolve_mine(spec, 1 if spec in ("simple", "moderate", "difficult") else None).n_trucks)


def mine_labels(specs: Sequence[str]) -> dict[str, str]:
    """A short name for each mine that tells them apart: a preset's own name, a file's shortest path suffix that
    no other file shares (``own.toml``, or ``a/own.toml`` and ``b/own.toml``), never with a leading ``/``.

    Two files whose whole paths (less the root) are equal get the same label; :func:`~pitfleet.experiments.\
reproduce.plan` refuses that.
    """
    parts = {s: tuple(p for p in Path(s).parts if p not in ("/", "\\")) or (s,) for s in specs}
    labels: dict[str, str] = {}
    for spec, mine in parts.items():
        others = [o for other, o in parts.items() if other != spec]
        k = 1
        while k < len(mine) and any(o[-k:] == mine[-k:] for o in others):
            k += 1
        labels[spec] = "/".join(mine[-k:])
    return labels


def suite_cells(suite: str, budget: Budget, mines: Sequence[str] | None = None) -> list[Cell]:
    """Every cell of a suite at a budget, in the order they run.

    Args:
        suite: one of :data:`SUITES`.
        budget: the budget.
        mines: mine files (or presets) the comparison suites run on instead of the budget's presets.

    Raises:
        ConfigError: an unknown suite.
    """
    label = mine_labels(list(mines or ()))
    if suite not in SUITES:
        raise ConfigError(f"--suites: unknown suite {suite!r}; use some of {', '.join(SUITES)}")
    b = budget
    cells: list[Cell] = []
    if suite == "dispatchers":
        for spec in mines or b.difficulties:
            sets: list[int | None] = list(b.test_sets) if not mines else [None]
            trucks = _fleet(spec, b.trucks)
            for test_set in sets:
                for seed in b.seeds:
                    for policy in dispatchers(b):
                        cells.append(Cell(suite, f"{policy}/{label.get(spec, spec)}/{test_set}/{seed}",
                                          {"kind": "shift", "policy": policy, "mine": spec, "test_set": test_set,
                                           "seed": seed, "hours": b.hours, "trucks": b.trucks},
                                          _shift_cost(policy, trucks, b.hours, resized=b.trucks is not None)))
    elif suite == "training":
        for difficulty, trucks in b.train_cells:
            where = f"{difficulty}-{trucks}"
            for policy in dispatchers(b):  # each dispatcher's level on the checkpoints' grid
                cost = sum(_shift_cost(policy, trucks, b.hours, resized=True)
                           for _ in b.train_eval_sets for _ in b.train_eval_seeds)
                cells.append(Cell(suite, f"level/{policy}/{where}", {"kind": "level", "policy": policy,
                                                                       "difficulty": difficulty, "trucks": trucks},
                                  cost))
            for algo in LEARNED_ALGOS:
                for seed in b.train_seeds:
                    cells.append(Cell(suite, f"{algo}/{where}/seed{seed}",
                                      {"kind": "train", "algo": algo, "difficulty": difficulty, "trucks": trucks,
                                       "seed": seed, "lengths": list(b.train_lengths), "settings": {}},
                                      _train_cost(b, trucks, b.train_lengths)))
        for algo in b.final_algos:  # each learner's final checkpoint on the dispatchers suite's test-set grid
            for seed in b.train_seeds:
                run = f"{algo}/{where}/seed{seed}"
                sets = list(b.final_sets or b.test_sets)
                cells.append(Cell(suite, f"final/{run}",
                                  {"kind": "final", "algo": algo, "difficulty": difficulty, "trucks": trucks,
                                   "seed": seed, "length": b.train_lengths[-1], "run": run, "test_sets": sets,
                                   "seeds": list(b.seeds), "hours": b.hours},
                                  EST_FINAL_CELL_S + len(sets) * len(b.seeds) * EST_LEARNED_S_PER_TRUCK_HOUR
                                  * trucks * b.hours, after=(run,)))
    elif suite == "scaling":
        for difficulty in b.scaling_difficulties:
            for trucks in b.scaling_trucks:
                for algo in SCALING_ALGOS:
                    cells.append(Cell(suite, f"{algo}/{difficulty}/{trucks}",
                                      {"kind": "scale", "algo": algo, "difficulty": difficulty, "trucks": trucks,
                                       "steps": b.scaling_steps, "decisions": b.scaling_decisions},
                                      EST_SCALE_START_S + b.scaling_steps * (EST_SCALE_MS_PER_STEP
                                                                             + EST_SCALE_MS_PER_STEP_PER_TRUCK
                                                                             * trucks) / 1000
                                      + b.scaling_decisions * 0.001 * max(1.0, trucks / 10)))
    elif suite == "gmm":
        difficulty, trucks = b.gmm_cell
        for k in b.gmm_ks:
            for seed in b.gmm_seeds:
                cells.append(Cell(suite, f"k{k}/{difficulty}-{trucks}/seed{seed}",
                                  {"kind": "train", "algo": "qmix_gmm", "difficulty": difficulty, "trucks": trucks,
                                   "seed": seed, "lengths": [b.gmm_steps], "settings": {"gmm_k": k},
                                   "phases": True},
                                  _train_cost(b, trucks, (b.gmm_steps,), EST_GMM_STUDY_STEPS_PER_S, phases=True)))
    elif suite == "robustness":
        for spec in mines or b.difficulties:
            sets = list(b.robust_sets) if not mines else [None]
            trucks = _fleet(spec, b.trucks)
            for scale in b.robust_scales:
                for test_set in sets:
                    for seed in b.seeds:
                        for policy in b.robust_policies:
                            cells.append(Cell(suite, f"{policy}/{label.get(spec, spec)}/x{scale:g}/{test_set}/{seed}",
                                              {"kind": "shift", "policy": policy, "mine": spec,
                                               "test_set": test_set, "seed": seed, "hours": b.hours,
                                               "trucks": b.trucks, "fault_scale": scale},
                                              _shift_cost(policy, trucks, b.hours, scale,
                                                          resized=b.trucks is not None)))
    elif suite == "learning":
        cells = _study_cells(b)
    else:  # fleet
        for spec in mines or (b.fleet_difficulty,):
            test_set = None if mines else b.robust_sets[0]
            for trucks in b.fleet_sizes:
                for seed in b.seeds:
                    for policy in b.fleet_policies:
                        cells.append(Cell(suite, f"{policy}/{label.get(spec, spec)}/{trucks}/{seed}",
                                          {"kind": "shift", "policy": policy, "mine": spec, "test_set": test_set,
                                           "seed": seed, "hours": b.hours, "trucks": trucks},
                                          _shift_cost(policy, trucks, b.hours, resized=True)))
    for cell in cells:
        cell.params["budget"] = b.name
    return cells


def _study_cells(b: Budget) -> list[Cell]:
    """The learning study of :mod:`pitfleet.experiments.learning` at the budget's ``learning_study``: one cell per
    item (each difficulty-trucks cell's heuristics, each training run), costed by the study's own estimate."""
    from pitfleet.experiments.learning import StudyRun, item_name, plan_study, study_items

    study = plan_study(b.learning_study)
    cells = []
    for item, cost in zip(study_items(study), study.estimate(), strict=True):
        after: tuple[str, ...] = ()
        if isinstance(item, StudyRun):
            params = {"kind": "study", "study": study.budget.name, "item": "run", "cell": item.cell.name,
                      "recipe": item.recipe, "seed": item.seed}
            # the run's prior selection reads its cell's selection rows (without them it simulates every
            # candidate itself)
            after = (item_name(item.cell),)
        else:
            params = {"kind": "study", "study": study.budget.name, "item": "heuristics", "cell": item.name}
        cells.append(Cell("learning", item_name(item), params, EST_CELL_OVERHEAD_S + float(cost["est_s"]),
                          after=after))
    return cells


def _train_cost(b: Budget, trucks: int, lengths: Sequence[int], steps_per_s: float = EST_TRAIN_STEPS_PER_S,
                phases: bool = False) -> float:
    """A training cell: its start, its steps, its checkpoints' evaluation shifts (and the K study's two phase
    shifts)."""
    shifts = len(b.train_eval_sets) * len(b.train_eval_seeds) * len(lengths) + (2 if phases else 0)
    return (EST_TRAIN_START_S + max(lengths) / steps_per_s
            + shifts * EST_LEARNED_S_PER_TRUCK_HOUR * trucks * b.hours)


# -- running one cell ------------------------------------------------------------------------------------------


def execute_cell(cell: Mapping[str, Any], out: str) -> dict[str, Any]:
    """Run one cell (a :meth:`Cell.to_dict`); its result fields (JSON-ready), without the row's bookkeeping.

    Args:
        cell: the cell.
        out: the reproduction's folder (training cells keep their run folders under ``out/runs/``).

    Raises:
        Exception: whatever the cell's work raised; the runner records it as the cell's error.
    """
    params = cell["params"]
    budget = BUDGETS[params["budget"]]
    kind = params["kind"]
    if kind == "shift":
        return _shift(params)
    if kind == "level":
        return _level(params, budget)
    import torch

    torch.set_num_threads(1)
    if kind == "train":
        return _train_cell(cell, params, budget, Path(out))
    if kind == "final":
        return _final(cell, params, Path(out))
    if kind == "study":
        from pitfleet.experiments.learning import study_cell

        return study_cell(params, Path(out) / STUDY_FOLDER)
    if kind == "scale":
        return _scale(params, budget)
    raise ValueError(f"cell {cell['name']}: unknown kind {kind!r}")


def task_completion(row: Mapping[str, Any]) -> float | None:
    """The share of the LP upper bound's tons a shift delivered (see the module docstring); None without a bound."""
    bound = row.get("upper_bound_tons")
    return float(row["tons_delivered"]) / float(bound) if bound else None


def scaled_events(events: Any, scale: float, capped: list[str] | None = None) -> Any:
    """A mine's random events with every fault ``scale`` times as frequent (mean times between faults divided,
    closure rate multiplied); a mine without a kind of fault gets :data:`FAULT_DEFAULTS`' when ``scale`` > 1.

    A scaled value past the mine limits (:data:`pitfleet.mine.limits.RANGES`: ``events.*_mtbf_h`` >= 1 h,
    ``events.closure_rate_per_h`` <= 10 per hour, and :data:`~pitfleet.mine.limits.MAX_CONCURRENT_CLOSURES`
    roads closed at once on average) is held at the limit, and ``capped`` (when given) receives one
    ``name: wanted -> used`` note for each, so the row and the report say the scale was not reached.
    """
    from pitfleet.mine.limits import MAX_CONCURRENT_CLOSURES, RANGES

    if scale == 1.0:
        return events
    notes = capped if capped is not None else []
    values = {}
    for name in ("truck", "shovel"):
        mtbf, mttr = getattr(events, f"{name}_mtbf_h"), getattr(events, f"{name}_mttr_h")
        if mtbf <= 0:
            mtbf, mttr = FAULT_DEFAULTS[f"{name}_mtbf_h"], FAULT_DEFAULTS[f"{name}_mttr_h"]
        low = RANGES[f"events.{name}_mtbf_h"].low
        wanted = mtbf / scale
        if wanted < low:
            notes.append(f"events.{name}_mtbf_h: {wanted:g} -> {low:g}")
        values[f"{name}_mtbf_h"], values[f"{name}_mttr_h"] = max(wanted, low), mttr
    rate, length = events.closure_rate_per_h, events.closure_duration_min
    if rate <= 0:
        rate, length = FAULT_DEFAULTS["closure_rate_per_h"], FAULT_DEFAULTS["closure_duration_min"]
    high = min(RANGES["events.closure_rate_per_h"].high, MAX_CONCURRENT_CLOSURES * 60.0 / length)
    wanted = rate * scale
    if wanted > high:
        notes.append(f"events.closure_rate_per_h: {wanted:g} -> {high:g}")
    values["closure_rate_per_h"], values["closure_duration_min"] = min(wanted, high), length
    return replace(events, **values)


def _shift(params: Mapping[str, Any]) -> dict[str, Any]:
    from pitfleet.experiments.evaluate import EvalTask, run_task

    scale = float(params.get("fault_scale", 1.0))
    task = EvalTask(params["policy"], params["mine"], params["test_set"], params["seed"], params["hours"],
                    params["trucks"])
    row = run_task(task) if scale == 1.0 else _faulty_shift(task, scale)
    row["task_completion"] = task_completion(row)
    return {"kpis": row}


def _faulty_shift(task: Any, scale: float) -> dict[str, Any]:
    import numpy as np

    from pitfleet.dispatch import upper_bound_tons
    from pitfleet.experiments.policies import resolve_policy
    from pitfleet.mine import resolve_mine
    from pitfleet.mine.routing import Router

    mine = resolve_mine(task.mine, task.test_set)
    if task.trucks is not None:
        mine = mine.with_fleet_size(task.trucks)
    capped: list[str] = []
    mine = replace(mine, events=scaled_events(mine.events, scale, capped))
    router = Router(mine)
    result = resolve_policy(task.policy).run(mine, task.hours, task.seed, router)
    bound = upper_bound_tons(mine, 1.0, router) * task.hours
    row: dict[str, Any] = {"policy": task.policy, "mine": task.mine, "mine_name": mine.name,
                           "test_set": task.test_set, "seed": task.seed, "hours": task.hours,
                           "trucks": result.trucks, **result.row_values()}
    util = list(result.shovel_utilisation.values())
    row["shovel_utilisation"] = float(np.mean(util)) if util else None
    row["upper_bound_tons"] = bound
    row["pct_of_upper_bound"] = 100.0 * result.tons_delivered / bound if bound > 0 else None
    row["fault_capped"] = capped  # the scaled fault rates held at the mine limits (empty: the scale was reached)
    return row


def _level(params: Mapping[str, Any], b: Budget) -> dict[str, Any]:
    shifts = []
    for test_set in b.train_eval_sets:
        for seed in b.train_eval_seeds:
            shifts.append(_shift({"policy": params["policy"], "mine": params["difficulty"], "test_set": test_set,
                                  "seed": seed, "hours": b.hours, "trucks": params["trucks"]})["kpis"])
    return {"shifts": shifts}


def learn_config(params: Mapping[str, Any], b: Budget, steps: int) -> Any:
    """The LearnConfig of a training cell trained to ``steps`` (budget overrides, the cell's settings)."""
    from pitfleet.learn.config import config_from_dict

    values = {**dict(b.overrides), **dict(b.overrides_extra), "algo": params["algo"], "hours": b.train_hours,
              **dict(params.get("settings", {})), "seed": params["seed"], "steps": steps,
              # the run's own evaluation only picks best.pt, which the suite does not use: one shift
              "eval_test_sets": list(b.train_eval_sets[:1]), "eval_seeds": list(b.train_eval_seeds[:1]),
              "eval_hours": b.hours, "threads": 1, "device": "cpu"}
    cfg = config_from_dict(values, source=f"reproduce budget {b.name}")
    if "prior_candidates" not in values:
        # The training suite's learners start from the heuristics that decide in microseconds: a lookahead prior
        # (the default recipe's choice on moderate and difficult) makes every training step and every decision
        # of the final checkpoints' 8-hour shifts cost a lookahead, hours per run at the full budget. The
        # learning suite's study is where the default recipe, lookaheads included, is measured.
        from dataclasses import replace

        from pitfleet.dispatch import LOOKAHEAD_DISPATCHERS

        cfg = replace(cfg, prior_candidates=tuple(n for n in cfg.prior_candidates if n not in LOOKAHEAD_DISPATCHERS))
    return cfg


def _train_cell(cell: Mapping[str, Any], params: Mapping[str, Any], b: Budget, out: Path) -> dict[str, Any]:
    from dataclasses import asdict

    from pitfleet.dispatch import make_dispatcher
    from pitfleet.experiments.evaluate import EvalTask, _shift_row
    from pitfleet.experiments.gmm_sweep import run_finished
    from pitfleet.experiments.policies import resolve_policy
    from pitfleet.experiments.training import training_mines
    from pitfleet.learn import LearnedPolicy, train
    from pitfleet.learn.plot import read_metrics
    from pitfleet.learn.run_dir import holds_run

    difficulty, trucks = params["difficulty"], params["trucks"]
    run_dir = run_folder(out, cell["suite"], cell["name"])
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    train_sets: list[int | None] = list(b.train_sets)
    mines, eval_mines = training_mines(difficulty, train_sets, list(b.train_eval_sets), trucks)
    evaluations = []
    cfg = None
    start = time.perf_counter()
    for length in params["lengths"]:
        cfg = learn_config(params, b, length)
        keep = run_dir / "checkpoints" / f"at-{length}.pt"
        if not keep.is_file():
            if not run_finished(run_dir, cfg):
                again = (run_dir / "checkpoints" / "last.pt").is_file()
                train(cfg, mines, run_dir, train_sets=train_sets, eval_mines=eval_mines, resume=again,
                      force=not again and holds_run(run_dir), progress=False, mine_spec=difficulty,
                      make_dispatcher=make_dispatcher, log=lambda _line: None)
            shutil.copyfile(run_dir / "checkpoints" / "last.pt", keep)
        learned = LearnedPolicy.load(keep)
        label = f"{params['algo']}@{length}"
        policy = resolve_policy(learned, name=label)
        shifts = []
        for test_set in b.train_eval_sets:
            for seed in b.train_eval_seeds:
                row = _shift_row(policy, EvalTask(label, difficulty, test_set, seed, b.hours, trucks))
                row["task_completion"] = task_completion(row)
                shifts.append(row)
        evaluations.append({"length": length, "shifts": shifts})
    metrics = read_metrics(run_dir)
    curves = {name: [[float(s), float(v)] for s, v in metrics.get(name, [])]
              for name in ("episodes", "return", "loss", "eval_tons", "wall_s")}
    result: dict[str, Any] = {"curves": curves, "evaluations": evaluations, "run_dir": str(run_dir.relative_to(out)),
                              "train_wall_s": round(time.perf_counter() - start, 3),
                              "learn_config": _jsonable(asdict(cfg)) if cfg is not None else None}
    if params.get("phases"):
        result["phases"] = _phases(run_dir / "checkpoints" / f"at-{params['lengths'][-1]}.pt", difficulty, trucks,
                                   b)
    return result


def run_folder(out: Path, suite: str, cell: str) -> Path:
    """A training cell's run folder in a reproduction's folder."""
    return out / "runs" / suite / cell.replace("/", "_")


def _final(cell: Mapping[str, Any], params: Mapping[str, Any], out: Path) -> dict[str, Any]:
    """A training run's final checkpoint on the dispatchers suite's test sets and shift seeds."""
    from pitfleet.experiments.evaluate import EvalTask, _shift_row
    from pitfleet.experiments.policies import resolve_policy
    from pitfleet.learn import LearnedPolicy

    length = int(params["length"])
    checkpoint = run_folder(out, cell["suite"], params["run"]) / "checkpoints" / f"at-{length}.pt"
    if not checkpoint.is_file():
        raise FileNotFoundError(f"the checkpoint of training cell {params['run']} at {length} steps is missing "
                                f"({checkpoint.relative_to(out)}): that cell failed or has not run; run pitfleet "
                                "reproduce --resume on this folder")
    label = f"{params['algo']}@{length}"
    policy = resolve_policy(LearnedPolicy.load(checkpoint), name=label)
    shifts = []
    for test_set in params["test_sets"]:
        for seed in params["seeds"]:
            row = _shift_row(policy, EvalTask(label, params["difficulty"], test_set, seed, params["hours"],
                                              params["trucks"]))
            row["task_completion"] = task_completion(row)
            shifts.append(row)
    return {"shifts": shifts}


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def _phases(checkpoint: Path, difficulty: str, trucks: int, b: Budget) -> dict[str, Any]:
    """The K study's component phase labels of a GMM-QMIX checkpoint (as ``pitfleet gmm inspect``)."""
    from pitfleet.experiments.policies import resolve_policy
    from pitfleet.learn import LearnedPolicy
    from pitfleet.learn.checkpoint import load_checkpoint
    from pitfleet.learn.gmm import GMMParams
    from pitfleet.learn.gmm_report import build_report, collect
    from pitfleet.mine import resolve_mine

    data = load_checkpoint(checkpoint)
    state = data.get("gmm")
    if not isinstance(state, dict) or state.get("params") is None:
        return {"fitted": False}
    policy = LearnedPolicy.from_checkpoint(data, str(checkpoint))
    params = GMMParams.from_dict(state["params"])
    mine = resolve_mine(difficulty, b.train_eval_sets[0]).with_fleet_size(trucks)
    env = resolve_policy(policy, str(checkpoint)).make_env(mine, b.hours)
    x_label, phase_label = collect(policy, env, 0)
    x, phase = collect(policy, env, 1)
    report = build_report(policy, params, x_label, phase_label, x, phase)
    summary = report.to_dict()
    return {"fitted": True, "k": summary["k"], "labels": summary["labels"], "weights": summary["weights"],
            "agreement": summary["agreement"], "chance": summary["chance"]}


def _scale(params: Mapping[str, Any], b: Budget) -> dict[str, Any]:
    """Training time per step, fleet-decision latency (mean, p95), CPU and peak memory of one (algo, fleet size)
    (as ``benchmarks/qmix_vs_gmm.py``)."""
    import resource
    import tempfile

    import numpy as np
    import psutil

    from pitfleet.experiments.resources import ResourceSampler
    from pitfleet.experiments.stats import mean_ci
    from pitfleet.learn import LearnedPolicy, train
    from pitfleet.learn.config import config_from_dict
    from pitfleet.learn.plot import read_metrics
    from pitfleet.mine import preset

    difficulty, trucks, steps = params["difficulty"], int(params["trucks"]), int(params["steps"])
    process = psutil.Process()
    values = {**dict(b.overrides), "algo": params["algo"], "steps": steps, "hours": 1.0, "eval_every": 10**9,
              "eval_seeds": [0], "eval_test_sets": [7], "eval_hours": 0.5, "threads": 1, "device": "cpu",
              # what is timed is training: no choice of prior before it, no choice of gate after it
              "prior_candidates": [], "gate_candidates": []}
    if params["algo"] == "qmix_gmm":
        values["gmm_fit_after"] = min(int(values.get("gmm_fit_after", 2000)), 2000)
    cfg = config_from_dict(values, source="reproduce scaling")
    mines: dict[int | None, Any] = {t: preset(difficulty, t).with_fleet_size(trucks) for t in b.train_sets}
    evals: dict[int | None, Any] = {7: preset(difficulty, 7).with_fleet_size(trucks)}
    cpu0 = time.process_time()
    with tempfile.TemporaryDirectory() as tmp:
        with ResourceSampler() as sampler:
            start = time.perf_counter()
            result = train(cfg, mines, Path(tmp) / "run", train_sets=list(b.train_sets), eval_mines=evals,
                           progress=False, log=lambda _line: None)
            train_s = time.perf_counter() - start
            cpu_s = time.process_time() - cpu0
        policy = LearnedPolicy.load(Path(tmp) / "run" / "checkpoints" / "last.pt")
        wall = read_metrics(Path(tmp) / "run").get("wall_s", [])
    # per round: wall seconds per env step (the rounds' own sample, for a CI of the time per step)
    per_step = [1000.0 * (w1 - w0) / (s1 - s0) for (s0, w0), (s1, w1) in itertools.pairwise(wall)
                if s1 > s0]
    env = policy.make_env(evals[7], 1.0)
    env.reset(0)
    obs, masks = env.get_obs_array(), env.get_avail_actions()
    policy.reset(trucks)
    for _ in range(min(50, params["decisions"])):
        policy.act(obs, masks)
    times = np.empty(int(params["decisions"]))
    for i in range(len(times)):
        t = time.perf_counter()
        policy.act(obs, masks)
        times[i] = time.perf_counter() - t
    peak = max(sampler.peak_rss, process.memory_info().rss, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
    mean_ms, mean_half = mean_ci(list(1000.0 * times))
    step_ms, step_half = mean_ci(per_step) if per_step else (1000.0 * train_s / max(1, result.steps), math.nan)
    return {"steps": int(result.steps), "train_s": train_s, "train_ms_per_step": step_ms,
            "train_ms_per_step_ci": step_half, "cpu_pct": 100.0 * cpu_s / train_s if train_s > 0 else None,
            "cpu_pct_sampled": float(np.median(sampler.samples)) if sampler.samples else None,
            "infer_mean_ms": mean_ms, "infer_mean_ms_ci": mean_half,
            "infer_p95_ms": 1000.0 * float(np.percentile(times, 95)), "decisions": len(times),
            "peak_rss_mb": peak / 2**20}


__all__ = ["BUDGETS", "COMPARISON_SUITES", "LEARNED_ALGOS", "SUITES", "Budget", "Cell", "dispatchers",
           "execute_cell", "learn_config", "mine_labels", "run_folder", "scaled_events", "suite_cells",
           "task_completion"]
