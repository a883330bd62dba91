"""Episode replay: preallocated arrays of whole episodes, padded to the step cap, with a ``filled`` mask."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Episode:
    """One episode as arrays (T steps; observations and masks have T + 1 entries: the state after the last
    step is kept so a truncated episode can bootstrap)."""

    obs: np.ndarray  # (T+1, n, obs) float32
    state: np.ndarray  # (T+1, state) float32
    avail: np.ndarray  # (T+1, n, actions) int8
    actions: np.ndarray  # (T, n) int64
    rewards: np.ndarray  # (T,) float32
    terminated: np.ndarray  # (T,) float32
    dt: np.ndarray  # (T,) float32 simulated seconds each step took


class EpisodeBuffer:
    """A ring of whole episodes.

    Args:
        capacity_mb: memory budget; the number of episodes follows from the per-episode size.
        max_steps: step cap of an episode (longer ones are cut there).
        n_agents, obs_size, state_size, n_actions: the env's sizes.
        rng: generator for sampling.
    """

    def __init__(self, capacity_mb: float, max_steps: int, n_agents: int, obs_size: int, state_size: int,
                 n_actions: int, rng: np.random.Generator) -> None:
        t1 = max_steps + 1
        per_episode = (t1 * n_agents * obs_size * 4 + t1 * state_size * 4 + t1 * n_agents * n_actions
                       + max_steps * n_agents * 8 + max_steps * 4 * 4)
        self.capacity = max(1, int(capacity_mb * 2**20 // per_episode))
        self.bytes_per_episode = per_episode
        self.max_steps = max_steps
        c = self.capacity
        self.obs = np.zeros((c, t1, n_agents, obs_size), dtype=np.float32)
        self.state = np.zeros((c, t1, state_size), dtype=np.float32)
        self.avail = np.zeros((c, t1, n_agents, n_actions), dtype=np.int8)
        self.actions = np.zeros((c, max_steps, n_agents), dtype=np.int64)
        self.rewards = np.zeros((c, max_steps), dtype=np.float32)
        self.terminated = np.zeros((c, max_steps), dtype=np.float32)
        self.filled = np.zeros((c, max_steps), dtype=np.float32)
        self.dt = np.zeros((c, max_steps), dtype=np.float32)
        self.lengths = np.zeros(c, dtype=np.int64)
        self.next = 0
        self.size = 0
        self.rng = rng

    @property
    def megabytes(self) -> float:
        """Memory held by the arrays."""
        return self.capacity * self.bytes_per_episode / 2**20

    def insert(self, episode: Episode) -> None:
        """Store an episode, overwriting the oldest when full."""
        i = self.next
        steps = min(len(episode.actions), self.max_steps)
        for name in ("obs", "state", "avail", "actions", "rewards", "terminated", "filled", "dt"):
            getattr(self, name)[i] = 0
        self.obs[i, :steps + 1] = episode.obs[:steps + 1]
        self.state[i, :steps + 1] = episode.state[:steps + 1]
        self.avail[i, :steps + 1] = episode.avail[:steps + 1]
        self.actions[i, :steps] = episode.actions[:steps]
        self.rewards[i, :steps] = episode.rewards[:steps]
        self.terminated[i, :steps] = episode.terminated[:steps]
        self.dt[i, :steps] = episode.dt[:steps]
        self.filled[i, :steps] = 1.0
        self.lengths[i] = steps
        self.next = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch: int) -> dict[str, np.ndarray]:
        """``batch`` stored episodes (with replacement if fewer are stored), cut to their longest length."""
        index = self.rng.choice(self.size, size=batch, replace=self.size < batch)
        steps = int(self.lengths[index].max())
        return {
            "obs": self.obs[index, :steps + 1], "state": self.state[index, :steps + 1],
            "avail": self.avail[index, :steps + 1], "actions": self.actions[index, :steps],
            "rewards": self.rewards[index, :steps], "terminated": self.terminated[index, :steps],
            "filled": self.filled[index, :steps], "dt": self.dt[index, :steps],
        }

    def state_dict(self) -> dict:
        """Everything needed to restore the buffer exactly (only the stored episodes)."""
        n = self.size
        return {"next": self.next, "size": n, "rng": self.rng.bit_generator.state,
                **{name: getattr(self, name)[:n].copy() for name in
                   ("obs", "state", "avail", "actions", "rewards", "terminated", "filled", "dt", "lengths")}}

    def load_state_dict(self, data: dict) -> None:
        """Restore from ``state_dict``."""
        n = int(data["size"])
        if n > self.capacity:
            raise ValueError(f"checkpoint holds {n} episodes but the buffer has room for {self.capacity}; "
                             "raise buffer_mb")
        for name in ("obs", "state", "avail", "actions", "rewards", "terminated", "filled", "dt", "lengths"):
            getattr(self, name)[:n] = data[name]
        self.size, self.next = n, int(data["next"])
        self.rng.bit_generator.state = data["rng"]
