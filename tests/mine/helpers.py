"""Tiny hand-made mines for tests."""

from __future__ import annotations

import numpy as np

from pitfleet.mine import CATALOGUE, DumpPoint, FleetEntry, Grid, LoadingPoint, Mine, Terrain
from pitfleet.mine.grid import BLOCKED, NO_TERRAIN, OBSTACLE, ROAD


def grid_from_ascii(art: str, cell_size_m: float = 10.0, elevation: np.ndarray | None = None) -> Grid:
    """Grid from art: '#' blocked, '*' obstacle, '.' road, ':' single lane, letters are road cells."""
    rows = [line.strip() for line in art.strip().splitlines()]
    kind = np.full((len(rows), len(rows[0])), BLOCKED, dtype=np.int8)
    lanes = np.zeros(kind.shape, dtype=np.int8)
    for r, line in enumerate(rows):
        for c, char in enumerate(line):
            if char == "*":
                kind[r, c] = OBSTACLE
            elif char != "#":
                kind[r, c] = ROAD
                lanes[r, c] = 1 if char == ":" else 2
    terrain = np.where(kind == ROAD, int(Terrain.ROAD), NO_TERRAIN).astype(np.int8)
    elev = np.zeros(kind.shape) if elevation is None else elevation
    return Grid(kind, terrain, elev, lanes, cell_size_m)


def find(art: str, char: str) -> tuple[int, int]:
    rows = [line.strip() for line in art.strip().splitlines()]
    for r, line in enumerate(rows):
        if char in line:
            return (r, line.index(char))
    raise KeyError(char)


def toy_mine(art: str, elevation: np.ndarray | None = None, trucks: tuple[str, ...] = ("class_90t",)) -> Mine:
    """Loader 'A' (ore), crusher 'D', and a fleet of one truck of each named class."""
    grid = grid_from_ascii(art, elevation=elevation)
    return Mine(
        name="toy",
        grid=grid,
        loaders=(LoadingPoint("A", "Shovel A", find(art, "A"), "ore", bucket_t=30.0, pass_time_s=30.0),),
        dumps=(DumpPoint("D", "Crusher D", find(art, "D"), "crusher"),),
        truck_types=tuple(CATALOGUE[name] for name in trucks),
        fleet=tuple(FleetEntry(name, 1) for name in trucks),
    )
