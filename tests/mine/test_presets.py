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
    ("simple", 1): "4e397a7e6c3593b1",
    ("simple", 2): "3251ff87606d5683",
    ("simple", 3): "f84d2cb63255dc4b",
    ("simple", 4): "b1f5cf95aacdcab2",
    ("simple", 5): "54f23f632a6df1f8",
    ("simple", 6): "5f1dbd71d53c0a16",
    ("simple", 7): "c3dd3853c9865346",
    ("simple", 8): "c69aa80c7d09ff5a",
    ("simple", 9): "6be2c79f0ab675b8",
    ("simple", 10): "0c8e2249ea74aa3d",
    ("simple", 11): "6539a12d6692c0b2",
    ("simple", 12): "1502662a76255cfe",
    ("moderate", 1): "3ae0645a33183dd9",
    ("moderate", 2): "9b491f4f55e6a638",
    ("moderate", 3): "0d17184ea03c2670",
    ("moderate", 4): "d28d9b96624caf05",
    ("moderate", 5): "e325f2707ad65414",
    ("moderate", 6): "285149ee8aeaf4d4",
    ("moderate", 7): "520cfe08e6e0d731",
    ("moderate", 8): "f72e923180f474c4",
    ("moderate", 9): "bf3b7d5ed400cbcd",
    ("moderate", 10): "6d3f26965e925ed1",
    ("moderate", 11): "ddd905cfc7e1a020",
    ("moderate", 12): "2e2f34d5da44d31f",
    ("difficult", 1): "363111e10302039e",
    ("difficult", 2): "10df435908442df7",
    ("difficult", 3): "9f03621e20b0085a",
    ("difficult", 4): "6605fafd4fa79745",
    ("difficult", 5): "ac0ddd2dc38669a2",
    ("difficult", 6): "3f3cc909e6f4edc2",
    ("difficult", 7): "2a23117bb9a56b3f",
    ("difficult", 8): "f7695f78473bd353",
    ("difficult", 9): "87f7231a4e9e666d",
    ("difficult", 10): "a208e02af9691a76",
    ("difficult", 11): "485d89865125d3f6",
    ("difficult", 12): "7664cf7bc528ea0b",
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
