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
    ("simple", 1): "08715a19d0cc4720",
    ("simple", 2): "dfd1449f7186c02f",
    ("simple", 3): "81ee9129263a3417",
    ("simple", 4): "b38dac36edf86a3a",
    ("simple", 5): "2ed67e91686cbae7",
    ("simple", 6): "dbd2bfc2f004c93d",
    ("simple", 7): "f40b591198746887",
    ("simple", 8): "120d02953e79e0e9",
    ("simple", 9): "847f234f0fac2935",
    ("simple", 10): "a4752358371eb2b5",
    ("simple", 11): "55e42b1240fe0d73",
    ("simple", 12): "eda517b41630a3c8",
    ("moderate", 1): "1c7d647ef78dc6ee",
    ("moderate", 2): "c667a8d851c1fcc0",
    ("moderate", 3): "9b094049a27d593e",
    ("moderate", 4): "9943d3a7010e08d9",
    ("moderate", 5): "4ff1748f5f9cc2c6",
    ("moderate", 6): "8da0021c49965b0b",
    ("moderate", 7): "66ea71893958221d",
    ("moderate", 8): "f6b138c7fe5edb40",
    ("moderate", 9): "4fcba94ddf855154",
    ("moderate", 10): "1d567c0a5bb881b4",
    ("moderate", 11): "6eae66cac80be5a6",
    ("moderate", 12): "ffec0e7e91c4b0ab",
    ("difficult", 1): "86b994787950aaaa",
    ("difficult", 2): "2de5bb658669936b",
    ("difficult", 3): "2b78c1cb475d474d",
    ("difficult", 4): "f1b98aef31d8783c",
    ("difficult", 5): "ef85014ef179f2b7",
    ("difficult", 6): "e39f01bc6f36b337",
    ("difficult", 7): "8972b4dbfa55c42e",
    ("difficult", 8): "f9c40289da33a0da",
    ("difficult", 9): "7a4743e86ff66b17",
    ("difficult", 10): "d305ee81c83cd5ad",
    ("difficult", 11): "026fca62a142a235",
    ("difficult", 12): "997992aaa7e060ad",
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
