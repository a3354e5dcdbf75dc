"""Tests of the eco formulation (ecocruise.control): fuel hull, steady cruise, the QP, coast rule, speed holding."""

from __future__ import annotations

import dataclasses
import functools
import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import optimize

from ecocruise.control import (
    LMPC,
    PTMPC,
    CoastRule,
    CoastState,
    EcoATMPC,
    EcoFormulation,
    EcoLMPC,
    EcoMPC,
    EcoPTMPC,
    EcoSettings,
    FeedbackState,
    MPCConfig,
    PaperFormulation,
    SpeedFeedback,
    best_efficiency_torque_nm,
    checked_objective,
    eco_formulation,
    fuel_hull,
    make_formulation,
    nominal_lambda_kg_s,
    simulate,
    steady_cruise,
)
from ecocruise.model import (
    FORD_ESCAPE_2015,
    IDEAL_COAST,
    DriveMode,
    Road,
    equilibrium_torque_nm,
    linearize,
    marginal_fuel_kg_per_j,
    synthetic_road,
)

quadprog = pytest.importorskip("quadprog")

N = 60
P = FORD_ESCAPE_2015
#: The paper's vehicle under the ideal coast model (a free coast at 0 Nm): the published hull's secant through the
#: origin, which these tests write out independently. The honest hull is tested in test_coasting.py.
P_IDEAL = dataclasses.replace(P, coast_model=IDEAL_COAST)


@functools.cache
def shared_eco(v_ref_mps: float = 30.0) -> EcoMPC:
    return EcoMPC(P, v_ref_mps)


def map_fuel_g(torque_nm: np.ndarray, v_mps: np.ndarray, ds_m: float = 30.0) -> np.ndarray:
    """Segment fuel [g] of eq. 2 with the cut-off, written out here (not from ecocruise.control)."""
    t = np.asarray(torque_nm, dtype=float)
    v = np.asarray(v_mps, dtype=float)
    mdot = P.lambda0 + P.lambda1 * v + P.lambda2 * t + P.lambda3 * t * t + P.lambda4 * t * v + P.lambda5 * v * v
    return np.where(t > 0, 1000.0 * ds_m * np.maximum(mdot, 0.0) / (3600.0 * v), 0.0)


# ---------------------------------------------------------------------------------------------------
# The fuel hull
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("v_ref", [20.0, 25.0, 30.0, 32.0])
def test_ideal_hull_is_zero_below_zero_torque_below_the_map_and_convex(v_ref: float) -> None:
    hull = fuel_hull(P_IDEAL, v_ref)
    torque = np.linspace(-250.0, 249.5, 2001)
    for v in np.linspace(v_ref - 3.0, v_ref + 3.0, 7):
        model = hull.fuel_g(torque, np.full(torque.shape, v))
        exact = hull.exact_hull_g(torque, v)
        assert np.all(model[torque <= 0] == 0.0)
        # A lower bound of the exact hull, which is itself below the map (the map is above its hull).
        assert np.all(model <= exact + 1e-12)
        assert np.all(exact <= map_fuel_g(torque, v) + 1e-12)
        # Convex: second differences on the uniform grid are >= 0.
        assert np.diff(model, 2).min() >= -1e-12
        # Close to the exact hull on the torques a cruise uses: the slopes are fixed at the set point and only
        # the intercepts follow the speed, so the gap grows towards the band's edges (most at 20 m/s, where the
        # secant's slope per metre changes fastest with speed).
        sel = torque >= 50.0
        gap = np.max((exact - model)[sel] / exact[sel])
        assert gap < (0.02 if abs(v - v_ref) <= 1.0 else 0.045)


@pytest.mark.parametrize("v_ref", [20.0, 25.0, 30.0, 32.0])
def test_ideal_hull_lines_are_the_secant_through_the_origin_and_tangents(v_ref: float) -> None:
    hull = fuel_hull(P_IDEAL, v_ref)
    t_star = float(best_efficiency_torque_nm(v_ref, P))
    # T* is where fuel per unit torque is least (an independent minimization of mdot/T).
    res = optimize.minimize_scalar(lambda t: map_fuel_g(t, v_ref) / t, bounds=(10.0, 240.0), method="bounded",
                                   options={"xatol": 1e-8})
    assert t_star == pytest.approx(res.x, abs=1e-4)
    c = hull.intercepts_g(v_ref)
    # Line 0: through the origin and touching the map at T* (slope f(T*)/T*).
    assert c[0] == pytest.approx(0.0, abs=1e-12)
    assert hull.slopes_g_per_nm[0] == pytest.approx(map_fuel_g(t_star, v_ref) / t_star, rel=1e-12)
    # Tangents: on the map with the map's slope at their tangent torques, all above T*.
    h = 1e-4
    for beta, cj, tj in zip(hull.slopes_g_per_nm, c, hull.tangent_torques_nm, strict=True):
        assert tj >= t_star - 1e-9
        assert beta * tj + cj == pytest.approx(map_fuel_g(tj, v_ref), rel=1e-12)
        slope = (map_fuel_g(tj + h, v_ref) - map_fuel_g(tj - h, v_ref)) / (2 * h)
        assert beta == pytest.approx(slope, rel=1e-7)
    assert np.all(np.diff(hull.slopes_g_per_nm) >= 0)
    # Exact on [0, T*] at the set point (the secant) and at every tangent torque.
    t = np.concatenate([np.linspace(0.0, t_star, 20), hull.tangent_torques_nm])
    np.testing.assert_allclose(hull.fuel_g(t, np.full(t.shape, v_ref)), hull.exact_hull_g(t, v_ref),
                               rtol=1e-12, atol=1e-15)
    # Touch points d apart, the last d/2 below the torque limit: the largest gap below the quadratic map is
    # c (d/2)^2, between tangents and beyond the last one alike (in grams per segment).
    pts = hull.tangent_torques_nm[1:]
    d = (249.5 - pts[0]) / (pts.size - 0.5) if pts[0] > t_star + 1e-9 else (249.5 - t_star) / (pts.size + 0.5)
    assert pts[-1] == pytest.approx(249.5 - d / 2) and np.allclose(np.diff(np.concatenate([[t_star], pts]))[-1], d)
    grid = np.linspace(max(pts[0], t_star), 249.5, 4001)
    gap = map_fuel_g(grid, v_ref) - hull.fuel_g(grid, np.full(grid.shape, v_ref))
    bound = 1000.0 * 30.0 * P.lambda3 * (d / 2) ** 2 / (3600.0 * v_ref)
    assert gap.max() <= bound * (1 + 1e-9) and gap.max() >= 0.99 * bound


