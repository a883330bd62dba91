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


def teacher_episodes(teacher, make_env: Callable[[int | None], MineDispatchEnv], test_sets: Sequence[int | None],
                     seeds: Sequence[int]) -> tuple[list[Episode], list[np.ndarray]]:
    """Run the teacher (any dispatcher) through the env; episodes plus, per episode, (T, n) deciding masks."""
    policy = DispatcherPolicy(teacher)
    episodes, deciding = [], []
    for test_set, seed in zip(test_sets, seeds, strict=True):
        env = make_env(test_set)
        env.reset(int(seed))
        policy.reset(env)
        log: dict[str, list] = {k: [] for k in ("obs", "state", "avail", "actions", "rewards", "terminated", "dt")}
        who = []
        while True:
            log["obs"].append(env.get_obs_array())
            log["state"].append(env.get_state())
            log["avail"].append(env.get_avail_actions())
            actions = policy.actions(env)
            mask = np.zeros(env.n_agents, dtype=bool)
            mask[env.deciding] = True
            who.append(mask)
            reward, terminated, truncated, info = env.step(actions)
            log["actions"].append(actions)
            log["rewards"].append(reward)
            log["terminated"].append(float(terminated))
            log["dt"].append(info["dt_s"])
            if terminated or truncated:
                log["obs"].append(env.get_obs_array())
                log["state"].append(env.get_state())
                log["avail"].append(env.get_avail_actions())
                break
        episodes.append(Episode(
            obs=np.asarray(log["obs"], np.float32), state=np.asarray(log["state"], np.float32),
            avail=np.asarray(log["avail"], np.int8), actions=np.asarray(log["actions"], np.int64),
            rewards=np.asarray(log["rewards"], np.float32), terminated=np.asarray(log["terminated"], np.float32),
            dt=np.asarray(log["dt"], np.float32)))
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
