"""The ``pitfleet`` command: the top-level parser and ``main``, which prints every user error as one line."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from pitfleet.cli import checkpoint, evaluate, gmm, mine, reproduce, serve, simulate, train
from pitfleet.cli.args import EXIT_USAGE, Parser, as_flags
from pitfleet.console import printable
from pitfleet.errors import PitfleetError, one_line

EXIT_BROKEN_PIPE = 141
"""the exit status when stdout's reader stops early (128 + SIGPIPE, as a shell reports a command killed by it)"""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``pitfleet`` command."""
    parser = Parser(prog="pitfleet", description="Haul-truck dispatch and routing for open-pit mines.")
    parser.add_argument("--version", action="version", version=f"pitfleet {_version()}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    mine.add_commands(commands)
    simulate.add_commands(commands)
    evaluate.add_commands(commands)
    train.add_train(commands)
    gmm.add_commands(commands)
    checkpoint.add_commands(commands)
    train.add_plot(commands)
    reproduce.add_commands(commands)
    serve.add_commands(commands)
    return parser


def _version() -> str:
    from pitfleet import __version__

    return __version__


def error_line(err: PitfleetError) -> str:
    """The one line ``main`` prints for a user error: settings named by their flags, control characters escaped."""
    return f"pitfleet: error: {printable(one_line(as_flags(str(err))))}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``pitfleet`` command; returns the exit status."""
    parser = build_parser()
    words = list(sys.argv[1:] if argv is None else argv)
    if len(words) > 1 and any(len(w) > 2 and "--version".startswith(w) for w in words[:1]):
        parser.error(f"--version: takes no other arguments, got {' '.join(words[1:])!r}; run pitfleet --version "
                     "alone")
    args = parser.parse_args(words)
    try:
        status = int(args.handler(args))
        sys.stdout.flush()  # a reader gone away shows here, not in the interpreter's exit
        return status
    except PitfleetError as err:
        print(error_line(err), file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # the reader of stdout went away (pitfleet ... | head): not a path of the user's
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the exit's flush goes nowhere, quietly
        return EXIT_BROKEN_PIPE
    except OSError as err:  # a path the user gave cannot be read or written
        where = f": {printable(err.filename)}" if err.filename else ""
        print(f"pitfleet: error: {printable(err.strerror or err)}{where}; check the path and its folder",
              file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("pitfleet: interrupted", file=sys.stderr)
        return 130
