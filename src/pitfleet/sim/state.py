"""Truck states, decisions and the settings of a simulated shift."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from pitfleet.errors import ConfigError
from pitfleet.mine.limits import MAX_SHIFT_HOURS, MIN_TRACE_INTERVAL_S


class TruckState(IntEnum):
    """What a truck is doing; every truck is in exactly one state at any time."""

    IDLE = 0
    """waiting for a decision, or holding after a wait decision"""
    TRAVEL_EMPTY = 1
    QUEUE_LOAD = 2
    SPOT = 3
    LOAD = 4
    TRAVEL_LOADED = 5
    QUEUE_DUMP = 6
    DUMP = 7
    QUEUE_FUEL = 8
    REFUEL = 9
    BROKEN = 10


class EventKind(IntEnum):
    """What a scheduled event of the shift does when its time comes.

    The values only name the kinds: simultaneous events are handled in the order they were scheduled (the event
    queue orders by time, then by a sequence number), never by kind.
    """

    EDGE_EXIT = 0
    """a truck reaches the end node of the segment it drives on"""
    SPOT_DONE = 1
    """a truck has spotted under a loader: loading starts"""
    SERVICE_DONE = 2
    """a load, dump or refuel ends"""
    WAIT_DONE = 3
    """a truck that chose to wait decides again"""
    TRUCK_FAIL = 4
    """a truck breaks down (where it is, or at its next node or service end)"""
    TRUCK_REPAIR = 5
    SHOVEL_FAIL = 6
    SHOVEL_REPAIR = 7
    CLOSURE_START = 8
    """a road segment closes"""
    CLOSURE_END = 9
    SITE_RETRY = 10
    """a throughput-limited dump may accept the next load"""
    TRACE = 11
    """sample every truck's cell and state (bookkeeping: not counted as an event of the shift)"""
    GRID_ARRIVE = 12
    """grid mode: a truck arrives in the cell it drove into"""


STATE_NAMES = tuple(state.name.lower() for state in TruckState)
PRODUCTIVE_STATES = (TruckState.TRAVEL_EMPTY, TruckState.SPOT, TruckState.LOAD, TruckState.TRAVEL_LOADED,
                     TruckState.DUMP)
"""states that count towards truck utilisation (congestion delays inside travel are subtracted)"""


@dataclass(frozen=True)
class Decision:
    """What a truck does next.

    Dispatch mode: a site (by symbol) and which of its alternative routes (0 = fastest).
    Grid mode: ``cell``, the neighbouring cell to drive into (if it is full, the truck waits for it).
    ``Decision(None)`` means wait: the truck holds where it is (``wait_s``, or ``grid_wait_s`` in grid mode)
    and decides again.
    """

    site: str | None = None
    route: int = 0
    cell: tuple[int, int] | None = None


WAIT = Decision(None)


@dataclass(frozen=True)
class SimConfig:
    """Settings of a simulated shift.

    Attributes:
        hours: shift length, hours.
        seed: seeds every random source (spawn, service times, breakdowns, closures, policy).
        spawn: ``random`` road cells (the paper's setting; random nodes of a road-graph mine), the ``depot``, or
            ``auto``: random on a grid mine, the depot on a road-graph mine that has one.
        k_routes: alternative routes offered per destination.
        wait_s: how long a truck that chose to wait holds before deciding again, seconds.
        headway_s: least gap between trucks following each other out of a road segment, seconds.
        initial_fuel: (low, high) fraction of the tank each truck starts with, drawn uniformly.
        trace_interval_s: record every truck's cell and state at this interval (0 = no trace).
        mode: ``dispatch`` (a truck picks a site and a route when it is free) or ``grid`` (it picks the next
            cell at every cell: raw path planning).
        grid_wait_s: in grid mode, how long a truck that chose to stay holds before deciding again, seconds.
    """

    hours: float = 8.0
    seed: int = 0
    spawn: str = "auto"
    k_routes: int = 3
    wait_s: float = 60.0
    headway_s: float = 5.0
    initial_fuel: tuple[float, float] = (0.4, 1.0)
    trace_interval_s: float = 0.0
    mode: str = "dispatch"
    grid_wait_s: float = 10.0

    def __post_init__(self) -> None:
        if self.mode not in ("dispatch", "grid"):
            raise ConfigError(f"mode: must be 'dispatch' or 'grid', got {self.mode!r}")
        if not self.grid_wait_s > 0:
            raise ConfigError(f"grid_wait_s: must be positive, got {self.grid_wait_s}")
        if not self.hours > 0:
            raise ConfigError(f"hours: must be positive, got {self.hours}")
        if not self.hours <= MAX_SHIFT_HOURS:
            raise ConfigError(f"hours: must be at most {MAX_SHIFT_HOURS:g} (one week), got {self.hours:g}; "
                              "simulate a longer period as several shifts")
        if not (self.trace_interval_s == 0 or MIN_TRACE_INTERVAL_S <= self.trace_interval_s < float("inf")):
            raise ConfigError(f"trace_interval_s: must be 0 (no trace) or at least {MIN_TRACE_INTERVAL_S:g} s, "
                              f"got {self.trace_interval_s:g}")
        if self.spawn not in ("auto", "random", "depot"):
            raise ConfigError(f"spawn: must be 'auto', 'random' or 'depot', got {self.spawn!r}")
        if self.k_routes < 1:
            raise ConfigError(f"k_routes: must be at least 1, got {self.k_routes}")
        if not self.wait_s > 0:
            raise ConfigError(f"wait_s: must be positive, got {self.wait_s}")
        low, high = self.initial_fuel
        if not 0 < low <= high <= 1:
            raise ConfigError(f"initial_fuel: need 0 < low <= high <= 1, got {self.initial_fuel}")
