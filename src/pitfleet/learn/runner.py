"""Rollouts: several envs side by side in one process, the agent network run once per step for all."""

from __future__ import annotations

from collections.abc import Callable, MutableMapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from pitfleet.env import MineDispatchEnv
from pitfleet.learn.buffer import Episode
from pitfleet.learn.config import LearnConfig
from pitfleet.learn.learner import build_inputs, gate_to_prior, select_actions
from pitfleet.learn.networks import AgentNetwork
from pitfleet.learn.traces import (
    MAX_TRACED_HOURS,
    MAX_TRACED_SHIFTS,
    Diverged,
    Recorder,
    Replayer,
    ShiftTrace,
    trace_name,
)


@dataclass
class EpisodeResult:
    """What one rollout episode gave."""

    episode: Episode
    ret: float
    tons: float
    steps: int
    invalid: int


class EpisodeLog:
    """One episode's steps as they are played, then its ``Episode`` (rollouts and the teacher's episodes).

    Per step: ``before`` with what the agents saw and did, ``after`` with what the env answered; once the
    episode ends, ``finish`` with the env, for the state after the last step (a truncated episode is
    bootstrapped from it). The arrays given are kept, not copied: give arrays nothing writes to afterwards.
    """

    def __init__(self) -> None:
        self.obs: list[np.ndarray] = []
        self.state: list[np.ndarray] = []
        self.avail: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.terminated: list[float] = []
        self.dt: list[float] = []
        self.teacher: list[np.ndarray] = []

    def before(self, obs: np.ndarray, state: np.ndarray, avail: np.ndarray, actions: np.ndarray,
               teacher: np.ndarray | None = None) -> None:
        """A step's (n, obs) observations, state, (n, actions) masks and (n,) actions, and where the env has
        a teacher, its (n,) actions (-1: no label)."""
        if teacher is not None:
            self.teacher.append(teacher)
        self.obs.append(obs)
        self.state.append(state)
        self.avail.append(avail)
        self.actions.append(actions)

    def after(self, reward: float, terminated: bool, info: dict) -> None:
        """The step's reward, whether the shift ended, and its ``info`` (``dt_s``: simulated seconds)."""
        self.rewards.append(reward)
        self.terminated.append(float(terminated))
        self.dt.append(info["dt_s"])

    def finish(self, env: MineDispatchEnv) -> None:
        """The observations, state and masks after the last step."""
        self.obs.append(env.get_obs_array())
        self.state.append(env.get_state())
        self.avail.append(env.get_avail_actions())

    def episode(self) -> Episode:
        """The episode as one ``Episode`` of arrays."""
        return Episode(
            obs=np.asarray(self.obs, dtype=np.float32), state=np.asarray(self.state, dtype=np.float32),
            avail=np.asarray(self.avail, dtype=np.int8), actions=np.asarray(self.actions, dtype=np.int64),
            rewards=np.asarray(self.rewards, dtype=np.float32),
            terminated=np.asarray(self.terminated, dtype=np.float32), dt=np.asarray(self.dt, dtype=np.float32),
            teacher=np.asarray(self.teacher, dtype=np.int64) if self.teacher else None)


