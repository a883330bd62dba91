"""Defects a reviewer found in ``pitfleet serve`` / ``pitfleet fms``: each test failed before its fix."""

from __future__ import annotations

import pytest

from pitfleet.errors import PitfleetError
from pitfleet.mine import preset
from pitfleet.serve.auth import load_tokens, parse_tokens
from pitfleet.serve.fms import FmsError, run_fms
from pitfleet.serve.state import mine_identity
from pitfleet.serve.store import Store, StoreError
from pitfleet.sim import SimConfig

from .conftest import ADMIN, DISPATCH, READ, auth, fleet_body


def test_a_db_of_one_mine_is_refused_for_another(tmp_path):
    db = tmp_path / "s.sqlite"
    moderate, difficult = preset("moderate", 1), preset("difficult", 1)
    Store(db, mine=mine_identity(moderate)).close()
    Store(db, mine=mine_identity(moderate.with_fleet_size(3))).close()  # the fleet is not the mine's identity
    with pytest.raises(StoreError, match=r"--db: .*s\.sqlite holds the logs of mine moderate-1; serve --mine "
                                         r"moderate or give another --db"):
        Store(db, mine=mine_identity(difficult))
    other = tmp_path / "t.sqlite"
    Store(other, mine=mine_identity(preset("moderate", 5))).close()
    with pytest.raises(StoreError, match="serve --mine moderate --test-set 5 or give another --db"):
        Store(other, mine=mine_identity(moderate))


def test_a_db_of_a_changed_mine_with_the_same_name_is_refused(tmp_path):
    import dataclasses

    db = tmp_path / "s.sqlite"
    mine = preset("moderate", 1)
    Store(db, mine=mine_identity(mine)).close()
    changed = dataclasses.replace(mine, description=mine.description + " (edited)")
    with pytest.raises(StoreError, match="its content changed"):
        Store(db, mine=mine_identity(changed))


def test_the_service_refuses_a_db_of_another_mine(make_client, small_mine, tmp_path):
    db = str(tmp_path / "s.sqlite")
    client = make_client(db=db)
    assert client.put("/v1/fleet", json=fleet_body(small_mine), headers=auth(DISPATCH)).status_code == 200
    client.__exit__(None, None, None)
    with pytest.raises(StoreError, match="holds the logs of mine moderate-1"):
        make_client(mine=preset("difficult", 1), db=db)


def test_one_token_under_two_names_is_refused():
    text = "map:reader-token-0123456789:read\nboss:reader-token-0123456789:read,dispatch,admin"
    with pytest.raises(PitfleetError, match="--tokens: entry 2 repeats the token of entry 1; give each name its "
                                            "own token"):
        parse_tokens(text, "\n", "--tokens")


def test_one_token_in_the_file_and_the_environment_is_refused(tmp_path):
    path = tmp_path / "tokens"
    path.write_text("map:reader-token-0123456789:read\n", encoding="utf-8")
    with pytest.raises(PitfleetError, match="a token is in both"):
        load_tokens(str(path), "boss:reader-token-0123456789:admin")


def test_whitespace_in_a_token_is_refused():
    with pytest.raises(PitfleetError, match=r"entry 1 \(map\) has whitespace in its token"):
        parse_tokens("map:reader token 0123456789:read", "\n", "--tokens")


def test_a_missing_tokens_file_names_tokens(tmp_path):
    with pytest.raises(PitfleetError, match=r"^--tokens: .*missing.* cannot be read"):
        load_tokens(str(tmp_path / "missing"), None)


def test_models_reports_the_mine_served(make_client, small_mine):
    body = make_client().get("/v1/models", headers=auth(READ)).json()
    assert (body["mine"], body["mine_digest"]) == mine_identity(small_mine)


