"""The eco formulation of the MPC: fuel per distance with honest coasting, plus a price of time.

The paper's LMPC (eqs. 5-6, :mod:`ecocruise.control`) trades ``gamma * sum mf*^2`` against the squared error of
the mean predicted speed. Its fuel term is a least-squares plane through the fuel map, so it cannot see the
two facts eco-driving lives on: a coasting car burns little or nothing (in gear with the injection cut it
burns nothing but the engine drags at its motoring torque; in neutral it rolls free and the engine idles on
fuel, :mod:`ecocruise.model`), and at low load the engine is cheaper per Newton metre in short bursts of a
higher torque between coasts than at a steady low load. The eco formulation keeps the paper's linear dynamics (eq. 6a,
:func:`ecocruise.model.linearize` at the set point), horizon (N = 60 steps of 30 m), soft speed band,
torque bounds and solver (DAQP with the counted fallback of :class:`ecocruise.control.ValidatedQPSolver`)
and changes the objective:

* **fuel per distance** as an epigraph over a convex piecewise-linear hull of the fuel over torque, the
  in-gear cut point, the neutral point and the map (:class:`FuelHull`): the fuel ``z_k`` [g] of segment k
  is a variable with ``z_k >= 0`` and ``z_k >= beta_j T_k + c_j(V_k^h)`` for each line j;
* **a price of time** ``lambda`` [kg/s], the tuned weight, on the segment times ``ds / V(k)``, expanded to
  second order around the linearization speed V0 = Vref (this is the QP's curvature);
* **a terminal value of kinetic energy**, linear in V(N+1), so that the plan does not spend the vehicle's
  kinetic energy at the end of the horizon.

Around the QP, the control law (:class:`EcoFormulation`) adds a **coast rule** (:class:`CoastRule`: a first
torque below a fraction of the way from the coast vertex to the pulse torque becomes the coast it stands for,
in neutral or in gear with the injection cut, with hysteresis and a minimum dwell) and **speed holding**
(:class:`SpeedFeedback`: the running average-speed error, the time deficit and the previous plan's average
speed trim lambda around its nominal value ``lambda0(Vref)`` of :func:`steady_cruise`).

The QP itself (variables, rows, objective, and what an inverse optimization needs of it) is described in
:mod:`ecocruise.control._eco_qp`; the settings are in :mod:`ecocruise.control._eco_settings`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..model import VehicleParams, equilibrium_torque_nm, linearize
from ._eco_lead import LeadTrack, gap_row_lower
from ._eco_qp import CondensedEco, condense_eco, plan_torque_max_nm
from ._eco_settings import CoastState, EcoSettings, FeedbackState
from ._fuel_hull import SteadyCruise, fuel_hull
from ._limits import RoutePreview
from ._mpc import SOFT_VIOLATION_TOL_MPS, MPCConfig, MPCStep, PlanProperties, ValidatedQPSolver
from ._qp import DAQPBackend, SoftQP, _frozen_record
from ._safety import SpacingPolicy

__all__ = ["EcoSolution", "EcoMPC", "EcoFormulation", "eco_formulation"]

# ---------------------------------------------------------------------------------------------------
# The solver of one set point
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class EcoSolution(PlanProperties):
    """One eco-QP solve.

    Attributes
    ----------
    torque_nm : (N,) planned torques [Nm]
    v_mps : (N+1,) predicted speeds of the linear model [m/s]
    fuel_g_pred : (N,) planned segment fuel ``z`` on the hull model [g]
    hull_speeds_mps : (N,) speeds at which the hull intercepts were evaluated [m/s]
    objective : optimal objective [s] (time, fuel / lambda, terminal value, penalties, regularization)
    lambda_kg_s : price of time used [kg/s]
    v_ref_mps : set point [m/s]
    status, backend, fallback_used, solve_time_s, build_time_s, iterations : as :class:`ecocruise.control.MPCSolution`
    slack_max_mps : largest speed-band violation of the prediction [m/s]
    soft_violation : ``slack_max_mps`` exceeds 1e-6 m/s
    x : (2N,) the QP's variables ``[u, z]``
    """

    torque_nm: np.ndarray
    v_mps: np.ndarray
    fuel_g_pred: np.ndarray
    hull_speeds_mps: np.ndarray
    objective: float
    lambda_kg_s: float
    v_ref_mps: float
    status: str
    backend: str
    fallback_used: bool
    solve_time_s: float
    build_time_s: float
    slack_max_mps: float
    soft_violation: bool
    iterations: int
    x: np.ndarray


class EcoMPC(ValidatedQPSolver):
    """The eco QP of one set point on DAQP, with the LMPC's validation, fallback and failure counting.

    Parameters
    ----------
    params : vehicle
    v_ref_mps : set point, also the linearization speed [m/s]
    config : shared MPC settings (:class:`ecocruise.control.MPCConfig`: horizon, ds, band, torque bounds,
        solver, fallback, torque scale, validation tolerances)
    settings : :class:`EcoSettings`
    following : add the lead-gap rows to the QP (:mod:`ecocruise.control._eco_lead`); a step binds them
        only when it is given their lower sides

    Notes
    -----
    H and A depend only on the set point (cached per set point), so DAQP warm-starts from the previous
    active set with new ``f`` and bounds at every step, whatever lambda does. When every backend fails
    the plan holds the measured speed (equilibrium torque on each previewed grade, clipped), as the LMPC.
    """

    def __init__(self, params: VehicleParams, v_ref_mps: float = 30.0,
                 config: MPCConfig | None = None, settings: EcoSettings | None = None,
                 following: bool = False) -> None:
        self.params = params
        self.following = bool(following)
        self.config = MPCConfig.for_vehicle(params) if config is None else config
        self.settings = EcoSettings() if settings is None else settings
        if not isinstance(self.config, MPCConfig):
            raise ValueError(f"config must be an MPCConfig, got {type(self.config).__name__}")
        if not isinstance(self.settings, EcoSettings):
            raise ValueError(f"settings must be an EcoSettings, got {type(self.settings).__name__}")
        super().__init__(self.config)
        if self.config.solver == "daqp":
            self.primary = DAQPBackend(primal_tol=self.settings.daqp_primal_tol)
        self._condensed: dict[float, CondensedEco] = {}
        self._v_ref = 0.0
        self.set_reference(v_ref_mps)

    def set_reference(self, v_ref_mps: float) -> None:
        """Set the speed set point [m/s]; relinearizes and recondenses (cached per set point) when it changes."""
        v = self._check_reference(v_ref_mps)
        if v not in self._condensed:
            cfg = self.config
            model = linearize(self.params, v, ds_m=cfg.ds_m,
                              fit_speed_halfwidth_mps=max(cfg.band_below_mps, cfg.band_above_mps))
            hull = fuel_hull(self.params, v, cfg.ds_m, self.settings.n_tangents, cfg.torque_max_nm)
            self._condensed[v] = condense_eco(model, hull, cfg.horizon, cfg, self.settings,
                                              torque_max_nm=plan_torque_max_nm(self.params, v, cfg,
                                                                               self.settings),
                                              following=self.following)
        self._v_ref = v

    @property
    def torque_max_nm(self) -> float:
        """The plan's upper torque bound at the current set point [Nm]."""
        return self.condensed.torque_max_nm

    @property
    def condensed(self) -> CondensedEco:
        """The condensed eco QP at the current set point."""
        return self._condensed[self._v_ref]

    @property
    def steady(self) -> SteadyCruise:
        """lambda0 and the terminal value at the current set point."""
        return self.condensed.steady

    def _checked(self, v_mps: float, grade_preview: ArrayLike, lambda_kg_s: float,
                 hull_speeds_mps: ArrayLike | None) -> tuple[np.ndarray, float | np.ndarray]:
        g = self._check_step(v_mps, grade_preview)
        if not math.isfinite(lambda_kg_s) or lambda_kg_s <= 0:
            raise ValueError(f"lambda_kg_s must be a finite positive price of time, got {lambda_kg_s!r}")
        if hull_speeds_mps is None:
            vh: float | np.ndarray = float(v_mps)
        else:
            vh = np.asarray(hull_speeds_mps, dtype=float)
            if vh.shape != (self.horizon,) or not np.all(np.isfinite(vh)) or np.any(vh <= 0):
                raise ValueError(f"hull_speeds_mps must be {self.horizon} finite positive speeds")
        return g, vh

    def build_qp(self, v_mps: float, grade_preview: ArrayLike, lambda_kg_s: float,
                 v_ref_mps: float | None = None, hull_speeds_mps: ArrayLike | None = None,
                 band: tuple[ArrayLike, ArrayLike] | None = None, gap_lower: ArrayLike | None = None) -> SoftQP:
        """The :class:`~ecocruise.control.SoftQP` of one step (what :meth:`solve` hands to the backend).

        Parameters
        ----------
        v_mps : measured speed [m/s]
        grade_preview : (N,) grades of the next N segments [rise/run]
        lambda_kg_s : price of time [kg/s], > 0
        v_ref_mps : set point [m/s]; None keeps the current one
        hull_speeds_mps : (N,) speeds for the hull intercepts [m/s]; None: ``v_mps`` for every stage
        band : ``(v_min, v_max)`` of the speed band on V(2..N+1), each a speed or (N,) speeds [m/s]; None: the
            set point's band
        gap_lower : (N-1,) lower sides of the lead-gap rows (a QP built with ``following``); None: inactive
        """
        return self._build(v_mps, grade_preview, lambda_kg_s, v_ref_mps, hull_speeds_mps, band, gap_lower)[0]

    def _build(self, v_mps: float, grade_preview: ArrayLike, lambda_kg_s: float, v_ref_mps: float | None,
               hull_speeds_mps: ArrayLike | None, band: tuple[ArrayLike, ArrayLike] | None = None,
               gap_lower: ArrayLike | None = None) -> tuple[SoftQP, np.ndarray, float | np.ndarray, np.ndarray]:
        """The step's QP, the checked grades and hull speeds, and the free response dV(1..N+1) [m/s]."""
        if v_ref_mps is not None and float(v_ref_mps) != self._v_ref:
            self.set_reference(v_ref_mps)
        g, vh = self._checked(float(v_mps), grade_preview, float(lambda_kg_s), hull_speeds_mps)
        up = None
        if float(v_mps) < self.v_min_mps and self.settings.climb_torque:
            # Forced below the band by a climb: plan with what the powertrain delivers at this speed in any gear
            # (a loaded truck on 4 % needs more than the band's climbing bound, or it slows to a stall).
            from ..model import max_tractive_torque_6th_nm

            up = float(max_tractive_torque_6th_nm(float(v_mps), self.params))
        v_lo, v_hi = (self.v_min_mps, self.v_max_mps) if band is None else band
        if gap_lower is not None and not self.following:
            raise ValueError("gap_lower needs an EcoMPC built with following=True")
        qp, free = self.condensed._assemble(float(v_mps), g, float(lambda_kg_s), vh, v_lo, v_hi, up,
                                            None if gap_lower is None else np.asarray(gap_lower, dtype=float))
        return qp, g, vh, free

    def solve(self, v_mps: float, grade_preview: ArrayLike, lambda_kg_s: float, v_ref_mps: float | None = None,
              hull_speeds_mps: ArrayLike | None = None, band: tuple[ArrayLike, ArrayLike] | None = None,
              gap_lower: ArrayLike | None = None) -> EcoSolution:
        """Solve the eco QP of one step (arguments as :meth:`build_qp`); never raises for a solver failure."""
        t0 = time.perf_counter()
        qp, g, vh, free = self._build(v_mps, grade_preview, lambda_kg_s, v_ref_mps, hull_speeds_mps, band, gap_lower)
        t1 = time.perf_counter()
        cfg = self.config
        result, ok, objective, fallback_used = self._solve_qp(qp, cfg.bound_tol, cfg.objective_rtol)
        t2 = time.perf_counter()
        cond = self.condensed
        n = cond.horizon
        if not isinstance(vh, np.ndarray):
            vh = np.full(n, vh)

        def hold() -> np.ndarray:
            return cond.hold_x(equilibrium_torque_nm(float(v_mps), g, self.params), vh)

        # DAQP leaves z a rounding error below its bound 0 at most coasting stages; recomputing the objective
        # after every such clip would cost a tenth of the step for a change of 1e-15.
        x, objective, status, backend, iterations = self._accept(qp, result, ok, objective, hold, recompute=False)
        speeds = cond._speeds_from_free(free, x)
        ahead = speeds[1:]
        if band is None:
            slack_max = max(self.v_min_mps - float(np.minimum.reduce(ahead)),
                            float(np.maximum.reduce(ahead)) - self.v_max_mps, 0.0)
        else:
            slack_max = max(float(np.max(band[0] - ahead)), float(np.max(ahead - band[1])), 0.0)
        # Every field is set here, from validated data: the record without the dataclass __init__.
        return _frozen_record(EcoSolution, dict(
            torque_nm=cond.torques_nm(x), v_mps=speeds, fuel_g_pred=x[n:],
            hull_speeds_mps=vh, objective=objective, lambda_kg_s=float(lambda_kg_s), v_ref_mps=self._v_ref,
            status=status, backend=backend, fallback_used=fallback_used, solve_time_s=t2 - t1,
            build_time_s=t1 - t0, slack_max_mps=slack_max, soft_violation=slack_max > SOFT_VIOLATION_TOL_MPS,
            iterations=iterations, x=x))


