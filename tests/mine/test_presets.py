"""Presets: deterministic, valid, frozen; the 12 test sets of a difficulty share sizes and vary in layout."""

import hashlib
import subprocess
import sys

import numpy as np
import pytest

from pitfleet.errors import MineError
from pitfleet.mine import DIFFICULTIES, Router, dumps_mine, load_mine, loads_mine, preset, save_mine
from pitfleet.mine.grid import ROAD, Terrain
from pitfleet.mine.presets import GENERATOR_VERSION

ALL = [(d, t) for d in DIFFICULTIES for t in range(1, 13)]

# The generator is frozen (sets 1-6 train, 7-12 evaluate): a change here invalidates published results.
# If you change the generator on purpose, bump GENERATOR_VERSION and regenerate these digests.
DIGESTS = {
    ("simple", 1): "ae4ec35a328e4ab3",
    ("simple", 2): "6b4db6e9d3effb0e",
    ("simple", 3): "5fda52117f883855",
    ("simple", 4): "c0658daa9e0fa6d1",
    ("simple", 5): "568d0d1b602dc4ef",
    ("simple", 6): "84c4379cd0b43b97",
    ("simple", 7): "f2792d6d5f10c010",
    ("simple", 8): "f0c264b18512af21",
    ("simple", 9): "6aa775cc6adad22c",
    ("simple", 10): "e33f25d1f88e4d48",
    ("simple", 11): "c2d3a42b49d5b44f",
    ("simple", 12): "e90de7907f893abd",
    ("moderate", 1): "8e61f173a7efe98b",
    ("moderate", 2): "6aa7267df3646c1f",
    ("moderate", 3): "dc9f3884830a977e",
    ("moderate", 4): "bf09d8368d8a05e2",
    ("moderate", 5): "7af55de537440f8e",
    ("moderate", 6): "099ea084d7f73ae2",
    ("moderate", 7): "31fa111d6be31fca",
    ("moderate", 8): "6d75adcd1bcf2ce2",
    ("moderate", 9): "0769ee85e58284a3",
    ("moderate", 10): "4721f3aa95646804",
    ("moderate", 11): "f068383b5b740fc4",
    ("moderate", 12): "35368699d3afb9dc",
    ("difficult", 1): "69526503fe09231d",
    ("difficult", 2): "158ae7a1fedccf9a",
    ("difficult", 3): "6dcb286efa9e7a39",
    ("difficult", 4): "9a85354bffe343db",
    ("difficult", 5): "96518fd3d41b297f",
    ("difficult", 6): "10c9cba4a6d3f885",
    ("difficult", 7): "4b9288248ba7ebdf",
    ("difficult", 8): "9971937ba3e62610",
    ("difficult", 9): "980ab09ede2a47c8",
    ("difficult", 10): "4118d34a4b9db460",
    ("difficult", 11): "fc01b873db71faa2",
    ("difficult", 12): "5197378446539397",
}


def test_generator_version_matches_the_pinned_digests():
    assert GENERATOR_VERSION == 1


@pytest.mark.parametrize(("difficulty", "test_set"), ALL, ids=[f"{d}-{t}" for d, t in ALL])
def test_preset_is_frozen_and_round_trips(difficulty, test_set):
    mine = preset(difficulty, test_set)
    text = dumps_mine(mine)
    assert hashlib.sha256(text.encode()).hexdigest()[:16] == DIGESTS[(difficulty, test_set)]
    again = loads_mine(text)  # validates too
    assert again == mine
    assert dumps_mine(again) == text


def test_generation_is_deterministic_without_the_cache():
    assert dumps_mine(preset.__wrapped__("difficult", 5)) == dumps_mine(preset.__wrapped__("difficult", 5))


@pytest.mark.parametrize("difficulty", DIFFICULTIES)
def test_test_sets_share_sizes_but_vary_layout(difficulty):
    mines = [preset(difficulty, t) for t in range(1, 13)]
    first = mines[0]
    for mine in mines:
        assert mine.grid.shape == first.grid.shape
        assert len(mine.loaders) == len(first.loaders)
        assert len(mine.dumps) == len(first.dumps)
        assert len(mine.fuel_bays) == len(first.fuel_bays)
        assert mine.n_trucks == first.n_trucks
    layouts = {mine.grid.kind.tobytes() for mine in mines}
    elevations = {mine.grid.elevation_m.tobytes() for mine in mines}
    trucks = {mine.truck_types for mine in mines}
    assert len(layouts) == 12
    assert len(elevations) == 12
    assert len(trucks) == 12


