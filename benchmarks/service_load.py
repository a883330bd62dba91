"""Load on ``pitfleet serve`` over loopback: steady latency, peak rates, and shedding under overload.

Starts the service (``python -m pitfleet.cli serve``, moderate-1, sptf, a database in a temporary folder,
``--db-sync full``) on 127.0.0.1, registers --trucks trucks standing on road-graph nodes, then, from one asyncio
client process with --clients HTTP clients:

1. steady: --rate assignment requests per second in all (open loop, spread over the clients), each after its
   truck's event (one ``POST /v1/events`` of one event), for --seconds: p50/p95/p99 of the assignment and event
   requests, errors (any non-200);
2. peak: the clients closed loop as fast as the service answers, event + assignment, for --peak-seconds:
   sustained stateful assignments/s; then batches of --batch events, closed loop: events/s;
3. overload: open loop at --overload x the peak assignment rate for --overload-seconds (at most --max-tasks
   requests in flight on the client side): how many were shed (429/503), the shed answers' p99, the admitted
   requests' p99, and recovery: seconds from the end of the overload until 10 requests in a row succeed within
   twice the steady p99.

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
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import psutil

from _common import ROOT, emit, git_revision
from pitfleet.mine import preset
from pitfleet.mine.routing import Router

TOKEN = "bench-token-0123456789abcdef"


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

    async def stateful(self, client: httpx.AsyncClient, truck: int, out: dict) -> None:
        """One event and one assignment for a truck; latencies (ms) and statuses into ``out``."""
        start = time.perf_counter()
        try:
            response = await client.post("/v1/events", json={"events": [self.event(truck)]}, headers=self.headers)
            status = response.status_code
        except httpx.HTTPError:
            status = -1
        out["event_ms"].append((time.perf_counter() - start) * 1000)
        out["event_status"].append(status)
        if status != 200:
            out["status"].append(status)
            out["ms"].append((time.perf_counter() - start) * 1000)
            return
        start = time.perf_counter()
        try:
            response = await client.post("/v1/assignments", json={"truck_id": f"truck_{truck}"},
                                         headers=self.headers)
            status = response.status_code
            if status == 200:
                out["internal_ms"].append(float(response.json()["latency_ms"]))
        except httpx.HTTPError:
            status = -1
        out["ms"].append((time.perf_counter() - start) * 1000)
        out["status"].append(status)


def empty() -> dict:
    return {"ms": [], "status": [], "event_ms": [], "event_status": [], "internal_ms": []}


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


async def overload(load: Load, client: httpx.AsyncClient, rate: float, seconds: float, max_tasks: int) -> dict:
    out = empty()
    gate = asyncio.Semaphore(max_tasks)
    tasks = []
    start = time.perf_counter()
    i = 0

    async def one(truck: int) -> None:
        async with gate:
            await load.stateful(client, truck, out)

    while True:
        due = start + i / rate
        if due - start >= seconds:
            break
        delay = due - time.perf_counter()
        if delay > 0:
            await asyncio.sleep(delay)
        tasks.append(asyncio.create_task(one(i % load.trucks)))
        i += 1
    await asyncio.gather(*tasks)
    out["offered"] = i
    return out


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


def summary(out: dict, seconds: float) -> dict:
    ok = [ms for ms, s in zip(out["ms"], out["status"], strict=True) if s == 200]
    return {"requests": len(out["status"]), "per_s": round(len(out["status"]) / seconds, 1),
            "p50_ms": pct(ok, 50), "p95_ms": pct(ok, 95), "p99_ms": pct(ok, 99),
            "errors": sum(1 for s in out["status"] if s != 200),
            "event_p50_ms": pct(out["event_ms"], 50), "event_p99_ms": pct(out["event_ms"], 99),
            "event_errors": sum(1 for s in out["event_status"] if s != 200),
            "service_p50_ms": pct(out["internal_ms"], 50), "service_p99_ms": pct(out["internal_ms"], 99)}


def cpu_s(pid: int) -> float:
    times = psutil.Process(pid).cpu_times()
    return float(times.user + times.system)


async def run(args: argparse.Namespace, url: str, cells: list[list[int]], types: list[str], pid: int) -> None:
    base = {"revision": git_revision(ROOT), "trucks": args.trucks, "clients": args.clients, "db_sync": args.db_sync}
    load = Load(url, args.trucks, cells, args.seed)
    limits = httpx.Limits(max_connections=args.max_tasks, max_keepalive_connections=args.max_tasks)
    clients = [httpx.AsyncClient(base_url=url, timeout=10.0) for _ in range(args.clients)]
    big = httpx.AsyncClient(base_url=url, timeout=10.0, limits=limits)
    try:
        fleet = {"trucks": [{"id": f"truck_{i}", "type": types[i % len(types)]} for i in range(args.trucks)]}
        assert (await clients[0].put("/v1/fleet", json=fleet, headers=load.headers)).status_code == 200
        first = [load.event(t) for t in range(args.trucks)]
        assert (await clients[0].post("/v1/events", json={"events": first}, headers=load.headers)).status_code == 200
        await steady(load, clients, args.rate, 2.0)  # warm-up, not reported
        cpu = cpu_s(pid)
        out = await steady(load, clients, args.rate, args.seconds)
        steady_row = {"phase": "steady", **base, "rate": args.rate, "seconds": args.seconds,
                      **summary(out, args.seconds),
                      "service_cpu_ms_per_pair": round((cpu_s(pid) - cpu) * 1000 / max(1, len(out["status"])), 3)}
        emit(steady_row)
        cpu = cpu_s(pid)
        out, took = await peak(load, clients, args.peak_seconds)
        peak_row = {"phase": "peak", **base, "seconds": round(took, 2), **summary(out, took),
                    "service_cpu_share": round((cpu_s(pid) - cpu) / took, 3)}
        sent, took, errors = await events_rate(load, clients, args.peak_seconds, args.batch)
        peak_row.update({"events_per_s": round(sent / took, 1), "event_batch": args.batch,
                         "event_batch_errors": errors})
        emit(peak_row)
        rate = args.overload * max(1.0, peak_row["per_s"])
        out = await overload(load, big, rate, args.overload_seconds, args.max_tasks)
        shed = [ms for ms, s in zip(out["ms"], out["status"], strict=True) if s in (429, 503)]
        admitted = [ms for ms, s in zip(out["ms"], out["status"], strict=True) if s == 200]
        bound = 2 * (steady_row["p99_ms"] or 50.0)
        back = await recovery(load, clients[0], bound, 30.0)
        emit({"phase": "overload", **base, "offered_per_s": round(rate, 1), "seconds": args.overload_seconds,
              "offered": out["offered"], "admitted": len(admitted), "shed": len(shed),
              "other_errors": sum(1 for s in out["status"] if s not in (200, 429, 503)),
              "shed_p99_ms": pct(shed, 99), "admitted_p99_ms": pct(admitted, 99),
              "recovery_s": back, "recovery_bound_ms": round(bound, 2)})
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
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--db-sync", choices=("full", "normal"), default="full")
    args = parser.parse_args()
    mine = preset("moderate", 1)
    graph = Router(mine).graph
    cells = [[int(r), int(c)] for r, c in graph.node_cells]
    types = [t.name for t in mine.fleet_types()]
    port = free_port()
    with tempfile.TemporaryDirectory() as folder:
        env = {**os.environ, "PITFLEET_TOKENS": f"bench:{TOKEN}:read,dispatch,admin"}
        log = Path(folder) / "service.log"
        server = subprocess.Popen([sys.executable, "-m", "pitfleet.cli", "serve", "--mine", "moderate",
                                   "--policy", "sptf", "--port", str(port), "--db", str(Path(folder) / "s.sqlite"),
                                   "--db-sync", args.db_sync],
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
