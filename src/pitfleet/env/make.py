"""Build an env from what a user names: a preset or a mine file, a test set, a fleet size, settings."""

from __future__ import annotations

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


def build_config(config: EnvConfig | None, settings: dict[str, Any]) -> EnvConfig:
    """``config`` with any EnvConfig field overridden by keyword; unknown keywords are an error."""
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
