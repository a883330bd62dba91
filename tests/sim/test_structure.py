"""The engine's named parts: event kinds by name, grid-only truck fields apart, one KPI list, bounded caches."""

from __future__ import annotations

import ast
import dataclasses
import heapq
import importlib
import math
from pathlib import Path

import pytest

from pitfleet._lru import LRUCache
from pitfleet.dispatch import make_dispatcher
from pitfleet.mine import preset
from pitfleet.sim import EventKind, GridTruck, ShiftResult, SimConfig, Truck, make_engine, simulate
from pitfleet.sim import grid_engine as grid_module
from pitfleet.sim.engine import TIMES_CACHE_STATES, Engine
from pitfleet.sim.kpis import KPI

GRID_ONLY = {"grid_target", "request", "banned", "needs_fuel", "grid_left"}


# --- event kinds -------------------------------------------------------------------------------------------
def test_grid_mode_imports_no_private_name_of_the_engine() -> None:
    tree = ast.parse(Path(grid_module.__file__).read_text(encoding="utf-8"))
    private = [alias.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
               and (node.module or "").startswith("pitfleet") for alias in node.names if alias.name.startswith("_")]
    assert private == []


def test_an_unknown_event_kind_is_an_error_not_a_trace_sample() -> None:
    engine = Engine(preset("simple", 1), SimConfig(hours=0.5))
    heap = list(engine._heap)
    with pytest.raises(ValueError, match="event kind"):
        engine._handle(99, 0, 0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="event kind"):
        engine._handle(EventKind.GRID_ARRIVE, 0, 0)  # grid mode's kind: the dispatch engine has no handler
    assert engine.trace_times == [] and engine._heap == heap


def test_simultaneous_events_come_out_in_the_order_they_were_pushed_whatever_their_kind() -> None:
    engine = Engine(preset("simple", 1), SimConfig(hours=0.5))
    engine._heap.clear()
    kinds = [EventKind.TRACE, EventKind.SITE_RETRY, EventKind.EDGE_EXIT, EventKind.CLOSURE_END]
    for kind in kinds:
        engine._push(10.0, kind, 0)
    assert [heapq.heappop(engine._heap)[2] for _ in kinds] == kinds


def test_every_event_kind_has_a_handler() -> None:
    """Each kind reaches its own handler (a stale epoch returns quietly; none falls through to another)."""
    engine = make_engine(preset("simple", 1), SimConfig(hours=0.5, mode="grid"))
    stale = -1
    for kind in (EventKind.EDGE_EXIT, EventKind.SPOT_DONE, EventKind.SERVICE_DONE, EventKind.WAIT_DONE,
                 EventKind.TRUCK_REPAIR, EventKind.TRUCK_FAIL, EventKind.GRID_ARRIVE):
        engine._handle(kind, 0, stale)
    engine._handle(EventKind.TRACE, 0, 0)
    assert len(engine.trace_times) == 1
    assert {kind.name for kind in EventKind} >= {"EDGE_EXIT", "TRACE", "GRID_ARRIVE"}


# --- trucks ------------------------------------------------------------------------------------------------
def test_grid_only_fields_are_not_on_the_dispatch_truck() -> None:
    assert GRID_ONLY.isdisjoint(field.name for field in dataclasses.fields(Truck))
    assert {field.name for field in dataclasses.fields(GridTruck)} >= GRID_ONLY
    mine = preset("simple", 1)
    assert all(type(t) is Truck for t in make_engine(mine, SimConfig(hours=0.2)).trucks)
    grid = make_engine(mine, SimConfig(hours=0.2, mode="grid"))
    assert all(type(t) is GridTruck for t in grid.trucks)
    assert [id(t) for t in grid.grid_trucks] == [id(t) for t in grid.trucks]


# --- the KPI list ------------------------------------------------------------------------------------------
IDENTITY = {"mine", "policy", "seed", "hours", "trucks"}
PER_SITE = {"loads_by_site", "dumps_by_site", "arrivals_by_site", "shovel_utilisation", "shovel_idle_min"}
COUNTERS = {"ran_dry", "events", "extra"}
"""fields of ShiftResult that are not in the KPI list (who ran, per-site tables, engine counters)"""


def test_the_kpi_list_names_every_kpi_of_the_result_once() -> None:
    names = [kpi.name for kpi in ShiftResult.KPIS]
    assert len(names) == len(set(names))
    fields = {field.name for field in dataclasses.fields(ShiftResult)}
    assert "KPIS" not in fields  # a class-level list, not a field of every result
    listed = {name.partition(".")[0] for name in names}
    assert listed <= fields
    assert fields - listed == IDENTITY | PER_SITE | COUNTERS


