"""The policy the service runs, and the fallback rule that answers when it cannot: it raised, it overran the
deadline, it gave an illegal answer, or the fleet state is stale.

The policy decides in one worker thread; the request waits for it until the deadline less the fallback's
reserve. A policy that overran keeps its thread until it returns: meanwhile every request goes to the fallback
(``policy busy``), so a hanging policy never holds up an answer.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import hashlib
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pitfleet.errors import PitfleetError, one_line
from pitfleet.mine.model import Mine
from pitfleet.sim.state import Decision
from pitfleet.sim.view import SimView

FALLBACK_RESERVE_MS = 20.0
"""of every deadline, the time kept for the fallback rule to answer after the policy is given up (at most half
the deadline)"""
WARM_UP_TIMEOUT_S = 60.0
"""longest wait at startup for a checkpoint policy's first (warm-up) decision; past it the service starts
anyway and the policy's first requests go to the fallback (``policy busy``)"""


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass
class LoadedPolicy:
    """A policy ready to decide: a dispatcher object (``reset(rng)``, ``decide(view, trucks)``)."""

    name: str
    dispatcher: Any
    kind: str = "dispatcher"
    version: str = ""
    sha256: str | None = None


def load_policy(policy: Any, sha256: str | None = None, mine: Mine | None = None) -> LoadedPolicy:
    """A dispatcher by name, a checkpoint, or a dispatcher object (tests pass hanging or raising ones).

    A checkpoint (``*.pt``) is checked and pinned here: it loads with ``torch.load(weights_only=True)`` and its
    sha256 must match ``sha256`` when given. It decides through the env's observations of the fleet state
    (``pitfleet.learn.dispatcher.LearnedDispatcher``), so its mine shape (observation size, actions, sites) must
    be that of ``mine``, the mine served.

    Args:
        policy: a dispatcher name, a ``.pt`` path, or a dispatcher object.
        sha256: the checkpoint's pinned sha256 (checkpoints only).
        mine: the mine served (needed for a checkpoint).

    Raises:
        PitfleetError: an unknown name, a checkpoint that does not load, a sha256 mismatch, or a checkpoint
            whose mine shape differs from the served mine's (each one line naming ``--policy`` or
            ``--policy-sha256``).
    """
    from pitfleet import __version__
    from pitfleet.dispatch import make_dispatcher
    from pitfleet.dispatch.base import canonical_name
    from pitfleet.experiments.policies import is_checkpoint, is_dispatcher

    if not isinstance(policy, str):
        if not is_dispatcher(policy):
            raise PitfleetError(f"policy: {type(policy).__name__} has no reset/decide; give a dispatcher")
        name = str(getattr(policy, "name", type(policy).__name__))
        return LoadedPolicy(name, policy, version=f"pitfleet {__version__} {name}")
    if is_checkpoint(policy):
        if not Path(policy).is_file():
            raise PitfleetError(f"--policy: no checkpoint {policy}; give a dispatcher name or a .pt file")
        digest = sha256_file(policy)
        if sha256 is not None and digest != sha256.lower():
            raise PitfleetError(f"--policy-sha256: {policy} has sha256 {digest}, not the pinned {sha256}; pin "
                                "the checkpoint you mean to serve")
        if mine is None:
            raise PitfleetError(f"--policy: {policy} is a checkpoint; it is served on a mine (give load_policy "
                                "the mine served)")
        from pitfleet.learn import CheckpointError, LearnedPolicy
        from pitfleet.learn.dispatcher import LearnedDispatcher

        try:
            learned = LearnedPolicy.load(policy)  # weights_only: refuses anything but tensors and plain data
        except CheckpointError as err:  # the file itself (corrupt, incomplete, old): its own fix, not the mine's
            raise PitfleetError("--policy: " + one_line(str(err)).removeprefix("checkpoint: ")) from None
        try:
            suggester = make_dispatcher(learned.suggest, "--policy") if learned.suggest else None
            adapter = LearnedDispatcher(learned, mine, suggester, per_truck_requests=True)  # one request per truck
        except CheckpointError as err:
            problem = one_line(str(err)).removeprefix("checkpoint: ").rsplit("; ", 1)[0]
            raise PitfleetError(f"--policy: {problem}; serve a checkpoint trained on a mine of this shape (its "
                                "sites, routes per site and observation settings), or serve the mine it was "
                                "trained on") from None
        return LoadedPolicy(adapter.name, adapter, kind="checkpoint",
                            version=f"pitfleet {__version__} {adapter.name} sha256:{digest[:12]}", sha256=digest)
    if sha256 is not None:
        raise PitfleetError("--policy-sha256: pins a checkpoint; a dispatcher name has no file to pin, drop it")
    dispatcher = make_dispatcher(policy)
    name = canonical_name(policy)
    return LoadedPolicy(name, dispatcher, version=f"pitfleet {__version__} {name}")