def test_fms_with_another_mine_fails_before_replacing_the_fleet(ready_client, small_mine):
    before = ready_client.get("/v1/fleet", headers=auth(READ)).json()
    other = preset("moderate", 5).with_fleet_size(4)
    with pytest.raises(FmsError, match="--mine: the service serves moderate-1, not moderate-5"):
        run_fms(other, ready_client, ADMIN, SimConfig(hours=0.1))
    assert ready_client.get("/v1/fleet", headers=auth(READ)).json() == before


def test_an_illegal_override_is_refused_naming_site_or_route(ready_client, small_mine):
    dump = small_mine.dumps[0].symbol  # every truck is empty: a dump is not where it may go
    answer = ready_client.post("/v1/overrides", json={"truck_id": "truck_1", "site": dump}, headers=auth(ADMIN))
    assert answer.status_code == 422 and answer.json()["field"] == "site" and "empty" in answer.json()["detail"]
    loader = small_mine.loaders[0].symbol
    answer = ready_client.post("/v1/overrides", json={"truck_id": "truck_1", "site": loader, "route": 16},
                               headers=auth(ADMIN))
    assert answer.status_code == 422 and answer.json()["field"] == "route"
    assert ready_client.post("/v1/assignments", json={"truck_id": "truck_1"},
                             headers=auth(DISPATCH)).json()["source"] == "policy"


def test_an_override_that_became_illegal_says_so(ready_client, small_mine):
    loader = small_mine.loaders[0].symbol
    assert ready_client.post("/v1/overrides", json={"truck_id": "truck_1", "site": loader},
                             headers=auth(ADMIN)).status_code == 200
    service = ready_client.app.state.service
    service.fleet.engine.trucks[1].loaded = True  # the truck loaded since: a loader is no longer legal
    service.fleet.engine.trucks[1].material = small_mine.dumps[0].material
    answer = ready_client.post("/v1/assignments", json={"truck_id": "truck_1"}, headers=auth(DISPATCH)).json()
    assert answer["source"] != "override" and answer["reason"].startswith("override no longer legal: truck_1 is "
                                                                          "loaded")


def test_a_busy_port_and_an_unknown_host_are_flag_errors():
    import socket

    from pitfleet.cli.serve import _bind

    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen(1)
    try:
        with pytest.raises(PitfleetError, match=r"^--port: \d+ on 127\.0\.0\.1 is in use .*give another --port"):
            _bind("127.0.0.1", taken.getsockname()[1])
    finally:
        taken.close()
    with pytest.raises(PitfleetError, match=r"^--host: no-such-host\.invalid does not resolve"):
        _bind("no-such-host.invalid", 0)


def test_port_0_prints_the_port_bound(capsys, monkeypatch, tmp_path):
    import uvicorn

    from pitfleet.cli.main import main

    served = []
    monkeypatch.setattr(uvicorn.Server, "run", lambda self, sockets=None: served.extend(sockets or []))
    monkeypatch.delenv("PITFLEET_TOKENS", raising=False)
    code = main(["serve", "--mine", "simple", "--insecure-local", "--port", "0", "--db", str(tmp_path / "s.sqlite")])
    out = capsys.readouterr().out
    port = served[0].getsockname()[1]
    served[0].close()
    assert code == 0 and port != 0 and out.rstrip().endswith(f"http://127.0.0.1:{port}")


def _cli(capsys, *args: str) -> tuple[int, str]:
    from pitfleet.cli.main import main

    code = main(list(args))
    return code, capsys.readouterr().err


def test_a_missing_db_folder_names_db(capsys, monkeypatch, tmp_path):
    monkeypatch.delenv("PITFLEET_TOKENS", raising=False)
    code, err = _cli(capsys, "serve", "--mine", "simple", "--insecure-local", "--db", str(tmp_path / "no" / "s.db"))
    assert code == 2 and err.count("\n") == 1 and "--db: the folder of" in err and ".lock" not in err


