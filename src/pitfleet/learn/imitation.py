"""Behaviour-cloning warm start: record a teacher dispatcher's episodes through the env, then fit the agent
network to its decisions (cross-entropy over legal actions, deciding trucks only)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch.nn import functional as F

from pitfleet.env import DispatcherPolicy, MineDispatchEnv
from pitfleet.learn.buffer import Episode
from pitfleet.learn.learner import Learner
from pitfleet.learn.runner import EpisodeLog
from pitfleet.sim.dispatcher import Dispatcher


def teacher_episodes(teacher: Dispatcher, make_env: Callable[[int | None], MineDispatchEnv],
                     test_sets: Sequence[int | None], seeds: Sequence[int]) -> tuple[list[Episode], list[np.ndarray]]:
    """Run the teacher (any dispatcher) through the env; episodes plus, per episode, (T, n) deciding masks."""
    policy = DispatcherPolicy(teacher)
    episodes, deciding = [], []
    for test_set, seed in zip(test_sets, seeds, strict=True):
        env = make_env(test_set)
        env.reset(int(seed))
        policy.reset(env)
        log = EpisodeLog()
        who = []
        while True:
            obs, state, avail = env.get_obs_array(), env.get_state(), env.get_avail_actions()
            actions = policy.actions(env)
            log.before(obs, state, avail, actions)
            mask = np.zeros(env.n_agents, dtype=bool)
            mask[env.deciding] = True
            who.append(mask)
            reward, terminated, truncated, info = env.step(actions)
            log.after(reward, terminated, info)
            if terminated or truncated:
                log.finish(env)
                break
        episodes.append(log.episode())
        deciding.append(np.asarray(who))
    return episodes, deciding


def clone(learner: Learner, episodes: list[Episode], deciding: list[np.ndarray], epochs: int, lr: float,
          batch: int, rng: np.random.Generator) -> list[float]:
    """Fit the agent network to the teacher's choices; returns the mean loss of each epoch."""
    optimizer = torch.optim.Adam(learner.agent.parameters(), lr=lr)
    losses = []
    for _ in range(epochs):
        order = rng.permutation(len(episodes))
        epoch = []
        for start in range(0, len(order), batch):
            idx = order[start:start + batch]
            steps = max(len(episodes[i].actions) for i in idx)
            n, size = episodes[idx[0]].obs.shape[1], episodes[idx[0]].obs.shape[2]
            obs = np.zeros((len(idx), steps + 1, n, size), np.float32)
            actions = np.zeros((len(idx), steps, n), np.int64)
            avail = np.zeros((len(idx), steps, n, learner.n_actions), np.int8)
            who = np.zeros((len(idx), steps, n), bool)
            for j, i in enumerate(idx):
                t = len(episodes[i].actions)
                obs[j, :t + 1] = episodes[i].obs
                actions[j, :t] = episodes[i].actions
                avail[j, :t] = episodes[i].avail[:t]
                who[j, :t] = deciding[i]
            q = learner.q_values(learner.agent, torch.as_tensor(obs), torch.as_tensor(actions))[:, :-1]
            logits = q.masked_fill(torch.as_tensor(avail) == 0, -1e9)
            mask = torch.as_tensor(who)
            loss = F.cross_entropy(logits[mask], torch.as_tensor(actions)[mask])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            epoch.append(float(loss.detach()))
        losses.append(float(np.mean(epoch)))
    learner.sync_targets()
    return losses
