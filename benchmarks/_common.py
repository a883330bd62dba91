"""Shared helpers of the benchmark scripts: revision, medians, JSON rows."""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

from pitfleet._io import atomic_write_bytes, git_revision

ROOT = Path(__file__).resolve().parents[1]

__all__ = ["ROOT", "append_rows", "emit", "git_revision", "median_time"]


def median_time(fn: Callable[[], object], repeat: int) -> tuple[float, object]:
    """Median wall time of ``repeat`` calls, and the last call's result."""
    times, result = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def emit(row: dict) -> None:
    """Print one JSON row."""
    print(json.dumps(row), flush=True)


def append_rows(path: str | Path, rows: list[dict]) -> None:
    """Append JSON rows to a JSON-lines file, rewriting it atomically (a crash leaves the old file whole)."""
    path = Path(path)
    old = path.read_bytes() if path.exists() else b""
    if old and not old.endswith(b"\n"):
        old += b"\n"
    atomic_write_bytes(path, old + "".join(json.dumps(row) + "\n" for row in rows).encode("utf-8"))
