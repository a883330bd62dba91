"""``EnvSpec``: the shape of an env as a learner, its mixer and a checkpoint need it, in one value."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from numbers import Integral
from typing import Any

SHAPE_FIELDS = ("n_agents", "obs_size", "state_size", "n_actions", "sites")
"""the fields a trained network's weights depend on (a run resumes only where they are equal)"""


@dataclass(frozen=True)
class EnvSpec:
    """What an env looks like from outside: sizes, targets and feature names (``MineDispatchEnv.spec``).

    Attributes:
        n_agents: trucks (one agent each).
        obs_size: length of a truck's observation.
        state_size: length of the global state (the mixer's input).
        n_actions: actions per truck (NOOP is action 0).
        sites: target sites in action order.
        obs_features: the name of every observation entry (None: not recorded, in checkpoints from before
            they were).
        k_routes: routes per site of a site x route action space; 0 when the actions are not sites (grid
            mode); None: not recorded (inferred from the sizes where needed).
    """

    n_agents: int
    obs_size: int
    state_size: int
    n_actions: int
    sites: tuple[str, ...]
    obs_features: tuple[str, ...] | None = None
    k_routes: int | None = None

    def __post_init__(self) -> None:
        for name in ("n_agents", "obs_size", "state_size", "n_actions", "k_routes"):
            value = getattr(self, name)
            if value is None and name == "k_routes":
                continue
            if not isinstance(value, Integral) or isinstance(value, bool) or value < 0:
                raise ValueError(f"EnvSpec.{name} must be a whole number >= 0, got {value!r}")
            object.__setattr__(self, name, int(value))
        object.__setattr__(self, "sites", _names("sites", self.sites))
        if self.obs_features is not None:
            object.__setattr__(self, "obs_features", _names("obs_features", self.obs_features))

    def to_dict(self) -> dict[str, Any]:
        """Plain values (lists for the name tuples), as a checkpoint stores them (``torch.load(weights_only=True)``
        reads them back) and as ``from_dict`` reads them."""
        out: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        out["sites"] = list(self.sites)
        out["obs_features"] = None if self.obs_features is None else list(self.obs_features)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EnvSpec:
        """The spec of ``to_dict`` output, or of the ``spaces`` dict checkpoints held before (the same keys;
        ``obs_features`` and ``k_routes`` may be missing). Unknown keys are ignored.

        Raises:
            KeyError: a size or ``sites`` is missing.
            ValueError: a value of the wrong kind.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"an env spec must be a table, got {type(data).__name__}")
        missing = [name for name in SHAPE_FIELDS if name not in data]
        if missing:
            raise KeyError(f"env spec lacks {', '.join(missing)}")
        return cls(n_agents=data["n_agents"], obs_size=data["obs_size"], state_size=data["state_size"],
                   n_actions=data["n_actions"], sites=data["sites"], obs_features=data.get("obs_features"),
                   k_routes=data.get("k_routes"))

    def differences(self, other: EnvSpec, names: Sequence[str] = SHAPE_FIELDS) -> list[tuple[str, Any, Any]]:
        """``(field, this value, other's value)`` for each of ``names`` where the two specs differ, the values
        as ``to_dict`` gives them."""
        mine, theirs = self.to_dict(), other.to_dict()
        return [(name, mine[name], theirs[name]) for name in names if mine[name] != theirs[name]]


def _names(field: str, value: Any) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence) or not all(isinstance(x, str) for x in value):
        raise ValueError(f"EnvSpec.{field} must be a list of names, got {value!r}")
    return tuple(value)
