"""Load shedding under real overload: a real service on 127.0.0.1 (uvicorn in a thread), real sockets.

Bounded: a few hundred requests, each test a few seconds.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import pytest

from pitfleet.mine import preset
from pitfleet.serve.app import ServiceConfig, create_app
from pitfleet.serve.auth import TokenTable, parse_tokens
from pitfleet.serve.policy import load_policy

from .conftest import DISPATCH, TOKENS, auth, fleet_body, idle_event

OVERLOAD_CONNECTIONS = 32
REQUESTS_PER_CONNECTION = 3
SHED_AFTER_MS = 400
"""the lateness tests' threshold: far above what a loaded test machine adds, twice in a row"""
STALL_S = 0.8
"""a stall of the service's loop: twice the threshold"""

class Served:
    """A running service: its URL, its event loop, its Service."""

    def __init__(self, url: str, loop: asyncio.AbstractEventLoop, service: Any) -> None:
        self.url = url
        self.loop = loop
        self.service = service


@pytest.fixture
def serve(tmp_path) -> Iterator[Callable[..., Served]]:
    """Start a service (ServiceConfig overrides) with a registered 6-truck fleet, every truck reported."""
    import uvicorn

    servers: list[tuple[Any, threading.Thread]] = []

    def start(**overrides: Any) -> Served:
        mine = preset("moderate", 1).with_fleet_size(6)
        config = ServiceConfig(mine=mine, policy=load_policy("sptf", mine=mine),
                               tokens=TokenTable(parse_tokens(TOKENS, ";", "test")),
                               db=str(tmp_path / f"s{len(servers)}.sqlite"), **overrides)
        app = create_app(config)
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = int(sock.getsockname()[1])
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning",
                                               timeout_graceful_shutdown=2))
        loop = asyncio.new_event_loop()
        thread = threading.Thread(target=loop.run_until_complete, args=(server.serve(),), daemon=True)
        thread.start()
        servers.append((server, thread))
        deadline = time.monotonic() + 30
        while not server.started and time.monotonic() < deadline:
            time.sleep(0.05)
        assert server.started
        url = f"http://127.0.0.1:{port}"
        with httpx.Client(base_url=url, timeout=10.0) as client:
            assert client.put("/v1/fleet", json=fleet_body(mine), headers=auth(DISPATCH)).status_code == 200
            events = [idle_event(mine, i, 0) for i in range(mine.n_trucks)]
            assert client.post("/v1/events", json={"events": events}, headers=auth(DISPATCH)).status_code == 200
        return Served(url, loop, app.state.service)

    yield start
    for server, thread in servers:
        server.should_exit = True
        thread.join(timeout=10)


def assignment_ok(client: httpx.Client) -> bool:
    response = client.post("/v1/assignments", json={"truck_id": "truck_0"}, headers=auth(DISPATCH))
    return response.status_code == 200 and response.json()["site"] is not None


def recovers(url: str, within_s: float) -> float | None:
    """Seconds until health is ready and a normal assignment succeeds, or None if not within ``within_s``."""
    start = time.monotonic()
    with httpx.Client(base_url=url, timeout=5.0) as client:
        while time.monotonic() - start < within_s:
            if client.get("/v1/health/ready").status_code == 200 and assignment_ok(client):
                return time.monotonic() - start
            time.sleep(0.05)
    return None


def test_real_overload_is_shed_with_retry_after_and_the_service_recovers(serve):
    served = serve(max_inflight=3, shed_after_ms=0)

    async def overload() -> tuple[list[tuple[int, dict[str, str], bytes, float]], list[int]]:
        answers: list[tuple[int, dict[str, str], bytes, float]] = []
        health: list[int] = []
        limits = httpx.Limits(max_connections=OVERLOAD_CONNECTIONS + 2)
        async with httpx.AsyncClient(base_url=served.url, timeout=10.0, limits=limits) as client:
            async def one(k: int) -> None:
                for i in range(REQUESTS_PER_CONNECTION):
                    start = time.perf_counter()
                    if (k + i) % 2:
                        response = await client.post("/v1/assignments", json={"truck_id": f"truck_{k % 6}"},
                                                     headers=auth(DISPATCH))
                    else:  # a stale event: acknowledged as a duplicate, but it goes through the lock and a commit
                        response = await client.post("/v1/events", json={"events": [idle_event(
                            served.service.mine, k % 6, 0)]}, headers=auth(DISPATCH))
                    answers.append((response.status_code, dict(response.headers), response.content,
                                    time.perf_counter() - start))

            async def probe() -> None:  # health during the overload: never shed
                for _ in range(5):
                    health.append((await client.get("/v1/health/ready")).status_code)
                    await asyncio.sleep(0.02)

            await asyncio.gather(probe(), *(one(k) for k in range(OVERLOAD_CONNECTIONS)))
        return answers, health

    answers, health = asyncio.run(asyncio.wait_for(overload(), timeout=120))  # a bound, not a timing check
    statuses = [status for status, *_ in answers]
    assert len(answers) == OVERLOAD_CONNECTIONS * REQUESTS_PER_CONNECTION
    assert set(statuses) <= {200, 503}, sorted(set(statuses))  # shed or served, nothing else
    shed = [(headers, body) for status, headers, body, _ in answers if status == 503]
    assert len(shed) >= 5, statuses.count(200)  # real excess was refused ...
    assert statuses.count(200) >= 3  # ... and requests were still served
    for headers, body in shed:
        assert headers["retry-after"] == "1"
        assert headers["content-type"] == "application/problem+json"
        assert b"overloaded" in body
    assert health == [200] * 5
    assert served.service.metrics.shed_by["inflight"] == len(shed)
    took = recovers(served.url, within_s=5.0)
    assert took is not None, "not recovered within 5 s"


