"""Two dispatchers that let the simulator run on its own: random and greedy (nearest site)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pitfleet.sim.state import WAIT, Decision
from pitfleet.sim.view import SimView


class RandomDispatcher:
    """Sends each free truck to a uniformly random legal loader or dump by a random alternative route."""

    name = "random"

    def __init__(self) -> None:
        self._rng = np.random.default_rng(0)

    def reset(self, rng: np.random.Generator) -> None:
        """Use the shift's policy generator."""
        self._rng = rng

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """A random legal loader or dump and route for each truck (fuel is automatic); wait if none is reachable."""
        out = {}
        bays = {bay.symbol for bay in view.mine.fuel_bays}
        for index in trucks:
            legal = [site for site in view.legal_sites(index) if site not in bays]
            if not legal:
                out[index] = WAIT
                continue
            site = legal[int(self._rng.integers(len(legal)))]
            routes = view.route_times_s(index, site)
            out[index] = Decision(site, int(self._rng.integers(max(1, len(routes)))))
        return out


class GreedyDispatcher:
    """Sends each free truck to the nearest legal site by travel time, by the fastest route.

    Fuel bays are left to the simulator's automatic refuelling, so an empty truck goes to the nearest loader.
    """

    name = "greedy"

    def reset(self, rng: np.random.Generator) -> None:
        """Greedy is deterministic; ties go to the site listed first."""

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """Nearest reachable loader (empty) or matching dump (loaded); wait if none is reachable."""
        out = {}
        loaders = {loader.symbol for loader in view.mine.loaders}
        for index in trucks:
            truck = view.truck(index)
            best, best_time = None, math.inf
            for site in view.legal_sites(index):
                if not truck.loaded and site not in loaders:
                    continue
                time_s = view.travel_time_s(index, site)
                if time_s < best_time:
                    best, best_time = site, time_s
            out[index] = WAIT if best is None else Decision(best, 0)
        return out
