"""The LMPC's quadratic program: condensation, the soft-constrained QP and its solver backends.

The LMPC of the paper (section 3, eqs. 5-6) is a convex QP. This module

* condenses it (:func:`condense`): the predicted speeds are eliminated through the prediction matrices
  ``dV = Sx*dV(1) + Su@dT + Sg@phi`` so that the only decision variables are the N torque deviations,
  scaled by ``torque_scale_nm`` for conditioning (``u = dT / torque_scale_nm``);
* states the resulting problem as a :class:`SoftQP`: a strictly convex quadratic objective, simple (hard)
  bounds on ``u`` and general two-sided rows ``A u in [lower, upper]`` that are *soft*, each side with an
  exact (L1) and a quadratic penalty on its violation;
* solves it with interchangeable backends behind :class:`QPBackend`: DAQP (default, native soft
  constraints), "scipy" (a dense interior-point method on the slack-augmented form built on
  scipy.linalg, the runtime fallback: scipy is a core dependency), SLSQP (scipy.optimize, for
  comparison) and quadprog (slack-augmented, a dev dependency used as an independent reference); the
  three slack-form backends live in :mod:`ecocruise.control` and are exported from here too;
* validates a solution (:func:`validate_result`) so that a failing backend is detected and replaced.

The soft-constraint formulation
-------------------------------
Every backend solves exactly the same problem (the inverse optimization rebuilds its KKT system)::

    min_{u, sl, su}  1/2 u'H u + f'u + c
                     + sum_i [ w_i (sl_i + su_i) + q_i/2 (sl_i^2 + su_i^2) ]
    s.t.             lower - sl <= A u <= upper + su,    sl >= 0,  su >= 0,
                     x_lower <= u <= x_upper                                   (hard)

with ``w = soft_linear`` and ``q = soft_quadratic`` per row. At the optimum the slacks equal the
violations, ``sl = max(0, lower - A u)``, ``su = max(0, A u - upper)``, so :meth:`SoftQP.objective`
evaluates the full objective from ``u`` alone. With the row multiplier ``lam_i`` (KKT of the problem
above, sign convention below) the slack is zero while ``|lam_i| <= w_i`` and ``(|lam_i| - w_i)/q_i``
beyond: the L1 part makes the penalty *exact*, i.e. a row that can be met is met and the solution is
that of the hard-constrained QP whenever that QP is feasible and its multipliers are below ``w``.
DAQP represents this natively (``sense`` bit 8 ``SOFT`` on the rows, per-row weights through
``Model.soft_weights`` with ``rho = 1/q`` and ``w``), the other backends with explicit slack variables.

Multiplier convention (all backends that report them): ``dual_bounds`` (n) and ``dual_rows`` (m) satisfy
the stationarity condition ``H u + f + dual_bounds + A' dual_rows = 0``; a multiplier is positive on an
active upper side and negative on an active lower side (DAQP's convention).

Relation to the paper's KKT system (eq. 10, variables ``x = [V(1..N+1), T(1..N)]``): the LMPC's rows are
the speeds V(2..N+1) in m/s, so ``dual_rows[j]`` is the multiplier of the speed bound on V(j+2) (the
paper's ``q_j`` of the active side, with the sign above); the simple bounds are on ``u = dT / s``, so
the multiplier of a torque bound in the paper's units [per Nm] is ``dual_bounds / s``. The condensed
objective adds ``regularization * |u|^2`` to eq. 5 (``CondensedLMPC`` Notes) and, for a violated row,
the penalty above; the equality multipliers ``p_i`` of eq. 10 are eliminated by the condensation.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from ..model import LinearModel

__all__ = [
    "SoftQP",
    "QPResult",
    "QPBackend",
    "DAQPBackend",
    "validate_result",
    "checked_objective",
    "PredictionMatrices",
    "prediction_matrices",
    "CondensedLMPC",
    "condense",
]

# ---------------------------------------------------------------------------------------------------
# The problem and its result
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SoftQP:
    """A strictly convex QP with hard simple bounds and soft general rows (see the module docstring).

    Parameters
    ----------
    H : (n, n) symmetric positive definite Hessian
    f : (n,) linear term
    A : (m, n) row matrix
    lower, upper : (m,) row bounds, ``lower <= upper`` (finite)
    x_lower, x_upper : (n,) simple (hard) bounds on the variables
    soft_linear : (m,) exact-penalty (L1) weight ``w`` of each row's violation [objective per row unit]
    soft_quadratic : (m,) quadratic weight ``q`` of each row's violation [objective per row unit^2], > 0
    constant : constant term ``c`` of the objective

    Notes
    -----
    The arrays are used as given (no copies): the LMPC hands over read-only cached arrays, and the DAQP
    backend skips re-sending ``H``, the simple bounds and the weights when it receives the very same array
    objects again.

    A QP assembled by a condensed MPC may carry that MPC's structure (an object with ``row_values(x)`` and
    ``hessian_product(x)``: ``A x`` and ``H x`` from the block structure of its own ``A`` and ``H``, equal to
    the dense products up to rounding), so that the validation of every step does not stream the dense
    matrices through the cache; :meth:`objective`, :meth:`penalty` and :meth:`violations` use them. A
    structure that also has ``objective(qp, x)`` evaluates the whole objective itself (the eco QP's takes one
    matrix product where ``A x`` and ``H x`` take two), equal to the dense one up to rounding.
    Only the assembling code attaches it (:func:`_soft_qp_unchecked`); a QP made by the constructor or by
    ``dataclasses.replace`` has none and uses the dense products.
    """

    H: np.ndarray
    f: np.ndarray
    A: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    x_lower: np.ndarray
    x_upper: np.ndarray
    soft_linear: np.ndarray
    soft_quadratic: np.ndarray
    constant: float = 0.0

    def __post_init__(self) -> None:
        for name in ("H", "f", "A", "lower", "upper", "x_lower", "x_upper", "soft_linear", "soft_quadratic"):
            # asarray keeps float64 arrays as they are (the DAQP backend relies on their identity).
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=float))
        object.__setattr__(self, "constant", float(self.constant))
        if self.f.ndim != 1 or self.A.ndim != 2:
            raise ValueError(f"f must be 1-D and A 2-D, got shapes {self.f.shape} and {self.A.shape}")
        n = self.f.shape[0]
        m = self.A.shape[0]
        if self.H.shape != (n, n):
            raise ValueError(f"H must be (n, n) and f (n,), got {self.H.shape} and {self.f.shape}")
        if self.A.shape[1] != n:
            raise ValueError(f"A must be (m, {n}), got {self.A.shape}")
        for name, size in (("lower", m), ("upper", m), ("x_lower", n), ("x_upper", n),
                           ("soft_linear", m), ("soft_quadratic", m)):
            if getattr(self, name).shape != (size,):
                raise ValueError(f"{name} must have shape ({size},), got {getattr(self, name).shape}")
        if not (np.all(np.isfinite(self.H)) and np.all(np.isfinite(self.f)) and np.all(np.isfinite(self.A))):
            raise ValueError("H, f and A must be finite")
        if np.any(self.lower > self.upper) or np.any(self.x_lower > self.x_upper):
            raise ValueError("row and variable bounds must satisfy lower <= upper")
        if np.any(self.soft_quadratic <= 0) or np.any(self.soft_linear < 0):
            raise ValueError("soft_quadratic must be > 0 and soft_linear >= 0")

    #: The assembling MPC's structure (class Notes); None: the dense products. Not a dataclass field.
    _structure = None

    @property
    def n(self) -> int:
        """Number of variables."""
        return int(self.f.shape[0])

    @property
    def m(self) -> int:
        """Number of soft rows."""
        return int(self.A.shape[0])

    def row_values(self, x: ArrayLike) -> np.ndarray:
        """``A x`` (m,)."""
        x = np.asarray(x, dtype=float)
        return self.A @ x if self._structure is None else self._structure.row_values(x)

    def hessian_product(self, x: ArrayLike) -> np.ndarray:
        """``H x`` (n,)."""
        x = np.asarray(x, dtype=float)
        return self.H @ x if self._structure is None else self._structure.hessian_product(x)

    def violations(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Row violations ``(sl, su) = (max(0, lower - A x), max(0, A x - upper))``: the optimal slacks."""
        ax = self.row_values(x)
        return np.maximum(self.lower - ax, 0.0), np.maximum(ax - self.upper, 0.0)

    def penalty(self, x: ArrayLike) -> float:
        """Soft-constraint penalty ``sum w*(sl+su) + q/2*(sl^2+su^2)`` at ``x``."""
        return self.penalty_of_rows(self.row_values(x))

    def penalty_of_rows(self, ax: np.ndarray) -> float:
        """:meth:`penalty` from the row values ``ax = A x`` (m,)."""
        # At most one side of a row is violated (lower <= upper), so sl + su is the larger excess if positive:
        # one array instead of the two of violations() (the validation evaluates this at every step).
        s = np.maximum(self.lower - ax, ax - self.upper)
        np.maximum(s, 0.0, out=s)
        return float(self.soft_linear @ s + 0.5 * (self.soft_quadratic @ (s * s)))

    def quadratic_objective(self, x: ArrayLike) -> float:
        """``1/2 x'Hx + f'x + c``, the objective without the soft penalty."""
        x = np.asarray(x, dtype=float)
        return float(x @ (0.5 * self.hessian_product(x) + self.f)) + self.constant

    def objective(self, x: ArrayLike) -> float:
        """Full objective (quadratic part plus soft penalty) at ``x``, slacks at their optimum."""
        x = np.asarray(x, dtype=float)
        structure = self._structure
        if structure is not None and hasattr(structure, "objective"):
            return structure.objective(self, x)
        return self.quadratic_objective(x) + self.penalty(x)


