"""Engine behaviour on toy mines: queues, single lanes, breakdowns, closures, fuel."""

from dataclasses import replace

import numpy as np
import pytest

from pitfleet.dispatch import GreedyDispatcher, RandomDispatcher
from pitfleet.mine import CATALOGUE, Depot, DumpPoint, Events, FleetEntry, FuelBay, LoadingPoint, Mine
from pitfleet.sim import Decision, Engine, SimConfig, SimView, TruckState, simulate

from ..mine.helpers import find, grid_from_ascii

TRUCK = CATALOGUE["class_90t"]


NO_EVENTS = Events(service_time_cv=0.0)


def make_mine(art, events=NO_EVENTS, trucks=2, fuel=False, tank=None):
    truck = TRUCK if tank is None else replace(TRUCK, fuel_tank_l=tank)
    return Mine(
        name="toy",
        grid=grid_from_ascii(art, cell_size_m=25.0),
        loaders=(LoadingPoint("A", "Shovel A", find(art, "A"), "ore", bucket_t=30.0, pass_time_s=30.0,
                              spot_time_s=40.0),),
        dumps=(DumpPoint("D", "Crusher D", find(art, "D"), "crusher", dump_time_s=50.0, bays=2),),
        fuel_bays=(FuelBay("F", "Fuel F", find(art, "F")),) if fuel else (),
        depot=Depot("Z", "Depot", find(art, "Z")) if "Z" in art else None,
        truck_types=(truck,),
        fleet=(FleetEntry(truck.name, trucks),),
        events=events,
    )


class Always:
    """Sends every empty truck to A and every loaded truck to D."""

    name = "always"

    def reset(self, rng):
        pass

    def decide(self, view, trucks):
        out = {}
        for i in trucks:
            target = "D" if view.truck(i).loaded else "A"
            out[i] = Decision(target) if target in view.legal_sites(i) else Decision(None)  # wait out closures
        return out


def run(engine, dispatcher, check=None):
    view = SimView(engine)
    dispatcher.reset(np.random.default_rng(0))
    while True:
        trucks = engine.run_until_decision()
        if engine.done:
            return engine
        engine.apply(dispatcher.decide(view, trucks))
        if check:  # decisions start legs: look again once they have
            check(engine)


QUEUE_ART = """
#########
#ZA....D#
#########
"""


def test_second_of_two_trucks_arriving_together_waits_exactly_the_first_service():
    mine = make_mine(QUEUE_ART)
    engine = Engine(mine, SimConfig(hours=0.05, spawn="depot", headway_s=0.0))
    engine.apply({0: Decision("A"), 1: Decision("A")})
    # Both drive one cell to A and arrive at the same instant; run until the first is loaded.
    while engine.trucks[0].loads + engine.trucks[1].loads < 1:
        engine.run_until_decision()
        if engine.pending():
            engine.apply({i: Decision("D") for i in engine.pending()})
    first, second = sorted(engine.trucks, key=lambda t: t.time_in_state[TruckState.QUEUE_LOAD])
    service = 40.0 + 4 * 30.0  # spot + ceil(90.7 / 30) passes of 30 s
    assert first.time_in_state[TruckState.QUEUE_LOAD] == 0.0
    engine.run_until_decision()
    assert second.time_in_state[TruckState.QUEUE_LOAD] + (
        engine.now - second.state_since if second.state == TruckState.QUEUE_LOAD else 0.0
    ) == pytest.approx(service)


SINGLE_LANE_ART = """
##############################
#A.::::::::::::::::::::::::.D#
##############################
"""


def occupants_by_segment(engine):
    out: dict[int, set[int]] = {}
    for truck in engine.trucks:
        if truck.state in (TruckState.TRAVEL_EMPTY, TruckState.TRAVEL_LOADED) and truck.lane_wait_since < 0 \
                and truck.hops and truck.hop_i < len(truck.hops) and truck.hop_times \
                and truck.hop_times[0] <= engine.now < truck.hop_times[-1]:
            edge, _ = truck.hops[truck.hop_i]
            out.setdefault(edge >> 1, set()).add(edge & 1)
    return out


