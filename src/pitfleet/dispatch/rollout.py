"""Rollout dispatchers: one step of lookahead over a base rule on re-seeded forks of the running shift.

The base rule (``base``) is ``sptf`` (``rollout``) or ``auction`` (``rollout_auction``): it makes every decision
inside the forks, and its own choice for the deciding truck is the candidate to beat.

For each truck that must decide, each candidate site (``candidates``, fastest route; the base's choice first,
then the best by ``sptf``'s score, ``top_k`` in all when set) is tried on ``forks`` copies of the shift
(``SimView.fork`` with a seed: every random stream re-seeded and the breakdowns and closures that have not
started redrawn, so the forks do not know the real future). Each copy sends the truck there, lets the base
decide every other decision, and runs for ``horizon_min`` simulated minutes. The seeds are drawn from the
dispatcher's own generator (``reset``) once per decision round and shared by all candidates and trucks of the
round (common random numbers), so candidates are compared on the same futures and a seeded shift is
reproducible.

Score of a fork at its horizon H (tonnes; the candidate with the highest mean over forks wins, but the base's
own choice gets ``margin`` payloads added, so the lookahead overrules the base rule only on clear
evidence: with 2 forks and no margin, fork noise made it lose 4-8% of sptf's tons on moderate; remaining ties
go to the better ``sptf`` score):

    tonnes dumped between now and H
    + the value of the loads in progress at H: each truck that carries a load, or is spotting or loading,
      counts its payload x max(0, 1 - r / H_len), where r is the estimated seconds from H until that load is
      dumped (remaining travel + expected queue + dump; for a truck at a loader, half a load + the haul to the
      nearest dump of its material + the dump) and H_len the horizon's length: a load about to be dumped
      counts almost fully, one a horizon or more away counts nothing
    - queue_penalty x mean payload x truck-hours waited (site queues and traffic) between now and H.

Trucks deciding together are decided one after another: a later truck's forks carry the earlier trucks'
choices, and the trucks not decided yet take the base's choice. The work of one round is bounded by
trucks x candidates x forks forks of at most ``horizon_min`` each. If a fork fails (an illegal decision, say),
the truck takes the base's choice and ``fallbacks`` counts it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pitfleet.dispatch.heuristics import SPTF, Auction, candidates, expected_wait_s
from pitfleet.errors import ConfigError
from pitfleet.sim.state import WAIT, Decision, TruckState
from pitfleet.sim.view import ShiftFork, SimView, TruckInfo

MAX_HORIZON_MIN = 240.0
"""longest lookahead a rollout takes (beyond a few cycles the forks' futures no longer depend on the choice)"""
MAX_FORKS = 16
"""most forks per candidate (the work, and the decision time, grow linearly with it)"""

_LOADED = (TruckState.TRAVEL_LOADED, TruckState.QUEUE_DUMP, TruckState.DUMP)

BASES: dict[str, tuple[str, type[SPTF] | type[Auction]]] = {"sptf": ("rollout", SPTF),
                                                             "auction": ("rollout_auction", Auction)}
"""the base rules a rollout can look ahead over: base name -> (the dispatcher's registered name, its class)"""
LOOKAHEAD_DISPATCHERS = tuple(name for name, _cls in BASES.values())
"""the registered names of the rollout dispatchers (they take seconds per shift where a rule takes a fraction)"""


class Rollout:
    """Choose each truck's site by simulating every candidate ahead under a base rule (see the module docstring).

    The defaults (10 minutes, 2 forks, 2 candidates: the base's choice and the best other site by ``sptf``'s
    score, which for base ``sptf`` are its two best) are the measured setting that decides within the real-time
    budget (p99 <= 50 ms) at 6, 10 and 16 trucks on a quiet machine (docs/results/rollout.md).

    Args:
        base: the rule the forks follow and the lookahead must beat: ``"sptf"`` (the dispatcher is named
            ``rollout``) or ``"auction"`` (``rollout_auction``).
        horizon_min: how far each fork is simulated, simulated minutes (default 10).
        forks: re-seeded forks per candidate (their mean score decides; default 2).
        top_k: try at most ``top_k`` candidates: the base's choice first, then the sites ``sptf`` ranks best
            (``None``: all; default 2).
        queue_penalty: payloads of the fleet's mean truck lost per truck-hour waited within the horizon.
        margin: another candidate replaces the base's choice only if its mean score is higher by more than
            this many payloads of the fleet's mean truck (the forks' noise otherwise overrules the base rule).

    Raises:
        ConfigError: a setting is out of range.
    """

    name = "rollout"

    def __init__(self, horizon_min: float = 10.0, forks: int = 2, top_k: int | None = 2,
                 queue_penalty: float = 1.0, margin: float = 1.0, base: str = "sptf") -> None:
        if base not in BASES:
            raise ConfigError(f"base: must be one of {', '.join(BASES)}, got {base!r}")
        if not 0 < horizon_min <= MAX_HORIZON_MIN:
            raise ConfigError(f"horizon_min: must be in (0, {MAX_HORIZON_MIN:g}] minutes, got {horizon_min:g}")
        if not 1 <= forks <= MAX_FORKS:
            raise ConfigError(f"forks: must be 1..{MAX_FORKS}, got {forks}")
        if top_k is not None and top_k < 1:
            raise ConfigError(f"top_k: must be at least 1 (or None for every candidate), got {top_k}")
        if not (queue_penalty >= 0 and math.isfinite(queue_penalty)):
            raise ConfigError(f"queue_penalty: must be a finite number >= 0, got {queue_penalty:g}")
        if not (margin >= 0 and math.isfinite(margin)):
            raise ConfigError(f"margin: must be a finite number >= 0, got {margin:g}")
        self.margin = margin
        self.horizon_s = horizon_min * 60.0
        self.forks = forks
        self.top_k = top_k
        self.queue_penalty = queue_penalty
        self.base = base
        self.name, base_cls = BASES[base]
        self._ranker = SPTF()
        self._base: SPTF | Auction = base_cls()
        self._rng = np.random.default_rng(0)
        self._fallbacks = 0
        self._last_error: str | None = None

    @property
    def fallbacks(self) -> int:
        """Trucks of this shift that took the base's choice because a fork failed (shift state, not a setting:
        it does not enter the name of a trace)."""
        return self._fallbacks

    @property
    def last_error(self) -> str | None:
        """The last failed fork's error of this shift, if any."""
        return self._last_error

    def reset(self, rng: np.random.Generator) -> None:
        """Take the shift's policy generator (the forks' seeds come from it)."""
        self._rng = rng
        self._fallbacks = 0
        self._last_error = None

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """One site per truck (fastest route), trucks in turn, each seeing the earlier ones' choices."""
        base = self._base.decide(view, trucks)
        seeds = [int(s) for s in self._rng.integers(0, 2**63 - 1, size=self.forks)]
        out: dict[int, Decision] = {}
        for index in trucks:
            # over sptf the candidates stay sptf's own ranking, as rollout's committed rows were made
            options = self.options(view, index, None if self.base == "sptf" else base[index].site)
            if len(options) < 2:
                out[index] = base[index]
                continue
            try:
                out[index] = Decision(self._best(view, index, options, {**base, **out}, seeds), 0)
            except Exception as error:
                self._fallbacks += 1
                self._last_error = f"{type(error).__name__}: {error}"
                out[index] = base[index]
        return out

    def options(self, view: SimView, index: int, first: str | None = None) -> list[str]:
        """The candidate sites this truck's rollout tries (at most ``top_k``), best ``sptf`` score first
        (unreachable or broken ones left out); ``first``, the base's own choice, goes first when given."""
        scored = [(self._ranker.score(view, index, s), s) for s in candidates(view, index)]
        ranked = [s for score, s in sorted(scored, key=lambda pair: pair[0]) if math.isfinite(score)]
        if first is not None:
            ranked = [first, *(s for s in ranked if s != first)]
        return ranked if self.top_k is None else ranked[: self.top_k]

    def _best(self, view: SimView, index: int, options: list[str], decided: dict[int, Decision],
              seeds: list[int]) -> str:
        fleet = view.mine.fleet_types()
        margin = self.margin * sum(t.payload_t for t in fleet) / len(fleet)
        best, best_score = options[0], -math.inf
        for site in options:  # the base's choice first, then sptf's order: a tie keeps the earlier
            score = sum(self.value(view, index, site, decided, seed) for seed in seeds) / len(seeds)
            if site == options[0]:
                score += margin  # the base's own choice, to be beaten by more than the margin
            if score > best_score:
                best, best_score = site, score
        return best

    def value(self, view: SimView, index: int, site: str, decided: dict[int, Decision], seed: int) -> float:
        """The score (tonnes) of sending truck ``index`` to ``site`` on the fork re-seeded with ``seed``, the
        other trucks taking their ``decided`` decisions (the base's where none is given)."""
        fork = view.fork(seed=seed, horizon_s=self.horizon_s)
        decisions = {**decided, index: Decision(site, 0)}
        pending = fork.pending()
        missing = [i for i in pending if i not in decisions]
        if missing:
            decisions.update(self._base.decide(fork.view, missing))
        for i, decision in decisions.items():
            if i not in pending and decision != WAIT:
                fork.plan(i, decision)  # deciding ahead of time (the env's decision window)
        fork.apply({i: decisions[i] for i in pending})
        tons, waited = fork.tons_delivered(), fork.waiting_s()
        fork.run(self._base)
        fleet = view.mine.fleet_types()
        mean_payload = sum(t.payload_t for t in fleet) / len(fleet)
        penalty = self.queue_penalty * mean_payload * (fork.waiting_s() - waited) / 3600.0
        return fork.tons_delivered() - tons + self.in_progress_t(fork) - penalty

    def in_progress_t(self, fork: ShiftFork) -> float:
        """The value of the loads in progress at the fork's end: payload x max(0, 1 - r / horizon) per load,
        r its estimated seconds until dumped."""
        view = fork.view
        total = 0.0
        for i in range(view.n_trucks):
            truck = view.truck(i)
            r = self._time_to_dump_s(view, truck)
            if r is not None and math.isfinite(r):
                total += truck.payload_t * max(0.0, 1.0 - r / self.horizon_s)
        return total

    def _time_to_dump_s(self, view: SimView, truck: TruckInfo) -> float | None:
        """Estimated seconds until this truck's current load is dumped (``None`` if it has none in progress)."""
        dest = truck.destination
        if truck.state in _LOADED and dest is not None:
            service = view.site(dest).service_s
            if truck.state == TruckState.DUMP:
                return 0.5 * service
            travel = max(0.0, truck.eta_s - view.time_s) if truck.state == TruckState.TRAVEL_LOADED else 0.0
            wait = expected_wait_s(view, dest, travel)
            return travel + (wait if math.isfinite(wait) else self.horizon_s) + service
        if truck.state in (TruckState.SPOT, TruckState.LOAD) and dest is not None:
            material = view.site(dest).material
            haul = min((view.site_travel_time_s(truck.index, dest, d.symbol, True) + view.site(d.symbol).service_s
                        for d in view.mine.dumps if d.material == material), default=math.inf)
            return 0.5 * view.load_time_s(truck.index, dest) + haul
        if truck.loaded and truck.state == TruckState.IDLE:
            return min((view.travel_time_s(truck.index, d.symbol) + view.site(d.symbol).service_s
                        for d in view.mine.dumps if d.material == truck.material), default=math.inf)
        return None
