"""Errors a user can fix: each renders as one line naming the field and the fix."""

from __future__ import annotations


def one_line(text: str) -> str:
    """The text with line breaks written as \\n, so an error message is always one line."""
    return text.replace("\r", "\\r").replace("\n", "\\n")


class PitfleetError(Exception):
    """Base class of errors caused by user input; the CLI prints them as one line and exits non-zero."""


class MineError(PitfleetError, ValueError):
    """A mine description is invalid.

    Args:
        field: dotted path of the offending field, e.g. ``truck_types[1].payload_t``.
        problem: what is wrong, e.g. ``must be positive, got -3``.
        fix: how to fix it, e.g. ``give the rated payload in tonnes``.
    """

    def __init__(self, field: str, problem: str, fix: str = "") -> None:
        self.field = field
        self.problem = problem
        self.fix = fix
        message = f"{field}: {problem}"
        if fix:
            message += f"; {fix}"
        # Names from a user's file can hold line breaks; the message must stay one line.
        super().__init__(one_line(message))


class RouteError(PitfleetError, ValueError):
    """No route exists between two places for a truck type."""


class ConfigError(PitfleetError, ValueError):
    """A setting (a flag, a config field) has a value that cannot be used."""
