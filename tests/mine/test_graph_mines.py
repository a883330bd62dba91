"""Road-graph mines: the [graph] section (graph and matrix forms), their validation, routing and simulation."""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pitfleet.dispatch import LOOKAHEAD_DISPATCHERS, dispatcher_names, make_dispatcher, upper_bound_tons
from pitfleet.errors import ConfigError, MineError
from pitfleet.mine import Router, dumps_mine, load_mine, loads_mine, preset
from pitfleet.sim import SimConfig, simulate
from pitfleet.sim.engine import Engine

DATA = Path(__file__).resolve().parents[1] / "data"
GRAPH = (DATA / "graph_mine.toml").read_text(encoding="utf-8")

MATRIX = """
[mine]
name = "Matrix"

[graph]
form = "matrix"

[[graph.nodes]]
name = "P"

[[graph.nodes]]
name = "L"

[[graph.nodes]]
name = "M"

[[graph.nodes]]
name = "D"

[[graph.edges]]
from = "P"
to = "L"
length_m = 1000.0

[[graph.edges]]
from = "P"
to = "M"
length_m = 1000.0

[[graph.edges]]
from = "L"
to = "D"
length_m = 3000.0

[[graph.edges]]
from = "D"
to = "L"
length_m = 6000.0

[[graph.edges]]
from = "M"
to = "D"
length_m = 500.0

[[graph.edges]]
from = "D"
to = "M"
length_m = 500.0

[[loaders]]
symbol = "L"
material = "ore"
dig_rate_tph = 300.0

[[loaders]]
symbol = "M"
material = "ore"
dig_rate_tph = 300.0

[[dumps]]
symbol = "D"
kind = "stockpile"

[depot]
symbol = "P"

[[truck_types]]
name = "t50"
payload_t = 50.0
empty_mass_t = 40.0
power_kw = 400.0
max_speed_kmh = 40.0
max_grade_pct = 15.0
fuel_tank_l = 1000.0
idle_burn_lph = 0.0
empty_speed_kmh = 36.0
loaded_speed_kmh = 18.0

[[fleet]]
truck_type = "t50"
count = 2
"""


def one_line_error(text: str) -> MineError:
    with pytest.raises(MineError) as info:
        loads_mine(text)
    message = str(info.value)
    assert "\n" not in message
    return info.value


def test_a_graph_mine_loads_and_round_trips():
    mine = loads_mine(GRAPH)
    assert mine.is_graph and mine.network is not None and mine.network.form == "graph"
    assert [n.name for n in mine.network.nodes][:4] == ["P", "J1", "J2", "north shovel"]
    assert mine.site("A").cell == (3, 0)  # the loader names its node; cell (i, 0) stands for node i
    assert mine.shift_hours == 2.0
    assert loads_mine(dumps_mine(mine)) == mine
    text = dumps_mine(mine)
    assert "\n[map]\n" not in text and "cell_size_m" not in text and 'node = "north shovel"' in text


def test_graph_segments_carry_length_grade_lanes_terrain():
    mine = loads_mine(GRAPH)
    graph = Router(mine).graph
    seg = graph.segments[1]  # J1 -> J2: 520 m, 40 m down, road surface
    assert seg.length_m == seg.back_length_m == 520.0
    assert seg.grade_pct == pytest.approx(-40.0 / math.sqrt(520.0**2 - 40.0**2) * 100.0)
    assert graph.segments[2].lanes == 1 and graph.segments[2].speed_limit_kmh == 30.0
    assert graph.segments[3].terrain == 2  # hill
    assert graph.segments[5].grade_pct == 2.0  # given, not from elevations


def test_a_grid_mine_fills_segment_lengths_from_its_cells():
    mine = preset("simple", 1)
    router = Router(mine)
    truck = mine.truck_types[0]
    costs = router.edge_costs(truck, loaded=False)
    for seg in router.graph.segments[:20]:
        if math.isfinite(costs.length_m[2 * seg.index]):
            assert seg.length_m == pytest.approx(costs.length_m[2 * seg.index])


def test_graph_edge_times_follow_the_physics_and_speed_limits():
    mine = loads_mine(GRAPH)
    router = Router(mine)
    truck = mine.truck_types[0]
    costs = router.edge_costs(truck, loaded=False)
    # J2 -> north shovel has a 30 km/h limit: 600 m take at least 72 s
    assert costs.time_s[4] >= 600.0 / (30.0 / 3.6) - 1e-9
    loaded = router.edge_costs(truck, loaded=True)
    # up the ramp from J2 to J1 loaded is slower than down it empty
    assert loaded.time_s[3] > costs.time_s[2]


