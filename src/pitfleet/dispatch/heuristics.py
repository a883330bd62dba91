"""Heuristic dispatchers a mine's fleet system would run: fixed allocation, shortest queue, SPTF, MTCT,
auction and congestion-aware routing. Each sees only the ``SimView`` (what a fleet system knows).

Shared estimate (``expected_wait_s``): the wait a truck arriving at a site in ``travel`` seconds faces, from
a first-come-first-served replay of the trucks in service, queued, and inbound ahead of it over the bays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pitfleet.mine.sites import LoadingPoint
from pitfleet.sim.queueing import bay_free_times
from pitfleet.sim.state import WAIT, Decision
from pitfleet.sim.view import SimView


def expected_wait_s(view: SimView, symbol: str, travel_s: float, extra_trucks: int = 0) -> float:
    """Expected queueing time at a site for a truck arriving in ``travel_s`` seconds.

    A small first-come-first-served replay over the site's bays: trucks in service free their bay after half
    a nominal service on average, queued trucks go next, then inbound trucks that arrive before this one (in
    ETA order) and ``extra_trucks`` more (trucks just sent there in the same round, arriving now).
    """
    site = view.site(symbol)
    if site.broken:
        return math.inf
    now = view.time_s
    arrival = now + travel_s
    ahead = [now] * (site.queue + extra_trucks) + [eta for eta in view.inbound_etas_s(symbol) if eta < arrival]
    return max(0.0, float(bay_free_times(now, site.service_s, site.bays, site.in_service, ahead)[-1]) - arrival)


def candidates(view: SimView, index: int) -> list[str]:
    """Loaders (empty truck) or dumps of its material (loaded), reachable now; fuel bays are automatic."""
    bays = {bay.symbol for bay in view.mine.fuel_bays}
    return [s for s in view.legal_sites(index) if s not in bays]


def nearest(view: SimView, index: int, options: Sequence[str]) -> str | None:
    """The site of ``options`` this truck reaches soonest (``None`` when there are none): every dispatcher's
    fallback when its own rule finds nothing."""
    return min(options, key=lambda s: view.travel_time_s(index, s), default=None)


def loader_trips_per_h(loader: LoadingPoint, payload_t: float) -> float:
    """Truck loads a loader serves per hour over all its bays at nominal spot and load times."""
    return loader.bays * 3600.0 / (loader.spot_time_s + loader.load_time_s(payload_t))


def service_s(view: SimView, index: int, symbol: str) -> float:
    """This truck's own nominal service time at a site."""
    site = view.site(symbol)
    return view.load_time_s(index, symbol) if site.kind == "loader" else site.service_s


def best_dump(view: SimView, index: int, extra: dict[str, int] | None = None) -> str | None:
    """The dump a loaded truck finishes at soonest: travel + expected wait + dump time."""
    best, best_t = None, math.inf
    for s in candidates(view, index):
        travel = view.travel_time_s(index, s)
        t = travel + expected_wait_s(view, s, travel, (extra or {}).get(s, 0)) + view.site(s).service_s
        if t < best_t:
            best, best_t = s, t
    return best


class ShortestQueue:
    """Sends a truck to the legal site with the fewest trucks queued, in service or inbound per bay; ties go
    to the nearer site."""

    name = "shortest_queue"

    def reset(self, rng: np.random.Generator) -> None:
        """Deterministic."""

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """One site per truck, fastest route."""
        out: dict[int, Decision] = {}
        for index in trucks:
            best, best_key = None, (math.inf, math.inf)
            for s in candidates(view, index):
                site = view.site(s)
                load = math.inf if site.broken else (site.queue + site.in_service + site.inbound) / site.bays
                key = (load, view.travel_time_s(index, s))
                if key < best_key:
                    best, best_key = s, key
            out[index] = WAIT if best is None else Decision(best, 0)
        return out


class SPTF:
    """Shortest processing time first: the site where this truck's service would end soonest, counting the
    travel there, the inbound work and the expected queue ahead of it, and its own service."""

    name = "sptf"

    def reset(self, rng: np.random.Generator) -> None:
        """Deterministic."""

    def score(self, view: SimView, index: int, symbol: str) -> float:
        """Seconds until this truck's service at ``symbol`` would end."""
        travel = view.travel_time_s(index, symbol)
        return travel + expected_wait_s(view, symbol, travel) + service_s(view, index, symbol)

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """One site per truck, fastest route; trucks deciding together see each other's choices."""
        out: dict[int, Decision] = {}
        for index in trucks:
            options = candidates(view, index)
            best = min(options, key=lambda s: self.score(view, index, s), default=None)
            if best is not None and not math.isfinite(self.score(view, index, best)):
                best = nearest(view, index, options)  # every site broken
            out[index] = WAIT if best is None else Decision(best, 0)
        return out


