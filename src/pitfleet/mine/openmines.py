"""OpenMines interoperability: import an OpenMines JSON config as a matrix-form mine, export any mine as one.

OpenMines (PyPI ``openmines``, MIT) describes a mine by a charging site (the depot) with truck types and counts,
load sites with shovels, dump sites with dumpers, three distance matrices (km), road-repair event rates and a
shift length (``sim_time``, minutes). Its distance matrices are read the way its code simulates them:
``Road.get_distance`` indexes both ``l2d_road_matrix`` and ``d2l_road_matrix`` as ``[load][dump]``, although
the ``Road`` docstring calls ``d2l_road_matrix[i][j]`` dump i to load j.

Where OpenMines' model differs from pitfleet's, ``import_openmines`` maps each field to the nearest setting and
returns a note for each approximation (``pitfleet mine import-openmines`` prints them).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

from pitfleet.errors import MineError
from pitfleet.mine.files import FileRefusedError, read_bounded_text
from pitfleet.mine.limits import (
    MAX_FILE_BYTES,
    MAX_TRUCK_TYPES,
    MAX_TRUCKS,
    RANGES,
    check_fleet_total,
    check_range,
    format_value,
)
from pitfleet.mine.model import Events, Mine
from pitfleet.mine.network import GraphEdge, GraphNode, RoadNetwork, node_cell, placeholder_grid
from pitfleet.mine.sites import Depot, DumpPoint, LoadingPoint
from pitfleet.mine.trucks import FleetEntry, TruckType

SYMBOLS = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz123456789"
"""site symbols given to imported load and dump sites, in order (the depot is ``0``)"""
MAX_SITES = len(SYMBOLS)
"""the most load and dump sites an import may hold: one map symbol each"""

# What OpenMines simulates in code rather than reading from the config (openmines 0.2: truck.py, road.py).
TRUCK_MTBF_MIN = 360.0
"""``Truck.expected_working_time_without_breakdown``: mean minutes between breakdowns"""
TRUCK_MTTR_MIN = 10.0
"""``Truck.repair_avg_time``: mean minutes of a repair"""
SHOVEL_MTBF_MIN = 480.0
"""the exponential mean of the shovel maintenance check in ``Truck.run``, minutes"""
SHOVEL_MTTR_MIN = 45.0
"""the mean shovel maintenance time, minutes"""
DEFAULT_REPAIR = {"lambda_repair": 1.0 / 120.0, "mu_repair_duration": 60.0, "sigma_repair_duration": 10.0,
                  "mu_punish_distance": 0.4, "sigma_punish_distance": 0.1}
"""``Road``'s defaults for ``road_event_params``, used when a config leaves them out"""
REPAIR_OFF_LAMBDA = 1e-9
"""the repair rate written on export when closures are off (OpenMines cannot take 0: it draws 1/lambda)"""

_TOP = ("mine", "dispatcher", "charging_site", "load_sites", "dump_sites", "road", "sim_time")
_REQUIRED_TOP = ("charging_site", "load_sites", "dump_sites", "road", "sim_time")


class _Obj:
    """A JSON object being read: typed fields by path, unknown keys refused."""

    def __init__(self, data: Any, path: str, keys: tuple[str, ...]) -> None:
        if not isinstance(data, dict):
            raise MineError(path or "top level", f"expected a JSON object, got {type(data).__name__}",
                            "give an OpenMines config")
        unknown = [key for key in data if key not in keys]
        if unknown:
            raise MineError(self._field(path, unknown[0]), "unknown key",
                            f"OpenMines configs have {', '.join(keys)} here")
        self.data, self.path = data, path

    @staticmethod
    def _field(path: str, key: str) -> str:
        return f"{path}.{key}" if path else key

    def field(self, key: str) -> str:
        return self._field(self.path, key)

    def has(self, key: str) -> bool:
        return key in self.data

    def get(self, key: str, default: Any = ...) -> Any:
        if key not in self.data:
            if default is ...:
                raise MineError(self.field(key), "is missing", "add it to the config")
            return default
        return self.data[key]

    def number(self, key: str, default: Any = ..., *, positive: bool = True) -> float:
        value = self.get(key, default)
        return _number(value, self.field(key), positive=positive)

    def text(self, key: str, default: Any = ...) -> str:
        value = self.get(key, default)
        if not isinstance(value, str):
            raise MineError(self.field(key), f"expected a string, got {value!r}", "give a name")
        return value

    def items(self, key: str) -> list[Any]:
        value = self.get(key)
        if not isinstance(value, list) or not value:
            raise MineError(self.field(key), "must be a non-empty list", "give at least one")
        return value


