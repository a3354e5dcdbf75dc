"""Inverse optimization (KKT) of the eco MPC's price of time lambda along a trajectory (paper section 5, eq. 10).

The paper recovers its weight gamma per receding-horizon window from the DP optimum through the KKT
conditions of the LMPC's QP (:mod:`ecocruise.tuning`). This module does the same for the eco formulation
(:mod:`ecocruise.control`), whose tuned weight is the price of time lambda [kg/s].

The KKT system of the eco QP
----------------------------
For window k the eco QP is the one :meth:`ecocruise.control.EcoMPC.build_qp` builds at the window's first speed
``V(1)`` and grade preview, with the same :class:`~ecocruise.control.EcoSettings` (hull intercepts at ``V(1)``
for every stage with ``hull_speed = "current"``, at the window's speeds ``V(1..N)`` with ``"plan"``). Its
variables are ``x = [u, z]``: ``u_k = (T_k - T0)/s`` and ``z_k`` the fuel of segment k [g]. The candidate
``x*`` is the reference trajectory's: ``u`` from its torques and ``z*`` the hull model's fuel of each torque,
``max(0, max_j beta_j T_k + c_j)`` (the epigraph at equality). The stationarity condition (eq. 10 for this
QP; the module docstring of :mod:`ecocruise.control`) is::

    H x* + f_time + mu f_fuel + dual_bounds + A' dual_rows = 0,     mu = 1 / (1000 lambda)  [s/g]

linear in the one unknown weight ``mu``, as eq. 10 is in gamma. Its ``z`` rows give the epigraph
multipliers: a stage's active lines (the zero line ``z >= 0`` included) carry multipliers ``pi >= 0``
(``-pi`` in the sign convention of :mod:`ecocruise.control`) that sum to ``mu + 2 rho_z z_k``. Substituted into
the ``u`` rows, stage k contributes the fuel price ``s g_k`` with ``g_k`` in the subdifferential of the
hull at ``T_k`` times ``mu + 2 rho_z z_k``. Which lines are active for a DP torque:

* **a coast in gear or braking** (``T`` at or below the cut point ``T6_cut(V)``, :mod:`ecocruise.model`):
  the zero line (``z = 0`` on its bound). At the cut point the first coast line passes through it too (within
  ``torque_active_tol_nm``; off the set point its intercept makes it cross zero a little to one side): a
  *kink*, ``g_k = beta_0 w_k`` with an unknown ``w_k in [0, mu + 2 rho_z z_k]``. Below it, and on the stretch
  where the hull model is still zero, ``g_k = 0``: the stage carries no price;
* **a neutral coast** (``T = 0`` where the neutral point is on the hull): the kink between the line from the
  cut point and the pulse line, as at any crossing of two lines;
* **between the coast vertex and the pulse torque T***: the coast line there, ``g_k = beta_j (mu + 2 rho_z
  z_k)``;
* **above T***: one tangent row, ``g_k = beta_j (mu + 2 rho_z z_k)``; within ``torque_active_tol_nm`` of the
  crossing of two lines, a kink between them as above. (With the ideal coast model the cut point and the
  neutral vertex are the origin and the first line is the secant through it.)

The remaining multipliers are those of inverse.py's LMPC, in the eco QP's weights:

* a torque within ``torque_active_tol_nm`` of a bound: ``dual_bounds`` unknown, ``>= 0`` at the upper and
  ``<= 0`` at the lower bound (hard bounds: no upper limit);
* the speed band (soft rows ``V(2..N+1)``, weights ``w = band_soft_linear``, ``q = band_soft_quadratic``):
  a speed beyond a bound by ``s > speed_active_tol_mps`` has the known multiplier ``+-(w + q s)``, one on
  the bound (within the tolerance) an unknown of magnitude in ``[0, w + q tol]``, one inside the band 0;
* the epigraph rows are soft too, but ``z*`` meets them, and their multipliers (at most ``mu + 2 rho_z z``)
  lie far below their weight ``epigraph_soft_linear``: they are exact rows, as above;
* ``z <= z_max`` is never active.

With ``Y = [mu, w (kinks), dual_bounds (torques on a bound), dual_rows (speeds on a bound)]`` the N ``u``
rows are ``Q Y = W`` (eq. 12), the analogue of inverse.py's torque rows (the dynamics multipliers are
eliminated by the condensation); they are solved as eq. 13-14, ``min ||sqrt(R) (Q Y - W)||^2`` with the
same row weights (1 at ``T(1)`` falling linearly to 0), subject to ``mu >= 0``, the multipliers' signs and
boxes, and the coupled bounds ``w_k <= mu + 2 rho_z z_k``, which a box-bounded least squares cannot state:
windows with unknown multipliers are therefore solved as a small QP on DAQP (a core dependency), whose
active set is then polished by an equality-constrained least squares (``numpy.linalg.lstsq``). Windows
without unknowns (one line active at every stage, no bound touched) are solved in closed form, all at once.

Speeds. The time part of the gradient, ``S' tau'(V(1..N))``, and the band's activity need speeds. With
``speeds = "trajectory"`` (the default) they are the reference trajectory's own (the DP's), as the paper's
eq. 10 takes V* and T* both from the DP; with ``"model"`` they are the linear model's prediction from
``V(1)`` and the torques, which makes the condition literally ``H x* + f`` of the QP built by
:meth:`~ecocruise.control.EcoMPC.build_qp`. For a solution of the eco QP itself both coincide.

Degenerate and rejected windows. ``mu`` is not identifiable when its column lies in the span of the
unknown multipliers' columns, e.g. a window whose every stage coasts or sits on a torque bound (any
``mu`` above some value satisfies it): such a window is DEGENERATE. A window whose fit wants ``mu < 0``
(nothing in it is worth its fuel: lambda would be negative or infinite) is CLIPPED_NEGATIVE, with the
unconstrained fit recorded; one where the solver gives no finite answer is FAILED. All three take lambda
from their nearest valid neighbours (linear in ``log lambda`` in between, held at the ends), since the
controller needs a finite positive price at every step.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.optimize import lsq_linear

from ..control import CondensedEco, EcoFormulation, EcoMPC, EcoSettings, MPCConfig, eco_formulation, plan_torque_max_nm
from ..model import Road, VehicleParams
from ..optimal import DPBounds, DPGrid, DPSolution, solve_dp
from ._inverse import InverseStatus

__all__ = ["EcoInverseConfig", "EcoKKTStructure", "eco_kkt_structure", "EcoWindowFit", "fit_eco_window",
           "InverseLambdaResult", "inverse_lambda", "PretunedLambda", "pretuned_lambda", "eco_dp_bounds"]

#: Grams per kilogram (the eco QP measures fuel in grams).
_G_PER_KG = 1000.0


@dataclass(frozen=True)
class EcoInverseConfig:
    """Settings of the inverse optimization of lambda.

    Parameters
    ----------
    torque_active_tol_nm : a torque within this of a torque bound, or of a kink of the hull (T = 0, the
        crossing of two lines), counts as on it: its multiplier is unknown [Nm]
    speed_active_tol_mps : a speed within this of a band edge counts as on it [m/s]; beyond it by more it is
        a violation with a known multiplier ``w + q s``
    poor_fit_threshold : a window whose relative residual exceeds this is flagged poor [-]
    speeds : ``"trajectory"`` (default: the reference's speeds enter the time gradient and the band) or
        ``"model"`` (the linear model's prediction from V(1) and the torques); see the module notes
    """

    torque_active_tol_nm: float = 0.5
    speed_active_tol_mps: float = 0.02
    poor_fit_threshold: float = 0.5
    speeds: str = "trajectory"

    def __post_init__(self) -> None:
        if self.speeds not in ("trajectory", "model"):
            raise ValueError(f"speeds must be 'trajectory' or 'model', got {self.speeds!r}")
        for name in ("torque_active_tol_nm", "speed_active_tol_mps", "poor_fit_threshold"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True, eq=False)
class EcoKKTStructure:
    """The eco QP's quantities that enter its KKT conditions (build with :func:`eco_kkt_structure`).

    Attributes
    ----------
    condensed : the condensed eco QP of the set point (:class:`~ecocruise.control.CondensedEco`)
    settings : the eco settings it was built with
    v_min_mps, v_max_mps : the soft speed band [m/s]
    torque_min_nm, torque_max_nm : the hard torque bounds [Nm]
    """

    condensed: CondensedEco
    settings: EcoSettings
    v_min_mps: float
    v_max_mps: float
    torque_min_nm: float
    torque_max_nm: float

    def __post_init__(self) -> None:
        if not isinstance(self.condensed, CondensedEco):
            raise ValueError(f"condensed must be a CondensedEco, got {type(self.condensed).__name__}")
        if not self.v_min_mps < self.v_max_mps or not self.torque_min_nm < self.torque_max_nm:
            raise ValueError("need v_min_mps < v_max_mps and torque_min_nm < torque_max_nm")

    @property
    def horizon(self) -> int:
        """N."""
        return self.condensed.horizon

    @property
    def v_ref_mps(self) -> float:
        """Set point, the linearization speed V0 [m/s]."""
        return self.condensed.v0_mps

    def row_weights(self) -> np.ndarray:
        """Diagonal of R over the u rows T(1..N): ``1 - (j-1)/N``, as inverse.py's torque rows."""
        n = self.horizon
        return 1.0 - np.arange(n) / n


def eco_kkt_structure(mpc: EcoMPC) -> EcoKKTStructure:
    """The :class:`EcoKKTStructure` of exactly the QP that ``mpc`` (an :class:`~ecocruise.control.EcoMPC`) solves."""
    if not isinstance(mpc, EcoMPC):
        raise ValueError(f"mpc must be an EcoMPC, got {type(mpc).__name__}")
    return EcoKKTStructure(condensed=mpc.condensed, settings=mpc.settings, v_min_mps=float(mpc.v_min_mps),
                           v_max_mps=float(mpc.v_max_mps), torque_min_nm=float(mpc.config.torque_min_nm),
                           torque_max_nm=float(mpc.torque_max_nm))


# ---------------------------------------------------------------------------------------------------
# The stationarity rows of many windows at once
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class _Rows:
    """The u-row system of a batch of windows (W windows, N rows; see the module docstring).

    ``alpha`` (W, N): coefficient of mu; ``known`` (W, N): the part without unknowns; ``kink_coef`` (W, N):
    the coefficient of a kink's ``w_k`` (0 at stages without a kink) and ``kink_r`` its offset ``2 rho_z z_k``;
    ``t_sign`` (W, N): +1 / -1 for a torque on the upper / lower bound, 0 otherwise; ``v_sign`` (W, N) the same
    for the band rows V(2..N+1) on an edge; ``z`` (W, N) the hull fuel [g]; ``speeds`` (W, N+1) [m/s].
    """

    alpha: np.ndarray
    known: np.ndarray
    kink_coef: np.ndarray
    kink_r: np.ndarray
    t_sign: np.ndarray
    v_sign: np.ndarray
    z: np.ndarray
    speeds: np.ndarray


def _rows(kkt: EcoKKTStructure, v: np.ndarray, t: np.ndarray, grade: np.ndarray, cfg: EcoInverseConfig,
          hull_speeds: np.ndarray | None = None) -> _Rows:
    """Stationarity rows of windows ``v`` (W, N+1) [m/s], ``t`` (W, N) [Nm], ``grade`` (W, N) [rise/run].

    ``hull_speeds`` (W, N) [m/s] overrides the hull speeds of ``kkt.settings.hull_speed``.
    """
    cond = kkt.condensed
    st = kkt.settings
    n = cond.horizon
    v0, t0, ds, s = cond.v0_mps, cond.torque0_nm, cond.model.ds_m, cond.torque_scale_nm
    pred = cond.prediction
    big_s = s * pred.su                                                    # (N+1, N): dV per unit u
    u = (t - t0) / s
    if cfg.speeds == "model":
        speeds = v0 + (v[:, :1] - v0) * pred.sx + grade @ pred.sg.T + u @ big_s.T
    else:
        speeds = v
    # Time part of the u gradient: S[:N]' tau'(V(1..N)), tau'(V) = -ds/V0^2 + 2 ds/V0^3 (V - V0).
    tau_p = -ds / v0 ** 2 + 2.0 * (ds / v0 ** 3) * (speeds[:, :n] - v0)
    known = tau_p @ big_s[:n] + 2.0 * st.regularization_u * u
    # Hull intercepts at the controller's hull speeds, clipped as CondensedEco.build clips them.
    v_lo, v_hi = cond.hull_speed_range_mps
    hull = cond.hull
    if hull_speeds is not None:
        c = hull.intercepts_g(np.clip(hull_speeds, v_lo, v_hi))           # (W, N, L)
    elif st.hull_speed == "plan":
        c = hull.intercepts_g(np.clip(v[:, :n], v_lo, v_hi))
    else:
        c = hull.intercepts_g(np.clip(v[:, 0], v_lo, v_hi))[:, None, :]   # (W, 1, L)
    slopes = np.concatenate([[0.0], hull.slopes_g_per_nm])               # line 0 here: the zero line z >= 0
    c = np.concatenate([np.zeros(c.shape[:-1] + (1,)), c], axis=-1)
    tol = cfg.torque_active_tol_nm

    def active(torque: np.ndarray) -> np.ndarray:
        return np.argmax(slopes * torque[..., None] + c, axis=-1)

    lo, hi = active(t - tol), active(t + tol)
    z = np.maximum((slopes * t[..., None] + c).max(axis=-1), 0.0)
    r = 2.0 * st.regularization_z * z
    beta_lo, beta_hi = slopes[lo], slopes[hi]
    # Each active line's multiplier: mu + r at a single line; at a kink beta_lo (mu + r) + (beta_hi - beta_lo) w.
    k_val = cond.steady.terminal_value_g_per_mps
    alpha = s * beta_lo - k_val * big_s[n]
    known = known + s * beta_lo * r
    kink_coef = np.where(hi != lo, s * (beta_hi - beta_lo), 0.0)
    # Band rows V(2..N+1): known multipliers of violations, unknown ones on an edge.
    vb = speeds[:, 1:]
    tol_v = cfg.speed_active_tol_mps
    over, under = vb - kkt.v_max_mps, kkt.v_min_mps - vb
    w_b, q_b = st.band_soft_linear, st.band_soft_quadratic
    nu = np.where(over > tol_v, w_b + q_b * over, 0.0) - np.where(under > tol_v, w_b + q_b * under, 0.0)
    known = known + nu @ big_s[1:]
    v_sign = np.where(np.abs(over) <= tol_v, 1, np.where(np.abs(under) <= tol_v, -1, 0)).astype(np.int8)
    t_sign = np.where(t >= kkt.torque_max_nm - tol, 1, np.where(t <= kkt.torque_min_nm + tol, -1, 0)).astype(np.int8)
    return _Rows(alpha=alpha, known=known, kink_coef=kink_coef, kink_r=r, t_sign=t_sign, v_sign=v_sign, z=z,
                 speeds=speeds)


# ---------------------------------------------------------------------------------------------------
# One window
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class EcoWindowFit:
    """The inverse optimization of one window.

    Attributes
    ----------
    lambda_kg_s : recovered price of time ``1/(1000 mu)`` [kg/s] (inf where mu = 0, nan where undefined)
    mu_s_per_g : the recovered ``mu`` [s/g] (>= 0)
    mu_unconstrained : the fit with mu free of its sign constraint (and the kinks' coupled bounds) [s/g]
    residual : ``||sqrt(R) (Q Y - W)||`` at the solution [s per unit u]
    relative_residual : residual relative to ``||sqrt(R) W|| + mu ||sqrt(R) alpha||`` [-]
    status : :class:`~ecocruise.tuning.InverseStatus`
    pinned_by_bounds : mu's column lies in the span of the multipliers' columns and only their bounds pin
        it: mu is then known to within ``_BRACKET_STEP`` (1 %) relative, not exactly (OK windows only)
    n_active_torque, n_active_speed, n_kinks : torques on a bound, speeds on a band edge, stages at a kink
    n_coast : stages with a torque <= ``torque_active_tol_nm`` (coasts and braking)
    """

    lambda_kg_s: float
    mu_s_per_g: float
    mu_unconstrained: float
    residual: float
    relative_residual: float
    status: InverseStatus
    pinned_by_bounds: bool
    n_active_torque: int
    n_active_speed: int
    n_kinks: int
    n_coast: int


def _relative(residual: float, b_norm: float, a_norm: float, mu: float) -> float:
    scale = b_norm + mu * a_norm
    return residual / scale if scale > 0 else 0.0


def _lam(mu: float) -> float:
    if not math.isfinite(mu):
        return math.nan
    return 1.0 / (_G_PER_KG * mu) if mu > 0 else math.inf


def _window_system(kkt: EcoKKTStructure, rows: _Rows, i: int, speed_tol_mps: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Weighted ``alpha``, ``W`` and unknown columns of window ``i``, with their upper bounds and coupling.

    Unknowns are sign-flipped to be ``>= 0``. Returns ``(a, b, cols (N, m), upper (m,), kink_index (m,),
    kink_r (m,))`` where ``kink_index`` is True for a kink's ``w`` (coupled ``w <= mu + r``).
    """
    n = kkt.horizon
    sw = np.sqrt(kkt.row_weights())
    big_s = kkt.condensed.torque_scale_nm * kkt.condensed.prediction.su
    a = sw * rows.alpha[i]
    b = sw * rows.known[i]
    jk = np.flatnonzero(rows.kink_coef[i])
    jt = np.flatnonzero(rows.t_sign[i])
    jv = np.flatnonzero(rows.v_sign[i])
    cols = np.zeros((n, jk.size + jt.size + jv.size))
    cols[jk, np.arange(jk.size)] = rows.kink_coef[i, jk]
    cols[jt, jk.size + np.arange(jt.size)] = rows.t_sign[i, jt]
    cols[:, jk.size + jt.size:] = big_s[1 + jv].T * rows.v_sign[i, jv]
    cols *= sw[:, None]
    st = kkt.settings
    upper = np.concatenate([np.full(jk.size + jt.size, np.inf),
                            np.full(jv.size, st.band_soft_linear + st.band_soft_quadratic * speed_tol_mps)])
    is_kink = np.zeros(cols.shape[1], dtype=bool)
    is_kink[:jk.size] = True
    r = np.zeros(cols.shape[1])
    r[:jk.size] = rows.kink_r[i, jk]
    return a, b, cols, upper, is_kink, r


#: Tikhonov weight on the (column-scaled) multipliers in the QP that finds the active set: it makes the QP
#: definite when multipliers are not unique; the polish on the active set then removes its bias.
_RIDGE = 1e-10


def _constrained_ls(design: np.ndarray, rhs: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                    is_kink: np.ndarray, kink_r: np.ndarray, coupled: bool) -> np.ndarray | None:
    """``min ||design y - rhs||`` s.t. ``lower <= y <= upper`` and, if ``coupled``, ``y_k <= y_0 + r_k`` for kinks.

    Column 0 is mu. Solved in column-scaled variables: DAQP on the normal equations plus a tiny ridge on
    the multipliers finds the active set, then :func:`_polish` re-solves on it exactly. None if DAQP fails.
    """
    import daqp  # core dependency

    m = design.shape[1]
    scale = np.linalg.norm(design, axis=0)
    scale[scale == 0] = 1.0
    d = design / scale
    h = d.T @ d
    h[np.arange(1, m), np.arange(1, m)] += _RIDGE
    f = -(d.T @ rhs)
    big = 1e30
    lo = np.where(np.isfinite(lower), lower * scale, -big)
    up = np.where(np.isfinite(upper), upper * scale, big)
    kinks = np.flatnonzero(is_kink) if coupled else np.zeros(0, dtype=int)
    # w_k <= mu + r_k in scaled variables: w'_k - (scale_k / scale_0) mu' <= scale_k r_k
    a_rows = np.zeros((kinks.size, m))
    a_rows[np.arange(kinks.size), kinks] = 1.0
    a_rows[:, 0] = -scale[kinks] / scale[0]
    bu = np.concatenate([up, kink_r[kinks] * scale[kinks]])
    bl = np.concatenate([lo, np.full(kinks.size, -big)])
    sense = np.zeros(m + kinks.size, dtype=np.intc)
    try:
        x, _, flag, info = daqp.solve(h, f, a_rows, bu, bl, sense)
    except Exception:  # a crashing native solver is a failed window, not a failed trajectory
        return None
    if flag not in (1, 2) or not np.all(np.isfinite(x)):
        return None
    lam = np.asarray(info["lam"], dtype=float)
    at_lo = lam[:m] < 0
    at_up = lam[:m] > 0
    tied = np.zeros(m, dtype=bool)
    tied[kinks] = lam[m:] > 0
    ys = _polish(d, rhs, np.asarray(x, dtype=float), lo, up, a_rows, bu[m:], kinks, at_lo, at_up, tied)
    return ys / scale


def _polish(d: np.ndarray, rhs: np.ndarray, y: np.ndarray, lower: np.ndarray, upper: np.ndarray,
            a_rows: np.ndarray, b_rows: np.ndarray, kinks: np.ndarray, at_lo: np.ndarray, at_up: np.ndarray,
            tied: np.ndarray) -> np.ndarray:
    """Re-solve ``min ||d y - rhs||`` (scaled variables) with the active set as equalities, by ``lstsq``.

    A variable on a bound is fixed there; a kink on its coupled bound moves with mu (``w'_k = c_k mu' + b_k``,
    a column added to mu's; fixed when mu is). The minimum-norm solution is the ridge's limit; it replaces
    the ridge QP's point when it stays feasible and fits at least as well.
    """
    m = y.size
    fixed = at_lo | at_up
    tied = tied & ~fixed
    y_fix = np.where(at_lo, lower, np.where(at_up, upper, 0.0))
    # row k of a_rows: y_k - c_k y_0 <= b_k, so on the bound y_k = c_k y_0 + b_k
    coef = np.zeros(m)
    offset = np.zeros(m)
    coef[kinks] = -a_rows[np.arange(kinks.size), 0]
    offset[kinks] = b_rows
    if fixed[0]:
        y_fix[tied] = coef[tied] * y_fix[0] + offset[tied]
        fixed |= tied
        tied = np.zeros(m, dtype=bool)
    free = ~fixed & ~tied
    if not free.any():
        return y
    target = rhs - d[:, fixed] @ y_fix[fixed] - d[:, tied] @ offset[tied]
    cols = d[:, free].copy()
    if tied.any():
        cols[:, 0] += d[:, tied] @ coef[tied]  # mu is free here and is column 0 of cols
    sol, *_ = np.linalg.lstsq(cols, target, rcond=None)
    yp = y_fix.copy()
    yp[free] = sol
    yp[tied] = coef[tied] * yp[0] + offset[tied]
    tol = 1e-9 * (1.0 + np.abs(yp))
    feasible = bool(np.all(yp >= lower - tol) and np.all(yp <= upper + tol))
    if kinks.size:
        feasible &= bool(np.all(a_rows @ yp <= b_rows + tol[kinks]))
    if feasible and np.linalg.norm(d @ yp - rhs) <= np.linalg.norm(d @ y - rhs) * (1 + 1e-9) + 1e-300:
        return np.clip(yp, lower, upper)
    return y


#: A window whose mu column lies in the span of its multipliers' columns counts as identified when moving mu by
#: this relative step either way worsens the fit (the multipliers' bounds pin it).
_BRACKET_STEP = 0.01


def _bracketed(design: np.ndarray, rhs: np.ndarray, y: np.ndarray, upper: np.ndarray, is_kink: np.ndarray,
               kink_r: np.ndarray) -> bool:
    """Whether the fit worsens with mu moved by ``_BRACKET_STEP`` either way (bounded least squares at fixed mu)."""
    mu = float(y[0])
    if not mu > 0:
        return False
    best = float(np.sum((design @ y - rhs) ** 2))
    scale = float(rhs @ rhs) + (mu * float(np.linalg.norm(design[:, 0]))) ** 2
    for m in (mu * (1 - _BRACKET_STEP), mu * (1 + _BRACKET_STEP)):
        up = np.where(is_kink, m + kink_r, upper)[1:]
        sol = lsq_linear(design[:, 1:], rhs - m * design[:, 0], bounds=(np.zeros(up.size), up), method="bvls")
        if float(np.sum((design[:, 1:] @ sol.x + m * design[:, 0] - rhs) ** 2)) - best <= 1e-10 * scale:
            return False
    return True


def _fit_one(kkt: EcoKKTStructure, rows: _Rows, i: int,
             cfg: EcoInverseConfig) -> tuple[float, float, float, float, InverseStatus, bool]:
    """``(mu, mu_unconstrained, residual, relative_residual, status, pinned_by_bounds)`` of window ``i``."""
    a, b, cols, upper, is_kink, r = _window_system(kkt, rows, i, cfg.speed_active_tol_mps)
    a_norm, b_norm = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    nonzero = np.linalg.norm(cols, axis=0) > 0
    cols, upper, is_kink, r = cols[:, nonzero], upper[nonzero], is_kink[nonzero], r[nonzero]
    # mu's column in the span of the multipliers' columns: only their bounds can pin mu (checked below).
    if cols.shape[1]:
        proj, *_ = np.linalg.lstsq(cols, a, rcond=None)
        unidentifiable = float(np.linalg.norm(a - cols @ proj)) <= 1e-8 * a_norm
    else:
        unidentifiable = False
    if a_norm <= 1e-12 * max(b_norm, 1.0):
        res = b_norm
        if cols.shape[1]:
            y = _constrained_ls(cols, -b, np.zeros(cols.shape[1]), upper, is_kink, r, coupled=False)
            res = float(np.linalg.norm(cols @ y + b)) if y is not None else math.nan
        return math.nan, math.nan, res, _relative(res, b_norm, 0.0, 0.0), InverseStatus.DEGENERATE, False
    design = np.column_stack([a, cols])
    lower = np.zeros(design.shape[1])
    up = np.concatenate([[np.inf], upper])
    kk = np.concatenate([[False], is_kink])
    rr = np.concatenate([[0.0], r])
    y = _constrained_ls(design, -b, lower, up, kk, rr, coupled=True)
    if y is None:
        status = InverseStatus.DEGENERATE if unidentifiable else InverseStatus.FAILED
        return math.nan, math.nan, math.nan, math.nan, status, False
    if unidentifiable and not _bracketed(design, -b, y, up, kk, rr):
        res = float(np.linalg.norm(design @ y + b))
        return math.nan, math.nan, res, _relative(res, b_norm, a_norm, float(y[0])), InverseStatus.DEGENERATE, False
    mu = float(max(y[0], 0.0))
    res = float(np.linalg.norm(design @ y + b))
    mu_unc, status = mu, InverseStatus.OK
    if mu <= 1e-15:
        free_lower = lower.copy()
        free_lower[0] = -np.inf
        yf = _constrained_ls(design, -b, free_lower, up, kk, rr, coupled=False)
        mu_unc = float(yf[0]) if yf is not None else math.nan
        status = InverseStatus.CLIPPED_NEGATIVE
    return mu, mu_unc, res, _relative(res, b_norm, a_norm, mu), status, unidentifiable


def _check_window(kkt: EcoKKTStructure, v: np.ndarray, t: np.ndarray, g: np.ndarray) -> None:
    n = kkt.horizon
    if v.shape != (n + 1,) or t.shape != (n,) or g.shape != (n,):
        raise ValueError(f"window needs {n + 1} speeds, {n} torques and {n} grades, got {v.shape}, {t.shape} "
                         f"and {g.shape}")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(t)) and np.all(np.isfinite(g))):
        raise ValueError("window contains non-finite values")
    if np.any(v <= 0):
        raise ValueError("window speeds must be positive")


def fit_eco_window(kkt: EcoKKTStructure, v_mps: np.ndarray, torque_nm: np.ndarray, grade: np.ndarray,
                   config: EcoInverseConfig | None = None, hull_speeds_mps: np.ndarray | None = None) -> EcoWindowFit:
    """Recover lambda from one window (eq. 10 of the eco QP, solved as eq. 12-14; see the module docstring).

    Parameters
    ----------
    kkt : :func:`eco_kkt_structure` of the eco MPC that will use the prices
    v_mps : speeds V*(1..N+1) [m/s]
    torque_nm : torques T*(1..N) [Nm]
    grade : the grade preview of the N segments [rise/run] (enters with ``speeds="model"``)
    config : tolerances
    hull_speeds_mps : (N,) speeds of the hull intercepts [m/s], as :meth:`~ecocruise.control.EcoMPC.solve` takes
        them; None: as ``kkt.settings.hull_speed`` says (``V(1)`` for "current", ``V(1..N)`` for "plan")
    """
    cfg = config if config is not None else EcoInverseConfig()
    v = np.asarray(v_mps, dtype=float)
    t = np.asarray(torque_nm, dtype=float)
    g = np.asarray(grade, dtype=float)
    _check_window(kkt, v, t, g)
    hs = None
    if hull_speeds_mps is not None:
        hs = np.asarray(hull_speeds_mps, dtype=float)
        if hs.shape != (kkt.horizon,) or not np.all(np.isfinite(hs)) or np.any(hs <= 0):
            raise ValueError(f"hull_speeds_mps must be {kkt.horizon} finite positive speeds")
        hs = hs[None]
    rows = _rows(kkt, v[None], t[None], g[None], cfg, hs)
    pinned = False
    if not (rows.kink_coef.any() or rows.t_sign.any() or rows.v_sign.any()):
        mu, mu_unc, res, rel, status = (float(x[0]) for x in _closed_form(kkt, rows))
        status = InverseStatus(int(status))
    else:
        mu, mu_unc, res, rel, status, pinned = _fit_one(kkt, rows, 0, cfg)
    return EcoWindowFit(lambda_kg_s=_lam(mu), mu_s_per_g=mu, mu_unconstrained=mu_unc, residual=res,
                        relative_residual=rel, status=status, pinned_by_bounds=pinned,
                        n_active_torque=int(np.count_nonzero(rows.t_sign)),
                        n_active_speed=int(np.count_nonzero(rows.v_sign)),
                        n_kinks=int(np.count_nonzero(rows.kink_coef)),
                        n_coast=int(np.count_nonzero(t <= cfg.torque_active_tol_nm)))


def _closed_form(kkt: EcoKKTStructure, rows: _Rows) -> tuple[np.ndarray, ...]:
    """mu of windows without unknown multipliers, all at once: ``mu = -<a, b> / <a, a>`` (clipped at 0)."""
    sw = np.sqrt(kkt.row_weights())
    aw, bw = rows.alpha * sw, rows.known * sw
    aa = np.einsum("ij,ij->i", aw, aw)
    bb = np.einsum("ij,ij->i", bw, bw)
    ab = np.einsum("ij,ij->i", aw, bw)
    degenerate = aa <= 1e-24 * np.maximum(bb, 1.0)
    mu_unc = np.where(degenerate, np.nan, -ab / np.where(degenerate, 1.0, aa))
    mu = np.where(degenerate, np.nan, np.maximum(mu_unc, 0.0))
    m0 = np.nan_to_num(mu)
    res = np.sqrt(np.maximum(m0 ** 2 * aa + 2 * m0 * ab + bb, 0.0))
    scale = np.sqrt(bb) + m0 * np.sqrt(aa)
    rel = np.where(scale > 0, res / np.where(scale > 0, scale, 1.0), 0.0)
    status = np.where(degenerate, InverseStatus.DEGENERATE,
                      np.where(mu_unc <= 0, InverseStatus.CLIPPED_NEGATIVE, InverseStatus.OK)).astype(np.int8)
    return mu, mu_unc, res, rel, status


# ---------------------------------------------------------------------------------------------------
# Along a trajectory
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class InverseLambdaResult:
    """lambda along a trajectory, one value per step (segment): the eco counterpart of
    :class:`~ecocruise.tuning.InverseResult`.

    Attributes
    ----------
    position_m : start of each step [m]
    lambda_kg_s : price of time per step [kg/s], finite and > 0 everywhere: DEGENERATE, CLIPPED_NEGATIVE and
        FAILED windows take it from their valid neighbours, END_OF_ROAD steps hold the last full window's
    mu_s_per_g : the recovered ``mu = 1/(1000 lambda)`` per step [s/g] (nan where not identified)
    mu_unconstrained : the fit without the sign constraint (nan where undefined) [s/g]
    residual, relative_residual : fit residual per step (absolute, relative)
    status : :class:`~ecocruise.tuning.InverseStatus` code per step (int8)
    pinned_by_bounds : OK windows whose mu only the multipliers' bounds pin, to within 1 % (see
        :class:`EcoWindowFit`)
    poor_fit : relative residual above ``poor_fit_threshold``
    n_active_torque, n_active_speed, n_kinks, n_coast : per window (see :class:`EcoWindowFit`)
    n_windows : number of full windows
    v_ref_mps, horizon, road_name, runtime_s
    """

    position_m: np.ndarray
    lambda_kg_s: np.ndarray
    mu_s_per_g: np.ndarray
    mu_unconstrained: np.ndarray
    residual: np.ndarray
    relative_residual: np.ndarray
    status: np.ndarray
    pinned_by_bounds: np.ndarray
    poor_fit: np.ndarray
    n_active_torque: np.ndarray
    n_active_speed: np.ndarray
    n_kinks: np.ndarray
    n_coast: np.ndarray
    n_windows: int
    v_ref_mps: float
    horizon: int
    road_name: str
    runtime_s: float

    #: what :attr:`weight` holds (the eco formulation's ``weight_name``)
    weight_name = "lambda_kg_s"

    @property
    def weight(self) -> np.ndarray:
        """The tuned weight per step, lambda [kg/s]: what :class:`~ecocruise.control.EcoPTMPC` takes."""
        return self.lambda_kg_s

    @property
    def valid(self) -> np.ndarray:
        """Steps with a full window (not END_OF_ROAD)."""
        return self.status != InverseStatus.END_OF_ROAD

    @property
    def identified(self) -> np.ndarray:
        """Steps whose own window gave lambda (status OK)."""
        return self.status == InverseStatus.OK

    def summary(self) -> dict[str, float | int | str]:
        """Headline figures over the full windows (lambda percentiles over the OK windows)."""
        ok = self.identified
        lam = self.lambda_kg_s[ok] if ok.any() else np.array([math.nan])
        v = self.valid
        nv = max(int(v.sum()), 1)
        return {"road": self.road_name, "v_ref_mps": self.v_ref_mps, "n_windows": int(self.n_windows),
                "lambda_median_kg_s": float(np.median(lam)), "lambda_p05_kg_s": float(np.percentile(lam, 5)),
                "lambda_p95_kg_s": float(np.percentile(lam, 95)),
                "pinned_by_bounds_fraction": float(np.sum(self.pinned_by_bounds) / nv),
                "degenerate_fraction": float(np.sum(self.status == InverseStatus.DEGENERATE) / nv),
                "clipped_fraction": float(np.sum(self.status == InverseStatus.CLIPPED_NEGATIVE) / nv),
                "failed_fraction": float(np.sum(self.status == InverseStatus.FAILED) / nv),
                "residual_median": float(np.nanmedian(self.relative_residual[v])),
                "poor_fit_fraction": float(np.mean(self.poor_fit[v])), "runtime_s": self.runtime_s}


def inverse_lambda(kkt: EcoKKTStructure, v_mps: np.ndarray, torque_nm: np.ndarray, grade: np.ndarray,
                   ds_m: float = 30.0, road_name: str = "", config: EcoInverseConfig | None = None,
                   batch: int = 2048) -> InverseLambdaResult:
    """lambda at every step of a trajectory (eq. 10 of the eco QP per receding-horizon window, eq. 12-14).

    Parameters
    ----------
    kkt : the eco QP's structure (:func:`eco_kkt_structure` of the eco MPC that will use the prices)
    v_mps : speeds at the P+1 grid points [m/s] (the DP optimum)
    torque_nm : torques of the P segments [Nm]
    grade : grades of the P segments [rise/run] (the road's; the preview of each window)
    ds_m : position step [m]
    road_name : label for the result
    config : tolerances and the speeds used (:class:`EcoInverseConfig`)
    batch : windows whose rows are formed at once (memory only)

    Returns
    -------
    InverseLambdaResult
        One lambda per segment; the last N segments (no full window ahead) hold the last full window's.
    """
    t_start = time.perf_counter()
    cfg = config if config is not None else EcoInverseConfig()
    n = kkt.horizon
    v = np.asarray(v_mps, dtype=float)
    t = np.asarray(torque_nm, dtype=float)
    g = np.asarray(grade, dtype=float)
    p = t.size
    if v.shape != (p + 1,) or g.shape != (p,):
        raise ValueError(f"need len(v_mps) == len(torque_nm) + 1 == len(grade) + 1, got {v.size}, {p}, {g.size}")
    if p < n:
        raise ValueError(f"trajectory of {p} steps is shorter than the horizon N = {n}")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(t)) and np.all(np.isfinite(g))):
        raise ValueError("trajectory contains non-finite values")
    if np.any(v <= 0):
        raise ValueError("trajectory speeds must be positive")
    n_win = p - n + 1
    vw = sliding_window_view(v, n + 1)[:n_win]
    tw = sliding_window_view(t, n)[:n_win]
    gw = sliding_window_view(g, n)[:n_win]
    mu = np.empty(n_win)
    mu_unc = np.empty(n_win)
    res = np.empty(n_win)
    rel = np.empty(n_win)
    status = np.empty(n_win, dtype=np.int8)
    pinned = np.zeros(n_win, dtype=bool)
    counts = np.empty((4, n_win), dtype=np.int16)
    for i0 in range(0, n_win, batch):
        sl = slice(i0, min(i0 + batch, n_win))
        rows = _rows(kkt, vw[sl], tw[sl], gw[sl], cfg)
        mu[sl], mu_unc[sl], res[sl], rel[sl], status[sl] = _closed_form(kkt, rows)
        counts[:, sl] = [np.count_nonzero(rows.t_sign, axis=1), np.count_nonzero(rows.v_sign, axis=1),
                         np.count_nonzero(rows.kink_coef, axis=1),
                         np.count_nonzero(tw[sl] <= cfg.torque_active_tol_nm, axis=1)]
        # Windows with unknown multipliers (a kink, a torque or a speed on a bound) are solved one by one.
        for j in np.flatnonzero(rows.kink_coef.any(axis=1) | rows.t_sign.any(axis=1) | rows.v_sign.any(axis=1)):
            k = i0 + j
            mu[k], mu_unc[k], res[k], rel[k], status[k], pinned[k] = _fit_one(kkt, rows, int(j), cfg)

    lam = np.where(np.isfinite(mu) & (mu > 0), 1.0 / (_G_PER_KG * np.where(mu > 0, mu, 1.0)), np.nan)
    bad = ~np.isfinite(lam) | (status != InverseStatus.OK)
    if bad.all():
        # Nothing identifiable: the nominal price at which steady cruise is optimal.
        lam[:] = kkt.condensed.steady.lambda0_kg_s
    elif bad.any():
        idx = np.arange(n_win)
        lam[bad] = np.exp(np.interp(idx[bad], idx[~bad], np.log(lam[~bad])))

    def pad(x: np.ndarray, fill: float | int) -> np.ndarray:
        return np.concatenate([x, np.full(p - n_win, fill, dtype=x.dtype)])

    return InverseLambdaResult(
        position_m=np.arange(p) * float(ds_m), lambda_kg_s=pad(lam, float(lam[-1])), mu_s_per_g=pad(mu, np.nan),
        mu_unconstrained=pad(mu_unc, np.nan), residual=pad(res, np.nan), relative_residual=pad(rel, np.nan),
        status=pad(status, np.int8(InverseStatus.END_OF_ROAD)), pinned_by_bounds=pad(pinned, False),
        poor_fit=pad(~(rel <= cfg.poor_fit_threshold), False), n_active_torque=pad(counts[0], 0),
        n_active_speed=pad(counts[1], 0), n_kinks=pad(counts[2], 0), n_coast=pad(counts[3], 0),
        n_windows=int(n_win), v_ref_mps=float(kkt.v_ref_mps), horizon=n, road_name=road_name,
        runtime_s=time.perf_counter() - t_start)


@dataclass(frozen=True)
class PretunedLambda:
    """The DP optimum of a road and the lambda(k) recovered from it (the eco :class:`~ecocruise.tuning.PretunedGamma`).

    Attributes
    ----------
    dp : the DP solution
    inverse : :class:`InverseLambdaResult` (``inverse.weight`` is lambda [kg/s] per segment)
    formulation : the eco formulation whose QP was inverted
    """

    dp: DPSolution
    inverse: InverseLambdaResult
    formulation: EcoFormulation

    def __post_init__(self) -> None:
        if not isinstance(self.inverse, InverseLambdaResult):
            raise ValueError(f"inverse must be an InverseLambdaResult, got {type(self.inverse).__name__}")


def eco_dp_bounds(v_ref_mps: float, params: VehicleParams, config: MPCConfig | None = None,
                  formulation: EcoFormulation | str | None = None, **around: float) -> DPBounds:
    """The DP bounds whose optimum the eco QP at ``v_ref_mps`` [m/s] is inverted against: :meth:`DPBounds.around`
    the set point, with the QP's torque bounds (the upper one its climbing bound,
    :func:`~ecocruise.control.plan_torque_max_nm`, within the powertrain's force ``T6_max(V)``), so that the DP may do
    what the QP may plan; ``around`` passes the other widths."""
    cfg = config if config is not None else MPCConfig.for_vehicle(params)
    settings = eco_formulation(formulation).settings
    return DPBounds.around(v_ref_mps, torque_min_nm=cfg.torque_min_nm,
                           torque_max_nm=plan_torque_max_nm(params, v_ref_mps, cfg, settings),
                           cap_below_band=not settings.climb_torque, **around)


def pretuned_lambda(road: Road, v_ref_mps: float, params: VehicleParams,
                    mpc_config: MPCConfig | None = None, formulation: EcoFormulation | str | None = None,
                    dp: DPSolution | None = None, dp_bounds: DPBounds | None = None, dp_grid: DPGrid | None = None,
                    inverse_config: EcoInverseConfig | None = None, dp_method: str = "lagrange") -> PretunedLambda:
    """DP on ``road`` at ``v_ref_mps`` [m/s] (unless given), then lambda(k) by inverse optimization of the eco QP.

    The eco counterpart of :func:`ecocruise.tuning.pretuned_gamma`: the KKT structure is that of the
    :class:`~ecocruise.control.EcoMPC` built with ``mpc_config`` and ``formulation``'s settings (None or "eco":
    the defaults), i.e. exactly the QP of the controller that will use the prices
    (:class:`~ecocruise.control.EcoPTMPC`). Without ``dp_bounds`` the DP is held to the MPC's torque
    bounds (:meth:`DPBounds.around` with ``mpc_config``'s lower bound and the QP's climbing bound
    :attr:`~ecocruise.control.EcoMPC.torque_max_nm`, within the powertrain's force), as ``pretuned_gamma`` does.
    """
    cfg = mpc_config if mpc_config is not None else MPCConfig.for_vehicle(params)
    form = eco_formulation(formulation)
    mpc = EcoMPC(params, v_ref_mps, cfg, form.settings)
    if dp_bounds is None:
        dp_bounds = eco_dp_bounds(v_ref_mps, params, cfg, form)
    sol = dp if dp is not None else solve_dp(road, v_ref_mps, params, bounds=dp_bounds, method=dp_method,
                                             grid=dp_grid)
    kkt = eco_kkt_structure(mpc)
    inv = inverse_lambda(kkt, sol.v_mps, sol.torque_nm, road.grade, ds_m=road.ds_m, road_name=road.name,
                         config=inverse_config)
    return PretunedLambda(dp=sol, inverse=inv, formulation=form)