def test_a_corrupt_checkpoint_gets_the_fix_of_a_corrupt_file(small_mine, tmp_path):
    from pitfleet.serve.policy import load_policy

    path = tmp_path / "bad.pt"
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(PitfleetError, match=r"^--policy: .*corrupt") as caught:
        load_policy(str(path), mine=small_mine)
    assert "of this shape" not in str(caught.value)


@pytest.mark.parametrize("token", [None, "wrong-token-0123456789"])
def test_fms_without_a_valid_token_names_token(make_client, small_mine, token):
    client = make_client()
    with pytest.raises(FmsError, match=r"^--token: .*(PITFLEET_TOKEN).* answered 401"):
        run_fms(small_mine, client, token, SimConfig(hours=0.1))


def test_fms_with_a_read_token_names_token(make_client, small_mine):
    with pytest.raises(FmsError, match=r"^--token: .*lacks a scope"):
        run_fms(small_mine, make_client(), READ, SimConfig(hours=0.1))


def test_fms_own_rule_is_checked_before_any_request(capsys):
    code, err = _cli(capsys, "fms", "--mine", "simple", "--url", "http://127.0.0.1:9", "--own-rule", "nope")
    assert code == 2 and "--own-rule: unknown dispatcher 'nope'" in err


def test_an_event_after_the_shift_is_refused_naming_time_s(make_client, small_mine):
    from .conftest import idle_event

    client = make_client()
    client.put("/v1/fleet", json={**fleet_body(small_mine), "hours": 1}, headers=auth(DISPATCH))
    answer = client.post("/v1/events", json={"events": [idle_event(small_mine, 0, 0, 3600.0),
                                                        idle_event(small_mine, 1, 0, 500000.0)]},
                         headers=auth(DISPATCH))
    assert answer.status_code == 422 and answer.json()["field"] == "events[1].time_s"
    assert client.get("/v1/fleet", headers=auth(READ)).json()["time_s"] == 0.0  # the batch changed nothing


def test_an_earlier_event_is_taken_and_the_clock_never_goes_back(ready_client, small_mine):
    from .conftest import idle_event

    ack = ready_client.post("/v1/events", json={"events": [idle_event(small_mine, 0, 1, 100.0)]},
                            headers=auth(DISPATCH)).json()
    assert ack["state_time_s"] == 100.0
    ack = ready_client.post("/v1/events", json={"events": [idle_event(small_mine, 1, 1, 50.0)]},
                            headers=auth(DISPATCH))
    assert ack.status_code == 200 and ack.json()["state_time_s"] == 100.0


@pytest.mark.parametrize(("state", "kind"), [("load", "dump"), ("queue_dump", "loader"), ("loading_event", "dump")])
def test_a_state_at_the_wrong_kind_of_site_is_refused(ready_client, small_mine, state, kind):
    site = (small_mine.dumps if kind == "dump" else small_mine.loaders)[0].symbol
    event = {"seq": 1, "time_s": 1.0, "truck_id": "truck_0", "site": site}
    event.update({"type": "load"} if state == "loading_event" else {"type": "state", "state": state})
    answer = ready_client.post("/v1/events", json={"events": [event]}, headers=auth(DISPATCH))
    assert answer.status_code == 422 and answer.json()["field"] == "events[0].site"


def test_a_json_body_without_the_json_content_type_is_415(ready_client):
    answer = ready_client.post("/v1/assignments", content=b'{"truck_id": "truck_0"}',
                               headers={**auth(DISPATCH), "Content-Type": "text/plain"})
    assert answer.status_code == 415 and answer.json()["field"] == "Content-Type"
    assert answer.headers["content-type"].startswith("application/problem+json")
    assert "application/json" in answer.json()["detail"]
    answer = ready_client.post("/v1/assignments", content=b'{"truck_id": "truck_0"}',
                               headers={**auth(DISPATCH), "Content-Type": "application/json; charset=utf-8"})
    assert answer.status_code == 200


