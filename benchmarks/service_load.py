"""Load on ``pitfleet serve`` over loopback: steady latency, peak rates, and shedding under overload.

Starts the service (``benchmarks/_traced_serve.py serve``: ``pitfleet serve`` plus an ``X-Seen-Ns`` stamp;
moderate-1, sptf, a database in a temporary folder, ``--db-sync full``, any --serve-arg) on 127.0.0.1,
registers --trucks trucks standing on road-graph nodes, then, from one asyncio client process with --clients
HTTP clients (httpx):

1. steady: --rate assignment requests per second in all (open loop, spread over the clients), each after its
   truck's event (one ``POST /v1/events`` of one event), for --seconds: p50/p95/p99 of the assignment and event
   requests, errors (any non-200);
2. peak: the clients closed loop as fast as the service answers, event + assignment, for --peak-seconds:
   sustained stateful assignments/s; then batches of --batch events, closed loop: events/s;
3. overload: open loop at --overload x the peak assignment rate for --overload-seconds, from --overload-procs
   client processes (default 2, each its own trucks; with --overload-client raw, a minimal HTTP/1.1 client:
   httpx's own CPU per request made one httpx process the queue) with at most --max-tasks requests in flight
   in all: how many were shed (429/503), the shed answers' p50/p99, the admitted requests' p50/p99, and
   recovery: seconds from the end of the overload until 10 requests in a row succeed within twice the steady
   p99. Where the time went: ``client_lag`` (how late each pair started against its due time; a pair more
   than 1 s late is dropped by the client, ``client_dropped``), ``client_loop_lag`` (how late the client's
   event loop woke a 10 ms sleeper), ``transit`` (from the client's ``time.time_ns()`` just before it sent a
   request to the service's first sight of it: the service runs through ``_traced_serve.py``, which stamps
   each response with ``X-Seen-Ns``), ``service_loop_lag_max_ms`` and the shed counts by rule (the service's
   ``/metrics``), and the load average.

Every number is wall time on the machine it ran on; a loaded machine (the client shares it) slows the tails.
``service_cpu_ms_per_pair`` (the service process's CPU time per event + assignment in the steady phase) and
``service_cpu_share`` (its CPU seconds per second at peak: below 1 means it waited for the machine or the
disk) tell the service's own cost apart from the machine's load, and ``service_p50_ms``/``service_p99_ms`` are
the assignments' own ``latency_ms`` (inside the service: from the handler to the answer, before the commit and
the network). One JSON object per phase.

    python benchmarks/service_load.py [--trucks 100] [--clients 4] [--rate 50] [--seconds 60]
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from json import dumps as _json_dumps
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil

from _common import ROOT, emit, git_revision
from pitfleet.mine import preset
from pitfleet.mine.routing import Router

TOKEN = "bench-token-0123456789abcdef"
DROP_AFTER_S = 1.0
"""an overload pair the client could not start within this of its due time is dropped (counted, not sent)"""
OVERLOAD_TIMEOUT_S = 5.0
"""an overload request unanswered after this is an error (bounds the phase: seconds + 1 + 2 x 5 s)"""


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if values else None


class Load:
    def __init__(self, url: str, trucks: int, cells: list[list[int]], seed: int) -> None:
        self.url = url
        self.trucks = trucks
        self.cells = cells
        self.rng = np.random.default_rng(seed)
        self.seq = [0] * trucks
        self.time_s = 0.0
        self.headers = {"Authorization": f"Bearer {TOKEN}"}

    def event(self, truck: int) -> dict:
        self.seq[truck] += 1
        self.time_s += 0.01
        cell = self.cells[int(self.rng.integers(len(self.cells)))]
        return {"seq": self.seq[truck], "time_s": self.time_s, "type": "state", "truck_id": f"truck_{truck}",
                "state": "idle", "cell": cell, "loaded": False, "site": None}

    async def _post(self, client: httpx.AsyncClient, path: str, body: dict, out: dict,
                    prefix: str) -> httpx.Response | None:
        """POST with the client's wall clock in ``X-Sent-Ns``; the time to the service's first sight (the
        traced service's ``X-Seen-Ns``) into ``out[prefix + "transit_ms"]``."""
        sent = time.time_ns()
        try:
            response = await client.post(path, json=body, headers={**self.headers, "X-Sent-Ns": str(sent)})
        except httpx.HTTPError:
            return None
        seen = response.headers.get("x-seen-ns")
        if seen is not None:
            out[prefix + "transit_ms"].append((int(seen) - sent) / 1e6)
            out[prefix + "transit_status"].append(response.status_code)
        return response

    async def stateful(self, client: httpx.AsyncClient, truck: int, out: dict) -> None:
        """One event and one assignment for a truck; latencies (ms) and statuses into ``out``."""
        start = time.perf_counter()
        response = await self._post(client, "/v1/events", {"events": [self.event(truck)]}, out, "event_")
        status = -1 if response is None else response.status_code
        out["event_ms"].append((time.perf_counter() - start) * 1000)
        out["event_status"].append(status)
        if status != 200:
            out["status"].append(status)
            out["ms"].append((time.perf_counter() - start) * 1000)
            return
        start = time.perf_counter()
        response = await self._post(client, "/v1/assignments", {"truck_id": f"truck_{truck}"}, out, "")
        status = -1 if response is None else response.status_code
        if status == 200 and response is not None:
            out["internal_ms"].append(float(response.json()["latency_ms"]))
        out["ms"].append((time.perf_counter() - start) * 1000)
        out["status"].append(status)


class RawResponse:
    """What :class:`RawClient` answers: the parts of an ``httpx.Response`` the benchmark reads."""

    def __init__(self, status_code: int, headers: dict[str, str], content: bytes) -> None:
        self.status_code = status_code
        self.headers = headers
        self.content = content

    def json(self) -> dict:
        return json.loads(self.content)


class RawClient:
    """A minimal HTTP/1.1 keep-alive client on asyncio streams, for the overload phase.

    With httpx clients at 5 x the peak on the same cores, the clients' own event loops ran seconds late and
    the requests queued in the clients, not in the service (docs/results/service.md). This one writes a
    prebuilt request and reads the answer (status line, headers, Content-Length body): two awaits per
    request, one request per connection at a time.
    """

    def __init__(self, url: str, timeout_s: float) -> None:
        host, _, port = url.removeprefix("http://").partition(":")
        self.host, self.port, self.timeout_s = host, int(port), timeout_s
        self.idle: list[tuple[asyncio.StreamReader, asyncio.StreamWriter]] = []

    async def post(self, path: str, json: dict, headers: dict[str, str]) -> RawResponse:
        body = _json_dumps(json).encode()
        head = "".join(f"{k}: {v}\r\n" for k, v in headers.items())
        request = (f"POST {path} HTTP/1.1\r\nHost: {self.host}\r\nContent-Type: application/json\r\n"
                   f"Content-Length: {len(body)}\r\n{head}\r\n").encode() + body
        conn = self.idle.pop() if self.idle else None
        try:
            async with asyncio.timeout(self.timeout_s):
                if conn is None:
                    conn = await asyncio.open_connection(self.host, self.port)
                reader, writer = conn
                writer.write(request)
                raw = await reader.readuntil(b"\r\n\r\n")
                lines = raw.decode("latin-1").split("\r\n")
                status = int(lines[0].split(" ", 2)[1])
                fields = {}
                for line in lines[1:]:
                    name, _, value = line.partition(":")
                    if name:
                        fields[name.strip().lower()] = value.strip()
                content = await reader.readexactly(int(fields.get("content-length", "0")))
        except (OSError, TimeoutError, asyncio.IncompleteReadError, ValueError, IndexError) as err:
            if conn is not None:
                conn[1].close()
            raise httpx.TransportError(str(err)) from None
        if fields.get("connection", "").lower() == "close":
            writer.close()
        else:
            self.idle.append(conn)
        return RawResponse(status, fields, content)

    async def aclose(self) -> None:
        for _, writer in self.idle:
            writer.close()


def empty() -> dict:
    return {"ms": [], "status": [], "event_ms": [], "event_status": [], "internal_ms": [], "lag_ms": [],
            "transit_ms": [], "transit_status": [], "event_transit_ms": [], "event_transit_status": []}


async def steady(load: Load, clients: list[httpx.AsyncClient], rate: float, seconds: float) -> dict:
    out = empty()
    per_client = rate / len(clients)

    async def worker(k: int, client: httpx.AsyncClient) -> None:
        start = time.perf_counter()
        i = 0
        while True:
            due = start + i / per_client
            if due - start >= seconds or time.perf_counter() - start >= seconds:  # bounded in count and time
                return
            delay = due - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            await load.stateful(client, (k + i * len(clients)) % load.trucks, out)
            i += 1

    await asyncio.gather(*(worker(k, c) for k, c in enumerate(clients)))
    return out


async def peak(load: Load, clients: list[httpx.AsyncClient], seconds: float) -> tuple[dict, float]:
    out = empty()
    end = time.perf_counter() + seconds

    async def worker(k: int, client: httpx.AsyncClient) -> None:
        i = 0
        while time.perf_counter() < end:
            await load.stateful(client, (k + i * len(clients)) % load.trucks, out)
            i += 1

    start = time.perf_counter()
    await asyncio.gather(*(worker(k, c) for k, c in enumerate(clients)))
    return out, time.perf_counter() - start


async def events_rate(load: Load, clients: list[httpx.AsyncClient], seconds: float,
                      batch: int) -> tuple[int, float, int]:
    end = time.perf_counter() + seconds
    sent = errors = 0

    async def worker(k: int, client: httpx.AsyncClient) -> None:
        nonlocal sent, errors
        mine = np.arange(k, load.trucks, len(clients))  # each client its own trucks: sequences stay in order
        while time.perf_counter() < end:
            events = [load.event(int(t)) for t in load.rng.choice(mine, size=batch)]
            response = await client.post("/v1/events", json={"events": events}, headers=load.headers)
            if response.status_code == 200:
                sent += len(events)
            else:
                errors += 1

    start = time.perf_counter()
    await asyncio.gather(*(worker(k, c) for k, c in enumerate(clients)))
    return sent, time.perf_counter() - start, errors


async def overload(load: Load, client: httpx.AsyncClient, rate: float, seconds: float, max_tasks: int,
                   trucks: list[int], start_at: float | None = None) -> dict:
    """Open loop at ``rate`` pairs/s over ``trucks`` for ``seconds`` (from the wall-clock ``start_at``, if
    given); ``lag_ms``: how late each pair started against its due time (the client's own scheduling lag and
    its wait for one of ``max_tasks`` slots)."""
    out = {**empty(), "dropped": 0, "client_loop_lag_ms": []}
    gate = asyncio.Semaphore(max_tasks)
    tasks = []
    start = time.perf_counter() + (0.0 if start_at is None else max(0.0, start_at - time.time()))
    i = 0

    async def one(truck: int, due: float) -> None:
        async with gate:
            lag = time.perf_counter() - due
            out["lag_ms"].append(lag * 1000)
            if lag > DROP_AFTER_S:  # the client could not even send it: not offered to the service
                out["dropped"] += 1
                return
            await load.stateful(client, truck, out)

    async def watch() -> None:  # how late this client's own event loop wakes a sleeper
        while True:
            wake = time.perf_counter() + 0.01
            await asyncio.sleep(0.01)
            out["client_loop_lag_ms"].append(max(0.0, time.perf_counter() - wake) * 1000)

    watcher = asyncio.create_task(watch())
    while True:
        due = start + i / rate
        if due - start >= seconds:
            break
        delay = due - time.perf_counter()
        if delay > 0:
            await asyncio.sleep(delay)
        tasks.append(asyncio.create_task(one(trucks[i % len(trucks)], due)))
        i += 1
    await asyncio.gather(*tasks)
    watcher.cancel()
    out["offered"] = i
    return out


def overload_worker() -> None:
    """One overload client process: a JSON spec on stdin, its ``out`` (and its trucks' sequences) on stdout."""
    spec = json.loads(sys.stdin.read())
    load = Load(spec["url"], spec["trucks"], spec["cells"], spec["seed"])
    load.seq, load.time_s = spec["seq"], spec["time_s"]

    async def go() -> dict:
        client: Any
        if spec["raw"]:
            client = RawClient(spec["url"], OVERLOAD_TIMEOUT_S)
        else:
            limits = httpx.Limits(max_connections=spec["max_tasks"], max_keepalive_connections=spec["max_tasks"])
            client = httpx.AsyncClient(base_url=spec["url"], timeout=OVERLOAD_TIMEOUT_S, limits=limits)
        try:
            return await overload(load, client, spec["rate"], spec["seconds"], spec["max_tasks"], spec["mine"],
                                  spec["start_at"])
        finally:
            await client.aclose()

    out = asyncio.run(go())
    print(json.dumps({"out": out, "seq": load.seq, "time_s": load.time_s}))


async def overload_procs(load: Load, rate: float, seconds: float, max_tasks: int, procs: int, raw: bool) -> dict:
    """The overload from ``procs`` client processes (each its own trucks and rate / procs), merged."""
    start_at = time.time() + 3.0  # every process started and connected before the first is due
    specs = [{"url": load.url, "trucks": load.trucks, "cells": load.cells, "seed": 1000 + k, "seq": load.seq,
              "time_s": load.time_s, "rate": rate / procs, "seconds": seconds, "max_tasks": max(1, max_tasks // procs),
              "mine": list(range(k, load.trucks, procs)), "start_at": start_at, "raw": raw} for k in range(procs)]
    workers = [subprocess.Popen([sys.executable, __file__, "--overload-worker"], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE) for _ in specs]
    answers = await asyncio.gather(*(asyncio.to_thread(w.communicate, json.dumps(spec).encode(), seconds + 60)
                                     for w, spec in zip(workers, specs, strict=True)))
    merged = {**empty(), "offered": 0, "dropped": 0, "client_loop_lag_ms": []}
    for stdout, _ in answers:
        got = json.loads(stdout)
        for key, values in got["out"].items():
            merged[key] = merged[key] + values
        load.seq = [max(a, b) for a, b in zip(load.seq, got["seq"], strict=True)]
        load.time_s = max(load.time_s, got["time_s"])
    return merged


async def recovery(load: Load, client: httpx.AsyncClient, bound_ms: float, limit_s: float) -> float | None:
    start = time.perf_counter()
    run = 0
    while time.perf_counter() - start < limit_s:
        out = empty()
        await load.stateful(client, run % load.trucks, out)
        ok = out["status"] == [200] and out["ms"][0] <= bound_ms
        run = run + 1 if ok else 0
        if run >= 10:
            return round(time.perf_counter() - start, 3)
    return None


def metrics(response: httpx.Response) -> dict[str, float]:
    """The service's /metrics gauges and counters without labels or with a reason label, by name."""
    found = {}
    for line in response.text.splitlines():
        if line.startswith("pitfleet_shed") or line.startswith("pitfleet_loop_lag"):
            name, _, value = line.rpartition(" ")
            found[name] = float(value)
    return found


def summary(out: dict, seconds: float) -> dict:
    ok = [ms for ms, s in zip(out["ms"], out["status"], strict=True) if s == 200]
    return {"requests": len(out["status"]), "per_s": round(len(out["status"]) / seconds, 1),
            "p50_ms": pct(ok, 50), "p95_ms": pct(ok, 95), "p99_ms": pct(ok, 99),
            "errors": sum(1 for s in out["status"] if s != 200),
            "event_p50_ms": pct(out["event_ms"], 50), "event_p99_ms": pct(out["event_ms"], 99),
            "event_errors": sum(1 for s in out["event_status"] if s != 200),
            "service_p50_ms": pct(out["internal_ms"], 50), "service_p99_ms": pct(out["internal_ms"], 99)}


def server_stack() -> dict:
    """What uvicorn runs the service on (it picks httptools and uvloop when they are installed, as in the
    ``serve`` extra; the service runs on this interpreter)."""
    import importlib.util

    return {"server_http": "httptools" if importlib.util.find_spec("httptools") else "h11",
            "server_loop": "uvloop" if importlib.util.find_spec("uvloop") else "asyncio"}


def cpu_s(pid: int) -> float:
    times = psutil.Process(pid).cpu_times()
    return float(times.user + times.system)


async def run(args: argparse.Namespace, url: str, cells: list[list[int]], types: list[str], pid: int) -> None:
    base = {"revision": git_revision(ROOT), "trucks": args.trucks, "clients": args.clients, "db_sync": args.db_sync,
            **server_stack()}
    loadavg = {"load_average": [round(x, 2) for x in os.getloadavg()]}
    load = Load(url, args.trucks, cells, args.seed)
    limits = httpx.Limits(max_connections=args.max_tasks, max_keepalive_connections=args.max_tasks)
    clients = [httpx.AsyncClient(base_url=url, timeout=10.0) for _ in range(args.clients)]
    big = httpx.AsyncClient(base_url=url, timeout=OVERLOAD_TIMEOUT_S, limits=limits)
    try:
        fleet = {"trucks": [{"id": f"truck_{i}", "type": types[i % len(types)]} for i in range(args.trucks)]}
        first = {"events": [load.event(t) for t in range(args.trucks)]}
        for method, path, body in (("PUT", "/v1/fleet", fleet), ("POST", "/v1/events", first)):
            for _ in range(20):  # a loaded machine may shed even these (503 + Retry-After): try again
                response = await clients[0].request(method, path, json=body, headers=load.headers)
                if response.status_code != 503:
                    break
                await asyncio.sleep(0.2)
            assert response.status_code == 200, (path, response.status_code, response.text)
        await steady(load, clients, args.rate, 2.0)  # warm-up, not reported
        cpu = cpu_s(pid)
        out = await steady(load, clients, args.rate, args.seconds)
        steady_row = {"phase": "steady", **base, "rate": args.rate, "seconds": args.seconds,
                      **summary(out, args.seconds),
                      "service_cpu_ms_per_pair": round((cpu_s(pid) - cpu) * 1000 / max(1, len(out["status"])), 3)}
        emit({**steady_row, **loadavg, "load_average_after": [round(x, 2) for x in os.getloadavg()]})
        cpu = cpu_s(pid)
        out, took = await peak(load, clients, args.peak_seconds)
        peak_row = {"phase": "peak", **base, "seconds": round(took, 2), **summary(out, took),
                    "service_cpu_share": round((cpu_s(pid) - cpu) / took, 3)}
        sent, took, errors = await events_rate(load, clients, args.peak_seconds, args.batch)
        peak_row.update({"events_per_s": round(sent / took, 1), "event_batch": args.batch,
                         "event_batch_errors": errors})
        emit(peak_row)
        rate = args.overload * max(1.0, peak_row["per_s"])
        if args.overload_procs == 1:
            out = await overload(load, big, rate, args.overload_seconds, args.max_tasks, list(range(args.trucks)))
        else:
            out = await overload_procs(load, rate, args.overload_seconds, args.max_tasks, args.overload_procs,
                                       args.overload_client == "raw")
        shed = [ms for ms, s in zip(out["ms"], out["status"], strict=True) if s in (429, 503)]
        admitted = [ms for ms, s in zip(out["ms"], out["status"], strict=True) if s == 200]
        transit = out["transit_ms"] + out["event_transit_ms"]
        transit_status = out["transit_status"] + out["event_transit_status"]
        service = metrics(await clients[0].get("/metrics", headers=load.headers))
        bound = 2 * (steady_row["p99_ms"] or 50.0)
        back = await recovery(load, clients[0], bound, 30.0)
        lag = out["client_loop_lag_ms"]
        emit({"phase": "overload", **base, "offered_per_s": round(rate, 1), "seconds": args.overload_seconds,
              "procs": args.overload_procs, "client": args.overload_client if args.overload_procs > 1 else "httpx",
              "max_tasks": args.max_tasks, "serve_args": args.serve_arg,
              "offered": out["offered"], "client_dropped": out["dropped"], "admitted": len(admitted), "shed": len(shed),
              "other_errors": sum(1 for s in out["status"] if s not in (200, 429, 503)),
              "other_statuses": {str(code): n for code, n in sorted(collections.Counter(
                  s for s in out["status"] if s not in (200, 429, 503)).items())},  # how they ended (-1: no answer)
              "shed_p50_ms": pct(shed, 50), "shed_p99_ms": pct(shed, 99),
              "admitted_p50_ms": pct(admitted, 50), "admitted_p99_ms": pct(admitted, 99),
              "client_lag_p50_ms": pct(out["lag_ms"], 50), "client_lag_p99_ms": pct(out["lag_ms"], 99),
              "client_lag_max_ms": round(max(out["lag_ms"]), 3) if out["lag_ms"] else None,
              "transit_p50_ms": pct(transit, 50), "transit_p99_ms": pct(transit, 99),
              "transit_max_ms": round(max(transit), 3) if transit else None,
              "shed_transit_p99_ms": pct([t for t, s in zip(transit, transit_status, strict=True)
                                          if s in (429, 503)], 99),
              "client_loop_lag_p99_ms": pct(lag, 99), "client_loop_lag_max_ms": round(max(lag), 3) if lag else None,
              "service_loop_lag_max_ms": service.get("pitfleet_loop_lag_max_seconds", -0.001) * 1000,
              "service_shed": {k: v for k, v in service.items() if k.startswith("pitfleet_shed")},
              "recovery_s": back, "recovery_bound_ms": round(bound, 2),
              "load_average": [round(x, 2) for x in os.getloadavg()]})
    finally:
        for client in [*clients, big]:
            await client.aclose()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trucks", type=int, default=100)
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--rate", type=float, default=50.0, help="steady assignment requests per second, in all")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--peak-seconds", type=float, default=10.0)
    parser.add_argument("--batch", type=int, default=100, help="events per batch in the events/s phase")
    parser.add_argument("--overload", type=float, default=5.0, help="overload rate as a multiple of the peak")
    parser.add_argument("--overload-seconds", type=float, default=5.0)
    parser.add_argument("--max-tasks", type=int, default=400, help="requests in flight at most, client side")
    parser.add_argument("--overload-procs", type=int, default=2, choices=range(1, 9), metavar="1..8",
                        help="client processes that generate the overload (default 2; 1: the main client process)")
    parser.add_argument("--overload-client", choices=("raw", "httpx"), default="raw",
                        help="the overload processes' HTTP client (default raw: a minimal one, far cheaper than httpx)")
    parser.add_argument("--serve-arg", action="append", default=[],
                        help="an extra argument of pitfleet serve (repeat: --serve-arg=--shed-after-ms --serve-arg=20)")
    parser.add_argument("--overload-worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--db-sync", choices=("full", "normal"), default="full")
    args = parser.parse_args()
    if args.overload_worker:
        overload_worker()
        return
    mine = preset("moderate", 1)
    graph = Router(mine).graph
    cells = [[int(r), int(c)] for r, c in graph.node_cells]
    types = [t.name for t in mine.fleet_types()]
    port = free_port()
    with tempfile.TemporaryDirectory() as folder:
        env = {**os.environ, "PITFLEET_TOKENS": f"bench:{TOKEN}:read,dispatch,admin"}
        log = Path(folder) / "service.log"
        traced = str(Path(__file__).with_name("_traced_serve.py"))
        server = subprocess.Popen([sys.executable, traced, "serve", "--mine", "moderate",
                                   "--policy", "sptf", "--port", str(port), "--db", str(Path(folder) / "s.sqlite"),
                                   "--db-sync", args.db_sync, *args.serve_arg],
                                  env=env, stdout=log.open("wb"), stderr=subprocess.STDOUT)
        url = f"http://127.0.0.1:{port}"
        try:
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                if server.poll() is not None:
                    raise SystemExit(f"the service exited: {log.read_text()[-2000:]}")
                try:
                    if httpx.get(f"{url}/v1/health/ready", timeout=1).status_code == 200:
                        break
                except httpx.TransportError:
                    time.sleep(0.2)
            asyncio.run(run(args, url, cells, types, server.pid))
        finally:
            server.send_signal(signal.SIGTERM)
            try:
                server.wait(timeout=10)
            except subprocess.TimeoutExpired:
                server.kill()


if __name__ == "__main__":
    main()
