"""Headroom of choosing a dispatcher per shift with hindsight: from `pitfleet evaluate --json` rows, the mean tons
of the best of ``--policies`` on each (mine, test set, seed) shift, against ``--baseline`` on the same shifts.

An oracle that knew every shift's outcome in advance and ran the best of the listed dispatchers on each shift;
no dispatcher can know that, so the figure bounds from above what choosing among them, shift by shift, could
add. Prints one JSON row per policy set (the paired difference's mean, its 95% t-interval over shifts, and how
often each policy is the pick).

    python scripts/oracle_pick.py rows.jsonl [more.jsonl ...] --baseline rollout_auction \
        --policies auction,rollout,rollout_auction [--policies ...]
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from collections import Counter

from pitfleet._io import git_revision
from pitfleet.experiments.stats import mean_ci


def oracle_rows(rows: list[dict], baseline: str, policies: list[str]) -> dict:
    """The oracle's row for one policy set (see the module docstring)."""
    tons: dict[tuple, dict[str, float]] = {}
    for row in rows:
        key = (row.get("mine_name", row["mine"]), row["test_set"], row["seed"])
        tons.setdefault(key, {})[row["policy"]] = float(row["tons_delivered"])
    shifts = [k for k, by in sorted(tons.items()) if baseline in by and all(p in by for p in policies)]
    if len(shifts) < 2:
        raise ValueError(f"--policies: fewer than 2 shifts hold rows of {baseline} and of every listed policy; "
                         "list policies the rows hold")
    picks = [max(policies, key=lambda p: tons[k][p]) for k in shifts]  # the first of equal tons
    diffs = [tons[k][p] - tons[k][baseline] for k, p in zip(shifts, picks, strict=True)]
    base = sum(tons[k][baseline] for k in shifts) / len(shifts)
    mean, half = mean_ci(diffs)
    return {"script": "oracle_pick", "baseline": baseline, "policies": ",".join(policies), "shifts": len(shifts),
            "baseline_t": round(base, 1), "diff_t": round(mean, 1), "diff_half_t": round(half, 1),
            "diff_pct": round(100 * mean / base, 2), "diff_half_pct": round(100 * half / base, 2),
            "picks": dict(Counter(picks).most_common())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rows", nargs="+")
    parser.add_argument("--baseline", required=True)
    parser.add_argument("--policies", action="append", required=True, help="comma-separated; repeat for more sets")
    args = parser.parse_args()
    rows = []
    try:
        for path in args.rows:
            with open(path, encoding="utf-8") as f:
                for number, line in enumerate(f, 1):
                    if not line.strip():
                        continue
                    try:
                        row = json.loads(line)
                    except ValueError:
                        raise ValueError(f"{path} line {number}: not JSON; give rows of pitfleet evaluate "
                                         "--json") from None
                    lacking = [k for k in ("policy", "mine", "test_set", "seed", "tons_delivered")
                               if not isinstance(row, dict) or k not in row]
                    if lacking:
                        raise ValueError(f"{path} line {number}: lacks {lacking[0]}; give rows of pitfleet "
                                         "evaluate --json")
                    rows.append(row)
        out = [oracle_rows(rows, args.baseline, [p.strip() for p in text.split(",") if p.strip()])
               for text in args.policies]
    except (OSError, ValueError, KeyError, TypeError) as error:  # a missing file, a line that is not a row
        print(f"oracle_pick: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    stamp = {"revision": git_revision(), "date": datetime.datetime.now(datetime.UTC).date().isoformat()}
    for row in out:
        print(json.dumps({**row, **stamp}))


if __name__ == "__main__":
    main()
