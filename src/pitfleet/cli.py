"""``pitfleet`` command line: parse, call, print. Every user error is one line on stderr and exit status 2."""

from __future__ import annotations

import argparse
import functools
import itertools
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pitfleet.console import printable, safe
from pitfleet.errors import PitfleetError, one_line
from pitfleet.mine.limits import MAX_SHIFT_HOURS, MAX_TRUCKS, MIN_TRACE_INTERVAL_S

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line naming the fix."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {printable(message)} (see {self.prog} --help)\n")


def _test_set(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--test-set must be an integer 1..12, got {text!r}") from None
    if not 1 <= value <= 12:
        raise argparse.ArgumentTypeError(f"--test-set must be 1..12, got {value}")
    return value


def _grade_histogram(mine) -> list[tuple[str, int]]:
    grades = mine.grid.grades_pct()[:2]  # N and E moves count each neighbouring pair once
    values = np.abs(grades[np.isfinite(grades)])
    edges = [0, 2, 4, 6, 8, 10, 12, np.inf]
    counts, _ = np.histogram(values, bins=edges)
    labels = [f"{lo:g}-{hi:g}%" if np.isfinite(hi) else f">{lo:g}%" for lo, hi in itertools.pairwise(edges)]
    return list(zip(labels, (int(c) for c in counts), strict=True))


def cmd_mine_show(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from pitfleet.mine import Terrain, ascii_map, resolve_mine
    from pitfleet.mine.grid import ROAD

    mine = resolve_mine(args.mine, args.test_set)
    # Piped output has no terminal width; do not fold tables at rich's default of 80 columns.
    console = Console(width=None if sys.stdout.isatty() or "COLUMNS" in os.environ else 160)
    grid = mine.grid
    console.print(f"[bold]{safe(mine.name)}[/bold]  {grid.shape[0]} x {grid.shape[1]} cells of {grid.cell_size_m:g} m"
                  + (f"  - {safe(mine.description)}" if mine.description else ""))
    console.file.flush()
    print(ascii_map(mine), flush=True)  # the map is printed as is: one character per cell, never folded

    sites = Table(title="Sites")
    for column in ("symbol", "name", "kind", "row", "col", "elevation m", "details"):
        sites.add_column(column, overflow="fold")
    for s in mine.loaders:
        # a loader is given by bucket size and pass time, or by a dig rate (its bucket size is then optional)
        rate = [] if s.bucket_t is None else [f"{s.bucket_t:g} t bucket"]
        if s.pass_time_s is not None:
            rate.append(f"{s.pass_time_s:g} s/pass")
        elif s.dig_rate_tph is not None:
            rate.append(f"{s.dig_rate_tph:g} t/h")
        details = ", ".join([safe(s.material), *rate, f"{s.bays} bay(s)", f"spot {s.spot_time_s:g} s"])
        sites.add_row(safe(s.symbol), safe(s.name), "loader", *_where(mine, s.cell), details)
    for s in mine.dumps:
        limit = f", {s.throughput_tph:g} t/h max" if s.throughput_tph else ""
        sites.add_row(safe(s.symbol), safe(s.name), safe(s.kind), *_where(mine, s.cell),
                      f"{s.dump_time_s:g} s, {s.bays} bay(s){limit}")
    for s in mine.fuel_bays:
        sites.add_row(safe(s.symbol), safe(s.name), "fuel bay", *_where(mine, s.cell), f"{s.refuel_rate_lpm:g} L/min")
    if mine.depot:
        sites.add_row(safe(mine.depot.symbol), safe(mine.depot.name), "depot", *_where(mine, mine.depot.cell), "")
    console.print(sites)

    fleet = Table(title=f"Fleet: {mine.n_trucks} trucks")
    fleet.add_column("type", no_wrap=True, min_width=max(len(printable(e.truck_type)) for e in mine.fleet))
    for column in ("count", "payload t", "empty t", "power kW", "max km/h", "max grade %", "tank L"):
        fleet.add_column(column, overflow="fold")
    for entry in mine.fleet:
        t = mine.truck_type(entry.truck_type)
        fleet.add_row(safe(t.name), str(entry.count), f"{t.payload_t:g}", f"{t.empty_mass_t:g}", f"{t.power_kw:g}",
                      f"{t.max_speed_kmh:g}", f"{t.max_grade_pct:g}", f"{t.fuel_tank_l:g}")
    console.print(fleet)

    road = grid.kind == ROAD
    terrain = Table(title="Road cells by terrain")
    terrain.add_column("terrain")
    terrain.add_column("cells")
    for t in Terrain:
        terrain.add_row(t.name.lower(), str(int(np.sum(road & (grid.terrain == int(t))))))
    terrain.add_row("single lane", str(int(np.sum(road & (grid.lanes == 1)))))
    terrain.add_row("obstacles", str(int(np.sum(grid.kind == 1))))
    console.print(terrain)

    grades = Table(title="Grade histogram (neighbouring road cells)")
    grades.add_column("|grade|")
    grades.add_column("moves")
    for label, count in _grade_histogram(mine):
        grades.add_row(label, str(count))
    console.print(grades)
    e = mine.events
    console.print(
        f"events: truck MTBF {e.truck_mtbf_h:g} h / MTTR {e.truck_mttr_h:g} h, shovel MTBF {e.shovel_mtbf_h:g} h / "
        f"MTTR {e.shovel_mttr_h:g} h, closures {e.closure_rate_per_h:g}/h for {e.closure_duration_min:g} min, "
        f"service-time CV {e.service_time_cv:g} (0 = off)",
        markup=False, highlight=False,
    )
    return 0


def _where(mine, cell: tuple[int, int]) -> tuple[str, str, str]:
    return str(cell[0]), str(cell[1]), f"{mine.grid.elevation_m[cell]:.1f}"


def cmd_mine_validate(args: argparse.Namespace) -> int:
    from pitfleet.mine import load_mine

    mine = load_mine(args.file)
    print(f"{printable(args.file)}: valid mine {mine.name!r}: {mine.grid.shape[0]} x {mine.grid.shape[1]} cells, "
          f"{len(mine.loaders)} loaders, {len(mine.dumps)} dumps, {mine.n_trucks} trucks")
    return 0


def cmd_mine_render(args: argparse.Namespace) -> int:
    from pitfleet.mine import render_png, resolve_mine

    mine = resolve_mine(args.mine, args.test_set)
    out = _output_path(args.output, ".png")
    render_png(mine, out)
    print(f"wrote {printable(out)}")
    return 0


def cmd_mine_export(args: argparse.Namespace) -> int:
    from pitfleet.mine import preset, save_mine
    from pitfleet.mine.presets import DIFFICULTIES

    if args.preset not in DIFFICULTIES:
        raise PitfleetError(f"preset: unknown preset {args.preset!r}; use one of {', '.join(DIFFICULTIES)}")
    out = _output_path(args.output, ".toml")
    if out.exists() and not args.force:
        raise PitfleetError(f"-o: {out} already exists; choose another path or pass --force to overwrite it")
    save_mine(preset(args.preset, args.test_set), out)
    print(f"wrote {printable(out)}")
    return 0


def _output_path(text: str, suffix: str, flag: str = "-o") -> Path:
    """An output file of ``flag``, checked before any work is done.

    One rule for every output flag: the file goes into a folder that exists and is writable (a missing folder
    is refused, never created), the path is not a folder itself, and it ends in ``suffix``.
    """
    out = Path(text)
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise PitfleetError(f"{flag}: {parent} is a file, not a folder; give a path inside a folder")
            break
    if out.is_dir():
        raise PitfleetError(f"{flag}: {out} is a folder; give a file path ending in {suffix}")
    folder = out.parent
    if not folder.is_dir():
        raise PitfleetError(f"{flag}: folder {folder} does not exist; create it first (mkdir -p {folder}) or "
                            "write into an existing folder")
    if out.suffix.lower() != suffix:
        raise PitfleetError(f"{flag}: {out} should end in {suffix}")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PitfleetError(f"{flag}: folder {folder} is not writable; write into a folder you can write to")
    if out.exists() and not out.is_file():
        raise PitfleetError(f"{flag}: {out} exists and is not a regular file; give another path")
    return out


def _positive_float(flag: str):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be a number, got {text!r}") from None
        if not (value > 0 and value < float("inf")):
            raise argparse.ArgumentTypeError(f"{flag} must be positive, got {text}")
        return value

    return parse


MAX_SHIFTS = 100_000
"""the most shifts one `pitfleet evaluate` runs (100,000 8-hour shifts take about 1.6 hours on 2 cores)"""
MAX_WORKERS = 64
"""the most processes `pitfleet evaluate --workers` starts (each is a Python process of about 90 MB, 30 MB of it its
own, with its own copy of the mines; more processes than CPUs only add memory and start-up time)"""


def _float_between(flag: str, low: float, high: float, why: str):
    """A parser of a number in [low, high]; ``why`` ends the message of a value out of range."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be a number, got {text!r}") from None
        if not low <= value <= high:  # NaN fails too
            raise argparse.ArgumentTypeError(f"{flag} must be between {low:g} and {high:g}, got {text} ({why})")
        return value

    return parse


_hours = _float_between("--hours", 0.01, MAX_SHIFT_HOURS, "a shift of 36 seconds to one week")
_trace_interval = _float_between("--trace-interval", MIN_TRACE_INTERVAL_S, 3600.0, "seconds between samples")


def _positive_int(flag: str, minimum: int = 1, maximum: int | None = None):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{flag} must be at least {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"{flag} must be at most {maximum}, got {value}")
        return value

    return parse


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed must be a whole number, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"--seed must be 0 or more, got {value}")
    return value


def _kpi_rows(result) -> list[tuple[str, str, str]]:
    r = result
    return [
        ("tons_delivered", f"{r.tons_delivered:,.0f}", "t"),
        ("ore_tons", f"{r.ore_tons:,.0f}", "t"),
        ("waste_tons", f"{r.waste_tons:,.0f}", "t"),
        ("cycles", f"{r.cycles}", "loads dumped"),
        ("wait_load_min", f"{r.wait_load_min:,.1f}", "truck-min queued at loaders"),
        ("wait_dump_min", f"{r.wait_dump_min:,.1f}", "truck-min queued at dumps"),
        ("wait_fuel_min", f"{r.wait_fuel_min:,.1f}", "truck-min queued at fuel bays"),
        ("wait_congestion_min", f"{r.wait_congestion_min:,.1f}", "truck-min delayed on roads"),
        ("wait_min_per_cycle", f"{r.wait_min_per_cycle:.2f}", "min"),
        *[(f"cycle_min.{k}", f"{v:.2f}", "min per cycle") for k, v in r.cycle_min.items()],
        ("truck_utilisation", f"{r.truck_utilisation:.1%}", "of truck time"),
        ("truck_availability", f"{r.truck_availability:.1%}", "of truck time"),
        ("match_factor_static", f"{r.match_factor_static:.2f}", "trucks x load time / (loaders x cycle)"),
        ("match_factor_observed", f"{r.match_factor_observed:.2f}", "same, from the shift"),
        ("fuel_l", f"{r.fuel_l:,.0f}", "L"),
        ("litres_per_ton", f"{r.litres_per_ton:.3f}", "L/t"),
        ("co2_kg_per_ton", f"{r.co2_kg_per_ton:.3f}", "kg/t"),
        ("distance_km", f"{r.distance_km:,.1f}", "km"),
        ("truck_breakdowns", f"{r.truck_breakdowns}", ""),
        ("shovel_breakdowns", f"{r.shovel_breakdowns}", ""),
        ("road_closures", f"{r.road_closures}", ""),
        ("refuels", f"{r.refuels}", ""),
        ("deadlocks_resolved", f"{r.deadlocks_resolved}", ""),
    ]


def cmd_simulate(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from pitfleet.dispatch import make_dispatcher
    from pitfleet.mine import resolve_mine
    from pitfleet.mine.files import atomic_write_text
    from pitfleet.sim import SimConfig, simulate
    from pitfleet.sim.render import ASCII_LEGEND, render_shift_png, save_trace, shift_ascii

    render = _output_path(args.render, ".png", "--render") if args.render else None
    json_path = _output_path(args.json, ".json", "--json") if args.json else None
    trace = _output_path(args.trace, ".npz", "--trace") if args.trace else None
    mine = resolve_mine(args.mine, args.test_set)
    if args.trucks is not None:
        mine = mine.with_fleet_size(args.trucks)
    if args.spawn == "depot" and mine.depot is None:
        raise PitfleetError(f"--spawn: {printable(mine.name)} has no depot; use --spawn random or add a [depot] table")
    dispatcher = make_dispatcher(args.policy)
    interval = args.trace_interval if trace else 0.0
    config = SimConfig(hours=args.hours, seed=args.seed, spawn=args.spawn, trace_interval_s=interval, mode=args.mode)
    engines: list = []
    result = simulate(mine, dispatcher, config, engine_out=engines)
    engine = engines[0]
    # the outputs first: a shift that ran is never lost to a failure while printing
    wrote = []
    if json_path:
        atomic_write_text(json_path, result.to_json() + "\n")
        wrote.append(json_path)
    if render:
        render_shift_png(engine, render)
        wrote.append(render)
    if trace:
        save_trace(engine, trace)
        wrote.append(trace)

    console = Console(width=None if sys.stdout.isatty() or "COLUMNS" in os.environ else 120)
    table = Table(title=f"{safe(mine.name)}: {result.trucks} trucks, {result.hours:g} h, policy "
                        f"{safe(result.policy)}, seed {result.seed}" + (", grid mode" if args.mode == "grid" else ""))
    table.add_column("KPI (json key)")
    table.add_column("value", justify="right")
    table.add_column("unit")
    for key, value, unit in _kpi_rows(result):
        table.add_row(key, value, unit)
    console.print(table)
    sites = Table(title="Sites")
    for column in ("site", "arrivals", "loads", "dumps", "shovel utilisation", "shovel idle min"):
        sites.add_column(column, justify="right")
    for symbol, arrivals in result.arrivals_by_site.items():
        util = result.shovel_utilisation.get(symbol)
        idle = result.shovel_idle_min.get(symbol)
        sites.add_row(safe(symbol), str(arrivals), str(result.loads_by_site.get(symbol, "")),
                      str(result.dumps_by_site.get(symbol, "")), "" if util is None else f"{util:.1%}",
                      "" if idle is None else f"{idle:.0f}")
    console.print(sites)
    if args.ascii:
        print(shift_ascii(engine))
        print(ASCII_LEGEND)
    for path in wrote:
        print(f"wrote {printable(path)}")
    return 0


def _pm(mean: float, half: float, fmt: str) -> str:
    if mean != mean:  # NaN
        return "-"
    text = format(mean, fmt)
    return text if half != half else f"{text} ± {format(half, fmt)}"


def cmd_evaluate(args: argparse.Namespace) -> int:
    import contextlib

    from rich.console import Console
    from rich.table import Table

    from pitfleet.dispatch import dispatcher_names, make_dispatcher
    from pitfleet.experiments import EVAL_KEY, EvaluationInterrupted, RowFile, evaluation_grid
    from pitfleet.experiments.evaluate import default_workers, evaluate, make_tasks, paired_difference, summarise
    from pitfleet.mine import DIFFICULTIES, resolve_mine
    from pitfleet.ranges import parse_range

    policies = dispatcher_names() if args.policy == "all" else [p.strip() for p in args.policy.split(",")]
    from pitfleet.dispatch.base import canonical_name

    seen: dict[str, str] = {}
    for name in policies:
        key = name if name.lower().endswith(".pt") else canonical_name(name)
        if key in seen:
            raise PitfleetError(f"--policy: {name} repeats {seen[key]}; list each policy once")
        seen[key] = name
    learned = {}
    for name in policies:
        if name.lower().endswith(".pt"):
            from pitfleet.learn import LearnedPolicy

            learned[name] = LearnedPolicy.load(name)  # a missing or corrupt checkpoint fails here
            if learned[name].suggest:
                try:
                    make_dispatcher(learned[name].suggest)
                except PitfleetError:
                    raise PitfleetError(f"--policy: {name} reads suggestions of an unknown dispatcher "
                                        f"{learned[name].suggest!r}; retrain it or use another checkpoint") from None
        else:
            make_dispatcher(name)  # unknown names fail here, before any work
    mines = [m.strip() for m in args.mine.split(",")]
    if not all(mines):
        raise PitfleetError(f"--mine: {args.mine!r} has an empty item; give presets or mine files separated by commas")
    if len(set(mines)) < len(mines):
        raise PitfleetError(f"--mine: {args.mine} lists a mine twice; list each mine once")
    for spec in mines:
        mine_obj = resolve_mine(spec, None)  # a broken mine file fails here, with its one-line message
        fitted = mine_obj.with_fleet_size(args.trucks) if args.trucks else mine_obj
        for policy in learned.values():  # a checkpoint that does not fit a mine fails now, not mid-run
            policy.make_env(fitted, 0.1, make_dispatcher(policy.suggest) if policy.suggest else None)
    if args.test_sets is not None and not any(spec in DIFFICULTIES for spec in mines):
        raise PitfleetError("--test-sets: applies to presets only, and every --mine here is a mine file; drop it")
    test_sets_text = args.test_sets or "1-12"
    test_sets = parse_range(test_sets_text, name="--test-sets", low=1, high=12)
    seeds = parse_range(args.seeds, name="--seeds", low=0)
    json_path = None
    if args.json:
        json_path = Path(args.json)
        if json_path.suffix.lower() not in (".jsonl", ".json"):
            raise PitfleetError(f"--json: {json_path} should end in .jsonl (JSON lines)")
        json_path = _output_path(args.json, json_path.suffix.lower(), "--json")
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
    tasks = make_tasks(policies, mines, test_sets, seeds, args.hours, args.trucks)
    workers = min(args.workers or min(default_workers(), MAX_WORKERS), len(tasks))
    console = Console(width=None if sys.stdout.isatty() or "COLUMNS" in os.environ else 200)
    from pitfleet.progress import progress_bar

    out = None
    if json_path:  # written row by row as shifts finish (see pitfleet.experiments.rows)
        out = RowFile(json_path, EVAL_KEY, evaluation_grid(policies, mines, test_sets, seeds, args.hours, args.trucks),
                      resume=args.resume, force=args.force, extra={"revision": _revision()}, what="--json")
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
                safe(s["policy"]), _pm(s["tons_delivered"], s["tons_delivered_ci"], ",.0f"),
                _pm(s["cycles"], s["cycles_ci"], ".1f"),
                _pm(s["wait_min_per_cycle"], s["wait_min_per_cycle_ci"], ".2f"),
                _pm(100 * s["truck_utilisation"], 100 * s["truck_utilisation_ci"], ".1f"),
                _pm(100 * s["shovel_utilisation"], 100 * s["shovel_utilisation_ci"], ".1f"),
                _pm(s["litres_per_ton"], s["litres_per_ton_ci"], ".3f"),
                _pm(s["co2_kg_per_ton"], s["co2_kg_per_ton_ci"], ".3f"),
                _pm(s["pct_of_upper_bound"], s["pct_of_upper_bound_ci"], ".1f"),
                "-" if s["policy"] == baseline else _pm(diff, half, ",.0f") + verdict,
            )
        console.print(table)
    if out is not None:
        resumed = f" ({out.resumed} of them kept from before)" if out.resumed else ""
        print(f"wrote {len(rows)} rows{resumed} to {printable(json_path)}")
    return 0


def _training_mines(spec: str, train_sets: list, eval_sets: list, trucks: int | None) -> tuple[dict, dict]:
    """Training and evaluation mines by test set (None for a mine file), fleets rescaled to ``trucks``."""
    from pitfleet.mine import resolve_mine

    def build(test_set):
        mine = resolve_mine(spec, test_set)
        return mine.with_fleet_size(trucks) if trucks else mine

    return {t: build(t) for t in train_sets}, {t: build(t) for t in eval_sets}


def cmd_train(args: argparse.Namespace) -> int:
    from pitfleet.learn import LearnConfig, load_config, train
    from pitfleet.learn.config import config_from_dict
    from pitfleet.mine import DIFFICULTIES
    from pitfleet.ranges import parse_range

    run_config = Path(args.run_dir) / "config.toml" if args.run_dir else None
    if args.config:
        cfg = load_config(args.config)
    elif args.resume and run_config is not None and run_config.is_file():
        cfg = load_config(run_config, saved=True)  # resume with the run's own settings unless told otherwise
    else:
        cfg = LearnConfig()
    overrides = {k: v for k, v in (("algo", args.algo), ("steps", args.steps), ("seed", args.seed),
                                   ("device", args.device), ("max_minutes", args.minutes)) if v is not None}
    cfg = config_from_dict(overrides, cfg, source="command line")
    teacher = None
    if args.teacher:
        from pitfleet.dispatch import make_dispatcher

        try:
            teacher = make_dispatcher(args.teacher)
        except PitfleetError as err:
            raise PitfleetError(str(err).replace("--policy:", "--teacher:", 1)) from None
        if not cfg.bc_episodes:
            cfg = config_from_dict({"bc_episodes": 32}, cfg, source="--teacher")
    if args.suggest:
        cfg = config_from_dict({"suggest": args.suggest}, cfg, source="--suggest")
    make_suggester: Callable[[], Any] | None = None
    if cfg.suggest:
        from pitfleet.dispatch import make_dispatcher

        name = cfg.suggest
        try:
            make_dispatcher(name)
        except PitfleetError as err:
            raise PitfleetError(str(err).replace("--policy:", "--suggest:", 1)) from None
        make_suggester = functools.partial(make_dispatcher, name)
    if args.mine in DIFFICULTIES:
        train_sets: list[int | None] = list(parse_range(args.test_set or "1-6", name="--test-set", low=1, high=12))
        eval_sets: list[int | None] = list(cfg.eval_test_sets)
    else:
        if args.test_set:
            raise PitfleetError(f"--test-set: applies to presets only, but {args.mine} is a mine file; drop it")
        train_sets = eval_sets = [None]

    mines, eval_mines = _training_mines(args.mine, train_sets, eval_sets, args.trucks)
    run_dir = Path(args.run_dir or f"runs/{cfg.algo}-{args.mine if args.mine in DIFFICULTIES else Path(args.mine).stem}"
                                   f"-seed{cfg.seed}")
    result = train(cfg, mines, run_dir, train_sets=train_sets, eval_mines=eval_mines, resume=args.resume,
                   force=args.force, progress=True, mine_spec=args.mine, teacher=teacher,
                   make_suggester=make_suggester)
    print(f"{run_dir}: {result.steps:,} steps, {result.episodes} episodes, {result.updates} updates in "
          f"{result.wall_s / 60:.1f} min; eval tons: best {result.best_eval_tons:,.0f}, last "
          f"{result.last_eval_tons:,.0f}; checkpoints in {run_dir / 'checkpoints'}")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from pitfleet.learn.plot import plot_runs

    out = _output_path(args.output, ".png", "-o")
    plot_runs([Path(r) for r in args.runs], out)
    print(f"wrote {out}")
    return 0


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

    from rich.console import Console
    from rich.table import Table

    from pitfleet.learn import LearnedPolicy
    from pitfleet.learn.checkpoint import load_checkpoint
    from pitfleet.learn.gmm import GMMParams
    from pitfleet.learn.gmm_report import build_report, collect, plot_report
    from pitfleet.mine import DIFFICULTIES, resolve_mine

    path = _gmm_checkpoint(args.run, args.checkpoint)
    # output paths first: a bad -o should not cost a simulated shift
    out = _output_path(args.output, ".png", "-o") if args.output else (
        Path(args.run) / "gmm.png" if Path(args.run).is_dir() else path.with_suffix(".gmm.png"))
    json_path = _output_path(args.json, ".json", "--json") if args.json else None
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
    suggester = None
    if policy.suggest:
        from pitfleet.dispatch import make_dispatcher

        suggester = make_dispatcher(policy.suggest)
    env = policy.make_env(mine, args.hours, suggester)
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
    console = Console()
    console.print(table)
    shares = ", ".join(f"{k} {100 * v:.1f}%" for k, v in report.phase_share.items())
    print(f"label agreement with the simulator's truck states: {100 * report.agreement:.1f}% "
          f"(chance {100 * report.chance:.1f}%; phases: {shares})")
    names = plot_report(report, out)
    print(f"wrote {out} ({names[0]} x {names[1]})")
    if json_path is not None:
        target = json_path
        summary = {"checkpoint": str(path), "mine": mine.name, "seed": args.seed, **report.to_dict()}
        from pitfleet.mine.files import atomic_write_text

        atomic_write_text(target, json.dumps(summary, indent=2) + "\n")
        print(f"wrote {target}")
    return 0


def _run_finished(run_dir: Path, cfg) -> bool:
    """Whether a run reached its step count or its time budget (judged from its metrics.csv)."""
    from pitfleet.learn.plot import read_metrics

    if not (run_dir / "checkpoints" / "last.pt").is_file():
        return False
    try:
        metrics = read_metrics(run_dir)
    except PitfleetError:
        return False
    steps = [s for s, _ in metrics.get("wall_s", [])]
    walls = [w for _, w in metrics.get("wall_s", [])]
    if not steps:
        return False
    return steps[-1] >= cfg.steps or bool(cfg.max_minutes and walls[-1] >= cfg.max_minutes * 60)


def cmd_gmm_sweep(args: argparse.Namespace) -> int:
    from pitfleet.learn import LearnConfig, load_config, train
    from pitfleet.learn.config import config_from_dict
    from pitfleet.learn.plot import plot_runs, read_metrics
    from pitfleet.mine import DIFFICULTIES
    from pitfleet.ranges import parse_range

    try:
        ks = sorted({int(k) for k in args.k.split(",")})
    except ValueError:
        raise PitfleetError(f"--k: {args.k!r} is not a comma-separated list of whole numbers; e.g. --k 3,4,5") from None
    if not ks or ks[0] < 1 or ks[-1] > 64:
        raise PitfleetError(f"--k: component counts must be 1..64, got {args.k}")
    seeds = list(parse_range(args.seeds, name="--seeds", low=0, high=2**31 - 1))
    if len(ks) * len(seeds) > 100:
        raise PitfleetError(f"--k/--seeds: {len(ks) * len(seeds)} runs; sweep at most 100 at once")
    base = load_config(args.config) if args.config else LearnConfig()
    if args.minutes is None and args.steps is None and not base.max_minutes and base.steps == LearnConfig().steps:
        raise PitfleetError("--minutes/--steps: a sweep needs a budget per run; give --minutes M or --steps N")
    out = Path(args.out)
    if args.mine in DIFFICULTIES:
        train_sets: list[int | None] = list(range(1, 7))
        eval_sets: list[int | None] = list(base.eval_test_sets)
    else:
        train_sets = eval_sets = [None]

    mines, eval_mines = _training_mines(args.mine, train_sets, eval_sets, args.trucks)
    runs = []
    from pitfleet.learn.run_dir import holds_run

    if not args.resume:  # never replace a user's runs: refuse before training anything
        taken = [out / f"k{k}-seed{s}" for k in ks for s in seeds if holds_run(out / f"k{k}-seed{s}")]
        if taken:
            raise PitfleetError(f"--out: {taken[0]} already holds a run; use --resume to keep it and train the "
                                "missing ones, or another --out")
    configs = []
    for k in ks:  # every config first: a bad value fails before any run trains
        for seed in seeds:
            values: dict[str, object] = {"algo": "qmix_gmm", "gmm_k": k, "seed": seed}
            if args.steps is not None:
                values["steps"] = args.steps
            if args.minutes is not None:
                values["max_minutes"] = args.minutes
            configs.append((k, seed, config_from_dict(values, base, source="gmm sweep")))
    for k, seed, cfg in configs:
        run_dir = out / f"k{k}-seed{seed}"
        runs.append((k, seed, run_dir))
        if args.resume and _run_finished(run_dir, cfg):
            print(f"k={k} seed={seed}: kept {run_dir}")
            continue
        resume = args.resume and (run_dir / "checkpoints" / "last.pt").is_file()
        print(f"k={k} seed={seed}: {'resuming' if resume else 'training into'} {run_dir}")
        # a folder that holds a run without checkpoints (stopped before its first evaluation) starts again
        train(cfg, mines, run_dir, train_sets=train_sets, eval_mines=eval_mines, progress=True,
              mine_spec=args.mine, resume=resume, force=args.resume and not resume)
    plot = plot_runs([r for _, _, r in runs], out / "sweep.png")
    print(f"wrote {plot}")
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"GMM-QMIX component-count sweep on {safe(args.mine)} (greedy evaluation tons)")
    for col in ("K", "seeds", "best eval tons (mean)", "final eval tons (mean)"):
        table.add_column(col, justify="right")
    for k in ks:
        best, final = [], []
        for kk, _, run_dir in runs:
            if kk != k:
                continue
            evals = [v for _, v in read_metrics(run_dir).get("eval_tons", [])]
            if evals:
                best.append(max(evals))
                final.append(evals[-1])
        table.add_row(str(k), str(len(best)), f"{np.mean(best):,.0f}" if best else "-",
                      f"{np.mean(final):,.0f}" if final else "-")
    Console().print(table)
    return 0


def cmd_checkpoint_upgrade(args: argparse.Namespace) -> int:
    from pitfleet.learn.checkpoint import upgrade_checkpoint

    source = Path(args.file)
    target = Path(args.output) if args.output else source.with_name(f"{source.stem}.upgraded.pt")
    if target.suffix != ".pt":
        raise PitfleetError(f"-o: {target} should end in .pt")
    if not target.parent.is_dir():
        raise PitfleetError(f"-o: {target.parent} does not exist; create the folder first")
    if target.exists() and not args.force:
        raise PitfleetError(f"-o: {target} already exists; choose another path or pass --force to replace it")
    upgrade_checkpoint(source, target)
    print(f"wrote {target} (checkpoint format 2: loads without running code)")
    return 0


def _revision() -> str:
    import subprocess

    try:
        here = Path(__file__).resolve().parent
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                             check=True, timeout=5).stdout.strip()
        return rev or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``pitfleet`` command."""
    parser = _Parser(prog="pitfleet", description="Haul-truck dispatch and routing for open-pit mines.")
    parser.add_argument("--version", action="version", version=f"pitfleet {_version()}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    mine = commands.add_parser("mine", help="show, validate, render and export mines")
    mine_commands = mine.add_subparsers(dest="mine_command", required=True, parser_class=_Parser)
    mine_help = "a preset (simple, moderate, difficult) or a mine file (.toml)"

    show = mine_commands.add_parser("show", help="ASCII map and summary of a mine")
    show.add_argument("mine", help=mine_help)
    show.add_argument("--test-set", type=_test_set, default=None, help="preset test set 1..12 (default 1)")
    show.set_defaults(handler=cmd_mine_show)

    check = mine_commands.add_parser("validate", help="check a mine file")
    check.add_argument("file", help="mine file (.toml)")
    check.set_defaults(handler=cmd_mine_validate)

    render = mine_commands.add_parser("render", help="draw a mine to a PNG")
    render.add_argument("mine", help=mine_help)
    render.add_argument("--test-set", type=_test_set, default=None, help="preset test set 1..12 (default 1)")
    render.add_argument("-o", "--output", required=True, help="PNG file to write")
    render.set_defaults(handler=cmd_mine_render)

    export = mine_commands.add_parser("export", help="write a preset as an editable mine file")
    export.add_argument("preset", help="simple, moderate or difficult")
    export.add_argument("--test-set", type=_test_set, default=1, help="test set 1..12 (default 1)")
    export.add_argument("-o", "--output", required=True, help="mine file to write (.toml)")
    export.add_argument("--force", action="store_true", help="overwrite an existing file")
    export.set_defaults(handler=cmd_mine_export)

    from pitfleet.dispatch import dispatcher_names

    sim = commands.add_parser("simulate", help="simulate a shift and print its KPIs")
    sim.add_argument("--mine", required=True, help=mine_help)
    sim.add_argument("--test-set", type=_test_set, default=None, help="preset test set 1..12 (default 1)")
    sim.add_argument("--policy", default="greedy", help=f"dispatcher: {', '.join(dispatcher_names())} "
                     "(default greedy; nearest is an alias)")
    sim.add_argument("--hours", type=_hours, default=8.0, help="shift length, at most 168 (default 8)")
    sim.add_argument("--trucks", type=_positive_int("--trucks", maximum=MAX_TRUCKS), default=None,
                     help="rescale the fleet to N trucks keeping its mix of types")
    sim.add_argument("--seed", type=_seed, default=0, help="seed of every random source (default 0)")
    sim.add_argument("--spawn", choices=("random", "depot"), default="random",
                     help="trucks start on random road cells (default) or at the depot")
    sim.add_argument("--mode", choices=("dispatch", "grid"), default="dispatch",
                     help="trucks pick a site and route when free (default) or their next cell at every cell")
    sim.add_argument("--json", default=None, help="write the KPIs to this JSON file")
    sim.add_argument("--render", default=None, help="draw the end of the shift to this PNG")
    sim.add_argument("--ascii", action="store_true", help="print the end of the shift as an ASCII map")
    sim.add_argument("--trace", default=None, help="record every truck's cell and state to this .npz")
    sim.add_argument("--trace-interval", type=_trace_interval, default=60.0,
                     help="seconds between trace samples, 1 to 3600 (default 60)")
    sim.set_defaults(handler=cmd_simulate)

    ev = commands.add_parser("evaluate", help="compare dispatchers over test sets and seeds (common random numbers)")
    ev.add_argument("--policy", required=True,
                    help=f"comma-separated dispatchers, or all: {', '.join(dispatcher_names())}")
    ev.add_argument("--mine", required=True, help="comma-separated presets or mine files")
    ev.add_argument("--test-sets", default=None, help="preset test sets, e.g. 1-12 or 7-12 (default 1-12)")
    ev.add_argument("--seeds", default="0-9", help="seeds, e.g. 0-9 (default 0-9)")
    ev.add_argument("--hours", type=_hours, default=8.0, help="shift length, at most 168 (default 8)")
    ev.add_argument("--trucks", type=_positive_int("--trucks", maximum=MAX_TRUCKS), default=None,
                    help="rescale every fleet to N trucks keeping its mix of types")
    ev.add_argument("--workers", type=_positive_int("--workers", maximum=MAX_WORKERS), default=None,
                    help=f"processes (default: every CPU, at most {MAX_WORKERS})")
    ev.add_argument("--baseline", default=None, help="policy the paired differences are taken against "
                    "(default greedy, if listed)")
    ev.add_argument("--json", default=None, help="write one JSON line per (policy, mine, test set, seed), "
                    "each as soon as its shift is done")
    again = ev.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true", help="keep the rows --json FILE holds (same settings) and "
                       "run only the missing ones")
    again.add_argument("--force", action="store_true", help="replace an existing --json FILE")
    ev.set_defaults(handler=cmd_evaluate)

    tr = commands.add_parser("train", help="train a QMIX, VDN or DQN fleet policy")
    tr.add_argument("--algo", choices=("qmix", "vdn", "dqn", "qmix_gmm", "gmm_qmix"), default=None,
                    help="learner (default qmix; qmix_gmm = GMM-QMIX, alias gmm_qmix)")
    tr.add_argument("--mine", required=True, help=mine_help)
    tr.add_argument("--test-set", default=None, help="preset test sets to train on, a range (default 1-6)")
    tr.add_argument("--trucks", type=_positive_int("--trucks", maximum=MAX_TRUCKS), default=None,
                    help="rescale the fleet to N trucks")
    tr.add_argument("--steps", type=_positive_int("--steps"), default=None, help="env steps to train for")
    tr.add_argument("--minutes", type=_positive_float("--minutes"), default=None, help="wall-time budget")
    tr.add_argument("--seed", type=_seed, default=None, help="seed of the run (default 0)")
    tr.add_argument("--config", default=None, help="TOML file of LearnConfig fields")
    tr.add_argument("--run-dir", default=None, help="where the run goes (default runs/<algo>-<mine>-seed<S>)")
    tr.add_argument("--resume", action="store_true", help="continue the run in --run-dir exactly")
    tr.add_argument("--force", action="store_true", help="replace a run already in --run-dir")
    tr.add_argument("--device", choices=("auto", "cpu", "cuda"), default=None, help="torch device (default cpu)")
    tr.add_argument("--teacher", default=None, help="dispatcher to imitate first (behaviour-cloning warm start, "
                    "bc_episodes episodes, default 32); off by default")
    tr.add_argument("--suggest", default=None, help="dispatcher whose suggested action each truck sees in its "
                    "observation (heuristic guidance); off by default")
    tr.set_defaults(handler=cmd_train)

    gm = commands.add_parser("gmm", help="inspect the mixture of a GMM-QMIX run, or sweep its component count")
    gm_commands = gm.add_subparsers(dest="gmm_command", required=True, metavar="COMMAND")
    ins = gm_commands.add_parser("inspect", help="components, their haul-cycle phase and agreement with truck states")
    ins.add_argument("run", help="a qmix_gmm run folder (or a checkpoint .pt)")
    ins.add_argument("--checkpoint", choices=("best", "last"), default="best", help="which checkpoint of the run")
    ins.add_argument("--mine", default=None, help="mine to dispatch (default: the run's own)")
    ins.add_argument("--test-set", type=_positive_int("--test-set", maximum=12), default=7,
                     help="preset test set of the shift (default 7)")
    ins.add_argument("--trucks", type=_positive_int("--trucks", maximum=MAX_TRUCKS), default=None,
                     help="fleet size (default: the run's)")
    ins.add_argument("--seed", type=_seed, default=0, help="seed of the labelling shift; agreement is measured "
                     "on seed + 1 (default 0)")
    ins.add_argument("--hours", type=_hours, default=8.0, help="shift length, at most 168 (default 8)")
    ins.add_argument("-o", "--output", default=None, help="PNG of the components (default RUN/gmm.png)")
    ins.add_argument("--json", default=None, help="write the summary as JSON")
    ins.set_defaults(handler=cmd_gmm_inspect)
    sw = gm_commands.add_parser("sweep", help="train one qmix_gmm run per K and seed, plot the curves together")
    sw.add_argument("--k", default="3,4,5", help="component counts, comma separated (default 3,4,5)")
    sw.add_argument("--mine", required=True, help=mine_help)
    sw.add_argument("--seeds", default="0-1", help="seeds, a range (default 0-1)")
    sw.add_argument("--trucks", type=_positive_int("--trucks", maximum=MAX_TRUCKS), default=None,
                    help="rescale the fleet to N trucks")
    sw.add_argument("--steps", type=_positive_int("--steps"), default=None, help="env steps per run")
    sw.add_argument("--minutes", type=_positive_float("--minutes"), default=None, help="wall time per run")
    sw.add_argument("--config", default=None, help="TOML file of LearnConfig fields for every run")
    sw.add_argument("--out", default="runs/gmm-sweep", help="folder of the runs and the plot")
    sw.add_argument("--resume", action="store_true", help="keep the runs already in --out and train only the "
                    "missing ones")
    sw.set_defaults(handler=cmd_gmm_sweep)

    ck = commands.add_parser("checkpoint", help="convert checkpoints written by an older pitfleet")
    ck_commands = ck.add_subparsers(dest="checkpoint_command", required=True, metavar="COMMAND")
    up = ck_commands.add_parser("upgrade", help="rewrite an old checkpoint in the current format; this LOADS THE "
                                "FILE WITH PICKLE, which can run code embedded in it: upgrade only files you trust",
                                description="Rewrite a checkpoint of an older pitfleet (format 1, numpy arrays "
                                "inside) in the current format, which pitfleet loads without running code. This "
                                "command loads FILE with torch.load(weights_only=False), i.e. with pickle, which "
                                "runs any code embedded in the file: upgrade only checkpoints you trust (your own).")
    up.add_argument("file", help="the old checkpoint (.pt)")
    up.add_argument("-o", "--output", default=None, help="where to write it (default FILE.upgraded.pt beside it)")
    up.add_argument("--force", action="store_true", help="replace --output if it exists (-o FILE --force "
                    "upgrades in place)")
    up.set_defaults(handler=cmd_checkpoint_upgrade)

    pl = commands.add_parser("plot", help="loss, return and evaluation curves of runs, overlaid")
    pl.add_argument("runs", nargs="+", help="run folders (with metrics.csv)")
    pl.add_argument("-o", "--output", default="curves.png", help="PNG to write (default curves.png)")
    pl.set_defaults(handler=cmd_plot)
    return parser


def _version() -> str:
    from pitfleet import __version__

    return __version__


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``pitfleet`` command; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args))
    except PitfleetError as err:
        print(f"pitfleet: error: {printable(one_line(str(err)))}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as err:  # a path the user gave cannot be read or written
        where = f": {printable(err.filename)}" if err.filename else ""
        print(f"pitfleet: error: {printable(err.strerror or err)}{where}; check the path and its folder",
              file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("pitfleet: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
