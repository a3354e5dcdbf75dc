"""Dynamic programming (paper section 4): brute force on tiny roads, method agreement, bounds, convergence."""

from __future__ import annotations

import dataclasses
import itertools
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from ecocruise.model import (
    FORD_ESCAPE_2015,
    IDEAL_COAST,
    DriveMode,
    Road,
    engine_fuel_rate_in_gear_kg_h,
    max_tractive_torque_6th_nm,
    neutral_fuel_rate_kg_h,
    reengage_fuel_kg,
    stage_fuel_kg,
    step_speed,
    synthetic_road,
    torque_for_step_nm,
)
from ecocruise.optimal import (
    DPBounds,
    DPBoundsViolationWarning,
    DPFallbackWarning,
    DPGrid,
    DPInfeasibleError,
    DPSolution,
    DPSpeedBandWarning,
    dp_frontier,
    solve_dp,
)
from ecocruise.optimal import _dp as dp

P = FORD_ESCAPE_2015
#: The paper model's free coast (labelled option): what the model properties of the ideal physics are shown on.
IDEAL = dataclasses.replace(P, coast_model=IDEAL_COAST)


@pytest.fixture(scope="module")
def rp1_piece() -> Road:
    """The first 6 km of rp1: lead-in flat, then a hill."""
    return synthetic_road("rp1").segment(0.0, 6000.0)


def _torque_max(bounds: DPBounds, v: np.ndarray, gear_model: str = "climb") -> np.ndarray:
    """The DP's upper torque bound [Nm] at start speeds ``v``: ``min(torque_max_nm, T6_max(V))``."""
    cap = np.inf if bounds.torque_max_nm is None else bounds.torque_max_nm
    if gear_model == "sixth":
        return np.full(np.shape(v), 249.5 if bounds.torque_max_nm is None else cap)
    return np.minimum(max_tractive_torque_6th_nm(v, P), cap)


def _brute_force(road: Road, bounds: DPBounds, v_step: float, per_step: bool = True, gear_model: str = "climb"
                 ) -> tuple[float, np.ndarray, np.ndarray]:
    """Enumerate every sequence of next-speed nodes; return the least fuel [kg] meeting the bounds.

    Also returns the fuel and time of all torque-feasible sequences (for Lagrangian checks). The fuel is
    the DP's model evaluated per stage (``dp._stage_fuel``, not the DP's precomputed node-wise costs).
    """
    v, i0 = dp._speed_grid(bounds, v_step)
    n, ds = road.n_segments, road.ds_m
    seqs = np.array(list(itertools.product(range(v.size), repeat=n)))
    vv = np.concatenate([np.full((len(seqs), 1), v[i0]), v[seqs]], axis=1)
    torque = torque_for_step_nm(vv[:, :-1], vv[:, 1:], road.grade[None, :], P, ds)
    ok = np.all((torque >= bounds.torque_min_nm - 1e-9) & (torque <= _torque_max(bounds, vv[:, :-1], gear_model)
                                                           + 1e-9), axis=1)
    t = np.cumsum(ds / vv[:, :-1], axis=1)
    v_avg = ds * np.arange(1, n + 1) / t
    fuel = dp._stage_fuel(vv[:, :-1], torque, road.grade[None, :], P, ds, gear_model).sum(axis=1)
    feasible = ok & (v_avg[:, -1] >= bounds.v_avg_target_mps - 1e-12) & (v_avg[:, -1] <= bounds.v_avg_max_mps)
    if per_step:
        feasible &= np.all((v_avg >= bounds.v_avg_min_mps - 1e-12) & (v_avg <= bounds.v_avg_max_mps + 1e-12), axis=1)
    best = float(np.min(np.where(feasible, fuel, np.inf)))
    return best, np.where(ok, fuel, np.inf), t[:, -1]


def _check_trajectory(sol: DPSolution, road: Road, tol_v: float = 1e-9) -> None:
    """Every bound of eq. 8 and the dynamics hold along a returned trajectory."""
    b = sol.bounds
    v, t = sol.v_mps, sol.time_s
    assert v.shape == (road.n_segments + 1,) and sol.torque_nm.shape == (road.n_segments,)
    assert v[0] == pytest.approx(b.v_init_mps, abs=1e-12)
    assert np.all(v >= b.v_min_mps - tol_v) and np.all(v <= b.v_max_mps + tol_v)
    lo, hi = b.final_speed_range_mps
    assert lo - tol_v <= v[-1] <= hi + tol_v
    assert np.all(sol.torque_nm >= b.torque_min_nm - 1e-6)
    assert np.all(sol.torque_nm <= _torque_max(b, v[:-1], sol.grid.gear_model) + 1e-6)
    # Eq. 8a (explicit Euler) reproduces the speeds from the torques; 8b the times.
    np.testing.assert_allclose(step_speed(v[:-1], sol.torque_nm, road.grade, P, road.ds_m), v[1:], atol=1e-9)
    np.testing.assert_allclose(np.diff(t), road.ds_m / v[:-1], rtol=1e-12)
    _check_stage_fuel(sol, road)

    assert sol.fuel_kg == pytest.approx(sol.stage_fuel_kg.sum(), rel=1e-12)
    assert sol.v_avg_mps[0] == pytest.approx(b.v_init_mps)
    np.testing.assert_allclose(sol.v_avg_mps[1:], sol.position_m[1:] / t[1:], rtol=1e-12)
    # Terminal average speed (8g).
    assert b.v_avg_target_mps - 1e-9 <= sol.avg_speed_mps <= b.v_avg_max_mps + 1e-9
    inside = (sol.v_avg_mps[1:] >= b.v_avg_min_mps - 1e-9) & (sol.v_avg_mps[1:] <= b.v_avg_max_mps + 1e-9)
    assert sol.n_v_avg_violations == int(np.sum(~inside))
    if sol.method == "exact":
        assert sol.n_v_avg_violations == 0


