"""Resource profile of QMIX against GMM-QMIX: training time to a fixed number of env steps, fleet-decision
latency (mean, p95; for GMM-QMIX including the posterior and its embedding), process CPU (% of one core,
sampled with psutil while training) and peak memory, per fleet size and difficulty.

Every (algo, difficulty, trucks) cell runs in a fresh process, so peak memory is that cell's own. Training
uses the default config except: ``--steps`` env steps, a 1-hour training shift, one short evaluation at the end
(0.5 h, one test set, one seed), and for GMM-QMIX a first fit after 2,000 truck observations and refits every
``--steps // 3`` steps, so fitting costs are inside the time. One JSON object per line, then a table.

    python benchmarks/qmix_vs_gmm.py [--steps 3000] [--trucks 5,10,20,50] [--difficulties simple,moderate,difficult]
        [--algos qmix,qmix_gmm] [--decisions 2000] [--plot docs/img/qmix-vs-gmm.png] [--jsonl rows.jsonl]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, add_json_option, emit, git_revision, use_json


def cell(algo: str, difficulty: str, trucks: int, steps: int, decisions: int) -> dict:
    """One measurement, in this process (called in a child process by ``main``)."""
    import numpy as np
    import psutil
    import torch

    from pitfleet.experiments.resources import ResourceSampler
    from pitfleet.learn import LearnConfig, LearnedPolicy, train
    from pitfleet.mine import preset

    torch.set_num_threads(1)
    process = psutil.Process()
    cfg = LearnConfig(algo=algo, steps=steps, hours=1.0, eval_every=10**9, eval_seeds=(0,), eval_test_sets=(7,),
                      eval_hours=0.5, gmm_fit_after=2000, gmm_refit_every=max(1, steps // 3))
    mines = {t: preset(difficulty, t).with_fleet_size(trucks) for t in range(1, 7)}
    evals = {7: preset(difficulty, 7).with_fleet_size(trucks)}
    with tempfile.TemporaryDirectory() as tmp:
        with ResourceSampler(interval_s=0.5) as sampler:
            start = time.perf_counter()
            result = train(cfg, mines, Path(tmp) / "run", train_sets=list(range(1, 7)), eval_mines=evals,
                           progress=False, log=lambda _: None)
            train_s = time.perf_counter() - start
        policy = LearnedPolicy.load(Path(tmp) / "run" / "checkpoints" / "last.pt")
    env = policy.make_env(evals[7], 1.0)
    env.reset(0)
    obs, masks = env.get_obs_array(), env.get_avail_actions()
    policy.reset(trucks)
    for _ in range(200):
        policy.act(obs, masks)
    times = np.empty(decisions)
    for i in range(decisions):
        t = time.perf_counter()
        policy.act(obs, masks)
        times[i] = time.perf_counter() - t
    peak = max(sampler.peak_rss, process.memory_info().rss)
    try:
        import resource

        peak = max(peak, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
    except ImportError:  # not on every platform
        pass
    return {"algo": algo, "trucks": trucks, "difficulty": difficulty, "steps": result.steps,
            "train_s": round(train_s, 2),
            "updates": result.updates, "mean_ms": round(1000 * float(times.mean()), 4),
            "p95_ms": round(1000 * float(np.percentile(times, 95)), 4),
            "cpu_pct": round(float(np.median(sampler.samples)), 1) if sampler.samples else None,
            "peak_mb": round(peak / 2**20, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="env steps of training per cell")
    parser.add_argument("--trucks", default="5,10,20,50")
    parser.add_argument("--difficulties", default="simple,moderate,difficult")
    parser.add_argument("--algos", default="qmix,qmix_gmm")
    parser.add_argument("--decisions", type=int, default=2000)
    parser.add_argument("--plot", default=None, help="PNG of train time and p95 latency against fleet size")
    parser.add_argument("--jsonl", default=None,
                        help="file of result rows: each row is appended when measured, cells already in it are "
                             "not run again (an interrupted benchmark continues), and the table and plot cover "
                             "every row of this benchmark in it")
    parser.add_argument("--cell", default=None, help=argparse.SUPPRESS)  # algo,difficulty,trucks: child mode
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    if args.cell:
        algo, difficulty, trucks = args.cell.split(",")
        print(json.dumps(cell(algo, difficulty, int(trucks), args.steps, args.decisions)))
        return
    try:
        fleet_sizes = [int(t) for t in args.trucks.split(",")]
    except ValueError:
        sys.exit(f"--trucks: {args.trucks!r} is not a comma-separated list of whole numbers; e.g. --trucks 5,10")
    unknown = sorted(set(args.difficulties.split(",")) - {"simple", "moderate", "difficult"})
    if unknown or set(args.algos.split(",")) - {"qmix", "qmix_gmm"}:
        sys.exit("--difficulties/--algos: use simple,moderate,difficult and qmix,qmix_gmm "
                 f"(got {args.difficulties!r}, {args.algos!r})")
    revision = git_revision()
    rows = read_rows(Path(args.jsonl), args.steps) if args.jsonl else []
    done = {(r["algo"], r["difficulty"], r["trucks"]) for r in rows}
    for difficulty in args.difficulties.split(","):
        for trucks in fleet_sizes:
            for algo in args.algos.split(","):
                if (algo, difficulty, trucks) in done:
                    continue
                out = subprocess.run([sys.executable, __file__, "--cell", f"{algo},{difficulty},{trucks}",
                                      "--steps", str(args.steps), "--decisions", str(args.decisions)],
                                     capture_output=True, text=True, cwd=ROOT)
                if out.returncode != 0:
                    sys.exit(f"cell {algo}/{difficulty}/{trucks} failed:\n{out.stderr[-2000:]}")
                row = {"bench": "qmix_vs_gmm", "revision": revision, "requested_steps": args.steps,
                       **json.loads(out.stdout.strip().splitlines()[-1])}
                emit(row)
                rows.append(row)
                if args.jsonl:
                    with open(args.jsonl, "a", encoding="utf-8") as f:
                        f.write(json.dumps(row) + "\n")
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"QMIX vs GMM-QMIX, {args.steps:,} env steps of training per cell")
    for col in ("difficulty", "trucks", "algo", "train s", "mean ms", "p95 ms", "CPU %", "peak MB"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(r["difficulty"], str(r["trucks"]), r["algo"], f"{r['train_s']:.1f}", f"{r['mean_ms']:.3f}",
                      f"{r['p95_ms']:.3f}", f"{r['cpu_pct']}", f"{r['peak_mb']:.0f}")
    Console(stderr=True).print(table)
    if args.plot:
        plot(rows, Path(args.plot))


def read_rows(path: Path, steps: int) -> list[dict]:
    """The rows of this benchmark in a JSON-lines file (none if it does not exist); rows measured with
    another ``--steps`` are refused, since their training times are not comparable."""
    if not path.is_file():
        return []
    rows = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        try:
            row = json.loads(line) if line.strip() else None
        except json.JSONDecodeError:
            sys.exit(f"--jsonl: line {n} of {path} is not JSON; remove it or pass another file")
        if not isinstance(row, dict) or row.get("bench") != "qmix_vs_gmm":
            continue
        if "requested_steps" not in row:
            sys.exit(f"--jsonl: line {n} of {path} does not say its --steps (requested_steps); pass another file")
        if row["requested_steps"] != steps:
            sys.exit(f"--jsonl: {path} holds rows of --steps {row['requested_steps']}; pass --steps "
                     f"{row['requested_steps']} or another file")
        rows.append(row)
    return rows


def plot(rows: list[dict], path: Path) -> None:
    """Training time, p95 latency and peak memory against fleet size, one line per (algo, difficulty)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for key, ax, title in (("train_s", axes[0], "training time (s)"), ("p95_ms", axes[1], "fleet decision p95 (ms)"),
                           ("peak_mb", axes[2], "peak memory (MB)")):
        for algo in sorted({r["algo"] for r in rows}):
            for difficulty in sorted({r["difficulty"] for r in rows}):
                sel = sorted((r["trucks"], r[key]) for r in rows if r["algo"] == algo and r["difficulty"] == difficulty)
                if sel:
                    ax.plot([s[0] for s in sel], [s[1] for s in sel], marker="o",
                            linestyle="-" if algo == "qmix" else "--", label=f"{algo} {difficulty}")
        ax.set_title(title)
        ax.set_xlabel("trucks")
        ax.set_xscale("log")
    axes[0].legend(fontsize=7)
    from pitfleet.learn.plot import save_png

    save_png(fig, path)


if __name__ == "__main__":
    main()
