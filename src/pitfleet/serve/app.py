"""The FastAPI application of ``pitfleet serve``: :func:`create_app` builds it from a :class:`ServiceConfig`.

Layers, outside in: a pure ASGI guard (sheds load past ``max_inflight`` with 503 + ``Retry-After``, refuses
bodies over ``max_body_bytes``, parses every JSON body strictly so NaN, infinities, bad UTF-8 and runaway
nesting are a 400 naming ``body`` and never reach a handler, and times every request for ``/metrics``); then
the routes, each with its scope; every error leaves as ``application/problem+json``.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import hashlib
import json
import math
import time
from collections import OrderedDict
from collections.abc import AsyncIterator, Awaitable, Callable, MutableMapping
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from importlib.resources import files
from typing import Any

import numpy as np
from fastapi import Depends, FastAPI, Header, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, PlainTextResponse, Response, StreamingResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from pitfleet.mine.model import Mine
from pitfleet.mine.routing import Router
from pitfleet.serve.auth import SCOPES, SESSION_COOKIE, SESSION_TTL_S, Principal, Sessions, TokenTable
from pitfleet.serve.metrics import Metrics
from pitfleet.serve.models import (
    Assignment,
    AssignmentRequest,
    EventAck,
    EventBatch,
    Fleet,
    FleetAck,
    ModelInfo,
    ModeRequest,
    Override,
)
from pitfleet.serve.policy import FALLBACK_RESERVE_MS, LoadedPolicy, PolicyRunner
from pitfleet.serve.state import EventRefused, FleetState, mine_identity, mine_layout
from pitfleet.serve.store import Store
from pitfleet.sim.state import Decision

MAX_BODY_BYTES = 1 << 20
"""largest request body (1 MiB)"""
MAX_JSON_DEPTH = 32
"""deepest nesting of a JSON body (the API's bodies nest 4 deep)"""
MAX_IDEMPOTENCY_KEY = 128
IDEMPOTENCY_CACHE = 10_000
"""idempotency keys answered from memory (older ones from the database)"""
MAX_STREAMS = 32
"""concurrent ``/v1/stream`` subscribers"""
STREAM_QUEUE = 256
"""messages buffered per subscriber (a slow one loses the oldest)"""
MAX_LOCK_WAITERS = 64
"""assignment and event requests waiting for the fleet state; more are refused with 429"""
MAX_SHED_AFTER_MS = 10_000
"""the largest ``--shed-after-ms``"""
LAG_TICK_S = 0.01
"""how often the event loop's lateness is measured"""

_ROUTES = frozenset({"/", "/openapi.json", "/docs", "/metrics", "/v1/health/live", "/v1/health/ready",
                     "/v1/models", "/v1/fleet", "/v1/events", "/v1/assignments", "/v1/mode", "/v1/decisions",
                     "/v1/stream", "/v1/session", "/v1/overrides", "/static/map.js"})
_UNMETERED = frozenset({"/v1/stream", "/v1/health/live", "/v1/health/ready", "/metrics"})


@dataclass
class ServiceConfig:
    """Everything the service runs with.

    Attributes:
        mine: the mine it dispatches.
        policy: the policy (see :func:`pitfleet.serve.policy.load_policy`).
        fallback: the fallback dispatcher's name.
        db: the SQLite file (``:memory:`` for tests).
        tokens: the bearer tokens; empty needs ``insecure_local``.
        insecure_local: accept requests without tokens (loopback only).
        deadline_ms: an assignment's deadline when the request gives none.
        stale_after_s: the fallback answers when no event came for this long.
        max_inflight: requests in progress before new ones are shed with 503.
        shed_after_ms: new requests are shed with 503 while the event loop keeps running later than this
            (0: never, the default); a request read from its socket waits about that long before the service
            can start it.
        db_sync: SQLite ``synchronous``: FULL or NORMAL.
        stream_interval_s: how often the stream sends the fleet's state.
    """

    mine: Mine
    policy: LoadedPolicy
    fallback: str = "sptf"
    db: str = ":memory:"
    tokens: TokenTable = field(default_factory=lambda: TokenTable([]))
    insecure_local: bool = False
    deadline_ms: int = 200
    stale_after_s: float = 120.0
    max_inflight: int = 16
    shed_after_ms: int = 0
    db_sync: str = "FULL"
    stream_interval_s: float = 0.5


class ApiError(Exception):
    """An error answered as problem+json."""

    def __init__(self, status: int, detail: str, field: str | None = None, headers: dict[str, str] | None = None):
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.field = field
        self.headers = headers or {}


_TITLES = {400: "Bad Request", 401: "Unauthorized", 403: "Forbidden", 404: "Not Found", 405: "Method Not Allowed",
           409: "Conflict", 413: "Content Too Large", 415: "Unsupported Media Type", 422: "Unprocessable Content",
           429: "Too Many Requests", 500: "Internal Server Error", 503: "Service Unavailable"}


def problem_body(status: int, detail: str, field: str | None = None) -> bytes:
    """An RFC 9457 problem document."""
    body: dict[str, Any] = {"type": "about:blank", "title": _TITLES.get(status, "Error"), "status": status,
                            "detail": detail}
    if field is not None:
        body["field"] = field
    return json.dumps(body).encode()


def problem(status: int, detail: str, field: str | None = None, headers: dict[str, str] | None = None) -> Response:
    """A problem+json response."""
    return Response(problem_body(status, detail, field), status_code=status, headers=headers,
                    media_type="application/problem+json")


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number; send finite numbers")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text[:20]} overflows a double; send finite numbers")
    return value


