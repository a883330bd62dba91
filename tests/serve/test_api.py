"""The service's API in process: auth and scopes, problem+json errors, limits, events, assignments."""

from __future__ import annotations

import json
import threading
import time

import numpy as np

from pitfleet.sim.state import Decision

from .conftest import ADMIN, DISPATCH, READ, auth, fleet_body, idle_event


def test_openapi_is_served_without_a_token_and_describes_the_api(make_client):
    client = make_client()
    schema = client.get("/openapi.json").json()
    for path in ("/v1/health/live", "/v1/health/ready", "/v1/models", "/v1/fleet", "/v1/events",
                 "/v1/assignments", "/v1/mode", "/v1/decisions", "/v1/stream", "/v1/session", "/metrics"):
        assert path in schema["paths"], path
    request = schema["components"]["schemas"]["AssignmentRequest"]
    assert request["additionalProperties"] is False and request["required"] == ["truck_id"]


def test_health_is_open_everything_else_needs_a_token(make_client):
    client = make_client()
    assert client.get("/v1/health/live").json() == {"status": "live"}
    ready = client.get("/v1/health/ready").json()
    assert ready["status"] == "ready" and ready["fleet"] is False
    assert client.get("/").status_code == 200
    for method, path in (("GET", "/v1/models"), ("GET", "/metrics"), ("POST", "/v1/assignments"),
                         ("GET", "/v1/decisions"), ("GET", "/v1/stream")):
        response = client.request(method, path)
        assert response.status_code == 401, path
        assert response.headers["content-type"] == "application/problem+json"
        assert response.headers["www-authenticate"].startswith("Bearer")
        assert response.json()["field"] == "Authorization"
    assert client.get("/v1/models", headers=auth("wrong-token-0123456789")).status_code == 401


def test_scopes_are_enforced(make_client, small_mine):
    client = make_client()
    response = client.put("/v1/fleet", json=fleet_body(small_mine), headers=auth(READ))
    assert response.status_code == 403 and "dispatch" in response.json()["detail"]
    assert client.post("/v1/mode", json={"mode": "shadow"}, headers=auth(DISPATCH)).status_code == 403
    assert client.post("/v1/mode", json={"mode": "shadow"}, headers=auth(ADMIN)).json() == {"mode": "shadow"}
    models = client.get("/v1/models", headers=auth(READ)).json()
    assert models["policy"] == "sptf" and models["fallback"] == "sptf" and models["kind"] == "dispatcher"


def test_malformed_bodies_are_4xx_naming_the_field_never_5xx(make_client):
    client = make_client()
    headers = {**auth(DISPATCH), "content-type": "application/json"}
    cases = [
        (b'{"truck_id": "truck_0", "deadline_ms": NaN}', 400, "body"),
        (b'{"truck_id": "truck_0", "deadline_ms": Infinity}', 400, "body"),
        (b'{"truck_id": "truck_0", "deadline_ms": -Infinity}', 400, "body"),
        (b'{"truck_id": "truck_0", "deadline_ms": 1e400}', 400, "body"),
        (b'{"truck_id": ', 400, "body"),
        (b'\xff\xfe', 400, "body"),
        (b"[" * 100 + b"]" * 100, 400, "body"),
        (b'{"truck_id": "truck_0", "extra": 1}', 422, "extra"),
        (b'{"truck_id": "truck_0", "deadline_ms": 0}', 422, "deadline_ms"),
        (b'{"deadline_ms": 5}', 422, "truck_id"),
        (b'{"truck_id": "a b"}', 422, "truck_id"),
        (b'"just a string"', 422, "body"),
    ]
    for body, status, field in cases:
        response = client.post("/v1/assignments", content=body, headers=headers)
        assert response.status_code == status, (body, response.text)
        assert response.headers["content-type"] == "application/problem+json"
        assert response.json()["field"] == field, (body, response.json())
    nan_fleet = b'{"trucks": [{"id": "t", "type": "x"}], "hours": NaN}'
    assert client.put("/v1/fleet", content=nan_fleet, headers=headers).status_code == 400


def test_bodies_over_one_mib_are_refused(make_client):
    client = make_client()
    big = b'{"events": [' + b" " * (1 << 20) + b"]}"
    response = client.post("/v1/events", content=big, headers={**auth(DISPATCH), "content-type": "application/json"})
    assert response.status_code == 413 and response.json()["field"] == "body"

    def chunks():  # no Content-Length: the guard counts the bytes as they come
        for _ in range(20):
            yield b" " * 65536

    response = client.post("/v1/events", content=chunks(), headers=auth(DISPATCH))
    assert response.status_code == 413


