"""Event-driven shift engine: trucks move segment by segment on the road graph; time jumps to the next event.

How the world works here, and why:

- A truck follows its route one road-graph segment at a time. Entering a segment fixes its cell entry times from
  the per-cell physics, so a truck's cell is known at any moment without an event per cell.
- Congestion is handled per segment. Trucks in one direction keep FIFO order: a follower may enter a cell only
  after its leader has left it, and leaves the segment at least ``headway_s`` after it, so bunching emerges
  behind slow (loaded, uphill) trucks. A single-lane segment carries one direction at a time; trucks arriving
  against the flow wait at the node, and once anyone waits against the flow no new truck may follow the flow in,
  so directions alternate and nobody starves. Nodes (junctions, sites) hold any number of trucks, so this model
  cannot deadlock; a watchdog still releases waiting trucks if the event queue ever ran dry while trucks wait,
  and counts it in ``deadlocks_resolved``.
- Trucks spawned inside a segment (the paper's random spawn) pull out from the roadside: until they reach
  their first node they take no part in the segment's traffic rules.
- A truck that breaks down while driving pulls over at the next node; in a queue, it leaves the queue; in
  service, it breaks when the service ends. A shovel that breaks finishes the truck under it, and the trucks
  queued for it are asked to decide again.
- Road closures close a whole segment. Trucks already on it drive out; trucks whose remaining route uses it
  decide again at their next node.
- An empty truck below its refuel threshold at a decision point drives to the nearest fuel bay first.
- Randomness comes from one generator per source, spawned from the seed, so two dispatchers run on one seed
  face the same spawn points, service-time draws per site, breakdowns and closures (common random numbers).
"""

from __future__ import annotations

import copy
import heapq
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np

from pitfleet._lru import LRUCache
from pitfleet.errors import ConfigError
from pitfleet.mine.limits import MAX_CONCURRENT_CLOSURES, MAX_TRACE_POINTS, MAX_TRUCKS, RANGES
from pitfleet.mine.model import Mine
from pitfleet.mine.routing import Router
from pitfleet.mine.sites import DumpPoint, FuelBay, LoadingPoint
from pitfleet.mine.trucks import TruckType
from pitfleet.sim.state import Decision, EventKind, SimConfig, TruckState

TIMES_CACHE_STATES = 4
"""closure states for which an engine keeps the all-pairs node travel times of each truck type and load (an
(nodes, nodes) matrix each): at most ``2 x truck types x TIMES_CACHE_STATES`` matrices, least recently used first
out; a shift whose closures come and go recomputes an evicted state's matrix (the same numbers)"""

_IDLE_BURN = frozenset({TruckState.IDLE, TruckState.QUEUE_LOAD, TruckState.SPOT, TruckState.LOAD,
                        TruckState.QUEUE_DUMP, TruckState.DUMP, TruckState.QUEUE_FUEL})
_TRAVEL = (TruckState.TRAVEL_EMPTY, TruckState.TRAVEL_LOADED)
_QUEUES = frozenset({TruckState.QUEUE_LOAD, TruckState.QUEUE_DUMP, TruckState.QUEUE_FUEL})


@dataclass(eq=False)
class Truck:
    """The simulator's record of one truck (read it through ``SimView``; only the engine writes it)."""

    index: int
    kind: TruckType
    kind_index: int
    cell: tuple[int, int]
    fuel_l: float
    node: int = -1
    """current road-graph node, or -1 while driving or before the first node (spawned mid-segment)"""
    spawn_segment: tuple[int, int] | None = None
    """(segment, position of the cell in it) while parked mid-segment after spawning"""
    joined_s: float = 0.0
    """when the truck first stood on a node; until then a truck spawned mid-segment is outside traffic rules"""
    state: TruckState = TruckState.IDLE
    state_since: float = 0.0
    loaded: bool = False
    material: str | None = None
    destination: str | None = None
    hops: list[tuple[int, int]] = field(default_factory=list)
    """(directed edge, start position) of the current leg"""
    hop_i: int = 0
    hop_times: list[float] = field(default_factory=list)
    """absolute entry time of each cell of the current hop, last entry = exit time"""
    eta_s: float = 0.0
    epoch: int = 0
    """bumped whenever the truck's plan is cancelled, so its stale events are ignored"""
    fail_epoch: int = 0
    pending_breakdown: bool = False
    reroute: bool = False
    queued_at: str | None = None
    queue_since: float = 0.0
    lane_wait_since: float = -1.0
    service_start: float = 0.0
    free_at: float = math.inf
    """when the current load or dump ends (scheduled), inf when not in one"""
    planned: Decision | None = None
    """a decision made ahead of time (the env's decision window), applied when the truck is next free"""
    time_in_state: np.ndarray = field(default_factory=lambda: np.zeros(len(TruckState)))
    congestion_s: float = 0.0
    distance_m: float = 0.0
    fuel_used_l: float = 0.0
    loads: int = 0
    dumps: int = 0
    breakdowns: int = 0
    ran_dry: int = 0
    rng: np.random.Generator | None = None


@dataclass(eq=False)
class SiteQueue:
    """Queue and service state of one site."""

    site: LoadingPoint | DumpPoint | FuelBay
    node: int
    queue: deque = field(default_factory=deque)
    busy: int = 0
    broken: bool = False
    last_accepted_s: float = 0.0
    """when a throughput-limited dump last accepted a load (the shift's start before the first)"""
    retry_pending: bool = False
    arrivals: int = 0
    services: int = 0
    busy_s: float = 0.0
    broken_s: float = 0.0
    broken_since: float = 0.0
    breakdowns: int = 0
    tons: float = 0.0
    rng: np.random.Generator | None = None
    fail_rng: np.random.Generator | None = None