def instrumented(engine, check):
    handle = engine._handle

    def wrapped(kind, a, b):
        handle(kind, a, b)
        check(engine)

    engine._handle = wrapped
    return engine


def test_opposing_trucks_never_meet_on_a_single_lane_and_nothing_stalls():
    mine = make_mine(SINGLE_LANE_ART, trucks=8)
    mine = replace(mine, loaders=(replace(mine.loaders[0], bays=3),))
    engine = Engine(mine, SimConfig(hours=4, seed=3))
    single = [seg.index for seg in engine.graph.segments if seg.lanes == 1]
    assert single
    seen_directions = set()

    def check(e):
        for seg, directions in occupants_by_segment(e).items():
            if seg in single:
                assert len(directions) == 1, f"opposing trucks inside single-lane segment {seg} at {e.now}"
                seen_directions.update(directions)

    run(instrumented(engine, check), Always(), check)
    result = engine.trucks
    assert sum(t.dumps for t in result) > 20  # traffic kept flowing both ways
    assert seen_directions == {0, 1}
    assert sum(t.congestion_s for t in result) > 0  # and trucks did wait for the lane


def test_time_never_goes_back_and_state_times_add_up():
    mine = make_mine(SINGLE_LANE_ART, trucks=4, events=Events(truck_mtbf_h=1.0, truck_mttr_h=0.2))
    engine = Engine(mine, SimConfig(hours=3, seed=1))
    times = []
    run(instrumented(engine, lambda e: times.append(e.now)), Always())
    assert times == sorted(times)
    for truck in engine.trucks:
        assert truck.time_in_state.sum() == pytest.approx(engine.end_s)


LOOP_ART = """
###########
#Z.A....D.#
#.#######.#
#.........#
###########
"""


def test_breakdowns_happen_at_the_seeded_rate():
    mtbf, mttr = 2.0, 0.5
    mine = make_mine(LOOP_ART, trucks=8, events=Events(truck_mtbf_h=mtbf, truck_mttr_h=mttr, service_time_cv=0.0))
    result = simulate(mine, Always(), SimConfig(hours=100, seed=5))
    # Failures arrive at 1 / MTBF per working hour; a truck works about MTBF / (MTBF + MTTR) of the time.
    expected = 8 * 100 / (mtbf + mttr)
    assert result.truck_breakdowns == pytest.approx(expected, rel=0.15)
    assert result.truck_availability == pytest.approx(mtbf / (mtbf + mttr), abs=0.05)


def test_shovel_breakdowns_release_the_queue():
    mine = make_mine(LOOP_ART, trucks=6, events=Events(shovel_mtbf_h=1.0, shovel_mttr_h=0.25, service_time_cv=0.0))
    result = simulate(mine, Always(), SimConfig(hours=50, seed=2))
    assert result.shovel_breakdowns == pytest.approx(50 / 1.25, rel=0.3)
    assert result.tons_delivered > 0


def test_closures_happen_at_the_seeded_rate_and_no_truck_enters_a_closed_road():
    rate = 2.0
    mine = make_mine(LOOP_ART, trucks=5, events=Events(closure_rate_per_h=rate, closure_duration_min=10.0,
                                                        service_time_cv=0.0))
    engine = Engine(mine, SimConfig(hours=50, seed=4))
    n = len(engine.closure_schedule)
    assert n == pytest.approx(rate * 50, abs=4 * np.sqrt(rate * 50))
    durations = [end - start for start, end, _ in engine.closure_schedule]
    assert np.mean(durations) == pytest.approx(600.0, rel=0.3)
    enter = engine._enter

    def guarded(truck, lane, edge, start, t):
        assert not (engine.closed[edge >> 1] and start == 0), "a truck entered a closed segment"
        enter(truck, lane, edge, start, t)

    engine._enter = guarded
    run(engine, Always())
    assert engine.closures == n
    assert sum(t.dumps for t in engine.trucks) > 50  # they went round the other way


