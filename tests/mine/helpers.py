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


def lattice_mine(roads: int, truck_types: int = 1, trucks: int = 6, distinct_physics: bool = False) -> Mine:
    """The routing worst case: a lattice of ``roads`` x ``roads`` one-cell-wide roads, every crossing a junction.

    The map is ``2 * roads + 1`` cells square (``roads = 44`` is 89 x 89 with 1,936 road nodes, just under the
    node limit); loader ``A`` sits in one corner and dumps ``P`` and ``Q`` in the others. ``truck_types`` copies
    of class_90t (renamed; with ``distinct_physics`` each a little heavier) share ``trucks`` trucks.
    """
    from dataclasses import replace

    side = 2 * roads + 1
    kind = np.full((side, side), BLOCKED, dtype=np.int8)
    kind[1:-1:2, 1:-1] = ROAD
    kind[1:-1, 1:-1:2] = ROAD
    lanes = np.where(kind == ROAD, 1, 0).astype(np.int8)
    far = side - 2
    for cell in ((1, 1), (far, far), (1, far)):
        lanes[cell] = 2  # sites sit on two-lane cells
    terrain = np.where(kind == ROAD, int(Terrain.ROAD), NO_TERRAIN).astype(np.int8)
    grid = Grid(kind, terrain, np.zeros(kind.shape), lanes, 10.0)
    base = CATALOGUE["class_90t"]
    types = tuple(replace(base, name=f"type_{i}", empty_mass_t=base.empty_mass_t + (i if distinct_physics else 0))
                  for i in range(truck_types))
    counts = [trucks // truck_types + (1 if i < trucks % truck_types else 0) for i in range(truck_types)]
    return Mine(
        name=f"lattice {roads}x{roads}",
        grid=grid,
        loaders=(LoadingPoint("A", "Shovel A", (1, 1), "ore", bucket_t=30.0, pass_time_s=30.0),),
        dumps=(DumpPoint("P", "Crusher P", (far, far), "crusher"), DumpPoint("Q", "Dump Q", (1, far), "waste_dump")),
        truck_types=types,
        fleet=tuple(FleetEntry(t.name, n) for t, n in zip(types, counts, strict=True) if n),
    )
