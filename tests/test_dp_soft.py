"""The DP's soft speed band: a climb the torque bounds cannot hold gives the least-violating optimum, not an error."""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from ecocruise.model import (
    FORD_ESCAPE_2015,
    Road,
    equilibrium_torque_nm,
    max_tractive_torque_6th_nm,
    step_speed,
    synthetic_road,
)
from ecocruise.optimal import (
    DPBounds,
    DPBoundsViolationWarning,
    DPGrid,
    DPInfeasibleError,
    DPSolution,
    DPSpeedBandWarning,
    solve_dp,
)

P = FORD_ESCAPE_2015
#: The shared roads live in the repository's sibling ``shared/`` (absent in a user's clone).
I70 = Path(__file__).resolve().parents[2] / "shared" / "roads" / "i70_golden_to_vail.csv"

#: The torque cap of the steep-climb cases [Nm]: it holds 17.1 m/s on +12 %, below the band's 22 m/s.
CAP_NM = 430.0


def _ramp(n_climb: int, grade: float = 0.12) -> Road:
    """600 m flat, ``n_climb`` stages of 30 m at ``grade``, 1.2 km flat."""
    return Road("ramp", 30.0, np.concatenate([np.zeros(20), np.full(n_climb, grade), np.zeros(40)]))


def _v_eq(torque_nm: float, grade: float) -> float:
    """Speed [m/s] that ``torque_nm`` holds on ``grade`` (eq. 1 with a = 0), by bisection."""
    lo, hi = 1.0, 60.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if float(equilibrium_torque_nm(mid, grade, P)) < torque_nm else (lo, mid)
    return 0.5 * (lo + hi)


def _check_report(sol: DPSolution, road: Road) -> None:
    """Dynamics and torque bounds hold; the reported violations are those of the trajectory."""
    b, g, v = sol.bounds, sol.grid, sol.v_mps
    cap = np.inf if b.torque_max_nm is None else b.torque_max_nm
    assert np.all(sol.torque_nm >= b.torque_min_nm - 1e-6)
    assert np.all(sol.torque_nm <= np.minimum(max_tractive_torque_6th_nm(v[:-1], P), cap) + 1e-6)
    np.testing.assert_allclose(step_speed(v[:-1], sol.torque_nm, road.grade, P, road.ds_m), v[1:], atol=1e-9)
    s = np.maximum(b.v_min_mps - v[1:], 0.0) + np.maximum(v[1:] - b.v_max_mps, 0.0)
    assert sol.speed_violation_max_mps == pytest.approx(s.max(), abs=1e-12)
    assert sol.speed_violation_position_m == pytest.approx(sol.position_m[1 + int(np.argmax(s))])
    assert sol.speed_violation_integral_m == pytest.approx(np.sum(s * road.ds_m / v[:-1]), rel=1e-9)
    lo, hi = b.final_speed_range_mps
    sf = max(lo - v[-1], v[-1] - hi, 0.0)
    assert sol.final_speed_violation_mps == pytest.approx(sf, abs=1e-12)
    pen = g.soft_linear_kg_per_mps * s + 0.5 * g.soft_quadratic_kg_per_mps2 * s * s
    pen[-1] = g.soft_linear_kg_per_mps * sf + 0.5 * g.soft_quadratic_kg_per_mps2 * sf * sf
    assert sol.speed_penalty_kg == pytest.approx(pen.sum(), rel=1e-9)
    assert sol.fuel_kg == pytest.approx(sol.stage_fuel_kg.sum(), rel=1e-12)


# ---------------------------------------------------------------------------------------------------
# A climb the torque bound cannot hold
# ---------------------------------------------------------------------------------------------------

