"""The simulated fleet management system: a shift runs in the simulator, but every decision comes from the
service over HTTP (events first, then one assignment request per free truck).

With a deterministic dispatcher (or ``random``: the service seeds it as the simulator does), the same seed and
no decision window, the shift's KPIs equal those of ``pitfleet.sim.simulate`` in process exactly: the service
decides on a copy of exactly what the dispatcher reads in process.
"""

from __future__ import annotations

import math
import time
import uuid
from typing import Any

from pitfleet.errors import PitfleetError
from pitfleet.mine.model import Mine
from pitfleet.sim.engine import Engine, Truck
from pitfleet.sim.kpis import ShiftResult, shift_result
from pitfleet.sim.shift import make_engine
from pitfleet.sim.state import Decision, SimConfig, TruckState
from pitfleet.sim.view import SimView

BATCH = 2000
"""events per ``POST /v1/events`` (well inside the service's body limit)"""
RETRIES = 5
"""attempts per request on 429/503 or a dropped connection"""
RETRY_WAIT_MAX_S = 2.0
"""longest wait between attempts (``Retry-After`` is capped at this)"""

_TRAVEL = (TruckState.TRAVEL_EMPTY, TruckState.TRAVEL_LOADED)


class FmsError(PitfleetError):
    """The service refused a request or could not be reached."""


def truck_id(index: int) -> str:
    """The id the simulated FMS gives truck ``index``."""
    return f"truck_{index}"


def _snapshot(engine: Engine, truck: Truck) -> tuple[Any, ...]:
    edge = truck.hops[truck.hop_i][0] if truck.state in _TRAVEL and truck.hop_i < len(truck.hops) else -1
    return (truck.state.name.lower(), engine.position(truck), truck.loaded, truck.material, truck.destination,
            truck.eta_s, truck.fuel_l, int(edge))


class _Client:
    def __init__(self, client: Any, token: str | None) -> None:
        self.client = client
        self.headers = {"Authorization": f"Bearer {token}"} if token else {}

    def call(self, method: str, path: str, body: Any, headers: dict[str, str] | None = None) -> Any:
        import httpx

        last = ""
        for attempt in range(RETRIES):
            try:
                response = self.client.request(method, path, json=body, headers={**self.headers, **(headers or {})})
            except httpx.TransportError as err:
                last = f"{type(err).__name__}: {err}"
                time.sleep(min(RETRY_WAIT_MAX_S, 0.05 * 2**attempt))
                continue
            if response.status_code in (429, 503):
                last = response.text[:200]
                try:
                    wait = float(response.headers.get("Retry-After", "0.1"))
                except ValueError:
                    wait = 0.1
                time.sleep(min(RETRY_WAIT_MAX_S, max(0.01, wait)))
                continue
            if response.status_code in (401, 403):
                given = "the token of --token or PITFLEET_TOKEN" if self.headers else "no token (--token or " \
                    "PITFLEET_TOKEN)"
                why = "was refused" if response.status_code == 401 else "lacks a scope"
                raise FmsError(f"--token: {given} {why} ({method} {path} answered {response.status_code}); give a "
                               "token of the service's --tokens with the read and dispatch scopes")
            if response.status_code >= 400:
                try:
                    detail = response.json()
                    text = f"{detail.get('field') or ''}: {detail.get('detail')}"
                except ValueError:
                    text = response.text[:200]
                raise FmsError(f"--url: {method} {path} answered {response.status_code} ({text})")
            return response.json()
        raise FmsError(f"--url: {method} {path} failed {RETRIES} times ({last}); check that the service runs")