def test_hull_tangent_at_the_cruise_torque_above_the_pulse_torque() -> None:
    hull = fuel_hull(P_IDEAL, 32.0)
    t_eq = float(equilibrium_torque_nm(32.0, 0.0, P))
    assert t_eq > float(best_efficiency_torque_nm(32.0, P))
    assert t_eq in hull.tangent_torques_nm
    # Honest coast: the pulse line starts from the neutral point, its torque far below T_eq at 25-30 m/s.
    for v in (25.0, 30.0):
        assert float(equilibrium_torque_nm(v, 0.0, P)) in fuel_hull(P, v).tangent_torques_nm
    with pytest.raises(ValueError, match="n_tangents"):
        fuel_hull(P, 30.0, n_tangents=0)
    with pytest.raises(ValueError, match="pulse torque"):
        fuel_hull(P_IDEAL, 30.0, torque_max_nm=100.0)


@pytest.mark.parametrize("params", [P, P_IDEAL], ids=["honest", "ideal"])
def test_vectorized_intercepts_match_the_reference_layout(params) -> None:  # noqa: ANN001
    hull = fuel_hull(params, 30.0)
    v = np.linspace(24.0, 36.0, 60)
    np.testing.assert_allclose(hull.intercepts_by_line_g(v), hull.intercepts_g(v).T, rtol=0, atol=1e-14)
    for vi in v[::7]:
        np.testing.assert_allclose(hull.intercepts_at_g(vi), hull.intercepts_g(vi), rtol=0, atol=1e-14)


# ---------------------------------------------------------------------------------------------------
# Steady cruise: lambda0 and the terminal value
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("v_ref", [20.0, 25.0, 30.0, 32.0])
def test_lambda0_makes_steady_cruise_the_optimum_of_the_qp(v_ref: float) -> None:
    mpc = shared_eco(v_ref)
    lam0 = mpc.steady.lambda0_kg_s
    sol = mpc.solve(v_ref, np.zeros(N), lam0)
    assert sol.success and not sol.fallback_used
    t_eq = float(equilibrium_torque_nm(v_ref, 0.0, P))
    # The last torque only moves the terminal speed, priced linearly at the hull's slope, so on the secant it
    # is a flat direction left to the regularizations (and V(N+1) with it); the one before has little
    # curvature left. The 1e-6 regularization of z raises the fuel's price by 5e-6 and moves the rest of
    # the plan by a few 1e-4 Nm.
    np.testing.assert_allclose(sol.torque_nm[:-2], t_eq, atol=0.05)
    assert sol.torque_nm[-2] == pytest.approx(t_eq, abs=2.0)
    np.testing.assert_allclose(sol.v_mps[:-2], v_ref, atol=1e-3)
    assert sol.v_mps[-2] == pytest.approx(v_ref, abs=0.01)
    # A higher price of time speeds the plan up, a lower one slows it down.
    assert mpc.solve(v_ref, np.zeros(N), 1.1 * lam0).v_mps[1:].mean() > v_ref + 0.1
    assert mpc.solve(v_ref, np.zeros(N), 0.9 * lam0).v_mps[1:].mean() < v_ref - 0.1


