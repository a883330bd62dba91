"""Build an env from what a user names: a preset or a mine file, a test set, a fleet size, settings."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields
from typing import Any

from pitfleet.env.config import EnvConfig
from pitfleet.errors import ConfigError
from pitfleet.mine.model import Mine


def build_mine(mine: str | Mine, test_set: int | None = None, trucks: int | None = None) -> Mine:
    """A mine from a preset name or file path (or a Mine), optionally rescaled to ``trucks`` trucks."""
    from pitfleet.mine import resolve_mine

    built = mine if isinstance(mine, Mine) else resolve_mine(str(mine), test_set)
    if trucks is not None:
        built = built.with_fleet_size(trucks)
    return built


def build_mines(mine: str | Mine, test_set: int | None = None, trucks: int | None = None,
                test_sets: Sequence[int] | None = None) -> list[Mine]:
    """One mine, or with ``test_sets`` one per test set of a preset (an episode plays one of them).

    Raises:
        ConfigError: both ``test_set`` and ``test_sets``, or an empty ``test_sets``.
        MineError: a bad preset, file or test set.
    """
    if test_sets is None:
        return [build_mine(mine, test_set, trucks)]
    if test_set is not None:
        raise ConfigError("test_sets: give test_set (one) or test_sets (several), not both")
    if isinstance(test_sets, int | str) or not len(test_sets):
        raise ConfigError(f"test_sets: must be a non-empty list of test sets, got {test_sets!r}")
    return [build_mine(mine, t, trucks) for t in test_sets]


def build_config(config: EnvConfig | None, settings: dict[str, Any]) -> EnvConfig:
    """``config`` (or the preset named by ``settings["preset"]``) with any EnvConfig field overridden by
    keyword; unknown keywords are an error."""
    settings = dict(settings)
    preset = settings.pop("preset", None)
    if preset is not None:
        if config is not None:
            raise ConfigError("preset: give config or preset, not both")
        return EnvConfig.preset(str(preset), **settings)
    names = {f.name for f in fields(EnvConfig)}
    unknown = sorted(set(settings) - names)
    if unknown:
        raise ConfigError(f"{unknown[0]}: not an env setting; known settings are {sorted(names)}")
    base = config or EnvConfig()
    if not settings:
        return base
    values = {f.name: getattr(base, f.name) for f in fields(EnvConfig)}
    values.update(settings)
    return EnvConfig(**values)