def test_the_matrix_form_routes_on_the_direct_edge_only():
    mine = loads_mine(MATRIX)
    router = Router(mine)
    truck = mine.truck_types[0]
    node = router.node
    empty = router.travel_times_s(truck, loaded=False)
    loaded = router.travel_times_s(truck, loaded=True)
    # D -> L is 6 km direct although D -> M -> ... would not help: the time is the direct edge's, at 36 km/h
    assert empty[node("D"), node("L")] == pytest.approx(6000.0 / 10.0)
    assert loaded[node("L"), node("D")] == pytest.approx(3000.0 / 5.0)
    # no edge L -> M: no route, even though L -> D -> M exists (no paths through other sites)
    assert math.isinf(empty[node("L"), node("M")])
    routes = router.routes("D", "L", truck, loaded=False, k=3)
    assert len(routes) == 1 and routes[0].length_m == 6000.0


def test_the_matrix_form_needs_no_triangle_inequality():
    text = MATRIX.replace('to = "L"\nlength_m = 6000.0', 'to = "L"\nlength_m = 60000.0')
    mine = loads_mine(text)  # D -> L far longer than D -> M + ... : still a valid mine
    router = Router(mine)
    times = router.travel_times_s(mine.truck_types[0], loaded=False)
    assert times[router.node("D"), router.node("L")] == pytest.approx(60000.0 / 10.0)


@pytest.mark.parametrize(("edit", "field"), [
    (lambda t: t.replace('[graph]\nform = "graph"', '[map]\ncells = "A"\n\n[graph]\nform = "graph"'), "graph"),
    (lambda t: t.replace('form = "graph"', 'form = "tree"'), "graph.form"),
    (lambda t: t.replace('from = "J1"\nto = "J2"', 'from = "J1"\nto = "J9"'), "graph.edges[1].to"),
    (lambda t: t.replace('from = "J1"\nto = "J2"', 'from = "J1"\nto = "J1"'), "graph.edges[1].to"),
    (lambda t: t.replace("length_m = 520.0", "length_m = -520.0"), "graph.edges[1].length_m"),
    (lambda t: t.replace("lanes = 1", "lanes = 3"), "graph.edges[2].lanes"),
    (lambda t: t.replace('terrain = "hill"', 'terrain = "ice"'), "graph.edges[3].terrain"),
    (lambda t: t.replace("grade_pct = 2.0", "grade_pct = 25.0"), "graph.edges[5].grade_pct"),
    (lambda t: t.replace('node = "north shovel"', 'node = "south shovel"'), "loaders[0].node"),
    (lambda t: t.replace('node = "north shovel"', 'node = "B"'), "loaders[1].node"),
    (lambda t: t.replace('name = "Graph Pit"', 'name = "Graph Pit"\ncell_size_m = 10.0'), "mine.cell_size_m"),
    (lambda t: t.replace('name = "J2"', 'name = "J1"'), "graph.nodes[2].name"),
    (lambda t: t.replace("length_m = 500.0\n", "length_m = 500.0\nlenght = 3\n", 1), "graph.edges[0].lenght"),
])
def test_graph_mistakes_are_one_line_errors_naming_the_field(edit, field):
    error = one_line_error(edit(GRAPH))
    assert error.field == field, str(error)


def test_matrix_mistakes_are_one_line_errors():
    assert one_line_error(MATRIX.replace("length_m = 500.0\n", "length_m = 500.0\ngrade_pct = 3.0\n", 1)
                          ).field == "graph.edges[4].grade_pct"
    no_speeds = MATRIX.replace("empty_speed_kmh = 36.0\nloaded_speed_kmh = 18.0\n", "")
    assert one_line_error(no_speeds).field == "truck_types[0].empty_speed_kmh"
    half = MATRIX.replace("loaded_speed_kmh = 18.0\n", "")
    assert one_line_error(half).field == "truck_types[0].loaded_speed_kmh"
    doubled = MATRIX.replace('[[loaders]]', '[[graph.edges]]\nfrom = "P"\nto = "L"\nlength_m = 9.0\n\n[[loaders]]', 1)
    assert one_line_error(doubled).field == "graph.edges[6]"


def test_a_mine_needs_a_map_or_a_graph():
    text = GRAPH.replace('[graph]\nform = "graph"\n', "")
    text = re.sub(r"\[\[graph\.(nodes|edges)\]\]\n(?:[^\[\n][^\n]*\n)*\n?", "", text)
    error = one_line_error(text)
    assert error.field == "map" and "[graph]" in str(error)


def test_grid_only_features_say_they_need_a_grid():
    mine = loads_mine(GRAPH)
    with pytest.raises(MineError, match=r"^mode: needs a grid mine; Graph Pit is a road graph"):
        simulate(mine, make_dispatcher("greedy"), SimConfig(hours=0.2, mode="grid"))
    with pytest.raises(MineError, match="needs a grid mine"):
        Router(mine).cell_times_to((0, 0), mine.truck_types[0], False)


