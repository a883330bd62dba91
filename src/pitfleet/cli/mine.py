"""``pitfleet mine show|validate|render|export``: a mine's map and summary, a file check, a PNG, an editable file."""

from __future__ import annotations

import argparse
import itertools
from typing import Any

import numpy as np

from pitfleet.cli import tables
from pitfleet.cli.args import MINE_HELP, TEST_SET_HELP, Parser, output_path, test_set
from pitfleet.console import printable, safe
from pitfleet.errors import PitfleetError
from pitfleet.mine.presets import N_TEST_SETS


def add_commands(commands: Any) -> None:
    """Add ``mine`` and its subcommands to the top-level subparsers."""
    mine = commands.add_parser("mine", help="show, validate, render and export mines")
    mine_commands = mine.add_subparsers(dest="mine_command", required=True, parser_class=Parser)

    show = mine_commands.add_parser("show", help="ASCII map and summary of a mine")
    show.add_argument("mine", help=MINE_HELP)
    show.add_argument("--test-set", type=test_set, default=None, help=TEST_SET_HELP)
    show.set_defaults(handler=cmd_mine_show)

    check = mine_commands.add_parser("validate", help="check a mine file")
    check.add_argument("file", help="mine file (.toml)")
    check.set_defaults(handler=cmd_mine_validate)

    render = mine_commands.add_parser("render", help="draw a mine to a PNG")
    render.add_argument("mine", help=MINE_HELP)
    render.add_argument("--test-set", type=test_set, default=None, help=TEST_SET_HELP)
    render.add_argument("-o", "--output", required=True, help="PNG file to write")
    render.set_defaults(handler=cmd_mine_render)

    export = mine_commands.add_parser("export", help="write a preset as an editable mine file")
    export.add_argument("preset", help="simple, moderate or difficult")
    export.add_argument("--test-set", type=test_set, default=1, help=f"test set 1..{N_TEST_SETS} (default 1)")
    export.add_argument("-o", "--output", required=True, help="mine file to write (.toml)")
    export.add_argument("--force", action="store_true", help="overwrite an existing file")
    export.set_defaults(handler=cmd_mine_export)


def _grade_histogram(mine) -> list[tuple[str, int]]:
    grades = mine.grid.grades_pct()[:2]  # N and E moves count each neighbouring pair once
    values = np.abs(grades[np.isfinite(grades)])
    edges = [0, 2, 4, 6, 8, 10, 12, np.inf]
    counts, _ = np.histogram(values, bins=edges)
    labels = [f"{lo:g}-{hi:g}%" if np.isfinite(hi) else f">{lo:g}%" for lo, hi in itertools.pairwise(edges)]
    return list(zip(labels, (int(c) for c in counts), strict=True))


def cmd_mine_show(args: argparse.Namespace) -> int:
    from rich.table import Table

    from pitfleet.mine import Terrain, ascii_map, resolve_mine
    from pitfleet.mine.grid import ROAD

    mine = resolve_mine(args.mine, args.test_set)
    console = tables.console()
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
    for dump in mine.dumps:
        limit = f", {dump.throughput_tph:g} t/h max" if dump.throughput_tph else ""
        sites.add_row(safe(dump.symbol), safe(dump.name), safe(dump.kind), *_where(mine, dump.cell),
                      f"{dump.dump_time_s:g} s, {dump.bays} bay(s){limit}")
    for bay in mine.fuel_bays:
        sites.add_row(safe(bay.symbol), safe(bay.name), "fuel bay", *_where(mine, bay.cell),
                      f"{bay.refuel_rate_lpm:g} L/min")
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
    for kind in Terrain:
        terrain.add_row(kind.name.lower(), str(int(np.sum(road & (grid.terrain == int(kind))))))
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
    out = output_path(args.output, ".png")
    render_png(mine, out)
    print(f"wrote {printable(out)}")
    return 0


def cmd_mine_export(args: argparse.Namespace) -> int:
    from pitfleet.mine import preset, save_mine
    from pitfleet.mine.presets import DIFFICULTIES

    if args.preset not in DIFFICULTIES:
        raise PitfleetError(f"preset: unknown preset {args.preset!r}; use one of {', '.join(DIFFICULTIES)}")
    out = output_path(args.output, ".toml")
    if out.exists() and not args.force:
        raise PitfleetError(f"-o: {out} already exists; choose another path or pass --force to overwrite it")
    save_mine(preset(args.preset, args.test_set), out)
    print(f"wrote {printable(out)}")
    return 0
