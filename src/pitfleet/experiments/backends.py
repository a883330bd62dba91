"""Where the cells of ``pitfleet reproduce`` run: this process, local worker processes, or Ray.

Every backend runs :func:`run_cell` on each cell and hands each result back to the caller, in this process, as
it finishes; the caller writes the rows. A cell whose work raises is a result too (``status`` ``failed``, with
its error), so the others go on. A cell whose worker process dies (killed, out of memory) is retried once on its
own; if it dies again it is recorded as failed ("its worker process died"), never lost.

- :class:`LocalBackend`: ``workers`` 1 runs the cells here; more use worker processes that die with this one and
  hold none of its locks (:mod:`pitfleet.experiments.workers`).
- :class:`RayBackend`: each cell is a Ray task (``pip install pitfleet[ray]``). Without an address it starts a
  local Ray instance bound to 127.0.0.1 with usage statistics off and no dashboard; with ``address`` it joins an
  existing cluster. Ray is imported only here, only when this backend is used.
"""

from __future__ import annotations

import contextlib
import os
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from pitfleet.errors import ConfigError, PitfleetError, one_line

CellDict = dict[str, Any]
Started = Callable[[CellDict], None]
Finished = Callable[[CellDict, dict[str, Any]], None]

WORKER_DIED = "its worker process died (killed or out of memory), twice: once with others, once alone"
RAY_RETRIES = 1
"""times Ray reruns a cell whose worker died before it is recorded as failed"""
RAY_WORKER_DIED = f"its Ray worker died {RAY_RETRIES + 1} times (killed or out of memory)"
ERROR_CHARS = 2000
"""the longest error text a failed row keeps (the last frames of the traceback)"""


def run_cell(cell: CellDict, out: str) -> dict[str, Any]:
    """Run one cell; never raises for the cell's own errors (they come back as ``status`` ``failed``).

    Returns:
        ``status`` (``ok`` or ``failed``), ``error`` (None or one line), ``wall_s`` and the cell's result fields.
    """
    from pitfleet.experiments.suites import execute_cell

    start = time.perf_counter()
    try:
        result = execute_cell(cell, out)
    except Exception as err:  # the cell failed; the run goes on
        frames = traceback.extract_tb(err.__traceback__)[-3:]
        where = "; ".join(f"{Path(f.filename).name}:{f.lineno} in {f.name}" for f in frames)
        text = one_line(f"{type(err).__name__}: {err} (at {where})")
        return {"status": "failed", "error": text[-ERROR_CHARS:], "wall_s": time.perf_counter() - start}
    return {"status": "ok", "error": None, "wall_s": time.perf_counter() - start, **result}


def _preload(cells: Sequence[CellDict]) -> None:
    """Import what the cells need here, once, so forked workers start with it (torch alone takes seconds)."""
    import pitfleet.experiments.evaluate
    import pitfleet.experiments.suites

    if any(c.get("params", {}).get("kind") in ("train", "scale", "study") for c in cells):
        import torch

        import pitfleet.learn
        import pitfleet.learn.gmm  # noqa: F401  (scikit-learn's mixture: seconds)

        torch.optim.Adam([torch.zeros(1, requires_grad=True)])  # its first use imports torch._dynamo (seconds)


class CellQueue:
    """Cells in their order, each handed out once the cells of its suite it comes ``after`` have finished in this
    run (a cell not in this run, kept from before, counts as finished); a cell whose ``after`` cell failed is still
    handed out, and records its own error."""

    def __init__(self, cells: Sequence[CellDict]) -> None:
        self.pending = list(cells)
        self.unfinished = {(str(c["suite"]), str(c["name"])) for c in self.pending}

    def next(self, busy: bool) -> CellDict | None:
        """The first ready cell; None when none is ready (and some cell is running: ``busy``) or none is left."""
        for index, cell in enumerate(self.pending):
            if not any((str(cell["suite"]), str(name)) in self.unfinished for name in cell.get("after", ())):
                return self.pending.pop(index)
        if self.pending and not busy:  # nothing running can make one ready: never wait forever
            return self.pending.pop(0)
        return None

    def finished(self, cell: CellDict) -> None:
        """A cell has its row."""
        self.unfinished.discard((str(cell["suite"]), str(cell["name"])))

    def rest(self) -> list[CellDict]:
        """The cells not handed out, in order."""
        rest, self.pending = self.pending, []
        return rest