def test_trucks_reroute_around_a_closure():
    mine = make_mine(LOOP_ART, trucks=1)
    engine = Engine(mine, SimConfig(hours=1, spawn="depot"))
    top = next(s.index for s in engine.graph.segments if any(tuple(c) == (1, 5) for c in s.cells))
    engine._on_closure_start(top)
    engine.apply({0: Decision("A")})
    engine.run_until_decision()
    engine.apply({0: Decision("D")})
    route = engine.trucks[0].hops
    assert all(edge >> 1 != top for edge, _ in route)


def test_fuel_never_runs_out_and_trucks_refuel():
    art = """
    ###########
    #A...F...D#
    #.#######.#
    #.........#
    ###########
    """
    mine = make_mine(art, trucks=4, fuel=True, tank=120.0)
    engine = Engine(mine, SimConfig(hours=8, seed=0))
    low = []
    run(instrumented(engine, lambda e: low.append(min(t.fuel_l for t in e.trucks))), Always())
    assert min(low) >= 0.0
    assert sum(t.ran_dry for t in engine.trucks) == 0
    assert engine.refuels > 5


def test_illegal_decisions_raise_and_change_nothing():
    mine = make_mine(QUEUE_ART)
    engine = Engine(mine, SimConfig(hours=1, spawn="depot"))
    with pytest.raises(ValueError, match="cannot go to D"):
        engine.apply({0: Decision("D"), 1: Decision("A")})  # empty trucks cannot dump
    with pytest.raises(ValueError, match="got none"):
        engine.apply({0: Decision("A")})
    with pytest.raises(ValueError, match="not a loader, dump or fuel bay"):
        engine.apply({0: Decision("Q"), 1: Decision("A")})
    with pytest.raises(ValueError, match="route 2 does not exist"):
        engine.apply({0: Decision("A", 2), 1: Decision("A")})
    assert engine.pending() == [0, 1]
    engine.apply({0: Decision("A"), 1: Decision(None)})
    assert engine.pending() == []


def test_random_spawn_mid_segment_routes_from_both_ends():
    mine = make_mine(LOOP_ART, trucks=12)
    engine = Engine(mine, SimConfig(hours=2, seed=9))
    assert any(t.spawn_segment is not None for t in engine.trucks)
    run(engine, RandomDispatcher())
    assert sum(t.dumps for t in engine.trucks) > 0


def test_greedy_picks_the_nearest_loader():
    art = """
    #############
    #B.........D#
    #.#########.#
    #.....A.....#
    #############
    """
    grid = grid_from_ascii(art, cell_size_m=25.0)
    mine = Mine(
        name="two loaders", grid=grid,
        loaders=(LoadingPoint("A", "A", find(art, "A"), "ore", 30.0, 30.0),
                 LoadingPoint("B", "B", find(art, "B"), "ore", 30.0, 30.0)),
        dumps=(DumpPoint("D", "D", find(art, "D"), "crusher"),),
        truck_types=(TRUCK,), fleet=(FleetEntry(TRUCK.name, 1),),
    )
    engine = Engine(mine, SimConfig(hours=1, seed=0))
    engine.trucks[0].node = engine.graph.node_at(find(art, "D"))
    engine.trucks[0].spawn_segment = None
    decisions = GreedyDispatcher().decide(SimView(engine), [0])
    view = SimView(engine)
    assert view.travel_time_s(0, "A") != view.travel_time_s(0, "B")
    nearest = min(("A", "B"), key=lambda s: view.travel_time_s(0, s))
    assert decisions == {0: Decision(nearest, 0)}


def test_trucks_waiting_at_a_single_lane_that_closes_decide_from_its_node():
    # Regression: a truck queued for a single lane had no node when the lane closed under it.
    mine = make_mine(SINGLE_LANE_ART, trucks=8)
    mine = replace(mine, loaders=(replace(mine.loaders[0], bays=3),))
    engine = Engine(mine, SimConfig(hours=2, seed=3))
    single = next(seg.index for seg in engine.graph.segments if seg.lanes == 1)
    closed_once = []

    def check(e):
        waiting = sum(len(w) for w in e.lanes[single].waiting)
        if waiting and not closed_once:
            closed_once.append(e.now)
            e._on_closure_start(single)
            e._on_closure_end(single)
        for i in e.pending():
            truck = e.trucks[i]
            assert truck.node >= 0 or truck.spawn_segment is not None

    run(instrumented(engine, check), Always(), check)
    assert closed_once


