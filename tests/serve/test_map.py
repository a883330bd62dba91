"""The live map in a real headless Chromium (Debian's package, driven by Playwright; no browser download)."""

from __future__ import annotations

import json
import os
import shutil
import socket
import threading
import time
from pathlib import Path

import httpx
import pytest

from pitfleet.mine import preset
from pitfleet.serve.app import ServiceConfig, create_app
from pitfleet.serve.auth import TokenTable, parse_tokens
from pitfleet.serve.fms import run_fms
from pitfleet.serve.policy import load_policy
from pitfleet.sim import SimConfig

from .conftest import DISPATCH, READ, TOKENS

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
ARGS = ["--no-sandbox", "--disable-dev-shm-usage", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run"]

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (Debian: apt-get install chromium; .ci/run "
                       "installs it)"),
]


@pytest.fixture
def served(tmp_path):
    import uvicorn

    pytest.importorskip("playwright.sync_api", reason="the map test needs playwright (the dev extra)")
    mine = preset("simple", 1).with_fleet_size(6)
    config = ServiceConfig(mine=mine, policy=load_policy("sptf"), tokens=TokenTable(parse_tokens(TOKENS, ";", "t")),
                           stream_interval_s=0.2, db=str(tmp_path / "map.sqlite"))
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = int(sock.getsockname()[1])
    server = uvicorn.Server(uvicorn.Config(create_app(config), host="127.0.0.1", port=port, log_level="warning",
                                           timeout_graceful_shutdown=2))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.started
    url = f"http://127.0.0.1:{port}"
    fms_errors: list[BaseException] = []

    def drive() -> None:
        try:
            with httpx.Client(base_url=url, timeout=10.0) as client:
                run_fms(mine, client, DISPATCH, SimConfig(hours=1.0, seed=0), speed=240.0)
        except BaseException as err:
            fms_errors.append(err)

    fms = threading.Thread(target=drive, daemon=True)
    fms.start()
    yield url, mine
    failed_while_served = list(fms_errors)  # after this the FMS loses its service: that is the test ending
    server.should_exit = True
    thread.join(timeout=10)
    fms.join(timeout=20)
    assert not failed_while_served, failed_while_served


def test_the_map_loads_and_trucks_move_as_the_fms_runs(served, tmp_path):
    from playwright.sync_api import sync_playwright

    url, mine = served
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        try:
            # the page's CSP forbids eval, which Playwright's string predicates need: the test context lifts it
            context = browser.new_context(viewport={"width": 1200, "height": 800}, bypass_csp=True)
            page = context.new_page()
            page.goto(url, timeout=20_000)
            assert page.title() == "pitfleet live map"
            page.fill("#token", READ)
            page.click("#connect")
            trucks = mine.n_trucks
            page.wait_for_function(f"window.pitfleetMap.connected && Object.keys(window.pitfleetMap.trucks).length "
                                   f"== {trucks} && window.pitfleetMap.mine !== null", timeout=30_000)
            first = json.loads(page.evaluate("JSON.stringify(window.pitfleetMap)"))
            page.wait_for_function(f"window.pitfleetMap.time_s > {first['time_s'] + 120}", timeout=30_000)
            second = json.loads(page.evaluate("JSON.stringify(window.pitfleetMap)"))
            moved = [t for t in second["trucks"] if second["trucks"][t]["cell"] != first["trucks"][t]["cell"]]
            assert moved, (first["trucks"], second["trucks"])
            assert second["updates"] > first["updates"]
            assert page.evaluate("document.cookie") == ""  # the session cookie is HttpOnly
            page.wait_for_function("window.pitfleetMap.decisions.length > 0", timeout=30_000)
            shot = tmp_path / "map.png"
            page.screenshot(path=str(shot))
            assert shot.stat().st_size > 5_000
            if os.environ.get("PITFLEET_MAP_SCREENSHOT"):  # keep a copy for the guide
                shutil.copy(shot, os.environ["PITFLEET_MAP_SCREENSHOT"])
        finally:
            browser.close()
