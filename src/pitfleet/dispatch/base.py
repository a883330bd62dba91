"""The registry that makes dispatchers selectable by name, and the dispatcher protocol (defined in
``pitfleet.sim.dispatcher``, re-exported here)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from pitfleet.errors import ConfigError
from pitfleet.sim.dispatcher import Dispatcher

__all__ = ["Dispatcher", "canonical_name", "dispatcher_names", "make_dispatcher", "register"]

_REGISTRY: dict[str, Callable[[], Dispatcher]] = {}
_ALIASES: dict[str, str] = {}


def register(name: str, factory: Callable[[], Dispatcher], aliases: Sequence[str] = ()) -> None:
    """Make a dispatcher selectable by name (and aliases)."""
    _REGISTRY[name] = factory
    for alias in aliases:
        _ALIASES[alias] = name


def dispatcher_names() -> list[str]:
    """Registered dispatcher names (aliases excluded)."""
    return sorted(_REGISTRY)


def canonical_name(name: str) -> str:
    """The registered name behind a name or alias (unknown names come back unchanged)."""
    return _ALIASES.get(name, name)


def make_dispatcher(name: str, setting: str = "policy") -> Dispatcher:
    """A new dispatcher by name or alias; an unknown name is an error of ``setting`` (e.g. ``teacher``).

    Raises:
        ConfigError: the name is unknown (the message lists the known ones).
    """
    key = _ALIASES.get(name, name)
    if key not in _REGISTRY:
        raise ConfigError(f"{setting}: unknown dispatcher {name!r}; choose one of {', '.join(dispatcher_names())}")
    return _REGISTRY[key]()