def test_a_truck_that_breaks_while_waiting_for_a_lane_decides_from_its_node_after_repair():
    mine = make_mine(SINGLE_LANE_ART, trucks=8, events=Events(service_time_cv=0.0, truck_mtbf_h=0.3,
                                                              truck_mttr_h=0.05))
    mine = replace(mine, loaders=(replace(mine.loaders[0], bays=3),))
    engine = Engine(mine, SimConfig(hours=4, seed=2))
    broke_waiting = []
    fail = engine._on_truck_fail

    def on_fail(truck):
        if truck.lane_wait_since >= 0:
            broke_waiting.append(truck.index)
        fail(truck)

    engine._on_truck_fail = on_fail

    def check(e):
        for i in e.pending():
            assert e.trucks[i].node >= 0 or e.trucks[i].spawn_segment is not None

    run(instrumented(engine, check), Always(), check)
    assert broke_waiting


def test_positions_stay_on_the_road_after_the_shift_ends_with_trucks_waiting_at_lanes():
    # Regression: a truck waiting for a single lane when the shift ended was placed with the cell times of
    # its previous segment (wrong cell, or IndexError).
    from pitfleet.dispatch import make_dispatcher
    from pitfleet.mine import preset

    mine = preset("moderate", 1).with_fleet_size(20)
    checked = 0
    for seed in range(8):
        engine = Engine(mine, SimConfig(hours=2, seed=seed))
        finish = engine._finish
        waiting: list = []

        def record(finish=finish, engine=engine, waiting=waiting):
            waiting.extend(t for t in engine.trucks if t.lane_wait_since >= 0)
            finish()

        engine._finish = record
        run(engine, make_dispatcher("random"))
        for truck in waiting:
            assert engine.position(truck) == truck.cell  # it stands at the node before the lane
            checked += 1
    assert checked


CRUSHER_ART = """
##########
#ZA.....D#
##########
"""


def test_a_crusher_takes_no_more_than_its_throughput_from_the_first_dump():
    # 100 t/h and 90.7 t loads: the crusher accepts a load every 90.7 / 100 h = 3,265.2 s, counting from the
    # start of the shift, so a 2-hour shift (200 t) holds 2 loads (181.4 t; the second starts at 6,530.4 s and
    # is tipped 50 s later). A first dump that starts free (about a minute in) makes it 3 loads, 272.1 t.
    mine = make_mine(CRUSHER_ART, trucks=4)
    mine = replace(
        mine,
        loaders=(LoadingPoint("A", "Loader A", find(CRUSHER_ART, "A"), "ore", dig_rate_tph=20000.0, bays=2,
                              spot_time_s=10.0),),
        dumps=(DumpPoint("D", "Crusher D", find(CRUSHER_ART, "D"), "crusher", dump_time_s=50.0,
                         throughput_tph=100.0),),
    )
    engine = Engine(mine, SimConfig(hours=2.0, spawn="depot", seed=0))
    run(engine, Always())
    crusher = engine.sites["D"]
    assert crusher.services == 2
    assert crusher.tons == pytest.approx(2 * 90.7)
    assert crusher.tons <= 100.0 * 2.0


def test_the_small_quarry_crusher_holds_its_limit_over_a_shift():
    # The example's 1,200 t/h crusher took 9,612.7 t in 8 hours with 12 trucks under greedy dispatch.
    from pathlib import Path

    from pitfleet.dispatch import make_dispatcher
    from pitfleet.mine import load_mine

    mine = load_mine(Path(__file__).resolve().parents[2] / "examples" / "small-quarry.toml").with_fleet_size(12)
    crusher = next(d for d in mine.dumps if d.throughput_tph)
    assert crusher.throughput_tph == 1200.0
    engine = Engine(mine, SimConfig(hours=8.0, seed=0))
    run(engine, make_dispatcher("greedy"))
    assert engine.sites[crusher.symbol].tons <= 1200.0 * 8.0