def _check_stage_fuel(sol: DPSolution, road: Road) -> None:
    """Each stage's fuel is its mode's: T > 0 eq. 2 (the very bits of stage_fuel_kg) where billed in top gear, the
    engine map in its gear elsewhere; T <= 0 (top gear) nothing in CUT, the idle rate in NEUTRAL, the bridge in
    DRIVE."""
    v, t, ds = sol.v_mps[:-1], sol.torque_nm, road.ds_m
    top = sol.gear == 6
    assert np.all(top[t <= 0.0])
    drive = sol.modes == DriveMode.DRIVE
    # The stage that leaves neutral in gear also carries the re-engagement cost (checked apart from its mode's).
    m = sol.modes
    reeng = np.zeros(m.size, dtype=bool)
    reeng[1:] = (m[:-1] == DriveMode.NEUTRAL) & (m[1:] != DriveMode.NEUTRAL)
    plain = ~reeng
    own = sol.stage_fuel_kg - np.where(reeng, reengage_fuel_kg(v, P), 0.0)
    bits = top & drive & plain
    np.testing.assert_array_equal(sol.stage_fuel_kg[bits], stage_fuel_kg(v, t, P, ds)[bits])
    np.testing.assert_allclose(own[top & drive], stage_fuel_kg(v, t, P, ds)[top & drive], rtol=1e-12, atol=1e-18)
    low = ~top
    in_gear = engine_fuel_rate_in_gear_kg_h(v[low], t[low], sol.gear[low], P)
    np.testing.assert_allclose(own[low], ds * in_gear / (3600.0 * v[low]), rtol=1e-12)
    np.testing.assert_allclose(own[sol.modes == DriveMode.CUT], 0.0, atol=1e-15)
    neutral = sol.modes == DriveMode.NEUTRAL
    np.testing.assert_allclose(sol.stage_fuel_kg[neutral], ds * neutral_fuel_rate_kg_h(P) / (3600.0 * v[neutral]),
                               rtol=1e-15)
    assert np.all(t[~drive] <= 0.0)


def _check_soft_report(sol: DPSolution, road: Road) -> None:
    """A soft-band solution keeps the dynamics and torque bounds and reports its violations truthfully."""
    b = sol.bounds
    v = sol.v_mps
    assert np.all(sol.torque_nm >= b.torque_min_nm - 1e-6)
    assert np.all(sol.torque_nm <= _torque_max(b, v[:-1], sol.grid.gear_model) + 1e-6)
    np.testing.assert_allclose(step_speed(v[:-1], sol.torque_nm, road.grade, P, road.ds_m), v[1:], atol=1e-9)
    s = np.maximum(b.v_min_mps - v[1:], 0.0) + np.maximum(v[1:] - b.v_max_mps, 0.0)
    assert sol.speed_violation_max_mps == pytest.approx(s.max(), abs=1e-12)
    if s.max() > 0:
        assert sol.speed_violation_position_m == pytest.approx(sol.position_m[1 + int(np.argmax(s))])
    assert sol.speed_violation_integral_m == pytest.approx(np.sum(s * road.ds_m / v[:-1]), rel=1e-9, abs=1e-12)
    lo, hi = b.final_speed_range_mps
    assert sol.final_speed_violation_mps == pytest.approx(max(lo - v[-1], v[-1] - hi, 0.0), abs=1e-12)
    avg = sol.avg_speed_mps
    short = max(b.v_avg_target_mps - avg, avg - b.v_avg_max_mps, 0.0)
    assert sol.avg_speed_shortfall_mps == pytest.approx(short if short > 1e-9 else 0.0, abs=1e-12)
    g = sol.grid
    pen = g.soft_linear_kg_per_mps * s + 0.5 * g.soft_quadratic_kg_per_mps2 * s * s
    sf = sol.final_speed_violation_mps
    pen[-1] = g.soft_linear_kg_per_mps * sf + 0.5 * g.soft_quadratic_kg_per_mps2 * sf * sf
    assert sol.speed_penalty_kg == pytest.approx(pen.sum(), rel=1e-9, abs=1e-15)


# ---------------------------------------------------------------------------------------------------
# Options and errors
# ---------------------------------------------------------------------------------------------------

