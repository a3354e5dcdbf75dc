from __future__ import annotations

import math

import pytest

from ecocruise.model import _units as units


def test_speed_conversions_round_trip():
    assert float(units.kmh_to_mps(108.0)) == pytest.approx(30.0)
    assert float(units.mps_to_kmh(units.kmh_to_mps(77.7))) == pytest.approx(77.7)
    assert float(units.mph_to_mps(65.0)) == pytest.approx(29.0576, abs=1e-4)
    assert float(units.rad_s_to_rpm(units.rpm_to_rad_s(2500.0))) == pytest.approx(2500.0)


def test_fuel_economy_known_value():
    # 1 US gallon of gasoline over 30 miles is 30 mpg and 7.84 L/100 km
    fuel_kg = units.US_GALLON_L * units.GASOLINE_DENSITY_KG_PER_L
    distance = 30 * units.MILE_M
    assert units.mpg_us(fuel_kg, distance) == pytest.approx(30.0, rel=1e-12)
    assert units.l_per_100km(fuel_kg, distance) == pytest.approx(235.215 / 30.0, rel=1e-5)


def test_no_fuel_is_infinite_mpg_and_bad_distance_rejected():
    assert math.isinf(units.mpg_us(0.0, 1000.0))
    with pytest.raises(ValueError):
        units.mpg_us(1.0, 0.0)
    with pytest.raises(ValueError):
        units.l_per_100km(1.0, -5.0)
