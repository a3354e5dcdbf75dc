"""The eco MPC behind a lead: the lead's prediction, the arrival-time gap rows and the following on the plant."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecocruise.control import (
    ACC,
    EcoLMPC,
    EcoMPC,
    EcoSettings,
    FollowSettings,
    MPCConfig,
    SpacingPolicy,
    builtin_lead,
    simulate,
)
from ecocruise.control._eco_lead import LeadTrack, gap_row_lower, lead_travel_time_s
from ecocruise.model import LeadScenario, Road, builtin_vehicle, constant_lead, hard_braking_lead

CAR = builtin_vehicle("paper-escape")
TRUCK = builtin_vehicle("truck-40t")


def hills(n: int = 400) -> Road:
    return Road("hills", 30.0, 0.03 * np.sin(np.arange(n) * 30.0 / 1500.0), elevation0_m=100.0)


# --- the lead's prediction: analytic cases ----------------------------------------------------------------

def test_lead_travel_time_constant_speed_and_braking():
    d = np.array([0.0, 10.0, 100.0])
    np.testing.assert_allclose(lead_travel_time_s(d, 20.0, 0.0, 2.0, 1.0), d / 20.0, rtol=0, atol=1e-12)
    # Braking at 3 m/s^2 for the 2 s window: 20 -> 14 m/s over 34 m, then 14 m/s.
    t = lead_travel_time_s(np.array([34.0, 34.0 + 140.0]), 20.0, -3.0, 2.0, 1.0)
    np.testing.assert_allclose(t, [2.0, 12.0], atol=1e-12)
    # Inside the window: 20 t - 1.5 t^2 = 19 at t = 1 s.
    assert float(lead_travel_time_s(np.array([18.5]), 20.0, -3.0, 2.0, 1.0)[0]) == pytest.approx(1.0, abs=1e-12)
    # A braking lead stops at the floor speed: 2 m/s -> 1 m/s after 1/3 s, then 1 m/s.
    t_floor = 1.0 / 3.0
    d_floor = 2.0 * t_floor - 1.5 * t_floor ** 2
    assert float(lead_travel_time_s(np.array([d_floor + 5.0]), 2.0, -3.0, 2.0, 1.0)[0]) == pytest.approx(
        t_floor + 5.0, abs=1e-12)
    # No window: constant speed whatever the acceleration.
    np.testing.assert_allclose(lead_travel_time_s(d, 20.0, -3.0, 0.0, 1.0), d / 20.0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(v=st.floats(2.0, 40.0), a=st.floats(-4.0, 2.0), d=st.floats(0.0, 2000.0))
def test_lead_travel_time_is_the_time_of_the_predicted_motion(v, a, d):
    """Integrating the predicted motion numerically over the computed time gives back the distance."""
    t = float(lead_travel_time_s(np.array([d]), v, a, 2.0, 1.0)[0])
    ts = np.linspace(0.0, t, 20001)
    speed = np.where(ts < 2.0, np.maximum(v + a * np.minimum(ts, 2.0), 1.0),
                     max(v + a * 2.0, 1.0))
    dist = float(np.sum(0.5 * (speed[1:] + speed[:-1]) * np.diff(ts)))
    assert dist == pytest.approx(d, abs=1e-3 + 1e-5 * d)


def test_lead_track_interpolates_and_restarts_on_a_cut_in():
    track = LeadTrack()
    for t in range(5):
        track.record(float(t), 100.0 + 20.0 * t)
    np.testing.assert_allclose(track.passing_time_s(np.array([110.0, 170.0]), 20.0), [0.5, 3.5], atol=1e-12)
    # Before the first record: back at the present speed.
    np.testing.assert_allclose(track.passing_time_s(np.array([60.0]), 10.0), [-4.0], atol=1e-12)
    track.record(5.0, 150.0)  # a new lead appears closer: its own track
    assert track.position_m == [150.0]
    np.testing.assert_allclose(track.passing_time_s(np.array([140.0]), 20.0), [4.5], atol=1e-12)


# --- the gap rows ---------------------------------------------------------------------------------------

def _following_solver(v_ref: float = 25.0) -> EcoMPC:
    return EcoMPC(CAR, v_ref, MPCConfig.for_vehicle(CAR), EcoSettings(), following=True)


def test_gap_rows_are_the_row_matrix_and_keep_the_objective():
    solver = _following_solver()
    cond = solver.condensed
    assert cond.n_gap_rows == cond.horizon - 1
    rng = np.random.default_rng(3)
    grade = 0.02 * rng.standard_normal(cond.horizon)
    qp = solver.build_qp(24.0, grade, 2e-3, gap_lower=np.full(cond.n_gap_rows, -50.0))
    for _ in range(5):
        x = np.concatenate([rng.normal(0, 0.5, cond.horizon), rng.uniform(0, 2, cond.horizon)])
        np.testing.assert_allclose(cond.row_values(x), qp.A @ x, rtol=1e-12, atol=1e-9)
        dense = 0.5 * x @ qp.H @ x + qp.f @ x + qp.constant + qp.penalty_of_rows(qp.A @ x)
        assert cond.objective(qp, x) == pytest.approx(dense, rel=1e-10)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), v1=st.floats(18.0, 28.0), gap=st.floats(20.0, 120.0),
       v_lead=st.floats(15.0, 30.0), a_lead=st.floats(-3.0, 1.0))
def test_a_plan_that_meets_the_linear_rows_keeps_the_true_arrival_gap(seed, v1, gap, v_lead, a_lead):
    """The rows take each segment's time on its tangent, below the convex ds/V: a plan that meets a row
    arrives no earlier than the required time on the model's own speeds."""
    solver = _following_solver()
    cond = solver.condensed
    rng = np.random.default_rng(seed)
    grade = 0.02 * rng.standard_normal(cond.horizon)
    track = LeadTrack()
    track.record(0.0, gap)
    free = cond.free_response(v1, grade)
    lower, required = gap_row_lower(track, FollowSettings(), 1.5, 5.0, cond.model.ds_m, cond.v0_mps, v1, free,
                                    0.0, 0.0, gap, v_lead, a_lead)
    x = np.concatenate([rng.normal(0, 0.3, cond.horizon), np.zeros(cond.horizon)])
    speeds = cond.speeds_mps(v1, grade, x)
    rows = cond.row_values(x)[-cond.n_gap_rows:]
    arrival = np.cumsum(cond.model.ds_m / speeds[:cond.horizon])[1:]
    met = rows >= lower
    assert np.all(arrival[met] >= required[met] - 1e-9)