@pytest.mark.parametrize("policy", [p for p in dispatcher_names() if p not in LOOKAHEAD_DISPATCHERS])
def test_every_dispatcher_runs_on_a_graph_mine(policy):
    mine = loads_mine(GRAPH)
    result = simulate(mine, make_dispatcher(policy), SimConfig(hours=1.0, seed=1))
    assert result.tons_delivered > 0


@pytest.mark.slow
@pytest.mark.parametrize("policy", LOOKAHEAD_DISPATCHERS)
def test_the_lookaheads_run_on_a_graph_mine(policy):
    mine = loads_mine(GRAPH)
    assert simulate(mine, make_dispatcher(policy), SimConfig(hours=0.5, seed=1)).tons_delivered > 0


@pytest.mark.parametrize("policy", ["greedy", "sptf", "lp_dispatch", "random"])
def test_dispatchers_run_on_a_matrix_mine(policy):
    mine = loads_mine(MATRIX)
    assert simulate(mine, make_dispatcher(policy), SimConfig(hours=2.0, seed=0)).tons_delivered > 0


def test_the_lp_bound_on_graph_mines_is_finite_and_above_the_dispatchers():
    for mine in (loads_mine(GRAPH), loads_mine(MATRIX)):
        bound = upper_bound_tons(mine, 2.0)
        assert 0 < bound < math.inf
        assert simulate(mine, make_dispatcher("lp_dispatch"), SimConfig(hours=2.0)).tons_delivered <= bound * 1.05


def test_trucks_start_at_the_depot_of_a_graph_mine_unless_random():
    mine = loads_mine(GRAPH)
    depot = mine.site("P").cell
    engine = Engine(mine, SimConfig(hours=0.1, seed=3))
    assert all(truck.cell == depot for truck in engine.trucks)
    engine = Engine(mine, SimConfig(hours=0.1, seed=3, spawn="random"))
    cells = {truck.cell for truck in engine.trucks}
    assert len(cells) > 1 and all(truck.node >= 0 for truck in engine.trucks)  # random nodes, never mid-road
    assert SimConfig().spawn == "auto"
    grid = preset("simple", 1)  # a grid mine keeps its random spawn under "auto"
    auto = [t.cell for t in Engine(grid, SimConfig(hours=0.1, seed=3)).trucks]
    assert auto == [t.cell for t in Engine(grid, SimConfig(hours=0.1, seed=3, spawn="random")).trucks]


def test_closures_close_graph_segments_and_the_shift_goes_on():
    mine = loads_mine(GRAPH)
    mine = replace(mine, events=replace(mine.events, closure_rate_per_h=4.0, closure_duration_min=20.0))
    engines: list = []
    result = simulate(mine, make_dispatcher("sptf"), SimConfig(hours=3.0, seed=2), engine_out=engines)
    engine = engines[0]
    assert engine.closures > 0 and result.tons_delivered > 0
    router = engine.router
    # closing a segment closes both its directed edges and no other
    closed = router.closed_edges(router.closure_cells(2))
    assert list(np.flatnonzero(closed)) == [4, 5]


def test_the_observation_of_a_graph_mine_has_its_own_layout():
    from pitfleet.env import EnvConfig, MineDispatchEnv

    env = MineDispatchEnv(loads_mine(GRAPH), EnvConfig(hours=0.5))
    env.reset(0)
    names = env.obs_feature_names()
    assert "node_x" in names and "node_y" in names and "row" not in names
    assert not any(name.startswith("patch_") for name in names)
    obs = env.get_obs_array()
    assert obs.shape[1] == len(names) and np.all(np.abs(obs) <= 1.0)
    grid_env = MineDispatchEnv(preset("simple", 1), EnvConfig(hours=0.5))
    assert "row" in grid_env.obs_feature_names() and "node_x" not in grid_env.obs_feature_names()


