"""Road-graph mines: nodes and edges given directly instead of drawn on a grid.

Two forms share these classes:

- ``graph``: nodes (sites, junctions) and two-way edges with a length and, where known, grade, lanes, speed
  limit and terrain class; trucks drive them with the same physics as grid roads.
- ``matrix`` (OpenMines style): one *directed* edge per (origin, target) pair with its length, and a constant
  speed per truck type, empty and loaded. Such mines route on the direct edge only (k = 1), so their distances
  need not obey the triangle inequality.

A graph mine's ``Mine.grid`` is a placeholder: one column of road cells, cell ``(i, 0)`` standing for node ``i``,
so that positions (``Truck.cell``, ``Site.cell``) keep one type throughout the engine. Nothing reads it as a map:
``Mine.network`` is set, and grid-only features refuse such a mine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pitfleet.mine.grid import Grid, Terrain

FORMS = ("graph", "matrix")
"""the forms a [graph] section may take"""
TRAFFIC = ("follow", "free")
"""how trucks share a road: ``follow`` (FIFO, no overtaking, a headway; pitfleet's congestion model) or ``free``
(each truck drives at its own speed, as OpenMines' trucks do apart from its random jams)"""


@dataclass(frozen=True)
class GraphNode:
    """A node of a road graph: a site or a junction.

    Attributes:
        name: the node's name (sites refer to it).
        x: layout position, any unit (drawing only); None if unknown.
        y: layout position, any unit (drawing only); None if unknown.
        elevation_m: elevation, metres (edges without a grade take theirs from the elevations of their ends).
    """

    name: str
    x: float | None = None
    y: float | None = None
    elevation_m: float = 0.0


@dataclass(frozen=True)
class GraphEdge:
    """A road between two nodes (indices into ``RoadNetwork.nodes``).

    In the graph form an edge is two-way unless ``one_way``; ``back_length_m`` gives the way back when it is
    longer or shorter. In the matrix form every edge is one-way (origin to target) and only the length is set.

    Attributes:
        a: the node it starts at.
        b: the node it ends at.
        length_m: length from ``a`` to ``b`` along the road, metres.
        back_length_m: length from ``b`` to ``a``, metres (None: the same).
        one_way: only ``a`` to ``b`` may be driven.
        grade_pct: grade from ``a`` to ``b``, % uphill positive (None: from the nodes' elevations).
        lanes: 1 (one direction at a time) or 2.
        speed_limit_kmh: the most any truck drives on it, km/h (None: no limit).
        terrain: surface class (sets rolling resistance).
    """

    a: int
    b: int
    length_m: float
    back_length_m: float | None = None
    one_way: bool = False
    grade_pct: float | None = None
    lanes: int = 2
    speed_limit_kmh: float | None = None
    terrain: int = int(Terrain.NORMAL)


@dataclass(frozen=True)
class RoadNetwork:
    """The road network of a graph mine.

    Attributes:
        form: ``graph`` or ``matrix``.
        nodes: the nodes, in file order.
        edges: the edges, in file order.
        traffic: ``follow`` or ``free`` (see ``TRAFFIC``); None: the form's default, ``follow`` for the graph
            form and ``free`` for the matrix form (its distances are not single roads).
    """

    form: str
    nodes: tuple[GraphNode, ...]
    edges: tuple[GraphEdge, ...]
    traffic: str | None = None

    @property
    def overtaking(self) -> bool:
        """Whether trucks drive their roads at their own speed, passing slower ones (``traffic = "free"``)."""
        return (self.traffic or ("free" if self.form == "matrix" else "follow")) == "free"

    @property
    def direct_only(self) -> bool:
        """Whether trucks route on the direct edge only (the matrix form)."""
        return self.form == "matrix"

    def node_index(self, name: str) -> int:
        """Index of the node called ``name``."""
        for i, node in enumerate(self.nodes):
            if node.name == name:
                return i
        raise KeyError(f"no node {name!r}")

    def grade_pct(self, edge: GraphEdge) -> float:
        """Grade of an edge from ``a`` to ``b``, % (given, else from the elevations of its ends)."""
        if edge.grade_pct is not None:
            return edge.grade_pct
        rise = self.nodes[edge.b].elevation_m - self.nodes[edge.a].elevation_m
        run = math.sqrt(max(edge.length_m**2 - rise**2, 1e-9))
        return rise / run * 100.0


def node_cell(node: int) -> tuple[int, int]:
    """The placeholder cell of node ``node`` of a graph mine."""
    return (int(node), 0)


def placeholder_grid(network: RoadNetwork) -> Grid:
    """The one-column grid of a graph mine: cell ``(i, 0)`` is node ``i`` (see the module docstring)."""
    from pitfleet.mine.grid import ROAD

    n = len(network.nodes)
    return Grid(
        kind=np.full((n, 1), ROAD, dtype=np.int8),
        terrain=np.full((n, 1), int(Terrain.NORMAL), dtype=np.int8),
        elevation_m=np.array([[node.elevation_m] for node in network.nodes], dtype=np.float64).reshape(n, 1),
        lanes=np.full((n, 1), 2, dtype=np.int8),
        cell_size_m=1.0,
    )
