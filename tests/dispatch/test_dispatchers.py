"""Each dispatcher on hand-made mines, the flow LP against a hand-solved case, and every dispatcher on presets."""

import math

import numpy as np
import pytest

from pitfleet.dispatch import LOOKAHEAD_DISPATCHERS, dispatcher_names, make_dispatcher, solve_flow, upper_bound_tons
from pitfleet.errors import ConfigError
from pitfleet.mine import CATALOGUE, DumpPoint, FleetEntry, LoadingPoint, Mine, preset
from pitfleet.sim import Decision, Engine, SimConfig, SimView, simulate

from ..mine.helpers import find, grid_from_ascii

TRUCK = CATALOGUE["class_90t"]

TWO_SHOVELS = """
#################
#A..Z.........B.#
#.#############.#
#.......D.......#
#################
"""


def two_shovel_mine(trucks=6):
    art = TWO_SHOVELS
    from pitfleet.mine import Depot

    return Mine(
        name="two shovels", grid=grid_from_ascii(art, cell_size_m=25.0),
        loaders=(LoadingPoint("A", "A", find(art, "A"), "ore", bucket_t=30.0, pass_time_s=40.0),
                 LoadingPoint("B", "B", find(art, "B"), "ore", bucket_t=30.0, pass_time_s=40.0)),
        dumps=(DumpPoint("D", "D", find(art, "D"), "crusher", bays=2),),
        depot=Depot("Z", "Depot", find(art, "Z")),
        truck_types=(TRUCK,), fleet=(FleetEntry(TRUCK.name, trucks),),
    )


def queue_at_a(trucks: int = 6) -> tuple[Engine, SimView]:
    """Trucks 1.. have gone to the nearer shovel A and queue there; truck 0 must decide now."""
    engine = Engine(two_shovel_mine(trucks), SimConfig(hours=2, spawn="depot", wait_s=60.0, seed=0))
    engine.apply({0: Decision(None), **{i: Decision("A") for i in range(1, trucks)}})
    while engine.pending() != [0]:
        pending = engine.run_until_decision()
        if pending != [0]:
            engine.apply({i: Decision("A") if i else Decision(None) for i in pending})
    view = SimView(engine)
    assert view.site("A").queue >= 3 and view.travel_time_s(0, "A") < view.travel_time_s(0, "B")
    return engine, view


@pytest.fixture
def long_queue_at_a():
    """Trucks 1..5 have gone to the nearer shovel A and queue there; truck 0 must decide now."""
    return queue_at_a()[1]


@pytest.mark.parametrize(("name", "expected"), [
    ("greedy", "A"), ("shortest_queue", "B"), ("sptf", "B"), ("mtct", "B"), ("auction", "B"),
    ("adaptive_routing", "B"), ("lp_dispatch", "B"),
])
def test_a_free_truck_avoids_the_shovel_with_a_long_queue(long_queue_at_a, name, expected):
    dispatcher = make_dispatcher(name)
    dispatcher.reset(np.random.default_rng(0))
    assert dispatcher.decide(long_queue_at_a, [0])[0].site == expected


def test_fixed_allocation_follows_shovel_productivity():
    art = TWO_SHOVELS
    mine = two_shovel_mine(trucks=9)
    slow = LoadingPoint("B", "B", find(art, "B"), "ore", bucket_t=30.0, pass_time_s=100.0)
    mine = Mine(name=mine.name, grid=mine.grid, loaders=(mine.loaders[0], slow), dumps=mine.dumps,
                depot=mine.depot, truck_types=mine.truck_types, fleet=mine.fleet)
    dispatcher = make_dispatcher("fixed")
    dispatcher.reset(np.random.default_rng(0))
    engine = Engine(mine, SimConfig(hours=1, spawn="depot"))
    plan = dispatcher.allocation(SimView(engine))
    counts = {s: sum(1 for v in plan.values() if v == s) for s in "AB"}
    # A loads 90 t in 3 x 40 s + 30 s spot = 150 s, B in 3 x 100 + 30 = 330 s: 9 trucks split 6 : 3
    assert counts == {"A": 6, "B": 3}
    decisions = dispatcher.decide(SimView(engine), list(range(9)))
    assert all(decisions[i].site == plan[i] for i in range(9))


def test_auction_spreads_trucks_deciding_together():
    engine = Engine(two_shovel_mine(trucks=4), SimConfig(hours=1, spawn="depot"))
    auction = make_dispatcher("auction")
    auction.reset(np.random.default_rng(0))
    sites = [d.site for d in auction.decide(SimView(engine), [0, 1, 2, 3]).values()]
    greedy = [d.site for d in make_dispatcher("greedy").decide(SimView(engine), [0, 1, 2, 3]).values()]
    assert greedy == ["A"] * 4
    assert "B" in sites and "A" in sites  # later bidders see the earlier awards in A's queue


