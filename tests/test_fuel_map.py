"""The fuel maps: the paper's polynomial and the tabulated map (interpolation, convex envelope, the hull's needs)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecocruise.control import best_efficiency_torque_nm, fuel_hull, nominal_lambda_kg_s, steady_cruise
from ecocruise.model import (
    FORD_ESCAPE_2015,
    PolynomialFuelMap,
    TabulatedFuelMap,
    cut_torque_6th_nm,
    engine_fuel_rate_kg_h,
    engine_speed_rad_s,
    fuel_rate_kg_h,
    linearize,
    peak_brake_efficiency,
)

P = FORD_ESCAPE_2015
SPEEDS_RPM = (1000.0, 1500.0, 2000.0, 2500.0, 3000.0, 3500.0, 4000.0)
TORQUES_NM = (20.0, 40.0, 60.0, 80.0, 100.0, 120.0, 140.0, 160.0)


def _rate_map(fn) -> TabulatedFuelMap:  # noqa: ANN001
    """A fuel-rate [g/s] map with values ``fn(omega [rad/s], T [Nm])`` on the test grid."""
    w = np.asarray(SPEEDS_RPM) * math.pi / 30.0
    t = np.asarray(TORQUES_NM)
    vals = fn(w[:, None], t[None, :])
    return TabulatedFuelMap(SPEEDS_RPM, TORQUES_NM, tuple(tuple(float(x) for x in r) for r in vals),
                            quantity="fuel_rate_g_per_s")


def _willans(w, t):  # noqa: ANN001, ANN202
    """A Willans engine: friction fuel growing with speed plus 35 % efficiency on the brake power [g/s]."""
    return 0.1 + 0.002 * w + t * w / (0.35 * 42.6e3)


def _suv_like() -> TabulatedFuelMap:
    """Willans plus a part-load bend (fuel rate concave at low torque, as a throttled engine's)."""
    # ... and enrichment near full load, so that the best efficiency lies inside the map.
    return _rate_map(lambda w, t: _willans(w, t) + 0.15 * np.sqrt(t / 160.0) * w / 300.0 - 0.1 * t / 160.0 * w / 300.0
                     + 0.5 * (t / 160.0) ** 4 * w / 300.0)


# ---------------------------------------------------------------------------------------------------
# Analytic cases
# ---------------------------------------------------------------------------------------------------

def test_bilinear_data_is_reproduced_exactly_everywhere():
    # Schoenberg's spline is exact for linear data along each axis, and so is the bilinear evaluation.
    def f(w, t):  # noqa: ANN001, ANN202
        return 0.2 + 0.001 * w + 0.01 * t + 2e-5 * w * t

    fm = _rate_map(f)
    rng = np.random.default_rng(1)
    w = rng.uniform(SPEEDS_RPM[0], SPEEDS_RPM[-1], 200) * math.pi / 30.0
    t = rng.uniform(0.5, TORQUES_NM[-1], 200)
    np.testing.assert_allclose(fm.rate_kg_h(w, t), 3.6 * f(w, t), rtol=1e-12, atol=1e-12)


def test_zero_torque_is_the_willans_line_and_cut_off_below():
    fm = _rate_map(_willans)
    w = 2000.0 * math.pi / 30.0
    # Fuelled limit at 0+: the Willans intercept; at and below zero torque the engine cuts fuel.
    assert float(fm.rate_kg_h(w, 1e-9)) == pytest.approx(3.6 * _willans(w, 0.0), rel=1e-9)
    assert float(fm.rate_kg_h(w, 0.0)) == 0.0 and float(fm.rate_kg_h(w, -50.0)) == 0.0


def test_extrapolation_is_safe():
    fm = _rate_map(_willans)
    w = 2500.0 * math.pi / 30.0
    top = TORQUES_NM[-1]
    f_top = float(fm.rate_kg_h(w, top))
    slope = float(fm.torque_slope_kg_h_per_nm(w, top))
    # Beyond the last load: its last slope, never falling.
    assert float(fm.rate_kg_h(w, top + 50.0)) == pytest.approx(f_top + 50.0 * slope, rel=1e-12)
    assert slope > 0
    # Above the speed axis the rates go on along the last cell (Willans data: exactly), below it they stay.
    w_hi, w_lo = SPEEDS_RPM[-1] * math.pi / 30.0, SPEEDS_RPM[0] * math.pi / 30.0
    assert float(fm.rate_kg_h(1.2 * w_hi, 80.0)) == pytest.approx(3.6 * _willans(1.2 * w_hi, 80.0), rel=1e-9)
    assert float(fm.rate_kg_h(0.5 * w_lo, 80.0)) == float(fm.rate_kg_h(w_lo, 80.0))


def test_bsfc_and_fuel_rate_forms_agree():
    w = np.asarray(SPEEDS_RPM) * math.pi / 30.0
    t = np.asarray(TORQUES_NM)
    rate = _willans(w[:, None], t[None, :])
    bsfc = rate / (t[None, :] * w[:, None]) * 3.6e6
    a = TabulatedFuelMap(SPEEDS_RPM, TORQUES_NM, tuple(map(tuple, rate)), quantity="fuel_rate_g_per_s")
    b = TabulatedFuelMap(SPEEDS_RPM, TORQUES_NM, tuple(map(tuple, bsfc)), quantity="bsfc_g_per_kwh")
    ww, tt = np.meshgrid(np.linspace(w[0], w[-1], 9), np.linspace(1.0, 150.0, 9))
    np.testing.assert_allclose(a.rate_kg_h(ww, tt), b.rate_kg_h(ww, tt), rtol=1e-12)


def test_torque_scale_scales_the_torque_axis_at_the_same_bsfc():
    fm = _rate_map(_willans)
    big = dataclasses.replace(fm, torque_scale=1.5)
    w = 2000.0 * math.pi / 30.0
    # Same brake-specific consumption at the same relative load: 1.5x the torque, 1.5x the fuel.
    assert float(big.rate_kg_h(w, 1.5 * 90.0)) == pytest.approx(1.5 * float(fm.rate_kg_h(w, 90.0)), rel=1e-12)


def test_peak_brake_efficiency_of_a_willans_engine_is_below_its_asymptote():
    fm = _rate_map(_willans)
    veh = dataclasses.replace(P, fuel_map=fm)
    eff = peak_brake_efficiency(veh, lhv_j_per_kg=42.6e6)
    assert 0.25 < eff < 0.35


# ---------------------------------------------------------------------------------------------------
# Invariants (hypothesis)
# ---------------------------------------------------------------------------------------------------

@st.composite
def _increasing_rows(draw, convex: bool):  # noqa: ANN001, ANN202
    rows = []
    for _ in SPEEDS_RPM:
        f0 = draw(st.floats(0.5, 1.0))
        steps = draw(st.lists(st.floats(0.001, 0.02), min_size=len(TORQUES_NM), max_size=len(TORQUES_NM)))
        if convex:
            steps = sorted(steps)
        rows.append(f0 + np.cumsum(steps) * 20.0)
    return np.array(rows)


def _from_rows(rows: np.ndarray) -> TabulatedFuelMap:
    # The first two loads extrapolate to the f0 drawn (positive) only for convex rows; guard generally.
    return TabulatedFuelMap(SPEEDS_RPM, TORQUES_NM, tuple(tuple(float(x) for x in r) for r in rows),
                            quantity="fuel_rate_g_per_s")


@settings(max_examples=30, deadline=None)
@given(_increasing_rows(convex=True))
def test_convex_data_give_a_map_convex_in_torque_at_every_speed(rows):
    fm = _from_rows(rows)
    w = np.linspace(SPEEDS_RPM[0], SPEEDS_RPM[-1], 23) * math.pi / 30.0
    t = np.linspace(0.0, 170.0, 341)
    f = fm.rate_g_s_fuelled(w[:, None], t[None, :])
    second = np.diff(f, 2, axis=1)
    assert second.min() >= -1e-12 * f.max()


@settings(max_examples=30, deadline=None)
@given(_increasing_rows(convex=False))
def test_monotone_data_give_a_monotone_map_and_its_envelope_bounds_it(rows):
    rows = np.asarray(rows)
    # Keep the zero-torque extrapolation positive (the map refuses otherwise, tested below).
    rows[:, 0] = np.maximum(rows[:, 0], 0.6 * rows[:, 1])
    rows = np.maximum.accumulate(rows, axis=1)
    rows[:, 1:] = np.maximum(rows[:, 1:], rows[:, :-1] + 1e-6)
    fm = _from_rows(rows)
    w = np.linspace(SPEEDS_RPM[0], SPEEDS_RPM[-1], 17) * math.pi / 30.0
    t = np.linspace(0.0, 1.5 * TORQUES_NM[-1], 241)  # the working grid's torque range
    f = fm.rate_kg_h(w[:, None], np.maximum(t, 1e-9)[None, :])
    assert np.diff(f, axis=1).min() >= -1e-12
    env = fm.convex_rate_kg_h(w[:, None], t[None, :])
    assert np.all(env <= f + 1e-12)
    assert np.diff(env, 2, axis=1).min() >= -1e-9
    # The conjugate (what a supporting line needs) is the same for the map and its envelope, both piecewise
    # linear between the working grid's torques.
    k = np.array([0.005, 0.02, 0.05])
    tg = fm.grid_g_s()[1]
    env_g = fm.convex_rate_kg_h(w[:, None], tg[None, :])
    conj_map = fm.conjugate_kg_h(w[:, None], k[None, :])
    conj_env = np.min(env_g[:, None, :] - k[None, :, None] * tg[None, None, :], axis=-1)
    np.testing.assert_allclose(conj_map, conj_env, atol=1e-9)


# ---------------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("change,match", [
    ({"speed_rpm": (1000.0, 900.0, 2000.0, 2500.0, 3000.0, 3500.0, 4000.0)}, "speed_rpm"),
    ({"torque_nm": (20.0, 40.0, 40.0, 80.0, 100.0, 120.0, 140.0, 160.0)}, "torque_nm"),
    ({"quantity": "litres"}, "quantity"),
    ({"torque_scale": 0.0}, "torque_scale"),
    ({"lower_heating_value_mj_per_kg": -1.0}, "lower_heating_value"),
])
def test_bad_maps_are_refused(change, match):
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(_rate_map(_willans), **change)


