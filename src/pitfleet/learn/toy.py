"""A two-shovel toy mine where coordination matters: trucks choosing the same shovel queue for it."""

from __future__ import annotations

import numpy as np

from pitfleet.learn.config import LearnConfig
from pitfleet.mine import CATALOGUE, DumpPoint, FleetEntry, Grid, LoadingPoint, Mine, Terrain
from pitfleet.mine.grid import NO_TERRAIN, ROAD

_ROW = "#A.....D.....B#"


def coordination_mine(trucks: int = 2) -> Mine:
    """Shovels A and B equidistant (6 cells of 25 m) from crusher D on one straight road, one bay each and
    slow loading (30 s spot + 3 passes of 50 s) against a haul of about 20 s; ``trucks`` 90 t trucks.
    Two trucks sent to one shovel make one of them wait a whole load: they must split."""
    cols = len(_ROW)
    kind = np.zeros((3, cols), dtype=np.int8)
    kind[1, 1:-1] = ROAD
    lanes = np.where(kind == ROAD, 2, 0).astype(np.int8)
    terrain = np.where(kind == ROAD, int(Terrain.ROAD), NO_TERRAIN).astype(np.int8)
    grid = Grid(kind, terrain, np.zeros(kind.shape), lanes, 25.0)
    truck = CATALOGUE["class_90t"]
    loaders = tuple(LoadingPoint(s, f"Shovel {s}", (1, _ROW.index(s)), "ore", bucket_t=31.0, pass_time_s=50.0,
                                 spot_time_s=30.0) for s in "AB")
    return Mine(name="coordination toy", grid=grid, loaders=loaders,
                dumps=(DumpPoint("D", "Crusher D", (1, _ROW.index("D")), "crusher", dump_time_s=30.0, bays=2),),
                truck_types=(truck,), fleet=(FleetEntry(truck.name, trucks),))


def coordination_config(algo: str, seed: int = 0, steps: int = 30_000) -> LearnConfig:
    """The training settings of the coordination experiment (``scripts/coordination.py``, the sanity test).

    Agent ids are on: the trucks start side by side and see the same thing, so only an id tells them apart at
    the first decision. Short (30-minute) episodes, small networks, evaluation on 1-hour shifts.
    """
    return LearnConfig(algo=algo, seed=seed, steps=steps, hours=0.5, n_envs=8, eval_every=2000,
                       eval_seeds=(0, 1, 2, 3, 4), eval_hours=1.0, eps_anneal_steps=max(1, steps // 2), hidden=32,
                       batch_size=16, updates_per_round=4, buffer_mb=32, agent_id=True)
