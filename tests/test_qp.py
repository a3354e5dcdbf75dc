"""Tests of the LMPC's QP layer: condensation, the soft-constraint formulation and the backends."""

from __future__ import annotations

import numpy as np
import pytest

from ecocruise.control import (
    BACKEND_NAMES,
    DAQPBackend,
    QPResult,
    QuadprogBackend,
    ScipyBackend,
    SoftQP,
    condense,
    make_backend,
    prediction_matrices,
    validate_result,
)
from ecocruise.model import FORD_ESCAPE_2015, linearize

quadprog = pytest.importorskip("quadprog")


# ---------------------------------------------------------------------------------------------------
# Helpers: an independent slack-augmented solve with quadprog, and random soft QPs
# ---------------------------------------------------------------------------------------------------

def reference_slack_solve(qp: SoftQP) -> tuple[np.ndarray, float]:
    """Solve the explicit-slack form of ``qp`` with quadprog (built here, independently of ecocruise.control)."""
    n, m = qp.n, qp.m
    nz = n + 2 * m
    G = np.zeros((nz, nz))
    G[:n, :n] = qp.H
    G[n:n + m, n:n + m] = np.diag(qp.soft_quadratic)
    G[n + m:, n + m:] = np.diag(qp.soft_quadratic)
    lin = np.concatenate([qp.f, qp.soft_linear, qp.soft_linear])
    rows, rhs = [], []
    for i in range(n):
        e = np.zeros(nz)
        e[i] = 1.0
        rows += [e, -e]
        rhs += [qp.x_lower[i], -qp.x_upper[i]]
    for i in range(m):
        r = np.zeros(nz)
        r[:n] = qp.A[i]
        r[n + i] = 1.0
        rows.append(r)                 # A x + sl >= lower
        rhs.append(qp.lower[i])
        r = np.zeros(nz)
        r[:n] = -qp.A[i]
        r[n + m + i] = 1.0
        rows.append(r)                 # -A x + su >= -upper
        rhs.append(-qp.upper[i])
    for i in range(2 * m):
        e = np.zeros(nz)
        e[n + i] = 1.0
        rows.append(e)
        rhs.append(0.0)
    z, fval, *_ = quadprog.solve_qp(G, -lin, np.array(rows).T, np.array(rhs))
    return z[:n], float(fval) + qp.constant


def random_qp(rng: np.random.Generator, n: int = 6, m: int = 5, w_scale: float = 0.05,
              tight: bool = True) -> SoftQP:
    """A random strictly convex soft QP; ``tight`` bands force active and violated rows."""
    M = rng.normal(size=(n, n))
    H = M @ M.T + 0.2 * np.eye(n)
    A = rng.normal(size=(m, n)) * 2.0
    half = 0.1 if tight else 50.0
    centre = rng.normal(size=m) * 0.1
    return SoftQP(H=H, f=rng.normal(size=n) * 3.0, A=A, lower=centre - half, upper=centre + half,
                  x_lower=np.full(n, -1.0), x_upper=np.full(n, 1.0),
                  soft_linear=rng.uniform(0.0, w_scale, m), soft_quadratic=rng.uniform(1.0, 50.0, m),
                  constant=float(rng.normal()))


# ---------------------------------------------------------------------------------------------------
# Condensation
# ---------------------------------------------------------------------------------------------------

def test_prediction_matrices_match_the_recursion() -> None:
    a, b1, b2, n = 0.93, 0.004, -8.5, 7
    p = prediction_matrices(a, b1, b2, n)
    rng = np.random.default_rng(1)
    dv1, dT, phi = 0.7, rng.normal(size=n) * 50, rng.normal(size=n) * 0.03
    dv = [dv1]
    for k in range(n):
        dv.append(a * dv[-1] + b1 * dT[k] + b2 * phi[k])
    np.testing.assert_allclose(p.sx * dv1 + p.su @ dT + p.sg @ phi, dv, rtol=1e-13, atol=1e-13)
    assert p.horizon == n
    # Causality: V(k) does not depend on T(j) for j >= k (0-based rows and columns).
    assert np.all(np.triu(p.su) == 0.0)