def test_events_unknown_truck_site_and_out_of_order_sequences(ready_client, small_mine):
    client = ready_client
    def post(events):
        return client.post("/v1/events", json={"events": events}, headers=auth(DISPATCH))
    bad = idle_event(small_mine, 0, 1)
    bad["truck_id"] = "truck_99"
    response = post([idle_event(small_mine, 1, 1), bad])
    assert response.status_code == 422 and response.json()["field"] == "events[1].truck_id"
    bad = idle_event(small_mine, 0, 1)
    bad["site"] = "ZZ"
    assert post([bad]).json()["field"] == "events[0].site"
    bad = idle_event(small_mine, 0, 1)
    bad["cell"] = [10_000, 0]
    assert post([bad]).json()["field"] == "events[0].cell"
    # duplicates are skipped, a lower unseen sequence number is refused
    ack = post([idle_event(small_mine, 0, 5), idle_event(small_mine, 0, 5), idle_event(small_mine, 0, 0)]).json()
    assert ack["accepted"] == 1 and ack["duplicates"] == 2
    response = post([idle_event(small_mine, 0, 3)])
    assert response.status_code == 409 and response.json()["field"] == "events[0].seq"
    assert client.post("/v1/assignments", json={"truck_id": "nope"}, headers=auth(DISPATCH)).json()["field"] \
        == "truck_id"


def test_a_refused_batch_changes_nothing(ready_client, small_mine):
    client = ready_client
    good = idle_event(small_mine, 0, 7, time_s=50.0)
    bad = idle_event(small_mine, 1, 7)
    bad["truck_id"] = "ghost"
    assert client.post("/v1/events", json={"events": [good, bad]}, headers=auth(DISPATCH)).status_code == 422
    assert client.get("/v1/fleet", headers=auth(READ)).json()["time_s"] == 0.0
    assert client.post("/v1/events", json={"events": [good]}, headers=auth(DISPATCH)).json()["accepted"] == 1


def test_assignment_answers_site_route_source_version_and_age(ready_client):
    answer = ready_client.post("/v1/assignments", json={"truck_id": "truck_0"}, headers=auth(DISPATCH)).json()
    assert answer["source"] == "policy" and answer["site"] is not None and answer["route"] == 0
    assert answer["policy"] == "sptf" and answer["policy_version"].endswith("sptf")
    assert answer["state_age_ms"] >= 0 and answer["eta_s"] > 0 and answer["use_own_rule"] is False


def test_idempotency_key_replays_the_identical_decision(ready_client):
    headers = {**auth(DISPATCH), "Idempotency-Key": "k-1"}
    first = ready_client.post("/v1/assignments", json={"truck_id": "truck_0"}, headers=headers)
    again = ready_client.post("/v1/assignments", json={"truck_id": "truck_0"}, headers=headers)
    assert again.json() == first.json() and again.headers["idempotent-replayed"] == "true"
    other = ready_client.post("/v1/assignments", json={"truck_id": "truck_1"}, headers=headers)
    assert other.status_code == 422 and other.json()["field"] == "Idempotency-Key"
    decisions = ready_client.get("/v1/decisions", headers=auth(READ)).json()["decisions"]
    assert [d["decision_id"] for d in decisions] == [first.json()["decision_id"]]


def test_modes_and_manual_override(ready_client, small_mine):
    client = ready_client
    client.post("/v1/mode", json={"mode": "shadow"}, headers=auth(ADMIN))
    answer = client.post("/v1/assignments", json={"truck_id": "truck_0"}, headers=auth(DISPATCH)).json()
    assert answer["use_own_rule"] is True and answer["source"] == "policy" and answer["site"] is not None
    client.post("/v1/mode", json={"mode": "off"}, headers=auth(ADMIN))
    answer = client.post("/v1/assignments", json={"truck_id": "truck_0"}, headers=auth(DISPATCH)).json()
    assert answer["source"] == "off" and answer["site"] is None and answer["use_own_rule"] is True
    assert client.post("/v1/mode", json={"mode": "sideways"}, headers=auth(ADMIN)).json()["field"] == "mode"
    client.post("/v1/mode", json={"mode": "active"}, headers=auth(ADMIN))
    loader = small_mine.loaders[-1].symbol
    assert client.post("/v1/overrides", json={"truck_id": "truck_2", "site": loader},
                       headers=auth(ADMIN)).status_code == 200
    answer = client.post("/v1/assignments", json={"truck_id": "truck_2"}, headers=auth(DISPATCH)).json()
    assert answer["source"] == "override" and answer["site"] == loader
    answer = client.post("/v1/assignments", json={"truck_id": "truck_2"}, headers=auth(DISPATCH)).json()
    assert answer["source"] == "policy"  # an override is for the next assignment only
    since = client.get("/v1/decisions?since=2", headers=auth(READ)).json()
    assert [d["decision_id"] for d in since["decisions"]] == [3, 4] and since["next"] == 4


