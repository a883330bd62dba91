"""``python -m pitfleet``: the ``pitfleet`` command."""

import sys

from pitfleet.cli.main import main

sys.exit(main())
