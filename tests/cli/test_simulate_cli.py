"""End to end ``pitfleet simulate``: KPI table, JSON keys, PNG, trace, and one-line errors for bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pitfleet.mine import dumps_mine, preset

from .test_cli import (
    SHOWN_MINE,
    SHOWN_SITE,
    assert_one_line_error,
    assert_png_picture,
    assert_printed_as_text,
    hostile_mine_text,
    run_cli,
    run_main,
)

KEYS = {
    "tons_delivered", "ore_tons", "waste_tons", "cycles", "loads_by_site", "dumps_by_site", "arrivals_by_site",
    "wait_load_min", "wait_dump_min", "wait_congestion_min", "wait_total_min", "wait_min_per_cycle", "cycle_min",
    "truck_utilisation", "shovel_utilisation", "shovel_idle_min", "match_factor_static", "match_factor_observed",
    "fuel_l", "litres_per_ton", "co2_kg_per_ton", "distance_km", "truck_breakdowns", "shovel_breakdowns",
    "road_closures", "deadlocks_resolved",
}


def test_simulate_prints_table_and_writes_json_png_trace(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_main(["simulate", "--mine", "moderate", "--hours", "2", "--seed", "3", "--json", "k.json",
                               "--render", "end.png", "--trace", "t.npz", "--trace-interval", "120"], capsys)
    assert code == 0, err
    assert "tons_delivered" in out and "wait_min_per_cycle" in out and "Sites" in out
    data = json.loads(Path("k.json").read_text())
    assert set(data) >= KEYS
    assert data["seed"] == 3 and data["hours"] == 2 and data["policy"] == "greedy"
    assert data["tons_delivered"] == pytest.approx(data["ore_tons"] + data["waste_tons"])
    assert set(data["cycle_min"]) >= {"queue", "spot", "load", "haul", "dump", "return"}
    assert_png_picture("end.png")
    trace = np.load("t.npz")
    assert trace["time_s"].shape[0] == trace["cells"].shape[0] == 60  # 2 h every 120 s
    # the same seed gives the same KPIs
    code, _, _ = run_main(["simulate", "--mine", "moderate", "--hours", "2", "--seed", "3", "--json", "k2.json"],
                          capsys)
    assert code == 0 and json.loads(Path("k2.json").read_text()) == data
    # the folder of an output path must exist: one rule for every output flag (issue 11), refused before the shift
    code, out, err = run_main(["simulate", "--mine", "simple", "--hours", "0.2", "--json", "new/dir/k.json"], capsys)
    assert (code, out) == (2, "") and not Path("new").exists()
    assert_one_line_error(err, "--json", "folder new/dir does not exist", "create it first")


def test_simulate_grid_mode_and_fleet_rescale(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_main(["simulate", "--mine", "simple", "--test-set", "4", "--mode", "grid", "--hours", "1",
                               "--trucks", "12", "--policy", "nearest", "--json", "g.json", "--ascii"], capsys)
    assert code == 0, err
    assert "grid mode" in out
    data = json.loads(Path("g.json").read_text())
    assert data["trucks"] == 12 and data["tons_delivered"] > 0


def test_simulate_mine_file_and_depot_spawn(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    root = Path(__file__).resolve().parents[2]
    code, out, err = run_main(["simulate", "--mine", str(root / "examples" / "small-quarry.toml"), "--hours", "1",
                               "--spawn", "depot", "--policy", "random"], capsys)
    assert code == 0, err
    assert "policy random" in out


@pytest.mark.parametrize(
    ("argv", "phrases"),
    [
        (["--hours", "-1"], ("--hours",)),
        (["--hours", "abc"], ("--hours",)),
        (["--trucks", "0"], ("--trucks",)),
        (["--seed", "-3"], ("--seed",)),
        (["--policy", "foo"], ("policy", "greedy")),
        (["--mode", "cells"], ("--mode",)),
        (["--test-set", "13"], ("test",)),
        (["--spawn", "depot", "--mine", "nodepot.toml"], ("--spawn", "depot")),
        (["--json", "k.txt"], ("--json", ".json")),
        (["--json", "nodepot.toml/k.json"], ("--json", "not a folder")),
        (["--render", "x.txt"], ("--render", ".png")),
        (["--trace", "."], ("--trace", "folder")),
        (["--mine", "nowhere.toml"], ("nowhere.toml",)),
    ],
)
def test_simulate_bad_input_is_one_line_exit_2(tmp_path, capsys, monkeypatch, argv, phrases):
    monkeypatch.chdir(tmp_path)
    text = dumps_mine(preset("simple", 1))
    Path("nodepot.toml").write_text(_without_depot(text))
    base = ["simulate", "--mine", "simple", "--hours", "0.1"]
    code, _, err = run_main(base + argv, capsys)
    assert code == 2, err
    assert_one_line_error(err, *phrases)


def _without_depot(text: str) -> str:
    # drop the [depot] table and the depot's map symbol
    lines = text.splitlines()
    out, skip = [], False
    for line in lines:
        if line.strip().startswith("["):
            skip = line.strip() == "[depot]"
        if not skip:
            out.append(line)
    return "\n".join(out).replace("Z", ".") + "\n"


def test_simulate_subprocess_does_not_import_torch(tmp_path):
    proc = run_cli("simulate", "--mine", "simple", "--hours", "0.5", "--json", "k.json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "k.json").read_text())["hours"] == 0.5
    proc = run_cli("simulate", "--mine", "simple", "--policy", "nope", cwd=tmp_path)
    assert proc.returncode == 2
    assert_one_line_error(proc.stderr, "nope")


def test_simulate_prints_hostile_names_as_text(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "250")
    Path("evil.toml").write_text(hostile_mine_text(), encoding="utf-8")
    code, out, err = run_main(["simulate", "--mine", "evil.toml", "--hours", "0.5", "--json", "k.json"], capsys)
    assert (code, err) == (0, ""), err
    assert_printed_as_text(out, SHOWN_MINE, "wrote k.json")
    assert json.loads(Path("k.json").read_text(encoding="utf-8"))["hours"] == 0.5
    assert SHOWN_SITE not in out  # the site table names sites by symbol


def test_simulate_writes_its_outputs_before_printing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    from rich.console import Console

    def fail(*args, **kwargs):
        raise RuntimeError("the console broke")

    monkeypatch.setattr(Console, "print", fail)
    with pytest.raises(RuntimeError, match="the console broke"):
        run_main(["simulate", "--mine", "simple", "--hours", "0.2", "--json", "k.json", "--render", "end.png",
                  "--trace", "t.npz"], capsys)
    assert json.loads(Path("k.json").read_text(encoding="utf-8"))["hours"] == 0.2
    assert_png_picture("end.png")
    assert np.load("t.npz")["time_s"].shape[0] > 0


def test_the_table_says_what_per_cycle_counts(tmp_path, capsys, monkeypatch):
    """Per-cycle figures divide all the shift's time by its completed cycles: a short shift reads high, and the
    output says so."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "200")
    code, out, err = run_main(["simulate", "--mine", "simple", "--hours", "0.2", "--seed", "1"], capsys)
    assert code == 0, err
    assert ("per cycle: the shift's time in each part divided by its completed cycles (loads dumped), so it "
            "includes the time of cycles still under way when the shift ends") in " ".join(out.split())
