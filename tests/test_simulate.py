"""Closed loop: PI tracking, metrics window, energy audit, DP replay, error handling."""

from __future__ import annotations

import numpy as np
import pytest

from ecocruise.controllers import PI, DPReplay, PIGains
from ecocruise.road import Road, SyntheticRoadSpec, synthetic_road
from ecocruise.simulate import simulate
from ecocruise.units import l_per_100km, mpg_us
from ecocruise.vehicle import FORD_ESCAPE_2015, equilibrium_torque_nm


@pytest.fixture(scope="module")
def gentle() -> Road:
    return synthetic_road("gentle", SyntheticRoadSpec(length_m=12_000.0, seed=7, max_grade=0.02))


@pytest.fixture(scope="module")
def pi_gentle(gentle):
    return simulate(gentle, PI(), 30.0)


def test_pi_holds_set_speed_on_gentle_grades(pi_gentle):
    assert np.max(np.abs(pi_gentle.v_mps - 30.0)) < 0.5
    assert pi_gentle.metrics.avg_speed_mps == pytest.approx(30.0, abs=0.05)
    assert pi_gentle.metrics.gear_shifts == 0
    assert np.all(pi_gentle.gear == 6)


def test_metrics_window_and_units(pi_gentle, gentle):
    m = pi_gentle.metrics
    assert pi_gentle.n_eval == gentle.n_segments - 100
    assert m.distance_m == pytest.approx(gentle.length_m - 3000.0)
    assert m.time_s == pytest.approx(pi_gentle.time_s[pi_gentle.n_eval])
    assert m.fuel_kg == pytest.approx(pi_gentle.fuel_kg_cum[pi_gentle.n_eval])
    assert m.fuel_l_per_100km == pytest.approx(l_per_100km(m.fuel_kg, m.distance_m))
    assert m.mpg == pytest.approx(mpg_us(m.fuel_kg, m.distance_m))
    assert np.all(np.diff(pi_gentle.time_s) > 0)
    assert np.all(np.diff(pi_gentle.fuel_kg_cum) >= 0)
    # arrays have the documented lengths
    n = gentle.n_segments
    assert pi_gentle.v_mps.shape == (n + 1,) and pi_gentle.torque_request_nm.shape == (n,)
    assert np.isnan(m.solve_ms_median) and m.solver_fallbacks == 0


def test_energy_audit_closes(pi_gentle):
    assert abs(pi_gentle.metrics.energy_residual_rel) < 1e-4
    e = pi_gentle.energy
    assert e.engine_work_j > 0 and e.aero_j > 0 and e.rolling_j > 0


def test_fuel_rate_on_flat_matches_map():
    flat = Road("flat", 30.0, np.zeros(200))
    t0 = float(equilibrium_torque_nm(30.0, 0.0, FORD_ESCAPE_2015))
    res = simulate(flat, DPReplay(np.full(200, t0)), 30.0)
    np.testing.assert_allclose(res.v_mps, 30.0, atol=0.01)
    assert np.median(res.fuel_rate_kg_h) == pytest.approx(4.52, abs=0.01)


def test_pi_gains_and_limits_validated():
    with pytest.raises(ValueError):
        PIGains(kp_nm_per_mps=0.0)
    with pytest.raises(ValueError):
        PIGains(torque_min_nm=10.0, torque_max_nm=5.0)


def test_anti_windup_limits_integrator():
    # A long steep climb saturates the PI: after the climb it must not overshoot far (integrator frozen).
    grade = np.concatenate([np.zeros(50), np.full(150, 0.07), np.zeros(250)])
    res = simulate(Road("wall", 30.0, grade), PI(), 30.0, eval_margin_m=0.0)
    assert res.torque_request_nm.max() == pytest.approx(249.5, abs=0.5)
    after = res.v_mps[260:]
    assert after.max() < 30.0 + 1.5


def test_road_shorter_than_margin_rejected():
    with pytest.raises(ValueError, match="shorter"):
        simulate(Road("short", 30.0, np.zeros(50)), PI(), 30.0)


def test_bad_set_point_rejected(gentle):
    with pytest.raises(ValueError):
        simulate(gentle, PI(), -1.0)


def test_dp_replay_length_checked(gentle):
    with pytest.raises(ValueError, match="segments"):
        simulate(gentle, DPReplay(np.zeros(10)), 30.0)


def test_rp1_pi_completes():
    res = simulate(synthetic_road("rp1"), PI(), 30.0)
    assert res.metrics.avg_speed_mps == pytest.approx(30.0, abs=0.1)
    assert res.metrics.fuel_l_per_100km == pytest.approx(5.3, abs=0.6)


def test_lmpc_gamma_sweep_on_rp1_trades_speed_for_fuel():
    """Closed loop on rp1: a larger fuel weight gives less fuel and a lower average speed (paper section 3)."""
    from ecocruise.controllers import LMPC

    road = synthetic_road("rp1")
    runs = [simulate(road, LMPC(g), 30.0).metrics for g in (0.0005, 0.002, 0.005, 0.01)]
    fuel = [m.fuel_kg for m in runs]
    speed = [m.avg_speed_mps for m in runs]
    assert all(a > b for a, b in zip(fuel, fuel[1:], strict=False))
    assert all(a > b for a, b in zip(speed, speed[1:], strict=False))
    assert all(m.solver_fallbacks == 0 and m.solver_failures == 0 for m in runs)
    assert max(m.solve_ms_median for m in runs) < 5.0