class Raising:
    name = "raising"

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def decide(self, view, trucks):
        raise RuntimeError("boom")


class Hanging:
    name = "hanging"

    def __init__(self) -> None:
        self.release = threading.Event()

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def decide(self, view, trucks):
        self.release.wait(timeout=5.0)  # bounded, so the test never hangs
        return {i: Decision(None) for i in trucks}


def test_a_raising_policy_is_answered_by_the_fallback(make_client, small_mine):
    client = make_client(Raising())
    client.put("/v1/fleet", json=fleet_body(small_mine), headers=auth(DISPATCH))
    client.post("/v1/events", json={"events": [idle_event(small_mine, 0, 0)]}, headers=auth(DISPATCH))
    answer = client.post("/v1/assignments", json={"truck_id": "truck_0"}, headers=auth(DISPATCH)).json()
    assert answer["source"] == "fallback" and answer["reason"] == "policy raised RuntimeError"
    assert answer["site"] is not None
    assert 'pitfleet_fallbacks_total{reason="policy raised RuntimeError"} 1' in \
        client.get("/metrics", headers=auth(READ)).text


def test_a_hanging_policy_is_answered_by_the_fallback_before_the_deadline(make_client, small_mine):
    policy = Hanging()
    client = make_client(policy)
    client.put("/v1/fleet", json=fleet_body(small_mine), headers=auth(DISPATCH))
    client.post("/v1/events", json={"events": [idle_event(small_mine, 0, 0)]}, headers=auth(DISPATCH))
    try:
        for deadline_ms, reason in ((80, "deadline"), (80, "policy busy"), (30, "policy busy")):
            start = time.perf_counter()
            answer = client.post("/v1/assignments", json={"truck_id": "truck_0", "deadline_ms": deadline_ms},
                                 headers=auth(DISPATCH)).json()
            took_ms = (time.perf_counter() - start) * 1000.0
            assert answer["source"] == "fallback" and answer["reason"] == reason and answer["site"] is not None
            assert answer["latency_ms"] < deadline_ms, answer  # the service's own clock: answered in time
            assert took_ms < deadline_ms + 500  # and the client got it soon after (a loaded machine is slow)
        # events still flow while the policy hangs
        assert client.post("/v1/events", json={"events": [idle_event(small_mine, 1, 0)]},
                           headers=auth(DISPATCH)).status_code == 200
    finally:
        policy.release.set()


def test_stale_state_goes_to_the_fallback(make_client, small_mine):
    client = make_client(stale_after_s=0.001)
    client.put("/v1/fleet", json=fleet_body(small_mine), headers=auth(DISPATCH))
    client.post("/v1/events", json={"events": [idle_event(small_mine, 0, 0)]}, headers=auth(DISPATCH))
    time.sleep(0.01)
    answer = client.post("/v1/assignments", json={"truck_id": "truck_0"}, headers=auth(DISPATCH)).json()
    assert answer["source"] == "fallback" and answer["reason"] == "stale state"


def test_overload_is_shed_with_retry_after(make_client):
    client = make_client(max_inflight=0)
    response = client.get("/v1/models", headers=auth(READ))
    assert response.status_code == 503 and response.headers["retry-after"] == "1"
    assert client.get("/v1/health/live").status_code == 200  # health is never shed


def test_metrics_count_requests_latency_and_decisions(ready_client):
    ready_client.post("/v1/assignments", json={"truck_id": "truck_0"}, headers=auth(DISPATCH))
    text = ready_client.get("/metrics", headers=auth(READ)).text
    assert 'pitfleet_requests_total{method="POST",route="/v1/assignments",status="200"} 1' in text
    assert 'pitfleet_request_seconds_bucket{route="/v1/assignments",le="+Inf"} 1' in text
    assert 'pitfleet_decisions_total{source="policy"} 1' in text


