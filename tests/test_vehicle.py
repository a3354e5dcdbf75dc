"""Vehicle model: known values from the paper (Table 1), analytic steady states, linearization checks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecocruise.model import (
    FORD_ESCAPE_2015,
    IDEAL_COAST,
    Powertrain,
    VehicleParams,
    acceleration_mps2,
    engine_fuel_rate_kg_h,
    engine_speed_rad_s,
    equilibrium_torque_nm,
    fuel_rate_kg_h,
    full_load_torque_nm,
    linearize,
    motoring_torque_nm,
    stage_fuel_kg,
    step_speed,
    torque_for_step_nm,
)

P = FORD_ESCAPE_2015


def test_table1_coefficients_exact():
    assert P.alpha0 == pytest.approx(0.00315, rel=1e-12)
    assert P.alpha4 == pytest.approx(2.8272e-4, rel=1e-12)
    assert P.lambda3 == pytest.approx(5.503e-5, rel=1e-12)
    assert VehicleParams.ford_escape_2015() == P


def test_flat_equilibrium_torque_at_30mps():
    assert float(equilibrium_torque_nm(30.0, 0.0, P)) == pytest.approx(120.2, abs=0.05)


def test_five_percent_grade_exceeds_peak_torque():
    # With the small-angle grade of eq. 1 the requirement is 275.9 Nm; with the plant's sin(atan(phi)) 275.7 Nm.
    t_model = float(equilibrium_torque_nm(30.0, 0.05, P))
    t_plant = float(equilibrium_torque_nm(30.0, np.sin(np.arctan(0.05)), P))
    assert t_model == pytest.approx(275.9, abs=0.05)
    assert t_plant == pytest.approx(275.7, abs=0.05)
    assert t_plant > P.powertrain.peak_torque_nm == pytest.approx(249.5)
    # and more than the engine delivers at the 6th-gear engine speed: a downshift is needed
    assert t_plant > float(full_load_torque_nm(engine_speed_rad_s(30.0, P), P))


def test_fuel_rate_at_cruise():
    t0 = equilibrium_torque_nm(30.0, 0.0, P)
    assert float(fuel_rate_kg_h(30.0, t0, P)) == pytest.approx(4.52, abs=0.01)


def test_fuel_cut_off_and_nonnegative():
    # Honest coast: zero fuel only at or below the cut point (the motoring torque at the wheel, about -35.6 Nm at
    # 30 m/s); at 0 Nm a fuelled engine burns eq. 2's T = 0+ rate, l0 + l1 V + l5 V^2 = 0.8079 kg/h.
    assert float(fuel_rate_kg_h(30.0, 0.0, P)) == pytest.approx(0.5352 - 0.03021 * 30 + 0.00131 * 900, rel=1e-12)
    assert float(fuel_rate_kg_h(30.0, -50.0, P)) == 0.0
    ideal = dataclasses.replace(P, coast_model=IDEAL_COAST)
    assert float(fuel_rate_kg_h(30.0, 0.0, ideal)) == 0.0
    assert float(fuel_rate_kg_h(30.0, -20.0, ideal)) == 0.0
    v, t = np.meshgrid(np.linspace(0.5, 45, 50), np.linspace(-300, 300, 61))
    assert np.all(fuel_rate_kg_h(v, t, P) >= 0)


def test_stage_fuel_is_rate_times_travel_time():
    v, t = 28.0, 150.0
    expected = fuel_rate_kg_h(v, t, P) / 3600.0 * (30.0 / v)
    assert float(stage_fuel_kg(v, t, P, 30.0)) == pytest.approx(float(expected), rel=1e-12)


def test_steady_state_step_keeps_speed():
    for v, g in [(20.0, 0.0), (30.0, 0.02), (33.0, -0.01)]:
        t = equilibrium_torque_nm(v, g, P)
        assert float(step_speed(v, t, g, P, 30.0)) == pytest.approx(v, abs=1e-12)


@settings(max_examples=50, deadline=None)
@given(v=st.floats(5, 45), dv=st.floats(-1.5, 1.5), grade=st.floats(-0.08, 0.08))
def test_torque_for_step_inverts_step(v, dv, grade):
    t = torque_for_step_nm(v, v + dv, grade, P, 30.0)
    assert float(step_speed(v, t, grade, P, 30.0)) == pytest.approx(v + dv, abs=1e-9)


def test_powertrain_reproduces_alpha0():
    pt = P.powertrain
    assert pt.alpha0 == pytest.approx(0.00315, rel=1e-9)
    assert pt.final_drive == pytest.approx(3.237, abs=1e-3)
    assert pt.gear_ratios == (4.584, 2.964, 1.912, 1.446, 1.000, 0.746)
    assert pt.peak_torque_nm == pytest.approx(249.5)


def test_engine_map_equals_vehicle_map_in_sixth_gear():
    v = np.linspace(15, 35, 9)
    t = np.linspace(-20, 240, 9)
    w = engine_speed_rad_s(v, P, gear=6)
    # On overrun (T6 < 0) the engine torque is T6 eta^2: the wheels drive the crank through the driveline.
    te = np.where(t >= 0, t, t * P.powertrain.driveline_efficiency ** 2)
    np.testing.assert_allclose(engine_fuel_rate_kg_h(w, te, P), fuel_rate_kg_h(v, t, P), rtol=1e-12)
    # same engine point in a lower gear: same fuel rate as the 6th-gear speed that spins the engine equally
    w3 = engine_speed_rad_s(15.0, P, gear=3)
    v6 = 15.0 * P.powertrain.gear_ratios[2] / P.powertrain.gear_ratios[5]
    assert float(engine_fuel_rate_kg_h(w3, 100.0, P)) == pytest.approx(float(fuel_rate_kg_h(v6, 100.0, P)))


def test_engine_limits():
    w = np.linspace(80, 680, 20)
    assert np.all(motoring_torque_nm(w, P) < 0)
    assert np.all(full_load_torque_nm(w, P) <= 249.5 + 1e-12)
    assert np.all(np.diff(motoring_torque_nm(w, P)) < 0)  # more engine braking at higher speed


def test_linearization_matches_finite_differences():
    lm = linearize(P, 30.0)
    h = 1e-4
    f = lambda v, t, g: float(step_speed(v, t, g, P, 30.0))  # noqa: E731
    t0 = lm.torque0_nm
    assert t0 == pytest.approx(120.16, abs=0.01)
    assert lm.a == pytest.approx((f(30 + h, t0, 0) - f(30 - h, t0, 0)) / (2 * h), rel=1e-7)
    assert lm.b1 == pytest.approx((f(30, t0 + h, 0) - f(30, t0 - h, 0)) / (2 * h), rel=1e-7)
    assert lm.b2 == pytest.approx((f(30, t0, h) - f(30, t0, -h)) / (2 * h), rel=1e-7)
    # one step of the linear model vs the nonlinear step for small deviations
    for dv, dt, g in [(0.5, 10.0, 0.01), (-0.8, -20.0, -0.02)]:
        lin = 30.0 + float(lm.step(dv, dt, g))
        nonlin = f(30 + dv, t0 + dt, g)
        assert lin == pytest.approx(nonlin, abs=0.02)


def test_linear_fuel_fit_quality():
    lm = linearize(P, 30.0)
    lo, hi = lm.fit_torque_range_nm
    # the plane approximates a quadratic map: a bounded residual, the right slopes' signs and magnitude
    assert lm.fit_rmse_kg_h < 0.5
    assert lm.c2 > 0 and lm.c1 > 0
    slope_t = P.lambda2 + 2 * P.lambda3 * 0.5 * (lo + hi) + P.lambda4 * 30.0  # d mdot/dT at the region centre
    assert lm.c2 == pytest.approx(slope_t, rel=0.02)
    # At the operating point the plane, fitted over the whole torque range of a convex map, lies above the
    # map's 4.525 kg/h: measured 4.793 kg/h, 0.268 kg/h above.
    above = float(lm.fuel_kg_h(0.0, 0.0)) - float(fuel_rate_kg_h(30.0, lm.torque0_nm, P))
    assert 0.09 < above < 0.5


@pytest.mark.parametrize("field,value", [("alpha0", -1.0), ("alpha2", -0.1), ("alpha1", float("nan"))])
def test_invalid_vehicle_params(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(P, **{field: value})


def test_polynomial_map_must_be_convex():
    with pytest.raises(ValueError, match="lambda3"):
        dataclasses.replace(P, fuel_map=dataclasses.replace(P.fuel_map, lambda3=0.0))


def test_inconsistent_powertrain_rejected():
    with pytest.raises(ValueError, match="alpha0"):
        VehicleParams(powertrain=Powertrain(mass_kg=1500.0))


@pytest.mark.parametrize("kwargs", [{"driveline_efficiency": 1.2}, {"gear_ratios": (1.0, 2.0)},
                                    {"full_load_rpm": (1000.0, 900.0), "full_load_nm": (100.0, 120.0)},
                                    {"wheel_radius_m": 0.0}])
def test_invalid_powertrain(kwargs):
    with pytest.raises(ValueError):
        Powertrain(**kwargs)


def test_acceleration_vectorized_shapes():
    a = acceleration_mps2(np.full(5, 30.0), np.linspace(0, 200, 5), 0.0, P)
    assert a.shape == (5,)
    assert np.all(np.diff(a) > 0)


def test_marginal_fuel_per_wheel_joule_known_values():
    from ecocruise.model import marginal_fuel_kg_per_j

    p = FORD_ESCAPE_2015
    for v in (20.0, 25.0, 30.0):
        t0 = float(equilibrium_torque_nm(v, 0.0, p))
        analytic = (p.lambda2 + 2 * p.lambda3 * t0 + p.lambda4 * v) / (3600.0 * p.powertrain.mass_kg * p.alpha0 * v)
        assert float(marginal_fuel_kg_per_j(v, p)) == pytest.approx(analytic, rel=1e-9)
    # The figures quoted in the docstring: 55.2 g/MJ at 30 m/s, 53.8 g/MJ at 25 m/s.
    assert float(marginal_fuel_kg_per_j(30.0, P)) * 1e9 == pytest.approx(55.18, abs=0.01)
    assert float(marginal_fuel_kg_per_j(25.0, P)) * 1e9 == pytest.approx(53.75, abs=0.01)


def test_marginal_fuel_matches_a_small_speed_change_in_steady_cruise():
    """k dE is the fuel of doing the work dE at the wheel at the cruise point (finite-difference check)."""
    from ecocruise.model import marginal_fuel_kg_per_j

    p = FORD_ESCAPE_2015
    v, dt_s, dtq = 30.0, 1.0, 1.0
    t0 = float(equilibrium_torque_nm(v, 0.0, p))
    extra_work_j = p.powertrain.mass_kg * p.alpha0 * dtq * v * dt_s
    extra_fuel_kg = float(fuel_rate_kg_h(v, t0 + dtq, p) - fuel_rate_kg_h(v, t0, p)) * dt_s / 3600.0
    assert extra_fuel_kg / extra_work_j == pytest.approx(float(marginal_fuel_kg_per_j(v, p)), rel=2e-3)


def test_kinetic_energy_uses_the_effective_mass():
    from ecocruise.model import kinetic_energy_j

    assert float(kinetic_energy_j(30.0, P)) == pytest.approx(0.5 * 2000.0 * 900.0, rel=1e-12)
