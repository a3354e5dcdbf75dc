"""Inverse optimization of the eco MPC's price of time: exact recovery, noise, degenerate windows, the DP, the API."""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings

import numpy as np
import pytest

from ecocruise.control import EcoFormulation, EcoMPC, EcoSettings, nominal_lambda_kg_s
from ecocruise.model import FORD_ESCAPE_2015, IDEAL_COAST, Road, synthetic_road
from ecocruise.tuning import (
    EcoInverseConfig,
    InverseConfig,
    InverseLambdaResult,
    InverseStatus,
    PretunedGamma,
    PretunedLambda,
    eco_kkt_structure,
    fit_eco_window,
    inverse_lambda,
    pretuned_lambda,
    pretuned_weight,
)

N = 60
RP1 = synthetic_road("rp1")


#: The paper's vehicle under the ideal coast model, whose hull (the secant through the origin) the named cases below
#: were found on.
P_IDEAL = dataclasses.replace(FORD_ESCAPE_2015, coast_model=IDEAL_COAST)


@functools.cache
def eco_mpc(hull_speed: str = "current", climb_torque: bool = False, coast: str = "honest") -> EcoMPC:
    # The named cases were found with the torque bound at 6th gear's 249.5 Nm, where rp1's scaled climbs reach it;
    # the climbing bound (the default) has its own case below.
    params = P_IDEAL if coast == "ideal" else FORD_ESCAPE_2015
    # The named cases' hull: the published one, three tangents above the secant.
    tangents = {"n_tangents": 3} if coast == "ideal" else {}
    return EcoMPC(params, v_ref_mps=30.0, settings=EcoSettings(hull_speed=hull_speed, climb_torque=climb_torque,
                                                               **tangents))


def solve(k: int, v1: float, gain: float, rel: float, hull_speed: str = "current", coast: str = "honest"):  # noqa: ANN201
    """The eco QP's optimum (no coast rule: the QP itself) on rp1's preview at k, lambda = rel * lambda0."""
    mpc = eco_mpc(hull_speed, coast=coast)
    grade = RP1.preview(k, N).grade * gain
    lam = rel * mpc.steady.lambda0_kg_s
    # "plan": per-stage hull speeds (the previous plan's in the controller), here a ramp over the band
    hull_speeds = None if hull_speed == "current" else np.linspace(v1, 30.0 + (30.0 - v1), N)
    return mpc.solve(v1, grade, lam, hull_speeds_mps=hull_speeds), grade, lam


# (k, V(1), grade gain, lambda / lambda0): cases the random search below found identifiable, chosen to cover
# every kind of active row and bound.
CASES = {
    "coasts_and_tangents": (141, 29.7, 0.8, 0.87),
    "secant_interior": (316, 27.7, 1.7, 0.84),
    "torque_bound": (125, 28.7, 1.9, 1.94),
    "band_edge_and_coasts": (436, 29.7, 2.7, 0.77),
    "band_violated_torque_bound": (1125, 32.0, 2.2, 0.9),
    "many_coasts": (22, 27.7, 1.3, 1.05),
}


@pytest.mark.parametrize("speeds", ["trajectory", "model"])
@pytest.mark.parametrize("case", list(CASES))
def test_recovers_known_lambda_exactly(case: str, speeds: str) -> None:
    sol, grade, lam = solve(*CASES[case], coast="ideal")
    fit = fit_eco_window(eco_kkt_structure(eco_mpc(coast="ideal")), sol.v_mps, sol.torque_nm, grade,
                         EcoInverseConfig(speeds=speeds))
    assert fit.status == InverseStatus.OK and not fit.pinned_by_bounds
    assert fit.lambda_kg_s == pytest.approx(lam, rel=1e-6)
    assert fit.mu_s_per_g == pytest.approx(1.0 / (1000.0 * lam), rel=1e-6)
    assert fit.relative_residual < 1e-8