class Runner:
    """Runs rounds of episodes, one per env slot, with one batched forward pass per step.

    Args:
        cfg: settings (input layout).
        agent: the agent network to act with.
        make_env: (slot, test set) -> env; called once per pair and cached.
        device: torch device.
    """

    def __init__(self, cfg: LearnConfig, agent: AgentNetwork,
                 make_env: Callable[[int, int | None], MineDispatchEnv], device: torch.device) -> None:
        self.cfg, self.agent, self.make_env, self.device = cfg, agent, make_env, device
        self._envs: dict[tuple[int, int | None], MineDispatchEnv] = {}
        self.env_steps = 0
        self.replayed = 0
        """shifts :meth:`evaluate` played from a trace to the end"""
        self.simulated = 0
        """shifts :meth:`evaluate` played with the envs' own dispatchers"""

    def env(self, slot: int, test_set: int | None) -> MineDispatchEnv:
        """The cached env of a slot and test set."""
        key = (slot, test_set)
        if key not in self._envs:
            self._envs[key] = self.make_env(slot, test_set)
        return self._envs[key]

    def run(self, seeds: Sequence[int], test_sets: Sequence[int | None], epsilon: float,
            rng: np.random.Generator, record: bool = True) -> list[EpisodeResult]:
        """One episode per (seed, test set), all stepped together; actions epsilon-greedy within masks."""
        results = self._run(seeds, test_sets, epsilon, rng, record, None)
        return [r for r in results if r is not None]

    def evaluate(self, seeds: Sequence[int], test_sets: Sequence[int | None],
                 traces: MutableMapping[str, ShiftTrace]) -> list[EpisodeResult]:
        """Greedy episodes (epsilon 0, nothing recorded for replay), as ``run`` plays them, made cheap where the
        envs ask a suggesting dispatcher (``LearnConfig.suggest``: ``rollout`` costs seconds a shift).

        A shift with a trace in ``traces`` (named by :func:`~pitfleet.learn.traces.trace_name`: from an earlier
        call, or another run's through a :class:`~pitfleet.learn.traces.TraceStore` folder) is played again with
        the trace's answers in place of the dispatcher's: the policy acts on each step, and while its actions
        are the trace's the states are the trace's too, so the episode is the one the dispatcher would give.
        At the first action that differs the shift is played anew with the dispatcher, and its trace replaced.
        Shifts without a trace are played with the dispatcher and their traces kept. Without a suggesting
        dispatcher, and for more than :data:`MAX_TRACED_SHIFTS` shifts or shifts longer than
        :data:`MAX_TRACED_HOURS`, this is ``run``.

        Returns:
            One result per (seed, test set), in order; :attr:`replayed` and :attr:`simulated` count the shifts
            each way.
        """
        rng = np.random.default_rng(0)  # epsilon 0 draws nothing
        envs = [self.env(i, t) for i, t in enumerate(test_sets)]
        if (not any(env.suggest is not None for env in envs) or len(seeds) > MAX_TRACED_SHIFTS
                or any(env.config.hours > MAX_TRACED_HOURS for env in envs)):
            self.simulated += len(seeds)
            return self.run(seeds, test_sets, 0.0, rng, record=False)
        names = _trace_names(envs, seeds)
        traced = sum(bool(name) and name in traces for name in names)
        results = self._run(seeds, test_sets, 0.0, rng, False, traces)
        again = [i for i, r in enumerate(results) if r is None]
        self.replayed += traced - len(again)
        self.simulated += len(seeds) - traced + len(again)
        if again:
            for i in again:
                traces.pop(names[i], None)
            redone = self._run([seeds[i] for i in again], [test_sets[i] for i in again], 0.0, rng, False, traces)
            for i, r in zip(again, redone, strict=True):
                results[i] = r
        return [r for r in results if r is not None]

    @torch.no_grad()
    def _run(self, seeds: Sequence[int], test_sets: Sequence[int | None], epsilon: float,
             rng: np.random.Generator, record: bool,
             traces: MutableMapping[str, ShiftTrace] | None) -> list[EpisodeResult | None]:
        """``run``, and with ``traces`` ``evaluate``'s pass: None for a shift that left its trace."""
        envs = [self.env(i, t) for i, t in enumerate(test_sets)]
        keys = _trace_names(envs, seeds) if traces is not None else [""] * len(envs)
        suggesters = [env.suggest for env in envs]
        replaying: dict[int, ShiftTrace] = {}
        recorders: dict[int, Recorder] = {}
        taken: dict[int, list[np.ndarray]] = {}
        if traces is not None:
            for i, env in enumerate(envs):
                if env.suggest is None:
                    continue
                if keys[i] in traces:
                    replaying[i] = traces[keys[i]]
                    env.suggest = Replayer(replaying[i].calls)
                else:
                    recorders[i] = Recorder(env.suggest)
                    env.suggest, taken[i] = recorders[i], []
        try:
            return self._play(envs, seeds, epsilon, rng, record, replaying, taken, recorders, keys, traces)
        finally:
            for env, suggester in zip(envs, suggesters, strict=True):
                env.suggest = suggester

    def _play(self, envs: list[MineDispatchEnv], seeds: Sequence[int], epsilon: float, rng: np.random.Generator,
              record: bool, replaying: dict[int, ShiftTrace], taken: dict[int, list[np.ndarray]],
              recorders: dict[int, Recorder], keys: list[str],
              traces: MutableMapping[str, ShiftTrace] | None) -> list[EpisodeResult | None]:
        left = [False] * len(envs)
        for i, (env, seed) in enumerate(zip(envs, seeds, strict=True)):
            try:
                env.reset(int(seed))
            except Diverged:
                left[i] = True
        k = len(envs)
        n, n_actions = envs[0].n_agents, envs[0].n_actions
        h = self.agent.initial_state(k * n, self.device)
        last = torch.full((k, n), -1, dtype=torch.long)
        active = [not gone for gone in left]
        logs = [EpisodeLog() for _ in range(k)]
        totals = np.zeros(k)
        steps = np.zeros(k, dtype=np.int64)
        invalid = np.zeros(k, dtype=np.int64)
        tons = np.zeros(k)
        obs = np.stack([env.get_obs_array() for env in envs])
        avail = np.stack([env.get_avail_actions() for env in envs])
        while any(active):
            inputs = build_inputs(self.cfg, torch.as_tensor(obs, device=self.device), last.to(self.device),
                                  n_actions)
            q, h = self.agent(inputs.view(k * n, -1), h)
            q_np = q.view(k, n, n_actions).cpu().numpy()
            if self.cfg.prior_gate > 0 and self.agent.prior is not None:
                prior_q = self.agent.prior(inputs.view(k * n, -1)[:, :self.agent.obs_size])
                q_np = gate_to_prior(q_np, prior_q.view(k, n, n_actions).cpu().numpy(), avail, self.cfg.prior_gate)
            actions = select_actions(q_np, avail, epsilon, rng)
            for i, env in enumerate(envs):
                if not active[i]:
                    continue
                if i in replaying:
                    trace = replaying[i].actions
                    if steps[i] >= len(trace) or not np.array_equal(trace[steps[i]], actions[i]):
                        active[i], left[i] = False, True
                        continue
                elif i in taken:
                    taken[i].append(actions[i].astype(np.int16))
                if record:  # copies: obs and avail are overwritten in place with the next step's
                    logs[i].before(obs[i].copy(), env.get_state(), avail[i].copy(), actions[i],
                                   env.teacher_actions() if env.teacher is not None else None)
                try:
                    reward, terminated, truncated, info = env.step(actions[i])
                except Diverged:
                    active[i], left[i] = False, True
                    continue
                totals[i] += reward
                steps[i] += 1
                invalid[i] += info["invalid_actions"]
                if record:
                    logs[i].after(reward, terminated, info)
                done = terminated or truncated  # the env truncates at its own step cap
                if done:
                    active[i] = False
                    tons[i] = env.kpis().tons_delivered
                    if i in recorders and traces is not None:
                        traces[keys[i]] = ShiftTrace(np.stack(taken[i]) if taken[i] else
                                                     np.zeros((0, env.n_agents), dtype=np.int16),
                                                     recorders[i].calls)
                    if record:
                        logs[i].finish(env)
                else:
                    obs[i] = env.get_obs_array()
                    avail[i] = env.get_avail_actions()
            last = torch.as_tensor(actions, dtype=torch.long)
        self.env_steps += int(steps.sum())
        results: list[EpisodeResult | None] = []
        for i in range(k):
            if left[i]:
                results.append(None)
                continue
            episode = logs[i].episode() if record else Episode(*(np.zeros(0),) * 7)
            results.append(EpisodeResult(episode, float(totals[i]), float(tons[i]), int(steps[i]), int(invalid[i])))
        return results


def _trace_names(envs: Sequence[MineDispatchEnv], seeds: Sequence[int]) -> list[str]:
    """Each shift's trace name ("" for an env without a suggesting dispatcher)."""
    return [trace_name(env, seed) if env.suggest is not None else "" for env, seed in zip(envs, seeds, strict=True)]