class PolicyRunner:
    """Runs the policy under a deadline, and the fallback rule when it cannot answer.

    Args:
        policy: the policy.
        fallback: the fallback dispatcher (``sptf`` by default), run in the caller's thread.
    """

    def __init__(self, policy: LoadedPolicy, fallback: Any, fallback_name: str) -> None:
        self.policy = policy
        self.fallback = fallback
        self.fallback_name = fallback_name
        self._jobs: queue.SimpleQueue[tuple[Any, tuple[Any, ...], concurrent.futures.Future[Any]] | None] = \
            queue.SimpleQueue()
        # a daemon thread: a policy that never returns cannot keep the process from exiting
        self._worker = threading.Thread(target=self._work, name="pitfleet-policy", daemon=True)
        self._worker.start()
        self._running: concurrent.futures.Future[Any] | None = None

    def _work(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            fn, args, future = job
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(fn(*args))
            except BaseException as err:
                future.set_exception(err)

    def warm_up(self, view: SimView, index: int, timeout_s: float = WARM_UP_TIMEOUT_S) -> tuple[float, str | None]:
        """One decision in the policy's thread, waited for (a first call pays for lazy setup: allocations,
        thread pools); returns (seconds it took, why it failed or None). Reset the policy after it."""
        future: concurrent.futures.Future[Any] = concurrent.futures.Future()
        start = time.perf_counter()
        self._jobs.put((self.policy.dispatcher.decide, (view, [index]), future))
        self._running = future
        try:
            future.result(timeout=timeout_s)
        except concurrent.futures.TimeoutError:
            return time.perf_counter() - start, "timed out"
        except Exception as err:  # a policy that raises is answered by the fallback later, as always
            return time.perf_counter() - start, f"raised {type(err).__name__}"
        return time.perf_counter() - start, None

    def reset(self, rng_policy: Any, rng_fallback: Any) -> None:
        """A new fleet: reset both rules with their generators."""
        self.policy.dispatcher.reset(rng_policy)
        self.fallback.reset(rng_fallback)

    async def decide(self, view: SimView, index: int, budget_s: float) -> tuple[Decision | None, str | None]:
        """The policy's decision for one truck within ``budget_s``, or (None, why it could not answer)."""
        if self._running is not None and not self._running.done():
            return None, "policy busy"  # still running an earlier request it overran
        future: concurrent.futures.Future[Any] = concurrent.futures.Future()
        self._jobs.put((self.policy.dispatcher.decide, (view, [index]), future))
        self._running = future
        try:
            out = await asyncio.wait_for(asyncio.wrap_future(future), timeout=max(0.0, budget_s))
        except TimeoutError:
            return None, "deadline"
        except Exception as err:  # the policy raised: the fallback answers, the reason is logged
            return None, f"policy raised {type(err).__name__}"
        decision = out.get(index) if isinstance(out, dict) else None
        if not isinstance(decision, Decision):
            return None, "policy gave no decision"
        return decision, None

    def decide_fallback(self, view: SimView, index: int) -> Decision:
        """The fallback rule's decision (in this thread)."""
        decision = self.fallback.decide(view, [index]).get(index)
        if not isinstance(decision, Decision):
            raise PitfleetError("fallback: gave no decision")
        return decision

    def close(self) -> None:
        """Stop the worker (a hanging policy's thread is left to finish on its own)."""
        self._jobs.put(None)
