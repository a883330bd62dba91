"""Rerun every benchmark of docs/results/benchmarks.md, one after another, appending their rows to one file.

Usage:
    python benchmarks/run_all.py                      # the page's commands, rows to
                                                      # docs/results/data/benchmarks-<today>.jsonl
    python benchmarks/run_all.py --list               # the commands and their rough cost on a quiet machine
    python benchmarks/run_all.py --only routing,sim_throughput --date 2026-12-24
    python benchmarks/run_all.py --dev --date dev     # the smallest settings of each (rows for developing the page)

Each benchmark runs as its own process with ``--json FILE``, so every row it prints is appended to FILE as it is
made (a benchmark that fails keeps the rows before it; rerun it alone with ``--only NAME --append``). A
benchmark the file already has rows of is refused without ``--append``, so a table does not show two runs.
Before each, a ``bench=run_all`` row records the command and the machine's 1-minute load average; every
benchmark row carries its own load average as well. Run on an otherwise idle machine: the figures are wall times.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import re
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from _common import ROOT, append_rows, git_revision

DATA = ROOT / "docs" / "results" / "data"


@dataclass(frozen=True)
class Bench:
    """One benchmark command of the page."""

    name: str
    script: str
    args: tuple[str, ...]
    """the page's arguments"""
    dev_args: tuple[str, ...]
    """the smallest settings the script allows (``--dev``)"""
    minutes: float
    """rough cost of the page's command on a quiet 2-core machine"""


BENCHES: tuple[Bench, ...] = (
    Bench("sim_throughput", "sim_throughput.py", ("--repeat", "5", "--modes", "dispatch,grid"),
          ("--repeat", "1", "--modes", "dispatch,grid", "--hours", "1"), 1.5),
    Bench("replay", "replay.py", ("--repeat", "3"),
          ("--repeat", "1", "--hours", "1", "--frames", "60", "--replot-frames", "2"), 2),
    Bench("routing", "routing.py", (), ("--repeat", "1"), 0.3),
    Bench("env_throughput", "env_throughput.py", ("--repeat", "5"), ("--repeat", "1", "--hours", "1"), 1),
    Bench("decision_window", "decision_window.py", (), ("--seeds", "1"), 1),
    Bench("train_throughput", "train_throughput.py", ("--repeat", "5"), ("--repeat", "1", "--trucks", "5"), 2),
    Bench("inference_latency", "inference_latency.py", ("--algo", "qmix,qmix_gmm"),
          ("--algo", "qmix,qmix_gmm", "--decisions", "100"), 3),
    Bench("head_latency", "head_latency.py", ("--rounds", "3"), ("--rounds", "1", "--decisions", "100"), 1),
    Bench("decision_latency", "decision_latency.py", ("--rounds", "5", "--decisions", "1000", "--updates", "10"),
          ("--rounds", "1", "--decisions", "50", "--updates", "1"), 4),
    Bench("agent_update", "agent_update.py", ("--rounds", "20"), ("--rounds", "1", "--episodes", "2"), 3),
    Bench("update_cost", "update_cost.py", ("--updates", "20"), ("--updates", "1", "--warmup", "1", "--fill", "0.02"),
          5),
    Bench("qmix_vs_gmm", "qmix_vs_gmm.py",
          ("--steps", "1000", "--trucks", "5,10,20,50", "--difficulties", "simple,moderate,difficult"),
          ("--steps", "100", "--trucks", "5", "--difficulties", "simple"), 7),
)
NAMES = tuple(b.name for b in BENCHES)
_DATE = re.compile(r"[A-Za-z0-9][A-Za-z0-9-]{0,39}")


def command(bench: Bench, dev: bool) -> list[str]:
    """The benchmark's command line, without ``--json`` (``python`` is this interpreter)."""
    return [sys.executable, f"benchmarks/{bench.script}", *(bench.dev_args if dev else bench.args)]