def test_the_example_graph_mine_file_validates(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text(GRAPH, encoding="utf-8")
    assert load_mine(path) == loads_mine(GRAPH)


def test_simconfig_refuses_an_unknown_spawn():
    with pytest.raises(ConfigError, match="spawn: must be 'auto', 'random' or 'depot'"):
        SimConfig(spawn="nodes")


def test_a_graph_mine_built_in_code_is_validated_too():
    from pitfleet.mine import validate

    mine = loads_mine(GRAPH)
    with pytest.raises(MineError, match=r"^loaders\[1\]: shares node 'north shovel' with site 'A'"):
        validate(replace(mine, loaders=(mine.loaders[0], replace(mine.loaders[1], cell=mine.loaders[0].cell))))
    with pytest.raises(MineError, match=r"^dumps\[0\]: .* not at a node"):
        validate(replace(mine, dumps=(replace(mine.dumps[0], cell=(99, 0)), mine.dumps[1])))
    network = replace(mine.network, edges=mine.network.edges[:2])
    with pytest.raises(MineError):  # the loaders and dumps are no longer connected
        validate(replace(mine, network=network))


@pytest.mark.parametrize(("traffic", "fast_still_driving"), [("follow", True), ("free", False)])
def test_traffic_free_lets_a_fast_truck_pass_a_slow_one(traffic, fast_still_driving):
    """A 10 km/h truck and a 36 km/h one leave the depot for the same loader 1 km away: under ``follow`` the fast
    one stays behind the slow one (6 minutes), under ``free`` (the matrix form's default) it arrives in 100 s."""
    slow = MATRIX.replace('[[fleet]]\ntruck_type = "t50"\ncount = 2', '[[fleet]]\ntruck_type = "slow"\ncount = 1\n\n'
                          '[[fleet]]\ntruck_type = "t50"\ncount = 1')
    slow = slow.replace("[[truck_types]]", '[[truck_types]]\nname = "slow"\npayload_t = 50.0\nempty_mass_t = 40.0\n'
                        'power_kw = 400.0\nmax_speed_kmh = 40.0\nmax_grade_pct = 15.0\nfuel_tank_l = 1000.0\n'
                        'idle_burn_lph = 0.0\nempty_speed_kmh = 10.0\nloaded_speed_kmh = 10.0\n\n[[truck_types]]', 1)
    slow = slow.replace('[graph]\nform = "matrix"', f'[graph]\nform = "matrix"\ntraffic = "{traffic}"')
    slow = slow.replace('from = "P"\nto = "M"\nlength_m = 1000.0', 'from = "P"\nto = "M"\nlength_m = 90000.0')
    mine = loads_mine(slow)
    assert mine.network.overtaking == (traffic == "free")
    engines: list = []
    simulate(mine, make_dispatcher("greedy"), SimConfig(hours=3 / 60), engine_out=engines)
    fast = engines[0].trucks[1]
    assert (fast.state.name == "TRAVEL_EMPTY") == fast_still_driving, fast.state


@pytest.mark.parametrize("key", ["empty_speed_kmh", "loaded_speed_kmh"])
def test_a_constant_speed_above_the_top_speed_is_refused(key):
    """A constant speed replaces the physics but not the truck's top speed: 50 km/h for a 40 km/h truck is a
    contradiction the file must not hide (the simulator would drive at 50)."""
    text = MATRIX.replace("empty_speed_kmh = 36.0\nloaded_speed_kmh = 18.0\n",
                          "empty_speed_kmh = 36.0\nloaded_speed_kmh = 18.0\n".replace(
                              f"{key} = {36.0 if key.startswith('empty') else 18.0}", f"{key} = 50.0"))
    error = one_line_error(text)
    assert error.field == f"truck_types[0].{key}", str(error)
    assert "above max_speed_kmh (40 km/h)" in str(error) and "give at most 40" in str(error)
    loads_mine(MATRIX.replace("max_speed_kmh = 40.0", "max_speed_kmh = 36.0"))  # equal is fine


def test_elevation_on_a_matrix_node_is_a_field_of_the_graph_form():
    error = one_line_error(MATRIX.replace('name = "L"\n', 'name = "L"\nelevation_m = 30.0\n', 1))
    assert error.field == "graph.nodes[1].elevation_m" and "is a field of the graph form" in str(error), str(error)


@pytest.mark.parametrize(("edit", "field", "fix"), [
    (lambda t: t.replace("length_m = 500.0\n", 'length_m = "500"\n', 1), "graph.edges[0].length_m",
     "write the number without quotes"),
    (lambda t: t.replace("length_m = 500.0\n", "length_m = inf\n", 1), "graph.edges[0].length_m",
     "give the road length in metres"),
    (lambda t: t.replace("grade_pct = 2.0", "grade_pct = nan"), "graph.edges[5].grade_pct",
     "give the grade from the first node to the second in %"),
    (lambda t: t.replace('from = "J1"\nto = "J2"', 'from = "J1"\nto = true'), "graph.edges[1].to",
     "give a string"),
])
def test_type_and_non_finite_errors_name_the_fix(edit, field, fix):
    error = one_line_error(edit(GRAPH))
    assert error.field == field and error.fix and fix in error.fix, str(error)


def test_the_manuals_unknown_node_example_is_what_a_typo_gives():
    error = one_line_error(GRAPH.replace('from = "J1"\nto = "J2"', 'from = "J1"\nto = "J22"'))
    assert str(error) == "graph.edges[1].to: unknown node 'J22'; did you mean J2?"
    manual = (Path(__file__).resolve().parents[2] / "docs" / "guide" / "mines.md").read_text(encoding="utf-8")
    assert f"`{error}`" in manual