def test_bounds_around_defaults():
    b = DPBounds.around(30.0)
    assert (b.v_min_mps, b.v_max_mps) == (27.0, 33.0)
    assert (b.v_avg_min_mps, b.v_avg_max_mps) == (28.5, 31.5)
    assert (b.torque_min_nm, b.torque_max_nm) == (-250.0, None)  # None: the powertrain's T6_max(V)
    assert b.v_init_mps == 30.0 and b.v_avg_target_mps == 30.0
    assert b.final_speed_range_mps == (27.0, 33.0)
    assert b.with_target(29.0).v_avg_target_mps == 29.0


@pytest.mark.parametrize("kwargs, match", [
    ({"speed_halfwidth_mps": -1.0}, "speed_halfwidth_mps"),
    ({"v_init_mps": 40.0}, "v_init_mps"),
    ({"v_init_mps": 28.0}, "average-speed bounds"),
    ({"v_avg_target_mps": 32.0}, "above v_avg_max_mps"),
    ({"torque_min_nm": 300.0, "torque_max_nm": 249.5}, "torque_min_nm"),
    ({"v_final_min_mps": 34.0}, "v_final_min_mps"),
])
def test_bounds_invalid(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DPBounds.around(30.0, **kwargs)


def test_bounds_invalid_direct():
    with pytest.raises(ValueError, match="must be < v_max_mps"):
        DPBounds(33.0, 27.0, 28.5, 31.5, -250.0, 249.5, 30.0, 30.0)
    with pytest.raises(ValueError, match="must be > 0"):
        DPBounds(0.0, 33.0, 28.5, 31.5, -250.0, 249.5, 30.0, 30.0)
    with pytest.raises(ValueError, match="finite"):
        DPBounds(27.0, float("nan"), 28.5, 31.5, -250.0, 249.5, 30.0, 30.0)


def test_reference_outside_speed_bounds_and_bad_method(rp1_piece):
    with pytest.raises(ValueError, match="v_ref_mps = 40"):
        solve_dp(rp1_piece, 40.0, P, bounds=DPBounds.around(30.0))
    with pytest.raises(ValueError, match="method"):
        solve_dp(rp1_piece, 30.0, P, method="simplex")


@pytest.mark.parametrize("kwargs", [{"v_step_mps": 0.0}, {"tau_step_s": -1.0}, {"lambda_batch": 1},
                                    {"coast": 1}, {"memory_budget_mb": float("inf")}])
def test_grid_invalid(kwargs):
    with pytest.raises(ValueError):
        DPGrid(**kwargs)


@pytest.mark.parametrize("method", ["lagrange", "exact"])
def test_infeasible_torque_on_a_climb(method):
    road = Road("wall", 30.0, np.full(60, 0.05))
    bounds = DPBounds.around(30.0, torque_max_nm=60.0)
    with pytest.raises(DPInfeasibleError, match="no feasible speed profile"):
        solve_dp(road, 30.0, P, bounds=bounds, method=method, grid=DPGrid(v_step_mps=0.25))


@pytest.mark.parametrize("method", ["lagrange", "exact"])
def test_infeasible_average_speed_target(method):
    # The target equals the top speed, but the trip starts 3 m/s slower.
    road = Road("level", 30.0, np.zeros(20))
    bounds = DPBounds(27.0, 33.0, 27.0, 33.0, -250.0, 249.5, 30.0, 33.0)
    with pytest.raises(DPInfeasibleError, match="average"):
        solve_dp(road, 30.0, P, bounds=bounds, method=method, grid=DPGrid(v_step_mps=0.25))


def test_infeasible_lag_window_is_named():
    # With the 249.5 Nm of 6th gear the climb slows the vehicle (in 5th gear it would hold 30 m/s).
    road = Road("climb", 30.0, np.concatenate([np.zeros(10), np.full(60, 0.05), np.zeros(10)]))
    with pytest.raises(DPInfeasibleError, match="lag window"):
        solve_dp(road, 30.0, P, bounds=DPBounds.around(30.0, torque_max_nm=249.5), method="exact",
                 grid=DPGrid(v_step_mps=0.25, lag_window_s=0.05))


# ---------------------------------------------------------------------------------------------------
# Analytic tier: brute force on tiny roads
# ---------------------------------------------------------------------------------------------------

_TINY_GRADES = [np.array([0.0, 0.03, 0.04, -0.02, -0.04, 0.0]), np.array([-0.04, -0.03, 0.0, 0.02, 0.04, 0.01]),
                np.array([0.01, -0.035, 0.045, -0.01, 0.0, 0.03])]


@pytest.mark.parametrize("grade", _TINY_GRADES)
def test_exact_equals_brute_force(grade):
    """On a coarse speed grid the value is a step function of the lag (each jump: one more node of speed
    somewhere); a fine lag grid resolves the steps and the 2-D DP finds the enumerated optimum."""
    road = Road("tiny", 30.0, grade)
    bounds = DPBounds.around(20.0, speed_halfwidth_mps=1.0, avg_speed_halfwidth_mps=0.3)
    best, _, _ = _brute_force(road, bounds, 0.5)
    for tau_step, rel in ((0.02, 0.15), (0.001, 1e-9)):
        sol = solve_dp(road, 20.0, P, bounds=bounds, method="exact",
                       grid=DPGrid(v_step_mps=0.5, tau_step_s=tau_step, coast=False))
        # Always feasible, hence never below the optimum; equal to it once the lag grid is fine.
        assert best * (1 - 1e-12) <= sol.fuel_kg <= best * (1 + rel)
        _check_trajectory(sol, road)
    assert sol.fuel_kg == pytest.approx(best, rel=1e-9)


@pytest.mark.parametrize("grade", _TINY_GRADES)
def test_lagrangian_dp_equals_brute_force(grade):
    """For a fixed multiplier the 1-D DP minimizes fuel + lambda * time over all grid sequences."""
    road = Road("tiny", 30.0, grade)
    bounds = DPBounds.around(20.0, speed_halfwidth_mps=1.0)
    grid = DPGrid(v_step_mps=0.5, coast=False)
    _, fuel, t = _brute_force(road, bounds, 0.5)
    tr = dp._build_transitions(road, P, bounds, grid)
    lams = np.array([0.0, 3e-4, 1e-3, 3e-3])
    values, _ = dp._lagrange_values(tr, lams)
    for n, lam in enumerate(lams):
        assert values[0, n, tr.i0] == pytest.approx(np.min(fuel + lam * t), rel=1e-12)


@pytest.mark.parametrize("grade", _TINY_GRADES)
def test_lagrange_bracketed_by_duality(grade):
    """The dual value is a lower bound of the grid optimum; the solution meets the target."""
    road = Road("tiny", 30.0, grade)
    bounds = DPBounds.around(20.0, speed_halfwidth_mps=1.0)
    relaxed, _, _ = _brute_force(road, bounds, 0.5, per_step=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DPBoundsViolationWarning)
        sol = solve_dp(road, 20.0, P, bounds=bounds, grid=DPGrid(v_step_mps=0.5, coast=False))
    assert sol.dual_bound_kg <= relaxed * (1 + 1e-12)
    assert sol.fuel_kg >= relaxed * (1 - 1e-12)
    _check_trajectory(sol, road)


# ---------------------------------------------------------------------------------------------------
# Steady state and method agreement
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["lagrange", "exact"])
@pytest.mark.parametrize("v_ref", [27.0, 30.0])
def test_flat_road_holds_reference_speed(method, v_ref):
    road = Road("flat", 30.0, np.zeros(150))
    grid = DPGrid(v_step_mps=0.1)
    # Ending at the set point: nothing to gain from the kinetic energy of the start.
    bounds = DPBounds.around(v_ref, v_final_min_mps=v_ref)
    sol = solve_dp(road, v_ref, P, bounds=bounds, method=method, grid=grid)
    assert np.max(np.abs(sol.v_mps - v_ref)) <= grid.v_step_mps + 1e-9
    assert sol.avg_speed_mps == pytest.approx(v_ref, abs=grid.v_step_mps)
    steady = stage_fuel_kg(v_ref, torque_for_step_nm(v_ref, v_ref, 0.0, P, 30.0), P, 30.0) * 150
    assert sol.fuel_kg == pytest.approx(float(steady), rel=1e-3)