# The table `pitfleet simulate --mine moderate --hours 2` printed before the KPI list existed.
MODERATE_TABLE = [
    ("tons_delivered", "4,591", "t"), ("ore_tons", "4,457", "t"), ("waste_tons", "133", "t"),
    ("cycles", "42", "loads dumped"), ("wait_load_min", "904.0", "truck-min queued at loaders"),
    ("wait_dump_min", "36.3", "truck-min queued at dumps"), ("wait_fuel_min", "0.0", "truck-min queued at fuel bays"),
    ("wait_congestion_min", "0.0", "truck-min delayed on roads"), ("wait_min_per_cycle", "22.39", "min"),
    ("cycle_min.queue", "22.39", "min per cycle"), ("cycle_min.spot", "0.65", "min per cycle"),
    ("cycle_min.load", "2.75", "min per cycle"), ("cycle_min.haul", "1.30", "min per cycle"),
    ("cycle_min.dump", "1.02", "min per cycle"), ("cycle_min.return", "0.46", "min per cycle"),
    ("truck_utilisation", "21.6%", "of truck time"), ("truck_availability", "100.0%", "of truck time"),
    ("match_factor_static", "0.90", "trucks x load time / (loaders x cycle)"),
    ("match_factor_observed", "0.29", "same, from the shift"), ("fuel_l", "608", "L"),
    ("litres_per_ton", "0.133", "L/t"), ("co2_kg_per_ton", "0.355", "kg/t"), ("distance_km", "42.3", "km"),
    ("truck_breakdowns", "0", ""), ("shovel_breakdowns", "0", ""), ("road_closures", "0", ""),
    ("refuels", "0", ""), ("deadlocks_resolved", "0", ""),
]


def test_kpi_rows_give_the_simulate_table() -> None:
    result = simulate(preset("moderate", 1), make_dispatcher("greedy"), SimConfig(hours=2.0, seed=0))
    assert result.kpi_rows() == MODERATE_TABLE


def test_an_undefined_kpi_prints_as_nan_and_is_null_in_a_row() -> None:
    result = simulate(preset("simple", 1), make_dispatcher("greedy"), SimConfig(hours=0.01))
    assert result.cycles == 0
    rows = dict((key, text) for key, text, _ in result.kpi_rows())
    assert rows["wait_min_per_cycle"] == "nan" and rows["litres_per_ton"] == "nan"
    values = result.row_values()
    assert values["wait_min_per_cycle"] is None and values["litres_per_ton"] is None
    assert KPI("cycles", "c", "", "").text(result) == "0"


def test_evaluate_rows_carry_every_row_kpi_with_the_values_of_simulate() -> None:
    from pitfleet.experiments.evaluate import EvalTask, run_task

    row = run_task(EvalTask("greedy", "moderate", 1, 0, 2.0, None))
    result = simulate(preset("moderate", 1), make_dispatcher("greedy"), SimConfig(hours=2.0, seed=0))
    for kpi in ShiftResult.KPIS:
        if kpi.row:
            value = kpi.value(result)
            assert row[kpi.name] == (None if isinstance(value, float) and not math.isfinite(value) else value)
        else:
            assert kpi.name not in row
    for name in ("wait_fuel_min", "refuels", "match_factor_static"):
        assert name in row


# --- bounded caches ----------------------------------------------------------------------------------------
def test_node_times_cache_is_bounded_over_many_closure_states() -> None:
    mine = preset("simple", 1)
    engine = Engine(mine, SimConfig(hours=0.5))
    bound = 2 * len(mine.truck_types) * TIMES_CACHE_STATES
    assert engine._times_cache.maxsize == bound
    truck = engine.trucks[0]
    cells = [tuple(int(v) for v in cell) for seg in engine.graph.segments for cell in seg.cells[1:-1]]
    first = engine.node_times(truck, False).copy()
    for cell in cells[: bound + 5]:
        engine._closed_cells = frozenset({cell})
        engine.node_times(truck, False)
        engine.node_times(truck, True)
    assert len(engine._times_cache) == bound
    engine._closed_cells = frozenset()
    assert (engine.node_times(truck, False) == first).all()  # evicted and recomputed: the same numbers


def test_grid_field_cache_is_bounded() -> None:
    mine = preset("simple", 1)
    engine = make_engine(mine, SimConfig(hours=0.5, mode="grid"))
    assert isinstance(engine, grid_module.GridEngine)
    assert engine._field_cache.maxsize == 2 * len(mine.truck_types) * len(mine.sites) * TIMES_CACHE_STATES


def test_the_evaluation_cache_is_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    evaluate = importlib.import_module("pitfleet.experiments.evaluate")  # the package exports a function of that name
    assert isinstance(evaluate._CACHE, LRUCache) and evaluate._CACHE.maxsize == evaluate.EVAL_CACHE_SIZE
    assert evaluate.EVAL_CACHE_SIZE >= 3 * 12  # every (difficulty, test set) preset fits
    monkeypatch.setattr(evaluate, "_CACHE", LRUCache(2))
    bounds = [evaluate._mine_and_bound("simple", test_set, None, 1.0)[2] for test_set in (1, 2, 3, 1)]
    assert len(evaluate._CACHE) == 2
    assert bounds[0] == bounds[3]  # rebuilt after eviction: the same bound