def _number(value: Any, field: str, *, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MineError(field, f"expected a number, got {value!r}", "give a plain number")
    value = float(value)
    if not math.isfinite(value):
        raise MineError(field, f"must be a finite number, got {value!r}", "give a plain number")
    if positive and value <= 0:
        raise MineError(field, f"must be positive, got {format_value(value)}", "give a value above 0")
    if value < 0:
        raise MineError(field, f"must not be negative, got {format_value(value)}", "give 0 or more")
    return value


def _readable(value: float, up: bool) -> str:
    """A bound in at most 3 significant figures, rounded towards the inside of its range (``up`` for a lower
    bound), so that every figure the message allows is accepted: 1/60 reads 0.0167 as a lower bound, 0.0185185
    reads 0.0185 as an upper one. A bound that ``:g`` writes exactly (0.001, 10080) is written as is."""
    if value == 0 or float(f"{value:g}") == value:
        return f"{value:g}"
    step = 10.0 ** (math.floor(math.log10(abs(value))) - 2)
    rounded = (math.ceil if up else math.floor)(value / step) * step
    return f"{float(f'{rounded:.3g}'):g}"


def _check_in_units(key: str, field: str, value: float, scale: float, unit: str, fix: str) -> None:
    """``check_range`` of a pitfleet range, said in the config's own units: ``value`` is in the config's units
    and ``scale`` converts them to the range's (km to m: 1000); the bounds are shown divided by ``scale``.
    A range's 0 (off) is not offered: where the config can turn a feature off, it does so before this check."""
    limit = RANGES[key]
    converted = value * scale
    if not math.isfinite(converted) or not limit.low <= converted <= limit.high:
        raise MineError(field, f"must be between {_readable(limit.low / scale, True)} and "
                        f"{_readable(limit.high / scale, False)} {unit}, got {format_value(value)}", fix)


def _position(obj: _Obj) -> tuple[float | None, float | None]:
    if not obj.has("position"):
        return None, None
    value = obj.get("position")
    if not (isinstance(value, list) and len(value) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
        raise MineError(obj.field("position"), f"must be a list of two numbers, got {value!r}", "give [x, y]")
    return float(value[0]), float(value[1])


def _matrix(road: _Obj, key: str, rows: int, cols: int) -> list[list[float]]:
    value = road.get(key)
    field = road.field(key)
    if not isinstance(value, list) or len(value) != rows:
        got = len(value) if isinstance(value, list) else type(value).__name__
        raise MineError(field, f"must have {rows} rows (one per load site), got {got}",
                        "give one row per load site, indexed [load][dump] as OpenMines' Road.get_distance reads it")
    out = []
    for i, row in enumerate(value):
        if not isinstance(row, list) or len(row) != cols:
            got = len(row) if isinstance(row, list) else type(row).__name__
            raise MineError(f"{field}[{i}]", f"must have {cols} values (one per dump site), got {got}",
                            "give one distance in km per dump site")
        out.append([_number(v, f"{field}[{i}][{j}]") for j, v in enumerate(row)])
    return out


def load_openmines(path: str | os.PathLike[str], *, repairs: str = "closures") -> tuple[Mine, list[str]]:
    """Read an OpenMines JSON config file and import it (see ``import_openmines``).

    Raises:
        MineError: the file is missing, unreadable, not JSON, or not a valid OpenMines config.
    """
    path = Path(path)
    try:
        text = read_bounded_text(path, MAX_FILE_BYTES)
    except FileNotFoundError:
        raise MineError(str(path), "no such file", "give the path of an OpenMines .json config") from None
    except FileRefusedError as err:
        fix = (f"an OpenMines config is a few KB (the limit is {MAX_FILE_BYTES:,} bytes); check that this is an "
               "OpenMines .json config" if err.too_large else "give the path of an OpenMines .json config")
        raise MineError(str(path), err.problem, fix) from None
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise MineError(str(path), f"cannot be read ({err})", "give the path of an OpenMines .json config") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise MineError(path.name, f"is not valid JSON ({err})", "fix the syntax at that line") from None
    return import_openmines(data, repairs=repairs)


def import_openmines(config: Any, *, repairs: str = "closures") -> tuple[Mine, list[str]]:
    """A matrix-form mine from a parsed OpenMines config, and a note for every approximation made.

    Mapping: the charging site becomes the depot (trucks start there); each load site one ore loader whose bays
    are its shovels, loading at their mean rate (tons per cycle over the cycle time); each dump site one stockpile
    whose bays are its dumpers; each truck type one type with its capacity as payload and its speed as a constant
    speed empty and loaded; ``charging_to_load_road_matrix``, ``l2d_road_matrix`` (load to dump) and
    ``d2l_road_matrix`` (dump to load, indexed ``[load][dump]``) one directed edge each, km to m; ``sim_time``
    the mine's shift length; the truck breakdowns and shovel maintenance OpenMines draws in code its MTBF and
    MTTR; road repairs road closures (``repairs="closures"``) or nothing (``"off"``).

    Args:
        config: the parsed JSON.
        repairs: ``closures`` or ``off``.

    Raises:
        MineError: an unknown key, a wrong shape, a negative or zero distance, a matrix that does not match the
            site counts, a truck of zero capacity, ... (one line naming the key).
    """
    if repairs not in ("closures", "off"):
        raise MineError("repairs", f"must be 'closures' or 'off', got {repairs!r}", "use closures or off")
    root = _Obj(config, "", _TOP)
    for key in _REQUIRED_TOP:
        root.get(key)
    notes: list[str] = []
    header = _Obj(root.get("mine", {}), "mine", ("name",))
    name = header.text("name", "OpenMines mine")
    if root.has("dispatcher"):
        notes.append("dispatcher: OpenMines' list of dispatchers to run is not part of a mine; choose pitfleet's "
                     "with --policy")

    charging = _Obj(root.get("charging_site"), "charging_site", ("name", "position", "trucks"))
    depot_name = charging.text("name", "Charging site")
    nodes: list[GraphNode] = [GraphNode(depot_name, *_position(charging))]
    truck_types: list[TruckType] = []
    fleet: list[FleetEntry] = []
    truck_items = charging.items("trucks")
    if len(truck_items) > MAX_TRUCK_TYPES:
        raise MineError("charging_site.trucks", f"has {len(truck_items)} truck types, more than the limit of "
                        f"{MAX_TRUCK_TYPES}", "merge truck types")
    for i, item in enumerate(truck_items):
        t = _Obj(item, f"charging_site.trucks[{i}]", ("type", "count", "capacity", "speed"))
        type_name = t.text("type")
        if type_name in [tt.name for tt in truck_types]:
            raise MineError(t.field("type"), f"{type_name!r} is listed twice", "give each truck type once")
        count = t.get("count")
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise MineError(t.field("count"), f"must be a whole number of at least 1, got {count!r}",
                            "give the number of trucks")
        capacity = t.number("capacity")
        check_range("truck_types.payload_t", t.field("capacity"), capacity)
        speed = t.number("speed")
        check_range("truck_types.empty_speed_kmh", t.field("speed"), speed)
        truck_types.append(TruckType(
            name=type_name, payload_t=capacity, empty_mass_t=max(1.0, 0.8 * capacity),
            power_kw=min(5000.0, max(20.0, 7.5 * capacity)), max_speed_kmh=min(100.0, max(2.0, speed)),
            max_grade_pct=15.0, fuel_tank_l=1000.0, idle_burn_lph=0.0, empty_speed_kmh=speed, loaded_speed_kmh=speed,
        ))
        fleet.append(FleetEntry(type_name, count))
    total = sum(entry.count for entry in fleet)
    if total > MAX_TRUCKS:
        raise MineError("charging_site.trucks[].count", f"add up to {format_value(total)} trucks, more than the "
                        f"limit of {MAX_TRUCKS}", "give fewer trucks")
    check_fleet_total(total)
    notes.append("trucks: OpenMines trucks drive at one constant speed, empty and loaded, on flat roads: imported "
                 "as constant speeds (no grades, no rimpull physics)")
    notes.append("fuel: OpenMines has no fuel model: imported trucks carry no fuel constraint (no fuel bays, "
                 "idle burn 0, so fuel and CO2 read 0; the mass and power figures are placeholders)")

    loaders: list[LoadingPoint] = []
    load_items = root.items("load_sites")
    dump_items = root.items("dump_sites")
    if len(load_items) + len(dump_items) > MAX_SITES:
        raise MineError("load_sites", f"{len(load_items)} load and {len(dump_items)} dump sites are more than the "
                        f"{MAX_SITES} an import can name", "merge sites")
    differing: list[str] = []
    for i, item in enumerate(load_items):
        s = _Obj(item, f"load_sites[{i}]", ("name", "position", "shovels", "parkinglot"))
        site_name = s.text("name", f"Load site {i + 1}")
        nodes.append(GraphNode(site_name, *_position(s)))
        rates = []
        for j, shovel_item in enumerate(s.items("shovels")):
            sh = _Obj(shovel_item, f"load_sites[{i}].shovels[{j}]", ("name", "tons", "cycle_time", "position_offset"))
            tons, cycle = sh.number("tons"), sh.number("cycle_time")
            _check_in_units("loaders.pass_time_s", sh.field("cycle_time"), cycle, 60.0, "min",
                            "give the minutes of one shovel cycle")
            rate = tons / cycle * 60.0
            limit = RANGES["loaders.dig_rate_tph"]
            if not limit.low <= rate <= limit.high:
                raise MineError(sh.field("tons"), f"{format_value(tons)} t per {cycle:g}-minute cycle is "
                                f"{rate:.6g} t/h, outside the {limit.low:g} to {limit.high:g} t/h a shovel loads",
                                f"give between {_readable(limit.low * cycle / 60.0, True)} and "
                                f"{_readable(limit.high * cycle / 60.0, False)} t for a cycle_time of {cycle:g} min")
            rates.append(rate)
        if max(rates) - min(rates) > 1e-9 * max(rates):
            differing.append(site_name)
        rate = sum(rates) / len(rates)
        check_range("loaders.dig_rate_tph", f"load_sites[{i}].shovels", rate)
        check_range("loaders.bays", f"load_sites[{i}].shovels", len(rates))
        loaders.append(LoadingPoint(symbol=SYMBOLS[i], name=site_name, cell=node_cell(len(nodes) - 1),
                                    material="ore", dig_rate_tph=rate, bays=len(rates), spot_time_s=0.0))
    notes.append("shovels: OpenMines queues each truck at one shovel (a shovel-level FIFO); imported as one loader "
                 "per load site with a bay per shovel and one queue (site-level FIFO), loading at tons / cycle_time "
                 "(no whole bucket passes, no spotting time)")
    if differing:
        notes.append(f"shovels: the shovels of {', '.join(differing)} load at different rates; the loader uses "
                     "their mean rate")
    notes.append("loads: OpenMines varies each payload by +-10% and each service time not at all; imported with the "
                 "mean payload and deterministic service times (service_time_cv = 0)")

    dumps: list[DumpPoint] = []
    for i, item in enumerate(dump_items):
        s = _Obj(item, f"dump_sites[{i}]", ("name", "position", "dumpers", "parkinglot"))
        site_name = s.text("name", f"Dump site {i + 1}")
        nodes.append(GraphNode(site_name, *_position(s)))
        count, cycle_sum = 0, 0.0
        for j, dumper_item in enumerate(s.items("dumpers")):
            d = _Obj(dumper_item, f"dump_sites[{i}].dumpers[{j}]", ("name", "count", "cycle_time", "position_offset"))
            n = d.get("count", 1)
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise MineError(d.field("count"), f"must be a whole number of at least 1, got {n!r}",
                                "give the number of dumpers")
            count += n
            cycle = d.number("cycle_time")
            _check_in_units("dumps.dump_time_s", d.field("cycle_time"), cycle, 60.0, "min",
                            "give the minutes a truck takes to dump")
            cycle_sum += n * cycle
        dump_time = cycle_sum / count * 60.0
        check_range("dumps.dump_time_s", f"dump_sites[{i}].dumpers", dump_time)
        check_range("dumps.bays", f"dump_sites[{i}].dumpers", count)
        dumps.append(DumpPoint(symbol=SYMBOLS[len(load_items) + i], name=site_name, cell=node_cell(len(nodes) - 1),
                               kind="stockpile", dump_time_s=dump_time, bays=count))
    names = [node.name for node in nodes]
    for i, node_name in enumerate(names):
        if names.index(node_name) != i:
            raise MineError("load_sites" if i <= len(load_items) else "dump_sites",
                            f"two sites are called {node_name!r}", "give each site its own name")

    road = _Obj(root.get("road"), "road", ("l2d_road_matrix", "d2l_road_matrix", "charging_to_load_road_matrix",
                                           "road_event_params"))
    n_load, n_dump = len(loaders), len(dumps)
    l2d = _matrix(road, "l2d_road_matrix", n_load, n_dump)
    d2l = _matrix(road, "d2l_road_matrix", n_load, n_dump)
    c2l = road.get("charging_to_load_road_matrix")
    if not isinstance(c2l, list) or len(c2l) != n_load:
        got = len(c2l) if isinstance(c2l, list) else type(c2l).__name__
        raise MineError(road.field("charging_to_load_road_matrix"), f"must have {n_load} values (one per load site), "
                        f"got {got}", "give one distance in km per load site")
    to_load = [_number(v, f"road.charging_to_load_road_matrix[{i}]") for i, v in enumerate(c2l)]
    edges: list[GraphEdge] = []

    def edge(a: int, b: int, km: float, field: str) -> None:
        _check_in_units("graph.edges.length_m", field, km, 1000.0, "km", "give the road length in km")
        edges.append(GraphEdge(a, b, km * 1000.0, one_way=True))

    for i in range(n_load):
        edge(0, 1 + i, to_load[i], f"road.charging_to_load_road_matrix[{i}]")
    for i in range(n_load):
        for j in range(n_dump):
            edge(1 + i, 1 + n_load + j, l2d[i][j], f"road.l2d_road_matrix[{i}][{j}]")
            edge(1 + n_load + j, 1 + i, d2l[i][j], f"road.d2l_road_matrix[{i}][{j}]")
    notes.append("roads: d2l_road_matrix is read [load][dump], as OpenMines' Road.get_distance simulates it (its "
                 "docstring says [dump][load]); routes use the direct edge only (k = 1)")
    notes.append("traffic: OpenMines' random jam model is not imported; trucks drive each road at their own "
                 "speed and pass slower ones (traffic = \"free\", the matrix form's default)")

    params = dict(DEFAULT_REPAIR)
    if road.has("road_event_params"):
        given = _Obj(road.get("road_event_params"), "road.road_event_params", tuple(DEFAULT_REPAIR))
        for key in DEFAULT_REPAIR:
            if given.has(key):
                params[key] = given.number(key, positive=False)
    segments = n_load + n_load * n_dump  # one segment per road pair (both directions) in the matrix form
    closure_rate = params["lambda_repair"] * 60.0 * segments if repairs == "closures" else 0.0
    if 0 < closure_rate < RANGES["events.closure_rate_per_h"].low:
        notes.append(f"road repairs: lambda_repair {params['lambda_repair']:g} per minute is under one closure in "
                     "1,000 hours over the mine; imported as no closures")
        closure_rate = 0.0
    closure_min = params["mu_repair_duration"] if closure_rate > 0 else 0.0
    if closure_rate > 0:
        # Only the upper bound is real: a rate under the lower one was imported as no closures above.
        top = RANGES["events.closure_rate_per_h"].high
        if closure_rate > top:
            raise MineError("road.road_event_params.lambda_repair",
                            f"must be at most {_readable(top / 60.0 / segments, False)} per minute per road ({top:g} "
                            f"repairs an hour over the mine's {segments} roads), got "
                            f"{format_value(params['lambda_repair'])}",
                            "give repair events per minute per road, or --repairs off to leave repairs out")
        _check_in_units("events.closure_duration_min", "road.road_event_params.mu_repair_duration", closure_min,
                        1.0, "min", "give the mean minutes a road repair lasts, or --repairs off to leave repairs out")
        notes.append(f"road repairs: OpenMines lengthens a road under repair by {params['mu_punish_distance']:.0%} "
                     f"(a detour); imported as closures of {closure_rate:.3g}/h over the mine (lambda_repair per "
                     f"road pair) lasting {closure_min:g} min, so trucks pick another site meanwhile (--repairs off "
                     "leaves them out)")
    notes.append(f"breakdowns: OpenMines draws truck breakdowns (mean {TRUCK_MTBF_MIN:g} min apart, "
                 f"{TRUCK_MTTR_MIN:g} min repairs) and shovel maintenance (mean {SHOVEL_MTBF_MIN:g} min apart, "
                 f"{SHOVEL_MTTR_MIN:g} min) in its code, not from the config; imported as the matching MTBF and MTTR")
    events = Events(truck_mtbf_h=TRUCK_MTBF_MIN / 60.0, truck_mttr_h=TRUCK_MTTR_MIN / 60.0,
                    shovel_mtbf_h=SHOVEL_MTBF_MIN / 60.0, shovel_mttr_h=SHOVEL_MTTR_MIN / 60.0,
                    closure_rate_per_h=closure_rate, closure_duration_min=closure_min, service_time_cv=0.0)
    minutes = root.number("sim_time")
    _check_in_units("mine.shift_hours", "sim_time", minutes, 1.0 / 60.0, "min", "give the shift length in minutes")
    notes.append(f"shift: sim_time {minutes:g} min is the mine's default shift ({minutes / 60.0:g} h; --hours "
                 "overrides it)")

    network = RoadNetwork("matrix", tuple(nodes), tuple(edges))
    mine = Mine(
        name=name, grid=placeholder_grid(network), loaders=tuple(loaders), dumps=tuple(dumps),
        depot=Depot(symbol="0", name=depot_name, cell=node_cell(0)), truck_types=tuple(truck_types),
        fleet=tuple(fleet), events=events, description=f"imported from OpenMines config {name}",
        network=network, shift_hours=minutes / 60.0,
    )
    from pitfleet.mine.validate import validate

    validate(mine)
    return mine, notes


def export_openmines(mine: Mine) -> tuple[dict[str, Any], list[str]]:
    """An OpenMines config of a mine (grid or graph), and a note for every approximation made.

    Distances are the lengths of the fastest routes of the fleet's first truck type (loaded from load to dump,
    empty from dump to load and from the depot to each load site), in km; a truck type's speed is its constant
    empty speed, or else its mean speed over those routes. Without a depot the first dump site stands in for the
    charging site. Closures become road repairs at the same rate per road.

    Raises:
        MineError: a load site cannot reach a dump site (OpenMines needs every distance).
    """
    from pitfleet.mine.routing import Router

    router = Router(mine)
    notes: list[str] = []
    kinds = mine.used_truck_types()
    first = kinds[0]
    graph = router.graph

    def node_of(site: Any) -> int:
        return graph.node_at(site.cell)

    start = mine.depot if mine.depot is not None else mine.dumps[0]
    if mine.depot is None:
        notes.append(f"charging site: the mine has no depot; {mine.dumps[0].name} stands in for it")

    def length_km(a: Any, b: Any, loaded: bool) -> float:
        if node_of(a) == node_of(b):
            return 0.0
        routes = router.routes(node_of(a), node_of(b), first, loaded, k=1)
        if not routes:
            state = "loaded" if loaded else "empty"
            raise MineError("export", f"no route from {a.name} to {b.name} for a {state} {first.name} truck",
                            "OpenMines needs every load-dump distance; connect the sites")
        return round(routes[0].length_m / 1000.0, 6)

    l2d = [[length_km(lp, d, True) for d in mine.dumps] for lp in mine.loaders]
    d2l = [[length_km(d, lp, False) for d in mine.dumps] for lp in mine.loaders]
    c2l = [length_km(start, lp, False) for lp in mine.loaders]
    trucks = []
    for entry in mine.fleet:
        kind = mine.truck_type(entry.truck_type)
        if kind.empty_speed_kmh is not None and kind.loaded_speed_kmh is not None:
            speed = kind.empty_speed_kmh
            if kind.loaded_speed_kmh != kind.empty_speed_kmh:
                speed = (kind.empty_speed_kmh + kind.loaded_speed_kmh) / 2.0
                notes.append(f"trucks: {kind.name} drives at {kind.empty_speed_kmh:g} km/h empty and "
                             f"{kind.loaded_speed_kmh:g} loaded; OpenMines takes one speed, their mean")
        else:
            metres, seconds = 0.0, 0.0
            for lp in mine.loaders:
                for d in mine.dumps:
                    for a, b, loaded in ((lp, d, True), (d, lp, False)):
                        routes = router.routes(node_of(a), node_of(b), kind, loaded, k=1)
                        if routes:
                            metres += routes[0].length_m
                            seconds += routes[0].time_s
            speed = metres / seconds * 3.6 if seconds > 0 else kind.max_speed_kmh
            notes.append(f"trucks: {kind.name} drives by the physics; OpenMines gets its mean speed over the haul "
                         f"routes, {speed:.1f} km/h")
        trucks.append({"type": kind.name, "count": entry.count, "capacity": kind.payload_t, "speed": round(speed, 6)})
    if len(kinds) > 1 and not router.direct_only:
        notes.append(f"roads: distances are the routes of {first.name}; other truck types may route differently")
    if mine.fuel_bays:
        notes.append("fuel: OpenMines has no fuel model; the fuel bays are left out")
    if any(lp.material == "waste" for lp in mine.loaders) or any(d.material == "waste" for d in mine.dumps):
        notes.append("materials: OpenMines has one material; any load site may send trucks to any dump site")

    def position(site: Any) -> list[float]:
        if mine.network is not None:
            node = mine.network.nodes[site.cell[0]]
            if node.x is not None and node.y is not None:
                return [node.x, node.y]
            return [0.0, 0.0]
        r, c = site.cell
        return [c * mine.grid.cell_size_m / 1000.0, r * mine.grid.cell_size_m / 1000.0]

    def shovels(lp: LoadingPoint) -> list[dict[str, Any]]:
        if lp.pass_time_s is not None:
            assert lp.bucket_t is not None
            tons, cycle = lp.bucket_t, lp.pass_time_s / 60.0
        else:
            assert lp.dig_rate_tph is not None
            tons, cycle = lp.dig_rate_tph / 60.0, 1.0
        return [{"name": f"{lp.name} Shovel-{k + 1}", "tons": tons, "cycle_time": cycle,
                 "position_offset": [0.0, 0.0]} for k in range(lp.bays)]

    if any(lp.spot_time_s > 0 for lp in mine.loaders):
        notes.append("loaders: OpenMines has no spotting time; it is left out")
    events = mine.events
    segments = sum(1 for seg in graph.segments if router.closure_cells(seg.index))
    if events.closure_rate_per_h > 0 and segments:
        params = {"lambda_repair": events.closure_rate_per_h / 60.0 / segments,
                  "mu_repair_duration": events.closure_duration_min}
        notes.append("road repairs: pitfleet's closures become OpenMines repairs at the same rate per road; "
                     "OpenMines lengthens a road under repair instead of closing it")
    else:
        params = {"lambda_repair": REPAIR_OFF_LAMBDA, "mu_repair_duration": 0.0}
    notes.append("breakdowns: OpenMines draws its own truck breakdowns and shovel maintenance; the mine's event "
                 "rates are not written")
    config = {
        "mine": {"name": mine.name},
        "dispatcher": {"type": ["NaiveDispatcher", "RandomDispatcher", "NearestDispatcher", "FixedGroupDispatcher",
                                "SPTFDispatcher", "ShortestQueueDispatcher", "ShortestTripDispatcher"]},
        "charging_site": {"name": start.name, "position": position(start), "trucks": trucks},
        "load_sites": [{"name": lp.name, "position": position(lp), "shovels": shovels(lp),
                        "parkinglot": {"name": f"{lp.name} Parking Lot", "position_offset": [0.0, 0.0]}}
                       for lp in mine.loaders],
        "dump_sites": [{"name": d.name, "position": position(d),
                        "dumpers": [{"count": d.bays, "cycle_time": d.dump_time_s / 60.0,
                                     "position_offset": [0.0, 0.0]}],
                        "parkinglot": {"name": f"{d.name} Parking Lot", "position_offset": [0.0, 0.0]}}
                       for d in mine.dumps],
        "road": {"l2d_road_matrix": l2d, "d2l_road_matrix": d2l, "charging_to_load_road_matrix": c2l,
                 "road_event_params": params},
        "sim_time": (mine.shift_hours or 8.0) * 60.0,
    }
    return config, notes
