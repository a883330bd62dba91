"""How commands print: one console width rule, the KPI rows of a shift, and mean ± half-width cells."""

from __future__ import annotations

import os
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rich.console import Console

    from pitfleet.sim import ShiftResult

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


def kpi_rows(result: ShiftResult) -> list[tuple[str, str, str]]:
    """(json key, value, unit) of every KPI of a shift, as ``pitfleet simulate`` prints them."""
    r = result
    return [
        ("tons_delivered", f"{r.tons_delivered:,.0f}", "t"),
        ("ore_tons", f"{r.ore_tons:,.0f}", "t"),
        ("waste_tons", f"{r.waste_tons:,.0f}", "t"),
        ("cycles", f"{r.cycles}", "loads dumped"),
        ("wait_load_min", f"{r.wait_load_min:,.1f}", "truck-min queued at loaders"),
        ("wait_dump_min", f"{r.wait_dump_min:,.1f}", "truck-min queued at dumps"),
        ("wait_fuel_min", f"{r.wait_fuel_min:,.1f}", "truck-min queued at fuel bays"),
        ("wait_congestion_min", f"{r.wait_congestion_min:,.1f}", "truck-min delayed on roads"),
        ("wait_min_per_cycle", f"{r.wait_min_per_cycle:.2f}", "min"),
        *[(f"cycle_min.{k}", f"{v:.2f}", "min per cycle") for k, v in r.cycle_min.items()],
        ("truck_utilisation", f"{r.truck_utilisation:.1%}", "of truck time"),
        ("truck_availability", f"{r.truck_availability:.1%}", "of truck time"),
        ("match_factor_static", f"{r.match_factor_static:.2f}", "trucks x load time / (loaders x cycle)"),
        ("match_factor_observed", f"{r.match_factor_observed:.2f}", "same, from the shift"),
        ("fuel_l", f"{r.fuel_l:,.0f}", "L"),
        ("litres_per_ton", f"{r.litres_per_ton:.3f}", "L/t"),
        ("co2_kg_per_ton", f"{r.co2_kg_per_ton:.3f}", "kg/t"),
        ("distance_km", f"{r.distance_km:,.1f}", "km"),
        ("truck_breakdowns", f"{r.truck_breakdowns}", ""),
        ("shovel_breakdowns", f"{r.shovel_breakdowns}", ""),
        ("road_closures", f"{r.road_closures}", ""),
        ("refuels", f"{r.refuels}", ""),
        ("deadlocks_resolved", f"{r.deadlocks_resolved}", ""),
    ]


def pm(mean: float, half: float, fmt: str) -> str:
    """``mean ± half`` in ``fmt``; ``-`` for no mean (NaN), the mean alone for no half-width (NaN)."""
    if mean != mean:  # NaN
        return "-"
    text = format(mean, fmt)
    return text if half != half else f"{text} ± {format(half, fmt)}"