def _soft_qp_unchecked(**fields: object) -> SoftQP:
    """A :class:`SoftQP` without the ``__post_init__`` checks (for data that is valid by construction).

    ``_structure`` may be among ``fields``: the assembling MPC's products ``A x`` and ``H x`` (class Notes).
    """
    return _frozen_record(SoftQP, fields)


def _frozen_record(cls: type, fields: dict[str, object]) -> Any:
    """An instance of the frozen dataclass ``cls`` with ``fields``, without its ``__init__`` (every step's
    records: a frozen dataclass keeps its fields in the instance ``__dict__``, so one update replaces a
    ``__setattr__`` per field). Only for fields that are complete and valid by construction."""
    record = object.__new__(cls)
    record.__dict__.update(fields)
    return record


@dataclass(frozen=True)
class QPResult:
    """Outcome of one QP solve.

    Attributes
    ----------
    x : (n,) solution (NaN-filled when the backend returned nothing usable)
    objective : full objective at ``x`` as reported by the backend (plus the problem's constant)
    status : "optimal", "soft_optimal" (a soft row is violated) or a failure name
    iterations : solver iterations
    solve_time_s : wall time of the backend call [s]
    backend : backend name
    success : the backend claims an optimum (before :func:`validate_result`)
    exitflag : the backend's raw exit code
    dual_bounds, dual_rows : multipliers (module docstring convention) or None where not available
    message : human-readable detail
    """

    x: np.ndarray
    objective: float
    status: str
    iterations: int
    solve_time_s: float
    backend: str
    success: bool
    exitflag: int = 0
    dual_bounds: np.ndarray | None = None
    dual_rows: np.ndarray | None = None
    message: str = ""


