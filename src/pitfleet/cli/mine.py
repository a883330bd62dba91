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

    export = mine_commands.add_parser("export", help="write a preset or mine file as an editable mine file, or as "
                                      "an OpenMines config")
    export.add_argument("preset", metavar="mine", help=MINE_HELP)
    export.add_argument("--test-set", type=test_set, default=None,
                        help=f"preset test set 1..{N_TEST_SETS} (default 1)")
    export.add_argument("--format", choices=("toml", "openmines"), default="toml",
                        help="a pitfleet mine file (default) or an OpenMines JSON config")
    export.add_argument("-o", "--output", required=True, help="file to write (.toml, or .json for openmines)")
    export.add_argument("--force", action="store_true", help="overwrite an existing file")
    export.set_defaults(handler=cmd_mine_export)

    imp = mine_commands.add_parser("import-openmines", help="convert an OpenMines JSON config to a mine file")
    imp.add_argument("config", help="OpenMines config (.json)")
    imp.add_argument("-o", "--output", required=True, help="mine file to write (.toml)")
    imp.add_argument("--repairs", choices=("closures", "off"), default="closures",
                     help="OpenMines road repairs as road closures (default) or left out")
    imp.add_argument("--force", action="store_true", help="overwrite an existing file")
    imp.set_defaults(handler=cmd_mine_import_openmines)


def _grade_histogram(mine) -> list[tuple[str, int]]:
    if mine.network is not None:  # a graph mine: one grade per edge
        values = np.abs(np.array([mine.network.grade_pct(e) for e in mine.network.edges], dtype=float))
    else:
        grades = mine.grid.grades_pct()[:2]  # N and E moves count each neighbouring pair once
        values = np.abs(grades[np.isfinite(grades)])
    edges = [0, 2, 4, 6, 8, 10, 12, np.inf]
    counts, _ = np.histogram(values, bins=edges)
    labels = [f"{lo:g}-{hi:g}%" if np.isfinite(hi) else f">{lo:g}%" for lo, hi in itertools.pairwise(edges)]
    return list(zip(labels, (int(c) for c in counts), strict=True))


def cmd_mine_show(args: argparse.Namespace) -> int:
    from rich.table import Table

    from pitfleet.mine import ascii_map, resolve_mine

    mine = resolve_mine(args.mine, args.test_set)
    console = tables.console()
    grid = mine.grid
    size = (f"{grid.shape[0]} x {grid.shape[1]} cells of {grid.cell_size_m:g} m" if mine.network is None else
            f"road graph ({mine.network.form} form), {len(mine.network.nodes)} nodes, {len(mine.network.edges)} edges")
    console.print(f"[bold]{safe(mine.name)}[/bold]  {size}"
                  + (f"  - {safe(mine.description)}" if mine.description else ""))
    console.file.flush()
    print(ascii_map(mine), flush=True)  # the map is printed as is: one character per cell, never folded

    sites = Table(title="Sites")
    where = ("row", "col") if mine.network is None else ("node", "x, y")
    for column in ("symbol", "name", "kind", *where, "elevation m", "details"):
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
    if mine.shift_hours is not None:
        console.print(f"shift: {mine.shift_hours:g} h (the default of --hours)", markup=False, highlight=False)

    fleet = Table(title=f"Fleet: {mine.n_trucks} trucks")
    fleet.add_column("type", no_wrap=True, min_width=max(len(printable(e.truck_type)) for e in mine.fleet))
    for column in ("count", "payload t", "empty t", "power kW", "max km/h", "max grade %", "tank L"):
        fleet.add_column(column, overflow="fold")
    for entry in mine.fleet:
        t = mine.truck_type(entry.truck_type)
        top = (f"{t.max_speed_kmh:g}" if t.empty_speed_kmh is None else
               f"{t.empty_speed_kmh:g} empty, {t.loaded_speed_kmh:g} loaded (constant)")
        fleet.add_row(safe(t.name), str(entry.count), f"{t.payload_t:g}", f"{t.empty_mass_t:g}", f"{t.power_kw:g}",
                      top, f"{t.max_grade_pct:g}", f"{t.fuel_tank_l:g}")
    console.print(fleet)

    if mine.network is not None:
        _show_graph_tables(console, mine)
    else:
        _show_grid_tables(console, mine)
    e = mine.events
    console.print(
        f"events: truck MTBF {e.truck_mtbf_h:g} h / MTTR {e.truck_mttr_h:g} h, shovel MTBF {e.shovel_mtbf_h:g} h / "
        f"MTTR {e.shovel_mttr_h:g} h, closures {e.closure_rate_per_h:g}/h for {e.closure_duration_min:g} min, "
        f"service-time CV {e.service_time_cv:g} (0 = off)",
        markup=False, highlight=False,
    )
    return 0


