"""Episode replay: preallocated arrays of whole episodes, padded to the step cap, with a ``filled`` mask."""

from __future__ import annotations

import mmap
from dataclasses import dataclass

import numpy as np
import torch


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
    teacher: np.ndarray | None = None  # (T, n) the teacher's action per truck and step, -1 = no label


def _lazy_zeros(shape: tuple[int, ...], dtype: type[np.generic]) -> np.ndarray:
    """Zeros whose memory the system gives page by page (4 KB) as they are written.

    ``np.zeros`` asks for transparent huge pages on large arrays, so writing one value makes 2 MB resident; the
    replay writes only the steps its episodes had (often half of the step cap), and with huge pages nearly all
    of it would be resident anyway.
    """
    size = int(np.prod(shape)) * np.dtype(dtype).itemsize
    if size < 2**22 or not hasattr(mmap, "MADV_NOHUGEPAGE"):
        return np.zeros(shape, dtype=dtype)
    block = mmap.mmap(-1, size)  # anonymous memory: zeros, given by the kernel when first written
    block.madvise(mmap.MADV_NOHUGEPAGE)
    return np.frombuffer(block, dtype=dtype).reshape(shape)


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
                       + max_steps * n_agents * 8 + max_steps * 4 * 4 + max_steps * n_agents * 2)
        self.capacity = max(1, int(capacity_mb * 2**20 // per_episode))
        self.bytes_per_episode = per_episode
        self.max_steps = max_steps
        c = self.capacity
        self.obs = _lazy_zeros((c, t1, n_agents, obs_size), np.float32)
        self.state = _lazy_zeros((c, t1, state_size), np.float32)
        self.avail = _lazy_zeros((c, t1, n_agents, n_actions), np.int8)
        self.actions = np.zeros((c, max_steps, n_agents), dtype=np.int64)
        self.rewards = np.zeros((c, max_steps), dtype=np.float32)
        self.terminated = np.zeros((c, max_steps), dtype=np.float32)
        self.filled = np.zeros((c, max_steps), dtype=np.float32)
        self.dt = np.zeros((c, max_steps), dtype=np.float32)
        self.teacher = np.full((c, max_steps, n_agents), -1, dtype=np.int16)  # the margin loss's labels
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
        self._clear_after(i, steps)
        self.obs[i, :steps + 1] = episode.obs[:steps + 1]
        self.state[i, :steps + 1] = episode.state[:steps + 1]
        self.avail[i, :steps + 1] = episode.avail[:steps + 1]
        self.actions[i, :steps] = episode.actions[:steps]
        self.rewards[i, :steps] = episode.rewards[:steps]
        self.terminated[i, :steps] = episode.terminated[:steps]
        self.dt[i, :steps] = episode.dt[:steps]
        self.filled[i, :steps] = 1.0
        self.teacher[i, :steps] = episode.teacher[:steps] if episode.teacher is not None else -1
        self.lengths[i] = steps
        self.next = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def _clear_after(self, i: int, steps: int) -> None:
        """Zero slot ``i`` after its first ``steps`` steps (-1: all of it), where an episode stored there wrote.

        Padding is zero, and the arrays start as zeros that the system has not yet given memory to: only the
        steps episodes really had are ever written, so a replay of short episodes takes the memory of what it
        holds, not of its ``capacity`` x ``max_steps`` (about half at the default step cap of twice the longest
        shift).
        """
        if i >= self.size:  # never written
            return
        old = int(self.lengths[i])
        if old > steps:  # steps = -1: the whole slot
            for name in ("obs", "state", "avail"):
                getattr(self, name)[i, steps + 1:old + 1] = 0
            for name in ("actions", "rewards", "terminated", "filled", "dt"):
                getattr(self, name)[i, max(steps, 0):old] = 0
            self.teacher[i, max(steps, 0):old] = -1  # the labels' padding: no label

    def sample(self, batch: int, window: int = 0, burn_in: int = 0) -> dict[str, np.ndarray]:
        """``batch`` stored episodes (with replacement if fewer are stored), or windows of them.

        Args:
            batch: episodes (or windows) per batch.
            window: 0 for whole episodes, cut to their longest length; else a window of this many steps
                starting at a uniformly drawn step of each episode (running past the end reads padding).
            burn_in: steps before a window's start included to warm up the recurrent state; their
                ``filled`` is 0, so they never enter the loss.

        Returns:
            Arrays by name (``obs``, ``state``, ``avail`` with one more step than the others), plus ``last0``:
            each truck's action just before the first step (-1 at an episode's start).
        """
        index = self.rng.choice(self.size, size=batch, replace=self.size < batch)
        if window <= 0:
            steps = int(self.lengths[index].max())
            return {
                "obs": self.obs[index, :steps + 1], "state": self.state[index, :steps + 1],
                "avail": self.avail[index, :steps + 1], "actions": self.actions[index, :steps],
                "rewards": self.rewards[index, :steps], "terminated": self.terminated[index, :steps],
                "filled": self.filled[index, :steps], "dt": self.dt[index, :steps],
                "teacher": self.teacher[index, :steps].astype(np.int64),
                "last0": np.full((batch, self.actions.shape[2]), -1, dtype=np.int64),
            }
        lengths = self.lengths[index]
        # Windows may hang over the episode's start (and are cut there), so every step is in a window with
        # the same probability; starting only inside it would under-sample the first steps.
        raw = np.floor(self.rng.random(batch) * (lengths + window - 1)).astype(np.int64) - (window - 1)
        start = np.maximum(raw, 0)  # first step that enters the loss
        end = raw + window
        first = np.maximum(start - burn_in, 0)
        span = burn_in + window
        pos = first[:, None] + np.arange(span)[None, :]  # (B, span)
        real: np.ndarray = pos < self.max_steps
        clipped = np.minimum(pos, self.max_steps - 1)
        rows = index[:, None]
        after = np.minimum(first[:, None] + np.arange(span + 1)[None, :], self.max_steps)  # T+1 entries
        in_window = (pos >= start[:, None]) & (pos < end[:, None])
        filled = self.filled[rows, clipped] * real * in_window
        last0 = np.where(first[:, None] > 0, self.actions[index, np.maximum(first - 1, 0)], -1)
        return {
            "obs": self.obs[rows, after], "state": self.state[rows, after], "avail": self.avail[rows, after],
            "actions": self.actions[rows, clipped] * real[..., None], "rewards": self.rewards[rows, clipped] * real,
            "terminated": self.terminated[rows, clipped] * real, "filled": filled.astype(np.float32),
            "dt": self.dt[rows, clipped] * real, "last0": last0.astype(np.int64),
            "teacher": np.where(real[..., None], self.teacher[rows, clipped], -1).astype(np.int64),
        }

    def state_dict(self) -> dict:
        """Everything needed to restore the buffer exactly (only the stored episodes).

        The arrays are tensors over the buffer's own memory, not copies (a full default replay is 512 MB, and a
        checkpoint of it should not double that): they change with the next ``insert``, so save them first.
        """
        n = self.size
        return {"next": self.next, "size": n, "rng": self.rng.bit_generator.state,
                **{name: torch.from_numpy(getattr(self, name)[:n]) for name in
                   ("obs", "state", "avail", "actions", "rewards", "terminated", "filled", "dt", "lengths",
                    "teacher")}}

    def load_state_dict(self, data: dict) -> None:
        """Restore from ``state_dict``."""
        n = int(data["size"])
        if n > self.capacity:
            raise ValueError(f"checkpoint holds {n} episodes but the buffer has room for {self.capacity}; "
                             "raise buffer_mb")
        lengths = np.asarray(data["lengths"], dtype=np.int64)
        for i in range(n):  # the stored steps only (the rest is padding, zero), as ``insert`` writes them
            steps = int(lengths[i])
            self._clear_after(i, steps)
            for name in ("obs", "state", "avail"):
                getattr(self, name)[i, :steps + 1] = np.asarray(data[name][i, :steps + 1])
            for name in ("actions", "rewards", "terminated", "filled", "dt"):
                getattr(self, name)[i, :steps] = np.asarray(data[name][i, :steps])
            # older checkpoints have no labels
            self.teacher[i, :steps] = np.asarray(data["teacher"][i, :steps]) if "teacher" in data else -1
        for i in range(n, self.size):  # slots beyond the checkpoint's episodes: back to padding
            self._clear_after(i, -1)
        self.lengths[:] = 0
        self.lengths[:n] = lengths
        self.size, self.next = n, int(data["next"])
        self.rng.bit_generator.state = data["rng"]