@pytest.mark.parametrize("v_ref", [20.0, 25.0, 30.0, 32.0])
def test_lambda0_is_the_stationary_point_of_fuel_plus_time_per_metre(v_ref: float) -> None:
    """lambda0 = V^2 d/dV [hull fuel per metre at T_eq(V)] with the hull's lines at the set point."""
    model = linearize(P, v_ref)
    hull = fuel_hull(P, v_ref)
    st = steady_cruise(P, model, hull)
    h = 1e-3
    v = np.array([v_ref - h, v_ref + h])
    # Hull fuel per metre at the set point's line values (the QP prices fuel at the stage's hull).
    per_m = hull.fuel_g(equilibrium_torque_nm(v, 0.0, P), np.full(2, v_ref)) / 30.0
    assert st.lambda0_kg_s == pytest.approx(v_ref ** 2 * (per_m[1] - per_m[0]) / (2 * h) / 1000.0, rel=1e-5)
    assert nominal_lambda_kg_s(v_ref, P) == pytest.approx(st.lambda0_kg_s, rel=1e-12)
    # The terminal value per joule is the marginal fuel per wheel joule (the hull's slope at T_eq).
    k_map = 1e9 * float(marginal_fuel_kg_per_j(v_ref, P))
    if st.torque_eq_nm in hull.tangent_torques_nm:                # the hull is the map there (a tangent)
        assert st.ke_value_g_per_mj == pytest.approx(k_map, rel=1e-6)
    else:                                                         # the secant's slope, above the map's
        assert k_map < st.ke_value_g_per_mj < 1.15 * k_map
    # The map's own steady-cruise price lies below lambda0 by the map's direct speed dependence: measured
    # -14.9 % (20 m/s), -6.0 % (25), -3.3 % (30), -2.9 % (32); within 3x of that (at most 25 %), a third of it at least.
    measured = {20.0: -0.149, 25.0: -0.0598, 30.0: -0.0327, 32.0: -0.0293}[v_ref]
    assert max(3.0 * measured, -0.25) < st.map_lambda_kg_s / st.lambda0_kg_s - 1.0 < measured / 3.0


def test_documented_steady_cruise_figures() -> None:
    st30, st25 = shared_eco(30.0).steady, shared_eco(25.0).steady
    assert st30.ke_value_g_per_mj == pytest.approx(55.2, abs=0.1)
    assert st25.ke_value_g_per_mj == pytest.approx(53.8, abs=0.1)
    assert st30.lambda0_kg_s == pytest.approx(1.912e-3, rel=1e-3)
    assert st25.lambda0_kg_s == pytest.approx(1.104e-3, rel=1e-3)
    # The ideal coast model's published figures (the secant's slope at 25 and 30 m/s).
    i30, i25 = EcoMPC(P_IDEAL, 30.0).steady, EcoMPC(P_IDEAL, 25.0).steady
    assert i30.ke_value_g_per_mj == pytest.approx(55.3, abs=0.1)
    assert i25.ke_value_g_per_mj == pytest.approx(56.2, abs=0.1)
    assert i30.lambda0_kg_s == pytest.approx(1.918e-3, rel=1e-3)
    assert i25.lambda0_kg_s == pytest.approx(1.153e-3, rel=1e-3)


# ---------------------------------------------------------------------------------------------------
# The QP against an independent solve
# ---------------------------------------------------------------------------------------------------

@functools.cache
def _independent_intercept_g(beta: float, v: float) -> float:
    """min(-beta T_cut, idle, min_{T>0} f_V(T) - beta T): the supporting line of slope beta of the zero half-line
    ending at the cut point, the neutral point and the map, by a bounded scalar minimization of the written-out
    map and the written-out motoring torque (12 + 0.08 w Nm at the crank, seen through eta^2) and idle fuel."""
    res = optimize.minimize_scalar(lambda t: float(map_fuel_g(t, v)) - beta * t, bounds=(1e-9, 2000.0),
                                   method="bounded", options={"xatol": 1e-10})
    pt = P.powertrain
    w = v * pt.gear_ratios[-1] * pt.final_drive / pt.wheel_radius_m
    t_cut = -(12.0 + 0.08 * w) / 0.9 ** 2
    idle_g = 1000.0 * 30.0 * 0.5 / (3600.0 * v)
    return min(-beta * t_cut, idle_g, float(res.fun))


def reference_eco(mpc: EcoMPC, v1: float, grade: np.ndarray, lam: float, hull_speeds: np.ndarray,
                  scale: float = 40.0) -> tuple[np.ndarray, float]:
    """Torques [Nm] and objective of the eco QP built from its definition, solved by quadprog.

    Speeds by simulating eq. 6a, the epigraph as hard inequalities with independently minimized intercepts,
    explicit band slacks, torques in units of ``scale`` Nm (not the MPC's).
    """
    cond, cfg, st = mpc.condensed, mpc.config, mpc.settings
    lm = cond.model
    v0, ds, n = lm.v0_mps, lm.ds_m, grade.size

    def sim(dT: np.ndarray) -> np.ndarray:
        dv = [v1 - v0]
        for k in range(n):
            dv.append(float(lm.step(dv[-1], dT[k], grade[k])))
        return np.array(dv)

    free = sim(np.zeros(n))
    S = np.column_stack([sim(scale * np.eye(n)[j]) - free for j in range(n)])   # per unit x = dT/scale
    mu = 1.0 / (1000.0 * lam)
    K = cond.steady.terminal_value_g_per_mps
    betas = cond.hull.slopes_g_per_nm
    w, q = st.band_soft_linear, st.band_soft_quadratic
    ru = st.regularization_u * (scale / cfg.torque_scale_nm) ** 2
    # z = [x (n), fuel (n), sl (n), su (n)]
    nz = 4 * n
    G = np.zeros((nz, nz))
    a = np.zeros(nz)
    c2, c1 = ds / v0 ** 3, ds / v0 ** 2
    Sn, fn = S[:n], free[:n]
    G[:n, :n] = 2 * c2 * Sn.T @ Sn + 2 * ru * np.eye(n)
    a[:n] = 2 * c2 * Sn.T @ fn - c1 * Sn.sum(axis=0) - mu * K * S[n]
    const = float(c2 * fn @ fn - c1 * fn.sum() + n * ds / v0 - mu * K * free[n])
    G[n:2 * n, n:2 * n] = 2 * st.regularization_z * np.eye(n)
    a[n:2 * n] = mu
    G[2 * n:, 2 * n:] = q * np.eye(2 * n)
    a[2 * n:] = w
    t0 = lm.torque0_nm
    rows, rhs = [], []
    eye = np.eye(n)
    zero = np.zeros((n, n))

    def add(block: list[np.ndarray], b: np.ndarray) -> None:
        rows.append(np.hstack(block))
        rhs.append(b)

    add([eye, zero, zero, zero], np.full(n, (cfg.torque_min_nm - t0) / scale))
    add([-eye, zero, zero, zero], np.full(n, -(cfg.torque_max_nm - t0) / scale))
    add([zero, eye, zero, zero], np.zeros(n))                                          # fuel >= 0
    for beta in betas:                                                                # fuel >= beta T + c
        c = np.array([_independent_intercept_g(float(beta), float(vh)) for vh in hull_speeds])
        add([-beta * scale * eye, eye, zero, zero], c + beta * t0)
    v_free = v0 + free[1:]
    add([S[1:], zero, eye, zero], mpc.v_min_mps - v_free)                              # V + sl >= Vmin
    add([-S[1:], zero, zero, eye], v_free - mpc.v_max_mps)                             # V - su <= Vmax
    add([zero, zero, eye, zero], np.zeros(n))
    add([zero, zero, zero, eye], np.zeros(n))
    sol, fval, *_ = quadprog.solve_qp(G, -a, np.vstack(rows).T, np.concatenate(rhs))
    return t0 + scale * sol[:n], float(fval + const)