def test_without_a_lead_the_gap_rows_change_nothing():
    plain = EcoMPC(CAR, 25.0, MPCConfig.for_vehicle(CAR), EcoSettings())
    following = _following_solver()
    grade = 0.03 * np.sin(np.arange(60) / 9.0)
    a = plain.solve(24.5, grade, 2.2e-3)
    b = following.solve(24.5, grade, 2.2e-3)
    np.testing.assert_allclose(b.torque_nm, a.torque_nm, atol=1e-5)  # measured 4e-12 Nm
    assert b.objective == pytest.approx(a.objective, rel=1e-9)


# --- on the plant -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("vehicle", [CAR, TRUCK], ids=["car", "truck"])
def test_eco_mpc_follows_a_slower_lead_at_its_time_gap_and_holds_its_feedback(vehicle):
    road = hills(500)
    pol = SpacingPolicy()
    lead = LeadScenario(constant_lead(19.0), initial_gap_m=60.0)
    ctrl = EcoLMPC(params=vehicle, spacing=pol)
    res = simulate(road, ctrl, 22.0, lead=lead, spacing=pol, eval_margin_m=0.0)
    f = res.following
    assert f.violations == 0 and f.filter_active_s == 0.0  # the plan, not the filter, keeps the gap
    assert f.min_time_gap_s >= 1.5  # measured 1.76 car, 1.78 truck
    assert f.close_distance_share == 0.0
    law = ctrl.law
    assert law.limited_updates > 400  # held back by the lead nearly all along: 499 car, 492 truck of 500
    # The speed-holding feedback held while the lead set the pace: no wind-up towards its bound.
    assert abs(law.trim) < 0.6  # measured 0.35 car, 0.41 truck (set at a free update early on); the bound is 1.0


def test_eco_mpc_slows_for_a_hard_braking_lead_before_the_filter_must():
    road = Road("flat", 30.0, np.zeros(400))
    pol = SpacingPolicy()
    lead = LeadScenario(hard_braking_lead(25.0, brake_at_s=40.0), initial_gap_m=float(pol.desired_gap_m(25.0)))
    blind = simulate(road, EcoLMPC(params=CAR), 25.0, lead=lead, spacing=pol, eval_margin_m=0.0)
    seeing = simulate(road, EcoLMPC(params=CAR, spacing=pol), 25.0, lead=lead, spacing=pol, eval_margin_m=0.0)
    assert seeing.following.violations == 0 and blind.following.violations == 0
    assert seeing.following.max_decel_mps2 <= 3.0 + 0.05  # the lead's own 3 m/s^2 (measured 2.91)
    # The filter acted 3.2 s (the plan reacts at its next segment, up to 1.2 s late) against 451 s blind; the
    # time below t_gap is 1.4 % of the distance against 91 %.
    assert seeing.following.filter_active_s < 0.1 * blind.following.filter_active_s
    assert seeing.following.close_distance_share < 0.1 < blind.following.close_distance_share


