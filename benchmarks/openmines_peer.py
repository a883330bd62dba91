"""OpenMines, the peer simulator: tonnes of its own dispatchers on its own JSON configs, one row per run.

Run it with the Python of a separate virtual environment in which openmines 0.2.0 is installed (pitfleet's
environment does not have it, and nothing of pitfleet imports this script)::

    python3 -m venv om-venv
    om-venv/bin/pip install openmines==0.2.0 "numpy==1.25.*" simpy==4.0.2
    om-venv/bin/python benchmarks/openmines_peer.py --config tests/data/openmines/ridge_quarry.json \\
        --runs 20 --repairs both --json openmines-peer.jsonl

Each mine is built as ``openmines.src.cli.run.run_dispatch_sim`` builds it (same classes, same config fields),
then ``Mine.start(total_time=sim_time)`` runs it with logging off and the tonnes are ``dumper_tons`` summed over
every dumper. OpenMines 0.2.0's ``RandomDispatcher`` draws its haul order over the load sites and its back
order over the dump sites (swapped); ``RandomFixed`` is a copy with the two draws swapped back. ``--repairs
off`` runs a copy of the config whose ``road_event_params`` set ``lambda_repair`` to 1e-9 (no road repair in
the shift). OpenMines draws from numpy's and Python's global generators (its ``Mine(seed=...)`` is unused);
this script seeds both, and the dispatcher's own generator where it has one, with ``--seed`` + the run index
before each run, so a run can be repeated.

Rows (JSON lines, appended to ``--json`` one write and flush per line, and printed to stdout; OpenMines' own
output goes to stderr): one per run (``row=run``: config, repairs, dispatcher, run, seed, tons, sim_s, wall_s,
cpu_s, error, the script's git revision, versions, date; a dispatcher that raises gives a row with ``error`` and
``tons`` null, and the other runs and dispatchers go on), then one per (config, repairs, dispatcher)
(``row=summary``: runs that finished, failed, mean, sd). The script is self-contained: it cannot import pitfleet
(``benchmarks/_common.py``), so it writes its rows itself.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import datetime
import json
import logging
import os
import platform
import random
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from importlib import metadata
from pathlib import Path
from typing import IO, Any, NoReturn

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIGS = (ROOT / "tests/data/openmines/ridge_quarry.json",
                   ROOT / "tests/data/openmines/north_pit_mine_short.json")
MAX_RUNS = 200
"""the most runs per dispatcher one call makes"""
NO_REPAIR_LAMBDA = 1e-9
"""``lambda_repair`` (per minute) of the runs without road repairs: a repair starts every ~1.9e9 minutes"""

DISPATCHERS: dict[str, tuple[str, str, str | None]] = {
    # name: (module under openmines.src.dispatch_algorithms, class, pitfleet's equivalent)
    "Naive": ("naive_dispatcher", "NaiveDispatcher", None),
    "Random": ("random_dispatcher", "RandomDispatcher", "random"),
    "RandomFixed": ("random_dispatcher", "RandomDispatcher", "random"),
    "Nearest": ("nearest_dispatcher", "NearestDispatcher", "greedy"),
    "FixedGroup": ("fixed_group_dispatcher", "FixedGroupDispatcher", "fixed"),
    "SPTF": ("sptf_dispatcher", "SPTFDispatcher", "sptf"),
    "SQ": ("sq_dispatcher", "SQDispatcher", "shortest_queue"),
    "ShortestTrip": ("shortest_trip_dispatcher", "ShortestTripDispatcher", None),
}
"""the dispatchers of docs/results/openmines.md, in its order"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        fail(message)


def fail(message: str) -> NoReturn:
    """Exit with status 2 and one line on stderr."""
    print(f"openmines_peer.py: {message}", file=sys.stderr)
    raise SystemExit(2)


