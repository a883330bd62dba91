"""Time-weighted routing on the compiled road graph: shortest paths and k distinct alternative routes.

Costs are per (truck type, loaded or empty), so grade limits and load-dependent speeds shape every route.
Shortest paths use ``scipy.sparse.csgraph.dijkstra``; alternatives come from Yen's loopless k-shortest-paths
algorithm, keeping only routes distinct from every faster one kept (two routes are distinct when they share
at most ``MAX_SHARED_FRACTION`` of the shorter route's cells).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable
from dataclasses import dataclass, field, fields

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from pitfleet._lru import LRUCache
from pitfleet.errors import RouteError
from pitfleet.mine.grid import DIRECTIONS, ROLLING_RESISTANCE_PCT, Grid
from pitfleet.mine.model import Mine
from pitfleet.mine.physics import MoveCosts, fuel_burn_lph, move_costs, speed_kmh
from pitfleet.mine.roadgraph import RoadGraph, compile_network, compile_road_graph
from pitfleet.mine.trucks import TruckType

ROUTE_CACHE_SIZE = 8192
"""route lists a Router keeps (per origin, destination, truck type, load and set of closed cells), least
recently used first out"""
CELL_GRAPH_CACHE_SIZE = 16
"""cell-level graphs (grid mode; one per truck type, load and set of closed cells) a Router keeps"""

TIMES_CACHE_SIZE = 8
"""all-pairs travel-time tables a Router keeps (per truck physics, load and set of closed cells) beyond one
per distinct truck type and load: each is nodes x nodes float64, 30 MB at the node limit"""

MAX_SHARED_FRACTION = 0.8
"""two routes are alternatives only if they share at most this fraction of the shorter one's cells"""
MAX_CANDIDATES = 40
"""Yen's algorithm stops after generating this many loopless paths, distinct or not"""


@dataclass(frozen=True)
class Route:
    """A drivable route between two nodes for one truck type and load.

    Attributes:
        edges: directed edge indices of the road graph, in order.
        cells: (n, 2) cells from origin to destination, both included.
        move_time_s: (n - 1,) seconds of each move.
        time_s: total travel time, seconds.
        length_m: total slope length, metres.
        fuel_l: fuel burnt, litres.
    """

    edges: tuple[int, ...]
    cells: np.ndarray
    move_time_s: np.ndarray
    time_s: float
    length_m: float
    fuel_l: float

    cell_set: frozenset = field(default=frozenset(), compare=False, repr=False)
    """the route's cells as a set, for overlap tests"""

    def shared_fraction(self, other: Route) -> float:
        """Fraction of the shorter route's cells that the other route also uses."""
        mine = self.cell_set or frozenset((int(r), int(c)) for r, c in self.cells)
        theirs = other.cell_set or frozenset((int(r), int(c)) for r, c in other.cells)
        return len(mine & theirs) / min(len(mine), len(theirs))


def physics_key(truck: TruckType) -> tuple[object, ...]:
    """What a truck type's move costs depend on: every field but its name (types alike share cost tables)."""
    return tuple(getattr(truck, f.name) for f in fields(truck) if f.name != "name")


@dataclass(frozen=True)
class _EdgeCosts:
    time_s: np.ndarray
    fuel_l: np.ndarray
    length_m: np.ndarray


