"""Inverse optimization: recover a known gamma from LMPC solutions, invariants, noise, clipping, PT-MPC."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecocruise.control import PTMPC, LinearMPC, MPCConfig, simulate
from ecocruise.model import FORD_ESCAPE_2015, Road, equilibrium_torque_nm, step_speed, synthetic_road
from ecocruise.tuning import InverseConfig, InverseStatus, fit_window, inverse_gamma, kkt_structure

RP1 = synthetic_road("rp1")


@pytest.fixture(scope="module", params=[0.0, 0.5], ids=["paper", "terminal"])
def mpc(request) -> LinearMPC:
    return LinearMPC(FORD_ESCAPE_2015, v_ref_mps=30.0, config=MPCConfig(terminal_weight=request.param))


def _solve(mpc: LinearMPC, k: int, gamma: float, v0: float, grade_gain: float = 1.0):
    return mpc.solve(v0, RP1.preview(k, 60).grade * grade_gain, gamma)


@pytest.mark.parametrize("k,gamma,v0,gain", [
    (400, 0.002, 30.0, 1.0),     # interior: no bound active
    (760, 0.0008, 27.5, 1.0),    # starts near the lower bound
    (600, 0.003, 32.8, 1.5),     # speeds on the soft bounds
    (1080, 0.002, 33.5, 2.0),    # steep preview: torque bounds active on most of the horizon, band violated
])
def test_recovers_known_gamma_exactly(mpc, k, gamma, v0, gain):
    sol = _solve(mpc, k, gamma, v0, gain)
    fit = fit_window(kkt_structure(mpc), sol.v_mps, sol.torque_nm)
    assert fit.status == InverseStatus.OK
    assert fit.gamma == pytest.approx(gamma, rel=1e-6)
    assert fit.relative_residual < 1e-8


def test_cases_cover_active_bounds():
    mpc = LinearMPC(FORD_ESCAPE_2015, v_ref_mps=30.0)
    kkt = kkt_structure(mpc)
    on_bound = _solve(mpc, 600, 0.003, 32.8, 1.5)
    assert fit_window(kkt, on_bound.v_mps, on_bound.torque_nm).n_active_speed > 0
    steep = _solve(mpc, 1080, 0.002, 33.5, 2.0)
    assert fit_window(kkt, steep.v_mps, steep.torque_nm).n_active_torque > 20
    assert steep.slack_max_mps > 1.0  # violated soft bounds: known multipliers w + q s


@settings(max_examples=40, deadline=None)
@given(k=st.integers(0, RP1.n_segments - 60), log_gamma=st.floats(-3.5, -2.0), v0=st.floats(26.5, 33.5),
       gain=st.floats(0.5, 2.5))
def test_recovery_property(k, log_gamma, v0, gain):
    mpc = LinearMPC(FORD_ESCAPE_2015, v_ref_mps=30.0)
    gamma = 10.0 ** log_gamma
    sol = mpc.solve(v0, RP1.preview(k, 60).grade * gain, gamma)
    fit = fit_window(kkt_structure(mpc), sol.v_mps, sol.torque_nm)
    assert fit.gamma >= 0.0
    if fit.status == InverseStatus.OK:
        # The forward plan is only as exact as DAQP's tolerances; at the smallest weights (gamma = 10^-3.5, where
        # the fuel term's gradient is weakest against the speed term) that leaves up to 1.5e-6 relative error in
        # the recovered weight (hypothesis found k=756, v0=27, gain 2.5).
        assert fit.gamma == pytest.approx(gamma, rel=1e-5)
    else:  # every torque of the plan on a bound: gamma cannot be told apart
        assert fit.status == InverseStatus.DEGENERATE
        assert fit.n_active_torque >= 40


def test_stable_under_small_noise():
    mpc = LinearMPC(FORD_ESCAPE_2015, v_ref_mps=30.0)
    kkt = kkt_structure(mpc)
    rng = np.random.default_rng(0)
    sol = _solve(mpc, 500, 0.002, 30.5)
    gammas = [fit_window(kkt, sol.v_mps + rng.normal(0, 1e-3, 61), sol.torque_nm + rng.normal(0, 0.1, 60)).gamma
              for _ in range(30)]
    assert np.max(np.abs(np.array(gammas) - 0.002)) / 0.002 < 0.03


def test_negative_fit_is_clipped_with_reason():
    # Too fast and burning fuel to stay there: tracking and fuel both want less torque, so only a negative
    # gamma would balance the conditions.
    kkt = kkt_structure(LinearMPC(FORD_ESCAPE_2015, v_ref_mps=30.0))
    v = np.full(61, 31.0)
    t = np.full(60, float(equilibrium_torque_nm(31.0, 0.0, FORD_ESCAPE_2015)))
    fit = fit_window(kkt, v, t)
    assert fit.gamma == 0.0
    assert fit.gamma_unconstrained < 0
    assert fit.status == InverseStatus.CLIPPED_NEGATIVE


def _closed_loop_plan(mpc: LinearMPC, road: Road, gamma_of_k) -> tuple[np.ndarray, np.ndarray]:
    """Receding-horizon trajectory on the *linear* model: each step's first torque, speeds from eq. 3a."""
    v = [30.0]
    t = []
    for k in range(road.n_segments):
        sol = mpc.solve(v[-1], road.preview(k, 60).grade, gamma_of_k(k))
        t.append(sol.first_torque_nm)
        v.append(float(step_speed(v[-1], t[-1], road.grade[k], FORD_ESCAPE_2015)))
    return np.array(v), np.array(t)


