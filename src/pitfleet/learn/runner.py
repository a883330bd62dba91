"""Rollouts: several envs side by side in one process, the agent network run once per step for all."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from pitfleet.env import MineDispatchEnv
from pitfleet.learn.buffer import Episode
from pitfleet.learn.config import LearnConfig
from pitfleet.learn.learner import build_inputs, gate_to_prior, select_actions
from pitfleet.learn.networks import AgentNetwork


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

    def env(self, slot: int, test_set: int | None) -> MineDispatchEnv:
        """The cached env of a slot and test set."""
        key = (slot, test_set)
        if key not in self._envs:
            self._envs[key] = self.make_env(slot, test_set)
        return self._envs[key]

    @torch.no_grad()
    def run(self, seeds: Sequence[int], test_sets: Sequence[int | None], epsilon: float,
            rng: np.random.Generator, record: bool = True) -> list[EpisodeResult]:
        """One episode per (seed, test set), all stepped together; actions epsilon-greedy within masks."""
        envs = [self.env(i, t) for i, t in enumerate(test_sets)]
        for env, seed in zip(envs, seeds, strict=True):
            env.reset(int(seed))
        k = len(envs)
        n, n_actions = envs[0].n_agents, envs[0].n_actions
        h = self.agent.initial_state(k * n, self.device)
        last = torch.full((k, n), -1, dtype=torch.long)
        active = [True] * k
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
                if record:  # copies: obs and avail are overwritten in place with the next step's
                    logs[i].before(obs[i].copy(), env.get_state(), avail[i].copy(), actions[i],
                                   env.teacher_actions() if env.teacher is not None else None)
                reward, terminated, truncated, info = env.step(actions[i])
                totals[i] += reward
                steps[i] += 1
                invalid[i] += info["invalid_actions"]
                if record:
                    logs[i].after(reward, terminated, info)
                done = terminated or truncated  # the env truncates at its own step cap
                if done:
                    active[i] = False
                    tons[i] = env.kpis().tons_delivered
                    if record:
                        logs[i].finish(env)
                else:
                    obs[i] = env.get_obs_array()
                    avail[i] = env.get_avail_actions()
            last = torch.as_tensor(actions, dtype=torch.long)
        self.env_steps += int(steps.sum())
        results = []
        for i in range(k):
            episode = logs[i].episode() if record else Episode(*(np.zeros(0),) * 7)
            results.append(EpisodeResult(episode, float(totals[i]), float(tons[i]), int(steps[i]), int(invalid[i])))
        return results
