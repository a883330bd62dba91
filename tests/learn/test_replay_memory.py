"""The replay's memory: it holds what its episodes really had, its checkpoint state is not a copy, and the
contents (padding zero) are those of a replay that zeroes every slot before writing it."""

import numpy as np
import psutil
import pytest
import torch

from pitfleet.learn import Episode, EpisodeBuffer

FIELDS = ("obs", "state", "avail", "actions", "rewards", "terminated", "filled", "dt", "lengths", "teacher")


def episode(steps: int, n: int = 3, obs: int = 4, state: int = 5, actions: int = 6, seed: int = 0) -> Episode:
    rng = np.random.default_rng(seed)
    return Episode(obs=rng.normal(size=(steps + 1, n, obs)).astype(np.float32) + 1,
                   state=rng.normal(size=(steps + 1, state)).astype(np.float32) + 1,
                   avail=np.ones((steps + 1, n, actions), dtype=np.int8),
                   actions=rng.integers(1, actions, size=(steps, n)),
                   rewards=rng.normal(size=steps).astype(np.float32) + 1,
                   terminated=np.eye(1, steps, steps - 1, dtype=np.float32)[0], dt=np.full(steps, 30.0, np.float32))


def reference_contents(capacity: int, max_steps: int, episodes: list[Episode]) -> dict[str, np.ndarray]:
    """What the slots hold when each one is zeroed whole before an episode is written into it."""
    ref = EpisodeBuffer(1.0, max_steps, 3, 4, 5, 6, np.random.default_rng(0))
    out = {name: np.zeros_like(getattr(ref, name)[:capacity]) for name in FIELDS}
    out["teacher"][:] = -1  # the labels' padding (these episodes have none)
    for k, ep in enumerate(episodes):
        i = k % capacity
        steps = min(len(ep.actions), max_steps)
        for name in FIELDS:
            out[name][i] = -1 if name == "teacher" else 0
        for name in ("obs", "state", "avail"):
            out[name][i, :steps + 1] = getattr(ep, name)[:steps + 1]
        for name in ("actions", "rewards", "terminated", "dt"):
            out[name][i, :steps] = getattr(ep, name)[:steps]
        out["filled"][i, :steps] = 1.0
        out["lengths"][i] = steps
    return out


def contents(buffer: EpisodeBuffer) -> dict[str, np.ndarray]:
    return {name: getattr(buffer, name)[:buffer.capacity].copy() for name in FIELDS}


def test_overwritten_slots_keep_zero_padding_and_restore_exactly():
    lengths = [9, 3, 12, 2, 7, 1, 12, 5, 4]  # longer and shorter episodes over the same slots, one cut at 10
    episodes = [episode(t, seed=k) for k, t in enumerate(lengths)]
    buffer = EpisodeBuffer(0.005, 10, 3, 4, 5, 6, np.random.default_rng(0))
    capacity = buffer.capacity
    assert 2 <= capacity < len(lengths)
    for ep in episodes:
        buffer.insert(ep)
    want = reference_contents(capacity, 10, episodes)
    for name in FIELDS:
        assert np.array_equal(contents(buffer)[name], want[name]), name
    state = buffer.state_dict()
    # into a fresh replay, and into one that holds other (longer, and more) episodes
    for start in ([], [episode(10, seed=50 + k) for k in range(capacity)]):
        other = EpisodeBuffer(0.005, 10, 3, 4, 5, 6, np.random.default_rng(1))
        for ep in start:
            other.insert(ep)
        other.load_state_dict(state)
        assert (other.size, other.next) == (buffer.size, buffer.next)
        for name in FIELDS:
            assert np.array_equal(contents(other)[name], want[name]), name
    partial = EpisodeBuffer(0.005, 10, 3, 4, 5, 6, np.random.default_rng(0))
    partial.insert(episodes[0])
    other = EpisodeBuffer(0.005, 10, 3, 4, 5, 6, np.random.default_rng(1))
    for ep in episodes:
        other.insert(ep)
    other.load_state_dict(partial.state_dict())  # fewer episodes: the slots beyond are padding again
    assert other.size == 1
    for name in FIELDS:
        assert np.array_equal(contents(other)[name], contents(partial)[name]), name


def test_the_checkpoint_state_of_the_replay_is_not_a_copy():
    buffer = EpisodeBuffer(0.005, 10, 3, 4, 5, 6, np.random.default_rng(0))
    buffer.insert(episode(5))
    state = buffer.state_dict()
    for name in FIELDS:
        assert isinstance(state[name], torch.Tensor) and np.shares_memory(state[name].numpy(), getattr(buffer, name))


@pytest.mark.skipif(not psutil.LINUX, reason="resident memory of untouched zero pages is Linux behaviour")
def test_a_replay_of_short_episodes_takes_the_memory_of_what_it_holds():
    process = psutil.Process()
    before = process.memory_info().rss
    buffer = EpisodeBuffer(128, 1000, 10, 100, 50, 6, np.random.default_rng(0))  # 4 MB an episode: 31 slots
    short = episode(20, n=10, obs=100, state=50)
    for _ in range(2 * buffer.capacity):
        buffer.insert(short)
    grown = process.memory_info().rss - before
    assert buffer.megabytes > 120 and grown < 16 * 2**20, grown / 2**20  # 2% of each slot holds data
