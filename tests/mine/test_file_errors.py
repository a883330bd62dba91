"""Broken mine files: each is one MineError whose field names the culprit and whose message is one line."""

from __future__ import annotations

from collections.abc import Sequence

import pytest

from pitfleet.errors import MineError, PitfleetError
from pitfleet.mine import dumps_mine, load_mine, loads_mine, preset

# A hand-drawn loop: ore shovel A and crusher P, waste shovel W and waste dump Q, fuel bay F, depot D.
# Two truck types: class_90t may drive 15% grades, class_220t only 12%. Every edit below breaks one thing.
TINY = '''\
[mine]
name = "tiny"
description = "a hand-drawn loop for error tests"
cell_size_m = 20.0

[map]
cells = """
#########
#A..F..P#
#.#####.#
#W..D..Q#
#########
"""
terrain = """
---------
-rrrnnnr-
-h-----h-
-rrmmnnr-
---------
"""
elevation_m = """
9 9 9 9 9 9 9 9 9
0 2 2 2 2 2 2 2 0
0 1 0 0 0 0 0 1 0
0 0 0 0 0 0 0 0 0
-1 -1 -1 -1 -1 -1 -1 -1 -1
"""

[[loaders]]
symbol = "A"
name = "Ore shovel A"
material = "ore"
bucket_t = 30.0
pass_time_s = 30.0
bays = 1
spot_time_s = 30.0

[[loaders]]
symbol = "W"
name = "Waste shovel W"
material = "waste"
bucket_t = 25.0
dig_rate_tph = 3000.0

[[dumps]]
symbol = "P"
name = "Crusher P"
kind = "crusher"
throughput_tph = 4000.0

[[dumps]]
symbol = "Q"
name = "Waste dump Q"
kind = "waste_dump"
bays = 2

[[fuel_bays]]
symbol = "F"
refuel_rate_lpm = 600.0

[depot]
symbol = "D"

[[truck_types]]
name = "class_90t"
payload_t = 90.7
empty_mass_t = 72.5
power_kw = 758.0
max_speed_kmh = 67.0
max_grade_pct = 15.0
fuel_tank_l = 1136.0
idle_burn_lph = 18.0

[[truck_types]]
name = "class_220t"
payload_t = 220.0
empty_mass_t = 165.0
power_kw = 1976.0
max_speed_kmh = 60.0
max_grade_pct = 12.0
fuel_tank_l = 4354.0
idle_burn_lph = 35.0

[[fleet]]
truck_type = "class_90t"
count = 3

[[fleet]]
truck_type = "class_220t"
count = 2

[events]
truck_mtbf_h = 100.0
truck_mttr_h = 2.0
closure_rate_per_h = 0.1
closure_duration_min = 20.0
'''

FLEET_TABLES = '[[fleet]]\ntruck_type = "class_90t"\ncount = 3\n\n[[fleet]]\ntruck_type = "class_220t"\ncount = 2\n'
MINE_TABLE = '[mine]\nname = "tiny"\ndescription = "a hand-drawn loop for error tests"\ncell_size_m = 20.0\n'
CELLS = 'cells = """\n#########\n#A..F..P#\n#.#####.#\n#W..D..Q#\n#########\n"""'

Edit = tuple[str, str]


def edit(text: str, edits: Sequence[Edit]) -> str:
    """Apply (old, new) replacements; each ``old`` must occur exactly once so an edit never misses."""
    for old, new in edits:
        assert text.count(old) == 1, f"edit target {old!r} occurs {text.count(old)} times"
        text = text.replace(old, new)
    return text


def assert_one_line_error(err: MineError, field: str, phrase: str) -> None:
    message = str(err)
    assert err.field == field, message
    assert message.startswith(f"{field}: "), message
    assert phrase in message, message
    assert "\n" not in message and "\r" not in message, message
    assert isinstance(err, PitfleetError)


def test_tiny_mine_is_valid():
    mine = loads_mine(TINY)
    assert mine.name == "tiny"
    assert mine.grid.shape == (5, 9)
    assert [s.symbol for s in mine.sites] == ["A", "W", "P", "Q", "F", "D"]
    assert mine.n_trucks == 5


