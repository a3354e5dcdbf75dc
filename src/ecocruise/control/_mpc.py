"""The linear MPC (LMPC) of the paper's section 3 (eqs. 5-6), with a per-step fuel weight gamma.

:class:`LinearMPC` linearizes the vehicle at the speed set point (:func:`ecocruise.model.linearize`),
condenses the MPC to a QP in the N torques (:func:`ecocruise.control.condense`) and solves it every step
with DAQP, falling back to a second backend when DAQP fails or returns an unusable answer. gamma is an
argument of every solve, so the same object serves the fixed-gamma LMPC, the pre-tuned PT-MPC and the
auto-tuned AT-MPC (section 6), which change it at every step.

The problem (paper eq. 5 and 6, deviations around the linearization point (V0, T0) = (Vref, T_eq(Vref)))::

    min  gamma * sum_{k=1..N} mf*(k)^2 + (Vref - 1/(N+1) sum_{k=1..N+1} V(k))^2
         [+ terminal_weight * (V(N+1) - Vref)^2]
    s.t. dV(k+1) = a dV(k) + b1 dT(k) + b2 phi(k),   V(1) = Vi,
         Vmin <= V(k) <= Vmax, k = 2..N+1   (soft, see below),
         Tmin <= T(k) <= Tmax,  k = 1..N    (hard)

with ``mf*(k) = c0 + c1 dV(k) + c2 dT(k)`` [kg/h, absolute]. The paper's eq. 5 writes the mean with
1/N over the N+1 speeds; its inverse-optimization objective (eq. 11) uses 1/(N+1), which is the true
mean and is used here. The speed bounds are soft: each violation ``s`` [m/s] costs
``soft_linear_weight * s + soft_quadratic_weight / 2 * s^2``. The defaults (10 per m/s, 100 per
(m/s)^2) put the linear part 9 times above the largest speed-bound multiplier measured in closed loop
on rp1 (0.22, 0.65 and 1.09 for gamma = 0.001, 0.003 and 0.005), so the penalty is exact: whenever
the hard-constrained problem is feasible with multipliers below that weight, the soft QP has the same
solution (no slack); otherwise the violation is the least the torque limits allow, traded against the
objective. The exact QP (with the scaling ``u = dT / torque_scale_nm`` and a 1e-6 Tikhonov term on
``u``) and the multiplier conventions for the inverse optimization are in :mod:`ecocruise.control`.

Formulations
------------
What the MPC controllers solve is one strategy object, :class:`MPCFormulation`, that builds the control
law of a set point: :class:`PaperFormulation` (this LMPC, unchanged) or the eco formulation of
:mod:`ecocruise.control` (fuel per distance with the cut-off plus a price of time). Both solve one
:class:`~ecocruise.control.SoftQP` per step through :class:`ValidatedQPSolver` (DAQP, validation, the counted
fallback); :func:`~ecocruise.control.make_formulation` resolves the names "paper" and "eco".
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from ..model import LinearModel, VehicleParams, equilibrium_torque_nm, linearize
from ..model._vehicle import braking_torque_bound_nm
from ._qp import CondensedLMPC, QPBackend, QPResult, SoftQP, checked_objective, condense
from ._qp_fallback import BACKEND_NAMES, make_backend
from ._safety import SpacingPolicy

__all__ = ["MPCConfig", "MPCSolution", "ValidatedQPSolver", "LinearMPC", "MPCStep", "ControlLaw", "MPCFormulation",
           "PaperFormulation"]


@dataclass(frozen=True)
class MPCConfig:
    """Settings of the LMPC.

    Parameters
    ----------
    horizon : N, prediction steps (paper: 60, i.e. 1.8 km at 30 m steps)
    ds_m : position step [m]
    v_band_mps : soft speed band below the set point, ``Vmin = Vref - v_band_mps`` [m/s]
    v_band_upper_mps : band above the set point, ``Vmax = Vref + v_band_upper_mps`` [m/s]; None: the
        same as ``v_band_mps``
    torque_min_nm, torque_max_nm : hard engine-torque bounds [Nm]
    soft_linear_weight : exact (L1) penalty of a speed-bound violation [objective per m/s]
    soft_quadratic_weight : quadratic penalty of a violation [objective per (m/s)^2], > 0
    terminal_weight : weight of ``(V(N+1) - Vref)^2`` [objective per (m/s)^2]; 0 is the paper's
        formulation, whose mean-speed objective lets the speed sag to the lower bound at the horizon end
    solver : primary QP backend (see :data:`ecocruise.control.BACKEND_NAMES`)
    fallback : backend used when the primary fails ("none" disables the fallback); the default
        "scipy" needs nothing beyond numpy and scipy
    torque_scale_nm : torque scaling of the decision variables [Nm] (conditioning only)
    regularization : weight of ``|dT / torque_scale_nm|^2`` in the objective. It makes the QP strictly
        convex at gamma = 0, where eq. 5 only fixes the mean speed: with 1e-9 DAQP cycled on 10-30 % of
        random gamma = 0 problems and backends disagreed by 0.3 in ``u``; 1e-6 removes both and moves the
        torques by less than 0.01 Nm for gamma >= 0.001 on rp1
    bound_tol : tolerance on the scaled torque bounds when validating a solution [-]
    objective_rtol : relative tolerance between the reported and the recomputed objective
    """

    horizon: int = 60
    ds_m: float = 30.0
    v_band_mps: float = 3.0
    v_band_upper_mps: float | None = None
    torque_min_nm: float = -250.0
    torque_max_nm: float = 249.5
    soft_linear_weight: float = 10.0
    soft_quadratic_weight: float = 100.0
    terminal_weight: float = 0.0
    solver: str = "daqp"
    fallback: str = "scipy"
    torque_scale_nm: float = 100.0
    regularization: float = 1e-6
    bound_tol: float = 1e-6
    objective_rtol: float = 1e-6

    @classmethod
    def for_vehicle(cls, params: VehicleParams, **changes: object) -> MPCConfig:
        """The default settings for the vehicle ``params``, so that ``MPCConfig.for_vehicle(FORD_ESCAPE_2015) ==
        MPCConfig()``:

        * the upper torque bound is its engine's peak torque (249.5 Nm for the paper's vehicle);
        * the lower one asks for the deceleration the paper's -250 Nm gives its vehicle (eq. 1: ``250 alpha0`` =
          0.79 m/s^2, 0.08 g), ``-250 alpha0_paper / alpha0``: -235 Nm for the crossover, -6390 Nm for the 40 t
          truck (32 kN at the wheels), whose engine-equivalent torque in top gear is ten times a car's;
        * the torque scale of the decision variables (conditioning only) grows with the peak torque from the
          paper's 100 Nm at 249.5 Nm.
        """
        peak = float(params.powertrain.peak_torque_nm)
        kw: dict[str, object] = {"torque_max_nm": peak,
                                 "torque_min_nm": braking_torque_bound_nm(params),
                                 "torque_scale_nm": 100.0 * (peak / 249.5)}
        kw.update(changes)
        return cls(**kw)

    def __post_init__(self) -> None:
        if not isinstance(self.horizon, (int, np.integer)) or self.horizon < 1:
            raise ValueError(f"horizon must be an integer >= 1, got {self.horizon!r}")
        for name in ("ds_m", "v_band_mps", "torque_scale_nm", "soft_quadratic_weight", "bound_tol",
                     "objective_rtol"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a finite positive number, got {value!r}")
        if self.v_band_upper_mps is not None and (not np.isfinite(self.v_band_upper_mps)
                                                  or self.v_band_upper_mps <= 0):
            raise ValueError(f"v_band_upper_mps must be positive or None, got {self.v_band_upper_mps!r}")
        for name in ("soft_linear_weight", "terminal_weight", "regularization"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not (np.isfinite(self.torque_min_nm) and np.isfinite(self.torque_max_nm)
                and self.torque_min_nm < self.torque_max_nm):
            raise ValueError(f"need finite torque_min_nm < torque_max_nm, got {self.torque_min_nm}, "
                             f"{self.torque_max_nm}")
        if self.solver not in BACKEND_NAMES:
            raise ValueError(f"solver must be one of {BACKEND_NAMES}, got {self.solver!r}")
        if self.fallback not in (*BACKEND_NAMES, "none"):
            raise ValueError(f"fallback must be one of {BACKEND_NAMES} or 'none', got {self.fallback!r}")

    @property
    def band_below_mps(self) -> float:
        """Vref - Vmin [m/s]."""
        return float(self.v_band_mps)

    @property
    def band_above_mps(self) -> float:
        """Vmax - Vref [m/s]."""
        return float(self.v_band_mps if self.v_band_upper_mps is None else self.v_band_upper_mps)


class PlanProperties:
    """What every MPC's solution record derives from its fields ``torque_nm``, ``status``, ``build_time_s`` and
    ``solve_time_s`` (:class:`MPCSolution`, :class:`ecocruise.control.EcoSolution`)."""

    torque_nm: np.ndarray
    status: str
    build_time_s: float
    solve_time_s: float

    @property
    def first_torque_nm(self) -> float:
        """The torque applied in a receding-horizon loop, T(1) [Nm] (the eco law applies its coast rule to it)."""
        return float(self.torque_nm[0])

    @property
    def success(self) -> bool:
        """A backend returned a validated optimum."""
        return self.status != "failed"

    @property
    def step_time_s(self) -> float:
        """Build plus solve time [s]."""
        return self.build_time_s + self.solve_time_s


@dataclass(frozen=True)
class MPCSolution(PlanProperties):
    """One LMPC solve.

    Attributes
    ----------
    torque_nm : (N,) planned engine torques T(1..N) [Nm]
    v_mps : (N+1,) predicted speeds V(1..N+1) of the linear model [m/s]
    fuel_kg_h_pred : (N,) predicted linear-fit fuel rates mf*(1..N) [kg/h]
    objective : optimal objective of the QP (eq. 5, plus the soft penalty and the regularization) [-]
    gamma : fuel weight used [1/(kg/h)^2]
    v_ref_mps : speed set point [m/s]
    status : the QP status ("optimal", "soft_optimal") or "failed" when every backend failed
    backend : backend that produced the solution ("" when failed)
    fallback_used : the primary backend failed and the fallback's answer is used
    solve_time_s : QP solve time, all backends tried, validation included [s]
    build_time_s : time to assemble the QP of this step [s]
    slack_max_mps : largest speed-bound violation of the prediction [m/s]
    soft_violation : ``slack_max_mps`` exceeds 1e-6 m/s
    iterations : iterations of the backend that produced the solution
    u : (N,) the QP's decision variables ``(T - T0) / torque_scale_nm``
    """

    torque_nm: np.ndarray
    v_mps: np.ndarray
    fuel_kg_h_pred: np.ndarray
    objective: float
    gamma: float
    v_ref_mps: float
    status: str
    backend: str
    fallback_used: bool
    solve_time_s: float
    build_time_s: float
    slack_max_mps: float
    soft_violation: bool
    iterations: int
    u: np.ndarray

    @property
    def mean_speed_mps(self) -> float:
        """Mean of the N+1 predicted speeds [m/s] (the tracked quantity of eq. 5)."""
        return float(self.v_mps.mean())


#: Speed-bound violation above which a solution counts as violating the soft band [m/s].
SOFT_VIOLATION_TOL_MPS = 1e-6


class ValidatedQPSolver:
    """Backends, validation, fallback and counters shared by every MPC that solves a :class:`SoftQP` per step.

    Parameters
    ----------
    config : :class:`MPCConfig` (its ``solver``, ``fallback``, ``bound_tol`` and ``objective_rtol``)

    Attributes
    ----------
    primary, fallback : the QP backends (fallback None when disabled)
    n_solves, n_restarts, n_fallbacks, n_failures : solves, solves where the primary backend's warm start
        gave an unusable answer and a cold start of it was tried, solves that used the fallback, solves
        where every backend failed
    last_qp : the :class:`~ecocruise.control.SoftQP` of the last solve
    last_primary_result, last_result : the primary backend's answer and the answer used

    Notes
    -----
    The paper's LMPC (:class:`LinearMPC`) and the eco MPC (:class:`ecocruise.control.EcoMPC`) differ only in the
    QP they build and in how a plan is read back from ``x``; one solve goes through :meth:`_solve_qp`
    (primary backend, :func:`~ecocruise.control.checked_objective`, a cold start of a warm-started primary, then
    the fallback on an unusable answer) and
    :meth:`_accept` (clip a validated answer to the hard bounds, or take the caller's safe plan when every
    backend failed).
    """

    def __init__(self, config: MPCConfig) -> None:
        self.primary: QPBackend = make_backend(config.solver)
        self.fallback: QPBackend | None = None if config.fallback == "none" else make_backend(config.fallback)
        self.n_solves = 0
        self.n_restarts = 0
        self.n_fallbacks = 0
        self.n_failures = 0
        self.last_qp: SoftQP | None = None
        self.last_primary_result: QPResult | None = None
        self.last_result: QPResult | None = None

    def _solve_qp(self, qp: SoftQP, bound_tol: float, objective_rtol: float) -> tuple[QPResult, bool, float, bool]:
        """Solve ``qp`` with the primary backend, validated; the fallback when that answer is unusable.

        Returns ``(result, ok, objective, fallback_used)``; ``objective`` is the recomputed objective at
        ``result.x`` (NaN when unusable). Counts the solve, the restart, the fallback and a failure of every
        backend.

        A warm-started DAQP can stop on an active set whose soft rows are violated by ~1e-6, a violation its
        reported objective leaves out (a 40 t truck's fixed-price eco QP on rp2: 0.002 of 157); a cold start
        from the empty active set solves the same QP in a few milliseconds where the fallback takes seconds.
        """
        self.n_solves += 1
        self.last_qp = qp
        result = self.primary.solve(qp)
        ok, _, objective = checked_objective(qp, result, bound_tol, objective_rtol)
        reset = getattr(self.primary, "reset", None)
        if not ok and reset is not None:
            # Whatever went wrong from the warm start (DAQP resets itself after an unsuccessful solve), one try
            # from scratch comes before the fallback.
            self.n_restarts += 1
            reset()
            result = self.primary.solve(qp)
            ok, _, objective = checked_objective(qp, result, bound_tol, objective_rtol)
        self.last_primary_result = result
        fallback_used = False
        if not ok and self.fallback is not None:
            fallback_used = True
            self.n_fallbacks += 1
            result = self.fallback.solve(qp)
            ok, _, objective = checked_objective(qp, result, bound_tol, objective_rtol)
        self.last_result = result
        if not ok:
            self.n_failures += 1
        return result, ok, objective, fallback_used

    @staticmethod
    def _accept(qp: SoftQP, result: QPResult, ok: bool, objective: float, hold_x: Callable[[], np.ndarray],
                recompute: bool = True) -> tuple[np.ndarray, float, str, str, int]:
        """``(x, objective, status, backend, iterations)`` of the plan to use.

        A validated answer lies within ``bound_tol`` of the hard bounds; it is clipped so that the plan
        never exceeds them, and its objective recomputed if the clip moved it (unless ``recompute`` is
        False: the validated objective at the unclipped point then stands, off by at most the gradient
        times ``bound_tol``). Without one, ``hold_x()`` is the safe plan (status "failed").
        """
        if ok:
            # np.minimum(np.maximum(.)) is np.clip without the Python-level wrapper (a few us every step).
            x = np.minimum(np.maximum(result.x, qp.x_lower), qp.x_upper)
            if recompute and not np.array_equal(x, result.x):
                objective = qp.objective(x)
            return x, objective, result.status, result.backend, result.iterations
        x = hold_x()
        return x, qp.objective(x), "failed", "", 0

    def reset_counters(self) -> None:
        """Zero ``n_solves``, ``n_restarts``, ``n_fallbacks`` and ``n_failures``."""
        self.n_solves = self.n_restarts = self.n_fallbacks = self.n_failures = 0

    # -- set point, band and step inputs (``self.config`` and ``self._v_ref`` are the subclass's) ------
    def _check_reference(self, v_ref_mps: float) -> float:
        """``v_ref_mps`` as a float, or ValueError if it is no set point the band allows."""
        v = float(v_ref_mps)
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"v_ref_mps must be a finite positive speed, got {v_ref_mps!r}")
        if v - self.config.band_below_mps <= 0:
            raise ValueError(f"v_ref_mps = {v} leaves no positive lower speed bound with band "
                             f"{self.config.band_below_mps} m/s")
        return v

    def _check_step(self, v_mps: float, grade_preview: ArrayLike) -> np.ndarray:
        """The grade preview as an array, or ValueError for a bad measured speed or preview."""
        if not math.isfinite(v_mps) or v_mps <= 0:
            raise ValueError(f"v_mps must be a finite positive speed, got {v_mps!r}")
        g = np.asarray(grade_preview, dtype=float)
        if g.shape != (self.horizon,):
            raise ValueError(f"grade_preview must have shape ({self.horizon},), got {g.shape}")
        if not np.logical_and.reduce(np.isfinite(g)):  # ndarray.all() without its Python-level wrapper (every step)
            raise ValueError("grade_preview contains NaN or infinite values")
        return g

    @property
    def v_ref_mps(self) -> float:
        """Current speed set point [m/s]."""
        return self._v_ref

    @property
    def v_min_mps(self) -> float:
        """Soft lower speed bound [m/s]."""
        return self._v_ref - self.config.band_below_mps

    @property
    def v_max_mps(self) -> float:
        """Soft upper speed bound [m/s]."""
        return self._v_ref + self.config.band_above_mps

    @property
    def horizon(self) -> int:
        """N."""
        return self.config.horizon


class LinearMPC(ValidatedQPSolver):
    """The paper's LMPC (eqs. 5-6): condensed QP, DAQP with a counted fallback, gamma per solve.

    Parameters
    ----------
    params : vehicle coefficients (Table 1)
    v_ref_mps : initial speed set point, also the linearization speed [m/s]
    config : :class:`MPCConfig`

    Attributes
    ----------
    primary, fallback : the QP backends (fallback None when disabled)
    n_solves, n_fallbacks, n_failures : solves, solves that used the fallback, solves where every
        backend failed
    last_qp : the :class:`~ecocruise.control.SoftQP` of the last solve (H, f, A, bounds, soft weights)
    last_primary_result, last_result : the primary backend's answer and the answer used (multipliers
        in ``dual_bounds``/``dual_rows``, see :mod:`ecocruise.control`)

    Notes
    -----
    The model is linearized at the set point; a solve with a new ``v_ref_mps`` relinearizes once and
    caches the condensed problem per set point. ``H = H_track + gamma H_fuel`` is rebuilt only when gamma
    changes. See the module docstring for the problem and :mod:`ecocruise.control` for the exact QP.
    """

    def __init__(self, params: VehicleParams, v_ref_mps: float = 30.0,
                 config: MPCConfig | None = None) -> None:
        self.params = params
        self.config = MPCConfig.for_vehicle(params) if config is None else config
        if not isinstance(self.config, MPCConfig):
            raise ValueError(f"config must be an MPCConfig, got {type(self.config).__name__}")
        cfg = self.config
        n = cfg.horizon
        self._soft_linear = np.full(n, float(cfg.soft_linear_weight))
        self._soft_quadratic = np.full(n, float(cfg.soft_quadratic_weight))
        self._soft_linear.setflags(write=False)
        self._soft_quadratic.setflags(write=False)
        self._condensed: dict[float, CondensedLMPC] = {}
        self._torque_bounds_u: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._hessian_key: tuple[float, float] | None = None
        self._hessian: np.ndarray | None = None
        super().__init__(cfg)
        self._v_ref = 0.0
        self.set_reference(v_ref_mps)

    # -- set point and model --------------------------------------------------------------------
    def set_reference(self, v_ref_mps: float) -> None:
        """Set the speed set point [m/s]; relinearizes (cached per set point) when it changes."""
        v = self._check_reference(v_ref_mps)
        if v not in self._condensed:
            cfg = self.config
            model = linearize(self.params, v, ds_m=cfg.ds_m,
                              fit_speed_halfwidth_mps=max(cfg.band_below_mps, cfg.band_above_mps))
            cond = condense(model, cfg.horizon, torque_scale_nm=cfg.torque_scale_nm,
                            terminal_weight=cfg.terminal_weight, regularization=cfg.regularization)
            bounds = cond.torque_bounds_u(cfg.torque_min_nm, cfg.torque_max_nm)
            for arr in bounds:
                arr.setflags(write=False)
            self._condensed[v] = cond
            self._torque_bounds_u[v] = bounds
        self._v_ref = v


    @property
    def linear_model(self) -> LinearModel:
        """Linear model and fuel fit at the current set point."""
        return self._condensed[self._v_ref].model

    @property
    def condensed(self) -> CondensedLMPC:
        """The condensed QP data at the current set point (prediction matrices, H_track, H_fuel, A)."""
        return self._condensed[self._v_ref]


    def hessian(self, gamma: float) -> np.ndarray:
        """``H(gamma) = H_track + gamma H_fuel`` at the current set point (cached for the last gamma)."""
        key = (self._v_ref, float(gamma))
        if key != self._hessian_key:
            h = self.condensed.hessian(float(gamma))
            h.setflags(write=False)
            self._hessian, self._hessian_key = h, key
        return self._hessian

    # -- the QP ---------------------------------------------------------------------------------
    def _check_inputs(self, v_mps: float, grade_preview: ArrayLike, gamma: float) -> np.ndarray:
        g = self._check_step(v_mps, grade_preview)
        if not np.isfinite(gamma) or gamma < 0:
            raise ValueError(f"gamma must be a finite number >= 0, got {gamma!r}")
        return g

    def build_qp(self, v_mps: float, grade_preview: ArrayLike, gamma: float,
                 v_ref_mps: float | None = None) -> SoftQP:
        """The :class:`~ecocruise.control.SoftQP` of one step (what :meth:`solve` hands to the backend).

        Parameters
        ----------
        v_mps : measured speed Vi [m/s]
        grade_preview : (N,) grades of the next N segments [rise/run]
        gamma : fuel weight [1/(kg/h)^2], >= 0
        v_ref_mps : set point [m/s]; None keeps the current one
        """
        if v_ref_mps is not None and float(v_ref_mps) != self._v_ref:
            self.set_reference(v_ref_mps)
        g = self._check_inputs(float(v_mps), grade_preview, float(gamma))
        cfg = self.config
        return self.condensed.build(float(v_mps), g, float(gamma), self._v_ref, self.v_min_mps, self.v_max_mps,
                                    cfg.torque_min_nm, cfg.torque_max_nm, self._soft_linear, self._soft_quadratic,
                                    hessian=self.hessian(float(gamma)),
                                    torque_bounds_u=self._torque_bounds_u[self._v_ref])

    def solve(self, v_mps: float, grade_preview: ArrayLike, gamma: float,
              v_ref_mps: float | None = None) -> MPCSolution:
        """Solve the LMPC at speed ``v_mps`` with the grade preview and fuel weight ``gamma``.

        Parameters
        ----------
        v_mps : measured speed Vi [m/s]
        grade_preview : (N,) grades phi(1..N) of the next N segments [rise/run]
        gamma : fuel weight [1/(kg/h)^2], >= 0 (paper range 0.001-0.005)
        v_ref_mps : set point [m/s]; None keeps the current one

        Returns
        -------
        MPCSolution
            Never raises for a solver failure: the primary backend's answer is validated
            (:func:`ecocruise.control.validate_result`); if it fails the fallback solves the same QP and
            ``n_fallbacks`` counts it; if that fails too the status is "failed" (``n_failures``), and the
            plan holds the current speed: the equilibrium torque on each previewed grade, clipped to the
            torque bounds.
        """
        t0 = time.perf_counter()
        qp = self.build_qp(v_mps, grade_preview, gamma, v_ref_mps)
        t1 = time.perf_counter()
        cfg = self.config
        result, ok, objective, fallback_used = self._solve_qp(qp, cfg.bound_tol, cfg.objective_rtol)
        t2 = time.perf_counter()
        cond = self.condensed
        g = np.asarray(grade_preview, dtype=float)

        def hold() -> np.ndarray:
            torque = equilibrium_torque_nm(float(v_mps), g, self.params)
            return np.clip((torque - cond.torque0_nm) / cond.torque_scale_nm, qp.x_lower, qp.x_upper)

        u, objective, status, backend, iterations = self._accept(qp, result, ok, objective, hold)
        sl, su = qp.violations(u)
        slack_max = float(max(sl.max(initial=0.0), su.max(initial=0.0)))
        torque = cond.torques_nm(u)
        speeds = cond.speeds_mps(float(v_mps), g, u)
        lm = cond.model
        fuel = lm.fuel_kg_h(speeds[:-1] - lm.v0_mps, torque - lm.torque0_nm)
        return MPCSolution(
            torque_nm=torque, v_mps=speeds, fuel_kg_h_pred=fuel, objective=objective, gamma=float(gamma),
            v_ref_mps=self._v_ref, status=status, backend=backend, fallback_used=fallback_used,
            solve_time_s=t2 - t1, build_time_s=t1 - t0, slack_max_mps=slack_max,
            soft_violation=slack_max > SOFT_VIOLATION_TOL_MPS, iterations=iterations, u=u)


# ---------------------------------------------------------------------------------------------------
# The formulation axis: what QP a controller solves and how its plan becomes a torque request
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MPCStep:
    """What a control law decided at one update.

    Attributes
    ----------
    torque_nm : torque request [Nm] (6th-gear equivalent)
    weight : the tuned weight actually used: gamma [1/(kg/h)^2] for the paper's LMPC, the price of time
        lambda [kg/s] (after the speed-holding trim) for the eco MPC
    solve_time_s : QP solve time, every backend tried [s]
    fallback : the primary backend failed and the fallback answered
    failed : every backend failed; the law applied its safe plan
    coast_entries : coast phases entered since the law's last :meth:`ControlLaw.reset` (0 where the
        formulation has no coast rule)
    solution : the solver's full answer (:class:`MPCSolution` or :class:`ecocruise.control.EcoSolution`)
    mode : the driveline mode to request with the torque (:class:`~ecocruise.model.DriveMode` value; DRIVE
        where the formulation has no coast rule)
    """

    torque_nm: float
    weight: float
    solve_time_s: float
    fallback: bool
    failed: bool
    coast_entries: int
    solution: Any
    mode: int = 0


@runtime_checkable
class ControlLaw(Protocol):
    """A formulation's receding-horizon law for one set point: one QP per update, one torque out.

    ``obs`` is an :class:`ecocruise.control.Observation` (``v_mps``, ``v_avg_mps``, ``time_s``, ...).
    """

    solver: ValidatedQPSolver

    def reset(self) -> None:
        """Forget the per-run state (integrators, coast phase, counters of the run); keep the solver warm."""

    def nominal_weight(self) -> float:
        """The formulation's default weight at this set point (NaN where it has none)."""

    def step(self, obs: Any, grade_preview: np.ndarray, weight: float, route: Any = None) -> MPCStep:
        """Solve the QP of this update with the weight ``weight`` and return the torque request; ``route``: the
        capped set speed ahead on a road with speed limits (:class:`~ecocruise.control.RoutePreview`), None on a
        road without."""