def test_nan_and_shape_and_no_friction_fuel_are_refused():
    fm = _rate_map(_willans)
    vals = [list(r) for r in fm.values]
    vals[2][3] = float("nan")
    with pytest.raises(ValueError, match=r"values\[2\]\[3\]"):
        dataclasses.replace(fm, values=tuple(map(tuple, vals)))
    with pytest.raises(ValueError, match="one row per speed"):
        dataclasses.replace(fm, values=fm.values[:-1])
    # Fuel rate proportional to torque: no fuel at zero torque, which no fuelled engine has.
    with pytest.raises(ValueError, match="zero torque"):
        _rate_map(lambda w, t: 0.001 * t * w / 100.0)


def test_polynomial_map_is_the_paper_eq2():
    fm = PolynomialFuelMap()
    assert P.fuel_map == fm and P.lambda3 == fm.lambda3
    v, t = 27.0, 110.0
    expected = (fm.lambda0 + fm.lambda1 * v + fm.lambda2 * t + fm.lambda3 * t * t + fm.lambda4 * t * v
                + fm.lambda5 * v * v)
    assert float(fuel_rate_kg_h(v, t, P)) == expected
    tab = dataclasses.replace(P, fuel_map=_rate_map(_willans))
    with pytest.raises(AttributeError, match="tabulated"):
        _ = tab.lambda3


