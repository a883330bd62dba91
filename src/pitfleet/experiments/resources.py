"""CPU share and peak memory of this process while a block of work runs, sampled by a background thread."""

from __future__ import annotations

import threading
from types import TracebackType

import psutil


class ResourceSampler:
    """Samples this process's CPU percent and resident memory every ``interval_s`` while the ``with`` block runs.

    Attributes:
        samples: the CPU percent samples (100 = one core busy).
        peak_rss: the largest resident set size seen, in bytes (the start's included).
    """

    def __init__(self, interval_s: float = 0.2) -> None:
        self.interval_s = interval_s
        self.process = psutil.Process()
        self.samples: list[float] = []
        self.peak_rss = self.process.memory_info().rss
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        self.process.cpu_percent(None)
        while not self._done.wait(self.interval_s):
            self.samples.append(self.process.cpu_percent(None))
            self.peak_rss = max(self.peak_rss, self.process.memory_info().rss)

    def __enter__(self) -> ResourceSampler:
        self._thread.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._done.set()
        self._thread.join()
