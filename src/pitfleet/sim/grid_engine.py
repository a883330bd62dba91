"""Grid mode: every truck picks its next cell at every cell (raw path planning on the grid).

Same world as dispatch mode (queues, service, breakdowns, closures, fuel, KPIs); only movement differs:

- A decision is a neighbouring cell (or wait). A move takes the per-cell travel time of the truck's type and
  load; a truck holds its cell until it arrives in the next one, and reserves the next one when it sets off.
- A road cell holds as many trucks as it has lanes (a single-lane cell one); junction and site cells hold any
  number. A truck that asks for a full cell waits for it; the time counts as congestion.
- Deadlock: trucks waiting in a cycle for each other's cells (two trucks nose to nose on a single lane) are
  found whenever a truck starts to wait, and the cycle is broken at once (see ``_resolve_deadlock``);
  ``deadlocks_resolved`` counts these, so the shift never stalls.
- Arriving on a site cell: an empty truck at a loader queues to load, a loaded truck at a dump of its material
  queues to dump, a truck that needs fuel at a fuel bay refuels; any other truck just drives through.
- A truck below its refuel threshold (loaded or not) may only take the next cell of its fastest way to a fuel bay.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from pitfleet._lru import LRUCache
from pitfleet.errors import ConfigError
from pitfleet.mine.grid import DIRECTIONS
from pitfleet.mine.sites import DumpPoint, FuelBay, LoadingPoint
from pitfleet.sim.engine import TIMES_CACHE_STATES, Engine, Truck
from pitfleet.sim.state import Decision, EventKind, TruckState

_UNLIMITED = 1 << 30


@dataclass(eq=False)
class GridTruck(Truck):
    """A truck of grid mode: the dispatch-mode record and what moving cell by cell needs."""

    grid_target: tuple[int, int] | None = None
    """the cell the truck is driving into"""
    request: tuple[int, int] | None = None
    """the full cell the truck waits to drive into"""
    banned: tuple[int, int] | None = None
    """a cell the truck may not request at its next decision (it backed off from it to break a deadlock)"""
    needs_fuel: bool = False
    grid_left: bool = False
    """its cell was handed on as it set off (a deadlock rotation), so arriving frees nothing"""


class GridEngine(Engine):
    """An Engine whose trucks decide cell by cell (``SimConfig(mode="grid")``)."""

    truck_class = GridTruck

    def _setup_mode(self) -> None:
        self.mine.require_grid("mode", "trucks move cell by cell only on a grid; use mode 'dispatch' (--mode dispatch)")
        self.grid_trucks: list[GridTruck] = []
        """the trucks (the same objects as ``trucks``), typed as grid trucks"""
        for truck in self.trucks:
            assert isinstance(truck, GridTruck)
            self.grid_trucks.append(truck)
        grid = self.mine.grid
        self.occupancy = np.zeros(grid.shape, dtype=np.int64)
        self.capacity = np.where(grid.road, grid.lanes, 0).astype(np.int64)
        for r, c in self.graph.node_cells:
            self.capacity[r, c] = _UNLIMITED
        self._site_at = {site.cell: symbol for symbol, queue in self.sites.items() for site in (queue.site,)}
        self._waiters: dict[tuple[int, int], deque[GridTruck]] = {}
        self._field_cache: LRUCache[np.ndarray] = LRUCache(
            2 * len(self.mine.truck_types) * len(self.mine.sites) * TIMES_CACHE_STATES)
        """(truck type, load, site, closed cells) -> cell travel times to the site, for at most
        ``TIMES_CACHE_STATES`` closure states per truck type, load and site (least recently used first out)"""
        for truck in self.trucks:
            truck.node = -1
            truck.spawn_segment = None
            truck.joined_s = 0.0
            if self.occupancy[truck.cell] >= self.capacity[truck.cell]:
                truck.cell = self._nearest_room(truck.cell)  # spawned onto a full cell: park it next door
            self.occupancy[truck.cell] += 1

    def _nearest_room(self, start: tuple[int, int]) -> tuple[int, int]:
        """The road cell nearest to ``start`` (breadth first, N E S W) with room for one more truck."""
        grid = self.mine.grid
        seen, frontier = {start}, deque([start])
        while frontier:
            r, c = frontier.popleft()
            if self.occupancy[r, c] < self.capacity[r, c]:
                return (r, c)
            for dr, dc in DIRECTIONS:
                cell = (r + dr, c + dc)
                if cell not in seen and 0 <= cell[0] < grid.shape[0] and 0 <= cell[1] < grid.shape[1] \
                        and grid.road[cell]:
                    seen.add(cell)
                    frontier.append(cell)
        raise ConfigError(f"fleet: {len(self.trucks)} trucks do not fit on the road cells of {self.mine.name}")

    # --- what a truck may do ---------------------------------------------------------------------------
    def move_time_s(self, truck: Truck, cell: tuple[int, int]) -> float:
        """Seconds to drive from the truck's cell into a neighbouring cell (inf if not drivable)."""
        (r, c), (r2, c2) = truck.cell, cell
        for d, (dr, dc) in enumerate(DIRECTIONS):
            if (r + dr, c + dc) == (r2, c2):
                return float(self.router.move_costs(truck.kind, truck.loaded).time_s[d, r, c])
        return math.inf

    def cell_times_to(self, truck: Truck, symbol: str) -> np.ndarray:
        """Fastest cell-by-cell travel time from every cell to a site for this truck, (rows, cols) s."""
        key = (truck.kind_index, truck.loaded, symbol, self._closed_cells)
        field = self._field_cache.get(key)
        if field is None:
            field = self.router.cell_times_to(self.mine.site(symbol).cell, truck.kind, truck.loaded,
                                              self._closed_cells)
            self._field_cache.put(key, field)
        return field

    def _fuel_move(self, truck: GridTruck) -> tuple[int, int] | None:
        best, best_time = None, math.inf
        cells = [cell for cell in self._drivable(truck) if cell != truck.banned]
        for bay in self.mine.fuel_bays:
            field = self.cell_times_to(truck, bay.symbol)
            for cell in cells:
                time_s = self.move_time_s(truck, cell) + float(field[cell])
                if time_s < best_time:
                    best, best_time = cell, time_s
        return best

    def _drivable(self, truck: Truck) -> list[tuple[int, int]]:
        r, c = truck.cell
        times = self.router.move_costs(truck.kind, truck.loaded).time_s
        out = []
        for d, (dr, dc) in enumerate(DIRECTIONS):
            cell = (r + dr, c + dc)
            if math.isfinite(times[d, r, c]) and cell not in self._closed_cells:
                out.append(cell)
        return out

    def legal_moves(self, truck: Truck) -> list[tuple[int, int]]:
        """Neighbouring cells this truck may drive into now (full ones too: it then waits for them)."""
        grid_truck = self.grid_trucks[truck.index]
        if grid_truck.needs_fuel:
            move = self._fuel_move(grid_truck)
            return [] if move is None else [move]
        return [cell for cell in self._drivable(truck) if cell != grid_truck.banned]

    def legal_sites(self, truck: Truck) -> list[str]:
        """Grid mode has no site decisions."""
        return []

    def position(self, truck: Truck, t: float | None = None) -> tuple[int, int]:
        """The cell a truck holds (it holds its cell until it arrives in the next)."""
        return truck.cell

    # --- decisions -------------------------------------------------------------------------------------
    def _need_decision(self, truck: Truck) -> None:
        self._set_state(truck, TruckState.IDLE, self.now)
        truck.destination = None
        # Unlike dispatch mode, a loaded truck refuels too: a grid policy may keep it driving loaded for long.
        self.grid_trucks[truck.index].needs_fuel = bool(
            self.mine.fuel_bays
            and truck.fuel_l < truck.kind.refuel_threshold_pct / 100.0 * truck.kind.fuel_tank_l
        )
        self._pending.append(truck)

    def check(self, index: int, decision: Decision) -> str | None:
        """Why a grid decision is illegal for a pending truck, or None."""
        truck = self.trucks[index]
        if truck not in self._pending:
            return f"truck_{index} is not waiting for a decision"
        if decision.site is not None:
            return f"truck_{index}: grid mode takes a neighbouring cell, not a site ({decision.site!r})"
        if decision.cell is None:
            return None
        legal = self.legal_moves(truck)
        cell = (int(decision.cell[0]), int(decision.cell[1]))
        if cell not in legal:
            return f"truck_{index} at {truck.cell} cannot drive into {cell}; legal cells are {legal}"
        return None

    def _carry_out(self, truck: Truck, decision: Decision) -> None:
        if decision.cell is None:
            truck.epoch += 1
            self._push(self.now + self.config.grid_wait_s, EventKind.WAIT_DONE, truck.index, truck.epoch)
        else:
            self._request(self.grid_trucks[truck.index], (int(decision.cell[0]), int(decision.cell[1])))

    # --- movement --------------------------------------------------------------------------------------
    def _request(self, truck: GridTruck, cell: tuple[int, int]) -> None:
        self._set_state(truck, TruckState.TRAVEL_LOADED if truck.loaded else TruckState.TRAVEL_EMPTY, self.now)
        if self.occupancy[cell] < self.capacity[cell]:
            self._start_move(truck, cell)
            return
        truck.request = cell
        truck.lane_wait_since = self.now
        self._waiters.setdefault(cell, deque()).append(truck)
        self._resolve_deadlock()

    def _start_move(self, truck: GridTruck, cell: tuple[int, int]) -> None:
        truck.banned = None
        truck.grid_target = cell
        self.occupancy[cell] += 1
        self._push(self.now + self.move_time_s(truck, cell), EventKind.GRID_ARRIVE, truck.index, truck.epoch)

    def _on_grid_arrive(self, truck: GridTruck) -> None:
        source, cell = truck.cell, truck.grid_target
        assert cell is not None
        moves = self.router.move_costs(truck.kind, truck.loaded)
        d = next(i for i, (dr, dc) in enumerate(DIRECTIONS) if (source[0] + dr, source[1] + dc) == cell)
        self._burn(truck, float(moves.fuel_l[d, source[0], source[1]]))
        truck.distance_m += float(moves.length_m[d, source[0], source[1]])
        truck.cell = cell
        truck.grid_target = None
        if truck.grid_left:
            truck.grid_left = False
        else:
            self.occupancy[source] -= 1
            self._wake(source)
        if truck.pending_breakdown:
            self._break(truck)
            return
        symbol = self._site_at.get(cell)
        site = self.sites[symbol].site if symbol else None
        if ((isinstance(site, LoadingPoint) and not truck.loaded)
                or (isinstance(site, DumpPoint) and truck.loaded and site.material == truck.material)
                or (isinstance(site, FuelBay) and truck.needs_fuel)):
            assert symbol is not None
            truck.destination = symbol
            truck.needs_fuel = False
            self._arrive(truck)
        else:
            self._need_decision(truck)

    def _wake(self, cell: tuple[int, int]) -> None:
        waiting = self._waiters.get(cell)
        while waiting and self.occupancy[cell] < self.capacity[cell]:
            truck = waiting.popleft()
            if truck.request != cell:
                continue
            truck.request = None
            self._end_lane_wait(truck)
            self._start_move(truck, cell)

    def _cancel_request(self, truck: GridTruck) -> None:
        if truck.request is not None:
            waiting = self._waiters.get(truck.request)
            if waiting and truck in waiting:
                waiting.remove(truck)
            truck.request = None
            self._end_lane_wait(truck)

    def _resolve_deadlock(self) -> None:
        """Find trucks waiting in a cycle for each other's cells and break the cycle.

        A truck of the cycle that has a free cell to back into (lowest number first) drives there at once and
        may not ask for the cell it gave up at its next decision. If none can back off (both ends of a lane
        packed), the cycle moves on together: every truck of it drives into the cell it waits for as the next
        one leaves it. For two trucks nose to nose that means squeezing past each other, as at a passing bay:
        the last resort that keeps the shift from stalling, counted in ``deadlocks_resolved`` like the rest.
        """
        waiting = {t.index for t in self.grid_trucks if t.request is not None}
        if not waiting:
            return
        holders: dict[tuple[int, int], list[int]] = {}
        for t in self.grid_trucks:
            holders.setdefault(t.cell, []).append(t.index)
            if t.grid_target is not None:
                holders.setdefault(t.grid_target, []).append(-1)  # on its way in: it will arrive
        changed = True
        while changed and waiting:
            changed = False
            for index in list(waiting):
                request = self.grid_trucks[index].request
                assert request is not None
                if any(h not in waiting for h in holders.get(request, [])):
                    waiting.discard(index)  # someone in that cell will move on: the wait will end
                    changed = True
        if not waiting:
            return
        # Every stuck truck waits only on stuck trucks, so following holders from any of them closes a cycle.
        path: list[int] = []
        seen: dict[int, int] = {}
        index = min(waiting)
        while index not in seen:
            seen[index] = len(path)
            path.append(index)
            request = self.grid_trucks[index].request
            assert request is not None
            index = min(holders[request])
        cycle = [self.grid_trucks[i] for i in path[seen[index]:]]
        self.deadlocks_resolved += 1
        for truck in sorted(cycle, key=lambda t: t.index):
            free = [cell for cell in self._drivable(truck)
                    if cell != truck.request and self.occupancy[cell] < self.capacity[cell]]
            if free:
                banned = truck.request
                self._cancel_request(truck)
                truck.banned = banned
                self._start_move(truck, free[0])
                truck.banned = banned  # _start_move clears it; it applies to the decision after this move
                return
        targets = [truck.request for truck in cycle]
        for truck in cycle:
            self._cancel_request(truck)
        for truck, cell in zip(cycle, targets, strict=True):
            assert cell is not None
            self.occupancy[truck.cell] -= 1  # it leaves now: the truck behind takes its place as it goes
            truck.grid_left = True
            self._start_move(truck, cell)

    # --- events ----------------------------------------------------------------------------------------
    def _handle(self, kind: EventKind, a: int, b: int) -> None:
        if kind == EventKind.GRID_ARRIVE:
            truck = self.grid_trucks[a]
            if b == truck.epoch:
                self._on_grid_arrive(truck)
            return
        super()._handle(kind, a, b)

    def _on_truck_fail(self, truck: Truck) -> None:
        grid_truck = self.grid_trucks[truck.index]
        if grid_truck.request is not None and truck.state != TruckState.BROKEN:
            self._cancel_request(grid_truck)
            self._break(truck)
            return
        super()._on_truck_fail(truck)

    def _on_closure_start(self, seg: int) -> None:
        super()._on_closure_start(seg)
        for truck in self.grid_trucks:
            if truck.request is not None and truck.request in self._closed_cells:
                self._cancel_request(truck)
                self._need_decision(truck)