def _died(error: str) -> dict[str, Any]:
    return {"status": "failed", "error": error, "wall_s": None}


class LocalBackend:
    """Cells in this process (``workers`` 1) or in ``workers`` local processes.

    Args:
        workers: processes at once.
        release: files whose descriptors the workers close as they start (the caller's locks and row files).
        fn: what runs a cell (default :func:`run_cell`; a module-level function of the same signature).
    """

    name = "local"

    def __init__(self, workers: int = 1, release: Iterable[str | os.PathLike[str]] = (),
                 fn: Callable[[CellDict, str], dict[str, Any]] = run_cell) -> None:
        self.workers = workers
        self.release = list(release)
        self.fn = fn

    def run(self, cells: Sequence[CellDict], out: str, started: Started, finished: Finished) -> None:
        """Run every cell; ``started(cell)`` as each is handed to a worker, ``finished(cell, result)`` as it ends."""
        if self.workers <= 1:
            for cell in cells:
                started(cell)
                finished(cell, self.fn(cell, out))
            return
        _preload(cells)
        suspects = self._pool(list(cells), self.workers, out, started, finished)
        for cell in suspects:  # each cell that was running when a worker died, alone: a second death is its own
            if self._pool([cell], 1, out, started, finished):
                finished(cell, _died(WORKER_DIED))

    def _pool(self, cells: list[CellDict], workers: int, out: str, started: Started,
              finished: Finished) -> list[CellDict]:
        """Run cells in a pool of ``workers``; the cells that were running when a worker died (not finished)."""
        from pitfleet.experiments.workers import _context, _file_ids, _worker_start, stop_workers

        pool = ProcessPoolExecutor(max_workers=workers, mp_context=_context(), initializer=_worker_start,
                                   initargs=(os.getpid(), _file_ids(self.release)))
        queue = CellQueue(cells)
        running: dict[Future[dict[str, Any]], CellDict] = {}
        lost: list[CellDict] = []

        def submit() -> None:
            while len(running) < workers:
                cell = queue.next(busy=bool(running))
                if cell is None:
                    return
                running[pool.submit(self.fn, cell, out)] = cell
                started(cell)

        try:
            submit()
            while running:
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    cell = running.pop(future)
                    try:
                        result = future.result()
                    except BrokenProcessPool:
                        lost.append(cell)
                        continue
                    queue.finished(cell)
                    finished(cell, result)
                if not lost:
                    submit()
                else:  # the pool is broken: every running cell is lost with it, the rest not started
                    lost += list(running.values())
                    running.clear()
                    stop_workers(pool)
                    rest = queue.rest()
                    return lost + self._pool(rest, workers, out, started, finished) if rest else lost
        except BaseException:
            stop_workers(pool)
            raise
        pool.shutdown(wait=True)
        return lost


RAY_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
"""set before Ray starts: no usage statistics; no cluster over the machine's network interfaces"""


def import_ray() -> Any:
    """Ray, imported with :data:`RAY_ENV` set first (``reproduce --backend ray`` calls this before its banner).

    Raises:
        PitfleetError: Ray is not installed.
    """
    for name, value in RAY_ENV.items():
        os.environ.setdefault(name, value)
    try:
        import ray
    except ImportError:
        raise PitfleetError("--backend: ray is not installed; pip install 'pitfleet[ray]', or use --backend "
                            "local") from None
    return ray