def test_flat_road_pulse_and_glide_at_light_load():
    """At 22 m/s the cruise torque (77 Nm) is far below the map's best fuel per work (about 120 Nm). With the
    ideal free coast, alternating a short pulse with a coast beats steady cruise (a property of that model);
    with the honest physics a coast pays the engine's drag or the idle fuel, and steady cruise is optimal."""
    road = Road("flat", 30.0, np.zeros(150))
    bounds = DPBounds.around(22.0, v_final_min_mps=22.0)
    steady = float(stage_fuel_kg(22.0, torque_for_step_nm(22.0, 22.0, 0.0, P, 30.0), P, 30.0)) * 150
    ideal = solve_dp(road, 22.0, IDEAL, bounds=bounds)
    assert ideal.fuel_kg < steady * (1 - 5e-3)
    assert np.mean(ideal.torque_nm == 0.0) > 0.1 and np.all(ideal.modes[ideal.torque_nm <= 0] == DriveMode.CUT)
    assert np.max(np.abs(ideal.v_mps - 22.0)) < 0.5
    honest = solve_dp(road, 22.0, P, bounds=bounds)
    assert honest.fuel_kg <= steady * (1 + 1e-12) and honest.fuel_kg > ideal.fuel_kg * (1 + 5e-3)
    assert np.all(honest.modes == DriveMode.DRIVE)


