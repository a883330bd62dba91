import numpy as np
import pytest

from pitfleet.errors import RouteError
from pitfleet.mine import CATALOGUE, Router, compile_road_graph, preset
from pitfleet.mine.routing import MAX_SHARED_FRACTION

from .helpers import find, grid_from_ascii, toy_mine

LOOP = """
#########
#A.....D#
#.#####.#
#.......#
#########
"""
SMALL = CATALOGUE["class_90t"]  # may drive 15%
BIG = CATALOGUE["class_220t"]  # may drive 12%


def cells(route) -> list[tuple[int, int]]:
    return [(int(r), int(c)) for r, c in route.cells]


def test_fastest_route_takes_the_short_branch_and_times_add_up():
    mine = toy_mine(LOOP)
    router = Router(mine)
    route = router.shortest_route("A", "D", SMALL, loaded=True)
    assert cells(route) == [(1, c) for c in range(1, 8)]
    moves = router.move_costs(SMALL, True)
    expected = sum(moves.time_s[1, 1, c] for c in range(1, 7))  # six moves east
    assert route.time_s == pytest.approx(expected)
    assert route.move_time_s.sum() == pytest.approx(route.time_s)
    assert route.length_m == pytest.approx(60.0)
    assert route.fuel_l > 0


def test_route_cells_are_contiguous_road_cells():
    mine = preset("moderate", 1)
    router = Router(mine)
    for route in router.routes("A", "P", SMALL, loaded=True, k=3):
        steps = np.abs(np.diff(route.cells, axis=0)).sum(axis=1)
        assert np.all(steps == 1)
        assert all(mine.grid.is_road(r, c) for r, c in cells(route))
        assert tuple(route.cells[0]) == mine.site("A").cell
        assert tuple(route.cells[-1]) == mine.site("P").cell


def test_obstacle_forces_the_long_way_round():
    art = LOOP.replace("#A.....D#", "#A..*..D#")
    router = Router(toy_mine(art))
    route = router.shortest_route("A", "D", SMALL, loaded=True)
    assert (1, 4) not in cells(route)
    assert len(route.cells) == 11  # down, along the bottom, up


def test_grade_limit_sends_big_trucks_around_a_steep_hump():
    elevation = np.zeros((5, 9))
    elevation[1, 4] = 1.3  # 13% up and down over 10 m cells: too steep for the 12% class
    mine = toy_mine(LOOP, elevation=elevation, trucks=("class_90t", "class_220t"))
    router = Router(mine)
    small = router.routes("A", "D", SMALL, loaded=True, k=3)
    big = router.routes("A", "D", BIG, loaded=True, k=3)
    assert any((1, 4) in cells(route) for route in small)
    assert len(big) == 1
    assert (1, 4) not in cells(big[0])


def test_closures_reroute_and_can_cut_a_route():
    router = Router(toy_mine(LOOP))
    assert (1, 4) not in cells(router.shortest_route("A", "D", SMALL, True, closed_cells=[(1, 4)]))
    assert router.routes("A", "D", SMALL, True, closed_cells=[(1, 4), (3, 4)]) == []
    with pytest.raises(RouteError, match="no route from A to D"):
        router.shortest_route("A", "D", SMALL, True, closed_cells=[(1, 4), (3, 4)])


def test_k_routes_are_distinct_and_ordered_by_time():
    router = Router(toy_mine(LOOP))
    routes = router.routes("A", "D", SMALL, loaded=False, k=3)
    assert len(routes) == 2  # the loop has exactly two ways
    assert routes[0].time_s < routes[1].time_s
    assert routes[0].shared_fraction(routes[1]) <= MAX_SHARED_FRACTION


def test_near_duplicate_routes_are_not_counted_as_alternatives():
    # A two-cell-wide road: many paths, all sharing most cells with the fastest one.
    art = """
    ###########
    #A.......D#
    #.........#
    ###########
    """
    router = Router(toy_mine(art))
    routes = router.routes("A", "D", SMALL, loaded=False, k=3)
    for i, a in enumerate(routes):
        for b in routes[i + 1 :]:
            assert a.shared_fraction(b) <= MAX_SHARED_FRACTION
    assert [r.time_s for r in routes] == sorted(r.time_s for r in routes)


def test_k_routes_on_every_preset_are_distinct_and_sorted():
    for difficulty in ("simple", "moderate", "difficult"):
        mine = preset(difficulty, 1)
        router = Router(mine)
        truck = mine.used_truck_types()[0]
        routes = router.routes(mine.loaders[0].symbol, mine.dumps[0].symbol, truck, loaded=True, k=3)
        assert routes, difficulty
        times = [r.time_s for r in routes]
        assert times == sorted(times)
        for i, a in enumerate(routes):
            for b in routes[i + 1 :]:
                assert a.shared_fraction(b) <= MAX_SHARED_FRACTION