def _failure(n: int, backend: str, status: str, t: float, exitflag: int = -99, message: str = "") -> QPResult:
    return QPResult(x=np.full(n, np.nan), objective=float("nan"), status=status, iterations=0, solve_time_s=t,
                    backend=backend, success=False, exitflag=exitflag, message=message)


def validate_result(qp: SoftQP, result: QPResult, bound_tol: float = 1e-6,
                    objective_rtol: float = 1e-6) -> tuple[bool, str]:
    """Check that a backend's answer is usable: success flag, finite, within bounds, objective consistent.

    Parameters
    ----------
    qp : the problem that was solved
    result : the backend's answer
    bound_tol : tolerance on the simple bounds, in the units of ``x``
    objective_rtol : relative tolerance between the reported objective and :meth:`SoftQP.objective`
        (relative to ``1 + |objective|``)

    Returns
    -------
    (ok, reason) : reason is empty when ok
    """
    ok, reason, _ = checked_objective(qp, result, bound_tol, objective_rtol)
    return ok, reason


def checked_objective(qp: SoftQP, result: QPResult, bound_tol: float = 1e-6,
                      objective_rtol: float = 1e-6) -> tuple[bool, str, float]:
    """:func:`validate_result` that also returns the recomputed objective at ``result.x`` (NaN if unusable)."""
    x = result.x
    nan = float("nan")
    if not result.success:
        return False, f"backend reported {result.status} (exitflag {result.exitflag})", nan
    if x.shape != (qp.n,):
        return False, "solution is not a finite vector of the right size", nan
    # One pass for finiteness and the bounds (it runs every step): NaN propagates through np.maximum and an
    # infinite entry exceeds a bound, so "not worst <= bound_tol" is exactly "not finite or out of bounds".
    worst = float(np.maximum.reduce(np.maximum(qp.x_lower - x, x - qp.x_upper)))
    if not worst <= bound_tol:
        if not np.isfinite(x).all():
            return False, "solution is not a finite vector of the right size", nan
        return False, f"solution violates the hard bounds by {worst:.3g}", nan
    obj = qp.objective(x)
    if not math.isfinite(result.objective) or abs(result.objective - obj) > objective_rtol * (1.0 + abs(obj)):
        return False, f"reported objective {result.objective!r} differs from the recomputed {obj!r}", obj
    return True, "", obj


