"""Run folders and checkpoints under hostile use: one writer per run folder, no code from a checkpoint, stale
temporaries and damaged metrics on resume, the wall clock across a resume, memory and size limits."""

from __future__ import annotations

import os
import pickle
import stat
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from pitfleet._io import OutputLockedError
from pitfleet.errors import ConfigError
from pitfleet.learn import LearnConfig, LearnedPolicy, train
from pitfleet.learn.checkpoint import CheckpointError, load_checkpoint, save_checkpoint, upgrade_checkpoint
from pitfleet.learn.config import config_from_dict, load_config
from pitfleet.learn.memory import check_training_memory, estimate_training_memory
from pitfleet.learn.run_dir import kept_metrics, metrics_header, open_run
from pitfleet.mine import preset

TINY = LearnConfig(steps=100, hours=0.3, n_envs=2, batch_size=4, updates_per_round=1, hidden=16, mixer_embed=8,
                   hypernet_embed=16, eval_every=1, eval_seeds=(0,), eval_hours=0.3, eps_anneal_steps=300,
                   buffer_mb=8, target_interval=2, prior="none", prior_margin=0.0, eps_start=1.0)


@pytest.fixture(scope="module")
def mines():
    return {1: preset("simple", 1)}, {7: preset("simple", 7)}


def quiet(evals, **kw):
    return {"progress": False, "log": lambda _: None, "train_sets": [1], "eval_mines": evals, **kw}


@pytest.fixture(scope="module")
def trained(tmp_path_factory, mines):
    """A finished tiny run (its folder is copied by tests that change it)."""
    run = tmp_path_factory.mktemp("trained") / "r"
    train(TINY, mines[0], run, **quiet(mines[1]))
    return run


def fake_run(path: Path) -> Path:
    (path / "checkpoints").mkdir(parents=True)
    (path / "config.toml").write_text("seed = 0\n")
    (path / "metrics.csv").write_text(metrics_header())
    (path / "checkpoints" / "last.pt").write_bytes(b"x")
    return path


# --- one writer per run folder ------------------------------------------------------------------------------

