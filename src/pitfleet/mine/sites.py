"""Sites on road cells: loading points (shovels), dump points, fuel bays and the depot."""

from __future__ import annotations

import math
from dataclasses import dataclass

MATERIALS = ("ore", "waste")
DUMP_KINDS = {"crusher": "ore", "stockpile": "ore", "waste_dump": "waste"}
"""dump kind -> the material it accepts"""


@dataclass(frozen=True)
class LoadingPoint:
    """A shovel or loader. Load time comes from passes of a bucket, or from a dig rate.

    Attributes:
        symbol: the character that marks it on the map.
        name: a readable name.
        cell: (row, col) of its cell.
        material: ``ore`` or ``waste``.
        bucket_t: tonnes per bucket pass (needed with ``pass_time_s``).
        pass_time_s: seconds per pass (give this or ``dig_rate_tph``).
        dig_rate_tph: loading rate, tonnes per hour (give this or ``pass_time_s``).
        bays: trucks that can be loaded at once.
        spot_time_s: seconds to manoeuvre into position under the shovel.
    """

    symbol: str
    name: str
    cell: tuple[int, int]
    material: str
    bucket_t: float | None = None
    pass_time_s: float | None = None
    dig_rate_tph: float | None = None
    bays: int = 1
    spot_time_s: float = 30.0

    def load_time_s(self, payload_t: float) -> float:
        """Seconds to fill a truck of ``payload_t`` (whole bucket passes, or tonnes over the dig rate)."""
        if self.pass_time_s is not None:
            assert self.bucket_t is not None
            return math.ceil(payload_t / self.bucket_t - 1e-9) * self.pass_time_s
        assert self.dig_rate_tph is not None
        return payload_t / self.dig_rate_tph * 3600.0


@dataclass(frozen=True)
class DumpPoint:
    """A crusher or stockpile (ore) or a waste dump (waste).

    Attributes:
        symbol: the character that marks it on the map.
        name: a readable name.
        cell: (row, col) of its cell.
        kind: ``crusher``, ``stockpile`` or ``waste_dump``.
        dump_time_s: seconds to tip a load.
        bays: trucks that can dump at once.
        throughput_tph: most tonnes per hour it accepts (a crusher's capacity); None for no limit.
    """

    symbol: str
    name: str
    cell: tuple[int, int]
    kind: str
    dump_time_s: float = 60.0
    bays: int = 1
    throughput_tph: float | None = None

    @property
    def material(self) -> str:
        """The material this dump accepts."""
        return DUMP_KINDS[self.kind]


@dataclass(frozen=True)
class FuelBay:
    """A fuel station. ``refuel_rate_lpm`` is litres per minute per bay."""

    symbol: str
    name: str
    cell: tuple[int, int]
    bays: int = 1
    refuel_rate_lpm: float = 500.0
    setup_time_s: float = 120.0


@dataclass(frozen=True)
class Depot:
    """Where trucks park and, optionally, start the shift."""

    symbol: str
    name: str
    cell: tuple[int, int]


Site = LoadingPoint | DumpPoint | FuelBay | Depot
