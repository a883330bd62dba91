"""The shift: event-driven engine, truck states, site queues, congestion, random events and KPIs.

Nothing here imports torch or the environment.
"""

from pitfleet.sim.dispatcher import Dispatcher
from pitfleet.sim.engine import Engine, Truck
from pitfleet.sim.grid_engine import GridEngine, GridTruck
from pitfleet.sim.kpis import ShiftResult, shift_result
from pitfleet.sim.shift import make_engine, simulate
from pitfleet.sim.state import STATE_NAMES, WAIT, Decision, EventKind, SimConfig, TruckState
from pitfleet.sim.view import SimView, SiteInfo, TruckInfo

__all__ = [
    "STATE_NAMES", "WAIT", "Decision", "Dispatcher", "Engine", "EventKind", "GridEngine", "GridTruck",
    "ShiftResult", "SimConfig", "SimView", "SiteInfo", "Truck", "TruckInfo", "TruckState", "make_engine",
    "shift_result", "simulate",
]
