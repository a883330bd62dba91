"""pitfleet reproduce and pitfleet report: grids, a tiny run with every section, kill -9 and resume, failed cells,
byte-identical rebuilds, worker deaths (the Ray backend has its own module, test_reproduce_ray.py)."""

from __future__ import annotations

import base64
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from pitfleet.errors import PitfleetError
from pitfleet.experiments import report as report_mod
from pitfleet.experiments import suites
from pitfleet.experiments.backends import WORKER_DIED, LocalBackend, run_cell
from pitfleet.experiments.reproduce import plan, reproduce
from pitfleet.experiments.suites import BUDGETS, SUITES, dispatchers, suite_cells

SECTIONS = ("## Summary", "## Learning: return, waiting and task completion", "## Resource utilisation",
            "## Scaling with fleet size", "## Tons delivered per test set", "## Loss and return, QMIX against GMM-QMIX",
            "## The number of GMM components", "## Robustness", "## Fleet-size sweep", "## Fuel and CO2 per ton",
            "## Learning study")


def _rows(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One tiny reproduction of every suite, shared by the tests that read it."""
    out = tmp_path_factory.mktemp("repro") / "tiny"
    outcome = reproduce(plan("tiny"), out, workers=2, progress=False, log=lambda _line: None)
    assert outcome.failed == []
    return out


# -- grids -----------------------------------------------------------------------------------------------------


def test_grids_expand_as_documented() -> None:
    b = BUDGETS["tiny"]
    p = plan("tiny")
    assert p.suites == SUITES
    n_disp = len(dispatchers(b))
    assert "rollout" not in dispatchers(b) and "rollout" in dispatchers(BUDGETS["full"])
    assert len(p.cells["dispatchers"]) == len(b.difficulties) * len(b.test_sets) * len(b.seeds) * n_disp
    assert len(p.cells["training"]) == len(b.train_cells) * (n_disp + (4 + len(b.final_algos)) * len(b.train_seeds))
    finals = [c for c in p.cells["training"] if c.params["kind"] == "final"]
    assert {c.params["algo"] for c in finals} == {"qmix", "qmix_gmm"}
    names = [c.name for c in p.cells["training"]]
    for c in finals:  # the dispatchers suite's grid, after its own training run
        assert c.params["test_sets"] == list(b.test_sets) and c.params["seeds"] == list(b.seeds)
        assert c.after == (c.params["run"],) and names.index(c.params["run"]) < names.index(c.name)
    assert {c.params["algo"] for c in plan("small", ["training"]).cells["training"]
            if c.params["kind"] == "final"} == {"qmix", "qmix_gmm", "vdn", "dqn"}
    assert all(len(c.params["test_sets"]) == 12 for c in plan("small", ["training"]).cells["training"]
               if c.params["kind"] == "final")
    assert len(p.cells["scaling"]) == len(b.scaling_difficulties) * len(b.scaling_trucks) * 2
    assert len(p.cells["gmm"]) == len(b.gmm_ks) * len(b.gmm_seeds) == 3
    assert len(p.cells["robustness"]) == (len(b.difficulties) * len(b.robust_scales) * len(b.robust_sets)
                                          * len(b.seeds) * len(b.robust_policies))
    assert len(p.cells["fleet"]) == len(b.fleet_sizes) * len(b.seeds) * len(b.fleet_policies)
    for cells in p.cells.values():
        names = [c.name for c in cells]
        assert len(set(names)) == len(names)
        assert all(c.est_s > 0 and c.params["budget"] == "tiny" for c in cells)
    assert {c.params["algo"] for c in p.cells["training"] if c.params["kind"] == "train"} == {
        "qmix", "qmix_gmm", "vdn", "dqn"}
    assert sorted(c.params["settings"]["gmm_k"] for c in p.cells["gmm"]) == [3, 4, 5]
    # budgets grow; full states its cost
    assert plan("smoke").total() > p.total() and plan("full").est_s() > plan("small").est_s() > plan("smoke").est_s()
    assert BUDGETS["smoke"].test_sets == tuple(range(1, 13))


def test_a_mine_file_replaces_the_presets_in_the_comparison_suites(tmp_path: Path) -> None:
    from pitfleet.mine import preset
    from pitfleet.mine.files import save_mine

    mine = tmp_path / "own.toml"
    save_mine(preset("simple", 1), mine)
    p = plan("tiny", ["dispatchers", "fleet", "training"], [str(mine)])
    assert {c.params["mine"] for c in p.cells["dispatchers"]} == {str(mine)}
    assert {c.params["test_set"] for c in p.cells["dispatchers"]} == {None}
    assert {c.params["mine"] for c in p.cells["fleet"]} == {str(mine)}
    assert {c.params["difficulty"] for c in p.cells["training"]} == {"simple"}  # training stays on presets


def test_bad_settings_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from pitfleet.cli.main import main

    for argv, flag in ((["reproduce", "--suites", "dispatchers,nope", "--out", str(tmp_path / "o")], "--suites"),
                       (["reproduce", "--mine", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")],
                        "missing.toml"),
                       (["reproduce", "--ray-address", "127.0.0.1:1", "--out", str(tmp_path / "o")],
                        "--ray-address"),
                       (["reproduce", "--out", str(tmp_path / "no" / "such"), "--suites", "fleet", "--budget",
                         "tiny"], "--out"),
                       (["report", str(tmp_path)], "DIR")):
        assert main(argv) == 2
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("pitfleet: error: ") and "Traceback" not in err, err
        assert flag in lines[0]
    assert not (tmp_path / "o").exists()


def test_the_cli_names_the_budgets_and_suites_of_the_library() -> None:
    from pitfleet.cli import reproduce as cli
    from pitfleet.experiments import reproduce as lib

    assert tuple(BUDGETS) == cli.BUDGET_NAMES and cli.SUITE_NAMES == SUITES and cli.MAX_WORKERS == lib.MAX_WORKERS


def test_list_names_every_suite_and_budget_with_costs(capsys: pytest.CaptureFixture[str]) -> None:
    from pitfleet.cli.main import main

    assert main(["reproduce", "--list", "--workers", "2"]) == 0
    out = capsys.readouterr().out
    for name in (*SUITES, *BUDGETS):
        assert name in out
    assert out.count("core-min") >= len(BUDGETS) * (len(SUITES) + 1)


# -- the tiny run and its report -------------------------------------------------------------------------------


@pytest.mark.slow
def test_tiny_run_writes_every_row_and_every_section(tiny: Path) -> None:
    p = plan("tiny")
    for suite in SUITES:
        rows = _rows(tiny / f"{suite}.jsonl")
        assert [r["cell"] for r in rows] == [c.name for c in p.cells[suite]]
        assert all(r["status"] == "ok" and r["attempt"] == 0 and r["revision"] and r["params"]["budget"] == "tiny"
                   for r in rows)
    row = _rows(tiny / "dispatchers.jsonl")[0]
    assert {"tons_delivered", "wait_min_per_cycle", "truck_utilisation", "shovel_utilisation",
            "match_factor_observed", "litres_per_ton", "co2_kg_per_ton", "task_completion"} <= set(row["kpis"])
    assert row["kpis"]["task_completion"] == pytest.approx(row["kpis"]["tons_delivered"]
                                                           / row["kpis"]["upper_bound_tons"])
    train = [r for r in _rows(tiny / "training.jsonl") if r["params"]["kind"] == "train"]
    assert all(len(r["evaluations"]) == 2 and r["curves"]["return"] and r["curves"]["loss"] for r in train)
    assert all(r["learn_config"]["algo"] == r["params"]["algo"] for r in train)
    qmix_dir = tiny / "runs" / "training" / "qmix_simple-2_seed0" / "checkpoints"
    assert (qmix_dir / "at-60.pt").is_file() and (qmix_dir / "at-120.pt").is_file()  # the run folder is kept
    gmm = _rows(tiny / "gmm.jsonl")
    assert all(r["phases"]["fitted"] and len(r["phases"]["labels"]) == r["params"]["settings"]["gmm_k"] for r in gmm)
    md = (tiny / "report.md").read_text()
    for heading in SECTIONS:
        assert heading in md, heading
    summary = md.split("## Summary")[1].split("\n## ")[0]
    assert "simple-2" in summary and "| simple (dispatchers) |" in summary
    # the learning study covers simple: its row is the summary's verdict there, not the training suite's
    assert "| simple-3 (learning study) |" in summary and "| simple-2 |" not in summary
    assert re.search(r"\d ± \d", md) and "nan" not in md.lower()


@pytest.mark.slow
def test_html_embeds_every_figure_and_its_tables_match_the_rows(tiny: Path) -> None:
    page = (tiny / "report.html").read_text()
    images = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    figures = sorted((tiny / "figures").glob("*.png"))
    assert len(images) == len(figures) >= 8
    assert all(base64.b64decode(data).startswith(b"\x89PNG") for data in images)
    assert {base64.b64decode(d) for d in images} == {f.read_bytes() for f in figures}
    assert page.count("<figcaption>") == len(images)
    # a number of Table 2, recomputed from the rows
    rows = [r["kpis"] for r in _rows(tiny / "dispatchers.jsonl")
            if r["kpis"]["mine"] == "moderate" and r["kpis"]["policy"] == "greedy"]
    mean, half = report_mod.ci(100 * r["truck_utilisation"] for r in rows)
    assert f"<td><code>greedy</code></td><td>{mean:.1f} ± {half:.1f}</td>" in page
    # a number of Table 1: QMIX's tons at its longest training, over its shifts
    train = [r for r in _rows(tiny / "training.jsonl") if r["params"].get("algo") == "qmix"]
    shifts = train[0]["evaluations"][-1]["shifts"]
    mean, half = report_mod.ci(s["tons_delivered"] for s in shifts)
    assert f"<td>QMIX @ 120 steps</td><td>{report_mod.pm(mean, half)}</td>" in page


@pytest.mark.slow
def test_report_rebuilds_byte_identical_from_the_rows(tiny: Path, tmp_path: Path) -> None:
    import shutil

    before = {p.name: p.read_bytes() for p in [tiny / "report.md", tiny / "report.html",
                                                *sorted((tiny / "figures").glob("*.png"))]}
    copy = tmp_path / "copy"
    copy.mkdir()
    for suite in SUITES:  # the rows alone, in another folder
        shutil.copy(tiny / f"{suite}.jsonl", copy)
    from pitfleet.cli.main import main

    assert main(["report", str(copy)]) == 0
    after = {p.name: p.read_bytes() for p in [copy / "report.md", copy / "report.html",
                                               *sorted((copy / "figures").glob("*.png"))]}
    assert after == before


@pytest.mark.slow
def test_report_links_a_replay_in_the_folder(tmp_path: Path, tiny: Path) -> None:
    import shutil

    shutil.copy(tiny / "fleet.jsonl", tmp_path)
    (tmp_path / "replay.gif").write_bytes(b"GIF89a")
    report_mod.write_report(tmp_path)
    assert "[replay.gif](replay.gif)" in (tmp_path / "report.md").read_text()
    assert '<a href="replay.gif">replay.gif</a>' in (tmp_path / "report.html").read_text()


# -- failures, interruption, resumption ------------------------------------------------------------------------


def test_a_failing_cell_is_recorded_the_rest_go_on_and_resume_runs_it_again(tmp_path: Path,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    real = suites._shift

    def flaky(params: dict[str, Any]) -> dict[str, Any]:
        if params["policy"] == "sptf" and params["trucks"] == 2 and params["seed"] == 1:
            raise RuntimeError("simulated failure")
        return real(params)

    monkeypatch.setattr(suites, "_shift", flaky)
    out = tmp_path / "out"
    outcome = reproduce(plan("tiny", ["fleet"]), out, workers=1, progress=False, log=lambda _line: None)
    assert len(outcome.failed) == 1
    assert outcome.failed[0].startswith("fleet/sptf/simple/2/1: RuntimeError: simulated failure (at ")
    assert outcome.failed[0].endswith(f"test_reproduce.py:{flaky.__code__.co_firstlineno + 2} in flaky)")
    rows = _rows(out / "fleet.jsonl")
    assert len(rows) == len(plan("tiny", ["fleet"]).cells["fleet"])
    bad = [r for r in rows if r["status"] == "failed"]
    assert [r["cell"] for r in bad] == ["sptf/simple/2/1"] and "simulated failure" in bad[0]["error"]
    md = (out / "report.md").read_text()
    assert "## Failed cells" in md and "`sptf/simple/2/1`" in md
    monkeypatch.setattr(suites, "_shift", real)
    again = reproduce(plan("tiny", ["fleet"]), out, workers=1, resume=True, progress=False, log=lambda _line: None)
    assert again.ran == 1 and again.failed == []
    rows = _rows(out / "fleet.jsonl")
    assert [(r["attempt"], r["status"]) for r in rows if r["cell"] == "sptf/simple/2/1"] == [(0, "failed"),
                                                                                             (1, "ok")]
    assert "## Failed cells" not in (out / "report.md").read_text()


def _dies(cell: dict[str, Any], out: str) -> dict[str, Any]:
    if cell["name"] == "die":
        os._exit(3)  # the worker process dies, as under the OOM killer
    return {"status": "ok", "error": None, "wall_s": 0.0, "value": cell["name"]}


def test_a_cell_whose_worker_dies_is_retried_alone_then_recorded() -> None:
    cells = [{"suite": "s", "name": n, "params": {"kind": "x"}} for n in ("a", "b", "die", "c", "d")]
    results: dict[str, dict[str, Any]] = {}
    LocalBackend(2, fn=_dies).run(cells, "", lambda _c: None, lambda c, r: results.__setitem__(c["name"], r))
    assert sorted(results) == ["a", "b", "c", "d", "die"]
    assert results["die"] == {"status": "failed", "error": WORKER_DIED, "wall_s": None}
    assert all(results[n]["status"] == "ok" for n in "abcd")


@pytest.mark.slow
def test_kill_9_mid_run_then_resume_loses_no_row_and_redoes_no_cell(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    argv = [sys.executable, "-m", "pitfleet.cli", "reproduce", "--budget", "tiny", "--suites",
            "dispatchers,robustness", "--out", str(out), "--workers", "2"]
    env = {**os.environ, "PITFLEET_PROGRESS_INTERVAL_S": "60"}
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    rows_file = out / "dispatchers.jsonl"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if rows_file.is_file() and rows_file.read_bytes().count(b"\n") >= 5:
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the run finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    data = rows_file.read_bytes()
    before = [json.loads(line) for line in data[:data.rfind(b"\n") + 1].splitlines() if line.strip()]
    total = len(plan("tiny", ["dispatchers"]).cells["dispatchers"])
    assert 5 <= len(before) < total
    done = subprocess.run([*argv, "--resume"], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    after = {r["cell"]: r for r in _rows(rows_file)}
    assert len(after) == total and all(r["attempt"] == 0 and r["status"] == "ok" for r in after.values())
    for row in before:  # kept as written: not run again (its wall_s would differ)
        assert after[row["cell"]] == row
    kept = int(re.search(r"([\d,]+) kept from before", done.stdout).group(1).replace(",", ""))  # type: ignore[union-attr]
    assert kept >= len(before)


def test_resume_refuses_another_budget_and_a_second_run_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "o"
    reproduce(plan("tiny", ["fleet"]), out, workers=1, progress=False, report=False, log=lambda _line: None)
    from pitfleet.errors import PitfleetError

    with pytest.raises(PitfleetError, match="--resume"):
        reproduce(plan("tiny", ["fleet"]), out, workers=1, progress=False, log=lambda _line: None)
    with pytest.raises(PitfleetError, match="another grid") as caught:
        reproduce(plan("smoke", ["fleet"]), out, workers=1, resume=True, progress=False, log=lambda _line: None)
    assert "force" not in str(caught.value) and "--budget tiny" in str(caught.value)


def test_run_cell_records_the_error_of_a_cell() -> None:
    result = run_cell({"suite": "fleet", "name": "x", "params": {"kind": "nope", "budget": "tiny"}}, "")
    assert result["status"] == "failed" and "unknown kind" in result["error"]


def test_scaled_events_multiply_every_fault() -> None:
    from pitfleet.mine import preset

    events = preset("moderate", 1).events
    more = suites.scaled_events(events, 4.0)
    assert more.truck_mtbf_h == events.truck_mtbf_h / 4 and more.shovel_mtbf_h == events.shovel_mtbf_h / 4
    assert more.closure_rate_per_h > 0
    none = suites.scaled_events(preset("simple", 1).events, 2.0)
    assert none.truck_mtbf_h == suites.FAULT_DEFAULTS["truck_mtbf_h"] / 2
    assert suites.scaled_events(events, 1.0) is events


def test_suite_cells_of_an_unknown_suite() -> None:
    from pitfleet.errors import ConfigError

    with pytest.raises(ConfigError, match="--suites"):
        suite_cells("nope", BUDGETS["tiny"])


# -- the row validator of report and --resume ------------------------------------------------------------------


def _broken_folder(tiny: Path, tmp_path: Path, edit: Any) -> Path:
    """tmp_path/out holding tiny's dispatchers rows with ``edit(lines)`` applied (a list of JSON texts)."""
    out = tmp_path / "out"
    out.mkdir()
    lines = (tiny / "dispatchers.jsonl").read_text().splitlines()
    (out / "dispatchers.jsonl").write_text("".join(line + "\n" for line in edit(lines)))
    return out


def _set(line: str, change: Any) -> str:
    row = json.loads(line)
    change(row)
    return json.dumps(row)


BROKEN: dict[str, tuple[Any, str]] = {
    "kpi-not-number": (lambda ls: [ls[0], _set(ls[1], lambda r: r["kpis"].update(tons_delivered="lots"))],
                       "line 2 of .*: kpis.tons_delivered: 'lots'"),
    "no-kpis": (lambda ls: [ls[0], _set(ls[1], lambda r: r.pop("kpis"))], "line 2 of .*: kpis: missing"),
    "params-list": (lambda ls: [_set(ls[0], lambda r: r.update(params=[1]))], "line 1 of .*: params: "),
    "no-cell": (lambda ls: [ls[0], _set(ls[1], lambda r: r.pop("cell"))], "line 2 of .*: cell: "),
    "no-attempt": (lambda ls: [_set(ls[0], lambda r: r.pop("attempt"))], "line 1 of .*: attempt: "),
    "unknown-status": (lambda ls: [_set(ls[0], lambda r: r.update(status="meh"))], "line 1 of .*: status: 'meh'"),
    "nan-kpi": (lambda ls: [ls[0], ls[1].replace('"wait_min_per_cycle": ', '"wait_min_per_cycle": NaN, "x": ')],
                "line 2 of .*: kpis.wait_min_per_cycle: nan"),
    "missing-kpi": (lambda ls: [_set(ls[0], lambda r: r["kpis"].pop("cycles"))], "line 1 of .*: kpis.cycles: None"),
    "other-budget": (lambda ls: [ls[0], _set(ls[1], lambda r: r["grid"].update(budget="smoke"))],
                     "line 2 of .* another grid \\(grid: budget 'smoke', not 'tiny'"),
    "other-grid": (lambda ls: [ls[0], _set(ls[1], lambda r: r["grid"].update(cells="sha256:0"))],
                   "line 2 of .* another grid \\(grid: cells other than line 1's"),
    "empty": (lambda ls: [], ".*dispatchers.jsonl holds no rows"),
    "garbage": (lambda ls: [ls[0], "{not json"], "line 2 of .* is not JSON; remove that line, then run "
                "pitfleet reproduce with --resume"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_report_refuses_a_bad_row_in_one_line(case: str, tiny: Path, tmp_path: Path) -> None:
    edit, message = BROKEN[case]
    out = _broken_folder(tiny, tmp_path, edit)
    with pytest.raises(PitfleetError, match="^DIR: " + message) as caught:
        report_mod.write_report(out)
    assert "\n" not in str(caught.value) and "--force" not in str(caught.value)
    assert "dispatchers.jsonl" in str(caught.value)


def test_report_refuses_a_cut_off_last_line_and_mixed_budgets(tiny: Path, tmp_path: Path) -> None:
    out = _broken_folder(tiny, tmp_path, lambda ls: ls[:2])
    with (out / "dispatchers.jsonl").open("a") as f:
        f.write('{"cell": "gre')
    with pytest.raises(PitfleetError, match=r"^DIR: line 3 of .*dispatchers.jsonl is cut off.*--resume"):
        report_mod.write_report(out)
    (out / "dispatchers.jsonl").write_text("".join(line + "\n" for line in
                                                  (tiny / "dispatchers.jsonl").read_text().splitlines()[:2]))
    fleet = [_set(line, lambda r: (r["params"].update(budget="smoke"), r["grid"].update(budget="smoke")))
             for line in (tiny / "fleet.jsonl").read_text().splitlines()[:1]]
    (out / "fleet.jsonl").write_text(fleet[0] + "\n")
    with pytest.raises(PitfleetError, match=r"^DIR: .* mixes rows of budgets smoke, tiny"):
        report_mod.write_report(out)


def test_resume_validates_rows_with_the_same_checker_and_advises_no_force(tmp_path: Path) -> None:
    from pitfleet.experiments.reproduce import check_rows  # noqa: F401  (the one validator)

    out = tmp_path / "out"
    p = plan("tiny", ["gmm"])
    out.mkdir()
    (out / "gmm.jsonl").write_text('{"cell": "a", "attempt": 0, "suite": "gmm", "status": "ok", "params": [], '
                                   '"grid": {}}\n')
    with pytest.raises(PitfleetError, match=r"^--out: line 1 of .*gmm.jsonl: params: .*--resume") as caught:
        reproduce(p, out, resume=True, progress=False, report=False, log=lambda _line: None)
    assert "force" not in str(caught.value)


def test_scaled_fault_rates_are_held_at_the_mine_limits_and_the_report_says_so(tiny: Path, tmp_path: Path) -> None:
    from dataclasses import replace

    from pitfleet.mine import preset
    from pitfleet.mine.limits import RANGES

    events = replace(preset("moderate", 1).events, closure_rate_per_h=5.0, closure_duration_min=30.0,
                     truck_mtbf_h=2.0)
    capped: list[str] = []
    more = suites.scaled_events(events, 4.0, capped)
    assert more.closure_rate_per_h == RANGES["events.closure_rate_per_h"].high == 10
    assert more.truck_mtbf_h == RANGES["events.truck_mtbf_h"].low
    assert capped == ["events.truck_mtbf_h: 0.5 -> 1", "events.closure_rate_per_h: 20 -> 10"]
    assert RANGES["events.closure_rate_per_h"].holds(more.closure_rate_per_h)
    out = tmp_path / "out"
    out.mkdir()
    lines = (tiny / "robustness.jsonl").read_text().splitlines()
    rows = [json.loads(line) for line in lines]
    for r in rows:
        if r["params"]["fault_scale"] != 1.0:
            r["kpis"]["fault_capped"] = ["events.closure_rate_per_h: 20 -> 10"]
    (out / "robustness.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    report_mod.write_report(out)
    text = (out / "report.md").read_text()
    assert "The scale was not reached" in text and "events.closure_rate_per_h: 20 -> 10" in text


def test_rows_are_strict_json_nan_written_as_null(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def fake(params: dict[str, Any]) -> dict[str, Any]:
        return {"kpis": {"tons_delivered": 1.0, "wait_min_per_cycle": 0.5, "cycles": 3.0, "upper_bound_tons": 2.0,
                         "litres_per_ton": float("nan"), "co2_kg_per_ton": float("inf"), "trend": [float("nan")]}}

    monkeypatch.setattr(suites, "_shift", fake)
    out = tmp_path / "out"
    reproduce(plan("tiny", ["fleet"]), out, workers=1, progress=False, report=False, log=lambda _line: None)

    def refuse(name: str) -> None:
        raise AssertionError(f"{name} in a row file")

    rows = [json.loads(line, parse_constant=refuse) for line in (out / "fleet.jsonl").read_text().splitlines()]
    assert rows and all(r["kpis"]["litres_per_ton"] is None and r["kpis"]["co2_kg_per_ton"] is None
                        and r["kpis"]["trend"] == [None] for r in rows)
    assert report_mod.read_rows(out / "fleet.jsonl")  # null is "no value" to the reader


def test_fuel_of_a_mine_without_fuel_burn_is_na_and_identical_results_are_no_difference(tiny: Path,
                                                                                        tmp_path: Path) -> None:
    def no_fuel(r: dict[str, Any]) -> None:
        r["kpis"].update(litres_per_ton=0.0, co2_kg_per_ton=0.0)

    out = _broken_folder(tiny, tmp_path, lambda ls: [_set(line, no_fuel) for line in ls])
    report_mod.write_report(out)
    fuel = (out / "report.md").read_text().split("## Fuel and CO2 per ton")[1]
    assert "n/a (no fuel model)" in fuel and "0.000 ± 0.000" not in fuel
    assert report_mod._unshown(0.0, 0.0) == "is not shown (no difference: both give the same results)"
    assert report_mod._unshown(0.0, float("nan")).startswith("is not shown (no difference")
    assert report_mod._unshown(1.0, 2.0) == "is not shown (the CI straddles 0)"


def test_two_mine_files_of_one_name_are_told_apart_and_a_clash_is_refused(tmp_path: Path, tiny: Path) -> None:
    from pitfleet.errors import ConfigError
    from pitfleet.mine import preset
    from pitfleet.mine.files import save_mine

    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        save_mine(preset("simple", 1), tmp_path / sub / "own.toml")
    a, b = str(tmp_path / "a" / "own.toml"), str(tmp_path / "b" / "own.toml")
    assert suites.mine_labels([a, b, "simple"]) == {a: "a/own.toml", b: "b/own.toml", "simple": "simple"}
    assert suites.mine_labels([a]) == {a: "own.toml"}
    names = [c.name for c in plan("tiny", ["dispatchers"], [a, b]).cells["dispatchers"]]
    assert all("//" not in n and str(tmp_path) not in n for n in names)
    assert {n.split("/", 1)[1].rsplit("/", 2)[0] for n in names} == {"a/own.toml", "b/own.toml"}
    with pytest.raises(ConfigError, match=r"^--mine: .* same label"):
        plan("tiny", ["dispatchers"], [a, a.lstrip("/")])  # the same path, absolute and relative
    # the report labels rows of two same-named files apart
    out = tmp_path / "out"
    out.mkdir()
    rows = [json.loads(line) for line in (tiny / "dispatchers.jsonl").read_text().splitlines()]
    for r in rows:
        spec = a if r["params"]["mine"] == "simple" else b
        r["params"]["mine"] = r["kpis"]["mine"] = spec
    (out / "dispatchers.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    report_mod.write_report(out)
    md = (out / "report.md").read_text()
    assert "a/own.toml" in md and "b/own.toml" in md and str(tmp_path) not in md


def _cli(*words: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pitfleet.cli", *words], capture_output=True, text=True,
                          timeout=120, cwd=cwd)


def test_cli_errors_name_the_flag_come_before_the_banner_and_name_no_temp_file(tmp_path: Path, tiny: Path) -> None:
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    run = _cli("reproduce", "--budget", "tiny", "--suites", "fleet", "--mine", str(empty), "--out",
               str(tmp_path / "o"))
    assert run.returncode == 2 and run.stdout == ""
    assert run.stderr.startswith(f"pitfleet: error: --mine {empty}: ") and run.stderr.count("\n") == 1
    blocked = tmp_path / "blocked"
    blocked.write_text("")
    run = _cli("reproduce", "--budget", "tiny", "--suites", "fleet", "--out", str(blocked / "x"))
    assert run.returncode == 2 and run.stdout == "" and "--out: " in run.stderr and run.stderr.count("\n") == 1
    out = _broken_folder(tiny, tmp_path, lambda ls: ls)
    (out / "figures").write_text("")
    run = _cli("report", str(out))
    assert run.returncode == 2 and "DIR: " in run.stderr and "figures is a file" in run.stderr
    (out / "figures").unlink()
    (out / "report.md").mkdir()
    run = _cli("report", str(out))
    assert run.returncode == 2 and "report.md is a folder" in run.stderr and ".tmp" not in run.stderr
    (out / "report.md").rmdir()
    (out / "dispatchers.jsonl").write_text((out / "dispatchers.jsonl").read_text() + "{oops\n")
    run = _cli("reproduce", "--budget", "tiny", "--suites", "dispatchers", "--out", str(out), "--resume")
    assert run.returncode == 2 and run.stdout == "" and "is not JSON; remove that line" in run.stderr


def test_mine_without_a_comparison_suite_is_refused_and_list_reads_plainly(capsys: pytest.CaptureFixture[str],
                                                                          tmp_path: Path) -> None:
    from pitfleet.cli.main import main
    from pitfleet.errors import ConfigError

    with pytest.raises(ConfigError, match=r"^--mine: has no effect on --suites scaling,gmm .*drop --mine"):
        plan("tiny", ["gmm", "scaling"], ["simple"])
    assert main(["reproduce", "--list", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "meant to take see" not in out and "1 workers" not in out and "at 1 worker (rough" in out


def test_a_report_of_partial_rows_draws_no_empty_legend(tiny: Path, tmp_path: Path) -> None:
    import warnings

    out = tmp_path / "out"
    out.mkdir()
    (out / "training.jsonl").write_text("".join(
        line + "\n" for line in (tiny / "training.jsonl").read_text().splitlines()
        if json.loads(line)["params"]["kind"] == "level"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        report_mod.write_report(out)


# -- the learning suite (the learning study of pitfleet.experiments.learning) ----------------------------------


def test_the_learning_suite_is_the_study_at_each_budget(capsys: pytest.CaptureFixture[str]) -> None:
    from pitfleet.experiments.learning import plan_study

    assert [c.name for c in plan("tiny", ["learning"]).cells["learning"]] == ["simple-3/heuristics",
                                                                             "simple-3/qmix_plain/seed0"]
    full = plan("full", ["learning"]).cells["learning"]
    study = plan_study("full")
    assert len(full) == len(study.cells) + len(study.runs) == 3 + 22
    assert {c.params["cell"] for c in full} == {"simple-6", "moderate-10", "difficult-16"}
    assert sum(c.params["item"] == "run" and c.params["cell"] == "difficult-16" for c in full) == 10
    assert all(c.params["study"] == "full" and c.est_s > 15 * 60 for c in full if c.params["item"] == "run")
    # a run starts after its cell's heuristics (its prior selection reads their selection rows)
    assert all(c.after == (f"{c.params['cell']}/heuristics",) for c in full if c.params["item"] == "run")
    assert all(c.after == () for c in full if c.params["item"] == "heuristics")
    small = plan("small", ["learning"])
    assert small.est_s() < 20 * 60 and plan("smoke", ["learning"]).est_s() < 60  # the guide's cost bounds
    from pitfleet.cli.main import main

    assert main(["reproduce", "--list", "--suites", "learning", "--workers", "2"]) == 0
    out = capsys.readouterr().out
    assert out.count("learning") >= len(BUDGETS)
    assert "study tiny: " in out and "on simple-3; runs qmix_plain x 1" in out
    assert "15 min on simple-6, moderate-10, difficult-16; runs qmix x 11, gmm_qmix x 11" in out  # 3 + 3 + 5 each


def _learning_rows(root: Path) -> list[dict[str, Any]]:
    return _rows(root / "learning.jsonl")


@pytest.mark.slow
def test_the_learning_section_matches_its_rows_and_the_study_folder(tiny: Path) -> None:
    from pitfleet.experiments.learning import report_from_rows, study_report

    rows = _learning_rows(tiny)
    assert [r["cell"] for r in rows] == ["simple-3/heuristics", "simple-3/qmix_plain/seed0"]
    heur = rows[0]["rows"]["report"]
    run = [s for s in rows[1]["rows"] if s["checkpoint"] == "best"]
    by_policy: dict[str, list[float]] = {}
    for s in heur:
        by_policy.setdefault(s["policy"], []).append(s["tons_delivered"])
    best = max(sorted(by_policy), key=lambda k: sum(by_policy[k]) / len(by_policy[k]))
    best_tons = sum(by_policy[best]) / len(by_policy[best])
    learned = sum(s["tons_delivered"] for s in run) / len(run)
    diff = learned - best_tons
    md = (tiny / "report.md").read_text()
    section = md.split("## Learning study")[1].split("\n## ")[0]
    assert f"Best heuristic: `{best}` ({best_tons:,.0f} t)" in section
    assert (f"| qmix_plain (best, 1 seed) | {learned:,.0f} | {diff:+,.0f} | {100 * diff / best_tons:+.2f}% | "
            f"{diff:+,.0f} (1 pairs) | n/a (1 seed) | n/a (1 seed) |") in section
    for policy, tons in by_policy.items():
        assert f"| {policy} | {sum(tons) / len(tons):,.0f} |" in section
    bound = sum(s["upper_bound_tons"] for s in heur if s["policy"] == best) / len(by_policy[best])
    assert f"| upper bound (`upper_bound_tons`, LP) | {bound:,.0f} |" in section
    assert "Time-to-quality" in section
    page = (tiny / "report.html").read_text()
    assert f"<tr><td>qmix_plain (best, 1 seed)</td><td>{learned:,.0f}</td><td>{diff:+,.0f}</td>" in page
    # one implementation: the rows give the numbers the study's own report gives for its folder
    from_rows = json.loads(report_from_rows(rows).to_json())  # NaN as null: comparable
    from_folder = json.loads(study_report(tiny / "learning").to_json())
    from_rows.pop("path"), from_folder.pop("path")
    assert from_rows == from_folder and from_rows["cells"][0]["quality_times"]
    script = subprocess.run([sys.executable, str(Path(__file__).resolve().parents[2] / "scripts" /
                                                 "learning_study.py"), "report", str(tiny / "learning")],
                            capture_output=True, text=True, timeout=120,
                            env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")})
    assert script.returncode == 0, script.stderr
    assert f"| qmix_plain (best, 1 seed) | {learned:,.0f} |" in script.stdout


@pytest.mark.slow
def test_resume_keeps_finished_learning_cells_and_reruns_only_a_missing_one(tiny: Path, tmp_path: Path) -> None:
    import shutil

    out = tmp_path / "o"
    out.mkdir()
    shutil.copytree(tiny / "learning", out / "learning")
    rows = (tiny / "learning.jsonl").read_text().splitlines(keepends=True)
    (out / "learning.jsonl").write_text(rows[0])  # the run's row lost (killed before it was written)
    checkpoint = out / "learning" / "simple-3" / "qmix_plain-seed0" / "checkpoints" / "last.pt"
    stamp = checkpoint.stat().st_mtime_ns
    outcome = reproduce(plan("tiny", ["learning"]), out, workers=1, resume=True, progress=False,
                        log=lambda _line: None)
    assert (outcome.kept, outcome.ran, outcome.failed) == (1, 1, [])
    after = _learning_rows(out)
    assert after[0] == json.loads(rows[0])  # the heuristics' row kept as written
    assert after[1]["rows"] == json.loads(rows[1])["rows"] and after[1]["study_status"] == "kept"
    assert checkpoint.stat().st_mtime_ns == stamp  # the finished run was not trained again
    again = reproduce(plan("tiny", ["learning"]), out, workers=1, resume=True, progress=False, report=False,
                      log=lambda _line: None)
    assert (again.kept, again.ran) == (2, 0)
    with pytest.raises(PitfleetError, match="--resume"):
        reproduce(plan("tiny", ["learning"]), out, workers=1, progress=False, log=lambda _line: None)


def test_list_with_resume_counts_only_the_cells_left(tiny: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    import shutil

    from pitfleet.cli.main import main

    out = tmp_path / "o"
    shutil.copytree(tiny, out)
    p = plan("tiny")
    args = ["reproduce", "--budget", "tiny", "--list", "--resume", "--out", str(out)]
    assert main(args) == 0
    listed = capsys.readouterr().out
    assert re.search(rf"total\s+0 of\s+{p.total():,} cells left", listed), listed
    rows = (out / "fleet.jsonl").read_text().splitlines(keepends=True)
    (out / "fleet.jsonl").write_text("".join(rows[:-2]))  # two cells lost (killed before they were written)
    assert main(args) == 0
    listed = capsys.readouterr().out
    assert re.search(rf"fleet\s+2 of\s+{len(p.cells['fleet']):,} cells left", listed), listed
    assert re.search(rf"total\s+2 of\s+{p.total():,} cells left", listed), listed
    assert (out / "fleet.jsonl").read_text() == "".join(rows[:-2])  # listing writes nothing
    # rows of another budget are refused as a resumed run refuses them, in one line
    assert main(["reproduce", "--budget", "smoke", "--list", "--resume", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--budget tiny" in err[0], err
    assert main(["reproduce", "--list", "--resume", "--out", str(tmp_path / "none")]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_a_learning_folder_of_another_study_is_refused_before_the_banner(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from pitfleet.cli.main import main

    out = tmp_path / "o"
    (out / "learning").mkdir(parents=True)
    (out / "learning" / "study.json").write_text(json.dumps({"budget": "screen"}))
    with pytest.raises(PitfleetError, match=r"^--out: .* another budget"):
        reproduce(plan("tiny", ["learning"]), out, workers=1, progress=False, log=lambda _line: None)
    assert main(["reproduce", "--budget", "tiny", "--suites", "learning", "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert "reproduce: budget" not in captured.out and len(captured.err.strip().splitlines()) == 1
    assert not (out / "learning.jsonl").exists()


@pytest.mark.slow
def test_report_refuses_a_bad_learning_row_in_one_line(tiny: Path, tmp_path: Path) -> None:
    lines = (tiny / "learning.jsonl").read_text().splitlines()
    for change, message in ((lambda r: r["rows"][0].update(tons_delivered="lots"), "rows\\[0\\].tons_delivered"),
                            (lambda r: r.pop("metrics"), "metrics: missing"),
                            (lambda r: r["protocol"].pop("report_sets"), "protocol.report_sets")):
        out = tmp_path / f"out{len(list(tmp_path.iterdir()))}"
        out.mkdir()
        (out / "learning.jsonl").write_text(lines[0] + "\n" + _set(lines[1], change) + "\n")
        with pytest.raises(PitfleetError, match="^DIR: line 2 of .*learning.jsonl: " + message):
            report_mod.write_report(out)


def test_a_failing_learning_item_is_recorded_reported_and_run_again_on_resume(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pitfleet.experiments import learning

    real = learning.study_cell

    def broken(params: dict[str, Any], root: Path) -> dict[str, Any]:
        if params["item"] == "run":
            raise RuntimeError("no training today")
        return real(params, root)

    monkeypatch.setattr(learning, "study_cell", broken)
    out = tmp_path / "o"
    p = plan("tiny", ["learning"])
    outcome = reproduce(p, out, workers=1, progress=False, log=lambda _line: None)
    assert outcome.failed and "simple-3/qmix_plain/seed0" in outcome.failed[0] and "no training" in outcome.failed[0]
    md = (out / "report.md").read_text()
    assert "## Failed cells" in md and "## Learning study" in md and "Best heuristic:" in md
    assert "(learning study)" not in md.split("## Summary")[1].split("\n## ")[0]  # no learner, no verdict
    monkeypatch.setattr(learning, "study_cell", real)
    again = reproduce(p, out, workers=1, resume=True, progress=False, log=lambda _line: None)
    assert (again.kept, again.ran, again.failed) == (1, 1, [])
    rows = _learning_rows(out)
    assert [(r["cell"], r["attempt"], r["status"]) for r in rows] == [
        ("simple-3/heuristics", 0, "ok"), ("simple-3/qmix_plain/seed0", 0, "failed"),
        ("simple-3/qmix_plain/seed0", 1, "ok")]
    md = (out / "report.md").read_text()
    assert "## Failed cells" not in md and "| simple-3 (learning study) |" in md


# -- the learned methods on every test set (Fig. 8) ------------------------------------------------------------


@pytest.mark.slow
def test_tiny_fig8_shows_the_learned_final_checkpoints_on_the_dispatchers_shifts(tiny: Path) -> None:
    finals = [r for r in _rows(tiny / "training.jsonl") if r["params"]["kind"] == "final"]
    assert sorted(r["params"]["algo"] for r in finals) == ["qmix", "qmix_gmm"]
    dispatch = {(r["kpis"]["mine"], r["kpis"]["test_set"], r["kpis"]["seed"], r["kpis"]["hours"], r["kpis"]["trucks"])
                for r in _rows(tiny / "dispatchers.jsonl") if r["kpis"]["policy"] == "greedy"}
    for row in finals:  # common random numbers: the very shifts of the dispatchers' rows
        shifts = {(s["mine"], s["test_set"], s["seed"], s["hours"], s["trucks"]) for s in row["shifts"]}
        assert shifts <= dispatch and len(shifts) == len(BUDGETS["tiny"].test_sets) * len(BUDGETS["tiny"].seeds)
        assert all(s["policy"] == f"{row['params']['algo']}@120" for s in row["shifts"])
    md = (tiny / "report.md").read_text()
    section = md.split("## Tons delivered per test set")[1].split("\n## ")[0]
    assert "the learned methods' final checkpoints (at 120 env steps)" in section
    header = next(line for line in section.splitlines() if line.startswith("| test set |"))
    assert header.startswith("| test set | QMIX | GMM-QMIX | `auction` | `adaptive_routing` |")
    assert header.endswith("| upper bound |")
    qmix = next(r for r in finals if r["params"]["algo"] == "qmix")["shifts"]
    auction = [r["kpis"] for r in _rows(tiny / "dispatchers.jsonl")
               if r["kpis"]["mine"] == "simple" and r["kpis"]["policy"] == "auction"]
    for test_set in BUDGETS["tiny"].test_sets:  # the table's numbers, recomputed from the rows
        q = report_mod.ci(s["tons_delivered"] for s in qmix if s["test_set"] == test_set)
        a = report_mod.ci(s["tons_delivered"] for s in auction if s["test_set"] == test_set)
        line = next(x for x in section.splitlines() if x.startswith(f"| {test_set} |"))
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[1] == report_mod.pm(*q) and cells[3] == report_mod.pm(*a)
    # the other mines have no learner trained on them: their figures say so
    assert "moderate: tons delivered on each test set, every dispatcher" in section


@pytest.mark.slow
def test_resume_runs_the_missing_final_cells_without_retraining(tiny: Path, tmp_path: Path) -> None:
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(tiny, out)
    rows_file = out / "training.jsonl"
    lines = rows_file.read_text().splitlines(keepends=True)
    rows_file.write_text("".join(x for x in lines if '"kind": "final"' not in x))
    checkpoint = out / "runs" / "training" / "qmix_simple-2_seed0" / "checkpoints" / "at-120.pt"
    stamp = checkpoint.stat().st_mtime_ns
    p = plan("tiny", ["training"])
    outcome = reproduce(p, out, workers=2, resume=True, progress=False, report=False, log=lambda _line: None)
    finals = [c.name for c in p.cells["training"] if c.params["kind"] == "final"]
    assert outcome.failed == [] and outcome.ran == len(finals)
    assert outcome.kept == len(p.cells["training"]) - len(finals)
    assert checkpoint.stat().st_mtime_ns == stamp  # read, not trained again
    after = _rows(rows_file)
    assert sorted(r["cell"] for r in after if r["params"]["kind"] == "final") == sorted(finals)
    again = reproduce(p, out, workers=1, resume=True, progress=False, report=False, log=lambda _line: None)
    assert again.ran == 0 and _rows(rows_file) == after


def test_a_final_cell_without_its_checkpoint_records_what_to_do(tmp_path: Path) -> None:
    cell = next(c for c in suite_cells("training", BUDGETS["tiny"]) if c.params["kind"] == "final")
    result = run_cell(cell.to_dict(), str(tmp_path))
    assert result["status"] == "failed"
    assert "the checkpoint of training cell qmix/simple-2/seed0 at 120 steps is missing" in result["error"]
    assert "--resume" in result["error"]


def _needs_train(cell: dict[str, Any], out: str) -> dict[str, Any]:
    done = Path(out) / "train.done"
    if cell["name"] == "train":
        time.sleep(0.5)
        done.write_text("x")
    return {"status": "ok", "error": None, "wall_s": 0.0, "saw": done.is_file()}


@pytest.mark.parametrize("workers", [1, 2])
def test_a_cell_starts_after_the_cells_it_reads(tmp_path: Path, workers: int) -> None:
    cells = [{"suite": "s", "name": "train", "params": {}, "after": []},
             {"suite": "s", "name": "final", "params": {}, "after": ["train"]},
             {"suite": "s", "name": "other", "params": {}, "after": []},
             {"suite": "s", "name": "kept", "params": {}, "after": ["not-in-this-run"]}]
    results: dict[str, dict[str, Any]] = {}
    order: list[str] = []
    LocalBackend(workers, fn=_needs_train).run(cells, str(tmp_path), lambda c: order.append(c["name"]),
                                               lambda c, r: results.__setitem__(c["name"], r))
    assert sorted(results) == ["final", "kept", "other", "train"]
    assert results["final"]["saw"] is True  # it waited for train, which 'other' did not
    assert order.index("final") > order.index("train")


def test_list_with_resume_counts_a_cell_by_its_latest_attempt(tmp_path: Path) -> None:
    from pitfleet.experiments.reproduce import describe_left

    out = tmp_path / "o"
    p = plan("tiny", ["fleet"])
    reproduce(p, out, workers=1, progress=False, report=False, log=lambda _line: None)
    path = out / "fleet.jsonl"
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    later = {**rows[0], "attempt": 1, "status": "failed", "error": "boom"}  # its ok row stays, but is not latest
    path.write_text(path.read_text() + json.dumps(later) + "\n")
    assert re.search(rf"fleet\s+1 of\s+{len(p.cells['fleet'])} cells left", describe_left(p, out, workers=1))
    outcome = reproduce(p, out, workers=1, progress=False, report=False, resume=True, log=lambda _line: None)
    assert outcome.ran == 1  # what the listing said