def stall_twice(loop: asyncio.AbstractEventLoop, seconds: float) -> None:
    """Block the service's event loop for ``seconds``, twice with 5 ms between: a loop that keeps running late."""
    def second() -> None:
        time.sleep(seconds)

    def first() -> None:
        time.sleep(seconds)
        loop.call_later(0.005, second)

    loop.call_soon_threadsafe(first)


def test_a_loop_that_keeps_running_late_sheds_new_requests_at_once_but_not_health(serve):
    served = serve(shed_after_ms=SHED_AFTER_MS)
    with httpx.Client(base_url=served.url, timeout=10.0) as client:
        assert assignment_ok(client)  # on time: served
        stall_twice(served.loop, STALL_S)
        time.sleep(STALL_S * 1.3)  # inside the second stall: the request waits in its socket, as under overload
        late = client.post("/v1/assignments", json={"truck_id": "truck_0"}, headers=auth(DISPATCH))
        assert late.status_code == 503 and late.headers["retry-after"] == "1", late.text
        assert "ms behind" in late.json()["detail"]
        assert served.service.metrics.shed_by["late"] == 1
        stall_twice(served.loop, STALL_S)
        time.sleep(STALL_S * 1.3)
        assert client.get("/v1/health/ready").status_code == 200  # health is never shed
    assert recovers(served.url, within_s=5.0) is not None


def test_one_stall_is_not_overload(serve):
    served = serve(shed_after_ms=SHED_AFTER_MS)
    with httpx.Client(base_url=served.url, timeout=10.0) as client:
        served.loop.call_soon_threadsafe(time.sleep, STALL_S)
        time.sleep(STALL_S / 3)  # sent during the stall: the loop is late once, not running late
        assert assignment_ok(client)
        assert served.service.metrics.shed == 0


def test_shed_settings_reach_the_service_and_are_bounded(capsys, monkeypatch, tmp_path):
    import uvicorn

    from pitfleet.cli import serve as cli_serve
    from pitfleet.cli.main import main
    from pitfleet.serve import app as app_module

    assert cli_serve.MAX_SHED_AFTER_MS == app_module.MAX_SHED_AFTER_MS  # the CLI keeps its own copy of the bound
    configs: list[ServiceConfig] = []
    real = app_module.create_app
    monkeypatch.setattr(app_module, "create_app", lambda config: configs.append(config) or real(config))
    monkeypatch.setattr(uvicorn.Server, "run", lambda self, sockets=None: [s.close() for s in sockets or []])
    monkeypatch.delenv("PITFLEET_TOKENS", raising=False)
    base = ["serve", "--mine", "simple", "--insecure-local", "--port", "0", "--db", str(tmp_path / "s.sqlite")]
    assert main([*base]) == 0
    assert main([*base, "--shed-after-ms", "250", "--max-inflight", "5"]) == 0
    assert [(c.shed_after_ms, c.max_inflight) for c in configs] == [(0, 16), (250, 5)]
    capsys.readouterr()
    for value, message in (("10001", "--shed-after-ms must be at most 10000, got 10001"),
                           ("-1", "--shed-after-ms must be 0 or more, got -1"),
                           ("fast", "--shed-after-ms must be a whole number, got 'fast'")):
        with pytest.raises(SystemExit) as exit_info:
            main([*base, "--shed-after-ms", value])
        err = capsys.readouterr().err
        assert exit_info.value.code == 2 and message in err and "Traceback" not in err