def test_steep_climb_gives_the_least_violating_optimum():
    """3 km at +12 % with the torque capped at 430 Nm: no profile keeps 22 m/s (the cap holds 17.1 m/s)."""
    road = _ramp(100)
    # A terminal target the slow climb leaves reachable (21 m/s), so only the speed band is at stake.
    bounds = DPBounds.around(25.0, torque_max_nm=CAP_NM, avg_speed_halfwidth_mps=6.0, v_avg_target_mps=21.0)
    with pytest.raises(DPInfeasibleError, match="no feasible speed profile"):
        solve_dp(road, 25.0, P, bounds=bounds, grid=DPGrid(soft_speed_band="off"))
    with pytest.warns(DPSpeedBandWarning, match="cannot hold the speed band") as rec:
        sol = solve_dp(road, 25.0, P, bounds=bounds)
    assert "4.9" in str(rec[0].message)
    assert sol.soft_band
    _check_report(sol, road)
    assert sol.avg_speed_shortfall_mps == 0.0 and sol.avg_speed_mps >= 21.0 - 1e-9
    # The vehicle climbs at the torque cap and settles at the speed the cap holds, to the 0.1 m/s grid.
    v_eq = _v_eq(CAP_NM, 0.12)
    assert v_eq == pytest.approx(17.11, abs=0.01)
    assert sol.speed_violation_max_mps == pytest.approx(22.0 - v_eq, abs=0.1)
    assert 600.0 < sol.speed_violation_position_m <= 3600.0 + 600.0
    on_climb = slice(30, 115)
    assert np.all(sol.torque_nm[on_climb] >= CAP_NM - 30.0)  # the highest node the cap reaches, every stage
    # Least violating: a penalty far below the fuel it saves lets the optimum trade violation for fuel.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DPSpeedBandWarning)
        lax = solve_dp(road, 25.0, P, bounds=bounds, grid=DPGrid(soft_linear_kg_per_mps=1e-6,
                                                               soft_quadratic_kg_per_mps2=0.0))
    assert lax.speed_violation_integral_m > sol.speed_violation_integral_m + 10.0
    assert lax.fuel_kg < sol.fuel_kg


def test_unreachable_target_is_missed_at_the_multiplier_cap():
    """The same climb makes the 25 m/s terminal target unreachable: with the band soft, the target is too."""
    road = _ramp(100)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DPBoundsViolationWarning)
        with pytest.warns(DPSpeedBandWarning, match="outside the terminal average-speed bounds"):
            sol = solve_dp(road, 25.0, P, bounds=DPBounds.around(25.0, torque_max_nm=CAP_NM))
    assert sol.soft_band
    assert sol.lambda_ == pytest.approx(sol.grid.soft_lambda_max_kg_per_s)
    assert sol.avg_speed_shortfall_mps == pytest.approx(25.0 - sol.avg_speed_mps, abs=1e-9)
    assert sol.avg_speed_shortfall_mps > 1.0
    # Time is dear at the cap (0.05 kg/s): the flats after the climb run at the top of the band. Before it the
    # optimum goes 1 m/s above (the soft grid's margin): the kinetic energy it carries in spares more of the
    # violation below 22 m/s on the climb than the one point above 28 m/s costs.
    assert np.all(sol.v_mps[128:-3] == pytest.approx(28.0))
    above = np.flatnonzero(sol.v_mps > 28.0 + 1e-9)
    assert above.size and above.max() <= 25 and sol.v_mps.max() <= 29.0 + 1e-9


def test_steep_climb_without_a_cap_keeps_the_band():
    """Without the cap the powertrain's T6_max(V) (4th gear, 484 Nm at 22 m/s) holds the band on +12 %."""
    sol = solve_dp(_ramp(100), 25.0, P)
    assert not sol.soft_band and sol.speed_violation_max_mps == 0.0
    assert sol.v_mps.min() >= 22.0 - 1e-9
    assert sol.torque_nm.max() > 430.0 and set(np.unique(sol.gear)) <= {3, 4, 5, 6} and sol.gear.min() <= 4