def test_flat_road_free_end_spends_kinetic_energy():
    """With the paper's terminal bound (8f) only, the optimum cruises and coasts down at the end: with the ideal
    free coast at 0 Nm in CUT; with the honest physics the coast costs fuel, so the optimum slows mostly at a
    light torque, cruising a little faster on the way to make up the time. (A neutral glide of two stages before
    a last one in gear no longer pays once the DP prices the re-engagement.)"""
    road = Road("flat", 30.0, np.zeros(150))
    for params, cruise_mps, mode, n_coast in ((IDEAL, 30.0, DriveMode.CUT, 5), (P, 30.25, DriveMode.NEUTRAL, 0)):
        sol = solve_dp(road, 30.0, params)
        cruise = sol.v_mps[10:100]
        assert np.ptp(cruise) <= 0.1 + 1e-9 and abs(cruise.mean() - cruise_mps) <= 0.1 + 1e-9
        assert sol.v_mps[-1] < 29.0
        coast = sol.modes[-30:] == mode
        assert np.sum(coast & (sol.torque_nm[-30:] == 0.0)) >= n_coast  # coasting towards the speed floor


def test_exact_and_lagrange_agree_on_rp1_piece(rp1_piece):
    lag = solve_dp(rp1_piece, 30.0, P, method="lagrange")
    ex = solve_dp(rp1_piece, 30.0, P, method="exact")
    assert lag.n_v_avg_violations == 0
    assert ex.fuel_kg == pytest.approx(lag.fuel_kg, rel=1e-3)
    # The exact method re-optimizes with interpolated values: no better than the Lagrange grid optimum
    # by more than its interpolation error, and both multipliers agree.
    assert ex.lambda_ == pytest.approx(lag.lambda_, rel=0.05)
    for sol in (lag, ex):
        _check_trajectory(sol, rp1_piece)
        assert sol.active.terminal_target


@pytest.mark.slow
def test_exact_and_lagrange_agree_on_rp1():
    road = synthetic_road("rp1")
    lag = solve_dp(road, 30.0, P, method="lagrange")
    ex = solve_dp(road, 30.0, P, method="exact")
    assert ex.fuel_kg == pytest.approx(lag.fuel_kg, rel=1e-3)


def test_coasting_moves_save_fuel(rp1_piece):
    """Without the T = 0 move a coast must round to a node (braking or fuel at T = 0+)."""
    with_coast = solve_dp(rp1_piece, 30.0, P, grid=DPGrid(coast=True))
    without = solve_dp(rp1_piece, 30.0, P, grid=DPGrid(coast=False))
    assert with_coast.fuel_kg < without.fuel_kg
    assert np.any(with_coast.torque_nm == 0.0)


def test_grid_refinement_converges(rp1_piece):
    fuels = [solve_dp(rp1_piece, 30.0, P, grid=DPGrid(v_step_mps=dv)).fuel_kg for dv in (0.4, 0.2, 0.1, 0.05)]
    steps = np.abs(np.diff(fuels))
    assert np.all(np.diff(steps) < 0), fuels
    lags = [solve_dp(rp1_piece, 30.0, P, method="exact", grid=DPGrid(v_step_mps=0.2, tau_step_s=h)).fuel_kg
            for h in (0.4, 0.2, 0.1)]
    assert abs(lags[2] - lags[1]) < abs(lags[1] - lags[0]), lags


def test_checkpointed_exact_equals_stored(rp1_piece):
    road = rp1_piece.segment(0.0, 3000.0)
    grid = DPGrid(v_step_mps=0.2)
    full = solve_dp(road, 30.0, P, method="exact", grid=grid)
    # About 2 MB of value functions in all, 0.7 MB with checkpoints every 10 stages.
    ckpt = solve_dp(road, 30.0, P, method="exact", grid=DPGrid(v_step_mps=0.2, memory_budget_mb=1.0))
    assert full.storage == "all" and ckpt.storage == "checkpoint" and ckpt.n_dp_passes == 2
    np.testing.assert_array_equal(full.v_mps, ckpt.v_mps)


# ---------------------------------------------------------------------------------------------------
# Invariants: every bound holds (property test)
# ---------------------------------------------------------------------------------------------------

@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
# Fixed cases of each refusal: an average target "auto" leaves hard (Lagrange), the exact method's lag bounds,
# and a climb the cap cannot make (measured on random draws of these ranges: 10, 27 and 1 in 300).
@example(seed=4068, n=11, v_ref=29.92, dv=2.76, dv_avg=1.48, t_max=120.0, method="lagrange", end_at_ref=False)
@example(seed=8624, n=32, v_ref=32.0, dv=3.0, dv_avg=0.5, t_max=187.0, method="lagrange", end_at_ref=False)
@example(seed=3416, n=18, v_ref=26.0, dv=1.0, dv_avg=0.25, t_max=120.0, method="lagrange", end_at_ref=False)
@example(seed=6758, n=11, v_ref=29.73, dv=1.09, dv_avg=0.72, t_max=120.0, method="exact", end_at_ref=True)
@example(seed=1407, n=34, v_ref=15.52, dv=2.69, dv_avg=0.40, t_max=120.0, method="exact", end_at_ref=True)
@given(seed=st.integers(0, 10_000), n=st.integers(5, 40), v_ref=st.floats(15.0, 32.0),
       dv=st.floats(1.0, 3.0), dv_avg=st.floats(0.2, 2.0), t_max=st.floats(120.0, 249.5),
       method=st.sampled_from(["lagrange", "exact"]), end_at_ref=st.booleans())
