"""``pitfleet mine import-openmines``, ``mine export`` of files and ``--format openmines``, and the commands that
run graph mines (``simulate``, ``evaluate``), end to end through ``main``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from pitfleet.cli import main
from pitfleet.mine import load_mine

DATA = Path(__file__).resolve().parent / "data"


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for name in ("north_pit_mine_short.json", "ridge_quarry.json"):
        shutil.copy(DATA / "openmines" / name, tmp_path / name)
    shutil.copy(DATA / "graph_mine.toml", tmp_path / "graph.toml")
    return tmp_path


def test_import_openmines_writes_a_mine_and_prints_what_it_approximated(workdir, capsys):
    code, out, err = run(["mine", "import-openmines", "ridge_quarry.json", "-o", "ridge.toml"], capsys)
    assert (code, err) == (0, "")
    assert "approximated: fuel: OpenMines has no fuel model" in out
    assert "approximated: roads: d2l_road_matrix is read [load][dump]" in out
    assert "wrote ridge.toml: 3 load sites, 2 dump sites, 24 trucks, 8 h shift" in out
    mine = load_mine(workdir / "ridge.toml")
    assert mine.network.form == "matrix" and mine.shift_hours == 8.0
    code, _, err = run(["mine", "import-openmines", "ridge_quarry.json", "-o", "ridge.toml"], capsys)
    assert code == 2 and "already exists" in err and "--force" in err


def test_import_openmines_errors_are_one_line(workdir, capsys):
    config = json.loads((workdir / "ridge_quarry.json").read_text(encoding="utf-8"))
    config["charging_site"]["trucks"][1]["capacity"] = 0
    (workdir / "bad.json").write_text(json.dumps(config), encoding="utf-8")
    code, _, err = run(["mine", "import-openmines", "bad.json", "-o", "bad.toml"], capsys)
    assert code == 2
    assert err.strip().count("\n") == 0 and "charging_site.trucks[1].capacity: must be positive" in err
    assert not (workdir / "bad.toml").exists()


def test_export_takes_mine_files_and_writes_openmines_configs(workdir, capsys):
    assert run(["mine", "export", "graph.toml", "-o", "copy.toml"], capsys)[0] == 0
    assert load_mine(workdir / "copy.toml") == load_mine(workdir / "graph.toml")
    code, out, err = run(["mine", "export", "simple", "--format", "openmines", "-o", "simple.json"], capsys)
    assert (code, err) == (0, "") and "approximated: trucks:" in out
    config = json.loads((workdir / "simple.json").read_text(encoding="utf-8"))
    assert {"charging_site", "load_sites", "dump_sites", "road", "sim_time"} <= set(config)
    code, _, err = run(["mine", "export", "simple", "--format", "openmines", "-o", "simple.toml"], capsys)
    assert code == 2 and "should end in .json" in err


def test_round_trip_through_the_command_line(workdir, capsys):
    assert run(["mine", "import-openmines", "north_pit_mine_short.json", "-o", "a.toml"], capsys)[0] == 0
    assert run(["mine", "export", "a.toml", "--format", "openmines", "-o", "a.json"], capsys)[0] == 0
    original = json.loads((workdir / "north_pit_mine_short.json").read_text(encoding="utf-8"))
    exported = json.loads((workdir / "a.json").read_text(encoding="utf-8"))
    for key in ("l2d_road_matrix", "d2l_road_matrix", "charging_to_load_road_matrix"):
        assert exported["road"][key] == original["road"][key]
    assert [t["count"] for t in exported["charging_site"]["trucks"]] == [1, 1, 1]


def test_simulate_and_evaluate_run_an_imported_mine(workdir, capsys):
    assert run(["mine", "import-openmines", "north_pit_mine_short.json", "-o", "a.toml"], capsys)[0] == 0
    code, out, err = run(["simulate", "--mine", "a.toml", "--policy", "sptf", "--json", "k.json"], capsys)
    assert (code, err) == (0, "")
    assert "3 trucks, 2 h" in out  # the mine's shift length
    kpis = json.loads((workdir / "k.json").read_text(encoding="utf-8"))
    assert kpis["tons_delivered"] > 0
    code, out, err = run(["evaluate", "--policy", "greedy,random,sptf,lp_dispatch", "--mine", "a.toml",
                          "--seeds", "0-1", "--workers", "1", "--json", "rows.jsonl"], capsys)
    assert code == 0, err
    rows = [json.loads(line) for line in (workdir / "rows.jsonl").read_text(encoding="utf-8").splitlines()]
    assert {row["policy"] for row in rows} == {"greedy", "random", "sptf", "lp_dispatch"}
    assert all(row["hours"] == 2.0 for row in rows) and any(row["tons_delivered"] > 0 for row in rows)


def test_mine_show_validate_render_draw_a_graph(workdir, capsys):
    code, out, _ = run(["mine", "show", "graph.toml"], capsys)
    assert code == 0 and "road graph (graph form), 7 nodes, 6 edges" in out and "north shovel [A]" in out
    code, out, _ = run(["mine", "validate", "graph.toml"], capsys)
    assert code == 0 and "road graph (graph form) of 7 nodes and 6 edges" in out
    code, _, _ = run(["mine", "render", "graph.toml", "-o", "g.png"], capsys)
    assert code == 0 and (workdir / "g.png").read_bytes()[:4] == b"\x89PNG"
    code, _, err = run(["simulate", "--mine", "graph.toml", "--mode", "grid"], capsys)
    assert code == 2 and "needs a grid mine" in err and err.strip().count("\n") == 0


def test_a_folder_or_an_oversized_file_as_the_config_is_one_line(workdir, capsys):
    (workdir / "folder").mkdir()
    code, _, err = run(["mine", "import-openmines", "folder", "-o", "x.toml"], capsys)
    assert code == 2 and err.strip().count("\n") == 0 and "Traceback" not in err
    assert "folder: cannot be read: it is a folder, not a file; give the path of an OpenMines .json config" in err
    with open(workdir / "big.json", "wb") as big:
        big.truncate(50_000_000)
    code, _, err = run(["mine", "import-openmines", "big.json", "-o", "x.toml"], capsys)
    assert code == 2 and err.strip().count("\n") == 0 and "Traceback" not in err
    assert "big.json: is 50,000,000 bytes, more than the limit" in err and "check that this is an OpenMines" in err
    assert not (workdir / "x.toml").exists()


@pytest.mark.parametrize("argv", [
    ["mine", "export", "ridge_quarry.json", "-o", "x.toml"],
    ["mine", "show", "ridge_quarry.json"],
    ["mine", "validate", "ridge_quarry.json"],
    ["mine", "show", "missing.json"],
    ["mine", "export", "missing.json", "-o", "x.toml"],
])
def test_an_openmines_config_given_as_a_mine_suggests_the_import(workdir, capsys, argv):
    code, _, err = run(argv, capsys)
    assert code == 2 and err.strip().count("\n") == 0, err
    assert f"pitfleet mine import-openmines {argv[2]} -o mine.toml" in err, err


def test_a_json_config_under_another_name_is_recognised(workdir, capsys):
    shutil.copy(workdir / "ridge_quarry.json", workdir / "ridge.txt")
    code, _, err = run(["mine", "validate", "ridge.txt"], capsys)
    assert code == 2 and "is JSON, not a mine file" in err and "import-openmines ridge.txt" in err, err


def test_a_binary_file_as_a_mine_names_the_fix(workdir, capsys):
    (workdir / "ridge.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    code, _, err = run(["mine", "validate", "ridge.png"], capsys)
    assert code == 2 and err.strip().count("\n") == 0, err
    assert "ridge.png: cannot be read: it is not UTF-8 text" in err and "give the path of a .toml mine file" in err, err
