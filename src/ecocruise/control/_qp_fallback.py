"""The fallback QP backends: a dense interior-point method on the slack form (scipy), SLSQP and quadprog.

:mod:`ecocruise.control` holds the soft QP, its validation and the primary backend (DAQP); this module holds the
backends a failing DAQP solve falls back to (:class:`ScipyBackend`, the default fallback) and the references the
tests compare against (:class:`SLSQPBackend`, :class:`QuadprogBackend`). All three solve the explicit
slack-augmented form of a :class:`~ecocruise.control.SoftQP` (:class:`_SlackQP`), which is why they sit together and
apart from the DAQP path that every MPC step takes. :func:`make_backend` builds any backend, DAQP included, by
name.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy import linalg, optimize

from .._blas import single_threaded_blas
from ._qp import DAQPBackend, QPBackend, QPResult, SoftQP, _failure

__all__ = ["ScipyBackend", "SLSQPBackend", "QuadprogBackend", "BACKEND_NAMES", "make_backend"]


@dataclass(frozen=True)
class _SlackQP:
    """Slack-augmented form ``min 1/2 z'Gz + g'z  s.t.  C z >= d`` of a :class:`SoftQP`, ``z = [x, sl, su]``."""

    G: np.ndarray
    g: np.ndarray
    C: np.ndarray
    d: np.ndarray
    n: int
    m: int


def _slack_form(qp: SoftQP) -> _SlackQP:
    n, m = qp.n, qp.m
    nz = n + 2 * m
    G = np.zeros((nz, nz))
    G[:n, :n] = qp.H
    idx = np.arange(n, nz)
    G[idx, idx] = np.concatenate([qp.soft_quadratic, qp.soft_quadratic])
    g = np.concatenate([qp.f, qp.soft_linear, qp.soft_linear])
    eye_n, eye_m, zero_nm = np.eye(n), np.eye(m), np.zeros((n, m))
    zero_mm = np.zeros((m, m))
    C = np.block([
        [eye_n, zero_nm, zero_nm],            # x >= x_lower
        [-eye_n, zero_nm, zero_nm],           # -x >= -x_upper
        [qp.A, eye_m, zero_mm],               # A x + sl >= lower
        [-qp.A, zero_mm, eye_m],              # -A x + su >= -upper
        [np.zeros((2 * m, n)), np.eye(2 * m)],  # sl, su >= 0
    ])
    d = np.concatenate([qp.x_lower, -qp.x_upper, qp.lower, -qp.upper, np.zeros(2 * m)])
    return _SlackQP(G=G, g=g, C=C, d=d, n=n, m=m)


def _slack_start(qp: SoftQP, x0: np.ndarray | None) -> np.ndarray:
    """A feasible start of the slack form: ``x0`` clipped to the bounds, slacks at the violations."""
    x = np.zeros(qp.n) if x0 is None else np.asarray(x0, dtype=float)
    x = np.clip(np.where(np.isfinite(x), x, 0.0), qp.x_lower, qp.x_upper)
    sl, su = qp.violations(x)
    return np.concatenate([x, sl, su])


class ScipyBackend:
    """Dense primal-dual interior-point method with an active-set polish, on scipy.linalg: the fallback.

    Parameters
    ----------
    tol : IPM tolerance on the scaled primal and dual residuals and on the complementarity gap
    max_iter : IPM iteration limit
    kkt_tol : tolerance of the final optimality check (primal feasibility, multiplier signs, stationarity)

    Notes
    -----
    Mehrotra predictor-corrector for ``min 1/2 z'Gz + g'z s.t. C z - t = d, t >= 0`` (the slack form
    ``z = [x, sl, su]`` of the module docstring, ``C`` stacking the simple bounds, both sides of every
    row and ``sl, su >= 0``). Each iteration solves the normal equations ``(G + C' (Y/T) C) dz = rhs``
    by a Cholesky factorization (``scipy.linalg.cho_factor``), with a tiny diagonal shift if the
    factorization breaks down near the solution. Once every complementarity product ``t_i y_i`` is
    below 1e-5 each iterate is *polished*: the constraints with ``y > t`` are taken as the active set,
    the equality-constrained KKT system on that set is solved directly, and the first polished point
    that passes the optimality check (primal feasibility, ``y >= 0``, stationarity, complementarity,
    all to ``kkt_tol`` times the data scale) is returned; failing that, the IPM point if it passes the
    check. The polish makes the answer exact to rounding (the active-set solution DAQP returns).

    It needs nothing beyond numpy and scipy, has no warm start and is much slower than DAQP (tens of ms
    for N = 60), which is acceptable for a fallback. ``scipy.optimize.minimize`` was measured as the
    alternative on the N = 60 LMPC: SLSQP takes 0.3-0.8 s and stops with torque errors up to 4e-4 of
    the scale (exit mode 8), trust-constr converges but takes about a minute, hence this method.
    Multipliers are reported in the module's convention.
    """

    name = "scipy"

    def __init__(self, tol: float = 1e-9, max_iter: int = 100, kkt_tol: float = 1e-8) -> None:
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.kkt_tol = float(kkt_tol)

    def solve(self, qp: SoftQP) -> QPResult:
        """Solve ``qp`` from a default interior start, polishing on the identified active set."""
        t0 = time.perf_counter()
        try:
            sq = _slack_form(qp)
            with single_threaded_blas():
                z, y, iters, ok, message = _interior_point(sq, _slack_start(qp, None), self.tol, self.max_iter,
                                                           self.kkt_tol)
        except (np.linalg.LinAlgError, ValueError) as exc:
            return _failure(qp.n, self.name, "exception", time.perf_counter() - t0, message=repr(exc))
        elapsed = time.perf_counter() - t0
        n, m = qp.n, qp.m
        x = z[:n].copy()
        viol = qp.violations(x)
        status = ("soft_optimal" if max(viol[0].max(initial=0), viol[1].max(initial=0)) > 1e-9 else "optimal") \
            if ok else "not_converged"
        return QPResult(x=x, objective=qp.objective(x) if ok else float("nan"), status=status, iterations=iters,
                        solve_time_s=elapsed, backend=self.name, success=ok, exitflag=1 if ok else -4,
                        dual_bounds=y[n:2 * n] - y[:n], dual_rows=y[2 * n + m:2 * n + 2 * m] - y[2 * n:2 * n + m],
                        message=message)


def _interior_point(sq: _SlackQP, z0: np.ndarray, tol: float, max_iter: int,
                    kkt_tol: float) -> tuple[np.ndarray, np.ndarray, int, bool, str]:
    """Mehrotra predictor-corrector for the slack form ``min 1/2 z'Gz + g'z s.t. C z >= d``.

    Returns ``(z, y, iterations, ok, message)``. Once the largest complementarity product is below
    ``POLISH_START`` every iterate is polished (:func:`_polish`) and the first polished point that passes
    :func:`_kkt_ok` is returned; otherwise the IPM point is returned if it passes that check.
    """
    G, g, C, d = sq.G, sq.g, sq.C, sq.d
    nc = C.shape[0]
    z = z0.astype(float).copy()
    t = np.maximum(C @ z - d, 1.0)
    y = np.ones(nc)
    scale_d = 1.0 + np.linalg.norm(g, np.inf)
    scale_p = 1.0 + np.linalg.norm(d, np.inf)
    Ct = C.T
    it = 0
    extra = 0
    converged: tuple[np.ndarray, np.ndarray] | None = None
    for it in range(1, max_iter + 1):
        rd = G @ z + g - Ct @ y
        rp = C @ z - t - d
        gap = t * y
        if gap.max() < _POLISH_START:
            polished = _polish(sq, z, y, t, kkt_tol)
            if polished is not None:
                return polished[0], polished[1], it - 1, True, "polished on the active set"
        if (np.linalg.norm(rd, np.inf) <= tol * scale_d and np.linalg.norm(rp, np.inf) <= tol * scale_p
                and gap.max() <= tol):
            # Converged; weakly active constraints (y and t both tiny) may need a few more iterations
            # before the polish identifies them. Keep the first converged point in case they diverge.
            if converged is None:
                converged = (z.copy(), y.copy())
            extra += 1
            if extra > _EXTRA_ITERATIONS or gap.max() < 1e-15:
                break
        mu = float(gap.sum()) / nc
        normal = G + (Ct * (y / t)) @ C
        try:
            factor = linalg.cho_factor(normal, lower=False, check_finite=False)
        except np.linalg.LinAlgError:
            # Near the solution y/t spans many decades; a relative shift restores definiteness.
            normal[np.diag_indices_from(normal)] += 1e-12 * max(1.0, float(normal.diagonal().max()))
            try:
                factor = linalg.cho_factor(normal, lower=False, check_finite=False)
            except np.linalg.LinAlgError:
                break
        # Predictor (affine scaling), then the centred corrector.
        dz, dt, dy = _ipm_direction(C, factor, t, y, rd, rp, gap)
        alpha_aff = min(_step_to_boundary(t, dt), _step_to_boundary(y, dy))
        mu_aff = float((t + alpha_aff * dt) @ (y + alpha_aff * dy)) / nc
        sigma = (mu_aff / mu) ** 3 if mu > 0 else 0.0
        dz, dt, dy = _ipm_direction(C, factor, t, y, rd, rp, gap + dt * dy - sigma * mu)
        alpha = min(0.995 * min(_step_to_boundary(t, dt), _step_to_boundary(y, dy)), 1.0)
        z += alpha * dz
        t += alpha * dt
        y += alpha * dy
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(y)) and np.all(t > 0) and np.all(y > 0)):
            break
    for z_c, y_c in ([] if converged is None else [converged]) + [(z, y)]:
        if _kkt_ok(sq, z_c, y_c, kkt_tol):
            return z_c, y_c, it, True, "interior-point solution"
    return z, y, it, False, "no point passed the optimality check"


#: Largest complementarity product t*y at which the IPM starts polishing its iterates.
_POLISH_START = 1e-5
#: Iterations past the IPM tolerance spent on finding a polishable active set.
_EXTRA_ITERATIONS = 8


def _kkt_ok(sq: _SlackQP, z: np.ndarray, y: np.ndarray, tol: float) -> bool:
    """Optimality check of ``(z, y)`` for the slack form, with tolerances scaled by the data."""
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(y))):
        return False
    scale = 1.0 + max(float(np.abs(sq.g).max(initial=0.0)), float(np.abs(sq.d).max(initial=0.0)))
    slack = sq.C @ z - sq.d
    stationarity = sq.G @ z + sq.g - sq.C.T @ y
    return bool(slack.min() >= -tol * scale and y.min() >= -tol * scale
                and np.abs(stationarity).max() <= tol * scale
                and np.abs(slack * y).max() <= tol * scale)


def _polish(sq: _SlackQP, z: np.ndarray, y: np.ndarray, t: np.ndarray,
            tol: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Solve the KKT system on a guessed active set; None if no guess passes :func:`_kkt_ok`.

    Guesses: ``{y > t}`` (strictly complementary constraints), then that set plus the constraints with
    ``t`` below 1e-7 of the data scale (weakly active ones, whose multiplier tends to zero with ``t``).
    """
    scale = 1.0 + max(float(np.abs(sq.g).max(initial=0.0)), float(np.abs(sq.d).max(initial=0.0)))
    strict = y > t
    guesses = [strict, strict | (t < 1e-7 * scale)]
    nz = z.size
    for k, mask in enumerate(guesses):
        if k > 0 and np.array_equal(mask, guesses[0]):
            continue
        active = np.flatnonzero(mask)
        Ca = sq.C[active]
        kkt = np.block([[sq.G, -Ca.T], [Ca, np.zeros((active.size, active.size))]])
        rhs = np.concatenate([-sq.g, sq.d[active]])
        try:
            sol = np.linalg.solve(kkt, rhs)
        except np.linalg.LinAlgError:  # dependent active constraints: minimum-norm multipliers
            sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
        z_p = sol[:nz]
        y_p = np.zeros_like(y)
        y_p[active] = sol[nz:]
        if _kkt_ok(sq, z_p, y_p, tol):
            return z_p, y_p
    return None


def _ipm_direction(C: np.ndarray, factor: tuple, t: np.ndarray, y: np.ndarray, rd: np.ndarray, rp: np.ndarray,
                   rc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Newton step of the IPM: ``G dz - C'dy = -rd``, ``C dz - dt = -rp``, ``Y dt + T dy = -rc``."""
    dz = linalg.cho_solve(factor, -rd - C.T @ ((rc + y * rp) / t), check_finite=False)
    dt = C @ dz + rp
    dy = -(rc + y * dt) / t
    return dz, dt, dy


def _step_to_boundary(v: np.ndarray, dv: np.ndarray) -> float:
    """Largest ``alpha <= 1`` with ``v + alpha dv >= 0`` (v > 0)."""
    neg = dv < 0
    if not np.any(neg):
        return 1.0
    with np.errstate(over="ignore"):  # a denormal step component gives inf, i.e. no limit
        return float(min(1.0, np.min(v[neg] / -dv[neg])))


class SLSQPBackend:
    """Slack form solved with ``scipy.optimize.minimize(method="SLSQP")`` (for comparison only).

    Notes
    -----
    Slow (0.3-0.8 s for N = 60) and inaccurate on the LMPC (see :class:`ScipyBackend`); kept so that the
    measurement can be repeated. No multipliers.
    """

    name = "slsqp"

    def __init__(self, ftol: float = 1e-12, max_iter: int = 1000) -> None:
        self.ftol = float(ftol)
        self.max_iter = int(max_iter)

    def solve(self, qp: SoftQP) -> QPResult:
        """Solve ``qp`` with SLSQP from the clipped zero start."""
        t0 = time.perf_counter()
        try:
            sq = _slack_form(qp)
            G, g, C, d = sq.G, sq.g, sq.C, sq.d
            res = optimize.minimize(lambda z: float(0.5 * z @ (G @ z) + g @ z), _slack_start(qp, None),
                                    jac=lambda z: G @ z + g, method="SLSQP",
                                    constraints=[{"type": "ineq", "fun": lambda z: C @ z - d, "jac": lambda z: C}],
                                    options={"ftol": self.ftol, "maxiter": self.max_iter})
        except Exception as exc:
            return _failure(qp.n, self.name, "exception", time.perf_counter() - t0, message=repr(exc))
        x = np.asarray(res.x[:qp.n], dtype=float)
        ok = bool(res.success) and bool(np.all(np.isfinite(x)))
        return QPResult(x=x, objective=qp.objective(x) if ok else float("nan"),
                        status="optimal" if ok else f"slsqp_mode_{res.status}", iterations=int(res.nit),
                        solve_time_s=time.perf_counter() - t0, backend=self.name, success=ok,
                        exitflag=int(res.status), message=str(res.message))


class QuadprogBackend:
    """Slack-augmented QP solved with quadprog's Goldfarb-Idnani method (dev dependency; a reference).

    Notes
    -----
    quadprog solves ``min 1/2 z'Gz - a'z s.t. C'z >= b``; the slack form is strictly convex because
    ``H`` is positive definite and ``q > 0``. Multipliers are mapped to the module's convention.
    """

    name = "quadprog"

    def __init__(self) -> None:
        try:
            import quadprog
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ValueError("the quadprog backend needs the 'quadprog' package (pip install quadprog)") from exc
        self._quadprog = quadprog

    def solve(self, qp: SoftQP) -> QPResult:
        """Solve ``qp`` exactly (active-set, no warm start)."""
        t0 = time.perf_counter()
        try:
            sq = _slack_form(qp)
            z, fval, _, iters, lagr, _ = self._quadprog.solve_qp(sq.G, -sq.g, sq.C.T, sq.d)
        except Exception as exc:  # quadprog raises ValueError on infeasible or non-convex input
            return _failure(qp.n, self.name, "exception", time.perf_counter() - t0, message=repr(exc))
        elapsed = time.perf_counter() - t0
        n, m = qp.n, qp.m
        x = np.asarray(z[:n], dtype=float)
        # quadprog's multipliers are >= 0 for C z >= d; map bound pairs and row pairs to signed values.
        dual_bounds = lagr[n:2 * n] - lagr[:n]
        dual_rows = lagr[2 * n + m:2 * n + 2 * m] - lagr[2 * n:2 * n + m]
        viol = qp.violations(x)
        status = "soft_optimal" if max(viol[0].max(initial=0), viol[1].max(initial=0)) > 1e-9 else "optimal"
        return QPResult(x=x, objective=float(fval) + qp.constant, status=status, iterations=int(iters[0]),
                        solve_time_s=elapsed, backend=self.name, success=True, exitflag=1,
                        dual_bounds=dual_bounds, dual_rows=dual_rows)


#: Backend names accepted by :func:`make_backend`.
BACKEND_NAMES = ("daqp", "scipy", "slsqp", "quadprog")


def make_backend(name: str) -> QPBackend:
    """Create the backend called ``name`` (one of :data:`BACKEND_NAMES`)."""
    if name == "daqp":
        return DAQPBackend()
    if name == "scipy":
        return ScipyBackend()
    if name == "slsqp":
        return SLSQPBackend()
    if name == "quadprog":
        return QuadprogBackend()
    raise ValueError(f"unknown QP backend {name!r}; choose one of {BACKEND_NAMES}")
