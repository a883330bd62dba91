"""``train()``: rollouts, updates, evaluation, logs and checkpoints of one run; resumable exactly."""

from __future__ import annotations

import contextlib
import copy
import csv
import functools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pitfleet.env import MineDispatchEnv, step_bound
from pitfleet.env.spec import SHAPE_FIELDS
from pitfleet.errors import ConfigError, PitfleetError
from pitfleet.learn.buffer import EpisodeBuffer
from pitfleet.learn.checkpoint import CheckpointError, checkpoint_spec, load_checkpoint, save_checkpoint
from pitfleet.learn.config import LearnConfig, dumps_config, saved_config
from pitfleet.learn.learner import Learner
from pitfleet.learn.memory import check_training_memory
from pitfleet.learn.run_dir import METRICS, RUN_FILES, RunFolder, kept_metrics, metrics_header, open_run
from pitfleet.learn.runner import EpisodeResult, Runner
from pitfleet.learn.traces import TraceStore
from pitfleet.mine.files import atomic_write_text
from pitfleet.mine.model import Mine
from pitfleet.mine.routing import Router
from pitfleet.sim.dispatcher import Dispatcher


@dataclass
class TrainResult:
    """What a run did."""

    run_dir: Path
    steps: int
    episodes: int
    updates: int
    best_eval_tons: float
    last_eval_tons: float
    wall_s: float
    losses: list[float] = field(default_factory=list)
    bc_losses: list[float] = field(default_factory=list)


