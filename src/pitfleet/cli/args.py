"""What every command shares: the parser class, argument validators, output paths, and settings named as flags."""

from __future__ import annotations

import argparse
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pitfleet.console import printable
from pitfleet.errors import PitfleetError
from pitfleet.mine.limits import MAX_SHIFT_HOURS, MIN_TRACE_INTERVAL_S
from pitfleet.mine.presets import N_TEST_SETS
from pitfleet.ranges import MAX_SEED

EXIT_USAGE = 2

MINE_HELP = "a preset (simple, moderate, difficult) or a mine file (.toml)"

SETTING_FLAGS = {
    "policy": "--policy",
    "teacher": "--teacher",
    "suggest": "--suggest",
    "recipe": "--recipe",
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
    """An ArgumentParser whose errors are one line naming the fix, and which refuses empty values.

    An empty (or blank) value of any flag or argument, e.g. ``--test-sets ''``, is an error, never the default.
    """

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {printable(message)} (see {self.prog} --help)\n")

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:  # type: ignore[override]
        """Parse as argparse does, then refuse an empty value of this parser's own arguments."""
        parsed, rest = super().parse_known_args(args, namespace)
        for action in self._actions:
            value = getattr(parsed, action.dest, None)
            if isinstance(value, str) and not value.strip() and action.default != value:
                name = action.option_strings[-1] if action.option_strings else action.metavar or action.dest
                self.error(f"{name}: empty value; give a value or leave {name} out")
        return parsed, rest


_INT = re.compile(r"[+-]?[0-9]+", re.ASCII)
_FLOAT = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)


def strict_int(text: str) -> int:
    """A whole number written in plain ASCII decimal (optional sign), or ValueError.

    Python's ``int`` also takes ``1_0``, `` 3`` and non-ASCII digits (``\u0663``); mine files do not, and neither
    does any flag: one rule for every number a user types.
    """
    if not _INT.fullmatch(text):
        raise ValueError(f"not a plain decimal integer: {text!r}")
    return int(text)


def strict_float(text: str) -> float:
    """A number written in plain ASCII decimal (sign, point and exponent allowed), or ValueError.

    Refuses what ``float`` alone takes beyond that: underscores, surrounding blanks, non-ASCII digits,
    ``inf`` and ``nan``.
    """
    if not _FLOAT.fullmatch(text):
        raise ValueError(f"not a plain decimal number: {text!r}")
    return float(text)


def positive_int(flag: str, minimum: int = 1, maximum: int | None = None, span: bool = False,
                 note: str = "") -> Callable[[str], int]:
    """A parser of a whole number in [minimum, maximum] (no upper bound when ``maximum`` is None).

    ``span`` words the message as a range to pick from (``--test-set must be 1..12, got 13``) rather than as
    bounds (``--trucks must be at most 2000, got 2001``). ``note`` ends the message of a value above ``maximum``.
    """

    def parse(text: str) -> int:
        try:
            value = strict_int(text)
        except ValueError:
            what = f"an integer {minimum}..{maximum}" if span else "a whole number"
            raise argparse.ArgumentTypeError(f"{flag} must be {what}, got {text!r}") from None
        if span and maximum is not None and not minimum <= value <= maximum:
            raise argparse.ArgumentTypeError(f"{flag} must be {minimum}..{maximum}, got {value}")
        if value < minimum:
            bound = "0 or more" if minimum == 0 else f"at least {minimum}"
            raise argparse.ArgumentTypeError(f"{flag} must be {bound}, got {value}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"{flag} must be at most {maximum}, got {value}{note}")
        return value

    return parse


def positive_float(flag: str) -> Callable[[str], float]:
    """A parser of a finite positive number."""

    def parse(text: str) -> float:
        try:
            value = strict_float(text)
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
            value = strict_float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} must be a number, got {text!r}") from None
        if not low <= value <= high:  # NaN fails too
            raise argparse.ArgumentTypeError(f"{flag} must be between {low:g} and {high:g}, got {text} ({why})")
        return value

    return parse


test_set = positive_int("--test-set", maximum=N_TEST_SETS, span=True)
seed = positive_int("--seed", minimum=0, maximum=MAX_SEED, note=f" (seeds are 0..{MAX_SEED})")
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


DEFAULT_RUNS = Path("runs")
"""the default home of run folders (``runs/<algo>-<mine>-seed<S>``, ``runs/gmm-sweep``): created when missing"""


def run_folder(text: str, flag: str) -> Path:
    """A run folder of ``flag`` (``--run-dir``, a sweep's ``--out``), checked before any work is done.

    The output-folder rule for folders: the run folder itself may be created, its parent must exist (a missing
    parent is refused, never created: it is more likely a typo than a wish). The one exception is the default
    home of runs, ``runs`` in the current folder, which is pitfleet's own and is created when missing.
    """
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise PitfleetError(f"{flag}: {path} is a file, not a folder; give a folder for the run")
    folder = path.parent
    if folder == DEFAULT_RUNS and not folder.exists():
        folder.mkdir()
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise PitfleetError(f"{flag}: {parent} is a file, not a folder; give a path inside a folder")
            break
    if not folder.is_dir():
        raise PitfleetError(f"{flag}: folder {folder} does not exist; create it first (mkdir -p {folder}) or "
                            "put the run into an existing folder")
    return path
