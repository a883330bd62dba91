"""End to end ``pitfleet evaluate``: rows per (policy, mine, test set, seed), CIs, processes, bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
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
    quarry = str(Path(__file__).resolve().parents[2] / "examples" / "small-quarry.toml")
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
    quarry = str(Path(__file__).resolve().parents[2] / "examples" / "small-quarry.toml")
    code, _, err = run_main(["evaluate", "--policy", "greedy", "--mine", quarry, "--test-sets", "1-3"], capsys)
    assert code == 2
    assert_one_line_error(err, "--test-sets", "presets only")


EVAL_ARGS = ["evaluate", "--policy", "greedy,sptf", "--mine", "simple", "--test-sets", "1,2", "--seeds", "0-2",
             "--hours", "0.3", "--workers", "1", "--json", "rows.jsonl"]


def test_an_existing_output_needs_resume_or_force(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("rows.jsonl").write_text("{}\n")
    code, _, err = run_main(EVAL_ARGS, capsys)
    assert code == 2
    assert_one_line_error(err, "--json", "rows.jsonl", "exists", "--resume", "--force")
    assert Path("rows.jsonl").read_text() == "{}\n"
    code, _, err = run_main([*EVAL_ARGS, "--force"], capsys)
    assert code == 0, err
    assert len(Path("rows.jsonl").read_text().splitlines()) == 12


def test_a_resumed_evaluation_prints_and_writes_what_an_uninterrupted_one_does(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "220")
    code, whole_out, err = run_main(EVAL_ARGS, capsys)
    assert code == 0, err
    whole = Path("rows.jsonl").read_bytes()
    lines = whole.splitlines(keepends=True)
    Path("rows.jsonl").write_bytes(b"".join(lines[:7]) + lines[7][:50])  # killed while writing the 8th row
    code, out, err = run_main([*EVAL_ARGS[:-3], "2", "--json", "rows.jsonl", "--resume"], capsys)
    assert code == 0, err
    assert "partial last line" in err
    assert Path("rows.jsonl").read_bytes() == whole
    assert out.splitlines()[:-1] == whole_out.splitlines()[:-1]  # the tables; then "wrote 12 rows (7 ...)"
    assert "wrote 12 rows (7 of them kept from before)" in out


@pytest.mark.parametrize(("change", "phrases"), [
    (["--hours", "0.4"], ("hours 0.3 in the file, 0.4 here",)),
    (["--seeds", "0-3"], ("seeds differ",)),
    (["--policy", "greedy,random"], ("policies differ",)),
    (["--trucks", "7"], ("trucks None in the file, 7 here",)),
])
def test_resuming_a_file_of_another_grid_is_refused(tmp_path, capsys, monkeypatch, change, phrases):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_main(EVAL_ARGS, capsys)
    assert code == 0, err
    before = Path("rows.jsonl").read_bytes()
    argv = [*EVAL_ARGS]
    if change[0] in argv:
        argv[argv.index(change[0]) + 1] = change[1]
    else:
        argv += change
    code, _, err = run_main([*argv, "--resume"], capsys)
    assert code == 2
    assert_one_line_error(err, "--json", "another grid", "--force", *phrases)
    assert Path("rows.jsonl").read_bytes() == before


def test_a_file_written_before_resumable_runs_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_main(EVAL_ARGS, capsys)
    assert code == 0, err
    rows = [json.loads(line) for line in Path("rows.jsonl").read_text().splitlines()]
    Path("rows.jsonl").write_text("".join(json.dumps({k: v for k, v in r.items() if k != "grid"}) + "\n"
                                          for r in rows))
    code, _, err = run_main([*EVAL_ARGS, "--resume"], capsys)
    assert code == 2
    assert_one_line_error(err, "--json", "not written by a resumable run", "--force")


def test_a_second_evaluate_on_the_same_output_is_refused_with_the_pid(tmp_path, capsys, monkeypatch):
    from pitfleet._io import ExclusiveLock

    monkeypatch.chdir(tmp_path)
    with ExclusiveLock(".rows.jsonl.lock", "a running evaluate"):
        code, _, err = run_main(EVAL_ARGS, capsys)
    assert code == 2
    assert_one_line_error(err, "--json", "rows.jsonl", f"in use by pid {os.getpid()}")
    assert not Path("rows.jsonl").exists()


@pytest.mark.parametrize(("argv", "phrases"), [
    (["--resume"], ("--resume", "--json")),
    (["--force"], ("--force", "--json")),
    (["--json", "r.jsonl", "--resume", "--force"], ("--force", "--resume")),
    (["--workers", "65"], ("--workers", "at most 64")),
])
def test_resume_force_and_workers_bad_input_is_one_line(tmp_path, capsys, monkeypatch, argv, phrases):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_main(["evaluate", "--policy", "greedy", "--mine", "simple", "--seeds", "0", "--hours", "0.2",
                             *argv], capsys)
    assert code == 2
    assert_one_line_error(err, *phrases)


# A grid long enough (10,000 one-hour shifts) to be running when it is stopped; the tests stop it within seconds.
LONG_RUN = ["evaluate", "--policy", "greedy", "--mine", "simple", "--test-sets", "1", "--seeds", "0-9999",
            "--hours", "1", "--workers", "2", "--json", "long.jsonl"]


def _start_long_run(cwd: Path):
    """The long evaluation in a subprocess, once it has written a row and both workers run; and the workers."""
    import psutil

    proc = subprocess.Popen([sys.executable, "-m", "pitfleet.cli", *LONG_RUN], cwd=cwd, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    rows = cwd / "long.jsonl"
    deadline = time.monotonic() + 30
    workers: list = []
    while time.monotonic() < deadline and proc.poll() is None:
        workers = psutil.Process(proc.pid).children(recursive=True)
        if len(workers) == 2 and rows.exists() and rows.stat().st_size > 0:
            return proc, workers
        time.sleep(0.05)
    for worker in workers:
        worker.kill()
    proc.kill()
    proc.wait(5)
    raise AssertionError(f"no row in the file while the evaluation ran (exit {proc.poll()}, {len(workers)} workers)")


def _alive(processes) -> list:
    import psutil

    alive = []
    for process in processes:
        try:
            if process.is_running() and process.status() != psutil.STATUS_ZOMBIE:
                alive.append(process)
        except psutil.NoSuchProcess:
            pass
    return alive


def _lock_is_free(path: Path) -> bool:
    from pitfleet._io import ExclusiveLock, OutputLockedError

    try:
        with ExclusiveLock(path, "rows"):
            return True
    except OutputLockedError:
        return False


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_killing_evaluate_kills_its_workers_and_frees_the_output(tmp_path, capsys, monkeypatch, sig):
    monkeypatch.chdir(tmp_path)
    proc, workers = _start_long_run(tmp_path)
    try:
        # while it runs, a second evaluate on the same output is refused, naming the first one's pid
        code, _, err = run_main([*LONG_RUN[:-4], "--workers", "1", "--json", "long.jsonl", "--resume"], capsys)
        assert code == 2
        assert_one_line_error(err, "long.jsonl", f"in use by pid {proc.pid}")
        proc.send_signal(sig)
        proc.wait(10)
        deadline = time.monotonic() + 1.0
        while _alive(workers) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not _alive(workers), "workers outlived their parent by more than a second"
        assert _lock_is_free(tmp_path / ".long.jsonl.lock")
        lines = (tmp_path / "long.jsonl").read_text().splitlines()
        assert lines and all(json.loads(line)["policy"] == "greedy" for line in lines)
    finally:
        proc.kill()
        proc.wait(5)
        for worker in _alive(workers):
            worker.kill()


def test_ctrl_c_to_evaluate_alone_stops_it_and_keeps_the_rows(tmp_path):
    proc, workers = _start_long_run(tmp_path)
    try:
        proc.send_signal(signal.SIGINT)  # to the parent only, not its process group
        _, err = proc.communicate(timeout=10)
        assert proc.returncode == 130, err
        assert "Traceback" not in err
        last = err.strip().splitlines()[-1]
        kept = int(last.split("interrupted: ")[1].split(" of ")[0].replace(",", ""))
        assert "rows kept in long.jsonl" in last and "--resume" in last
        lines = (tmp_path / "long.jsonl").read_text().splitlines()
        assert len(lines) == kept >= 1
        assert all(json.loads(line)["seed"] in range(10_000) for line in lines)
        deadline = time.monotonic() + 1.0
        while _alive(workers) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not _alive(workers)
        assert _lock_is_free(tmp_path / ".long.jsonl.lock")
    finally:
        proc.kill()
        proc.wait(5)
        for worker in _alive(workers):
            worker.kill()


def _suggestion_checkpoint(path: Path) -> Path:
    """An untrained ``prior = "suggest"`` checkpoint on ``auction`` for simple at its preset fleet."""
    from pitfleet.dispatch import make_dispatcher
    from pitfleet.env import MineDispatchEnv
    from pitfleet.learn import LearnConfig, save_checkpoint
    from pitfleet.learn.checkpoint import untrained_checkpoint
    from pitfleet.mine import preset

    cfg = LearnConfig(prior="suggest", suggest="auction", prior_beta=1.0, hidden=16, site_head_width=8,
                      mixer_embed=8, seed=3)
    env = MineDispatchEnv(preset("simple", 1), cfg.env_config(decision_window_s=0.0),
                          suggest=make_dispatcher("auction"))
    return save_checkpoint(untrained_checkpoint(cfg, env), path)


def test_evaluate_traces_replay_a_suggestion_checkpoint_with_the_same_rows(tmp_path, capsys, monkeypatch):
    """``--traces DIR``: the first evaluation leaves a trace per shift, a second one replays them; the rows
    (less the revision) equal those of an evaluation without traces. A file where the folder or its parent goes
    is refused."""
    monkeypatch.chdir(tmp_path)
    ckpt = str(_suggestion_checkpoint(tmp_path / "s.pt"))
    base = ["evaluate", "--policy", f"auction,{ckpt}", "--mine", "simple", "--test-sets", "7", "--seeds", "0-1",
            "--hours", "0.5", "--workers", "1"]
    rows = {}
    for name, extra in (("plain", []), ("first", ["--traces", "tr"]), ("again", ["--traces", "tr"])):
        code, _, err = run_main([*base, *extra, "--json", f"{name}.jsonl"], capsys)
        assert code == 0, err
        rows[name] = [{k: v for k, v in json.loads(line).items() if k != "revision"}
                      for line in Path(f"{name}.jsonl").read_text().splitlines()]
        if name == "first":
            assert len(list(Path("tr").glob("*.json"))) == 2  # the checkpoint's shifts; auction needs none
            written = {p.name: p.stat().st_mtime_ns for p in Path("tr").glob("*.json")}
    assert rows["plain"] == rows["first"] == rows["again"]
    assert {p.name: p.stat().st_mtime_ns for p in Path("tr").glob("*.json")} == written  # replayed, not rewritten
    Path("afile").write_text("x")
    code, _, err = run_main([*base, "--traces", "afile"], capsys)
    assert code == 2
    assert_one_line_error(err, "--traces", "not a folder")
    code, _, err = run_main([*base, "--traces", "afile/sub"], capsys)  # a file where its parent folder goes
    assert code == 2
    assert_one_line_error(err, "--traces", "afile is not a folder")
    assert "does not exist" not in err