@pytest.mark.parametrize(("path", "body", "field"), [
    ("/v1/assignments", {"truck_id": "truck_0", "deadline_ms": True}, "deadline_ms"),
    ("/v1/assignments", {"truck_id": "truck_0", "deadline_ms": "100"}, "deadline_ms"),
    ("/v1/fleet", {"trucks": [{"id": "a", "type": "x"}], "seed": True}, "seed"),
    ("/v1/events", {"events": [{"seq": "1", "time_s": 0, "type": "position", "truck_id": "truck_0"}]},
     "events[0].seq"),
    ("/v1/events", {"events": [{"seq": 1, "time_s": True, "type": "position", "truck_id": "truck_0"}]},
     "events[0].time_s"),
    ("/v1/events", {"events": [{"seq": 1, "time_s": 0, "type": "state", "truck_id": "truck_0", "loaded": "yes"}]},
     "events[0].loaded"),
])
def test_json_types_are_strict(ready_client, path, body, field):
    send = ready_client.put if path == "/v1/fleet" else ready_client.post
    answer = send(path, json=body, headers=auth(DISPATCH))
    assert answer.status_code == 422 and answer.json()["field"] == field


def test_a_repeated_key_is_refused_naming_it(ready_client):
    answer = ready_client.post("/v1/assignments", content=b'{"truck_id": "truck_0", "truck_id": "truck_1"}',
                               headers={**auth(DISPATCH), "Content-Type": "application/json"})
    assert answer.status_code == 400 and "'truck_id' is repeated" in answer.json()["detail"]


@pytest.mark.parametrize("path", ["/v1/health/live", "/v1/health/ready", "/", "/static/map.js", "/openapi.json"])
def test_head_answers_as_get_without_a_body(make_client, path):
    client = make_client()
    got = client.get(path)
    answer = client.head(path)
    assert answer.status_code == 200 == got.status_code and answer.content == b""
    assert answer.headers["content-type"] == got.headers["content-type"]
    assert answer.headers.get("content-length") == got.headers.get("content-length")


def test_head_keeps_auth(make_client):
    assert make_client().head("/v1/fleet").status_code == 401


class SlowFirstCall:
    """A policy whose first decision pays a lazy setup longer than any deadline (as a checkpoint's does)."""

    name = "slow-first"

    def __init__(self) -> None:
        self.calls = 0

    def reset(self, rng) -> None:
        pass

    def decide(self, view, trucks):
        import time

        from pitfleet.sim.state import Decision

        self.calls += 1
        if self.calls == 1:
            time.sleep(0.4)
        return {i: Decision(None) for i in trucks}


def test_a_checkpoint_is_warmed_up_before_it_serves(make_client, small_mine):
    import warnings

    from pitfleet.serve.app import ServiceConfig, create_app
    from pitfleet.serve.auth import TokenTable
    from pitfleet.serve.policy import LoadedPolicy

    from .conftest import TOKENS

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient

    policy = SlowFirstCall()
    config = ServiceConfig(mine=small_mine, policy=LoadedPolicy("slow-first", policy, kind="checkpoint",
                                                                version="test"),
                           tokens=TokenTable(parse_tokens(TOKENS, ";", "test")))
    with TestClient(create_app(config), raise_server_exceptions=False) as client:
        _check_warm(client, policy, small_mine)


def _check_warm(client, policy, small_mine) -> None:
    ready = client.get("/v1/health/ready").json()
    assert policy.calls == 1 and ready["warm_up"]["failed"] is None and ready["warm_up"]["ms"] >= 400
    from .conftest import idle_event

    client.put("/v1/fleet", json=fleet_body(small_mine), headers=auth(DISPATCH))
    events = [idle_event(small_mine, i, 0) for i in range(small_mine.n_trucks)]
    assert client.post("/v1/events", json={"events": events}, headers=auth(DISPATCH)).status_code == 200
    answer = client.post("/v1/assignments", json={"truck_id": "truck_0", "deadline_ms": 200},
                         headers=auth(DISPATCH)).json()
    assert answer["source"] == "policy" and answer["reason"] is None
