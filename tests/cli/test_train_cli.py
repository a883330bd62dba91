"""End to end ``pitfleet train``, ``plot`` and ``evaluate`` with a checkpoint; bad input is one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pitfleet.learn.checkpoint import load_checkpoint

from .test_cli import PNG_SIGNATURE, assert_one_line_error, assert_png_picture, run_main

TINY_TOML = """
steps = 200
hours = 0.3
n_envs = 2
batch_size = 4
updates_per_round = 1
hidden = 16
mixer_embed = 8
hypernet_embed = 16
eval_every = 200
eval_seeds = [0]
eval_test_sets = [7]
eval_hours = 0.3
buffer_mb = 8
"""


@pytest.fixture
def tiny(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COLUMNS", "220")
    Path("tiny.toml").write_text(TINY_TOML)
    return tmp_path


def test_train_plot_and_evaluate_a_checkpoint(tiny, capsys):
    code, out, err = run_main(["train", "--algo", "vdn", "--mine", "simple", "--test-set", "1-2", "--config",
                               "tiny.toml", "--run-dir", "runs/v", "--seed", "3"], capsys)
    assert code == 0, err
    assert "runs/v" in out
    best = load_checkpoint("runs/v/checkpoints/best.pt")
    assert best["config"]["algo"] == "vdn" and best["config"]["seed"] == 3 and "learner" in best
    assert "seed = 3" in Path("runs/v/config.toml").read_text()
    code, out, err = run_main(["plot", "runs/v", "-o", "curves.png"], capsys)
    assert code == 0, err
    assert_png_picture("curves.png")
    code, out, err = run_main(["evaluate", "--policy", "greedy,runs/v/checkpoints/best.pt", "--mine", "simple",
                               "--test-sets", "8", "--seeds", "0-1", "--hours", "0.3", "--workers", "1",
                               "--json", "rows.jsonl"], capsys)
    assert code == 0, err
    rows = [json.loads(line) for line in Path("rows.jsonl").read_text().splitlines()]
    assert {r["policy"] for r in rows} == {"greedy", "runs/v/checkpoints/best.pt"}
    # a checkpoint that does not fit one of the mines is refused before any shift runs
    code, _, err = run_main(["evaluate", "--policy", "runs/v/checkpoints/best.pt", "--mine", "simple,moderate",
                             "--seeds", "0", "--json", "none.jsonl"], capsys)
    assert code == 2 and not Path("none.jsonl").exists()
    assert_one_line_error(err, "does not fit")
    # a run is not overwritten, and resuming a finished run is allowed (nothing left to do)
    code, _, err = run_main(["train", "--mine", "simple", "--config", "tiny.toml", "--run-dir", "runs/v"], capsys)
    assert code == 2
    assert_one_line_error(err, "--run-dir", "--resume", "--force")


@pytest.mark.parametrize(("argv", "phrases"), [
    (["train", "--mine", "simple", "--algo", "ppo"], ("--algo",)),
    (["train", "--mine", "simple", "--config", "missing.toml"], ("--config", "missing.toml")),
    (["train", "--mine", "simple", "--config", "bad.toml"], ("bad.toml", "unknown key")),
    (["train", "--mine", "simple", "--test-set", "0-3"], ("--test-set",)),
    (["train", "--mine", "simple", "--resume", "--run-dir", "nothing"], ("--resume",)),
    (["evaluate", "--policy", "broken.pt", "--mine", "simple"], ("broken.pt", "corrupt")),
    (["evaluate", "--policy", "absent.pt", "--mine", "simple"], ("absent.pt", "does not exist")),
    (["plot", "nowhere"], ("metrics.csv",)),
    (["plot", "badrun"], ("not a pitfleet metrics file",)),
    (["plot", "emptyrun"], ("no rows",)),
    (["train", "--mine", "simple", "--config", "noseeds.toml"], ("eval_seeds",)),
    (["train", "--mine", "simple", "--config", "latin1.toml"], ("UTF-8",)),
    (["train", "--mine", "simple", "--teacher", "bogus"], ("--teacher", "bogus")),
    (["train", "--mine", "simple", "--suggest", "bogus"], ("--suggest", "bogus")),
    (["evaluate", "--policy", "greedy,nearest", "--mine", "simple"], ("--policy", "repeats")),
    (["evaluate", "--policy", "greedy", "--mine", "simple,simple"], ("--mine", "twice")),
    (["train", "--mine", "simple", "--run-dir", "r", "--resume", "--force"], ("--resume, --force", "choose one")),
    (["train", "--mine", "simple", "--run-dir", "r", "--resume", "--recipe", "paper"], ("--recipe", "drop --recipe")),
    (["train", "--mine", "simple", "--recipe", "bogus"], ("--recipe", "pitfleet, paper")),
    (["train", "--mine", "simple", "--recipe", "paper", "--prior-teacher", "rollout"],
     ("prior_teacher", 'prior = "sptf"', "paper recipe")),
])
def test_bad_input_is_one_line_exit_2(tiny, capsys, argv, phrases):
    Path("bad.toml").write_text("learning_rate = 3\n")
    Path("broken.pt").write_bytes(b"\x00garbage")
    Path("noseeds.toml").write_text("eval_seeds = []\n")
    Path("latin1.toml").write_bytes("hours = 1 # caf\xe9\n".encode("latin-1"))
    Path("badrun").mkdir()
    Path("badrun/metrics.csv").write_text("step,loss\n10,abc\n")
    Path("emptyrun").mkdir()
    Path("emptyrun/metrics.csv").write_text("step,loss\n")
    code, _, err = run_main(argv, capsys)
    assert code == 2, err
    assert_one_line_error(err, *phrases)


def test_force_never_deletes_what_a_run_did_not_write(tiny, capsys):
    Path("mine-notes").mkdir()
    Path("mine-notes/precious.txt").write_text("keep me")
    code, _, err = run_main(["train", "--mine", "simple", "--config", "tiny.toml", "--run-dir", "mine-notes",
                             "--force"], capsys)
    assert code == 2
    assert_one_line_error(err, "not a pitfleet run", "precious.txt")
    assert Path("mine-notes/precious.txt").read_text() == "keep me"
    code, _, err = run_main(["train", "--mine", "simple", "--config", "tiny.toml", "--run-dir", ".", "--force"],
                            capsys)
    assert code == 2 and Path("tiny.toml").is_file()


def test_resume_refuses_changed_settings_and_reuses_the_runs_config(tiny, capsys):
    code, _, err = run_main(["train", "--mine", "simple", "--test-set", "1", "--config", "tiny.toml", "--run-dir",
                             "r"], capsys)
    assert code == 0, err
    Path("wider.toml").write_text(TINY_TOML.replace("hidden = 16", "hidden = 32"))
    code, _, err = run_main(["train", "--mine", "simple", "--test-set", "1", "--config", "wider.toml",
                             "--run-dir", "r", "--resume"], capsys)
    assert code == 2
    assert_one_line_error(err, "--resume", "hidden")
    # without --config, --resume takes the run's own config.toml; more steps may be asked for
    code, out, err = run_main(["train", "--mine", "simple", "--test-set", "1", "--run-dir", "r", "--resume",
                               "--steps", "400"], capsys)
    assert code == 0, err
    assert "resuming" in out
    rows = Path("r/metrics.csv").read_text().splitlines()
    assert int(rows[-1].split(",")[0]) >= 400


def test_resume_without_run_dir_continues_the_default_folder_with_its_own_config(tiny, capsys):
    Path("small.toml").write_text(TINY_TOML.replace("hidden = 16", "hidden = 8"))
    code, _, err = run_main(["train", "--mine", "simple", "--test-set", "1", "--config", "small.toml"], capsys)
    assert code == 0, err
    assert Path("runs/qmix-simple-seed0/config.toml").is_file()
    code, out, err = run_main(["train", "--mine", "simple", "--test-set", "1", "--resume", "--steps", "400"], capsys)
    assert code == 0, err
    assert "resuming runs/qmix-simple-seed0" in out
    # a finished run says there is nothing to do instead of silently exiting
    code, out, err = run_main(["train", "--mine", "simple", "--test-set", "1", "--resume", "--steps", "10"], capsys)
    assert code == 0 and "nothing to train" in out and "--steps" in out


GMM_TOML = TINY_TOML.replace("steps = 200", "steps = 500") + """
gmm_fit_after = 300
gmm_refit_every = 200
gmm_samples = 1500
"""


def test_gmm_train_inspect_and_sweep(tiny, capsys):
    Path("gmm.toml").write_text(GMM_TOML)
    code, _, err = run_main(["train", "--algo", "gmm_qmix", "--mine", "simple", "--test-set", "1", "--config",
                             "gmm.toml", "--run-dir", "runs/g"], capsys)
    assert code == 0, err
    assert 'algo = "qmix_gmm"' in Path("runs/g/config.toml").read_text()
    code, out, err = run_main(["gmm", "inspect", "runs/g", "--checkpoint", "last", "--hours", "1", "--json",
                               "g.json"], capsys)
    assert code == 0, err
    summary = json.loads(Path("g.json").read_text())
    assert summary["k"] == 3 and len(summary["labels"]) == 3
    assert set(summary["labels"]) <= {"return empty", "loaded transit", "dwell"}
    assert summary["agreement"] > summary["chance"] and "label agreement" in out
    assert Path("runs/g/gmm.png").read_bytes()[:8] == PNG_SIGNATURE
    # bad input: a plain QMIX run, a missing run, a bad output path checked before the shift runs
    code, _, err = run_main(["train", "--mine", "simple", "--test-set", "1", "--config", "tiny.toml", "--run-dir",
                             "runs/q"], capsys)
    assert code == 0, err
    for argv, phrases in ((["gmm", "inspect", "runs/q"], ("qmix checkpoint",)),
                          (["gmm", "inspect", "runs/none"], ("does not exist",)),
                          (["gmm", "inspect", "runs/g", "-o", "plot.jpg"], ("-o", ".png")),
                          (["gmm", "sweep", "--mine", "simple", "--k", "3,x", "--steps", "10"], ("--k",)),
                          (["gmm", "sweep", "--mine", "simple"], ("--minutes",))):
        code, _, err = run_main(argv, capsys)
        assert code == 2, argv
        assert_one_line_error(err, *phrases)
    small = GMM_TOML.replace("steps = 500", "steps = 120").replace("gmm_fit_after = 300", "gmm_fit_after = 100")
    Path("sweep.toml").write_text(small)
    argv = ["gmm", "sweep", "--mine", "simple", "--k", "2,3", "--seeds", "0", "--config", "sweep.toml",
            "--out", "sw", "--trucks", "4"]
    code, out, err = run_main(argv, capsys)
    assert code == 0, err
    assert load_checkpoint("sw/k2-seed0/checkpoints/best.pt")["config"]["gmm_k"] == 2
    assert load_checkpoint("sw/k3-seed0/checkpoints/best.pt")["config"]["gmm_k"] == 3
    assert_png_picture("sw/sweep.png")
    code, _, err = run_main(argv, capsys)  # never replaces the runs it made
    assert code == 2
    assert_one_line_error(err, "--out", "--resume")
    code, out, err = run_main([*argv, "--resume"], capsys)
    assert code == 0 and out.count("kept") == 2, err


class _Payload:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_checkpoints_never_run_code_and_old_ones_upgrade_on_request(tiny, capsys):
    import numpy as np
    import torch

    torch.save({"format": "pitfleet-checkpoint-1", "config": _Payload(tiny / "marker")}, "evil.pt")
    for argv in (["evaluate", "--policy", "evil.pt", "--mine", "simple", "--seeds", "0"],
                 ["gmm", "inspect", "evil.pt"]):
        code, _, err = run_main(argv, capsys)
        assert code == 2 and not (tiny / "marker").exists(), argv
        assert_one_line_error(err, "evil.pt", "does not load")
    code, _, err = run_main(["train", "--mine", "simple", "--test-set", "1", "--config", "tiny.toml", "--run-dir",
                             "r"], capsys)
    assert code == 0, err
    data = torch.load("r/checkpoints/best.pt", weights_only=True)
    data["format"], data["best_eval"] = "pitfleet-checkpoint-1", np.float64(data["best_eval"])
    torch.save(data, "old.pt")  # as pitfleet wrote it before: numpy values inside
    code, _, err = run_main(["evaluate", "--policy", "old.pt", "--mine", "simple", "--seeds", "0"], capsys)
    assert code == 2
    assert_one_line_error(err, "old.pt", "pitfleet checkpoint upgrade old.pt")
    code, out, err = run_main(["checkpoint", "upgrade", "old.pt"], capsys)
    assert code == 0 and "old.upgraded.pt" in out, err
    code, _, err = run_main(["checkpoint", "upgrade", "old.pt"], capsys)  # never overwrites unasked
    assert code == 2
    assert_one_line_error(err, "old.upgraded.pt", "--force")
    code, _, err = run_main(["checkpoint", "upgrade", "old.pt", "-o", "old.pt", "--force"], capsys)
    assert code == 0, err
    code, _, err = run_main(["evaluate", "--policy", "old.pt,old.upgraded.pt", "--mine", "simple", "--test-sets",
                             "8", "--seeds", "0", "--hours", "0.3", "--workers", "1"], capsys)
    assert code == 0, err
    code, _, err = run_main(["checkpoint", "upgrade", "evil.pt", "-o", "x.pt"], capsys)
    assert code == 2 and (tiny / "marker").exists()  # the explicit command does run the pickle, as it says
    assert "weights_only=False" in " ".join(build_help("checkpoint", "upgrade").split())


def build_help(*argv: str) -> str:
    import contextlib
    import io

    from pitfleet.cli import main

    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer), contextlib.suppress(SystemExit):
        main([*argv, "--help"])
    return buffer.getvalue()


def test_a_second_writer_on_a_run_folder_is_refused_naming_the_holder(tiny, capsys):
    import os

    from pitfleet._io import ExclusiveLock

    code, _, err = run_main(["train", "--mine", "simple", "--test-set", "1", "--config", "tiny.toml", "--run-dir",
                             "r"], capsys)
    assert code == 0, err
    before = Path("r/metrics.csv").read_text()
    with ExclusiveLock("r/.lock", "test"):
        for extra in (["--force"], ["--resume", "--steps", "400"]):
            code, _, err = run_main(["train", "--mine", "simple", "--test-set", "1", "--config", "tiny.toml",
                                     "--run-dir", "r", *extra], capsys)
            assert code == 2, extra
            assert_one_line_error(err, "run folder r", f"pid {os.getpid()}")
        Path("sw/k2-seed0").mkdir(parents=True)
        with ExclusiveLock("sw/k2-seed0/.lock", "test"):
            Path("sweep.toml").write_text(TINY_TOML.replace("steps = 200", "steps = 50"))
            code, _, err = run_main(["gmm", "sweep", "--mine", "simple", "--k", "2", "--seeds", "0", "--config",
                                     "sweep.toml", "--out", "sw"], capsys)
            assert code == 2
            assert_one_line_error(err, "sw/k2-seed0", f"pid {os.getpid()}")
    assert Path("r/metrics.csv").read_text() == before and Path("r/checkpoints/last.pt").is_file()


@pytest.mark.slow
def test_train_too_big_for_memory_is_one_line(tiny, capsys, monkeypatch):
    import pitfleet.learn.memory as memory

    monkeypatch.setattr(memory, "available_memory", lambda: 16 * 2**30)
    Path("one.toml").write_text("eval_test_sets = [7]\n")  # two mines of 2,000 trucks, not twelve
    code, _, err = run_main(["train", "--mine", "simple", "--trucks", "2000", "--steps", "10", "--run-dir", "big",
                             "--test-set", "1", "--config", "one.toml"], capsys)
    assert code == 2
    assert_one_line_error(err, "--trucks", "2000 trucks", "GiB")
    assert not Path("big").exists()


def test_the_summary_and_help_say_a_run_ends_with_its_round(tiny, capsys):
    """A round runs n_envs whole episodes, so a run of --steps 10 does more: the summary says why."""
    code, out, err = run_main(["train", "--mine", "simple", "--test-set", "1", "--config", "tiny.toml",
                               "--steps", "10", "--run-dir", "r"], capsys)
    assert code == 0, err
    assert ("steps (steps = 10: a run stops at the end of the round in which it reaches them, a round being 2 whole "
            "episodes), 2 episodes") in out, out
    code, out, _ = run_main(["train", "--help"], capsys)
    assert code == 0 and "end of the round in which it" in " ".join(out.split())
