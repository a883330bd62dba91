"""benchmarks/deep_lookahead.py: its planners, its pairing with rollout_auction, and its bad arguments."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
SCRIPT = BENCH / "deep_lookahead.py"


@pytest.fixture()
def bench():
    sys.path.insert(0, str(BENCH))
    try:
        import deep_lookahead
    finally:
        sys.path.remove(str(BENCH))
    yield deep_lookahead


def _run(*args, check=False):
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, check=check)


def test_settings_build_the_lookahead_over_auction_and_the_nested_one(bench):
    from pitfleet.dispatch import Rollout

    planner = bench.make("20:4:3:0.5")
    assert (planner.horizon_s, planner.forks, planner.top_k, planner.margin, planner.base) == \
        (1200.0, 4, 3, 0.5, "auction")
    assert bench.make("10:2:all").top_k is None
    nested = bench.make("nested")
    assert isinstance(nested._base, Rollout) and nested._base.base == "auction"  # its forks follow rollout_auction


def test_the_nested_planner_seeds_its_inner_lookahead_from_the_shift(bench):
    def inner_draws(seed):
        planner = bench.make("nested")
        planner.reset(np.random.default_rng(seed))
        return planner._base._rng.integers(0, 2**62, size=4).tolist()

    assert inner_draws(3) == inner_draws(3)
    assert inner_draws(3) != inner_draws(4)


def test_baseline_rows_stand_in_for_the_baseline_and_pair_by_shift(tmp_path):
    from pitfleet.experiments.evaluate import evaluate_policy

    row = evaluate_policy("rollout_auction", mines=["simple"], test_sets=[1], seeds=[10], hours=0.25, trucks=6)[0]
    rows = tmp_path / "rows.jsonl"
    other_shifts = [{**row, "hours": 8.0, "tons_delivered": 5.0}, {**row, "trucks": 7, "tons_delivered": 6.0},
                    {**row, "seed": 11, "tons_delivered": 7.0}, {**row, "policy": "auction", "tons_delivered": 8.0}]
    rows.write_text("".join(json.dumps(r) + "\n" for r in [*other_shifts, {**row, "tons_delivered": 1000.0}]))
    args = ["--settings", "10:2:2", "--cells", "simple:1:10:6", "--hours", "0.25"]
    own = _run(*args, check=True).stdout
    given = _run(*args, "--baseline-rows", str(rows), check=True).stdout
    own_row, given_row = (json.loads(text.splitlines()[0]) for text in (own, given))
    # run here, rollout_auction's tons are the evaluated row's; given, they are the file's row of this shift only
    assert own_row["rollout_auction_t"] == round(row["tons_delivered"], 1)
    assert own_row["planner_t"] == round(row["tons_delivered"], 1)  # 10:2:2 is rollout_auction's own setting
    assert given_row["rollout_auction_t"] == 1000.0
    assert json.loads(given.splitlines()[-1])["ci95_pct"] is None  # one shift: no interval, not NaN


def test_rows_are_evaluate_rows_named_by_setting(tmp_path):
    out = tmp_path / "evaluate.jsonl"
    _run("--settings", "10:2:2,nested", "--cells", "simple:1:10:6", "--hours", "0.25", "--rows", str(out),
         check=True)
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["policy"] for r in rows] == ["rollout_auction", "lookahead 10:2:2", "rollout_over_rollout_auction"]
    assert all(r["test_set"] == 1 and r["seed"] == 10 and r["hours"] == 0.25 and r["trucks"] == 6 for r in rows)
    assert all(r["wall_s"] >= 0 and r["revision"] for r in rows)
    assert rows[0]["tons_delivered"] == rows[1]["tons_delivered"]  # 10:2:2 is rollout_auction's own setting


def _row(**changes):
    base = {"policy": "rollout_auction", "mine": "simple", "test_set": 1, "seed": 10, "hours": 0.25, "trucks": 6,
            "tons_delivered": 1000.0}
    return json.dumps({**base, **changes})


@pytest.mark.parametrize(("lines", "says"), [
    ([_row(), _row(tons_delivered=2000.0)], "line 2: a second rollout_auction row of shift"),
    (['{"policy": "rollout_auction", "mine": "simple", "test_set": 1, "seed": 10, "hours": 0.25, "trucks": 6, '
      '"tons_delivered": NaN}'], "line 1: tons_delivered must be a finite number above 0"),
    ([_row(tons_delivered=0)], "tons_delivered must be a finite number above 0"),
    ([_row(trucks=6.9)], "test_set, seed and trucks must be whole numbers"),
    ([_row(test_set=True)], "test_set, seed and trucks must be whole numbers"),
    ([_row(hours="0.25")], "hours and tons_delivered must be numbers"),
    (["[" * 100_000], "line 1 is not JSON"),
    (["[1, 2]"], "line 1 is not a JSON object"),
])
def test_a_bad_baseline_row_is_one_line_naming_it(lines, says, tmp_path):
    rows = tmp_path / "rows.jsonl"
    rows.write_text("\n".join(lines) + "\n")
    done = _run("--cells", "simple:1:10:6", "--hours", "0.25", "--baseline-rows", str(rows))
    assert done.returncode == 2
    assert says in done.stderr and "--baseline-rows" in done.stderr and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and done.stdout == ""


@pytest.mark.parametrize(("args", "says"), [
    (["--settings", "10:2", "--cells", "simple:1:10:6"], "--settings: '10:2' is not H:F:K[:margin]"),
    (["--settings", "10:2:2:", "--cells", "simple:1:10:6"], "--settings: '10:2:2:' is not H:F:K[:margin]"),
    (["--settings", "10:2.5:2", "--cells", "simple:1:10:6"], "forks and top_k are whole numbers"),
    (["--settings", "10:2:0", "--cells", "simple:1:10:6"], "top_k: must be at least 1"),
    (["--settings", "10:2:2,10:2:2", "--cells", "simple:1:10:6"], "'10:2:2' is listed twice"),
    (["--settings", ",".join(["nested"] * 13), "--cells", "simple:1:10:6"], "give 1 to 12 settings"),
    (["--cells", "simple:x:10:6"], "--cells: 'simple:x:10:6' is not difficulty:test_set:seed:trucks"),
    (["--cells", "simple:1:10:\u00b2"], "is not difficulty:test_set:seed:trucks"),
    (["--cells", "nosuch:1:10:6"], "the difficulty must be one of simple, moderate, difficult"),
    (["--cells", "simple:13:10:6"], "the test set must be 1..12"),
    (["--cells", "simple:1:10:0"], "the trucks must be 1.."),
    (["--cells", "simple:1:10:999999999"], "the trucks must be 1.."),
    (["--cells", "simple:1:10:6,simple:1:10:6"], "'simple:1:10:6' is listed twice"),
    (["--cells", "simple:1:10:6", "--hours", "0"], "--hours: must be in (0, 24]"),
    (["--cells", "simple:1:10:6", "--hours", "abc"], "--hours: invalid float value"),
    (["--cells", "simple:1:10:6", "--baseline-rows", "no/such.jsonl"], "--baseline-rows: no/such.jsonl is not a file"),
    (["--cells", "simple:1:10:6", "--baseline-rows", "docs"], "--baseline-rows: docs is not a file"),
    (["--cells", "simple:1:10:6", "--json", "docs"], "--json: docs is a folder"),
    (["--cells", "simple:1:10:6", "--rows", "docs"], "--rows: docs is a folder"),
    (["--cells", "simple:1:10:6", "--rows", "/dev/null"], "--rows: /dev/null is not a regular file"),
])
def test_bad_arguments_exit_2_with_one_line(args, says):
    done = _run(*args)
    assert done.returncode == 2
    assert says in done.stderr and "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full on this system")
def test_a_device_as_the_json_file_is_refused_before_any_shift():
    done = _run("--cells", "simple:1:10:6", "--hours", "0.25", "--json", "/dev/full")
    assert done.returncode == 2 and "--json: /dev/full is not a regular file" in done.stderr and done.stdout == ""


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
def test_a_fifo_as_the_baseline_rows_is_refused_without_reading_it(tmp_path):
    fifo = tmp_path / "rows.fifo"
    os.mkfifo(fifo)
    done = _run("--cells", "simple:1:10:6", "--hours", "0.25", "--baseline-rows", str(fifo))
    assert done.returncode == 2 and "is not a file" in done.stderr
