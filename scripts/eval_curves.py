"""One PNG of the periodic greedy evaluations of several runs, one panel per mine, one colour per algorithm
(a line per run seed): how the evaluation tons move while training.

Runs are folders named the way `pitfleet train` names them, ``<algo>-<mine>-seed<S>``.

    python scripts/eval_curves.py runs/qmix-*-seed* runs/qmix_gmm-*-seed* -o docs/img/eval-curves.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pitfleet.errors import PitfleetError
from pitfleet.learn.plot import read_metrics, save_png

sys.path.insert(0, str(Path(__file__).resolve().parent))
from algo_pairs import RUN


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("-o", "--output", type=Path, required=True)
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves: dict[str, list[tuple[str, int, list[tuple[float, float]]]]] = {}
    try:
        for run in args.runs:
            match = RUN.search(run.name)
            if not match:
                sys.exit(f"runs: {run} is not named <algo>-<mine>-seed<S>; pass run folders of pitfleet train")
            points = read_metrics(run).get("eval_tons", [])
            curves.setdefault(match["mine"], []).append((match["algo"], int(match["seed"]), points))
    except PitfleetError as err:
        sys.exit(str(err))
    algos = sorted({a for runs in curves.values() for a, _, _ in runs})
    colours = {a: f"C{i}" for i, a in enumerate(algos)}
    fig, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 3.8), squeeze=False)
    for ax, (mine, runs) in zip(axes[0], sorted(curves.items()), strict=True):
        for algo, seed, points in sorted(runs):
            ax.plot([p[0] for p in points], [p[1] / 1000 for p in points], marker="o", markersize=3,
                    color=colours[algo], linestyle="-" if seed % 2 == 0 else "--", label=f"{algo} seed {seed}")
        ax.set_title(f"{mine}: greedy evaluation, test sets 7-12")
        ax.set_xlabel("env steps")
        ax.set_ylabel("kt per 8-h shift")
        ax.legend(fontsize=7)
    try:
        save_png(fig, args.output)
    except OSError as err:
        sys.exit(f"--output: cannot write {args.output} ({err.strerror}); pass a writable path")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
