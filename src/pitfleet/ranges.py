"""One range syntax for every flag that takes several integers: ``1-12``, ``0,3,7``, ``1-3,7``."""

from __future__ import annotations

import re

from pitfleet.errors import PitfleetError

MAX_VALUES = 100_000
"""a range expands to at most this many integers"""
MAX_SEED = 2**31 - 1
"""the largest seed of every seed flag, seed range and config field (seeds are 0..2**31-1: numpy's and torch's
32-bit seed space, and what a shift's seed streams are derived from)"""
_ITEM = re.compile(r"([0-9]+)(?:[ \t]*-[ \t]*([0-9]+))?", re.ASCII)


def parse_range(text: str, *, name: str = "range", low: int | None = None, high: int | None = None) -> list[int]:
    """Parse a range expression into a sorted list of unique integers.

    Args:
        text: comma-separated items, each an integer ``7`` or an inclusive span ``1-12``.
        name: the flag or field being parsed, used in error messages.
        low: smallest allowed value, if any.
        high: largest allowed value, if any.

    Returns:
        The integers, ascending, without duplicates.

    Raises:
        PitfleetError: if the text is empty, malformed, a span is reversed, or a value is out of bounds.
    """
    values: set[int] = set()
    items = [item.strip() for item in str(text).split(",")]
    if not text or not str(text).strip() or any(not item for item in items):
        raise PitfleetError(f"{name}: empty item in {text!r}; write e.g. 1-12 or 0,3,7")
    for item in items:
        match = _ITEM.fullmatch(item)  # blanks around an item or its dash, never inside a number
        if match is None:
            raise PitfleetError(f"{name}: {item!r} is not an integer or span; write e.g. 1-12 or 0,3,7")
        start = int(match.group(1))
        end = int(match.group(2)) if match.group(2) is not None else start
        if end < start:
            raise PitfleetError(f"{name}: span {item!r} runs backwards; write {end}-{start}")
        # Check bounds before expanding, so a huge span cannot exhaust memory.
        if high is not None and end > high:
            raise PitfleetError(f"{name}: {end} is above the largest allowed value {high}{_allowed(low, high)}")
        if end - start >= MAX_VALUES:
            raise PitfleetError(f"{name}: span {item!r} has more than {MAX_VALUES} values")
        values.update(range(start, end + 1))
        if len(values) > MAX_VALUES:
            raise PitfleetError(f"{name}: more than {MAX_VALUES} values")
    ordered = sorted(values)
    if low is not None and ordered[0] < low:
        raise PitfleetError(f"{name}: {ordered[0]} is below the smallest allowed value {low}{_allowed(low, high)}")
    if high is not None and ordered[-1] > high:
        raise PitfleetError(f"{name}: {ordered[-1]} is above the largest allowed value {high}{_allowed(low, high)}")
    return ordered


def parse_seeds(text: str, *, name: str = "--seeds") -> list[int]:
    """Parse a range of seeds: :func:`parse_range` within 0..:data:`MAX_SEED`, the bound of every seed."""
    return parse_range(text, name=name, low=0, high=MAX_SEED)


def _allowed(low: int | None, high: int | None) -> str:
    return f" (allowed: {low}..{high})" if low is not None and high is not None else ""
