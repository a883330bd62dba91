"""``pitfleet train`` (a QMIX, VDN, DQN or GMM-QMIX fleet policy into a run folder) and ``plot`` (its curves)."""

from __future__ import annotations

import argparse
import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pitfleet.cli.args import MINE_HELP, output_path, positive_float, positive_int, run_folder, seed
from pitfleet.errors import PitfleetError
from pitfleet.mine.limits import MAX_TRUCKS
from pitfleet.mine.presets import N_TEST_SETS, TRAIN_TEST_SETS

TRAIN_SETS_TEXT = f"{TRAIN_TEST_SETS[0]}-{TRAIN_TEST_SETS[-1]}"
"""the training test sets as a range (``1-6``)"""


def add_train(commands: Any) -> None:
    """Add ``train`` to the top-level subparsers."""
    tr = commands.add_parser("train", help="train a QMIX, VDN or DQN fleet policy")
    tr.add_argument("--algo", choices=("qmix", "vdn", "dqn", "qmix_gmm", "gmm_qmix"), default=None,
                    help="learner (default qmix; qmix_gmm = GMM-QMIX, alias gmm_qmix)")
    tr.add_argument("--mine", required=True, help=MINE_HELP)
    tr.add_argument("--test-set", default=None, help=f"preset test sets to train on, a range (default "
                    f"{TRAIN_SETS_TEXT})")
    tr.add_argument("--trucks", type=positive_int("--trucks", maximum=MAX_TRUCKS), default=None,
                    help="rescale the fleet to N trucks")
    tr.add_argument("--steps", type=positive_int("--steps"), default=None, help="env steps to train for: a run "
                    "stops at the end of the round in which it reaches them (a round runs n_envs whole episodes), "
                    "so it usually does a few more")
    tr.add_argument("--minutes", type=positive_float("--minutes"), default=None, help="wall-time budget")
    tr.add_argument("--seed", type=seed, default=None, help="seed of the run (default 0)")
    tr.add_argument("--recipe", default=None, help="named starting settings that --config overrides: pitfleet "
                    "(the default: residual sptf prior) or paper (the paper's plain QMIX / GMM-QMIX)")
    tr.add_argument("--config", default=None, help="TOML file of LearnConfig fields")
    tr.add_argument("--run-dir", default=None, help="where the run goes (default runs/<algo>-<mine>-seed<S>)")
    tr.add_argument("--resume", action="store_true", help="continue the run in --run-dir exactly")
    tr.add_argument("--force", action="store_true", help="replace a run already in --run-dir")
    tr.add_argument("--device", choices=("auto", "cpu", "cuda"), default=None, help="torch device (default cpu)")
    tr.add_argument("--teacher", default=None, help="dispatcher to imitate first (behaviour-cloning warm start, "
                    "bc_episodes episodes, default 32); off by default")
    tr.add_argument("--suggest", default=None, help="dispatcher whose suggested action each truck sees in its "
                    "observation (heuristic guidance); off by default")
    tr.add_argument("--prior-teacher", default=None, help="dispatcher whose choices the residual prior's "
                    "margin loss pulls towards during training (e.g. rollout); needs prior and prior_margin")
    tr.set_defaults(handler=cmd_train)


def add_plot(commands: Any) -> None:
    """Add ``plot`` to the top-level subparsers."""
    pl = commands.add_parser("plot", help="loss, return and evaluation curves of runs, overlaid")
    pl.add_argument("runs", nargs="+", help="run folders (with metrics.csv)")
    pl.add_argument("-o", "--output", default="curves.png", help="PNG to write (default curves.png)")
    pl.set_defaults(handler=cmd_plot)


