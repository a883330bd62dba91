"""How commands print: one console width rule and mean ± half-width cells (a shift's KPI rows come from
``ShiftResult.kpi_rows``, the one list of KPIs)."""

from __future__ import annotations

import os
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rich.console import Console

PIPED_WIDTH = 200
"""columns of a table printed into a pipe or a file (no terminal, no COLUMNS): wide enough that no command's
table folds at rich's default of 80 columns"""


def console() -> Console:
    """The console every command prints its tables to.

    On a terminal, or with ``COLUMNS`` set, rich uses that width; otherwise (piped output has no width) tables
    get :data:`PIPED_WIDTH` columns instead of being folded at 80.
    """
    from rich.console import Console

    return Console(width=None if sys.stdout.isatty() or "COLUMNS" in os.environ else PIPED_WIDTH)


def pm(mean: float, half: float, fmt: str) -> str:
    """``mean ± half`` in ``fmt``; ``-`` for no mean (NaN), the mean alone for no half-width (NaN)."""
    if mean != mean:  # NaN
        return "-"
    text = format(mean, fmt)
    return text if half != half else f"{text} ± {format(half, fmt)}"