def shown(bench: Bench, dev: bool) -> str:
    """The command as the page writes it."""
    return shlex.join(["python", f"benchmarks/{bench.script}", *(bench.dev_args if dev else bench.args)])


def where(path: Path) -> str:
    """A path as the messages write it: relative to the repository where it is inside it."""
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def already_run(path: Path) -> set[str]:
    """The benchmarks a rows file already holds a ``run_all`` row of (none if it does not exist)."""
    if not path.exists():
        return set()
    names = set()
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and row.get("bench") == "run_all":
            names.add(str(row.get("name")))
    return names


def main(argv: list[str] | None = None) -> int:
    """Run the chosen benchmarks; the exit status is 1 if one failed, 2 for bad arguments."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--date", default=dt.datetime.now(dt.UTC).date().isoformat(),
                        help="names the rows file, docs/results/data/benchmarks-DATE.jsonl (default: today, UTC)")
    parser.add_argument("--only", default=None, help=f"comma-separated names, of {','.join(NAMES)}")
    parser.add_argument("--list", action="store_true", help="print the commands and their rough cost, run nothing")
    parser.add_argument("--dev", action="store_true",
                        help="the smallest settings of each benchmark (rows to develop the page, not figures)")
    parser.add_argument("--append", action="store_true",
                        help="run a benchmark the rows file already has rows of (its new rows are added after them)")
    args = parser.parse_args(argv)
    if not _DATE.fullmatch(args.date):
        parser.error(f"--date: {args.date!r} is not a file-name date; give e.g. --date 2026-12-24 or --date dev")
    chosen = list(BENCHES)
    if args.only is not None:
        wanted = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = [n for n in wanted if n not in NAMES]
        if unknown or not wanted:
            parser.error(f"--only: {unknown[0] if unknown else args.only!r} is not a benchmark of the page; "
                         f"use names of {','.join(NAMES)}")
        chosen = [b for b in BENCHES if b.name in wanted]
    if args.list:
        for bench in chosen:
            print(f"{bench.name:18} ~{bench.minutes:g} min  {shown(bench, args.dev)}")
        print(f"{'total':18} ~{sum(b.minutes for b in chosen):g} min on a quiet machine" +
              (" (the page's settings; --dev takes a few minutes in all)" if args.dev else ""))
        return 0
    out = DATA / f"benchmarks-{args.date}.jsonl"
    ran = already_run(out)
    again = [b.name for b in chosen if b.name in ran]
    if again and not args.append:
        parser.error(f"--date: {where(out)} already has rows of {','.join(again)}; a table would show "
                     "both runs: give another --date, leave them out with --only, or pass --append")
    revision = git_revision()
    failed = []
    for bench in chosen:
        load = os.getloadavg()
        append_rows(out, [{"bench": "run_all", "name": bench.name, "command": shown(bench, args.dev),
                           "dev": args.dev, "revision": revision, "date": dt.datetime.now(dt.UTC).date().isoformat(),
                           "load_avg_1m": round(load[0], 2), "load_avg_5m": round(load[1], 2)}])
        print(f"[run_all] {bench.name}: {shown(bench, args.dev)} (1-min load average {load[0]:.2f})",
              file=sys.stderr, flush=True)
        start = time.perf_counter()
        done = subprocess.run([*command(bench, args.dev), "--json", str(out)], cwd=ROOT, check=False)
        took = time.perf_counter() - start
        if done.returncode != 0:
            failed.append(bench.name)
            print(f"[run_all] {bench.name} failed (exit status {done.returncode}) after {took:.0f} s; rerun it with "
                  f"--only {bench.name} --append (its rows before the failure stay in the file)",
                  file=sys.stderr, flush=True)
        else:
            print(f"[run_all] {bench.name} done in {took:.0f} s", file=sys.stderr, flush=True)
    print(f"[run_all] rows in {where(out)}", file=sys.stderr)
    if failed:
        print(f"[run_all] failed: {','.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