# ---------------------------------------------------------------------------------------------------
# The model layer on a tabulated vehicle
# ---------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tab_vehicle():
    return dataclasses.replace(P, fuel_map=_suv_like(), name="test vehicle with a tabulated map")


def test_top_gear_and_engine_maps_agree(tab_vehicle):
    v = np.array([20.0, 25.0, 30.0])
    t = np.array([60.0, 90.0, 120.0])
    np.testing.assert_allclose(fuel_rate_kg_h(v, t, tab_vehicle),
                               engine_fuel_rate_kg_h(engine_speed_rad_s(v, tab_vehicle), t, tab_vehicle), rtol=1e-12)


def test_hull_bounds_the_map_from_below_and_touches_it(tab_vehicle):
    for v_ref in (20.0, 25.0, 30.0):
        hull = fuel_hull(tab_vehicle, v_ref)
        t = np.linspace(-50.0, 249.5, 600)
        for v in (v_ref - 2.0, v_ref, v_ref + 2.0):
            model = hull.fuel_g(t, v)
            assert np.all(model <= hull.map_fuel_g(t, v) + 1e-9)
            assert np.all(model <= hull.exact_hull_g(t, v) + 1e-9)
            # Zero at and below the in-gear cut point (engine braking), at every speed.
            assert np.all(model[t <= float(cut_torque_6th_nm(v, tab_vehicle))] == 0.0)
        # At the set point the lines touch the exact hull at their touch torques.
        touch = hull.tangent_torques_nm
        np.testing.assert_allclose(hull.fuel_g(touch, v_ref), hull.exact_hull_g(touch, v_ref), rtol=2e-3)
        # The fast row layout the QP uses is the same numbers.
        vs = np.linspace(v_ref - 3, v_ref + 3, 11)
        # The QP's fast path reads a measured map's intercepts from a table of the exact ones (0.02 m/s apart).
        np.testing.assert_allclose(hull.intercepts_by_line_g(vs), hull.intercepts_g(vs).T, atol=5e-4)
        np.testing.assert_allclose(hull.intercepts_at_g(v_ref), hull.intercepts_g(v_ref), atol=5e-4)
        far = np.array([v_ref + 20.0])  # outside the table: exact
        np.testing.assert_array_equal(hull.intercepts_by_line_g(far), hull.intercepts_g(far).T)
        t_star = float(best_efficiency_torque_nm(v_ref, tab_vehicle))
        assert 0 < t_star < 249.5


