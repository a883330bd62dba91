"""Whole-mine validation: every problem is reported as one MineError naming the field and the fix."""

from __future__ import annotations

import numpy as np

from pitfleet.errors import MineError
from pitfleet.mine.grid import DIRECTION_NAMES, DIRECTIONS, ROAD
from pitfleet.mine.limits import (
    MAX_CONCURRENT_CLOSURES,
    MAX_GRAPH_EDGES,
    MAX_ROAD_NODES,
    MAX_ROUTE_TABLE_ENTRIES,
    MAX_TRUCK_TYPES,
    RANGES,
    check_fleet_total,
    check_grid_size,
    check_range,
    format_value,
)
from pitfleet.mine.model import Mine
from pitfleet.mine.network import FORMS, TRAFFIC
from pitfleet.mine.routing import Router, physics_key
from pitfleet.mine.sites import DUMP_KINDS, Depot, FuelBay

_POSITIVE_TRUCK_FIELDS = (
    "payload_t", "empty_mass_t", "power_kw", "max_speed_kmh", "max_grade_pct", "fuel_tank_l", "bsfc_g_per_kwh",
)


def _site_field(mine: Mine, symbol: str) -> str:
    for group in ("loaders", "dumps", "fuel_bays"):
        for i, site in enumerate(getattr(mine, group)):
            if site.symbol == symbol:
                return f"{group}[{i}]"
    return "depot"