def test_preset_text_is_valid():
    mine = preset("simple", 1)
    assert loads_mine(dumps_mine(mine)) == mine


TINY_CASES = [
    # --- TOML and map layers ---
    pytest.param([('name = "tiny"', 'name = "tiny')], "tiny.toml", "is not valid TOML", id="toml-unterminated-string"),
    pytest.param([("[mine]", 'loaders = 1\n[mine]')], "tiny.toml", "is not valid TOML", id="toml-key-defined-twice"),
    pytest.param([("#A..F..P#", "#A..F.?P#")], "map.cells", "unknown character '?'", id="map-unknown-char"),
    pytest.param([("#.#####.#", "#.##é##.#")], "map.cells", "unknown character 'é'", id="map-non-ascii-char"),
    pytest.param([("#.#####.#", "#.#####.##")], "map.cells", "row 2 has 10 cells but row 0 has 9",
                 id="map-rows-unequal-width"),
    pytest.param([(CELLS, 'cells = ""')], "map.cells", "is empty", id="map-empty"),
    pytest.param([(CELLS, "cells = 5")], "map.cells", "expected a string", id="map-cells-not-a-string"),
    pytest.param([("-h-----h-\n", "")], "map.terrain", "is 4 x 9 cells but map.cells is 5 x 9",
                 id="terrain-missing-row"),
    pytest.param([("-rrmmnnr-", "-rrmmnnr--")], "map.terrain", "row 3 has 10 cells", id="terrain-row-too-wide"),
    pytest.param([("-rrmmnnr-", "-rrmxnnr-")], "map.terrain", "unknown terrain 'x'", id="terrain-unknown-char"),
    pytest.param([("-rrrnnnr-", "-rr-nnnr-")], "map.terrain", "row 1, column 3 is a road cell but has no terrain",
                 id="terrain-dash-on-road"),
    pytest.param([("0 1 0 0 0 0 0 1 0\n", "")], "map.elevation_m", "has 4 rows but map.cells has 5",
                 id="elevation-missing-row"),
    pytest.param([("0 1 0 0 0 0 0 1 0", "0 1 0 0 0 0 0 1")], "map.elevation_m", "row 2 has 8 values",
                 id="elevation-short-row"),
    pytest.param([("0 1 0 0 0 0 0 1 0", "0 1 0 0 zero 0 0 1 0")], "map.elevation_m",
                 "row 2, column 4: 'zero' is not a number", id="elevation-not-a-number"),
    pytest.param([("9 9 9 9 9 9 9 9 9", "9 9 9 9 nan 9 9 9 9")], "map.elevation_m", "is not a finite number",
                 id="elevation-nan"),
    # --- site symbols ---
    pytest.param([('symbol = "A"', 'symbol = "X"')], "loaders[0].symbol", "'X' is not on the map",
                 id="site-symbol-not-on-map"),
    pytest.param([("#W..D..Q#", "#W.KD..Q#")], "map.cells", "symbol 'K' at row 3, column 3 is not declared",
                 id="map-symbol-without-site-table"),
    pytest.param([("#W..D..Q#", "#W.AD..Q#")], "map.cells", "site symbol 'A' appears at row 1, column 1 and again",
                 id="map-symbol-drawn-twice"),
    pytest.param([('symbol = "P"', 'symbol = "A"')], "dumps[0].symbol", "'A' is used by another site",
                 id="site-symbol-used-twice"),
    pytest.param([('symbol = "P"', 'symbol = "PP"')], "dumps[0].symbol", "is not one letter or digit",
                 id="site-symbol-two-chars"),
    pytest.param([("#A..F..P#", "#A#.F..P#"), ("#.#####.#", "#######.#")], "loaders[0]",
                 "has no road next to it", id="site-without-road-neighbour"),
    # --- routes and grades ---
    pytest.param([("#A..F..P#", "#A.#F..P#"), ("#W..D..Q#", "#W.#D..Q#")], "loaders[0]",
                 "no route for a loaded class_90t truck to any ore dump", id="loader-road-cut"),
    pytest.param(
        # P sits on a 13% ramp: class_90t (15%) reaches it, class_220t (12%) cannot.
        [("0 2 2 2 2 2 2 2 0", "0 2 2 2 2 2 2 4.6 0"), ("0 1 0 0 0 0 0 1 0", "0 1 0 0 0 0 0 2 0")],
        "loaders[0]", "no route for a loaded class_220t truck to any ore dump", id="loader-unreachable-for-one-type",
    ),
    pytest.param([('kind = "waste_dump"', 'kind = "stockpile"')], "loaders[1].material",
                 "loads waste but no dump accepts waste", id="loader-material-without-dump"),
    pytest.param([("0 1 0 0 0 0 0 1 0", "0 9 0 0 0 0 0 1 0")], "map.elevation_m",
                 "steeper than any truck in the fleet may drive (15%)", id="grade-too-steep-for-every-truck"),
    # --- capacities and rates ---
    pytest.param([("bays = 1\n", "bays = 0\n")], "loaders[0].bays", "must be at least 1, got 0", id="loader-bays-0"),
    pytest.param([("payload_t = 90.7", "payload_t = -1")], "truck_types[0].payload_t", "must be positive, got -1",
                 id="payload-negative"),
    pytest.param([("bucket_t = 30.0", "bucket_t = 0")], "loaders[0].bucket_t", "must be positive", id="bucket-0"),
    pytest.param([("throughput_tph = 4000.0", "throughput_tph = 0")], "dumps[0].throughput_tph", "must be positive",
                 id="dump-throughput-0"),
    pytest.param([('symbol = "F"', 'symbol = "F"\nbays = 0')], "fuel_bays[0].bays", "must be at least 1",
                 id="fuel-bays-0"),
    pytest.param([("cell_size_m = 20.0", "cell_size_m = 0")], "mine.cell_size_m", "must be positive",
                 id="cell-size-0"),
    pytest.param([("cell_size_m = 20.0", "cell_size_m = inf")], "mine.cell_size_m", "must be a finite number",
                 id="cell-size-inf"),
    pytest.param([("pass_time_s = 30.0", "pass_time_s = 30.0\ndig_rate_tph = 2000.0")], "loaders[0]",
                 "gives both pass_time_s and dig_rate_tph", id="loader-both-pass-time-and-dig-rate"),
    pytest.param([("dig_rate_tph = 3000.0\n", "")], "loaders[1]", "needs pass_time_s or dig_rate_tph",
                 id="loader-neither-pass-time-nor-dig-rate"),
    pytest.param([("idle_burn_lph = 18.0", "idle_burn_lph = 18.0\nefficiency = 1.2")], "truck_types[0].efficiency",
                 "must be at most 1, got 1.2", id="efficiency-above-1"),
    pytest.param([("idle_burn_lph = 18.0", "idle_burn_lph = 18.0\nrefuel_threshold_pct = 100")],
                 "truck_types[0].refuel_threshold_pct", "must be below 100", id="refuel-threshold-100"),
    # --- names, enums and types ---
    pytest.param([('material = "ore"', 'material = "gold"')], "loaders[0].material", "unknown material 'gold'",
                 id="unknown-material"),
    pytest.param([('kind = "crusher"', 'kind = "crusherr"')], "dumps[0].kind", "unknown dump kind 'crusherr'",
                 id="unknown-dump-kind"),
    pytest.param([("payload_t = 90.7", 'payload_t = "ninety"')], "truck_types[0].payload_t",
                 "expected a number, got 'ninety'", id="string-for-number"),
    pytest.param([("bays = 1\n", "bays = true\n")], "loaders[0].bays", "expected an integer, got True",
                 id="bool-for-integer"),
    pytest.param([("count = 3", "count = 2.5")], "fleet[0].count", "expected an integer, got 2.5",
                 id="float-for-integer"),
    pytest.param([('symbol = "P"', "symbol = 5")], "dumps[0].symbol", "expected a string, got 5",
                 id="number-for-string"),
    pytest.param([('name = "class_220t"', 'name = "class_90t"')], "truck_types[1].name", "is defined twice",
                 id="truck-type-defined-twice"),
    pytest.param([("bucket_t = 30.0\n", "")], "loaders[0].bucket_t", "is missing", id="missing-required-field"),
    pytest.param([("spot_time_s = 30.0", "spot_time = 30.0")], "loaders[0].spot_time", "did you mean spot_time_s?",
                 id="unknown-field-typo-optional"),
    pytest.param([("truck_mtbf_h = 100.0", "truck_mtbf = 100.0")], "events.truck_mtbf", "did you mean truck_mtbf_h?",
                 id="unknown-field-typo-events"),
    pytest.param([("[mine]\n", "[mine]\nauthor = 1\n")], "mine.author", "unknown field", id="unknown-field-mine"),
    pytest.param(
        [("payload_t = 90.7", "payload = 90.7")], "truck_types[0].payload", "did you mean payload_t?",
        id="unknown-field-typo-required",
    ),
    pytest.param(
        [("[events]", "[evnts]")], "evnts", "did you mean events?", id="unknown-table-typo-events",
    ),
    # --- fleet ---
    pytest.param([(FLEET_TABLES, ""), ("[mine]", "fleet = []\n[mine]")], "fleet", "add at least one [[fleet]] table",
                 id="fleet-empty-list"),
    pytest.param([("count = 3", "count = 0")], "fleet[0].count", "must be at least 1, got 0", id="fleet-count-0"),
    pytest.param([('truck_type = "class_220t"', 'truck_type = "class_220"')], "fleet[1].truck_type",
                 "unknown truck type 'class_220'; did you mean class_220t?", id="fleet-unknown-type-did-you-mean"),
    pytest.param([('truck_type = "class_90t"', 'truck_type = "zzz"')], "fleet[0].truck_type",
                 "known: class_90t, class_220t", id="fleet-unknown-type-lists-known"),
    pytest.param(
        [(FLEET_TABLES, "")], "fleet", "[[fleet]]", id="fleet-missing",
    ),
    pytest.param(
        [(MINE_TABLE, "")], "mine", "[mine]", id="mine-table-missing",
    ),
    # --- events ---
    pytest.param([("closure_rate_per_h = 0.1", "closure_rate_per_h = -0.1")], "events.closure_rate_per_h",
                 "must be at least 0, got -0.1", id="event-rate-negative"),
    pytest.param([("truck_mttr_h = 2.0", "truck_mttr_h = 0.0")], "events.truck_mttr_h",
                 "must be positive when breakdowns are on", id="event-mttr-0-with-breakdowns"),
    pytest.param([("closure_duration_min = 20.0", "closure_duration_min = 0")], "events.closure_duration_min",
                 "must be positive when closures are on", id="event-closure-duration-0"),
    # --- user text inside messages stays on one line ---
    pytest.param(
        [("#A..F..P#", "#A#.F..P#"), ("#.#####.#", "#######.#"), ('name = "Ore shovel A"', 'name = "Ore\\nshovel A"')],
        "loaders[0]", "has no road next to it", id="site-name-with-newline",
    ),
    pytest.param(
        [('name = "class_90t"', 'name = "big\\ntruck"'), ('truck_type = "class_90t"', 'truck_type = "zzz"')],
        "fleet[0].truck_type", "unknown truck type 'zzz'", id="truck-name-with-newline-in-hint",
    ),
]