# ---------------------------------------------------------------------------------------------------
# Backends
# ---------------------------------------------------------------------------------------------------


@runtime_checkable
class QPBackend(Protocol):
    """A QP solver for :class:`SoftQP`. Stateful backends (warm starts) keep their state between calls."""

    name: str

    def solve(self, qp: SoftQP) -> QPResult:
        """Solve ``qp``; never raises for a numerical failure (returns ``success=False`` instead)."""
        ...


#: DAQP exit flags (daqp/include/constants.h).
_DAQP_EXITFLAGS = {1: "optimal", 2: "soft_optimal", -1: "infeasible", -2: "cycling", -3: "unbounded",
                   -4: "iteration_limit", -5: "nonconvex", -6: "overdetermined_initial_active_set",
                   -7: "time_limit"}

#: DAQP's constraint-sense bit for a soft constraint.
DAQP_SOFT = 8


class DAQPBackend:
    """DAQP dual active-set solver with native soft rows, set up once and updated in place.

    Parameters
    ----------
    settings : DAQP settings (``primal_tol``, ``iter_limit``, ...) applied to the workspace

    Notes
    -----
    The first solve (or one with new dimensions) runs ``Model.setup`` with the simple bounds as hard
    constraints (sense 0) and the rows as soft (sense 8), then sets the per-row weights with
    ``Model.soft_weights(rho_l=rho_u=1/q, w_l=w_u=w)`` (DAQP's quadratic weight is reciprocal). Later
    solves call ``Model.update`` with ``f`` and the bounds, plus ``H`` and the weights only when they
    are new array objects; DAQP then warm-starts from the previous active set. After a failed solve the
    workspace is set up afresh at the next call so that no bad active set is inherited.
    """

    name = "daqp"

    def __init__(self, **settings: float) -> None:
        import daqp  # core dependency; imported here so that a broken install fails where it is used

        self._daqp = daqp
        self._settings = dict(settings)
        self._model = None
        self._dims: tuple[int, int] | None = None
        # Identity of the last H, A and weights seen, to skip re-sending unchanged data.
        self._last_H: np.ndarray | None = None
        self._last_A: np.ndarray | None = None
        self._weights: tuple[np.ndarray, np.ndarray] | None = None
        self._last_bounds: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
        # Owned, writable buffers handed to DAQP (it needs writable memory and may keep pointers to it).
        self._buf: dict[str, np.ndarray] = {}

    def reset(self) -> None:
        """Forget the workspace: the next solve sets DAQP up from scratch (cold start)."""
        self._model = None
        self._dims = None
        self._last_H = None
        self._last_A = None
        self._weights = None
        self._last_bounds = (None, None)

    def _fill(self, qp: SoftQP) -> None:
        # Slice assignment copies as np.copyto does, without its Python-level dispatch (it runs every step).
        n = qp.f.shape[0]
        b = self._buf
        b["f"][:] = qp.f
        b["bupper"][n:] = qp.upper
        b["blower"][n:] = qp.lower
        # The MPCs hand over the same cached arrays of simple bounds at every step of a set point.
        if qp.x_lower is not self._last_bounds[0] or qp.x_upper is not self._last_bounds[1]:
            b["bupper"][:n] = qp.x_upper
            b["blower"][:n] = qp.x_lower
            self._last_bounds = (qp.x_lower, qp.x_upper)

    def _setup(self, qp: SoftQP) -> int:
        n, m = qp.n, qp.m
        self._buf = {"H": np.array(qp.H, dtype=float, order="C"), "A": np.array(qp.A, dtype=float, order="C"),
                     "f": np.empty(n), "bupper": np.empty(n + m), "blower": np.empty(n + m),
                     "sense": np.concatenate([np.zeros(n, dtype=np.intc), np.full(m, DAQP_SOFT, dtype=np.intc)])}
        self._last_bounds = (None, None)
        self._fill(qp)
        b = self._buf
        model = self._daqp.Model()
        exitflag, _ = model.setup(b["H"], b["f"], b["A"], b["bupper"], b["blower"], b["sense"])
        if exitflag < 0:
            return int(exitflag)
        if self._settings:
            # Model.settings is a property: item assignment would change a copy, assignment updates the keys given.
            model.settings = dict(self._settings)
        self._model = model
        self._dims = (n, m)
        self._last_H, self._last_A = qp.H, qp.A
        self._weights = None
        return 1

    def _set_weights(self, qp: SoftQP) -> None:
        # One entry per constraint, simple bounds first; zeros there (those are hard).
        zeros = np.zeros(qp.n)
        rho = np.concatenate([zeros, 1.0 / qp.soft_quadratic])
        w = np.concatenate([zeros, qp.soft_linear])
        self._buf["rho"], self._buf["w"] = rho, w
        self._model.soft_weights(rho_l=rho, rho_u=rho, w_l=w, w_u=w)
        self._weights = (qp.soft_linear, qp.soft_quadratic)

    def solve(self, qp: SoftQP) -> QPResult:
        """Solve ``qp`` with DAQP (warm-started from the previous call when the dimensions agree)."""
        t0 = time.perf_counter()
        n, m = qp.f.shape[0], qp.A.shape[0]
        try:
            if self._model is None or self._dims != (n, m):
                flag = self._setup(qp)
                if flag < 0:
                    self.reset()
                    return _failure(qp.n, self.name, _DAQP_EXITFLAGS.get(flag, f"setup_{flag}"),
                                    time.perf_counter() - t0, flag, "DAQP setup failed")
            else:
                self._fill(qp)
                b = self._buf
                if qp.H is self._last_H and qp.A is self._last_A:  # every step of a set point
                    flag = self._model.update(f=b["f"], bupper=b["bupper"], blower=b["blower"])
                else:
                    kwargs = {}
                    if qp.H is not self._last_H:
                        np.copyto(b["H"], qp.H)
                        kwargs["H"] = b["H"]
                        self._last_H = qp.H
                    if qp.A is not self._last_A:
                        np.copyto(b["A"], qp.A)
                        kwargs["A"] = b["A"]
                        self._last_A = qp.A
                    flag = self._model.update(f=b["f"], bupper=b["bupper"], blower=b["blower"], **kwargs)
                if flag is not None and flag < 0:
                    self.reset()
                    return _failure(qp.n, self.name, f"update_{flag}", time.perf_counter() - t0, int(flag),
                                    "DAQP update failed")
            if self._weights is None or self._weights[0] is not qp.soft_linear \
                    or self._weights[1] is not qp.soft_quadratic:
                self._set_weights(qp)
            x, fval, exitflag, info = self._model.solve()
        except Exception as exc:  # a crashing native solver must not crash a run
            self.reset()
            return _failure(qp.n, self.name, "exception", time.perf_counter() - t0, message=repr(exc))
        elapsed = time.perf_counter() - t0
        exitflag = int(exitflag)
        status = _DAQP_EXITFLAGS.get(exitflag, f"exitflag_{exitflag}")
        success = exitflag in (1, 2)
        if not success:
            self.reset()
        lam = info.get("lam")
        lam = np.full(n + m, np.nan) if lam is None else np.asarray(lam, dtype=float)
        # Model.solve returns fresh copies of x and lam (not views of its workspace): no copies needed here.
        return _frozen_record(QPResult, dict(
            x=np.asarray(x, dtype=float), objective=float(fval) + qp.constant, status=status,
            iterations=int(info.get("iterations", 0)), solve_time_s=elapsed, backend=self.name, success=success,
            exitflag=exitflag, dual_bounds=lam[:n], dual_rows=lam[n:], message=""))