def test_the_one_speed_paths_are_the_vectorized_ones_bit_for_bit(tab_vehicle):
    """The controller's per-step scalar paths (the coast rule's T*, the QP's intercepts) repeat the vectorized
    arithmetic, so a closed loop does not depend on which one ran."""
    fm = tab_vehicle.fuel_map
    wf, tf, _ = fm.grid_g_s()
    rng = np.random.default_rng(3)
    omegas = np.concatenate([rng.uniform(wf[0] - 30.0, wf[-1] + 30.0, 3000), wf, wf[:-1] + 1e-9])
    for cap in (None, 120.0, 249.5, float(tf[3]), float(tf[-1]) + 15.0):
        fast = np.array([fm.best_efficiency_torque_at_nm(w, cap) for w in omegas])
        np.testing.assert_array_equal(fast, fm.best_efficiency_torque_nm(omegas, cap), err_msg=f"cap {cap}")
    hull = fuel_hull(tab_vehicle, 25.0)
    for v in np.concatenate([rng.uniform(5.0, 45.0, 500), [10.0, 40.0]]):  # inside the table and beyond it
        np.testing.assert_array_equal(hull.intercepts_at_g(v), hull.intercepts_by_line_g(np.array([v]))[:, 0])


def test_steady_cruise_and_linear_fit_work_on_a_tabulated_map(tab_vehicle):
    lam0 = nominal_lambda_kg_s(25.0, tab_vehicle)
    assert lam0 > 0 and math.isfinite(lam0)
    model = linearize(tab_vehicle, 25.0)
    sc = steady_cruise(tab_vehicle, model, fuel_hull(tab_vehicle, 25.0))
    assert sc.ke_value_g_per_mj > 0
    assert model.c2 > 0 and model.fit_rmse_kg_h < 0.5
