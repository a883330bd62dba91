"""Trucks drawn by state on the mine's PNG and ASCII views, and the compact trace of a shift."""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from pitfleet._io import atomic_write_bytes
from pitfleet.mine.render import ascii_map, render_png
from pitfleet.sim.engine import Engine
from pitfleet.sim.state import STATE_NAMES, TruckState

STATE_COLOURS = {
    "idle": "#ffffff", "travel_empty": "#7fc97f", "queue_load": "#ffff33", "spot": "#fdc086", "load": "#ff7f00",
    "travel_loaded": "#386cb0", "queue_dump": "#f0027f", "dump": "#bf5b17", "queue_fuel": "#beaed4",
    "refuel": "#666666", "broken": "#e31a1c",
}
STATE_CHARS = {
    TruckState.IDLE: "i", TruckState.TRAVEL_EMPTY: "e", TruckState.QUEUE_LOAD: "q", TruckState.SPOT: "s",
    TruckState.LOAD: "l", TruckState.TRAVEL_LOADED: "h", TruckState.QUEUE_DUMP: "q", TruckState.DUMP: "d",
    TruckState.QUEUE_FUEL: "q", TruckState.REFUEL: "f", TruckState.BROKEN: "x",
}
ASCII_LEGEND = ("trucks: e travel empty, h haul (loaded), q queue, s spot, l load, d dump, f refuel, x broken, "
                "i idle; a cell with several trucks shows the last")


def truck_points(engine: Engine) -> list[tuple[float, float, str]]:
    """(row, col, state name) of every truck now."""
    out = []
    for truck in engine.trucks:
        r, c = engine.position(truck)
        out.append((float(r), float(c), STATE_NAMES[truck.state]))
    return out


def render_shift_png(engine: Engine, path: str | os.PathLike[str], title: str | None = None) -> Path:
    """PNG of the mine with every truck drawn by state, at the engine's current time (the end of a shift)."""
    hours = engine.now / 3600.0
    return render_png(engine.mine, path, title=title or f"{engine.mine.name} at {hours:.2f} h",
                      trucks=truck_points(engine), truck_colours=STATE_COLOURS)


def shift_ascii(engine: Engine) -> str:
    """ASCII map with every truck on the road drawn as a letter for its state, and a line per busy site.

    Site cells keep their symbol; the trucks at each site are counted by state below the map.
    """
    site_cells = {site.cell: site.symbol for site in engine.mine.sites}
    markers: dict[tuple[int, int], str] = {}
    at_sites: dict[str, dict[str, int]] = {}
    for truck in engine.trucks:
        cell = engine.position(truck)
        if cell in site_cells:
            counts = at_sites.setdefault(site_cells[cell], {})
            counts[STATE_NAMES[truck.state]] = counts.get(STATE_NAMES[truck.state], 0) + 1
        else:
            markers[cell] = STATE_CHARS[truck.state]
    lines = [ascii_map(engine.mine, markers)]
    for symbol, counts in at_sites.items():
        detail = ", ".join(f"{n} {state}" for state, n in sorted(counts.items()))
        lines.append(f"at {symbol}: {sum(counts.values())} truck(s) ({detail})")
    return "\n".join(lines)


def save_trace(engine: Engine, path: str | os.PathLike[str]) -> Path:
    """Write the recorded trace as a compressed .npz (written atomically).

    Arrays: ``time_s`` (samples,), ``cells`` (samples, trucks, 2) int16 row/col, ``states`` (samples, trucks)
    int8 TruckState values, and ``state_names``.
    """
    if not engine.trace_rows:
        raise ValueError("no trace was recorded; run with trace_interval_s > 0")
    rows = np.stack(engine.trace_rows)  # (samples, trucks, 3)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, time_s=np.array(engine.trace_times), cells=rows[:, :, :2],
                        states=rows[:, :, 2].astype(np.int8), state_names=np.array(STATE_NAMES))
    atomic_write_bytes(path, buffer.getvalue())
    return path