def test_cases_cover_every_active_row_and_bound() -> None:
    kkt = eco_kkt_structure(eco_mpc(coast="ideal"))
    t_star = eco_mpc(coast="ideal").condensed.hull.tangent_torques_nm[0]

    def fit(case: str):  # noqa: ANN202
        sol, grade, _ = solve(*CASES[case], coast="ideal")
        return sol, fit_eco_window(kkt, sol.v_mps, sol.torque_nm, grade)

    sol, f = fit("coasts_and_tangents")
    assert np.sum(np.abs(sol.torque_nm) < 1e-6) >= 3 and np.sum(sol.torque_nm > t_star + 1.0) >= 20
    sol, f = fit("many_coasts")
    assert np.sum(np.abs(sol.torque_nm) < 1e-6) >= 30 and f.n_coast >= 30
    sol, f = fit("secant_interior")
    t = sol.torque_nm[1:]   # after a first coast, only the secant row is active
    assert np.all((t > 1.0) & (t < t_star))
    assert fit("torque_bound")[1].n_active_torque >= 30
    assert fit("band_edge_and_coasts")[1].n_active_speed >= 10
    sol, f = fit("band_violated_torque_bound")
    assert sol.slack_max_mps > 1.0 and f.n_active_torque > 0                # known multipliers w + q s


def test_recovery_on_random_windows_and_plan_hull_speeds() -> None:
    """Random windows: every identifiable one recovers lambda to 1e-6; the others are flagged DEGENERATE."""
    rng = np.random.default_rng(7)
    n_ok = n_pinned = 0
    for i in range(60):
        hull_speed = "plan" if i % 3 == 0 else "current"
        k = int(rng.integers(0, RP1.n_segments - N))
        sol, grade, lam = solve(k, float(rng.uniform(26.5, 33.5)), float(rng.uniform(0.5, 3.0)),
                                float(np.exp(rng.uniform(-0.7, 0.7))), hull_speed)
        fit = fit_eco_window(eco_kkt_structure(eco_mpc(hull_speed)), sol.v_mps, sol.torque_nm, grade,
                             hull_speeds_mps=sol.hull_speeds_mps)
        if fit.status == InverseStatus.OK:
            n_ok += 1
            # exact, unless only the multipliers' bounds pin mu: then within the bracket of 1 %
            assert fit.lambda_kg_s == pytest.approx(lam, rel=1e-2 if fit.pinned_by_bounds else 1e-6)
            n_pinned += fit.pinned_by_bounds
        else:
            # the QP sits at kinks of the hull, bounds and band edges: mu is only bounded, not fixed
            assert fit.status == InverseStatus.DEGENERATE
            assert fit.n_kinks + fit.n_active_torque + fit.n_active_speed >= 20
    assert n_ok - n_pinned >= 15


def test_small_noise_gives_a_small_error() -> None:
    """Noise of 1e-3 m/s on the speeds and 0.1 Nm on the fuelled torques (below the kink tolerance): median
    relative error of lambda 5e-6 measured, asserted below 1e-4; every one below 1e-3."""
    kkt = eco_kkt_structure(eco_mpc())
    rng = np.random.default_rng(0)
    errors = []
    for case in ("coasts_and_tangents", "secant_interior", "many_coasts"):
        sol, grade, lam = solve(*CASES[case])
        fuelled = np.abs(sol.torque_nm) > 1e-6
        for _ in range(20):
            fit = fit_eco_window(kkt, sol.v_mps + rng.normal(0.0, 1e-3, N + 1),
                                 sol.torque_nm + np.where(fuelled, rng.normal(0.0, 0.1, N), 0.0), grade)
            assert fit.status == InverseStatus.OK
            errors.append(abs(fit.lambda_kg_s / lam - 1.0))
    assert np.median(errors) < 1e-4
    assert np.max(errors) < 1e-3


