"""LP-flow dispatch in the spirit of industrial dispatch systems, and the mine's productivity upper bound.

Upper stage (once per mine and closure state): a linear program for the haulage flow, in trips per hour, on
every (loader, dump, route) path, maximising tons per hour subject to

- each loader's rate: bays x 3600 / (spot + load time of the fleet's mean payload) trips/h,
- each dump's rate: bays x 3600 / dump time, and its throughput limit / mean payload,
- the fleet: trips/h x cycle hours summed over paths <= trucks (a truck is busy for one cycle per trip),

with cycle = spot + load + loaded route + dump + fastest empty return, averaged over the fleet's truck types.
Solved with ``scipy.optimize.linprog`` (HiGHS); among the flows with the most tons it takes the one with the
fewest truck-hours (a second LP), so the plan uses the shortest cycles.

Real-time stage: an empty truck goes to the loader whose choice loses the fewest tons: arriving after the
loader needs its next truck idles the shovel (idle seconds x its dig rate), arriving before it makes the truck
wait (seconds x a truck's productivity); "needs its next truck" paces the loader at its LP flow. A loaded
truck takes the dump whose share of its loader's LP flow is most behind, by the route the LP uses most.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pitfleet.dispatch.heuristics import candidates, expected_wait_s, loader_trips_per_h, nearest
from pitfleet.errors import RouteError
from pitfleet.mine.model import Mine
from pitfleet.mine.routing import Router
from pitfleet.sim.state import WAIT, Decision
from pitfleet.sim.view import SimView


@dataclass(frozen=True)
class FlowPlan:
    """The LP's answer.

    Attributes:
        paths: (loader, dump, route index) of every path variable.
        trips_per_h: optimal flow on each path.
        cycle_s: fleet-mean cycle time of each path.
        tons_per_h: optimal productivity of the mine (no congestion, no breakdowns).
        payload_t: the fleet's mean payload.
        loader_rate: loader capacity, trips/h.
        binding: which constraints are tight: loader symbols, dump symbols and/or ``fleet``.
    """

    paths: list[tuple[str, str, int]]
    trips_per_h: np.ndarray
    cycle_s: np.ndarray
    tons_per_h: float
    payload_t: float
    loader_rate: dict[str, float]
    binding: list[str]

    def loader_flow(self, loader: str) -> float:
        """Planned trips/h out of a loader."""
        return float(sum(x for (lp, _, _), x in zip(self.paths, self.trips_per_h, strict=True) if lp == loader))


def solve_flow(mine: Mine, router: Router | None = None, k_routes: int = 3, trucks: int | None = None,
               closed_cells: frozenset = frozenset(), down: frozenset = frozenset()) -> FlowPlan:
    """Solve the haulage-flow LP of a mine (see the module docstring).

    Args:
        mine: a validated mine.
        router: its router (reused for route caches).
        k_routes: alternative loaded routes per loader-dump pair.
        trucks: fleet size to plan for (default: the mine's).
        closed_cells: road cells closed now.
        down: symbols of loaders that are broken down now (they get no flow).

    Returns:
        The optimal flow plan.
    """
    from scipy.optimize import linprog  # imported here: it costs 0.2 s, and `pitfleet simulate` rarely needs it

    router = router or Router(mine)
    fleet = mine.fleet_types()
    n_trucks = len(fleet) if trucks is None else trucks
    kinds = sorted({t.name: t for t in fleet}.values(), key=lambda t: t.name)
    weights = np.array([sum(1 for t in fleet if t.name == k.name) for k in kinds], dtype=float)
    weights /= weights.sum()
    payload = float(sum(t.payload_t for t in fleet) / len(fleet))
    graph = router.graph
    paths: list[tuple[str, str, int]] = []
    cycles: list[float] = []
    for loader in mine.loaders:
        if loader.symbol in down:
            continue
        a = graph.node_at(loader.cell)
        load_s = loader.spot_time_s + loader.load_time_s(payload)
        for dump in mine.dumps:
            if dump.material != loader.material:
                continue
            b = graph.node_at(dump.cell)
            per_kind = []
            for kind in kinds:
                try:
                    routes = router.routes(a, b, kind, True, k_routes, closed_cells)
                except RouteError:
                    routes = []
                back = router.travel_times_s(kind, False, closed_cells)[b, a]
                per_kind.append(([r.time_s for r in routes], back))
            n_routes = min(len(times) for times, _ in per_kind)
            for r in range(n_routes):
                mean_loaded = float(sum(w * times[r] for w, (times, _) in zip(weights, per_kind, strict=True)))
                mean_back = float(sum(w * back for w, (_, back) in zip(weights, per_kind, strict=True)))
                if not (math.isfinite(mean_loaded) and math.isfinite(mean_back)):
                    continue
                paths.append((loader.symbol, dump.symbol, r))
                cycles.append(load_s + mean_loaded + dump.dump_time_s + mean_back)
    loader_rate = {lp.symbol: loader_trips_per_h(lp, payload) for lp in mine.loaders}
    if not paths:
        return FlowPlan([], np.zeros(0), np.zeros(0), 0.0, payload, loader_rate, [])
    cycle = np.array(cycles)
    rows, bounds, names = [], [], []
    for symbol, rate in loader_rate.items():
        rows.append([1.0 if p[0] == symbol else 0.0 for p in paths])
        bounds.append(rate)
        names.append(symbol)
    for dump in mine.dumps:
        rate = dump.bays * 3600.0 / dump.dump_time_s if dump.dump_time_s > 0 else math.inf
        if dump.throughput_tph:
            rate = min(rate, dump.throughput_tph / payload)
        if math.isfinite(rate):
            rows.append([1.0 if p[1] == dump.symbol else 0.0 for p in paths])
            bounds.append(rate)
            names.append(dump.symbol)
    rows.append(list(cycle / 3600.0))
    bounds.append(float(n_trucks))
    names.append("fleet")
    a_ub, b_ub = np.array(rows), np.array(bounds)
    result = linprog(-payload * np.ones(len(paths)), A_ub=a_ub, b_ub=b_ub, bounds=(0, None), method="highs")
    if result.status != 0:
        raise RouteError(f"flow LP of {mine.name} failed: {result.message}")
    # Among the flows that deliver the most tons, take the one that needs the fewest truck-hours (the
    # shortest cycles), rather than whichever vertex the solver lands on.
    best_trips = float(-result.fun / payload)
    second = linprog(cycle / 3600.0, A_ub=np.vstack([a_ub, -np.ones(len(paths))]),
                     b_ub=np.append(b_ub, -best_trips * (1 - 1e-9)), bounds=(0, None), method="highs")
    if second.status == 0:
        result = second
    x = np.maximum(result.x, 0.0)
    slack = b_ub - a_ub @ x
    binding = [name for name, s, b in zip(names, slack, bounds, strict=True) if s <= 1e-6 * max(1.0, b)]
    return FlowPlan(paths, x, cycle, float(payload * x.sum()), payload, loader_rate, binding)


def upper_bound_tons(mine: Mine, hours: float, router: Router | None = None, trucks: int | None = None) -> float:
    """Tons a shift could deliver at the LP's flow with no congestion, queueing, breakdowns or start-up."""
    return solve_flow(mine, router, trucks=trucks).tons_per_h * hours


class LPDispatcher:
    """Two-stage LP-flow dispatch (see the module docstring)."""

    name = "lp_dispatch"

    def __init__(self, k_routes: int = 3) -> None:
        self.k_routes = k_routes
        self._plans: dict[tuple, tuple[Mine, FlowPlan]] = {}
        """flow plans by mine, closures and broken loaders (kept across shifts: one mine state, one plan)"""
        self._next_need: dict[str, float] = {}
        self._sent: dict[tuple[str, str], int] = {}

    def reset(self, rng: np.random.Generator) -> None:
        """Start a shift: forget pacing and counts (plans are kept per mine state)."""
        self._next_need = {}
        self._sent = {}

    def plan(self, view: SimView) -> FlowPlan:
        """The flow plan for the mine's current closures and broken loaders (solved once per such state), as a
        dispatch system re-optimises when equipment or roads change."""
        down = frozenset(lp.symbol for lp in view.mine.loaders if view.site(lp.symbol).broken)
        key = (id(view.mine), view.closed_cells, down)
        kept = self._plans.get(key)
        if kept is not None and kept[0] is view.mine:  # the mine itself, not another at a reused id
            return kept[1]
        plan = solve_flow(view.mine, view.router, self.k_routes, view.n_trucks, view.closed_cells, down)
        self._plans[key] = (view.mine, plan)
        return plan

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """Empty trucks by least lost tons, loaded trucks by flow deficit."""
        plan = self.plan(view)
        out: dict[int, Decision] = {}
        truck_rate = plan.payload_t / max(float(np.mean(plan.cycle_s)) if len(plan.cycle_s) else 1.0, 1.0)
        for index in trucks:
            truck = view.truck(index)
            legal = candidates(view, index)
            if not legal:
                out[index] = WAIT
                continue
            if truck.loaded:
                out[index] = self._dump_decision(view, index, plan, legal)
                continue
            best, best_loss, best_arrival = None, math.inf, 0.0
            for s in legal:
                flow = plan.loader_flow(s)
                travel = view.travel_time_s(index, s)
                arrival = view.time_s + travel
                site = view.site(s)
                # The loader is free for the next truck once its own backlog is worked off, and should not be fed
                # faster than its planned flow.
                backlog_free = view.time_s + travel + expected_wait_s(view, s, travel)
                need = max(self._next_need.get(s, -math.inf), backlog_free - 1e-9) if flow > 0 else math.inf
                if site.broken:
                    continue
                dig_rate = plan.payload_t * plan.loader_rate[s] / 3600.0  # t/s while digging
                if not math.isfinite(need):
                    loss = 1e9 + travel  # not in the plan: only if nothing else is reachable
                elif arrival >= need:
                    loss = (arrival - need) * dig_rate
                else:
                    loss = (need - arrival) * truck_rate
                if loss < best_loss:
                    best, best_loss, best_arrival = s, loss, arrival
            if best is None:
                best = nearest(view, index, legal)
            assert best is not None  # legal is not empty
            flow = plan.loader_flow(best)
            if flow > 0:
                start = max(best_arrival, self._next_need.get(best, -math.inf))
                # a bigger truck covers more of the planned tonnage: pace by tons, not by trips
                self._next_need[best] = start + 3600.0 / flow * truck.payload_t / plan.payload_t
            out[index] = Decision(best, 0)
        return out

    def _dump_decision(self, view: SimView, index: int, plan: FlowPlan, legal: list[str]) -> Decision:
        cell = view.truck(index).cell
        loader = next((lp.symbol for lp in view.mine.loaders if lp.cell == cell), None)
        flows: dict[str, float] = {}
        routes: dict[str, tuple[float, int]] = {}
        for (lp, dump, r), x in zip(plan.paths, plan.trips_per_h, strict=True):
            if lp == loader and dump in legal and x > 1e-9:
                flows[dump] = flows.get(dump, 0.0) + x
                if dump not in routes or x > routes[dump][0]:
                    routes[dump] = (x, r)
        if not flows:
            fallback = nearest(view, index, legal)
            assert fallback is not None  # legal is not empty
            return Decision(fallback, 0)
        assert loader is not None
        total_flow = sum(flows.values())
        sent = sum(self._sent.get((loader, d), 0) for d in flows)
        best = max(flows, key=lambda d: (flows[d] / total_flow * (sent + 1) - self._sent.get((loader, d), 0),
                                         -view.travel_time_s(index, d)))
        self._sent[(loader, best)] = self._sent.get((loader, best), 0) + 1
        route = routes[best][1]
        if route >= len(view.route_times_s(index, best)):
            route = 0
        return Decision(best, route)
