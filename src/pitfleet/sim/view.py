"""What a fleet-management system knows, read-only: the view every dispatcher decides from."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pitfleet.mine.model import Mine
from pitfleet.mine.routing import Router
from pitfleet.mine.sites import DumpPoint, LoadingPoint
from pitfleet.sim.engine import Engine
from pitfleet.sim.grid_engine import GridEngine
from pitfleet.sim.kpis import ShiftResult, shift_result
from pitfleet.sim.state import Decision, TruckState


@dataclass(frozen=True)
class TruckInfo:
    """One truck as the fleet system sees it."""

    index: int
    truck_type: str
    payload_t: float
    loaded: bool
    material: str | None
    state: TruckState
    cell: tuple[int, int]
    destination: str | None
    eta_s: float
    fuel_pct: float


@dataclass(frozen=True)
class SiteInfo:
    """One site as the fleet system sees it."""

    symbol: str
    kind: str
    """``loader``, ``crusher``, ``stockpile``, ``waste_dump`` or ``fuel_bay``"""
    material: str | None
    bays: int
    queue: int
    """trucks waiting (not in service)"""
    in_service: int
    inbound: int
    """trucks driving towards it"""
    broken: bool
    service_s: float
    """nominal time one truck holds a bay: spot + load of the fleet's mean payload at a loader; at a dump the dump
    time, or the spacing its throughput limit imposes if longer"""


class SimView:
    """Read-only view of a running shift for dispatchers.

    Args:
        engine: the engine to look at; the view never changes it.
    """

    def __init__(self, engine: Engine) -> None:
        self._engine = engine
        fleet = engine.mine.fleet_types()
        self._mean_payload = sum(t.payload_t for t in fleet) / len(fleet)

    def observed_engine(self) -> Engine:
        """The engine behind the view, for code that builds a learned policy's observations from it as the env
        does from its own (``pitfleet.learn.dispatcher``); it only reads it, as every dispatcher."""
        return self._engine

    @property
    def mine(self) -> Mine:
        """The mine being simulated."""
        return self._engine.mine

    @property
    def time_s(self) -> float:
        """Simulated time since the start of the shift, seconds."""
        return self._engine.now

    @property
    def end_s(self) -> float:
        """End of the shift, seconds."""
        return self._engine.end_s

    @property
    def n_trucks(self) -> int:
        """Trucks in the fleet."""
        return len(self._engine.trucks)

    def truck(self, index: int) -> TruckInfo:
        """What the fleet system knows about one truck."""
        t = self._engine.trucks[index]
        return TruckInfo(
            index=t.index, truck_type=t.kind.name, payload_t=t.kind.payload_t, loaded=t.loaded, material=t.material,
            state=t.state, cell=self._engine.position(t), destination=t.destination,
            eta_s=t.eta_s if t.state in (TruckState.TRAVEL_EMPTY, TruckState.TRAVEL_LOADED) else self.time_s,
            fuel_pct=100.0 * t.fuel_l / t.kind.fuel_tank_l,
        )

    def site(self, symbol: str) -> SiteInfo:
        """What the fleet system knows about one site."""
        engine = self._engine
        queue = engine.sites[symbol]
        site = queue.site
        inbound = sum(1 for t in engine.trucks if t.destination == symbol
                      and t.state in (TruckState.TRAVEL_EMPTY, TruckState.TRAVEL_LOADED))
        if isinstance(site, LoadingPoint):
            kind, material = "loader", site.material
            service = site.spot_time_s + site.load_time_s(self._mean_payload)
        elif isinstance(site, DumpPoint):
            kind, material, service = site.kind, site.material, site.dump_time_s
            if site.throughput_tph:  # a throughput limit spaces dumps: that spacing is the real service time
                service = max(service, self._mean_payload / site.throughput_tph * 3600.0)
        else:
            kind, material, service = "fuel_bay", None, site.setup_time_s
        return SiteInfo(symbol=symbol, kind=kind, material=material, bays=site.bays, queue=len(queue.queue),
                        in_service=queue.busy, inbound=inbound, broken=queue.broken, service_s=service)

    def sites(self) -> list[SiteInfo]:
        """Every loader, dump and fuel bay."""
        return [self.site(symbol) for symbol in self._engine.site_order]

    def legal_sites(self, index: int) -> list[str]:
        """Sites a truck may be sent to now (reachable, and matching its load)."""
        return self._engine.legal_sites(self._engine.trucks[index])

    def travel_time_s(self, index: int, symbol: str) -> float:
        """Fastest travel time from a truck's position to a site, in its load state (inf if unreachable)."""
        return self._engine.travel_time_s(self._engine.trucks[index], symbol)

    def route_times_s(self, index: int, symbol: str) -> list[float]:
        """Travel time of each alternative route from a truck's position to a site, fastest first."""
        options = self._engine.route_options(self._engine.trucks[index], symbol)
        return [time_s for time_s, _ in options]

    def load_time_s(self, index: int, symbol: str) -> float:
        """Nominal spot plus load time of this truck at a loader."""
        site = self._engine.sites[symbol].site
        assert isinstance(site, LoadingPoint)
        return site.spot_time_s + site.load_time_s(self._engine.trucks[index].kind.payload_t)

    def site_travel_time_s(self, index: int, origin: str, target: str, loaded: bool) -> float:
        """Fastest travel time between two sites for this truck's type, loaded or empty (inf if none)."""
        engine = self._engine
        times = engine.node_times(engine.trucks[index], loaded)
        return float(times[engine.sites[origin].node, engine.sites[target].node])

    def route_traffic(self, index: int, symbol: str) -> list[tuple[int, int]]:
        """For each alternative route to a site (as in ``route_times_s``): (trucks ahead on its segments going
        the same way, trucks coming the other way on its single-lane segments)."""
        engine = self._engine
        on_edge: dict[int, int] = {}
        for t in engine.trucks:
            if t.state in (TruckState.TRAVEL_EMPTY, TruckState.TRAVEL_LOADED) and t.hops \
                    and t.hop_i < len(t.hops):
                edge = t.hops[t.hop_i][0]
                on_edge[edge] = on_edge.get(edge, 0) + 1
        out = []
        for _time, hops in engine.route_options(engine.trucks[index], symbol):
            same = opposing = 0
            for edge, _start in hops:
                same += on_edge.get(edge, 0)
                if engine.lanes[edge >> 1].single:
                    opposing += on_edge.get(edge ^ 1, 0)
            out.append((same, opposing))
        return out

    def fork(self, seed: int | None = None, horizon_s: float | None = None) -> ShiftFork:
        """An independent copy of the running shift to simulate ahead on ("what if"); this shift is unchanged.

        Args:
            seed: ``None`` keeps the random streams (the copy continued with the same decisions gives the same
                result); an integer re-seeds them and redraws the breakdowns and closures that have not started,
                so the copy does not know this shift's future (see ``Engine.fork``).
            horizon_s: the copy ends this many seconds from now (or at the shift's end if sooner).
        """
        return ShiftFork(self._engine.fork(seed, horizon_s))

    @property
    def router(self) -> Router:
        """The mine's router: road graph, routes and travel-time matrices."""
        return self._engine.router

    @property
    def closed_cells(self) -> frozenset:
        """Road cells closed now (road closures)."""
        return self._engine._closed_cells

    def inbound_etas_s(self, symbol: str) -> list[float]:
        """Expected arrival times (absolute, s) of the trucks driving to a site, soonest first."""
        engine = self._engine
        return sorted(t.eta_s for t in engine.trucks if t.destination == symbol
                      and t.state in (TruckState.TRAVEL_EMPTY, TruckState.TRAVEL_LOADED))

    def fleet_size(self) -> int:
        """Trucks in the fleet (same as ``n_trucks``)."""
        return len(self._engine.trucks)

    # --- grid mode -------------------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        """``dispatch`` (decisions are sites and routes) or ``grid`` (decisions are neighbouring cells)."""
        return self._engine.config.mode

    def goal_sites(self, index: int) -> list[str]:
        """Where a truck's next service is: loaders when empty, dumps of its material when loaded."""
        truck = self._engine.trucks[index]
        if truck.loaded:
            return [d.symbol for d in self.mine.dumps if d.material == truck.material]
        return [loader.symbol for loader in self.mine.loaders]

    def legal_moves(self, index: int) -> list[tuple[int, int]]:
        """Grid mode: neighbouring cells a truck may drive into now (a full one makes it wait for it)."""
        engine = self._grid()
        return engine.legal_moves(engine.trucks[index])

    def move_time_s(self, index: int, cell: tuple[int, int]) -> float:
        """Grid mode: seconds for a truck to drive from its cell into a neighbouring one (inf if it cannot)."""
        engine = self._grid()
        return engine.move_time_s(engine.trucks[index], cell)

    def cell_times_to(self, index: int, symbol: str) -> np.ndarray:
        """Grid mode: fastest cell-by-cell time from every cell to a site for this truck, (rows, cols) array."""
        engine = self._grid()
        return engine.cell_times_to(engine.trucks[index], symbol)

    def cell_free(self, cell: tuple[int, int]) -> bool:
        """Grid mode: whether a cell has room for one more truck now."""
        engine = self._grid()
        return bool(engine.occupancy[cell] < engine.capacity[cell])

    def _grid(self) -> GridEngine:
        if not isinstance(self._engine, GridEngine):
            raise TypeError("this shift runs in dispatch mode; cell moves exist only with SimConfig(mode='grid')")
        return self._engine