def _depth(value: Any) -> int:
    depth, level = 0, [value]
    while level:
        depth += 1
        if depth > MAX_JSON_DEPTH:
            return depth
        nxt: list[Any] = []
        for item in level:
            if isinstance(item, dict):
                nxt.extend(item.values())
            elif isinstance(item, list):
                nxt.extend(item)
        level = nxt
    return depth


class _DuplicateKey(ValueError):
    pass


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


def strict_json(body: bytes) -> str | None:
    """Why a body is not acceptable JSON (NaN, infinities, bad UTF-8, deep nesting, a repeated key), or None."""
    try:
        value = json.loads(body.decode("utf-8"), parse_constant=_reject_constant, parse_float=_finite_float,
                           object_pairs_hook=_unique_keys)
    except _DuplicateKey as err:
        return f"not acceptable: the key {str(err)[:60]!r} is repeated in an object; send each key once"
    except UnicodeDecodeError:
        return "not UTF-8; send JSON text in UTF-8"
    except RecursionError:
        return f"nested too deep; at most {MAX_JSON_DEPTH} levels"
    except ValueError as err:
        return f"not valid JSON ({str(err)[:120]})"
    if _depth(value) > MAX_JSON_DEPTH:
        return f"nested too deep; at most {MAX_JSON_DEPTH} levels"
    return None


class Guard:
    """The ASGI layer in front of the routes: load shedding, body limit, strict JSON, metrics."""

    def __init__(self, app: Any, service: Service) -> None:
        self.app = app
        self.service = service
        self.inflight = 0
        self.shed_after_s = service.config.shed_after_ms / 1000.0

    async def __call__(self, scope: dict[str, Any], receive: Callable[[], Awaitable[dict[str, Any]]],
                       send: Callable[[MutableMapping[str, Any]], Awaitable[None]]) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        service = self.service
        start = time.perf_counter()
        path = scope.get("path", "")
        route = path if path in _ROUTES else "other"
        method = scope.get("method", "GET")
        status = [500]

        head = method == "HEAD" and path != "/v1/stream"
        if head:  # HEAD is the GET without its body (RFC 9110 9.3.2): the routes see a GET
            scope = {**scope, "method": "GET"}

        async def send_timed(message: MutableMapping[str, Any]) -> None:
            if message["type"] == "http.response.start":
                status[0] = int(message["status"])
            elif head and message["type"] == "http.response.body":
                message = {**message, "body": b""}
            await send(message)

        async def reply(response: Response) -> None:
            await response(scope, receive, send_timed)
            service.metrics.observe(method, route, status[0], time.perf_counter() - start)

        metered = path not in _UNMETERED
        if metered and self.inflight >= service.config.max_inflight:
            service.metrics.shed_one("inflight")
            await reply(problem(503, f"overloaded: {self.inflight} requests in progress; retry after 1 s",
                                headers={"Retry-After": "1"}))
            return
        if metered and self.shed_after_s:
            late = service.lateness_s()
            if late > self.shed_after_s:  # the loop is behind: what waits in the sockets waits this long too
                service.metrics.shed_one("late")
                await reply(problem(503, f"overloaded: the service runs {late * 1000:.0f} ms behind; retry "
                                         "after 1 s", headers={"Retry-After": "1"}))
                return
        if metered:
            self.inflight += 1
        try:
            if method in ("POST", "PUT", "PATCH", "DELETE"):
                headers = dict(scope.get("headers") or [])
                length = headers.get(b"content-length")
                if length is not None and (not length.isdigit() or int(length) > MAX_BODY_BYTES):
                    await reply(problem(413, f"request body over {MAX_BODY_BYTES} bytes; send smaller batches",
                                        "body"))
                    return
                chunks, size = [], 0
                while True:
                    message = await receive()
                    if message["type"] == "http.disconnect":
                        return
                    chunk = message.get("body", b"")
                    size += len(chunk)
                    if size > MAX_BODY_BYTES:
                        await reply(problem(413, f"request body over {MAX_BODY_BYTES} bytes; send smaller batches",
                                            "body"))
                        return
                    chunks.append(chunk)
                    if not message.get("more_body", False):
                        break
                body = b"".join(chunks)
                if body and path.startswith("/v1/"):
                    media = headers.get(b"content-type", b"").split(b";")[0].strip().lower()
                    if media != b"application/json":
                        await reply(problem(415, "a request body must be JSON; send it with Content-Type: "
                                                 "application/json", "Content-Type"))
                        return
                    why = strict_json(body)
                    if why:
                        await reply(problem(400, f"request body is {why}", "body"))
                        return
                sent = [False]

                async def replay() -> dict[str, Any]:
                    if not sent[0]:
                        sent[0] = True
                        return {"type": "http.request", "body": body, "more_body": False}
                    return await receive()

                await self.app(scope, replay, send_timed)
            else:
                await self.app(scope, receive, send_timed)
            service.metrics.observe(method, route, status[0], time.perf_counter() - start)
        finally:
            if metered:
                self.inflight -= 1


