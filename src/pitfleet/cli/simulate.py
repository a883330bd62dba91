"""``pitfleet simulate``: one shift of a mine under a dispatcher; its KPIs, and on request JSON, PNG, trace, map,
replay."""

from __future__ import annotations

import argparse
from typing import Any

from pitfleet.cli import tables
from pitfleet.cli.args import (
    MINE_HELP,
    TEST_SET_HELP,
    hours,
    output_path,
    positive_int,
    seed,
    test_set,
    trace_interval,
)
from pitfleet.console import printable, safe
from pitfleet.errors import PitfleetError
from pitfleet.mine.limits import (
    DEFAULT_REPLAY_FPS,
    DEFAULT_REPLAY_FRAMES,
    MAX_REPLAY_BYTES,
    MAX_REPLAY_FPS,
    MAX_REPLAY_FRAMES,
    MAX_TRUCKS,
    MIN_REPLAY_FRAMES,
)

PER_CYCLE_NOTE = ("per cycle: the shift's time in each part divided by its completed cycles (loads dumped), so it "
                  "includes the time of cycles still under way when the shift ends")
"""printed under the KPI table: how wait_min_per_cycle and cycle_min.* are counted (short shifts read high)"""


def add_commands(commands: Any) -> None:
    """Add ``simulate`` to the top-level subparsers."""
    from pitfleet.dispatch import dispatcher_names

    sim = commands.add_parser("simulate", help="simulate a shift and print its KPIs")
    sim.add_argument("--mine", required=True, help=MINE_HELP)
    sim.add_argument("--test-set", type=test_set, default=None, help=TEST_SET_HELP)
    sim.add_argument("--policy", default="greedy", help=f"dispatcher: {', '.join(dispatcher_names())} "
                     "(default greedy; nearest is an alias)")
    sim.add_argument("--hours", type=hours, default=None,
                     help="shift length, at most 168 (default: the mine's shift_hours, else 8)")
    sim.add_argument("--trucks", type=positive_int("--trucks", maximum=MAX_TRUCKS), default=None,
                     help="rescale the fleet to N trucks keeping its mix of types")
    sim.add_argument("--seed", type=seed, default=0, help="seed of every random source (default 0)")
    sim.add_argument("--spawn", choices=("random", "depot"), default=None,
                     help="trucks start on random road cells (random nodes of a road-graph mine) or at the depot "
                     "(default: random on a grid, the depot on a road graph that has one)")
    sim.add_argument("--mode", choices=("dispatch", "grid"), default="dispatch",
                     help="trucks pick a site and route when free (default) or their next cell at every cell")
    sim.add_argument("--json", default=None, help="write the KPIs to this JSON file")
    sim.add_argument("--render", default=None, help="draw the end of the shift to this PNG")
    sim.add_argument("--ascii", action="store_true", help="print the end of the shift as an ASCII map")
    sim.add_argument("--trace", default=None, help="record every truck's cell and state to this .npz")
    sim.add_argument("--trace-interval", type=trace_interval, default=None,
                     help="seconds between trace samples, 1 to 3600 (default 60)")
    sim.add_argument("--replay", default=None,
                     help="write an animated replay of the shift to this .gif (or .mp4, with ffmpeg installed)")
    sim.add_argument("--replay-frames", type=positive_int("--replay-frames", minimum=MIN_REPLAY_FRAMES,
                                                          maximum=MAX_REPLAY_FRAMES), default=None,
                     help=f"frames of the replay, spread evenly over the shift, {MIN_REPLAY_FRAMES} to "
                     f"{MAX_REPLAY_FRAMES} (default {DEFAULT_REPLAY_FRAMES})")
    sim.add_argument("--replay-fps", type=positive_int("--replay-fps", maximum=MAX_REPLAY_FPS), default=None,
                     help=f"frames per second of the replay, 1 to {MAX_REPLAY_FPS} (default {DEFAULT_REPLAY_FPS})")
    sim.set_defaults(handler=cmd_simulate)


def cmd_simulate(args: argparse.Namespace) -> int:
    from rich.table import Table

    from pitfleet._io import atomic_write_text
    from pitfleet.dispatch import make_dispatcher
    from pitfleet.mine import resolve_mine
    from pitfleet.sim import SimConfig, simulate
    from pitfleet.sim.render import ASCII_LEGEND, render_shift_png, save_trace, shift_ascii
    from pitfleet.sim.replay import replay_format, replay_interval_s, write_replay

    render = output_path(args.render, ".png", "--render") if args.render else None
    json_path = output_path(args.json, ".json", "--json") if args.json else None
    trace = output_path(args.trace, ".npz", "--trace") if args.trace else None
    if args.trace_interval is not None and trace is None:
        raise PitfleetError("--trace-interval: applies to --trace FILE.npz; give --trace or drop --trace-interval")
    replay = output_path(args.replay, replay_format(args.replay, "--replay"), "--replay") if args.replay else None
    for flag, value in (("--replay-frames", args.replay_frames), ("--replay-fps", args.replay_fps)):
        if value is not None and replay is None:
            raise PitfleetError(f"{flag}: applies to --replay FILE.gif; give --replay or drop {flag}")
    replay_frames = DEFAULT_REPLAY_FRAMES if args.replay_frames is None else args.replay_frames
    mine = resolve_mine(args.mine, args.test_set)
    if args.trucks is not None:
        mine = mine.with_fleet_size(args.trucks)
    if args.spawn is None:
        args.spawn = "depot" if mine.is_graph and mine.depot is not None else "random"
    if args.hours is None:
        args.hours = mine.shift_hours or 8.0
    if args.spawn == "depot" and mine.depot is None:
        raise PitfleetError(f"--spawn: {printable(mine.name)} has no depot; use --spawn random or add a [depot] table")
    dispatcher = make_dispatcher(args.policy)
    interval = (60.0 if args.trace_interval is None else args.trace_interval) if trace else 0.0
    if replay and not trace:  # with --trace the replay draws (evenly spaced) samples of the trace
        interval = replay_interval_s(args.hours, replay_frames)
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
    notes = []
    if replay:
        info = write_replay(engine, replay, frames=replay_frames,
                            fps=DEFAULT_REPLAY_FPS if args.replay_fps is None else args.replay_fps,
                            title=f"{mine.name}: {result.policy}, seed {result.seed}", flag="--replay")
        wrote.append(replay)
        wanted = min(replay_frames, info.samples)
        if info.frames < wanted:
            notes.append(f"--replay: {info.frames} of {wanted} frames kept so the file stays under "
                         f"{MAX_REPLAY_BYTES / 1e6:g} MB")

    console = tables.console()
    table = Table(title=f"{safe(mine.name)}: {result.trucks} trucks, {result.hours:g} h, policy "
                        f"{safe(result.policy)}, seed {result.seed}" + (", grid mode" if args.mode == "grid" else ""))
    table.add_column("KPI (json key)")
    table.add_column("value", justify="right")
    table.add_column("unit")
    for key, value, unit in result.kpi_rows():
        table.add_row(key, value, unit)
    console.print(table)
    console.print(PER_CYCLE_NOTE, markup=False, highlight=False)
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
    for note in notes:
        print(note)
    return 0