@pytest.mark.parametrize("seed", range(4))
def test_eco_qp_equals_an_independent_solve(seed: int) -> None:
    rng = np.random.default_rng(seed)
    v_ref = [25.0, 30.0][seed % 2]
    mpc = shared_eco(v_ref)
    v1 = v_ref + rng.uniform(-3.5, 3.5)
    grade = np.clip(np.cumsum(rng.normal(0.0, 0.006, N)), -0.06, 0.06)
    lam = mpc.steady.lambda0_kg_s * rng.uniform(0.6, 1.6)
    per_stage = seed >= 2   # intercepts at one speed per stage, or at the measured speed for all
    hull_speeds = v_ref + rng.uniform(-3.0, 3.0, N) if per_stage else np.full(N, v1)
    sol = mpc.solve(v1, grade, lam, hull_speeds_mps=hull_speeds if per_stage else None)
    torque_ref, obj_ref = reference_eco(mpc, v1, grade, lam, hull_speeds)
    assert sol.success and sol.backend == "daqp" and not sol.fallback_used
    # The last torque is set by the 1e-6 regularization alone in the secant region (a flat direction of
    # the rest of the objective); the other torques are pinned by the time curvature.
    np.testing.assert_allclose(sol.torque_nm[:-1], torque_ref[:-1], rtol=0, atol=2e-3)
    assert sol.objective == pytest.approx(obj_ref, rel=1e-7, abs=1e-7)
    # z is the hull model at the planned torques wherever the fuel has a price (the epigraph is tight).
    np.testing.assert_allclose(sol.fuel_g_pred, mpc.condensed.hull.fuel_g(sol.torque_nm, sol.hull_speeds_mps),
                               atol=1e-7)


def test_qp_structure_and_stationarity_of_the_multipliers() -> None:
    """H and A do not depend on lambda; H x + f + dual_bounds + A' dual_rows = 0; epigraph duals sum to mu."""
    mpc = EcoMPC(P, 30.0)
    cond = mpc.condensed
    grade = np.concatenate([np.full(20, 0.04), np.full(20, -0.04), np.zeros(20)])
    qa = mpc.build_qp(30.0, grade, 1.5e-3)
    qb = mpc.build_qp(29.0, grade[::-1], 2.5e-3)
    assert qa.H is qb.H is cond.hessian and qa.A is qb.A is cond.row_matrix
    assert cond.row_matrix.shape == (N * (1 + cond.hull.n_lines), 2 * N)
    assert cond.epigraph_row(0, 1) == N and cond.epigraph_row(cond.hull.n_lines - 1, N) == cond.row_matrix.shape[0] - 1
    lam = 1.9e-3
    sol = mpc.solve(30.0, grade, lam)
    qp, res = mpc.last_qp, mpc.last_result
    resid = qp.H @ sol.x + qp.f + res.dual_bounds + qp.A.T @ res.dual_rows
    np.testing.assert_allclose(resid, 0.0, atol=1e-8)
    mu = 1.0 / (1000.0 * lam)
    epi = -res.dual_rows[N:].reshape(-1, N).sum(axis=0)          # lower sides: negative multipliers
    z = sol.x[N:]
    fuelled = z > 1e-9
    np.testing.assert_allclose(epi[fuelled], mu + 2 * mpc.settings.regularization_z * z[fuelled], atol=1e-8)
    assert np.abs(res.dual_rows[N:]).max() < mpc.settings.epigraph_soft_linear / 100


