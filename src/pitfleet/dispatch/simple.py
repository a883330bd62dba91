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
    modes = ("dispatch", "grid")

    def __init__(self) -> None:
        self._rng = np.random.default_rng(0)

    def reset(self, rng: np.random.Generator) -> None:
        """Use the shift's policy generator."""
        self._rng = rng

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """A random legal loader or dump and route for each truck (fuel is automatic); wait if none is reachable."""
        if view.mode == "grid":
            return {index: self._random_move(view, index) for index in trucks}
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

    def _random_move(self, view: SimView, index: int) -> Decision:
        moves = view.legal_moves(index)
        if not moves:
            return WAIT
        return Decision(cell=moves[int(self._rng.integers(len(moves)))])


class GreedyDispatcher:
    """Sends each free truck to the nearest legal site by travel time, by the fastest route.

    Fuel bays are left to the simulator's automatic refuelling, so an empty truck goes to the nearest loader.
    """

    name = "greedy"
    modes = ("dispatch", "grid")

    def reset(self, rng: np.random.Generator) -> None:
        """Greedy is deterministic; ties go to the site listed first."""

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """Nearest reachable loader (empty) or matching dump (loaded); wait if none is reachable."""
        if view.mode == "grid":
            return {index: greedy_move(view, index) for index in trucks}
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


def greedy_move(view: SimView, index: int) -> Decision:
    """Grid mode: the neighbouring cell on the fastest cell-by-cell way to the nearest goal site.

    If that cell is full, a free neighbour that still gets closer and whose way is almost as fast (within
    5% + 5 s) is taken instead, so
    trucks flow round each other at junctions; otherwise the truck queues for the full cell (turning back
    would only trade a wait for a detour it has to drive twice).
    """
    moves = view.legal_moves(index)
    if not moves:
        return WAIT
    if len(moves) == 1:
        return Decision(cell=moves[0])
    fields = [view.cell_times_to(index, site) for site in view.goal_sites(index)]
    here = view.truck(index).cell
    remaining = min((float(field[here]) for field in fields), default=math.inf)
    scored = []
    for cell in moves:
        to_goal = min((float(field[cell]) for field in fields), default=math.inf)
        scored.append((view.move_time_s(index, cell) + to_goal, to_goal, cell))
    scored.sort()
    best_time, _, best = scored[0]
    if not math.isfinite(best_time):
        return WAIT
    if not view.cell_free(best):
        for time_s, to_goal, cell in scored[1:]:
            # only a way that still gets closer: never a U-turn
            if time_s <= best_time * 1.05 + 5.0 and to_goal < remaining and view.cell_free(cell):
                return Decision(cell=cell)
    return Decision(cell=best)