@dataclass(eq=False)
class _Lane:
    single: bool
    occupants: int = 0
    direction: int = -1
    last: list = field(default_factory=lambda: [None, None])
    """per direction: (start position, cell times) of the last truck that entered"""
    waiting: list = field(default_factory=lambda: [deque(), deque()])

    def __deepcopy__(self, memo: dict) -> _Lane:
        """A fork's copy, made fast (a mine has hundreds of lanes): ``last`` holds tuples never changed."""
        if not (self.occupants or self.waiting[0] or self.waiting[1]):
            return _Lane(self.single, 0, self.direction, list(self.last))
        waiting = [deque(copy.deepcopy(truck, memo) for truck in trucks) for trucks in self.waiting]
        return _Lane(self.single, self.occupants, self.direction, list(self.last), waiting)


class Engine:
    """One simulated shift. Drive it with ``run_until_decision`` and ``apply``, or use ``pitfleet.sim.simulate``.

    Args:
        mine: a validated mine.
        config: shift settings (length, seed, spawn, ...).
        router: a router of this mine to reuse (its route caches survive across shifts).
    """

    truck_class: ClassVar[type[Truck]] = Truck
    """the record each truck gets (an engine with another decision model may keep more per truck)"""

    def __init__(self, mine: Mine, config: SimConfig | None = None, router: Router | None = None) -> None:
        self.mine = mine
        self.config = config or SimConfig()
        self.router = router or Router(mine)
        self.graph = self.router.graph
        self.end_s = self.config.hours * 3600.0
        self.now = 0.0
        self.done = False
        self.events_processed = 0
        self.deadlocks_resolved = 0
        self.closures = 0
        self.refuels = 0
        self.fuel_used_l = 0.0
        """litres burnt by the whole fleet so far"""
        self.wait_ended_s = 0.0
        """truck-seconds of finished waits (queues at sites, traffic) so far"""
        self._queued_n = 0
        self._queued_since_sum = 0.0
        self._heap: list[tuple[float, int, EventKind, int, int]] = []
        """(time s, sequence number, kind, a, b): simultaneous events pop in the order they were pushed"""
        self._seq = 0
        self._pending: list[Truck] = []
        self._edge_data: dict[tuple[int, bool, int], tuple[list[float], list[float], list[float]]] = {}
        self._times_cache: LRUCache[np.ndarray] = LRUCache(2 * len(mine.truck_types) * TIMES_CACHE_STATES)
        """(truck type, load, closed cells) -> node travel times; bounded, see ``TIMES_CACHE_STATES``"""

        self._check_sizes()
        root = np.random.SeedSequence(self.config.seed)
        spawn_seq, service_seq, breakdown_seq, closure_seq, policy_seq = root.spawn(5)
        self.policy_seed = policy_seq
        """seed sequence for the dispatcher's own randomness"""
        spawn_rng = np.random.default_rng(spawn_seq)

        kinds = list(mine.truck_types)
        fleet = mine.fleet_types()
        sites: list[LoadingPoint | DumpPoint | FuelBay] = [*mine.loaders, *mine.dumps, *mine.fuel_bays]
        service_seqs = service_seq.spawn(len(sites))
        fail_seqs = breakdown_seq.spawn(len(fleet) + len(sites))
        self.sites: dict[str, SiteQueue] = {}
        for i, site in enumerate(sites):
            self.sites[site.symbol] = SiteQueue(
                site=site, node=self.graph.node_at(site.cell), rng=np.random.default_rng(service_seqs[i]),
                fail_rng=np.random.default_rng(fail_seqs[len(fleet) + i]),
            )
        self.site_order = [site.symbol for site in sites]
        self.lanes = [_Lane(single=seg.lanes == 1) for seg in self.graph.segments]
        self._overtaking = mine.network is not None and mine.network.overtaking
        """trucks drive their roads at their own speed (a road graph with ``traffic = "free"``)"""
        self.closed = np.zeros(len(self.graph.segments), dtype=np.int64)
        self._closed_cells: frozenset = frozenset()

        spawn = self.config.spawn
        if spawn == "auto":  # a road-graph mine's trucks start at its depot (OpenMines' trucks do)
            spawn = "depot" if mine.network is not None and mine.depot is not None else "random"
        if spawn == "depot" and mine.depot is None:
            raise ConfigError(f"spawn: {mine.name} has no depot; use spawn='random' or add a [depot] table")
        road_cells = np.argwhere(mine.grid.road)
        self.trucks: list[Truck] = []
        for i, kind in enumerate(fleet):
            if spawn == "depot" and mine.depot is not None:
                cell = mine.depot.cell
            else:
                r, c = road_cells[int(spawn_rng.integers(len(road_cells)))]
                cell = (int(r), int(c))
            low, high = self.config.initial_fuel
            truck = self.truck_class(
                index=i, kind=kind, kind_index=kinds.index(kind), cell=cell,
                fuel_l=float(spawn_rng.uniform(low, high)) * kind.fuel_tank_l,
                rng=np.random.default_rng(fail_seqs[i]),
            )
            node = self.graph.node_at(cell)
            if node >= 0:
                truck.node = node
            else:
                seg = self.router.segments_at(cell)[0]
                cells = self.graph.segments[seg].cells
                position = int(np.nonzero((cells[:, 0] == cell[0]) & (cells[:, 1] == cell[1]))[0][0])
                truck.spawn_segment = (seg, position)
                truck.joined_s = math.inf
            self.trucks.append(truck)

        events = mine.events
        if events.truck_mtbf_h > 0:
            for truck in self.trucks:
                self._schedule_truck_failure(truck, 0.0)
        if events.shovel_mtbf_h > 0:
            for loader in mine.loaders:
                queue = self.sites[loader.symbol]
                assert queue.fail_rng is not None
                self._push(float(queue.fail_rng.exponential(events.shovel_mtbf_h * 3600.0)),
                           EventKind.SHOVEL_FAIL, self.site_order.index(loader.symbol))
        # A closure shuts a segment's interior cells (a graph mine's segment through its closure key); its end
        # nodes (junctions, sites) stay open.
        self._closure_segments = [seg.index for seg in self.graph.segments if self.router.closure_cells(seg.index)]
        self.closure_schedule: list[tuple[float, float, int]] = []
        """(start s, end s, segment) of every road closure this shift, drawn up front from the closure stream"""
        self._draw_closures(np.random.default_rng(closure_seq), 0.0)
        self.trace_times: list[float] = []
        self.trace_rows: list[np.ndarray] = []
        if self.config.trace_interval_s > 0:
            self._push(0.0, EventKind.TRACE, 0)
        self._setup_mode()
        for truck in self.trucks:
            self._need_decision(truck)

    def _draw_closures(self, rng: np.random.Generator, start_s: float) -> None:
        """Schedule the road closures that start after ``start_s`` (a Poisson process) until the shift ends."""
        events = self.mine.events
        if not (events.closure_rate_per_h > 0 and self._closure_segments):
            return
        t = start_s
        while True:
            t += float(rng.exponential(3600.0 / events.closure_rate_per_h))
            if t >= self.end_s:
                break
            seg = self._closure_segments[int(rng.integers(len(self._closure_segments)))]
            duration = float(rng.exponential(events.closure_duration_min * 60.0))
            self.closure_schedule.append((t, t + duration, seg))
            self._push(t, EventKind.CLOSURE_START, seg)  # its end is pushed next: sequence number + 1
            self._push(t + duration, EventKind.CLOSURE_END, seg)

    # --- forks -----------------------------------------------------------------------------------------
    def fork(self, seed: int | None = None, horizon_s: float | None = None) -> Engine:
        """An independent copy of this running shift, to simulate ahead from here (the original is unchanged).

        The copy shares only what no shift changes (the mine, its sites and truck types, the config, the
        router and the route and travel-time caches, whose entries are pure functions of their keys) and
        deep-copies everything else (trucks, queues, lanes, the event queue, the random generators).

        Args:
            seed: ``None`` keeps the random streams: continued with the same decisions, the copy gives exactly
                the original's result. An integer re-seeds every random stream (service times, breakdowns,
                repairs; spawns are past) and redraws every breakdown and closure that has not started yet from
                the new streams, so the copy does not know the original's future. Events in progress keep their
                known end (a truck or shovel under repair, a closed road): a fleet system knows those.
            horizon_s: if given, the copy's shift ends this many seconds from now (or at the shift's end, if
                sooner), so ``run_until_decision`` stops there.

        Returns:
            The copy, at the same time and with the same trucks pending.
        """
        memo: dict[int, object] = {}
        shared: list[object] = [self.mine, self.router, self.graph, self.config, self._edge_data,
                                self._times_cache, self._closed_cells, self._closure_segments, self.policy_seed,
                                *self.mine.truck_types, *(queue.site for queue in self.sites.values())]
        # Lists the engine replaces but never changes in place: a truck's route legs and cell times, and the
        # (start, cell times) each lane remembers of its last entrant.
        for truck in self.trucks:
            shared.extend((truck.kind, truck.hops, truck.hop_times))
        shared.extend(last for lane in self.lanes for last in lane.last if last is not None)
        if seed is not None:  # every generator is replaced by a new one: copying them would be wasted work
            shared.extend(truck.rng for truck in self.trucks)
            shared.extend(rng for queue in self.sites.values() for rng in (queue.rng, queue.fail_rng))
        for obj in shared:
            memo[id(obj)] = obj
        memo[id(self.trace_rows)] = list(self.trace_rows)  # recorded rows never change: share the arrays
        memo[id(self._heap)] = list(self._heap)  # events and closures are tuples of numbers
        memo[id(self.closure_schedule)] = list(self.closure_schedule)
        clone = copy.deepcopy(self, memo)
        if horizon_s is not None:
            clone.end_s = min(clone.end_s, clone.now + max(0.0, horizon_s))
        if seed is not None:
            clone._reseed(seed)
        return clone

    def _reseed(self, seed: int) -> None:
        """New random streams from ``seed``; breakdowns and closures not started yet are redrawn from them.

        Failures are exponential (memoryless), so a working truck's or shovel's next failure redrawn from now has
        the same law as the one it replaces; closures are a Poisson process, redrawn from now to the end.
        """
        service_seq, breakdown_seq, closure_seq = np.random.SeedSequence(seed).spawn(3)
        queues = [self.sites[symbol] for symbol in self.site_order]
        for queue, seq in zip(queues, service_seq.spawn(len(queues)), strict=True):
            queue.rng = np.random.default_rng(seq)
        fail_seqs = breakdown_seq.spawn(len(self.trucks) + len(queues))
        for truck, seq in zip(self.trucks, fail_seqs[:len(self.trucks)], strict=True):
            truck.rng = np.random.default_rng(seq)
        for queue, seq in zip(queues, fail_seqs[len(self.trucks):], strict=True):
            queue.fail_rng = np.random.default_rng(seq)
        # Drop the failures and closures the old streams drew ahead (repairs and closure ends in progress stay).
        removed_ends = {seq for _t, seq, kind, _a, _b in self._heap if kind == EventKind.CLOSURE_START}
        removed = {(t, a) for t, _seq, kind, a, _b in self._heap if kind == EventKind.CLOSURE_START}
        self._heap = [event for event in self._heap
                      if event[2] not in (EventKind.TRUCK_FAIL, EventKind.SHOVEL_FAIL, EventKind.CLOSURE_START)
                      and not (event[2] == EventKind.CLOSURE_END and event[1] - 1 in removed_ends)]
        heapq.heapify(self._heap)
        self.closure_schedule = [c for c in self.closure_schedule if (c[0], c[2]) not in removed]
        events = self.mine.events
        if events.truck_mtbf_h > 0:
            for truck in self.trucks:
                if truck.state != TruckState.BROKEN and not truck.pending_breakdown:
                    self._schedule_truck_failure(truck, self.now)
        if events.shovel_mtbf_h > 0:
            for loader in self.mine.loaders:
                queue = self.sites[loader.symbol]
                if not queue.broken:
                    assert queue.fail_rng is not None
                    self._push(self.now + float(queue.fail_rng.exponential(events.shovel_mtbf_h * 3600.0)),
                               EventKind.SHOVEL_FAIL, self.site_order.index(loader.symbol))
        self._draw_closures(np.random.default_rng(closure_seq), self.now)

    def _check_sizes(self) -> None:
        """Refuse a shift whose size alone would exhaust memory or run for hours, before anything is drawn."""
        mine, config = self.mine, self.config
        trucks = mine.n_trucks
        if trucks > MAX_TRUCKS:
            raise ConfigError(f"trucks: the fleet has {trucks} trucks, more than the limit of {MAX_TRUCKS}")
        # Closures are drawn for the whole shift up front: bound the rate (the mine file's range) here too.
        rate = RANGES["events.closure_rate_per_h"]
        if mine.events.closure_rate_per_h > rate.high:
            raise ConfigError(f"events.closure_rate_per_h: must be {rate.text()}, got "
                              f"{mine.events.closure_rate_per_h:g}; {rate.fix}")
        concurrent = mine.events.closure_rate_per_h * mine.events.closure_duration_min / 60.0
        if concurrent > MAX_CONCURRENT_CLOSURES:
            raise ConfigError(f"events.closure_duration_min: closures keep {concurrent:.3g} roads closed at once on "
                              f"average, more than the limit of {MAX_CONCURRENT_CLOSURES:g}; give shorter closures "
                              "or fewer per hour")
        if config.trace_interval_s > 0:
            samples = math.floor(config.hours * 3600.0 / config.trace_interval_s) + 1
            if trucks * samples > MAX_TRACE_POINTS:
                raise ConfigError(
                    f"trace_interval_s: {trucks} trucks x {samples:,} samples of {config.trace_interval_s:g} s "
                    f"is {trucks * samples:,} trace points, more than the limit of {MAX_TRACE_POINTS:,}; "
                    "raise the trace interval (--trace-interval) or shorten the shift (--hours)"
                )

    def _setup_mode(self) -> None:
        """Hook for engines with another decision model (grid mode), run before the first decisions."""

    # --- scheduling ------------------------------------------------------------------------------------
    def _push(self, t: float, kind: EventKind, a: int, b: int = 0) -> None:
        self._seq += 1
        heapq.heappush(self._heap, (t, self._seq, kind, a, b))

    def _service_time(self, queue: SiteQueue, mean_s: float) -> float:
        cv = self.mine.events.service_time_cv
        if cv <= 0 or mean_s <= 0:
            return mean_s
        shape = 1.0 / (cv * cv)
        assert queue.rng is not None
        return float(queue.rng.gamma(shape, mean_s / shape))

    def _schedule_truck_failure(self, truck: Truck, t: float) -> None:
        assert truck.rng is not None
        truck.fail_epoch += 1
        gap = float(truck.rng.exponential(self.mine.events.truck_mtbf_h * 3600.0))
        self._push(t + gap, EventKind.TRUCK_FAIL, truck.index, truck.fail_epoch)

    # --- state bookkeeping -----------------------------------------------------------------------------
    def _set_state(self, truck: Truck, state: TruckState, t: float) -> None:
        dt = t - truck.state_since
        if truck.state in _QUEUES:
            self._queued_n -= 1
            self._queued_since_sum -= truck.state_since
            self.wait_ended_s += max(dt, 0.0)
        if dt > 0:
            truck.time_in_state[truck.state] += dt
            if truck.state in _IDLE_BURN:
                self._burn(truck, truck.kind.idle_burn_lph * dt / 3600.0)
        if state in _QUEUES:
            self._queued_n += 1
            self._queued_since_sum += t
        truck.state = state
        truck.state_since = t

    def waiting_s(self) -> float:
        """Truck-seconds spent waiting so far: queues at sites (finished and still going on) and traffic delays
        (counted once known: when a held-up truck moves again, or when a follower's delay is fixed on entry)."""
        return self.wait_ended_s + self._queued_n * self.now - self._queued_since_sum

    def _burn(self, truck: Truck, litres: float) -> None:
        truck.fuel_used_l += litres
        self.fuel_used_l += litres
        if self.mine.fuel_bays:
            if litres > truck.fuel_l + 1e-9:
                truck.ran_dry += 1
            truck.fuel_l = max(0.0, truck.fuel_l - litres)

    def _need_decision(self, truck: Truck) -> None:
        """The truck is free: refuel automatically if it must, else ask the dispatcher."""
        self._set_state(truck, TruckState.IDLE, self.now)
        truck.destination = None
        truck.hops = []
        if (self.mine.fuel_bays and not truck.loaded
                and truck.fuel_l < truck.kind.refuel_threshold_pct / 100.0 * truck.kind.fuel_tank_l):
            bay = self._nearest_fuel_bay(truck)
            if bay is not None:
                self._start_leg(truck, bay, 0)
                return
        self._pending.append(truck)
        if truck.planned is not None:
            decision, truck.planned = truck.planned, None
            if self.check(truck.index, decision) is None:  # still legal now that it is free: carry it out
                self._pending.remove(truck)
                self._carry_out(truck, decision)

    def _nearest_fuel_bay(self, truck: Truck) -> str | None:
        best, best_time = None, math.inf
        for bay in self.mine.fuel_bays:
            time_s = self.travel_time_s(truck, bay.symbol)
            if time_s < best_time:
                best, best_time = bay.symbol, time_s
        return best

    # --- routes ----------------------------------------------------------------------------------------
    def edge_data(self, truck: Truck, loaded: bool, edge: int) -> tuple[list[float], list[float], list[float]]:
        """(move times s, fuel l, length m) of every move along a directed edge for this truck and load."""
        key = (truck.kind_index, loaded, edge)
        data = self._edge_data.get(key)
        if data is None:
            data = self.router.edge_moves(truck.kind, loaded, edge)
            self._edge_data[key] = data
        return data

    def node_times(self, truck: Truck, loaded: bool) -> np.ndarray:
        """All-pairs shortest travel times between nodes for this truck's type and a load, under closures."""
        key = (truck.kind_index, loaded, self._closed_cells)
        times = self._times_cache.get(key)
        if times is None:
            times = self.router.travel_times_s(truck.kind, loaded, self._closed_cells)
            self._times_cache.put(key, times)
        return times

    def _spawn_starts(self, truck: Truck) -> list[tuple[int, int, float]]:
        """(directed edge, start position, time to the edge's end) for a truck parked mid-segment."""
        assert truck.spawn_segment is not None
        seg, pos = truck.spawn_segment
        n_cells = len(self.graph.segments[seg].cells)
        out = []
        for edge, start in ((2 * seg, pos), (2 * seg + 1, n_cells - 1 - pos)):
            if self.closed[seg]:
                continue
            times = self.edge_data(truck, truck.loaded, edge)[0][start:]
            total = float(sum(times))
            if math.isfinite(total):
                out.append((edge, start, total))
        return out

    def travel_time_s(self, truck: Truck, symbol: str) -> float:
        """Fastest travel time from the truck's position to a site in its current load state (inf if none)."""
        target = self.sites[symbol].node if symbol in self.sites else self.graph.node_at(self.mine.site(symbol).cell)
        times = self.node_times(truck, truck.loaded)
        if truck.node >= 0:
            return float(times[truck.node, target]) if truck.node != target else 0.0
        best = math.inf
        for edge, _start, partial in self._spawn_starts(truck):
            end = int(self.graph.edge_to[edge])
            best = min(best, partial + (0.0 if end == target else float(times[end, target])))
        return best

    def route_options(
        self, truck: Truck, symbol: str, k: int | None = None
    ) -> list[tuple[float, list[tuple[int, int]]]]:
        """Up to k (time s, hops) routes from the truck's position to a site, fastest first."""
        k = self.config.k_routes if k is None else k
        target = self.graph.node_at(self.mine.site(symbol).cell)
        if truck.node >= 0:
            if truck.node == target:
                return [(0.0, [])]
            routes = self.router.routes(truck.node, target, truck.kind, truck.loaded, k, self._closed_cells)
            return [(route.time_s, [(edge, 0) for edge in route.edges]) for route in routes]
        options = []
        for edge, start, partial in self._spawn_starts(truck):
            end = int(self.graph.edge_to[edge])
            if end == target:
                options.append((partial, [(edge, start)]))
                continue
            for route in self.router.routes(end, target, truck.kind, truck.loaded, k, self._closed_cells):
                options.append((partial + route.time_s, [(edge, start)] + [(e, 0) for e in route.edges]))
        options.sort(key=lambda option: option[0])
        return options[:k]

    def legal_sites(self, truck: Truck) -> list[str]:
        """Sites this truck may be sent to now: loaders (and fuel bays) when empty, matching dumps when loaded."""
        if truck.loaded:
            candidates = [d.symbol for d in self.mine.dumps if d.material == truck.material]
        else:
            candidates = [loader.symbol for loader in self.mine.loaders] + [b.symbol for b in self.mine.fuel_bays]
        return [s for s in candidates if math.isfinite(self.travel_time_s(truck, s))]

    # --- decisions -------------------------------------------------------------------------------------
    def run_until_decision(self) -> list[int]:
        """Advance time until at least one truck must decide (or the shift ends); return their indices."""
        while not self._pending and not self.done:
            if not self._heap:
                if self._release_stalled():
                    continue
                self._finish()
                break
            t, _, kind, a, b = heapq.heappop(self._heap)
            if t >= self.end_s:
                self._finish()
                break
            self.now = t
            if kind != EventKind.TRACE:  # sampling the trace is bookkeeping, not an event of the shift
                self.events_processed += 1
            self._handle(kind, a, b)
        return [truck.index for truck in self._pending]

    def pending(self) -> list[int]:
        """Indices of the trucks waiting for a decision now."""
        return [truck.index for truck in self._pending]

    def check(self, index: int, decision: Decision) -> str | None:
        """Why a decision is illegal for a pending truck, or None if it is legal."""
        truck = self.trucks[index]
        if truck not in self._pending:
            return f"truck_{index} is not waiting for a decision"
        if decision.site is None:
            return None
        if decision.site not in self.sites:
            return f"truck_{index}: {decision.site!r} is not a loader, dump or fuel bay"
        legal = self.legal_sites(truck)
        if decision.site not in legal:
            load = f"loaded with {truck.material}" if truck.loaded else "empty"
            return f"truck_{index} ({load}) cannot go to {decision.site}; legal sites are {legal}"
        if not 0 <= decision.route < self.config.k_routes:
            return f"truck_{index}: route {decision.route} is not in 0..{self.config.k_routes - 1}"
        n = len(self.route_options(truck, decision.site, decision.route + 1))
        if decision.route >= n:
            return f"truck_{index}: {decision.site} has {n} route(s), route {decision.route} does not exist"
        return None

    def apply(self, decisions: Mapping[int, Decision]) -> None:
        """Give every pending truck its decision.

        Raises:
            ValueError: a pending truck has no decision, or a decision is illegal (nothing is applied then).
        """
        for truck in self._pending:
            if truck.index not in decisions:
                raise ValueError(f"truck_{truck.index} is waiting for a decision but got none")
            problem = self.check(truck.index, decisions[truck.index])
            if problem:
                raise ValueError(problem)
        pending, self._pending = self._pending, []
        for truck in pending:
            self._carry_out(truck, decisions[truck.index])

    def _carry_out(self, truck: Truck, decision: Decision) -> None:
        if decision.site is None:
            truck.epoch += 1
            self._push(self.now + self.config.wait_s, EventKind.WAIT_DONE, truck.index, truck.epoch)
        else:
            self._start_leg(truck, decision.site, decision.route)

    # --- decisions ahead of time (the env's decision window) -------------------------------------------
    def soon_free(self, window_s: float) -> list[int]:
        """Trucks in a load or dump that ends within ``window_s`` from now and have no plan yet."""
        if window_s <= 0:
            return []
        horizon = self.now + window_s
        return [t.index for t in self.trucks
                if t.free_at <= horizon and t.planned is None and not t.pending_breakdown
                and t.state in (TruckState.LOAD, TruckState.DUMP)]

    def after_service(self, truck: Truck) -> Truck:
        """A stand-in for the truck as it will be when its current service ends (for planning ahead)."""
        assert truck.destination is not None
        queue = self.sites[truck.destination]
        site = queue.site
        if isinstance(site, LoadingPoint):
            loaded, material = True, site.material
        elif isinstance(site, DumpPoint):
            loaded, material = False, None
        else:  # a fuel bay leaves the load as it was
            loaded, material = truck.loaded, truck.material
        return replace(truck, node=queue.node, spawn_segment=None, loaded=loaded, material=material,
                       cell=site.cell)

    def plan(self, index: int, decision: Decision) -> None:
        """Record a decision for a truck that is not free yet; it is carried out when the truck is next free
        if it is still legal then (else the truck is asked again)."""
        self.trucks[index].planned = decision

    def _start_leg(self, truck: Truck, symbol: str, route: int) -> None:
        options = self.route_options(truck, symbol, max(route + 1, 1))
        if route >= len(options):
            # Only automatic refuelling gets here, when closures cut every way to the bay: ask instead.
            self._pending.append(truck)
            return
        eta, hops = options[route]
        truck.destination = symbol
        truck.hops = hops
        truck.hop_i = 0
        truck.eta_s = self.now + eta
        truck.reroute = False
        self._set_state(truck, TruckState.TRAVEL_LOADED if truck.loaded else TruckState.TRAVEL_EMPTY, self.now)
        if not hops:  # already there
            self._arrive(truck)
            return
        truck.spawn_segment = None
        truck.node = -1
        self._try_enter(truck, self.now)

    # --- movement --------------------------------------------------------------------------------------
    def _try_enter(self, truck: Truck, t: float, released: bool = False) -> None:
        edge, start = truck.hops[truck.hop_i]
        seg, direction = edge >> 1, edge & 1
        if self.closed[seg] and start == 0:
            truck.node = int(self.graph.edge_from[edge])
            self._need_decision(truck)
            return
        lane = self.lanes[seg]
        if start > 0:
            # A truck spawned inside a segment pulls out from the roadside: it drives to the segment's end
            # without joining the lane's traffic (it has no place in the FIFO order yet).
            self._drive_free(truck, edge, start, t)
            return
        # Released trucks form the platoon that now owns the lane; everyone else queues behind opposing waiters.
        if not released and lane.single and (
            (lane.occupants and lane.direction != direction) or lane.waiting[1 - direction]
        ):
            truck.lane_wait_since = t
            truck.hop_times = []  # it waits at the node: no cell times until it enters
            lane.waiting[direction].append(truck)
            return
        self._enter(truck, lane, edge, start, t)

    def _enter(self, truck: Truck, lane: _Lane, edge: int, start: int, t: float) -> None:
        direction = edge & 1
        times = self.edge_data(truck, truck.loaded, edge)[0]
        n = len(times)
        cell_times = [t]
        free = t
        current = t
        leader = None if self._overtaking else lane.last[direction]
        if leader is not None and leader[1][-1] > t:
            leader_start, leader_times = leader
            last = len(leader_times) - 1
            for pos in range(start, n):
                free += times[pos]
                current += times[pos]
                if pos + 1 == n:
                    bound = leader_times[-1] + self.config.headway_s
                else:
                    # The follower may enter cell pos+1 once the leader has left it (entered pos+2).
                    j = pos + 2 - leader_start
                    bound = leader_times[j] if 0 <= j <= last else -math.inf
                if current < bound:
                    current = bound
                cell_times.append(current)
            # only the part of the delay that falls inside the shift counts (KPIs are per shift)
            delay = max(0.0, min(current, self.end_s) - min(free, self.end_s))
            truck.congestion_s += delay
            self.wait_ended_s += delay
        else:
            for pos in range(start, n):
                current += times[pos]
                cell_times.append(current)
        lane.last[direction] = (start, cell_times)
        lane.occupants += 1
        lane.direction = direction
        truck.hop_times = cell_times
        self._push(cell_times[-1], EventKind.EDGE_EXIT, truck.index, truck.epoch)

    def _drive_free(self, truck: Truck, edge: int, start: int, t: float) -> None:
        cell_times = [t]
        for move in self.edge_data(truck, truck.loaded, edge)[0][start:]:
            cell_times.append(cell_times[-1] + move)
        truck.hop_times = cell_times
        self._push(cell_times[-1], EventKind.EDGE_EXIT, truck.index, truck.epoch)

    def _on_edge_exit(self, truck: Truck) -> None:
        edge, start = truck.hops[truck.hop_i]
        seg = edge >> 1
        lane = self.lanes[seg]
        if start == 0:
            lane.occupants -= 1
        _, fuel, length = self.edge_data(truck, truck.loaded, edge)
        self._burn(truck, sum(fuel[start:]) if start else sum(fuel))
        truck.distance_m += sum(length[start:]) if start else sum(length)
        node = int(self.graph.edge_to[edge])
        truck.node = node
        if truck.joined_s == math.inf:
            truck.joined_s = self.now
        truck.cell = (int(self.graph.node_cells[node][0]), int(self.graph.node_cells[node][1]))
        truck.hop_i += 1
        if start == 0 and lane.single and lane.occupants == 0:
            self._release_lane(lane, edge & 1)
        if truck.pending_breakdown:
            self._break(truck)
        elif truck.hop_i >= len(truck.hops):
            self._arrive(truck)
        elif truck.reroute:
            self._need_decision(truck)
        else:
            self._try_enter(truck, self.now)

    def _release_lane(self, lane: _Lane, last_direction: int) -> None:
        """The single lane is empty: let the opposing trucks in first, else the ones behind."""
        for direction in (1 - last_direction, last_direction):
            if lane.waiting[direction]:
                waiting = lane.waiting[direction]
                lane.waiting[direction] = deque()
                for truck in waiting:
                    self._end_lane_wait(truck)
                    self._try_enter(truck, self.now, released=True)
                return

    def _end_lane_wait(self, truck: Truck) -> None:
        waited = self.now - truck.lane_wait_since
        truck.congestion_s += waited
        self.wait_ended_s += waited
        self._burn(truck, truck.kind.idle_burn_lph * waited / 3600.0)
        truck.lane_wait_since = -1.0

    def _release_stalled(self) -> bool:
        """Watchdog: if nothing is scheduled but trucks wait at single lanes, let them in; True if it acted."""
        acted = False
        for lane in self.lanes:
            for direction in (0, 1):
                if lane.waiting[direction] and lane.occupants == 0:
                    self.deadlocks_resolved += 1
                    self._release_lane(lane, 1 - direction)
                    acted = True
        return acted

    # --- sites -----------------------------------------------------------------------------------------
    def _arrive(self, truck: Truck) -> None:
        assert truck.destination is not None
        queue = self.sites[truck.destination]
        queue.arrivals += 1
        site = queue.site
        state = (TruckState.QUEUE_LOAD if isinstance(site, LoadingPoint)
                 else TruckState.QUEUE_DUMP if isinstance(site, DumpPoint) else TruckState.QUEUE_FUEL)
        self._set_state(truck, state, self.now)
        truck.queued_at = site.symbol
        truck.queue_since = self.now
        queue.queue.append(truck)
        self._serve(queue)

    def _serve(self, queue: SiteQueue) -> None:
        site = queue.site
        while queue.busy < site.bays and queue.queue and not queue.broken:
            if isinstance(site, DumpPoint) and site.throughput_tph:
                # A load of p t is accepted p / throughput hours after the previous one, the first counted from
                # the start of the shift: the tonnes accepted by any time t never exceed throughput x t.
                allowed = queue.last_accepted_s + queue.queue[0].kind.payload_t / site.throughput_tph * 3600.0
                if allowed > self.now:
                    if not queue.retry_pending:
                        queue.retry_pending = True
                        self._push(allowed, EventKind.SITE_RETRY, self.site_order.index(site.symbol))
                    return
            truck = queue.queue.popleft()
            truck.queued_at = None
            queue.busy += 1
            truck.service_start = self.now
            if isinstance(site, LoadingPoint):
                self._set_state(truck, TruckState.SPOT, self.now)
                duration = self._service_time(queue, site.spot_time_s)
                queue.busy_s += max(0.0, min(duration, self.end_s - self.now))
                self._push(self.now + duration, EventKind.SPOT_DONE, truck.index, truck.epoch)
            elif isinstance(site, DumpPoint):
                self._set_state(truck, TruckState.DUMP, self.now)
                duration = self._service_time(queue, site.dump_time_s)
                queue.last_accepted_s = self.now
                queue.busy_s += max(0.0, min(duration, self.end_s - self.now))
                truck.free_at = self.now + duration
                self._push(self.now + duration, EventKind.SERVICE_DONE, truck.index, truck.epoch)
            else:
                self._set_state(truck, TruckState.REFUEL, self.now)
                litres = truck.kind.fuel_tank_l - truck.fuel_l
                duration = site.setup_time_s + litres / site.refuel_rate_lpm * 60.0
                queue.busy_s += max(0.0, min(duration, self.end_s - self.now))
                self._push(self.now + duration, EventKind.SERVICE_DONE, truck.index, truck.epoch)

    def _on_spot_done(self, truck: Truck) -> None:
        assert truck.destination is not None
        queue = self.sites[truck.destination]
        site = queue.site
        assert isinstance(site, LoadingPoint)
        self._set_state(truck, TruckState.LOAD, self.now)
        duration = self._service_time(queue, site.load_time_s(truck.kind.payload_t))
        queue.busy_s += max(0.0, min(duration, self.end_s - self.now))
        truck.free_at = self.now + duration
        self._push(self.now + duration, EventKind.SERVICE_DONE, truck.index, truck.epoch)

    def _on_service_done(self, truck: Truck) -> None:
        assert truck.destination is not None
        queue = self.sites[truck.destination]
        site = queue.site
        queue.busy -= 1
        queue.services += 1
        truck.free_at = math.inf
        if isinstance(site, LoadingPoint):
            truck.loaded = True
            truck.material = site.material
            truck.loads += 1
        elif isinstance(site, DumpPoint):
            queue.tons += truck.kind.payload_t
            truck.loaded = False
            truck.material = None
            truck.dumps += 1
        else:
            truck.fuel_l = truck.kind.fuel_tank_l
            self.refuels += 1
        truck.node = queue.node
        truck.cell = site.cell
        self._serve(queue)
        if truck.pending_breakdown:
            self._break(truck)
        else:
            self._need_decision(truck)

    # --- breakdowns and closures -----------------------------------------------------------------------
    def _break(self, truck: Truck) -> None:
        truck.pending_breakdown = False
        truck.planned = None
        truck.epoch += 1
        if truck in self._pending:
            self._pending.remove(truck)
        truck.breakdowns += 1
        self._set_state(truck, TruckState.BROKEN, self.now)
        mttr = self.mine.events.truck_mttr_h * 3600.0
        assert truck.rng is not None
        repair = float(truck.rng.exponential(mttr))
        self._push(self.now + repair, EventKind.TRUCK_REPAIR, truck.index, truck.epoch)

    def _on_truck_fail(self, truck: Truck) -> None:
        if truck.state == TruckState.BROKEN:
            return
        if truck.state == TruckState.IDLE:
            self._break(truck)  # parked, deciding or holding: it breaks where it stands
        elif truck.queued_at is not None:
            queue = self.sites[truck.queued_at]
            queue.queue.remove(truck)
            truck.queued_at = None
            self._break(truck)
        elif truck.lane_wait_since >= 0:
            for lane in self.lanes:
                for waiting in lane.waiting:
                    if truck in waiting:
                        waiting.remove(truck)
            self._end_lane_wait(truck)
            truck.node = int(self.graph.edge_from[truck.hops[truck.hop_i][0]])  # it breaks where it waited
            self._break(truck)
        else:
            truck.pending_breakdown = True  # driving or in service: it breaks at the next node or service end

    def _on_truck_repair(self, truck: Truck) -> None:
        self._schedule_truck_failure(truck, self.now)
        self._need_decision(truck)

    def _on_shovel_fail(self, queue: SiteQueue) -> None:
        queue.broken = True
        queue.breakdowns += 1
        queue.broken_since = self.now
        assert queue.fail_rng is not None
        repair = float(queue.fail_rng.exponential(self.mine.events.shovel_mttr_h * 3600.0))
        self._push(self.now + repair, EventKind.SHOVEL_REPAIR, self.site_order.index(queue.site.symbol))
        waiting, queue.queue = queue.queue, deque()
        for truck in waiting:
            truck.queued_at = None
            self._need_decision(truck)

    def _on_shovel_repair(self, queue: SiteQueue) -> None:
        queue.broken = False
        queue.broken_s += self.now - queue.broken_since
        assert queue.fail_rng is not None
        gap = float(queue.fail_rng.exponential(self.mine.events.shovel_mtbf_h * 3600.0))
        self._push(self.now + gap, EventKind.SHOVEL_FAIL, self.site_order.index(queue.site.symbol))
        self._serve(queue)

    def _update_closed_cells(self) -> None:
        cells = set()
        for seg in np.nonzero(self.closed)[0]:
            cells.update(self.router.closure_cells(int(seg)))
        self._closed_cells = frozenset(cells)

    def _on_closure_start(self, seg: int) -> None:
        self.closed[seg] += 1
        self.closures += 1
        self._update_closed_cells()
        for truck in self.trucks:
            if truck.state in _TRAVEL and any(e >> 1 == seg for e, _ in truck.hops[truck.hop_i + 1:]):
                truck.reroute = True
        lane = self.lanes[seg]
        for direction in (0, 1):
            waiting, lane.waiting[direction] = lane.waiting[direction], deque()
            for truck in waiting:
                self._end_lane_wait(truck)
                truck.node = int(self.graph.edge_from[truck.hops[truck.hop_i][0]])  # it waited at this node
                self._need_decision(truck)

    def _on_closure_end(self, seg: int) -> None:
        self.closed[seg] -= 1
        self._update_closed_cells()

    # --- dispatch of events ----------------------------------------------------------------------------
    def _handle(self, kind: EventKind, a: int, b: int) -> None:
        """Carry out one event: ``a`` is a truck, site or segment index (by kind), ``b`` the epoch it was set in."""
        match kind:
            case EventKind.EDGE_EXIT | EventKind.SPOT_DONE | EventKind.SERVICE_DONE | EventKind.WAIT_DONE \
                    | EventKind.TRUCK_REPAIR:
                truck = self.trucks[a]
                if b != truck.epoch:
                    return  # a plan that was cancelled
                match kind:
                    case EventKind.EDGE_EXIT:
                        self._on_edge_exit(truck)
                    case EventKind.SPOT_DONE:
                        self._on_spot_done(truck)
                    case EventKind.SERVICE_DONE:
                        self._on_service_done(truck)
                    case EventKind.WAIT_DONE:
                        self._need_decision(truck)
                    case EventKind.TRUCK_REPAIR:
                        self._on_truck_repair(truck)
            case EventKind.TRUCK_FAIL:
                truck = self.trucks[a]
                if b == truck.fail_epoch:  # else a failure drawn before the truck's last repair
                    self._on_truck_fail(truck)
            case EventKind.SHOVEL_FAIL:
                self._on_shovel_fail(self.sites[self.site_order[a]])
            case EventKind.SHOVEL_REPAIR:
                self._on_shovel_repair(self.sites[self.site_order[a]])
            case EventKind.CLOSURE_START:
                self._on_closure_start(a)
            case EventKind.CLOSURE_END:
                self._on_closure_end(a)
            case EventKind.SITE_RETRY:
                queue = self.sites[self.site_order[a]]
                queue.retry_pending = False
                self._serve(queue)
            case EventKind.TRACE:
                self._record_trace()
                self._push(self.now + self.config.trace_interval_s, EventKind.TRACE, 0)
            case _:
                raise ValueError(f"{type(self).__name__} has no handler for event kind {kind!r}")

    # --- positions, trace, end of shift ---------------------------------------------------------------
    def position(self, truck: Truck, t: float | None = None) -> tuple[int, int]:
        """The cell a truck occupies at time t (default: now)."""
        t = self.now if t is None else t
        if truck.state in _TRAVEL and truck.hops and truck.lane_wait_since < 0 and truck.hop_i < len(truck.hops):
            edge, start = truck.hops[truck.hop_i]
            times = truck.hop_times
            if times and times[0] <= t:
                j = int(np.searchsorted(times, t, side="right")) - 1
                j = min(max(j, 0), len(times) - 1)
                r, c = self.graph.edge_cells(edge)[start + j]
                return (int(r), int(c))
        return truck.cell

    def _record_trace(self) -> None:
        self.trace_times.append(self.now)
        row = np.empty((len(self.trucks), 3), dtype=np.int16)
        for i, truck in enumerate(self.trucks):
            r, c = self.position(truck)
            row[i] = (r, c, int(truck.state))
        self.trace_rows.append(row)

    def _finish(self) -> None:
        if self.done:
            return
        self.now = self.end_s
        for truck in self.trucks:
            if truck.lane_wait_since >= 0:
                self._end_lane_wait(truck)
            truck.time_in_state[truck.state] += max(0.0, self.end_s - truck.state_since)
            if truck.state in _IDLE_BURN:
                self._burn(truck, truck.kind.idle_burn_lph * max(0.0, self.end_s - truck.state_since) / 3600.0)
            truck.state_since = self.end_s
        for queue in self.sites.values():
            if queue.broken:
                queue.broken_s += self.end_s - queue.broken_since
                queue.broken_since = self.end_s
        self._pending = []
        self.done = True