def run_fms(mine: Mine, client: Any, token: str | None = None, config: SimConfig | None = None,
            own_rule: str = "sptf", deadline_ms: int | None = None, stats: dict[str, Any] | None = None,
            speed: float | None = None) -> ShiftResult:
    """Run one shift whose decisions the service makes.

    Args:
        mine: the mine (the service must serve the same one).
        client: an ``httpx.Client`` with the service's ``base_url`` (a FastAPI ``TestClient`` works in-process).
        token: a bearer token with the dispatch and read scopes (None: the service runs ``--insecure-local``).
        config: the shift's settings (dispatch mode only).
        own_rule: the dispatcher the FMS uses itself when the service says so (shadow or off mode).
        deadline_ms: the deadline sent with each assignment request (None: the service's default).
        stats: if given, filled with counts: events, assignments, by source, seconds in requests.
        speed: simulated seconds per wall-clock second (None: as fast as the service answers), so a person
            can watch the live map.

    Returns:
        The shift's KPIs (policy named as the service reports it).

    Raises:
        FmsError: the service refused a request or could not be reached.
    """
    from pitfleet.dispatch import make_dispatcher

    config = config or SimConfig()
    if speed is not None and not (speed > 0 and math.isfinite(speed)):
        raise FmsError(f"speed: must be a positive number of simulated seconds per second, got {speed}")
    if config.mode != "dispatch":
        raise FmsError("mode: the simulated FMS runs dispatch mode only; drop --mode grid")
    rule = make_dispatcher(own_rule, "own_rule")  # before any request: a bad rule changes nothing
    http = _Client(client, token)
    engine = make_engine(mine, config)
    model = http.call("GET", "/v1/models", None)
    from pitfleet.serve.state import mine_identity

    name, digest = mine_identity(mine)
    if (model.get("mine"), model.get("mine_digest")) != (name, digest):  # before the fleet is replaced
        served = model.get("mine", "an unnamed mine")
        same = " (another version of it)" if served == name else ""
        raise FmsError(f"--mine: the service serves {served}{same}, not {name}; give the mine the service serves")
    trucks = [{"id": truck_id(t.index), "type": t.kind.name} for t in engine.trucks]
    fleet = http.call("PUT", "/v1/fleet", {"trucks": trucks, "seed": config.seed, "hours": config.hours})
    import numpy as np

    rule.reset(np.random.default_rng(engine.policy_seed))
    view = SimView(engine)
    sent: dict[int, tuple[Any, ...]] = {}
    seqs: dict[str, int] = {}
    broken = {symbol: False for symbol in engine.sites}
    closed = [0] * len(engine.closed)
    counts: dict[str, Any] = {"events": 0, "assignments": 0, "sources": {}, "request_s": 0.0}
    run = uuid.uuid4().hex[:12]

    def next_seq(stream: str) -> int:
        seqs[stream] = seqs.get(stream, -1) + 1
        return seqs[stream]

    wall_start = time.monotonic()
    while True:
        pending = engine.run_until_decision()
        if engine.done:
            break
        now = engine.now
        if speed is not None:
            ahead = now / speed - (time.monotonic() - wall_start)
            if ahead > 0:
                time.sleep(ahead)
        events: list[dict[str, Any]] = []
        for seg, count in enumerate(engine.closed):
            while closed[seg] != int(count):
                opening = closed[seg] > int(count)
                closed[seg] += -1 if opening else 1
                events.append({"seq": next_seq("road"), "time_s": now, "segment": seg,
                               "type": "road_opened" if opening else "road_closed"})
        for symbol, queue in engine.sites.items():
            if queue.broken != broken[symbol]:
                broken[symbol] = queue.broken
                events.append({"seq": next_seq(f"site:{symbol}"), "time_s": now, "site": symbol,
                               "type": "breakdown" if queue.broken else "repair"})
        deciding = set(pending)
        for truck in engine.trucks:
            snap = _snapshot(engine, truck)
            before = sent.get(truck.index)
            if before == snap and truck.index not in deciding:
                continue
            state, cell, loaded, material, site, eta, fuel, edge = snap
            kind = "position" if before == snap else "state"
            if before is not None and before[2] != loaded:
                kind = "load" if loaded else "dump"
            elif state == "broken" and (before is None or before[0] != "broken"):
                kind = "breakdown"
            elif before is not None and before[0] == "broken" and state != "broken":
                kind = "repair"
            sent[truck.index] = snap
            name = truck_id(truck.index)
            events.append({"seq": next_seq(name), "time_s": now, "type": kind, "truck_id": name, "state": state,
                           "cell": list(cell), "loaded": loaded, "material": material, "site": site,
                           "eta_s": eta if math.isfinite(eta) else None, "fuel_l": fuel, "edge": edge})
        start = time.perf_counter()
        for i in range(0, len(events), BATCH):
            http.call("POST", "/v1/events", {"events": events[i:i + BATCH]})
        counts["events"] += len(events)
        decisions: dict[int, Decision] = {}
        for index in pending:
            body: dict[str, Any] = {"truck_id": truck_id(index)}
            if deadline_ms is not None:
                body["deadline_ms"] = deadline_ms
            key = f"{run}-{fleet['fleet_id']}-{counts['assignments']}"
            answer = http.call("POST", "/v1/assignments", body, {"Idempotency-Key": key})
            counts["assignments"] += 1
            counts["sources"][answer["source"]] = counts["sources"].get(answer["source"], 0) + 1
            if answer["use_own_rule"]:
                decisions[index] = rule.decide(view, [index])[index]
            else:
                decisions[index] = Decision(answer["site"], int(answer["route"]))
        counts["request_s"] += time.perf_counter() - start
        try:
            engine.apply(decisions)
        except ValueError as err:
            raise FmsError(f"--url: the service's decision cannot be carried out ({err})") from None
    if stats is not None:
        stats.update(counts)
    return shift_result(engine, str(model["policy"]))