def test_travel_time_matrix_matches_routes():
    mine = preset("moderate", 2)
    router = Router(mine)
    matrix = router.travel_times_s(SMALL, loaded=True)
    a, p = router.node("A"), router.node("P")
    assert matrix[a, p] == pytest.approx(router.shortest_route("A", "P", SMALL, True).time_s)


def test_road_graph_segments_run_between_nodes():
    art = LOOP
    grid = grid_from_ascii(art)
    graph = compile_road_graph(grid, [find(art, "A"), find(art, "D")])
    assert graph.n_nodes == 2
    assert len(graph.segments) == 2  # two parallel segments between A and D
    covered = set()
    for seg in graph.segments:
        assert tuple(seg.cells[0]) == tuple(graph.node_cells[seg.node_a])
        assert tuple(seg.cells[-1]) == tuple(graph.node_cells[seg.node_b])
        assert np.all(np.abs(np.diff(seg.cells, axis=0)).sum(axis=1) == 1)
        covered |= {(int(r), int(c)) for r, c in seg.cells}
    assert covered == {(int(r), int(c)) for r, c in np.argwhere(grid.road)}


def test_road_graph_handles_a_loop_without_junctions_and_single_lanes():
    art = """
    #####
    #.:.#
    #.#.#
    #...#
    #####
    """
    grid = grid_from_ascii(art)
    graph = compile_road_graph(grid, [])
    covered = set()
    for seg in graph.segments:
        covered |= {(int(r), int(c)) for r, c in seg.cells}
    assert covered == {(int(r), int(c)) for r, c in np.argwhere(grid.road)}
    assert any(seg.lanes == 1 for seg in graph.segments)


def test_junctions_split_segments():
    art = """
    #######
    #A....#
    ###.###
    ###D###
    #######
    """
    grid = grid_from_ascii(art)
    graph = compile_road_graph(grid, [find(art, "A"), find(art, "D")])
    junction = graph.node_at((1, 3))
    assert junction >= 0
    assert graph.node_at((1, 5)) >= 0  # dead end
    assert len(graph.segments) == 3


def test_unknown_node_cell_is_an_error():
    router = Router(toy_mine(LOOP))
    with pytest.raises(RouteError, match="not a node"):
        router.node((1, 3))


@pytest.mark.parametrize("difficulty", ["moderate", "difficult"])
def test_python_and_scipy_spur_searches_find_the_same_routes(difficulty):
    mine = preset(difficulty, 2)
    fast, reference = Router(mine, spur_search="python"), Router(mine, spur_search="scipy")
    for loader in mine.loaders[:2]:
        for dump in mine.dumps:
            for truck in mine.used_truck_types():
                a = [r.edges for r in fast.routes(loader.symbol, dump.symbol, truck, True, k=3)]
                b = [r.edges for r in reference.routes(loader.symbol, dump.symbol, truck, True, k=3)]
                assert a == b


def test_unknown_spur_search_backend():
    with pytest.raises(ValueError, match="spur_search"):
        Router(toy_mine(LOOP), spur_search="fast")


@pytest.mark.parametrize("difficulty", ["moderate", "difficult"])
def test_cell_level_times_agree_with_the_road_graph(difficulty):
    # Grid mode searches cell by cell, dispatch mode node by node over the same moves: same fastest times.
    mine = preset(difficulty, 3)
    router = Router(mine)
    truck = mine.fleet_types()[0]
    target = mine.loaders[0]
    node = router.graph.node_at(target.cell)
    for loaded in (False, True):
        field = router.cell_times_to(target.cell, truck, loaded)
        nodes = router.travel_times_s(truck, loaded)[:, node]
        for i, (r, c) in enumerate(router.graph.node_cells):
            assert field[r, c] == pytest.approx(nodes[i], rel=1e-9, abs=1e-6)
    assert field[target.cell] == 0.0
    assert np.all(field[~mine.grid.road] == np.inf)


def test_cell_level_times_avoid_closed_cells():
    mine = toy_mine(LOOP)
    router = Router(mine)
    a, d = find(LOOP, "A"), find(LOOP, "D")
    open_time = router.cell_times_to(d, SMALL, False)[a]
    closed = router.cell_times_to(d, SMALL, False, closed_cells=[(1, 4)])[a]
    assert closed > open_time  # the short branch is shut: the long way round
    assert np.isfinite(closed)