class Service:
    """The running service: store, fleet state, policy, sessions, metrics, stream subscribers."""

    def __init__(self, config: ServiceConfig) -> None:
        from pitfleet.dispatch import make_dispatcher

        self.config = config
        self.mine = config.mine
        self.router = Router(config.mine)
        self.layout = mine_layout(config.mine, self.router)
        self.identity = mine_identity(config.mine)
        self.store = Store(config.db, config.db_sync, self.identity)
        self.runner = PolicyRunner(config.policy, make_dispatcher(config.fallback, "fallback"), config.fallback)
        self.metrics = Metrics()
        self.sessions = Sessions()
        self.lock = asyncio.Lock()
        self.waiting = 0
        self.fleet: FleetState | None = None
        self.mode = self.store.latest_mode() or "active"
        self.overrides: dict[str, tuple[str, int]] = {}
        self.idem: OrderedDict[str, tuple[str | None, dict[str, Any]]] = OrderedDict()
        self.subscribers: set[asyncio.Queue[str]] = set()
        self._pending_keys: dict[str, asyncio.Future[dict[str, Any]]] = {}
        self._pending_events: dict[tuple[str, int], asyncio.Future[Any]] = {}
        self._lag_s = self._lag_before_s = 0.0
        self._watch_due = math.inf
        """when the loop watch should next wake (inf: not watching, as before the service runs)"""
        self.failed = False
        """a commit failed: nothing more is acknowledged until a restart rebuilds the state from the database"""
        # one writer thread: a commit (an fsync with --db-sync full) never stalls the event loop, so health,
        # metrics, the stream and load shedding keep answering while it runs; writes stay in order
        self.writer = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="pitfleet-db")
        self.version = 0
        self._sent_version = -1
        self.warm_up: dict[str, Any] | None = None
        if config.policy.kind == "checkpoint":
            self.warm_up = self._warm_up()
        self.rebuild()

    def _warm_up(self) -> dict[str, Any]:
        """A checkpoint's first decision pays for lazy setup (hundreds of ms): pay it on a synthetic fleet of the
        mine before the service answers, so the first real request is not a ``deadline`` fallback. The policy
        is reset by every fleet registered (and by :meth:`rebuild`), so the warm-up leaves nothing behind."""
        types = self.mine.fleet_types() or list(self.mine.truck_types[:1])
        body = {"trucks": [{"id": f"warm_up_{i}", "type": t.name} for i, t in enumerate(types)]}
        state = FleetState(self.mine, self.router, body, 0)
        start = self.mine.depot.cell if self.mine.depot is not None else self.mine.sites[0].cell
        for truck in body["trucks"]:  # every truck idle where a fleet starts, as an FMS first reports it
            state.apply({"seq": 0, "time_s": 0.0, "type": "state", "truck_id": truck["id"], "state": "idle",
                         "cell": list(start), "loaded": False, "site": None})
        state.settle()
        seed = state.policy_seed
        self.runner.reset(np.random.default_rng(seed), np.random.default_rng(seed.spawn(1)[0]))
        seconds, failed = self.runner.warm_up(state.view, 0)
        return {"ms": round(seconds * 1000.0, 3), "failed": failed}

    # --- startup --------------------------------------------------------------------------------------
    def rebuild(self) -> None:
        """Rebuild the fleet state from the logs (after a restart, ``kill -9`` included)."""
        latest = self.store.latest_fleet()
        if latest is None:
            return
        fleet_id, body = latest
        self._new_fleet(body, fleet_id)
        state = self.fleet
        assert state is not None
        for event in self.store.events_since(fleet_id):
            stream = state.stream_of(event, "events[0]")
            key = f"{fleet_id}/{stream}"
            state.last_seq[key] = max(state.last_seq.get(key, -1), int(event["seq"]))
            state.apply(event)
        state.settle()
        count = self.store.counts()["decisions"]
        state.kpis.decisions = count

    async def write(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Run a store write in the writer thread and wait until it is committed."""
        return await asyncio.get_running_loop().run_in_executor(self.writer, fn, *args)

    def _new_fleet(self, body: dict[str, Any], fleet_id: int) -> None:
        state = FleetState(self.mine, self.router, body, fleet_id)
        self.fleet = state
        seed = state.policy_seed
        self.runner.reset(np.random.default_rng(seed), np.random.default_rng(seed.spawn(1)[0]))
        self.overrides.clear()
        self.version += 1

    # --- auth -------------------------------------------------------------------------------------------
    def principal(self, request: Request, scope: str, cookie_ok: bool = False) -> Principal:
        """Who calls, checked for ``scope``.

        Raises:
            ApiError: 401 without a valid token (or session), 403 without the scope.
        """
        if self.config.insecure_local:
            return Principal("local", frozenset(SCOPES))
        header = request.headers.get("authorization", "")
        found = None
        if header:
            kind, _, token = header.partition(" ")
            if kind.lower() == "bearer" and token:
                found = self.config.tokens.check(token.strip())
        elif cookie_ok and request.cookies.get(SESSION_COOKIE):
            found = self.sessions.check(request.cookies[SESSION_COOKIE])
        if found is None:
            raise ApiError(401, "a valid bearer token is required (Authorization: Bearer <token>)",
                           "Authorization", {"WWW-Authenticate": 'Bearer realm="pitfleet"'})
        if scope not in found.scopes:
            raise ApiError(403, f"token {found.name!r} lacks the {scope} scope; use a token with {scope}",
                           "Authorization")
        return found

    def needs(self, scope: str, cookie_ok: bool = False) -> Callable[[Request], Principal]:
        """A dependency that checks ``scope``."""
        def check(request: Request) -> Principal:
            return self.principal(request, scope, cookie_ok)
        return check

    # --- fleet and events ------------------------------------------------------------------------------
    async def register(self, fleet: Fleet) -> FleetAck:
        """Replace the fleet."""
        names = {t.name for t in self.mine.truck_types}
        seen = set()
        for i, truck in enumerate(fleet.trucks):
            if truck.type not in names:
                raise ApiError(422, f"unknown truck type {truck.type!r}; the mine's types are {sorted(names)}",
                               f"trucks[{i}].type")
            if truck.id in seen:
                raise ApiError(422, f"truck id {truck.id!r} is given twice", f"trucks[{i}].id")
            seen.add(truck.id)
        body = fleet.model_dump()
        fleet_id = await self.write(self.store.append_fleet, body)
        self._new_fleet(body, fleet_id)
        return FleetAck(fleet_id=fleet_id, trucks=len(fleet.trucks))

    def stage_events(self, raw: list[dict[str, Any]]) -> tuple[EventAck, list[asyncio.Future[Any]]]:
        """Check a whole batch, apply it and queue its commit (call under the lock, await the futures after).

        The state may run ahead of the database by the commits in flight; nothing is answered before its commit
        (and the commits of everything it depends on: one writer thread keeps them in order) is done.
        """
        if self.failed:
            raise ApiError(503, "a database write failed; restart the service (it rebuilds from the database)",
                           None, {"Retry-After": "5"})
        state = self._fleet("events")
        accepted: list[tuple[str, int, float, dict[str, Any]]] = []
        last = dict(state.last_seq)
        seen: set[tuple[str, int]] = set()
        waits: list[asyncio.Future[Any]] = []
        duplicates = 0
        for i, event in enumerate(raw):
            where = f"events[{i}]"
            try:
                stream = state.stream_of(event, where)
                state.check_time(event, where)
            except EventRefused as err:
                raise ApiError(err.status, err.problem, err.field) from None
            key = f"{state.fleet_id}/{stream}"
            seq = int(event["seq"])
            if seq <= last.get(key, -1):
                pending = self._pending_events.get((key, seq))
                if (key, seq) in seen or pending is not None or self.store.has_event(key, seq):
                    duplicates += 1
                    if pending is not None:
                        waits.append(pending)  # a duplicate is acknowledged once its original is committed
                    continue
                raise ApiError(409, f"sequence number {seq} of {stream} comes after {last[key]}; sequence numbers "
                               "rise per truck (resend in order)", f"{where}.seq")
            last[key] = seq
            seen.add((key, seq))
            accepted.append((key, seq, float(event["time_s"]), event))
        if accepted:
            future = asyncio.get_running_loop().run_in_executor(self.writer, self.store.append_events, accepted)
            keys = [(key, seq) for key, seq, _t, _e in accepted]
            for item in keys:
                self._pending_events[item] = future

            def committed(done: asyncio.Future[Any]) -> None:
                for item in keys:
                    self._pending_events.pop(item, None)
                if done.exception() is not None:
                    self.failed = True

            future.add_done_callback(committed)
            waits.append(future)
        for _key, _seq, _t, event in accepted:
            state.apply(event)
        state.last_seq = last
        state.settle()
        self.metrics.events += len(accepted)
        self.metrics.duplicates += duplicates
        self.version += 1
        return EventAck(accepted=len(accepted), duplicates=duplicates, state_time_s=state.engine.now), waits

    def _fleet(self, where: str) -> FleetState:
        if self.fleet is None:
            raise ApiError(409, "no fleet is registered; PUT /v1/fleet first", where)
        return self.fleet

    # --- decisions --------------------------------------------------------------------------------------
    async def assign(self, request: AssignmentRequest, idem_key: str | None) -> tuple[dict[str, Any], bool]:
        """The assignment for a truck (and whether it replays an earlier answer to the same key)."""
        start = time.perf_counter()
        request_hash = None
        if idem_key is not None:
            if not 1 <= len(idem_key) <= MAX_IDEMPOTENCY_KEY or not idem_key.isprintable():
                raise ApiError(422, f"must be 1 to {MAX_IDEMPOTENCY_KEY} printable characters", "Idempotency-Key")
            request_hash = hashlib.sha256(request.model_dump_json().encode()).hexdigest()
            if idem_key in self._pending_keys:  # the same key in flight: wait for its answer
                first = await asyncio.shield(self._pending_keys[idem_key])
                known: tuple[str | None, dict[str, Any]] | None = (first.get("_hash"), first)
            else:
                known = self.idem.get(idem_key) or self.store.decision_by_key(idem_key)
            if known is not None:
                if known[0] != request_hash:
                    raise ApiError(422, "this key was used for a different request; use a new key per request",
                                   "Idempotency-Key")
                return {k: v for k, v in known[1].items() if k != "_hash"}, True
            future: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
            self._pending_keys[idem_key] = future
        try:
            body = await self._assign(request, idem_key, request_hash, start)
        except BaseException as err:
            if idem_key is not None:
                pending = self._pending_keys.pop(idem_key)
                pending.set_exception(err)
                pending.exception()  # retrieved: a waiter, if any, gets it; none is fine
            raise
        if idem_key is not None:
            self._pending_keys.pop(idem_key).set_result({**body, "_hash": request_hash})
        return body, False

    async def _assign(self, request: AssignmentRequest, idem_key: str | None, request_hash: str | None,
                      start: float) -> dict[str, Any]:
        state = self._fleet("truck_id")
        index = state.index.get(request.truck_id)
        if index is None:
            raise ApiError(422, f"unknown truck {request.truck_id!r}; register it with PUT /v1/fleet", "truck_id")
        if not state.reported[index]:
            raise ApiError(409, f"truck {request.truck_id!r} has not reported its position; send its events first",
                           "truck_id")
        deadline_s = (request.deadline_ms or self.config.deadline_ms) / 1000.0
        if self.waiting >= MAX_LOCK_WAITERS:
            self.metrics.shed_one("lock")
            raise ApiError(429, f"{self.waiting} requests wait for the fleet state; retry after 1 s", None,
                           {"Retry-After": "1"})
        self.waiting += 1
        try:
            async with self.lock:
                body = await self._decide(state, index, request.truck_id, start, deadline_s)
        finally:
            self.waiting -= 1
        if idem_key is not None:
            body["idempotency_key"] = idem_key
        if self.failed:
            raise ApiError(503, "a database write failed; restart the service (it rebuilds from the database)",
                           None, {"Retry-After": "5"})
        try:
            await self.write(self.store.append_decision, request.truck_id, body, idem_key, request_hash)
        except Exception:
            self.failed = True
            raise ApiError(503, "the database write failed; the decision is not acknowledged (restart the service)",
                           None, {"Retry-After": "5"}) from None
        state.kpis.decisions += 1
        if body["source"] == "fallback":
            state.kpis.fallbacks += 1
        self.metrics.decisions[body["source"]] += 1
        if idem_key is not None:
            self.idem[idem_key] = (request_hash, body)
            while len(self.idem) > IDEMPOTENCY_CACHE:
                self.idem.popitem(last=False)
        self.broadcast("decision", body)
        return body

    async def _decide(self, state: FleetState, index: int, truck_id: str, start: float,
                      deadline_s: float) -> dict[str, Any]:
        view = state.view
        mode = self.mode
        policy = self.config.policy
        age_ms = state.age_ms()
        source: str = "policy"
        reason: str | None = None
        decision: Decision | None = None
        override_reason: str | None = None
        if mode == "off":
            source, reason = "off", "dispatch is off"
        elif truck_id in self.overrides:
            wanted, wanted_route = self.overrides.pop(truck_id)
            why = state.illegal(index, wanted, wanted_route)
            if why is None:
                source, decision = "override", Decision(wanted, wanted_route)
            else:  # legal when given, not now: the policy decides, and the answer says why
                override_reason = f"override no longer legal: {why[1]}"
        if source == "policy" and decision is None:
            if age_ms > self.config.stale_after_s * 1000.0:
                reason = "stale state"
            else:
                reserve = min(FALLBACK_RESERVE_MS / 1000.0, deadline_s / 2)
                budget = deadline_s - (time.perf_counter() - start) - reserve
                decision, reason = await self.runner.decide(view, index, budget)
                if decision is not None and not state.legal(index, decision.site, decision.route):
                    decision, reason = None, "illegal decision"
            if decision is None:
                source = "fallback"
                decision = self.runner.decide_fallback(view, index)
                self.metrics.fallbacks[reason or "unknown"] += 1
        site = decision.site if decision is not None else None
        route = decision.route if decision is not None else 0
        if override_reason is not None:
            reason = override_reason if reason is None else f"{override_reason}; {reason}"
        return {
            "decision_id": 0, "truck_id": truck_id, "site": site, "route": route,
            "eta_s": state.eta_s(index, site, route), "source": source, "reason": reason,
            "use_own_rule": mode != "active", "mode": mode, "policy": policy.name, "policy_version": policy.version,
            "state_time_s": state.engine.now, "state_age_ms": round(age_ms, 3),
            "latency_ms": round((time.perf_counter() - start) * 1000.0, 3),
        }

    # --- load -------------------------------------------------------------------------------------------
    def lateness_s(self) -> float:
        """How late the event loop has been running, standing (not one stall): the smaller of the last two
        lateness measurements of :meth:`watch_loop`, or of the last one and how overdue the watch is now (so a
        loop that is late and stalls again shows before the watch gets to run)."""
        overdue = time.monotonic() - self._watch_due
        return max(min(self._lag_before_s, self._lag_s), min(self._lag_s, overdue))

    async def watch_loop(self) -> None:
        """Measure every ``LAG_TICK_S`` how late the event loop wakes a sleeper: how long everything ready to
        run waits, a request read from its socket included (the guard sheds on it; ``/metrics`` shows it)."""
        while True:
            self._watch_due = time.monotonic() + LAG_TICK_S
            await asyncio.sleep(LAG_TICK_S)
            self._lag_before_s, self._lag_s = self._lag_s, max(0.0, time.monotonic() - self._watch_due)
            self.metrics.loop_lag(self._lag_s)

    # --- stream -----------------------------------------------------------------------------------------
    def broadcast(self, kind: str, data: dict[str, Any]) -> None:
        """Send a message to every stream subscriber (a full queue drops its oldest)."""
        if not self.subscribers:
            return
        message = f"event: {kind}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"
        for queue in self.subscribers:
            if queue.full():
                queue.get_nowait()
            queue.put_nowait(message)

    async def ticker(self) -> None:
        """Send the fleet's state to the stream when it changed, every ``stream_interval_s``."""
        while True:
            await asyncio.sleep(self.config.stream_interval_s)
            if self.fleet is not None and self.version != self._sent_version and self.subscribers:
                self._sent_version = self.version
                self.broadcast("state", self.fleet.snapshot())


def create_app(config: ServiceConfig) -> FastAPI:
    """The service's ASGI application (``app.state.service`` is its :class:`Service`)."""
    service = Service(config)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        task = asyncio.create_task(service.ticker())
        watch = asyncio.create_task(service.watch_loop())
        try:
            yield
        finally:
            task.cancel()
            watch.cancel()
            service.runner.close()
            service.writer.shutdown(wait=True)
            service.store.close()

    app = FastAPI(title="pitfleet dispatch service", version="1", lifespan=lifespan,
                  description="Real-time haul-truck dispatch for a mine's fleet management system.")
    app.state.service = service
    read = Depends(service.needs("read"))
    dispatch = Depends(service.needs("dispatch"))
    admin = Depends(service.needs("admin"))

    @app.exception_handler(ApiError)
    async def _api_error(_request: Request, err: ApiError) -> Response:
        return problem(err.status, err.detail, err.field, err.headers)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_request: Request, err: RequestValidationError) -> Response:
        first = err.errors()[0] if err.errors() else {"loc": ("body",), "msg": "invalid"}
        loc = [p for p in first.get("loc", ()) if p not in ("body", "query", "header", "path")]
        where = "".join(f"[{p}]" if isinstance(p, int) else (f".{p}" if i else str(p)) for i, p in enumerate(loc))
        where = where or str(first.get("loc", ("body",))[0])
        msg = str(first.get("msg", "invalid"))[:200]  # never the input: it may be huge or not JSON-safe
        more = len(err.errors()) - 1
        return problem(422, msg + (f" (and {more} more problems)" if more > 0 else ""), where)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_request: Request, err: StarletteHTTPException) -> Response:
        return problem(err.status_code, str(err.detail), None, dict(err.headers or {}))

    @app.exception_handler(Exception)
    async def _unexpected(_request: Request, err: Exception) -> Response:  # a bug: say so, never a traceback
        return problem(500, f"internal error ({type(err).__name__}); please report it")

    @app.get("/v1/health/live", tags=["health"])
    async def live() -> dict[str, str]:
        """The process answers."""
        return {"status": "live"}

    @app.get("/v1/health/ready", tags=["health"])
    async def ready() -> Response:
        """The policy is loaded and the database is open (with or without a fleet)."""
        try:
            service.store.counts()
        except Exception:
            return problem(503, "the database is not open", headers={"Retry-After": "1"})
        if service.failed:
            return problem(503, "a database write failed; restart the service", headers={"Retry-After": "5"})
        body: dict[str, Any] = {"status": "ready", "policy": config.policy.name, "fleet": service.fleet is not None}
        if service.warm_up is not None:
            body["warm_up"] = service.warm_up
        return JSONResponse(body)

    @app.get("/v1/models", response_model=ModelInfo, dependencies=[read])
    async def models() -> ModelInfo:
        """The policy served, its version, the checkpoint's sha256, and the mine served (name and digest)."""
        policy = config.policy
        return ModelInfo(policy=policy.name, kind=policy.kind, version=policy.version, sha256=policy.sha256,  # type: ignore[arg-type]
                         fallback=config.fallback, mine=service.identity[0], mine_digest=service.identity[1])

    @app.put("/v1/fleet", response_model=FleetAck, dependencies=[dispatch])
    async def put_fleet(fleet: Fleet) -> FleetAck:
        """Register the trucks (replaces the fleet; sequence numbers start again)."""
        async with service.lock:
            return await service.register(fleet)

    @app.get("/v1/fleet", dependencies=[read])
    async def get_fleet() -> dict[str, Any]:
        """The fleet's state as the service knows it."""
        return service._fleet("fleet").snapshot()

    @app.post("/v1/events", response_model=EventAck, dependencies=[dispatch])
    async def post_events(batch: EventBatch) -> EventAck:  # the batch is validated by pydantic first
        """A batch of truck, shovel and road events; deduplicated on (truck, seq)."""
        raw = [event.model_dump(exclude_unset=True) for event in batch.events]
        for event in raw:
            if isinstance(event.get("cell"), tuple):
                event["cell"] = list(event["cell"])
        if service.waiting >= MAX_LOCK_WAITERS:
            service.metrics.shed_one("lock")
            raise ApiError(429, "too many requests wait for the fleet state; retry after 1 s", None,
                           {"Retry-After": "1"})
        service.waiting += 1
        try:
            async with service.lock:
                ack, waits = service.stage_events(raw)
        finally:
            service.waiting -= 1
        try:
            await asyncio.gather(*waits)
        except Exception:
            raise ApiError(503, "the database write failed; the events are not acknowledged (restart the service)",
                           None, {"Retry-After": "5"}) from None
        return ack

    @app.post("/v1/assignments", response_model=Assignment, dependencies=[dispatch])
    async def post_assignment(request: AssignmentRequest,
                              idempotency_key: str | None = Header(None, alias="Idempotency-Key")) -> Response:
        """Where a truck goes next: by the policy, the fallback rule, or a manual override."""
        body, replayed = await service.assign(request, idempotency_key)
        headers = {"Idempotent-Replayed": "true"} if replayed else None
        return JSONResponse(body, headers=headers)

    @app.post("/v1/overrides", dependencies=[admin])
    async def post_override(override: Override) -> dict[str, Any]:
        """The truck's next assignment is this site (checked legal when it is given)."""
        state = service._fleet("truck_id")
        if override.truck_id not in state.index:
            raise ApiError(422, f"unknown truck {override.truck_id!r}", "truck_id")
        if override.site not in state.engine.sites:
            raise ApiError(422, f"unknown site {override.site!r}; sites are {state.engine.site_order}", "site")
        why = state.illegal(state.index[override.truck_id], override.site, override.route)
        if why is not None:
            raise ApiError(422, f"override refused: {why[1]}", why[0])
        service.overrides[override.truck_id] = (override.site, override.route)
        return {"truck_id": override.truck_id, "site": override.site, "route": override.route}

    @app.post("/v1/mode", dependencies=[admin])
    async def post_mode(request: ModeRequest) -> dict[str, str]:
        """active: the policy dispatches; shadow: decide and log, the FMS uses its own rule; off: no decisions."""
        await service.write(service.store.append_mode, request.mode)
        service.mode = request.mode
        return {"mode": service.mode}

    @app.get("/v1/mode", dependencies=[read])
    async def get_mode() -> dict[str, str]:
        """The mode."""
        return {"mode": service.mode}

    @app.get("/v1/decisions", dependencies=[read])
    async def decisions(since: int = Query(0, ge=0, le=2**62),
                        limit: int = Query(1000, ge=1, le=10_000)) -> dict[str, Any]:
        """Decisions with an id above ``since``, oldest first."""
        rows = service.store.decisions_since(since, limit)
        return {"decisions": rows, "next": rows[-1]["decision_id"] if rows else since}

    @app.post("/v1/session")
    async def session(request: Request) -> Response:
        """Exchange a read token for an HttpOnly session cookie (for the map's event stream)."""
        principal = service.principal(request, "read")
        response = JSONResponse({"session": "open", "name": principal.name, "expires_s": SESSION_TTL_S})
        response.set_cookie(SESSION_COOKIE, service.sessions.open(principal), max_age=int(SESSION_TTL_S),
                            httponly=True, samesite="strict", path="/")
        return response

    @app.get("/v1/stream")
    async def stream(request: Request, limit: int = Query(0, ge=0, le=1_000_000)) -> Response:
        """Server-sent events: ``mine`` once, then ``state`` (when it changed) and every ``decision``.

        ``limit`` ends the stream after that many messages (0: never).
        """
        service.principal(request, "read", cookie_ok=True)
        if len(service.subscribers) >= MAX_STREAMS:
            raise ApiError(503, f"{MAX_STREAMS} streams are open; retry later", None, {"Retry-After": "5"})
        queue: asyncio.Queue[str] = asyncio.Queue(maxsize=STREAM_QUEUE)
        service.subscribers.add(queue)

        async def events() -> AsyncIterator[str]:
            sent = 0
            try:
                yield f"event: mine\ndata: {json.dumps(service.layout, separators=(',', ':'))}\n\n"
                sent += 1
                if service.fleet is not None and (limit == 0 or sent < limit):
                    snap = json.dumps(service.fleet.snapshot(), separators=(",", ":"))
                    yield f"event: state\ndata: {snap}\n\n"
                    sent += 1
                while limit == 0 or sent < limit:
                    try:
                        message = await asyncio.wait_for(queue.get(), timeout=15.0)
                    except TimeoutError:
                        yield ": keep-alive\n\n"
                        continue
                    yield message
                    sent += 1
            finally:
                service.subscribers.discard(queue)

        return StreamingResponse(events(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

    @app.get("/metrics", dependencies=[read], response_class=PlainTextResponse)
    async def metrics() -> PlainTextResponse:
        """Prometheus text: requests, latency histogram, decisions by source, fallbacks, shed requests."""
        return PlainTextResponse(service.metrics.text(), media_type="text/plain; version=0.0.4")

    static = files("pitfleet.serve") / "static"

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    async def index() -> HTMLResponse:
        """The live map."""
        return HTMLResponse((static / "index.html").read_text(encoding="utf-8"),
                            headers={"Content-Security-Policy": "default-src 'self'; style-src 'self' 'unsafe-inline'"})

    @app.get("/static/map.js", include_in_schema=False)
    async def map_js() -> Response:
        """The map's script."""
        return Response((static / "map.js").read_text(encoding="utf-8"), media_type="text/javascript")

    app.add_middleware(Guard, service=service)
    return app
