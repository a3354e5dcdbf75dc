"""The condensed eco QP of one set point: its variables, rows and objective, built once per set point.

The QP (what the KKT conditions of an inverse optimization will need)
--------------------------------------------------------------------
Variables ``x = [u, z]`` (n = 2N): ``u_k = (T_k - T0) / s`` (scaled torque deviation, ``s =
MPCConfig.torque_scale_nm``, ``T0`` the flat-road equilibrium torque at V0) and ``z_k`` the fuel of segment
k [g], k = 1..N. Speeds are eliminated (condensed) with the prediction matrices of
:func:`ecocruise.control.prediction_matrices`: ``V = V0 + o + S u`` with the free response
``o = sx (V1 - V0) + sg phi`` and ``S = s su`` (V(1..N+1), m/s).

The objective is divided by the price of time, so that it is measured in seconds and ``mu = 1 / (1000
lambda)`` [s/g] multiplies the fuel side; the Hessian and the row matrix then do not depend on lambda and
DAQP keeps its factorization when lambda changes every step::

    J(x) = sum_{k=1..N} tau(V(k))                                   time of segment k at its start speed
           + mu * [ sum_{k=1..N} z_k - K (V(N+1) - V0) ]              fuel, minus the terminal value
           + rho_u |u|^2 + rho_z |z|^2                               regularization (H definite)
           + soft penalties of the rows below

    tau(V) = ds/V0 - ds/V0^2 (V - V0) + ds/V0^3 (V - V0)^2           second-order expansion of ds/V

The rows ``A x in [lower, upper]`` (all soft in the :class:`~ecocruise.control.SoftQP` sense), in this order:

* rows ``0 .. N-1``, the speed band: ``A x = S[1:] u = V(2..N+1) - V0 - o[1:]`` in
  ``[Vmin - V0 - o[1:], Vmax - V0 - o[1:]]``, weights ``EcoSettings.band_soft_*``;
* row ``N + j N + k - 1`` for line ``j = 0..L-1`` (0 the first coast line) and stage ``k = 1..N``, the epigraph:
  ``A x = z_k - beta_j s u_k >= c_j(V_k^h) + beta_j T0`` (the upper side is never active), with an
  exact-penalty weight far above the row's multiplier (at most ``mu + 2 rho_z z_k``), so that the rows hold
  exactly;

and the hard simple bounds ``u in [(Tmin - T0)/s, (Tmax - T0)/s]``, ``z in [0, z_max]`` (``z >= 0`` is the
hull's zero line up to the cut point; ``z_max`` lies above any segment's fuel and is never active). With ``G = 2
(ds/V0^3) S[:N]' S[:N]``, ``H = blockdiag(G + 2 rho_u I, 2 rho_z I)`` and
``f = [S[:N]' (2 (ds/V0^3) o[:N] - ds/V0^2) - mu K S[N]',  mu 1]``. The inverse optimization of lambda
from the DP therefore has one unknown ``mu`` entering the stationarity condition
``H x + f + dual_bounds + A' dual_rows = 0`` linearly (``f = f_time + mu f_fuel``), as gamma does in the
paper's eq. 10; by stationarity in ``z_k`` the epigraph multipliers of a fuelled stage (``z_k > 0``, active
lower sides, negative in the module convention of :mod:`ecocruise.control`) sum to ``-(mu + 2 rho_z z_k)``.

Choices and why
---------------
* The hull lines have slopes fixed at V0 (the coast lines' slopes and the tangent slopes above the pulse
  torque, :func:`fuel_hull`), and at each step's speeds only their intercepts are re-evaluated (the
  supporting line of the hull at that speed with that slope). The row matrix therefore never changes (only
  bounds do).
* The speed at which the intercepts are evaluated (``V_k^h``) is the measured speed, for every stage
  (``EcoSettings.hull_speed = "current"``). ``"plan"`` takes the previous plan's speeds shifted by one
  segment instead, the speed each segment was expected to be driven at; on the first 80 km of the training
  road trp it saved less (3.27 % and 1.57 % against PI at 25 and 30 m/s, against 3.34 % and 1.63 %): the
  coast rule makes the driven speeds depart from the plan's, and the intercepts barely change over the
  band.
* The segment time uses the speed at the segment start, as the explicit-Euler model (eq. 3a) and the DP do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from ..model import LinearModel, VehicleParams
from ._eco_settings import EcoSettings
from ._fuel_hull import _G_PER_KG, FuelHull, SteadyCruise, steady_cruise
from ._mpc import MPCConfig
from ._qp import LinearizedAt, PredictionMatrices, SoftQP, _soft_qp_unchecked, prediction_matrices

__all__ = ["CondensedEco", "condense_eco", "plan_torque_max_nm"]

#: The lower side of a lead-gap row that does not bind (no lead ahead) [m/s summed over the stages].
_GAP_INACTIVE = -1.0e4

# ---------------------------------------------------------------------------------------------------
# The condensed eco QP
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class CondensedEco(LinearizedAt):
    """The eco QP of one set point, condensed (module docstring for the variables, rows and objective).

    Build with :func:`condense_eco`; :meth:`build` assembles the :class:`~ecocruise.control.SoftQP` of one step.

    Attributes
    ----------
    model : the linear model at V0 (eq. 6a)
    hull : the fuel hull (slopes fixed at V0)
    steady : lambda0 and the terminal value K (:func:`steady_cruise`)
    horizon : N
    torque_scale_nm : s [Nm]
    prediction : speed prediction matrices (V(1..N+1))
    hessian : (2N, 2N) H, independent of lambda and of the step
    row_matrix : (N + L N + G, 2N) A: band rows, then the epigraph rows line by line, then the G lead-gap rows
    soft_linear, soft_quadratic : (N + L N + G,) the rows' penalty weights
    n_gap_rows : G, N - 1 where the QP follows a lead (:func:`condense_eco` ``following``), else 0
    x_lower, x_upper : (2N,) hard simple bounds on ``[u, z]`` at the torque bounds
    z_max_g : upper bound of ``z`` [g] (never active)
    torque_max_nm : the upper torque bound of the plan [Nm] (:attr:`EcoSettings.climb_torque`)
    """

    model: LinearModel
    hull: FuelHull
    steady: SteadyCruise
    horizon: int
    torque_scale_nm: float
    prediction: PredictionMatrices
    hessian: np.ndarray
    row_matrix: np.ndarray
    soft_linear: np.ndarray
    soft_quadratic: np.ndarray
    x_lower: np.ndarray
    x_upper: np.ndarray
    z_max_g: float
    hull_speed_range_mps: tuple[float, float]
    torque_max_nm: float
    n_gap_rows: int
    # Per-step terms. One matvec of [V1 - V0, phi] with _step_matrix, plus _step_offset, gives the free
    # response dV(1..N+1) (rows 0..N) and the time part of f_u (rows N+1..2N); the terminal row S[N] of the
    # speed matrix S, the epigraph offsets beta_j T0 (L, N) and the row upper bounds with the epigraph rows'
    # (never active, so constant) upper sides filled in complete a step; S turns u into the speeds V(1..N+1).
    _step_matrix: np.ndarray = field(repr=False)
    _step_offset: np.ndarray = field(repr=False)
    _epi_offset: np.ndarray = field(repr=False)
    _upper_template: np.ndarray = field(repr=False)
    _speed_matrix: np.ndarray = field(repr=False)
    # The blocks of H and A that are not zero or identity (row_values, hessian_product): the band rows' u
    # block is S[1:], then the epigraph rows' u coefficients beta_j s per line, H's u block and its z diagonal.
    _epi_slopes: np.ndarray = field(repr=False)
    _hessian_u: np.ndarray = field(repr=False)
    _hessian_z: float = field(repr=False)
    # rho_u: with it, 1/2 u'H_u u = (ds/V0^3) |S[:N] u|^2 + rho_u |u|^2 (objective).
    _regularization_u: float = field(repr=False)
    # ds/V0^3, ds/V0^2 and N ds/V0: the segment times' expansion in the objective's constant.
    _time_coefficients: tuple[float, float, float] = field(repr=False)

    @property
    def n_band_rows(self) -> int:
        """N: rows 0..N-1 are the speed band on V(2..N+1)."""
        return self.horizon

    def epigraph_row(self, line: int, stage: int) -> int:
        """Row index of line ``line`` (0 = secant) at stage ``stage`` (1..N)."""
        return self.horizon * (1 + line) + stage - 1

    def free_response(self, v1_mps: float, grade: ArrayLike) -> np.ndarray:
        """Speed deviations dV(1..N+1) [m/s] with ``dT = 0``: ``sx dV(1) + sg phi``."""
        return self.prediction.sx * (v1_mps - self.v0_mps) + self.prediction.sg @ np.asarray(grade, dtype=float)

    def row_values(self, x: np.ndarray) -> np.ndarray:
        """``A x`` (N + L N,) of ``x = [u, z]`` from the blocks of :attr:`row_matrix`.

        The band rows are ``S[1:] u`` and the epigraph rows ``z_k - beta_j s u_k``: a 60 x 60 product and one
        outer product instead of the dense (N + L N) x 2N one, which would stream 288 kB through the cache at
        every step's validation (and evict DAQP's workspace). Equal to ``row_matrix @ x`` up to rounding.
        """
        return self._rows(self._speed_matrix[1:] @ x[:self.horizon], x)

    def _rows(self, band: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``A x`` from its band rows ``band = S[1:] u`` (N,): the epigraph rows ``z_k - beta_j s u_k`` added."""
        n = self.horizon
        out = np.empty(self.row_matrix.shape[0])
        out[:n] = band
        end = out.size - self.n_gap_rows
        epi = out[n:end].reshape(-1, n)
        np.multiply.outer(self._epi_slopes, x[:n], out=epi)
        np.subtract(x[n:], epi, out=epi)
        if self.n_gap_rows:
            self._gap_rows(band, out[end:])
        return out

    def _gap_rows(self, band: np.ndarray, out: np.ndarray) -> np.ndarray:
        """The gap rows ``-sum_{i<=k} S[i] u`` (k = 2..N) into ``out`` (G,): the running sums of the band rows
        ``band = S[1:] u``, negated."""
        np.cumsum(band[:self.horizon - 1], out=out)
        return np.negative(out, out=out)

    def gap_row_values(self, x: np.ndarray) -> np.ndarray:
        """The lead-gap rows of ``A x`` (G,) alone: what :meth:`row_values` gives in its last G entries, without
        the band's and the epigraph's."""
        return self._gap_rows(self._speed_matrix[1:] @ x[:self.horizon], np.empty(self.n_gap_rows))

    def hessian_product(self, x: np.ndarray) -> np.ndarray:
        """``H x`` (2N,) from H's blocks (the u block and the z diagonal ``2 rho_z``), as :meth:`row_values`."""
        n = self.horizon
        out = np.empty(2 * n)
        np.matmul(self._hessian_u, x[:n], out=out[:n])
        np.multiply(x[n:], self._hessian_z, out=out[n:])
        return out

    def objective(self, qp: SoftQP, x: np.ndarray) -> float:
        """The whole objective of ``qp`` (a step QP of this structure) at ``x = [u, z]``, penalties included.

        One product ``S u`` gives both what the generic objective takes two dense products for: the band rows
        ``S[1:] u`` and, since ``H_u = 2 (ds/V0^3) S[:N]' S[:N] + 2 rho_u I``, the quadratic term
        ``1/2 u'H_u u = (ds/V0^3) |S[:N] u|^2 + rho_u |u|^2``. Equal to :meth:`SoftQP.objective` of the dense
        QP up to rounding; the validation evaluates it at every step.
        """
        n = self.horizon
        u = x[:n]
        z = x[n:]
        su = self._speed_matrix @ u
        head = su[:n]
        quadratic = (self._time_coefficients[0] * float(head @ head) + self._regularization_u * float(u @ u)
                     + 0.5 * self._hessian_z * float(z @ z) + float(qp.f @ x) + qp.constant)
        return quadratic + qp.penalty_of_rows(self._rows(su[1:], x))

    def build(self, v1_mps: float, grade: np.ndarray, lambda_kg_s: float, hull_speeds_mps: np.ndarray,
              v_min_mps: float, v_max_mps: float) -> SoftQP:
        """The :class:`~ecocruise.control.SoftQP` of one step (inputs trusted; :class:`EcoMPC` checks them).

        Parameters
        ----------
        v1_mps : measured speed V(1) [m/s]
        grade : (N,) previewed grades [rise/run]
        lambda_kg_s : price of time [kg/s], > 0
        hull_speeds_mps : (N,) speeds at which segment k's hull intercepts are evaluated, or one speed for
            every stage [m/s]
        v_min_mps, v_max_mps : soft speed band [m/s]
        """
        return self._assemble(v1_mps, grade, lambda_kg_s, hull_speeds_mps, v_min_mps, v_max_mps)[0]

    def _assemble(self, v1_mps: float, grade: np.ndarray, lambda_kg_s: float, hull_speeds_mps: np.ndarray | float,
                  v_min_mps: float | np.ndarray, v_max_mps: float | np.ndarray, torque_up_nm: float | None = None,
                  gap_lower: np.ndarray | None = None) -> tuple[SoftQP, np.ndarray]:
        """:meth:`build`, and the free response dV(1..N+1) [m/s] it computed (the predicted speeds reuse it).

        ``v_min_mps`` and ``v_max_mps`` may be (N,) per stage (the band on V(2..N+1)); ``gap_lower`` is the (G,)
        lower sides of the lead-gap rows (:func:`ecocruise.control._eco_lead.gap_row_lower`), None: inactive.
        """
        n = self.horizon
        v0 = self.v0_mps
        mu = 1.0 / (_G_PER_KG * lambda_kg_s)
        mu_k = mu * self.steady.terminal_value_g_per_mps
        p = np.empty(n + 1)
        p[0] = v1_mps - v0
        p[1:] = grade
        y = self._step_matrix @ p
        y += self._step_offset
        free = y[:n + 1]
        f = np.empty(2 * n)
        np.multiply(self._speed_matrix[n], -mu_k, out=f[:n])
        f[:n] += y[n + 1:]
        f[n:] = mu
        o = free[:n]
        c3, c2, c1 = self._time_coefficients
        constant = (c3 * float(o @ o) - c2 * float(np.add.reduce(o))) + c1 - mu_k * float(free[n])
        lower = np.empty(self.row_matrix.shape[0])
        upper = self._upper_template.copy()  # the epigraph rows' upper sides are constant
        np.subtract(v_min_mps - v0, free[1:], out=lower[:n])
        np.subtract(v_max_mps - v0, free[1:], out=upper[:n])
        v_lo, v_hi = self.hull_speed_range_mps
        end = lower.size - self.n_gap_rows
        epi = lower[n:end].reshape(-1, n)
        if self.n_gap_rows:
            lower[end:] = _GAP_INACTIVE if gap_lower is None else gap_lower
        if not isinstance(hull_speeds_mps, np.ndarray):
            # One speed for every stage: L intercepts, broadcast over the stages.
            c = self.hull.intercepts_at_g(min(max(float(hull_speeds_mps), v_lo), v_hi))
            np.add(c[:, None], self._epi_offset, out=epi)
        else:
            np.add(self.hull.intercepts_by_line_g(np.clip(hull_speeds_mps, v_lo, v_hi)), self._epi_offset, out=epi)
        x_upper = self.x_upper
        if torque_up_nm is not None and torque_up_nm > self.torque_max_nm:
            x_upper = x_upper.copy()
            x_upper[:n] = (torque_up_nm - self.torque0_nm) / self.torque_scale_nm
        qp = _soft_qp_unchecked(H=self.hessian, f=f, A=self.row_matrix, lower=lower, upper=upper,
                                x_lower=self.x_lower, x_upper=x_upper, soft_linear=self.soft_linear,
                                soft_quadratic=self.soft_quadratic, constant=constant, _structure=self)
        return qp, free

    def torques_nm(self, x: ArrayLike) -> np.ndarray:
        """Absolute torques ``T0 + s u`` [Nm] of ``x = [u, z]``."""
        return self.torque0_nm + self.torque_scale_nm * np.asarray(x, dtype=float)[:self.horizon]

    def speeds_mps(self, v1_mps: float, grade: ArrayLike, x: ArrayLike) -> np.ndarray:
        """Predicted absolute speeds V(1..N+1) [m/s] of the linear model."""
        p = self.prediction
        du = self.torque_scale_nm * np.asarray(x, dtype=float)[:self.horizon]
        return self.v0_mps + p.sx * (v1_mps - self.v0_mps) + p.su @ du + p.sg @ np.asarray(grade, dtype=float)

    def _speeds_from_free(self, free: np.ndarray, x: np.ndarray) -> np.ndarray:
        """:meth:`speeds_mps` from the free response of :meth:`_assemble` (``V0 + free + s S u``)."""
        v = self._speed_matrix @ x[:self.horizon]
        v += free
        v += self.v0_mps
        return v

    def hold_x(self, torque_nm: ArrayLike, hull_speeds_mps: ArrayLike) -> np.ndarray:
        """``x = [u, z]`` of a given torque plan with ``z`` on the hull model (feasible for the epigraph)."""
        t = np.asarray(torque_nm, dtype=float)
        u = np.clip((t - self.torque0_nm) / self.torque_scale_nm, self.x_lower[:self.horizon],
                    self.x_upper[:self.horizon])
        z = self.hull.fuel_g(self.torques_nm(u), np.clip(hull_speeds_mps, *self.hull_speed_range_mps))
        return np.concatenate([u, np.minimum(z, self.z_max_g)])


