"""The multi-agent environment in the PyMARL style: one agent per truck, a team reward, masks and a state.

A step advances simulated time to the next moment at which at least one truck must decide. Trucks that are
not deciding have only ``NOOP`` (action 0). With ``decision_window_s`` > 0, trucks whose load or dump ends
within that window decide in the same step ("planning ahead"); their choice is carried out the moment they
are free, if it is still legal then, so simultaneous decisions - what a mixing network is for - occur.

Seeding follows Gymnasium: ``reset(seed=s)`` re-seeds the env's generator and plays shift ``s``; ``reset()``
continues the generator (the next shift's seed, and with several mines which one, are drawn from it). A new
env starts as if ``reset(seed=0)`` had been called.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from pitfleet.env.config import AUTO, EnvConfig
from pitfleet.env.observe import Observer
from pitfleet.env.spec import EnvSpec
from pitfleet.errors import ConfigError
from pitfleet.mine.grid import DIRECTIONS
from pitfleet.mine.model import Mine
from pitfleet.mine.routing import Router
from pitfleet.sim.dispatcher import Dispatcher
from pitfleet.sim.engine import Engine, Truck
from pitfleet.sim.grid_engine import GridEngine
from pitfleet.sim.kpis import ShiftResult, shift_result
from pitfleet.sim.shift import make_engine
from pitfleet.sim.state import WAIT, Decision, SimConfig
from pitfleet.sim.view import SimView

NOOP = 0
GRID_ACTIONS = ("stay", "north", "east", "south", "west")
BOUND_SEEDS = (0, 1, 2)  # the shifts the realistic step bound is measured on
BOUND_FACTOR = 2  # ... times the longest of them
BOUND_FLOOR = 50  # ... and at least this many steps
BOUND_ACTION_SEED = 1  # the random actions' generator (learn/train.py passes its run seed + 1; 1 for seed 0)


class MineDispatchEnv:
    """One shift of a mine as a cooperative multi-agent problem (centralised training, decentralised acting).

    Args:
        mine: a validated mine, or several of one layout (the same sites and fleet size, e.g. the test sets of
            a preset): each episode plays one, drawn from the env's generator (``mine_index``).
        config: env settings (see ``EnvConfig``).
        router: a router of this mine to reuse across episodes (its route caches survive); with several mines,
            of the one it was built for.
        suggest: heuristic guidance (off by default): a dispatcher object whose choice for each deciding truck
            is appended to that truck's observation as a one-hot over the non-NOOP actions (``suggest_*``
            features). It is reset with the shift's policy seed at every ``reset``.
        teacher: a dispatcher whose choice for each deciding truck is kept as a label beside the observation
            (``teacher_actions``), never in it: what a learner imitates during training (e.g. ``rollout``).
            The env's own random streams are untouched by it.
        teacher_fraction: the share of decision steps the teacher labels (a random draw per step from a
            generator of the shift's seed): an expensive teacher labels only some.

    Raises:
        ConfigError: no mine, or mines of different layouts.
    """

    def __init__(self, mine: Mine | Sequence[Mine], config: EnvConfig | None = None, router: Router | None = None,
                 suggest: Dispatcher | None = None, teacher: Dispatcher | None = None,
                 teacher_fraction: float = 1.0) -> None:
        if not 0.0 < teacher_fraction <= 1.0:
            raise ConfigError(f"teacher_fraction: must be in (0, 1], got {teacher_fraction!r}")
        self.teacher = teacher
        self.teacher_fraction = float(teacher_fraction)
        self._teacher_rng = np.random.default_rng(0)
        self.mines: list[Mine] = [mine] if isinstance(mine, Mine) else list(mine)
        if not self.mines:
            raise ConfigError("mine: give at least one mine")
        self.mine = self.mines[0]
        self.suggest = suggest
        self.config = config or EnvConfig()
        self.routers = [router if router is not None and router.mine is m else Router(m) for m in self.mines]
        self.router = self.routers[0]
        self.n_agents = len(self.mine.fleet_types())
        self.sites = [loader.symbol for loader in self.mine.loaders] + [dump.symbol for dump in self.mine.dumps]
        for other in self.mines[1:]:
            sites = [loader.symbol for loader in other.loaders] + [dump.symbol for dump in other.dumps]
            if sites != self.sites or len(other.fleet_types()) != self.n_agents:
                raise ConfigError(f"mine: {other.name} has sites {''.join(sites)} and {len(other.fleet_types())} "
                                  f"trucks, {self.mine.name} {''.join(self.sites)} and {self.n_agents}; give "
                                  "mines of one layout and fleet size")
        k = self.config.k_routes
        self.n_actions = len(GRID_ACTIONS) if self.config.mode == "grid" else 1 + len(self.sites) * k
        self.engine: Engine | None = None
        self.observer: Observer | None = None
        self._observers: dict[int, Observer] = {}
        self._mask_caches: dict[int, dict[tuple, np.ndarray]] = {}
        self._rng = np.random.default_rng(0)
        self._seed = 0
        self.mine_index = 0
        self._bound: int | None = None
        self.steps = 0
        self.invalid_actions = 0
        self._deciding: list[int] = []
        self._planning: list[int] = []
        self._masks = np.zeros((self.n_agents, self.n_actions), dtype=np.int8)
        self._masks[:, NOOP] = 1
        self._last = (0.0, 0.0, 0.0)
        self._mask_cache: dict[tuple, np.ndarray] = {}
        self._suggested = np.zeros(self.n_agents, dtype=np.int64)
        self._taught = np.full(self.n_agents, -1, dtype=np.int64)
        self._view: SimView | None = None
        self.reset(0)
        assert self.observer is not None
        self.obs_size: int = self.observer.obs_size + (self.n_actions - 1 if suggest is not None else 0)
        self.state_size: int = self.observer.state_size
        self.spec: EnvSpec = EnvSpec(n_agents=self.n_agents, obs_size=self.obs_size, state_size=self.state_size,
                                     n_actions=self.n_actions, sites=tuple(self.sites),
                                     obs_features=tuple(self.obs_feature_names()),
                                     k_routes=self.config.k_routes if self.config.mode == "dispatch" else 0)
        """the env's shape (sizes, sites, feature names): what a learner, its mixer and a checkpoint need"""

    # --- episode ---------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Start a new shift; the seed fixes spawn points, service times, breakdowns and closures.

        Args:
            seed: re-seeds the env's generator and plays this shift (with several mines, the mine is drawn
                from the re-seeded generator). None: the next shift of the generator (its seed drawn from it),
                so repeated ``reset()`` calls play different shifts.
        """
        if seed is not None:
            if not isinstance(seed, int | np.integer) or isinstance(seed, bool) or seed < 0:
                raise ConfigError(f"seed: must be a whole number >= 0, got {seed!r}")
            self._rng = np.random.default_rng(int(seed))
        if len(self.mines) > 1:
            self.mine_index = int(self._rng.integers(len(self.mines)))
        self._seed = int(seed) if seed is not None else int(self._rng.integers(2**31 - 1))
        self.mine = self.mines[self.mine_index]
        self.router = self.routers[self.mine_index]
        cfg = self.config
        sim = SimConfig(hours=cfg.hours, seed=self._seed, k_routes=cfg.k_routes, wait_s=cfg.wait_s,
                        spawn=cfg.spawn, mode=cfg.mode)
        self.engine = make_engine(self.mine, sim, self.router)
        observer = self._observers.get(self.mine_index)
        if observer is None:
            observer = self._observers[self.mine_index] = Observer(self.engine, cfg)
        else:
            observer.engine = self.engine
        self.observer = observer
        self._mask_cache = self._mask_caches.setdefault(self.mine_index, {})
        self._view = SimView(self.engine)
        if self.suggest is not None:
            self.suggest.reset(np.random.default_rng(self.engine.policy_seed))
        if self.teacher is not None:
            self.teacher.reset(np.random.default_rng([self._seed, 1]))
            self._teacher_rng = np.random.default_rng([self._seed, 2])
        self.steps = 0
        self.invalid_actions = 0
        self._last = self._totals()
        self._advance()

    def step(self, actions: Sequence[int] | np.ndarray) -> tuple[float, bool, bool, dict[str, Any]]:
        """Apply one action per truck, run to the next decision; return (reward, terminated, truncated, info).

        ``terminated``: the shift has ended. ``truncated``: the step cap (``episode_limit``) was hit first.
        ``info`` holds numbers only: ``episode_limit`` (True when truncated), ``invalid_actions`` (this step),
        ``tons`` (delivered this step) and ``dt_s`` (simulated seconds the step covered). The trucks asked
        next are ``deciding`` and ``planning``; the shift's KPIs are ``kpis()``.

        Raises:
            ValueError: wrong number of actions, or (``strict=True``) a masked-out action.
        """
        engine = self._engine()
        if engine.done:
            raise ValueError("the shift has ended; call reset() first")
        actions = np.array(actions, dtype=np.int64).reshape(-1)  # a copy: invalid entries become NOOP
        if actions.shape[0] != self.n_agents:
            raise ValueError(f"actions: expected {self.n_agents} (one per truck), got {actions.shape[0]}")
        before = engine.now
        # Only deciding and planning trucks have more than NOOP; anything else non-zero is invalid.
        invalid = 0
        decisions: dict[int, Decision] = {}
        plans: dict[int, Decision] = {}
        active = set(self._deciding) | set(self._planning)
        masks = self._masks
        replaced: set[int] = set()
        for i in np.flatnonzero(actions).tolist():
            a = int(actions[i])
            if i in active and 0 < a < self.n_actions and masks[i, a]:
                continue
            if self.config.strict:
                raise ValueError(f"truck_{i}: action {a} is masked out; legal actions are "
                                 f"{np.flatnonzero(masks[i]).tolist()}")
            invalid += 1
            actions[i] = NOOP
            replaced.add(i)
        if not self.config.wait_action:
            for i in self._deciding:
                # a wait it may not choose: counted, then held
                if actions[i] == NOOP and not masks[i, NOOP] and i not in replaced:
                    if self.config.strict:
                        raise ValueError(f"truck_{i}: NOOP is masked out (wait_action is off); legal actions are "
                                         f"{np.flatnonzero(masks[i]).tolist()}")
                    invalid += 1
        for i in self._deciding:
            decisions[i] = self.decode(i, int(actions[i]))
        for i in self._planning:
            if actions[i] != NOOP:
                plans[i] = self.decode(i, int(actions[i]))
        for i, decision in plans.items():
            engine.plan(i, decision)
        engine.apply(decisions)
        self.steps += 1
        self.invalid_actions += invalid
        self._advance()
        tons, wait_min, fuel = self._totals()
        d_tons, d_wait, d_fuel = tons - self._last[0], wait_min - self._last[1], fuel - self._last[2]
        self._last = (tons, wait_min, fuel)
        cfg = self.config
        reward = (cfg.reward_per_ton * d_tons - cfg.penalty_per_wait_min * d_wait
                  - cfg.penalty_per_litre * d_fuel - cfg.penalty_per_invalid * invalid)
        terminated = engine.done
        truncated = not terminated and self._at_cap()
        info: dict[str, Any] = {"episode_limit": truncated, "invalid_actions": invalid, "tons": d_tons,
                                "dt_s": float(engine.now - before)}
        return float(reward), bool(terminated), bool(truncated), info

    def _at_cap(self) -> bool:
        limit = self.config.episode_limit
        if limit is None:
            return False
        if limit == AUTO:
            # The bound is at least BOUND_FLOOR steps: measure it only once an episode gets that far.
            return self.steps >= BOUND_FLOOR and self.steps >= self.episode_limit
        return self.steps >= int(limit)

    def close(self) -> None:
        """Release the shift."""
        self.engine = None

    # --- what the agents see ---------------------------------------------------------------------------
    def get_obs(self) -> list[np.ndarray]:
        """Every truck's observation (float32 in [-1, 1], see ``obs_feature_names``)."""
        return list(self.get_obs_array())

    def get_obs_array(self) -> np.ndarray:
        """Every truck's observation as one (n_agents, obs_size) float32 array."""
        observer = self._observer()
        obs = observer.observations(set(self._deciding), set(self._planning))
        if self.suggest is None:
            return obs
        hint = np.full((self.n_agents, self.n_actions), -1.0, dtype=np.float32)
        hint[np.arange(self.n_agents), self._suggested] = 1.0
        return np.concatenate([obs, hint[:, 1:]], axis=1)

    def get_obs_agent(self, agent_id: int) -> np.ndarray:
        """One truck's observation."""
        return self.get_obs_array()[agent_id]

    def get_obs_size(self) -> int:
        """Length of a truck's observation."""
        return self.obs_size

    def get_state(self) -> np.ndarray:
        """The global state for the mixer (float32)."""
        return self._observer().state()

    def get_state_size(self) -> int:
        """Length of the global state."""
        return self.state_size

    def get_avail_actions(self) -> np.ndarray:
        """(n_agents, n_actions) int8 masks; a row is never all zeros (NOOP is legal unless ``wait_action`` is
        off and the truck must decide with somewhere to go)."""
        return self._masks.copy()

    def get_avail_agent_actions(self, agent_id: int) -> np.ndarray:
        """One truck's mask."""
        return self._masks[agent_id].copy()

    def get_total_actions(self) -> int:
        """Actions per truck."""
        return self.n_actions

    def get_env_info(self) -> dict[str, Any]:
        """Sizes for a learner: n_agents, n_actions, obs_shape, state_shape, episode_limit."""
        return {"n_agents": self.n_agents, "n_actions": self.n_actions, "obs_shape": self.obs_size,
                "state_shape": self.state_size, "episode_limit": self.episode_limit}

    @property
    def episode_limit(self) -> int:
        """The step cap an episode is truncated at: ``EnvConfig.episode_limit``, or for ``"auto"`` the realistic
        bound of the (first) mine and these settings (``step_bound``, measured once), or with no cap (None) the
        worst case: every deciding truck holds at least ``min(wait_s, 20 s)`` between decisions."""
        limit = self.config.episode_limit
        if limit == AUTO:
            if self._bound is None:
                self._bound = step_bound(self.mines[0], self.config, self.routers[0])
            return self._bound
        if limit is not None:
            return int(limit)
        if self.config.mode == "grid":
            return int(self.config.hours * 3600 / 1.0) + 1
        return int(self.n_agents * self.config.hours * 3600 / min(self.config.wait_s, 20.0)) + 1

    def obs_feature_names(self) -> list[str]:
        """Name of every observation entry."""
        names = self._observer().obs_feature_names()
        if self.suggest is not None:
            names += [f"suggest_{a.replace('/', '_')}" for a in self.action_names()[1:]]
        return names

    def action_names(self) -> list[str]:
        """What each action index means."""
        if self.config.mode == "grid":
            return list(GRID_ACTIONS)
        k = self.config.k_routes
        return ["noop"] + [f"{site}/route{r}" for site in self.sites for r in range(k)]

    @property
    def deciding(self) -> list[int]:
        """Trucks that must decide in this step (NOOP makes a free truck wait ``wait_s``)."""
        return list(self._deciding)

    @property
    def planning(self) -> list[int]:
        """Trucks deciding ahead of time in this step (decision window); NOOP means 'ask me when free'."""
        return list(self._planning)

    def kpis(self, policy: str = "env") -> ShiftResult:
        """The shift's KPIs so far (the full shift once terminated)."""
        return shift_result(self._engine(), policy)

    @property
    def view(self) -> SimView:
        """The read-only view of the shift being played (a new one at every ``reset``): what a dispatcher
        deciding for this env's trucks reads."""
        self._engine()
        assert self._view is not None
        return self._view

    @property
    def policy_seed(self) -> np.random.SeedSequence:
        """The seed a dispatcher acting in this shift is reset with (``reset(np.random.default_rng(seed))``), as
        ``simulate`` does."""
        return self._engine().policy_seed

    @property
    def shift_seed(self) -> int:
        """The seed of the shift being played (given to ``reset`` or drawn from the env's generator)."""
        return self._seed

    # --- actions ---------------------------------------------------------------------------------------
    def decode(self, agent_id: int, action: int) -> Decision:
        """The simulator decision behind an action index."""
        if action == NOOP:
            return WAIT
        if self.config.mode == "grid":
            truck = self._engine().trucks[agent_id]
            dr, dc = DIRECTIONS[action - 1]
            return Decision(cell=(truck.cell[0] + dr, truck.cell[1] + dc))
        k = self.config.k_routes
        return Decision(self.sites[(action - 1) // k], (action - 1) % k)

    def encode(self, agent_id: int, decision: Decision) -> int:
        """The action index of a simulator decision (NOOP for a wait).

        Raises:
            ValueError: a site the action space does not name (a fuel bay), a route outside ``0..k_routes-1``
                (it would read as a route of another site, or as NOOP), a cell not next to the truck.
        """
        if self.config.mode == "grid":
            if decision.cell is None:
                return NOOP
            truck = self._engine().trucks[agent_id]
            step = (decision.cell[0] - truck.cell[0], decision.cell[1] - truck.cell[1])
            return 1 + DIRECTIONS.index(step)
        if decision.site is None:
            return NOOP
        k = self.config.k_routes
        if not 0 <= decision.route < k:
            raise ValueError(f"route {decision.route} of {decision.site}: the action space has routes 0 to {k - 1}")
        return 1 + self.sites.index(decision.site) * k + decision.route

    def _mask_for(self, truck: Truck) -> np.ndarray:
        engine = self._engine()
        # In dispatch mode a mask depends only on where the truck stands, its type, load and the closures.
        key = None
        if not isinstance(engine, GridEngine) and truck.node >= 0:
            key = (truck.node, truck.kind_index, truck.loaded, truck.material, self.view.closed_cells)
            cached = self._mask_cache.get(key)
            if cached is not None:
                return cached
        mask = self._compute_mask(truck)
        if key is not None:
            self._mask_cache[key] = mask
        return mask

    def masks_of(self, engine: Engine, deciding: Sequence[int]) -> np.ndarray:
        """The masks this env gives the ``deciding`` trucks of an engine it does not run (a shift stepped by
        ``simulate``, a service's fleet state), no truck planning ahead: (trucks, n_actions) int8, NOOP only
        for the others.

        Raises:
            ConfigError: a grid-mode env (its actions are moves of the env's own engine's trucks).
        """
        if self.config.mode != "dispatch" or isinstance(engine, GridEngine):
            raise ConfigError("mode: masks of an outside engine are for dispatch mode only; use the env itself")
        masks = np.zeros((len(engine.trucks), self.n_actions), dtype=np.int8)
        masks[:, NOOP] = 1
        for i in deciding:
            masks[i] = self._compute_mask(engine.trucks[i], engine)
            if not self.config.wait_action and masks[i, 1:].any():
                masks[i, NOOP] = 0
        return masks

    def _compute_mask(self, truck: Truck, engine: Engine | None = None) -> np.ndarray:
        engine = engine if engine is not None else self._engine()
        mask = np.zeros(self.n_actions, dtype=np.int8)
        mask[NOOP] = 1
        if isinstance(engine, GridEngine):
            r, c = truck.cell
            for cell in engine.legal_moves(truck):
                mask[1 + DIRECTIONS.index((cell[0] - r, cell[1] - c))] = 1
            return mask
        k = self.config.k_routes
        legal = set(engine.legal_sites(truck))
        for s, site in enumerate(self.sites):
            if site in legal:
                n = len(engine.route_options(truck, site, k))
                mask[1 + s * k:1 + s * k + n] = 1
        return mask

    def _advance(self) -> None:
        engine = self._engine()
        for i in self._deciding + self._planning:  # only these rows held more than NOOP
            self._masks[i] = 0
            self._masks[i, NOOP] = 1
        self._deciding = engine.run_until_decision()
        self._planning = []
        if engine.done:
            self._deciding = []
            self._suggested[:] = NOOP
            self._taught[:] = -1
            return
        hold = self.config.wait_action or self.config.mode != "dispatch"
        for i in self._deciding:
            self._masks[i] = self._mask_for(engine.trucks[i])
            if not hold and self._masks[i, 1:].any():
                self._masks[i, NOOP] = 0
        if self.config.mode == "dispatch":
            for i in engine.soon_free(self.config.decision_window_s):
                self._planning.append(i)
                self._masks[i] = self._mask_for(engine.after_service(engine.trucks[i]))
        if self.suggest is not None:
            self._suggest_actions()
        if self.teacher is not None:
            self._teach()

    def _choices(self, dispatcher: Dispatcher, out: np.ndarray) -> list[int]:
        """A dispatcher's choice for every deciding truck into ``out`` (left as it is for the others, and for
        a choice the mask forbids); returns the trucks it told to wait."""
        return self.encode_choices(dispatcher.decide(self.view, self._deciding), self._masks, out)

    def encode_choices(self, decisions: dict[int, Decision], masks: np.ndarray, out: np.ndarray) -> list[int]:
        """Simulator decisions as actions into ``out`` (a truck's entry is left as it is for a decision the
        action space does not name, a fuel bay or a route past ``k_routes``, and for one ``masks`` forbid);
        returns the trucks told to wait (NOOP), legal or not."""
        waits = []
        for i, decision in decisions.items():
            try:
                a = self.encode(i, decision)
            except ValueError:  # a site (a fuel bay) or a route the action space does not name
                continue
            if a == NOOP:
                waits.append(i)
            if 0 <= a < self.n_actions and masks[i, a]:
                out[i] = a
        return waits

    def _suggest_actions(self) -> None:
        """The guiding dispatcher's choice for every deciding truck (NOOP for the others, and for a choice
        the mask forbids).

        A truck the dispatcher holds (a wait) may hold: NOOP is made legal for it even with ``wait_action``
        off, so a policy that follows its suggestions (the suggestion prior) does what the dispatcher does.
        ``auction`` holds an empty truck when no loader it may go to takes a finite bid.
        """
        self._suggested[:] = NOOP
        if not self._deciding or self.suggest is None:
            return
        for i in self._choices(self.suggest, self._suggested):
            self._masks[i, NOOP] = 1

    def _teach(self) -> None:
        """The teacher's labels for this step's deciding trucks (-1: none), on ``teacher_fraction`` of the
        steps where a truck has a choice."""
        self._taught[:] = -1
        if self.teacher is None or not any(self._masks[i].sum() > 1 for i in self._deciding):
            return
        if self.teacher_fraction < 1.0 and self._teacher_rng.random() >= self.teacher_fraction:
            return
        self._choices(self.teacher, self._taught)

    def teacher_actions(self) -> np.ndarray:
        """The teacher's action for each truck at this step, -1 where it gave none (no teacher, a truck not
        deciding, a step it did not label)."""
        return self._taught.copy()

    def _totals(self) -> tuple[float, float, float]:
        """(tons delivered, truck-minutes waiting in queues or traffic, litres burnt) so far."""
        engine = self._engine()
        tons = sum(q.tons for q in engine.sites.values())
        return float(tons), engine.waiting_s() / 60.0, engine.fuel_used_l

    def _engine(self) -> Engine:
        if self.engine is None:
            raise ValueError("the env is closed; make a new one")
        return self.engine

    def _observer(self) -> Observer:
        self._engine()
        assert self.observer is not None
        return self.observer



def step_bound(mine: Mine, config: EnvConfig, router: Router | None = None, *,
               seeds: Sequence[int] = BOUND_SEEDS, action_seed: int = BOUND_ACTION_SEED) -> int:
    """A realistic cap on the steps of an episode: twice the longest of a few shifts played with uniformly
    random legal actions, and at least 50 steps.

    The count depends on everything that sets how often trucks decide: the mine and its fleet, the shift
    length, the decision window, ``wait_action`` and ``wait_s``. The shifts run side by side and draw their
    actions as the learners' epsilon-greedy choice does at epsilon 1, so ``learn`` caps its training episodes
    at exactly this number (with ``action_seed`` = its run seed + 1).

    Args:
        mine: the mine.
        config: the env settings (its own ``episode_limit`` is ignored).
        router: a router of ``mine`` to reuse.
        seeds: the shifts played.
        action_seed: seed of the random actions' generator.
    """
    cfg = replace(config, episode_limit=None, strict=False)
    router = router if router is not None and router.mine is mine else Router(mine)
    envs = [MineDispatchEnv(mine, cfg, router) for _ in seeds]
    for env, seed in zip(envs, seeds, strict=True):
        env.reset(int(seed))
    rng = np.random.default_rng(action_seed)
    avail = np.stack([env.get_avail_actions() for env in envs])
    steps = [0] * len(envs)
    active = [True] * len(envs)
    while any(active):
        actions = np.where(avail > 0, rng.random(avail.shape), -1.0).argmax(axis=-1)
        rng.random(actions.shape)  # the exploration draw of epsilon-greedy (always explores at epsilon 1)
        for i, env in enumerate(envs):
            if not active[i]:
                continue
            _, terminated, truncated, _ = env.step(actions[i])
            steps[i] += 1
            if terminated or truncated:
                active[i] = False
            else:
                avail[i] = env.get_avail_actions()
    return max(BOUND_FLOOR, BOUND_FACTOR * max(steps))