@pytest.mark.parametrize("terminal_weight", [0.0, 0.7])
def test_condensed_objective_equals_the_lmpc_objective(terminal_weight: float) -> None:
    """1/2 u'Hu + f'u + c equals eq. 5 (mean over N+1, plus terminal and regularization) by simulation."""
    lm = linearize(FORD_ESCAPE_2015, 27.0)
    n, scale, reg = 12, 80.0, 1e-4
    cond = condense(lm, n, torque_scale_nm=scale, terminal_weight=terminal_weight, regularization=reg)
    rng = np.random.default_rng(2)
    v1, grade, gamma, v_ref = 25.9, rng.uniform(-0.04, 0.04, n), 0.0031, 27.4
    w = np.full(n, 10.0)
    qp = cond.build(v1, grade, gamma, v_ref, 24.0, 30.0, -250.0, 249.5, w, w * 10)
    for _ in range(5):
        u = rng.normal(size=n)
        dT = scale * u
        dv = [v1 - lm.v0_mps]
        for k in range(n):
            dv.append(float(lm.step(dv[-1], dT[k], grade[k])))
        v = lm.v0_mps + np.array(dv)
        fuel = lm.fuel_kg_h(np.array(dv[:n]), dT)
        expected = (gamma * np.sum(fuel ** 2) + (v_ref - v.mean()) ** 2
                    + terminal_weight * (v[-1] - v_ref) ** 2 + reg * np.sum(u ** 2))
        assert qp.quadratic_objective(u) == pytest.approx(expected, rel=1e-11)
        np.testing.assert_allclose(cond.speeds_mps(v1, grade, u), v, rtol=1e-13)
        np.testing.assert_allclose(cond.fuel_kg_h(v1, grade, u), fuel, rtol=1e-12)
        # Rows are the speeds V(2..N+1): A u - (bound) offsets reproduce them.
        np.testing.assert_allclose(qp.A @ u - qp.lower + 24.0, v[1:], rtol=1e-12)
        np.testing.assert_allclose(cond.torques_nm(u), lm.torque0_nm + dT, rtol=1e-13)
    # H is the documented fixed sum.
    np.testing.assert_allclose(qp.H, cond.hessian_track + gamma * cond.hessian_fuel, rtol=1e-14)
    f, c = cond.linear_term(v1, grade, gamma, v_ref)
    np.testing.assert_allclose(f, qp.f, rtol=1e-14)
    assert c == pytest.approx(qp.constant, rel=1e-14)


def test_torque_bounds_are_scaled_simple_bounds() -> None:
    lm = linearize(FORD_ESCAPE_2015, 30.0)
    cond = condense(lm, 5, torque_scale_nm=50.0)
    lo, hi = cond.torque_bounds_u(-250.0, 249.5)
    np.testing.assert_allclose(cond.torques_nm(lo), -250.0, rtol=1e-14)
    np.testing.assert_allclose(cond.torques_nm(hi), 249.5, rtol=1e-14)


@pytest.mark.parametrize("kwargs", [dict(torque_scale_nm=0.0), dict(terminal_weight=-1.0),
                                    dict(regularization=np.nan)])
