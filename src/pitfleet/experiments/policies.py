"""One way to turn what a user names as a policy into something that runs a shift.

A policy is a dispatcher name (``greedy``, ``sptf``, an alias such as ``nearest``), a trained checkpoint
(``*.pt``), or a checkpoint that reads the suggestions of a dispatcher (its ``suggest`` setting): the
checkpoint's suggester is built with it. From Python it may also be any object with a policy interface: a
dispatcher object (``reset(rng)``, ``decide(view, trucks)``), run on the simulator like the built-in ones, or an
env policy (``reset(n_agents)``, ``act(obs, masks) -> actions``, e.g. an outside learner's agent), run through
the env with the learners' settings (``EnvConfig.preset("learner")``) or the ``env_config`` it carries.
``pitfleet evaluate``, ``pitfleet gmm inspect``, :func:`pitfleet.experiments.run_task` and
:func:`pitfleet.experiments.evaluate_policy` all resolve policies here.
"""

from __future__ import annotations

from collections.abc import MutableMapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from pitfleet.errors import PitfleetError

if TYPE_CHECKING:
    from pitfleet.dispatch import Dispatcher
    from pitfleet.env import EnvConfig
    from pitfleet.learn import LearnedPolicy
    from pitfleet.learn.traces import ShiftTrace
    from pitfleet.mine.model import Mine
    from pitfleet.mine.routing import Router
    from pitfleet.sim import ShiftResult


def is_checkpoint(name: str) -> bool:
    """Whether a policy name names a checkpoint file (``*.pt``) rather than a dispatcher."""
    return name.lower().endswith(".pt")


@dataclass(frozen=True)
class ResolvedPolicy:
    """A policy checked and ready to run shifts.

    Attributes:
        name: the name it was resolved from (a dispatcher name or a checkpoint path), or given to an object.
        learned: the trained policy of a checkpoint; None for a dispatcher.
        obj: a policy object given from Python: a dispatcher object or an env policy; None otherwise.
        env_config: the env settings an env policy object runs with (None: the learners' preset).
    """

    name: str
    learned: LearnedPolicy | None = None
    obj: Any = None
    env_config: EnvConfig | None = None

    def dispatcher(self) -> Dispatcher:
        """A new dispatcher of a dispatcher policy (a checkpoint has none)."""
        from pitfleet.dispatch import make_dispatcher

        if self.learned is not None or (self.obj is not None and not is_dispatcher(self.obj)):
            raise TypeError(f"{self.name} runs through the env, it is not a dispatcher")
        if self.obj is not None:
            return self.obj  # type: ignore[no-any-return]
        return make_dispatcher(self.name)

    def suggester(self) -> Dispatcher | None:
        """A new dispatcher whose suggestions a checkpoint reads, or None."""
        from pitfleet.dispatch import make_dispatcher

        if self.learned is None or not self.learned.suggest:
            return None
        return make_dispatcher(self.learned.suggest)

    def make_env(self, mine: Mine, hours: float) -> Any:
        """The env a checkpoint dispatches ``mine`` through, with its suggester (fails if it does not fit)."""
        if self.learned is None:
            raise TypeError(f"{self.name} is a dispatcher; it runs through the simulator, not an env")
        return self.learned.make_env(mine, hours, self.suggester())

    def run(self, mine: Mine, hours: float, seed: int, router: Router | None = None,
            traces: MutableMapping[str, ShiftTrace] | None = None) -> ShiftResult:
        """One shift of ``hours`` on ``mine`` with ``seed`` (common random numbers across policies); a
        checkpoint that reads a dispatcher's suggestions replays them from ``traces`` where it can
        (:meth:`pitfleet.learn.LearnedPolicy.run_episode`)."""
        if self.learned is not None:
            # A trained policy runs through the env, on the same seed (same world) as the dispatchers.
            return self.learned.run_episode(self.make_env(mine, hours), seed, traces)
        if self.obj is not None and not is_dispatcher(self.obj):
            return self._run_env_policy(mine, hours, seed, router)
        from pitfleet.sim import SimConfig, simulate

        return simulate(mine, self.dispatcher(), SimConfig(hours=hours, seed=seed), router)


    def _run_env_policy(self, mine: Mine, hours: float, seed: int, router: Router | None) -> ShiftResult:
        """One whole shift of an env policy object (greedy, as it acts), on the seed's world."""
        from pitfleet.env import EnvConfig, MineDispatchEnv

        base = self.env_config or EnvConfig.preset("learner")
        env = MineDispatchEnv(mine, replace(base, hours=hours, episode_limit=None), router)
        env.reset(seed)
        self.obj.reset(env.n_agents)
        while True:
            _, terminated, truncated, _ = env.step(self.obj.act(env.get_obs_array(), env.get_avail_actions()))
            if terminated or truncated:
                return env.kpis(self.name)


def is_dispatcher(obj: Any) -> bool:
    """Whether ``obj`` decides on the simulator (``reset(rng)``, ``decide(view, trucks)``)."""
    return callable(getattr(obj, "decide", None)) and callable(getattr(obj, "reset", None))


def is_env_policy(obj: Any) -> bool:
    """Whether ``obj`` acts through the env (``reset(n_agents)``, ``act(obs, masks) -> actions``)."""
    return callable(getattr(obj, "act", None)) and callable(getattr(obj, "reset", None))


def resolve_policy(policy: Any, name: str | None = None, setting: str = "policy",
                   env_config: EnvConfig | None = None) -> ResolvedPolicy:
    """A dispatcher name, a checkpoint path or a loaded checkpoint, checked before any work is done.

    Args:
        policy: a dispatcher name or alias, a ``.pt`` checkpoint path, a :class:`~pitfleet.learn.LearnedPolicy`,
            a dispatcher object, or an env policy object (see the module docstring).
        name: the name of a loaded policy or an object (default: its checkpoint's source, or the object's
            ``name`` attribute, or its class name).
        setting: the setting errors name (``policy``).
        env_config: the env settings of an env policy object (default: its ``env_config`` attribute, else the
            learners' preset); the shift length always comes from the run.

    Returns:
        The resolved policy.

    Raises:
        ConfigError: an unknown dispatcher name.
        PitfleetError: a missing or unreadable checkpoint, or one that reads the suggestions of an unknown
            dispatcher.
    """
    from pitfleet.dispatch import make_dispatcher

    if isinstance(policy, str) and not is_checkpoint(policy):
        make_dispatcher(policy, setting)  # an unknown name fails here
        return ResolvedPolicy(policy)
    from pitfleet.learn import LearnedPolicy

    if isinstance(policy, str):
        name, learned = policy, LearnedPolicy.load(policy)  # a missing or corrupt checkpoint fails here
    elif isinstance(policy, LearnedPolicy):
        learned = policy
        name = name or learned.source
    elif is_dispatcher(policy) or is_env_policy(policy):
        label = name or str(getattr(policy, "name", "") or type(policy).__name__)
        config = env_config if env_config is not None else getattr(policy, "env_config", None)
        return ResolvedPolicy(label, obj=policy, env_config=config)
    else:
        raise PitfleetError(f"{setting}: {type(policy).__name__} is not a policy; give a dispatcher name, a .pt "
                            "checkpoint, or an object with reset/decide (a dispatcher) or reset/act (an env policy)")
    if learned.suggest:
        try:
            make_dispatcher(learned.suggest, setting)
        except PitfleetError:
            raise PitfleetError(f"{setting}: {name} reads suggestions of an unknown dispatcher "
                                f"{learned.suggest!r}; retrain it or use another checkpoint") from None
    return ResolvedPolicy(name, learned)
