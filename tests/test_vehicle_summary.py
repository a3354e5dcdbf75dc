"""Steady-cruise economy, the vehicle summary and the engine-map figure, for the paper's and a tabulated vehicle."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from ecocruise.model import (
    FORD_ESCAPE_2015,
    IDEAL_COAST,
    CoastFigures,
    CruiseEconomy,
    TabulatedFuelMap,
    VehicleSummary,
    acceleration_mps2,
    coast_figures,
    cut_torque_6th_nm,
    equilibrium_torque_nm,
    fuel_rate_kg_h,
    mpg_us,
    steady_cruise_economy,
    steady_cruise_fuel_rate_kg_h,
    summarize_vehicle,
)

P = FORD_ESCAPE_2015

#: Indicated efficiency of the synthetic Willans engine [-]: the asymptote of its brake efficiency at high load.
WILLANS_EFFICIENCY = 0.36
#: Its fuel's lower heating value [MJ/kg] (the tabulated map's default).
LHV_MJ_PER_KG = 42.6


def _willans_map() -> TabulatedFuelMap:
    """A small BSFC grid of a Willans engine: ``mdot = k (T + T_fric(omega)) omega`` with ``k = 1 / (eta_i LHV)``.

    The friction torque grows with speed, so the brake efficiency ``eta_i T / (T + T_fric)`` stays below the
    indicated efficiency everywhere; the fuel rate is linear in torque, which the map's smoothing keeps exactly.
    """
    k_g_per_j = 1e3 / (WILLANS_EFFICIENCY * LHV_MJ_PER_KG * 1e6)
    rpm = np.linspace(700.0, 6500.0, 12)
    torque = np.linspace(10.0, 250.0, 9)
    w = rpm * np.pi / 30.0
    t_fric = 12.0 + 0.01 * w
    rate_g_s = k_g_per_j * (torque[None, :] + t_fric[:, None]) * w[:, None]
    bsfc = 3.6e6 * rate_g_s / (torque[None, :] * w[:, None])
    return TabulatedFuelMap(speed_rpm=tuple(rpm), torque_nm=tuple(torque), values=tuple(map(tuple, bsfc)),
                            quantity="bsfc_g_per_kwh", lower_heating_value_mj_per_kg=LHV_MJ_PER_KG,
                            source="synthetic Willans engine (tests)")


WILLANS = dataclasses.replace(P, fuel_map=_willans_map(), name="synthetic Willans engine")


# ---------------------------------------------------------------------------------------------------
# The paper's vehicle
# ---------------------------------------------------------------------------------------------------

def test_paper_vehicle_steady_cruise_economy():
    econ = steady_cruise_economy(P, (21.6, 25.0, 30.0))
    assert all(isinstance(c, CruiseEconomy) for c in econ)
    assert [c.mpg for c in econ] == pytest.approx([63.9, 53.8, 41.8], abs=0.1)
    # 6th gear throughout, so the figures are eq. 2 at the equilibrium torque.
    assert [c.gear for c in econ] == [6, 6, 6]
    for c in econ:
        assert c.torque_nm == pytest.approx(float(equilibrium_torque_nm(c.speed_mps, 0.0, P)), rel=1e-12)
        assert c.fuel_rate_kg_h == float(fuel_rate_kg_h(c.speed_mps, c.torque_nm, P))
        assert c.engine_torque_nm == pytest.approx(c.torque_nm, rel=1e-12)
        # Same density as units.mpg_us, so the figures agree with the rest of the package.
        kg_per_km = c.fuel_rate_kg_h / (3.6 * c.speed_mps)
        assert c.mpg == pytest.approx(mpg_us(kg_per_km, 1000.0), rel=1e-12)
        assert c.l_per_100km == pytest.approx(c.fuel_kg_per_100km / 0.745, rel=1e-12)


def test_paper_vehicle_peak_brake_efficiency():
    s = summarize_vehicle(P)
    assert 0.44 < s.peak_brake_efficiency < 0.48
    assert s.fuel_map_kind == "polynomial" and s.fuel_map_source is None
    assert s.peak_torque_nm == pytest.approx(249.5)


def test_steady_cruise_fuel_rate_vectorized_and_grade():
    v = np.array([20.0, 25.0, 30.0])
    flat = steady_cruise_fuel_rate_kg_h(v, P)
    assert flat.shape == (3,)
    assert flat == pytest.approx([float(steady_cruise_fuel_rate_kg_h(x, P)) for x in v], rel=1e-12)
    uphill = steady_cruise_fuel_rate_kg_h(v, P, grade=0.02)
    assert np.all(uphill > flat)
    grid = steady_cruise_fuel_rate_kg_h(v[:, None], P, grade=np.array([0.0, 0.01])[None, :])
    assert grid.shape == (3, 2)


def test_steady_cruise_economy_density_override_and_bad_speeds():
    base = steady_cruise_economy(P, (25.0,))[0]
    denser = steady_cruise_economy(P, (25.0,), density_kg_per_l=0.8)[0]
    assert denser.fuel_kg_per_100km == base.fuel_kg_per_100km
    assert denser.l_per_100km == pytest.approx(base.l_per_100km * 0.745 / 0.8, rel=1e-12)
    for bad in ((0.0,), (-5.0,), (float("nan"),), ()):
        with pytest.raises(ValueError):
            steady_cruise_economy(P, bad)


# ---------------------------------------------------------------------------------------------------
# A vehicle with a tabulated map
# ---------------------------------------------------------------------------------------------------

def test_tabulated_vehicle_below_willans_asymptote_and_economy_falls_with_speed():
    s = summarize_vehicle(WILLANS, (20.0, 25.0, 30.0))
    assert isinstance(s, VehicleSummary)
    assert s.fuel_map_kind == "tabulated"
    assert s.fuel_map_source == "synthetic Willans engine (tests)"
    assert 0.25 < s.peak_brake_efficiency < WILLANS_EFFICIENCY
    mpg = [c.mpg for c in s.cruise]
    assert mpg[0] > mpg[1] > mpg[2] > 0
    # The tabulated map's own density, not the package's default.
    assert s.fuel_density_kg_per_l == WILLANS.fuel_map.fuel_density_kg_per_l
    c = s.cruise[1]
    assert c.l_per_100km == pytest.approx(c.fuel_kg_per_100km / WILLANS.fuel_map.fuel_density_kg_per_l, rel=1e-12)


def test_summary_to_json_is_plain():
    for params in (P, WILLANS):
        d = summarize_vehicle(params).to_json()
        text = json.dumps(d, allow_nan=False)
        back = json.loads(text)
        assert back["name"] == params.name
        assert back["alphas"] == pytest.approx([params.alpha0, params.alpha1, params.alpha2, params.alpha3,
                                               params.alpha4])
        assert len(back["gear_ratios"]) == params.powertrain.n_gears
        assert [c["speed_mps"] for c in back["cruise"]] == [20.0, 25.0, 30.0]


# ---------------------------------------------------------------------------------------------------
# Coasting physics
# ---------------------------------------------------------------------------------------------------

def test_summary_shows_the_coasting_physics():
    s = summarize_vehicle(P)
    assert s.coast_model == "honest"
    assert (s.idle_fuel_kg_h, s.neutral_coasting, s.neutral_available, s.neutral_reengage_s) == (0.5, True, True, 0.5)
    assert [c.speed_mps for c in s.coast] == [20.0, 25.0, 30.0]
    for c in s.coast:
        assert isinstance(c, CoastFigures)
        assert c.cut_torque_nm == float(cut_torque_6th_nm(c.speed_mps, P)) < 0
        # Road load plus engine braking in gear, the road load alone in neutral (eq. 1 on the flat).
        assert c.cut_deceleration_mps2 == -float(acceleration_mps2(c.speed_mps, c.cut_torque_nm, 0.0, P))
        assert c.neutral_deceleration_mps2 == -float(acceleration_mps2(c.speed_mps, 0.0, 0.0, P)) > 0
        assert c.cut_deceleration_mps2 - c.neutral_deceleration_mps2 == pytest.approx(-P.alpha0 * c.cut_torque_nm,
                                                                                      rel=1e-12)
    # About -35.5 Nm at 30 m/s for the paper's vehicle (the cut point's documented figure).
    assert s.coast[-1].cut_torque_nm == pytest.approx(-35.5, abs=0.2)


def test_summary_of_the_ideal_coast_model_and_a_closed_driveline():
    ideal = summarize_vehicle(dataclasses.replace(P, coast_model=IDEAL_COAST))
    assert ideal.coast_model == "ideal"
    assert ideal.neutral_coasting and not ideal.neutral_available  # the vehicle allows it; the model has none
    for c in ideal.coast:
        assert c.cut_torque_nm == 0.0
        assert c.cut_deceleration_mps2 == c.neutral_deceleration_mps2
    closed = dataclasses.replace(P, powertrain=dataclasses.replace(P.powertrain, neutral_coasting=False))
    s = summarize_vehicle(closed)
    assert not s.neutral_coasting and not s.neutral_available
    d = s.to_json()
    assert d["coast_model"] == "honest" and d["neutral_available"] is False
    assert d["coast"] == [c.to_json() for c in coast_figures(closed)]
    with pytest.raises(ValueError):
        coast_figures(P, (0.0,))


# ---------------------------------------------------------------------------------------------------
# The crossover with the measured ALPHA engine map
# ---------------------------------------------------------------------------------------------------

#: FASTSim 3.1's own "2016 Ford Escape 4cyl 2WD" at steady cruise on the flat [mpg], at 25 and 30 m/s
#: (shared/fastsim/PROVENANCE.md), the independent reference of the crossover's body and engine.
FASTSIM_ESCAPE_MPG = {25.0: 44.0, 30.0: 35.2}


def test_crossover_is_a_plausible_modern_car() -> None:
    from ecocruise.model import builtin_vehicle

    car = builtin_vehicle("crossover-1p4t")
    s = summarize_vehicle(car, tuple(FASTSIM_ESCAPE_MPG))
    # A production gasoline engine peaks at 36-41 % brake efficiency; the paper's Table 1 polynomial at 47 %.
    assert 0.36 <= s.peak_brake_efficiency <= 0.39
    for c in s.cruise:
        assert c.gear == 6
        assert 0.85 <= c.mpg / FASTSIM_ESCAPE_MPG[c.speed_mps] <= 1.15, (c.speed_mps, c.mpg)