def test_the_qp_products_from_its_blocks_match_the_dense_ones_and_keep_the_validation_strict() -> None:
    """A x, H x and the objective of the step QP come from the blocks; they equal the dense products, and the
    validation built on them still rejects a plan below the hull and a wrong reported objective."""
    mpc = EcoMPC(P, 30.0)
    grade = np.concatenate([np.full(20, 0.04), np.full(20, -0.04), np.zeros(20)])
    sol = mpc.solve(29.0, grade, 1.9e-3)
    qp, res = mpc.last_qp, mpc.last_result
    dense = dataclasses.replace(qp)  # made by the constructor: no structure, the dense products
    assert qp._structure is mpc.condensed and dense._structure is None
    rng = np.random.default_rng(3)
    for x in (sol.x, rng.normal(size=2 * N) * 5.0, np.where(rng.random(2 * N) < 0.5, 1e3, -1e3)):
        np.testing.assert_allclose(qp.row_values(x), qp.A @ x, rtol=1e-13, atol=1e-10)
        np.testing.assert_allclose(qp.hessian_product(x), qp.H @ x, rtol=1e-13, atol=1e-13)
        assert qp.objective(x) == pytest.approx(dense.objective(x), rel=1e-12, abs=1e-12)
    assert checked_objective(qp, res)[0]
    below = res.x.copy()
    below[N + int(np.argmax(below[N:]))] -= 1e-3  # a fuelled segment's fuel under its hull line
    assert not checked_objective(qp, dataclasses.replace(res, x=below))[0]
    assert not checked_objective(qp, dataclasses.replace(res, objective=res.objective * (1 + 1e-4) + 1e-4))[0]


def test_warm_started_price_changes_match_cold_solves() -> None:
    mpc = EcoMPC(P, 30.0)
    grade = synthetic_road("rp1").grade
    v = 30.0
    for k, rel in enumerate([1.0, 1.3, 0.7, 0.7, 1.1, 0.9]):
        preview = grade[25 * k:25 * k + N]
        lam = rel * mpc.steady.lambda0_kg_s
        warm = mpc.solve(v, preview, lam)
        cold = EcoMPC(P, 30.0).solve(v, preview, lam)
        np.testing.assert_allclose(warm.torque_nm[:-1], cold.torque_nm[:-1], atol=1e-5)
        assert warm.objective == pytest.approx(cold.objective, rel=1e-7)
        v = float(warm.v_mps[1])


def test_plan_is_consistent_with_the_linear_model_and_the_bounds() -> None:
    mpc = shared_eco(30.0)
    rng = np.random.default_rng(3)
    for _ in range(20):
        grade = rng.uniform(-0.07, 0.07, N)
        v = float(rng.uniform(20.0, 40.0))
        sol = mpc.solve(v, grade, float(rng.uniform(2e-4, 8e-3)))
        assert sol.success
        lm = mpc.condensed.model
        dv, dT = sol.v_mps - lm.v0_mps, sol.torque_nm - lm.torque0_nm
        np.testing.assert_allclose(dv[1:], lm.step(dv[:-1], dT, grade), atol=1e-9)
        # Below the band the plan may pull with what the lower gears give at the measured speed.
        from ecocruise.model import max_tractive_torque_6th_nm

        top = mpc.torque_max_nm if v >= mpc.v_min_mps else max(mpc.torque_max_nm,
                                                                float(max_tractive_torque_6th_nm(v, P)))
        assert sol.torque_nm.min() >= mpc.config.torque_min_nm and sol.torque_nm.max() <= top + 1e-9
        assert np.all(sol.fuel_g_pred >= 0)


def test_the_plan_may_climb_with_the_powertrains_force() -> None:
    from ecocruise.model import max_tractive_torque_6th_nm

    mpc = EcoMPC(P, 30.0)
    band = np.linspace(30.0 - mpc.config.band_below_mps, 30.0 + mpc.config.band_above_mps, 301)
    # The bound is the smallest T6_max over the band (to the sampling of 31 speeds), far above 6th gear's 249.5 Nm.
    assert mpc.torque_max_nm == pytest.approx(float(np.min(max_tractive_torque_6th_nm(band, P))), rel=0.01)
    assert mpc.torque_max_nm > 1.5 * mpc.config.torque_max_nm
    assert np.all(max_tractive_torque_6th_nm(band, P) >= mpc.torque_max_nm - 1e-9)  # deliverable at every speed
    capped = EcoMPC(P, 30.0, settings=EcoSettings(climb_torque=False))
    assert capped.torque_max_nm == mpc.config.torque_max_nm
    # On a 7 % climb at 25 m/s the plan asks for more than 6th gear has, and the plant delivers it by a kickdown.
    road = Road(name="climb7", ds_m=30.0, grade=np.concatenate([np.zeros(40), np.full(400, 0.07)]))
    held = simulate(road, EcoLMPC(params=FORD_ESCAPE_2015), 25.0, eval_margin_m=2000.0)
    lost = simulate(road, EcoLMPC(formulation=EcoFormulation(EcoSettings(climb_torque=False)),
                                  params=FORD_ESCAPE_2015), 25.0,
                    eval_margin_m=2000.0)
    assert held.metrics.avg_speed_mps == pytest.approx(25.0, abs=0.5) and held.torque_request_nm.max() > 300.0
    assert lost.metrics.avg_speed_mps < 23.0 and lost.torque_request_nm.max() <= 249.5 + 1e-9


# ---------------------------------------------------------------------------------------------------
# Failures: fallback and hold, counted
# ---------------------------------------------------------------------------------------------------

