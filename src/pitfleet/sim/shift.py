"""Run a whole shift with a dispatcher: the fast path (no environment in between)."""

from __future__ import annotations

import numpy as np

from pitfleet.errors import ConfigError
from pitfleet.mine.model import Mine
from pitfleet.mine.routing import Router
from pitfleet.sim.dispatcher import Dispatcher
from pitfleet.sim.engine import Engine
from pitfleet.sim.grid_engine import GridEngine
from pitfleet.sim.kpis import ShiftResult, shift_result
from pitfleet.sim.state import SimConfig
from pitfleet.sim.view import SimView


def make_engine(mine: Mine, config: SimConfig | None = None, router: Router | None = None) -> Engine:
    """The engine for ``config.mode``: segment-level dispatch (``Engine``) or cell-level grid (``GridEngine``)."""
    config = config or SimConfig()
    return GridEngine(mine, config, router) if config.mode == "grid" else Engine(mine, config, router)


def simulate(mine: Mine, dispatcher: Dispatcher, config: SimConfig | None = None, router: Router | None = None,
             engine_out: list | None = None) -> ShiftResult:
    """Simulate one shift of ``mine`` under ``dispatcher``.

    Args:
        mine: a validated mine.
        dispatcher: a ``Dispatcher``: ``reset(rng)`` and ``decide(view, trucks) -> {truck: Decision}``.
        config: shift settings; the seed makes the run reproducible.
        router: a router of this mine to reuse across shifts.
        engine_out: if given, the finished Engine is appended to it (for rendering and traces).

    Returns:
        The shift's KPIs.
    """
    config = config or SimConfig()
    modes = getattr(dispatcher, "modes", ("dispatch",))
    if config.mode not in modes:
        name = getattr(dispatcher, "name", type(dispatcher).__name__)
        raise ConfigError(f"policy: {name} decides in {' and '.join(modes)} mode only, not {config.mode} mode; "
                          "use greedy or random in grid mode")
    engine = make_engine(mine, config, router)
    view = SimView(engine)
    dispatcher.reset(np.random.default_rng(engine.policy_seed))
    while True:
        trucks = engine.run_until_decision()
        if engine.done:
            break
        engine.apply(dispatcher.decide(view, trucks))
    if engine_out is not None:
        engine_out.append(engine)
    return shift_result(engine, getattr(dispatcher, "name", type(dispatcher).__name__))