def test_all_coasting_window_is_degenerate_and_takes_its_neighbours_value() -> None:
    v = np.linspace(30.0, 31.0, N + 1)
    grade = np.full(N, -0.02)
    # A window that rolls free all along leaves mu unidentified: with the ideal model at the origin's kink, where
    # the zero line is one side; with the honest one at the neutral point's kink between two sloped lines, which
    # leaves mu in every row but only bracketed by the multipliers' bounds.
    fit = fit_eco_window(eco_kkt_structure(eco_mpc(coast="ideal")), v, np.zeros(N), grade)
    assert fit.status == InverseStatus.DEGENERATE
    assert math.isnan(fit.lambda_kg_s) and math.isnan(fit.mu_s_per_g)
    fit = fit_eco_window(eco_kkt_structure(eco_mpc()), v, np.zeros(N), grade)
    assert fit.n_kinks == N and (fit.status == InverseStatus.DEGENERATE or fit.pinned_by_bounds)
    kkt = eco_kkt_structure(eco_mpc(coast="ideal"))
    # Along a trajectory: an identifiable stretch, a long coast, an identifiable stretch.
    sol, g1, lam = solve(*CASES["secant_interior"], coast="ideal")
    p = 3 * N
    v_traj = np.concatenate([sol.v_mps[:-1], np.full(N, sol.v_mps[-1]), np.full(N + 1, sol.v_mps[-1])])
    t_traj = np.concatenate([sol.torque_nm, np.zeros(N), np.full(N, sol.torque_nm.mean())])
    res = inverse_lambda(kkt, v_traj, t_traj, np.concatenate([g1, np.zeros(2 * N)]))
    assert res.lambda_kg_s.shape == (p,) and np.all(np.isfinite(res.lambda_kg_s) & (res.lambda_kg_s > 0))
    assert res.status[0] == InverseStatus.OK and res.lambda_kg_s[0] == pytest.approx(lam, rel=1e-6)
    bad = (res.status == InverseStatus.DEGENERATE) | (res.status == InverseStatus.CLIPPED_NEGATIVE)
    assert bad.any()
    assert np.all(res.status[res.n_windows:] == InverseStatus.END_OF_ROAD)
    assert np.all(res.lambda_kg_s[res.n_windows:] == res.lambda_kg_s[res.n_windows - 1])


def test_negative_fit_is_clipped_with_its_reason() -> None:
    # Braking at 30 m/s on the flat: more torque would save time, burn nothing now and carry kinetic energy
    # to the end of the horizon, which only a negative price of fuel can refuse.
    kkt = eco_kkt_structure(eco_mpc())
    v = np.full(N + 1, 30.0)
    t = np.full(N, -50.0)
    fit = fit_eco_window(kkt, v, t, np.zeros(N))
    assert fit.status == InverseStatus.CLIPPED_NEGATIVE
    assert fit.mu_s_per_g == 0.0 and fit.lambda_kg_s == math.inf and fit.mu_unconstrained < 0


def test_trajectory_matches_window_fits() -> None:
    dp_v, dp_t, grade = _dp_rp1_12km()
    kkt = eco_kkt_structure(eco_mpc())
    res = inverse_lambda(kkt, dp_v, dp_t, grade, road_name="rp1")
    for k in (0, 37, 150, res.n_windows - 1):
        fit = fit_eco_window(kkt, dp_v[k:k + N + 1], dp_t[k:k + N], grade[k:k + N])
        assert res.status[k] == fit.status
        if fit.status == InverseStatus.OK:
            assert res.lambda_kg_s[k] == pytest.approx(fit.lambda_kg_s, rel=1e-9)
    assert res.weight is res.lambda_kg_s and res.weight_name == "lambda_kg_s"