class _BrokenModel:
    def __init__(self, real: object) -> None:
        self._m = real.Model()
        self.settings = self._m.settings

    def setup(self, *args: object) -> tuple[int, object]:
        return self._m.setup(*args)

    def soft_weights(self, **kw: object) -> None:
        self._m.soft_weights(**kw)

    def update(self, **kw: object) -> None:
        self._m.update(**kw)

    def solve(self) -> tuple[np.ndarray, float, int, dict]:
        x, f, _, info = self._m.solve()
        return x, f, -4, info   # iteration limit


def _break(mpc: EcoMPC) -> None:
    real = mpc.primary._daqp
    mpc.primary._daqp = SimpleNamespace(Model=lambda: _BrokenModel(real))
    mpc.primary.reset()


def test_daqp_failure_falls_back_and_is_counted() -> None:
    grade = np.linspace(0.0, 0.04, N)
    reference = EcoMPC(P, 30.0).solve(28.0, grade, 2e-3)
    mpc = EcoMPC(P, 30.0)
    _break(mpc)
    sol = mpc.solve(28.0, grade, 2e-3)
    assert sol.fallback_used and sol.backend == "scipy" and sol.success
    assert (mpc.n_solves, mpc.n_fallbacks, mpc.n_failures) == (1, 1, 0)
    np.testing.assert_allclose(sol.torque_nm[:-1], reference.torque_nm[:-1], atol=1e-3)
    assert sol.objective == pytest.approx(reference.objective, rel=1e-6)


def test_failure_of_every_backend_holds_speed_and_is_counted() -> None:
    mpc = EcoMPC(P, 30.0, MPCConfig(fallback="none"))
    _break(mpc)
    grade = np.full(N, 0.02)
    sol = mpc.solve(30.0, grade, 2e-3)
    assert sol.status == "failed" and not sol.success and mpc.n_failures == 1
    np.testing.assert_allclose(sol.torque_nm, np.clip(equilibrium_torque_nm(30.0, grade, P), -250.0, 249.5))
    assert np.isfinite(sol.objective) and np.all(np.isfinite(sol.v_mps))
    # In closed loop the law reports it, so the simulation counts it.
    law = EcoFormulation().make_law(P, 30.0, MPCConfig(fallback="none"))
    _break(law.solver)
    step = law.step(SimpleNamespace(v_mps=30.0, v_avg_mps=30.0, time_s=0.0), grade, 2e-3)
    assert step.failed and law.solver.n_failures == 1


def test_invalid_inputs_raise() -> None:
    mpc = shared_eco(30.0)
    with pytest.raises(ValueError, match="lambda_kg_s"):
        mpc.solve(30.0, np.zeros(N), 0.0)
    with pytest.raises(ValueError, match="grade_preview"):
        mpc.solve(30.0, np.zeros(N - 1), 1e-3)
    with pytest.raises(ValueError, match="hull_speeds"):
        mpc.solve(30.0, np.zeros(N), 1e-3, hull_speeds_mps=np.zeros(N))
    for kwargs in (dict(n_tangents=0), dict(band_soft_quadratic=0.0), dict(hull_speed="mean"),
                   dict(regularization_z=-1.0), dict(coast=None)):
        with pytest.raises(ValueError):
            EcoSettings(**kwargs)
    with pytest.raises(ValueError):
        SpeedFeedback(gain_per_s=-1.0)
    with pytest.raises(ValueError, match="exit_fraction"):
        CoastRule(enter_fraction=0.8, exit_fraction=0.5)
    with pytest.raises(ValueError):
        CoastRule(min_dwell_segments=0)
    with pytest.raises(ValueError, match="formulation"):
        make_formulation("fancy")
    with pytest.raises(ValueError, match="eco"):
        eco_formulation("paper")
    with pytest.raises(ValueError, match="lambda"):
        EcoLMPC(-1e-3, params=FORD_ESCAPE_2015)
    with pytest.raises(ValueError, match="lambda"):
        EcoPTMPC(np.zeros(10), params=FORD_ESCAPE_2015)


# ---------------------------------------------------------------------------------------------------
# The coast rule
# ---------------------------------------------------------------------------------------------------

#: The coast geometry of the ideal coast model with T* = 100 Nm: cut point and vertex at the origin, no neutral.
_IDEAL_GEO = (0.0, 0.0, 100.0, False)
#: An honest geometry: the cut point at -35 Nm, the neutral point on the hull, the pulse torque 100 Nm.
_HONEST_GEO = (-35.0, 0.0, 100.0, True)