def _runs(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if not 1 <= n <= MAX_RUNS:
        raise argparse.ArgumentTypeError(f"{text!r}: give a whole number from 1 to {MAX_RUNS}")
    return n


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line, checked: one line and status 2 on bad input."""
    parser = _Parser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", action="append", type=Path, metavar="FILE",
                        help="an OpenMines JSON config (repeatable; default: the two of tests/data/openmines/)")
    parser.add_argument("--runs", type=_runs, default=20, help=f"runs per dispatcher, 1-{MAX_RUNS} (default 20)")
    parser.add_argument("--dispatchers", default=",".join(DISPATCHERS),
                        help=f"comma-separated, of {','.join(DISPATCHERS)} (default: all)")
    parser.add_argument("--repairs", choices=("on", "off", "both"), default="both",
                        help="road repairs as configured (on), none (off), or both (default)")
    parser.add_argument("--seed", type=int, default=0, help="run i is seeded with SEED + i (default 0)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="append the rows to this JSON-lines file")
    args = parser.parse_args(argv)
    names = [n.strip() for n in args.dispatchers.split(",")]
    unknown = [n for n in names if n not in DISPATCHERS]
    if unknown or not all(names):
        fail(f"--dispatchers: {unknown[0] if unknown else 'an empty item'!r} is not one of "
             f"{','.join(DISPATCHERS)}; separate names by single commas")
    args.dispatchers = list(dict.fromkeys(names))
    args.config = args.config or list(DEFAULT_CONFIGS)
    args.configs = [(path, load_config(path)) for path in args.config]
    if args.json is not None and args.json.is_dir():
        fail(f"--json: {args.json} is a folder; give a file to append the rows to")
    return args


def load_config(path: Path) -> dict[str, Any]:
    """An OpenMines config, with the fields this script reads checked (one line and status 2 if not)."""
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        fail(f"--config: cannot read {path} ({err.strerror}); give an OpenMines JSON config")
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        fail(f"--config: {path} is not JSON ({err}); give an OpenMines JSON config")
    for key in ("mine", "charging_site", "load_sites", "dump_sites", "road", "sim_time"):
        if not isinstance(config, dict) or key not in config:
            fail(f"--config: {path} has no field {key!r}; give an OpenMines JSON config")
    if not isinstance(config["sim_time"], (int, float)) or config["sim_time"] <= 0:
        fail(f"--config: sim_time of {path} is {config['sim_time']!r}; it must be a positive number of minutes")
    return config


def without_repairs(config: dict[str, Any]) -> dict[str, Any]:
    """A copy of ``config`` whose roads are (practically) never repaired."""
    out = copy.deepcopy(config)
    params = dict(out["road"].get("road_event_params") or {})
    params["lambda_repair"] = NO_REPAIR_LAMBDA
    out["road"]["road_event_params"] = params
    return out


def make_dispatcher(name: str, seed: int) -> Any:
    """A fresh OpenMines dispatcher; ``RandomFixed`` draws the haul order over the dump sites, the back order
    over the load sites (OpenMines 0.2.0 swaps them)."""
    import importlib

    import numpy as np

    module, cls_name, _ = DISPATCHERS[name]
    cls = getattr(importlib.import_module(f"openmines.src.dispatch_algorithms.{module}"), cls_name)
    if name == "RandomFixed":
        base = cls

        class RandomFixed(base):  # type: ignore[misc, valid-type]
            def give_haul_order(self, truck: Any, mine: Any) -> int:
                sites = [s for s in mine.dump_sites if s.parking_lot is not None]
                return int(self.np_random.randint(0, len(sites)))

            def give_back_order(self, truck: Any, mine: Any) -> int:
                sites = [s for s in mine.load_sites if s.parking_lot is not None]
                return int(self.np_random.randint(0, len(sites)))

        cls = RandomFixed
    dispatcher = cls()
    if hasattr(dispatcher, "np_random"):
        dispatcher.np_random = np.random.RandomState(seed)
    return dispatcher


def build_mine(config: dict[str, Any], dispatcher: Any, log_path: Path) -> Any:
    """The mine of ``config`` as ``openmines.src.cli.run.run_dispatch_sim`` builds it."""
    import numpy as np
    from openmines.src.charging_site import ChargingSite
    from openmines.src.dump_site import Dumper, DumpSite
    from openmines.src.load_site import LoadSite, Shovel
    from openmines.src.mine import Mine
    from openmines.src.road import Road
    from openmines.src.truck import Truck

    mine = Mine(config["mine"]["name"], log_path=log_path)
    mine.add_dispatcher(dispatcher)
    charging_site = ChargingSite(config["charging_site"]["name"], position=config["charging_site"]["position"])
    for truck_config in config["charging_site"]["trucks"]:
        for i in range(truck_config["count"]):
            charging_site.add_truck(Truck(name=f"{truck_config['type']}{i + 1}",
                                          truck_capacity=truck_config["capacity"],
                                          truck_speed=truck_config["speed"]))
    for site_config in config["load_sites"]:
        load_site = LoadSite(name=site_config["name"], position=site_config["position"])
        for shovel in site_config["shovels"]:
            load_site.add_shovel(Shovel(name=shovel["name"], shovel_tons=shovel["tons"],
                                        shovel_cycle_time=shovel["cycle_time"],
                                        position_offset=shovel["position_offset"]))
        load_site.add_parkinglot(position_offset=site_config["parkinglot"]["position_offset"],
                                 name=site_config["parkinglot"]["name"])
        mine.add_load_site(load_site)
    for site_config in config["dump_sites"]:
        dump_site = DumpSite(site_config["name"], position=site_config["position"])
        for dumper in site_config["dumpers"]:
            for i in range(dumper["count"]):
                dump_site.add_dumper(Dumper(name=f"{site_config['name']}-点位{i}",
                                            dumper_cycle_time=dumper["cycle_time"],
                                            position_offset=dumper["position_offset"]))
        dump_site.add_parkinglot(position_offset=site_config["parkinglot"]["position_offset"],
                                 name=site_config["parkinglot"]["name"])
        mine.add_dump_site(dump_site)
    road_config = config["road"]
    mine.add_road(Road(l2d_road_matrix=np.array(road_config["l2d_road_matrix"]),
                       d2l_road_matrix=np.array(road_config["d2l_road_matrix"]),
                       charging_to_load_road_matrix=road_config["charging_to_load_road_matrix"],
                       road_event_params=road_config.get("road_event_params", {})))
    mine.add_charging_site(charging_site)
    return mine


def run_once(config: dict[str, Any], name: str, seed: int, log_path: Path) -> tuple[float | None, float,
                                                                                     str | None]:
    """One OpenMines shift: tonnes over every dumper (None if the run raised), the simulated seconds it reached,
    and the error it raised (``Type: message``) or None."""
    import numpy as np

    np.random.seed(seed)  # noqa: NPY002 - OpenMines draws from the global generators; seeding them is how to repeat
    random.seed(seed)
    mine = build_mine(config, make_dispatcher(name, seed), log_path)
    here = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="openmines-run-") as scratch:
        os.chdir(scratch)  # OpenMines writes a results/*.json of every run into the working folder: not the user's
        try:
            with contextlib.redirect_stdout(sys.stderr):  # and prints a summary of it: stdout holds the rows only
                mine.start(total_time=config["sim_time"])
        except Exception as err:  # a dispatcher's bug is a row, not the end of the script
            return None, round(float(mine.env.now) * 60.0, 1), f"{type(err).__name__}: {err}"
        finally:
            os.chdir(here)
    tons = sum(d.dumper_tons for site in mine.dump_sites for d in site.dumper_list)
    return float(tons), round(float(mine.env.now) * 60.0, 1), None


def script_revision() -> str | None:
    """The short git revision of the checkout holding this script (None outside a git checkout)."""
    try:
        done = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() or None if done.returncode == 0 else None


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def summary(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The summary row of one (config, repairs, dispatcher)'s run rows: runs that finished, mean and sd."""
    tons = [r["tons"] for r in rows if r["error"] is None]
    errors = [r["error"] for r in rows if r["error"] is not None]
    first = rows[0]
    keep = ("bench", "config", "mine", "repairs", "dispatcher", "openmines_class", "pitfleet",
            "revision", "openmines", "numpy", "simpy", "python", "date")
    return {**{k: first[k] for k in keep}, "row": "summary", "runs": len(tons), "failed": len(errors),
            "mean": round(statistics.fmean(tons), 1) if tons else None,
            "sd": round(statistics.stdev(tons), 1) if len(tons) > 1 else None,
            "min": min(tons) if tons else None, "max": max(tons) if tons else None,
            "error": errors[0] if errors else None,
            "wall_s": round(sum(r["wall_s"] for r in rows), 2), "cpu_s": round(sum(r["cpu_s"] for r in rows), 2)}


def main(argv: Sequence[str] | None = None, clock: Callable[[], float] = time.perf_counter) -> None:
    """Run every (config, repairs, dispatcher) ``--runs`` times and write the rows."""
    args = parse_args(argv)
    try:
        import openmines  # noqa: F401
    except ImportError:
        fail("openmines is not importable by this Python; run the script with the Python of a venv holding "
             "openmines==0.2.0 (see its docstring)")
    logging.disable(logging.CRITICAL)  # OpenMines logs every event to console and file; off, as the page says
    versions = {"revision": script_revision(), "openmines": _version("openmines"), "numpy": _version("numpy"),
                "simpy": _version("simpy"), "python": platform.python_version()}
    date = datetime.date.today().isoformat()
    repairs = ["on", "off"] if args.repairs == "both" else [args.repairs]
    out: IO[str] | None = None
    try:
        if args.json is not None:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            out = args.json.open("a", encoding="utf-8")
    except OSError as err:
        fail(f"--json: cannot open {args.json} ({err.strerror}); give a writable file")

    def write(row: dict[str, Any]) -> None:
        line = json.dumps(row, ensure_ascii=False)
        print(line, flush=True)
        if out is not None:
            out.write(line + "\n")  # one write per row, flushed: a killed run leaves whole lines only
            out.flush()

    with tempfile.TemporaryDirectory(prefix="openmines-logs-") as logs:
        for path, base in args.configs:
            for repair in repairs:
                config = base if repair == "on" else without_repairs(base)
                for name in args.dispatchers:
                    _, cls_name, equivalent = DISPATCHERS[name]
                    rows = []
                    for run in range(args.runs):
                        seed = args.seed + run
                        start, cpu = clock(), time.process_time()
                        tons, sim_s, error = run_once(config, name, seed, Path(logs))
                        row = {"bench": "openmines", "row": "run", "config": path.stem,
                               "mine": config["mine"]["name"], "repairs": repair, "dispatcher": name,
                               "openmines_class": cls_name, "pitfleet": equivalent, "run": run, "seed": seed,
                               "tons": None if tons is None else round(tons, 1),
                               "sim_s": sim_s,
                               "wall_s": round(clock() - start, 3), "cpu_s": round(time.process_time() - cpu, 3),
                               "error": error, **versions, "date": date}
                        rows.append(row)
                        write(row)
                    write(summary(rows))
    if out is not None:
        out.close()


if __name__ == "__main__":
    main()
