"""Shift sizes: length, trace interval and trace size are bounded before a shift runs."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import replace

import pytest

from pitfleet.errors import ConfigError
from pitfleet.mine import Events, preset
from pitfleet.mine.limits import MAX_SHIFT_HOURS, MAX_TRUCKS
from pitfleet.sim import Engine, SimConfig


@pytest.mark.parametrize("hours", [MAX_SHIFT_HOURS * 1.01, 1e6, 1e300, float("inf"), float("nan")])
def test_a_shift_longer_than_a_week_is_refused(hours):
    with pytest.raises(ConfigError, match="hours: must"):
        SimConfig(hours=hours)


def test_a_week_long_shift_is_allowed():
    assert SimConfig(hours=MAX_SHIFT_HOURS).hours == MAX_SHIFT_HOURS


@pytest.mark.parametrize("interval", [1e-6, 0.5, -1.0, float("nan")])
def test_a_trace_interval_under_a_second_is_refused(interval):
    with pytest.raises(ConfigError, match=r"trace_interval_s: must be 0 \(no trace\) or at least 1 s"):
        SimConfig(trace_interval_s=interval)


def test_a_trace_of_too_many_points_is_refused_before_the_shift_runs():
    mine = preset("simple", 1).with_fleet_size(MAX_TRUCKS)
    start = time.perf_counter()
    with pytest.raises(ConfigError, match=r"is 1,209,602,000 trace points, more than the limit of 10,000,000"):
        Engine(mine, SimConfig(hours=MAX_SHIFT_HOURS, trace_interval_s=1.0))
    assert time.perf_counter() - start < 5.0  # refused up front, not after recording


def test_closures_of_an_absurd_rate_are_not_drawn():
    mine = preset("difficult", 1)
    mine = replace(mine, events=replace(mine.events, closure_rate_per_h=1e9))
    with pytest.raises(ConfigError, match=r"events\.closure_rate_per_h: must be 0 \(off\) or between 0\.001 and 10"):
        Engine(mine, SimConfig(hours=8.0))


def test_too_many_roads_closed_at_once_is_refused_before_the_shift():
    mine = preset("difficult", 1)
    mine = replace(mine, events=replace(mine.events, closure_rate_per_h=10.0, closure_duration_min=1440.0))
    with pytest.raises(ConfigError, match=r"keep 240 roads closed at once on average, more than the limit of 10"):
        Engine(mine, SimConfig(hours=8.0))
    calm = replace(mine, events=replace(mine.events, closure_rate_per_h=10.0, closure_duration_min=60.0))
    Engine(calm, SimConfig(hours=1.0))  # 10 at once is allowed


def test_a_fleet_over_the_limit_is_refused_before_trucks_are_made():
    mine = preset("simple", 1)
    mine = replace(mine, fleet=(replace(mine.fleet[0], count=10**9),), events=Events())
    with pytest.raises(ConfigError, match="more than the limit of 2000"):
        Engine(mine, SimConfig())


@pytest.mark.parametrize(
    ("argv", "phrase"),
    [
        (["simulate", "--mine", "simple", "--hours", "1e6"], "--hours must be between 0.01 and 168, got 1e6"),
        (["simulate", "--mine", "simple", "--hours", "1e300"], "--hours must be between 0.01 and 168"),
        (["evaluate", "--policy", "greedy", "--mine", "simple", "--hours", "200"], "--hours must be between"),
        (["gmm", "inspect", "nowhere", "--hours", "1e9"], "--hours must be between"),
        (["simulate", "--mine", "simple", "--trace", "t.npz", "--trace-interval", "1e-6"],
         "--trace-interval must be between 1 and 3600, got 1e-6"),
        (["simulate", "--mine", "simple", "--trucks", "2000", "--hours", "168", "--trace", "t.npz",
          "--trace-interval", "1"], "trace points, more than the limit of 10,000,000"),
    ],
    ids=["hours-1e6", "hours-1e300", "evaluate-hours", "gmm-inspect-hours", "trace-interval", "trace-points"],
)
def test_cli_refuses_unbounded_shifts_in_one_line(tmp_path, argv, phrase):
    result = subprocess.run([sys.executable, "-m", "pitfleet.cli", *argv], capture_output=True, text=True,
                            cwd=tmp_path, env=os.environ.copy(), timeout=120)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and phrase in lines[0], result.stderr
    assert not (tmp_path / "t.npz").exists()