def _show_grid_tables(console: Any, mine: Any) -> None:
    from rich.table import Table

    from pitfleet.mine import Terrain
    from pitfleet.mine.grid import ROAD

    grid = mine.grid
    road = grid.kind == ROAD
    terrain = Table(title="Road cells by terrain")
    terrain.add_column("terrain")
    terrain.add_column("cells")
    for kind in Terrain:
        terrain.add_row(kind.name.lower(), str(int(np.sum(road & (grid.terrain == int(kind))))))
    terrain.add_row("single lane", str(int(np.sum(road & (grid.lanes == 1)))))
    terrain.add_row("obstacles", str(int(np.sum(grid.kind == 1))))
    console.print(terrain)
    _show_grades(console, mine, "Grade histogram (neighbouring road cells)", "moves")


def _show_grades(console: Any, mine: Any, title: str, unit: str) -> None:
    from rich.table import Table

    grades = Table(title=title)
    grades.add_column("|grade|")
    grades.add_column(unit)
    for label, count in _grade_histogram(mine):
        grades.add_row(label, str(count))
    console.print(grades)


def _show_graph_tables(console: Any, mine: Any) -> None:
    from rich.table import Table

    from pitfleet.mine.grid import Terrain

    network = mine.network
    roads = Table(title="Roads by terrain")
    for column in ("terrain", "edges", "km"):
        roads.add_column(column)
    for kind in Terrain:
        chosen = [e for e in network.edges if e.terrain == int(kind)] if network.form == "graph" else []
        roads.add_row(kind.name.lower(), str(len(chosen)), f"{sum(e.length_m for e in chosen) / 1000:.2f}")
    single = [e for e in network.edges if e.lanes == 1]
    roads.add_row("single lane", str(len(single)), f"{sum(e.length_m for e in single) / 1000:.2f}")
    roads.add_row("all", str(len(network.edges)), f"{sum(e.length_m for e in network.edges) / 1000:.2f}")
    console.print(roads)
    if network.form == "graph":
        _show_grades(console, mine, "Grade histogram (edges)", "edges")


def _where(mine, cell: tuple[int, int]) -> tuple[str, str, str]:
    if mine.network is not None:  # a graph mine: the node's name and position
        node = mine.network.nodes[cell[0]]
        at = "" if node.x is None else f"{node.x:g}, {node.y:g}"
        return safe(node.name), at, f"{node.elevation_m:.1f}"
    return str(cell[0]), str(cell[1]), f"{mine.grid.elevation_m[cell]:.1f}"


def cmd_mine_validate(args: argparse.Namespace) -> int:
    from pitfleet.mine import load_mine

    mine = load_mine(args.file)
    size = (f"{mine.grid.shape[0]} x {mine.grid.shape[1]} cells" if mine.network is None else
            f"road graph ({mine.network.form} form) of {len(mine.network.nodes)} nodes and "
            f"{len(mine.network.edges)} edges")
    print(f"{printable(args.file)}: valid mine {mine.name!r}: {size}, "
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
    import json
    from pathlib import Path

    from pitfleet._io import atomic_write_text
    from pitfleet.mine import resolve_mine, save_mine
    from pitfleet.mine.openmines import export_openmines
    from pitfleet.mine.presets import DIFFICULTIES

    suffix = ".json" if args.format == "openmines" else ".toml"
    out = output_path(args.output, suffix)
    if out.exists() and not args.force:
        raise PitfleetError(f"-o: {out} already exists; choose another path or pass --force to overwrite it")
    if args.preset not in DIFFICULTIES and not Path(args.preset).exists():
        hint = (f" (an OpenMines config is converted with pitfleet mine import-openmines {args.preset} -o mine.toml)"
                if args.preset.lower().endswith(".json") else "")
        raise PitfleetError(f"preset: unknown preset {args.preset!r} and no such mine file; use one of "
                            f"{', '.join(DIFFICULTIES)} or the path of a mine file (.toml){hint}")
    mine = resolve_mine(args.preset, args.test_set)
    if args.format == "openmines":
        config, notes = export_openmines(mine)
        atomic_write_text(out, json.dumps(config, indent=2, ensure_ascii=False) + "\n")
        for note in notes:
            print(f"approximated: {printable(note)}")
    else:
        save_mine(mine, out)
    print(f"wrote {printable(out)}")
    return 0


def cmd_mine_import_openmines(args: argparse.Namespace) -> int:
    from pitfleet.mine import save_mine
    from pitfleet.mine.openmines import load_openmines

    out = output_path(args.output, ".toml")
    if out.exists() and not args.force:
        raise PitfleetError(f"-o: {out} already exists; choose another path or pass --force to overwrite it")
    mine, notes = load_openmines(args.config, repairs=args.repairs)
    save_mine(mine, out)
    for note in notes:
        print(f"approximated: {printable(note)}")
    print(f"wrote {printable(out)}: {len(mine.loaders)} load sites, {len(mine.dumps)} dump sites, "
          f"{mine.n_trucks} trucks, {mine.shift_hours:g} h shift")
    return 0
