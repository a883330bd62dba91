"""Markdown table of tons delivered with paired differences against two baselines, from `pitfleet evaluate --json`.

    python scripts/paired_table.py rows.jsonl --baselines greedy,random [--mine simple]
"""

from __future__ import annotations

import argparse
import json

from pitfleet.experiments.evaluate import paired_text, summarise


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rows")
    parser.add_argument("--baselines", default="greedy,random")
    parser.add_argument("--mine", default=None)
    args = parser.parse_args()
    with open(args.rows, encoding="utf-8") as f:
        rows = [json.loads(line) for line in f if line.strip()]
    if args.mine:
        rows = [r for r in rows if r["mine"] == args.mine]
    baselines = args.baselines.split(",")
    summary = sorted(summarise(rows), key=lambda s: -s["tons_delivered"])
    heads = " | ".join(f"Δ tons vs {b} (paired 95% CI)" for b in baselines)
    print(f"| policy | tons delivered | wait min/cycle | {heads} |")
    print("|---|---:|---:|" + "---:|" * len(baselines))
    for s in summary:
        cells = [paired_text(rows, s["policy"], b) for b in baselines]
        print(f"| {s['policy']} | {s['tons_delivered']:,.0f} ± {s['tons_delivered_ci']:,.0f} | "
              f"{s['wait_min_per_cycle']:.2f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
