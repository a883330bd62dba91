"""Mine files: TOML with the map as ASCII art and optional terrain and elevation layers.

``load_mine`` reads and validates; ``save_mine`` writes atomically; the two round-trip exactly. The format is
documented in ``docs/guide/mines.md``.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import os
import re
import stat
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from pitfleet import _io
from pitfleet.errors import MineError
from pitfleet.mine.grid import (
    BLOCKED,
    NO_TERRAIN,
    OBSTACLE,
    ROAD,
    TERRAIN_CHARS,
    Grid,
    Terrain,
)
from pitfleet.mine.limits import (
    MAX_FILE_BYTES,
    MAX_GRAPH_EDGES,
    MAX_ROAD_NODES,
    MAX_TRUCK_TYPES,
    RANGES,
    check_fleet_total,
    check_grid_size,
    check_range,
    format_value,
)
from pitfleet.mine.model import Events, Mine
from pitfleet.mine.network import FORMS, TRAFFIC, GraphEdge, GraphNode, RoadNetwork, node_cell, placeholder_grid
from pitfleet.mine.sites import DUMP_KINDS, MATERIALS, Depot, DumpPoint, FuelBay, LoadingPoint
from pitfleet.mine.trucks import FleetEntry, TruckType

MAP_CHARS = {"#": (BLOCKED, 0), "*": (OBSTACLE, 0), ".": (ROAD, 2), ":": (ROAD, 1)}
"""map character -> (cell kind, lanes); any letter or digit marks a site (a two-lane road cell)"""
MAP_LEGEND = "# blocked, * obstacle, . road, : single-lane road, or a site symbol (a letter or digit)"
TERRAIN_FROM_CHAR = {char: int(terrain) for terrain, char in TERRAIN_CHARS.items()}
NO_TERRAIN_CHAR = "-"

_REQUIRED = object()


def _default(cls: type, name: str) -> Any:
    """The default of field ``name`` of the dataclass ``cls``: a mine file leaves out what the model defaults."""
    for item in dataclasses.fields(cls):
        if item.name == name and item.default is not dataclasses.MISSING:
            return item.default
    raise KeyError(f"{cls.__name__}.{name} has no default")
TOP_LEVEL_TABLES = ("mine", "map", "graph", "loaders", "dumps", "fuel_bays", "depot", "truck_types", "fleet", "events")


class _Table:
    """A TOML table being read: typed fields with their dotted path, and a check for unknown keys."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, dict):
            raise MineError(path, f"expected a table, got {type(data).__name__}", f"write it as [{path}]")
        self.data = data
        self.path = path
        self.used: set[str] = set()

    def where(self) -> str:
        name, _, index = self.path.partition("[")
        return f"the [[{name}]] table number {int(index[:-1]) + 1}" if index else f"[{self.path}]"

    def field(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def get(self, key: str, kind: type | tuple[type, ...], default: Any = _REQUIRED) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is _REQUIRED:
                stray = [k for k in self.data if k not in self.used]
                close = difflib.get_close_matches(key, stray, n=1)
                if close:  # a typo of a required field reads better as the typo than as a missing field
                    raise MineError(self.field(close[0]), "unknown field", f"did you mean {key}?")
                if not self.path:
                    fix = f"add a [{key}] table" if kind is dict else f"add [[{key}]] tables"
                    raise MineError(key, "is missing", fix)
                raise MineError(self.field(key), "is missing", f"add {key} = ... to {self.where()}")
            return default
        value = self.data[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if float in kinds and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if (isinstance(value, bool) and bool not in kinds) or not isinstance(value, kinds):
            raise MineError(self.field(key), f"expected {_kind_name(kinds)}, got {value!r}",
                            self._type_fix(key, kinds, value))
        if isinstance(value, float) and not math.isfinite(value):
            raise MineError(self.field(key), f"must be a finite number, got {value!r}",
                            self._range_fix(key) or "give a plain number (nan and inf are not values)")
        return value

    def _range_fix(self, key: str) -> str:
        """The fix of this field's range in ``limits.RANGES``, or ``""`` where it has none."""
        limit = RANGES.get(f"{self.path.partition('[')[0]}.{key}")
        return limit.fix if limit is not None else ""

    def _type_fix(self, key: str, kinds: tuple[type, ...], value: Any) -> str:
        """How to write a value of the wrong type: a number in quotes without them, else the kind wanted."""
        if (float in kinds or int in kinds) and isinstance(value, str):
            try:
                number = float(value)
            except ValueError:
                pass
            else:
                if math.isfinite(number):
                    return f"write the number without quotes ({key} = {value.strip()})"
        return self._range_fix(key) or f"give {_kind_name(kinds)}"

    def number(self, key: str, default: Any = _REQUIRED, *, positive: bool = False, minimum: float | None = None,
               ranged: bool = True):
        value = self.get(key, float, default)
        if value is None:
            return None
        if positive and value <= 0:
            raise MineError(self.field(key), f"must be positive, got {format_value(value)}", "give a value above 0")
        if minimum is not None and value < minimum:
            raise MineError(self.field(key), f"must be at least {minimum:g}, got {format_value(value)}")
        if ranged:
            self.check_range(key, value)
        return value

    def integer(self, key: str, default: Any = _REQUIRED, *, minimum: int = 1) -> int:
        value = self.get(key, int, default)
        if value < minimum:
            raise MineError(self.field(key), f"must be at least {minimum}, got {format_value(value)}",
                            f"give a whole number of {minimum} or more")
        self.check_range(key, value)
        return int(value)

    def check_range(self, key: str, value: float) -> None:
        """Refuse a value outside the plausible range of this field, if ``limits.RANGES`` gives one."""
        name = f"{self.path.partition('[')[0]}.{key}"
        if name in RANGES:
            check_range(name, self.field(key), value)

    def finish(self) -> None:
        unknown = [key for key in self.data if key not in self.used]
        if unknown:
            key = unknown[0]
            close = difflib.get_close_matches(key, sorted(self.used), n=1)
            hint = f"did you mean {close[0]}?" if close else f"known fields: {', '.join(sorted(self.used))}"
            raise MineError(self.field(key), "unknown field", hint)


def _kind_name(kinds: tuple[type, ...]) -> str:
    names = {int: "an integer", float: "a number", str: "a string", bool: "true or false", list: "a list"}
    return " or ".join(names.get(k, k.__name__) for k in kinds)


def _table_list(root: _Table, key: str, required: bool) -> list[_Table]:
    raw = root.get(key, list, _REQUIRED if required else [])
    if required and not raw:
        raise MineError(key, "is empty", f"add at least one [[{key}]] table")
    return [_Table(item, f"{key}[{i}]") for i, item in enumerate(raw)]


# --- map layers ----------------------------------------------------------------------------------------
def _rows(text: str, field: str) -> list[str]:
    # Refuse an oversized map from its row count and its first row, before any per-row or per-cell work.
    body = text.strip()
    if body:
        check_grid_size(body.count("\n") + 1, len(body.split("\n", 1)[0].strip()), field)
    lines = [line.rstrip("\r") for line in text.split("\n")]
    while lines and not lines[-1].strip():
        lines.pop()
    while lines and not lines[0].strip():
        lines.pop(0)
    if not lines:
        raise MineError(field, "is empty", "draw the map, one character per cell, one line per row")
    lines = [line.strip() for line in lines]
    width = len(lines[0])
    for i, line in enumerate(lines):
        if len(line) != width:
            raise MineError(
                field, f"row {i} has {len(line)} cells but row 0 has {width}", "make every row the same width"
            )
    return lines


def _parse_map(text: str) -> tuple[np.ndarray, np.ndarray, dict[str, tuple[int, int]]]:
    rows = _rows(text, "map.cells")
    kind = np.zeros((len(rows), len(rows[0])), dtype=np.int8)
    lanes = np.zeros(kind.shape, dtype=np.int8)
    symbols: dict[str, tuple[int, int]] = {}
    for r, line in enumerate(rows):
        for c, char in enumerate(line):
            if char in MAP_CHARS:
                kind[r, c], lanes[r, c] = MAP_CHARS[char]
            elif char.isascii() and char.isalnum():
                if char in symbols:
                    raise MineError(
                        "map.cells",
                        f"site symbol {char!r} appears at row {symbols[char][0]}, column {symbols[char][1]} "
                        f"and again at row {r}, column {c}",
                        "give each site its own symbol",
                    )
                symbols[char] = (r, c)
                kind[r, c], lanes[r, c] = ROAD, 2
            else:
                raise MineError("map.cells", f"row {r}, column {c}: unknown character {char!r}", f"use {MAP_LEGEND}")
    return kind, lanes, symbols


def _parse_terrain(text: str | None, kind: np.ndarray) -> np.ndarray:
    terrain = np.full(kind.shape, NO_TERRAIN, dtype=np.int8)
    if text is None:
        terrain[kind == ROAD] = int(Terrain.NORMAL)
        return terrain
    rows = _rows(text, "map.terrain")
    if (len(rows), len(rows[0])) != kind.shape:
        raise MineError(
            "map.terrain",
            f"is {len(rows)} x {len(rows[0])} cells but map.cells is {kind.shape[0]} x {kind.shape[1]}",
            "draw the terrain layer with the same rows and columns as the map",
        )
    for r, line in enumerate(rows):
        for c, char in enumerate(line):
            if char == NO_TERRAIN_CHAR:
                if kind[r, c] == ROAD:
                    raise MineError(
                        "map.terrain",
                        f"row {r}, column {c} is a road cell but has no terrain ('-')",
                        "give road cells r (road), n (normal), h (hill) or m (mud)",
                    )
            elif char in TERRAIN_FROM_CHAR:
                if kind[r, c] == ROAD:
                    terrain[r, c] = TERRAIN_FROM_CHAR[char]
            else:
                raise MineError(
                    "map.terrain",
                    f"row {r}, column {c}: unknown terrain {char!r}",
                    "use r (road), n (normal), h (hill), m (mud), or - off the road",
                )
    return terrain


_PLAIN_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)
"""an elevation as a plain decimal number: no underscores, no inf/nan, no hexadecimal, no non-ASCII digits"""


def _parse_elevation(text: str | None, shape: tuple[int, int]) -> np.ndarray:
    if text is None:
        return np.zeros(shape)
    lines = [line for line in text.strip().split("\n") if line.strip()]
    if len(lines) != shape[0]:
        raise MineError(
            "map.elevation_m", f"has {len(lines)} rows but map.cells has {shape[0]}", "give one line per map row"
        )
    out = np.zeros(shape)
    for r, line in enumerate(lines):
        items = line.split()
        if len(items) != shape[1]:
            raise MineError(
                "map.elevation_m",
                f"row {r} has {len(items)} values but map.cells has {shape[1]} columns",
                "give one number per cell, separated by spaces",
            )
        for c, item in enumerate(items):
            if _PLAIN_NUMBER.fullmatch(item) is None:
                try:
                    value = float(item)
                except ValueError:
                    raise MineError("map.elevation_m", f"row {r}, column {c}: {item!r} is not a number",
                                    "give metres as plain numbers such as 12 or -3.5") from None
                problem = "is not a finite number" if not math.isfinite(value) else "is not a plain number"
                raise MineError("map.elevation_m", f"row {r}, column {c}: {item!r} {problem}",
                                "give metres as plain numbers such as 12 or -3.5 (no underscores)")
            value = float(item)
            if not math.isfinite(value):
                raise MineError("map.elevation_m", f"row {r}, column {c}: {item!r} is not a finite number",
                                "give metres as plain numbers such as 12 or -3.5")
            check_range("map.elevation_m", f"map.elevation_m row {r}, column {c}", value)
            out[r, c] = value
    return out


# --- road graphs ----------------------------------------------------------------------------------------
TERRAIN_BY_NAME = {terrain.name.lower(): int(terrain) for terrain in Terrain}
_GRAPH_ONLY_EDGE_FIELDS = ("back_length_m", "one_way", "grade_pct", "lanes", "speed_limit_kmh", "terrain")


def _parse_graph(table: _Table) -> RoadNetwork:
    """The [graph] section: its form, [[graph.nodes]] and [[graph.edges]]."""
    form = table.get("form", str, "graph")
    if form not in FORMS:
        raise MineError(table.field("form"), f"unknown form {form!r}",
                        "use graph (roads with lengths and grades) or matrix (directed distances, OpenMines style)")
    traffic = table.get("traffic", str, None)
    if traffic is not None and traffic not in TRAFFIC:
        raise MineError(table.field("traffic"), f"unknown traffic {traffic!r}",
                        "use follow (one file, no overtaking) or free (each truck at its own speed)")
    node_tables = [_Table(item, f"graph.nodes[{i}]") for i, item in enumerate(table.get("nodes", list))]
    if not node_tables:
        raise MineError("graph.nodes", "is empty", "add [[graph.nodes]] tables, one per site and junction")
    if len(node_tables) > MAX_ROAD_NODES:
        raise MineError("graph.nodes", f"has {len(node_tables):,} nodes, more than the limit of {MAX_ROAD_NODES:,}",
                        "merge junctions that lie close together")
    nodes: list[GraphNode] = []
    index: dict[str, int] = {}
    for t in node_tables:
        name = t.get("name", str)
        if not name.strip():
            raise MineError(t.field("name"), "is empty", "give the node a name")
        if name in index:
            raise MineError(t.field("name"), f"{name!r} is used by another node", "give each node its own name")
        index[name] = len(nodes)
        x, y = t.number("x", None, ranged=False), t.number("y", None, ranged=False)
        if (x is None) != (y is None):
            raise MineError(t.field("y" if y is None else "x"), "is missing", "give both x and y, or neither")
        if form == "matrix" and "elevation_m" in t.data:
            raise MineError(t.field("elevation_m"), "is a field of the graph form",
                            "leave it out of a matrix-form mine (its edges have no grades), or set "
                            "graph.form = \"graph\"")
        elevation = t.get("elevation_m", float, 0.0)
        check_range("map.elevation_m", t.field("elevation_m"), elevation)
        t.finish()
        nodes.append(GraphNode(name, x, y, elevation))
    edge_tables = [_Table(item, f"graph.edges[{i}]") for i, item in enumerate(table.get("edges", list))]
    if not edge_tables:
        raise MineError("graph.edges", "is empty", "add [[graph.edges]] tables with from, to and length_m")
    if len(edge_tables) > MAX_GRAPH_EDGES:
        raise MineError("graph.edges", f"has {len(edge_tables):,} edges, more than the limit of {MAX_GRAPH_EDGES:,}",
                        "give one edge per road between two nodes")
    edges: list[GraphEdge] = []
    seen: dict[tuple[int, int], int] = {}
    for i, t in enumerate(edge_tables):
        ends = []
        for key in ("from", "to"):
            name = t.get(key, str)
            if name not in index:
                close = difflib.get_close_matches(name, list(index), n=1)
                hint = f"did you mean {close[0]}?" if close else "name a node of [[graph.nodes]]"
                raise MineError(t.field(key), f"unknown node {name!r}", hint)
            ends.append(index[name])
        a, b = ends
        if a == b:
            raise MineError(t.field("to"), f"the edge starts and ends at {nodes[a].name!r}", "join two different nodes")
        length = t.number("length_m", positive=True)
        if form == "matrix":
            for key in _GRAPH_ONLY_EDGE_FIELDS:
                if key in t.data:
                    raise MineError(t.field(key), "is a field of the graph form",
                                    "leave it out of a matrix-form mine, or set graph.form = \"graph\"")
            if (a, b) in seen:
                raise MineError(t.path, f"repeats the edge from {nodes[a].name!r} to {nodes[b].name!r} "
                                f"(graph.edges[{seen[(a, b)]}])", "give each origin and target pair once")
            seen[(a, b)] = i
            t.finish()
            edges.append(GraphEdge(a, b, length, one_way=True))
            continue
        back = t.number("back_length_m", None, positive=True)
        one_way = t.get("one_way", bool, False)
        if one_way and back is not None:
            raise MineError(t.field("back_length_m"), "is given for a one-way edge", "leave one of them out")
        grade = t.get("grade_pct", float, None)
        if grade is not None:
            check_range("graph.edges.grade_pct", t.field("grade_pct"), grade)
        lanes = t.integer("lanes", 2)
        if lanes > 2:
            raise MineError(t.field("lanes"), f"must be 1 or 2, got {lanes}", "give 1 (one way at a time) or 2")
        limit = t.number("speed_limit_kmh", None, positive=True)
        terrain_name = t.get("terrain", str, "normal")
        if terrain_name not in TERRAIN_BY_NAME:
            raise MineError(t.field("terrain"), f"unknown terrain {terrain_name!r}",
                            f"use {', '.join(TERRAIN_BY_NAME)}")
        t.finish()
        edges.append(GraphEdge(a, b, length, back, one_way, grade, lanes, limit, TERRAIN_BY_NAME[terrain_name]))
    table.finish()
    return RoadNetwork(form, tuple(nodes), tuple(edges), traffic)


# --- whole mine -----------------------------------------------------------------------------------------
def mine_from_dict(data: dict[str, Any]) -> Mine:
    """Build a Mine from the parsed TOML of a mine file (not yet validated as a whole; see ``validate``).

    Raises:
        MineError: naming the first field that is missing, mistyped, out of range or unknown.
    """
    root = _Table(data, "")
    # A misspelt table name is reported as such, before anything that depends on the table is checked.
    root.used.update(TOP_LEVEL_TABLES)
    root.finish()
    root.used.clear()
    header = _Table(root.get("mine", dict), "mine")
    name = header.get("name", str)
    description = header.get("description", str, "")
    is_graph = "graph" in data
    if is_graph and "map" in data:
        raise MineError("graph", "is given with a [map] section", "describe the mine as a grid [map] or a road "
                        "[graph], not both")
    if is_graph and "cell_size_m" in header.data:
        raise MineError("mine.cell_size_m", "is a field of grid mines", "leave it out of a [graph] mine")
    if not is_graph and "map" not in data:
        raise MineError("map", "is missing", "add a [map] table (a grid) or a [graph] table (a road graph)")
    cell_size = None if is_graph else header.number("cell_size_m", positive=True)
    shift_hours = header.number("shift_hours", None, positive=True, ranged=False)
    if shift_hours is not None:
        check_range("mine.shift_hours", header.field("shift_hours"), shift_hours)
    header.finish()

    network: RoadNetwork | None = None
    symbols: dict[str, tuple[int, int]] = {}
    if is_graph:
        network = _parse_graph(_Table(root.get("graph", dict), "graph"))
        grid = placeholder_grid(network)
        root.used.add("map")
    else:
        layers = _Table(root.get("map", dict), "map")
        kind, lanes, symbols = _parse_map(layers.get("cells", str))
        terrain = _parse_terrain(layers.get("terrain", str, None), kind)
        elevation = _parse_elevation(layers.get("elevation_m", str, None), kind.shape)
        layers.finish()
        assert cell_size is not None
        grid = Grid(kind=kind, terrain=terrain, elevation_m=elevation, lanes=lanes, cell_size_m=cell_size)
        root.used.add("graph")

    placed: set[str] = set()
    site_of_node: dict[int, str] = {}

    def site_cell(table: _Table) -> tuple[str, tuple[int, int]]:
        symbol = table.get("symbol", str)
        if len(symbol) != 1 or not (symbol.isascii() and symbol.isalnum()):
            raise MineError(table.field("symbol"), f"{symbol!r} is not one letter or digit", "use e.g. A or 3")
        if symbol in placed:
            raise MineError(table.field("symbol"), f"{symbol!r} is used by another site", "give each site its own")
        if network is not None:
            node_name = table.get("node", str, symbol)
            names = [node.name for node in network.nodes]
            if node_name not in names:
                close = difflib.get_close_matches(node_name, names, n=1)
                hint = f"did you mean {close[0]}?" if close else "name a node of [[graph.nodes]] (node = \"...\")"
                raise MineError(table.field("node"), f"unknown node {node_name!r}", hint)
            node = names.index(node_name)
            if node in site_of_node:
                raise MineError(table.field("node"), f"node {node_name!r} already holds site {site_of_node[node]!r}",
                                "give each site its own node")
            site_of_node[node] = symbol
            placed.add(symbol)
            return symbol, node_cell(node)
        if symbol not in symbols:
            raise MineError(table.field("symbol"), f"{symbol!r} is not on the map", f"put {symbol} on a road cell")
        placed.add(symbol)
        return symbol, symbols[symbol]

    loaders = []
    for t in _table_list(root, "loaders", required=True):
        symbol, cell = site_cell(t)
        material = t.get("material", str)
        if material not in MATERIALS:
            raise MineError(t.field("material"), f"unknown material {material!r}", "use ore or waste")
        pass_time = t.number("pass_time_s", _default(LoadingPoint, "pass_time_s"), positive=True)
        dig_rate = t.number("dig_rate_tph", _default(LoadingPoint, "dig_rate_tph"), positive=True)
        bucket = t.number("bucket_t", _default(LoadingPoint, "bucket_t"), positive=True)
        loader_name = t.get("name", str, f"Loader {symbol}")
        bays = t.integer("bays", _default(LoadingPoint, "bays"))
        spot = t.number("spot_time_s", _default(LoadingPoint, "spot_time_s"), minimum=0.0)
        t.finish()  # a misspelt field (bucket = 40) is reported before the checks that depend on it
        if pass_time is not None and bucket is None:
            raise MineError(t.field("bucket_t"), "is missing", "give tonnes per bucket pass (pass_time_s needs it)")
        if pass_time is not None and dig_rate is not None:
            raise MineError(t.path, "gives both pass_time_s and dig_rate_tph", "keep one of them")
        if pass_time is None and dig_rate is None:
            raise MineError(
                t.path, "needs pass_time_s or dig_rate_tph", "give seconds per bucket pass or tonnes per hour"
            )
        loaders.append(
            LoadingPoint(
                symbol=symbol, name=loader_name, cell=cell, material=material, bucket_t=bucket, pass_time_s=pass_time,
                dig_rate_tph=dig_rate, bays=bays, spot_time_s=spot,
            )
        )

    dumps = []
    for t in _table_list(root, "dumps", required=True):
        symbol, cell = site_cell(t)
        dump_kind = t.get("kind", str)
        if dump_kind not in DUMP_KINDS:
            raise MineError(t.field("kind"), f"unknown dump kind {dump_kind!r}", "use crusher, stockpile or waste_dump")
        dumps.append(
            DumpPoint(
                symbol=symbol, name=t.get("name", str, f"Dump {symbol}"), cell=cell, kind=dump_kind,
                dump_time_s=t.number("dump_time_s", _default(DumpPoint, "dump_time_s"), positive=True),
                bays=t.integer("bays", _default(DumpPoint, "bays")),
                throughput_tph=t.number("throughput_tph", _default(DumpPoint, "throughput_tph"), positive=True),
            )
        )
        t.finish()

    fuel_bays = []
    for t in _table_list(root, "fuel_bays", required=False):
        symbol, cell = site_cell(t)
        fuel_bays.append(
            FuelBay(
                symbol=symbol, name=t.get("name", str, f"Fuel bay {symbol}"), cell=cell,
                bays=t.integer("bays", _default(FuelBay, "bays")),
                refuel_rate_lpm=t.number("refuel_rate_lpm", _default(FuelBay, "refuel_rate_lpm"), positive=True),
                setup_time_s=t.number("setup_time_s", _default(FuelBay, "setup_time_s"), minimum=0.0),
            )
        )
        t.finish()

    depot = None
    if "depot" in root.data:
        t = _Table(root.get("depot", dict), "depot")
        symbol, cell = site_cell(t)
        depot = Depot(symbol=symbol, name=t.get("name", str, "Depot"), cell=cell)
        t.finish()

    unused = sorted(set(symbols) - placed)
    if unused:
        r, c = symbols[unused[0]]
        raise MineError(
            "map.cells",
            f"symbol {unused[0]!r} at row {r}, column {c} is not declared as a site",
            "add a site table with this symbol, or draw the cell as . road",
        )

    truck_types = []
    type_tables = _table_list(root, "truck_types", required=True)
    if len(type_tables) > MAX_TRUCK_TYPES:
        raise MineError("truck_types", f"has {len(type_tables)} tables, more than the limit of {MAX_TRUCK_TYPES}",
                        "keep the truck types the fleet uses")
    for t in type_tables:
        efficiency = t.number("efficiency", _default(TruckType, "efficiency"), positive=True, ranged=False)
        if efficiency > 1.0:
            raise MineError(t.field("efficiency"), f"must be at most 1, got {format_value(efficiency)}",
                            "use e.g. 0.85")
        t.check_range("efficiency", efficiency)
        threshold = t.number("refuel_threshold_pct", _default(TruckType, "refuel_threshold_pct"), minimum=0.0,
                             ranged=False)
        if threshold >= 100.0:
            raise MineError(t.field("refuel_threshold_pct"), f"must be below 100, got {format_value(threshold)}")
        t.check_range("refuel_threshold_pct", threshold)
        truck_types.append(
            TruckType(
                name=t.get("name", str), payload_t=t.number("payload_t", positive=True),
                empty_mass_t=t.number("empty_mass_t", positive=True), power_kw=t.number("power_kw", positive=True),
                max_speed_kmh=t.number("max_speed_kmh", positive=True),
                max_grade_pct=t.number("max_grade_pct", positive=True),
                fuel_tank_l=t.number("fuel_tank_l", positive=True),
                idle_burn_lph=t.number("idle_burn_lph", minimum=0.0), efficiency=efficiency,
                retarder_kw=t.number("retarder_kw", _default(TruckType, "retarder_kw"), minimum=0.0),
                bsfc_g_per_kwh=t.number("bsfc_g_per_kwh", _default(TruckType, "bsfc_g_per_kwh"), positive=True),
                refuel_threshold_pct=threshold,
                empty_speed_kmh=t.number("empty_speed_kmh", None, positive=True),
                loaded_speed_kmh=t.number("loaded_speed_kmh", None, positive=True),
            )
        )
        if (truck_types[-1].empty_speed_kmh is None) != (truck_types[-1].loaded_speed_kmh is None):
            missing = "loaded_speed_kmh" if truck_types[-1].loaded_speed_kmh is None else "empty_speed_kmh"
            raise MineError(t.field(missing), "is missing", "give constant speeds both empty and loaded, or neither")
        t.finish()
    names = [truck.name for truck in truck_types]
    for i, truck_name in enumerate(names):
        if names.index(truck_name) != i:
            raise MineError(f"truck_types[{i}].name", f"{truck_name!r} is defined twice", "rename one of them")

    fleet = []
    for t in _table_list(root, "fleet", required=True):
        type_name = t.get("truck_type", str)
        if type_name not in names:
            close = difflib.get_close_matches(type_name, names, n=1)
            hint = f"did you mean {close[0]}?" if close else f"define it in [[truck_types]] (known: {', '.join(names)})"
            raise MineError(t.field("truck_type"), f"unknown truck type {type_name!r}", hint)
        fleet.append(FleetEntry(type_name, t.integer("count", minimum=1)))
        t.finish()
    check_fleet_total(sum(entry.count for entry in fleet))

    root.used.update({"fuel_bays", "depot", "events"})  # optional tables: known even when absent
    events = Events()
    if "events" in root.data:
        t = _Table(root.get("events", dict), "events")
        events = Events(**{item.name: t.number(item.name, _default(Events, item.name), minimum=0.0)
                           for item in dataclasses.fields(Events)})
        t.finish()
    root.finish()
    return Mine(
        name=name, grid=grid, loaders=tuple(loaders), dumps=tuple(dumps), fuel_bays=tuple(fuel_bays),
        depot=depot, truck_types=tuple(truck_types), fleet=tuple(fleet), events=events, description=description,
        network=network, shift_hours=shift_hours,
    )


def _drop_none(table: dict[str, Any]) -> dict[str, Any]:
    return {key: value for key, value in table.items() if value is not None}


def _graph_to_dict(network: RoadNetwork) -> dict[str, Any]:
    names = [node.name for node in network.nodes]
    terrain_names = {value: key for key, value in TERRAIN_BY_NAME.items()}
    nodes = [_drop_none({"name": n.name, "x": n.x, "y": n.y, "elevation_m": n.elevation_m or None})
             for n in network.nodes]
    edges = []
    for e in network.edges:
        item: dict[str, Any] = {"from": names[e.a], "to": names[e.b], "length_m": e.length_m}
        if network.form == "graph":
            item.update(_drop_none({
                "back_length_m": e.back_length_m, "one_way": e.one_way or None, "grade_pct": e.grade_pct,
                "lanes": e.lanes, "speed_limit_kmh": e.speed_limit_kmh, "terrain": terrain_names[e.terrain],
            }))
        edges.append(item)
    return {"form": network.form, **({"traffic": network.traffic} if network.traffic else {}), "nodes": nodes,
            "edges": edges}


def mine_to_dict(mine: Mine) -> dict[str, Any]:
    """The TOML document of a mine, as nested dicts (inverse of ``mine_from_dict``)."""
    if mine.network is not None:
        return _mine_to_dict(mine, {"graph": _graph_to_dict(mine.network)})
    grid = mine.grid
    char_of = {value: char for char, value in MAP_CHARS.items()}
    chars = np.empty(grid.shape, dtype="<U1")
    for r in range(grid.shape[0]):
        for c in range(grid.shape[1]):
            kind = int(grid.kind[r, c])
            chars[r, c] = char_of[(kind, int(grid.lanes[r, c]) if kind == ROAD else 0)]
    for site in mine.sites:
        chars[site.cell] = site.symbol
    terrain_chars = np.full(grid.shape, NO_TERRAIN_CHAR, dtype="<U1")
    for terrain, char in TERRAIN_CHARS.items():
        terrain_chars[grid.terrain == int(terrain)] = char
    layers: dict[str, Any] = {
        "cells": "\n".join("".join(row) for row in chars) + "\n",
        "terrain": "\n".join("".join(row) for row in terrain_chars) + "\n",
    }
    if np.any(grid.elevation_m != 0):
        layers["elevation_m"] = "\n".join(" ".join(repr(float(v)) for v in row) for row in grid.elevation_m) + "\n"
    return _mine_to_dict(mine, {"map": layers})


def _mine_to_dict(mine: Mine, layout: dict[str, Any]) -> dict[str, Any]:
    """The document of a mine around its layout (``{"map": ...}`` or ``{"graph": ...}``)."""
    header: dict[str, Any] = {"name": mine.name, "description": mine.description}
    if mine.network is None:
        header["cell_size_m"] = mine.grid.cell_size_m
    if mine.shift_hours is not None:
        header["shift_hours"] = mine.shift_hours
    doc: dict[str, Any] = {
        "mine": header,
        **layout,
        "loaders": [
            _drop_none({
                "symbol": s.symbol, "name": s.name, "material": s.material, "bucket_t": s.bucket_t,
                "pass_time_s": s.pass_time_s, "dig_rate_tph": s.dig_rate_tph, "bays": s.bays,
                "spot_time_s": s.spot_time_s,
            })
            for s in mine.loaders
        ],
        "dumps": [
            _drop_none({
                "symbol": s.symbol, "name": s.name, "kind": s.kind, "dump_time_s": s.dump_time_s, "bays": s.bays,
                "throughput_tph": s.throughput_tph,
            })
            for s in mine.dumps
        ],
    }
    if mine.fuel_bays:
        doc["fuel_bays"] = [
            {"symbol": s.symbol, "name": s.name, "bays": s.bays, "refuel_rate_lpm": s.refuel_rate_lpm,
             "setup_time_s": s.setup_time_s}
            for s in mine.fuel_bays
        ]
    if mine.depot is not None:
        doc["depot"] = {"symbol": mine.depot.symbol, "name": mine.depot.name}
    if mine.network is not None:  # a site names its node unless the node is named as the site's symbol
        names = [node.name for node in mine.network.nodes]
        tables = [*doc["loaders"], *doc["dumps"], *doc.get("fuel_bays", []),
                  *([doc["depot"]] if "depot" in doc else [])]
        for table, site in zip(tables, mine.sites, strict=True):
            node_name = names[site.cell[0]]
            if node_name != site.symbol:
                items = list(table.items())
                table.clear()
                table.update([items[0], ("node", node_name), *items[1:]])
    doc["truck_types"] = [_drop_none(dict(vars(t))) for t in mine.truck_types]
    doc["fleet"] = [{"truck_type": e.truck_type, "count": e.count} for e in mine.fleet]
    doc["events"] = dict(vars(mine.events))
    return doc


_HEADER = """\
# pitfleet mine file (format: docs/guide/mines.md)
# map.cells: # blocked, * obstacle, . road (two-way), : single-lane road, letters/digits mark sites.
# map.terrain: r road, n normal, h hill, m mud, - off the road. map.elevation_m: metres, one row per line.
# A road-graph mine has a [graph] section (nodes and edges) instead of [map]; sites name their node.
"""


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        if "\n" in value and '"""' not in value and "\\" not in value:
            return '"""\n' + value + '"""'
        return json.dumps(value, ensure_ascii=False)
    raise TypeError(f"cannot write {type(value).__name__} to a mine file")


def _toml_table(header: str, table: dict[str, Any]) -> str:
    lines = [header]
    lines += [f"{key} = {_toml_value(value)}" for key, value in table.items()]
    return "\n".join(lines) + "\n"


def dumps_mine(mine: Mine) -> str:
    """The mine as the text of a mine file: a fixed layout, one table per section, the map drawn as ASCII."""
    parts = [_HEADER]
    for key, value in mine_to_dict(mine).items():
        if key == "graph":
            parts.append(_toml_table("[graph]", {k: v for k, v in value.items() if k in ("form", "traffic")}))
            parts += [_toml_table(f"[[graph.{part}]]", item) for part in ("nodes", "edges") for item in value[part]]
        elif isinstance(value, list):
            parts += [_toml_table(f"[[{key}]]", item) for item in value]
        else:
            parts.append(_toml_table(f"[{key}]", value))
    return "\n".join(parts)


_BOM = "\ufeff"
_PRESCAN_CHARS = 1 << 20
"""texts longer than this have their map size checked before parsing (16 MB of TOML parse in about a second)"""
_CELLS_START = re.compile(r"^[ \t]*cells[ \t]*=[ \t]*(\"\"\"|\'\'\')", re.MULTILINE)


def _prescan_map(text: str) -> None:
    """Refuse an oversized map in a long text from the raw ``cells = \"\"\"...\"\"\"`` block, before parsing."""
    if len(text) < _PRESCAN_CHARS:
        return
    start = _CELLS_START.search(text)
    if start is None:
        return
    end = text.find(start.group(1), start.end())
    body = text[start.end():end if end >= 0 else len(text)].strip()
    if body:
        check_grid_size(body.count("\n") + 1, len(body.split("\n", 1)[0].strip()))


def loads_mine(text: str, source: str = "<string>") -> Mine:
    """Parse and validate the text of a mine file.

    A UTF-8 byte-order mark at the start (some Windows editors write one) is ignored.

    Args:
        text: TOML text.
        source: name of the file, for messages.

    Raises:
        MineError: the first problem found, naming the field and the fix.
    """
    from pitfleet.mine.validate import validate

    text = text.removeprefix(_BOM)
    if len(text) > MAX_FILE_BYTES:
        raise MineError(source, f"has {len(text):,} characters, more than the limit of {MAX_FILE_BYTES:,}",
                        "a mine file at the map-size limit is about 10 MB; check that this is a mine file")
    _prescan_map(text)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise MineError(source, f"is not valid TOML ({err})", "fix the syntax at that line") from None
    except ValueError:  # Python refuses to convert integers of more than 4,300 digits
        raise MineError(source, "holds an integer of more than 4,300 digits",
                        "give every number with a plausible size (see docs/guide/limits.md)") from None
    mine = mine_from_dict(data)
    validate(mine)
    return mine


class FileRefusedError(Exception):
    """A file that ``read_bounded_text`` will not read: not a regular file, or larger than the limit."""

    def __init__(self, problem: str, too_large: bool = False) -> None:
        super().__init__(problem)
        self.problem = problem
        self.too_large = too_large


def read_bounded_text(path: str | os.PathLike[str], limit: int) -> str:
    """The UTF-8 text of a regular file of at most ``limit`` bytes, read without hanging or exhausting memory.

    The file is opened without blocking (a FIFO with no writer would block ``open``), refused unless it is a
    regular file (a device or FIFO reports size 0 and may never end), and at most ``limit + 1`` bytes are read
    whatever its reported size (a file may grow after the check).

    Raises:
        FileNotFoundError: no such file.
        FileRefusedError: a folder, device, FIFO or socket, or a file over ``limit`` bytes.
        OSError: it cannot be read.
        UnicodeDecodeError: it is not UTF-8 text.
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    fd = os.open(path, flags)
    try:
        info = os.fstat(fd)
        if stat.S_ISDIR(info.st_mode):
            raise FileRefusedError("cannot be read: it is a folder, not a file")
        if not stat.S_ISREG(info.st_mode):
            kind = ("a FIFO" if stat.S_ISFIFO(info.st_mode) else "a socket" if stat.S_ISSOCK(info.st_mode)
                    else "a device" if stat.S_ISCHR(info.st_mode) or stat.S_ISBLK(info.st_mode) else "not a file")
            raise FileRefusedError(f"is {kind}, not a regular file")
        if info.st_size > limit:
            raise FileRefusedError(f"is {info.st_size:,} bytes, more than the limit of {limit:,}", too_large=True)
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        chunks: list[bytes] = []
        remaining = limit + 1
        while remaining > 0:
            chunk = os.read(fd, min(remaining, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            remaining -= len(chunk)
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > limit:
        raise FileRefusedError(f"is more than the limit of {limit:,} bytes", too_large=True)
    return data.decode("utf-8").replace("\r\n", "\n").replace("\r", "\n")  # newlines as read_text gives them


def load_mine(path: str | os.PathLike[str]) -> Mine:
    """Read and validate a mine file.

    Raises:
        MineError: the file is missing, unreadable, or describes an invalid mine.
    """
    path = Path(path)
    try:
        text = read_bounded_text(path, MAX_FILE_BYTES)
    except FileNotFoundError:
        raise MineError(str(path), "no such file", "give the path of a .toml mine file") from None
    except FileRefusedError as err:
        fix = ("a mine file at the map-size limit is about 10 MB; check that this is a mine file" if err.too_large
               else "give the path of a .toml mine file")
        raise MineError(str(path), err.problem, fix) from None
    except UnicodeDecodeError as err:
        raise MineError(str(path), f"cannot be read: it is not UTF-8 text (byte {err.start} is "
                        f"{err.object[err.start]:#04x})", "give the path of a .toml mine file, saved as UTF-8 "
                        "(a PNG or other binary file is not one)") from None
    except OSError as err:
        raise MineError(str(path), f"cannot be read ({err.strerror or err})",
                        "check the path and its permissions") from None
    if _is_json(text, path):
        raise MineError(str(path), "is JSON, not a mine file (TOML)",
                        f"if it is an OpenMines config, convert it first: {import_command(path)}")
    return loads_mine(text, source=path.name)


def import_command(path: str | os.PathLike[str]) -> str:
    """The command that converts the OpenMines config ``path`` to a mine file, for messages."""
    return f"pitfleet mine import-openmines {path} -o mine.toml"


def _is_json(text: str, path: Path) -> bool:
    """Whether a file given as a mine file is JSON: it parses as a JSON object, or it is called .json and is not
    TOML (a mine file cannot start with ``{``, so other TOML files are never parsed twice)."""
    body = text.removeprefix(_BOM).lstrip()
    if body.startswith("{"):
        try:
            return isinstance(json.loads(body), dict)
        except (ValueError, RecursionError):
            return path.suffix.lower() == ".json"
    if path.suffix.lower() != ".json":
        return False
    try:
        tomllib.loads(body)
    except (ValueError, RecursionError):
        return True
    return False


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write a text file atomically, creating its folder (see :func:`pitfleet._io.atomic_write_text`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _io.atomic_write_text(path, text)


def save_mine(mine: Mine, path: str | os.PathLike[str]) -> None:
    """Write a mine file atomically; ``load_mine`` gives back an equal Mine."""
    atomic_write_text(path, dumps_mine(mine))
