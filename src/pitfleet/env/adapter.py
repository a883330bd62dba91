"""Run a dispatcher through the env: its decisions become env actions (teacher suggestions, env-based tests)."""

from __future__ import annotations

import numpy as np

from pitfleet.env.core import NOOP, MineDispatchEnv
from pitfleet.sim.dispatcher import Dispatcher
from pitfleet.sim.view import SimView


class DispatcherPolicy:
    """Turns a dispatcher (``reset(rng)``, ``decide(view, trucks)``) into env actions.

    Trucks deciding ahead of time (the decision window) get NOOP: the dispatcher decides for them when they
    are free, from what it sees then. Call ``reset(env)`` after every ``env.reset``.

    Args:
        dispatcher: any object with the ``Dispatcher`` protocol.
    """

    def __init__(self, dispatcher: Dispatcher) -> None:
        self.dispatcher = dispatcher
        self.name = getattr(dispatcher, "name", type(dispatcher).__name__)
        self._view: SimView | None = None

    def reset(self, env: MineDispatchEnv) -> None:
        """Start an episode: the dispatcher gets the shift's policy generator, as in ``simulate``."""
        self._view = env.view
        self.dispatcher.reset(np.random.default_rng(env.policy_seed))

    def actions(self, env: MineDispatchEnv) -> np.ndarray:
        """One action per truck for the env's current step."""
        if self._view is None or self._view is not env.view:
            raise ValueError("DispatcherPolicy.reset(env) was not called after env.reset()")
        out = np.full(env.n_agents, NOOP, dtype=np.int64)
        deciding = env.deciding
        if deciding:
            for index, decision in self.dispatcher.decide(self._view, deciding).items():
                out[index] = env.encode(index, decision)
        return out
