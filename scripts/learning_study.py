"""The learning study of issue 13: train learned dispatchers per cell and compare them with every heuristic.

    python scripts/learning_study.py run DIR [--budget tiny|screen|full] [--minutes M | --steps N]
        [--cells simple-6,moderate-10] [--recipes qmix,qmix_prior] [--seeds 0-2] [--heuristics ...]
        [--recipe-file recipes.toml] [--workers 2] [--resume] [--dry-run]
    python scripts/learning_study.py report DIR [--markdown FILE] [--json FILE]

``run`` trains every (cell, recipe, seed) into DIR and evaluates it with the cell's heuristics on common random
numbers (see ``pitfleet.experiments.learning``); ``--resume`` continues an interrupted study; ``--dry-run``
(alias ``--list``) prints the plan and its rough cost and runs nothing. ``report`` prints the tables (markdown)
and writes them, with ``--json``, as JSON too. A bad flag or setting is one line on stderr, exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from pitfleet.errors import PitfleetError, one_line

EXIT_USAGE = 2


def _parser() -> argparse.ArgumentParser:
    from pitfleet.experiments.learning import BUDGETS

    parser = argparse.ArgumentParser(prog="learning_study.py", description=(__doc__ or "").splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="train and evaluate the study's runs into DIR")
    run.add_argument("dir", metavar="DIR")
    run.add_argument("--budget", default="screen", choices=list(BUDGETS), help="the protocol (default screen)")
    run.add_argument("--minutes", type=float, default=None, help="wall minutes per run (replaces the budget's)")
    run.add_argument("--steps", type=int, default=None, help="env steps per run (replaces the budget's)")
    run.add_argument("--cells", default=None, help="comma-separated difficulty-trucks cells, e.g. moderate-10")
    run.add_argument("--recipes", default=None, help="comma-separated recipes (see RECIPES)")
    run.add_argument("--seeds", default=None, help="training seeds of every cell and recipe, e.g. 0-2")
    run.add_argument("--heuristics", default=None,
                     help="comma-separated dispatchers (default: all at --budget full, all but rollout at "
                     "the others; random is always added, time-to-quality needs it)")
    run.add_argument("--recipe-file", default=None, help="TOML file of extra recipes, one [name] table each")
    run.add_argument("--workers", type=int, default=2, help="runs at once (default 2)")
    run.add_argument("--resume", action="store_true", help="continue the study in DIR")
    run.add_argument("--dry-run", "--list", action="store_true",
                     help="print the plan and its cost (with --resume: what is left in DIR), run nothing")
    rep = commands.add_parser("report", help="tables of a study folder")
    rep.add_argument("dir", metavar="DIR")
    rep.add_argument("--markdown", default=None, help="write the markdown here too")
    rep.add_argument("--json", default=None, help="write the report as JSON here")
    return parser


def _items(text: str | None) -> list[str] | None:
    if text is None:
        return None
    items = [t.strip() for t in text.split(",")]
    if not all(items):
        raise PitfleetError(f"{text!r} has an empty item; separate names by single commas")
    return items


def _run(args: argparse.Namespace) -> int:
    from pitfleet.experiments.learning import describe_plan, load_recipes, plan_study, run_study
    from pitfleet.ranges import parse_seeds

    extra = load_recipes(args.recipe_file) if args.recipe_file else None
    plan = plan_study(args.budget, cells=_items(args.cells), recipes=_items(args.recipes),
                      seeds=parse_seeds(args.seeds) if args.seeds is not None else None, minutes=args.minutes,
                      steps=args.steps, heuristics=_items(args.heuristics), extra_recipes=extra)
    folder = Path(args.dir)
    if not args.dry_run and folder.exists() and not folder.is_dir():
        raise PitfleetError(f"DIR: {folder} is a file; give a folder for the study")
    if args.dry_run:  # with --resume: what a resumed run in DIR still has to do
        print(describe_plan(plan, args.workers, root=args.dir if args.resume else None))
        return 0
    print(describe_plan(plan, args.workers))
    results = run_study(plan, args.dir, workers=args.workers, resume=args.resume)
    print(f"{args.dir}: {len(results)} items done; report: python scripts/learning_study.py report {args.dir}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from pitfleet._io import atomic_write_text
    from pitfleet.experiments.learning import study_report

    report = study_report(args.dir)
    text = report.to_markdown()
    print(text)
    if args.markdown:
        atomic_write_text(args.markdown, text)
    if args.json:
        atomic_write_text(args.json, report.to_json() + "\n")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the script; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        return _run(args) if args.command == "run" else _report(args)
    except PitfleetError as err:
        print(f"learning_study.py: error: {one_line(str(err))}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as err:
        print(f"learning_study.py: error: {one_line(str(err.strerror or err))}: {err.filename}; check the path",
              file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"learning_study.py: interrupted; rerun with --resume to continue {getattr(args, 'dir', '')}",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