def test_eco_mpc_behind_a_pi_cruise_lead_saves_fuel_against_the_acc_at_the_same_arrival():
    """A regression of the traffic grid's first case, on a 12 km hilly road (the full grid: docs/traffic.md)."""
    road = hills(400)
    pol = SpacingPolicy()
    lead = builtin_lead("pi-cruise", road, 25.0, CAR, pol)
    acc = simulate(road, ACC(params=CAR, policy=pol), 25.0, lead=lead, spacing=pol)
    eco = simulate(road, EcoLMPC(params=CAR, spacing=pol), 25.0, lead=lead, spacing=pol)
    assert eco.metrics.time_s == pytest.approx(acc.metrics.time_s, rel=0.01)  # measured 1.0029
    assert eco.metrics.fuel_ke_kg < acc.metrics.fuel_ke_kg  # measured 4.3 % less
    assert eco.following.min_time_gap_s >= 1.0 and eco.following.close_distance_share <= 0.05


# --- the DP behind a known lead (a clairvoyant optimum) -------------------------------------------------------

def test_lead_arrival_times_of_a_constant_lead():
    from ecocruise.model import lead_arrival_min_s

    lead = LeadScenario(constant_lead(20.0), initial_gap_m=65.0)
    s = np.array([0.0, 100.0, 1000.0])
    # The lead's rear passes s + 5 m at (s + 5 - 65) / 20 s; plus t_gap = 1.5 s (its 3 s start gap needs no ramp).
    np.testing.assert_allclose(lead_arrival_min_s(lead, s, 1.5, 5.0), (s - 60.0) / 20.0 + 1.5, atol=1e-6)
    close = LeadScenario(constant_lead(20.0), initial_gap_m=15.0)  # 0.5 s of gap at the start: it recovers
    t = lead_arrival_min_s(close, np.array([0.0, 200.0, 400.0]), 1.5, 5.0)
    np.testing.assert_allclose(t, np.array([-10.0, 190.0, 390.0]) / 20.0 + [0.5, 1.5, 1.5], atol=1e-6)
    with pytest.raises(ValueError, match="cut-in"):
        from ecocruise.model import cut_in_lead

        lead_arrival_min_s(cut_in_lead(20.0), s, 1.5, 5.0)


def test_the_exact_dp_keeps_the_time_gap_behind_a_known_lead():
    from ecocruise.model import lead_arrival_min_s
    from ecocruise.model._vehicle import braking_torque_bound_nm
    from ecocruise.optimal import DPBounds, solve_dp

    road = hills(200)
    lead = LeadScenario(constant_lead(20.0), initial_gap_m=80.0)
    arrival = lead_arrival_min_s(lead, road.positions_m, 1.5, 5.0)
    free = DPBounds(v_min_mps=15.0, v_max_mps=26.0, v_avg_min_mps=10.0, v_avg_max_mps=26.0,
                    torque_min_nm=braking_torque_bound_nm(CAR), torque_max_nm=None, v_init_mps=22.0,
                    v_avg_target_mps=road.length_m / (arrival[-1] + 2.0))
    bound = dataclasses.replace(free, arrival_min_s=tuple(arrival))
    unconstrained = solve_dp(road, 22.0, CAR, free, method="exact")
    behind = solve_dp(road, 22.0, CAR, bound, method="exact")
    t_free = np.concatenate([[0.0], np.cumsum(road.ds_m / unconstrained.v_mps[:-1])])
    t_behind = np.concatenate([[0.0], np.cumsum(road.ds_m / behind.v_mps[:-1])])
    assert np.min(t_free - arrival) < -1.0  # alone it would close in on the lead (measured -8.75 s)
    assert np.min(t_behind - arrival) >= -0.06  # behind it, within the lag grid's 0.05 s (measured +0.002)
    assert behind.fuel_kg >= unconstrained.fuel_kg  # a constraint costs fuel or nothing (0.2346 vs 0.2318 kg)
    with pytest.raises(ValueError, match="exact"):
        solve_dp(road, 22.0, CAR, bound, method="lagrange")