@pytest.mark.parametrize("geo, braking", [(_IDEAL_GEO, False), (_HONEST_GEO, True)], ids=["ideal", "honest"])
def test_coast_rule_enters_below_the_threshold_and_leaves_with_hysteresis_after_the_dwell(geo, braking) -> None:  # noqa: ANN001
    rule = CoastRule(enter_fraction=0.7, exit_fraction=0.85, min_dwell_segments=2)
    coast_request = 0.0    # the ideal model coasts at 0 Nm in drive, the honest one in neutral (0 Nm at the wheel)

    def apply(state: CoastState, planned: float) -> tuple[float, CoastState]:
        request, mode, state = rule.apply(state, planned, geo, braking)
        if braking:
            assert mode == (DriveMode.DRIVE if not state.coasting else
                            DriveMode.CUT if planned <= geo[0] else state.mode)
        return request, state

    state = CoastState()
    request, state = apply(state, 75.0)         # above the entry threshold: fuelled
    assert request == 75.0 and not state.coasting and state.entries == 0
    request, state = apply(state, 60.0)         # below 0.7 T*: coast
    assert request == coast_request and state.coasting and state.entries == 1 and state.dwell == 1
    request, state = apply(state, 95.0)         # above the exit, but the dwell is not over
    assert request == coast_request and state.coasting and state.dwell == 2
    request, state = apply(state, 80.0)         # inside the hysteresis band: still coasting
    assert request == coast_request and state.coasting and state.dwell == 3
    request, state = apply(state, 86.0)         # above 0.85 T* after the dwell: fuelled again
    assert request == 86.0 and not state.coasting and state.entries == 1
    request, state = apply(state, 72.0)         # in the band from the fuelled side: stays fuelled
    assert request == 72.0 and not state.coasting
    request, state = apply(state, -40.0)        # the plan brakes: applied as planned, an entry
    assert request == -40.0 and state.coasting and state.entries == 2
    request, state = apply(state, 10.0)         # still below the exit: coast
    assert state.entries == 2
    assert request == (geo[0] if braking else 0.0)  # a coast that began braking stays in gear, cut
    off = CoastRule(enabled=False)
    assert off.apply(CoastState(), 10.0, geo, braking)[:2] == (10.0, DriveMode.DRIVE)


def test_coast_rule_does_not_chatter_on_a_hovering_plan() -> None:
    hover = 100.0 * (0.7 + 0.05 * np.sin(np.arange(200)))   # a plan hovering across 0.7 T*
    counts = {}
    for name, rule in (("default", CoastRule()), ("no hysteresis", CoastRule(0.7, 0.7, 1))):
        for geo, braking in ((_IDEAL_GEO, False), (_HONEST_GEO, True)):
            state = CoastState()
            for planned in hover:
                _, _, state = rule.apply(state, float(planned), geo, braking)
            counts[name, braking] = state.entries
    # Without hysteresis every dip below 0.7 T* starts a coast; with it the first coast lasts.
    for braking in (False, True):
        assert counts["default", braking] == 1 and counts["no hysteresis", braking] > 25


# ---------------------------------------------------------------------------------------------------
# Controllers and speed holding in closed loop
# ---------------------------------------------------------------------------------------------------

def _rolling_road(length_m: float = 12000.0, amplitude: float = 0.02, period_m: float = 2000.0) -> Road:
    s = (np.arange(int(length_m / 30.0)) + 0.5) * 30.0
    return Road("rolling", 30.0, amplitude * np.sin(2 * np.pi * s / period_m))


def test_speed_feedback_terms_add_as_documented() -> None:
    """Each term of the trim on its own, against the formula of :class:`SpeedFeedback` (exact arithmetic)."""
    only = dict(avg_error_gain_per_mps=0.0, gain_per_s=0.0, integral_gain_per_s2=0.0, plan_gain_per_mps=0.0)
    start = FeedbackState(time_s=100.0)
    # The plan's average-speed error: 0.06 per m/s of a plan averaging 1 m/s low; none before a first plan.
    plan = SpeedFeedback(**{**only, "plan_gain_per_mps": 0.06})
    assert plan.update(start, 101.0, 25.0, 25.0, plan_avg_speed_mps=24.0)[0] == pytest.approx(0.06, abs=1e-15)
    assert plan.update(start, 101.0, 25.0, 25.0)[0] == 0.0
    # The deficit D = t e / Vref = 200 s * 0.5 / 25 = 4 s, its gain, and its integral over the 100 s step.
    assert SpeedFeedback(**{**only, "gain_per_s": 0.015}).update(start, 200.0, 24.5, 25.0)[0] == pytest.approx(0.06)
    trim, state = SpeedFeedback(**{**only, "integral_gain_per_s2": 1e-5}).update(start, 200.0, 24.5, 25.0)
    assert trim == pytest.approx(1e-5 * 4.0 * 100.0) and state.integral == pytest.approx(trim)
    assert SpeedFeedback(**{**only, "avg_error_gain_per_mps": 0.6}).update(start, 200.0, 24.5, 25.0)[0] == \
        pytest.approx(0.3)
    # Clipped at max_trim, with the integral held while it pushes outwards.
    big = SpeedFeedback(**{**only, "plan_gain_per_mps": 10.0, "integral_gain_per_s2": 1e-5})
    trim, state = big.update(start, 200.0, 24.5, 25.0, plan_avg_speed_mps=20.0)
    assert trim == big.max_trim and state.integral == 0.0
    with pytest.raises(ValueError):
        SpeedFeedback(plan_gain_per_mps=-0.1)


def test_the_plans_term_raises_the_price_of_time_before_a_climb() -> None:
    """A climb ahead lowers the plan's average speed a horizon before it: the trim rises before the climb
    (where the deficit, the average and the integral have not moved yet), and the run still averages Vref."""
    s = (np.arange(800) + 0.5) * 30.0
    road = Road("climb-ahead", 30.0, np.where((s > 6000.0) & (s < 9000.0), 0.04, 0.0))
    runs = {}
    for name, gain in (("with", SpeedFeedback().plan_gain_per_mps), ("without", 0.0)):
        fb = dataclasses.replace(SpeedFeedback(), plan_gain_per_mps=gain)
        ctrl = EcoLMPC(formulation=EcoFormulation(EcoSettings(feedback=fb)), params=FORD_ESCAPE_2015)
        runs[name] = simulate(road, ctrl, 25.0)
    before = int(5900.0 / 30.0)  # the last segments before the climb, within the plan's 1.8 km preview
    trim = {k: np.log(r.gamma[before] / nominal_lambda_kg_s(25.0, P)) for k, r in runs.items()}
    assert trim["with"] > trim["without"] + 0.02, trim
    assert runs["with"].metrics.avg_speed_mps == pytest.approx(25.0, abs=0.1)