@pytest.mark.parametrize(("edits", "field", "phrase"), TINY_CASES)
def test_broken_tiny_mine(edits: list[Edit], field: str, phrase: str):
    text = edit(TINY, edits)
    with pytest.raises(MineError) as info:
        loads_mine(text, source="tiny.toml")
    assert_one_line_error(info.value, field, phrase)


PRESET_CASES = [
    pytest.param([("payload_t = 137.0", "payload_t = 0.0")], "truck_types[0].payload_t", "must be positive",
                 id="preset-payload-0"),
    pytest.param([('truck_type = "class_140t"', 'truck_type = "class_140"')], "fleet[0].truck_type",
                 "did you mean class_140t?", id="preset-fleet-type-typo"),
    pytest.param([("service_time_cv = 0.05", "service_time_cv = -0.05")], "events.service_time_cv",
                 "must be at least 0", id="preset-negative-cv"),
    pytest.param("erase-depot", "depot.symbol", "'Z' is not on the map", id="preset-depot-erased-from-map"),
    pytest.param([("bays = 3", "bays = -3")], "dumps[1].bays", "must be at least 1, got -3", id="preset-dump-bays"),
]


@pytest.mark.parametrize(("edits", "field", "phrase"), PRESET_CASES)
def test_broken_preset_text(edits: list[Edit], field: str, phrase: str):
    mine = preset("simple", 1)
    if edits == "erase-depot":  # the depot's map row, whatever the frozen layout puts there
        row = dumps_mine(mine).split('cells = """\n')[1].splitlines()[mine.depot.cell[0]]
        edits = [(row, row.replace("Z", "."))]
    text = edit(dumps_mine(mine), edits)
    with pytest.raises(MineError) as info:
        loads_mine(text)
    assert_one_line_error(info.value, field, phrase)