def test_inverse_gamma_along_a_trajectory_matches_window_fits():
    mpc = LinearMPC(FORD_ESCAPE_2015, v_ref_mps=30.0)
    kkt = kkt_structure(mpc)
    road = RP1.segment(12_000, 18_000)
    v, t = _closed_loop_plan(mpc, road, lambda k: 0.002)
    res = inverse_gamma(kkt, v, t, road_name="piece")
    assert res.gamma.shape == (road.n_segments,) and res.n_windows == road.n_segments - 59
    assert np.all(res.gamma >= 0)
    assert np.all(res.status[res.n_windows:] == InverseStatus.END_OF_ROAD)
    assert res.gamma[res.n_windows:] == pytest.approx(res.gamma[res.n_windows - 1])
    for i in (0, 17, res.n_windows - 1):
        fit = fit_window(kkt, v[i:i + 61], t[i:i + 60])
        assert res.gamma[i] == pytest.approx(fit.gamma, rel=1e-9, abs=1e-15)
    summary = res.summary()
    assert summary["n_windows"] == res.n_windows and 0 <= summary["gamma_zero_fraction"] <= 1


def test_inverse_gamma_input_checks():
    kkt = kkt_structure(LinearMPC(FORD_ESCAPE_2015, v_ref_mps=30.0))
    with pytest.raises(ValueError, match="len"):
        inverse_gamma(kkt, np.zeros(10), np.zeros(10))
    with pytest.raises(ValueError, match="shorter"):
        inverse_gamma(kkt, np.full(11, 30.0), np.zeros(10))
    with pytest.raises(ValueError):
        InverseConfig(poor_fit_threshold=-1.0)
    with pytest.raises(ValueError, match="speeds"):
        fit_window(kkt, np.zeros(5), np.zeros(4))


def test_ptmpc_uses_gamma_schedule():
    road = RP1.segment(10_000, 16_000)
    schedule = np.where(np.arange(road.n_segments) < 100, 0.001, 0.004)
    res = simulate(road, PTMPC(schedule, params=FORD_ESCAPE_2015), 30.0)
    np.testing.assert_allclose(res.gamma, schedule)
    assert res.metrics.solver_failures == 0
    with pytest.raises(ValueError, match="segments"):
        simulate(road, PTMPC(schedule[:-1], params=FORD_ESCAPE_2015), 30.0)
    with pytest.raises(ValueError):
        PTMPC(np.array([-1.0, 0.1]), params=FORD_ESCAPE_2015)