def cmd_train(args: argparse.Namespace) -> int:
    from pitfleet.experiments import training_mines
    from pitfleet.learn import LearnConfig, load_config, recipe_config, train
    from pitfleet.learn.config import config_from_dict
    from pitfleet.mine import DIFFICULTIES
    from pitfleet.ranges import parse_range

    if args.resume and args.force:
        raise PitfleetError("--resume, --force: choose one (--resume continues the run, --force replaces it)")
    if args.resume and args.recipe:
        raise PitfleetError("--recipe: a resumed run keeps the settings in its config.toml; drop --recipe")
    run_dir_text = args.run_dir or _default_run_dir(args)
    run_config = Path(run_dir_text) / "config.toml"
    base = recipe_config(args.recipe) if args.recipe else LearnConfig()
    if args.resume and run_config.is_file():
        base = load_config(run_config, saved=True)  # resume with the run's own settings unless told otherwise
    cfg = load_config(args.config, base=base) if args.config else base
    overrides = {k: v for k, v in (("algo", args.algo), ("steps", args.steps), ("seed", args.seed),
                                   ("device", args.device), ("max_minutes", args.minutes)) if v is not None}
    cfg = config_from_dict(overrides, cfg, source="command line")
    teacher = None
    if args.teacher:
        from pitfleet.dispatch import make_dispatcher

        teacher = make_dispatcher(args.teacher, "teacher")
        if not cfg.bc_episodes:
            cfg = config_from_dict({"bc_episodes": 32}, cfg, source="--teacher")
    if args.suggest:
        cfg = config_from_dict({"suggest": args.suggest}, cfg, source="--suggest")
    if args.prior_teacher:
        cfg = config_from_dict({"prior_teacher": args.prior_teacher}, cfg, source="--prior-teacher")
    make_teacher: Callable[[], Any] | None = None
    if cfg.prior_teacher:
        from pitfleet.dispatch import make_dispatcher

        make_dispatcher(cfg.prior_teacher, "prior_teacher")  # an unknown name fails here, before any work
        make_teacher = functools.partial(make_dispatcher, cfg.prior_teacher)
    make_suggester: Callable[[], Any] | None = None
    if cfg.suggest:
        from pitfleet.dispatch import make_dispatcher

        make_dispatcher(cfg.suggest, "suggest")  # an unknown name fails here, before any work
        make_suggester = functools.partial(make_dispatcher, cfg.suggest)
    if args.mine in DIFFICULTIES:
        train_sets: list[int | None] = list(parse_range(args.test_set or TRAIN_SETS_TEXT, name="--test-set", low=1,
                                                           high=N_TEST_SETS))
        eval_sets: list[int | None] = list(cfg.eval_test_sets)
    else:
        if args.test_set:
            raise PitfleetError(f"--test-set: applies to presets only, but {args.mine} is a mine file; drop it")
        train_sets = eval_sets = [None]

    from pitfleet.dispatch import make_dispatcher as make_any_dispatcher

    mines, eval_mines = training_mines(args.mine, train_sets, eval_sets, args.trucks)
    run_dir = run_folder(args.run_dir or _default_run_dir(args, cfg.algo, cfg.seed), "--run-dir")
    result = train(cfg, mines, run_dir, train_sets=train_sets, eval_mines=eval_mines, resume=args.resume,
                   force=args.force, progress=True, mine_spec=args.mine, teacher=teacher,
                   make_suggester=make_suggester, make_teacher=make_teacher, make_dispatcher=make_any_dispatcher)
    # a run stops at the end of the round in which it reaches --steps: say so where it went past them
    past = (f" (steps = {cfg.steps:,}: a run stops at the end of the round in which it reaches them, a round "
            f"being {cfg.n_envs} whole episodes)" if result.steps > cfg.steps else "")
    print(f"{run_dir}: {result.steps:,} steps{past}, {result.episodes} episodes, {result.updates} updates in "
          f"{result.wall_s / 60:.1f} min; eval tons: best {result.best_eval_tons:,.0f}, last "
          f"{result.last_eval_tons:,.0f}; checkpoints in {run_dir / 'checkpoints'}")
    return 0


def _default_run_dir(args: argparse.Namespace, algo: str | None = None, seed: int | None = None) -> str:
    """``runs/<algo>-<mine>-seed<S>``: the run folder when ``--run-dir`` is not given."""
    from pitfleet.learn.config import ALGO_ALIASES
    from pitfleet.mine import DIFFICULTIES

    algo = algo or ALGO_ALIASES.get(args.algo or "qmix", args.algo or "qmix")
    seed = seed if seed is not None else (args.seed if args.seed is not None else 0)
    mine = args.mine if args.mine in DIFFICULTIES else Path(args.mine).stem
    return f"runs/{algo}-{mine}-seed{seed}"


def cmd_plot(args: argparse.Namespace) -> int:
    from pitfleet.learn.plot import plot_runs

    out = output_path(args.output, ".png", "-o")
    plot_runs([Path(r) for r in args.runs], out)
    print(f"wrote {out}")
    return 0
