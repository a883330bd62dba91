"""Progress without a terminal: plain lines at a steady interval and one at the end; a rich bar on a terminal."""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rich.progress import Progress

from pitfleet.errors import ConfigError
from pitfleet.progress import INTERVAL_ENV, PlainProgress, duration, progress_bar, progress_interval

from .cli.test_train_cli import TINY_TOML

LINE = re.compile(r"^evaluate: (\d+)/(\d+) shifts, \S+ elapsed, ETA \S+$")


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_plain_lines_at_an_interval_and_one_at_the_end():
    stream = io.StringIO()
    bar = progress_bar("shifts", stream=stream, interval_s=0.05)
    assert isinstance(bar, PlainProgress)
    with bar:
        job = bar.add_task("evaluate", total=10)
        bar.update(job, completed=3)
        time.sleep(0.3)
        during = stream.getvalue().splitlines()
        bar.update(job, completed=10)
    lines = stream.getvalue().splitlines()
    assert len(during) >= 2, during  # printed while running, not only at the end
    assert all(LINE.match(line) for line in lines), lines
    assert during[0].startswith("evaluate: 3/10 shifts, 0s elapsed, ETA ")
    assert lines[-1] == "evaluate: 10/10 shifts, 0s elapsed, ETA 0s"


def test_plain_progress_shows_a_new_description_after_the_count():
    stream = io.StringIO()
    bar = PlainProgress("steps", stream, interval_s=60)
    task = bar.add_task("train", total=200, completed=50)  # a resumed run starts part way
    bar.start()
    bar.update(task, completed=100, description="ep 3 loss 0.5")
    bar.stop()
    bar.stop()  # a second stop prints nothing more
    assert re.fullmatch(r"train: 100/200 steps, 0s elapsed, ETA \S+ \(ep 3 loss 0\.5\)\n", stream.getvalue())
    started = bar._tasks[task].started
    # 50 steps in 65 s since the task was added: the other 100 take 130 s
    assert bar.line(task, now=started + 65) == "train: 100/200 steps, 1m05s elapsed, ETA 2m10s (ep 3 loss 0.5)"



def test_a_resumed_run_counts_elapsed_from_its_carried_over_wall_clock():
    stream = io.StringIO()
    bar = PlainProgress("steps", stream, interval_s=60)
    # a run resumed at step 100 of 400 after 10 minutes of wall clock (its wall_s)
    task = bar.add_task("train", total=400, completed=100, elapsed_s=600.0)
    now = bar._tasks[task].started + 600.0  # the moment it was added
    assert bar.line(task, now=now) == "train: 100/400 steps, 10m00s elapsed, ETA 30m00s"
    bar.update(task, completed=200)
    # 200 steps in 20 minutes of the run's clock: the other 200 take 20 minutes
    assert bar.line(task, now=now + 600.0) == "train: 200/400 steps, 20m00s elapsed, ETA 20m00s"


def test_rich_bar_takes_the_carried_over_clock_as_a_field():
    bar = Progress(disable=True)
    bar.add_task("train", total=10, completed=5, elapsed_s=60.0)  # what train passes; no error on a terminal

def test_a_terminal_gets_the_rich_bar():
    assert isinstance(progress_bar("shifts", stream=_Terminal()), Progress)


def test_durations():
    assert [duration(s) for s in (0, 42.4, 65, 520, 3600, 7389)] == ["0s", "42s", "1m05s", "8m40s", "1h00m00s",
                                                                        "2h03m09s"]


def test_interval_from_the_environment_is_bounded(monkeypatch):
    monkeypatch.delenv(INTERVAL_ENV, raising=False)
    assert progress_interval() == 10.0
    monkeypatch.setenv(INTERVAL_ENV, "2.5")
    assert progress_interval() == 2.5
    assert progress_interval(0.5) == 0.5  # the keyword wins
    for bad in ("0", "-1", "nan", "inf", "1e9", "0.001", "soon"):
        monkeypatch.setenv(INTERVAL_ENV, bad)
        with pytest.raises(ConfigError, match=INTERVAL_ENV):
            progress_interval()
    with pytest.raises(ConfigError, match="interval_s"):
        progress_interval(0.0)


def _piped(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, INTERVAL_ENV: "0.05"}
    return subprocess.run([sys.executable, "-m", "pitfleet.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=120, check=False)


def test_evaluate_prints_progress_lines_when_stderr_is_not_a_terminal(tmp_path):
    proc = _piped("evaluate", "--policy", "greedy,random", "--mine", "simple", "--test-sets", "1-2", "--seeds",
                  "0-4", "--hours", "8", "--workers", "1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert all(LINE.match(line) for line in lines), proc.stderr
    assert len(lines) >= 2, proc.stderr  # at least one while running, and the last
    assert lines[-1].startswith("evaluate: 20/20 shifts, ")


@pytest.mark.slow
def test_train_prints_progress_lines_when_stderr_is_not_a_terminal(tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY_TOML, encoding="utf-8")
    proc = _piped("train", "--mine", "simple", "--config", "tiny.toml", "--run-dir", "run", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith("train: ")]
    assert lines, proc.stderr
    assert re.fullmatch(r"train: 200/200 steps, \S+ elapsed, ETA 0s \(ep \d+ ret .* eval .*\)", lines[-1]), lines
