"""The time-weighted ETA of ``pitfleet reproduce``: cells of unequal cost, measured as they finish.

A suite's cells differ in cost by orders of magnitude (a training run of minutes against a dispatcher's shift of
a fraction of a second), so "cells done of cells total" says little about the time left. :class:`CostEta` counts
estimated seconds instead: every cell carries its estimate (:attr:`~pitfleet.experiments.suites.Cell.est_s`),
and the cells that finished give the measured **rate**, the seconds they really took per estimated second (1 until
one has finished), so a machine slower or faster than the one the estimates were fitted on gets the right ETA
after a few cells. The time left is

- each cell not started: its estimate times the rate;
- each running cell: its estimate times the rate, less the time it has run (never below 0);

spread over the workers, and never less than the longest single cell left (one cell runs on one worker).

The clock is a parameter, so tests feed a fake one; nothing here sleeps or reads the wall clock on its own. The
methods hold a lock: a progress bar's own thread reads :meth:`CostEta.remaining_s` while cells start and finish.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Hashable, Iterable


class CostEta:
    """The time left of a set of cells, each with an estimated cost in seconds (see the module docstring).

    Args:
        costs: each cell's key and estimated seconds (of one worker), the cells still to run (kept cells of a
            resumed run are left out).
        workers: cells that run at once (at least 1).
        clock: seconds of a monotonic clock (default :func:`time.monotonic`).

    Raises:
        ValueError: ``workers`` below 1, a negative or non-finite estimate, or a key given twice.
    """

    def __init__(self, costs: Iterable[tuple[Hashable, float]], workers: int = 1,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if workers < 1:
            raise ValueError(f"workers: must be at least 1, got {workers}")
        self.workers = workers
        self.clock = clock
        self._pending: dict[Hashable, float] = {}
        for key, est in costs:
            est = float(est)
            if not est >= 0.0 or est == float("inf"):
                raise ValueError(f"cell {key!r}: estimated cost must be a finite number >= 0, got {est!r}")
            if key in self._pending:
                raise ValueError(f"cell {key!r}: given twice")
            self._pending[key] = est
        self._running: dict[Hashable, tuple[float, float]] = {}
        """key: (estimate, clock at start)"""
        self.spent_s = 0.0
        """measured seconds of the cells that finished ok"""
        self.estimated_s = 0.0
        """estimated seconds of those cells"""
        self._lock = threading.Lock()

    def start(self, key: Hashable) -> None:
        """A cell started now (an unknown key is ignored: it adds nothing to the time left)."""
        with self._lock:
            if key in self._pending:
                self._running[key] = (self._pending.pop(key), self.clock())

    def finish(self, key: Hashable, ok: bool = True) -> None:
        """A cell finished now; an ``ok`` cell's time counts in the rate (a failed one's does not: it may have
        stopped early). A cell finished without a start (or twice) is dropped from what is left."""
        with self._lock:
            if key in self._running:
                est, began = self._running.pop(key)
                if ok and est > 0:
                    self.spent_s += max(0.0, self.clock() - began)
                    self.estimated_s += est
            else:
                self._pending.pop(key, None)

    def rate(self) -> float:
        """Measured seconds per estimated second of the cells finished ok (1.0 before any has)."""
        return self.spent_s / self.estimated_s if self.estimated_s > 0 else 1.0

    def remaining_s(self) -> float:
        """Seconds until every cell has finished, at the measured rate, over the workers (0 when none is left)."""
        with self._lock:
            rate = self.rate()
            now = self.clock()
            left = [est * rate for est in self._pending.values()]
            left += [max(0.0, est * rate - (now - began)) for est, began in self._running.values()]
        if not left:
            return 0.0
        return max(sum(left) / self.workers, max(left))

    def left(self) -> int:
        """Cells not finished (running or not started)."""
        with self._lock:
            return len(self._pending) + len(self._running)


__all__ = ["CostEta"]