@runtime_checkable
class MPCFormulation(Protocol):
    """The strategy object behind the MPC controllers: it builds the control law of a set point.

    The controllers (:mod:`ecocruise.control`) choose *where the weight comes from* (fixed, per road
    index, predicted); the formulation chooses *what problem that weight enters*. ``"paper"`` is the
    LMPC of eqs. 5-6 (:class:`PaperFormulation`); ``"eco"`` is fuel per distance with the cut-off plus a
    price of time (:class:`ecocruise.control.EcoFormulation`).
    """

    name: str
    weight_name: str

    def make_law(self, params: VehicleParams, v_ref_mps: float, config: MPCConfig,
                 spacing: SpacingPolicy | None = None) -> ControlLaw:
        """A fresh control law (own solver and warm start) for set point ``v_ref_mps`` [m/s]; ``spacing``: the
        time gap to keep behind a lead (:class:`~ecocruise.control.SpacingPolicy`), None: blind to leads."""


class _PaperLaw:
    """The paper's law: solve the LMPC with gamma, apply the first planned torque."""

    def __init__(self, mpc: LinearMPC) -> None:
        self.solver = mpc

    def reset(self) -> None:
        """The LMPC keeps no per-run state besides DAQP's warm start."""

    def nominal_weight(self) -> float:
        return float("nan")

    def step(self, obs: Any, grade_preview: np.ndarray, weight: float, route: Any = None) -> MPCStep:
        # The published LMPC keeps its band about Vref: on a road with speed caps the plant's ceiling holds it.
        sol = self.solver.solve(obs.v_mps, grade_preview, weight)
        # When every backend fails, LinearMPC plans to hold the current speed (equilibrium torque on the
        # previewed grades, clipped): a safe request, and the failure is counted in the result.
        return MPCStep(torque_nm=float(sol.first_torque_nm), weight=weight, solve_time_s=float(sol.solve_time_s),
                       fallback=bool(sol.fallback_used), failed=not sol.success, coast_entries=0, solution=sol)


@dataclass(frozen=True)
class PaperFormulation:
    """The paper's LMPC (eqs. 5-6, :class:`LinearMPC`): gamma weighs sum mf*^2 against the mean-speed error."""

    name: str = "paper"
    weight_name: str = "gamma"

    def make_law(self, params: VehicleParams, v_ref_mps: float, config: MPCConfig,
                 spacing: SpacingPolicy | None = None) -> ControlLaw:
        """A :class:`LinearMPC` at ``v_ref_mps`` [m/s] behind the paper's law. The paper's LMPC has no gap
        constraint: ``spacing`` is not used, and behind a lead only the safety filter keeps the gap."""
        return _PaperLaw(LinearMPC(params, v_ref_mps, config))
