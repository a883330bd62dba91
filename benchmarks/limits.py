"""Limits: what the largest settings cost, and how fast oversized inputs are refused (docs/results/limits.md).

Every case runs the real code path (``load_mine`` of a generated file, or a ``pitfleet`` command) in a fresh
process, so its wall time and peak resident memory are its own. A case is two processes: one writes its input
files (not measured; the few-MB inputs of the refusal cases are written by this process instead), the other
imports pitfleet, runs the case once and reports. Row fields:

- ``seconds``: wall time of the case's call in its process (interpreter start and imports excluded); for a
  timeout, the time the process was given. ``process_s``: wall time of the whole measured process.
- ``max_rss_mb``: peak resident memory of the measured process: interpreter, imports and the case. It is the
  process's own ``VmHWM`` (``/proc/self/status``, the high-water mark of the memory it got at exec), read when
  the case ends; where there is no ``/proc``, the child's ``os.wait4`` rusage, which on Linux also counts the
  resident memory of this process at the fork (the rusage of a forked child starts from its parent's); null
  for a timeout.
- ``outcome``: ``ok``, ``refused`` (a one-line error, kept in ``error``; ``seconds`` is the time to refuse) or
  ``timeout``, or ``crashed`` (the process failed otherwise: its exit status and last log line in ``error``; the
  run goes on and exits 1 at the end); ``expected`` is the outcome the case is built to have.
- ``revision``, ``date`` (UTC), ``load_average`` (1-minute load when the case ended: the times are upper figures
  on a shared machine).

Every bound a case exercises is imported from :mod:`pitfleet.mine.limits`; the mines come from the builders the
tests use (``tests/mine/helpers.py``). Prints one JSON row per case; ``--json FILE`` also appends each row to
FILE as it ends (the file rewritten atomically).

    python benchmarks/limits.py [--cases NAME,NAME] [--list] [--timeout 900] [--json FILE]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import io
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from types import ModuleType
from typing import Any

from _common import ROOT, append_rows, emit, git_revision
from pitfleet.mine.limits import (
    MAX_CONCURRENT_CLOSURES,
    MAX_FILE_BYTES,
    MAX_GRID_CELLS,
    MAX_GRID_SIDE,
    MAX_ROAD_NODES,
    MAX_ROUTE_TABLE_ENTRIES,
    MAX_SHIFT_HOURS,
    MAX_TRUCK_TYPES,
    MAX_TRUCKS,
)

BENCH = "limits"
DEFAULT_TIMEOUT_S = 900.0
PREPARE_TIMEOUT_S = 600
"""the least time a case's input files are given (the timeout is the measured process's)"""
MINE = "mine.toml"
"""the input file every case's prepare step writes into the case's folder"""
LATTICE_ROADS = math.isqrt(MAX_ROAD_NODES)
"""roads each way of the routing worst case: the largest square lattice under the node limit (44: 1,936 nodes)"""
WIDE_SIDE = math.isqrt(MAX_GRID_CELLS)
"""sides of the largest square map under the cell limit (707)"""
WIDE_ROADS = math.isqrt(MAX_ROAD_NODES * 4 // 5)
"""roads each way of the wide map's busy variant: about 80% of the node limit in junctions (40: 1,600)"""
STORM_RATE_PER_H = 10.0
"""road closures per hour of the event storm"""
SHIFT_HOURS = 8.0
LATTICE_HOURS = 0.5


