"""End to end ``pitfleet evaluate``: rows per (policy, mine, test set, seed), CIs, processes, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pitfleet.experiments import EvalTask, evaluate, mean_ci, paired_difference

from .test_cli import assert_one_line_error, run_main


def test_evaluate_writes_one_row_per_shift_and_prints_a_table(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "220")  # the table is wide: keep its cells on one line
    code, out, err = run_main(["evaluate", "--policy", "greedy,sptf", "--mine", "simple", "--test-sets", "1,2",
                               "--seeds", "0-1", "--hours", "0.5", "--workers", "1", "--json", "rows.jsonl"], capsys)
    assert code == 0, err
    rows = [json.loads(line) for line in Path("rows.jsonl").read_text().splitlines()]
    assert len(rows) == 2 * 2 * 2
    assert {(r["policy"], r["test_set"], r["seed"]) for r in rows} == {
        (p, t, s) for p in ("greedy", "sptf") for t in (1, 2) for s in (0, 1)}
    for key in ("policy", "mine", "test_set", "seed", "tons_delivered", "cycles", "wait_min_per_cycle",
                "truck_utilisation", "shovel_utilisation", "litres_per_ton", "co2_kg_per_ton", "upper_bound_tons",
                "pct_of_upper_bound", "revision"):
        assert key in rows[0]
    assert "sptf" in out and "Δ tons vs greedy" in out and "% of bound" in out


def test_processes_give_the_same_rows_as_one_process():
    tasks = [EvalTask(p, "moderate", 2, s, 0.5, None) for p in ("random", "lp_dispatch") for s in (0, 1)]
    assert evaluate(tasks, workers=1) == evaluate(tasks, workers=2)


def test_paired_difference_and_ci_by_hand():
    mean, half = mean_ci([1.0, 2.0, 3.0])
    assert mean == 2.0 and half == pytest.approx(4.302652729911275 * 1.0 / 3 ** 0.5)
    rows = [{"policy": p, "mine": "m", "test_set": 1, "seed": s, "tons_delivered": v}
            for p, s, v in [("a", 0, 10.0), ("a", 1, 20.0), ("b", 0, 12.0), ("b", 1, 23.0)]]
    diff, half, n = paired_difference(rows, "b", "a")
    assert (diff, n) == (2.5, 2)
    assert half == pytest.approx(12.706204736174707 * 0.5)  # sd of (2, 3) is 0.707, / sqrt(2) = 0.5


@pytest.mark.parametrize(("argv", "phrases"), [
    (["--policy", "foo"], ("--policy", "foo")),
    (["--seeds", "x"], ("--seeds",)),
    (["--test-sets", "13"], ("--test-sets",)),
    (["--baseline", "auction"], ("--baseline", "auction")),
    (["--json", "rows.txt"], ("--json", ".jsonl")),
    (["--mine", "nowhere.toml"], ("nowhere.toml",)),
    (["--workers", "0"], ("--workers",)),
    (["--trucks", "100000000"], ("--trucks", "at most")),
    (["--seeds", "0-99999", "--test-sets", "1-12"], ("--seeds", "shifts asked for")),
])
def test_evaluate_bad_input_is_one_line_exit_2(tmp_path, capsys, monkeypatch, argv, phrases):
    monkeypatch.chdir(tmp_path)
    base = {"--policy": "greedy,sptf", "--mine": "simple", "--seeds": "0", "--test-sets": "1", "--hours": "0.2"}
    for flag, value in zip(argv[::2], argv[1::2], strict=True):
        base[flag] = value
    code, _, err = run_main(["evaluate", *[x for kv in base.items() for x in kv]], capsys)
    assert code == 2, err
    assert_one_line_error(err, *phrases)


def test_evaluate_a_mine_file_and_every_dispatcher_in_simulate(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "220")
    quarry = str(Path(__file__).resolve().parents[1] / "examples" / "small-quarry.toml")
    code, out, err = run_main(["evaluate", "--policy", "random,lp_dispatch", "--mine", quarry, "--seeds", "0-2",
                               "--hours", "1", "--workers", "1", "--baseline", "random", "--json", "q.jsonl"], capsys)
    assert code == 0, err
    rows = [json.loads(line) for line in Path("q.jsonl").read_text().splitlines()]
    assert len(rows) == 6 and all(r["test_set"] is None for r in rows)
    assert "mine file" in out and "Δ tons vs random" in out
    from pitfleet.dispatch import dispatcher_names

    for name in dispatcher_names():
        code, out, err = run_main(["simulate", "--mine", quarry, "--policy", name, "--hours", "0.5"], capsys)
        assert code == 0, err
        assert f"policy {name}" in out


def test_test_sets_are_refused_when_every_mine_is_a_file(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    quarry = str(Path(__file__).resolve().parents[1] / "examples" / "small-quarry.toml")
    code, _, err = run_main(["evaluate", "--policy", "greedy", "--mine", quarry, "--test-sets", "1-3"], capsys)
    assert code == 2
    assert_one_line_error(err, "--test-sets", "presets only")