@pytest.mark.parametrize("v_ref", [20.0, 30.0, 32.0])
def test_speed_holding_on_the_flat(v_ref: float) -> None:
    road = Road("flat9", 30.0, np.zeros(300))
    ctrl = EcoLMPC(params=FORD_ESCAPE_2015)
    res = simulate(road, ctrl, v_ref)
    assert res.metrics.avg_speed_mps == pytest.approx(v_ref, abs=0.1)
    assert res.metrics.solver_failures == 0 and res.metrics.solver_fallbacks == 0
    assert ctrl.coast_entries == 0


@pytest.mark.parametrize("v_ref", [25.0, 30.0])
def test_speed_holding_on_a_short_rolling_road(v_ref: float) -> None:
    road = _rolling_road()
    held = simulate(road, EcoLMPC(params=FORD_ESCAPE_2015), v_ref)
    free = simulate(road, EcoLMPC(speed_feedback=False, params=FORD_ESCAPE_2015), v_ref)
    assert held.metrics.avg_speed_mps == pytest.approx(v_ref, abs=0.1)
    # Without the trim, lambda0 lets the hills pull the average down (the feedback is what holds it).
    assert free.metrics.avg_speed_mps < v_ref - 0.05
    assert abs(held.metrics.avg_speed_mps - v_ref) < abs(free.metrics.avg_speed_mps - v_ref) / 2
    assert np.nanmax(np.abs(np.log(held.gamma / nominal_lambda_kg_s(v_ref, P)))) <= SpeedFeedback().max_trim + 1e-12


def test_eco_controllers_share_the_weight_sources_and_count_coasts() -> None:
    # Hills steep enough to coast down (6 %): with the honest coast a neutral coast costs idle fuel and gentler
    # slopes are driven with fuelled low torques instead.
    road = _rolling_road(6000.0, 0.06, 3000.0)
    lam0 = nominal_lambda_kg_s(30.0, P)
    runs = {
        "fixed": EcoLMPC(1.2 * lam0, speed_feedback=False, params=FORD_ESCAPE_2015),
        "pt": EcoPTMPC(np.full(road.n_segments, 1.2 * lam0), speed_feedback=False,
                       params=FORD_ESCAPE_2015),
        "at": EcoATMPC(SimpleNamespace(n_preview=100, predict_one=lambda g, v: 1.2), speed_feedback=False,
                       params=FORD_ESCAPE_2015),
    }
    results = {k: simulate(road, c, 30.0) for k, c in runs.items()}
    ref = results["fixed"]
    for k, res in results.items():
        np.testing.assert_array_equal(res.torque_request_nm, ref.torque_request_nm, err_msg=k)
        np.testing.assert_allclose(res.gamma, 1.2 * lam0)
    assert runs["fixed"].coast_entries > 0 and runs["pt"].coast_entries == runs["fixed"].coast_entries
    assert runs["fixed"].name == f"Eco-MPC(lambda={1.2 * lam0:g})"
    assert EcoLMPC(params=FORD_ESCAPE_2015).name == "Eco-MPC"
    assert runs["pt"].name == "PT-Eco-MPC" and runs["at"].name == "AT-Eco-MPC"
    # The same weight sources with formulation="eco" on the generic controllers are the same controllers.
    generic_ctrl = LMPC(1.2 * lam0, formulation=EcoFormulation(EcoSettings(speed_feedback=False)),
                        params=FORD_ESCAPE_2015)
    generic = simulate(road, generic_ctrl, 30.0)
    np.testing.assert_array_equal(generic.torque_request_nm, ref.torque_request_nm)
    with pytest.raises(ValueError, match="segments"):
        simulate(road, EcoPTMPC(np.full(10, lam0), params=FORD_ESCAPE_2015), 30.0)


def test_formulations_by_name() -> None:
    assert isinstance(make_formulation(None), PaperFormulation) and make_formulation("paper").name == "paper"
    eco = make_formulation("eco")
    assert isinstance(eco, EcoFormulation) and eco.weight_name == "lambda_kg_s"
    assert PTMPC(np.full(5, 0.003), formulation="eco", params=FORD_ESCAPE_2015).formulation.name == "eco"
    assert not eco_formulation(None, speed_feedback=False).settings.speed_feedback
    assert eco_formulation(eco, speed_feedback=None) is eco
    assert math.isnan(PaperFormulation().make_law(P, 30.0, MPCConfig()).nominal_weight())


@pytest.mark.slow
@pytest.mark.parametrize("road_name", ["flat", "rp1", "rp2", "arp"])
def test_speed_holding_on_the_evaluated_roads(road_name: str) -> None:
    from ecocruise.model import load_road

    road = load_road(road_name)
    for v_ref in (20.0, 22.0, 24.0, 26.0, 28.0, 30.0, 32.0):
        res = simulate(road, EcoLMPC(params=FORD_ESCAPE_2015), v_ref)
        assert res.metrics.avg_speed_mps == pytest.approx(v_ref, abs=0.1), v_ref
        assert res.metrics.solver_failures == 0
