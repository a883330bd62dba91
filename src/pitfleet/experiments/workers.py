"""Worker processes that die with their parent and hold none of its locks.

A plain :class:`~concurrent.futures.ProcessPoolExecutor` leaves its workers orphaned, asleep forever, when the
parent is killed (``kill -9``, or SIGTERM, whose default action gives Python no chance to stop them); a forked
worker also inherits the parent's descriptors, so it would keep an output's ``flock`` alive after the parent died.
Here each worker, as it starts:

- closes its copies of the descriptors of the files the parent names (an output's lock file, its rows), which
  leaves the parent's lock in place (a ``flock`` belongs to the open file, and the parent keeps its descriptor);
- asks the kernel for SIGKILL when its parent dies (Linux ``prctl(PR_SET_PDEATHSIG)``) and, as a fallback
  elsewhere, watches its parent's pid from a thread, exiting within :data:`PARENT_POLL_S` of its death;
- ignores SIGINT, so a Ctrl-C in a terminal (sent to the whole process group) reaches the parent only, which then
  stops the workers itself.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")

PARENT_POLL_S = 0.2
"""how often a worker checks that its parent is alive (the fallback to the kernel's parent-death signal)"""
INTERRUPT_POLL_S = 0.5
"""how often the parent's wait for results wakes to see whether a Ctrl-C's exception was lost"""
_PR_SET_PDEATHSIG = 1


def _file_ids(paths: Iterable[str | os.PathLike[str]]) -> tuple[tuple[int, int], ...]:
    ids = []
    for path in paths:
        with contextlib.suppress(OSError):
            st = os.stat(path)
            ids.append((st.st_dev, st.st_ino))
    return tuple(ids)


def _open_fds() -> list[int]:
    for folder in ("/proc/self/fd", "/dev/fd"):
        with contextlib.suppress(OSError):
            return [int(name) for name in os.listdir(folder) if name.isdigit()]
    return list(range(3, 1024))


def close_inherited(file_ids: Iterable[tuple[int, int]]) -> int:
    """Close this process's descriptors of the files with these (device, inode) ids; how many were closed."""
    wanted = set(file_ids)
    closed = 0
    if not wanted:
        return closed
    for fd in _open_fds():
        try:
            st = os.fstat(fd)
        except OSError:
            continue
        if (st.st_dev, st.st_ino) in wanted:
            with contextlib.suppress(OSError):
                os.close(fd)
                closed += 1
    return closed


def die_with_parent(parent: int) -> None:
    """Exit this process as soon as process ``parent`` (its parent) dies; at once if it already has."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent:  # it died before the request above took effect
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="pitfleet-parent-watch", daemon=True).start()


def _worker_start(parent: int, file_ids: tuple[tuple[int, int], ...]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    close_inherited(file_ids)
    die_with_parent(parent)


def _context() -> Any:
    # fork on Linux: workers are direct children (the parent-death signal names the right process) that start
    # without re-importing anything; close_inherited drops what they must not hold.
    return multiprocessing.get_context("fork") if sys.platform.startswith("linux") else None


def stop_workers(pool: ProcessPoolExecutor) -> None:
    """Stop a pool's workers now, running work included, and wait (briefly) for them to exit."""
    # ProcessPoolExecutor gains terminate_workers() in Python 3.14; before, its processes are reachable only here.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        with contextlib.suppress(OSError, ValueError):
            process.terminate()
    deadline = time.monotonic() + 2.0
    for process in processes:
        with contextlib.suppress(OSError, ValueError, AssertionError):
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():
                process.kill()
                process.join(1.0)


def run_in_processes(fn: Callable[[T], R], items: Sequence[T], workers: int,
                     finished: Callable[[T, R], None], *, release: Iterable[str | os.PathLike[str] | Path] = (),
                     window: int | None = None) -> None:
    """Call ``fn(item)`` for every item in ``workers`` processes; ``finished(item, result)`` here as each is done.

    Results are handed over in the order they complete. Items are submitted in order, at most ``window`` at a
    time (default 4 per worker), so a worker keeps running the items of one mine while it lasts.

    Args:
        fn: a picklable function (module-level).
        items: its arguments.
        workers: processes.
        finished: called in this process with each item and its result.
        release: files whose descriptors the workers close as they start (this process's locks and outputs).
        window: the most items submitted and not yet finished.

    Raises:
        BaseException: whatever ``fn`` or ``finished`` raised, KeyboardInterrupt included; the workers are
            stopped first.
    """
    window = window or 4 * workers
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=_context(), initializer=_worker_start,
                               initargs=(os.getpid(), _file_ids(release)))
    with _interrupt_flag() as interrupted:
        try:
            _run_pool(pool, fn, items, window, finished, interrupted)
        except BaseException:
            stop_workers(pool)
            raise
    pool.shutdown(wait=True)


@contextlib.contextmanager
def _interrupt_flag() -> Any:
    """A flag that SIGINT sets (as well as raising KeyboardInterrupt, as Python's own handler does), so a
    Ctrl-C whose exception is lost in a library's cleanup still stops the loop at its next wake-up. Only in
    the main thread, where Python runs signal handlers; elsewhere a flag that is never set."""
    flag = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum: int, frame: Any) -> None:
        flag.set()
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


def _run_pool(pool: ProcessPoolExecutor, fn: Callable[[T], R], items: Sequence[T], window: int,
              finished: Callable[[T, R], None], interrupted: threading.Event) -> None:
    """``run_in_processes``'s loop: submit in order within ``window``, hand results over as they complete."""
    queue = iter(items)
    running: dict[Future[R], T] = {}
    for item in queue:
        running[pool.submit(fn, item)] = item
        if len(running) >= window:
            break
    while running:
        done, _ = wait(running, timeout=INTERRUPT_POLL_S, return_when=FIRST_COMPLETED)
        if interrupted.is_set():
            raise KeyboardInterrupt
        for future in done:
            item = running.pop(future)
            finished(item, future.result())
            for nxt in queue:  # one more, if any is left
                running[pool.submit(fn, nxt)] = nxt
                break
