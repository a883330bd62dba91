"""One way to turn what a user names as a policy into something that runs a shift.

A policy is a dispatcher name (``greedy``, ``sptf``, an alias such as ``nearest``), a trained checkpoint
(``*.pt``), or a checkpoint that reads the suggestions of a dispatcher (its ``suggest`` setting): the
checkpoint's suggester is built with it. ``pitfleet evaluate``, ``pitfleet gmm inspect`` and
:func:`pitfleet.experiments.run_task` all resolve policies here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pitfleet.errors import PitfleetError

if TYPE_CHECKING:
    from pitfleet.dispatch import Dispatcher
    from pitfleet.learn import LearnedPolicy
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
        name: the name it was resolved from (a dispatcher name or a checkpoint path).
        learned: the trained policy of a checkpoint; None for a dispatcher.
    """

    name: str
    learned: LearnedPolicy | None = None

    def dispatcher(self) -> Dispatcher:
        """A new dispatcher of a dispatcher policy (a checkpoint has none)."""
        from pitfleet.dispatch import make_dispatcher

        if self.learned is not None:
            raise TypeError(f"{self.name} is a checkpoint, not a dispatcher")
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

    def run(self, mine: Mine, hours: float, seed: int, router: Router | None = None) -> ShiftResult:
        """One shift of ``hours`` on ``mine`` with ``seed`` (common random numbers across policies)."""
        if self.learned is not None:
            # A trained policy runs through the env, on the same seed (same world) as the dispatchers.
            return self.learned.run_episode(self.make_env(mine, hours), seed)
        from pitfleet.sim import SimConfig, simulate

        return simulate(mine, self.dispatcher(), SimConfig(hours=hours, seed=seed), router)


def resolve_policy(policy: str | LearnedPolicy, name: str | None = None, setting: str = "policy") -> ResolvedPolicy:
    """A dispatcher name, a checkpoint path or a loaded checkpoint, checked before any work is done.

    Args:
        policy: a dispatcher name or alias, a ``.pt`` checkpoint path, or a :class:`~pitfleet.learn.LearnedPolicy`.
        name: the name of a loaded policy (default: its checkpoint's source).
        setting: the setting errors name (``policy``).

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
    if isinstance(policy, str):
        from pitfleet.learn import LearnedPolicy

        name, learned = policy, LearnedPolicy.load(policy)  # a missing or corrupt checkpoint fails here
    else:
        learned = policy
        name = name or learned.source
    if learned.suggest:
        try:
            make_dispatcher(learned.suggest, setting)
        except PitfleetError:
            raise PitfleetError(f"{setting}: {name} reads suggestions of an unknown dispatcher "
                                f"{learned.suggest!r}; retrain it or use another checkpoint") from None
    return ResolvedPolicy(name, learned)