def _check_values(mine: Mine) -> None:
    grid = mine.grid
    if not grid.cell_size_m > 0:
        raise MineError("mine.cell_size_m", f"must be positive, got {format_value(grid.cell_size_m)}",
                        "give metres per cell")
    shapes = {grid.kind.shape, grid.terrain.shape, grid.elevation_m.shape, grid.lanes.shape}
    if len(shapes) != 1 or grid.kind.ndim != 2:
        raise MineError("map", f"layers have different shapes {sorted(shapes)}", "give every layer the map's shape")
    if not np.all(np.isfinite(grid.elevation_m)):
        raise MineError("map.elevation_m", "holds a value that is not a finite number", "give metres per cell")
    road = grid.road
    if np.any(road & ((grid.terrain < 0) | (grid.terrain > 3))):
        r, c = np.argwhere(road & ((grid.terrain < 0) | (grid.terrain > 3)))[0]
        raise MineError("map.terrain", f"road cell at row {r}, column {c} has no terrain", "give r, n, h or m")
    if np.any(road & ~np.isin(grid.lanes, (1, 2))):
        r, c = np.argwhere(road & ~np.isin(grid.lanes, (1, 2)))[0]
        raise MineError("map.cells", f"road cell at row {r}, column {c} has no lane count", "use . or :")
    if not mine.loaders:
        raise MineError("loaders", "is empty", "add at least one [[loaders]] table")
    if not mine.dumps:
        raise MineError("dumps", "is empty", "add at least one [[dumps]] table")
    symbols = [site.symbol for site in mine.sites]
    for symbol in symbols:
        if symbols.count(symbol) > 1:
            raise MineError(_site_field(mine, symbol), f"symbol {symbol!r} is used twice", "give each site its own")
    cells = [site.cell for site in mine.sites]
    for site in mine.sites if mine.network is None else ():
        field = _site_field(mine, site.symbol)
        r, c = site.cell
        if not grid.inside(r, c):
            raise MineError(field, f"cell ({r}, {c}) is outside the {grid.shape[0]} x {grid.shape[1]} map")
        if grid.kind[r, c] != ROAD:
            raise MineError(field, f"{site.name} at row {r}, column {c} is off the road", "place it on a road cell")
        if grid.lanes[r, c] != 2:
            raise MineError(field, f"{site.name} at row {r}, column {c} is on a single-lane cell", "give it 2 lanes")
        if cells.count(site.cell) > 1:
            raise MineError(field, f"shares row {r}, column {c} with another site", "give each site its own cell")
        if not grid.road_neighbours(r, c):
            raise MineError(
                field, f"{site.name} at row {r}, column {c} has no road next to it", "connect it with road cells"
            )
    for i, loader in enumerate(mine.loaders):
        if (loader.bucket_t is not None and loader.bucket_t <= 0) or loader.bays < 1 or loader.spot_time_s < 0:
            raise MineError(f"loaders[{i}]", "bucket_t and bays must be positive", "fix the capacities")
        if loader.pass_time_s is not None and loader.bucket_t is None:
            raise MineError(f"loaders[{i}].bucket_t", "is missing", "pass_time_s needs tonnes per bucket pass")
        if (loader.pass_time_s is None) == (loader.dig_rate_tph is None):
            raise MineError(f"loaders[{i}]", "needs exactly one of pass_time_s and dig_rate_tph", "give one")
        if (loader.pass_time_s or 1.0) <= 0 or (loader.dig_rate_tph or 1.0) <= 0:
            raise MineError(f"loaders[{i}]", "pass_time_s or dig_rate_tph must be positive")
    for i, dump in enumerate(mine.dumps):
        if dump.kind not in DUMP_KINDS:
            raise MineError(
                f"dumps[{i}].kind", f"unknown dump kind {dump.kind!r}", "use crusher, stockpile or waste_dump"
            )
        if dump.bays < 1 or dump.dump_time_s <= 0 or (dump.throughput_tph is not None and dump.throughput_tph <= 0):
            raise MineError(f"dumps[{i}]", "bays, dump_time_s and throughput_tph must be positive", "fix them")
    for i, bay in enumerate(mine.fuel_bays):
        if bay.bays < 1 or bay.refuel_rate_lpm <= 0:
            raise MineError(f"fuel_bays[{i}]", "bays and refuel_rate_lpm must be positive", "fix them")
    names = [truck.name for truck in mine.truck_types]
    for i, truck in enumerate(mine.truck_types):
        for key in _POSITIVE_TRUCK_FIELDS:
            if not getattr(truck, key) > 0:
                raise MineError(f"truck_types[{i}].{key}", f"must be positive, got {format_value(getattr(truck, key))}")
        if not 0 < truck.efficiency <= 1:
            raise MineError(f"truck_types[{i}].efficiency", f"must be in (0, 1], got {format_value(truck.efficiency)}")
        if names.count(truck.name) > 1:
            raise MineError(f"truck_types[{i}].name", f"{truck.name!r} is defined twice", "rename one of them")
        for key in ("empty_speed_kmh", "loaded_speed_kmh"):  # a constant speed replaces the physics, not the top
            speed = getattr(truck, key)
            if speed is not None and speed > truck.max_speed_kmh:
                raise MineError(f"truck_types[{i}].{key}", f"{format_value(speed)} km/h is above max_speed_kmh "
                                f"({truck.max_speed_kmh:g} km/h)",
                                f"give at most {truck.max_speed_kmh:g}, or raise max_speed_kmh")
    if not mine.fleet or mine.n_trucks < 1:
        raise MineError("fleet", "has no trucks", "add [[fleet]] with truck_type and count >= 1")
    for i, entry in enumerate(mine.fleet):
        if entry.truck_type not in names:
            raise MineError(f"fleet[{i}].truck_type", f"unknown truck type {entry.truck_type!r}", "define it")
        if entry.count < 1:
            raise MineError(f"fleet[{i}].count", f"must be at least 1, got {entry.count}")
    events = mine.events
    for key, value in vars(events).items():
        if not (np.isfinite(value) and value >= 0):
            raise MineError(f"events.{key}", f"must be zero or positive, got {format_value(value)}")
    for part in ("truck", "shovel"):
        if getattr(events, f"{part}_mtbf_h") > 0 and getattr(events, f"{part}_mttr_h") <= 0:
            raise MineError(f"events.{part}_mttr_h", "must be positive when breakdowns are on", "give repair hours")
    if events.closure_rate_per_h > 0 and events.closure_duration_min <= 0:
        raise MineError("events.closure_duration_min", "must be positive when closures are on", "give minutes")


