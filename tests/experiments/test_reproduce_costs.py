"""The per-cell cost model of pitfleet reproduce against the committed small run's measured cell times."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pitfleet.experiments.reproduce import plan
from pitfleet.experiments.suites import SUITES

SMALL = Path(__file__).resolve().parents[2] / "docs" / "results" / "data" / "reproduce-small"
FACTOR = 1.5
"""how far a suite's estimate may be from what the committed run measured, either way"""


def _measured(suite: str) -> dict[str, float]:
    """Each cell's wall seconds in the committed run (its latest attempt, which must be ok)."""
    latest: dict[str, dict] = {}
    for line in (SMALL / f"{suite}.jsonl").read_text(encoding="utf-8").splitlines():
        row = json.loads(line)
        if row["cell"] not in latest or row["attempt"] > latest[row["cell"]]["attempt"]:
            latest[row["cell"]] = row
    assert all(r["status"] == "ok" for r in latest.values()), suite
    return {name: float(r["wall_s"]) for name, r in latest.items()}


@pytest.mark.parametrize("suite", SUITES)
def test_each_suites_small_estimate_is_within_a_factor_of_the_committed_run(suite):
    measured = _measured(suite)
    cells = {c.name: c for c in plan("small", [suite]).cells[suite]}
    # the run's cells are the plan's (the plan has since gained the training suite's final-checkpoint cells, which
    # the run has no rows of; those are left out of the comparison)
    assert set(measured) <= set(cells), sorted(set(measured) - set(cells))[:5]
    assert len(measured) >= 0.6 * len(cells)
    est = sum(cells[name].est_s for name in measured)
    wall = sum(measured.values())
    assert wall / FACTOR <= est <= wall * FACTOR, f"{suite}: estimated {est:.0f} s, measured {wall:.0f} s"


def test_the_small_total_matches_the_committed_run():
    wall = sum(sum(_measured(s).values()) for s in SUITES)
    p = plan("small")
    est = sum(c.est_s for s in SUITES for c in p.cells[s] if c.name in _measured(s))
    assert wall / 1.2 <= est <= wall * 1.2, (est, wall)



def test_the_listed_wall_time_is_never_less_than_the_longest_cell():
    """``--list`` (and the run's banner) spread the cost over the workers, but one cell runs on one worker: at
    64 workers the full budget's wall time is its longest training cell's, not the total over 64."""
    import re

    from pitfleet.experiments.reproduce import describe

    p = plan("full", ["training"])
    longest = max(c.est_s for c in p.cells["training"])
    assert p.est_s() / 64 < longest  # what makes this case bite
    assert p.wall_s(64) == longest and p.wall_s(1) == p.est_s()
    listed = describe(["full"], ["training"], workers=64).splitlines()
    total = next(line for line in listed if line.startswith("  total"))
    minutes = float(re.search(r"~([\d.]+) min of wall time at 64 workers", total).group(1))
    assert minutes == pytest.approx(longest / 60, abs=0.05)
