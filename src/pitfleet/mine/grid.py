"""The mine as a grid of cells: kind (blocked, obstacle, road), terrain, elevation and lane count."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

BLOCKED = 0
"""cell kind: not part of the road network (pit wall, bench, waste ground)"""
OBSTACLE = 1
"""cell kind: impassable cell on a road, placed to force re-routing"""
ROAD = 2
"""cell kind: drivable"""


class Terrain(IntEnum):
    """Surface of a road cell; it sets rolling resistance only (slope comes from elevation)."""

    ROAD = 0
    NORMAL = 1
    HILL = 2
    MUD = 3


NO_TERRAIN = -1
"""terrain value of cells that are not road"""

TERRAIN_NAMES = {t: t.name.lower() for t in Terrain}
TERRAIN_CHARS = {Terrain.ROAD: "r", Terrain.NORMAL: "n", Terrain.HILL: "h", Terrain.MUD: "m"}

ROLLING_RESISTANCE_PCT = np.array([2.0, 3.0, 4.0, 10.0])
"""rolling resistance by terrain (road, normal, hill, mud), % of gross weight; typical haul-road figures"""

DIRECTIONS = ((-1, 0), (0, 1), (1, 0), (0, -1))
"""row/column steps of the moves N, E, S, W, indexed 0..3"""
DIRECTION_NAMES = ("N", "E", "S", "W")


@dataclass(eq=False)
class Grid:
    """Cell layers of a mine; all arrays have shape (rows, cols) and are made read-only on construction.

    Attributes:
        kind: int8 cell kind, one of BLOCKED, OBSTACLE, ROAD.
        terrain: int8 Terrain value on road cells, NO_TERRAIN elsewhere.
        elevation_m: float64 elevation of each cell's centre, metres.
        lanes: int8 lane count of road cells (1 = single lane, 2 = two-way), 0 elsewhere.
        cell_size_m: side of a square cell, metres.
    """

    kind: np.ndarray
    terrain: np.ndarray
    elevation_m: np.ndarray
    lanes: np.ndarray
    cell_size_m: float

    def __post_init__(self) -> None:
        # A Grid is shared by routers and simulators that cache what they derive from it: freeze the layers.
        for layer in (self.kind, self.terrain, self.elevation_m, self.lanes):
            layer.setflags(write=False)
        self.cell_size_m = float(self.cell_size_m)

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the grid."""
        return (int(self.kind.shape[0]), int(self.kind.shape[1]))

    @property
    def road(self) -> np.ndarray:
        """Boolean mask of drivable cells."""
        return self.kind == ROAD

    def inside(self, row: int, col: int) -> bool:
        """Whether (row, col) lies on the grid."""
        rows, cols = self.shape
        return 0 <= row < rows and 0 <= col < cols

    def is_road(self, row: int, col: int) -> bool:
        """Whether (row, col) is on the grid and drivable."""
        return self.inside(row, col) and bool(self.kind[row, col] == ROAD)

    def road_neighbours(self, row: int, col: int) -> list[tuple[int, int]]:
        """Drivable 4-neighbours of a cell, in N, E, S, W order."""
        out = []
        for dr, dc in DIRECTIONS:
            if self.is_road(row + dr, col + dc):
                out.append((row + dr, col + dc))
        return out

    def neighbour_shift(self, layer: np.ndarray, direction: int, fill: float) -> np.ndarray:
        """Value of ``layer`` at each cell's neighbour in ``direction`` (``fill`` beyond the edge)."""
        dr, dc = DIRECTIONS[direction]
        out = np.full(layer.shape, fill, dtype=np.result_type(layer.dtype, np.asarray(fill).dtype))
        rows, cols = layer.shape
        src_r = slice(max(dr, 0), rows + min(dr, 0))
        src_c = slice(max(dc, 0), cols + min(dc, 0))
        dst_r = slice(max(-dr, 0), rows + min(-dr, 0))
        dst_c = slice(max(-dc, 0), cols + min(-dc, 0))
        out[dst_r, dst_c] = layer[src_r, src_c]
        return out

    def grades_pct(self) -> np.ndarray:
        """Grade of the move from each cell to its neighbour, shape (4, rows, cols), % (uphill positive).

        Moves that leave the grid or touch a non-road cell are NaN.
        """
        out = np.full((4, *self.shape), np.nan)
        road = self.road
        for d in range(4):
            neighbour_elev = self.neighbour_shift(self.elevation_m, d, np.nan)
            neighbour_road = self.neighbour_shift(road, d, False).astype(bool)
            grade = (neighbour_elev - self.elevation_m) / self.cell_size_m * 100.0
            out[d] = np.where(road & neighbour_road, grade, np.nan)
        return out

    def rolling_resistance_pct(self) -> np.ndarray:
        """Rolling resistance of each cell from its terrain, % (NaN off-road)."""
        out = np.full(self.shape, np.nan)
        road = self.road
        out[road] = ROLLING_RESISTANCE_PCT[self.terrain[road]]
        return out

    def copy(self) -> Grid:
        """A deep copy."""
        return Grid(
            self.kind.copy(), self.terrain.copy(), self.elevation_m.copy(), self.lanes.copy(), self.cell_size_m
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Grid):
            return NotImplemented
        return (
            self.cell_size_m == other.cell_size_m
            and np.array_equal(self.kind, other.kind)
            and np.array_equal(self.terrain, other.terrain)
            and np.array_equal(self.elevation_m, other.elevation_m)
            and np.array_equal(self.lanes, other.lanes)
        )

    __hash__ = None  # type: ignore[assignment]


def empty_grid(rows: int, cols: int, cell_size_m: float) -> Grid:
    """A grid of blocked cells at elevation 0."""
    return Grid(
        kind=np.full((rows, cols), BLOCKED, dtype=np.int8),
        terrain=np.full((rows, cols), NO_TERRAIN, dtype=np.int8),
        elevation_m=np.zeros((rows, cols)),
        lanes=np.zeros((rows, cols), dtype=np.int8),
        cell_size_m=float(cell_size_m),
    )
