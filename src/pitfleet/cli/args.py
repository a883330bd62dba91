"""What every command shares: the parser class, argument validators, output paths, and settings named as flags."""

from __future__ import annotations

import argparse
import os
import re
from collections.abc import Callable
from pathlib import Path

from pitfleet.console import printable
from pitfleet.errors import PitfleetError
from pitfleet.mine.limits import MAX_SHIFT_HOURS, MIN_TRACE_INTERVAL_S
from pitfleet.mine.presets import N_TEST_SETS

EXIT_USAGE = 2

MINE_HELP = "a preset (simple, moderate, difficult) or a mine file (.toml)"

SETTING_FLAGS = {
    "policy": "--policy",
    "teacher": "--teacher",
    "suggest": "--suggest",
    "run_dir": "--run-dir",
    "resume": "--resume",
    "force": "--force",
    "config": "--config",
    "test_set": "--test-set",
    "out": "--out",
}
"""library settings whose errors are errors of a flag: a message ``setting: ...`` prints as ``--flag: ...``"""

_QUOTED_SETTING = re.compile(r"`([a-z][a-z0-9_]*)`")


def flag_of(setting: str) -> str:
    """The flag of a library setting (``run_dir`` is ``--run-dir``)."""
    return SETTING_FLAGS.get(setting, "--" + setting.replace("_", "-"))


def as_flags(message: str) -> str:
    """A library error as the command line says it: settings named by their flags.

    The one place where settings become flags: a leading ``setting:`` of :data:`SETTING_FLAGS` becomes its flag,
    and a setting the library quotes in backticks (``drop `resume```) becomes ``--resume``.
    """
    head, sep, rest = message.partition(": ")
    if sep and head in SETTING_FLAGS:
        message = f"{SETTING_FLAGS[head]}{sep}{rest}"
    return _QUOTED_SETTING.sub(lambda match: flag_of(match.group(1)), message)


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line naming the fix."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {printable(message)} (see {self.prog} --help)\n")


def positive_int(flag: str, minimum: int = 1, maximum: int | None = None, span: bool = False) -> Callable[[str], int]:
    """A parser of a whole number in [minimum, maximum] (no upper bound when ``maximum`` is None).

    ``span`` words the message as a range to pick from (``--test-set must be 1..12, got 13``) rather than as
    bounds (``--trucks must be at most 2000, got 2001``).
    """

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            what = f"an integer {minimum}..{maximum}" if span else "a whole number"
            raise argparse.ArgumentTypeError(f"{flag} must be {what}, got {text!r}") from None
        if span and maximum is not None and not minimum <= value <= maximum:
            raise argparse.ArgumentTypeError(f"{flag} must be {minimum}..{maximum}, got {value}")
        if value < minimum:
            bound = "0 or more" if minimum == 0 and maximum is None else f"at least {minimum}"
            raise argparse.ArgumentTypeError(f"{flag} must be {bound}, got {value}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"{flag} must be at most {maximum}, got {value}")
        return value

    return parse


def positive_float(flag: str) -> Callable[[str], float]:
    """A parser of a finite positive number."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be a number, got {text!r}") from None
        if not (value > 0 and value < float("inf")):
            raise argparse.ArgumentTypeError(f"{flag} must be positive, got {text}")
        return value

    return parse


def float_between(flag: str, low: float, high: float, why: str) -> Callable[[str], float]:
    """A parser of a number in [low, high]; ``why`` ends the message of a value out of range."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be a number, got {text!r}") from None
        if not low <= value <= high:  # NaN fails too
            raise argparse.ArgumentTypeError(f"{flag} must be between {low:g} and {high:g}, got {text} ({why})")
        return value

    return parse


test_set = positive_int("--test-set", maximum=N_TEST_SETS, span=True)
seed = positive_int("--seed", minimum=0)
hours = float_between("--hours", 0.01, MAX_SHIFT_HOURS, "a shift of 36 seconds to one week")
trace_interval = float_between("--trace-interval", MIN_TRACE_INTERVAL_S, 3600.0, "seconds between samples")

TEST_SET_HELP = f"preset test set 1..{N_TEST_SETS} (default 1)"
HOURS_HELP = "shift length, at most 168 (default 8)"


def output_path(text: str, suffix: str, flag: str = "-o") -> Path:
    """An output file of ``flag``, checked before any work is done.

    One rule for every output flag: the file goes into a folder that exists and is writable (a missing folder
    is refused, never created), the path is not a folder itself, and it ends in ``suffix``.
    """
    out = Path(text)
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise PitfleetError(f"{flag}: {parent} is a file, not a folder; give a path inside a folder")
            break
    if out.is_dir():
        raise PitfleetError(f"{flag}: {out} is a folder; give a file path ending in {suffix}")
    folder = out.parent
    if not folder.is_dir():
        raise PitfleetError(f"{flag}: folder {folder} does not exist; create it first (mkdir -p {folder}) or "
                            "write into an existing folder")
    if out.suffix.lower() != suffix:
        raise PitfleetError(f"{flag}: {out} should end in {suffix}")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PitfleetError(f"{flag}: folder {folder} is not writable; write into a folder you can write to")
    if out.exists() and not out.is_file():
        raise PitfleetError(f"{flag}: {out} exists and is not a regular file; give another path")
    return out
