"""Presets: deterministic, valid, frozen; the 12 test sets of a difficulty share sizes and vary in layout."""

import hashlib
import subprocess
import sys

import numpy as np
import pytest

from pitfleet.errors import MineError
from pitfleet.mine import DIFFICULTIES, Router, dumps_mine, load_mine, loads_mine, preset, save_mine
from pitfleet.mine.files import _HEADER as FILE_HEADER
from pitfleet.mine.grid import ROAD, Terrain
from pitfleet.mine.presets import GENERATOR_VERSION

ALL = [(d, t) for d in DIFFICULTIES for t in range(1, 13)]

# The generator is frozen (sets 1-6 train, 7-12 evaluate): a change here invalidates published results.
# If you change the generator on purpose, bump GENERATOR_VERSION and regenerate these digests (sha256 of the
# dumped file after its comment header).
DIGESTS = {
    ("simple", 1): "1dbafddd655b2f3f",
    ("simple", 2): "e39f2c8b29a251db",
    ("simple", 3): "37e6d9cee0932f0f",
    ("simple", 4): "35c110993bad3d7d",
    ("simple", 5): "10b67de070c180d1",
    ("simple", 6): "bec0c3f308c6fa50",
    ("simple", 7): "0eb64f43b7e9f3d0",
    ("simple", 8): "df52985ba371552f",
    ("simple", 9): "a6f8d478500bf18f",
    ("simple", 10): "3f874f163ba14a35",
    ("simple", 11): "b19aa0d6186c5448",
    ("simple", 12): "75588e383c7537f8",
    ("moderate", 1): "f6e694ca8e34c01e",
    ("moderate", 2): "f30ba18659ad0167",
    ("moderate", 3): "630a1a0d40279816",
    ("moderate", 4): "845edf0506125b54",
    ("moderate", 5): "69a45ee4151e76ff",
    ("moderate", 6): "4cdeffbb808697dd",
    ("moderate", 7): "024d0f0fe5d7cf7f",
    ("moderate", 8): "3dea765513372506",
    ("moderate", 9): "f5eff51eca69c431",
    ("moderate", 10): "bb3bfb8387899103",
    ("moderate", 11): "cf48a0b5953c14bc",
    ("moderate", 12): "e91520f1d2c53c56",
    ("difficult", 1): "3239871476f744a1",
    ("difficult", 2): "5f1dfff66fd7e4f1",
    ("difficult", 3): "b4219fcf1f45854a",
    ("difficult", 4): "e2cc79a791df88cd",
    ("difficult", 5): "f3e2a083c793976d",
    ("difficult", 6): "476682c26aaf3f31",
    ("difficult", 7): "500bbc6d54c46b79",
    ("difficult", 8): "cfc3b1d426255fd0",
    ("difficult", 9): "26e3e100602b0bfd",
    ("difficult", 10): "ff184c233d4260ec",
    ("difficult", 11): "05789c35ad2c1fc7",
    ("difficult", 12): "d528a2da6a12ee24",
}


def test_generator_version_matches_the_pinned_digests():
    assert GENERATOR_VERSION == 1


@pytest.mark.parametrize(("difficulty", "test_set"), ALL, ids=[f"{d}-{t}" for d, t in ALL])
def test_preset_is_frozen_and_round_trips(difficulty, test_set):
    mine = preset(difficulty, test_set)
    text = dumps_mine(mine)
    # the digest covers the mine, not the file's comment header (which names the format's manual page)
    assert text.startswith(FILE_HEADER)
    assert hashlib.sha256(text[len(FILE_HEADER):].encode()).hexdigest()[:16] == DIGESTS[(difficulty, test_set)]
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
