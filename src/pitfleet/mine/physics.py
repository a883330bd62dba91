"""Truck physics: speed from power and resistance, fuel from power demand, per-cell travel times.

Rimpull model: the force needed to climb is ``gross mass x g x (grade + rolling resistance) / 100``; the truck
runs at ``min(max speed, efficiency x power / force)``. When grade plus rolling resistance is negative the truck
is braking, and the retarder's power caps speed the same way. Slope comes from elevation only; terrain sets
rolling resistance only, so a slope is never counted twice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pitfleet.mine.grid import DIRECTIONS, Grid
from pitfleet.mine.trucks import TruckType

G = 9.81
"""gravitational acceleration, m/s^2"""
DIESEL_DENSITY_G_PER_L = 840.0
CO2_KG_PER_L = 2.68
"""kg of CO2 emitted per litre of diesel burnt"""


def _resistance_n(truck: TruckType, loaded: bool, grade_pct: np.ndarray | float, rr_pct: np.ndarray | float):
    return truck.gross_mass_t(loaded) * 1000.0 * G * (np.asarray(grade_pct) + np.asarray(rr_pct)) / 100.0


def speed_kmh(
    truck: TruckType, loaded: bool, grade_pct: np.ndarray | float, rr_pct: np.ndarray | float
) -> np.ndarray | float:
    """Steady speed of a truck on a grade, km/h.

    Args:
        truck: the truck type.
        loaded: whether it carries a full payload.
        grade_pct: grade in the direction of travel, % (uphill positive).
        rr_pct: rolling resistance, %.

    Returns:
        Speed in km/h, a float for scalar input, else an array of the broadcast shape.
    """
    force_n = _resistance_n(truck, loaded, grade_pct, rr_pct)
    with np.errstate(divide="ignore"):
        climb_ms = np.where(force_n > 0, truck.efficiency * truck.power_kw * 1000.0 / force_n, np.inf)
        brake_ms = np.where(force_n < 0, truck.retarder_kw * 1000.0 / -force_n, np.inf)
    speed = np.minimum(np.minimum(climb_ms, brake_ms) * 3.6, truck.max_speed_kmh)
    return float(speed) if speed.ndim == 0 else speed


def fuel_burn_lph(
    truck: TruckType, loaded: bool, grade_pct: np.ndarray | float, rr_pct: np.ndarray | float
) -> np.ndarray | float:
    """Fuel burn while driving at steady speed, litres per hour.

    Burn is idle burn plus the engine load factor (power demanded / rated power, clipped to [0, 1]) times the
    extra burn of full load: ``power x bsfc / density - idle``.

    Args:
        truck: the truck type.
        loaded: whether it carries a full payload.
        grade_pct: grade in the direction of travel, %.
        rr_pct: rolling resistance, %.

    Returns:
        Litres per hour, float for scalar input, else an array.
    """
    force_n = _resistance_n(truck, loaded, grade_pct, rr_pct)
    speed_ms = np.asarray(speed_kmh(truck, loaded, grade_pct, rr_pct)) / 3.6
    demand_kw = np.maximum(force_n, 0.0) * speed_ms / truck.efficiency / 1000.0
    load_factor = np.clip(demand_kw / truck.power_kw, 0.0, 1.0)
    full_lph = full_load_burn_lph(truck)
    burn = truck.idle_burn_lph + load_factor * (full_lph - truck.idle_burn_lph)
    return float(burn) if burn.ndim == 0 else burn


def full_load_burn_lph(truck: TruckType) -> float:
    """Fuel burn at rated power, litres per hour."""
    return truck.power_kw * truck.bsfc_g_per_kwh / DIESEL_DENSITY_G_PER_L


@dataclass(frozen=True)
class MoveCosts:
    """Cost of moving from each cell to its neighbour in each direction, for one truck type and load.

    Arrays have shape (4, rows, cols), directions N, E, S, W. Impossible moves (off-road, obstacle, steeper
    than the truck may drive) have infinite time and length.
    """

    time_s: np.ndarray
    fuel_l: np.ndarray
    length_m: np.ndarray


def move_costs(grid: Grid, truck: TruckType, loaded: bool) -> MoveCosts:
    """Per-move travel time, fuel and slope length on a grid for one truck type, loaded or empty.

    Each move runs centre to centre over the slope length; rolling resistance is the mean of the two cells'.
    A truck type with constant speeds (``empty_speed_kmh``, ``loaded_speed_kmh``) drives at them and burns its
    idle rate; its grade limit still applies.

    Args:
        grid: the mine grid.
        truck: the truck type.
        loaded: whether it carries a full payload.

    Returns:
        MoveCosts with arrays of shape (4, rows, cols).
    """
    grades = grid.grades_pct()  # (4, rows, cols), NaN where not a road-to-road move
    rr = grid.rolling_resistance_pct()
    time_s = np.full(grades.shape, np.inf)
    fuel_l = np.full(grades.shape, np.inf)
    length_m = np.full(grades.shape, np.inf)
    for d in range(len(DIRECTIONS)):
        rr_move = (rr + grid.neighbour_shift(rr, d, np.nan)) / 2.0
        ok = np.isfinite(grades[d]) & (np.abs(np.nan_to_num(grades[d])) <= truck.max_grade_pct + 1e-9)
        grade = np.where(ok, grades[d], 0.0)
        rr_ok = np.where(ok, rr_move, 2.0)
        length = grid.cell_size_m * np.sqrt(1.0 + (grade / 100.0) ** 2)
        constant = truck.constant_speed_kmh(loaded)
        if constant is not None:  # a truck with constant speeds (OpenMines style) ignores grade and terrain
            speed_ms = np.full(grade.shape, constant / 3.6)
            burn = np.full(grade.shape, truck.idle_burn_lph)
        else:
            speed_ms = np.asarray(speed_kmh(truck, loaded, grade, rr_ok)) / 3.6
            burn = np.asarray(fuel_burn_lph(truck, loaded, grade, rr_ok))
        seconds = length / speed_ms
        time_s[d] = np.where(ok, seconds, np.inf)
        fuel_l[d] = np.where(ok, burn * seconds / 3600.0, np.inf)
        length_m[d] = np.where(ok, length, np.inf)
    return MoveCosts(time_s=time_s, fuel_l=fuel_l, length_m=length_m)