@functools.cache
def _dp_rp1_12km() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    road = RP1.segment(0.0, 12000.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pre = pretuned_lambda(road, 30.0, FORD_ESCAPE_2015)
    return pre.dp.v_mps, pre.dp.torque_nm, road.grade


def test_dp_of_rp1_gives_lambda_near_the_nominal() -> None:
    """rp1's first 12 km at 30 m/s (measured: median 2.04e-3 kg/s, p5 1.91e-3, p95 2.34e-3 against the nominal
    1.918e-3; no degenerate window)."""
    road = RP1.segment(0.0, 12000.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pre = pretuned_lambda(road, 30.0, FORD_ESCAPE_2015)
    s = pre.inverse.summary()
    nominal = nominal_lambda_kg_s(30.0, FORD_ESCAPE_2015)
    assert 0.9 * nominal < s["lambda_median_kg_s"] < 1.2 * nominal
    assert 0.8 * nominal < s["lambda_p05_kg_s"] and s["lambda_p95_kg_s"] < 1.5 * nominal
    assert s["degenerate_fraction"] < 0.05 and s["failed_fraction"] == 0.0
    assert np.all(np.isfinite(pre.inverse.lambda_kg_s) & (pre.inverse.lambda_kg_s > 0))


def test_pretuned_weight_dispatches_on_the_formulation() -> None:
    road = Road(name="roll", ds_m=30.0, grade=0.02 * np.sin(np.arange(200) * 2 * np.pi / 70))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        paper = pretuned_weight(road, 30.0, FORD_ESCAPE_2015)
        eco = pretuned_weight(road, 30.0, FORD_ESCAPE_2015, formulation="eco", dp=paper.dp)
        eco_obj = pretuned_weight(road, 30.0, FORD_ESCAPE_2015, formulation=EcoFormulation(), dp=paper.dp)
    assert isinstance(paper, PretunedGamma) and paper.inverse.weight is paper.inverse.gamma
    assert paper.inverse.weight_name == "gamma"
    assert isinstance(eco, PretunedLambda) and isinstance(eco.inverse, InverseLambdaResult)
    np.testing.assert_array_equal(eco.inverse.weight, eco_obj.inverse.weight)
    assert eco.inverse.weight.shape == (road.n_segments,)
    with pytest.raises(ValueError, match="EcoInverseConfig"):
        pretuned_weight(road, 30.0, FORD_ESCAPE_2015, formulation="eco", dp=paper.dp, inverse_config=InverseConfig())
    with pytest.raises(ValueError, match="unknown MPC formulation"):
        pretuned_weight(road, 30.0, FORD_ESCAPE_2015, formulation="nope", dp=paper.dp)


def test_input_checks() -> None:
    kkt = eco_kkt_structure(eco_mpc())
    with pytest.raises(ValueError, match="speeds"):
        EcoInverseConfig(speeds="dp")
    with pytest.raises(ValueError, match="torque_active_tol_nm"):
        EcoInverseConfig(torque_active_tol_nm=-1.0)
    with pytest.raises(ValueError, match="window needs"):
        fit_eco_window(kkt, np.full(N, 30.0), np.zeros(N), np.zeros(N))
    with pytest.raises(ValueError, match="non-finite"):
        fit_eco_window(kkt, np.full(N + 1, np.nan), np.zeros(N), np.zeros(N))
    with pytest.raises(ValueError, match="shorter than the horizon"):
        inverse_lambda(kkt, np.full(11, 30.0), np.zeros(10), np.zeros(10))
    with pytest.raises(ValueError, match="len"):
        inverse_lambda(kkt, np.full(100, 30.0), np.zeros(100), np.zeros(100))
    with pytest.raises(ValueError, match="EcoMPC"):
        eco_kkt_structure(object())


@pytest.mark.parametrize("speeds", ["trajectory", "model"])
def test_recovers_known_lambda_at_the_climbing_torque_bound(speeds: str) -> None:
    mpc = eco_mpc(climb_torque=True)
    assert mpc.torque_max_nm > 500.0  # the powertrain's force in a lower gear, not 6th gear's 249.5 Nm
    grade = RP1.preview(563, N).grade * 3.7
    lam = 1.79 * mpc.steady.lambda0_kg_s
    sol = mpc.solve(28.9, grade, lam)
    assert np.sum(sol.torque_nm >= mpc.torque_max_nm - 1e-6) >= 1
    fit = fit_eco_window(eco_kkt_structure(mpc), sol.v_mps, sol.torque_nm, grade, EcoInverseConfig(speeds=speeds))
    assert fit.status == InverseStatus.OK and not fit.pinned_by_bounds and fit.n_active_torque >= 1
    assert fit.lambda_kg_s == pytest.approx(lam, rel=1e-6)
    assert fit.relative_residual < 1e-8