# ---------------------------------------------------------------------------------------------------
# Condensation of the LMPC (paper eqs. 5-6)
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PredictionMatrices:
    """Speed prediction of the linear model over the horizon, in deviation variables.

    ``dV = sx*dV(1) + su @ dT + sg @ phi`` with ``dV = [dV(1), ..., dV(N+1)]`` (N+1 rows),
    ``dT = [dT(1), ..., dT(N)]`` and ``phi = [phi(1), ..., phi(N)]``.

    Attributes
    ----------
    sx : (N+1,) ``a^(k-1)`` [-]
    su : (N+1, N) ``a^(k-1-j) b1`` for ``j < k`` (row k, column j, 1-based), else 0 [m/s per Nm]
    sg : (N+1, N) same with ``b2`` [m/s per unit grade]
    """

    sx: np.ndarray
    su: np.ndarray
    sg: np.ndarray

    @property
    def horizon(self) -> int:
        """N."""
        return int(self.su.shape[1])


def prediction_matrices(a: float, b1: float, b2: float, horizon: int) -> PredictionMatrices:
    """Prediction matrices of ``dV(k+1) = a dV(k) + b1 dT(k) + b2 phi(k)`` (paper eq. 6a) over N steps.

    Parameters
    ----------
    a : [-]; b1 : [m/s per Nm]; b2 : [m/s per unit grade]
    horizon : N >= 1
    """
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    powers = a ** np.arange(horizon + 1, dtype=float)
    k = np.arange(horizon + 1)[:, None]
    j = np.arange(horizon)[None, :]
    lag = k - 1 - j
    impulse = np.where(lag >= 0, powers[np.clip(lag, 0, horizon)], 0.0)
    return PredictionMatrices(sx=powers, su=b1 * impulse, sg=b2 * impulse)


