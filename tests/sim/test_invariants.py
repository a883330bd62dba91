"""Invariants on every preset, determinism and common random numbers."""

import subprocess
import sys
from collections import Counter

import numpy as np
import pytest

from pitfleet.dispatch import make_dispatcher
from pitfleet.mine import DIFFICULTIES, preset
from pitfleet.sim import Engine, SimConfig, TruckState, simulate

CASES = [(d, t, p) for d in DIFFICULTIES for t in (1, 8) for p in ("greedy", "random")]


@pytest.mark.parametrize(("difficulty", "test_set", "policy"), CASES, ids=[f"{d}-{t}-{p}" for d, t, p in CASES])
def test_shift_invariants(difficulty, test_set, policy):
    mine = preset(difficulty, test_set)
    engines = []
    result = simulate(mine, make_dispatcher(policy), SimConfig(hours=4, seed=1, trace_interval_s=30.0),
                      engine_out=engines)
    engine = engines[0]
    trucks = engine.trucks
    # tons delivered = payload x dump events
    assert result.tons_delivered == pytest.approx(sum(t.dumps * t.kind.payload_t for t in trucks))
    assert result.cycles == sum(t.dumps for t in trucks) == sum(result.dumps_by_site.values())
    assert sum(result.loads_by_site.values()) == sum(t.loads for t in trucks)
    for symbol, arrivals in result.arrivals_by_site.items():
        assert arrivals >= result.loads_by_site.get(symbol, 0) + result.dumps_by_site.get(symbol, 0)
    assert result.tons_delivered > 0
    # every truck is in exactly one state at every moment: its state times add up to the shift
    for truck in trucks:
        assert truck.time_in_state.sum() == pytest.approx(engine.end_s)
        assert truck.fuel_l >= 0
    assert result.ran_dry == 0
    # trace: time moves forward, and no road cell holds more trucks than it has lanes
    times = np.array(engine.trace_times)
    assert np.all(np.diff(times) > 0)
    node_cells = {(int(r), int(c)) for r, c in engine.graph.node_cells}
    lanes = mine.grid.lanes
    joined = [truck.joined_s for truck in trucks]
    for t, row in zip(engine.trace_times, engine.trace_rows, strict=True):
        # Trucks spawned inside a segment join the traffic at their first node (see the engine's docstring).
        counts = Counter((int(r), int(c)) for i, (r, c, _) in enumerate(row) if t >= joined[i])
        for cell, n in counts.items():
            assert mine.grid.is_road(*cell)
            if cell not in node_cells:  # junctions and sites hold any number of trucks
                assert n <= lanes[cell], f"{n} trucks in {cell} with {lanes[cell]} lane(s)"
        assert set(row[:, 2]) <= {int(s) for s in TruckState}
    # the engine's running totals (the env's reward reads them) agree with the KPIs
    assert engine.waiting_s() / 60.0 == pytest.approx(result.wait_total_min, rel=1e-9, abs=1e-6)
    assert engine.fuel_used_l == pytest.approx(result.fuel_l)
    # KPI sanity
    assert 0 <= result.truck_utilisation <= 1
    assert all(0 <= u <= 1 for u in result.shovel_utilisation.values())
    assert result.fuel_l > 0 and result.distance_km > 0


def test_same_seed_same_kpis_and_another_seed_differs():
    mine = preset("difficult", 3)
    a = simulate(mine, make_dispatcher("random"), SimConfig(hours=3, seed=11))
    b = simulate(mine, make_dispatcher("random"), SimConfig(hours=3, seed=11))
    c = simulate(mine, make_dispatcher("random"), SimConfig(hours=3, seed=12))
    assert a.to_json() == b.to_json()
    assert a.to_json() != c.to_json()


def test_dispatchers_on_one_seed_face_the_same_world():
    mine = preset("difficult", 2)
    one = Engine(mine, SimConfig(hours=8, seed=7))
    two = Engine(mine, SimConfig(hours=8, seed=7))
    assert one.closure_schedule == two.closure_schedule and one.closure_schedule
    assert [t.cell for t in one.trucks] == [t.cell for t in two.trucks]
    assert [t.fuel_l for t in one.trucks] == [t.fuel_l for t in two.trucks]
    # breakdown and service-time streams belong to each truck and site, not to the dispatcher
    a = simulate(mine, make_dispatcher("greedy"), SimConfig(hours=8, seed=7))
    b = simulate(mine, make_dispatcher("random"), SimConfig(hours=8, seed=7))
    assert a.road_closures == b.road_closures


def test_spawn_at_depot():
    mine = preset("moderate", 1)
    engine = Engine(mine, SimConfig(hours=1, spawn="depot"))
    assert {t.cell for t in engine.trucks} == {mine.depot.cell}


def test_rescaled_fleets_run():
    mine = preset("moderate", 1).with_fleet_size(30)
    result = simulate(mine, make_dispatcher("greedy"), SimConfig(hours=1, seed=0))
    assert result.trucks == 30


def test_importing_the_simulator_does_not_import_torch():
    code = ("import sys, pitfleet.sim, pitfleet.dispatch, pitfleet.env, pitfleet.experiments, pitfleet.cli; "
            "sys.exit(1 if 'torch' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_kpis_stay_within_the_shift_for_a_crowded_short_shift():
    # Regression: follower delays running past the end of the shift were counted in full (utilisation < 0).
    mine = preset("simple", 1).with_fleet_size(300)
    result = simulate(mine, make_dispatcher("greedy"), SimConfig(hours=0.02, seed=0))
    assert 0 <= result.truck_utilisation <= 1
    assert result.wait_total_min <= 300 * 0.02 * 60 + 1e-6
