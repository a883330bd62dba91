"""Fixtures of the service tests: a small mine, tokens, and an in-process service behind a TestClient."""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator
from typing import Any

import pytest

pytest.importorskip("fastapi", reason="the service needs the serve extra: pip install 'pitfleet[serve]'")

with warnings.catch_warnings():  # starlette's TestClient warns about its httpx backend; not ours to fix
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

from pitfleet.mine import preset
from pitfleet.mine.model import Mine
from pitfleet.serve.app import ServiceConfig, create_app
from pitfleet.serve.auth import TokenTable, parse_tokens
from pitfleet.serve.policy import load_policy

READ = "reader-token-0123456789"
DISPATCH = "fms-token-0123456789abc"
ADMIN = "admin-token-0123456789ab"
TOKENS = f"map:{READ}:read;fms:{DISPATCH}:read,dispatch;boss:{ADMIN}:read,dispatch,admin"


def auth(token: str) -> dict[str, str]:
    """The bearer header of a token."""
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture(scope="session")
def small_mine() -> Mine:
    """The moderate preset with 6 trucks."""
    return preset("moderate", 1).with_fleet_size(6)


@pytest.fixture
def make_client(small_mine: Mine) -> Iterator[Callable[..., TestClient]]:
    """Build a service (keyword overrides of ServiceConfig) and enter its TestClient; closed after the test."""
    clients: list[TestClient] = []

    def make(policy: Any = "sptf", mine: Mine | None = None, **overrides: Any) -> TestClient:
        overrides.setdefault("tokens", TokenTable(parse_tokens(TOKENS, ";", "test")))
        config = ServiceConfig(mine=mine or small_mine, policy=load_policy(policy, mine=mine or small_mine),
                               **overrides)
        client = TestClient(create_app(config), raise_server_exceptions=False)
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.__exit__(None, None, None)


def fleet_body(mine: Mine) -> dict[str, Any]:
    """A PUT /v1/fleet body of the mine's own fleet."""
    return {"trucks": [{"id": f"truck_{i}", "type": t.name} for i, t in enumerate(mine.fleet_types())]}


def start_cell(mine: Mine) -> list[int]:
    """A road cell every truck may report (the depot, else the first site)."""
    return list(mine.depot.cell if mine.depot is not None else mine.sites[0].cell)


def idle_event(mine: Mine, truck: int, seq: int, time_s: float = 0.0) -> dict[str, Any]:
    """An idle truck reporting where it stands."""
    return {"seq": seq, "time_s": time_s, "type": "state", "truck_id": f"truck_{truck}", "state": "idle",
            "cell": start_cell(mine), "loaded": False, "site": None}


@pytest.fixture
def ready_client(make_client: Callable[..., TestClient], small_mine: Mine) -> TestClient:
    """A service with the fleet registered and every truck reported idle at the start."""
    client = make_client()
    assert client.put("/v1/fleet", json=fleet_body(small_mine), headers=auth(DISPATCH)).status_code == 200
    events = [idle_event(small_mine, i, 0) for i in range(small_mine.n_trucks)]
    assert client.post("/v1/events", json={"events": events}, headers=auth(DISPATCH)).status_code == 200
    return client