def _check_ranges(mine: Mine) -> None:
    """Every field with a plausible range in ``limits.RANGES`` lies in it (a Mine built in code, too)."""
    grid = mine.grid
    check_grid_size(*grid.shape)
    check_range("mine.cell_size_m", "mine.cell_size_m", grid.cell_size_m)
    low, high = RANGES["map.elevation_m"].low, RANGES["map.elevation_m"].high
    outside = (grid.elevation_m < low) | (grid.elevation_m > high)
    if np.any(outside):
        r, c = (int(v) for v in np.argwhere(outside)[0])
        check_range("map.elevation_m", f"map.elevation_m row {r}, column {c}", float(grid.elevation_m[r, c]))
    groups = {"loaders": mine.loaders, "dumps": mine.dumps, "fuel_bays": mine.fuel_bays,
              "truck_types": mine.truck_types, "fleet": mine.fleet}
    for group, items in groups.items():
        for i, item in enumerate(items):
            for key, value in vars(item).items():
                name = f"{group}.{key}"
                if name in RANGES and value is not None:
                    check_range(name, f"{group}[{i}].{key}", value)
    for key, value in vars(mine.events).items():
        check_range(f"events.{key}", f"events.{key}", value)
    if len(mine.truck_types) > MAX_TRUCK_TYPES:
        raise MineError("truck_types", f"has {len(mine.truck_types)} types, more than the limit of {MAX_TRUCK_TYPES}",
                        "keep the truck types the fleet uses")
    check_fleet_total(mine.n_trucks)


def road_node_count(mine: Mine) -> int:
    """Nodes the road graph of ``mine`` will have (junctions, dead ends and sites), counted without building it.

    Pure loops with no junction get two nodes more each when the graph is compiled; they are not counted here.
    """
    grid = mine.grid
    road = grid.road
    degree = np.zeros(grid.shape, dtype=np.int8)
    for d in range(4):
        degree += grid.neighbour_shift(road, d, False).astype(np.int8)
    is_node = road & (degree != 2)
    for site in mine.sites:
        if grid.inside(*site.cell):
            is_node[site.cell] = True
    return int(np.count_nonzero(is_node))


