"""Limits and plausible ranges: oversized inputs are refused before any work, realistic mines are admitted."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pitfleet.errors import MineError
from pitfleet.mine import CATALOGUE, DumpPoint, FleetEntry, LoadingPoint, Mine, loads_mine, preset, validate
from pitfleet.mine.limits import (
    MAX_FILE_BYTES,
    MAX_GRID_CELLS,
    MAX_RENDER_PIXELS,
    MAX_RENDER_SIDE_PX,
    MAX_TRUCKS,
    RANGES,
)
from pitfleet.mine.presets import DIFFICULTIES
from pitfleet.mine.render import DPI, figure_size

from .helpers import grid_from_ascii
from .test_file_errors import TINY


def _with_map(rows: int, cols: int) -> str:
    """TINY with its map replaced by a blocked map of rows x cols (and no terrain or elevation layer)."""
    head, rest = TINY.split("[map]")
    cells = "\n".join(["#" * cols] * rows)
    return head + '[map]\ncells = """\n' + cells + '\n"""\n\n[[loaders]]' + rest.split("[[loaders]]", 1)[1]


def test_a_huge_declared_map_is_refused_from_its_size():
    # 2,000 x 2,000 cells (4 MB of text): refused from the raw text, before the TOML is parsed or any array built.
    with pytest.raises(MineError) as info:
        loads_mine(_with_map(2000, 2000))
    assert info.value.field == "map.cells"
    assert "has 2,000 x 2,000 = 4,000,000 cells, more than the limit of 500,000" in str(info.value)


def test_a_map_just_over_the_cell_limit_is_refused():
    with pytest.raises(MineError) as info:
        loads_mine(_with_map(MAX_GRID_CELLS // 500 + 1, 500))
    assert info.value.field == "map.cells"
    assert "more than the limit of 500,000" in str(info.value)


def test_a_file_over_the_size_limit_is_refused_unread(tmp_path):
    path = tmp_path / "huge.toml"
    with path.open("wb") as out:  # a sparse file: nothing of it is written or read
        out.write(b"[mine]\n")
        out.truncate(100_000_000)
    with pytest.raises(MineError) as info:
        from pitfleet.mine import load_mine

        load_mine(path)
    assert f"is 100,000,000 bytes, more than the limit of {MAX_FILE_BYTES:,}" in str(info.value)


def test_a_text_over_the_size_limit_is_refused():
    with pytest.raises(MineError, match="characters, more than the limit"):
        loads_mine("#" * (MAX_FILE_BYTES + 1))


def test_a_byte_order_mark_is_ignored():
    assert loads_mine("\ufeff" + TINY) == loads_mine(TINY)


def test_ranges_are_checked_for_mines_built_in_code():
    mine = loads_mine(TINY)
    tank = replace(mine.truck_types[0], fuel_tank_l=1e-6)
    with pytest.raises(MineError) as info:
        validate(replace(mine, truck_types=(tank, *mine.truck_types[1:])))
    assert str(info.value) == ("truck_types[0].fuel_tank_l: must be between 50 and 10000 L, got 1e-06; "
                               "give the tank size in litres")
    with pytest.raises(MineError, match=f"fleet: has {MAX_TRUCKS + 2} trucks in all"):
        validate(replace(mine, fleet=(FleetEntry("class_90t", MAX_TRUCKS), *mine.fleet[1:])))


def test_every_preset_lies_in_the_ranges():
    for difficulty in DIFFICULTIES:
        for test_set in (1, 6, 12):
            validate(preset(difficulty, test_set))


def test_openmines_like_mines_validate():
    # OpenMines' North Pit: 0.5 t buckets on 1-minute cycles, 10 km/h trucks, a 34.5 km haul; its ridge quarry
    # has 2-6 t buckets on 1-2 minute cycles. A straight road of 690 cells of 50 m is the long haul.
    length = 692
    art = "#" * length + "\n#A" + "." * (length - 4) + "D#\n" + "#" * length
    slow = replace(CATALOGUE["class_90t"], name="electric_card", payload_t=120.0, max_speed_kmh=10.0)
    small = replace(CATALOGUE["class_90t"], name="fuel_card", payload_t=30.0, empty_mass_t=25.0, power_kw=250.0,
                    max_speed_kmh=25.0, fuel_tank_l=400.0)
    mine = Mine(
        name="north pit", grid=grid_from_ascii(art, cell_size_m=50.0),
        loaders=(LoadingPoint("A", "LoadSite-1 Shovel-1", (1, 1), "ore", bucket_t=0.5, pass_time_s=60.0, bays=2),),
        dumps=(DumpPoint("D", "Dump Site 1", (1, length - 2), "crusher", dump_time_s=60.0, bays=2),),
        truck_types=(slow, small), fleet=(FleetEntry("electric_card", 1), FleetEntry("fuel_card", 1)),
    )
    validate(mine)
    assert (length - 3) * 50.0 == pytest.approx(34_450.0)
    ridge = replace(mine, loaders=(replace(mine.loaders[0], bucket_t=6.0, pass_time_s=120.0),))
    validate(ridge)
    for key, value in {"loaders.bucket_t": 0.5, "loaders.pass_time_s": 180.0, "truck_types.max_speed_kmh": 5.0,
                       "dumps.dump_time_s": 60.0, "events.closure_duration_min": 40.0,
                       "events.closure_rate_per_h": 0.6}.items():
        assert RANGES[key].holds(value), key


def test_figure_size_keeps_small_maps_and_caps_large_ones():
    assert figure_size(19, 27) == pytest.approx((27 * 0.28, 19 * 0.28 + 1.2))
    for rows, cols in ((707, 707), (4000, 125), (125, 4000), (1, 4000), (4000, 1), (500, 1000)):
        width, height = figure_size(rows, cols)
        assert width * height * DPI**2 <= MAX_RENDER_PIXELS * 1.0001, (rows, cols)
        assert max(width, height) * DPI <= MAX_RENDER_SIDE_PX + 1, (rows, cols)


def test_a_tall_mine_renders_within_the_pixel_limit(tmp_path):
    from matplotlib.image import imread

    from pitfleet.mine import render_png

    rows = 450  # 450 cells of 0.28 in at 110 dpi would be 13,860 px tall
    art = "\n".join(["#.#"] * rows).replace("#.#", "#A#", 1)[: -3] + "#D#"
    grid = grid_from_ascii(art, cell_size_m=10.0)
    mine = Mine(
        name="tall", grid=grid,
        loaders=(LoadingPoint("A", "A", (0, 1), "ore", bucket_t=30.0, pass_time_s=30.0),),
        dumps=(DumpPoint("D", "D", (rows - 1, 1), "crusher"),),
        truck_types=(CATALOGUE["class_90t"],), fleet=(FleetEntry("class_90t", 1),),
    )
    image = imread(render_png(mine, tmp_path / "tall.png"))
    assert image.shape[0] <= MAX_RENDER_SIDE_PX
    assert image.shape[0] * image.shape[1] <= MAX_RENDER_PIXELS
    assert np.ptp(image) > 0


def test_the_manual_lists_every_range_as_the_errors_say_it():
    from pathlib import Path

    manual = (Path(__file__).resolve().parents[2] / "docs" / "guide" / "limits.md").read_text(encoding="utf-8")
    for key, limit in RANGES.items():
        assert f"| `{key}` | {limit.text()} | {limit.why} |" in manual, key
    for value in ("16 MiB", "4,000 each", "500,000", "2,000", "| 50 |", "0.01 to 168", "1 to 3,600 s",
                  "10,000,000", "20,000,000", "12,000 px"):
        assert value in manual, value


@pytest.mark.parametrize(("text", "shown"), [("1000.0001", "1000.0001"), ("0.99999999", "0.99999999"),
                                             ("1e300", "1e+300"), ("1000.5", "1000.5"), ("1001", "1001")])
def test_a_value_just_past_a_bound_is_printed_as_given(text, shown):
    """``cell_size_m = 1000.0001`` must not read 'must be between 1 and 1000 m, got 1000'."""
    mine_text = TINY.replace("cell_size_m = 20.0", f"cell_size_m = {text}", 1)
    assert mine_text != TINY
    with pytest.raises(MineError, match=r"between 1 and 1000 m, got (\S+);") as info:
        loads_mine(mine_text)
    assert f"got {shown};" in str(info.value)


def test_validate_prints_values_as_given():
    mine = preset("simple", 1)
    bad = replace(mine, truck_types=[replace(mine.truck_types[0], fuel_tank_l=10000.000001)])
    with pytest.raises(MineError, match=r"got 10000\.000001;"):
        validate(bad)