# ---------------------------------------------------------------------------------------------------
# The formulation strategy and its control law
# ---------------------------------------------------------------------------------------------------

class _EcoLaw:
    """Receding-horizon eco law of one set point: trim lambda, solve, apply the coast rule; behind a lead (with a
    spacing policy), bind the plan's arrival times to the lead's (:mod:`ecocruise.control._eco_lead`)."""

    def __init__(self, solver: EcoMPC, spacing: SpacingPolicy | None = None) -> None:
        self.solver = solver
        self.settings = solver.settings
        self.spacing = spacing
        self.reset()

    def reset(self) -> None:
        self._coast = CoastState()
        self._feedback = FeedbackState()
        self._plan_speeds: np.ndarray | None = None
        self._plan_avg_speed_mps: float | None = None
        self._track = LeadTrack()
        self._limited = False
        self._excluded_deficit_s = 0.0       # time lost against Vref while held back by the lead [s]
        self._last = (0.0, 0.0)
        self.limited_updates = 0

    def nominal_weight(self) -> float:
        return self.solver.steady.lambda0_kg_s

    @property
    def coast_entries(self) -> int:
        """Coast entries since the last reset."""
        return self._coast.entries

    def _trimmed(self, obs: Any, weight: float, route: RoutePreview | None) -> float:
        if not self.settings.speed_feedback:
            return weight
        v_ref = self.solver.v_ref_mps
        if self.spacing is None and route is None:
            trim, self._feedback = self.settings.feedback.update(self._feedback, float(obs.time_s),
                                                                 float(obs.v_avg_mps), v_ref, self._plan_avg_speed_mps)
            return weight * math.exp(trim)
        # The deficit is counted against the time the (capped) set speed takes to here, T_ref(x): x / Vref on a
        # road without speed caps.
        t = float(obs.time_s)
        ref_t = float(obs.position_m) / v_ref if route is None else float(route.reference_time_s)
        if self._limited:
            # Held back by the lead since the last update: the time it cost against the set speed is the lead's
            # pace, not the set speed's to make up. It leaves the deficit, and the feedback holds.
            last_t, last_ref = self._last
            self._excluded_deficit_s += (t - last_t) - (ref_t - last_ref)
        self._last = (t, ref_t)
        if self._limited:
            return weight * math.exp(self._feedback.trim)
        # The average speed that has this deficit D against Vref (the feedback's e = Vref D / t).
        v_avg = v_ref * (1.0 - (t - ref_t - self._excluded_deficit_s) / t) if t > 0.0 else v_ref
        trim, self._feedback = self.settings.feedback.update(self._feedback, t, v_avg, v_ref,
                                                             self._plan_avg_speed_mps)
        return weight * math.exp(trim)

    @property
    def trim(self) -> float:
        """The last speed-holding trim, ``log(lambda / lambda_in)`` [-]."""
        return self._feedback.trim

    def _band(self, obs: Any, grade_preview: np.ndarray,
              route: RoutePreview | None) -> tuple[tuple[Any, Any] | None, np.ndarray | None]:
        """The speed band of this update (None: the set point's) and the gap rows' lower sides (None: no lead)."""
        solver = self.solver
        lead = self._lead_terms(obs, grade_preview)
        if route is None and lead is None:
            return None, None
        v_min, v_max = (solver.v_min_mps, solver.v_max_mps) if lead is None else lead[0]
        if route is not None:
            # The band follows the capped set speed: its floor below it, its top at most the caps' allowance.
            v_min = np.minimum(v_min, route.set_speed_mps - solver.config.band_below_mps)
            v_max = np.minimum(v_max, route.band_top_mps)
        return (v_min, v_max), None if lead is None else lead[1]

    def _lead_terms(self, obs: Any, grade_preview: np.ndarray) -> tuple[Any, np.ndarray] | None:
        """The band and the gap rows' lower sides of this update behind the lead, None without one."""
        if self.spacing is None:
            return None
        gap = obs.gap_m
        if gap is None:  # the lane ahead is empty: a lead that appears later starts a new track
            self._track.clear()
            return None
        v_lead, a_lead = float(obs.lead_speed_mps), float(obs.lead_accel_mps2 or 0.0)
        self._track.record(float(obs.time_s), float(obs.position_m) + float(gap))
        solver, fol = self.solver, self.settings.following
        cond = solver.condensed
        free = cond.free_response(float(obs.v_mps), grade_preview)
        lower, _ = gap_row_lower(self._track, fol, self.spacing.t_gap_s, self.spacing.standstill_m,
                                 cond.model.ds_m, cond.v0_mps, float(obs.v_mps), free, float(obs.time_s),
                                 float(obs.position_m), float(gap), v_lead, a_lead)
        # The band's floor follows the lead down: the gap, not the set speed, sets the pace behind it.
        v_slow = max(v_lead + min(a_lead, 0.0) * fol.accel_window_s, fol.min_speed_mps)
        v_min = min(solver.v_min_mps, max(v_slow - solver.config.band_below_mps, fol.min_speed_mps))
        return (v_min, solver.v_max_mps), lower

    def step(self, obs: Any, grade_preview: np.ndarray, weight: float, route: RoutePreview | None = None) -> MPCStep:
        lam = self._trimmed(obs, float(weight), route)
        v = float(obs.v_mps)
        plan = self.settings.hull_speed == "plan"
        band, gap_lower = self._band(obs, grade_preview, route)
        sol = self.solver.solve(v, grade_preview, lam, hull_speeds_mps=self._plan_speeds if plan else None,
                                band=band, gap_lower=gap_lower)
        if gap_lower is not None:
            cond = self.solver.condensed
            rows = cond.gap_row_values(sol.x)
            vh = max(v, 1.0)
            slack_s = float(np.min(rows - gap_lower)) * cond.model.ds_m / (vh * vh)
            self._limited = slack_s < self.settings.following.limited_slack_s
            self.limited_updates += int(self._limited)
        else:
            self._limited = False
        if plan:
            # The next step's segment k is this plan's segment k+1; the last one repeats the terminal speed.
            self._plan_speeds = np.concatenate([sol.v_mps[2:], sol.v_mps[-1:]])
        if self.settings.feedback.plan_gain_per_mps:
            n = sol.v_mps.size - 1
            self._plan_avg_speed_mps = float(n / np.add.reduce(1.0 / sol.v_mps[:n]))
            if route is not None:  # its error against the capped set speed's average over the horizon
                set_avg = float(route.set_speed_mps.size / np.add.reduce(1.0 / route.set_speed_mps))
                self._plan_avg_speed_mps += self.solver.v_ref_mps - set_avg
        solver = self.solver
        request, mode, self._coast = self.settings.coast.apply(self._coast, sol.first_torque_nm,
                                                               solver.condensed.hull.coast_at(v),
                                                               solver.params.coast_model.engine_braking)
        return _frozen_record(MPCStep, dict(torque_nm=request, weight=lam, solve_time_s=float(sol.solve_time_s),
                                            fallback=bool(sol.fallback_used), failed=not sol.success,
                                            coast_entries=self._coast.entries, solution=sol, mode=mode))


