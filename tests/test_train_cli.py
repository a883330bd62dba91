"""End to end ``pitfleet train``, ``plot`` and ``evaluate`` with a checkpoint; bad input is one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from .test_cli import PNG_SIGNATURE, assert_one_line_error, run_main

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
    assert "runs/v" in out and Path("runs/v/checkpoints/best.pt").is_file()
    assert "seed = 3" in Path("runs/v/config.toml").read_text()
    code, out, err = run_main(["plot", "runs/v", "-o", "curves.png"], capsys)
    assert code == 0, err
    assert Path("curves.png").read_bytes()[:8] == PNG_SIGNATURE
    code, out, err = run_main(["evaluate", "--policy", "greedy,runs/v/checkpoints/best.pt", "--mine", "simple",
                               "--test-sets", "8", "--seeds", "0-1", "--hours", "0.3", "--workers", "1",
                               "--json", "rows.jsonl"], capsys)
    assert code == 0, err
    rows = [json.loads(line) for line in Path("rows.jsonl").read_text().splitlines()]
    assert {r["policy"] for r in rows} == {"greedy", "runs/v/checkpoints/best.pt"}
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
])
def test_bad_input_is_one_line_exit_2(tiny, capsys, argv, phrases):
    Path("bad.toml").write_text("learning_rate = 3\n")
    Path("broken.pt").write_bytes(b"\x00garbage")
    code, _, err = run_main(argv, capsys)
    assert code == 2, err
    assert_one_line_error(err, *phrases)