class _Decides(Protocol):
    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]: ...


class ShiftFork:
    """A forked shift (``SimView.fork``): an engine of its own, driven like a shift and read through ``view``.

    Args:
        engine: the forked engine (nothing else holds it).
    """

    def __init__(self, engine: Engine) -> None:
        self._engine = engine
        self.view = SimView(engine)
        """what a dispatcher deciding inside the fork sees"""

    @property
    def done(self) -> bool:
        """Whether the fork has reached its end (the shift's end or its horizon)."""
        return self._engine.done

    @property
    def end_s(self) -> float:
        """When the fork ends, seconds since the start of the shift."""
        return self._engine.end_s

    def pending(self) -> list[int]:
        """Trucks waiting for a decision now."""
        return self._engine.pending()

    def run_until_decision(self) -> list[int]:
        """Advance until a truck must decide or the fork ends; the trucks that must decide."""
        return self._engine.run_until_decision()

    def apply(self, decisions: Mapping[int, Decision]) -> None:
        """Give every pending truck its decision (as ``Engine.apply``: all of them, each legal)."""
        self._engine.apply(decisions)

    def plan(self, index: int, decision: Decision) -> None:
        """Record a decision for a truck that is not free yet (as ``Engine.plan``)."""
        self._engine.plan(index, decision)

    def run(self, dispatcher: _Decides) -> None:
        """Run to the fork's end with ``dispatcher`` deciding every truck that becomes free."""
        engine = self._engine
        while True:
            trucks = engine.run_until_decision()
            if engine.done:
                return
            engine.apply(dispatcher.decide(self.view, trucks))

    def tons_delivered(self) -> float:
        """Tonnes dumped so far in the shift (before the fork too)."""
        return float(sum(self._engine.sites[d.symbol].tons for d in self._engine.mine.dumps))

    def waiting_s(self) -> float:
        """Truck-seconds spent waiting so far (site queues and traffic), as ``Engine.waiting_s``."""
        return self._engine.waiting_s()

    def closure_schedule(self) -> list[tuple[float, float, int]]:
        """(start s, end s, segment) of the fork's road closures, past and future."""
        return list(self._engine.closure_schedule)

    def result(self, policy: str) -> ShiftResult:
        """The KPIs of the fork's shift so far (the whole shift once it is done)."""
        return shift_result(self._engine, policy)
