"""The fleet as the service knows it: a simulator engine that is never run, only written from the FMS's events,
so every dispatcher reads it through the same ``SimView`` as in a simulated shift.

Site queues and bays in use are counted from the trucks' reported states; shovel breakdowns and road closures
come as their own events.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pitfleet.mine.model import Mine
from pitfleet.mine.routing import Router
from pitfleet.mine.sites import DumpPoint, LoadingPoint
from pitfleet.sim.engine import Engine, Truck
from pitfleet.sim.state import SimConfig, TruckState
from pitfleet.sim.view import SimView

_QUEUE_STATES = frozenset({TruckState.QUEUE_LOAD, TruckState.QUEUE_DUMP, TruckState.QUEUE_FUEL})
_SERVICE_STATES = frozenset({TruckState.SPOT, TruckState.LOAD, TruckState.DUMP, TruckState.REFUEL})
_TRAVEL_STATES = frozenset({TruckState.TRAVEL_EMPTY, TruckState.TRAVEL_LOADED})


class EventRefused(ValueError):
    """An event names something the service does not know (``field`` says which)."""

    def __init__(self, field: str, problem: str, status: int = 422) -> None:
        super().__init__(f"{field}: {problem}")
        self.field = field
        self.problem = problem
        self.status = status


@dataclass
class Kpis:
    """What the service has counted since the fleet was registered."""

    loads: int = 0
    dumps: int = 0
    tons: float = 0.0
    decisions: int = 0
    fallbacks: int = 0
    events: int = 0
    by_site: dict[str, int] = field(default_factory=dict)


class FleetState:
    """The live fleet of one registered fleet.

    Args:
        mine: the mine the service dispatches.
        router: its router (route caches shared across fleets).
        fleet: the registration body (``trucks``, ``seed``, ``hours``).
        fleet_id: its id in the store.
    """

    def __init__(self, mine: Mine, router: Router, fleet: dict[str, Any], fleet_id: int) -> None:
        self.mine = mine
        self.fleet_id = fleet_id
        self.engine = Engine(mine, SimConfig(hours=float(fleet.get("hours", 8.0)), seed=int(fleet.get("seed", 0))),
                             router)
        engine = self.engine
        kinds = list(mine.truck_types)
        self.ids: list[str] = [t["id"] for t in fleet["trucks"]]
        self.index = {truck_id: i for i, truck_id in enumerate(self.ids)}
        start = mine.depot.cell if mine.depot is not None else mine.sites[0].cell
        trucks = []
        for i, entry in enumerate(fleet["trucks"]):
            kind = mine.truck_type(entry["type"])
            trucks.append(engine.truck_class(index=i, kind=kind, kind_index=kinds.index(kind), cell=start,
                                             fuel_l=kind.fuel_tank_l))
        engine.trucks = trucks
        engine._pending = []
        engine._heap = []
        self.reported = [False] * len(trucks)
        self.view = SimView(engine)
        self.view._mean_payload = sum(t.kind.payload_t for t in trucks) / len(trucks)
        self.last_seq: dict[str, int] = {}
        self.updated = time.monotonic()
        self.kpis = Kpis()
        self._queued_since: dict[int, float] = {}
        self.policy_seed = engine.policy_seed
        for truck in {t.kind_index: t for t in trucks}.values():  # the travel-time matrices, before any request
            engine.node_times(truck, False)
            engine.node_times(truck, True)

    # --- checks before a batch is written: a batch is taken whole or not at all --------------------------
    def stream_of(self, event: dict[str, Any], where: str) -> str:
        """The sequence stream of an event: its truck, its shovel (``site:X``) or ``road``."""
        kind = event["type"]
        if kind in ("road_closed", "road_opened"):
            if event.get("segment") is None:
                raise EventRefused(f"{where}.segment", f"a {kind} event names the road-graph segment")
            if event["segment"] >= len(self.engine.graph.segments):
                raise EventRefused(f"{where}.segment", f"no segment {event['segment']}; the mine has "
                                   f"{len(self.engine.graph.segments)} (0..{len(self.engine.graph.segments) - 1})")
            return "road"
        truck_id = event.get("truck_id")
        if truck_id is None:
            if kind in ("breakdown", "repair") and event.get("site"):
                site = event["site"]
                if not any(loader.symbol == site for loader in self.mine.loaders):
                    raise EventRefused(f"{where}.site", f"{site!r} is not a loader of the mine; a shovel "
                                       f"breakdown names one of {[s.symbol for s in self.mine.loaders]}")
                return f"site:{site}"
            raise EventRefused(f"{where}.truck_id", f"a {kind} event names its truck")
        if truck_id not in self.index:
            raise EventRefused(f"{where}.truck_id", f"unknown truck {truck_id!r}; register it with PUT /v1/fleet")
        site = event.get("site")
        if site is not None and site not in self.engine.sites:
            raise EventRefused(f"{where}.site", f"unknown site {site!r}; sites are {list(self.engine.site_order)}")
        if site is not None:
            self._check_site_fits_state(event, site, where)
        cell = event.get("cell")
        if cell is not None:
            rows, cols = self.mine.grid.road.shape
            if not (0 <= cell[0] < rows and 0 <= cell[1] < cols):
                raise EventRefused(f"{where}.cell", f"{list(cell)} is outside the {rows} x {cols} map")
            if not self.mine.grid.road[cell[0], cell[1]]:
                raise EventRefused(f"{where}.cell", f"{list(cell)} is not a road cell")
        if event.get("edge") is not None and event["edge"] >= 2 * len(self.engine.graph.segments):
            raise EventRefused(f"{where}.edge", f"no directed edge {event['edge']}")
        material = event.get("material")
        if material is not None and material not in {loader.material for loader in self.mine.loaders}:
            raise EventRefused(f"{where}.material", f"unknown material {material!r}")
        return truck_id  # type: ignore[no-any-return]

    def check_time(self, event: dict[str, Any], where: str) -> None:
        """Refuse an event after the end of the fleet's shift (``hours`` of ``PUT /v1/fleet``).

        An event earlier than the fleet's clock is taken (trucks' clocks and batches interleave): it updates
        what it reports, and the clock never goes back.
        """
        end_s = self.engine.end_s
        if float(event["time_s"]) > end_s:
            raise EventRefused(f"{where}.time_s", f"{event['time_s']:g} s is after the end of the fleet's shift "
                               f"({end_s:g} s); register a longer shift with PUT /v1/fleet (hours) first")

    def _check_site_fits_state(self, event: dict[str, Any], site: str, where: str) -> None:
        """A truck loads, spots and queues to load at a loader, dumps at a dump, refuels at a fuel bay."""
        state = event.get("state")
        kind = event["type"]
        need = _SITE_OF_STATE.get(str(state)) if state is not None else _SITE_OF_EVENT.get(kind)
        if need is None:
            return
        groups: dict[str, list[str]] = {"loader": [p.symbol for p in self.mine.loaders],
                                         "dump": [p.symbol for p in self.mine.dumps],
                                         "fuel bay": [p.symbol for p in self.mine.fuel_bays]}
        allowed = groups[need]
        if site not in allowed:
            what = f"state {state}" if state is not None else f"a {kind} event"
            raise EventRefused(f"{where}.site", f"{what} happens at a {need}, and {site!r} is not one; the mine's "
                               f"{need}s are {allowed}")

    # --- applying ----------------------------------------------------------------------------------------
    def apply(self, event: dict[str, Any]) -> None:
        """Apply one checked event."""
        engine = self.engine
        engine.now = max(engine.now, float(event["time_s"]))
        self.kpis.events += 1
        kind = event["type"]
        if kind in ("road_closed", "road_opened"):
            seg = int(event["segment"])
            engine.closed[seg] = engine.closed[seg] + 1 if kind == "road_closed" else max(0, engine.closed[seg] - 1)
            engine._update_closed_cells()
            return
        if event.get("truck_id") is None:  # a shovel
            engine.sites[event["site"]].broken = kind == "breakdown"
            return
        index = self.index[event["truck_id"]]
        truck = engine.trucks[index]
        self.reported[index] = True
        was_loaded = truck.loaded
        if event.get("state") is not None:
            truck.state = TruckState[str(event["state"]).upper()]
        elif kind == "breakdown":
            truck.state = TruckState.BROKEN
        elif kind == "repair":
            truck.state = TruckState.IDLE
        if event.get("loaded") is not None:
            truck.loaded = bool(event["loaded"])
            if not truck.loaded:
                truck.material = None
        if event.get("material") is not None:
            truck.material = event["material"]
        if "site" in event:
            truck.destination = event["site"]
        if event.get("eta_s") is not None:
            truck.eta_s = float(event["eta_s"])
        if event.get("fuel_l") is not None:
            truck.fuel_l = float(event["fuel_l"])
        if event.get("edge") is not None:
            edge = int(event["edge"])
            truck.hops, truck.hop_i = ([(edge, 0)], 0) if edge >= 0 else ([], 0)
        if event.get("cell") is not None:
            self._place(truck, (int(event["cell"][0]), int(event["cell"][1])))
        truck.queued_at = truck.destination if truck.state in _QUEUE_STATES else None
        if kind == "load" or (truck.loaded and not was_loaded):
            self.kpis.loads += 1
        if kind == "dump" or (was_loaded and not truck.loaded):
            self.kpis.dumps += 1
            self.kpis.tons += truck.kind.payload_t
            if truck.destination:
                self.kpis.by_site[truck.destination] = self.kpis.by_site.get(truck.destination, 0) + 1
        if truck.state in _QUEUE_STATES:
            self._queued_since.setdefault(index, engine.now)
        else:
            self._queued_since.pop(index, None)

    def _place(self, truck: Truck, cell: tuple[int, int]) -> None:
        """The truck is at ``cell``: on a node, or (parked) inside a segment."""
        engine = self.engine
        truck.cell = cell
        node = engine.graph.node_at(cell)
        truck.node = node
        truck.hop_times = []
        if node >= 0:
            truck.spawn_segment = None
            return
        seg = engine.router.segments_at(cell)[0]
        cells = engine.graph.segments[seg].cells
        position = int(np.nonzero((cells[:, 0] == cell[0]) & (cells[:, 1] == cell[1]))[0][0])
        truck.spawn_segment = (seg, position)

    def settle(self) -> None:
        """Recount every site's queue and bays in use from the trucks' states (after a batch)."""
        engine = self.engine
        for queue in engine.sites.values():
            queue.queue = deque()
            queue.busy = 0
        queued = sorted(self._queued_since.items(), key=lambda item: (item[1], item[0]))
        for index, _since in queued:
            truck = engine.trucks[index]
            if truck.queued_at in engine.sites:
                engine.sites[truck.queued_at].queue.append(truck)
        for truck in engine.trucks:
            if truck.state in _SERVICE_STATES and truck.destination in engine.sites:
                engine.sites[truck.destination].busy += 1
        self.updated = time.monotonic()

    # --- reading -----------------------------------------------------------------------------------------
    def age_ms(self) -> float:
        """Wall-clock milliseconds since the last event batch."""
        return (time.monotonic() - self.updated) * 1000.0

    def snapshot(self) -> dict[str, Any]:
        """The state the live map draws (trucks, sites, KPIs so far)."""
        engine = self.engine
        trucks = []
        for i, truck in enumerate(engine.trucks):
            if not self.reported[i]:
                continue
            trucks.append({"id": self.ids[i], "cell": list(truck.cell), "state": truck.state.name.lower(),
                           "loaded": truck.loaded, "site": truck.destination})
        sites = []
        for symbol in engine.site_order:
            queue = engine.sites[symbol]
            site = queue.site
            kind = "loader" if isinstance(site, LoadingPoint) else site.kind if isinstance(site, DumpPoint) \
                else "fuel_bay"
            sites.append({"symbol": symbol, "kind": kind, "cell": list(site.cell), "queue": len(queue.queue),
                          "in_service": queue.busy, "bays": site.bays, "broken": queue.broken})
        k = self.kpis
        return {"time_s": engine.now, "trucks": trucks, "sites": sites,
                "closed_segments": [int(s) for s in np.nonzero(engine.closed)[0]],
                "kpis": {"loads": k.loads, "dumps": k.dumps, "tons": k.tons, "decisions": k.decisions,
                         "fallbacks": k.fallbacks, "events": k.events}}

    def legal(self, index: int, site: str | None, route: int) -> bool:
        """Whether a decision is one the truck can carry out now."""
        return self.illegal(index, site, route) is None

    def illegal(self, index: int, site: str | None, route: int) -> tuple[str, str] | None:
        """Why a decision is not one the truck can carry out now, as ``(field, why)``; None when it is legal."""
        if site is None:
            return None
        truck = self.engine.trucks[index]
        legal = self.engine.legal_sites(truck)  # reachable (a finite fastest route) and matching its load
        if site not in legal:
            load = f"loaded with {truck.material}" if truck.loaded else "empty"
            return "site", f"{self.ids[index]} is {load} and cannot go to {site}; it may go to {legal}"
        if route == 0:
            return None
        options = len(self.engine.route_options(truck, site, route + 1))
        if not 0 <= route < options:
            return "route", f"route {route} to {site} does not exist; routes 0 to {options - 1} do"
        return None

    def eta_s(self, index: int, site: str | None, route: int) -> float | None:
        """When the truck would arrive by that route (shift seconds), or None for a wait."""
        if site is None:
            return None
        truck = self.engine.trucks[index]
        if route == 0:  # the fastest route: the travel-time matrix has it, no route search needed
            travel = self.engine.travel_time_s(truck, site)
        else:
            options = self.engine.route_options(truck, site, route + 1)
            travel = options[route][0] if route < len(options) else math.inf
        return self.engine.now + travel if math.isfinite(travel) else None


_SITE_OF_STATE = {"queue_load": "loader", "spot": "loader", "load": "loader", "queue_dump": "dump", "dump": "dump",
                  "queue_fuel": "fuel bay", "refuel": "fuel bay"}
"""the kind of site a truck in this state is at (its ``site``)"""
_SITE_OF_EVENT = {"load": "loader", "dump": "dump"}


def mine_identity(mine: Mine) -> tuple[str, str]:
    """The mine's name and the sha256 of its TOML text without the fleet (a fleet is registered per shift).

    The service's database and ``GET /v1/models`` carry it, so logs of one mine are never replayed into
    another, and ``pitfleet fms`` refuses to drive a service of another mine.
    """
    import dataclasses
    import hashlib

    from pitfleet.mine.files import dumps_mine

    text = dumps_mine(dataclasses.replace(mine, fleet=()))
    return mine.name, hashlib.sha256(text.encode("utf-8")).hexdigest()


def mine_layout(mine: Mine, router: Router) -> dict[str, Any]:
    """The map's static picture: road cells as rows of 0/1, sites, road-graph segments' cells."""
    road = mine.grid.road
    return {
        "name": mine.name, "rows": int(road.shape[0]), "cols": int(road.shape[1]),
        "road": ["".join("1" if v else "0" for v in row) for row in road],
        "sites": [{"symbol": s.symbol, "cell": list(s.cell), "kind": type(s).__name__} for s in mine.sites],
    }
