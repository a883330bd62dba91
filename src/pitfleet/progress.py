"""The progress every long command shows on stderr: a rich bar on a terminal, plain lines otherwise.

On a terminal, :func:`progress_bar` gives a rich bar (label, bar, count, elapsed, ETA). When stderr is not a
terminal (a log file, CI, a pipe) a bar would print nothing until the end, so it gives a :class:`PlainProgress`
instead: one line such as ``evaluate: 120/1080 shifts, 1m05s elapsed, ETA 8m40s`` every ``interval_s``
seconds (default 10; the environment variable ``PITFLEET_PROGRESS_INTERVAL_S`` sets it) and one at the end.
Both answer the same calls: ``with``, ``add_task``, ``update``, ``start`` and ``stop``.

By default the ETA extrapolates the count (the units done so far, at their rate). A task whose units differ in
cost passes its own: a field ``eta`` (to ``add_task`` or ``update``), a function of no arguments that returns the
seconds left (or None while unknown), read each time the ETA is shown (``pitfleet reproduce`` passes
:meth:`pitfleet.experiments.eta.CostEta.remaining_s`).
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import IO, Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from pitfleet.errors import ConfigError

INTERVAL_ENV = "PITFLEET_PROGRESS_INTERVAL_S"
"""environment variable: seconds between two plain progress lines"""
DEFAULT_INTERVAL_S = 10.0
"""seconds between two plain progress lines unless told otherwise"""
MIN_INTERVAL_S = 0.05
"""the shortest interval accepted (tests use it; shorter would flood a log)"""
MAX_INTERVAL_S = 3600.0
"""the longest interval accepted (an hour; longer is the silence this output exists to avoid)"""


def progress_interval(interval_s: float | None = None) -> float:
    """Seconds between two plain progress lines: ``interval_s``, else ``PITFLEET_PROGRESS_INTERVAL_S``, else 10.

    Raises:
        ConfigError: if the value is not a number of seconds in ``MIN_INTERVAL_S..MAX_INTERVAL_S``.
    """
    source = "interval_s"
    value: Any = interval_s
    shown = repr(value)
    if value is None:
        text = os.environ.get(INTERVAL_ENV, "").strip()
        if not text:
            return DEFAULT_INTERVAL_S
        source, shown = INTERVAL_ENV, text
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(f"{INTERVAL_ENV}: {text!r} is not a number of seconds; set it to e.g. 10, or unset "
                              "it") from None
    if not (isinstance(value, int | float) and math.isfinite(value) and MIN_INTERVAL_S <= value <= MAX_INTERVAL_S):
        raise ConfigError(f"{source}: progress interval must be {MIN_INTERVAL_S:g}..{MAX_INTERVAL_S:g} seconds, got "
                          f"{shown}; set it in that range, or unset {INTERVAL_ENV} for the default "
                          f"{DEFAULT_INTERVAL_S:g} s")
    return float(value)


def duration(seconds: float) -> str:
    """A duration as ``42s``, ``1m05s`` or ``2h03m09s``."""
    s = max(0, round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m{s % 60:02d}s"


@dataclass
class _Task:
    name: str
    total: float | None
    completed: float
    started: float
    initial: float
    detail: str = ""
    eta: Callable[[], float | None] | None = None


class PlainProgress:
    """Progress as plain lines on a stream, at a steady interval and once at the end (see the module docstring).

    Args:
        label: what is counted, e.g. ``shifts``.
        stream: where the lines go (default: ``sys.stderr`` when the object is made).
        interval_s: seconds between two lines.
    """

    def __init__(self, label: str, stream: IO[str] | None = None, interval_s: float = DEFAULT_INTERVAL_S) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.interval_s = interval_s
        self._tasks: dict[TaskID, _Task] = {}
        self._lock = threading.Lock()
        self._stopped = threading.Event()
        self._thread: threading.Thread | None = None

    def add_task(self, description: str, start: bool = True, total: float | None = 100.0, completed: float = 0,
                 visible: bool = True, **fields: Any) -> TaskID:
        """Count a new task; its description names it in every line.

        A field ``elapsed_s`` (seconds) is time the task already ran before, e.g. a resumed training run's
        carried-over wall clock: the elapsed time counts from it and the ETA uses the whole run's rate. A field
        ``eta`` (a function giving the seconds left, or None) replaces the ETA of the count (module docstring).
        """
        before = float(fields.get("elapsed_s") or 0.0)
        with self._lock:
            task_id = TaskID(len(self._tasks))
            self._tasks[task_id] = _Task(description, total, completed, time.monotonic() - before,
                                         0 if before > 0 else completed, eta=fields.get("eta"))
        return task_id

    def update(self, task_id: TaskID, *, total: float | None = None, completed: float | None = None,
               advance: float | None = None, description: str | None = None, visible: bool | None = None,
               refresh: bool = False, **fields: Any) -> None:
        """Move a task on; a new description is shown after the count, e.g. the training loss."""
        with self._lock:
            task = self._tasks[task_id]
            if total is not None:
                task.total = total
            if completed is not None:
                task.completed = completed
            if advance is not None:
                task.completed += advance
            if description is not None:
                task.detail = "" if description == task.name else description
            if "eta" in fields:
                task.eta = fields["eta"]

    def start(self) -> None:
        """Start printing a line every ``interval_s`` seconds (a daemon thread)."""
        if self._thread is not None:
            return
        self._stopped.clear()
        self._thread = threading.Thread(target=self._run, name="pitfleet-progress", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the interval lines and print the last one of each task."""
        if self._thread is None:
            return
        self._stopped.set()
        self._thread.join()
        self._thread = None
        self._emit()

    def __enter__(self) -> PlainProgress:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    def line(self, task_id: TaskID, now: float | None = None) -> str:
        """The progress line of a task, e.g. ``evaluate: 120/1080 shifts, 1m05s elapsed, ETA 8m40s``."""
        with self._lock:
            task = self._tasks[task_id]
            now = time.monotonic() if now is None else now
            elapsed = now - task.started
            done = task.completed
            count = f"{done:g}" if task.total is None else f"{done:g}/{task.total:g}"
            text = f"{task.name}: {count} {self.label}, {duration(elapsed)} elapsed"
            if task.total is not None:
                rate = (done - task.initial) / elapsed if elapsed > 0 else 0.0
                own = task.eta() if task.eta is not None and done < task.total else None
                if done >= task.total:
                    text += ", ETA 0s"
                elif task.eta is not None:
                    text += f", ETA {duration(own)}" if own is not None else ", ETA -"
                elif rate > 0:
                    text += f", ETA {duration((task.total - done) / rate)}"
                else:
                    text += ", ETA -"
            if task.detail:
                text += f" ({task.detail})"
        return text

    def _emit(self) -> None:
        lines = [self.line(task_id) for task_id in list(self._tasks)]
        if not lines:
            return
        try:
            self.stream.write("".join(f"{line}\n" for line in lines))
            self.stream.flush()
        except (OSError, ValueError):  # a closed or broken stream: progress is not worth failing for
            pass

    def _run(self) -> None:
        while not self._stopped.wait(self.interval_s):
            self._emit()