def test_restart_rebuilds_the_fleet_state_from_the_database(make_client, small_mine, tmp_path):
    db = str(tmp_path / "service.sqlite")
    client = make_client(db=db)
    client.put("/v1/fleet", json=fleet_body(small_mine), headers=auth(DISPATCH))
    events = [idle_event(small_mine, i, 0, time_s=12.5) for i in range(small_mine.n_trucks)]
    client.post("/v1/events", json={"events": events}, headers=auth(DISPATCH))
    decided = client.post("/v1/assignments", json={"truck_id": "truck_1"},
                          headers={**auth(DISPATCH), "Idempotency-Key": "again"}).json()
    before = client.get("/v1/fleet", headers=auth(READ)).json()
    again = make_client(db=db)  # a second service on the same file: what a restart sees
    assert again.get("/v1/fleet", headers=auth(READ)).json() == before
    assert again.get("/v1/decisions", headers=auth(READ)).json()["decisions"] == [decided]
    replay = again.post("/v1/assignments", json={"truck_id": "truck_1"},
                        headers={**auth(DISPATCH), "Idempotency-Key": "again"})
    assert replay.json() == decided
    ack = again.post("/v1/events", json={"events": events}, headers=auth(DISPATCH)).json()
    assert ack == {"accepted": 0, "duplicates": small_mine.n_trucks, "state_time_s": 12.5}


def test_the_logs_are_append_only(make_client, small_mine, tmp_path):
    import sqlite3

    import pytest

    db = str(tmp_path / "service.sqlite")
    client = make_client(db=db)
    client.put("/v1/fleet", json=fleet_body(small_mine), headers=auth(DISPATCH))
    client.post("/v1/events", json={"events": [idle_event(small_mine, 0, 0)]}, headers=auth(DISPATCH))
    con = sqlite3.connect(db)
    for statement in ("DELETE FROM events", "UPDATE events SET seq = 9", "DELETE FROM fleets"):
        with pytest.raises(sqlite3.DatabaseError, match="append-only"):
            con.execute(statement)
    con.close()


def test_session_cookie_opens_the_stream(ready_client):
    client = ready_client
    assert client.post("/v1/session").status_code == 401
    response = client.post("/v1/session", headers=auth(READ))
    assert response.status_code == 200
    cookie = response.headers["set-cookie"]
    assert "pitfleet_session=" in cookie and "HttpOnly" in cookie and "SameSite=strict" in cookie
    with client.stream("GET", "/v1/stream?limit=2") as stream:  # the cookie the client now holds
        assert stream.status_code == 200
        text = "".join(stream.iter_text())
    kinds = [line.split(": ", 1)[1] for line in text.splitlines() if line.startswith("event: ")]
    assert kinds == ["mine", "state"]
    state = json.loads([line for line in text.splitlines() if line.startswith("data: ")][1][6:])
    assert len(state["trucks"]) == 6 and {"tons", "decisions"} <= set(state["kpis"])
    client.cookies.clear()
    assert client.get("/v1/stream?limit=1").status_code == 401


class Slow:
    name = "slow"

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def decide(self, view, trucks):
        time.sleep(0.2)
        return {i: Decision(None) for i in trucks}


def test_the_same_idempotency_key_sent_twice_at_once_gives_one_decision(make_client, small_mine):
    client = make_client(Slow())
    client.put("/v1/fleet", json=fleet_body(small_mine), headers=auth(DISPATCH))
    client.post("/v1/events", json={"events": [idle_event(small_mine, 0, 0)]}, headers=auth(DISPATCH))
    answers: list = []

    def ask() -> None:
        answers.append(client.post("/v1/assignments", json={"truck_id": "truck_0", "deadline_ms": 2000},
                                   headers={**auth(DISPATCH), "Idempotency-Key": "twice"}))

    threads = [threading.Thread(target=ask) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=10)
    assert [a.status_code for a in answers] == [200, 200]
    assert answers[0].json() == answers[1].json()
    assert len(client.get("/v1/decisions", headers=auth(READ)).json()["decisions"]) == 1


def test_a_failed_commit_is_not_acknowledged_and_stops_the_service(ready_client, small_mine, monkeypatch):
    import sqlite3

    service = ready_client.app.state.service

    def disk_full(*args, **kwargs):
        raise sqlite3.OperationalError("database or disk is full")

    monkeypatch.setattr(service.store, "append_events", disk_full)
    response = ready_client.post("/v1/events", json={"events": [idle_event(small_mine, 0, 1)]},
                                 headers=auth(DISPATCH))
    assert response.status_code == 503 and "not acknowledged" in response.json()["detail"]
    assert ready_client.get("/v1/health/ready").status_code == 503
    assert ready_client.post("/v1/assignments", json={"truck_id": "truck_0"},
                             headers=auth(DISPATCH)).status_code == 503
