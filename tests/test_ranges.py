"""The one range syntax for flags that take several integers: ``1-12``, ``0,3,7``, ``1-3,7``."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from pitfleet.errors import PitfleetError
from pitfleet.ranges import parse_range


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        pytest.param("1-12", list(range(1, 13)), id="span"),
        pytest.param("0,3,7", [0, 3, 7], id="list"),
        pytest.param("1-3,7", [1, 2, 3, 7], id="span-and-value"),
        pytest.param("5", [5], id="single"),
        pytest.param("5-5", [5], id="one-value-span"),
        pytest.param("7,3,0", [0, 3, 7], id="sorted"),
        pytest.param("3,3,1-4,2", [1, 2, 3, 4], id="duplicates-dropped"),
        pytest.param("1-5,3-8", [1, 2, 3, 4, 5, 6, 7, 8], id="overlapping-spans"),
        pytest.param(" 1 - 3 , 7 ", [1, 2, 3, 7], id="whitespace"),
        pytest.param("\t2,\n4 ", [2, 4], id="tabs-and-newlines"),
        pytest.param("007", [7], id="leading-zeros"),
    ],
)
def test_parse_range(text: str, expected: list[int]):
    assert parse_range(text) == expected


def test_parse_range_within_bounds():
    assert parse_range("1-12", name="--test-set", low=1, high=12) == list(range(1, 13))
    assert parse_range("1", low=1, high=1) == [1]


@pytest.mark.parametrize(
    ("text", "phrase"),
    [
        pytest.param("", "empty item", id="empty"),
        pytest.param("   ", "empty item", id="blank"),
        pytest.param("1,,2", "empty item in '1,,2'", id="empty-item"),
        pytest.param("1,2,", "empty item", id="trailing-comma"),
        pytest.param(",1", "empty item", id="leading-comma"),
        pytest.param("a", "'a' is not an integer or span", id="letter"),
        pytest.param("1-b", "'1-b' is not an integer or span", id="letter-in-span"),
        pytest.param("1.5", "'1.5' is not an integer or span", id="decimal"),
        pytest.param("1-", "'1-' is not an integer or span", id="open-span"),
        pytest.param("-3", "'-3' is not an integer or span", id="leading-dash"),
        pytest.param("1-2-3", "'1-2-3' is not an integer or span", id="double-span"),
        pytest.param("3-1", "span '3-1' runs backwards; write 1-3", id="reversed-span"),
        pytest.param(
            "1_000", "is not an integer or span", id="underscore-digits",
        ),
        pytest.param(
            "\u0663", "is not an integer or span", id="non-ascii-digit",
        ),
    ],
)
def test_parse_range_rejects(text: str, phrase: str):
    with pytest.raises(PitfleetError) as info:
        parse_range(text, name="--seeds")
    message = str(info.value)
    assert message.startswith("--seeds: "), message
    assert phrase in message, message
    assert "\n" not in message


@pytest.mark.parametrize(
    ("text", "low", "high", "phrase"),
    [
        pytest.param("0-12", 1, 12, "0 is below the smallest allowed value 1", id="below-low"),
        pytest.param("1-13", 1, 12, "13 is above the largest allowed value 12", id="above-high"),
        pytest.param("3,99", None, 12, "99 is above the largest allowed value 12", id="above-high-no-low"),
        pytest.param("0", 1, None, "0 is below the smallest allowed value 1", id="below-low-no-high"),
    ],
)
def test_parse_range_bounds(text: str, low: int | None, high: int | None, phrase: str):
    with pytest.raises(PitfleetError) as info:
        parse_range(text, name="--test-set", low=low, high=high)
    message = str(info.value)
    assert message.startswith("--test-set: "), message
    assert phrase in message, message


def test_error_is_a_pitfleet_error_not_a_bare_value_error():
    with pytest.raises(PitfleetError):
        parse_range("x")


@pytest.mark.skipif(sys.platform != "linux", reason="uses RLIMIT_AS to cap the child's memory")
def test_huge_span_fails_fast_on_bounds():
    # Run in a child with a 1 GiB address-space limit, so the bug cannot eat this machine's memory.
    code = textwrap.dedent(
        """
        import resource
        resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))
        from pitfleet.errors import PitfleetError
        from pitfleet.ranges import parse_range
        try:
            parse_range("1-1000000000000", name="--test-set", low=1, high=12)
        except PitfleetError as err:
            print(err)
        """
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 0, result.stderr[-500:]
    assert "--test-set: " in result.stdout and "above the largest allowed value 12" in result.stdout


@pytest.mark.parametrize("text", ["1 0", "1 0-12", "1-1 2", "1_0", "\u0663", "1-\u0663", "0x1", "+3"])
def test_parse_range_numbers_are_plain_ascii_decimal(text: str):
    with pytest.raises(PitfleetError, match=r"is not an integer or span"):
        parse_range(text, name="--seeds")


def test_parse_seeds_has_the_one_seed_bound():
    from pitfleet.ranges import MAX_SEED, parse_seeds

    assert parse_seeds("2147483646-2147483647") == [MAX_SEED - 1, MAX_SEED]
    with pytest.raises(PitfleetError, match=r"^--seeds: 2147483648 is above .* \(allowed: 0\.\.2147483647\)$"):
        parse_seeds("2147483647-2147483648")