def _helpers() -> ModuleType:
    """``tests/mine/helpers.py``, the tests' mine builders (``lattice_mine``, ``grid_from_ascii``, ``toy_mine``)."""
    spec = importlib.util.spec_from_file_location("_pitfleet_test_helpers", ROOT / "tests" / "mine" / "helpers.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# -- inputs ------------------------------------------------------------------------------------------------------


def _blocked_map(rows: int, cols: int) -> Callable[[Path], None]:
    """A one-truck toy mine file whose map is replaced by ``rows`` x ``cols`` blocked cells (no other layer)."""

    def prepare(folder: Path) -> None:
        from pitfleet.mine import dumps_mine

        text = dumps_mine(_helpers().toy_mine("#####\n#A.D#\n#####"))
        head, rest = text.split("\n[map]\n", 1)
        cells = "\n".join(["#" * cols] * rows)
        (folder / MINE).write_text(head + f'\n[map]\ncells = """\n{cells}\n"""\n\n[[loaders]]'
                                   + rest.split("\n[[loaders]]", 1)[1], encoding="utf-8")

    return prepare


def _sparse_file(size: int) -> Callable[[Path], None]:
    def prepare(folder: Path) -> None:
        with (folder / MINE).open("wb") as out:  # sparse: nothing past the first line is written or read
            out.write(b"[mine]\n")
            out.truncate(size)

    return prepare


def _lattice(roads: int, truck_types: int = 1, trucks: int = 6, distinct: bool = False) -> Callable[[Path], None]:
    def prepare(folder: Path) -> None:
        from pitfleet.mine import save_mine

        save_mine(_helpers().lattice_mine(roads, truck_types=truck_types, trucks=trucks, distinct_physics=distinct),
                  folder / MINE)

    return prepare


def distinct_types_allowed(roads: int) -> int:
    """The most distinct truck types the route-table bound admits on the lattice of ``roads`` roads each way."""
    from pitfleet.mine.validate import road_node_count

    nodes = road_node_count(_helpers().lattice_mine(roads))
    return max(1, MAX_ROUTE_TABLE_ENTRIES // (nodes * nodes))


def _lattice_at_table_bound(roads: int, trucks: int) -> Callable[[Path], None]:
    def prepare(folder: Path) -> None:
        _lattice(roads, distinct_types_allowed(roads), trucks, distinct=True)(folder)

    return prepare


def _wide(side: int, roads: int) -> Callable[[Path], None]:
    """A ``side`` x ``side`` map with terrain and elevation layers: ``roads`` x ``roads`` two-lane roads spread
    evenly over it (every crossing a junction), loader A and dumps P, Q at three corners of the lattice."""

    def prepare(folder: Path) -> None:
        import numpy as np

        from pitfleet.mine import BLOCKED, ROAD, Grid, Mine, Terrain, save_mine
        from pitfleet.mine.grid import NO_TERRAIN

        toy = _helpers().toy_mine("#####\n#A.D#\n#####")
        lines = np.linspace(1, side - 2, roads).round().astype(int)
        kind = np.full((side, side), BLOCKED, dtype=np.int8)
        kind[lines, 1:-1] = ROAD
        kind[1:-1, lines] = ROAD
        rows, cols = np.indices(kind.shape)
        surfaces = np.array([int(t) for t in Terrain], dtype=np.int8)
        terrain = np.where(kind == ROAD, surfaces[(rows // 50 + cols // 50) % len(surfaces)], NO_TERRAIN)
        elevation = np.round(20 * np.sin(rows / 60.0) * np.cos(cols / 80.0), 1)  # gentle hills: under 3% grades
        grid = Grid(kind, terrain.astype(np.int8), elevation, np.where(kind == ROAD, 2, 0).astype(np.int8), 10.0)
        first, last = int(lines[0]), int(lines[-1])
        mine = Mine(name=f"wide {side}x{side}", grid=grid,
                    loaders=(replace(toy.loaders[0], cell=(first, first)),),
                    dumps=(replace(toy.dumps[0], symbol="P", cell=(last, last)),
                           replace(toy.dumps[0], symbol="Q", name="Dump Q", kind="waste_dump",
                                   cell=(first, last))),
                    truck_types=toy.truck_types, fleet=toy.fleet)
        save_mine(mine, folder / MINE)

    return prepare


def _storm(duration_min: float) -> Callable[[Path], None]:
    """``simple`` with a breakdown per truck-hour and per shovel-hour, ``service_time_cv = 2`` and
    ``STORM_RATE_PER_H`` closures an hour lasting ``duration_min`` minutes."""

    def prepare(folder: Path) -> None:
        from pitfleet.cli.main import main

        with contextlib.redirect_stdout(io.StringIO()):
            status = main(["mine", "export", "simple", "-o", str(folder / "simple.toml")])
        if status:
            raise SystemExit(f"mine export simple failed with status {status}")
        events = {"truck_mtbf_h": 1.0, "truck_mttr_h": 0.05, "shovel_mtbf_h": 1.0, "shovel_mttr_h": 0.05,
                  "service_time_cv": 2.0, "closure_rate_per_h": STORM_RATE_PER_H,
                  "closure_duration_min": duration_min}
        text = (folder / "simple.toml").read_text(encoding="utf-8")
        for key, value in events.items():
            text, found = re.subn(rf"(?m)^{key} = .*$", f"{key} = {value!r}", text)
            if found != 1:
                raise SystemExit(f"mine export simple: no single {key} line in [events]")
        (folder / MINE).write_text(text, encoding="utf-8")

    return prepare


def _nothing(folder: Path) -> None:
    del folder


# -- cases -------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    """One measured case.

    Attributes:
        name: the case's name (``--cases``).
        section: the results page's section (a docs block keeps its rows with ``where="section=..."``).
        what: the input and the call, as the page shows it.
        cost: rough cost on a 2-core machine, for ``--list``.
        expected: ``ok`` or ``refused``.
        prepare: writes the case's input files into its folder (a separate process, not measured).
        argv: the ``pitfleet`` command measured, ``{mine}`` and ``{dir}`` standing for the input file and the
            case's folder; empty to measure ``load_mine`` of the input file instead.
        light: ``prepare`` writes a few MB without building a mine, so it runs in the parent (one process less).
    """

    name: str
    section: str
    what: str
    cost: str
    expected: str
    prepare: Callable[[Path], None]
    argv: tuple[str, ...] = field(default=())
    light: bool = False


def _sim(*words: object) -> tuple[str, ...]:
    return ("simulate", *(str(w) for w in words), "--json", "{dir}/kpis.json")


_STORM_MIN = 60.0 * MAX_CONCURRENT_CLOSURES / STORM_RATE_PER_H
_LATTICE_SIDE = 2 * LATTICE_ROADS + 1
_LATTICE = f"{_LATTICE_SIDE} x {_LATTICE_SIDE} lattice ({LATTICE_ROADS}^2 junctions)"
_OVER_ROADS = LATTICE_ROADS + 1

CASES: dict[str, Case] = {case.name: case for case in (
    # refusing oversized maps: load_mine of the file
    Case("refuse-file-bytes", "refusals", f"{6 * MAX_FILE_BYTES:,}-byte file (6 x the file limit)", "1 s", "refused",
         _sparse_file(6 * MAX_FILE_BYTES), light=True),
    Case("refuse-raw-text", "refusals",
         f"{math.isqrt(8 * MAX_GRID_CELLS):,} x {math.isqrt(8 * MAX_GRID_CELLS):,} map (8 x the cell limit)", "2 s",
         "refused", _blocked_map(math.isqrt(8 * MAX_GRID_CELLS), math.isqrt(8 * MAX_GRID_CELLS)), light=True),
    Case("refuse-cells", "refusals", f"{MAX_GRID_CELLS // 500 + 1:,} x 500 map (just over the cell limit)", "1 s",
         "refused", _blocked_map(MAX_GRID_CELLS // 500 + 1, 500), light=True),
    Case("refuse-rows", "refusals",
         f"{MAX_GRID_SIDE + 1:,} x {MAX_GRID_CELLS // (MAX_GRID_SIDE + 1)} map (one row over the row limit)", "1 s",
         "refused", _blocked_map(MAX_GRID_SIDE + 1, MAX_GRID_CELLS // (MAX_GRID_SIDE + 1)), light=True),
    Case("refuse-nodes", "refusals",
         f"{2 * _OVER_ROADS + 1} x {2 * _OVER_ROADS + 1} lattice ({_OVER_ROADS}^2 junctions), mine validate",
         "2 s", "refused", _lattice(_OVER_ROADS), ("mine", "validate", "{mine}")),
    # largest valid maps
    Case("validate-wide", "maps", f"{WIDE_SIDE} x {WIDE_SIDE} map with terrain and elevation, 2 x 2 roads, "
         "mine validate", "10 s, 0.4 GB", "ok", _wide(WIDE_SIDE, 2), ("mine", "validate", "{mine}")),
    Case("validate-wide-nodes", "maps", f"the same map with {WIDE_ROADS} x {WIDE_ROADS} roads, mine validate",
         "15 s, 0.4 GB", "ok", _wide(WIDE_SIDE, WIDE_ROADS), ("mine", "validate", "{mine}")),
    # long shifts and large fleets
    Case("simulate-simple-week", "shifts", f"simulate --mine simple --hours {MAX_SHIFT_HOURS:g}", "5 s", "ok",
         _nothing, _sim("--mine", "simple", "--hours", MAX_SHIFT_HOURS)),
    Case("simulate-difficult-week", "shifts", f"simulate --mine difficult --hours {MAX_SHIFT_HOURS:g}", "5 s", "ok",
         _nothing, _sim("--mine", "difficult", "--hours", MAX_SHIFT_HOURS)),
    Case("simulate-difficult-max-fleet", "shifts",
         f"simulate --mine difficult --trucks {MAX_TRUCKS} --hours {SHIFT_HOURS:g}", "10 s", "ok", _nothing,
         _sim("--mine", "difficult", "--trucks", MAX_TRUCKS, "--hours", SHIFT_HOURS)),
    # routing worst case: simulate --mine lattice.toml --hours 0.5
    Case("lattice-6", "routing", f"{_LATTICE}, 6 trucks", "10 s", "ok", _lattice(LATTICE_ROADS),
         _sim("--mine", "{mine}", "--hours", LATTICE_HOURS)),
    Case("lattice-200", "routing", f"{_LATTICE}, 200 trucks", "10 s", "ok", _lattice(LATTICE_ROADS, trucks=200),
         _sim("--mine", "{mine}", "--hours", LATTICE_HOURS)),
    Case("lattice-max-fleet", "routing", f"{_LATTICE}, {MAX_TRUCKS:,} trucks", "20 s, 0.2 GB", "ok",
         _lattice(LATTICE_ROADS, trucks=MAX_TRUCKS), _sim("--mine", "{mine}", "--hours", LATTICE_HOURS)),
    Case("lattice-alike-types", "routing",
         f"{_LATTICE}, {MAX_TRUCK_TYPES} types alike but for their names, {MAX_TRUCK_TYPES} trucks", "10 s", "ok",
         _lattice(LATTICE_ROADS, MAX_TRUCK_TYPES, MAX_TRUCK_TYPES), _sim("--mine", "{mine}", "--hours",
                                                                         LATTICE_HOURS)),
    Case("lattice-alike-types-validate", "routing",
         f"{_LATTICE}, {MAX_TRUCK_TYPES} types alike, {MAX_TRUCKS:,} trucks, mine validate", "5 s", "ok",
         _lattice(LATTICE_ROADS, MAX_TRUCK_TYPES, MAX_TRUCKS), ("mine", "validate", "{mine}")),
    Case("lattice-distinct-max", "routing",
         f"{_LATTICE}, {distinct_types_allowed(LATTICE_ROADS)} distinct types (the most the route-table bound "
         f"allows), {MAX_TRUCKS:,} trucks", "30 s, 0.4 GB",
         "ok", _lattice_at_table_bound(LATTICE_ROADS, MAX_TRUCKS), _sim("--mine", "{mine}", "--hours",
                                                                        LATTICE_HOURS)),
    Case("lattice-distinct-over", "routing",
         f"{_LATTICE}, {MAX_TRUCK_TYPES} distinct types, {MAX_TRUCK_TYPES} trucks", "3 s", "refused",
         _lattice(LATTICE_ROADS, MAX_TRUCK_TYPES, MAX_TRUCK_TYPES, distinct=True),
         _sim("--mine", "{mine}", "--hours", LATTICE_HOURS)),
    # event storms: simple with breakdowns every truck-hour, closures at STORM_RATE_PER_H
    Case("storm-at-limit", "storms",
         f"{_STORM_MIN:g}-minute closures ({MAX_CONCURRENT_CLOSURES:g} closed at once), {MAX_TRUCKS:,} trucks, "
         f"{MAX_SHIFT_HOURS:g} h", "2-3 min", "ok", _storm(_STORM_MIN),
         _sim("--mine", "{mine}", "--trucks", MAX_TRUCKS, "--hours", MAX_SHIFT_HOURS)),
    Case("storm-over", "storms",
         f"1,440-minute closures ({STORM_RATE_PER_H * 1440 / 60:g} closed at once), {MAX_TRUCKS:,} trucks, "
         f"{MAX_SHIFT_HOURS:g} h", "2 s", "refused", _storm(1440.0),
         _sim("--mine", "{mine}", "--trucks", MAX_TRUCKS, "--hours", MAX_SHIFT_HOURS)),
    # rendering
    Case("render-wide", "render", f"mine render of the {WIDE_SIDE} x {WIDE_SIDE} map with terrain and elevation",
         "20 s, 1.5 GB", "ok", _wide(WIDE_SIDE, 2), ("mine", "render", "{mine}", "-o", "{dir}/mine.png")),
    Case("simulate-render-wide", "render",
         f"simulate --render of the same map, {LATTICE_HOURS:g} h", "25 s, 1.6 GB", "ok", _wide(WIDE_SIDE, 2),
         _sim("--mine", "{mine}", "--hours", LATTICE_HOURS, "--render", "{dir}/shift.png")),
)}


# -- the measured process ----------------------------------------------------------------------------------------

PRELOAD = ("pitfleet.cli.main", "pitfleet.cli.simulate", "pitfleet.cli.mine", "pitfleet.dispatch", "pitfleet.mine",
           "pitfleet.mine.grid", "pitfleet.sim", "pitfleet.sim.render", "pitfleet.sim.replay", "rich.table")
"""modules the measured commands import lazily, imported before the clock starts (``s`` excludes imports)"""


def measure(case: Case, folder: Path) -> dict[str, Any]:
    """Run ``case`` once in this process: its seconds, outcome and one-line error (if refused)."""
    from pitfleet.cli.main import main
    from pitfleet.errors import MineError
    from pitfleet.mine import load_mine

    words = [w.format(mine=folder / MINE, dir=folder) for w in case.argv]
    drawing = any("render" in w for w in case.argv)  # matplotlib only where the case draws (it adds to the RSS)
    for module in (*PRELOAD, *(("matplotlib.pyplot",) if drawing else ())):  # imports stay outside the clock
        importlib.import_module(module)
    err = io.StringIO()
    start = time.perf_counter()
    if words:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            status = main(words)
        seconds = time.perf_counter() - start
        lines = [line for line in err.getvalue().splitlines() if line.strip()]
        if status == 0:
            return {"seconds": seconds, "outcome": "ok", "error": None}
        last = lines[-1] if lines else f"exit status {status}"
        if status == 2:  # the CLI's exit status for input it refuses
            return {"seconds": seconds, "outcome": "refused", "error": last}
        return {"seconds": seconds, "outcome": "crashed", "error": f"exit status {status}: {last}"}
    try:
        load_mine(folder / MINE)
    except MineError as error:
        return {"seconds": time.perf_counter() - start, "outcome": "refused", "error": str(error)}
    return {"seconds": time.perf_counter() - start, "outcome": "ok", "error": None}


def peak_rss_mb() -> float | None:
    """This process's peak resident memory since it started its program (``VmHWM``), MB; None without /proc."""
    try:
        status = Path("/proc/self/status").read_text(encoding="ascii")
    except OSError:
        return None
    found = re.search(r"^VmHWM:\s*(\d+)\s*kB", status, flags=re.M)
    return int(found.group(1)) / 1024 if found else None


def child(name: str, phase: str, folder: Path) -> None:
    """The ``--child`` entry: prepare the case's inputs, or measure it and write ``result.json``."""
    case = CASES[name]
    if phase == "prepare":
        case.prepare(folder)
        return
    result = measure(case, folder)
    result["max_rss_mb"] = peak_rss_mb()
    if result["error"]:  # the rows are committed: no path of this machine in them
        result["error"] = result["error"].replace(str(folder / MINE), MINE).replace(str(folder), ".")
    (folder / "result.json").write_text(json.dumps(result), encoding="utf-8")


# -- the parent --------------------------------------------------------------------------------------------------


@dataclass
class Finished:
    """A child process's end: exit status (None if killed at the timeout), wall time and peak RSS."""

    status: int | None
    wall_s: float
    max_rss_mb: float


def run_child(argv: Sequence[str], timeout_s: float, log: Path) -> Finished:
    """Run ``argv`` in its own process group, killed at ``timeout_s``; its status, wall time and wait4 rusage."""
    with log.open("wb") as out:
        start = time.perf_counter()
        process = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        timed_out = False
        while True:
            pid, status, usage = os.wait4(process.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - start > timeout_s:
                os.killpg(process.pid, signal.SIGKILL)
                pid, status, usage = os.wait4(process.pid, 0)
                timed_out = True
                break
            time.sleep(0.01)
        wall = time.perf_counter() - start
    process.returncode = os.waitstatus_to_exitcode(status)  # reaped here: keep Popen from waiting again
    return Finished(None if timed_out else process.returncode, wall, usage.ru_maxrss / 1024)


def run_case(case: Case, timeout_s: float, revision: str) -> dict[str, Any]:
    """Prepare and measure one case in fresh processes; its row."""
    me = [sys.executable, str(Path(__file__).resolve()), "--child", case.name]
    with tempfile.TemporaryDirectory(prefix=f"limits-{case.name}-") as tmp:
        folder = Path(tmp)
        if case.light:
            case.prepare(folder)
            prepared = Finished(0, 0.0, 0.0)
        else:
            prepared = run_child([*me, "--phase", "prepare", "--dir", tmp], max(timeout_s, PREPARE_TIMEOUT_S),
                                 folder / "prepare.log")
        if prepared.status != 0:
            tail = (folder / "prepare.log").read_text(encoding="utf-8", errors="replace").strip().splitlines()
            how = "timed out" if prepared.status is None else f"exit status {prepared.status}"
            raise SystemExit(f"limits: preparing case {case.name} failed ({how}): {tail[-1] if tail else 'no output'}")
        done = run_child([*me, "--phase", "measure", "--dir", tmp], timeout_s, folder / "measure.log")
        if done.status is None:
            result: dict[str, Any] = {"seconds": timeout_s, "outcome": "timeout", "error": None, "max_rss_mb": None}
        elif done.status != 0 or not (folder / "result.json").is_file():  # a crash: recorded, the run goes on
            tail = (folder / "measure.log").read_text(encoding="utf-8", errors="replace").strip().splitlines()
            last = tail[-1] if tail else "no output"
            result = {"seconds": done.wall_s, "outcome": "crashed", "max_rss_mb": done.max_rss_mb,
                      "error": f"exit status {done.status}: {last}".replace(tmp, ".")}
        else:
            result = json.loads((folder / "result.json").read_text(encoding="utf-8"))
            if result["max_rss_mb"] is None:
                result["max_rss_mb"] = done.max_rss_mb
    rss = None if result["max_rss_mb"] is None else round(result["max_rss_mb"], 1)
    return {"bench": BENCH, "case": case.name, "section": case.section, "what": case.what,
            "seconds": round(result["seconds"], 6), "process_s": round(done.wall_s, 2),
            "max_rss_mb": rss, "outcome": result["outcome"], "expected": case.expected,
            "error": result["error"], "timeout_s": timeout_s, "revision": revision,
            "date": datetime.now(UTC).isoformat(timespec="seconds"), "load_average": round(os.getloadavg()[0], 2)}


def _fail(message: str) -> None:
    print(f"limits: {message}", file=sys.stderr)
    raise SystemExit(2)


def main(argv: Sequence[str] | None = None) -> None:
    """Parse the arguments, then run the chosen cases (or list them)."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--cases", default=None, help="comma-separated case names (default: all; see --list)")
    parser.add_argument("--list", action="store_true", help="name the cases and their rough cost, run nothing")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, help="seconds per case and process")
    parser.add_argument("--json", default=None, help="also append each row to this JSON-lines file")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--phase", choices=("prepare", "measure"), default="measure", help=argparse.SUPPRESS)
    parser.add_argument("--dir", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child is not None:
        child(args.child, args.phase, Path(args.dir))
        return
    if args.cases is None:
        chosen = list(CASES.values())
    else:
        names = [n.strip() for n in args.cases.split(",") if n.strip()]
        unknown = [n for n in names if n not in CASES]
        if unknown or not names:
            what = f"unknown case {unknown[0]!r}" if unknown else "names no case"
            _fail(f"--cases: {what}; use names from --list ({', '.join(CASES)})")
        chosen = [CASES[n] for n in names]
    if args.list:
        for case in chosen:
            print(f"{case.name:30} {case.cost:>14}  {case.expected:8} {case.what}")
        return
    if not (0 < args.timeout <= 24 * 3600):
        _fail(f"--timeout: must be between 0 and 86400 s, got {args.timeout:g}; give seconds per case")
    out = Path(args.json) if args.json else None
    if out is not None and not out.parent.is_dir():
        _fail(f"--json: folder {out.parent} does not exist; create it or give another file")
    if out is not None and out.exists() and not out.is_file():
        _fail(f"--json: {out} is not a file; give a JSON-lines file to append the rows to")
    revision = git_revision(ROOT)
    crashed = []
    for case in chosen:
        row = emit(run_case(case, args.timeout, revision))  # the row as printed is the row appended
        if row["outcome"] != case.expected:
            why = f": {row['error']}" if row["error"] else ""
            print(f"limits: case {case.name} was {row['outcome']}, expected {case.expected}{why}", file=sys.stderr)
        if row["outcome"] == "crashed":
            crashed.append(case.name)
        if out is not None:
            append_rows(out, [row])
    if crashed:  # every other case ran and has its row
        print(f"limits: {len(crashed)} case(s) crashed: {', '.join(crashed)} (their rows say how)", file=sys.stderr)
        raise SystemExit(1)


if __name__ == "__main__":
    main()
