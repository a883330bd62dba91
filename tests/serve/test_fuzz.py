"""Malformed requests generated from the service's OpenAPI schema (hypothesis): never a 5xx."""

from __future__ import annotations

import json
import warnings
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pitfleet.mine import preset
from pitfleet.serve.app import ServiceConfig, create_app
from pitfleet.serve.auth import TokenTable, parse_tokens
from pitfleet.serve.policy import load_policy

from .conftest import ADMIN, TOKENS, auth, fleet_body, idle_event

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

EXAMPLES = 300
BAD_LIMITS = ("NaN", "-1", "1e999", "99999999999999999999999", "", "\u0000")

scalars = st.one_of(st.none(), st.booleans(), st.integers(min_value=-(2**70), max_value=2**70),
                    st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=40))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                      st.dictionaries(st.text(max_size=10), inner, max_size=4)),
                      max_leaves=12)
# literals json.dumps would never write, spliced into otherwise valid bodies
bad_literals = st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999", "-1e999", "9" * 5000, '"\\ud800"',
                                "[" * 50, "{", "tru", "0x10", "01", "'x'", ".5"])


def _resolve(schema: dict[str, Any], root: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in schema:
        schema = root["components"]["schemas"][schema["$ref"].rsplit("/", 1)[1]]
    return schema


def valid_bodies(mine) -> dict[str, Any]:
    return {
        "/v1/fleet": fleet_body(mine),
        "/v1/events": {"events": [idle_event(mine, 0, 1)]},
        "/v1/assignments": {"truck_id": "truck_0", "deadline_ms": 50},
        "/v1/mode": {"mode": "active"},
        "/v1/overrides": {"truck_id": "truck_0", "site": mine.loaders[0].symbol},
    }


def mutate(draw: Any, body: Any, schema: dict[str, Any], root: dict[str, Any]) -> bytes:
    """A malformed variant of a valid body: a field dropped, added, retyped, or a bad literal spliced in."""
    how = draw(st.sampled_from(["drop", "extra", "retype", "literal", "random", "bytes", "deep"]))
    if how == "bytes":
        return draw(st.binary(max_size=200))
    if how == "random":
        return json.dumps(draw(values)).encode()
    if how == "deep":
        depth = draw(st.integers(min_value=30, max_value=3000))
        return b"[" * depth + b"]" * depth
    body = json.loads(json.dumps(body))
    target, target_schema = body, _resolve(schema, root)
    # walk into a nested object now and then (events[0], trucks[0])
    if isinstance(target, dict) and draw(st.booleans()):
        for key, value in target.items():
            if isinstance(value, list) and value and isinstance(value[0], dict):
                items = _resolve(target_schema.get("properties", {}).get(key, {}).get("items", {}), root)
                target, target_schema = value[0], items
                break
    if not isinstance(target, dict):
        return json.dumps(draw(values)).encode()
    keys = sorted(target) or ["x"]
    key = draw(st.sampled_from(keys))
    if how == "drop":
        target.pop(key, None)
    elif how == "extra":
        target[draw(st.text(min_size=1, max_size=12))] = draw(values)
    elif how == "retype":
        target[key] = draw(values)
    else:
        marker = "__BAD__"
        target[key] = marker
        return json.dumps(body).replace(f'"{marker}"', draw(bad_literals)).encode()
    return json.dumps(body).encode()


@pytest.mark.slow
def test_malformed_requests_from_the_openapi_schema_never_get_a_5xx():
    mine = preset("simple", 1)
    config = ServiceConfig(mine=mine, policy=load_policy("sptf"),
                           tokens=TokenTable(parse_tokens(TOKENS, ";", "test")), deadline_ms=100)
    seen: dict[int, int] = {}
    with TestClient(create_app(config), raise_server_exceptions=False) as client:
        client.put("/v1/fleet", json=fleet_body(mine), headers=auth(ADMIN))
        client.post("/v1/events", json={"events": [idle_event(mine, 0, 0)]}, headers=auth(ADMIN))
        root = client.get("/openapi.json").json()
        operations = []
        for path, methods in root["paths"].items():
            for method, operation in methods.items():
                body = operation.get("requestBody", {}).get("content", {}).get("application/json", {})
                params = [p for p in operation.get("parameters", []) if p["in"] in ("query", "header")]
                operations.append((path, method.upper(), body.get("schema"), params))
        bodies = valid_bodies(mine)
        assert {path for path, _, schema, _ in operations if schema} == set(bodies)

        @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        @given(st.data())
        def fuzz(data: Any) -> None:
            path, method, schema, params = data.draw(st.sampled_from(operations))
            headers = dict(auth(ADMIN))
            query: dict[str, str] = {}
            for param in params:
                if data.draw(st.booleans()):
                    raw = data.draw(st.one_of(st.text(max_size=30), st.sampled_from(BAD_LIMITS)))
                    if param["in"] == "query":
                        query[param["name"]] = raw
                    elif raw.isprintable() and raw.isascii():
                        headers[param["name"]] = raw
            content = None
            if schema is not None:
                content = mutate(data.draw, bodies[path], schema, root)
                headers["content-type"] = data.draw(st.sampled_from(
                    ["application/json", "application/json", "text/plain", "application/x-www-form-urlencoded"]))
            if path == "/v1/stream" and query.get("limit") not in BAD_LIMITS:
                query["limit"] = "1"  # the stream ends after its first message (a valid limit could wait forever)
            response = client.request(method, path, params=query, content=content, headers=headers)
            seen[response.status_code] = seen.get(response.status_code, 0) + 1
            assert response.status_code < 500, (method, path, query, content, response.text)
            if response.status_code >= 400:
                assert response.headers["content-type"] == "application/problem+json", response.text

        fuzz()
    assert sum(seen.values()) >= 200
    assert sum(n for status, n in seen.items() if 400 <= status < 500) >= 100, seen