class LinearizedAt:
    """The linearization point of a condensed MPC holding its ``model``, a :class:`~ecocruise.model.LinearModel`."""

    @property
    def v0_mps(self) -> float:
        """Linearization speed V0 [m/s]."""
        return self.model.v0_mps  # type: ignore[attr-defined]

    @property
    def torque0_nm(self) -> float:
        """Linearization torque T0 [Nm]."""
        return self.model.torque0_nm  # type: ignore[attr-defined]


@dataclass(frozen=True, eq=False)
class CondensedLMPC(LinearizedAt):
    """The LMPC of paper eqs. 5-6 condensed to a QP in the scaled torque deviations.

    Build with :func:`condense`. Decision variables ``u = dT / s`` with ``s = torque_scale_nm``;
    ``T(k) = T0 + s u(k)`` [Nm], ``V(k) = V0 + dV(k)`` [m/s] with ``(V0, T0)`` the linearization point.

    Attributes
    ----------
    model : the linear model (eq. 6a and the fuel fit)
    horizon : N
    torque_scale_nm : s [Nm]
    terminal_weight : weight of the optional terminal term [1/(m/s)^2 objective units]
    regularization : Tikhonov weight on ``u`` (keeps the Hessian definite for gamma = 0)
    prediction : :class:`PredictionMatrices`
    fuel_matrix : (N, N) ``F = c1 su[:N] + c2 I``, so that ``mf* = e + F dT`` [kg/h per Nm]
    mean_row : (N,) ``su' 1/(N+1)``: sensitivity of the mean predicted speed to ``dT`` [m/s per Nm]
    hessian_track, hessian_fuel : (N, N) ``H = hessian_track + gamma * hessian_fuel`` in ``u``
    row_matrix : (N, N) ``A = s su[1:]``: rows are the speeds V(2..N+1) [m/s per unit u]

    Notes
    -----
    The objective (eq. 5 with the mean over the N+1 predicted speeds as in eq. 11, plus the optional
    terminal term and the regularization) is::

        J = gamma * sum_{k=1..N} mf*(k)^2 + (Vref - mean_{k=1..N+1} V(k))^2
            + terminal_weight * (V(N+1) - Vref)^2 + regularization * |u|^2

    with ``mf*(k) = c0 + c1 dV(k) + c2 dT(k)`` [kg/h, absolute] (fuel fit of :func:`vehicle.linearize`).
    Writing ``mf* = F dT + e``, ``Vref - mean V = r0 - mean_row' dT`` and
    ``V(N+1) - Vref = t0 + su[N] dT`` gives ``J = 1/2 u'Hu + f'u + c`` with::

        H = 2 s^2 (gamma F'F + g g' + tw h h') + 2 reg I          (g = mean_row, h = su[N])
        f = 2 s (gamma F'e - r0 g + tw t0 h)
        c = gamma e'e + r0^2 + tw t0^2

    The speed bounds of eq. 6c apply to V(2..N+1) (V(1) is the measured initial speed, eq. 6b) as soft
    rows ``A u in [Vmin - V0 - o, Vmax - V0 - o]`` with ``o = sx[1:] dV(1) + sg[1:] phi``; the torque
    bounds of eq. 6d are hard simple bounds ``u in [(Tmin - T0)/s, (Tmax - T0)/s]``.
    """

    model: LinearModel
    horizon: int
    torque_scale_nm: float
    terminal_weight: float
    regularization: float
    prediction: PredictionMatrices
    fuel_matrix: np.ndarray
    mean_row: np.ndarray
    hessian_track: np.ndarray
    hessian_fuel: np.ndarray
    row_matrix: np.ndarray
    # Precomputed for the per-step terms: [sg; F' sg[:N]] (one matvec with the grades), F'1, F' sx[:N],
    # and the torque bounds' offset.
    _grade_stack: np.ndarray = field(repr=False)
    _ft_ones: np.ndarray = field(repr=False)
    _ft_sx: np.ndarray = field(repr=False)

    def hessian(self, gamma: float) -> np.ndarray:
        """``H(gamma) = hessian_track + gamma * hessian_fuel`` (a new array)."""
        return self.hessian_track + gamma * self.hessian_fuel

    def free_response(self, v1_mps: float, grade: ArrayLike) -> np.ndarray:
        """Speed deviations dV(1..N+1) [m/s] with ``dT = 0``: ``sx dV(1) + sg phi``."""
        return self.prediction.sx * (v1_mps - self.v0_mps) + self.prediction.sg @ np.asarray(grade, dtype=float)

    def _terms(self, v1_mps: float, grade: np.ndarray, gamma: float, v_ref_mps: float,
               v_min_mps: float, v_max_mps: float) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
        """``f``, ``c`` and the row bounds of one step (class Notes)."""
        m = self.model
        n = self.horizon
        s = self.torque_scale_nm
        dv1 = v1_mps - m.v0_mps
        pg = self._grade_stack @ grade
        free = self.prediction.sx * dv1 + pg[:n + 1]
        e = m.c0 + m.c1 * free[:n]
        ft_e = m.c0 * self._ft_ones + m.c1 * (self._ft_sx * dv1 + pg[n + 1:])
        r0 = (v_ref_mps - m.v0_mps) - float(free.mean())
        f = (2.0 * s * gamma) * ft_e - (2.0 * s * r0) * self.mean_row
        c = gamma * float(e @ e) + r0 * r0
        if self.terminal_weight > 0.0:
            t0 = (m.v0_mps - v_ref_mps) + float(free[-1])
            f += (2.0 * s * self.terminal_weight * t0) * self.prediction.su[-1]
            c += self.terminal_weight * t0 * t0
        base = m.v0_mps + free[1:]
        return f, c, v_min_mps - base, v_max_mps - base

    def linear_term(self, v1_mps: float, grade: ArrayLike, gamma: float,
                    v_ref_mps: float) -> tuple[np.ndarray, float]:
        """Linear term ``f`` (N,) and constant ``c`` of the objective in ``u`` (class Notes)."""
        f, c, _, _ = self._terms(v1_mps, np.asarray(grade, dtype=float), gamma, v_ref_mps, 0.0, 0.0)
        return f, c

    def row_bounds(self, v1_mps: float, grade: ArrayLike, v_min_mps: float,
                   v_max_mps: float) -> tuple[np.ndarray, np.ndarray]:
        """Soft row bounds on ``A u`` for ``v_min_mps <= V(k) <= v_max_mps``, k = 2..N+1 [m/s]."""
        base = self.v0_mps + self.free_response(v1_mps, grade)[1:]
        return v_min_mps - base, v_max_mps - base

    def torque_bounds_u(self, torque_min_nm: float, torque_max_nm: float) -> tuple[np.ndarray, np.ndarray]:
        """Simple bounds on ``u`` for ``torque_min_nm <= T(k) <= torque_max_nm``."""
        s = self.torque_scale_nm
        t0 = self.torque0_nm
        return (np.full(self.horizon, (torque_min_nm - t0) / s), np.full(self.horizon, (torque_max_nm - t0) / s))

    def build(self, v1_mps: float, grade: ArrayLike, gamma: float, v_ref_mps: float, v_min_mps: float,
              v_max_mps: float, torque_min_nm: float, torque_max_nm: float, soft_linear: np.ndarray,
              soft_quadratic: np.ndarray, hessian: np.ndarray | None = None,
              torque_bounds_u: tuple[np.ndarray, np.ndarray] | None = None) -> SoftQP:
        """Assemble the :class:`SoftQP` of one MPC step.

        Parameters
        ----------
        v1_mps : measured speed V(1) = Vi [m/s]
        grade : (N,) previewed grades phi(1..N) [rise/run]
        gamma : fuel weight of eq. 5 [1/(kg/h)^2 objective units], >= 0
        v_ref_mps : speed set point [m/s]
        v_min_mps, v_max_mps : soft speed bounds [m/s], ``v_min_mps <= v_max_mps``
        torque_min_nm, torque_max_nm : hard torque bounds [Nm]
        soft_linear, soft_quadratic : (N,) soft penalty weights of the speed rows (per m/s, per (m/s)^2)
        hessian : ``H(gamma)`` if the caller caches it, else computed here
        torque_bounds_u : cached :meth:`torque_bounds_u` result, else computed here

        Notes
        -----
        The inputs are trusted (shapes and signs are the caller's responsibility, see
        :meth:`ecocruise.control.LinearMPC.build_qp`): the QP is assembled without :class:`SoftQP`'s checks,
        which would cost a noticeable part of a step.
        """
        g = np.asarray(grade, dtype=float)
        f, c, lower, upper = self._terms(float(v1_mps), g, float(gamma), float(v_ref_mps), float(v_min_mps),
                                         float(v_max_mps))
        x_lower, x_upper = torque_bounds_u if torque_bounds_u is not None \
            else self.torque_bounds_u(torque_min_nm, torque_max_nm)
        H = self.hessian(gamma) if hessian is None else hessian
        return _soft_qp_unchecked(H=H, f=f, A=self.row_matrix, lower=lower, upper=upper, x_lower=x_lower,
                                  x_upper=x_upper, soft_linear=soft_linear, soft_quadratic=soft_quadratic,
                                  constant=c)

    def torques_nm(self, u: ArrayLike) -> np.ndarray:
        """Absolute torques ``T0 + s u`` [Nm]."""
        return self.torque0_nm + self.torque_scale_nm * np.asarray(u, dtype=float)

    def speeds_mps(self, v1_mps: float, grade: ArrayLike, u: ArrayLike) -> np.ndarray:
        """Predicted absolute speeds V(1..N+1) [m/s] of the linear model."""
        p = self.prediction
        du = self.torque_scale_nm * np.asarray(u, dtype=float)
        return self.v0_mps + p.sx * (v1_mps - self.v0_mps) + p.su @ du + p.sg @ np.asarray(grade, dtype=float)

    def fuel_kg_h(self, v1_mps: float, grade: ArrayLike, u: ArrayLike) -> np.ndarray:
        """Predicted linear-fit fuel rates mf*(1..N) [kg/h]."""
        dv = self.speeds_mps(v1_mps, grade, u)[:self.horizon] - self.v0_mps
        return self.model.fuel_kg_h(dv, self.torque_scale_nm * np.asarray(u, dtype=float))


