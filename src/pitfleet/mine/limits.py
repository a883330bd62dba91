"""Every size and physical range a mine file or a shift may set, in one table.

The mine-file reader (``pitfleet.mine.files``), the whole-mine validator (``pitfleet.mine.validate``), the
simulator and the command line all read their bounds from here, and ``docs/guide/limits.md`` lists the same
values, so an error message and the manual cannot disagree. Each bound says why it has its value.

The ranges admit real mines, including the coarse data of OpenMines configurations (0.5 t buckets on 1-minute
cycles, 10 km/h trucks, hauls of tens of kilometres), and refuse values that are typing mistakes or would make
a run take hours or exhaust memory (``cell_size_m = 1e300``, ``fuel_tank_l = 1e-6``, a billion trucks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pitfleet.errors import MineError

# --- sizes -------------------------------------------------------------------------------------------------
MAX_TRUCKS = 2000
"""the largest fleet, per [[fleet]] entry, in total, and for --trucks (the largest open-pit fleets run a few
hundred trucks; a shift of 2,000 trucks still simulates in minutes)"""
MAX_TRUCK_TYPES = 50
"""the most [[truck_types]] tables (every type in the fleet costs its own route tables)"""
MAX_GRID_SIDE = 4000
"""the most rows, and the most columns, of a map (a straight 34.5 km haul fits at 10 m cells)"""
MAX_GRID_CELLS = 500_000
"""the most cells of a map, rows x columns (reading and validating a map this size takes a few seconds and
about 0.3 GB; a 5 km square pit at 10 m cells is 250,000)"""
MAX_ROAD_NODES = 2000
"""the most road-graph nodes (junctions, dead ends and sites): validation and routing keep travel-time tables
of nodes x nodes per truck type"""
MAX_ROUTE_TABLE_ENTRIES = 16_000_000
"""the most road nodes squared x distinct truck types (types that differ only in name count once): every
distinct type costs two all-pairs travel-time tables of nodes x nodes (30 MB and half a second each at 1,936
nodes), so at the node limit 4 distinct types are allowed, at 1,000 nodes 16, at 565 nodes all 50"""
MAX_GRAPH_EDGES = 50_000
"""the most [[graph.edges]] of a road-graph mine (edge costs are computed edge by edge per truck type and load;
a matrix-form mine of 2,000 nodes with every pair joined would need 4 million, and OpenMines' largest configs
have a few hundred)"""
MAX_CONCURRENT_CLOSURES = 10.0
"""the most roads closed at once on average (closure_rate_per_h x closure_duration_min / 60): with every road
closed most of the time, each closure re-plans routes of a fleet that can hardly move (a week of 2,000 trucks
at 10 per hour of a day each ran for more than 5 minutes; at 10 at once, about 1.5 minutes)"""
MAX_FILE_BYTES = 16 * 1024 * 1024
"""the largest mine file, bytes (a map at the cell limit with terrain and elevation layers is about 10 MB)"""

# --- shifts and traces --------------------------------------------------------------------------------------
MAX_SHIFT_HOURS = 168.0
"""the longest shift, hours: one week covers any roster of shifts; longer runs are many shifts"""
MIN_TRACE_INTERVAL_S = 1.0
"""the shortest trace interval, seconds (a truck at 60 km/h crosses a 10 m cell in 0.6 s)"""
MAX_TRACE_POINTS = 10_000_000
"""the most (truck, sample) pairs one trace records: about 60 MB in memory and half a minute of recording"""

# --- rendering -----------------------------------------------------------------------------------------------
MAX_RENDER_PIXELS = 20_000_000
"""the most pixels of a rendered PNG (about 80 MB of RGBA while drawing); larger maps are drawn with fewer
pixels per cell"""
MAX_RENDER_SIDE_PX = 12_000
"""the widest or tallest rendered PNG, pixels"""
MIN_REPLAY_FRAMES = 2
MAX_REPLAY_FRAMES = 2000
"""most frames of a shift's replay (--replay-frames): drawing takes about 10-20 ms a frame on a 2-core machine, so
2,000 frames stay around half a minute; a frame every 14 s of an 8-hour shift is more than a viewer follows"""
DEFAULT_REPLAY_FRAMES = 480
"""frames of a replay by default: one per simulated minute of an 8-hour shift"""
MAX_REPLAY_FPS = 50
"""most frames per second of a replay (--replay-fps): a GIF's frame delay is in hundredths of a second, and
browsers play delays under two hundredths as a tenth of a second, so a faster GIF would play slower"""
DEFAULT_REPLAY_FPS = 12
MAX_REPLAY_BYTES = 10_000_000
"""the size a replay file is kept under (10 MB, so a report can embed it): when it would be larger, it is drawn
again with half the frames (still spread over the whole shift) until it fits"""
MIN_REPLAY_BYTES = 200_000
"""the smallest byte cap a replay accepts: one full frame of the map takes up to about 100 kB"""
MAX_REPLAY_SIDE_PX = 900
"""the longer side of a replay frame, pixels: the map is drawn at a lower resolution to fit (at the PNG's 31
pixels a cell, every frame of a large map, and the file, would be many times larger)"""


@dataclass(frozen=True)
class Range:
    """The plausible range of one field of a mine file.

    Attributes:
        low: smallest allowed value.
        high: largest allowed value.
        unit: unit written after the bounds in messages (``""`` for none).
        fix: how to give the value, the last part of the error message.
        why: why the range has these bounds (for the manual).
        off: 0 is also allowed and turns the feature off.
        integer: the field is a whole number.
    """

    low: float
    high: float
    unit: str
    fix: str
    why: str
    off: bool = False
    integer: bool = False

    def text(self) -> str:
        """The range as it appears in messages and the manual, e.g. ``between 50 and 10000 L``."""
        unit = f" {self.unit}" if self.unit else ""
        span = f"between {self.low:g} and {self.high:g}{unit}"
        return f"0 (off) or {span}" if self.off else span

    def holds(self, value: float) -> bool:
        """Whether ``value`` lies in the range."""
        if self.off and value == 0:
            return True
        return bool(self.low <= value <= self.high)


def _r(low: float, high: float, unit: str, fix: str, why: str, **kw: bool) -> Range:
    return Range(float(low), float(high), unit, fix, why, **kw)


_BAYS = "trucks served at once; beyond 20 a site is no longer a queue worth modelling"
RANGES: dict[str, Range] = {
    # grid
    "mine.cell_size_m": _r(1, 1000, "m", "give the side of a square cell in metres",
                           "a cell is at least a metre and at most a kilometre of road"),
    "map.elevation_m": _r(-11000, 9000, "m", "give metres, one plain number per cell",
                          "sea-floor depth to mountain-top height"),
    "mine.shift_hours": _r(0.01, MAX_SHIFT_HOURS, "h", "give the default shift length in hours",
                           "a shift of 36 seconds to one week (the --hours range)"),
    # road graphs
    "graph.edges.length_m": _r(1, 200_000, "m", "give the road length in metres",
                               "a metre of road to a 200 km haul (OpenMines' distances are tens of km)"),
    "graph.edges.back_length_m": _r(1, 200_000, "m", "give the length of the way back in metres",
                                    "as length_m"),
    "graph.edges.grade_pct": _r(-30, 30, "%", "give the grade from the first node to the second in %",
                                "haul roads are 8-12%; no haul truck climbs 30%"),
    "graph.edges.speed_limit_kmh": _r(2, 100, "km/h", "give the speed limit in km/h",
                                      "as truck_types.max_speed_kmh"),
    "graph.edges.lanes": _r(1, 2, "", "give 1 (one direction at a time) or 2", "a road is one or two lanes",
                            integer=True),
    # loaders
    "loaders.bucket_t": _r(0.1, 150, "t", "give tonnes per bucket pass",
                           "wheel-loader buckets of half a tonne to the largest rope shovels (about 120 t)"),
    "loaders.pass_time_s": _r(1, 600, "s", "give seconds per bucket pass",
                              "shovel passes take 20-40 s; coarse data (OpenMines) uses 1-3 minute cycles"),
    "loaders.dig_rate_tph": _r(1, 20000, "t/h", "give the loading rate in tonnes per hour",
                               "a small loader to the largest shovels (about 15,000 t/h)"),
    "loaders.bays": _r(1, 20, "", "give the number of trucks loaded at once", _BAYS, integer=True),
    "loaders.spot_time_s": _r(0, 600, "s", "give the seconds a truck takes to manoeuvre under the shovel",
                              "spotting takes under a minute; ten minutes is a generous ceiling"),
    # dumps
    "dumps.dump_time_s": _r(1, 600, "s", "give the seconds it takes to tip a load",
                            "tipping takes about a minute; ten minutes is a generous ceiling"),
    "dumps.bays": _r(1, 20, "", "give the number of trucks that dump at once", _BAYS, integer=True),
    "dumps.throughput_tph": _r(10, 20000, "t/h", "give the crusher's capacity in tonnes per hour",
                               "small crushers to the largest gyratory crushers (about 14,000 t/h)"),
    # fuel bays
    "fuel_bays.bays": _r(1, 20, "", "give the number of trucks fuelled at once", _BAYS, integer=True),
    "fuel_bays.refuel_rate_lpm": _r(10, 5000, "L/min", "give litres per minute per bay",
                                    "a hose pump to fast-fill systems (about 1,000 L/min)"),
    "fuel_bays.setup_time_s": _r(0, 3600, "s", "give the seconds of setup per refuel",
                                 "a refuel's setup takes minutes, at most an hour"),
    # truck types
    "truck_types.payload_t": _r(1, 500, "t", "give the rated payload in tonnes",
                                "small articulated trucks to the largest haul trucks (about 450 t)"),
    "truck_types.empty_mass_t": _r(1, 500, "t", "give the empty operating mass in tonnes",
                                   "small trucks to the largest haul trucks (about 360 t empty)"),
    "truck_types.power_kw": _r(20, 5000, "kW", "give the net engine power in kW",
                               "small trucks to the largest haul trucks (about 3,500 kW)"),
    "truck_types.max_speed_kmh": _r(2, 100, "km/h", "give the top speed on the flat in km/h",
                                    "slow electric or coarse-data trucks (5-10 km/h) to 100 km/h on haul roads"),
    "truck_types.max_grade_pct": _r(1, 30, "%", "give the steepest grade the truck may drive in %",
                                    "haul roads are 8-12%; no haul truck climbs 30%"),
    "truck_types.fuel_tank_l": _r(50, 10000, "L", "give the tank size in litres",
                                  "small trucks to the largest haul trucks (about 5,000 L)"),
    "truck_types.idle_burn_lph": _r(0, 200, "L/h", "give the fuel burn at idle in litres per hour",
                                    "idle burn is 10-40 L/h on large trucks"),
    "truck_types.empty_speed_kmh": _r(1, 100, "km/h", "give the constant speed when empty in km/h",
                                      "OpenMines' slowest trucks run 10 km/h; 100 km/h is the top-speed ceiling"),
    "truck_types.loaded_speed_kmh": _r(1, 100, "km/h", "give the constant speed when loaded in km/h",
                                       "as empty_speed_kmh"),
    "truck_types.efficiency": _r(0.3, 1, "", "give the drivetrain efficiency as a fraction, e.g. 0.85",
                                 "drivetrains deliver 75-90% of flywheel power to the wheels"),
    "truck_types.retarder_kw": _r(10, 10000, "kW", "give the retarder's braking power in kW, or 0 for 1.5 x power",
                                  "retarders absorb about 1.5 x engine power", off=True),
    "truck_types.bsfc_g_per_kwh": _r(100, 500, "g/kWh", "give grams of diesel per kWh",
                                     "diesel engines burn 190-250 g/kWh at full load"),
    "truck_types.refuel_threshold_pct": _r(0, 95, "%", "give the tank level below which a truck heads for fuel",
                                           "a threshold of a full tank would send trucks to fuel forever"),
    # fleet
    "fleet.count": _r(1, MAX_TRUCKS, "trucks", "give a whole number of trucks",
                      "the fleet limit, the same as for --trucks", integer=True),
    # events (0 turns an event off)
    "events.truck_mtbf_h": _r(1, 100000, "h", "give the mean operating hours between breakdowns",
                              "haul trucks run 50-200 h between failures; under an hour is an event storm",
                              off=True),
    "events.truck_mttr_h": _r(0.05, 720, "h", "give the mean hours to repair",
                              "repairs take minutes to weeks; a month is the ceiling", off=True),
    "events.shovel_mtbf_h": _r(1, 100000, "h", "give the mean operating hours between breakdowns",
                               "shovels run 50-200 h between failures; under an hour is an event storm",
                               off=True),
    "events.shovel_mttr_h": _r(0.05, 720, "h", "give the mean hours to repair",
                               "repairs take minutes to weeks; a month is the ceiling", off=True),
    "events.closure_rate_per_h": _r(0.001, 10, "per h", "give road closures per hour over the whole mine",
                                    "closures are drawn for the whole shift up front; 10 an hour is already "
                                    "a road closing every 6 minutes", off=True),
    "events.closure_duration_min": _r(1, 1440, "min", "give the mean minutes a closed road stays closed",
                                      "a closure lasts minutes to a day", off=True),
    "events.service_time_cv": _r(0, 2, "", "give the coefficient of variation of service times (0 = fixed)",
                                 "service times vary by 5-30% in practice; 2 is a heavy tail"),
}
"""field ("table.key", without list indices) -> its plausible range"""


def format_value(value: float) -> str:
    """A value as messages show it: integers in full (up to 30 digits), other numbers as given.

    A float is written with ``:g`` where that gives it back exactly (``1e+09``, ``0.5``), otherwise with the
    fewest significant digits that do (up to 17), never rounded: ``1000.0001`` must not read as ``1000`` in a
    message that says the bound is 1000.
    """
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value) if abs(value) < 10**30 else f"an integer of {len(str(abs(value)))} digits"
    number = float(value)
    for digits in range(6, 18):
        text = format(number, f".{digits}g")
        if float(text) == number:
            return text
    return repr(number)


def check_range(key: str, field: str, value: float) -> None:
    """Raise a MineError if ``value`` lies outside the range of ``key``.

    Args:
        key: the field in ``RANGES``, e.g. ``truck_types.fuel_tank_l``.
        field: the field as the message names it, e.g. ``truck_types[0].fuel_tank_l``.
        value: the value to check.

    Raises:
        MineError: e.g. ``truck_types[0].fuel_tank_l: must be between 50 and 10000 L, got 1e-06; give the tank
            size in litres``.
    """
    limit = RANGES[key]
    if isinstance(value, float) and not math.isfinite(value):
        raise MineError(field, f"must be a finite number, got {value!r}", limit.fix)
    if not limit.holds(value):
        raise MineError(field, f"must be {limit.text()}, got {format_value(value)}", limit.fix)


def check_grid_size(rows: int, cols: int, field: str = "map.cells") -> None:
    """Refuse a map with more rows, columns or cells than the limits, before any array is built.

    Raises:
        MineError: naming the dimension over its limit.
    """
    fix = (f"draw at most {MAX_GRID_SIDE} rows and {MAX_GRID_SIDE} columns and at most {MAX_GRID_CELLS:,} cells, "
           "or use larger cells (mine.cell_size_m)")
    if rows > MAX_GRID_SIDE:
        raise MineError(field, f"has {rows:,} rows, more than the limit of {MAX_GRID_SIDE}", fix)
    if cols > MAX_GRID_SIDE:
        raise MineError(field, f"has {cols:,} columns, more than the limit of {MAX_GRID_SIDE}", fix)
    if rows * cols > MAX_GRID_CELLS:
        raise MineError(field, f"has {rows:,} x {cols:,} = {rows * cols:,} cells, more than the limit of "
                        f"{MAX_GRID_CELLS:,}", fix)


def check_fleet_total(total: int) -> None:
    """Refuse a fleet of more than ``MAX_TRUCKS`` trucks.

    Raises:
        MineError: naming ``fleet``.
    """
    if total > MAX_TRUCKS:
        raise MineError("fleet", f"has {format_value(total)} trucks in all, more than the limit of {MAX_TRUCKS}",
                        "give fewer trucks across the [[fleet]] tables")
