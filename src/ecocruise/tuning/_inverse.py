"""Inverse optimization (KKT) of the LMPC weight gamma along a trajectory (paper section 5, eqs. 9-14).

For every step k of a reference trajectory (the DP optimum), the window ``V*(k..k+N)``, ``T*(k..k+N-1)`` is
taken in the LMPC's deviation variables and the weight gamma that makes it satisfy the LMPC's KKT
stationarity conditions as closely as possible is found by a small bounded least-squares problem.

The KKT system of the QP the LMPC solves
-----------------------------------------
The LMPC (:mod:`ecocruise.control`) solves, in deviations ``v_k = V(k) - V0``, ``u_k = T(k) - T0``::

    J = gamma * sum_{k=1..N} m_k^2 + (r0 - mean_{k=1..N+1} v_k)^2 + tw (v_{N+1} - r0)^2 + rho sum_k u_k^2
        + sum_{k=2..N+1} [w (sl_k + su_k) + q/2 (sl_k^2 + su_k^2)]
    m_k = c0 + c1 v_k + c2 u_k                                  (linear fuel fit, kg/h)
    v_1 = v_i,  v_{k+1} = a v_k + b1 u_k + b2 phi_k              (eq. 6a-b; multipliers p_1 .. p_{N+1})
    lo - sl_k <= v_k <= hi + su_k,  sl, su >= 0                   (soft speed bounds, k = 2..N+1)
    Tmin - T0 <= u_k <= Tmax - T0                                 (hard torque bounds; multipliers mu)

with ``r0 = Vref - V0`` (0: the LMPC linearizes at Vref), ``tw`` the optional terminal weight, ``rho`` the
LMPC's Tikhonov weight ``regularization / torque_scale^2`` and ``w, q`` its soft-bound weights. The
stationarity conditions (eq. 10 for this QP) are, with ``e = r0 - mean(v)``:

* torque rows, k = 1..N:  ``2 gamma c2 m_k + 2 rho u_k - b1 p_{k+1} + mu_hi_k - mu_lo_k = 0``;
* speed rows, k = 2..N:   ``2 gamma c1 m_k - 2e/(N+1) + p_k - a p_{k+1} + nu_hi_k - nu_lo_k = 0``;
* speed row N+1:          ``-2e/(N+1) + 2 tw (v_{N+1} - r0) + p_{N+1} + nu_hi - nu_lo = 0``;
* speed row 1 holds ``p_1`` alone (free), so it is always satisfiable and drops out.

The slacks enter through the speed-bound multipliers ``nu``: stationarity in a slack gives
``nu = w + q s`` when the bound is violated by ``s > 0`` (a *known* value), ``nu`` in ``[0, w]`` when the
speed sits exactly on the bound (an unknown with box bounds), and ``nu = 0`` inside the band.

The torque rows give ``p_{k+1}`` explicitly, so the p's are eliminated and the N speed rows ``k = 2..N+1``
remain, linear in the unknowns ``Y = [gamma, mu (active torque bounds), nu (speeds on a bound)]``: this is
the paper's ``Q Y = W`` (eq. 12) with the p's substituted (``rows="speed"``). Eliminating the p's the other
way, from the speed rows by the backward recursion ``p_k = a p_{k+1} - dJ/dv_k``, leaves the N torque rows,
whose residuals are ``T_j = b1 * sum_{k > j} a^(k-j-1) S_k`` of the speed-row residuals ``S_k`` (the
gradient of the condensed QP). Both are exact for an exact LMPC solution; they weigh errors differently.
The speed rows difference consecutive fuel rates (``m_{k-1} - a m_k`` scaled by ``c2/b1 ~ 12``), which
amplifies the quantization of a DP trajectory; the torque rows sum them. Measured on rp1 / rp2 at 30 m/s:
PT-MPC with torque-row gammas uses 1.3214 / 1.6280 kg at 30.11 / 30.07 m/s against 1.3366 / 1.6355 kg at
30.35 / 30.15 m/s with speed-row gammas, the DP replay 1.3114 / 1.6264 kg at 30.07 / 30.03 m/s. The
default is therefore ``rows="torque"``. Either system is solved as eq. 13-14,
``min ||sqrt(R) (Q Y - W)||^2`` s.t. ``gamma >= 0``, ``mu >= 0``, ``0 <= nu <= w``, with ``R`` diagonal,
weight 1 at the row of ``T*(1)`` (or ``V*(1)``) falling linearly to 0 at the end of the horizon. Without
active bounds (most windows) the problem is one-dimensional and solved in closed form for all windows at
once; windows with active bounds use a bounded least squares (``scipy.optimize.lsq_linear``, BVLS).

A DP trajectory that cruises at exactly Vref on a level stretch is reproduced by the LMPC only with
gamma = 0 (any gamma > 0 makes the LMPC settle below Vref), so such windows come out as gamma = 0 with a
relative residual of 1; gamma > 0 is recovered where the optimum modulates its speed over hills.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.optimize import lsq_linear

from ..control import LinearMPC, MPCConfig
from ..model import LinearModel, Road, VehicleParams
from ..optimal import DPBounds, DPGrid, DPSolution, solve_dp

__all__ = ["InverseStatus", "InverseConfig", "KKTStructure", "WindowFit", "InverseResult", "fit_window",
           "inverse_gamma", "kkt_structure", "PretunedGamma", "pretuned_gamma"]


class InverseStatus(enum.IntEnum):
    """Why a window's gamma is what it is."""

    OK = 0
    #: the fit with gamma unconstrained gives gamma < 0; the result is gamma = 0 (eq. 14 keeps J convex)
    CLIPPED_NEGATIVE = 1
    #: gamma is not identifiable from the window (its column is ~0 or lies in the span of the active-bound
    #: multipliers, e.g. every torque on a bound); gamma is taken from the nearest identifiable window
    DEGENERATE = 2
    #: the window would run past the end of the trajectory: the last full window's gamma is held
    END_OF_ROAD = 3
    #: the window's least squares gave no finite answer (used by the eco inverse, :mod:`ecocruise.tuning`);
    #: the weight is taken from the nearest valid windows
    FAILED = 4