def _check_road_graph_size(mine: Mine) -> None:
    nodes = road_node_count(mine) if mine.network is None else len(mine.network.nodes)
    if nodes > MAX_ROAD_NODES and mine.network is not None:
        raise MineError("graph.nodes", f"has {nodes:,} nodes, more than the limit of {MAX_ROAD_NODES:,}",
                        "merge junctions that lie close together")
    if nodes > MAX_ROAD_NODES:
        raise MineError(
            "map.cells",
            f"the roads have {nodes:,} junctions, dead ends and sites, more than the limit of {MAX_ROAD_NODES:,}",
            "draw roads as lines one cell wide rather than areas of road, or use larger cells",
        )
    kinds = len({physics_key(truck) for truck in mine.used_truck_types()})
    if kinds * nodes * nodes > MAX_ROUTE_TABLE_ENTRIES:
        most = max(1, MAX_ROUTE_TABLE_ENTRIES // (nodes * nodes))
        raise MineError(
            "truck_types",
            f"{kinds} distinct truck types on {nodes:,} road nodes need {kinds:,} x {nodes:,}^2 = "
            f"{kinds * nodes * nodes:,} travel-time entries, more than the limit of {MAX_ROUTE_TABLE_ENTRIES:,}",
            f"use at most {most} distinct truck types on this map, or fewer junctions",
        )


def _check_closures(mine: Mine) -> None:
    events = mine.events
    concurrent = events.closure_rate_per_h * events.closure_duration_min / 60.0
    if concurrent > MAX_CONCURRENT_CLOSURES:
        raise MineError(
            "events.closure_duration_min",
            f"{format_value(events.closure_rate_per_h)} closures per hour lasting "
            f"{format_value(events.closure_duration_min)} min keep {format_value(round(concurrent, 3))} roads closed "
            f"at once on average, more than the limit of {MAX_CONCURRENT_CLOSURES:g}",
            "give shorter closures or fewer per hour (rate per h x duration in min / 60 at most "
            f"{MAX_CONCURRENT_CLOSURES:g})",
        )


def _check_network(mine: Mine) -> None:
    """A graph mine's nodes and edges: names, ends, lengths, lanes; the matrix form's constant speeds."""
    network = mine.network
    assert network is not None
    if network.form not in FORMS:
        raise MineError("graph.form", f"unknown form {network.form!r}", "use graph or matrix")
    if network.traffic is not None and network.traffic not in TRAFFIC:
        raise MineError("graph.traffic", f"unknown traffic {network.traffic!r}", "use follow or free")
    names = [node.name for node in network.nodes]
    for i, name in enumerate(names):
        if names.index(name) != i:
            raise MineError(f"graph.nodes[{i}].name", f"{name!r} is used by another node", "give each its own name")
        check_range("map.elevation_m", f"graph.nodes[{i}].elevation_m", network.nodes[i].elevation_m)
    if not network.edges:
        raise MineError("graph.edges", "is empty", "add [[graph.edges]] tables with from, to and length_m")
    if len(network.edges) > MAX_GRAPH_EDGES:
        raise MineError("graph.edges", f"has {len(network.edges):,} edges, more than the limit of "
                        f"{MAX_GRAPH_EDGES:,}", "give one edge per road between two nodes")
    held: dict[tuple[int, int], str] = {}
    for site in mine.sites:
        field = _site_field(mine, site.symbol)
        if not (0 <= site.cell[0] < len(names) and site.cell[1] == 0):
            raise MineError(field, f"{site.name} is at {site.cell}, not at a node of graph.nodes",
                            "place it at a node (cell (i, 0) is node i)")
        if site.cell in held:
            raise MineError(field, f"shares node {names[site.cell[0]]!r} with site {held[site.cell]!r}",
                            "give each site its own node")
        held[site.cell] = site.symbol
    limit = max(truck.max_grade_pct for truck in mine.used_truck_types())
    for i, edge in enumerate(network.edges):
        field = f"graph.edges[{i}]"
        if not (0 <= edge.a < len(names) and 0 <= edge.b < len(names)) or edge.a == edge.b:
            raise MineError(field, "must join two different nodes of graph.nodes", "fix from and to")
        check_range("graph.edges.length_m", f"{field}.length_m", edge.length_m)
        if edge.back_length_m is not None:
            check_range("graph.edges.back_length_m", f"{field}.back_length_m", edge.back_length_m)
        if edge.lanes not in (1, 2):
            raise MineError(f"{field}.lanes", f"must be 1 or 2, got {edge.lanes}")
        if edge.speed_limit_kmh is not None:
            check_range("graph.edges.speed_limit_kmh", f"{field}.speed_limit_kmh", edge.speed_limit_kmh)
        grade = network.grade_pct(edge)
        if network.form == "graph" and abs(grade) > limit + 1e-9:
            raise MineError(f"{field}.grade_pct" if edge.grade_pct is not None else f"{field}",
                            f"the road from {names[edge.a]!r} to {names[edge.b]!r} has a {abs(grade):.1f}% grade, "
                            f"steeper than any truck in the fleet may drive ({limit:g}%)",
                            "ease the grade (or the nodes' elevations), or add a truck type with a higher "
                            "max_grade_pct")
    if network.form == "matrix":
        for i, truck in enumerate(mine.truck_types):
            if truck.empty_speed_kmh is None or truck.loaded_speed_kmh is None:
                raise MineError(f"truck_types[{i}].empty_speed_kmh", "is missing",
                                "a matrix-form mine needs constant speeds: give empty_speed_kmh and loaded_speed_kmh")


def _check_grades(mine: Mine) -> None:
    if mine.network is not None:
        return  # a graph mine's grades are its edges' (see _check_network)
    limit = max(truck.max_grade_pct for truck in mine.used_truck_types())
    grades = mine.grid.grades_pct()
    steep = np.abs(np.nan_to_num(grades)) > limit + 1e-9
    if np.any(steep):
        d, r, c = (int(v) for v in np.argwhere(steep)[0])
        r2, c2 = r + DIRECTIONS[d][0], c + DIRECTIONS[d][1]
        raise MineError(
            "map.elevation_m",
            f"the move {DIRECTION_NAMES[d]} from row {r}, column {c} to row {r2}, column {c2} has a "
            f"{abs(grades[d, r, c]):.1f}% grade, steeper than any truck in the fleet may drive ({limit:g}%)",
            "lower the elevation difference, block one of the cells, or add a truck type with a higher max_grade_pct",
        )


def _check_routes(mine: Mine, router: Router) -> None:
    graph = router.graph
    for truck in mine.used_truck_types():
        loaded = router.travel_times_s(truck, loaded=True)
        empty = router.travel_times_s(truck, loaded=False)
        hint = f"connect them by road or ease the grades ({truck.name} may drive at most {truck.max_grade_pct:g}%)"
        for i, loader in enumerate(mine.loaders):
            node = graph.node_at(loader.cell)
            targets = [graph.node_at(d.cell) for d in mine.dumps if d.material == loader.material]
            if not targets:
                raise MineError(
                    f"loaders[{i}].material",
                    f"{loader.name} loads {loader.material} but no dump accepts {loader.material}",
                    "add a crusher or stockpile (ore) or a waste_dump (waste)",
                )
            if not np.any(np.isfinite(loaded[node, targets])):
                raise MineError(
                    f"loaders[{i}]",
                    f"{loader.name} has no route for a loaded {truck.name} truck to any {loader.material} dump",
                    hint,
                )
            if not np.any(np.isfinite(empty[targets, node])):
                raise MineError(
                    f"loaders[{i}]",
                    f"no {loader.material} dump has a route back to {loader.name} for an empty {truck.name} truck",
                    hint,
                )
        loader_nodes = [graph.node_at(loader.cell) for loader in mine.loaders]
        services: list[tuple[str, int, FuelBay | Depot]] = [("fuel_bays", i, b) for i, b in enumerate(mine.fuel_bays)]
        services += [("depot", -1, mine.depot)] if mine.depot else []
        for group, i, site in services:
            node = graph.node_at(site.cell)
            field = group if i < 0 else f"{group}[{i}]"
            if not np.any(np.isfinite(empty[node, loader_nodes])):
                raise MineError(field, f"{site.name} has no route to any loader for an empty {truck.name} truck", hint)
        if mine.fuel_bays:
            bays = [graph.node_at(b.cell) for b in mine.fuel_bays]
            for group in ("loaders", "dumps"):
                for i, site in enumerate(getattr(mine, group)):
                    node = graph.node_at(site.cell)
                    if not np.any(np.isfinite(empty[node, bays])) or not np.any(np.isfinite(empty[bays, node])):
                        raise MineError(
                            f"{group}[{i}]",
                            f"{site.name} has no route to and from any fuel bay for an empty {truck.name} truck",
                            hint,
                        )


def validate(mine: Mine, router: Router | None = None) -> Router:
    """Check a mine as a whole; return its router so callers need not compile the road graph twice.

    Raises:
        MineError: the first problem found, naming the field and the fix.
    """
    _check_values(mine)
    _check_ranges(mine)
    _check_road_graph_size(mine)
    _check_closures(mine)
    if mine.network is not None:
        _check_network(mine)
    _check_grades(mine)
    router = router or Router(mine)
    _check_routes(mine, router)
    return router
