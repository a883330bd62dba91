"""``train()``: rollouts, updates, evaluation, logs and checkpoints of one run; resumable exactly."""

from __future__ import annotations

import csv
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pitfleet.env import MineDispatchEnv, step_bound
from pitfleet.env.spec import SHAPE_FIELDS
from pitfleet.errors import ConfigError
from pitfleet.learn.buffer import EpisodeBuffer
from pitfleet.learn.checkpoint import CheckpointError, checkpoint_spec, load_checkpoint, save_checkpoint
from pitfleet.learn.config import LearnConfig, dumps_config, saved_config
from pitfleet.learn.learner import Learner
from pitfleet.learn.memory import check_training_memory
from pitfleet.learn.run_dir import METRICS, RUN_FILES, RunFolder, kept_metrics, metrics_header, open_run
from pitfleet.learn.runner import Runner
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
        log: where to print one-line messages (default: print).

    Returns:
        The run's summary.

    Raises:
        pitfleet._io.OutputLockedError: another process is writing to ``run_dir`` (see ``run_dir.open_run``).
    """
    with open_run(run_dir, resume=resume, force=force) as run:
        return _train(cfg, mines, run, train_sets=train_sets, eval_mines=eval_mines, resume=resume,
                      progress=progress, mine_spec=mine_spec, stop_after_rounds=stop_after_rounds, teacher=teacher,
                      make_suggester=make_suggester, make_teacher=make_teacher, log=log)


def _train(cfg: LearnConfig, mines: dict[int | None, Mine], run: RunFolder, *, train_sets: Sequence[int | None],
           eval_mines: dict[int | None, Mine] | None, resume: bool, progress: bool, mine_spec: str,
           stop_after_rounds: int | None, teacher: Dispatcher | None,
           make_suggester: Callable[[], Dispatcher] | None,
           make_teacher: Callable[[], Dispatcher] | None,
           log: Callable[[str], None] | None) -> TrainResult:
    """``train`` in a run folder already opened (and locked)."""
    say = log or print
    run_dir = run.path
    last_path, best_path = run.last, run.best
    if run.removed:
        say(f"removed {len(run.removed)} temporary file(s) an interrupted run left in {run_dir}")
    torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    if eval_mines is None:
        eval_mines = mines
    if not eval_mines:
        raise ConfigError("eval_test_sets: no evaluation mine; give at least one test set to evaluate on")
    routers = {key: Router(mine) for key, mine in {**mines, **eval_mines}.items()}
    first = next(iter(mines.values()))
    n_agents = len(first.fleet_types())
    for mine in {**mines, **eval_mines}.values():
        if len(mine.fleet_types()) != n_agents:
            raise ConfigError(f"mine: {mine.name} has {len(mine.fleet_types())} trucks, the others {n_agents}; "
                              "use `trucks` to give every mine one fleet size")

    if cfg.suggest and make_suggester is None:
        raise ConfigError(f"suggest: {cfg.suggest!r} needs the dispatcher itself; pass make_suggester "
                          "(the CLI does this for `suggest`)")
    if cfg.prior_teacher and make_teacher is None:
        raise ConfigError(f"prior_teacher: {cfg.prior_teacher!r} needs the dispatcher itself; pass make_teacher "
                          "(the CLI does this for `prior_teacher`)")
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)

    def env_for(mine_key: int | None, hours: float, limit: int | None, source: dict,
                taught: bool = False) -> MineDispatchEnv:
        settings = cfg.env_config(hours=hours, episode_limit=limit)
        suggester = make_suggester() if cfg.suggest and make_suggester is not None else None
        teacher = make_teacher() if taught and cfg.prior_teacher and make_teacher is not None else None
        return MineDispatchEnv(source[mine_key], settings, routers[mine_key], suggest=suggester, teacher=teacher,
                               teacher_fraction=cfg.prior_teacher_fraction)

    probe = env_for(train_sets[0], cfg.hours, None, mines)
    spec = probe.spec
    for key in {**mines, **eval_mines}:
        other = env_for(key, cfg.hours, None, {**mines, **eval_mines})
        if other.spec.differences(spec, ("obs_size", "n_actions", "sites")):
            raise ConfigError(f"mine: test set {key} has another shape (sites or sizes) than test set "
                              f"{train_sets[0]}; train on mines of one layout family")

    # before the networks exist: the QMIX mixer alone grows with trucks x state size (8 GB at 2,000 trucks)
    check_training_memory(cfg, n_agents, spec.obs_size, spec.state_size, spec.n_actions, cfg.episode_limit or None,
                          device)
    learner = Learner(cfg, spec, device)
    gmm = None
    if cfg.algo == "qmix_gmm":
        from pitfleet.learn.gmm import GMMSchedule

        gmm = GMMSchedule(cfg, [learner.agent.encoder, learner.target_agent.encoder])  # type: ignore[list-item]
    limit = cfg.episode_limit
    if limit == 0:
        # Twice the longest of a few random shifts: episodes are cut (and bootstrapped) only in odd cases.
        limit = step_bound(mines[train_sets[0]], cfg.env_config(episode_limit=None), routers[train_sets[0]],
                           action_seed=cfg.seed + 1)
    check_training_memory(cfg, n_agents, probe.obs_size, probe.state_size, probe.n_actions, limit, device)
    buffer = EpisodeBuffer(cfg.buffer_mb, limit, n_agents, probe.obs_size, probe.state_size, probe.n_actions,
                           np.random.default_rng(cfg.seed + 2))
    runner = Runner(cfg, learner.agent, lambda s, t: env_for(t, cfg.hours, limit, mines, taught=True), device)
    eval_runner = Runner(cfg, learner.agent, lambda s, t: env_for(t, cfg.eval_hours, None, eval_mines), device)
    eval_keys = list(eval_mines)

    steps = episodes = rounds = 0
    best_eval, last_eval = -np.inf, float("nan")
    next_eval = cfg.eval_every
    losses: list[float] = []
    metrics_path = run.metrics
    wall0 = 0.0  # wall time of the run before this process (carried over on resume: --minutes is the run's)
    if resume:
        data = load_checkpoint(last_path)
        mismatch = checkpoint_spec(data, str(last_path)).differences(spec, SHAPE_FIELDS)  # or its old ``spaces``
        if mismatch:
            field_name, was, now = mismatch[0]
            raise CheckpointError(f"resume: {last_path} was trained with {field_name} {was!r}, this mine gives "
                                  f"{now!r}; resume with the same `mine` and `trucks`")
        if list(data.get("mine", {}).get("train_sets", [])) != list(train_sets):
            raise CheckpointError(f"resume: {last_path} trained on test sets {data['mine'].get('train_sets')}; "
                                  "resume with the same `test_set`")
        old_cfg = saved_config(data.get("config", {}), source=str(last_path)).to_dict()
        # What may change on resume: how long to go on and where to run; everything else shapes the run.
        free = {"steps", "max_minutes", "device", "threads"}
        changed = sorted(k for k, v in cfg.to_dict().items() if k not in free and old_cfg.get(k) != v)
        if changed:
            raise CheckpointError(f"resume: {', '.join(changed)} differ from the run's config.toml "
                                  f"({changed[0]} was {old_cfg.get(changed[0])!r}); resume with the run's settings "
                                  "(only steps, max_minutes, device and threads may change)")
        learner.load_state_dict(data["learner"])
        buffer.load_state_dict(data["buffer"])
        rng.bit_generator.state = data["rng"]
        torch.set_rng_state(data["torch_rng"])
        steps, episodes, rounds = data["steps"], data["episodes"], data["rounds"]
        best_eval, last_eval, next_eval = data["best_eval"], data["last_eval"], data["next_eval"]
        losses = list(data["losses"])
        if gmm is not None:
            gmm.load_state_dict(data["gmm"])
        kept, kept_wall = kept_metrics(metrics_path, steps)
        atomic_write_text(metrics_path, kept)
        wall0 = float(data.get("wall_s", kept_wall or 0.0))
        say(f"resuming {run_dir} at step {steps:,} ({episodes} episodes)")
    else:
        atomic_write_text(run_dir / "config.toml", dumps_config(cfg))
        atomic_write_text(metrics_path, metrics_header())
    say(f"replay: {buffer.capacity} episodes of up to {limit} steps, {buffer.megabytes:.0f} MB "
        f"(buffer_mb = {cfg.buffer_mb:g}); {n_agents} trucks, {probe.n_actions} actions, obs {probe.obs_size}, "
        f"state {probe.state_size}; device {device}")
    bc_losses: list[float] = []
    if cfg.bc_episodes and not resume:
        if teacher is None:
            raise ConfigError("bc_episodes: a warm start needs a teacher; pass `teacher` NAME (e.g. lp_dispatch)")
        from pitfleet.learn.imitation import clone, teacher_episodes

        bc_sets = [train_sets[int(i)] for i in rng.integers(0, len(train_sets), size=cfg.bc_episodes)]
        bc_seeds = rng.integers(0, 2**31 - 1, size=cfg.bc_episodes).tolist()
        episodes_bc, deciding_bc = teacher_episodes(teacher, lambda t: env_for(t, cfg.hours, limit, mines),
                                                    bc_sets, bc_seeds)
        for episode in episodes_bc:
            buffer.insert(episode)
        bc_losses = clone(learner, episodes_bc, deciding_bc, cfg.bc_epochs, cfg.bc_lr, cfg.batch_size, rng)
        say(f"warm start: cloned {getattr(teacher, 'name', 'teacher')} on {len(episodes_bc)} episodes, "
            f"cross-entropy {bc_losses[0]:.3f} -> {bc_losses[-1]:.3f}")
    writer = _tensorboard(run_dir / "tb")

    def checkpoint(path: Path, with_buffer: bool) -> None:
        data = {"config": cfg.to_dict(), "spec": spec.to_dict(), "mine": {"spec": mine_spec, "names": {
                    str(k): m.name for k, m in mines.items()}, "train_sets": list(train_sets)},
                "env_config": {"decision_window_s": cfg.decision_window_s, "hours": cfg.hours,
                               "sensing_radius_cells": cfg.sensing_radius_cells, "wait_action": cfg.wait_action,
                               "suggest": cfg.suggest, "prior_features": probe.config.prior_features,
                               "prior_scale_s": probe.config.prior_scale_s},
                "learner": learner.state_dict(), "rng": rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(), "steps": steps, "episodes": episodes, "rounds": rounds,
                "best_eval": best_eval, "last_eval": last_eval, "next_eval": next_eval, "losses": losses,
                "episode_limit": limit, "wall_s": time.perf_counter() - start}
        if gmm is not None:
            data["gmm"] = gmm.state_dict()
        if with_buffer:
            data["buffer"] = buffer.state_dict()
        save_checkpoint(data, path)

    def _evaluate() -> float:
        seeds_e = [s for _ in eval_keys for s in cfg.eval_seeds]
        keys_e = [k for k in eval_keys for _ in cfg.eval_seeds]
        evals = eval_runner.run(seeds_e, keys_e, 0.0, np.random.default_rng(0), record=False)
        return float(np.mean([r.tons for r in evals]))

    start = time.perf_counter() - wall0
    bar = _progress(progress)
    task = bar.add_task("train", total=cfg.steps, completed=steps, elapsed_s=wall0) if bar else None
    try:
        if bar:
            bar.start()
        while steps < cfg.steps:
            epsilon = cfg.eps_end if cfg.bc_episodes else epsilon_at(cfg, steps)
            seeds = rng.integers(0, 2**31 - 1, size=cfg.n_envs)
            sets = [train_sets[int(i)] for i in rng.integers(0, len(train_sets), size=cfg.n_envs)]
            results = runner.run(seeds.tolist(), sets, epsilon, rng)
            for r in results:
                buffer.insert(r.episode)
            steps += sum(r.steps for r in results)
            episodes += len(results)
            rounds += 1
            if gmm is not None and gmm.due(steps, int(buffer.lengths[:buffer.size].sum()) * n_agents):
                fit = gmm.fit(steps, buffer, rng)
                say(f"gmm: fit {fit['fit']} at step {steps:,} on {fit['samples']:,} observations, "
                    f"weights {fit['weights']}, log-likelihood {fit['log_likelihood']:.2f}")
            stats: dict[str, float] = {}
            for _ in range(cfg.updates_per_round):
                stats = learner.update(buffer.sample(cfg.batch_size, cfg.window, cfg.burn_in_steps), env_steps=steps)
                losses.append(stats["loss"])
            row: dict[str, Any] = {
                "step": steps, "episodes": episodes, "updates": learner.updates, "epsilon": round(epsilon, 4),
                "return": float(np.mean([r.ret for r in results])),
                "tons": float(np.mean([r.tons for r in results])),
                "loss": stats.get("loss", ""), "q_taken": stats.get("q_taken", ""),
                "grad_norm": stats.get("grad_norm", ""), "eval_tons": "",
                "wall_s": round(time.perf_counter() - start, 2),
            }
            out_of_time = bool(cfg.max_minutes) and time.perf_counter() - start >= cfg.max_minutes * 60
            # the last round always ends on an evaluation, so best.pt has seen the final networks
            if steps >= next_eval or steps >= cfg.steps or out_of_time:
                next_eval += cfg.eval_every
                last_eval = _evaluate()
                row["eval_tons"] = last_eval
                if last_eval > best_eval:
                    best_eval = last_eval
                    checkpoint(best_path, with_buffer=False)
                checkpoint(last_path, with_buffer=True)
            _append_metrics(metrics_path, row)
            if writer is not None:
                for name in ("return", "tons", "loss", "epsilon", "eval_tons"):
                    if row[name] != "":
                        writer.add_scalar(name, float(row[name]), steps)
            if bar and task is not None:
                loss = "-" if row["loss"] == "" else f"{row['loss']:.3f}"
                bar.update(task, completed=min(steps, cfg.steps), description=(
                    f"ep {episodes} ret {row['return']:.1f} loss {loss} eps {epsilon:.2f} eval {last_eval:,.0f}"))
            if stop_after_rounds is not None and rounds >= stop_after_rounds:
                break
            if out_of_time:
                say(f"stopped at the {cfg.max_minutes:g}-minute limit after {steps:,} steps")
                break
    finally:
        if bar:
            bar.stop()
        if writer is not None:
            writer.close()
    return TrainResult(run_dir, steps, episodes, learner.updates, float(best_eval), float(last_eval),
                       time.perf_counter() - start, losses, bc_losses)


def _append_metrics(path: Path, row: dict[str, Any]) -> None:
    with path.open("a", newline="", encoding="utf-8") as f:
        csv.DictWriter(f, fieldnames=METRICS).writerow(row)


def _tensorboard(path: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard missing: metrics.csv still has everything
        return None
    return SummaryWriter(str(path))


def _progress(enabled: bool):
    if not enabled:
        return None
    from pitfleet.progress import progress_bar

    return progress_bar("steps")


__all__ = ["METRICS", "RUN_FILES", "TrainResult", "epsilon_at", "resolve_device", "train"]
