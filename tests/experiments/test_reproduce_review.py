"""pitfleet reproduce and pitfleet report against hostile input: the defects a new user's review found (shifts of no
cycle, rows of another suite and budget in --out, KPIs no shift can have)."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pitfleet.errors import PitfleetError
from pitfleet.experiments import report as report_mod
from pitfleet.experiments import suites
from pitfleet.experiments.reproduce import plan, reproduce


def _quiet(_line: str) -> None:
    return None


def _fake_shift(kpis: dict[str, Any]) -> Any:
    def fake(params: dict[str, Any]) -> dict[str, Any]:
        return {"kpis": {"policy": params["policy"], "mine": params["mine"], "test_set": params["test_set"],
                         "seed": params["seed"], "hours": params["hours"], "trucks": params["trucks"], **kpis}}
    return fake


def test_a_shift_of_no_cycle_is_reported_not_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # a valid mine whose trucks finish no cycle in the shift (slow trucks, long repairs): no waiting per cycle
    monkeypatch.setattr(suites, "_shift", _fake_shift({"tons_delivered": 0.0, "cycles": 0, "wait_min_per_cycle": None,
                                                       "upper_bound_tons": 400.0, "task_completion": 0.0}))
    out = tmp_path / "out"
    reproduce(plan("tiny", ["fleet"]), out, workers=1, progress=False, report=False, log=_quiet)
    report_mod.write_report(out)  # the run's own rows are readable: --resume would only write the same row again
    assert "## Fleet-size sweep" in (out / "report.md").read_text()


def test_a_null_wait_is_refused_when_the_shift_has_cycles(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(suites, "_shift", _fake_shift({"tons_delivered": 10.0, "cycles": 3, "wait_min_per_cycle": None,
                                                       "upper_bound_tons": 400.0}))
    out = tmp_path / "out"
    reproduce(plan("tiny", ["fleet"]), out, workers=1, progress=False, report=False, log=_quiet)
    with pytest.raises(PitfleetError, match=r"^DIR: line 1 of .*fleet.jsonl: kpis.wait_min_per_cycle: None"):
        report_mod.write_report(out)


def test_rows_of_another_suite_in_out_are_refused_before_any_cell(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(suites, "_shift", _fake_shift({"tons_delivered": 10.0, "cycles": 3, "wait_min_per_cycle": 1.0,
                                                       "upper_bound_tons": 400.0}))
    out = tmp_path / "out"
    reproduce(plan("tiny", ["fleet"]), out, workers=1, progress=False, report=False, log=_quiet)
    with pytest.raises(PitfleetError, match=r"^--out: .* holds rows of a reproduction \(fleet.jsonl\); pass --resume"):
        reproduce(plan("smoke", ["dispatchers"]), out, workers=1, progress=False, report=False, log=_quiet)
    assert not (out / "dispatchers.jsonl").exists()
    # --resume with other suites at another budget: the folder would mix budgets, which the report refuses
    with pytest.raises(PitfleetError, match=r"^--out: .*fleet.jsonl holds rows of budget 'tiny', not 'smoke'; "
                                            r"pass --budget tiny"):
        reproduce(plan("smoke", ["dispatchers"]), out, workers=1, resume=True, progress=False, report=False,
                  log=_quiet)
    assert not (out / "dispatchers.jsonl").exists()
    # the same budget may add suites to a folder with --resume (the report reads them together)
    reproduce(plan("tiny", ["robustness"]), out, workers=1, resume=True, progress=False, report=False, log=_quiet)
    report_mod.write_report(out)
@pytest.mark.parametrize(("kpi", "value"), [("tons_delivered", -5000.0), ("tons_delivered", 1e308),
                                            ("cycles", -1), ("upper_bound_tons", -1.0),
                                            ("wait_min_per_cycle", -0.5), ("truck_utilisation", -0.2),
                                            ("litres_per_ton", 1e300)])
def test_a_kpi_no_shift_can_have_is_one_line(kpi: str, value: float, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    kpis: dict[str, Any] = {"tons_delivered": 10.0, "cycles": 3, "wait_min_per_cycle": 1.0, "upper_bound_tons": 400.0,
                            "truck_utilisation": 0.5, "litres_per_ton": 0.1}
    kpis[kpi] = value
    monkeypatch.setattr(suites, "_shift", _fake_shift(kpis))
    out = tmp_path / "out"
    reproduce(plan("tiny", ["fleet"]), out, workers=1, progress=False, report=False, log=_quiet)
    with pytest.raises(PitfleetError, match=rf"^DIR: line 1 of .*fleet.jsonl: kpis.{kpi}: .*out of range") as caught:
        report_mod.write_report(out)
    assert "\n" not in str(caught.value)
    assert json.loads((out / "fleet.jsonl").read_text().splitlines()[0])["kpis"][kpi] == value


@pytest.mark.parametrize("blocked", ["figures", "report.md", "report.html"])
def test_a_report_path_taken_is_refused_before_any_cell(blocked: str, tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    if blocked == "figures":
        (out / blocked).write_text("not a folder\n")
    else:
        (out / blocked).mkdir()
    with pytest.raises(PitfleetError, match=rf"^--out: .*{blocked} is a (file|folder), where the report's"):
        reproduce(plan("tiny", ["fleet"]), out, workers=1, progress=False, log=_quiet)
    assert not (out / "fleet.jsonl").exists()  # refused before the run, not after it


def test_list_with_a_mine_file_counts_that_mines_cells(tmp_path: Path) -> None:
    from pitfleet.errors import ConfigError
    from pitfleet.experiments.reproduce import describe
    from pitfleet.mine import preset
    from pitfleet.mine.files import save_mine

    own = tmp_path / "own.toml"
    save_mine(preset("simple", 1), own)
    text = describe(["tiny"], ["dispatchers"], mines=[str(own)])
    cells = len(plan("tiny", ["dispatchers"], [str(own)]).cells["dispatchers"])
    assert cells != len(plan("tiny", ["dispatchers"]).cells["dispatchers"])  # one file, not the three presets
    assert re.search(rf"dispatchers\s+{cells:,} cells", text), text
    with pytest.raises(ConfigError, match=r"^--mine .*nosuch.toml"):
        describe(["tiny"], ["dispatchers"], mines=[str(tmp_path / "nosuch.toml")])


@pytest.mark.parametrize("name", ["a|b.toml", "[x](javascript:location=name).toml", "<img src=x>.toml", "a`b.toml",
                                  "line\nbreak.toml"])
def test_a_mine_file_name_the_report_cannot_show_is_refused(name: str, tmp_path: Path) -> None:
    from pitfleet.errors import ConfigError
    from pitfleet.mine import preset
    from pitfleet.mine.files import save_mine

    path = tmp_path / name
    save_mine(preset("simple", 1), path)
    with pytest.raises(ConfigError, match=r"^--mine .*: its name holds .*; rename the file") as caught:
        plan("tiny", ["fleet"], [str(path)])
    assert "\n" not in str(caught.value)
    fine = tmp_path / "my mine_2 (v3).toml"  # spaces, underscores and parentheses are fine
    save_mine(preset("simple", 1), fine)
    assert plan("tiny", ["fleet"], [str(fine)]).cells["fleet"]


def test_the_html_report_links_only_into_its_folder() -> None:
    assert report_mod._inline("[replay.gif](replay.gif)") == '<a href="replay.gif">replay.gif</a>'
    assert "href" not in report_mod._inline("[x](javascript:location=name)")
    assert "href" not in report_mod._inline("[x](https://example.com/a)")


def test_a_folder_that_cannot_be_written_is_refused_before_any_cell(tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    out = tmp_path / "out"
    out.mkdir()
    real = os.access
    # a read-only mount, or a folder of someone else's (tests may run as root, who passes any chmod)
    monkeypatch.setattr(os, "access", lambda path, mode, *a, **k: False if Path(path) == out and mode & os.W_OK
                        else real(path, mode, *a, **k))
    with pytest.raises(PitfleetError, match=r"^--out: .*out is not writable; give a folder you can write to"):
        reproduce(plan("tiny", ["fleet"]), out, workers=1, progress=False, log=_quiet)
    assert list(out.iterdir()) == []  # not even a lock file
    with pytest.raises(PitfleetError, match=r"^DIR: .*out is not writable; give a folder you can write to"):
        report_mod.write_report(out)


def test_resume_after_editing_the_mine_file_says_so(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pitfleet.mine import preset
    from pitfleet.mine.files import save_mine

    monkeypatch.setattr(suites, "_shift", _fake_shift({"tons_delivered": 10.0, "cycles": 3, "wait_min_per_cycle": 1.0,
                                                       "upper_bound_tons": 400.0}))
    own = tmp_path / "own.toml"
    save_mine(preset("simple", 1), own)
    out = tmp_path / "out"
    reproduce(plan("tiny", ["fleet"], [str(own)]), out, workers=1, progress=False, report=False, log=_quiet)
    save_mine(preset("simple", 2), own)  # the same path, other contents
    with pytest.raises(PitfleetError, match=r"^--out: line 1 of .*fleet.jsonl holds rows of another grid \(grid: "
                                            r"mines other than this run's\); .*a --mine file edited since"):
        reproduce(plan("tiny", ["fleet"], [str(own)]), out, workers=1, resume=True, progress=False, report=False,
                  log=_quiet)


@pytest.mark.parametrize("name", ["report.md", "report.html"])
def test_someone_elses_report_file_in_out_is_not_overwritten(name: str, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(suites, "_shift", _fake_shift({"tons_delivered": 10.0, "cycles": 3, "wait_min_per_cycle": 1.0,
                                                       "upper_bound_tons": 400.0}))
    out = tmp_path / "out"
    out.mkdir()
    (out / name).write_text("my own notes\n")
    with pytest.raises(PitfleetError, match=rf"^--out: .*{name} is not a report of pitfleet reproduce; move it away"):
        reproduce(plan("tiny", ["fleet"]), out, workers=1, progress=False, log=_quiet)
    assert (out / name).read_text() == "my own notes\n" and not (out / "fleet.jsonl").exists()
    # a report of pitfleet's own is rewritten, by a run and by pitfleet report
    (out / name).unlink()
    reproduce(plan("tiny", ["fleet"]), out, workers=1, progress=False, log=_quiet)
    report_mod.write_report(out)
    assert (out / name).read_text() != "my own notes\n"


def test_a_learned_difference_of_seeds_that_act_alike_keeps_the_shifts_spread():
    """Two training seeds with the same shifts give a seed interval of 0; the paired difference's interval is
    then the pooled one over the shifts, so a claim cannot rest on ± 0 (the committed small report said
    "holds: +137 ± 0" for a difference whose shifts spread ±228)."""
    from pitfleet.experiments.report import Method
    from pitfleet.experiments.stats import mean_ci

    base = [{"test_set": 7, "seed": s, "tons_delivered": 1000.0} for s in range(6)]
    deltas = [300.0, -200.0, 150.0, -100.0, 250.0, -50.0]
    shifts = [{**b, "tons_delivered": b["tons_delivered"] + d} for b, d in zip(base, deltas, strict=True)]
    learned = Method("QMIX", True, {0: shifts, 1: [dict(s) for s in shifts]})
    heuristic = Method("auction", False, {0: base})
    mean, half = learned.diff(heuristic)
    pooled_mean, pooled_half = mean_ci(deltas * 2)
    assert mean == pytest.approx(pooled_mean) and half == pytest.approx(pooled_half) and half > 0
    apart = Method("QMIX", True, {0: shifts, 1: [{**s, "tons_delivered": s["tons_delivered"] + 500} for s in shifts]})
    seeds_mean, seeds_half = mean_ci([float(np.mean(deltas)), float(np.mean(deltas)) + 500])
    pooled_apart = mean_ci(deltas + [d + 500 for d in deltas])[1]
    assert apart.diff(heuristic) == pytest.approx((seeds_mean, max(seeds_half, pooled_apart)))


def test_a_study_verdict_that_the_pooled_interval_does_not_share_says_so():
    from types import SimpleNamespace

    from pitfleet.experiments.report import _pooled_note

    # seeds agree exactly (+0 ± 0: not worse, does not beat); shifts spread to -2% at the lower end
    row = SimpleNamespace(not_worse=True, beats=False, pooled=-100.0, pooled_ci=300.0, pairs=60)
    note = _pooled_note(row, 20_000.0)
    assert "pooled interval over 60 shifts" in note and "*not worse* does not hold" in note
    same = SimpleNamespace(not_worse=True, beats=False, pooled=0.0, pooled_ci=50.0, pairs=60)
    assert _pooled_note(same, 20_000.0) == ""
    assert _pooled_note(SimpleNamespace(not_worse=None, beats=None, pooled=0.0, pooled_ci=1.0, pairs=6), 1.0) == ""


def test_report_during_a_run_says_the_rows_are_partial(tmp_path, capsys):
    """``pitfleet report DIR`` while a reproduce run holds DIR's lock writes the report of the rows so far and
    says so; with no run holding it, it says nothing of the kind."""
    from pitfleet._io import ExclusiveLock
    from pitfleet.cli.main import main
    from pitfleet.experiments.reproduce import LOCK_NAME

    out = tmp_path / "out"
    assert main(["reproduce", "--budget", "tiny", "--suites", "dispatchers", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    assert "still writing" not in capsys.readouterr().out
    with ExclusiveLock(out / LOCK_NAME, "test"):  # a second lock object on the file is refused, as another
        assert main(["report", str(out)]) == 0  # process's would be
    printed = capsys.readouterr().out
    assert f"pitfleet reproduce (pid {os.getpid()}) is still writing this folder" in printed