def test_toml_error_names_the_source_and_line():
    with pytest.raises(MineError) as info:
        loads_mine(edit(TINY, [('name = "tiny"', 'name = "tiny')]), source="pit.toml")
    assert_one_line_error(info.value, "pit.toml", "line 2")


def test_load_mine_missing_file(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(MineError) as info:
        load_mine(path)
    assert_one_line_error(info.value, str(path), "no such file")


def test_load_mine_folder(tmp_path):
    with pytest.raises(MineError) as info:
        load_mine(tmp_path)
    assert_one_line_error(info.value, str(tmp_path), "cannot be read")


def test_load_mine_not_utf8(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(TINY.replace("hand-drawn", "dessin\xe9").encode("latin-1"))
    with pytest.raises(MineError) as info:
        load_mine(path)
    assert_one_line_error(info.value, str(path), "cannot be read")


def test_load_mine_broken_file_uses_file_name(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text(edit(TINY, [("count = 3", "count = 0")]), encoding="utf-8")
    with pytest.raises(MineError) as info:
        load_mine(path)
    assert_one_line_error(info.value, "fleet[0].count", "must be at least 1")


def test_load_mine_reads_valid_file(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    assert load_mine(path) == loads_mine(TINY)


def test_examples_validate():
    from pathlib import Path

    from pitfleet.mine import load_mine

    root = Path(__file__).resolve().parents[2] / "examples"
    files = sorted(root.glob("*.toml"))
    assert len(files) >= 2
    for path in files:
        mine = load_mine(path)
        assert loads_mine(dumps_mine(mine)) == mine
    big = load_mine(root / "mid-size-pit.toml")
    assert big.n_trucks >= 30 and len(big.loaders) >= 4
    assert sum(d.material == "ore" for d in big.dumps) >= 2


def test_unreachable_depot_is_rejected():
    # Obstacles on both sides leave the depot on a two-cell island of road.
    text = TINY.replace("#W..D..Q#", "#W*D.*.Q#")
    with pytest.raises(MineError) as info:
        loads_mine(text)
    assert_one_line_error(info.value, "depot", "has no route to any loader")


def test_misspelt_site_table_is_named_before_the_map_check():
    text = dumps_mine(preset("simple", 1)).replace("[depot]", "[depo]")
    with pytest.raises(MineError) as info:
        loads_mine(text)
    assert_one_line_error(info.value, "depo", "unknown field")
    assert "did you mean depot?" in str(info.value)


def test_dig_rate_loader_needs_no_bucket():
    text = dumps_mine(preset("simple", 1))
    start = text.index("[[loaders]]")
    block_end = text.index("\n\n", start)
    block = text[start:block_end]
    lines = [line for line in block.splitlines() if not line.startswith(("bucket_t", "pass_time_s"))]
    mine = loads_mine(text[:start] + "\n".join([*lines, "dig_rate_tph = 2000.0"]) + text[block_end:])
    assert mine.loaders[0].bucket_t is None
    assert mine.loaders[0].load_time_s(180.0) == pytest.approx(324.0)