class Router:
    """Routes between sites (or any graph nodes) of one mine, cached per truck type, load and closures.

    Args:
        mine: the mine; its grid (or, for a graph mine, its network) is compiled into a road graph once.

    On a graph mine edge costs come from each segment's length, grade, terrain and speed limit (or the truck's
    constant speeds), and in the matrix form routes use the direct edge only (k = 1) and travel times are the
    direct edges' times (no shortest paths through other sites: OpenMines' matrices need not obey the triangle
    inequality).
    """

    def __init__(self, mine: Mine, spur_search: str = "python") -> None:
        if spur_search not in ("python", "scipy"):
            raise ValueError(f"spur_search: use 'python' or 'scipy', got {spur_search!r}")
        self.spur_search = spur_search
        self.mine = mine
        self.grid: Grid = mine.grid
        self.network = mine.network
        self.direct_only = mine.network is not None and mine.network.direct_only
        """whether routes use the direct edge only (the matrix form)"""
        if mine.network is not None:
            self.graph: RoadGraph = compile_network(mine.network)
        else:
            self.graph = compile_road_graph(mine.grid, [site.cell for site in mine.sites])
        # Keyed by a truck type's physics, not its name: types that drive alike share their tables.
        self._move_costs: dict[tuple[object, bool], MoveCosts] = {}
        self._edge_costs: dict[tuple[object, bool], _EdgeCosts] = {}
        # Room for both loads of every distinct type, so a pass over the fleet (the match factor) never thrashes.
        kinds = len({physics_key(truck) for truck in mine.truck_types})
        self._times: LRUCache[np.ndarray] = LRUCache(TIMES_CACHE_SIZE + 2 * kinds)
        # Keyed by closures too, so bounded: a long evaluation or a service meets ever new closure states.
        self._routes: LRUCache[tuple[int, list[Route]]] = LRUCache(ROUTE_CACHE_SIZE)
        self._cell_graphs: LRUCache[csr_matrix] = LRUCache(CELL_GRAPH_CACHE_SIZE)
        graph = self.graph
        # Flat indices into the (4, rows, cols) move arrays for every move of every directed edge.
        flat: list[np.ndarray] = []
        starts: list[int] = []
        rows, cols = self.grid.shape
        total = 0
        for edge in range(len(graph.edge_segment) if self.network is None else 0):
            cells = graph.edge_cells(edge)[:-1]
            dirs = graph.edge_directions(edge)
            starts.append(total)
            flat.append(dirs * rows * cols + cells[:, 0] * cols + cells[:, 1])
            total += len(dirs)
        self._move_index = np.concatenate(flat) if flat else np.zeros(0, dtype=np.int64)
        self._edge_starts = np.array(starts, dtype=np.int64)
        segment_of_cell: dict[tuple[int, int], list[int]] = {}
        for seg in graph.segments:
            if self.network is not None:  # a graph mine's segments are closed through their closure key
                segment_of_cell[self.closure_cells(seg.index)[0]] = [seg.index]
                continue
            for r, c in seg.cells:
                segment_of_cell.setdefault((int(r), int(c)), []).append(seg.index)
        self._segments_of_cell = segment_of_cell
        incident: list[list[int]] = [[] for _ in range(graph.n_nodes)]
        for edge, (a, b) in enumerate(zip(graph.edge_from, graph.edge_to, strict=True)):
            incident[int(a)].append(edge)
            incident[int(b)].append(edge)
        self._incident = [np.array(edges, dtype=np.int64) for edges in incident]
        self._out: list[list[tuple[int, int]]] = [[] for _ in range(graph.n_nodes)]
        for edge, (a, b) in enumerate(zip(graph.edge_from.tolist(), graph.edge_to.tolist(), strict=True)):
            self._out[a].append((edge, b))

    # --- costs -----------------------------------------------------------------------------------------
    def closure_cells(self, segment: int) -> list[tuple[int, int]]:
        """The cells whose closure closes a segment: its interior cells on a grid mine (its end nodes stay
        open); on a graph mine one key cell ``(-1 - segment, -1)``, off the placeholder grid, per segment."""
        if self.network is not None:
            return [(-1 - int(segment), -1)]
        return [(int(r), int(c)) for r, c in self.graph.segments[int(segment)].cells[1:-1]]

    def move_costs(self, truck: TruckType, loaded: bool) -> MoveCosts:
        """Per-cell move costs for a truck type and load (cached); grid mines only."""
        key = (physics_key(truck), loaded)
        if key not in self._move_costs:
            self._move_costs[key] = move_costs(self.grid, truck, loaded)
        return self._move_costs[key]

    def edge_costs(self, truck: TruckType, loaded: bool) -> _EdgeCosts:
        """Time, fuel and length of every directed edge for a truck type and load (inf if not drivable)."""
        key = (physics_key(truck), loaded)
        if key not in self._edge_costs and self.network is not None:
            self._edge_costs[key] = self._network_edge_costs(truck, loaded)
        if key not in self._edge_costs:
            moves = self.move_costs(truck, loaded)
            if len(self._edge_starts) == 0:
                empty = np.zeros(0)
                self._edge_costs[key] = _EdgeCosts(empty, empty, empty)
            else:
                sums = [
                    np.add.reduceat(layer.reshape(-1)[self._move_index], self._edge_starts)
                    for layer in (moves.time_s, moves.fuel_l, moves.length_m)
                ]
                self._edge_costs[key] = _EdgeCosts(*sums)
        return self._edge_costs[key]

    def _network_edge_costs(self, truck: TruckType, loaded: bool) -> _EdgeCosts:
        """Edge costs of a graph mine from each segment's own length, grade, terrain and speed limit.

        A truck with constant speeds drives at them (capped by speed limits) and burns its idle rate; else the
        rimpull physics of grid roads gives speed and burn on the segment's mean grade, and a segment steeper
        than the truck's ``max_grade_pct`` is not drivable.
        """
        graph = self.graph
        n_edges = len(graph.edge_segment)
        time_s, fuel_l, length_m = np.full(n_edges, np.inf), np.full(n_edges, np.inf), np.full(n_edges, np.inf)
        constant = truck.constant_speed_kmh(loaded)
        for edge in range(n_edges):
            seg = graph.segments[edge >> 1]
            backward = bool(edge & 1)
            length = seg.directed_length_m(backward)
            if not math.isfinite(length):
                continue
            grade = -seg.grade_pct if backward else seg.grade_pct
            if abs(grade) > truck.max_grade_pct + 1e-9:
                continue
            if constant is not None:
                speed, burn = min(constant, seg.speed_limit_kmh), truck.idle_burn_lph
            else:
                rr = float(ROLLING_RESISTANCE_PCT[seg.terrain])
                speed = min(float(speed_kmh(truck, loaded, grade, rr)), seg.speed_limit_kmh)
                burn = float(fuel_burn_lph(truck, loaded, grade, rr))
            seconds = length / (speed / 3.6)
            time_s[edge], fuel_l[edge], length_m[edge] = seconds, burn * seconds / 3600.0, length
        return _EdgeCosts(time_s, fuel_l, length_m)

    def edge_moves(self, truck: TruckType, loaded: bool, edge: int) -> tuple[list[float], list[float], list[float]]:
        """(seconds, litres, metres) of every move along a directed edge, in travel order: one move per cell on a
        grid mine, one move for the whole edge on a graph mine."""
        if self.network is not None:
            costs = self.edge_costs(truck, loaded)
            return [float(costs.time_s[edge])], [float(costs.fuel_l[edge])], [float(costs.length_m[edge])]
        moves = self.move_costs(truck, loaded)
        cells = self.graph.edge_cells(edge)
        dirs = self.graph.edge_directions(edge)
        index = (dirs, cells[:-1, 0], cells[:-1, 1])
        return moves.time_s[index].tolist(), moves.fuel_l[index].tolist(), moves.length_m[index].tolist()

    def _direct_times(self, weights: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Node-to-node times on the direct edges only (the matrix form): inf where no edge, 0 on the diagonal."""
        n = self.graph.n_nodes
        times = np.full((n, n), np.inf)
        ok = np.flatnonzero(active & np.isfinite(weights))
        np.minimum.at(times, (self.graph.edge_from[ok], self.graph.edge_to[ok]), weights[ok])
        np.fill_diagonal(times, 0.0)
        return times

    def segments_at(self, cell: tuple[int, int]) -> list[int]:
        """Indices of the segments that contain a cell (several for a node cell, one for any other road cell)."""
        return list(self._segments_of_cell.get((int(cell[0]), int(cell[1])), []))

    def closed_edges(self, closed_cells: Iterable[tuple[int, int]]) -> np.ndarray:
        """Boolean mask over directed edges that pass through any of the closed cells."""
        closed = np.zeros(len(self.graph.edge_segment), dtype=bool)
        for cell in closed_cells:
            for seg in self._segments_of_cell.get((int(cell[0]), int(cell[1])), []):
                closed[2 * seg : 2 * seg + 2] = True
        return closed

    # --- shortest paths --------------------------------------------------------------------------------
    def _matrix(self, weights: np.ndarray, active: np.ndarray) -> tuple[csr_matrix, np.ndarray, np.ndarray]:
        """CSR matrix of the active, drivable edges; returns it with the chosen edges and their (from, to) keys.

        Parallel segments between one pair of nodes: the fastest stays in the matrix.
        """
        graph = self.graph
        n = graph.n_nodes
        idx = np.flatnonzero(active & np.isfinite(weights))
        key = graph.edge_from[idx] * n + graph.edge_to[idx]
        order = np.lexsort((weights[idx], key))
        idx, key = idx[order], key[order]
        first = np.ones(len(idx), dtype=bool)
        first[1:] = key[1:] != key[:-1]
        chosen, chosen_key = idx[first], key[first]
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(graph.edge_from[chosen], minlength=n), out=indptr[1:])
        # Zero-cost edges would vanish from a sparse matrix; the floor keeps them as edges.
        data = np.maximum(weights[chosen], 1e-9)
        matrix = csr_matrix((data, graph.edge_to[chosen], indptr), shape=(n, n))
        return matrix, chosen, chosen_key

    def _shortest(
        self, weights: np.ndarray, active: np.ndarray, source: int, target: int
    ) -> tuple[float, list[int]] | None:
        matrix, chosen, chosen_key = self._matrix(weights, active)
        dist, pred = dijkstra(matrix, directed=True, indices=source, return_predecessors=True)
        if not np.isfinite(dist[target]):
            return None
        nodes = [target]
        while nodes[-1] != source:
            nodes.append(int(pred[nodes[-1]]))
        nodes.reverse()
        path = np.asarray(nodes, dtype=np.int64)
        keys = path[:-1] * self.graph.n_nodes + path[1:]
        edges = chosen[np.searchsorted(chosen_key, keys)]
        return float(weights[edges].sum()), [int(e) for e in edges]

    def _shortest_python(
        self, weights: list[float], banned_edges: set[int], banned_nodes: set[int], source: int, target: int
    ) -> tuple[float, list[int]] | None:
        """Dijkstra with a binary heap that stops at the target (Yen's spur searches).

        On these graphs (tens of nodes) it is several times faster than building a CSR matrix for
        ``scipy.sparse.csgraph.dijkstra`` per search; ``benchmarks/routing.py`` measures both.
        """
        dist = {source: 0.0}
        via: dict[int, int] = {}
        heap = [(0.0, source)]
        done: set[int] = set()
        out = self._out
        while heap:
            d, node = heapq.heappop(heap)
            if node in done:
                continue
            if node == target:
                edges = []
                while node != source:
                    edge = via[node]
                    edges.append(edge)
                    node = int(self.graph.edge_from[edge])
                edges.reverse()
                return d, edges
            done.add(node)
            for edge, head in out[node]:
                if head in banned_nodes or edge in banned_edges:
                    continue
                nd = d + weights[edge]
                if nd < dist.get(head, math.inf):
                    dist[head] = nd
                    via[head] = edge
                    heapq.heappush(heap, (nd, head))
        return None

    def travel_times_s(
        self, truck: TruckType, loaded: bool, closed_cells: Iterable[tuple[int, int]] = ()
    ) -> np.ndarray:
        """Shortest travel time between every pair of nodes, seconds (inf if unreachable), (n_nodes, n_nodes).

        Cached per truck physics, load and closed cells (the table is read-only): an all-pairs search of a
        graph at the node limit takes about half a second.
        """
        closed = frozenset((int(r), int(c)) for r, c in closed_cells)
        key = (physics_key(truck), loaded, closed)
        times = self._times.get(key)
        if times is None:
            costs = self.edge_costs(truck, loaded)
            active = ~self.closed_edges(closed)
            if self.direct_only:
                times = self._direct_times(costs.time_s, active)
            else:
                matrix, _, _ = self._matrix(costs.time_s, active)
                times = dijkstra(matrix, directed=True)
            times.setflags(write=False)
            self._times.put(key, times)
        return times

    # --- cell level (grid mode) -------------------------------------------------------------------------
    def cell_times_to(
        self, cell: tuple[int, int], truck: TruckType, loaded: bool, closed_cells: Iterable[tuple[int, int]] = ()
    ) -> np.ndarray:
        """Fastest travel time from every cell to ``cell``, moving cell by cell, (rows, cols) s (inf if none).

        Closed cells cannot be entered (a truck already on one may leave it).

        Raises:
            MineError: on a graph mine (cell-level moves need a grid).
        """
        self.mine.require_grid("mode")
        closed = frozenset((int(r), int(c)) for r, c in closed_cells)
        key = (physics_key(truck), loaded, closed)
        matrix = self._cell_graphs.get(key)
        rows, cols = self.grid.shape
        if matrix is None:
            times = self.move_costs(truck, loaded).time_s  # (4, rows, cols)
            blocked = np.zeros(self.grid.shape, dtype=bool)
            for r, c in closed:
                blocked[r, c] = True
            tails, heads, weights = [], [], []
            index = np.arange(rows * cols).reshape(rows, cols)
            for d, (dr, dc) in enumerate(DIRECTIONS):
                ok = np.isfinite(times[d]) & ~self.grid.neighbour_shift(blocked, d, True).astype(bool)
                rr, cc = np.nonzero(ok)
                tails.append(index[rr, cc])
                heads.append(index[rr + dr, cc + dc])
                weights.append(np.maximum(times[d][rr, cc], 1e-9))
            # Reversed edges: one search from the target gives the time from every cell to it.
            matrix = csr_matrix((np.concatenate(weights), (np.concatenate(heads), np.concatenate(tails))),
                                shape=(rows * cols, rows * cols))
            self._cell_graphs.put(key, matrix)
        target = int(cell[0]) * cols + int(cell[1])
        return dijkstra(matrix, directed=True, indices=target).reshape(rows, cols)

    # --- k alternative routes ----------------------------------------------------------------------------
    def node(self, place: str | int | tuple[int, int]) -> int:
        """Node index of a site symbol, a node index, or a node cell."""
        if isinstance(place, str):
            return self.graph.node_at(self.mine.site(place).cell)
        if isinstance(place, tuple):
            node = self.graph.node_at(place)
            if node < 0:
                raise RouteError(f"cell {place} is not a node of the road graph (a junction, dead end or site)")
            return node
        return int(place)

    def routes(
        self,
        origin: str | int | tuple[int, int],
        destination: str | int | tuple[int, int],
        truck: TruckType,
        loaded: bool,
        k: int = 3,
        closed_cells: Iterable[tuple[int, int]] = (),
    ) -> list[Route]:
        """Up to ``k`` distinct routes from origin to destination, fastest first.

        Args:
            origin: a site symbol, a node index or a node cell.
            destination: likewise.
            truck: the truck type (its grade limit and speeds set costs).
            loaded: whether the truck is loaded.
            k: how many alternatives at most.
            closed_cells: cells that are closed to traffic.

        Returns:
            Routes ordered by travel time; empty if the destination cannot be reached.
        """
        source, target = self.node(origin), self.node(destination)
        closed = frozenset((int(r), int(c)) for r, c in closed_cells)
        key = (source, target, physics_key(truck), loaded, closed)
        cached = self._routes.get(key)
        # A list computed for a larger k starts with the answer for a smaller one (Yen's order is fixed).
        if cached is None or (cached[0] < k and len(cached[1]) == cached[0]):
            cached = (k, self._compute_routes(source, target, truck, loaded, k, closed))
            self._routes.put(key, cached)
        return cached[1][:k]

    def shortest_route(
        self,
        origin: str | int | tuple[int, int],
        destination: str | int | tuple[int, int],
        truck: TruckType,
        loaded: bool,
        closed_cells: Iterable[tuple[int, int]] = (),
    ) -> Route:
        """The fastest route, or RouteError naming the places and truck type if there is none."""
        found = self.routes(origin, destination, truck, loaded, k=1, closed_cells=closed_cells)
        if not found:
            state = "loaded" if loaded else "empty"
            raise RouteError(f"no route from {origin} to {destination} for a {state} {truck.name} truck")
        return found[0]

    def _make_route(self, edges: list[int], truck: TruckType, loaded: bool) -> Route:
        costs = self.edge_costs(truck, loaded)
        moves = self.move_costs(truck, loaded) if self.network is None else None
        graph = self.graph
        if not edges:
            raise ValueError("empty route")
        if self.network is not None:
            nodes = [int(graph.edge_from[e]) for e in edges] + [int(graph.edge_to[edges[-1]])]
            cells = graph.node_cells[nodes]
            return Route(
                edges=tuple(edges), cells=cells, move_time_s=costs.time_s[edges].copy(),
                time_s=float(costs.time_s[edges].sum()), length_m=float(costs.length_m[edges].sum()),
                fuel_l=float(costs.fuel_l[edges].sum()), cell_set=frozenset(map(tuple, cells.tolist())),
            )
        cells = np.concatenate([graph.edge_cells(e)[:-1] for e in edges] + [graph.edge_cells(edges[-1])[-1:]])
        dirs = np.concatenate([graph.edge_directions(e) for e in edges])
        assert moves is not None
        move_time = moves.time_s[dirs, cells[:-1, 0], cells[:-1, 1]]
        return Route(
            edges=tuple(edges),
            cells=cells,
            move_time_s=move_time,
            time_s=float(costs.time_s[edges].sum()),
            length_m=float(costs.length_m[edges].sum()),
            fuel_l=float(costs.fuel_l[edges].sum()),
            cell_set=frozenset(map(tuple, cells.tolist())),
        )

    def _compute_routes(
        self, source: int, target: int, truck: TruckType, loaded: bool, k: int, closed: frozenset
    ) -> list[Route]:
        if source == target:
            return []
        graph = self.graph
        weights = self.edge_costs(truck, loaded).time_s
        base = ~self.closed_edges(closed)
        if self.direct_only:
            direct = np.flatnonzero((graph.edge_from == source) & (graph.edge_to == target) & base
                                    & np.isfinite(weights))
            if not direct.size:
                return []
            return [self._make_route([int(direct[np.argmin(weights[direct])])], truck, loaded)]
        use_python = self.spur_search == "python"
        weight_list = [w if math.isfinite(w) else math.inf for w in weights.tolist()]
        base_banned = {int(e) for e in np.flatnonzero(~base | ~np.isfinite(weights))}
        first = self._shortest(weights, base, source, target)
        if first is None:
            return []
        accepted_paths: list[list[int]] = [first[1]]
        kept = [self._make_route(first[1], truck, loaded)]
        candidates: list[tuple[float, tuple[int, ...]]] = []
        seen = {tuple(first[1])}
        generated = 1
        while len(kept) < k and generated < MAX_CANDIDATES:
            last = accepted_paths[-1]
            last_nodes = [int(graph.edge_from[e]) for e in last] + [target]
            for i in range(len(last)):
                root = last[:i]
                spur_node = last_nodes[i]
                # Yen: forbid the next edge of every path already taken that shares this root, and the root's nodes.
                banned = {path[i] for path in accepted_paths if path[:i] == root and len(path) > i}
                if use_python:
                    spur = self._shortest_python(weight_list, base_banned | banned, set(last_nodes[:i]),
                                                 spur_node, target)
                else:
                    active = base.copy()
                    active[list(banned)] = False
                    for node in last_nodes[:i]:
                        active[self._incident[node]] = False
                    spur = self._shortest(weights, active, spur_node, target)
                if spur is None:
                    continue
                candidate = tuple(root + spur[1])
                if candidate in seen:
                    continue
                seen.add(candidate)
                heapq.heappush(candidates, (float(weights[list(candidate)].sum()), candidate))
            if not candidates:
                break
            _, best_path = heapq.heappop(candidates)
            generated += 1
            accepted_paths.append(list(best_path))
            route = self._make_route(list(best_path), truck, loaded)
            if all(route.shared_fraction(other) <= MAX_SHARED_FRACTION for other in kept):
                kept.append(route)
        return kept
