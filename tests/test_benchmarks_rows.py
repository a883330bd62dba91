"""benchmarks/_common.py's rows (date, load average, ``--json FILE``) and benchmarks/run_all.py's arguments."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"


@pytest.fixture()
def common():
    sys.path.insert(0, str(BENCH))
    try:
        import _common
    finally:
        sys.path.remove(str(BENCH))
    yield _common
    _common.SINK.path = None


def test_emit_adds_date_and_load_and_appends_to_the_json_file(common, tmp_path, capsys):
    import argparse

    parser = argparse.ArgumentParser()
    common.add_json_option(parser)
    out = tmp_path / "rows.jsonl"
    out.write_text('{"bench": "old"}\n', encoding="utf-8")
    common.use_json(parser, parser.parse_args(["--json", str(out)]).json)
    common.emit({"bench": "x", "wall_s": 1.5})
    common.emit({"bench": "y", "load_avg_1m": 9.0, "date": "2026-01-01"})
    printed = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    written = [json.loads(line) for line in out.read_text(encoding="utf-8").splitlines()]
    assert written[0] == {"bench": "old"}
    assert written[1:] == printed
    assert printed[0]["wall_s"] == 1.5 and isinstance(printed[0]["load_avg_1m"], float)
    assert len(printed[0]["date"]) == 10
    assert printed[1]["load_avg_1m"] == 9.0 and printed[1]["date"] == "2026-01-01"  # a row's own values kept


def test_emit_without_json_writes_no_file(common, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    common.emit({"bench": "x"})
    assert json.loads(capsys.readouterr().out)["bench"] == "x"
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(("args", "says"), [
    (["benchmarks/routing.py", "--json", "docs"], "--json: docs is a folder"),
    (["benchmarks/routing.py", "--json", "no/such/dir/rows.jsonl"], "does not exist"),
    (["benchmarks/routing.py", "--json", "/dev/null"], "--json: /dev/null is not a regular file"),
    (["benchmarks/run_all.py", "--only", "routing,nope"], "--only: 'nope' is not a benchmark of the page"),
    (["benchmarks/run_all.py", "--date", "../up"], "--date: '../up' is not a file-name date"),
    (["benchmarks/serve_checkpoint_gap.py", "--agents", "gru,lstm"], "--agents: 'lstm' is not an agent network"),
    (["benchmarks/serve_checkpoint_gap.py", "--noise-seeds", "8-1"], "--noise-seeds: cannot read '8-1'"),
])
def test_bad_arguments_exit_2_with_one_line(args, says):
    done = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert says in done.stderr and "Traceback" not in done.stderr


def test_run_all_lists_the_pages_commands():
    done = subprocess.run([sys.executable, "benchmarks/run_all.py", "--list", "--only", "routing,update_cost"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0
    lines = done.stdout.splitlines()
    assert lines[0].split()[0] == "routing" and lines[0].endswith("python benchmarks/routing.py")
    assert lines[1].endswith("python benchmarks/update_cost.py --updates 20")
    assert lines[2].startswith("total") and len(lines) == 3
    page = (ROOT / "docs" / "results" / "benchmarks.md").read_text(encoding="utf-8")
    assert "python benchmarks/update_cost.py --updates 20" in page


def test_run_all_refuses_a_benchmark_the_rows_file_already_has(tmp_path, monkeypatch, capsys):
    sys.path.insert(0, str(BENCH))
    try:
        import run_all
    finally:
        sys.path.remove(str(BENCH))
    rows = tmp_path / "rows.jsonl"
    assert run_all.already_run(rows) == set()
    rows.write_text('{"bench": "run_all", "name": "routing"}\nnot json\n{"bench": "routing", "name": "x"}\n',
                    encoding="utf-8")
    assert run_all.already_run(rows) == {"routing"}
    monkeypatch.setattr(run_all, "DATA", tmp_path)
    (tmp_path / "benchmarks-d1.jsonl").write_bytes(rows.read_bytes())
    with pytest.raises(SystemExit) as stop:
        run_all.main(["--date", "d1", "--only", "routing"])
    assert stop.value.code == 2
    assert "already has rows of routing" in capsys.readouterr().err
    assert (tmp_path / "benchmarks-d1.jsonl").read_bytes() == rows.read_bytes()


def test_openmines_peer_runs_keep_openmines_output_off_stdout_and_out_of_the_folder(tmp_path, monkeypatch, capsys):
    """OpenMines prints a summary and writes results/*.json into the working folder on every run: neither may
    reach the rows on stdout or the user's folder (a fake mine stands in; openmines is not installed here)."""
    import importlib.util
    import types

    spec = importlib.util.spec_from_file_location("openmines_peer", BENCH / "openmines_peer.py")
    peer = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(peer)

    class FakeMine:
        def __init__(self) -> None:
            self.env = types.SimpleNamespace(now=120.0)
            self.dump_sites = [types.SimpleNamespace(dumper_list=[types.SimpleNamespace(dumper_tons=42.0)])]

        def start(self, total_time: float) -> None:
            print("NorthOpenPitMine summary: 42.0 tons")
            Path("results").mkdir()
            Path("results/run.json").write_text("{}")

    monkeypatch.setattr(peer, "make_dispatcher", lambda name, seed: None)
    monkeypatch.setattr(peer, "build_mine", lambda config, dispatcher, log_path: FakeMine())
    monkeypatch.chdir(tmp_path)
    tons, sim_s, error = peer.run_once({"sim_time": 120.0}, "Naive", 0, tmp_path / "logs")
    assert (tons, sim_s, error) == (42.0, 7200.0, None)
    assert list(tmp_path.iterdir()) == [] and Path.cwd() == tmp_path
    out = capsys.readouterr()
    assert "summary" not in out.out and "summary: 42.0 tons" in out.err


def test_serve_checkpoint_gap_summary_counts_seeds_within_the_tolerance_and_keeps_the_worst_sign():
    import importlib.util

    pytest.importorskip("fastapi", reason="the script serves in process: pip install 'pitfleet[serve]'")
    spec = importlib.util.spec_from_file_location("serve_checkpoint_gap", BENCH / "serve_checkpoint_gap.py")
    gap = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(BENCH))
    try:
        spec.loader.exec_module(gap)
    finally:
        sys.path.remove(str(BENCH))
    rows = [{"diff_pct": d, "kpis_equal": d == 0.0, "differs_from_sptf": s}
            for d, s in [(0.0, True), (-7.2, True), (10.0, False), (10.5, True), (None, True)]]
    got = gap.summary("gru", rows, 0.10)
    assert got["seeds"] == 5 and got["within"] == 3 and got["equal"] == 1 and got["differs_from_sptf"] == 4
    assert got["worst_diff_pct"] == 10.5 and got["tolerance_pct"] == 10.0
    rows[3]["diff_pct"] = -12.0
    assert gap.summary("gru", rows, 0.10)["worst_diff_pct"] == -12.0
    assert gap.seeds_of("1-3,7") == [1, 2, 3, 7]
    with pytest.raises(ValueError):
        gap.seeds_of("3-1")
