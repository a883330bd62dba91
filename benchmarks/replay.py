"""Shift replay: an 8-hour shift of moderate-1 at 10 trucks written as an animated GIF (``simulate --replay``).

Prints one JSON object per line. Rows ``replay``: each run is a fresh process (so its peak memory is the whole
job's: interpreter, imports, shift, drawing and encoding) simulating the shift and writing its replay; wall_s is
the median over --repeat runs of the shift plus the replay (imports excluded), cpu_s its CPU time (less
sensitive than wall time to other work on the machine), process_s the wall time of the whole process,
peak_rss_mb the largest peak resident memory of the runs, file_mb the GIF's size. Row ``replay_vs_replot``:
milliseconds per frame of the replay's drawing (blitting the trucks over the saved map, quantising, encoding)
against re-plotting the whole figure per frame as ``--render`` does (a PNG per frame), measured back to back
in one process, and their ratio (the figure to compare across machines: timings on a shared machine are noisy;
each row ends with the machine's 1-minute load average when it was printed).

    python benchmarks/replay.py [--repeat 3] [--trucks 10,100] [--hours 8] [--frames 480] [--replot-frames 10]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, add_json_option, emit, git_revision, use_json


def child(trucks: int, hours: float, frames: int, out: Path) -> None:
    """One run: simulate and write the replay; print wall time, peak RSS and the file's size as JSON."""
    from pitfleet.dispatch import make_dispatcher
    from pitfleet.mine import preset
    from pitfleet.sim import SimConfig
    from pitfleet.sim.replay import render_replay

    mine = preset("moderate", 1).with_fleet_size(trucks)
    start, cpu = time.perf_counter(), time.process_time()
    info = render_replay(mine, make_dispatcher("greedy"), out, SimConfig(hours=hours, seed=0), frames=frames)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"wall_s": wall, "cpu_s": cpu, "peak_rss_mb": peak_mb,
                      "file_mb": info.bytes / 1e6, "frames": info.frames, "width_px": info.width_px,
                      "height_px": info.height_px}))


def replay_vs_replot(trucks: int, hours: float, frames: int) -> dict:
    """Per-frame cost of the replay's drawing and of a whole re-plot per frame, back to back in one process."""
    import matplotlib.pyplot as plt
    import numpy as np

    from pitfleet.dispatch import make_dispatcher
    from pitfleet.mine import preset
    from pitfleet.mine.render import mine_figure
    from pitfleet.sim import STATE_NAMES, SimConfig, simulate
    from pitfleet.sim.render import STATE_COLOURS
    from pitfleet.sim.replay import ReplayPainter, _encode_gif, replay_interval_s

    mine = preset("moderate", 1).with_fleet_size(trucks)
    engines: list = []
    simulate(mine, make_dispatcher("greedy"), SimConfig(hours=hours, seed=0,
                                                        trace_interval_s=replay_interval_s(hours, 480)),
             engine_out=engines)
    engine = engines[0]
    times = np.asarray(engine.trace_times)
    rows = np.stack(engine.trace_rows)
    picks = np.linspace(0, len(times) - 1, frames).round().astype(int)
    painter = ReplayPainter(mine, mine.name, engine.end_s, list(STATE_NAMES))
    start = time.perf_counter()
    _encode_gif(painter, times[picks], rows[picks], 12, 10**9)
    blit_ms = (time.perf_counter() - start) * 1000 / frames
    painter.close()
    start = time.perf_counter()
    for k in picks:
        trucks_now = [(float(r), float(c), STATE_NAMES[s]) for r, c, s in rows[k]]
        fig = mine_figure(mine, title=mine.name, trucks=trucks_now, truck_colours=STATE_COLOURS)
        fig.savefig(io.BytesIO(), format="png")
        plt.close(fig)
    replot_ms = (time.perf_counter() - start) * 1000 / frames
    return {"blit_ms_per_frame": round(blit_ms, 2), "replot_ms_per_frame": round(replot_ms, 1),
            "replot_over_blit": round(replot_ms / blit_ms, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--trucks", default="10,100", help="fleet sizes, comma separated")
    parser.add_argument("--hours", type=float, default=8.0)
    parser.add_argument("--frames", type=int, default=480)
    parser.add_argument("--replot-frames", type=int, default=10, help="frames of the re-plot comparison (0: skip)")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    add_json_option(parser)
    args = parser.parse_args()
    use_json(parser, args.json)
    if args.child:
        child(int(args.trucks), args.hours, args.frames, Path(args.child))
        return
    revision = git_revision()
    for trucks in (int(t) for t in args.trucks.split(",")):
        runs, process = [], []
        with tempfile.TemporaryDirectory() as folder:
            for _ in range(args.repeat):
                command = [sys.executable, str(Path(__file__).resolve()), "--child", str(Path(folder) / "r.gif"),
                           "--trucks", str(trucks), "--hours", str(args.hours), "--frames", str(args.frames)]
                start = time.perf_counter()
                done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, check=True)
                process.append(time.perf_counter() - start)
                runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
        emit({"bench": "replay", "revision": revision, "mine": "moderate-1", "policy": "greedy", "trucks": trucks,
              "hours": args.hours, "frames": runs[0]["frames"],
              "size_px": f"{runs[0]['width_px']}x{runs[0]['height_px']}",
              "wall_s": round(statistics.median(r["wall_s"] for r in runs), 2),
              "cpu_s": round(statistics.median(r["cpu_s"] for r in runs), 2),
              "process_s": round(statistics.median(process), 2),
              "peak_rss_mb": round(max(r["peak_rss_mb"] for r in runs)),
              "file_mb": round(runs[0]["file_mb"], 3), "repeat": args.repeat,
              "load_avg_1m": round(os.getloadavg()[0], 2)})
        if args.replot_frames > 0:
            emit({"bench": "replay_vs_replot", "revision": revision, "mine": "moderate-1", "trucks": trucks,
                  "frames": args.replot_frames, **replay_vs_replot(trucks, args.hours, args.replot_frames),
                  "load_avg_1m": round(os.getloadavg()[0], 2)})


if __name__ == "__main__":
    main()
