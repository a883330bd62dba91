"""benchmarks/deep_lookahead.py: its planners, its pairing with rollout_auction, and its bad arguments."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"


@pytest.fixture()
def bench():
    sys.path.insert(0, str(BENCH))
    try:
        import deep_lookahead
    finally:
        sys.path.remove(str(BENCH))
    yield deep_lookahead


def test_settings_build_the_lookahead_over_auction_and_the_nested_one(bench):
    from pitfleet.dispatch import Rollout

    planner = bench.make("20:4:3:0.5")
    assert (planner.horizon_s, planner.forks, planner.top_k, planner.margin, planner.base) == \
        (1200.0, 4, 3, 0.5, "auction")
    nested = bench.make("nested")
    assert isinstance(nested._base, Rollout) and nested._base.base == "auction"  # its forks follow rollout_auction


def test_the_nested_planner_is_seeded_by_the_shift_alone(bench):
    cell = ("simple", 1, 10, 6)
    first = bench.shift_tons(bench.make("nested"), cell, 0.25)[0]
    again = bench.shift_tons(bench.make("nested"), cell, 0.25)[0]
    assert first == again > 0


def test_baseline_rows_stand_in_for_the_baseline_and_pair_by_shift(tmp_path):
    from pitfleet.experiments.evaluate import evaluate_policy

    row = evaluate_policy("rollout_auction", mines=["simple"], test_sets=[1], seeds=[10], hours=0.25, trucks=6)[0]
    rows = tmp_path / "rows.jsonl"
    rows.write_text(json.dumps({**row, "tons_delivered": 1000.0}) + "\n")
    args = [sys.executable, str(BENCH / "deep_lookahead.py"), "--settings", "10:2:2", "--cells", "simple:1:10:6",
            "--hours", "0.25"]
    own = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=120, check=True).stdout
    given = subprocess.run([*args, "--baseline-rows", str(rows)], cwd=ROOT, capture_output=True, text=True,
                           timeout=120, check=True).stdout
    own_row, given_row = (json.loads(text.splitlines()[0]) for text in (own, given))
    # run here, rollout_auction's tons are the evaluated row's; given, they are the file's
    assert own_row["rollout_auction_t"] == round(row["tons_delivered"], 1)
    assert own_row["planner_t"] == round(row["tons_delivered"], 1)  # 10:2:2 is rollout_auction's own setting
    assert given_row["rollout_auction_t"] == 1000.0
    assert json.loads(given.splitlines()[-1])["ci95_pct"] is None  # one shift: no interval, not NaN


@pytest.mark.parametrize(("args", "says"), [
    (["--settings", "10:2", "--cells", "simple:1:10:6"], "--settings: '10:2' is not H:F:K[:margin] or nested"),
    (["--settings", "10:2:0", "--cells", "simple:1:10:6"], "top_k: must be at least 1"),
    (["--cells", "simple:x:10:6"], "--cells: 'simple:x:10:6' is not difficulty:test_set:seed:trucks"),
    (["--cells", "simple:1:10:6", "--hours", "0"], "--hours: must be in (0, 24]"),
    (["--cells", "simple:1:10:6", "--baseline-rows", "no/such.jsonl"], "no/such.jsonl"),
])
def test_bad_arguments_exit_2_with_one_line(args, says, tmp_path):
    done = subprocess.run([sys.executable, str(BENCH / "deep_lookahead.py"), *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2
    assert says in done.stderr and "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1
