"""The world as data: grid, terrain, sites, trucks; mine files; presets; truck physics; routing.

Nothing here imports torch, the simulator or the environment.
"""

from pitfleet.mine.files import dumps_mine, load_mine, loads_mine, save_mine
from pitfleet.mine.grid import BLOCKED, OBSTACLE, ROAD, Grid, Terrain
from pitfleet.mine.model import Events, Mine
from pitfleet.mine.physics import CO2_KG_PER_L, fuel_burn_lph, move_costs, speed_kmh
from pitfleet.mine.presets import DIFFICULTIES, EVAL_TEST_SETS, N_TEST_SETS, TRAIN_TEST_SETS, preset
from pitfleet.mine.render import ascii_map, render_png
from pitfleet.mine.resolve import resolve_mine
from pitfleet.mine.roadgraph import RoadGraph, Segment, compile_road_graph
from pitfleet.mine.routing import Route, Router
from pitfleet.mine.sites import Depot, DumpPoint, FuelBay, LoadingPoint
from pitfleet.mine.trucks import CATALOGUE, FleetEntry, TruckType, rescale_fleet
from pitfleet.mine.validate import validate

__all__ = [
    "BLOCKED", "CATALOGUE", "CO2_KG_PER_L", "DIFFICULTIES", "EVAL_TEST_SETS", "N_TEST_SETS", "OBSTACLE", "ROAD",
    "TRAIN_TEST_SETS", "Depot", "DumpPoint", "Events", "FleetEntry", "FuelBay", "Grid", "LoadingPoint", "Mine",
    "RoadGraph", "Route", "Router", "Segment", "Terrain", "TruckType", "ascii_map", "compile_road_graph",
    "dumps_mine", "fuel_burn_lph", "load_mine", "loads_mine", "move_costs", "preset", "render_png",
    "rescale_fleet", "resolve_mine", "save_mine", "speed_kmh", "validate",
]