def _stats(difficulty):
    out = {"mud": 0.0, "obstacles": 0.0, "single": 0.0, "grade": 0.0, "types": 0}
    for t in range(1, 13):
        grid = preset(difficulty, t).grid
        road = grid.kind == ROAD
        out["mud"] += float(np.mean(grid.terrain[road] == int(Terrain.MUD))) / 12
        out["obstacles"] += float(np.sum(grid.kind == 1)) / 12
        out["single"] += float(np.mean(grid.lanes[road] == 1)) / 12
        out["grade"] = max(out["grade"], float(np.nanmax(np.abs(grid.grades_pct()))))
        out["types"] = len(preset(difficulty, t).used_truck_types())
    return out


def test_difficulty_grows_by_terrain_slope_trucks_and_obstacles():
    simple, moderate, difficult = (_stats(d) for d in DIFFICULTIES)
    for key in ("mud", "obstacles", "single", "grade", "types"):
        assert simple[key] <= moderate[key] < difficult[key], key
    assert simple["types"] == 1
    road_share = np.mean([np.mean(preset("simple", t).grid.terrain[preset("simple", t).grid.road] == 0)
                          for t in range(1, 13)])
    assert road_share > 0.6  # simple is mostly prepared road


def test_difficult_grades_exceed_what_the_largest_trucks_may_drive():
    mine = preset("difficult", 1)
    steepest = float(np.nanmax(np.abs(mine.grid.grades_pct())))
    assert any(t.max_grade_pct < steepest for t in mine.used_truck_types())
    assert any(t.max_grade_pct >= steepest for t in mine.used_truck_types())


def test_every_loader_reaches_a_matching_dump_for_every_truck_type():
    for difficulty, test_set in ALL:
        mine = preset(difficulty, test_set)
        router = Router(mine)
        for truck in mine.used_truck_types():
            times = router.travel_times_s(truck, loaded=True)
            for loader in mine.loaders:
                dumps = [router.node(d.symbol) for d in mine.dumps if d.material == loader.material]
                assert np.isfinite(times[router.node(loader.symbol), dumps]).any()


def test_obstacles_never_strand_road():
    from pitfleet.mine.presets import _connected

    for difficulty, test_set in ALL:
        grid = preset(difficulty, test_set).grid
        road = [(int(r), int(c)) for r, c in np.argwhere(grid.road)]
        assert _connected(grid.road, road), (difficulty, test_set)


def test_hill_cells_sit_on_slopes():
    mine = preset("moderate", 1)
    grid = mine.grid
    steepest = np.max(np.abs(np.nan_to_num(grid.grades_pct())), axis=0)
    hill = (grid.kind == ROAD) & (grid.terrain == int(Terrain.HILL))
    assert hill.any()
    assert np.all(steepest[hill] > 5.0)


def test_save_and_load_a_preset_file(tmp_path):
    mine = preset("difficult", 9)
    path = tmp_path / "mine.toml"
    save_mine(mine, path)
    assert load_mine(path) == mine
    assert not list(tmp_path.glob(".*tmp"))  # the atomic write leaves no temporary file


@pytest.mark.parametrize(("difficulty", "test_set"), [("hard", 1), ("simple", 0), ("simple", 13), ("simple", "1")])
def test_bad_preset_arguments(difficulty, test_set):
    with pytest.raises(MineError):
        preset(difficulty, test_set)


def test_rescaled_fleet_keeps_the_mix():
    mine = preset("difficult", 1).with_fleet_size(50)
    counts = {e.truck_type: e.count for e in mine.fleet}
    assert sum(counts.values()) == 50
    assert counts == {"class_90t": 19, "class_140t": 19, "class_220t": 12}
    assert preset("difficult", 1).with_fleet_size(3).n_trucks == 3
    assert len(preset("difficult", 1).with_fleet_size(3).fleet) == 3


def test_importing_pitfleet_mine_does_not_import_torch():
    code = "import sys, pitfleet, pitfleet.mine, pitfleet.cli; pitfleet.mine.preset('moderate', 1); " \
           "sys.exit(1 if 'torch' in sys.modules else 0)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
