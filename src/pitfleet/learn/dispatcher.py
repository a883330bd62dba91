"""A trained policy as a dispatcher: ``decide(view, trucks)`` from the engine behind the view, through the env's own
observation and mask code, so a checkpoint runs in ``simulate`` and in ``pitfleet serve`` like any dispatcher.

Semantics (the env's with ``decision_window_s = 0``): at every call the observations of every truck of the engine
are built (the asked trucks flagged ``deciding``, none ``planning``), the agent network runs for every truck, and
each asked truck takes its greedy legal action; the others take NOOP, as the env's masks leave them. So the GRU
state of every truck advances at each call, as it does at each env step, and in ``simulate`` (one call per
decision moment) a shift is the env's shift step for step: the same tons as ``pitfleet evaluate`` of a
checkpoint trained without a decision window.

Approximations, where the caller decides differently from the env:

- a checkpoint trained with a decision window (``decision_window_s`` > 0) is run without one: no truck is asked
  ahead of time, so its ``planning_ahead`` feature is always off and it decides when free;
- a caller asking for one truck at a time (the service: one request per truck) would advance every truck's GRU
  state once per request, where the env advances it once for all trucks deciding at the same moment. With
  ``per_truck_requests=True`` (what the service uses) a request at the same shift time as the previous one, for
  other trucks, decides again from the states before that moment with all its asked trucks deciding together:
  the env's one step, provided the fleet state did not change between those requests (an FMS reporting first,
  then asking for each free truck). Earlier answers of the moment are not taken back, and they would be the
  same: a truck's action depends on its own observation and state only. A suggester is asked what the service
  asks a dispatcher: each request's trucks alone (the suggestions of the moment's earlier trucks are the ones
  they got), so a policy that follows its suggestions answers each request as that dispatcher would (a joint
  rule such as ``auction`` asked for the moment's trucks together would assign this truck as if the earlier
  ones still bid).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import numpy as np

from pitfleet.env.core import NOOP, MineDispatchEnv
from pitfleet.env.observe import Observer
from pitfleet.errors import PitfleetError
from pitfleet.learn.checkpoint import CheckpointError
from pitfleet.learn.policy import LearnedPolicy
from pitfleet.mine.model import Mine
from pitfleet.sim.dispatcher import Dispatcher
from pitfleet.sim.engine import Engine
from pitfleet.sim.state import Decision, SimConfig
from pitfleet.sim.view import SimView


def engine_of(view: SimView) -> Engine:
    """The engine a view reads (the adapter observes it as the env observes its own)."""
    return view.observed_engine()


class LearnedDispatcher:
    """The ``Dispatcher`` of a trained policy on one mine.

    Args:
        policy: the trained policy (``LearnedPolicy.load``).
        mine: the mine it will dispatch; its shape (observation size, actions, sites) must match the one the
            policy was trained on.
        suggester: a new dispatcher named by ``policy.suggest`` when the policy reads heuristic suggestions
            (the caller makes it: ``learn`` does not import ``dispatch``).

    Raises:
        CheckpointError: the mine's shape differs from the trained one, the checkpoint is for grid mode, or it
            reads suggestions and no suggester is given.
    """

    modes = ("dispatch",)

    def __init__(self, policy: LearnedPolicy, mine: Mine, suggester: Dispatcher | None = None,
                 per_truck_requests: bool = False) -> None:
        if str(policy.env_settings.get("mode", "dispatch")) != "dispatch":
            raise CheckpointError(f"checkpoint: {policy.source} was trained in grid mode; only dispatch-mode "
                                  "policies decide as dispatchers")
        self.policy = policy
        self.name = policy.name
        self.env: MineDispatchEnv = policy.make_env(mine, hours=1.0, suggester=suggester)  # checks the shape
        self.config = self.env.config
        self.suggester = suggester if policy.suggest else None
        self._observer: Observer | None = None
        self._engine: Engine | None = None
        self._fresh = True
        self.per_truck_requests = per_truck_requests
        self._moment: tuple[float, list[int], Any, dict[int, Decision]] | None = None
        """(shift time, trucks asked at it, the policy's memory before it, the suggester's answers at it),
        per_truck_requests only"""

    def sim_config(self, hours: float, seed: int) -> SimConfig:
        """The shift settings of the policy's env (routes per site, wait, spawn): a ``simulate`` run with them
        plays the shift ``pitfleet evaluate`` plays for ``seed``."""
        cfg = self.config
        return SimConfig(hours=hours, seed=seed, k_routes=cfg.k_routes, wait_s=cfg.wait_s, spawn=cfg.spawn,
                         mode=cfg.mode)

    def reset(self, rng: np.random.Generator) -> None:
        """A new shift: every truck's GRU state starts afresh (the suggester, if any, gets a copy of ``rng``)."""
        self._fresh = True  # the GRU state is sized at the first decision, to the engine's fleet
        self._moment = None
        self._observer = None
        self._engine = None
        if self.suggester is not None:
            self.suggester.reset(copy.deepcopy(rng))

    def inputs(self, view: SimView, trucks: Sequence[int],
               suggestions: dict[int, Decision] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The observations (trucks, obs_size) and masks (trucks, n_actions) of every truck of the view's engine,
        ``trucks`` deciding, as the env builds them.

        Args:
            view: the fleet state.
            trucks: the deciding trucks.
            suggestions: the suggester's decisions to read (default: it is asked for ``trucks``).
        """
        engine = engine_of(view)
        if engine is not self._engine or self._observer is None:
            self._engine = engine
            self._observer = Observer(engine, self.config)
        deciding = list(trucks)
        obs = self._observer.observations(set(deciding), set())
        masks = self.env.masks_of(engine, deciding)
        if self.suggester is not None:
            hint = np.full(masks.shape, -1.0, dtype=np.float32)
            suggested = np.full(len(masks), NOOP, dtype=np.int64)
            if suggestions is None:
                suggestions = self.suggester.decide(view, deciding)
            for i in self.env.encode_choices(suggestions, masks, suggested):
                masks[i, NOOP] = 1  # the suggester holds the truck: so may the policy, as in the env
            hint[np.arange(len(masks)), suggested] = 1.0
            obs = np.concatenate([obs, hint[:, 1:]], axis=1)
        return obs, masks

    def decide(self, view: SimView, trucks: Sequence[int]) -> dict[int, Decision]:
        """The policy's greedy legal decision for each of ``trucks`` (every truck's GRU state advances).

        Raises:
            PitfleetError: a policy that reads agent ids asked for a fleet of another size than it was trained on.
        """
        n = view.n_trucks
        if self.policy.cfg.agent_id and n != self.policy.n_agents:
            raise PitfleetError(f"policy: {self.policy.source} reads agent ids of {self.policy.n_agents} trucks; "
                                f"the fleet has {n}; serve a policy trained without agent ids or on this fleet")
        if self._fresh or self.policy.fleet_size != n:
            self.policy.reset(n)
            self._fresh = False
            self._moment = None
        asked = list(trucks)
        deciding = asked
        suggestions = None
        if self.per_truck_requests:
            now, policy = view.time_s, self.policy
            moment = self._moment
            suggestions = self.suggester.decide(view, asked) if self.suggester is not None else {}
            if (moment is not None and moment[0] == now and engine_of(view) is self._engine
                    and not set(asked) & set(moment[1])):
                policy.restore(moment[2])  # the moment's step again, all its trucks deciding
                deciding = moment[1] + asked
                suggestions = {**moment[3], **suggestions}  # the earlier trucks keep what they were told
            self._moment = (now, deciding, policy.memory(), suggestions)
        obs, masks = self.inputs(view, deciding, suggestions if self.suggester is not None else None)
        actions = self.policy.act(obs, masks)
        return {i: self.env.decode(i, int(actions[i])) for i in asked}