class EtaColumn(TimeRemainingColumn):
    """Rich's time-remaining column, which shows a task's own ``eta`` field when it has one (module docstring)."""

    def render(self, task: Any) -> Text:
        """The task's ETA as ``H:MM:SS``: its ``eta`` field's seconds, else rich's extrapolation of the count."""
        eta = task.fields.get("eta")
        if eta is None or task.finished:
            return super().render(task)
        left = eta()
        if left is None:
            return Text("-:--:--", style="progress.remaining")
        s = max(0, round(left))
        return Text(f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}", style="progress.remaining")


def _is_terminal(stream: IO[str]) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def progress_bar(label: str, transient: bool = False, *, interval_s: float | None = None,
                 stream: IO[str] | None = None) -> Progress | PlainProgress:
    """Progress on stderr: a rich bar with the task's description after the count on a terminal, plain lines
    otherwise.

    Args:
        label: what is counted (``shifts``, ``steps``).
        transient: remove the rich bar when it stops (plain lines always stay).
        interval_s: seconds between plain lines (default: ``PITFLEET_PROGRESS_INTERVAL_S``, else 10).
        stream: where the progress goes (default ``sys.stderr``).

    Returns:
        A rich ``Progress`` or a :class:`PlainProgress`; both take ``with``, ``add_task``, ``update``,
        ``start`` and ``stop``.

    Raises:
        ConfigError: if the interval is outside ``MIN_INTERVAL_S..MAX_INTERVAL_S`` or not a number.
    """
    target = stream if stream is not None else sys.stderr
    if _is_terminal(target):
        console = Console(stderr=True) if stream is None else Console(file=stream)
        return Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TextColumn("{task.description}"),
                        TimeElapsedColumn(), TextColumn("ETA"), EtaColumn(), console=console,
                        transient=transient)
    return PlainProgress(label, target, progress_interval(interval_s))
