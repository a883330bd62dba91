"""Grid mode: trucks pick their next cell at every cell; capacity, deadlocks, fuel and KPIs still hold."""

from dataclasses import replace

import numpy as np
import pytest

from pitfleet.dispatch import make_dispatcher
from pitfleet.mine import preset
from pitfleet.sim import Decision, Engine, GridEngine, SimConfig, SimView, make_engine, simulate

from .test_engine import SINGLE_LANE_ART, make_mine


def run_checked(engine, dispatcher):
    """Run a shift, checking after every event that no cell holds more trucks than it may."""
    view = SimView(engine)
    dispatcher.reset(np.random.default_rng(engine.policy_seed))
    handle = engine._handle
    peaks = []

    def wrapped(kind, a, b):
        handle(kind, a, b)
        assert np.all(engine.occupancy <= engine.capacity), f"cell over capacity at {engine.now}"
        assert np.all(engine.occupancy >= 0)
        # occupancy counts every truck exactly once in the cell it holds or is driving into
        assert engine.occupancy.sum() == len(engine.trucks) + sum(
            1 for t in engine.trucks if t.grid_target is not None and not t.grid_left)
        peaks.append(int(engine.occupancy[engine.capacity == 1].max(initial=0)))

    engine._handle = wrapped
    while True:
        trucks = engine.run_until_decision()
        if engine.done:
            return peaks
        engine.apply(dispatcher.decide(view, trucks))


@pytest.mark.parametrize("difficulty", ["simple", "moderate", "difficult"])
@pytest.mark.parametrize("policy", ["greedy", "random"])
def test_grid_shift_invariants(difficulty, policy):
    mine = preset(difficulty, 2)
    engine = make_engine(mine, SimConfig(hours=2, seed=4, mode="grid"))
    assert isinstance(engine, GridEngine)
    run_checked(engine, make_dispatcher(policy))
    for truck in engine.trucks:
        assert truck.time_in_state.sum() == pytest.approx(engine.end_s)
        assert truck.fuel_l >= 0
        assert truck.ran_dry == 0
        assert mine.grid.is_road(*truck.cell)
    if policy == "greedy":
        assert sum(t.dumps for t in engine.trucks) > 0


def test_grid_greedy_moves_about_as_much_ore_as_dispatch_greedy():
    # Same world, same policy idea: cell-by-cell greedy should not be far off segment-level greedy.
    mine = preset("moderate", 1)
    grid = simulate(mine, make_dispatcher("greedy"), SimConfig(hours=4, seed=2, mode="grid"))
    dispatch = simulate(mine, make_dispatcher("greedy"), SimConfig(hours=4, seed=2))
    assert grid.tons_delivered == pytest.approx(dispatch.tons_delivered, rel=0.25)
    assert grid.tons_delivered > 0


def test_nose_to_nose_on_a_single_lane_is_resolved_and_traffic_flows():
    mine = make_mine(SINGLE_LANE_ART, trucks=8)
    mine = replace(mine, loaders=(replace(mine.loaders[0], bays=3),))  # so loaded trucks leave in bunches
    engine = GridEngine(mine, SimConfig(hours=3, seed=5, mode="grid"))
    run_checked(engine, make_dispatcher("greedy"))
    assert engine.deadlocks_resolved > 0
    assert sum(t.dumps for t in engine.trucks) > 10
    assert sum(t.congestion_s for t in engine.trucks) > 0
    # a single-lane cell never held two trucks (checked after every event by run_checked)


def test_grid_same_seed_same_kpis():
    mine = preset("difficult", 5)
    a = simulate(mine, make_dispatcher("random"), SimConfig(hours=1, seed=8, mode="grid"))
    b = simulate(mine, make_dispatcher("random"), SimConfig(hours=1, seed=8, mode="grid"))
    assert a.to_json() == b.to_json()


def test_grid_decisions_are_checked():
    mine = make_mine(SINGLE_LANE_ART, trucks=1)
    engine = GridEngine(mine, SimConfig(hours=1, seed=0, mode="grid"))
    view = SimView(engine)
    truck = engine.trucks[0]
    moves = view.legal_moves(0)
    assert moves and all(abs(r - truck.cell[0]) + abs(c - truck.cell[1]) == 1 for r, c in moves)
    with pytest.raises(ValueError, match="cannot drive into"):
        engine.apply({0: Decision(cell=(0, 0))})
    with pytest.raises(ValueError, match="not a site"):
        engine.apply({0: Decision("A")})
    assert engine.pending() == [0]
    engine.apply({0: Decision(cell=moves[0])})
    assert engine.pending() == []
    engine.run_until_decision()
    assert engine.trucks[0].cell == moves[0]


def test_cell_helpers_refuse_dispatch_mode():
    engine = Engine(make_mine(SINGLE_LANE_ART, trucks=1), SimConfig(hours=1))
    with pytest.raises(TypeError, match="grid"):
        SimView(engine).legal_moves(0)