def start_ray(num_cpus: int | None = None, address: str | None = None) -> bool:
    """Connect to Ray: join ``address``, or start a local instance on 127.0.0.1; whether this call started it.

    Raises:
        PitfleetError: Ray is not installed, or the cluster cannot be reached.
    """
    ray = import_ray()
    if ray.is_initialized():
        return False
    # the workers must import this checkout's pitfleet, as this process does
    env = {"env_vars": {**RAY_ENV, "PYTHONPATH": os.environ.get("PYTHONPATH", "")}}
    try:
        if address:
            ray.init(address=address, runtime_env=env, log_to_driver=False)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, _node_ip_address="127.0.0.1", runtime_env=env,
                     log_to_driver=False)
    except Exception as err:  # Ray raises plain Exception when its node times out starting
        with contextlib.suppress(Exception):
            ray.shutdown()
        if address:
            raise PitfleetError(f"--ray-address: cannot reach Ray at {address} ({one_line(str(err))[:300]}); check "
                                "the address, or leave it out to start a local instance") from None
        raise PitfleetError(f"--backend: the local Ray instance did not start ({one_line(str(err))[:300]}); on a "
                            "loaded machine try again, or use --backend local") from None
    if not address:
        # Ray reads RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER when it is first imported: if something imported it before
        # this call, its node took the machine's interface address; refuse rather than serve on the network
        outside = sorted({n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]} - {"127.0.0.1"})
        if outside:
            ray.shutdown()
            raise PitfleetError(f"--backend: the local Ray instance bound to {', '.join(outside)}, not 127.0.0.1, "
                                "because ray was imported before pitfleet set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0; "
                                "set it in the environment before importing ray")
    return True


class RayBackend:
    """Cells as Ray tasks (one CPU each), on a local instance or the cluster at ``address``.

    Args:
        workers: CPUs of a local instance this backend starts (None: every CPU); at most this many cells run at
            once either way.
        address: a running cluster's address (``ray start --head`` prints it); None starts a local one.
        fn: what runs a cell (default :func:`run_cell`).
    """

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None,
                 fn: Callable[[CellDict, str], dict[str, Any]] = run_cell) -> None:
        if workers is not None and workers < 1:
            raise ConfigError(f"--workers: must be at least 1, got {workers}")
        self.workers = workers
        self.address = address
        self.fn = fn

    def run(self, cells: Sequence[CellDict], out: str, started: Started, finished: Finished) -> None:
        """Run every cell as a Ray task; results come back here as each finishes."""
        own = start_ray(self.workers, self.address)
        import ray
        from ray.exceptions import RayError

        task = ray.remote(num_cpus=1, max_retries=RAY_RETRIES, retry_exceptions=False)(self.fn)
        window = self.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        queue = CellQueue(cells)
        running: dict[Any, CellDict] = {}

        def submit() -> None:
            while len(running) < window:
                cell = queue.next(busy=bool(running))
                if cell is None:
                    return
                running[task.remote(cell, out)] = cell
                started(cell)

        try:
            submit()
            while running:
                ready, _ = ray.wait(list(running), num_returns=1)
                for ref in ready:
                    cell = running.pop(ref)
                    try:
                        result = ray.get(ref)
                    except RayError as err:  # the worker died RAY_RETRIES + 1 times (or Ray lost the task)
                        name = type(err).__name__
                        result = _died(f"{RAY_WORKER_DIED} ({name})" if "Crash" in name or "Died" in name
                                       else one_line(f"{name}: {err}")[:ERROR_CHARS])
                    queue.finished(cell)
                    finished(cell, result)
                submit()
        except BaseException:
            for ref in running:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            raise
        finally:
            if own:
                ray.shutdown()


def make_backend(name: str, workers: int, address: str | None = None,
                 release: Iterable[str | os.PathLike[str]] = ()) -> LocalBackend | RayBackend:
    """The backend ``--backend NAME`` names.

    Raises:
        ConfigError: an unknown name, or ``--ray-address`` without ``--backend ray``.
    """
    if name == "local":
        if address:
            raise ConfigError("--ray-address: needs --backend ray; add it, or drop --ray-address")
        return LocalBackend(workers, release)
    if name == "ray":
        return RayBackend(workers, address)
    raise ConfigError(f"--backend: unknown backend {name!r}; use local or ray")