def resolve_device(name: str) -> torch.device:
    """``auto`` is CUDA when present, else CPU; ``cuda`` without a GPU is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device: cuda was asked for but no CUDA device is available; use `device` cpu or auto")
    return torch.device(name)


def epsilon_at(cfg: LearnConfig, step: int) -> float:
    """Linear annealing from eps_start to eps_end over eps_anneal_steps env steps."""
    frac = min(1.0, step / cfg.eps_anneal_steps)
    return cfg.eps_start + frac * (cfg.eps_end - cfg.eps_start)


def train(cfg: LearnConfig, mines: dict[int | None, Mine], run_dir: str | Path, *,
          train_sets: Sequence[int | None], eval_mines: dict[int | None, Mine] | None = None,
          resume: bool = False, force: bool = False, progress: bool = True, mine_spec: str = "",
          stop_after_rounds: int | None = None, teacher: Dispatcher | None = None,
          make_suggester: Callable[[], Dispatcher] | None = None,
          make_teacher: Callable[[], Dispatcher] | None = None,
          make_dispatcher: Callable[[str], Dispatcher] | None = None,
          prior_levels: Mapping[str, float] | None = None,
          trace_dir: str | Path | None = None,
          log: Callable[[str], None] | None = None) -> TrainResult:
    """Train a learner on ``mines`` (test set -> mine, all of one shape), evaluating on ``eval_mines``.

    Args:
        cfg: the run's settings.
        mines: training mines by test set (None for a mine file).
        run_dir: where config.toml, metrics.csv, tb/ and checkpoints/ go.
        train_sets: the test sets to sample training episodes from.
        eval_mines: evaluation mines by test set (default: the training mines).
        resume: continue the run in ``run_dir`` from checkpoints/last.pt, exactly.
        force: start afresh even if ``run_dir`` holds a run (its files are replaced).
        progress: show a rich progress bar.
        mine_spec: what the user named (recorded in checkpoints).
        stop_after_rounds: stop after this many rounds (tests of interruption); None to run to ``cfg.steps``.
        teacher: a dispatcher object for the behaviour-cloning warm start (``cfg.bc_episodes`` > 0); with a
            warm start, exploration stays at ``eps_end`` so the cloned behaviour is what gets refined.
        make_suggester: makes a new dispatcher named ``cfg.suggest`` (one per env), when that is set.
        make_teacher: makes a new dispatcher named ``cfg.prior_teacher`` (one per training env), when that is
            set; the evaluation envs have none.
        make_dispatcher: makes a new dispatcher by name, for ``cfg.prior_candidates`` (the prior is chosen
            among them before training, :func:`select_prior`); None keeps ``cfg.prior``.
        prior_levels: the candidates' mean tons on the evaluation grid when the caller has them already
            (a study's heuristic rows of the same grid); the selection then runs no shift.
        trace_dir: a folder of shift traces (:class:`~pitfleet.learn.traces.TraceStore`) the evaluations read
            and add to, so runs of one mine and prior share them (a study passes one per cell); None keeps
            them in memory for this run only. Used with a suggesting dispatcher only.
        log: where to print one-line messages (default: print).

    Returns:
        The run's summary.

    Raises:
        pitfleet._io.OutputLockedError: another process is writing to ``run_dir`` (see ``run_dir.open_run``).
    """
    say = log or print
    with open_run(run_dir, resume=resume, force=force) as run:
        if cfg.prior != "none" and cfg.prior_candidates:
            check_memory_first(cfg, mines[train_sets[0]])  # a fleet too big is refused before any shift runs
            cfg, chosen = select_prior(cfg, eval_mines or mines, make_dispatcher, run.last if resume else None, say,
                                       prior_levels, progress=progress)
            if cfg.prior == "suggest" and chosen is not None:
                make_suggester = functools.partial(chosen, cfg.suggest)
        return _train(cfg, mines, run, train_sets=train_sets, eval_mines=eval_mines, resume=resume,
                      progress=progress, mine_spec=mine_spec, stop_after_rounds=stop_after_rounds, teacher=teacher,
                      make_suggester=make_suggester, make_teacher=make_teacher, trace_dir=trace_dir, log=log)


def check_memory_first(cfg: LearnConfig, mine: Mine) -> None:
    """The training-memory check of ``_Training`` on the networks of ``cfg`` as given (the chosen prior adds
    at most the suggestion features), before :func:`select_prior` or :func:`prior_levels` simulates anything.

    Args:
        cfg: the run's settings.
        mine: a training mine of the run.

    Raises:
        ConfigError: the run would not fit the memory (one line naming the setting to lower).
    """
    probe = MineDispatchEnv(mine, cfg.env_config(hours=cfg.hours, episode_limit=cfg.episode_limit or None))
    check_training_memory(cfg, probe.n_agents, probe.obs_size, probe.state_size, probe.n_actions,
                          cfg.episode_limit or None, resolve_device(cfg.device))


def select_prior(cfg: LearnConfig, eval_mines: dict[int | None, Mine],
                 make_dispatcher: Callable[[str], Dispatcher] | None, last: Path | None,
                 say: Callable[[str], None], levels: Mapping[str, float] | None = None, *, progress: bool = False,
                 ) -> tuple[LearnConfig, Callable[[str], Dispatcher] | None]:
    """The config with the prior of most tons among ``cfg.prior_candidates`` on the evaluation grid (each
    dispatcher's own shifts, ``simulate``: what the untrained prior policy delivers), and the factory to make
    the chosen one with (None when nothing was chosen).

    ``sptf`` becomes ``prior = "sptf"``, any other name ``prior = "suggest"`` with ``suggest`` set to it; ties
    keep the earlier candidate. A resumed run (``last``, its last.pt) keeps the prior it chose, with no
    evaluation; one whose candidates differ from its checkpoint's is refused (``CheckpointError``, as the resume
    check would refuse it) before any shift. Without ``make_dispatcher`` the config is returned as it is (and a
    line says so). ``levels``
    (each candidate's mean tons on that grid, from the caller) replaces the shifts when it covers every one.
    With ``progress`` the shifts show a progress bar (the lookaheads take seconds a shift).
    """
    if last is not None and last.is_file():
        saved = load_checkpoint(last).get("config", {})
        was = list(saved.get("prior_candidates", []))
        if was != list(cfg.prior_candidates):
            # the resume check refuses other candidates anyway: refuse before the selection's shifts (minutes
            # with a lookahead), not after them
            raise CheckpointError(f"resume: prior_candidates differ from the run's config.toml (prior_candidates "
                                  f"was {was!r}); resume with the run's settings (only steps, max_minutes, "
                                  "device, threads and gate_candidates may change)")
        kept = replace(cfg, prior=str(saved.get("prior", cfg.prior)), suggest=str(saved.get("suggest", "")))
        return kept, make_dispatcher
    if make_dispatcher is None:
        say(f"prior_candidates: no dispatchers passed to train(); keeping prior = {cfg.prior!r}")
        return cfg, None
    known = dict(levels or {})
    given = all(name in known for name in cfg.prior_candidates)
    if given:
        _check_candidates(cfg, make_dispatcher)  # prior_levels checks them otherwise
        tons = {name: float(known[name]) for name in cfg.prior_candidates}
    else:
        tons = prior_levels(cfg, eval_mines, make_dispatcher, say, progress=progress)
    chosen = max(cfg.prior_candidates, key=lambda n: tons[n])  # the first of equal tons
    where = " (levels given)" if given else ""
    say(f"prior selection on the evaluation grid{where}: " + ", ".join(f"{n} {t:,.0f} t" for n, t in tons.items())
        + f"; the prior is {chosen}")
    if chosen == "sptf":
        return replace(cfg, prior="sptf"), make_dispatcher
    return replace(cfg, prior="suggest", suggest=chosen), make_dispatcher


def _check_candidates(cfg: LearnConfig, make_dispatcher: Callable[[str], Dispatcher]) -> None:
    """An unknown name of ``cfg.prior_candidates`` is one :class:`ConfigError`, before any shift."""
    for name in cfg.prior_candidates:
        try:
            make_dispatcher(name)
        except PitfleetError:
            raise ConfigError(f"prior_candidates: {name!r} is not a dispatcher; list names of pitfleet.dispatch "
                              "(e.g. sptf, auction, lp_dispatch)") from None


def prior_levels(cfg: LearnConfig, eval_mines: dict[int | None, Mine], make_dispatcher: Callable[[str], Dispatcher],
                 say: Callable[[str], None], *, progress: bool = False) -> dict[str, float]:
    """Each of ``cfg.prior_candidates``' mean tons over its own shifts on the evaluation grid (``eval_mines`` x
    ``cfg.eval_seeds``, ``cfg.eval_hours``): what :func:`select_prior` compares, and what a caller that trains
    several runs on one grid computes once and passes to each as ``prior_levels``.

    Args:
        cfg: the candidates and the grid's seeds and shift length.
        eval_mines: the evaluation mines by test set.
        make_dispatcher: makes a new dispatcher by name.
        say: receives the line naming what runs.
        progress: show a progress bar over the shifts (a lookahead takes seconds a shift).

    Returns:
        Mean tons by candidate name, in the candidates' order.

    Raises:
        ConfigError: a candidate is not a dispatcher (before any shift runs).
    """
    from pitfleet.sim.shift import simulate
    from pitfleet.sim.state import SimConfig

    _check_candidates(cfg, make_dispatcher)
    grid = [(mine, seed) for mine in eval_mines.values() for seed in cfg.eval_seeds]
    say(f"choosing the prior: {len(cfg.prior_candidates)} dispatchers x {len(grid)} shifts of "
        f"{cfg.eval_hours:g} h before training (a lookahead takes seconds a shift)")
    tons: dict[str, float] = {}
    with contextlib.nullcontext() if not progress else _progress_bar("shifts") as bar:
        job = bar.add_task("prior selection", total=len(grid) * len(cfg.prior_candidates)) if bar else None
        for name in cfg.prior_candidates:
            if bar is not None and job is not None:  # named before its shifts run, not after the first
                bar.update(job, description=f"prior selection: {name}")
            shifts = []
            for mine, seed in grid:
                result = simulate(mine, make_dispatcher(name), SimConfig(hours=cfg.eval_hours, seed=seed))
                shifts.append(result.tons_delivered)
                if bar is not None and job is not None:
                    bar.update(job, advance=1)
            tons[name] = float(np.mean(shifts))
    return tons


def _train(cfg: LearnConfig, mines: dict[int | None, Mine], run: RunFolder, *, train_sets: Sequence[int | None],
           eval_mines: dict[int | None, Mine] | None, resume: bool, progress: bool, mine_spec: str,
           stop_after_rounds: int | None, teacher: Dispatcher | None,
           make_suggester: Callable[[], Dispatcher] | None,
           make_teacher: Callable[[], Dispatcher] | None, trace_dir: str | Path | None,
           log: Callable[[str], None] | None) -> TrainResult:
    """``train`` in a run folder already opened (and locked): setup, then a fresh start or a resume, then
    rounds of rollout, updates, evaluation and checkpoints, and metrics, until ``cfg.steps`` or the clock."""
    training = _Training(cfg, mines, run, train_sets=train_sets, eval_mines=eval_mines, mine_spec=mine_spec,
                         make_suggester=make_suggester, make_teacher=make_teacher, trace_dir=trace_dir,
                         say=log or print)
    if resume:
        training.resume()
    else:
        training.start_fresh(teacher)
    return training.loop(progress, stop_after_rounds)


class _Training:
    """One run's objects and counters, with one method per stage of the training loop.

    The stages draw from the run's random generators in a fixed order (setup, start, then per round the
    rollout's seeds, test sets and actions, a GMM fit when due, the update batches), which is what makes a run
    with one seed reproducible and a resumed run continue exactly.
    """

    def __init__(self, cfg: LearnConfig, mines: dict[int | None, Mine], run: RunFolder, *,
                 train_sets: Sequence[int | None], eval_mines: dict[int | None, Mine] | None, mine_spec: str,
                 make_suggester: Callable[[], Dispatcher] | None, make_teacher: Callable[[], Dispatcher] | None,
                 trace_dir: str | Path | None, say: Callable[[str], None]) -> None:
        """Setup: envs, spec, memory check, learner, buffer, runners."""
        self.cfg, self.mines, self.run_folder, self.train_sets = cfg, mines, run, train_sets
        self.mine_spec, self.make_suggester, self.say = mine_spec, make_suggester, say
        self.make_teacher = make_teacher
        if run.removed:
            say(f"removed {len(run.removed)} temporary file(s) an interrupted run left in {run.path}")
        torch.set_num_threads(cfg.threads)
        self.device = resolve_device(cfg.device)
        if eval_mines is None:
            eval_mines = mines
        if not eval_mines:
            raise ConfigError("eval_test_sets: no evaluation mine; give at least one test set to evaluate on")
        self.eval_mines = eval_mines
        every = {**mines, **eval_mines}
        self.routers = {key: Router(mine) for key, mine in every.items()}
        self.n_agents = n_agents = len(next(iter(mines.values())).fleet_types())
        for mine in every.values():
            if len(mine.fleet_types()) != n_agents:
                raise ConfigError(f"mine: {mine.name} has {len(mine.fleet_types())} trucks, the others {n_agents}; "
                                  "use `trucks` to give every mine one fleet size")
        if cfg.suggest and make_suggester is None:
            raise ConfigError(f"suggest: {cfg.suggest!r} needs the dispatcher itself; pass make_suggester "
                              "(the CLI does this for `suggest`)")
        if cfg.prior_teacher and make_teacher is None:
            raise ConfigError(f"prior_teacher: {cfg.prior_teacher!r} needs the dispatcher itself; pass make_teacher "
                              "(the CLI does this for `prior_teacher`)")
        self.rng = np.random.default_rng(cfg.seed)
        torch.manual_seed(cfg.seed)

        self.probe = probe = self.env_for(train_sets[0], cfg.hours, None, mines)
        self.spec = spec = probe.spec
        for key in every:
            other = self.env_for(key, cfg.hours, None, every)
            if other.spec.differences(spec, ("obs_size", "n_actions", "sites")):
                raise ConfigError(f"mine: test set {key} has another shape (sites or sizes) than test set "
                                  f"{train_sets[0]}; train on mines of one layout family")
        # before the networks exist: the QMIX mixer alone grows with trucks x state size (8 GB at 2,000 trucks)
        check_training_memory(cfg, n_agents, spec.obs_size, spec.state_size, spec.n_actions,
                              cfg.episode_limit or None, self.device)
        self.learner = Learner(cfg, spec, self.device)
        self.gmm = None
        if cfg.algo == "qmix_gmm":
            from pitfleet.learn.gmm import GMMSchedule

            encoders = [self.learner.agent.encoder, self.learner.target_agent.encoder]
            self.gmm = GMMSchedule(cfg, encoders)  # type: ignore[arg-type]
        limit = cfg.episode_limit
        if limit == 0:
            # Twice the longest of a few random shifts: episodes are cut (and bootstrapped) only in odd cases.
            limit = step_bound(mines[train_sets[0]], cfg.env_config(episode_limit=None), self.routers[train_sets[0]],
                               action_seed=cfg.seed + 1)
        self.limit = limit
        check_training_memory(cfg, n_agents, probe.obs_size, probe.state_size, probe.n_actions, limit, self.device)
        self.buffer = EpisodeBuffer(cfg.buffer_mb, limit, n_agents, probe.obs_size, probe.state_size,
                                    probe.n_actions, np.random.default_rng(cfg.seed + 2))
        self.runner = Runner(cfg, self.learner.agent,
                             lambda s, t: self.env_for(t, cfg.hours, limit, mines, taught=True), self.device)
        self.eval_runner = Runner(cfg, self.learner.agent,
                                  lambda s, t: self.env_for(t, cfg.eval_hours, None, self.eval_mines), self.device)
        self.eval_keys = list(eval_mines)
        self.eval_traces = TraceStore(trace_dir)
        """the last evaluation of each shift, which the next one replays while its actions are the same"""
        self.steps = self.episodes = self.rounds = 0
        self.best_eval, self.last_eval = -np.inf, float("nan")
        self.next_eval = cfg.eval_every
        self.losses: list[float] = []
        self.bc_losses: list[float] = []
        self.wall0 = 0.0  # wall time of the run before this process (carried over on resume: --minutes is the run's)
        self.start = 0.0  # perf_counter() at the run's start, less wall0
        self.steps0 = 0  # env steps when this process took the run up (0, or where a resumed run was)

    def env_for(self, mine_key: int | None, hours: float, limit: int | None,
                source: dict[int | None, Mine], taught: bool = False) -> MineDispatchEnv:
        """A new env on ``source[mine_key]`` (with a new suggester when ``cfg.suggest`` is set, and with
        ``taught`` a new teacher when ``cfg.prior_teacher`` is)."""
        cfg = self.cfg
        settings = cfg.env_config(hours=hours, episode_limit=limit)
        make = self.make_suggester
        suggester = make() if cfg.suggest and make is not None else None
        make_teacher = self.make_teacher
        teacher = make_teacher() if taught and cfg.prior_teacher and make_teacher is not None else None
        return MineDispatchEnv(source[mine_key], settings, self.routers[mine_key], suggest=suggester, teacher=teacher,
                               teacher_fraction=cfg.prior_teacher_fraction)

    # --- resume or fresh start --------------------------------------------------------------------------
    def resume(self) -> None:
        """Restore networks, replay, random streams and counters from checkpoints/last.pt, and drop the
        metrics rows logged after it."""
        cfg, last_path = self.cfg, self.run_folder.last
        data = load_checkpoint(last_path)
        mismatch = checkpoint_spec(data, str(last_path)).differences(self.spec, SHAPE_FIELDS)  # or its old ``spaces``
        if mismatch:
            field_name, was, now = mismatch[0]
            raise CheckpointError(f"resume: {last_path} was trained with {field_name} {was!r}, this mine gives "
                                  f"{now!r}; resume with the same `mine` and `trucks`")
        if list(data.get("mine", {}).get("train_sets", [])) != list(self.train_sets):
            raise CheckpointError(f"resume: {last_path} trained on test sets {data['mine'].get('train_sets')}; "
                                  "resume with the same `test_set`")
        old_cfg = saved_config(data.get("config", {}), source=str(last_path)).to_dict()
        # What may change on resume: how long to go on and where to run; everything else shapes the run.
        free = {"steps", "max_minutes", "device", "threads", "gate_candidates"}
        changed = sorted(k for k, v in cfg.to_dict().items() if k not in free and old_cfg.get(k) != v)
        if changed:
            raise CheckpointError(f"resume: {', '.join(changed)} differ from the run's config.toml "
                                  f"({changed[0]} was {old_cfg.get(changed[0])!r}); resume with the run's settings "
                                  "(only steps, max_minutes, device, threads and gate_candidates may change)")
        self.learner.load_state_dict(data["learner"])
        self.buffer.load_state_dict(data["buffer"])
        self.rng.bit_generator.state = data["rng"]
        torch.set_rng_state(data["torch_rng"])
        self.steps, self.episodes, self.rounds = data["steps"], data["episodes"], data["rounds"]
        self.best_eval, self.last_eval, self.next_eval = data["best_eval"], data["last_eval"], data["next_eval"]
        self.losses = list(data["losses"])
        if self.gmm is not None:
            self.gmm.load_state_dict(data["gmm"])
        kept, kept_wall = kept_metrics(self.run_folder.metrics, self.steps)
        atomic_write_text(self.run_folder.metrics, kept)
        self.wall0 = float(data.get("wall_s", kept_wall or 0.0))
        self.say(f"resuming {self.run_folder.path} at step {self.steps:,} ({self.episodes} episodes)")
        self._describe()

    def start_fresh(self, teacher: Dispatcher | None) -> None:
        """Write config.toml and the metrics header; with ``cfg.bc_episodes``, the behaviour-cloning warm start
        on ``teacher``'s episodes."""
        cfg = self.cfg
        atomic_write_text(self.run_folder.path / "config.toml", dumps_config(cfg))
        atomic_write_text(self.run_folder.metrics, metrics_header())
        self._describe()
        if not cfg.bc_episodes:
            return
        if teacher is None:
            raise ConfigError("bc_episodes: a warm start needs a teacher; pass `teacher` NAME (e.g. lp_dispatch)")
        from pitfleet.learn.imitation import clone, teacher_episodes

        sets = [self.train_sets[int(i)] for i in self.rng.integers(0, len(self.train_sets), size=cfg.bc_episodes)]
        seeds = self.rng.integers(0, 2**31 - 1, size=cfg.bc_episodes).tolist()
        episodes, deciding = teacher_episodes(teacher, lambda t: self.env_for(t, cfg.hours, self.limit, self.mines),
                                              sets, seeds)
        for episode in episodes:
            self.buffer.insert(episode)
        self.bc_losses = clone(self.learner, episodes, deciding, cfg.bc_epochs, cfg.bc_lr, cfg.batch_size, self.rng)
        self.say(f"warm start: cloned {getattr(teacher, 'name', 'teacher')} on {len(episodes)} episodes, "
                 f"cross-entropy {self.bc_losses[0]:.3f} -> {self.bc_losses[-1]:.3f}")

    def _describe(self) -> None:
        probe, buffer = self.probe, self.buffer
        self.say(f"replay: {buffer.capacity} episodes of up to {self.limit} steps, {buffer.megabytes:.0f} MB "
                 f"(buffer_mb = {self.cfg.buffer_mb:g}); {self.n_agents} trucks, {probe.n_actions} actions, "
                 f"obs {probe.obs_size}, state {probe.state_size}; device {self.device}")
        agent = self.learner.agent
        head = "shared" if agent.shared_head else "per_action"
        why = ""
        if self.cfg.action_head == "shared" and not agent.shared_head:
            why = " (action_head = shared needs the site head: site_head = false turns it off)"
            if self.cfg.site_head:
                why = (" (action_head = shared needs the site head, which this env cannot have: its actions are not "
                       "site x route, or its observation has no site features)")
        self.say(f"network: {self.cfg.agent}, site head {'on' if agent.site_head is not None else 'off'}, "
                 f"action head {head}{why}")

    # --- the loop -----------------------------------------------------------------------------------------
    def loop(self, progress: bool, stop_after_rounds: int | None) -> TrainResult:
        """Rounds until ``cfg.steps`` (or ``cfg.max_minutes``, or ``stop_after_rounds``); the run's summary."""
        cfg = self.cfg
        if self.steps >= cfg.steps:
            self.say(f"{self.run_folder.path} is at {self.steps:,} env steps, at or past steps = {cfg.steps:,}: "
                     "nothing to train; raise steps (--steps) to go on")
        writer = _tensorboard(self.run_folder.path / "tb")
        self.start = time.perf_counter() - self.wall0
        self.steps0 = self.steps
        bar = _progress(progress)
        timed_out = False
        task = bar.add_task("train", total=cfg.steps, completed=self.steps, elapsed_s=self.wall0) if bar else None
        try:
            if bar:
                bar.start()
            while self.steps < cfg.steps:
                epsilon, results = self.rollout()
                self.fit_gmm()
                stats = self.update()
                row = self.metrics_row(epsilon, results, stats)
                out_of_time = bool(cfg.max_minutes) and self.elapsed() >= cfg.max_minutes * 60
                # the last round always ends on an evaluation, so best.pt has seen the final networks
                if self.steps >= self.next_eval or self.steps >= cfg.steps or out_of_time:
                    row["eval_tons"] = self.evaluate()
                    self.checkpoint(self.run_folder.last, with_buffer=True)
                    # a scheduled evaluation that used up the time limit ends the run: the round already ended
                    # on an evaluation, and another round would add a second one past the limit
                    out_of_time = bool(cfg.max_minutes) and self.elapsed() >= cfg.max_minutes * 60
                self.report(row, epsilon, writer, bar, task)
                if stop_after_rounds is not None and self.rounds >= stop_after_rounds:
                    break
                if out_of_time:
                    self.say(f"stopped at the {cfg.max_minutes:g}-minute limit after {self.steps:,} steps")
                    timed_out = True
                    break
            if timed_out or self.steps >= cfg.steps:
                self.select_gate()
            ev = self.eval_runner
            if ev.replayed:
                self.say(f"evaluations: {ev.replayed:,} of {ev.replayed + ev.simulated:,} shifts replayed from the "
                         f"previous evaluation's trace ({cfg.suggest}'s answers reused where the actions matched)")
        finally:
            if bar:
                bar.stop()
            if writer is not None:
                writer.close()
        return TrainResult(self.run_folder.path, self.steps, self.episodes, self.learner.updates,
                           float(self.best_eval), float(self.last_eval), self.elapsed(), self.losses, self.bc_losses)

    def elapsed(self) -> float:
        """Wall seconds of the run so far (this process and, after a resume, the ones before)."""
        return time.perf_counter() - self.start

    # --- the stages of a round -------------------------------------------------------------------------
    def rollout(self) -> tuple[float, list[EpisodeResult]]:
        """One round: ``cfg.n_envs`` episodes on drawn seeds and training test sets, into the replay; the
        round's epsilon and results."""
        cfg, rng = self.cfg, self.rng
        epsilon = cfg.eps_end if cfg.bc_episodes else epsilon_at(cfg, self.steps)
        seeds = rng.integers(0, 2**31 - 1, size=cfg.n_envs)
        sets = [self.train_sets[int(i)] for i in rng.integers(0, len(self.train_sets), size=cfg.n_envs)]
        results = self.runner.run(seeds.tolist(), sets, epsilon, rng)
        for r in results:
            self.buffer.insert(r.episode)
        self.steps += sum(r.steps for r in results)
        self.episodes += len(results)
        self.rounds += 1
        return epsilon, results

    def fit_gmm(self) -> None:
        """GMM-QMIX: (re)fit the mixture on the replay's observations when its schedule says so."""
        gmm, buffer = self.gmm, self.buffer
        if gmm is not None and gmm.due(self.steps, int(buffer.lengths[:buffer.size].sum()) * self.n_agents):
            fit = gmm.fit(self.steps, buffer, self.rng)
            self.say(f"gmm: fit {fit['fit']} at step {self.steps:,} on {fit['samples']:,} observations, "
                     f"weights {fit['weights']}, log-likelihood {fit['log_likelihood']:.2f}")

    def update(self) -> dict[str, float]:
        """The round's ``cfg.updates_per_round`` updates; the last one's statistics ({} with none)."""
        cfg = self.cfg
        stats: dict[str, float] = {}
        for _ in range(cfg.updates_per_round):
            stats = self.learner.update(self.buffer.sample(cfg.batch_size, cfg.window, cfg.burn_in_steps),
                                        env_steps=self.steps)
            self.losses.append(stats["loss"])
        return stats

    def evaluate(self) -> float:
        """Greedy evaluation on every evaluation test set x ``cfg.eval_seeds`` (mean tons); best.pt when it is
        the best so far. Schedules the next one."""
        self.next_eval += self.cfg.eval_every
        self.last_eval = self._evaluate_once()
        if self.last_eval > self.best_eval:
            self.best_eval = self.last_eval
            self.checkpoint(self.run_folder.best, with_buffer=False)
        return self.last_eval

    def select_gate(self) -> None:
        """After the last round: evaluate ``best.pt`` with each of ``cfg.gate_candidates`` and keep the gate of
        most tons in its config (``prior_gate``'s own evaluation, the best one, included; ties keep the
        smaller gate). Done once per best.pt: a best.pt that says it was selected is left alone."""
        cfg, best = self.cfg, self.run_folder.best
        gates = sorted({float(g) for g in cfg.gate_candidates} - {float(cfg.prior_gate)})
        if not gates or self.agent_prior() is None or not best.is_file():
            return
        data = load_checkpoint(best)
        if "gate_selection" in data:
            return
        agent = self.learner.agent  # the evaluation runner acts with it (a GMM encoder's buffers included)
        current = copy.deepcopy(agent.state_dict())
        agent.load_state_dict(data["learner"]["agent"])
        runner_cfg = self.eval_runner.cfg
        tons = {float(cfg.prior_gate): float(data["best_eval"])}
        try:
            for gate in gates:
                self.eval_runner.cfg = replace(cfg, prior_gate=gate)
                tons[gate] = self._evaluate_once()
        finally:
            self.eval_runner.cfg = runner_cfg
            agent.load_state_dict(current)
        chosen = max(sorted(tons), key=lambda g: tons[g])  # sorted + max: the first (smallest) of equal tons
        data["config"] = {**data["config"], "prior_gate": chosen}
        data["gate_selection"] = {"gates": sorted(tons), "tons": [tons[g] for g in sorted(tons)], "chosen": chosen}
        save_checkpoint(data, best)
        self.say("gate selection on best.pt: " + ", ".join(f"{g:g} -> {tons[g]:,.0f} t" for g in sorted(tons))
                 + f"; kept prior_gate = {chosen:g}")

    def agent_prior(self) -> Any:
        """The agent's prior module (None without one)."""
        return getattr(self.learner.agent, "prior", None)

    def _evaluate_once(self) -> float:
        """Mean tons of one greedy evaluation on the evaluation grid (nothing saved or scheduled)."""
        seeds = [s for _ in self.eval_keys for s in self.cfg.eval_seeds]
        keys = [k for k in self.eval_keys for _ in self.cfg.eval_seeds]
        evals = self.eval_runner.evaluate(seeds, keys, self.eval_traces)
        return float(np.mean([r.tons for r in evals]))

    def checkpoint(self, path: Path, with_buffer: bool) -> None:
        """Networks, random streams, counters and settings (and the replay, for last.pt) to ``path``."""
        cfg, probe, gmm = self.cfg, self.probe, self.gmm
        data = {"config": cfg.to_dict(), "spec": self.spec.to_dict(), "mine": {"spec": self.mine_spec, "names": {
                    str(k): m.name for k, m in self.mines.items()}, "train_sets": list(self.train_sets)},
                "env_config": {"decision_window_s": cfg.decision_window_s, "hours": cfg.hours,
                               "sensing_radius_cells": cfg.sensing_radius_cells, "wait_action": cfg.wait_action,
                               "suggest": cfg.suggest, "prior_features": probe.config.prior_features,
                               "prior_scale_s": probe.config.prior_scale_s},
                "learner": self.learner.state_dict(), "rng": self.rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(), "steps": self.steps, "episodes": self.episodes,
                "rounds": self.rounds, "best_eval": self.best_eval, "last_eval": self.last_eval,
                "next_eval": self.next_eval, "losses": self.losses, "episode_limit": self.limit,
                "wall_s": self.elapsed()}
        if gmm is not None:
            data["gmm"] = gmm.state_dict()
        if with_buffer:
            data["buffer"] = self.buffer.state_dict()
        save_checkpoint(data, path)

    # --- progress and metrics ----------------------------------------------------------------------------
    def metrics_row(self, epsilon: float, results: list[EpisodeResult], stats: dict[str, float]) -> dict[str, Any]:
        """The round's metrics.csv row (``eval_tons`` empty until an evaluation fills it)."""
        return {
            "step": self.steps, "episodes": self.episodes, "updates": self.learner.updates,
            "epsilon": round(epsilon, 4), "return": float(np.mean([r.ret for r in results])),
            "tons": float(np.mean([r.tons for r in results])),
            "loss": stats.get("loss", ""), "q_taken": stats.get("q_taken", ""),
            "grad_norm": stats.get("grad_norm", ""), "eval_tons": "",
            "wall_s": round(self.elapsed(), 2),
        }

    def projected_steps(self) -> int:
        """The env steps the run will end at (:func:`projected_steps`), for the progress bar's total."""
        elapsed = self.elapsed()
        return projected_steps(self.steps, self.steps0, elapsed - self.wall0, elapsed, self.cfg.max_minutes,
                               self.cfg.steps)

    def report(self, row: dict[str, Any], epsilon: float, writer: Any, bar: Any, task: Any) -> None:
        """Append ``row`` to metrics.csv, to TensorBoard (when installed) and to the progress bar."""
        _append_metrics(self.run_folder.metrics, row)
        if writer is not None:
            for name in ("return", "tons", "loss", "epsilon", "eval_tons"):
                if row[name] != "":
                    writer.add_scalar(name, float(row[name]), self.steps)
        if bar and task is not None:
            loss = "-" if row["loss"] == "" else f"{row['loss']:.3f}"
            bar.update(task, completed=min(self.steps, self.cfg.steps), total=self.projected_steps(), description=(
                f"ep {self.episodes} ret {row['return']:.1f} loss {loss} eps {epsilon:.2f} "
                f"eval {'-' if math.isnan(self.last_eval) else f'{self.last_eval:,.0f}'}"))


def projected_steps(steps: int, steps0: int, session_s: float, elapsed_s: float, max_minutes: float,
                    cap: int) -> int:
    """The env steps a run will end at: ``cap`` (its ``steps``), or fewer when its wall-time budget
    ``max_minutes`` (0: none) ends it first, projected at the rate of this process (``steps0`` steps when it
    started, ``session_s`` seconds ago; ``elapsed_s``: the run's wall time, earlier processes included). The
    progress bar's total, so its ETA is when the run really stops."""
    if not max_minutes or session_s <= 0 or steps <= steps0:
        return cap
    rate = (steps - steps0) / session_s
    left_s = max(0.0, max_minutes * 60 - elapsed_s)
    return max(steps, min(cap, round(steps + rate * left_s)))


def _append_metrics(path: Path, row: dict[str, Any]) -> None:
    with path.open("a", newline="", encoding="utf-8") as f:
        csv.DictWriter(f, fieldnames=METRICS).writerow(row)


def _tensorboard(path: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard missing: metrics.csv still has everything
        return None
    return SummaryWriter(str(path))


def _progress_bar(label: str):
    from pitfleet.progress import progress_bar

    return progress_bar(label, transient=True)


def _progress(enabled: bool):
    if not enabled:
        return None
    from pitfleet.progress import progress_bar

    return progress_bar("steps")


__all__ = ["METRICS", "RUN_FILES", "TrainResult", "epsilon_at", "prior_levels", "resolve_device", "select_prior",
           "train"]
