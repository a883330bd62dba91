"""``pitfleet gmm inspect`` (a GMM-QMIX run's mixture against truck states) and ``gmm sweep`` (its component count)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pitfleet.cli import tables
from pitfleet.cli.args import (
    HOURS_HELP,
    MINE_HELP,
    hours,
    output_path,
    positive_float,
    positive_int,
    run_folder,
    seed,
    strict_int,
    test_set,
)
from pitfleet.console import safe
from pitfleet.errors import PitfleetError, one_line
from pitfleet.mine.limits import MAX_TRUCKS
from pitfleet.mine.presets import EVAL_TEST_SETS

MAX_K = 64
"""the largest component count `gmm sweep --k` takes"""
MAX_SWEEP_RUNS = 100
"""the most runs (component counts x seeds) one `gmm sweep` trains"""


def add_commands(commands: Any) -> None:
    """Add ``gmm inspect`` and ``gmm sweep`` to the top-level subparsers."""
    gm = commands.add_parser("gmm", help="inspect the mixture of a GMM-QMIX run, or sweep its component count")
    gm_commands = gm.add_subparsers(dest="gmm_command", required=True, metavar="COMMAND")
    ins = gm_commands.add_parser("inspect", help="components, their haul-cycle phase and agreement with truck states")
    ins.add_argument("run", help="a qmix_gmm run folder (or a checkpoint .pt)")
    ins.add_argument("--checkpoint", choices=("best", "last"), default="best", help="which checkpoint of the run")
    ins.add_argument("--mine", default=None, help="mine to dispatch (default: the run's own)")
    ins.add_argument("--test-set", type=test_set, default=EVAL_TEST_SETS[0],
                     help=f"preset test set of the shift (default {EVAL_TEST_SETS[0]})")
    ins.add_argument("--trucks", type=positive_int("--trucks", maximum=MAX_TRUCKS), default=None,
                     help="fleet size (default: the run's)")
    ins.add_argument("--seed", type=seed, default=0, help="seed of the labelling shift; agreement is measured "
                     "on seed + 1 (default 0)")
    ins.add_argument("--hours", type=hours, default=8.0, help=HOURS_HELP)
    ins.add_argument("-o", "--output", default=None, help="PNG of the components (default RUN/gmm.png)")
    ins.add_argument("--json", default=None, help="write the summary as JSON")
    ins.set_defaults(handler=cmd_gmm_inspect)
    sw = gm_commands.add_parser("sweep", help="train one qmix_gmm run per K and seed, plot the curves together")
    sw.add_argument("--k", default="3,4,5", help="component counts, comma separated (default 3,4,5)")
    sw.add_argument("--mine", required=True, help=MINE_HELP)
    sw.add_argument("--seeds", default="0-1", help="seeds, a range (default 0-1)")
    sw.add_argument("--trucks", type=positive_int("--trucks", maximum=MAX_TRUCKS), default=None,
                    help="rescale the fleet to N trucks")
    sw.add_argument("--steps", type=positive_int("--steps"), default=None, help="env steps per run")
    sw.add_argument("--minutes", type=positive_float("--minutes"), default=None, help="wall time per run")
    sw.add_argument("--config", default=None, help="TOML file of LearnConfig fields for every run")
    sw.add_argument("--out", default="runs/gmm-sweep", help="folder of the runs and the plot")
    sw.add_argument("--resume", action="store_true", help="keep the runs already in --out and train only the "
                    "missing ones")
    sw.set_defaults(handler=cmd_gmm_sweep)


def _gmm_checkpoint(run: str, which: str) -> Path:
    path = Path(run)
    if path.suffix == ".pt":
        return path
    ckpt = path / "checkpoints" / f"{which}.pt"
    if not ckpt.is_file():
        raise PitfleetError(f"gmm inspect: {ckpt} does not exist; give a qmix_gmm run folder (with checkpoints/)")
    return ckpt


def cmd_gmm_inspect(args: argparse.Namespace) -> int:
    import json

    from rich.table import Table

    from pitfleet._io import atomic_write_text
    from pitfleet.experiments import resolve_policy
    from pitfleet.learn import LearnedPolicy
    from pitfleet.learn.checkpoint import load_checkpoint
    from pitfleet.learn.gmm import GMMParams
    from pitfleet.learn.gmm_report import build_report, collect, plot_report
    from pitfleet.mine import DIFFICULTIES, resolve_mine

    path = _gmm_checkpoint(args.run, args.checkpoint)
    # output paths first: a bad -o should not cost a simulated shift
    out = output_path(args.output, ".png", "-o") if args.output else (
        Path(args.run) / "gmm.png" if Path(args.run).is_dir() else path.with_suffix(".gmm.png"))
    json_path = output_path(args.json, ".json", "--json") if args.json else None
    data = load_checkpoint(path)
    policy = LearnedPolicy.from_checkpoint(data, str(path))
    if policy.cfg.algo != "qmix_gmm":
        raise PitfleetError(f"gmm inspect: {path} is a {policy.cfg.algo} checkpoint; give a qmix_gmm run")
    gmm_state = data.get("gmm")
    if not isinstance(gmm_state, dict) or gmm_state.get("params") is None:
        raise PitfleetError(f"gmm inspect: {path} holds no GMM fit (saved before the first one, after "
                            f"gmm_fit_after = {policy.cfg.gmm_fit_after} truck observations); train longer")
    try:
        params = GMMParams.from_dict(gmm_state["params"])
    except (TypeError, ValueError) as err:
        raise PitfleetError(f"gmm inspect: {path} has unusable GMM parameters ({one_line(str(err))}); "
                            "use another checkpoint") from None
    if policy.cfg.agent_id and args.trucks and args.trucks != policy.n_agents:
        raise PitfleetError(f"--trucks: {path} was trained with agent ids for {policy.n_agents} trucks; drop "
                            "--trucks or give that number")
    spec = args.mine or data.get("mine", {}).get("spec") or ""
    if not spec:
        raise PitfleetError("--mine: the checkpoint does not name its mine; give --mine")
    mine = resolve_mine(spec, args.test_set if spec in DIFFICULTIES else None)
    trucks = args.trucks or policy.n_agents
    mine = mine.with_fleet_size(trucks)
    env = resolve_policy(policy, str(path), setting="run").make_env(mine, args.hours)
    x_label, phase_label = collect(policy, env, args.seed)
    x, phase = collect(policy, env, args.seed + 1)  # agreement on a shift the labels did not see
    try:
        report = build_report(policy, params, x_label, phase_label, x, phase)
    except ValueError as err:
        raise PitfleetError(f"gmm inspect: {one_line(str(err))}; try a longer shift (--hours) or another "
                            "seed") from None
    table = Table(title=f"GMM components of {safe(path)} on {safe(mine.name)}: labelled on seed {args.seed}, "
                        "agreement on "
                        f"seed {args.seed + 1} ({len(report.truth):,} truck observations)")
    # one column per component: K is small, the feature list is not
    table.add_column("component")
    for k in range(params.k):
        table.add_column(str(k), justify="right")
    table.add_row("phase label", *report.labels)
    table.add_row("weight", *(f"{w:.3f}" for w in params.weights))
    for f, name in enumerate(report.features):
        table.add_row(f"mean {name}", *(f"{params.means[k, f]:+.2f}" for k in range(params.k)))
    tables.console().print(table)
    shares = ", ".join(f"{k} {100 * v:.1f}%" for k, v in report.phase_share.items())
    print(f"label agreement with the simulator's truck states: {100 * report.agreement:.1f}% "
          f"(chance {100 * report.chance:.1f}%; phases: {shares})")
    names = plot_report(report, out)
    print(f"wrote {out} ({names[0]} x {names[1]})")
    if json_path is not None:
        target = json_path
        summary = {"checkpoint": str(path), "mine": mine.name, "seed": args.seed, **report.to_dict()}
        atomic_write_text(target, json.dumps(summary, indent=2) + "\n")
        print(f"wrote {target}")
    return 0


def cmd_gmm_sweep(args: argparse.Namespace) -> int:
    from rich.table import Table

    from pitfleet.experiments import SweepRun, gmm_sweep
    from pitfleet.learn import LearnConfig, load_config
    from pitfleet.ranges import parse_seeds

    items = args.k.split(",")
    if not all(item.strip() for item in items):
        raise PitfleetError(f"--k: {args.k!r} has an empty item; give component counts separated by commas, "
                            "e.g. --k 3,4,5")
    try:
        ks = sorted({strict_int(k.strip()) for k in items})
    except ValueError:
        raise PitfleetError(f"--k: {args.k!r} is not a comma-separated list of whole numbers; e.g. --k 3,4,5") from None
    if not ks or ks[0] < 1 or ks[-1] > MAX_K:
        raise PitfleetError(f"--k: component counts must be 1..{MAX_K}, got {args.k}")
    seeds = list(parse_seeds(args.seeds, name="--seeds"))
    out = run_folder(args.out, "--out")
    if len(ks) * len(seeds) > MAX_SWEEP_RUNS:
        raise PitfleetError(f"--k/--seeds: {len(ks) * len(seeds)} runs; sweep at most {MAX_SWEEP_RUNS} at once")
    base = load_config(args.config) if args.config else LearnConfig()
    if args.minutes is None and args.steps is None and not base.max_minutes and base.steps == LearnConfig().steps:
        raise PitfleetError("--minutes/--steps: a sweep needs a budget per run; give --minutes M or --steps N")

    def started(run: SweepRun, what: str) -> None:
        print(f"k={run.k} seed={run.seed}: {what} {run.run_dir}")

    result = gmm_sweep(args.mine, ks, seeds, out, base=base, trucks=args.trucks, steps=args.steps,
                       minutes=args.minutes, resume=args.resume, on_run=started)
    print(f"wrote {result.plot}")
    table = Table(title=f"GMM-QMIX component-count sweep on {safe(args.mine)} (greedy evaluation tons)")
    for col in ("K", "seeds", "best eval tons (mean)", "final eval tons (mean)"):
        table.add_column(col, justify="right")
    for row in result.rows:
        table.add_row(str(row.k), str(row.runs), "-" if row.best_mean is None else f"{row.best_mean:,.0f}",
                      "-" if row.final_mean is None else f"{row.final_mean:,.0f}")
    tables.console().print(table)
    return 0
