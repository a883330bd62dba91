"""Truck types, the catalogue of realistic classes, and fleets."""

from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class TruckType:
    """A class of haul truck. Figures are per truck.

    Attributes:
        name: identifier used by the fleet table.
        payload_t: rated payload, tonnes.
        empty_mass_t: empty operating mass, tonnes.
        power_kw: net engine power at the flywheel, kW.
        max_speed_kmh: top speed on the flat, km/h.
        max_grade_pct: steepest grade (either way) the truck is allowed to drive, %.
        fuel_tank_l: tank capacity, litres.
        idle_burn_lph: fuel burn at idle, litres per hour.
        efficiency: drivetrain efficiency from flywheel to wheels, in (0, 1].
        retarder_kw: braking power the retarder can absorb downhill, kW; caps downhill speed.
        bsfc_g_per_kwh: brake-specific fuel consumption at full load, grams of diesel per kWh.
        refuel_threshold_pct: a truck below this tank level heads for fuel at its next decision, %.
        empty_speed_kmh: a constant speed when empty, km/h, instead of the rimpull physics (None: physics);
            the matrix form of graph mines needs it (OpenMines trucks drive at one speed).
        loaded_speed_kmh: a constant speed when loaded, km/h (None: physics); given with ``empty_speed_kmh``.
    """

    name: str
    payload_t: float
    empty_mass_t: float
    power_kw: float
    max_speed_kmh: float
    max_grade_pct: float
    fuel_tank_l: float
    idle_burn_lph: float
    efficiency: float = 0.85
    retarder_kw: float = 0.0
    bsfc_g_per_kwh: float = 210.0
    refuel_threshold_pct: float = 20.0
    empty_speed_kmh: float | None = None
    loaded_speed_kmh: float | None = None

    def constant_speed_kmh(self, loaded: bool) -> float | None:
        """The truck's constant speed in this load state, or None when it drives by the physics."""
        return self.loaded_speed_kmh if loaded else self.empty_speed_kmh

    def __post_init__(self) -> None:
        if self.retarder_kw == 0.0:
            # Electric-drive and mechanical retarders on these classes absorb roughly 1.5x engine power.
            object.__setattr__(self, "retarder_kw", 1.5 * self.power_kw)

    def gross_mass_t(self, loaded: bool) -> float:
        """Operating mass, tonnes, empty or with a full payload."""
        return self.empty_mass_t + (self.payload_t if loaded else 0.0)

    def scaled(self, **factors: float) -> TruckType:
        """A copy with the named numeric fields multiplied by the given factors."""
        return replace(self, **{key: getattr(self, key) * value for key, value in factors.items()})


# Figures approximate public specification sheets of common rigid-frame haul trucks in each class
# (about 90 t: Cat 777G / Komatsu HD785; about 140 t: Cat 785D / Komatsu HD1500; about 220 t: Cat 793F /
# Komatsu 830E). Idle burn and grade limits are typical operating values, not specifications.
CATALOGUE: dict[str, TruckType] = {
    "class_90t": TruckType(
        name="class_90t", payload_t=90.7, empty_mass_t=72.5, power_kw=758.0, max_speed_kmh=67.0,
        max_grade_pct=15.0, fuel_tank_l=1136.0, idle_burn_lph=18.0,
    ),
    "class_140t": TruckType(
        name="class_140t", payload_t=136.0, empty_mass_t=113.0, power_kw=1005.0, max_speed_kmh=55.0,
        max_grade_pct=14.0, fuel_tank_l=1893.0, idle_burn_lph=25.0,
    ),
    "class_220t": TruckType(
        name="class_220t", payload_t=220.0, empty_mass_t=165.0, power_kw=1976.0, max_speed_kmh=60.0,
        max_grade_pct=12.0, fuel_tank_l=4354.0, idle_burn_lph=35.0,
    ),
}


@dataclass(frozen=True)
class FleetEntry:
    """``count`` trucks of the truck type named ``truck_type``."""

    truck_type: str
    count: int


def rescale_fleet(fleet: tuple[FleetEntry, ...], n_trucks: int) -> tuple[FleetEntry, ...]:
    """Rescale a fleet to ``n_trucks`` keeping its mix of types (largest-remainder rounding).

    Every type keeps at least one truck when ``n_trucks`` allows, so a rescaled fleet never loses a class.

    Args:
        fleet: the fleet to rescale; counts must be positive.
        n_trucks: the new total, at least 1.

    Returns:
        A fleet with the same types in the same order, counts summing to ``n_trucks``; types left with zero
        trucks are dropped.
    """
    if n_trucks < 1:
        raise ValueError(f"trucks: must be at least 1, got {n_trucks}")
    total = sum(entry.count for entry in fleet)
    shares = [entry.count * n_trucks / total for entry in fleet]
    counts = [int(share) for share in shares]
    if n_trucks >= len(fleet):
        counts = [max(1, c) for c in counts]
    order = sorted(range(len(fleet)), key=lambda i: (-(shares[i] - int(shares[i])), i))
    i = 0
    while sum(counts) < n_trucks:
        counts[order[i % len(order)]] += 1
        i += 1
    while sum(counts) > n_trucks:
        # Take from the type most over its share, never below one while the total allows one each.
        j = max(range(len(fleet)), key=lambda k: (counts[k] - shares[k], -k))
        counts[j] -= 1
    return tuple(FleetEntry(e.truck_type, c) for e, c in zip(fleet, counts, strict=True) if c > 0)
