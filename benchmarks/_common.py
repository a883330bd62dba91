"""Shared helpers of the benchmark scripts: revision, medians, JSON rows."""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

from pitfleet._io import atomic_write_bytes, git_revision

ROOT = Path(__file__).resolve().parents[1]

__all__ = ["ROOT", "SINK", "RowSink", "add_json_option", "append_rows", "emit", "git_revision", "median_time",
           "rows_file", "use_json"]


def median_time(fn: Callable[[], object], repeat: int) -> tuple[float, object]:
    """Median wall time of ``repeat`` calls, and the last call's result."""
    times, result = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


class RowSink:
    """Where :func:`emit` appends its rows besides stdout: a JSON-lines file, or nowhere.

    One instance, :data:`SINK`, set by :func:`add_json_option`'s parse step; not random state, only a path.
    """

    def __init__(self) -> None:
        self.path: Path | None = None


SINK = RowSink()


def add_json_option(parser: argparse.ArgumentParser) -> None:
    """Give a script's parser ``--json FILE``: every row :func:`emit` prints is also appended to FILE.

    Call it before ``parser.parse_args()``; then call :func:`use_json` with the parsed value.

    Args:
        parser: the script's argument parser.
    """
    parser.add_argument("--json", metavar="FILE", default=None,
                        help="also append every row to FILE (JSON lines, written atomically)")


def use_json(parser: argparse.ArgumentParser, value: str | None) -> None:
    """Set the rows file of ``--json`` (none: stdout only); a bad path is a usage error (exit status 2).

    Args:
        parser: the script's parser (for its error line).
        value: the parsed ``--json`` value.
    """
    SINK.path = None if value is None else rows_file(parser, "--json", value)


def rows_file(parser: argparse.ArgumentParser, option: str, value: str) -> Path:
    """The path of a rows file a script appends to, checked: not a folder, in an existing folder, and a regular
    file if it exists (an atomic write would replace a device, a pipe would hang); else a usage error.

    Args:
        parser: the script's parser (for its error line).
        option: the flag named in the error (``--json``).
        value: the flag's value.

    Returns:
        The path.
    """
    path = Path(value)
    if path.is_dir() or value.endswith(("/", os.sep)):
        parser.error(f"{option}: {value} is a folder; give a rows file, e.g. {option} rows.jsonl")
    if not path.parent.is_dir():
        parser.error(f"{option}: the folder of {value} does not exist; create it or give another file")
    if path.exists() and not path.is_file():
        parser.error(f"{option}: {value} is not a regular file (a device or a pipe would be replaced or hang); "
                     "give a rows file")
    return path


def emit(row: dict) -> dict:
    """Print one JSON row, with its ``date`` (UTC) and the 1-minute ``load_avg_1m`` added where it lacks them.

    With ``--json FILE`` (see :func:`use_json`) the row is also appended to FILE.

    Returns:
        The row as printed (a script that writes its own rows file appends this one, so both say the same).
    """
    row = dict(row)
    row.setdefault("date", dt.datetime.now(dt.UTC).date().isoformat())
    row.setdefault("load_avg_1m", round(os.getloadavg()[0], 2))
    print(json.dumps(row), flush=True)
    if SINK.path is not None:
        append_rows(SINK.path, [row])
    return row


def append_rows(path: str | Path, rows: list[dict]) -> None:
    """Append JSON rows to a JSON-lines file, rewriting it atomically (a crash leaves the old file whole)."""
    path = Path(path)
    old = path.read_bytes() if path.exists() else b""
    if old and not old.endswith(b"\n"):
        old += b"\n"
    atomic_write_bytes(path, old + "".join(json.dumps(row) + "\n" for row in rows).encode("utf-8"))
