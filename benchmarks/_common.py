"""Shared helpers of the benchmark scripts: revision, medians, JSON rows."""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

from pitfleet._io import git_revision

ROOT = Path(__file__).resolve().parents[1]

__all__ = ["ROOT", "emit", "git_revision", "median_time"]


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
