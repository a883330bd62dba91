"""Markdown tables comparing two learners run for several seeds, from `pitfleet evaluate --json` rows.

Policies are checkpoints of runs named the way `pitfleet train` names them, ``<algo>-<mine>-seed<S>``
(``runs/qmix_gmm-moderate-seed1/checkpoints/best.pt``). Prints, per mine: each run's tons (mean ± 95% CI
over the shifts) and its paired difference to a baseline; ``B - A`` paired on (test set, seed) for each run
seed and pooled over run seeds; and the mean ``B - A`` per test set, to show where B loses.

    python scripts/algo_pairs.py rows.jsonl --a qmix --b qmix_gmm [--baseline random] [--checkpoint best.pt]
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections import defaultdict
from typing import Any

from pitfleet.experiments.evaluate import mean_ci, paired_text

FIELDS = ("policy", "mine", "test_set", "seed", "tons_delivered")
"""the keys of an evaluation row these tables read"""
RUN = re.compile(r"(?:^|/)(?P<algo>[a-z_]+)-(?P<mine>[a-z0-9_]+)-seed(?P<seed>\d+)(?:/|$)")


def run_of(policy: str) -> tuple[str, int] | None:
    """(algo, run seed) of a checkpoint path in a run folder named ``<algo>-<mine>-seed<S>``; None otherwise."""
    match = RUN.search(policy)
    return (match["algo"], int(match["seed"])) if match else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rows", help="JSON lines of `pitfleet evaluate --json`")
    parser.add_argument("--a", default="qmix", help="reference algorithm (default qmix)")
    parser.add_argument("--b", default="qmix_gmm", help="algorithm compared with it (default qmix_gmm)")
    parser.add_argument("--baseline", default="random", help="heuristic each run is also paired with")
    parser.add_argument("--checkpoint", default="best.pt", help="which checkpoint of each run (default best.pt)")
    args = parser.parse_args()
    try:
        with open(args.rows, encoding="utf-8") as f:
            rows: list[dict[str, Any]] = [json.loads(line) for line in f if line.strip()]
    except (OSError, json.JSONDecodeError) as err:
        sys.exit(f"rows: cannot read {args.rows} ({err}); pass the file `pitfleet evaluate --json` wrote")
    for n, row in enumerate(rows, start=1):
        missing = [k for k in FIELDS if not isinstance(row, dict) or k not in row]
        if missing:
            sys.exit(f"rows: row {n} of {args.rows} lacks {', '.join(missing)}; pass the file "
                     "`pitfleet evaluate --json` wrote")
    runs = {r["policy"]: run_of(r["policy"]) if r["policy"].endswith(args.checkpoint) else None for r in rows}
    for mine in sorted({r["mine"] for r in rows}):
        here = [r for r in rows if r["mine"] == mine]
        policies = sorted({r["policy"] for r in here if runs[r["policy"]] and runs[r["policy"]][0] in (args.a, args.b)},
                          key=lambda p: runs[p])
        if not policies:
            continue
        print(f"\n### {mine}\n")
        print(f"| run | tons delivered | Δ vs {args.baseline} (paired 95% CI) |")
        print("|---|---:|---:|")
        for p in policies:
            mean, half = mean_ci([r["tons_delivered"] for r in here if r["policy"] == p])
            algo, seed = runs[p]
            print(f"| {algo} seed {seed} | {mean:,.0f} ± {half:,.0f} | {paired_text(here, p, args.baseline)} |")
        tons: dict[tuple[str, int], dict[tuple[int, int], float]] = defaultdict(dict)
        for r in here:
            run = runs[r["policy"]]
            if run:
                tons[run][(r["test_set"], r["seed"])] = r["tons_delivered"]
        seeds = sorted({s for a, s in tons if a == args.a} & {s for a, s in tons if a == args.b})
        diffs: dict[int, list[tuple[int, float]]] = {}
        for s in seeds:
            a, b = tons[(args.a, s)], tons[(args.b, s)]
            diffs[s] = [(key[0], b[key] - a[key]) for key in sorted(a.keys() & b.keys())]
        print(f"\n| run seed | {args.b} - {args.a} (paired 95% CI) | pairs |")
        print("|---|---:|---:|")
        for label, values in [(str(s), diffs[s]) for s in seeds] + [("pooled", [d for s in seeds for d in diffs[s]])]:
            mean, half = mean_ci([d for _, d in values])
            print(f"| {label} | {mean:+,.0f} ± {half:,.0f} | {len(values)} |")
        sets = sorted({t for s in seeds for t, _ in diffs[s]})
        print(f"\nMean {args.b} - {args.a} per test set (tons, over shift seeds and run seeds):\n")
        print("| " + " | ".join(str(t) for t in sets) + " |")
        print("|" + "---:|" * len(sets))
        cells = []
        for t in sets:
            values = [d for s in seeds for u, d in diffs[s] if u == t]
            cells.append(f"{sum(values) / len(values):+,.0f}")
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
