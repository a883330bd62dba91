"""Turn `pitfleet evaluate --json` rows into the markdown tables of docs/results/baselines.md.

    python scripts/baselines_md.py rows.jsonl > tables.md
"""

from __future__ import annotations

import json
import sys

from pitfleet.experiments import summarise
from pitfleet.experiments.evaluate import paired_text


def main() -> None:
    with open(sys.argv[1], encoding="utf-8") as lines:
        rows = [json.loads(line) for line in lines]
    policies = sorted({r["policy"] for r in rows})
    mines = list(dict.fromkeys(r["mine"] for r in rows))
    out = []
    for mine in mines:
        mine_rows = [r for r in rows if r["mine"] == mine]
        seeds = sorted({r["seed"] for r in mine_rows})
        sets = sorted({r["test_set"] for r in mine_rows})
        summaries = sorted(summarise(mine_rows, ("policy",)), key=lambda s: -s["tons_delivered"])
        order = [s["policy"] for s in summaries]
        out.append(f"### {mine}: {len(sets)} test sets x {len(seeds)} seeds, {mine_rows[0]['hours']:g} h, "
                   f"{mine_rows[0]['trucks']} trucks\n")
        out.append("| dispatcher | tons delivered | cycles | wait min/cycle | truck util % | shovel util % | L/t "
                   "| kg CO2/t | % of bound | Δ tons vs greedy | Δ tons vs random |")
        out.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for s in summaries:
            cells = [s["policy"]]
            for key, scale, fmt in (("tons_delivered", 1, ",.0f"), ("cycles", 1, ".1f"),
                                    ("wait_min_per_cycle", 1, ".2f"), ("truck_utilisation", 100, ".1f"),
                                    ("shovel_utilisation", 100, ".1f"), ("litres_per_ton", 1, ".3f"),
                                    ("co2_kg_per_ton", 1, ".3f"), ("pct_of_upper_bound", 1, ".1f")):
                cells.append(f"{format(scale * s[key], fmt)} ± {format(scale * s[key + '_ci'], fmt)}")
            cells += [paired_text(mine_rows, s["policy"], base) for base in ("greedy", "random")]
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
        out.append(f"Tons delivered per test set (mean of {len(seeds)} seeds):\n")
        out.append("| test set | " + " | ".join(order) + " | bound |")
        out.append("|---:|" + "---:|" * (len(order) + 1))
        for t in sets:
            cells = [str(t)]
            bound = None
            for p in order:
                vals = [r["tons_delivered"] for r in mine_rows if r["test_set"] == t and r["policy"] == p]
                bound = next(r["upper_bound_tons"] for r in mine_rows if r["test_set"] == t)
                cells.append(f"{sum(vals) / len(vals):,.0f}")
            cells.append(f"{bound:,.0f}")
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    assert policies
    print("\n".join(out))


if __name__ == "__main__":
    main()
