"""Settings of the multi-agent environment, with their documented defaults."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

from pitfleet.errors import ConfigError

AUTO = "auto"
PRIOR_FEATURES = ("none", "sptf")
"""``EnvConfig.prior_features``: no heuristic costs, or ``sptf``'s expected completion time of each action"""
"""``episode_limit = AUTO``: truncate at the realistic step bound of the mine and settings (``step_bound``)."""


@dataclass(frozen=True)
class EnvConfig:
    """How the shift becomes a multi-agent decision problem.

    Attributes:
        hours: shift length; the end of the shift terminates the episode.
        mode: ``dispatch`` (an action is a site and one of ``k_routes`` routes, or NOOP) or ``grid``
            (stay, N, E, S, W at every cell).
        k_routes: alternative routes per site in dispatch mode.
        wait_s: how long a deciding truck that chose NOOP holds before it decides again.
        wait_action: whether a deciding truck may choose NOOP (hold ``wait_s``) when it has somewhere to go
            (dispatch mode). Planning trucks keep NOOP ("ask me when free") either way, and a truck with no
            legal site keeps it so a mask is never all zeros. Learners train with it off by default: the held
            minutes only cost tons. With a suggesting dispatcher (``MineDispatchEnv(suggest=...)``) a truck it
            holds may hold (NOOP is legal for it at that step), so a policy that follows it does what it does.
        decision_window_s: trucks whose load or dump ends within this many seconds of a decision step decide
            in that step too; their choice is carried out when they are free (if still legal). 0 turns it off.
        episode_limit: a cap on env steps (truncation). ``"auto"`` (the default): the realistic bound of this
            mine and these settings, twice the longest of three shifts under random legal actions and at least
            50 steps (``pitfleet.env.step_bound``; what ``learn`` caps its training episodes at). A number: that
            many steps. None: no cap (a whole shift, for evaluation; ``get_env_info()["episode_limit"]`` is
            then the worst case, trucks x shift seconds / min(wait_s, 20 s)).
        spawn: ``random`` road cells (the paper's setting), ``depot``, or ``auto`` (random on a grid mine, the
            depot on a road-graph mine that has one).
        sensing_radius_cells: a truck sees queues and inbound counts only at sites within this many cells
            (straight-line); farther sites read as unseen. inf for full observation.
        patch_radius: the local map patch around the truck is (2r+1) x (2r+1) cells.
        reward_per_ton: team reward per ton delivered in the step.
        penalty_per_wait_min: subtracted per truck-minute spent queueing or delayed in traffic in the step.
        penalty_per_litre: subtracted per litre of fuel burnt in the step.
        penalty_per_invalid: subtracted per invalid (masked-out) action.
        strict: raise ValueError on an invalid action instead of treating it as NOOP.
        prior_features: ``none`` or ``sptf`` (dispatch mode): append to every truck's observation the
            ``sptf`` heuristic's cost of each of its actions (``prior_noop``, ``prior_{site}_route{r}``), the
            residual-Q prior of ``pitfleet.learn`` (``LearnConfig.prior``). The cost of (site s, route r) is
            the expected completion time of the truck's next service there: travel by that route, the
            expected wait (the first-come-first-served replay of the ``wait_*`` features) and its own service
            time, as ``sptf`` scores a site (``sptf`` always takes route 0, the fastest). A broken site costs a
            day plus the travel (so, as ``sptf``, a truck whose every site is broken goes to the nearest), an
            action the truck cannot take costs infinity, NOOP costs ``wait_s`` plus the truck's cheapest
            action for a deciding truck and 0 for any other (a planning truck's NOOP is "ask me when free",
            which is what ``sptf`` does). A cost ``c`` in units of ``prior_scale_s`` is stored as
            ``(c - 1) / (c + 1)`` in [-1, 1] (``pitfleet.env.observe.decode_prior_cost`` inverts it).
        prior_scale_s: the time unit of those costs (a fixed unit, the same on every mine).
    """

    hours: float = 8.0
    mode: str = "dispatch"
    k_routes: int = 3
    wait_s: float = 60.0
    wait_action: bool = True
    decision_window_s: float = 30.0
    episode_limit: int | str | None = AUTO
    spawn: str = "auto"
    sensing_radius_cells: float = 20.0
    patch_radius: int = 2
    reward_per_ton: float = 0.01
    penalty_per_wait_min: float = 0.01
    penalty_per_litre: float = 0.0005
    penalty_per_invalid: float = 0.1
    strict: bool = False
    prior_features: str = "none"
    prior_scale_s: float = 600.0

    def __post_init__(self) -> None:
        if self.mode not in ("dispatch", "grid"):
            raise ConfigError(f"mode: must be 'dispatch' or 'grid', got {self.mode!r}")
        if not self.hours > 0:
            raise ConfigError(f"hours: must be positive, got {self.hours}")
        if not (isinstance(self.k_routes, int) and self.k_routes >= 1):
            raise ConfigError(f"k_routes: must be a whole number >= 1, got {self.k_routes!r}")
        if not self.wait_s > 0:
            raise ConfigError(f"wait_s: must be positive, got {self.wait_s}")
        if not self.decision_window_s >= 0:
            raise ConfigError(f"decision_window_s: must be 0 or more, got {self.decision_window_s}")
        limit = self.episode_limit
        if not (limit is None or limit == AUTO
                or (isinstance(limit, int) and not isinstance(limit, bool) and limit >= 1)):
            raise ConfigError(f"episode_limit: must be a positive number of steps, 'auto' or None (no cap), "
                              f"got {limit!r}")
        if not (self.sensing_radius_cells > 0 or math.isinf(self.sensing_radius_cells)):
            raise ConfigError(f"sensing_radius_cells: must be positive, got {self.sensing_radius_cells}")
        if not (isinstance(self.patch_radius, int) and 0 <= self.patch_radius <= 10):
            raise ConfigError(f"patch_radius: must be a whole number 0..10, got {self.patch_radius!r}")
        if self.prior_features not in PRIOR_FEATURES:
            raise ConfigError(f"prior_features: must be one of {', '.join(PRIOR_FEATURES)}, "
                              f"got {self.prior_features!r}")
        if self.prior_features != "none" and self.mode != "dispatch":
            raise ConfigError("prior_features: heuristic costs exist only in dispatch mode; set it to 'none' "
                              "or use mode 'dispatch'")
        if not (isinstance(self.prior_scale_s, int | float) and 1.0 <= self.prior_scale_s <= 86_400.0):
            raise ConfigError(f"prior_scale_s: must be 1 to 86,400 s (a day), got {self.prior_scale_s!r}")
        for name in ("reward_per_ton", "penalty_per_wait_min", "penalty_per_litre", "penalty_per_invalid"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name}: must be 0 or more, got {getattr(self, name)}")

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> EnvConfig:
        """A named set of settings (see ``ENV_PRESETS``), with any field overridden by keyword.

        Raises:
            ConfigError: an unknown preset name or setting.
        """
        if name not in ENV_PRESETS:
            raise ConfigError(f"preset: no env preset {name!r}; known presets are {sorted(ENV_PRESETS)}")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ConfigError(f"{unknown[0]}: not an env setting; known settings are {sorted(names)}")
        return replace(ENV_PRESETS[name], **overrides)


ENV_PRESETS: dict[str, EnvConfig] = {
    "default": EnvConfig(),
    # What pitfleet's learners train on (LearnConfig's defaults; LearnConfig.env_config() builds it from a run's
    # settings): 2-hour shifts, no wait action, full sensing, queueing costing 0.05 per truck-minute, and the
    # sptf cost features of the learners' default residual prior.
    "learner": EnvConfig(hours=2.0, wait_action=False, sensing_radius_cells=math.inf, penalty_per_wait_min=0.05,
                         prior_features="sptf"),
}
