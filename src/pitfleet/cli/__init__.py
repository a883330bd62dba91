"""``pitfleet`` command line: parse, call one library function, print. Every user error is one line on stderr
and exit status 2.

One module per command group (:mod:`~pitfleet.cli.mine`, :mod:`~pitfleet.cli.simulate`,
:mod:`~pitfleet.cli.evaluate`, :mod:`~pitfleet.cli.train` with ``plot``, :mod:`~pitfleet.cli.gmm`,
:mod:`~pitfleet.cli.checkpoint`); :mod:`~pitfleet.cli.args` holds the shared validators and the table that names
library settings by their flags, :mod:`~pitfleet.cli.tables` the console and the table cells.
"""

from pitfleet.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
