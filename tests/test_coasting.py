"""Coast physics of the model layer: the cut point, the bridge, neutral, the least-fuel mode, the eco hull's coast
corner, and the coast rule's modes (analytic cases, hypothesis invariants)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecocruise.control import CoastRule, CoastState, EcoMPC, coast_geometry, fuel_hull
from ecocruise.model import (
    FORD_ESCAPE_2015,
    HONEST_COAST,
    IDEAL_COAST,
    DriveMode,
    VehicleParams,
    builtin_vehicle,
    coast_model_named,
    cut_torque_6th_nm,
    engine_fuel_rate_in_gear_kg_h,
    engine_fuel_rate_kg_h,
    engine_speed_rad_s,
    fuel_rate_kg_h,
    least_fuel_rate_kg_h,
    motoring_torque_nm,
    neutral_available,
    neutral_fuel_rate_kg_h,
)

P = FORD_ESCAPE_2015
IDEAL = dataclasses.replace(P, coast_model=IDEAL_COAST)
#: The paper's powertrain with a quadratic motoring term, so that every check sees the whole motoring curve.
QUAD = dataclasses.replace(P, powertrain=dataclasses.replace(P.powertrain, motoring_nm_per_rad_s2=2e-4))
NO_NEUTRAL = dataclasses.replace(P, powertrain=dataclasses.replace(P.powertrain, neutral_coasting=False))


def test_coast_models_by_name():
    assert coast_model_named("honest") is HONEST_COAST
    assert coast_model_named("ideal") is IDEAL_COAST
    with pytest.raises(ValueError, match="unknown coast model"):
        coast_model_named("free")
    assert P.coast_model is HONEST_COAST


@pytest.mark.parametrize("vehicle", [P, QUAD])
def test_cut_point_is_the_motoring_torque_through_the_driveline(vehicle: VehicleParams):
    pt = vehicle.powertrain
    v = np.array([15.0, 20.0, 25.0, 30.0])
    w = v * pt.top_gear_ratio / pt.wheel_radius_m
    expected = -(pt.motoring_nm_at_idle + pt.motoring_nm_per_rad_s * w + pt.motoring_nm_per_rad_s2 * w * w)
    expected /= pt.driveline_efficiency ** 2
    np.testing.assert_allclose(cut_torque_6th_nm(v, vehicle), expected, rtol=1e-13)
    # The paper's 12 + 0.08 w Nm at 30 m/s (210 rad/s): 28.8 Nm at the crank, 35.6 Nm at the wheel in T6 terms.
    if vehicle is P:
        assert float(cut_torque_6th_nm(30.0, P)) == pytest.approx(-(12.0 + 0.08 * 210.0) / 0.81, rel=2e-3)
    assert np.all(cut_torque_6th_nm(v, IDEAL) == 0.0)


@pytest.mark.parametrize("vehicle", [P, QUAD, builtin_vehicle("crossover-1p4t")])
def test_bridge_runs_from_zero_at_the_motoring_torque_to_the_map_at_zero(vehicle: VehicleParams):
    w = np.linspace(90.0, 400.0, 12)
    t_mot = motoring_torque_nm(w, vehicle)
    m0 = engine_fuel_rate_kg_h(w, np.nextafter(0.0, 1.0), vehicle)
    np.testing.assert_allclose(engine_fuel_rate_kg_h(w, t_mot, vehicle), 0.0, atol=1e-12)
    np.testing.assert_allclose(engine_fuel_rate_kg_h(w, t_mot - 10.0, vehicle), 0.0, atol=0.0)
    np.testing.assert_allclose(engine_fuel_rate_kg_h(w, 0.0, vehicle), m0, rtol=1e-12)
    mid = engine_fuel_rate_kg_h(w, 0.5 * t_mot, vehicle)
    np.testing.assert_allclose(mid, 0.5 * m0, rtol=1e-12)  # straight
    # The 6th-gear form agrees with the engine form on overrun (engine torque T6 eta^2).
    v = w * vehicle.powertrain.wheel_radius_m / vehicle.powertrain.top_gear_ratio
    t6 = np.linspace(-60.0, 0.0, 12)
    eta2 = vehicle.powertrain.driveline_efficiency ** 2
    np.testing.assert_allclose(fuel_rate_kg_h(v, t6, vehicle),
                               engine_fuel_rate_kg_h(engine_speed_rad_s(v, vehicle), t6 * eta2, vehicle),
                               rtol=1e-9, atol=1e-12)
    top = vehicle.powertrain.n_gears
    np.testing.assert_allclose(engine_fuel_rate_in_gear_kg_h(v, t6, top, vehicle), fuel_rate_kg_h(v, t6, vehicle),
                               rtol=1e-9, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(v=st.floats(12.0, 40.0), t=st.floats(-120.0, 240.0))
def test_least_fuel_mode_is_the_cheapest_way_to_deliver_the_torque(v: float, t: float):
    rate, mode = least_fuel_rate_kg_h(v, t, P)
    rate, mode = float(rate), int(mode)
    cut = float(cut_torque_6th_nm(v, P))
    drive = float(fuel_rate_kg_h(v, t, P))
    options = [drive]
    if t <= cut:
        options.append(0.0)
    if t <= 0.0:
        options.append(P.powertrain.idle_fuel_kg_h)
    assert rate == pytest.approx(min(options), abs=1e-12)
    if t <= cut:
        assert mode == DriveMode.CUT and rate == 0.0
    elif t > 0.0:
        assert mode == DriveMode.DRIVE
    else:
        assert mode in (DriveMode.DRIVE, DriveMode.NEUTRAL)
        assert (mode == DriveMode.NEUTRAL) == (P.powertrain.idle_fuel_kg_h < drive)
    # No neutral where the driveline forbids it.
    assert int(least_fuel_rate_kg_h(v, t, NO_NEUTRAL)[1]) != DriveMode.NEUTRAL


def test_neutral_availability():
    assert neutral_available(P) and neutral_fuel_rate_kg_h(P) == 0.5
    assert not neutral_available(NO_NEUTRAL) and math.isinf(neutral_fuel_rate_kg_h(NO_NEUTRAL))
    assert not neutral_available(IDEAL)


def test_ideal_coast_is_the_papers_free_coast():
    v, t = np.meshgrid(np.linspace(15, 35, 9), np.linspace(-80, 0, 9))
    assert np.all(fuel_rate_kg_h(v, t, IDEAL) == 0.0)
    rate, mode = least_fuel_rate_kg_h(v, t, IDEAL)
    assert np.all(rate == 0.0) and np.all(mode == DriveMode.CUT)


@pytest.mark.parametrize("name", ["paper-escape", "crossover-1p4t"])
@pytest.mark.parametrize("v_ref", [20.0, 25.0, 30.0])
def test_hull_lines_support_the_least_fuel_of_every_mode(name: str, v_ref: float):
    params = builtin_vehicle(name)
    hull = fuel_hull(params, v_ref)
    t = np.linspace(-80.0, 240.0, 641)
    for v in (v_ref - 2.0, v_ref, v_ref + 1.5):
        model = hull.fuel_g(t, v)
        exact = hull.exact_hull_g(t, v)
        least = hull.map_fuel_g(t, v)
        assert np.all(model <= exact + 1e-12)       # the QP's lines never promise less than the modes allow ...
        assert np.all(exact <= least + 1e-12)       # ... and the envelope lies below every mode's fuel
        cut = float(cut_torque_6th_nm(v, params))
        assert np.all(model[t <= cut] == 0.0)
        assert np.all(exact[t <= cut] == 0.0)
        if v == v_ref:
            # At the set point the lines pass through the cut point: beyond it no stage is free. (Off it the
            # fixed slopes make the model a lower bound that can stay at zero a little past the cut point.)
            assert np.all(model[t > cut + 1e-6] > 0.0)
    # At the set point the model touches the envelope at the coast vertices.
    geo = coast_geometry(np.array([v_ref]), params, hull.torque_max_nm)
    tv = float(geo.vertex_torque_nm[0])
    assert float(hull.fuel_g(tv, v_ref)) == pytest.approx(float(hull.exact_hull_g(tv, v_ref)), abs=1e-9)


def test_neutral_point_on_the_hull_where_idle_is_cheap():
    v = np.array([20.0, 25.0, 30.0])
    geo = coast_geometry(v, P, 249.5)
    # Paper vehicle, 0.5 kg/h idle: at 25 and 30 m/s rolling free is cheaper than the mix of engine braking and
    # pulses; at 20 m/s the map's own T = 0+ rate (0.455 kg/h) is below idle and the bridge is on the hull.
    assert list(geo.neutral_on_hull) == [False, True, True]
    assert geo.pulse_torque_nm[0] == 0.0
    np.testing.assert_allclose(geo.vertex_torque_nm[1:], 0.0)
    costly = dataclasses.replace(P, powertrain=dataclasses.replace(P.powertrain, idle_fuel_kg_h=5.0))
    assert not coast_geometry(v, costly, 249.5).neutral_on_hull.any()
    assert not coast_geometry(v, NO_NEUTRAL, 249.5).neutral_on_hull.any()
    # The ideal model's pulse torque is the paper's T* = sqrt(a/c), 121 Nm at 30 m/s.
    assert float(coast_geometry(np.array([30.0]), IDEAL, 249.5).pulse_torque_nm[0]) == pytest.approx(121.2, abs=0.1)


def test_coast_table_matches_the_geometry():
    hull = EcoMPC(P, 30.0).condensed.hull
    for v in (27.03, 30.0, 31.77):
        cut, vertex, pulse, on = hull.coast_at(v)
        g = coast_geometry(np.array([v]), P, hull.torque_max_nm)
        assert cut == pytest.approx(float(g.cut_torque_nm[0]), abs=1e-6)
        assert pulse == pytest.approx(float(g.pulse_torque_nm[0]), abs=0.05)
        assert on == bool(g.neutral_on_hull[0]) and vertex == pytest.approx(float(g.vertex_torque_nm[0]), abs=1e-6)


def test_coast_rule_modes():
    rule = CoastRule()
    geo = (-35.0, 0.0, 75.0, True)      # cut point, vertex, pulse torque, neutral on the hull
    s0 = CoastState()
    # A high torque drives; a low positive one rolls free in neutral; a torque below half the cut point cuts.
    req, mode, s1 = rule.apply(s0, 100.0, geo)
    assert (req, mode, s1.coasting) == (100.0, DriveMode.DRIVE, False)
    req, mode, s1 = rule.apply(s0, 20.0, geo)
    assert (req, mode, s1.coasting, s1.entries) == (0.0, DriveMode.NEUTRAL, True, 1)
    req, mode, s2 = rule.apply(s0, -25.0, geo)
    assert (req, mode) == (-35.0, DriveMode.CUT)
    # Hysteresis: inside a neutral coast, a torque between entry and exit keeps it; past the exit (after the
    # dwell) it drives; a torque below the cut point turns it to the cut.
    _, mode, s3 = rule.apply(s1, 0.8 * 75.0, geo)
    assert mode == DriveMode.NEUTRAL and s3.dwell == 2
    req, mode, _ = rule.apply(s3, 0.9 * 75.0, geo)
    assert (req, mode) == (0.9 * 75.0, DriveMode.DRIVE)
    req, mode, _ = rule.apply(s3, -50.0, geo)
    assert (req, mode) == (-50.0, DriveMode.CUT)
    # Without neutral on the hull every coast is a cut.
    _, mode, _ = rule.apply(s0, 20.0, (-35.0, -35.0, 75.0, False))
    assert mode == DriveMode.CUT
    # The ideal model's rule requests 0 Nm in drive, as published.
    req, mode, s = rule.apply(s0, 20.0, (0.0, 0.0, 121.0, False), engine_braking=False)
    assert (req, mode, s.coasting) == (0.0, DriveMode.DRIVE, True)