def test_condense_rejects_invalid_arguments(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        condense(linearize(FORD_ESCAPE_2015, 30.0), 5, **kwargs)


# ---------------------------------------------------------------------------------------------------
# The soft QP and its backends
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("backend", BACKEND_NAMES)
@pytest.mark.parametrize("seed", range(4))
def test_backends_agree_with_the_independent_slack_solve(backend: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    qp = random_qp(rng)
    x_ref, obj_ref = reference_slack_solve(qp)
    assert max(v.max() for v in qp.violations(x_ref)) > 1e-3  # the case exercises violated soft rows
    result = make_backend(backend).solve(qp)
    ok, why = validate_result(qp, result)
    assert ok, why
    tol = 1e-5 if backend == "slsqp" else 1e-8
    np.testing.assert_allclose(result.x, x_ref, atol=tol)
    assert result.objective == pytest.approx(obj_ref, rel=tol, abs=tol)
    assert qp.objective(result.x) == pytest.approx(obj_ref, rel=tol, abs=tol)


@pytest.mark.parametrize("backend_cls", [DAQPBackend, ScipyBackend, QuadprogBackend])
def test_multipliers_satisfy_stationarity_and_the_penalty_law(backend_cls: type) -> None:
    """H x + f + dual_bounds + A' dual_rows = 0; violated rows have |lam| = w + q s, met rows |lam| <= w."""
    qp = random_qp(np.random.default_rng(11))
    r = backend_cls().solve(qp)
    assert r.success
    resid = qp.H @ r.x + qp.f + r.dual_bounds + qp.A.T @ r.dual_rows
    np.testing.assert_allclose(resid, 0.0, atol=1e-7)
    sl, su = qp.violations(r.x)
    s = sl + su
    violated = s > 1e-7
    assert violated.any()
    np.testing.assert_allclose(np.abs(r.dual_rows[violated]),
                               qp.soft_linear[violated] + qp.soft_quadratic[violated] * s[violated], rtol=1e-6)
    assert np.all(np.abs(r.dual_rows[~violated]) <= qp.soft_linear[~violated] + 1e-7)
    # Sign convention: negative on a violated lower side, positive on a violated upper side.
    assert np.all(r.dual_rows[sl > 1e-7] < 0) and np.all(r.dual_rows[su > 1e-7] > 0)


def test_exact_penalty_reproduces_the_hard_constrained_qp() -> None:
    """With w above the multipliers and a feasible band, the soft QP's optimum is the hard QP's."""
    rng = np.random.default_rng(5)
    n, m = 6, 5
    base = random_qp(rng, n, m)
    # Rows around a strictly feasible point, so the hard QP is feasible with active rows.
    x_feas = rng.uniform(-0.5, 0.5, n)
    ax = base.A @ x_feas
    qp = SoftQP(H=base.H, f=base.f, A=base.A, lower=ax - 0.05, upper=ax + 0.05, x_lower=base.x_lower,
                x_upper=base.x_upper, soft_linear=np.full(m, 1e3), soft_quadratic=np.full(m, 10.0))
    # Hard QP with quadprog: rows as two inequality sets, bounds as well.
    C = np.vstack([np.eye(n), -np.eye(n), qp.A, -qp.A]).T
    b = np.concatenate([qp.x_lower, -qp.x_upper, qp.lower, -qp.upper])
    x_hard = quadprog.solve_qp(qp.H, -qp.f, C, b)[0]
    r = DAQPBackend().solve(qp)
    assert r.status == "optimal"
    np.testing.assert_allclose(r.x, x_hard, atol=1e-9)
    assert max(v.max() for v in qp.violations(r.x)) < 1e-9
    assert np.any(np.abs(r.dual_rows) > 1e-6)  # some row is active


def test_daqp_warm_started_updates_equal_cold_solves() -> None:
    """One workspace updated with new H, f and bounds gives the answer of a fresh setup each time."""
    rng = np.random.default_rng(7)
    base = random_qp(rng, 8, 8)
    warm = DAQPBackend()
    for k in range(6):
        H = base.H + k * 0.3 * np.eye(8) if k % 2 else base.H  # same object on even steps: no H update
        qp = SoftQP(H=H, f=base.f + rng.normal(size=8), A=base.A, lower=base.lower + 0.05 * k,
                    upper=base.upper + 0.05 * k, x_lower=base.x_lower, x_upper=base.x_upper,
                    soft_linear=base.soft_linear, soft_quadratic=base.soft_quadratic)
        r_warm = warm.solve(qp)
        r_cold = DAQPBackend().solve(qp)
        assert r_warm.success and r_cold.success
        np.testing.assert_allclose(r_warm.x, r_cold.x, atol=1e-10)
        np.testing.assert_allclose(r_warm.x, reference_slack_solve(qp)[0], atol=1e-8)


def test_daqp_picks_up_new_soft_weights() -> None:
    rng = np.random.default_rng(8)
    qp = random_qp(rng)
    backend = DAQPBackend()
    backend.solve(qp)
    heavier = SoftQP(H=qp.H, f=qp.f, A=qp.A, lower=qp.lower, upper=qp.upper, x_lower=qp.x_lower,
                     x_upper=qp.x_upper, soft_linear=qp.soft_linear * 3, soft_quadratic=qp.soft_quadratic * 7)
    r = backend.solve(heavier)
    np.testing.assert_allclose(r.x, reference_slack_solve(heavier)[0], atol=1e-8)


def _result(x: np.ndarray, objective: float, success: bool = True) -> QPResult:
    return QPResult(x=x, objective=objective, status="optimal" if success else "infeasible", iterations=1,
                    solve_time_s=0.0, backend="test", success=success, exitflag=1 if success else -1)


def test_validate_result_detects_bad_answers() -> None:
    qp = random_qp(np.random.default_rng(3))
    x, obj = reference_slack_solve(qp)
    assert validate_result(qp, _result(x, obj)) == (True, "")
    assert not validate_result(qp, _result(x, obj, success=False))[0]
    assert not validate_result(qp, _result(np.full(qp.n, np.nan), obj))[0]
    assert not validate_result(qp, _result(x[:-1], obj))[0]
    bad = x.copy()
    bad[0] = qp.x_upper[0] + 1e-3
    assert not validate_result(qp, _result(bad, qp.objective(bad)))[0]
    assert not validate_result(qp, _result(x, obj + 1e-3 * (1 + abs(obj))))[0]
    assert not validate_result(qp, _result(x, float("nan")))[0]


@pytest.mark.parametrize("change", [
    dict(H=np.eye(3)), dict(lower=np.full(5, 1.0), upper=np.full(5, 0.0)), dict(soft_quadratic=np.zeros(5)),
    dict(soft_linear=np.full(5, -1.0)), dict(x_lower=np.ones(6), x_upper=np.zeros(6)), dict(f=np.zeros((6, 1))),
])
def test_soft_qp_rejects_inconsistent_data(change: dict) -> None:
    qp = random_qp(np.random.default_rng(0))
    fields = dict(H=qp.H, f=qp.f, A=qp.A, lower=qp.lower, upper=qp.upper, x_lower=qp.x_lower, x_upper=qp.x_upper,
                  soft_linear=qp.soft_linear, soft_quadratic=qp.soft_quadratic)
    fields.update(change)
    with pytest.raises(ValueError):
        SoftQP(**fields)


def test_make_backend_rejects_unknown_names() -> None:
    with pytest.raises(ValueError, match="unknown QP backend"):
        make_backend("gurobi")


def test_daqp_backend_reports_failure_instead_of_raising() -> None:
    """A non-convex H makes DAQP fail; the backend returns success=False and validation rejects it."""
    qp = random_qp(np.random.default_rng(4))
    bad = SoftQP(H=-qp.H, f=qp.f, A=qp.A, lower=qp.lower, upper=qp.upper, x_lower=qp.x_lower, x_upper=qp.x_upper,
                 soft_linear=qp.soft_linear, soft_quadratic=qp.soft_quadratic)
    r = DAQPBackend().solve(bad)
    assert not r.success
    assert not validate_result(bad, r)[0]


def test_daqp_settings_reach_the_solver() -> None:
    """Settings given to the backend are applied to DAQP's workspace (an iteration limit of 1 must bite)."""
    qp = random_qp(np.random.default_rng(7), n=12, m=10)
    assert DAQPBackend().solve(qp).iterations > 1
    limited = DAQPBackend(iter_limit=1).solve(qp)
    assert not limited.success and limited.status == "iteration_limit"
    backend = DAQPBackend(primal_tol=1e-10)
    backend.solve(qp)
    assert backend._model.settings["primal_tol"] == 1e-10
