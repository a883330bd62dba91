"""``pitfleet evaluate``: every policy on the same mines, test sets and seeds; means, CIs and paired differences."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from pitfleet._io import git_revision
from pitfleet.cli import tables
from pitfleet.cli.args import hours, output_path, positive_int
from pitfleet.cli.tables import pm
from pitfleet.console import printable, safe
from pitfleet.errors import PitfleetError, one_line
from pitfleet.mine.limits import MAX_TRUCKS
from pitfleet.mine.presets import EVAL_TEST_SETS, N_TEST_SETS

EVAL_SETS_TEXT = f"{EVAL_TEST_SETS[0]}-{EVAL_TEST_SETS[-1]}"
"""the evaluation test sets as a range (``7-12``)"""
MAX_SHIFTS = 100_000
"""the most shifts one `pitfleet evaluate` runs (100,000 8-hour shifts take about 1.6 hours on 2 cores)"""
MAX_WORKERS = 64
"""the most processes `pitfleet evaluate --workers` starts (each is a Python process of about 90 MB, 30 MB of it its
own, with its own copy of the mines; more processes than CPUs only add memory and start-up time)"""


def add_commands(commands: Any) -> None:
    """Add ``evaluate`` to the top-level subparsers."""
    from pitfleet.dispatch import dispatcher_names

    ev = commands.add_parser("evaluate", help="compare dispatchers over test sets and seeds (common random numbers)")
    ev.add_argument("--policy", required=True,
                    help=f"comma-separated dispatchers, or all: {', '.join(dispatcher_names())}")
    ev.add_argument("--mine", required=True, help="comma-separated presets or mine files")
    ev.add_argument("--test-sets", default=None, help=f"preset test sets, e.g. 1-{N_TEST_SETS} or "
                    f"{EVAL_SETS_TEXT} (default 1-{N_TEST_SETS})")
    ev.add_argument("--seeds", default="0-9", help="seeds, e.g. 0-9 (default 0-9)")
    ev.add_argument("--hours", type=hours, default=None,
                    help="shift length, at most 168 (default: the mines' shift_hours when they all give one, else 8)")
    ev.add_argument("--trucks", type=positive_int("--trucks", maximum=MAX_TRUCKS), default=None,
                    help="rescale every fleet to N trucks keeping its mix of types")
    ev.add_argument("--workers", type=positive_int("--workers", maximum=MAX_WORKERS), default=None,
                    help=f"processes (default: every CPU, at most {MAX_WORKERS})")
    ev.add_argument("--traces", default=None, metavar="DIR",
                    help="a folder of shift traces (made if missing): a checkpoint that reads a dispatcher's "
                         "suggestions replays each shift from it where its actions are the trace's, instead of "
                         "asking the dispatcher again (same rows, less time; see docs/guide/learning.md)")
    ev.add_argument("--baseline", default=None, help="policy the paired differences are taken against "
                    "(default greedy, if listed)")
    ev.add_argument("--json", default=None, help="write one JSON line per (policy, mine, test set, seed), "
                    "each as soon as its shift is done")
    again = ev.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true", help="keep the rows --json FILE holds (same settings) and "
                       "run only the missing ones")
    again.add_argument("--force", action="store_true", help="replace an existing --json FILE")
    ev.set_defaults(handler=cmd_evaluate)


def cmd_evaluate(args: argparse.Namespace) -> int:
    import contextlib

    from rich.table import Table

    from pitfleet.dispatch import dispatcher_names
    from pitfleet.dispatch.base import canonical_name
    from pitfleet.experiments import EVAL_KEY, EvaluationInterrupted, RowFile, evaluation_grid, resolve_policy
    from pitfleet.experiments.evaluate import default_workers, evaluate, make_tasks, paired_difference, summarise
    from pitfleet.experiments.policies import is_checkpoint
    from pitfleet.mine import DIFFICULTIES, resolve_mine
    from pitfleet.progress import progress_bar
    from pitfleet.ranges import parse_range, parse_seeds

    policies = dispatcher_names() if args.policy == "all" else [p.strip() for p in args.policy.split(",")]
    if not all(policies):
        raise PitfleetError(f"--policy: {args.policy!r} has an empty item; give dispatchers or checkpoints "
                            "separated by commas")
    seen: dict[str, str] = {}
    for name in policies:
        # a checkpoint by the file it names: run.pt and ./run.pt are one policy
        key = str(Path(name).resolve()) if is_checkpoint(name) else canonical_name(name)
        if key in seen:
            raise PitfleetError(f"--policy: {name} repeats {seen[key]}; list each policy once")
        seen[key] = name
    resolved = [resolve_policy(name) for name in policies]  # unknown names and bad checkpoints fail here
    learned = [policy for policy in resolved if policy.learned is not None]
    mines = [m.strip() for m in args.mine.split(",")]
    if not all(mines):
        raise PitfleetError(f"--mine: {args.mine!r} has an empty item; give presets or mine files separated by commas")
    mine_keys: dict[str, str] = {}
    for spec in mines:  # a mine file by the file it names: mm.toml and ./mm.toml are one mine
        key = spec if spec in DIFFICULTIES else str(Path(spec).resolve())
        if key in mine_keys:
            again = "" if mine_keys[key] == spec else f" ({spec} is {mine_keys[key]})"
            raise PitfleetError(f"--mine: {args.mine} lists a mine twice{again}; list each mine once")
        mine_keys[key] = spec
    shift_hours = set()
    for spec in mines:
        mine_obj = resolve_mine(spec, None)  # a broken mine file fails here, with its one-line message
        shift_hours.add(mine_obj.shift_hours)
        fitted = mine_obj.with_fleet_size(args.trucks) if args.trucks else mine_obj
        for policy in learned:  # a checkpoint that does not fit a mine fails now, not mid-run
            policy.make_env(fitted, 0.1)
    if args.hours is None:
        args.hours = shift_hours.pop() if len(shift_hours) == 1 and None not in shift_hours else 8.0
    if args.test_sets is not None and not any(spec in DIFFICULTIES for spec in mines):
        raise PitfleetError("--test-sets: applies to presets only, and every --mine here is a mine file; drop it")
    test_sets_text = f"1-{N_TEST_SETS}" if args.test_sets is None else args.test_sets
    test_sets = parse_range(test_sets_text, name="--test-sets", low=1, high=N_TEST_SETS)
    seeds = parse_seeds(args.seeds, name="--seeds")
    json_path = None
    if args.json:
        json_path = Path(args.json)
        if json_path.suffix.lower() not in (".jsonl", ".json"):
            raise PitfleetError(f"--json: {json_path} should end in .jsonl (JSON lines)")
        json_path = output_path(args.json, json_path.suffix.lower(), "--json")
    elif args.resume or args.force:
        raise PitfleetError(f"{'--resume' if args.resume else '--force'}: applies to the rows of --json FILE; "
                            "give --json")
    baseline = args.baseline or ("greedy" if "greedy" in policies else policies[0])
    if baseline not in policies:
        raise PitfleetError(f"--baseline: {baseline} is not among --policy {','.join(policies)}; add it there")
    shifts = len(policies) * len(seeds) * sum(len(test_sets) if m in DIFFICULTIES else 1 for m in mines)
    if shifts > MAX_SHIFTS:  # counted before the task list is built
        raise PitfleetError(f"--seeds: {shifts:,} shifts asked for (policies x mines x test sets x seeds), "
                            f"more than {MAX_SHIFTS:,}; use fewer seeds or test sets, or split the run")
    traces = None
    if args.traces is not None:
        folder = Path(args.traces)
        if folder.exists() and not folder.is_dir():
            raise PitfleetError(f"--traces: {args.traces} is not a folder; give a folder (it is made if missing)")
        if folder.parent.exists() and not folder.parent.is_dir():
            raise PitfleetError(f"--traces: {folder.parent} is not a folder; give a path inside a folder")
        if not folder.parent.is_dir():
            raise PitfleetError(f"--traces: the folder {folder.parent} does not exist; create it first")
        traces = str(folder)
    tasks = make_tasks(policies, mines, test_sets, seeds, args.hours, args.trucks, traces)
    workers = min(args.workers or min(default_workers(), MAX_WORKERS), len(tasks))
    console = tables.console()
    out = None
    if json_path:  # written row by row as shifts finish (see pitfleet.experiments.rows)
        out = RowFile(json_path, EVAL_KEY, evaluation_grid(policies, mines, test_sets, seeds, args.hours, args.trucks),
                      resume=args.resume, force=args.force, extra={"revision": git_revision()}, what="--json")
    try:
        with contextlib.nullcontext() if out is None else out, progress_bar("shifts", transient=True) as bar:
            job = bar.add_task("evaluate", total=len(tasks))
            rows = evaluate(tasks, workers, progress=lambda done, total: bar.update(job, completed=done), out=out)
    except EvaluationInterrupted as stop:
        print(f"pitfleet: {one_line(str(stop))}", file=sys.stderr)
        return 130
    for mine in mines:
        mine_rows = [r for r in rows if r["mine"] == mine]
        sets = f"test sets {test_sets_text}" if mine in DIFFICULTIES else "mine file"
        table = Table(title=f"{safe(mine)}: {sets}, seeds {safe(args.seeds)}, {args.hours:g} h, "
                            f"{mine_rows[0]['trucks']} trucks - mean ± 95% CI over {len(mine_rows) // len(policies)} "
                            "shifts")
        for column in ("policy", "tons delivered", "cycles", "wait min/cycle", "truck util", "shovel util",
                       "L/t", "CO2 kg/t", "% of bound", f"Δ tons vs {safe(baseline)}"):
            table.add_column(column, justify="left" if column == "policy" else "right")
        summaries = sorted(summarise(mine_rows, ("policy",)), key=lambda s: -s["tons_delivered"])
        for s in summaries:
            diff, half, _ = paired_difference(mine_rows, s["policy"], baseline)
            verdict = "" if s["policy"] == baseline else (" beats" if half == half and diff - half > 0 else
                                                          " worse" if half == half and diff + half < 0 else " tie")
            table.add_row(
                safe(s["policy"]), pm(s["tons_delivered"], s["tons_delivered_ci"], ",.0f"),
                pm(s["cycles"], s["cycles_ci"], ".1f"),
                pm(s["wait_min_per_cycle"], s["wait_min_per_cycle_ci"], ".2f"),
                pm(100 * s["truck_utilisation"], 100 * s["truck_utilisation_ci"], ".1f"),
                pm(100 * s["shovel_utilisation"], 100 * s["shovel_utilisation_ci"], ".1f"),
                pm(s["litres_per_ton"], s["litres_per_ton_ci"], ".3f"),
                pm(s["co2_kg_per_ton"], s["co2_kg_per_ton_ci"], ".3f"),
                pm(s["pct_of_upper_bound"], s["pct_of_upper_bound_ci"], ".1f"),
                "-" if s["policy"] == baseline else pm(diff, half, ",.0f") + verdict,
            )
        console.print(table)
    if out is not None:
        resumed = f" ({out.resumed} of them kept from before)" if out.resumed else ""
        print(f"wrote {len(rows)} rows{resumed} to {printable(json_path)}")
    return 0
