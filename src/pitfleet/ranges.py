"""One range syntax for every flag that takes several integers: ``1-12``, ``0,3,7``, ``1-3,7``."""

from __future__ import annotations

from pitfleet.errors import PitfleetError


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
        start_text, sep, end_text = item.partition("-")
        try:
            start = int(start_text)
            end = int(end_text) if sep else start
        except ValueError:
            raise PitfleetError(f"{name}: {item!r} is not an integer or span; write e.g. 1-12 or 0,3,7") from None
        if end < start:
            raise PitfleetError(f"{name}: span {item!r} runs backwards; write {end}-{start}")
        values.update(range(start, end + 1))
    ordered = sorted(values)
    if low is not None and ordered[0] < low:
        raise PitfleetError(f"{name}: {ordered[0]} is below the smallest allowed value {low}")
    if high is not None and ordered[-1] > high:
        raise PitfleetError(f"{name}: {ordered[-1]} is above the largest allowed value {high}")
    return ordered