def test_bounds_hold_on_random_roads(seed, n, v_ref, dv, dv_avg, t_max, method, end_at_ref):
    rng = np.random.default_rng(seed)
    road = Road("random", 30.0, np.clip(np.cumsum(rng.normal(0.0, 0.01, n)), -0.05, 0.05))
    bounds = DPBounds.around(v_ref, speed_halfwidth_mps=dv, avg_speed_halfwidth_mps=dv_avg, torque_max_nm=t_max,
                             v_final_min_mps=v_ref if end_at_ref else None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DPBoundsViolationWarning)
        warnings.simplefilter("ignore", DPFallbackWarning)
        warnings.simplefilter("ignore", DPSpeedBandWarning)
        try:
            hard = solve_dp(road, v_ref, P, bounds=bounds, method=method,
                            grid=DPGrid(v_step_mps=0.25, soft_speed_band="off"))
        except DPInfeasibleError:
            hard = None
        try:
            auto = solve_dp(road, v_ref, P, bounds=bounds, method=method, grid=DPGrid(v_step_mps=0.25))
        except DPInfeasibleError as exc:
            # The soft band refuses only what the module documents as infeasible (the lag bounds of the exact
            # method stay hard, and a climb the torque bound cannot make at all), or, with the Lagrange method,
            # an average-speed target that "auto" leaves hard while the band itself has a path: the soft
            # problem solves that one and reports the shortfall.
            assert hard is None
            msg = str(exc)
            if "cannot be climbed" in msg:
                return
            if method == "exact":
                assert "per-step average-speed bounds cannot all be met" in msg, msg
                return
            # the target from below (a climb) or the maximum from above (a descent the car rolls down too fast)
            assert ("terminal average speed target cannot be met" in msg
                    or "terminal average speed maximum cannot be met" in msg), msg
            soft = solve_dp(road, v_ref, P, bounds=bounds, method=method,
                            grid=DPGrid(v_step_mps=0.25, soft_speed_band="always"))
            # the soft problem reports what it gave up: the average-speed shortfall or the band (a descent that
            # runs too fast keeps its average by leaving the band)
            assert soft.soft_band and (soft.avg_speed_shortfall_mps > 0.0 or soft.speed_violation_max_mps > 0.0)
            _check_soft_report(soft, road)
            return
    if hard is not None:
        # A feasible hard band is solved exactly as with the band hard.
        _check_trajectory(hard, road)
        assert hard.n_fallback_steps == 0
        assert (hard.method == method) == (hard.fallback == "")
        assert not auto.soft_band and hard.speed_violation_max_mps == 0.0 and hard.speed_penalty_kg == 0.0
        np.testing.assert_array_equal(auto.v_mps, hard.v_mps)
        assert auto.fuel_kg == hard.fuel_kg
    else:
        assert auto.soft_band
        _check_soft_report(auto, road)


@pytest.mark.xfail(strict=True, raises=DPInfeasibleError,
                   reason="'auto' softens only a band without a path: an average target the band cannot reach "
                          "still raises, where 'always' solves it and reports the shortfall")
def test_auto_softens_an_unreachable_average_target():
    """A climb at a 120 Nm cap keeps the band but not the average (29.69 m/s at most against 29.92): the soft
    problem misses it by 0.277 m/s; "auto" should give that solution, as the README says a road is never refused."""
    rng = np.random.default_rng(4068)
    road = Road("random", 30.0, np.clip(np.cumsum(rng.normal(0.0, 0.01, 11)), -0.05, 0.05))
    bounds = DPBounds.around(29.92, speed_halfwidth_mps=2.76, avg_speed_halfwidth_mps=1.48, torque_max_nm=120.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DPSpeedBandWarning)
        warnings.simplefilter("ignore", DPBoundsViolationWarning)
        soft = solve_dp(road, 29.92, P, bounds=bounds, grid=DPGrid(v_step_mps=0.25, soft_speed_band="always"))
        assert soft.avg_speed_shortfall_mps == pytest.approx(0.277, abs=0.01)
        auto = solve_dp(road, 29.92, P, bounds=bounds, grid=DPGrid(v_step_mps=0.25))
    assert auto.soft_band and auto.avg_speed_shortfall_mps == pytest.approx(soft.avg_speed_shortfall_mps)


def test_lagrange_falls_back_to_exact_on_a_degenerate_descent():
    """Downhill all the way every profile is fuel-free with the ideal coast, T(lambda) jumps over the narrow
    terminal band."""
    road = Road("descent", 30.0, np.array([-0.014, -0.028, -0.041, -0.034, -0.016]))
    bounds = DPBounds.around(15.0, speed_halfwidth_mps=1.0, avg_speed_halfwidth_mps=0.25, torque_max_nm=120.0)
    with pytest.warns(DPFallbackWarning, match="fell back"):
        sol = solve_dp(road, 15.0, IDEAL, bounds=bounds, grid=DPGrid(v_step_mps=0.25))
    assert sol.method == "exact" and "terminal average speed" in sol.fallback
    # With the honest physics no profile is fuel-free (neutral idles, the cut engine drags): no jump.
    honest = solve_dp(road, 15.0, P, bounds=bounds, grid=DPGrid(v_step_mps=0.25))
    assert honest.method == "lagrange" and not honest.fallback
    _check_trajectory(honest, road)