class MTCT:
    """Minimise the truck's expected cycle time per ton: an empty truck weighs each loader by travel, wait and
    load there plus the haul to, wait at and dump at the best dump from it; a loaded truck takes ``best_dump``."""

    name = "mtct"

    def reset(self, rng: np.random.Generator) -> None:
        """Deterministic."""

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """One site per truck, fastest route."""
        out: dict[int, Decision] = {}
        for index in trucks:
            truck = view.truck(index)
            if truck.loaded:
                best = best_dump(view, index)
                out[index] = WAIT if best is None else Decision(best, 0)
                continue
            best, best_t = None, math.inf
            for s in candidates(view, index):
                travel = view.travel_time_s(index, s)
                t = travel + expected_wait_s(view, s, travel) + view.load_time_s(index, s)
                material = view.site(s).material
                haul = math.inf
                for dump in view.mine.dumps:
                    if dump.material != material:
                        continue
                    h = view.site_travel_time_s(index, s, dump.symbol, True)
                    haul = min(haul, h + expected_wait_s(view, dump.symbol, t + h) + dump.dump_time_s
                               + view.site_travel_time_s(index, dump.symbol, s, False))
                if t + haul < best_t:
                    best, best_t = s, t + haul
            if best is None:
                best = nearest(view, index, candidates(view, index))
            out[index] = WAIT if best is None else Decision(best, 0)
        return out


class Auction:
    """Free empty trucks bid their expected completion time (travel + wait + load) for loader tasks; each
    loader awards its task to its best bid, a truck that wins several keeps its best, the rest bid again with
    the awarded trucks counted in the loaders' queues. Loaded trucks go to ``best_dump``."""

    name = "auction"

    def reset(self, rng: np.random.Generator) -> None:
        """Deterministic."""

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """Run the auction among the trucks deciding now."""
        out: dict[int, Decision] = {}
        bidders = []
        dump_extra: dict[str, int] = {}
        for index in trucks:
            if view.truck(index).loaded:
                best = best_dump(view, index, dump_extra)
                out[index] = WAIT if best is None else Decision(best, 0)
                if best is not None:
                    dump_extra[best] = dump_extra.get(best, 0) + 1
            else:
                bidders.append(index)
        awarded: dict[str, int] = {}
        while bidders:
            bids: dict[str, tuple[float, int]] = {}
            for index in bidders:
                for s in candidates(view, index):
                    travel = view.travel_time_s(index, s)
                    bid = travel + expected_wait_s(view, s, travel, awarded.get(s, 0)) + view.load_time_s(index, s)
                    if math.isfinite(bid) and (s not in bids or (bid, index) < bids[s]):
                        bids[s] = (bid, index)
            if not bids:
                for index in bidders:
                    out[index] = WAIT
                break
            wins: dict[int, tuple[float, str]] = {}
            for s, (bid, index) in bids.items():
                if index not in wins or bid < wins[index][0]:
                    wins[index] = (bid, s)
            for index, (_bid, s) in wins.items():
                out[index] = Decision(s, 0)
                awarded[s] = awarded.get(s, 0) + 1
            bidders = [i for i in bidders if i not in wins]
        return out


class AdaptiveRouting(SPTF):
    """Destination as ``sptf``; the route is re-planned on live traffic among the k alternatives: each truck
    ahead on the route costs a headway, each truck coming the other way on a single lane costs a wait for it
    to clear. Closures are avoided because the routes on offer already avoid closed roads."""

    name = "adaptive_routing"
    follow_penalty_s = 6.0
    opposing_penalty_s = 45.0

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """SPTF sites, congestion-aware routes."""
        out = super().decide(view, trucks)
        for index, decision in out.items():
            if decision.site is None:
                continue
            times = view.route_times_s(index, decision.site)
            traffic = view.route_traffic(index, decision.site)
            costs = [t + self.follow_penalty_s * same + self.opposing_penalty_s * opp
                     for t, (same, opp) in zip(times, traffic, strict=True)]
            if costs:
                out[index] = Decision(decision.site, int(np.argmin(costs)))
        return out


class Fixed:
    """Static allocation: trucks are assigned to loaders in proportion to loader productivity (bays over
    nominal spot + load time), by largest remainder, and always return to their loader; a loaded truck takes
    the nearest dump of its material. A broken loader's trucks wait for it, as a static plan would."""

    name = "fixed"

    def __init__(self) -> None:
        self._assignment: dict[int, str] = {}

    def reset(self, rng: np.random.Generator) -> None:
        """Forget the allocation (it is made on the first decision, when the fleet is known)."""
        self._assignment = {}

    def allocation(self, view: SimView) -> dict[int, str]:
        """Truck index to loader symbol."""
        if not self._assignment:
            loaders = list(view.mine.loaders)
            fleet = view.mine.fleet_types()
            payload = sum(t.payload_t for t in fleet) / len(fleet)
            rates = np.array([loader_trips_per_h(lp, payload) for lp in loaders])
            share = rates / rates.sum() * len(fleet)
            counts = np.floor(share).astype(int)
            for i in np.argsort(-(share - counts), kind="stable")[: len(fleet) - counts.sum()]:
                counts[i] += 1
            # Interleave the loaders' slots evenly, so that each truck type (trucks are numbered type by type)
            # spreads over the loaders instead of all going to the first.
            slots = sorted(((j + 0.5) / c, k, lp.symbol) for k, (lp, c) in enumerate(zip(loaders, counts, strict=True))
                           for j in range(c))
            self._assignment = {i: symbol for i, (_, _, symbol) in enumerate(slots)}
        return self._assignment

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """The truck's own loader when empty, the nearest matching dump when loaded."""
        out: dict[int, Decision] = {}
        plan = self.allocation(view)
        for index in trucks:
            legal = candidates(view, index)
            if view.truck(index).loaded:
                best = nearest(view, index, legal)
            else:
                best = plan.get(index) if plan.get(index) in legal else None
            out[index] = WAIT if best is None else Decision(best, 0)
        return out
