"""The learning study: its grid, a tiny study end to end, resumption, the report's numbers and bad settings."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from pitfleet.errors import ConfigError, PitfleetError
from pitfleet.experiments.learning import (
    BUDGETS,
    RECIPES,
    Recipe,
    describe_plan,
    load_recipes,
    plan_study,
    run_study,
    study_report,
)
from pitfleet.experiments.suites import BUDGETS as REPRODUCE_BUDGETS
from pitfleet.experiments.suites import learn_config
from pitfleet.learn.config import LearnConfig

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "learning_study.py"


def t_interval(values: list[float]) -> tuple[float, float]:
    """Mean and 95% t half-width, by hand."""
    x = np.asarray(values, dtype=float)
    return float(x.mean()), float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))


# -- the grid --------------------------------------------------------------------------------------------------


def test_full_budget_is_the_issues_22_runs() -> None:
    plan = plan_study("full")
    assert [c.name for c in plan.cells] == ["simple-6", "moderate-10", "difficult-16"]
    counts: dict[tuple[str, str], int] = {}
    for run in plan.runs:
        counts[(run.cell.name, run.recipe)] = counts.get((run.cell.name, run.recipe), 0) + 1
    assert counts == {("simple-6", "qmix"): 3, ("simple-6", "gmm_qmix"): 3, ("moderate-10", "qmix"): 3,
                      ("moderate-10", "gmm_qmix"): 3, ("difficult-16", "qmix"): 5, ("difficult-16", "gmm_qmix"): 5}
    assert len(plan.runs) == 22 and plan.minutes == 15.0 and plan.steps == 0
    cfg = plan.config(plan.runs[0])
    assert cfg.eval_test_sets == (1, 2, 3, 4, 5, 6) and cfg.eval_seeds == tuple(range(10, 20))
    assert cfg.eval_hours == 8.0 and cfg.threads == 1 and cfg.max_minutes == 15.0
    assert plan.budget.report_sets == (7, 8, 9, 10, 11, 12) and plan.budget.report_seeds == tuple(range(10))
    # rollout decides within the real-time budget at these fleets, so the bar's best heuristic may be it
    assert {"rollout", "rollout_auction", "random", "sptf"} <= set(plan.heuristics)
    small = plan_study("small").heuristics  # costly; the shorter budgets leave the rollouts out
    assert "rollout" not in small and "rollout_auction" not in small and "auction" in small
    assert plan.estimate()[0]["est_s"] > plan_study("full", heuristics=[
        n for n in plan.heuristics if "rollout" not in n]).estimate()[0]["est_s"] * 5  # and the estimate knows it


def test_default_prior_candidates_follow_the_budgets_heuristics() -> None:
    """The default recipe lists both lookaheads among its prior candidates; a budget that leaves them out of its
    heuristics leaves them out of the candidates too, and a recipe that names its candidates keeps them."""
    assert {"rollout", "rollout_auction"} <= set(LearnConfig().prior_candidates)
    full = plan_study("full")
    assert full.config(full.runs[0]).prior_candidates == LearnConfig().prior_candidates
    small = plan_study("small")
    assert small.config(small.runs[0]).prior_candidates == ("sptf", "auction", "lp_dispatch")
    # a lookahead the study's --heuristics leave out is no candidate either: without its rows every run would
    # simulate it on the whole selection grid (120 lookahead shifts of 8 hours at full) before training
    fast = plan_study("full", heuristics=["sptf", "auction", "lp_dispatch"])
    assert fast.config(fast.runs[0]).prior_candidates == ("sptf", "auction", "lp_dispatch")
    one = plan_study("full", heuristics=["sptf", "auction", "lp_dispatch", "rollout"])
    assert one.config(one.runs[0]).prior_candidates == ("sptf", "auction", "lp_dispatch", "rollout")
    # a budget that leaves the lookaheads out keeps them out, whatever --heuristics add (a study begun with the
    # earlier default resumes with the same candidates)
    more = plan_study("small", heuristics=["sptf", "auction", "lp_dispatch", "rollout"])
    assert more.config(more.runs[0]).prior_candidates == ("sptf", "auction", "lp_dispatch")
    named = plan_study("small", recipes=["mine"], extra_recipes={
        "mine": Recipe("mine", {"algo": "qmix", "prior_candidates": ["rollout", "sptf"]}, "")})
    assert named.config(named.runs[0]).prior_candidates == ("rollout", "sptf")
    # the estimate knows that a cell's first run with a lookahead prior asks it on both grids
    items = {item["item"]: item["est_s"] for item in full.estimate()}
    first, later = items["difficult-16 qmix-seed0"], items["difficult-16 qmix-seed1"]
    assert first - later > 120 * 16 * 8 * 0.1 and later == items["difficult-16 gmm_qmix-seed0"]
    # the reproduce training suite's learners start from the fast heuristics at every budget (its runs are long)
    for budget in ("small", "full"):
        cfg = learn_config({"algo": "qmix", "seed": 0}, REPRODUCE_BUDGETS[budget], 100)
        assert cfg.prior_candidates == ("sptf", "auction", "lp_dispatch")
    cfg = learn_config({"algo": "qmix", "seed": 0, "settings": {"prior_candidates": ["rollout"]}},
                       REPRODUCE_BUDGETS["full"], 100)
    assert cfg.prior_candidates == ("rollout",)


def test_screen_budget_and_subsets() -> None:
    screen = plan_study("screen")
    assert [(r.cell.name, r.recipe, r.seed) for r in screen.runs] == [
        ("difficult-16", rec, s) for rec in ("qmix_plain", "qmix_prior") for s in range(3)]
    assert screen.config(screen.runs[3]).prior == "sptf" and screen.config(screen.runs[0]).prior == "none"
    sub = plan_study("full", cells=["moderate-10", "simple-10"], recipes=["qmix_prior"], seeds=[4, 7], steps=500)
    assert [(r.cell.name, r.seed) for r in sub.runs] == [("moderate-10", 4), ("moderate-10", 7),
                                                         ("simple-10", 4), ("simple-10", 7)]
    assert sub.steps == 500 and sub.minutes == 0.0 and sub.config(sub.runs[0]).steps == 500
    both = plan_study("screen", minutes=2, steps=100)
    assert both.config(both.runs[0]).max_minutes == 2.0 and both.config(both.runs[0]).steps == 100
    with_rollout = plan_study("tiny", heuristics=["sptf", "rollout"])
    assert with_rollout.heuristics == ("sptf", "rollout", "random")


def test_estimate_counts_every_item() -> None:
    plan = plan_study("full")
    items = plan.estimate()
    assert len(items) == 3 + 22
    assert items[0]["shifts"] == len(plan.heuristics) * (60 + 60)
    assert all(item["est_s"] > 0 for item in items)
    # a 15-minute run costs at least its budget
    assert all(item["est_s"] >= 15 * 60 for item in items[3:])


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"budget": "huge"}, ["--budget", "huge"]),
    ({"cells": ["moderate"]}, ["--cells", "moderate"]),
    ({"cells": ["hard-10"]}, ["--cells", "hard-10"]),
    ({"cells": ["simple-0"]}, ["--cells", "simple-0"]),
    ({"recipes": ["qmix_priorr"]}, ["--recipes", "qmix_priorr"]),
    ({"recipes": ["qmix", "qmix"]}, ["--recipes", "twice"]),
    ({"heuristics": ["spft"]}, ["heuristics", "spft"]),
    ({"minutes": 0.0}, ["--minutes"]),
    ({"minutes": float("nan")}, ["--minutes"]),
    ({"steps": 0}, ["--steps"]),
])
def test_bad_study_settings_are_one_error(kwargs: dict, words: list[str]) -> None:
    budget = kwargs.pop("budget", "tiny")
    with pytest.raises(PitfleetError) as err:
        plan_study(budget, **kwargs)
    text = str(err.value)
    assert "\n" not in text and all(w in text for w in words), text


def test_bad_recipe_setting_is_one_error() -> None:
    bad = {"typo": Recipe("typo", {"algo": "qmix", "prio": "sptf"})}
    with pytest.raises(ConfigError, match=r"recipe typo: unknown key 'prio'; did you mean prior\?"):
        plan_study("tiny", recipes=["typo"], extra_recipes=bad)
    value = {"v": Recipe("v", {"algo": "qmix", "prior": "lpp"})}
    with pytest.raises(ConfigError, match=r"prior: must be one of"):
        plan_study("tiny", recipes=["v"], extra_recipes=value)
    protocol = {"p": Recipe("p", {"algo": "qmix", "eval_seeds": [0]})}
    with pytest.raises(ConfigError, match=r"recipe p: eval_seeds is set by the study"):
        plan_study("tiny", recipes=["p"], extra_recipes=protocol)


def test_recipe_file(tmp_path: Path) -> None:
    path = tmp_path / "recipes.toml"
    path.write_text('[qmix_beta2]\nalgo = "qmix"\nprior = "sptf"\nprior_beta = 2.0\n', encoding="utf-8")
    plan = plan_study("tiny", recipes=["qmix_beta2"], extra_recipes=load_recipes(path))
    assert plan.config(plan.runs[0]).prior_beta == 2.0
    path.write_text("[broken\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"--recipe-file: .* is not UTF-8 TOML"):
        load_recipes(path)
    with pytest.raises(ConfigError, match="does not exist"):
        load_recipes(tmp_path / "missing.toml")


def _script_main():
    import importlib.util

    spec = importlib.util.spec_from_file_location("learning_study_script", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_script_errors_are_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    main = _script_main()
    bad = tmp_path / "bad.toml"
    bad.write_text('[mine]\nalgo = "qmix"\nbatch_size = 0\n', encoding="utf-8")
    assert main(["run", str(tmp_path / "s"), "--recipe-file", str(bad), "--recipes", "mine", "--budget", "tiny"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "batch_size" in err and "Traceback" not in err
    assert main(["run", str(tmp_path / "s"), "--budget", "tiny", "--seeds", "3-1"]) == 2
    assert "--seeds" in capsys.readouterr().err
    assert main(["report", str(tmp_path)]) == 2
    assert "holds no study" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()
    assert main(["run", str(tmp_path / "s"), "--budget", "full", "--list"]) == 0
    out = capsys.readouterr().out
    assert "22 runs of 15 min" in out and "difficult-16 gmm_qmix-seed4" in out
    assert "wall time at --workers 2" in out and not (tmp_path / "s").exists()


@pytest.mark.slow
def test_script_as_a_process(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    done = subprocess.run([sys.executable, str(SCRIPT), "run", str(tmp_path / "s"), "--recipes", "qmix_priorr"],
                          capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "--recipes: unknown recipe 'qmix_priorr'" in done.stderr


# -- a tiny study end to end -----------------------------------------------------------------------------------


def _rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("study") / "tiny"
    plan = plan_study("tiny", seeds=[0, 1])
    results = run_study(plan, out, workers=1, log=lambda line: None)
    assert [r["status"] for r in results] == ["ran", "ran", "ran"]
    return out


def test_tiny_study_runs_end_to_end(tiny_study: Path) -> None:
    cell = tiny_study / "simple-3"
    assert json.loads((tiny_study / "study.json").read_text())["budget"] == "tiny"
    heur = _rows(cell / "heuristics-report.jsonl")
    plan = plan_study("tiny")
    assert {r["policy"] for r in heur} == set(plan.heuristics)
    assert all(r["trucks"] == 3 and r["test_set"] == 7 and r["seed"] == 0 and r["hours"] == 1.0 for r in heur)
    assert {r["test_set"] for r in _rows(cell / "heuristics-select.jsonl")} == {1}
    for seed in (0, 1):
        rows = _rows(cell / f"qmix_plain-seed{seed}.jsonl")
        assert [(r["checkpoint"], r["train_seed"], r["recipe"]) for r in rows] == [
            ("best", seed, "qmix_plain"), ("last", seed, "qmix_plain")]
        assert (cell / f"qmix_plain-seed{seed}" / "checkpoints" / "best.pt").is_file()


def test_tiny_report_matches_its_rows(tiny_study: Path) -> None:
    cell_dir = tiny_study / "simple-3"
    report = study_report(tiny_study)
    (cell,) = report.cells
    heur = _rows(cell_dir / "heuristics-report.jsonl")
    best = max(heur, key=lambda r: r["tons_delivered"])
    assert cell.best_tons == best["tons_delivered"]
    assert cell.upper_bound_tons == pytest.approx(best["upper_bound_tons"])
    learned = [_rows(cell_dir / f"qmix_plain-seed{s}.jsonl") for s in (0, 1)]
    diffs = [next(r for r in rows if r["checkpoint"] == "best")["tons_delivered"] - cell.best_tons
             for rows in learned]
    mean, half = t_interval(diffs)
    (row,) = [r for r in cell.learners if r.checkpoint == "best"]
    assert row.seeds == [0, 1] and row.pairs == 2
    assert row.diff == pytest.approx(mean) and (row.diff_ci == pytest.approx(half) or (half == 0 == row.diff_ci))
    assert row.not_worse == (mean - half > -0.01 * cell.best_tons)
    select = _rows(cell_dir / "heuristics-select.jsonl")
    assert cell.random_select_tons == next(r["tons_delivered"] for r in select if r["policy"] == "random")
    assert len(cell.quality_times) == 2
    text = report.to_markdown()
    assert "### simple-3 (3 trucks)" in text and f"{mean:+,.0f}" in text
    assert json.loads(report.to_json())["cells"][0]["best_heuristic"] == cell.best_heuristic


def test_resume_skips_finished_items(tiny_study: Path) -> None:
    files = sorted(p for p in tiny_study.rglob("*") if p.is_file() and p.suffix in (".jsonl", ".pt", ".csv"))
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in files}
    with pytest.raises(PitfleetError, match="holds a study; pass --resume"):
        run_study(plan_study("tiny", seeds=[0, 1]), tiny_study, workers=1, log=lambda line: None)
    results = run_study(plan_study("tiny", seeds=[0, 1]), tiny_study, workers=1, resume=True, log=lambda line: None)
    assert [r["status"] for r in results] == ["kept", "kept", "kept"]
    assert {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in files} == before
    with pytest.raises(PitfleetError, match=r"--resume: .* another heuristics"):
        run_study(plan_study("tiny", seeds=[0, 1], heuristics=["sptf"]), tiny_study, workers=1, resume=True,
                  log=lambda line: None)


def test_the_dry_run_with_resume_counts_only_what_is_left(tiny_study: Path, tmp_path: Path) -> None:
    import shutil

    from pitfleet.experiments.learning import describe_plan, heuristic_s_per_truck_hour, items_left

    plan = plan_study("tiny", seeds=[0, 1])
    assert set(items_left(plan, tiny_study).values()) == {0.0}
    listed = describe_plan(plan, 1, root=tiny_study)
    assert listed.count("  done") == 3 and "total left ~0.00 core-hours" in listed, listed
    out = tmp_path / "s"
    shutil.copytree(tiny_study, out)
    rows = out / "simple-3" / "qmix_plain-seed1.jsonl"
    rows.write_text(rows.read_text().splitlines(keepends=True)[0])  # its evaluation cut short
    left = items_left(plan, out)
    assert left["simple-3 heuristics"] == left["simple-3 qmix_plain-seed0"] == 0.0
    assert 0 < left["simple-3 qmix_plain-seed1"] < plan.estimate()[2]["est_s"]  # the evaluation only
    assert describe_plan(plan, 1, root=out).count("  done") == 2
    select = out / "simple-3" / "heuristics-select.jsonl"
    kept = [line for line in select.read_text().splitlines(keepends=True) if '"policy": "sptf"' not in line]
    select.write_text("".join(kept))  # one heuristic's selection rows lost: only they are left to run
    part = items_left(plan, out)["simple-3 heuristics"]
    b = plan.budget
    shifts = len(b.select_sets) * len(b.select_seeds)
    assert part == pytest.approx(shifts * heuristic_s_per_truck_hour("sptf") * 3 * b.hours)
    assert 0 < part < plan.estimate()[0]["est_s"]
    with pytest.raises(PitfleetError, match=r"--resume: .* another heuristics"):
        items_left(plan_study("tiny", seeds=[0, 1], heuristics=["sptf"]), out)
    with pytest.raises(PitfleetError, match=r"^DIR: .* holds no study"):
        items_left(plan, tmp_path / "none")
    with pytest.raises(PitfleetError, match=r"^DIR: .*study\.json is a file; give the folder of a study$"):
        items_left(plan, out / "study.json")


def test_resume_finishes_an_interrupted_evaluation(tmp_path: Path) -> None:
    out = tmp_path / "s"
    plan = plan_study("tiny")
    run_study(plan, out, workers=1, log=lambda line: None)
    rows_path = out / "simple-3" / "qmix_plain-seed0.jsonl"
    full = rows_path.read_text(encoding="utf-8").splitlines(keepends=True)
    rows_path.write_text(full[0] + full[1][:20], encoding="utf-8")  # one row, then a line cut off by a kill
    assert study_report(out).cells[0].incomplete == ["qmix_plain-seed0/last"]
    run_study(plan, out, workers=1, resume=True, log=lambda line: None)
    assert [json.loads(line)["checkpoint"] for line in rows_path.read_text().splitlines()] == ["best", "last"]
    assert study_report(out).cells[0].incomplete == []


def test_a_new_study_never_replaces_a_run_already_there(tmp_path: Path) -> None:
    out = tmp_path / "s"
    run_dir = out / "simple-3" / "qmix_plain-seed0"
    run_dir.mkdir(parents=True)
    (run_dir / "config.toml").write_text('algo = "qmix"\n', encoding="utf-8")
    with pytest.raises(PitfleetError, match="already holds a run"):
        run_study(plan_study("tiny"), out, workers=1, log=lambda line: None)
    assert (run_dir / "config.toml").read_text(encoding="utf-8") == 'algo = "qmix"\n'


# -- the report on rows written by hand ------------------------------------------------------------------------


def _row(policy: str, test_set: int, seed: int, tons: float, **extra: object) -> dict:
    return {"policy": policy, "mine": "moderate", "test_set": test_set, "seed": seed, "hours": 8.0, "trucks": 10,
            "tons_delivered": tons, "upper_bound_tons": 100.0, "revision": "abc1234", **extra}


def test_report_statistics_by_hand(tmp_path: Path) -> None:
    """Two heuristics, three seeds of one recipe on a 2 x 2 grid: every number of the table, by hand."""
    root = tmp_path / "study"
    cell = root / "moderate-10"
    cell.mkdir(parents=True)
    protocol = {"budget": "test", "report_sets": [7, 8], "report_seeds": [0, 1], "select_sets": [1],
                "select_seeds": [10], "hours": 8.0}
    (root / "study.json").write_text(json.dumps(protocol))
    keys = [(7, 0), (7, 1), (8, 0), (8, 1)]
    sptf = dict(zip(keys, [60.0, 62.0, 58.0, 64.0], strict=True))
    greedy = dict(zip(keys, [50.0, 51.0, 49.0, 52.0], strict=True))
    rows = [_row("sptf", t, s, v) for (t, s), v in sptf.items()] + [_row("greedy", t, s, v)
                                                                     for (t, s), v in greedy.items()]
    (cell / "heuristics-report.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (cell / "heuristics-select.jsonl").write_text(json.dumps(_row("random", 1, 10, 40.0)) + "\n"
                                                  + json.dumps(_row("sptf", 1, 10, 55.0)) + "\n")
    learned = {0: [61.0, 61.5, 57.0, 63.0], 1: [59.0, 63.0, 59.0, 65.5], 2: [60.5, 60.0, 58.5, 62.0]}
    for seed, values in learned.items():
        lines = [_row(f"r/seed{seed}/best", t, s, v, checkpoint="best", recipe="r", train_seed=seed,
                      prior_gate=[0.25, 4.0, 0.0][seed])
                 for (t, s), v in zip(keys, values, strict=True)]
        (cell / f"r-seed{seed}.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    run_dir = cell / "r-seed0"
    run_dir.mkdir()
    (run_dir / "metrics.csv").write_text(
        "step,episodes,updates,epsilon,return,tons,loss,q_taken,grad_norm,eval_tons,wall_s\n"
        "100,1,0,1.0,0,0,,,,30.0,60.0\n200,2,1,0.9,0,0,0.1,0,0,,90.0\n300,3,2,0.8,0,0,0.1,0,0,45.0,120.0\n"
        "400,4,3,0.7,0,0,0.1,0,0,55.0,180.0\n")
    (cell_report,) = study_report(root).cells
    assert cell_report.best_heuristic == "sptf" and cell_report.best_tons == 61.0
    assert [h["policy"] for h in cell_report.heuristics] == ["sptf", "greedy"]
    (row,) = cell_report.learners
    seed_diffs = [float(np.mean([v - sptf[k] for k, v in zip(keys, values, strict=True)]))
                  for values in learned.values()]
    mean, half = t_interval(seed_diffs)
    assert row.diff == pytest.approx(mean) and row.diff_ci == pytest.approx(half)
    assert row.diff_pct == pytest.approx(100 * mean / 61.0)
    pooled = [v - sptf[k] for values in learned.values() for k, v in zip(keys, values, strict=True)]
    p_mean, p_half = t_interval(pooled)
    assert row.pooled == pytest.approx(p_mean) and row.pooled_ci == pytest.approx(p_half) and row.pairs == 12
    assert row.tons == pytest.approx(np.mean([np.mean(v) for v in learned.values()]))
    assert row.tons_sd == pytest.approx(np.std([np.mean(v) for v in learned.values()], ddof=1))
    assert row.not_worse == (mean - half > -0.61) and row.beats == (mean - half > 0)
    assert cell_report.upper_bound_tons == 100.0
    (qt,) = cell_report.quality_times
    assert (qt.recipe, qt.seed, qt.steps) == ("r", 0, 400)
    assert qt.passes_random_min == 2.0 and qt.reaches_best_min == 3.0 and qt.wall_min == 3.0
    text = study_report(root).to_markdown()
    assert f"{mean:+,.0f} ± {half:,.0f}" in text and "| r | 0 | 400 | 3.0 | 2 | 2.0 | 3.0 |" in text
    assert row.gates == [0.25, 4.0, 0.0] and "r (best, 3 seeds; gate 0.25, 4, 0)" in text


def test_report_of_a_folder_without_a_study(tmp_path: Path) -> None:
    with pytest.raises(PitfleetError, match="holds no study"):
        study_report(tmp_path)


def test_every_budget_and_recipe_plans() -> None:
    for budget in BUDGETS:
        plan = plan_study(budget, recipes=list(RECIPES))
        assert {r.recipe for r in plan.runs} == set(RECIPES)


def test_the_dry_runs_wall_time_is_the_schedule_of_its_items() -> None:
    from pitfleet.experiments.learning import makespan

    assert makespan([60.0, 10.0, 10.0], 2) == 60.0  # never less than the longest item
    assert makespan([10.0] * 4, 2) == 20.0  # nor than the total over the workers
    assert makespan([10.0, 10.0, 30.0], 2) == 40.0  # the third item waits for a free worker
    assert makespan([5.0, 7.0], 64) == 7.0
    assert makespan([], 2) == 0.0


def test_the_dry_run_at_many_workers_is_no_shorter_than_one_run(capsys: pytest.CaptureFixture[str]) -> None:
    main = _script_main()
    assert main(["run", "unused", "--budget", "full", "--cells", "difficult-16", "--seeds", "0", "--recipes",
                 "qmix", "--workers", "16", "--list"]) == 0
    out = capsys.readouterr().out
    hours = float(out.rsplit("h of wall time", 1)[0].rsplit("~", 1)[1])
    assert hours >= 0.25  # a 15-minute training alone


def test_the_ablation_block_reads_each_study_as_its_report_does(tiny_study: Path, tmp_path: Path) -> None:
    import shutil

    from pitfleet.experiments.docs import update_docs

    docs = tmp_path / "results"
    (docs / "data").mkdir(parents=True)
    for name in ("a", "b"):
        shutil.copytree(tiny_study, docs / "data" / name)
    marker = ('<!-- generated: ablation source=data/a,data/b labels="the recipe,the same again" cell=simple-3 '
              'date=2026-12-21 -->\n<!-- end generated -->\n')
    (docs / "page.md").write_text(marker, encoding="utf-8")
    update_docs(docs)
    text = (docs / "page.md").read_text(encoding="utf-8")
    (cell,) = study_report(tiny_study).cells
    rows = {r.checkpoint: r for r in cell.learners}
    for label, folder in (("the recipe", "a"), ("the same again", "b")):
        line = next(x for x in text.splitlines() if x.startswith(f"| {label} |"))
        assert f"[{folder}](data/{folder}/)" in line and "qmix_plain, seeds 0, 1" in line
        assert f"{rows['best'].diff_pct:+.2f}" in line and f"{rows['last'].diff_pct:+.2f}" in line
        assert f"vs `{cell.best_heuristic}`" in line
    marker = marker.replace('labels="the recipe,the same again"', 'labels="one"')
    (docs / "page.md").write_text(marker, encoding="utf-8")
    with pytest.raises(PitfleetError, match="labels names 1 variants for 2 study folders"):
        update_docs(docs)
    (docs / "page.md").write_text(marker.replace('labels="one"', 'labels="x,y"').replace("simple-3", "moderate-10"),
                                  encoding="utf-8")
    with pytest.raises(PitfleetError, match="has no finished cell moderate-10; it has simple-3"):
        update_docs(docs)


@pytest.mark.parametrize("workers", ["0", "-3", "65", "1000000000"])
def test_the_dry_run_refuses_the_workers_the_run_refuses(workers: str, capsys: pytest.CaptureFixture[str]) -> None:
    main = _script_main()
    assert main(["run", "unused", "--budget", "tiny", "--list", "--workers", workers]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    (line,) = captured.err.splitlines()
    assert "--workers: must be 1 to 64" in line and workers in line


def _ablation_page(tiny_study: Path, tmp_path: Path, labels: str, sources: str = "data/a,data/b") -> Path:
    import shutil

    docs = tmp_path / "results"
    (docs / "data").mkdir(parents=True)
    for name in ("a", "b"):
        shutil.copytree(tiny_study, docs / "data" / name)
    (docs / "data" / "rows").mkdir()
    (docs / "page.md").write_text(f'<!-- generated: ablation source={sources} labels="{labels}" cell=simple-3 '
                                  'date=2026-12-21 -->\n<!-- end generated -->\n', encoding="utf-8")
    return docs


def test_an_ablation_label_with_a_bar_stays_in_its_column(tiny_study: Path, tmp_path: Path) -> None:
    from pitfleet.experiments.docs import update_docs

    docs = _ablation_page(tiny_study, tmp_path, "with|bar,plain")
    update_docs(docs)
    rows = [x for x in (docs / "page.md").read_text(encoding="utf-8").splitlines() if x.startswith("| with")]
    assert len(rows) == 1 and rows[0].startswith("| with\\|bar | [a]")
    assert rows[0].replace("\\|", "").count("|") == 6  # five columns


@pytest.mark.parametrize("labels", [",", " ,x", "x, "])
def test_an_empty_ablation_label_is_named_as_empty(labels: str, tiny_study: Path, tmp_path: Path) -> None:
    from pitfleet.experiments.docs import update_docs

    docs = _ablation_page(tiny_study, tmp_path, labels)
    with pytest.raises(PitfleetError, match=r"labels=.* has an empty item; give one label per folder"):
        update_docs(docs)


def test_an_ablation_folder_that_is_not_a_study_is_named_inside_the_results(tiny_study: Path,
                                                                              tmp_path: Path) -> None:
    from pitfleet.experiments.docs import update_docs

    docs = _ablation_page(tiny_study, tmp_path, "x,y", sources="data/a,data/rows")
    with pytest.raises(PitfleetError) as err:
        update_docs(docs)
    assert "data/rows is not a study folder (it has no study.json)" in str(err.value)
    assert str(tmp_path) not in str(err.value)


def test_a_study_block_folder_that_is_not_a_study_is_named_inside_the_results(tmp_path: Path) -> None:
    from pitfleet.experiments.docs import update_docs

    docs = tmp_path / "results"
    (docs / "data" / "rows").mkdir(parents=True)
    (docs / "page.md").write_text("# p\n\n<!-- generated: study source=data/rows date=2026-12-24 -->\n"
                                  "<!-- end generated -->\n", encoding="utf-8")
    with pytest.raises(PitfleetError) as err:
        update_docs(docs)
    assert "data/rows is not a study folder (it has no study.json)" in str(err.value)
    assert str(tmp_path) not in str(err.value) and "DIR" not in str(err.value)


def test_a_study_json_that_is_not_an_object_is_one_line(tmp_path: Path) -> None:
    from pitfleet.experiments.learning import items_left

    out = tmp_path / "s"
    out.mkdir()
    (out / "study.json").write_text("[1]\n", encoding="utf-8")
    plan = plan_study("tiny")
    for call in (lambda: items_left(plan, out), lambda: study_report(out)):
        with pytest.raises(PitfleetError, match=r"study\.json is not a study's protocol \(not a JSON object\)"):
            call()


def test_the_dry_run_with_resume_counts_a_run_without_checkpoint_whole(tmp_path: Path) -> None:
    from pitfleet.experiments.learning import items_left
    from pitfleet.learn.run_dir import METRICS

    plan = plan_study("tiny")
    out = tmp_path / "s"
    run = plan.runs[0]
    run_dir = out / run.cell.name / run.folder
    run_dir.mkdir(parents=True)
    (out / "study.json").write_text(json.dumps(plan.protocol()), encoding="utf-8")
    row = {name: "" for name in METRICS} | {"step": "10", "wall_s": "0.3"}
    (run_dir / "metrics.csv").write_text(",".join(METRICS) + "\n" + ",".join(row[n] for n in METRICS) + "\n",
                                         encoding="utf-8")
    name = f"{run.cell.name} {run.folder}"
    whole = {i["item"]: i["est_s"] for i in plan.estimate()}[name]
    assert items_left(plan, out)[name] == whole  # stopped before its first checkpoint: it starts again
    (run_dir / "checkpoints").mkdir()
    (run_dir / "checkpoints" / "last.pt").write_bytes(b"")
    assert items_left(plan, out)[name] == pytest.approx(whole - 0.3)  # resumed: its training time is done


def test_a_damaged_study_in_a_docs_block_is_named_inside_the_results(tmp_path: Path) -> None:
    from pitfleet.experiments.docs import update_docs

    docs = tmp_path / "results"
    study = docs / "data" / "rows"
    (study / "simple-3").mkdir(parents=True)
    (docs / "page.md").write_text("# p\n\n<!-- generated: study source=data/rows date=2026-12-24 -->\n"
                                  "<!-- end generated -->\n", encoding="utf-8")
    (study / "study.json").write_text('{"bu', encoding="utf-8")
    with pytest.raises(PitfleetError) as err:
        update_docs(docs)
    assert "data/rows/study.json cannot be read" in str(err.value)
    assert str(tmp_path) not in str(err.value) and "DIR" not in str(err.value)
    (study / "study.json").write_text(json.dumps(plan_study("tiny").protocol()), encoding="utf-8")
    (study / "simple-3" / "heuristics-report.jsonl").write_text("{bad\n", encoding="utf-8")
    with pytest.raises(PitfleetError) as err:
        update_docs(docs)
    assert "line 1 of data/rows/simple-3/heuristics-report.jsonl is not JSON" in str(err.value)
    assert str(tmp_path) not in str(err.value) and "report:" not in str(err.value)


def test_resuming_a_study_of_older_default_heuristics_names_the_flag_that_continues_it(tmp_path: Path) -> None:
    from pitfleet.experiments.learning import check_study

    plan = plan_study("full")
    assert "rollout" in plan.heuristics
    protocol = plan.protocol()
    old = [n for n in protocol["heuristics"] if n != "rollout"]  # a full study started before rollout joined
    (tmp_path / "study.json").write_text(json.dumps({**protocol, "heuristics": old}), encoding="utf-8")
    with pytest.raises(PitfleetError, match=r"another heuristics") as err:
        check_study(plan, tmp_path, True)
    named = re.search(r"pass --heuristics (\S+), or give another folder$", str(err.value))
    assert named is not None, str(err.value)
    given = named.group(1).split(",")
    assert given == old
    assert check_study(plan_study("full", heuristics=given), tmp_path, True)  # the flag it names continues it
    (tmp_path / "study.json").write_text(json.dumps({**protocol, "budget": "small"}), encoding="utf-8")
    with pytest.raises(PitfleetError, match=r"another budget .*pass --budget small, or give another folder$"):
        check_study(plan, tmp_path, True)


def test_runs_start_after_their_cells_heuristics(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    """With several workers a cell's heuristics run first, on every worker, so a run's prior selection reads
    their selection rows instead of simulating each candidate itself."""
    recipe = Recipe("p", {"algo": "qmix", "prior": "sptf", "prior_candidates": ["sptf", "auction"]}, "")
    plan = plan_study("tiny", recipes=["p"], seeds=[0], extra_recipes={"p": recipe})
    lines: list[str] = []
    results = run_study(plan, tmp_path / "s", workers=2, log=lines.append)
    assert [r["item"] for r in results] == ["simple-3 heuristics", "simple-3 p-seed0"]
    assert [r["status"] for r in results] == ["ran", "ran"]
    out = capfd.readouterr().out
    (said,) = [line for line in out.splitlines() if "prior selection" in line]
    assert "(levels given)" in said and "choosing the prior" not in out
    assert "--workers 2" in describe_plan(plan, 2)


def test_the_estimate_reads_a_study_folders_selection_rows_for_the_lookahead_charge() -> None:
    """A cell whose selection rows choose a fast prior (simple-6: lp_dispatch) charges no lookahead to its first
    run; one whose rows choose a lookahead (moderate-10: rollout_auction) still does."""
    data = ROOT / "docs" / "results" / "data"
    simple = plan_study("full", cells=["simple-6"], seeds=[0])
    blind = {i["item"]: i["est_s"] for i in simple.estimate()}
    seen = {i["item"]: i["est_s"] for i in simple.estimate(data / "study-simple6-default-check-2026-12-24")}
    assert seen["simple-6 qmix-seed0"] < blind["simple-6 qmix-seed0"] - 60 * 6 * 8 * 0.1
    assert seen["simple-6 qmix-seed0"] == seen["simple-6 gmm_qmix-seed0"] == blind["simple-6 gmm_qmix-seed0"]
    moderate = plan_study("full", cells=["moderate-10"], seeds=[0])
    blind = {i["item"]: i["est_s"] for i in moderate.estimate()}
    seen = {i["item"]: i["est_s"] for i in moderate.estimate(data / "study-moderate10-rollout-auction-2026-12-24")}
    assert seen == blind
