"""Compile a grid into a road graph: nodes at junctions, dead ends and sites; segments between them.

A segment keeps its cells in order, so a truck moving segment by segment always knows its cell. Open areas
(road cells with three or more road neighbours) become clusters of junction nodes joined by one-move segments.
Every segment also carries its length, grade, lanes and terrain directly: a grid mine fills them from its
cells, a graph mine (``compile_network``) from its edges, whose segments are one move between two node cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pitfleet.mine.grid import DIRECTIONS, Grid
from pitfleet.mine.network import RoadNetwork, node_cell


@dataclass(frozen=True)
class Segment:
    """A stretch of road between two nodes.

    Attributes:
        index: position in ``RoadGraph.segments``.
        cells: (n, 2) int array of (row, col) from ``node_a``'s cell to ``node_b``'s cell, both included.
        node_a: node index at the first cell.
        node_b: node index at the last cell.
        directions: (n - 1,) int array, the direction index of each move from node_a towards node_b.
        lanes: 1 if any of its cells is single-lane (traffic one way at a time), else 2.
        length_m: length from node_a to node_b along the road, metres.
        back_length_m: length from node_b to node_a, metres (inf: one-way, a to b only).
        grade_pct: mean grade from node_a to node_b, % uphill positive (rise over run).
        terrain: the surface class of most of its length (a grid mine's cells each keep their own).
        speed_limit_kmh: the most any truck drives on it, km/h (inf: no limit).
    """

    index: int
    cells: np.ndarray
    node_a: int
    node_b: int
    directions: np.ndarray
    lanes: int
    length_m: float = 0.0
    back_length_m: float = 0.0
    grade_pct: float = 0.0
    terrain: int = 1
    speed_limit_kmh: float = float("inf")

    def directed_length_m(self, backward: bool) -> float:
        """Length in one direction, metres (inf where the segment is one-way the other way)."""
        return self.back_length_m if backward else self.length_m


@dataclass(frozen=True)
class RoadGraph:
    """The compiled road network of a grid.

    Attributes:
        node_cells: (n_nodes, 2) int array of node cells.
        node_of_cell: (rows, cols) int array, the node index of node cells, -1 elsewhere.
        segments: every segment once, undirected.
        edge_segment: (n_edges,) segment index of each directed edge; edge 2i runs a->b, 2i+1 runs b->a.
        edge_from: (n_edges,) tail node of each directed edge.
        edge_to: (n_edges,) head node of each directed edge.
    """

    node_cells: np.ndarray
    node_of_cell: np.ndarray
    segments: tuple[Segment, ...]
    edge_segment: np.ndarray
    edge_from: np.ndarray
    edge_to: np.ndarray

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return int(self.node_cells.shape[0])

    def node_at(self, cell: tuple[int, int]) -> int:
        """Node index at a cell, or -1 if the cell is not a node."""
        return int(self.node_of_cell[cell[0], cell[1]])

    def edge_cells(self, edge: int) -> np.ndarray:
        """Cells of a directed edge in travel order."""
        cells = self.segments[int(self.edge_segment[edge])].cells
        return cells if edge % 2 == 0 else cells[::-1]

    def edge_directions(self, edge: int) -> np.ndarray:
        """Direction index of each move of a directed edge, in travel order."""
        dirs = self.segments[int(self.edge_segment[edge])].directions
        return dirs if edge % 2 == 0 else (dirs[::-1] + 2) % 4


def compile_road_graph(grid: Grid, site_cells: list[tuple[int, int]]) -> RoadGraph:
    """Compile the road cells of a grid into a road graph.

    Args:
        grid: the mine grid.
        site_cells: cells that must be nodes (every site).

    Returns:
        The road graph. Loops with no junction get one arbitrary node so they are still traversable.
    """
    road = grid.road
    rows, cols = grid.shape
    degree = np.zeros(grid.shape, dtype=np.int8)
    for d in range(4):
        degree += grid.neighbour_shift(road, d, False).astype(np.int8)
    is_node = road & (degree != 2)
    for r, c in site_cells:
        is_node[r, c] = True

    node_of_cell = np.full(grid.shape, -1, dtype=np.int64)
    segments: list[Segment] = []
    seen_moves: set[tuple[int, int, int]] = set()

    node_list: list[tuple[int, int]] = []  # cell of each node, so no node lookup scans the whole grid

    def add_node(r: int, c: int) -> None:
        node_of_cell[r, c] = len(node_list)
        node_list.append((r, c))

    for r, c in zip(*np.nonzero(is_node), strict=True):
        add_node(int(r), int(c))

    def trace(r0: int, c0: int, d0: int) -> None:
        cells = [(r0, c0)]
        dirs = [d0]
        r, c = r0 + DIRECTIONS[d0][0], c0 + DIRECTIONS[d0][1]
        prev_dir = d0
        while node_of_cell[r, c] < 0:
            cells.append((r, c))
            for d, (dr, dc) in enumerate(DIRECTIONS):
                if d == (prev_dir + 2) % 4:
                    continue
                if grid.is_road(r + dr, c + dc):
                    break
            else:  # pragma: no cover - degree-2 cells always have a way on
                raise AssertionError("dead end inside a segment")
            dirs.append(d)
            prev_dir = d
            r, c = r + DIRECTIONS[d][0], c + DIRECTIONS[d][1]
        cells.append((r, c))
        seen_moves.add((r0, c0, d0))
        seen_moves.add((r, c, (prev_dir + 2) % 4))
        a, b = int(node_of_cell[r0, c0]), int(node_of_cell[r, c])
        if a == b and len(cells) > 2:
            return  # a loop back to the same node never shortens a route
        cell_array = np.array(cells, dtype=np.int64)
        lanes = int(min(2, grid.lanes[cell_array[:, 0], cell_array[:, 1]].min()))
        elevation = grid.elevation_m[cell_array[:, 0], cell_array[:, 1]]
        run = grid.cell_size_m * (len(cells) - 1)
        length = float(np.sum(np.hypot(grid.cell_size_m, np.diff(elevation))))
        terrain = np.bincount(np.maximum(grid.terrain[cell_array[:, 0], cell_array[:, 1]], 0)).argmax()
        segments.append(
            Segment(len(segments), cell_array, a, b, np.array(dirs, dtype=np.int64), max(1, lanes),
                    length_m=length, back_length_m=length,
                    grade_pct=float((elevation[-1] - elevation[0]) / run * 100.0) if run > 0 else 0.0,
                    terrain=int(terrain))
        )

    def trace_all() -> None:
        for n in range(len(node_list)):
            r, c = node_list[n]
            for d, (dr, dc) in enumerate(DIRECTIONS):
                if (r, c, d) in seen_moves or not grid.is_road(r + dr, c + dc):
                    continue
                trace(r, c, d)

    trace_all()
    # Pure loops have no node: give each one a node and trace it.
    covered = np.zeros(grid.shape, dtype=bool)
    for seg in segments:
        covered[seg.cells[:, 0], seg.cells[:, 1]] = True
    covered |= node_of_cell >= 0
    for r, c in zip(*np.nonzero(road & ~covered), strict=True):
        if covered[r, c]:
            continue
        # One node on a loop would only trace the loop back to itself; two nodes split it in two segments.
        add_node(int(r), int(c))
        nr, nc = grid.road_neighbours(int(r), int(c))[0]
        add_node(nr, nc)
        before = len(segments)
        trace_all()
        for seg in segments[before:]:
            covered[seg.cells[:, 0], seg.cells[:, 1]] = True
        covered[r, c] = True

    n_nodes = int(node_of_cell.max()) + 1 if node_of_cell.size else 0
    node_cells = np.zeros((n_nodes, 2), dtype=np.int64)
    for r, c in zip(*np.nonzero(node_of_cell >= 0), strict=True):
        node_cells[node_of_cell[r, c]] = (r, c)
    edge_segment = np.repeat(np.arange(len(segments), dtype=np.int64), 2)
    edge_from = np.array([[s.node_a, s.node_b] for s in segments], dtype=np.int64).reshape(-1)
    edge_to = np.array([[s.node_b, s.node_a] for s in segments], dtype=np.int64).reshape(-1)
    del rows, cols
    return RoadGraph(node_cells, node_of_cell, tuple(segments), edge_segment, edge_from, edge_to)


def compile_network(network: RoadNetwork) -> RoadGraph:
    """The road graph of a graph mine: node ``i`` at placeholder cell ``(i, 0)``, one segment per road.

    In the matrix form the two directed edges between a pair of nodes become one segment with a length each
    way (a pair given one way only is one-way); in the graph form each edge is one segment.
    """
    n = len(network.nodes)
    node_cells = np.array([node_cell(i) for i in range(n)], dtype=np.int64).reshape(n, 2)
    node_of_cell = np.arange(n, dtype=np.int64).reshape(n, 1)
    segments: list[Segment] = []
    inf = float("inf")

    def add(a: int, b: int, forward: float, backward: float, grade: float, lanes: int, terrain: int,
            limit: float) -> None:
        cells = np.array([node_cell(a), node_cell(b)], dtype=np.int64)
        # The direction index of the one move is never read for a graph mine (its costs are per edge).
        segments.append(Segment(len(segments), cells, a, b, np.zeros(1, dtype=np.int64), lanes, forward,
                                backward, grade, terrain, limit))

    if network.direct_only:
        pairs: dict[tuple[int, int], list[float]] = {}
        for edge in network.edges:
            key = (min(edge.a, edge.b), max(edge.a, edge.b))
            lengths = pairs.setdefault(key, [inf, inf])
            lengths[0 if edge.a < edge.b else 1] = edge.length_m
        for (a, b), (forward, backward) in pairs.items():
            add(a, b, forward, backward, 0.0, 2, 1, inf)
    else:
        for edge in network.edges:
            back = inf if edge.one_way else (edge.back_length_m if edge.back_length_m is not None else edge.length_m)
            limit = edge.speed_limit_kmh if edge.speed_limit_kmh is not None else inf
            add(edge.a, edge.b, edge.length_m, back, network.grade_pct(edge), edge.lanes, edge.terrain, limit)
    edge_segment = np.repeat(np.arange(len(segments), dtype=np.int64), 2)
    edge_from = np.array([[s.node_a, s.node_b] for s in segments], dtype=np.int64).reshape(-1)
    edge_to = np.array([[s.node_b, s.node_a] for s in segments], dtype=np.int64).reshape(-1)
    return RoadGraph(node_cells, node_of_cell, tuple(segments), edge_segment, edge_from, edge_to)