def plan_torque_max_nm(params: VehicleParams, v_ref_mps: float, config: MPCConfig, settings: EcoSettings) -> float:
    """The upper torque bound of the eco plan at set point ``v_ref_mps`` [Nm] (:attr:`EcoSettings.climb_torque`).

    With the climbing bound: the smallest ``T6_max(V)`` over the speed band ``[Vref - band_below, Vref +
    band_above]`` (31 speeds), never below ``config.torque_max_nm``; without it, ``config.torque_max_nm``. A pure
    function of the vehicle and the settings, so that the DP the QP is inverted against can take the same bound
    without building the QP.
    """
    if not settings.climb_torque:
        return float(config.torque_max_nm)
    from ..model import max_tractive_torque_6th_nm

    band = np.linspace(max(v_ref_mps - config.band_below_mps, 0.5), v_ref_mps + config.band_above_mps, 31)
    return max(float(config.torque_max_nm), float(np.min(max_tractive_torque_6th_nm(band, params))))


def condense_eco(model: LinearModel, hull: FuelHull, horizon: int, config: MPCConfig,
                 settings: EcoSettings, torque_max_nm: float | None = None, following: bool = False) -> CondensedEco:
    """Condense the eco QP around ``model``'s linearization point (module docstring for the structure).

    Parameters
    ----------
    model : the linear model at V0 = Vref (:func:`ecocruise.model.linearize`)
    hull : :func:`fuel_hull` at V0
    horizon : N
    config : the shared MPC settings (torque scale and bounds, band)
    settings : the eco settings (weights, regularization)
    torque_max_nm : the plan's upper torque bound [Nm] (default ``config.torque_max_nm``;
        :class:`EcoMPC` passes its climbing bound, :attr:`EcoSettings.climb_torque`)
    following : add the N - 1 lead-gap rows (module notes), inactive until a step gives their lower sides
    """
    t_max = float(config.torque_max_nm if torque_max_nm is None else torque_max_nm)
    if not (math.isfinite(t_max) and t_max > config.torque_min_nm):
        raise ValueError(f"torque_max_nm must be finite and above the lower bound, got {torque_max_nm!r}")
    n = int(horizon)
    if n < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    s = float(config.torque_scale_nm)
    v0, t0, ds = model.v0_mps, model.torque0_nm, model.ds_m
    pred = prediction_matrices(model.a, model.b1, model.b2, n)
    steady = steady_cruise(hull.params, model, hull)
    big_s = s * pred.su                                   # (N+1, N): speed per unit u
    s_n = big_s[:n]
    c2 = ds / v0 ** 3
    h_u = 2.0 * c2 * (s_n.T @ s_n) + 2.0 * settings.regularization_u * np.eye(n)
    h_u = 0.5 * (h_u + h_u.T)  # exact symmetry: DAQP factors H and the validation recomputes objectives
    hessian = np.zeros((2 * n, 2 * n))
    hessian[:n, :n] = h_u
    hessian[n:, n:] = 2.0 * settings.regularization_z * np.eye(n)
    n_lines = hull.n_lines
    n_gap = n - 1 if following else 0
    rows = np.zeros((n * (1 + n_lines) + n_gap, 2 * n))
    rows[:n, :n] = big_s[1:]
    if n_gap:
        rows[n * (1 + n_lines):, :n] = -np.cumsum(big_s[1:n], axis=0)
    eye = np.eye(n)
    for j, beta in enumerate(hull.slopes_g_per_nm):
        rows[n * (1 + j):n * (2 + j), :n] = -beta * s * eye
        rows[n * (1 + j):n * (2 + j), n:] = eye
    # A gap row's violation of 1 m/s is a time shortfall of about ds/V0^2 seconds.
    fol, c_gap = settings.following, ds / v0 ** 2
    soft_linear = np.concatenate([np.full(n, settings.band_soft_linear),
                                  np.full(n * n_lines, settings.epigraph_soft_linear),
                                  np.full(n_gap, fol.gap_soft_linear * c_gap)])
    soft_quadratic = np.concatenate([np.full(n, settings.band_soft_quadratic),
                                     np.full(n * n_lines, settings.epigraph_soft_quadratic),
                                     np.full(n_gap, fol.gap_soft_quadratic * c_gap ** 2)])
    # Hull speeds are clipped to the band widened by its width, where the map is known to be well behaved.
    band = max(config.band_below_mps, config.band_above_mps)
    v_range = (max(v0 - 2.0 * band, 1.0), v0 + 2.0 * band)
    grid = np.linspace(*v_range, 41)
    z_max = 2.0 * float(hull.map_fuel_g(np.full_like(grid, t_max), grid).max()) + 1.0
    x_lower = np.concatenate([np.full(n, (config.torque_min_nm - t0) / s), np.zeros(n)])
    x_upper = np.concatenate([np.full(n, (t_max - t0) / s), np.full(n, z_max)])
    # Largest value of z - beta (T - T0) over the box: the epigraph rows' upper side, one above it.
    epi_upper = np.repeat(z_max + hull.slopes_g_per_nm * (t0 - config.torque_min_nm) + 1.0, n)
    arrays = dict(hessian=hessian, row_matrix=rows, soft_linear=soft_linear, soft_quadratic=soft_quadratic,
                  x_lower=x_lower, x_upper=x_upper,
                  _step_matrix=np.vstack([np.column_stack([pred.sx, pred.sg]),
                                          (2.0 * c2) * (s_n.T @ np.column_stack([pred.sx[:n], pred.sg[:n]]))]),
                  _step_offset=np.concatenate([np.zeros(n + 1), -(ds / v0 ** 2) * s_n.sum(axis=0)]),
                  _epi_offset=np.repeat(hull.slopes_g_per_nm * t0, n).reshape(-1, n),
                  _upper_template=np.concatenate([np.zeros(n), epi_upper, np.full(n_gap, -_GAP_INACTIVE)]),
                  _speed_matrix=big_s.copy(),
                  _epi_slopes=hull.slopes_g_per_nm * s,
                  _hessian_u=np.ascontiguousarray(hessian[:n, :n]))
    for arr in arrays.values():
        arr.setflags(write=False)
    return CondensedEco(model=model, hull=hull, steady=steady, horizon=n, torque_scale_nm=s, prediction=pred,
                        z_max_g=z_max, hull_speed_range_mps=v_range, torque_max_nm=t_max, n_gap_rows=n_gap,
                        _hessian_z=float(hessian[n, n]), _regularization_u=float(settings.regularization_u),
                        _time_coefficients=(ds / v0 ** 3, ds / v0 ** 2, n * ds / v0), **arrays)