def test_soft_band_with_the_exact_method():
    """1.5 km at +12 %: the exact method softens the speed band too (its lag bounds stay hard)."""
    road = _ramp(50)
    bounds = DPBounds.around(25.0, torque_max_nm=CAP_NM, avg_speed_halfwidth_mps=5.0, v_avg_target_mps=22.0)
    grid = DPGrid(v_step_mps=0.2, tau_step_s=0.2)
    with pytest.raises(DPInfeasibleError, match="no feasible speed profile"):
        solve_dp(road, 25.0, P, bounds=bounds, method="exact", grid=DPGrid(v_step_mps=0.2, tau_step_s=0.2,
                                                                        soft_speed_band="off"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DPSpeedBandWarning)
        ex = solve_dp(road, 25.0, P, bounds=bounds, method="exact", grid=grid)
        lag = solve_dp(road, 25.0, P, bounds=bounds, method="lagrange", grid=grid)
    for sol in (ex, lag):
        assert sol.soft_band and sol.speed_violation_max_mps > 1.0
        _check_report(sol, road)
    assert ex.n_v_avg_violations == 0 and ex.avg_speed_shortfall_mps == 0.0
    assert ex.speed_violation_max_mps == pytest.approx(lag.speed_violation_max_mps, abs=0.25)
    assert ex.fuel_kg + ex.speed_penalty_kg == pytest.approx(lag.fuel_kg + lag.speed_penalty_kg, rel=0.02)


def test_a_road_that_cannot_be_climbed_is_infeasible():
    """3 km at +12 % with 6th gear's 249.5 Nm: the vehicle stops; that is infeasible, not a violation."""
    bounds = DPBounds.around(25.0, torque_max_nm=249.5)
    for method in ("lagrange", "exact"):
        with pytest.raises(DPInfeasibleError, match="cannot be climbed"):
            solve_dp(_ramp(100), 25.0, P, bounds=bounds, method=method)


def test_contradictory_bounds_still_raise():
    with pytest.raises(ValueError, match="must be < v_max_mps"):
        DPBounds(30.0, 28.0, 28.5, 31.5, -250.0, None, 29.0, 29.0)
    with pytest.raises(ValueError, match="torque_min_nm"):
        DPBounds.around(30.0, torque_min_nm=300.0, torque_max_nm=200.0)
    # torque_min above the powertrain's bound: caught when the DP builds its transitions.
    with pytest.raises(ValueError, match="not below the upper torque bound"):
        solve_dp(_ramp(5), 25.0, P, bounds=DPBounds.around(25.0, torque_min_nm=700.0))


def test_soft_options_are_validated():
    for kwargs in ({"soft_speed_band": "maybe"}, {"gear_model": "fifth"}, {"soft_linear_kg_per_mps": 0.0},
                   {"soft_quadratic_kg_per_mps2": -1.0}, {"soft_margin_mps": -1.0},
                   {"soft_lambda_max_kg_per_s": float("nan")}):
        with pytest.raises(ValueError):
            DPGrid(**kwargs)
    # Penalties that could reach the DP's infeasibility marker are refused.
    with pytest.raises(ValueError, match="infeasibility marker"):
        solve_dp(_ramp(100), 25.0, P, bounds=DPBounds.around(25.0, torque_max_nm=CAP_NM),
                 grid=DPGrid(soft_speed_band="always", soft_linear_kg_per_mps=1e3))


# ---------------------------------------------------------------------------------------------------
# Exact penalty: nothing changes where the hard band is feasible
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["lagrange", "exact"])
def test_soft_band_is_exact_on_rp1(method):
    """On the first 12 km of rp1 (6 km for exact) the soft band from the start gives the hard optimum."""
    road = synthetic_road("rp1").segment(0.0, 12000.0 if method == "lagrange" else 6000.0)
    grid = DPGrid() if method == "lagrange" else DPGrid(v_step_mps=0.2, tau_step_s=0.1)
    hard = solve_dp(road, 30.0, P, method=method, grid=grid)
    soft = solve_dp(road, 30.0, P, method=method, grid=DPGrid(**{**grid.__dict__, "soft_speed_band": "always"}))
    assert not hard.soft_band and soft.soft_band
    assert soft.n_v_nodes == hard.n_v_nodes + 2 * round(1.0 / grid.v_step_mps)  # 1 m/s of margin on either side
    np.testing.assert_array_equal(soft.v_mps, hard.v_mps)
    assert soft.fuel_kg == hard.fuel_kg
    assert soft.speed_violation_max_mps == 0.0 and soft.speed_penalty_kg == 0.0


# ---------------------------------------------------------------------------------------------------
# The I-70 climb (Golden to Vail, 140 km, grades up to +-7 %)
# ---------------------------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.skipif(not I70.is_file(), reason="../shared/roads/i70_golden_to_vail.csv is absent (a user's clone)")
@pytest.mark.parametrize("v_ref", [20.0, 25.0])
def test_i70_completes(v_ref):
    """The whole I-70 solves at 20 and 25 m/s (it used to raise "no feasible speed profile").

    Measured (lagrange, default grid, two shared cores): with the default torque bound T6_max(V) the band
    holds (fuel 5.119 kg at 20 m/s, 6.060 kg at 25 m/s; 5-8 s); with the controllers' 249.5 Nm cap the soft
    band gives 0.70 m/s (20 m/s) and 4.30 m/s (25 m/s) of violation at most, the target met (9 s).
    """
    from ecocruise.model import load_road

    road = load_road(I70)
    t0 = time.perf_counter()
    sol = solve_dp(road, v_ref, P)
    assert time.perf_counter() - t0 < 120.0
    assert not sol.soft_band and sol.speed_violation_max_mps == 0.0
    assert sol.avg_speed_mps >= v_ref - 1e-9
    assert 4.5 < sol.l_per_100km < 6.5
    assert sol.gear.min() <= 5  # the climbs kick down
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DPSpeedBandWarning)
        warnings.simplefilter("ignore", DPBoundsViolationWarning)
        capped = solve_dp(road, v_ref, P, bounds=DPBounds.around(v_ref, torque_max_nm=249.5))
    assert capped.soft_band and capped.speed_violation_max_mps > 0.0
    assert capped.avg_speed_shortfall_mps == 0.0
    assert np.all(capped.torque_nm <= 249.5 + 1e-6)
    _check_report(capped, road)