LP_ART = """
#############
#D....A....E#
#############
"""


def lp_mine(trucks):
    art = LP_ART
    return Mine(
        name="lp", grid=grid_from_ascii(art, cell_size_m=25.0),
        # 90.7 t in 3 passes of 20 s + 30 s spot = 90 s: 40 trips/h
        loaders=(LoadingPoint("A", "A", find(art, "A"), "ore", bucket_t=31.0, pass_time_s=20.0, spot_time_s=30.0),),
        dumps=(DumpPoint("D", "D", find(art, "D"), "crusher", dump_time_s=120.0),  # 30 trips/h
               DumpPoint("E", "E", find(art, "E"), "stockpile", dump_time_s=180.0)),  # 20 trips/h
        truck_types=(TRUCK,), fleet=(FleetEntry(TRUCK.name, trucks),),
    )


def test_flow_lp_matches_the_hand_solution():
    payload = TRUCK.payload_t
    assert LoadingPoint("A", "A", (0, 0), "ore", bucket_t=31.0, pass_time_s=20.0).load_time_s(payload) == 60.0
    # Plenty of trucks: the shovel binds (40 trips/h), the dumps could take 50. Any split of the 40 is optimal
    # for tons; the LP's tie-break on truck-hours fills the crusher (shorter cycle: 120 s dump) to its 30 and
    # sends the other 10 to the stockpile.
    plan = solve_flow(lp_mine(trucks=20))
    flows = {dump: x for (_, dump, _), x in zip(plan.paths, plan.trips_per_h, strict=True)}
    assert flows["D"] == pytest.approx(30.0) and flows["E"] == pytest.approx(10.0)
    assert plan.tons_per_h == pytest.approx(40.0 * payload)
    assert set(plan.binding) == {"A", "D"}
    # One truck: the fleet binds, and every trip goes where the cycle is shortest (D: 120 s dump vs 180 s).
    one = solve_flow(lp_mine(trucks=1))
    cycle = dict(zip([p[1] for p in one.paths], one.cycle_s, strict=True))
    assert cycle["D"] == pytest.approx(cycle["E"] - 60.0)  # A sits halfway: equal hauls
    flows = {dump: x for (_, dump, _), x in zip(one.paths, one.trips_per_h, strict=True)}
    assert flows["D"] == pytest.approx(3600.0 / cycle["D"]) and flows["E"] == pytest.approx(0.0, abs=1e-9)
    assert one.binding == ["fleet"]
    assert upper_bound_tons(lp_mine(trucks=1), hours=2.0) == pytest.approx(2 * payload * 3600.0 / cycle["D"])


def test_lp_dispatch_sends_loaded_trucks_in_the_planned_proportion():
    result = simulate(lp_mine(trucks=20), make_dispatcher("lp_dispatch"), SimConfig(hours=4, seed=0))
    share = result.dumps_by_site["D"] / result.cycles
    assert share == pytest.approx(0.75, abs=0.08)  # the plan: 30 of 40 trips/h to D


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in LOOKAHEAD_DISPATCHERS else n
                                  for n in dispatcher_names()])  # the rollouts simulate ahead at every decision
def test_every_dispatcher_runs_a_shift_deterministically(name):
    mine = preset("difficult", 6)
    a = simulate(mine, make_dispatcher(name), SimConfig(hours=2, seed=3))
    b = simulate(mine, make_dispatcher(name), SimConfig(hours=2, seed=3))
    assert a.to_json() == b.to_json()
    assert a.tons_delivered > 0 and a.ran_dry == 0
    assert a.tons_delivered <= upper_bound_tons(mine, 2.0) * 1.05


def test_dispatch_only_policies_refuse_grid_mode():
    with pytest.raises(ConfigError, match="grid"):
        simulate(preset("simple", 1), make_dispatcher("sptf"), SimConfig(hours=1, mode="grid"))


def test_upper_bound_is_finite_and_above_every_dispatcher_on_presets():
    for difficulty in ("simple", "moderate", "difficult"):
        mine = preset(difficulty, 1)
        bound = upper_bound_tons(mine, 8.0)
        assert math.isfinite(bound) and bound > 0
        best = simulate(mine, make_dispatcher("lp_dispatch"), SimConfig(hours=8, seed=0)).tons_delivered
        assert best < bound
