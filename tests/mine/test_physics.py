import math

import numpy as np
import pytest

from pitfleet.mine import CATALOGUE, TruckType, fuel_burn_lph, move_costs, speed_kmh
from pitfleet.mine.physics import CO2_KG_PER_L, G, full_load_burn_lph

from .helpers import grid_from_ascii

BIG = TruckType(
    name="t220", payload_t=220.0, empty_mass_t=165.0, power_kw=1976.0, max_speed_kmh=60.0, max_grade_pct=15.0,
    fuel_tank_l=4000.0, idle_burn_lph=35.0, efficiency=0.85,
)


def test_loaded_220t_truck_on_10pct_grade_runs_13_kmh():
    # 385 t x 9.81 x 0.12 = 453.2 kN; 0.85 x 1976 kW / 453.2 kN = 3.706 m/s = 13.34 km/h
    speed = speed_kmh(BIG, True, 10.0, 2.0)
    assert speed == pytest.approx(13.0, abs=1.0)
    assert speed == pytest.approx(0.85 * 1976e3 / (385e3 * G * 0.12) * 3.6, rel=1e-12)


def test_empty_truck_on_the_flat_reaches_max_speed():
    assert speed_kmh(BIG, False, 0.0, 2.0) == 60.0


def test_downhill_speed_is_capped_by_the_retarder():
    # braking force 385 t x 9.81 x 0.08 = 302.1 kN; retarder 1.5 x 1976 kW -> 9.81 m/s = 35.3 km/h
    expected = 1.5 * 1976e3 / (385e3 * G * 0.08) * 3.6
    assert speed_kmh(BIG, True, -10.0, 2.0) == pytest.approx(expected, rel=1e-12)
    assert speed_kmh(BIG, True, -10.0, 2.0) < speed_kmh(BIG, True, -4.0, 2.0)


def test_loaded_is_slower_than_empty_uphill_and_mud_slower_than_road():
    assert speed_kmh(BIG, True, 8.0, 2.0) < speed_kmh(BIG, False, 8.0, 2.0)
    assert speed_kmh(BIG, True, 0.0, 10.0) < speed_kmh(BIG, True, 0.0, 2.0)


def test_speed_is_vectorised():
    out = speed_kmh(BIG, True, np.array([0.0, 10.0]), np.array([2.0, 2.0]))
    assert out.shape == (2,)
    assert out[1] == pytest.approx(speed_kmh(BIG, True, 10.0, 2.0))


def test_fuel_burn_at_full_load_and_idle():
    # climbing at rated power: 1976 kW x 210 g/kWh / 840 g/L = 494 L/h
    assert full_load_burn_lph(BIG) == pytest.approx(494.0)
    assert fuel_burn_lph(BIG, True, 10.0, 2.0) == pytest.approx(494.0)
    # downhill the engine idles
    assert fuel_burn_lph(BIG, True, -10.0, 2.0) == pytest.approx(35.0)


def test_fuel_burn_part_load_by_hand():
    # empty on the flat at 60 km/h: 165 t x 9.81 x 0.02 = 32.37 kN x 16.67 m/s / 0.85 = 634.8 kW
    demand_kw = 165e3 * G * 0.02 * (60 / 3.6) / 0.85 / 1000
    expected = 35.0 + demand_kw / 1976.0 * (494.0 - 35.0)
    assert fuel_burn_lph(BIG, False, 0.0, 2.0) == pytest.approx(expected, rel=1e-9)


def test_co2_factor():
    assert CO2_KG_PER_L == 2.68


def test_move_costs_by_hand():
    # two road cells 10 m apart, the east one 1 m higher: a 10% grade east, -10% west
    grid = grid_from_ascii("#..#", cell_size_m=10.0, elevation=np.array([[0.0, 0.0, 1.0, 0.0]]))
    truck = CATALOGUE["class_220t"]
    costs = move_costs(grid, truck, loaded=True)
    east, west = 1, 3
    length = math.hypot(10.0, 1.0)
    up = speed_kmh(truck, True, 10.0, 2.0) / 3.6
    down = speed_kmh(truck, True, -10.0, 2.0) / 3.6
    assert costs.time_s[east, 0, 1] == pytest.approx(length / up)
    assert costs.time_s[west, 0, 2] == pytest.approx(length / down)
    assert costs.length_m[east, 0, 1] == pytest.approx(length)
    assert costs.fuel_l[east, 0, 1] == pytest.approx(fuel_burn_lph(truck, True, 10.0, 2.0) * length / up / 3600)
    # off-road moves are impossible
    assert np.isinf(costs.time_s[west, 0, 1])
    assert np.isinf(costs.time_s[east, 0, 2])


def test_grade_limit_makes_moves_impossible():
    grid = grid_from_ascii("..", cell_size_m=10.0, elevation=np.array([[0.0, 1.3]]))  # 13%
    assert np.isinf(move_costs(grid, CATALOGUE["class_220t"], True).time_s[1, 0, 0])  # 12% limit
    assert np.isfinite(move_costs(grid, CATALOGUE["class_90t"], True).time_s[1, 0, 0])  # 15% limit
    # the limit holds both ways
    assert np.isinf(move_costs(grid, CATALOGUE["class_220t"], False).time_s[3, 0, 1])