def condense(model: LinearModel, horizon: int, torque_scale_nm: float = 100.0, terminal_weight: float = 0.0,
             regularization: float = 1e-6) -> CondensedLMPC:
    """Condense the LMPC (paper eqs. 5-6) around ``model``'s linearization point.

    Parameters
    ----------
    model : linear model and fuel fit from :func:`ecocruise.model.linearize`
    horizon : N (the paper: 60 steps of 30 m)
    torque_scale_nm : torque scaling s of the decision variables [Nm]
    terminal_weight : weight of ``(V(N+1) - Vref)^2`` (0 = the paper's formulation)
    regularization : weight of ``|u|^2`` (small; makes H well conditioned when gamma = 0)

    Returns
    -------
    CondensedLMPC
        See its Notes for H, f and the constraint rows.
    """
    if not np.isfinite(torque_scale_nm) or torque_scale_nm <= 0:
        raise ValueError(f"torque_scale_nm must be positive, got {torque_scale_nm}")
    if not np.isfinite(terminal_weight) or terminal_weight < 0:
        raise ValueError(f"terminal_weight must be >= 0, got {terminal_weight}")
    if not np.isfinite(regularization) or regularization < 0:
        raise ValueError(f"regularization must be >= 0, got {regularization}")
    n = int(horizon)
    pred = prediction_matrices(model.a, model.b1, model.b2, n)
    s = float(torque_scale_nm)
    F = model.c1 * pred.su[:n] + model.c2 * np.eye(n)
    mean_row = pred.su.mean(axis=0)
    h = pred.su[-1]
    h_track = 2.0 * s * s * (np.outer(mean_row, mean_row) + terminal_weight * np.outer(h, h)) \
        + 2.0 * regularization * np.eye(n)
    h_fuel = 2.0 * s * s * (F.T @ F)
    # Exact symmetry: DAQP factors H and the validation recomputes objectives from it.
    h_track = 0.5 * (h_track + h_track.T)
    h_fuel = 0.5 * (h_fuel + h_fuel.T)
    arrays = dict(fuel_matrix=F, mean_row=mean_row, hessian_track=h_track, hessian_fuel=h_fuel,
                  row_matrix=s * pred.su[1:], _grade_stack=np.vstack([pred.sg, F.T @ pred.sg[:n]]),
                  _ft_ones=F.sum(axis=0), _ft_sx=F.T @ pred.sx[:n])
    for arr in (*arrays.values(), pred.sx, pred.su, pred.sg):
        arr.setflags(write=False)
    return CondensedLMPC(model=model, horizon=n, torque_scale_nm=s, terminal_weight=float(terminal_weight),
                         regularization=float(regularization), prediction=pred, **arrays)
