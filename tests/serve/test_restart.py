"""``kill -9`` of a real service under load, then a restart on the same database: nothing acknowledged is lost."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from pitfleet.mine import preset

from .conftest import DISPATCH, READ, TOKENS, auth, fleet_body, idle_event

START_TIMEOUT_S = 90.0  # importing torch and FastAPI on a loaded machine takes a while


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def start(db: Path, port: int, log: Path) -> subprocess.Popen:
    env = {**os.environ, "PITFLEET_TOKENS": TOKENS}
    process = subprocess.Popen(
        [sys.executable, "-m", "pitfleet.cli", "serve", "--mine", "simple", "--host", "127.0.0.1",
         "--port", str(port), "--db", str(db)], env=env, stdout=log.open("ab"), stderr=subprocess.STDOUT)
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise AssertionError(f"the service exited with {process.returncode}: {log.read_text()[-2000:]}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/v1/health/ready", timeout=1.0).status_code == 200:
                return process
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    process.kill()
    raise AssertionError(f"the service did not become ready in {START_TIMEOUT_S:g} s")


@pytest.mark.slow
def test_kill_9_mid_load_then_restart_loses_no_acknowledged_event_or_decision(tmp_path):
    mine = preset("simple", 1)
    db, log, port = tmp_path / "service.sqlite", tmp_path / "service.log", free_port()
    process = start(db, port, log)
    url = f"http://127.0.0.1:{port}"
    acked_events: list[dict] = []
    acked_decisions: list[dict] = []
    stop = threading.Event()
    try:
        with httpx.Client(base_url=url, timeout=5.0) as client:
            assert client.put("/v1/fleet", json=fleet_body(mine), headers=auth(DISPATCH)).status_code == 200

            def load() -> None:
                seq = 0
                while not stop.is_set() and seq < 5000:
                    seq += 1
                    batch = [idle_event(mine, i, seq, time_s=float(seq)) for i in range(mine.n_trucks)]
                    try:
                        response = client.post("/v1/events", json={"events": batch}, headers=auth(DISPATCH))
                        if response.status_code == 200:
                            acked_events.extend(batch)
                        response = client.post("/v1/assignments", json={"truck_id": "truck_0"},
                                               headers=auth(DISPATCH))
                        if response.status_code == 200:
                            acked_decisions.append(response.json())
                    except httpx.TransportError:
                        return  # the service is gone: whatever was not answered was not acknowledged

            worker = threading.Thread(target=load, daemon=True)
            worker.start()
            deadline = time.monotonic() + 30.0
            while len(acked_decisions) < 20 and time.monotonic() < deadline:
                time.sleep(0.01)
            os.kill(process.pid, signal.SIGKILL)  # mid-load
            process.wait(timeout=10)
            stop.set()
            worker.join(timeout=10)
        assert len(acked_decisions) >= 20
        process = start(db, port, log)
        with httpx.Client(base_url=url, timeout=10.0) as client:
            state = client.get("/v1/fleet", headers=auth(READ)).json()
            assert state["time_s"] >= acked_events[-1]["time_s"]
            # every acknowledged event is in the log: sent again, each one is a duplicate
            for i in range(0, len(acked_events), 1000):
                ack = client.post("/v1/events", json={"events": acked_events[i:i + 1000]}, headers=auth(DISPATCH))
                assert ack.json()["accepted"] == 0, ack.json()
            logged = client.get("/v1/decisions?limit=10000", headers=auth(READ)).json()["decisions"]
            ids = {d["decision_id"]: d for d in logged}
            for decision in acked_decisions:
                assert ids[decision["decision_id"]] == decision
    finally:
        stop.set()
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()


def test_sigterm_is_a_clean_stop_with_status_0(tmp_path):
    db, log, port = tmp_path / "service.sqlite", tmp_path / "service.log", free_port()
    process = start(db, port, log)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as client:
            assert client.put("/v1/fleet", json=fleet_body(preset("simple", 1)),
                              headers=auth(DISPATCH)).status_code == 200
            before = client.get("/v1/fleet", headers=auth(READ)).json()
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=30) == 0, log.read_text()[-2000:]  # not death by the signal (-15, 143)
    finally:
        if process.poll() is None:
            process.kill()
    text = log.read_text()
    assert "stopped (SIGTERM)" in text and "Traceback" not in text, text[-2000:]
    assert not (tmp_path / "service.sqlite-wal").exists() or (tmp_path / "service.sqlite-wal").stat().st_size == 0
    process = start(db, port, log)  # and the database opens again with the fleet it had
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as client:
            assert client.get("/v1/fleet", headers=auth(READ)).json() == before
    finally:
        process.send_signal(signal.SIGTERM)
        process.wait(timeout=30)