@dataclass(frozen=True)
class EcoFormulation:
    """The eco formulation as the MPC controllers' strategy (:class:`ecocruise.control.MPCFormulation`).

    Parameters
    ----------
    settings : :class:`EcoSettings` (QP weights, coast rule, speed-holding feedback)

    Notes
    -----
    The weight the controllers hand over is the price of time lambda [kg/s]; the law multiplies it by the
    speed-holding trim (unless ``settings.speed_feedback`` is False) and applies the coast rule to the
    first planned torque.
    """

    settings: EcoSettings = field(default_factory=EcoSettings)
    name: str = "eco"
    weight_name: str = "lambda_kg_s"

    def __post_init__(self) -> None:
        if not isinstance(self.settings, EcoSettings):
            raise ValueError(f"settings must be an EcoSettings, got {type(self.settings).__name__}")

    def make_law(self, params: VehicleParams, v_ref_mps: float, config: MPCConfig,
                 spacing: SpacingPolicy | None = None) -> _EcoLaw:
        """An :class:`EcoMPC` at ``v_ref_mps`` [m/s] behind the eco law; with ``spacing``, the law keeps its time
        gap behind a lead (the QP's gap rows, :mod:`ecocruise.control._eco_lead`)."""
        return _EcoLaw(EcoMPC(params, v_ref_mps, config, self.settings, following=spacing is not None), spacing)


def eco_formulation(formulation: EcoFormulation | str | None = None,
                    speed_feedback: bool | None = None) -> EcoFormulation:
    """An :class:`EcoFormulation` from ``formulation`` (None or "eco": the defaults), with the speed-holding
    feedback switched to ``speed_feedback`` unless that is None."""
    if formulation is None or formulation == "eco":
        form = EcoFormulation()
    elif isinstance(formulation, EcoFormulation):
        form = formulation
    else:
        raise ValueError(f"the eco controllers need formulation 'eco' or an EcoFormulation, got {formulation!r}")
    if speed_feedback is not None and bool(speed_feedback) != form.settings.speed_feedback:
        form = replace(form, settings=replace(form.settings, speed_feedback=bool(speed_feedback)))
    return form