def test_lagrange_warns_when_per_step_average_bounds_are_violated():
    # A climb right after a short level start drags the early average speed below Vref - 0.2.
    road = Road("early climb", 30.0,
                np.concatenate([np.zeros(10), np.full(40, 0.03), np.full(40, -0.03), np.zeros(40)]))
    bounds = DPBounds.around(30.0, avg_speed_halfwidth_mps=0.2)
    grid = DPGrid(v_step_mps=0.2)
    with pytest.warns(DPBoundsViolationWarning, match="violate") as rec:
        lag = solve_dp(road, 30.0, P, bounds=bounds, grid=grid)
    # The remedy names the argument of the API.
    assert "method='exact'" in str(rec[0].message)
    assert lag.n_v_avg_violations > 0 and lag.active.v_avg_min > 0
    ex = solve_dp(road, 30.0, P, bounds=bounds, method="exact", grid=grid)
    _check_trajectory(ex, road)
    assert ex.active.v_avg_min + ex.active.v_avg_max > 0
    # The per-step bounds cost fuel: the exact optimum is above the relaxed (Lagrange) one.
    assert ex.fuel_kg > lag.fuel_kg


# ---------------------------------------------------------------------------------------------------
# Frontier
# ---------------------------------------------------------------------------------------------------

def test_frontier_fuel_increases_with_speed(rp1_piece):
    targets = [29.0, 29.5, 30.0, 30.5, 31.0]
    with warnings.catch_warnings():
        # At 31 m/s the early average speed overshoots 31.5 m/s (not enforced by the Lagrange method).
        warnings.simplefilter("ignore", DPBoundsViolationWarning)
        fr = dp_frontier(rp1_piece, 30.0, targets, P)
    assert np.all(np.diff(fr.fuel_kg) > 0)
    assert np.all(fr.avg_speed_mps >= fr.target_avg_speed_mps - 1e-9)
    np.testing.assert_allclose(fr.fuel_at(fr.target_avg_speed_mps), fr.fuel_kg)
    mid = fr.fuel_at(29.75)
    assert fr.fuel_kg[1] < mid < fr.fuel_kg[2]
    assert fr.gap_pct(30.0, fr.fuel_kg[2] * 1.01) == pytest.approx(1.0, rel=1e-9)
    assert np.isnan(fr.fuel_at(32.0))
    assert [s.bounds.v_avg_target_mps for s in fr.solutions] == targets


def test_frontier_rejects_target_outside_bounds(rp1_piece):
    with pytest.raises(ValueError, match="above v_avg_max_mps"):
        dp_frontier(rp1_piece, 30.0, [30.0, 32.0], P)


def test_solution_properties(rp1_piece):
    sol = solve_dp(rp1_piece, 30.0, P)
    assert sol.distance_m == pytest.approx(6000.0)
    assert sol.total_time_s == pytest.approx(6000.0 / sol.avg_speed_mps)
    assert sol.n_stages == 200 and sol.position_m.size == 201
    assert 0.0 <= sol.dual_gap_pct < 0.5
    assert 3.0 < sol.l_per_100km < 10.0
    assert sol.road_name == rp1_piece.name and sol.method == "lagrange" and sol.runtime_s > 0
    assert "terminal_target" in sol.active.names()


# ---------------------------------------------------------------------------------------------------
# The powertrain: torque bound T6_max(V) and the fuel of the gear engaged
# ---------------------------------------------------------------------------------------------------

def test_torque_bound_is_the_powertrains():
    """+8 % for 1.5 km at 25 m/s needs 340 Nm: beyond 6th gear's 249.5 Nm, within 4th gear's force."""
    road = Road("climb", 30.0, np.concatenate([np.zeros(10), np.full(50, 0.08), np.zeros(20)]))
    sol = solve_dp(road, 25.0, P)
    _check_trajectory(sol, road)
    assert not sol.soft_band and sol.torque_nm.max() > 300.0
    climb = slice(15, 60)
    assert np.all(sol.gear[climb][sol.torque_nm[climb] > 250.0] <= 5)
    # The bound is speed dependent: never above T6_max at the stage's start speed.
    assert np.all(sol.torque_nm <= max_tractive_torque_6th_nm(sol.v_mps[:-1], P) + 1e-9)
    # An explicit bound caps it: with 6th gear's 249.5 Nm the speed band cannot be held.
    with pytest.warns(DPSpeedBandWarning):
        capped = solve_dp(road, 25.0, P, bounds=DPBounds.around(25.0, torque_max_nm=249.5))
    assert capped.soft_band and capped.torque_nm.max() <= 249.5 + 1e-9 and capped.speed_violation_max_mps > 0


