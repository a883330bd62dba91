"""``python -m pitfleet.cli``: the ``pitfleet`` command."""

import sys

from pitfleet.cli.main import main

sys.exit(main())