def hold_lock(lock_path: Path) -> subprocess.Popen[str]:
    code = ("import sys, time; from pitfleet._io import ExclusiveLock; ExclusiveLock(sys.argv[1], 'x').acquire(); "
            "print('held', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(lock_path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


def test_force_on_a_live_run_is_refused_naming_its_pid_and_deletes_nothing(tmp_path):
    run = fake_run(tmp_path / "run")
    holder = hold_lock(run / ".lock")
    try:
        for resume, force in ((False, True), (True, False), (False, False)):
            with pytest.raises(OutputLockedError, match=f"pid {holder.pid}"), \
                    open_run(run, resume=resume, force=force):
                pass
        assert (run / "config.toml").is_file() and (run / "checkpoints" / "last.pt").is_file()
        assert (run / "config.toml").read_text() == "seed = 0\n"  # untouched, not rewritten
        assert (run / "checkpoints" / "last.pt").read_bytes() == b"x"
    finally:
        holder.kill()
        holder.wait()
    with open_run(run, resume=False, force=True):  # the holder died: the kernel released its lock
        assert not (run / "config.toml").exists()


def test_a_training_run_holds_its_folder_for_the_whole_run(tmp_path, mines):
    seen = []

    def log(line: str) -> None:  # called from inside the run
        try:
            with open_run(tmp_path / "r", resume=False, force=True):
                seen.append("not locked")
        except OutputLockedError as err:
            seen.append(str(err))

    train(replace(TINY, steps=20, eval_every=10**6), mines[0], tmp_path / "r", **{**quiet(mines[1]), "log": log})
    assert seen and all(f"in use by pid {os.getpid()}" in s for s in seen)
    assert (tmp_path / "r" / "config.toml").is_file()  # the second writer deleted nothing
    assert load_config(tmp_path / "r" / "config.toml") == replace(TINY, steps=20, eval_every=10**6)
    train(replace(TINY, steps=20, eval_every=10**6), mines[0], tmp_path / "r", **quiet(mines[1], force=True))


def test_the_lock_file_and_a_failed_start_leave_no_run_behind(tmp_path, mines):
    with pytest.raises(ConfigError, match="eval_test_sets"):
        train(TINY, mines[0], tmp_path / "new", **quiet({}))
    assert not (tmp_path / "new").exists()
    (tmp_path / "locked").mkdir()
    (tmp_path / "locked" / ".lock").write_text("")
    with open_run(tmp_path / "locked", resume=False, force=False):  # a lock file alone is not a run
        pass


# --- no code from a checkpoint ------------------------------------------------------------------------------

class Payload:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


@pytest.mark.filterwarnings("error")  # nothing but the one-line error: torch's own pickle warnings are not shown
def test_a_checkpoint_carrying_code_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "marker"
    evil = tmp_path / "evil.pt"
    torch.save({"format": "pitfleet-checkpoint-2", "config": Payload(marker)}, evil)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(evil)
    assert not marker.exists()
    assert "\n" not in str(err.value) and "evil.pt" in str(err.value) and "(io.open)" in str(err.value)
    with pytest.raises(CheckpointError):
        LearnedPolicy.load(evil)
    assert not marker.exists()
    raw = tmp_path / "raw.pt"  # a plain pickle, not a torch zip
    raw.write_bytes(pickle.dumps(Payload(marker)))
    with pytest.raises(CheckpointError, match=r"raw\.pt"):
        load_checkpoint(raw)
    assert not marker.exists()
    with pytest.raises(CheckpointError, match=r"is a folder, not a checkpoint file"):
        load_checkpoint(tmp_path)


def old_format(data: dict) -> dict:
    """A checkpoint as pitfleet wrote it before format 2: numpy arrays and numpy scalars inside."""
    out = {**data, "format": "pitfleet-checkpoint-1", "best_eval": np.float64(data["best_eval"])}
    if "buffer" in data:
        out["buffer"] = {k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in data["buffer"].items()}
    return out


def test_an_old_checkpoint_is_refused_with_the_upgrade_command_and_upgrades(tmp_path, trained):
    data = load_checkpoint(trained / "checkpoints" / "last.pt")
    old = tmp_path / "old.pt"
    torch.save(old_format(data), old)  # the old code path: torch.save of the old structure
    with pytest.raises(CheckpointError, match=r"older pitfleet.*pitfleet checkpoint upgrade .*old\.pt"):
        load_checkpoint(old)
    new = upgrade_checkpoint(old, tmp_path / "new.pt")
    back = load_checkpoint(new)
    assert back["format"] == "pitfleet-checkpoint-2" and back["best_eval"] == data["best_eval"]
    assert torch.equal(back["buffer"]["obs"], data["buffer"]["obs"])
    assert back["steps"] == data["steps"]
    LearnedPolicy.from_checkpoint(back, str(new))
    with pytest.raises(CheckpointError, match="not a pitfleet checkpoint"):
        torch.save({"hello": 1}, tmp_path / "other.pt")
        upgrade_checkpoint(tmp_path / "other.pt", tmp_path / "x.pt")


def test_an_upgraded_last_checkpoint_resumes(tmp_path, mines):
    run = tmp_path / "r"
    cfg = replace(TINY, steps=200)
    train(cfg, mines[0], run, **quiet(mines[1], stop_after_rounds=1))
    last = run / "checkpoints" / "last.pt"
    torch.save(old_format(load_checkpoint(last)), last)
    with pytest.raises(CheckpointError, match="checkpoint upgrade"):
        train(cfg, mines[0], run, **quiet(mines[1], resume=True))
    upgrade_checkpoint(last, last)
    assert train(cfg, mines[0], run, **quiet(mines[1], resume=True)).steps >= 200


def test_checkpoints_get_the_mode_of_every_other_output(tmp_path, trained):
    umask = os.umask(0o022)
    try:
        save_checkpoint(load_checkpoint(trained / "checkpoints" / "best.pt"), tmp_path / "c.pt")
    finally:
        os.umask(umask)
    assert stat.S_IMODE((tmp_path / "c.pt").stat().st_mode) == 0o644
    for name in ("checkpoints/last.pt", "checkpoints/best.pt"):
        assert (stat.S_IMODE((trained / name).stat().st_mode)
                == stat.S_IMODE((trained / "metrics.csv").stat().st_mode)), name


# --- resume leftovers and clocks ----------------------------------------------------------------------------

def test_stale_temporaries_of_the_run_are_removed_under_the_lock(tmp_path):
    run = fake_run(tmp_path / "run")
    stale = [run / "checkpoints" / ".last.pt.k2j3h4.tmp", run / ".metrics.csv.a1b2.tmp", run / ".config.toml.z.tmp"]
    for path in stale:
        path.write_bytes(b"\x00" * 1000)
    (run / "notes.tmp").write_text("mine")
    with open_run(run, resume=True, force=False) as folder:
        assert sorted(folder.removed) == sorted(stale)
    assert not any(p.exists() for p in stale) and (run / "notes.tmp").is_file()
    fresh = fake_run(tmp_path / "fresh")
    (fresh / ".metrics.csv.q.tmp").write_text("")
    (fresh / "config.toml").unlink()
    (fresh / "metrics.csv").unlink()
    (fresh / "checkpoints" / "last.pt").unlink()
    (fresh / "checkpoints").rmdir()
    with open_run(fresh, resume=False, force=False):  # only a killed write's leftovers: no run to protect
        assert not (fresh / ".metrics.csv.q.tmp").exists()


def test_metrics_rows_on_resume(tmp_path):
    path = tmp_path / "metrics.csv"
    row = "{s},1,2,0.5,1.0,3.0,0.1,0.2,0.3,,{w}\n"
    path.write_text(metrics_header() + row.format(s=10, w=1.5) + row.format(s=20, w=3.0) + "30,1,2,0.")
    text, wall = kept_metrics(path, 20)  # the partial last row is dropped
    assert text == metrics_header() + row.format(s=10, w=1.5) + row.format(s=20, w=3.0) and wall == 3.0
    text, wall = kept_metrics(path, 10)
    assert text.count("\n") == 2 and wall == 1.5
    for bad in (row.format(s="x", w=1) + row.format(s=20, w=2), row.format(s=20, w=1) + row.format(s=10, w=2),
                "10,1,2\n" + row.format(s=20, w=2), row.format(s=10, w="abc") + row.format(s=20, w=2)):
        path.write_text(metrics_header() + bad)
        with pytest.raises(ConfigError, match=r"line [23] is damaged"):
            kept_metrics(path, 100)
    path.write_text("hello\n")
    with pytest.raises(ConfigError, match="line 1"):
        kept_metrics(path, 100)
    # a step too large is blamed on its own line, not on the good row after it
    path.write_text(metrics_header() + row.format(s=10, w=1) + row.format(s=99999, w=2) + row.format(s=30, w=3)
                    + row.format(s=40, w=4))
    with pytest.raises(ConfigError, match=r"line 3 is damaged \(its step is out of order: '99999,"):
        kept_metrics(path, 100)
    path.write_text(metrics_header() + row.format(s=10, w=1) + row.format(s=20, w=2) + row.format(s=5, w=3)
                    + row.format(s=30, w=4))
    with pytest.raises(ConfigError, match=r"line 4 is damaged \(its step is out of order: '5,"):
        kept_metrics(path, 100)
    path.write_text(metrics_header() + row.format(s=10, w=1) + row.format(s=20, w=2) + row.format(s=15, w=3))
    with pytest.raises(ConfigError, match=r"line 3 or line 4 is damaged"):  # either could be the bad one
        kept_metrics(path, 100)


def test_resume_drops_a_partial_row_and_carries_the_wall_clock_over(tmp_path, mines):
    run = tmp_path / "r"
    cfg = replace(TINY, steps=400)
    train(cfg, mines[0], run, **quiet(mines[1], stop_after_rounds=2))
    with (run / "metrics.csv").open("a") as f:
        f.write("99999,3,4,0.")  # killed while writing a row
    last = run / "checkpoints" / "last.pt"
    data = load_checkpoint(last)
    assert data["wall_s"] > 0
    data["wall_s"] = 3600.0  # an hour already spent before the kill
    save_checkpoint(data, last)
    lines: list[str] = []
    result = train(replace(cfg, max_minutes=30), mines[0], run, **{**quiet(mines[1], resume=True),
                                                                   "log": lines.append})
    assert any("30-minute limit" in line for line in lines)  # the budget counts the time before the resume
    assert result.steps < 400 and result.wall_s >= 3600
    rows = (run / "metrics.csv").read_text().splitlines()
    assert "99999" not in "".join(rows) and float(rows[-1].split(",")[-1]) >= 3600


# --- sizes and memory ---------------------------------------------------------------------------------------

@pytest.mark.parametrize(("field", "value"), [
    ("batch_size", 10**20), ("buffer_mb", 1e300), ("hidden", 100_000), ("mixer_embed", 10**9), ("window", 10**8),
    ("burn_in", 10**8), ("gmm_k", 65), ("gmm_samples", 10**12), ("n_envs", 10**6), ("steps", 10**30),
    ("episode_limit", 10**9), ("attention_dim", 2**20), ("hypernet_embed", 10**6), ("site_head_width", 10**6),
    ("gmm_embed", 10**6), ("threads", 10**6), ("seed", -1), ("seed", 2**64), ("eval_seeds", [2**40]),
    ("max_minutes", 1e12), ("updates_per_round", 10**9), ("bc_episodes", 10**9), ("gmm_max_iter", 10**9),
])
def test_every_size_has_an_upper_bound_named_in_the_error(field, value):
    with pytest.raises(ConfigError, match=f"^{field}: must be"):
        config_from_dict({field: value})


def test_the_memory_estimate_refuses_a_run_that_will_not_fit(mines):
    cfg = LearnConfig()
    # the case: 2,000 trucks on simple (obs 133, state 32,021, 16 actions): the mixer alone is 8 GB
    est = estimate_training_memory(cfg, 2000, 133, 32021, 16, None)
    assert est.networks > 5 * 8e9
    with pytest.raises(ConfigError, match=r"^`trucks`: training 2000 trucks needs about .* GiB of memory"):
        check_training_memory(cfg, 2000, 133, 32021, 16, None, torch.device("cpu"), available=16 * 2**30)
    # where the networks fit, the update's work tensors are what to cut
    with pytest.raises(ConfigError, match=r"^batch_size: .*networks 38\.2 GiB.*or `trucks`"):
        check_training_memory(cfg, 2000, 133, 32021, 16, None, torch.device("cpu"), available=64 * 2**30)
    with pytest.raises(ConfigError, match=r"^buffer_mb"):
        check_training_memory(replace(cfg, buffer_mb=60_000), 10, 133, 181, 16, None, torch.device("cpu"),
                              available=16 * 2**30)
    with pytest.raises(ConfigError, match=r"^batch_size"):
        check_training_memory(replace(cfg, batch_size=4096, window=4096), 100, 133, 1621, 16, 5000,
                              torch.device("cpu"), available=16 * 2**30)
    check_training_memory(cfg, 10, 133, 181, 16, 800, torch.device("cpu"), available=2 * 2**30)  # the default fits
    with pytest.raises(ConfigError, match="GPU memory"):
        check_training_memory(cfg, 500, 133, 8021, 16, None, torch.device("cuda"), available=10**12,
                              gpu_available=2 * 2**30)


def test_train_refuses_a_fleet_too_big_for_memory_before_allocating(tmp_path, monkeypatch):
    import pitfleet.learn.memory as memory

    monkeypatch.setattr(memory, "available_memory", lambda: 16 * 2**30)
    big = {1: preset("simple", 1).with_fleet_size(2000)}
    with pytest.raises(ConfigError, match=r"^`trucks`: training 2000 trucks"):
        train(replace(TINY, algo="qmix"), big, tmp_path / "big",
              **quiet({7: preset("simple", 7).with_fleet_size(2000)}))
    assert not (tmp_path / "big").exists()


def test_a_wall_time_budget_sets_the_progress_total_to_where_the_run_will_stop():
    """``--minutes`` with the default million steps: the bar's total (hence its ETA) is the steps the run
    reaches by its time limit at the current rate, not the million (whose ETA read hours for a 30-minute run)."""
    from pitfleet.learn.train import projected_steps

    # 3,000 steps in 60 s of a 30-minute budget: 50 steps/s for 29 more minutes
    assert projected_steps(3_000, 0, 60.0, 60.0, 30.0, 1_000_000) == 3_000 + 50 * 29 * 60
    assert projected_steps(3_000, 0, 60.0, 60.0, 30.0, 10_000) == 10_000  # steps end it first
    assert projected_steps(3_000, 0, 60.0, 60.0, 0.0, 1_000_000) == 1_000_000  # no wall budget
    assert projected_steps(0, 0, 0.0, 0.0, 30.0, 1_000_000) == 1_000_000  # no rate yet
    # resumed at 2,000 steps after 10 minutes: the rate is this process's, the time left the run's
    assert projected_steps(3_000, 2_000, 60.0, 660.0, 30.0, 1_000_000) == round(3_000 + 1_000 / 60 * 1_140)
    assert projected_steps(5_000, 0, 100.0, 1_900.0, 30.0, 1_000_000) == 5_000  # past the budget


def test_an_evaluation_that_uses_up_the_time_limit_ends_the_run(tmp_path, mines, monkeypatch):
    """A scheduled evaluation that runs past ``max_minutes`` is the run's last: no further round and no second
    evaluation after it (which made a 30-minute run last 36 when an 8-hour evaluation fell near its end)."""
    import importlib

    train_module = importlib.import_module("pitfleet.learn.train")  # the module (the package exports train())
    clock = [1_000.0]
    monkeypatch.setattr(train_module.time, "perf_counter", lambda: clock[0])
    original = train_module._Training.evaluate
    calls: list[int] = []

    def evaluate(self):
        calls.append(self.steps)
        clock[0] += 3_600.0  # an evaluation that takes an hour
        return original(self)

    monkeypatch.setattr(train_module._Training, "evaluate", evaluate)
    lines: list[str] = []
    result = train(replace(TINY, steps=10**6, max_minutes=30), mines[0], tmp_path / "r",
                   **quiet(mines[1], log=lines.append))
    assert len(calls) == 1 and result.steps == calls[0]
    assert any("30-minute limit" in line for line in lines)