def test_sixth_gear_model_is_the_papers(rp1_piece):
    sol = solve_dp(rp1_piece, 30.0, P, grid=DPGrid(gear_model="sixth"))
    assert np.all(sol.gear == 6)
    _check_stage_fuel(sol, rp1_piece)
    road = Road("climb", 30.0, np.concatenate([np.zeros(10), np.full(50, 0.045), np.zeros(20)]))
    six = solve_dp(road, 30.0, P, grid=DPGrid(gear_model="sixth"))
    assert six.torque_nm.max() <= 249.5 + 1e-9  # the engine's peak, the paper's bound


def test_default_model_changes_nothing_where_the_plant_holds_sixth(rp1_piece):
    """No stage of the first 6 km of rp1 needs a kickdown: the optimum is the 6th-gear model's, bit for bit."""
    six = solve_dp(rp1_piece, 30.0, P, grid=DPGrid(gear_model="sixth"))
    sol = solve_dp(rp1_piece, 30.0, P)
    np.testing.assert_array_equal(sol.v_mps, six.v_mps)
    np.testing.assert_array_equal(sol.stage_fuel_kg, six.stage_fuel_kg)
    assert sol.fuel_kg == six.fuel_kg and np.all(sol.gear == 6)


@pytest.mark.parametrize("gear_model", ["climb", "schedule", "sixth"])
def test_transition_costs_are_the_stage_fuel(gear_model):
    """The node-wise precomputed costs equal the per-stage fuel model at every feasible transition, bit for bit."""
    x = np.arange(80) * 30.0
    road = Road("hills", 30.0, 0.06 * np.sin(2 * np.pi * x / 1500.0) + 0.01 * np.sin(2 * np.pi * x / 210.0))
    bounds = DPBounds.around(22.0)
    tr = dp._build_transitions(road, P, bounds, DPGrid(v_step_mps=0.2, gear_model=gear_model, chunk_stages=16))
    k, i, b = np.nonzero(np.isfinite(tr.cost))
    vi = tr.v[i]
    vj = tr.v[i + tr.d_lo[k] + b]
    torque = torque_for_step_nm(vi, vj, road.grade[k], P, road.ds_m)
    np.testing.assert_array_equal(tr.cost[k, i, b], dp._stage_fuel(vi, torque, road.grade[k], P, road.ds_m, gear_model))
    gear = tr.gears(vi, torque, road.grade[k])
    if gear_model == "sixth":
        assert np.all(gear == 6)
    else:
        assert gear.min() < 6 and np.any(torque > 249.5)


def test_climb_model_bills_the_gear_that_holds_the_grade():
    """On a +4 % climb at 30 m/s the plant holds 5th (245 Nm > 6th gear's 235 Nm): a stage that needs more than
    6th gear carries is billed in 5th, whatever force it asks for; off the climb it is billed in 6th."""
    v = np.array([30.0, 30.0, 30.0, 30.0])
    torque = np.array([200.0, 240.0, 300.0, 480.0])
    climb = dp._stage_fuel(v, torque, 0.04, P, 30.0, "climb")
    np.testing.assert_array_equal(climb[0], stage_fuel_kg(30.0, 200.0, P, 30.0))
    np.testing.assert_allclose(climb[1:], 30.0 * engine_fuel_rate_in_gear_kg_h(30.0, torque[1:], 5, P) / (3600 * 30.0),
                               rtol=1e-15)
    flat = dp._stage_fuel(v, torque, 0.0, P, 30.0, "climb")
    np.testing.assert_array_equal(flat, stage_fuel_kg(v, torque, P, 30.0))
    # The request's own gear (the "schedule" model) would bill 480 Nm in 4th, 10 % less than 5th extrapolated.
    sched = dp._stage_fuel(v, torque, 0.04, P, 30.0, "schedule")
    assert sched[3] == pytest.approx(0.90 * climb[3], rel=0.01)


def test_schedule_model_pulses_in_low_gears(rp1_piece):
    """Why "climb" is the default: with the ideal free coast, billing each request in its own gear makes one-stage
    full-load pulses in 4th gear (about 470 Nm, a stage of about 1 s) between coasts the cheapest cruise, which
    the plant, with 2 s minimum time in gear and 0.4 s shifts, cannot follow. The honest coast, which pays the
    engine's drag or the idle fuel, leaves far fewer such pulses."""
    sched = solve_dp(rp1_piece, 30.0, IDEAL, grid=DPGrid(gear_model="schedule"))
    climb = solve_dp(rp1_piece, 30.0, IDEAL)
    honest = solve_dp(rp1_piece, 30.0, P, grid=DPGrid(gear_model="schedule"))
    assert 0 < np.sum(honest.gear < 6) < 0.5 * np.sum(sched.gear < 6)
    low = sched.gear < 6
    assert low.sum() > 20 and np.all(sched.torque_nm[low] > 400.0)
    assert np.mean(np.diff(np.flatnonzero(low)) > 1) > 0.9  # single stages
    assert sched.fuel_kg < 0.99 * climb.fuel_kg
    assert np.all(climb.gear == 6)