@dataclass(frozen=True)
class InverseConfig:
    """Settings of the inverse optimization.

    Parameters
    ----------
    torque_active_tol_nm : a torque within this of a bound counts as on it (its multiplier is unknown) [Nm]
    speed_active_tol_mps : a speed within this of a bound counts as on it [m/s]; beyond the bound by more
        it is a violation with a known multiplier ``w + q s``
    poor_fit_threshold : a window whose relative residual exceeds this is flagged poor [-]
    rows : which stationarity rows carry the residual: ``"torque"`` (default; the p's follow from the
        speed rows) or ``"speed"`` (the p's follow from the torque rows). See the module notes.
    """

    torque_active_tol_nm: float = 0.5
    speed_active_tol_mps: float = 0.02
    poor_fit_threshold: float = 0.5
    rows: str = "torque"

    def __post_init__(self) -> None:
        if self.rows not in ("torque", "speed"):
            raise ValueError(f"rows must be 'torque' or 'speed', got {self.rows!r}")
        for name in ("torque_active_tol_nm", "speed_active_tol_mps", "poor_fit_threshold"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class KKTStructure:
    """The LMPC quantities that enter its KKT conditions (build with :func:`kkt_structure`).

    Attributes
    ----------
    model : the linear model and fuel fit (a, b1, c0, c1, c2 around V0, T0)
    horizon : N
    v_ref_mps : set point [m/s]
    v_min_mps, v_max_mps : soft speed bounds [m/s]
    torque_min_nm, torque_max_nm : hard torque bounds [Nm]
    soft_linear, soft_quadratic : w [per m/s] and q [per (m/s)^2] of the soft-bound penalty
    terminal_weight : tw [per (m/s)^2]
    rho_per_nm2 : Tikhonov weight on torque deviations [per Nm^2]
    """

    model: LinearModel
    horizon: int
    v_ref_mps: float
    v_min_mps: float
    v_max_mps: float
    torque_min_nm: float
    torque_max_nm: float
    soft_linear: float
    soft_quadratic: float
    terminal_weight: float
    rho_per_nm2: float

    def row_weights(self, rows: str = "torque") -> np.ndarray:
        """Diagonal of R: 1 at T*(1) (torque rows) or V*(1) (speed rows), falling linearly to 0 at the horizon end.

        Torque rows T(1..N) get ``1 - (j-1)/N``; speed rows V(2..N+1) get ``1 - (k-1)/N``.
        """
        n = self.horizon
        start = 0 if rows == "torque" else 1
        return 1.0 - np.arange(start, start + n) / n

    @cached_property
    def torque_row_map(self) -> np.ndarray:
        """(N, N) map from speed-row to torque-row coefficients: ``M[j, k] = b1 * a^(k-j)`` for ``k >= j``."""
        n = self.horizon
        j, k = np.indices((n, n))
        with np.errstate(over="ignore", invalid="ignore"):
            return np.where(k >= j, self.model.b1 * self.model.a ** np.maximum(k - j, 0).astype(float), 0.0)

    def to_torque_rows(self, x: np.ndarray) -> np.ndarray:
        """Map speed-row coefficients (last axis: rows V(2..N+1)) to torque-row coefficients (rows T(1..N)).

        With ``d_{N+1} = S_{N+1}``, ``d_k = S_k + a d_{k+1}`` the torque-row residual is ``T_j = b1 d_{j+1}``.
        """
        return np.asarray(x, dtype=float) @ self.torque_row_map.T


def kkt_structure(mpc: LinearMPC) -> KKTStructure:
    """The :class:`KKTStructure` of exactly the QP that ``mpc`` (a :class:`~ecocruise.control.LinearMPC`) solves."""
    cfg = mpc.config
    return KKTStructure(model=mpc.linear_model, horizon=int(cfg.horizon), v_ref_mps=float(mpc.v_ref_mps),
                        v_min_mps=float(mpc.v_min_mps), v_max_mps=float(mpc.v_max_mps),
                        torque_min_nm=float(cfg.torque_min_nm), torque_max_nm=float(cfg.torque_max_nm),
                        soft_linear=float(cfg.soft_linear_weight), soft_quadratic=float(cfg.soft_quadratic_weight),
                        terminal_weight=float(cfg.terminal_weight),
                        rho_per_nm2=float(cfg.regularization) / float(cfg.torque_scale_nm) ** 2)


def _alpha_beta(kkt: KKTStructure, v: np.ndarray, t: np.ndarray,
                speed_tol_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """Speed-row coefficients of gamma (alpha) and the known part (beta) for windows (..., N+1) / (..., N).

    Known multipliers of soft speed bounds violated by more than ``speed_tol_mps`` are included in beta;
    speeds within the tolerance of a bound are unknowns (see :func:`_active_columns`).
    """
    m = kkt.model
    n = kkt.horizon
    dv = v - m.v0_mps
    du = t - m.torque0_nm
    r0 = kkt.v_ref_mps - m.v0_mps
    fuel = m.c0 + m.c1 * dv[..., :n] + m.c2 * du                      # m_1..m_N
    e = r0 - dv.mean(axis=-1, keepdims=True)
    # P_j = p_{j+1} = (gamma 2 c2 m_j + 2 rho u_j) / b1 ; rows k = 2..N use P_{k-1} - a P_k, row N+1 uses P_N.
    g_p = 2.0 * m.c2 * fuel / m.b1
    k_p = 2.0 * kkt.rho_per_nm2 * du / m.b1
    alpha = np.empty(dv.shape[:-1] + (n,))
    beta = np.empty_like(alpha)
    alpha[..., :-1] = 2.0 * m.c1 * fuel[..., 1:] + g_p[..., :-1] - m.a * g_p[..., 1:]
    alpha[..., -1] = g_p[..., -1]
    beta[..., :-1] = -2.0 * e / (n + 1) + k_p[..., :-1] - m.a * k_p[..., 1:]
    beta[..., -1] = -2.0 * e[..., 0] / (n + 1) + 2.0 * kkt.terminal_weight * (dv[..., -1] - r0) + k_p[..., -1]
    # Violated soft bounds: nu = w + q s, entering row k as +nu_hi or -nu_lo.
    vs = v[..., 1:]
    over = vs - kkt.v_max_mps
    under = kkt.v_min_mps - vs
    beta = beta + np.where(over > speed_tol_mps, kkt.soft_linear + kkt.soft_quadratic * over, 0.0) \
        - np.where(under > speed_tol_mps, kkt.soft_linear + kkt.soft_quadratic * under, 0.0)
    return alpha, beta


@dataclass(frozen=True)
class WindowFit:
    """The inverse optimization of one window.

    Attributes
    ----------
    gamma : recovered weight (>= 0)
    gamma_unconstrained : the fit with gamma free of its sign constraint (multiplier bounds kept)
    residual : ``||sqrt(R) (Q Y - W)||`` at the solution
    relative_residual : residual relative to ``||sqrt(R) W|| + ||sqrt(R) gamma alpha||`` [-]
    status : :class:`InverseStatus`
    n_active_torque, n_active_speed : bounds detected active (unknown multipliers)
    """

    gamma: float
    gamma_unconstrained: float
    residual: float
    relative_residual: float
    status: InverseStatus
    n_active_torque: int
    n_active_speed: int


def _active_columns(kkt: KKTStructure, v: np.ndarray, t: np.ndarray,
                    cfg: InverseConfig) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Speed-row coefficients (m, N) of the unknown multipliers of one window, their upper bounds, and counts.

    Torque j on a bound adds ``sigma mu / b1`` to ``P_j``: +1/b1 in the row of V(j+1), -a/b1 in the row of V(j).
    A speed V(k) on a bound adds ``sigma nu`` to its own row.
    """
    n = kkt.horizon
    a, b1 = kkt.model.a, kkt.model.b1
    t_hi = t >= kkt.torque_max_nm - cfg.torque_active_tol_nm
    t_lo = ~t_hi & (t <= kkt.torque_min_nm + cfg.torque_active_tol_nm)
    jt = np.flatnonzero(t_hi | t_lo)
    sig_t = np.where(t_hi[jt], 1.0, -1.0)
    cols_t = np.zeros((jt.size, n))
    rows = np.arange(jt.size)
    cols_t[rows, jt] = sig_t / b1
    later = jt >= 1
    cols_t[rows[later], jt[later] - 1] = -a * sig_t[later] / b1
    vs = v[1:]
    v_hi = np.abs(vs - kkt.v_max_mps) <= cfg.speed_active_tol_mps
    v_lo = ~v_hi & (np.abs(vs - kkt.v_min_mps) <= cfg.speed_active_tol_mps)
    js = np.flatnonzero(v_hi | v_lo)
    cols_s = np.zeros((js.size, n))
    cols_s[np.arange(js.size), js] = np.where(v_hi[js], 1.0, -1.0)
    # on the bound nu is in [0, w]; a violation inside the tolerance has nu = w + q s
    upper = np.concatenate([np.full(jt.size, np.inf),
                            np.full(js.size, kkt.soft_linear + kkt.soft_quadratic * cfg.speed_active_tol_mps)])
    return np.vstack([cols_t, cols_s]), upper, int(jt.size), int(js.size)


def _relative(residual: float, beta_norm: float, alpha_norm: float, gamma: float) -> float:
    scale = beta_norm + gamma * alpha_norm
    return residual / scale if scale > 0 else 0.0


def fit_window(kkt: KKTStructure, v_mps: np.ndarray, torque_nm: np.ndarray,
               config: InverseConfig | None = None) -> WindowFit:
    """Recover gamma from one window: speeds ``V*(1..N+1)`` [m/s] and torques ``T*(1..N)`` [Nm] (absolute).

    See the module docstring for the KKT system; eq. 12-14 of the paper.
    """
    cfg = config if config is not None else InverseConfig()
    n = kkt.horizon
    v = np.asarray(v_mps, dtype=float)
    t = np.asarray(torque_nm, dtype=float)
    if v.shape != (n + 1,) or t.shape != (n,):
        raise ValueError(f"window needs {n + 1} speeds and {n} torques, got {v.shape} and {t.shape}")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(t))):
        raise ValueError("window contains non-finite values")
    alpha, beta = _alpha_beta(kkt, v, t, cfg.speed_active_tol_mps)
    cols, upper, n_t, n_s = _active_columns(kkt, v, t, cfg)
    if cfg.rows == "torque":
        alpha, beta = kkt.to_torque_rows(alpha), kkt.to_torque_rows(beta)
        cols = kkt.to_torque_rows(cols)
    sw = np.sqrt(kkt.row_weights(cfg.rows))
    aw, bw = sw * alpha, sw * beta
    alpha_norm, beta_norm = float(np.linalg.norm(aw)), float(np.linalg.norm(bw))
    if cols.shape[0] == 0:
        return _closed_form(aw, bw, n_t, n_s, cfg)
    extra = sw[:, None] * cols.T
    design = np.column_stack([aw, extra])
    lower = np.zeros(design.shape[1])
    upper_b = np.array([np.inf, *upper])
    # gamma is identifiable only if its column is not in the span of the multiplier columns (e.g. a window
    # whose torques all sit on a bound satisfies the conditions for any gamma).
    proj, *_ = np.linalg.lstsq(extra, aw, rcond=None)
    unidentifiable = float(np.linalg.norm(aw - extra @ proj)) <= 1e-8 * alpha_norm
    if alpha_norm <= 1e-12 * max(beta_norm, 1.0) or unidentifiable:
        design, lower, upper_b = design[:, 1:], lower[1:], upper_b[1:]
        sol = lsq_linear(design, -bw, bounds=(lower, upper_b), method="bvls")
        res = float(np.linalg.norm(design @ sol.x + bw))
        return WindowFit(0.0, math.nan, res, _relative(res, beta_norm, 0.0, 0.0), InverseStatus.DEGENERATE, n_t, n_s)
    sol = lsq_linear(design, -bw, bounds=(lower, upper_b), method="bvls")
    gamma = float(max(sol.x[0], 0.0))
    res = float(np.linalg.norm(design @ sol.x + bw))
    status = InverseStatus.OK
    gamma_unc = gamma
    if gamma <= 1e-15:
        lower_free = lower.copy()
        lower_free[0] = -np.inf
        free = lsq_linear(design, -bw, bounds=(lower_free, upper_b), method="bvls")
        gamma_unc = float(free.x[0])
        if gamma_unc < 0:
            status = InverseStatus.CLIPPED_NEGATIVE
    return WindowFit(gamma, gamma_unc, res, _relative(res, beta_norm, alpha_norm, gamma), status, n_t, n_s)


def _closed_form(aw: np.ndarray, bw: np.ndarray, n_t: int, n_s: int, cfg: InverseConfig) -> WindowFit:
    aa = float(aw @ aw)
    bb = float(bw @ bw)
    if aa <= 1e-24 * max(bb, 1.0):
        return WindowFit(0.0, math.nan, math.sqrt(bb), 1.0 if bb > 0 else 0.0, InverseStatus.DEGENERATE, n_t, n_s)
    g_unc = -float(aw @ bw) / aa
    gamma = max(g_unc, 0.0)
    res = float(np.linalg.norm(gamma * aw + bw))
    status = InverseStatus.CLIPPED_NEGATIVE if g_unc < 0 else InverseStatus.OK
    return WindowFit(gamma, g_unc, res, _relative(res, math.sqrt(bb), math.sqrt(aa), gamma), status, n_t, n_s)


@dataclass(frozen=True, eq=False)
class InverseResult:
    """gamma along a trajectory, one value per step (segment).

    Attributes
    ----------
    position_m : start of each step [m]
    gamma : recovered weight per step [-] (>= 0; END_OF_ROAD steps hold the last full window's value)
    gamma_unconstrained : the fit without the sign constraint (nan where undefined)
    residual, relative_residual : fit residual per step (absolute, relative)
    status : :class:`InverseStatus` code per step (int8)
    poor_fit : relative residual above ``poor_fit_threshold``
    n_active_torque, n_active_speed : active bounds per window
    n_windows : number of full windows (steps with a complete horizon ahead)
    v_ref_mps, horizon, road_name, runtime_s
    """

    position_m: np.ndarray
    gamma: np.ndarray
    gamma_unconstrained: np.ndarray
    residual: np.ndarray
    relative_residual: np.ndarray
    status: np.ndarray
    poor_fit: np.ndarray
    n_active_torque: np.ndarray
    n_active_speed: np.ndarray
    n_windows: int
    v_ref_mps: float
    horizon: int
    road_name: str
    runtime_s: float

    #: what :attr:`weight` holds (the paper formulation's ``weight_name``)
    weight_name = "gamma"

    @property
    def weight(self) -> np.ndarray:
        """The tuned weight per step, gamma [-] (the formulation-neutral name; the eco result holds lambda)."""
        return self.gamma

    @property
    def valid(self) -> np.ndarray:
        """Steps with a full window (not END_OF_ROAD): the rows to train on."""
        return self.status != InverseStatus.END_OF_ROAD

    def summary(self) -> dict[str, float | int | str]:
        """Headline figures over the full windows."""
        g = self.gamma[self.valid]
        r = self.relative_residual[self.valid]
        return {"road": self.road_name, "v_ref_mps": self.v_ref_mps, "n_windows": int(self.n_windows),
                "gamma_median": float(np.median(g)), "gamma_p05": float(np.percentile(g, 5)),
                "gamma_p95": float(np.percentile(g, 95)), "gamma_zero_fraction": float(np.mean(g <= 0.0)),
                "residual_median": float(np.median(r)), "poor_fit_fraction": float(np.mean(self.poor_fit[self.valid])),
                "runtime_s": self.runtime_s}


def inverse_gamma(kkt: KKTStructure, v_mps: np.ndarray, torque_nm: np.ndarray, ds_m: float = 30.0,
                  road_name: str = "", config: InverseConfig | None = None) -> InverseResult:
    """gamma at every step of a trajectory (eq. 13-14 per receding-horizon window).

    Parameters
    ----------
    kkt : the LMPC structure (:func:`kkt_structure` of the LMPC that will use the gammas)
    v_mps : speeds at the P+1 grid points [m/s] (the DP optimum)
    torque_nm : torques of the P segments [Nm]
    ds_m : position step [m]
    road_name : label for the result
    config : tolerances

    Returns
    -------
    InverseResult
        One gamma per segment; the last N segments (no full window ahead) hold the last full window's gamma.
    """
    t_start = time.perf_counter()
    cfg = config if config is not None else InverseConfig()
    n = kkt.horizon
    v = np.asarray(v_mps, dtype=float)
    t = np.asarray(torque_nm, dtype=float)
    p = t.size
    if v.shape != (p + 1,):
        raise ValueError(f"need len(v_mps) == len(torque_nm) + 1, got {v.size} and {p}")
    if p < n:
        raise ValueError(f"trajectory of {p} steps is shorter than the horizon N = {n}")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(t))):
        raise ValueError("trajectory contains non-finite values")
    n_win = p - n + 1
    vw = sliding_window_view(v, n + 1)[:n_win]
    tw = sliding_window_view(t, n)[:n_win]
    alpha, beta = _alpha_beta(kkt, vw, tw, cfg.speed_active_tol_mps)
    if cfg.rows == "torque":
        alpha, beta = kkt.to_torque_rows(alpha), kkt.to_torque_rows(beta)
    sw = np.sqrt(kkt.row_weights(cfg.rows))
    aw, bw = alpha * sw, beta * sw
    aa = np.einsum("ij,ij->i", aw, aw)
    bb = np.einsum("ij,ij->i", bw, bw)
    ab = np.einsum("ij,ij->i", aw, bw)
    degenerate = aa <= 1e-24 * np.maximum(bb, 1.0)
    g_unc = np.where(degenerate, np.nan, -ab / np.where(degenerate, 1.0, aa))
    gamma = np.where(degenerate, 0.0, np.maximum(g_unc, 0.0))
    res = np.sqrt(np.maximum(gamma**2 * aa + 2 * gamma * ab + bb, 0.0))
    scale = np.sqrt(bb) + gamma * np.sqrt(aa)
    rel = np.where(scale > 0, res / np.where(scale > 0, scale, 1.0), 0.0)
    status = np.where(degenerate, InverseStatus.DEGENERATE,
                      np.where(g_unc < 0, InverseStatus.CLIPPED_NEGATIVE, InverseStatus.OK)).astype(np.int8)
    n_t = np.zeros(n_win, dtype=np.int16)
    n_s = np.zeros(n_win, dtype=np.int16)
    # Windows with a torque or speed on a bound have unknown multipliers: solve those one by one.
    tol_t, tol_v = cfg.torque_active_tol_nm, cfg.speed_active_tol_mps
    t_on = (tw >= kkt.torque_max_nm - tol_t) | (tw <= kkt.torque_min_nm + tol_t)
    v_on = (np.abs(vw[:, 1:] - kkt.v_max_mps) <= tol_v) | (np.abs(vw[:, 1:] - kkt.v_min_mps) <= tol_v)
    for i in np.flatnonzero(t_on.any(axis=1) | v_on.any(axis=1)):
        fit = fit_window(kkt, vw[i], tw[i], cfg)
        gamma[i], g_unc[i], res[i], rel[i] = fit.gamma, fit.gamma_unconstrained, fit.residual, fit.relative_residual
        status[i], n_t[i], n_s[i] = fit.status, fit.n_active_torque, fit.n_active_speed

    # Unidentifiable windows take gamma from their identifiable neighbours (linear in between, held at the ends):
    # the LMPC needs a weight there, and any weight reproduces such a window.
    bad = status == InverseStatus.DEGENERATE
    if bad.all():
        gamma[:] = 0.0
    elif bad.any():
        idx = np.arange(n_win)
        gamma[bad] = np.interp(idx[bad], idx[~bad], gamma[~bad])

    def pad(x: np.ndarray, fill: float | int) -> np.ndarray:
        return np.concatenate([x, np.full(p - n_win, fill, dtype=x.dtype)])

    last = float(gamma[-1])
    return InverseResult(
        position_m=np.arange(p) * float(ds_m), gamma=pad(gamma, last), gamma_unconstrained=pad(g_unc, np.nan),
        residual=pad(res, np.nan), relative_residual=pad(rel, np.nan),
        status=pad(status, np.int8(InverseStatus.END_OF_ROAD)),
        poor_fit=pad(rel > cfg.poor_fit_threshold, False), n_active_torque=pad(n_t, 0), n_active_speed=pad(n_s, 0),
        n_windows=int(n_win), v_ref_mps=float(kkt.v_ref_mps), horizon=n, road_name=road_name,
        runtime_s=time.perf_counter() - t_start)


@dataclass(frozen=True)
class PretunedGamma:
    """The DP optimum of a road and the gamma(k) recovered from it by inverse optimization."""

    dp: DPSolution
    inverse: InverseResult


def pretuned_gamma(road: Road, v_ref_mps: float, params: VehicleParams,
                   mpc_config: MPCConfig | None = None, dp: DPSolution | None = None,
                   dp_bounds: DPBounds | None = None, dp_grid: DPGrid | None = None,
                   inverse_config: InverseConfig | None = None, dp_method: str = "lagrange") -> PretunedGamma:
    """DP on ``road`` at ``v_ref_mps`` (unless given), then gamma(k) by inverse optimization (paper section 5).

    The KKT structure is that of the LMPC built with ``mpc_config``, i.e. exactly the controller that will
    use the gammas (PT-MPC) or learn from them (the tuner). The training set (:mod:`ecocruise.tuning`), PT-MPC
    and the CLI all go through this one chain. Without ``dp_bounds`` the DP is held to the LMPC's own torque
    bounds (:meth:`DPBounds.around` with ``mpc_config``'s), so that the optimum it learns from is one the LMPC
    can reproduce; the DP of the vehicle itself may go above them on a climb (a kickdown's force).
    """
    cfg = mpc_config if mpc_config is not None else MPCConfig.for_vehicle(params)
    if dp_bounds is None:
        dp_bounds = DPBounds.around(v_ref_mps, torque_min_nm=cfg.torque_min_nm, torque_max_nm=cfg.torque_max_nm)
    sol = dp if dp is not None else solve_dp(road, v_ref_mps, params, bounds=dp_bounds, method=dp_method,
                                             grid=dp_grid)
    kkt = kkt_structure(LinearMPC(params, v_ref_mps, cfg))
    inv = inverse_gamma(kkt, sol.v_mps, sol.torque_nm, ds_m=road.ds_m, road_name=road.name, config=inverse_config)
    return PretunedGamma(dp=sol, inverse=inv)
