"""The routing worst case (a lattice of one-cell roads, many trucks and truck types) stays fast and bounded."""

from __future__ import annotations

import time

import pytest

from pitfleet.errors import MineError
from pitfleet.mine import validate
from pitfleet.mine.routing import Router
from pitfleet.mine.validate import _check_road_graph_size
from pitfleet.sim.engine import Engine, SimConfig
from pitfleet.sim.kpis import static_match_factor

from .helpers import lattice_mine


def test_travel_time_tables_are_computed_once_per_physics_and_load(monkeypatch):
    import pitfleet.mine.routing as routing

    calls = []
    real = routing.dijkstra

    def counting(*args, **kwargs):
        if "indices" not in kwargs:
            calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(routing, "dijkstra", counting)
    mine = lattice_mine(6, truck_types=5, trucks=40)
    engine = Engine(mine, SimConfig(hours=0.1, seed=1))
    static_match_factor(engine)
    static_match_factor(engine)
    assert len(calls) == 2  # five types alike but for their names: one loaded and one empty table


def test_types_alike_share_cost_tables():
    mine = lattice_mine(4, truck_types=3, trucks=3)
    router = Router(mine)
    a, b = mine.truck_types[:2]
    assert router.edge_costs(a, True) is router.edge_costs(b, True)
    assert router.travel_times_s(a, False) is router.travel_times_s(b, False)
    distinct = lattice_mine(4, truck_types=2, trucks=2, distinct_physics=True)
    router = Router(distinct)
    assert router.edge_costs(distinct.truck_types[0], True) is not router.edge_costs(distinct.truck_types[1], True)


def test_the_match_factor_of_many_trucks_is_fast():
    mine = lattice_mine(20, trucks=400)  # 400 road nodes
    engine = Engine(mine, SimConfig(hours=0.1, seed=1))
    start = time.perf_counter()
    static_match_factor(engine)
    assert time.perf_counter() - start < 2.0


def test_too_many_distinct_types_for_the_road_graph_are_refused():
    _check_road_graph_size(lattice_mine(44, truck_types=4, trucks=4, distinct_physics=True))
    _check_road_graph_size(lattice_mine(44, truck_types=50, trucks=50))  # alike but for names: one table pair
    with pytest.raises(MineError, match=r"truck_types: 5 distinct truck types on 1,935 road nodes .*"
                                        r"use at most 4 distinct truck types"):
        validate(lattice_mine(44, truck_types=5, trucks=5, distinct_physics=True))
