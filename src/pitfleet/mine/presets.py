"""Difficulty presets: ``simple``, ``moderate`` and ``difficult``, each with test sets 1..12.

Every test set is generated deterministically from (difficulty, test set). The 12 sets of one difficulty share
grid size, site counts and fleet size; layout, terrain, obstacles, elevation and truck parameters vary. Learners
train on sets 1-6 and are evaluated on 7-12, so this generator is frozen: ``tests/mine/test_presets.py`` pins a
digest of every preset's mine file, and any change to the output must bump ``GENERATOR_VERSION`` and say so in
the changelog, because it invalidates earlier results.

Difficulty grows by terrain restrictions (more mud, less prepared road), slope restrictions (steeper pit walls
than the largest trucks may drive), truck speed differences (mixed classes, wider parameter spread), obstacles,
single-lane stretches, breakdowns and road closures; ``docs/guide/mines.md`` tabulates the parameters.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from pitfleet.errors import MineError
from pitfleet.mine.grid import BLOCKED, NO_TERRAIN, OBSTACLE, ROAD, Grid, Terrain
from pitfleet.mine.model import Events, Mine
from pitfleet.mine.sites import Depot, DumpPoint, FuelBay, LoadingPoint
from pitfleet.mine.trucks import CATALOGUE, FleetEntry, TruckType
from pitfleet.mine.validate import validate

GENERATOR_VERSION = 1
DIFFICULTIES = ("simple", "moderate", "difficult")
N_TEST_SETS = 12
TRAIN_TEST_SETS = tuple(range(1, 7))
EVAL_TEST_SETS = tuple(range(7, 13))
_MAX_ATTEMPTS = 64


@dataclass(frozen=True)
class PresetSpec:
    """Parameters of one difficulty level (documented in docs/guide/mines.md)."""

    lattice: tuple[int, int]
    """waypoints of the road lattice, (rows, cols)"""
    spacing: int
    """cells between neighbouring waypoints"""
    cell_size_m: float
    """metres per cell"""
    ore_loaders: int
    waste_loaders: int
    dump_kinds: tuple[str, ...]
    fuel_bays: int
    fleet: tuple[tuple[str, int], ...]
    """(catalogue class, count) pairs"""
    loop_probability: float
    """chance that a lattice edge beyond the spanning tree becomes a road (alternative routes)"""
    terrain_weights: tuple[float, float, float]
    """relative frequency of road, normal and mud surface on a corridor (hill follows slope)"""
    max_grade_pct: float
    """steepest road grade in the elevation field"""
    hill_threshold_pct: float
    """road cells steeper than this are hill terrain"""
    bumps: int
    """hills added to the pit bowl"""
    obstacles: int
    single_lane_probability: float
    """chance that a corridor is single-lane"""
    truck_spread: float
    """truck speed and power vary by up to this fraction between test sets"""
    events: Events


SPECS: dict[str, PresetSpec] = {
    "simple": PresetSpec(
        lattice=(5, 7), spacing=4, cell_size_m=50.0, ore_loaders=2, waste_loaders=1,
        dump_kinds=("crusher", "waste_dump"), fuel_bays=1, fleet=(("class_140t", 6),), loop_probability=0.35,
        terrain_weights=(0.85, 0.15, 0.0), max_grade_pct=4.0, hill_threshold_pct=3.7, bumps=0, obstacles=2,
        single_lane_probability=0.0, truck_spread=0.03, events=Events(service_time_cv=0.05),
    ),
    "moderate": PresetSpec(
        lattice=(6, 9), spacing=4, cell_size_m=50.0, ore_loaders=3, waste_loaders=1,
        dump_kinds=("crusher", "stockpile", "waste_dump"), fuel_bays=1,
        fleet=(("class_90t", 6), ("class_140t", 4)), loop_probability=0.3, terrain_weights=(0.35, 0.55, 0.1),
        max_grade_pct=8.0, hill_threshold_pct=5.0, bumps=2, obstacles=6, single_lane_probability=0.1,
        truck_spread=0.08,
        events=Events(truck_mtbf_h=60.0, truck_mttr_h=1.0, shovel_mtbf_h=80.0, shovel_mttr_h=1.0, service_time_cv=0.1),
    ),
    "difficult": PresetSpec(
        lattice=(7, 10), spacing=4, cell_size_m=50.0, ore_loaders=4, waste_loaders=2,
        dump_kinds=("crusher", "stockpile", "waste_dump", "waste_dump"), fuel_bays=2,
        fleet=(("class_90t", 6), ("class_140t", 6), ("class_220t", 4)), loop_probability=0.25,
        terrain_weights=(0.15, 0.5, 0.35), max_grade_pct=13.0, hill_threshold_pct=7.0, bumps=3, obstacles=14,
        single_lane_probability=0.3, truck_spread=0.15,
        events=Events(
            truck_mtbf_h=30.0, truck_mttr_h=1.5, shovel_mtbf_h=40.0, shovel_mttr_h=1.5, closure_rate_per_h=0.25,
            closure_duration_min=30.0, service_time_cv=0.2,
        ),
    ),
}

_LOADER_SYMBOLS = "ABCDEFGH"
_DUMP_SYMBOLS = "PQRST"
_FUEL_SYMBOLS = "UV"
_DEPOT_SYMBOL = "Z"
_DUMP_NAMES = {"crusher": "Primary crusher", "stockpile": "ROM stockpile", "waste_dump": "Waste dump"}


def _connected(road: np.ndarray, cells: list[tuple[int, int]]) -> bool:
    """Whether all ``cells`` lie in one 4-connected component of ``road``."""
    start = cells[0]
    seen = np.zeros(road.shape, dtype=bool)
    seen[start] = True
    queue = deque([start])
    rows, cols = road.shape
    while queue:
        r, c = queue.popleft()
        for dr, dc in ((-1, 0), (0, 1), (1, 0), (0, -1)):
            nr, nc = r + dr, c + dc
            if 0 <= nr < rows and 0 <= nc < cols and road[nr, nc] and not seen[nr, nc]:
                seen[nr, nc] = True
                queue.append((nr, nc))
    return all(seen[cell] for cell in cells)


def _lattice_roads(spec: PresetSpec, rng: np.random.Generator):
    n_rows, n_cols = spec.lattice
    s = spec.spacing
    rows, cols = 2 + (n_rows - 1) * s + 1, 2 + (n_cols - 1) * s + 1
    parent = list(range(n_rows * n_cols))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    edges = [((i, j), (i, j + 1)) for i in range(n_rows) for j in range(n_cols - 1)]
    edges += [((i, j), (i + 1, j)) for i in range(n_rows - 1) for j in range(n_cols)]
    order = rng.permutation(len(edges))
    chosen = []
    for e in order:
        (a, b) = edges[e]
        ra, rb = find(a[0] * n_cols + a[1]), find(b[0] * n_cols + b[1])
        if ra != rb:
            parent[ra] = rb
            chosen.append(edges[e])
        elif rng.random() < spec.loop_probability:
            chosen.append(edges[e])
    kind = np.full((rows, cols), BLOCKED, dtype=np.int8)
    lanes = np.zeros((rows, cols), dtype=np.int8)
    corridor_terrain = np.full((rows, cols), NO_TERRAIN, dtype=np.int8)
    weights = np.array(spec.terrain_weights) / sum(spec.terrain_weights)
    surfaces = (int(Terrain.ROAD), int(Terrain.NORMAL), int(Terrain.MUD))
    for (i0, j0), (i1, j1) in chosen:
        r0, c0, r1, c1 = 1 + i0 * s, 1 + j0 * s, 1 + i1 * s, 1 + j1 * s
        single = rng.random() < spec.single_lane_probability
        surface = surfaces[int(rng.choice(3, p=weights))]
        for k in range(s + 1):
            r, c = r0 + (r1 - r0) * k // s, c0 + (c1 - c0) * k // s
            interior = 0 < k < s
            kind[r, c] = ROAD
            lanes[r, c] = 1 if (single and interior) else 2
            if interior or corridor_terrain[r, c] == NO_TERRAIN:
                corridor_terrain[r, c] = surface
    return kind, lanes, corridor_terrain


def _elevation(spec: PresetSpec, shape: tuple[int, int], rng: np.random.Generator) -> tuple[np.ndarray, tuple]:
    rows, cols = shape
    centre = (rows * rng.uniform(0.35, 0.65), cols * rng.uniform(0.35, 0.65))
    rr, cc = np.mgrid[0:rows, 0:cols].astype(float)
    distance = np.hypot(rr - centre[0], cc - centre[1])
    field = distance / distance.max()  # a cone: the pit floor at the centre, the rim at the far corner
    for _ in range(spec.bumps):
        br, bc = rng.uniform(0, rows), rng.uniform(0, cols)
        sigma = rng.uniform(2.0, 4.0)
        field = field + rng.uniform(0.08, 0.18) * np.exp(-((rr - br) ** 2 + (cc - bc) ** 2) / (2 * sigma**2))
    return field, centre


def _scale_to_grade(field: np.ndarray, road: np.ndarray, cell_size_m: float, max_grade_pct: float) -> np.ndarray:
    steepest = 0.0
    for axis in (0, 1):
        diff = np.abs(np.diff(field, axis=axis))
        both = road[1:, :] & road[:-1, :] if axis == 0 else road[:, 1:] & road[:, :-1]
        if np.any(both):
            steepest = max(steepest, float(diff[both].max()))
    # Keep 0.3% of headroom so rounding elevations to 0.1 m never exceeds the target grade.
    scale = (max_grade_pct - 0.3) / 100.0 * cell_size_m / steepest if steepest > 0 else 0.0
    elevation = field * scale
    # The rim at 0 m, the pit below it; 0.1 m steps keep the file readable. Adding 0.0 turns -0.0 into 0.0.
    return np.round((elevation - elevation.max()) * 10.0) / 10.0 + 0.0


def _pick_sites(
    candidates: list[tuple[int, int]], count: int, taken: list[tuple[int, int]], min_gap: int
) -> list[tuple[int, int]]:
    chosen: list[tuple[int, int]] = []
    for cell in candidates:
        if len(chosen) == count:
            break
        if all(abs(cell[0] - o[0]) + abs(cell[1] - o[1]) >= min_gap for o in taken + chosen):
            chosen.append(cell)
    if len(chosen) < count:
        raise MineError("preset", "not enough room for the sites")
    return chosen


def _trucks(spec: PresetSpec, rng: np.random.Generator) -> tuple[TruckType, ...]:
    out = []
    for class_name, _ in spec.fleet:
        base = CATALOGUE[class_name]
        spread = spec.truck_spread
        out.append(
            base.scaled(
                max_speed_kmh=float(rng.uniform(1 - spread, 1 + spread)),
                power_kw=float(rng.uniform(1 - spread, 1 + spread)),
                payload_t=float(rng.uniform(1 - spread / 3, 1 + spread / 3)),
            )
        )
    rounded = []
    for truck in out:
        rounded.append(
            TruckType(
                **{
                    **vars(truck),
                    "max_speed_kmh": round(truck.max_speed_kmh, 1),
                    "power_kw": round(truck.power_kw, 0),
                    "payload_t": round(truck.payload_t, 1),
                    "retarder_kw": round(1.5 * truck.power_kw, 0),  # the retarder scales with the drive
                }
            )
        )
    return tuple(rounded)


def _generate(difficulty: str, test_set: int, attempt: int) -> Mine:
    spec = SPECS[difficulty]
    seed = np.random.SeedSequence([GENERATOR_VERSION, DIFFICULTIES.index(difficulty), test_set, attempt])
    rng = np.random.default_rng(seed)
    kind, lanes, corridor_terrain = _lattice_roads(spec, rng)
    road = kind == ROAD
    field, _centre = _elevation(spec, kind.shape, rng)
    elevation = _scale_to_grade(field, road, spec.cell_size_m, spec.max_grade_pct)

    road_cells = [(int(r), int(c)) for r, c in np.argwhere(road)]
    by_depth = sorted(road_cells, key=lambda cell: (elevation[cell], rng.random()))
    n_loaders = spec.ore_loaders + spec.waste_loaders
    gap = spec.spacing + 1
    pool = by_depth[: max(len(by_depth) // 2, n_loaders * 4)]
    pool = [pool[i] for i in rng.permutation(len(pool))]
    loader_cells = _pick_sites(pool, n_loaders, [], gap)
    rim = by_depth[::-1][: max(len(by_depth) // 2, len(spec.dump_kinds) * 4)]
    rim = [rim[i] for i in rng.permutation(len(rim))]
    dump_cells = _pick_sites(rim, len(spec.dump_kinds), loader_cells, gap)
    others = [road_cells[i] for i in rng.permutation(len(road_cells))]
    service_cells = _pick_sites(others, spec.fuel_bays + 1, loader_cells + dump_cells, gap)
    site_cells = loader_cells + dump_cells + service_cells

    # Obstacles go on corridor cells away from sites, and only where all the road stays one network (an
    # obstacle forces a detour; it never strands road or sites).
    degree = np.zeros(kind.shape, dtype=int)
    degree[1:, :] += road[:-1, :]
    degree[:-1, :] += road[1:, :]
    degree[:, 1:] += road[:, :-1]
    degree[:, :-1] += road[:, 1:]
    candidates = [
        cell
        for cell in road_cells
        if degree[cell] == 2 and min(abs(cell[0] - s[0]) + abs(cell[1] - s[1]) for s in site_cells) > 1
    ]
    placed = 0
    for i in rng.permutation(len(candidates)):
        if placed == spec.obstacles:
            break
        cell = candidates[int(i)]
        trial = road.copy()
        trial[cell] = False
        if _connected(trial, [(int(r), int(c)) for r, c in np.argwhere(trial)]):
            road = trial
            kind[cell] = OBSTACLE
            lanes[cell] = 0
            placed += 1

    terrain = np.where(road, corridor_terrain, NO_TERRAIN).astype(np.int8)
    grid_probe = Grid(kind.copy(), terrain.copy(), elevation.copy(), lanes.copy(), spec.cell_size_m)
    grades = np.nan_to_num(np.abs(grid_probe.grades_pct()))
    steep = grades.max(axis=0) > spec.hill_threshold_pct
    terrain = np.where(road & steep, int(Terrain.HILL), terrain).astype(np.int8)
    for cell in site_cells:
        terrain[cell] = int(Terrain.ROAD)  # loading and dump areas are prepared surfaces
        lanes[cell] = 2  # and wide enough to turn
    grid = Grid(kind, terrain, elevation, lanes, spec.cell_size_m)

    materials = ["ore"] * spec.ore_loaders + ["waste"] * spec.waste_loaders
    loaders = tuple(
        LoadingPoint(
            symbol=_LOADER_SYMBOLS[i], name=f"{material.capitalize()} shovel {_LOADER_SYMBOLS[i]}", cell=cell,
            material=material, bucket_t=float(rng.choice([30.0, 35.0, 40.0])),
            pass_time_s=float(round(rng.uniform(28.0, 40.0))), bays=1, spot_time_s=float(round(rng.uniform(30, 45))),
        )
        for i, (cell, material) in enumerate(zip(loader_cells, materials, strict=True))
    )
    dumps = tuple(
        DumpPoint(
            symbol=_DUMP_SYMBOLS[i], name=f"{_DUMP_NAMES[kind_name]} {_DUMP_SYMBOLS[i]}", cell=cell, kind=kind_name,
            dump_time_s=float(round(rng.uniform(50.0, 70.0))),
            bays={"crusher": 1, "stockpile": 2, "waste_dump": 3}[kind_name],
            throughput_tph=4000.0 if kind_name == "crusher" else None,
        )
        for i, (cell, kind_name) in enumerate(zip(dump_cells, spec.dump_kinds, strict=True))
    )
    fuel_bays = tuple(
        FuelBay(symbol=_FUEL_SYMBOLS[i], name=f"Fuel bay {_FUEL_SYMBOLS[i]}", cell=cell, bays=1, refuel_rate_lpm=600.0)
        for i, cell in enumerate(service_cells[:-1])
    )
    depot = Depot(symbol=_DEPOT_SYMBOL, name="Depot", cell=service_cells[-1])
    trucks = _trucks(spec, rng)
    fleet = tuple(FleetEntry(truck.name, count) for truck, (_, count) in zip(trucks, spec.fleet, strict=True))
    mine = Mine(
        name=f"{difficulty}-{test_set}",
        grid=grid,
        loaders=loaders,
        dumps=dumps,
        fuel_bays=fuel_bays,
        depot=depot,
        truck_types=trucks,
        fleet=fleet,
        events=spec.events,
        description=f"pitfleet preset {difficulty}, test set {test_set} (generator v{GENERATOR_VERSION})",
    )
    validate(mine)
    return mine


@lru_cache(maxsize=64)
def preset(difficulty: str, test_set: int = 1) -> Mine:
    """The preset mine of a difficulty and test set.

    Args:
        difficulty: ``simple``, ``moderate`` or ``difficult``.
        test_set: 1..12 (sets 1-6 are for training, 7-12 for evaluation).

    Returns:
        A validated Mine; the same arguments always give an equal Mine.

    Raises:
        MineError: for an unknown difficulty or a test set outside 1..12.
    """
    if difficulty not in SPECS:
        raise MineError("mine", f"unknown preset {difficulty!r}", f"use one of {', '.join(DIFFICULTIES)}")
    if isinstance(test_set, bool) or not isinstance(test_set, int) or not 1 <= test_set <= N_TEST_SETS:
        raise MineError("test_set", f"must be 1..{N_TEST_SETS}, got {test_set!r}",
                        f"pick a test set from 1 to {N_TEST_SETS}")
    last_error: MineError | None = None
    for attempt in range(_MAX_ATTEMPTS):
        try:
            return _generate(difficulty, test_set, attempt)
        except MineError as err:  # a layout that fails validation is redrawn, deterministically
            last_error = err
    raise AssertionError(f"preset {difficulty}-{test_set}: no valid layout in {_MAX_ATTEMPTS} attempts: {last_error}")
