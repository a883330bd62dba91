"""``pitfleet reproduce`` (every suite as cells, locally or on Ray) and ``pitfleet report DIR``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from pitfleet.cli.args import positive_int
from pitfleet.console import printable

DEFAULT_OUT = "runs/reproduce"
# The parser is built for every command: it names budgets and suites without importing pitfleet.experiments
# (numpy, scipy); a test checks these against pitfleet.experiments.suites and reproduce.
BUDGET_NAMES = ("tiny", "smoke", "small", "full")
SUITE_NAMES = ("dispatchers", "training", "scaling", "gmm", "robustness", "fleet", "learning")
MAX_WORKERS = 64
DEFAULT_DOCS = "docs/results"
EXIT_STALE = 1


def add_commands(commands: Any) -> None:
    """Add ``reproduce`` and ``report`` to the top-level subparsers."""
    rp = commands.add_parser("reproduce", help="run the paper's evaluation and ours as a grid of resumable cells, "
                             "then write the report")
    rp.add_argument("--budget", choices=BUDGET_NAMES, default="smoke",
                    help="how big every grid is: tiny (under 60 s on an idle machine, the tests'), smoke (< 5 min, "
                    "make demo), small (< 1 h), full (the publication setting; see --list); default smoke")
    rp.add_argument("--suites", default=None, help=f"comma-separated suites (default all): {', '.join(SUITE_NAMES)}")
    rp.add_argument("--mine", nargs="+", action="extend", default=None, metavar="MINE",
                    help="mine files the comparison suites (dispatchers, robustness, fleet) run on instead of the "
                    "presets (--mine A B, or --mine A --mine B)")
    rp.add_argument("--out", default=DEFAULT_OUT, help="the folder of rows, run folders and the report "
                    "(default runs/reproduce)")
    rp.add_argument("--workers", type=positive_int("--workers", maximum=MAX_WORKERS), default=None,
                    help=f"processes (local) or CPUs of a local Ray instance (default: every CPU, at most "
                    f"{MAX_WORKERS})")
    rp.add_argument("--backend", choices=("local", "ray"), default="local",
                    help="where cells run: local processes, or Ray tasks (pip install 'pitfleet[ray]')")
    rp.add_argument("--ray-address", default=None, help="join this Ray cluster instead of starting a local "
                    "instance (with --backend ray)")
    rp.add_argument("--resume", action="store_true", help="keep the cells --out already holds and run the rest "
                      "(failed cells run again)")
    rp.add_argument("--list", action="store_true", help="name the suites and what each costs at each budget; "
                    "with --resume, what a resumed run of --budget into --out still has to do; run nothing")
    rp.set_defaults(handler=cmd_reproduce)

    rep = commands.add_parser("report", help="rebuild report.md and report.html of a reproduction from its rows, "
                              "or (--docs) the generated blocks of the results pages from their committed rows")
    rep.add_argument("dir", metavar="DIR", nargs="?", default=None, help="the --out folder of pitfleet reproduce")
    rep.add_argument("--docs", nargs="?", const=DEFAULT_DOCS, default=None, metavar="DOCS_DIR",
                     help="rebuild every generated block of the results pages in DOCS_DIR (default "
                     f"{DEFAULT_DOCS}) from the rows each names, in place")
    rep.add_argument("--check", action="store_true", help="with --docs: rewrite nothing; exit 1 naming each "
                     "block that is out of date")
    rep.set_defaults(handler=cmd_report)


def _suites(text: str | None) -> list[str] | None:
    from pitfleet.errors import PitfleetError

    if text is None:
        return None
    names = [s.strip() for s in text.split(",")]
    if not all(names):
        raise PitfleetError(f"--suites: {text!r} has an empty item; give suite names separated by commas")
    return names


def cmd_reproduce(args: argparse.Namespace) -> int:
    from pitfleet.errors import PitfleetError
    from pitfleet.experiments.evaluate import default_workers
    from pitfleet.experiments.reproduce import check_out, describe, describe_left, plan, reproduce

    suites = _suites(args.suites)
    workers = args.workers or min(default_workers(), MAX_WORKERS)
    if args.list:
        if args.resume:  # what a resumed run of this --budget into --out still has to do
            print(describe_left(plan(args.budget, suites, args.mine), args.out, workers=workers))
        else:
            print(describe(suites=suites, workers=workers, mines=args.mine))
        return 0
    if args.ray_address and args.backend != "ray":
        raise PitfleetError("--ray-address: needs --backend ray; add it, or drop --ray-address")
    p = plan(args.budget, suites, args.mine)
    from pitfleet.progress import progress_interval

    progress_interval()  # a bad PITFLEET_PROGRESS_INTERVAL_S is one line before the banner, not after it
    if args.backend == "ray":
        from pitfleet.experiments.backends import import_ray

        import_ray()  # not installed: one line before the banner, and no --out folder made
    if args.out == DEFAULT_OUT:
        Path(DEFAULT_OUT).parent.mkdir(exist_ok=True)  # runs/ of a fresh checkout
    check_out(p, args.out, args.resume)  # every error before the banner
    plural = "s" if workers != 1 else ""
    print(f"reproduce: budget {p.budget.name}, {p.total():,} cells of {', '.join(p.suites)} into "
          f"{printable(args.out)} (~{p.wall_s(workers) / 60:.1f} min at {workers} worker{plural}, rough)", flush=True)
    outcome = reproduce(p, args.out, workers=workers, backend=args.backend, ray_address=args.ray_address,
                        resume=args.resume)
    for line in outcome.failed:
        print(f"pitfleet: failed cell {printable(line)}", file=sys.stderr)
    kept = f", {outcome.kept:,} kept from before" if outcome.kept else ""
    print(f"{outcome.ran:,} cells ran{kept}, {len(outcome.failed):,} failed; rows in {printable(str(outcome.out))}")
    if outcome.report is not None:
        print(f"report: {printable(str(outcome.report))} (and {printable(str(outcome.out / 'report.md'))})")
    return 1 if outcome.failed else 0


def cmd_report(args: argparse.Namespace) -> int:
    from pitfleet.errors import PitfleetError
    from pitfleet.experiments.report import write_report

    if args.docs is not None:
        if args.dir is not None:
            raise PitfleetError(f"DIR: give a reproduction folder or --docs, not both (got {args.dir!r}); to name "
                                "the results folder write --docs DOCS_DIR")
        return _docs(args.docs, args.check)
    if args.check:
        raise PitfleetError("--check: works with --docs only; add --docs, or drop --check")
    if args.dir is None:
        raise PitfleetError("DIR: missing; give the --out folder of pitfleet reproduce, or --docs for the results "
                            "pages")
    root = Path(args.dir)
    if not root.is_dir():
        raise PitfleetError(f"DIR: {root} is not a folder; give the --out folder of pitfleet reproduce")
    writer = _running_writer(root)
    path = write_report(root)
    print(f"report: {printable(str(path))} (and {printable(str(root / 'report.md'))})")
    if writer:
        print(f"report: {writer} is still writing this folder, so the report holds the rows written so far; "
              "run pitfleet report again when it ends (it rewrites the report itself as it finishes)")
    return 0


def _running_writer(root: Path) -> str:
    """Who holds the folder's reproduce lock ("" when nobody does; the lock file is only read, never made)."""
    from pitfleet._io import ExclusiveLock, OutputLockedError
    from pitfleet.experiments.reproduce import LOCK_NAME

    if not (root / LOCK_NAME).is_file():
        return ""
    try:
        with ExclusiveLock(root / LOCK_NAME, "pitfleet reproduce"):
            return ""
    except OutputLockedError as err:
        holder = getattr(err, "holder", None)
        return f"pitfleet reproduce (pid {holder})" if holder else "a pitfleet reproduce run"
    except OSError:
        return ""


def _docs(docs: str, check: bool) -> int:
    from pitfleet.experiments.docs import update_docs

    outcome = update_docs(docs, check=check)
    for stale in outcome.stale:
        if check:
            print(f"pitfleet: {printable(str(stale))}; run pitfleet report --docs to rebuild it", file=sys.stderr)
        else:
            print(f"rebuilt {printable(stale.page.name)} line {stale.line}: the {stale.kind} block of "
                  f"{printable(stale.source)}")
    if check:
        if outcome.stale:
            print(f"pitfleet: {len(outcome.stale)} of {outcome.blocks} generated blocks are out of date",
                  file=sys.stderr)
            return EXIT_STALE
        print(f"docs: {outcome.blocks} generated blocks in {outcome.pages} pages are up to date")
        return 0
    names = ", ".join(printable(p.name) for p in outcome.rewritten) or "none"
    print(f"docs: {outcome.blocks} generated blocks in {outcome.pages} pages; rewritten: {names}")
    return 0
