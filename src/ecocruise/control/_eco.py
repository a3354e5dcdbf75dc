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
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..model import DriveMode, LinearModel, VehicleParams, equilibrium_torque_nm, linearize
from ._fuel_hull import (
    _G_PER_KG,
    FuelHull,
    SteadyCruise,
    best_efficiency_torque_nm,
    fuel_hull,
    nominal_lambda_kg_s,
    steady_cruise,
)
from ._mpc import SOFT_VIOLATION_TOL_MPS, MPCConfig, MPCStep, PlanProperties, ValidatedQPSolver
from ._qp import (
    DAQPBackend,
    LinearizedAt,
    PredictionMatrices,
    SoftQP,
    _frozen_record,
    _soft_qp_unchecked,
    prediction_matrices,
)

__all__ = [
    "best_efficiency_torque_nm",
    "FuelHull",
    "fuel_hull",
    "SteadyCruise",
    "steady_cruise",
    "nominal_lambda_kg_s",
    "EcoSettings",
    "CoastRule",
    "CoastState",
    "SpeedFeedback",
    "FeedbackState",
    "CondensedEco",
    "condense_eco",
    "plan_torque_max_nm",
    "EcoSolution",
    "EcoMPC",
    "EcoFormulation",
    "eco_formulation",
]


# ---------------------------------------------------------------------------------------------------
# Settings: the QP's weights, the coast rule and the speed-holding feedback
# ---------------------------------------------------------------------------------------------------

def _check_positive(obj: object, names: tuple[str, ...], allow_zero: bool = False) -> None:
    for name in names:
        value = getattr(obj, name)
        if not isinstance(value, (int, float, np.floating, np.integer)) or not np.isfinite(value) \
                or value < 0 or (value == 0 and not allow_zero):
            bound = ">= 0" if allow_zero else "> 0"
            raise ValueError(f"{type(obj).__name__}.{name} must be a finite number {bound}, got {value!r}")


@dataclass(frozen=True)
class CoastRule:
    """Turn a low first torque into the coast it stands for (in-gear cut or neutral), with hysteresis and a dwell.

    Parameters
    ----------
    enter_fraction : a fuelled law starts a coast when the planned first torque is below
        ``T0 + enter_fraction * (T* - T0)`` [-], with ``T0`` the hull's coast vertex (the neutral point's 0 Nm,
        or the in-gear cut point) and ``T*`` the pulse torque at the measured speed
        (:meth:`~ecocruise.control.FuelHull.coast_at`)
    exit_fraction : a coast ends when the planned first torque reaches ``T0 + exit_fraction * (T* - T0)`` [-],
        ``>= enter_fraction`` (the band in between is the hysteresis)
    min_dwell_segments : a coast lasts at least this many updates (segments) [-]
    enabled : False applies every planned torque as it is (in drive)

    Notes
    -----
    Why: below the pulse torque the QP prices torque with the hull's coast lines (:func:`~ecocruise.control.
    coast_geometry`): the fuel of a time mix of coasting and bursts at T*. A low steady torque on the plant costs
    the map's fuel instead, the more the lower it is. Coasting instead and letting the next plans make up the
    speed with torques near T* delivers what the hull promised.

    Which coast: where the neutral point lies on the hull, a coast rolls free in neutral (the engine idling on
    fuel), unless the plan asks for more deceleration than rolling free gives (a first torque below half the cut
    point): then, and where neutral is not on the hull or not allowed, it stays in gear with the injection cut
    and the engine braking. A coast keeps its mode, so that a neutral coast is not re-engaged for a short
    engine-braking spell, except that a neutral coast turns to the cut when the plan goes below the cut point. A
    planned torque at or below the cut point (engine braking, brakes: the plan wants to shed speed) is applied as
    planned with the injection cut. With the ideal coast model (a free coast at 0 Nm) the vertex is the origin,
    the pulse torque the map's best-efficiency torque and a coast requests 0 Nm in drive, the published rule.

    The fractions were chosen with the ideal coast model on the first 80 km of the training road trp (never on
    the evaluation roads), as the equal-speed saving against PI at 25 and 30 m/s: entering below 0.3, 0.5, 0.6,
    0.7, 0.8 and 0.9 T* saved 2.83, 3.19, 3.28, 3.34, 3.33 and 3.24 % at 25 m/s and 1.19, 1.51, 1.58, 1.63, 1.64
    and 1.63 % at 30 m/s; 0.7 is at the top with fewer coasts than 0.8. The exit at 0.85 T* keeps a plan that
    hovers near the entry threshold from alternating; a dwell of 1, 2 or 4 segments saved 3.36, 3.34 and
    3.27 % at 25 m/s with 167, 122 and 79 coasts, and two segments (2-3 s) halve the chatter of one.
    A fuelled-to-coasting transition of the request is a *coast entry* (counted by the law).
    """

    enter_fraction: float = 0.7
    exit_fraction: float = 0.85
    min_dwell_segments: int = 2
    enabled: bool = True

    def __post_init__(self) -> None:
        _check_positive(self, ("enter_fraction", "exit_fraction"))
        if self.exit_fraction < self.enter_fraction:
            raise ValueError(f"CoastRule.exit_fraction ({self.exit_fraction}) must be >= enter_fraction "
                             f"({self.enter_fraction})")
        if not isinstance(self.min_dwell_segments, (int, np.integer)) or self.min_dwell_segments < 1:
            raise ValueError(f"CoastRule.min_dwell_segments must be an integer >= 1, got {self.min_dwell_segments!r}")

    def apply(self, state: CoastState, planned_nm: float, coast: tuple[float, float, float, bool],
              engine_braking: bool = True) -> tuple[float, int, CoastState]:
        """The torque to request [Nm] and the driveline mode for the planned first torque, and the next state.

        Parameters
        ----------
        state : the state after the previous update (:class:`CoastState`)
        planned_nm : the QP's first torque [Nm]
        coast : ``(cut point, vertex, pulse torque [Nm], neutral on the hull)`` at the measured speed
            (:meth:`~ecocruise.control.FuelHull.coast_at`)
        engine_braking : the vehicle's coast model has engine braking (False, the ideal model: a coast requests
            0 Nm in drive)

        Returns
        -------
        (request [Nm], mode, state) : ``mode`` a :class:`~ecocruise.model.DriveMode` value
        """
        planned = float(planned_nm)
        cut, vertex, pulse, neutral_on = coast
        span = pulse - vertex
        if not self.enabled:
            coasting = False
        elif state.coasting:
            coasting = not (planned >= vertex + self.exit_fraction * span and state.dwell >= self.min_dwell_segments)
        else:
            coasting = planned < vertex + self.enter_fraction * span
        if not engine_braking:
            request = min(planned, 0.0) if coasting else planned
            mode = DriveMode.DRIVE
            coasting = request <= 0.0
        elif coasting or planned <= cut:
            coasting = True
            if planned <= cut or (state.coasting and state.mode == DriveMode.CUT):
                mode = DriveMode.CUT
            elif state.coasting and state.mode == DriveMode.NEUTRAL:
                mode = DriveMode.NEUTRAL
            else:
                mode = DriveMode.NEUTRAL if neutral_on and planned > 0.5 * cut else DriveMode.CUT
            request = min(planned, cut) if mode == DriveMode.CUT else min(planned, 0.0)
        else:
            request, mode = planned, DriveMode.DRIVE
        entered = coasting and not state.coasting
        dwell = state.dwell + 1 if coasting and state.coasting else int(coasting)
        return request, int(mode), _frozen_record(CoastState, dict(coasting=coasting, dwell=dwell,
                                                                    entries=state.entries + int(entered),
                                                                    mode=int(mode)))


@dataclass(frozen=True)
class CoastState:
    """State of the coast rule.

    Attributes
    ----------
    coasting : the last request was a coast (cut or neutral; with the ideal model a request <= 0 Nm)
    dwell : updates spent in the current coast
    entries : coast entries so far
    mode : the last request's :class:`~ecocruise.model.DriveMode` value
    """

    coasting: bool = False
    dwell: int = 0
    entries: int = 0
    mode: int = 0


@dataclass(frozen=True)
class SpeedFeedback:
    """Trim of the price of time by the running average-speed error, so that a run averages Vref.

    ``lambda = lambda_in * exp(trim)``, where ``lambda_in`` is the controller's weight (fixed, per index or
    predicted) and::

        trim = avg_error_gain * e + gain * D + plan_gain * e_plan + I,    dI/dt = integral_gain * D,
        |trim| <= max_trim

    with ``e = Vref - v_avg`` the running average-speed error (``Observation.v_avg_mps``),
    ``D = t e / Vref`` the time deficit (the time lost against driving Vref all along) and
    ``e_plan = Vref - N ds / sum_k (ds / V_k)`` the average-speed error of the previous step's plan over its
    horizon (its predicted speeds ``V(1..N)``, time-averaged; zero at the first step).

    Parameters
    ----------
    avg_error_gain_per_mps : gain on the average-speed error ``e`` [1/(m/s)]
    gain_per_s : gain on the time deficit ``D`` [1/s]
    integral_gain_per_s2 : gain of the integral of ``D`` [1/s^2]
    max_trim : bound of ``|trim|`` [-] (lambda stays within ``exp(+-max_trim)`` of its input); the
        integrator holds while the trim is at the bound and ``D`` pushes it outwards (anti-windup)
    plan_gain_per_mps : gain on the plan's average-speed error ``e_plan`` [1/(m/s)]

    Notes
    -----
    Why this form: a run averages Vref exactly when ``D`` ends at zero, since ``e = Vref D / t``. A gain on
    ``D`` is an integral action on the speed; the integral of ``D`` removes the road's bias of the average
    (at lambda0 the coasts and climbs of a hilly road average below Vref: -0.28, -0.15 and -0.28 m/s on rp1
    and rp2 at 30 m/s and arp at 25 m/s, :func:`steady_cruise` being exact only on the flat); the gain on
    ``e`` itself, ``Vref / t`` times a gain on ``D``, acts early in a run, while a deficit is still a large
    share of the elapsed time, and fades later, where a constant lambda saves the most fuel. The log form
    keeps lambda positive and makes the gains relative: the average speed moves ``G`` = 12.3, 12.8 and
    10.9 m/s per unit of ``log lambda`` on those three runs.

    **The plan's term** looks ahead. The deficit a climb will force (the plan rides the low side of its
    band where speed is dear) or a descent will give back is in the plan a horizon (1.8 km) before it
    happens; fed forward, it raises lambda before the climb, where speed is cheaper to add, instead of
    after it. Its loop runs through the next plan with one step of delay and gain ``plan_gain * G``, so it
    is stable only below about 1: 0.06 gives 0.7. It is the plan's average *speed* error, not its time
    deficit, so that this gain does not grow as ``1/Vref^2``: a deficit gain as strong at 25 m/s let the
    SUV's running average on rp2 at 20 m/s stray up to 0.22 m/s from Vref after the first third of the road
    (0.08 with this term), and 0.09 (loop gain 1.1) up to 0.31 m/s on rp1 at 30 m/s (0.13; trial runs with
    the former deficit gains).
    **The deficit loop** is overdamped: with ``dD/dt = -G trim / Vref + road``, the gains 0.03 and 5e-5 give
    damping ratios of 1.64, 1.47 and 1.30 at 20, 25 and 32 m/s, so that the integral does not wind up on a
    long forced excursion (a climb at the band's floor) and overshoot after it, which gains of 0.01 and 5e-5
    (damping 0.5, no plan term) did: the SUV on the first 40 km of I-70 at 25 m/s averaged +0.125 m/s, and
    the paper's vehicle with the AT-Eco-MPC -0.125 m/s. Its slow pole sets how fast a standing bias of the
    weight is removed, a tuned price of time whose level is not the one that holds Vref on the plant: the
    time constant is 520 s at 25 m/s. A slower loop (0.015 and 1e-5: damping 1.64, 1350 s) left the SUV's
    PT-Eco-MPC on that climb 0.132 and 0.113 m/s fast at 20 and 30 m/s, where the DP's prices sit at the
    tuned band's bound of 1.5 lambda0 nearly all along, a bias of log 1.5 (trial runs on the plant: +0.024
    and +0.058 m/s with these gains). In the two-vehicle full ``reproduce`` every eco run with these gains
    holds Vref within 0.07 m/s; the faster loop costs a little of the saving, the AT-Eco-MPC capturing 75, 85
    and 78 % of the DP's on rp1, rp2 and arp (76, 87 and 80 % with the slower loop).
    """

    avg_error_gain_per_mps: float = 0.6
    gain_per_s: float = 0.03
    integral_gain_per_s2: float = 5e-5
    max_trim: float = 1.0
    plan_gain_per_mps: float = 0.06

    def __post_init__(self) -> None:
        _check_positive(self, ("avg_error_gain_per_mps", "gain_per_s", "integral_gain_per_s2", "plan_gain_per_mps"),
                        allow_zero=True)
        _check_positive(self, ("max_trim",))

    def update(self, state: FeedbackState, time_s: float, v_avg_mps: float,
               v_ref_mps: float, plan_avg_speed_mps: float | None = None) -> tuple[float, FeedbackState]:
        """The trim [-] at ``time_s`` [s] for the running average speed ``v_avg_mps`` [m/s], and the next state."""
        err = v_ref_mps - v_avg_mps
        deficit = time_s * err / v_ref_mps
        dt = max(time_s - state.time_s, 0.0)
        integral = state.integral + self.integral_gain_per_s2 * deficit * dt
        direct = self.avg_error_gain_per_mps * err + self.gain_per_s * deficit
        if plan_avg_speed_mps is not None:
            direct += self.plan_gain_per_mps * (v_ref_mps - plan_avg_speed_mps)
        raw = direct + integral
        if abs(raw) > self.max_trim and raw * deficit > 0:
            integral = state.integral  # anti-windup: hold while clipped and pushed further out
        trim = min(max(direct + integral, -self.max_trim), self.max_trim)
        return trim, _frozen_record(FeedbackState, dict(time_s=float(time_s), integral=integral, trim=trim))


@dataclass(frozen=True)
class FeedbackState:
    """State of :class:`SpeedFeedback`: time of the last update [s], the integral term and the last trim [-]."""

    time_s: float = 0.0
    integral: float = 0.0
    trim: float = 0.0


@dataclass(frozen=True)
class EcoSettings:
    """Settings of the eco formulation (the shared ones, horizon, band, torque bounds, solvers, are in
    :class:`ecocruise.control.MPCConfig`; its paper-only weights do not apply).

    Parameters
    ----------
    n_tangents : tangent lines of the fuel hull above the pulse torque (:func:`fuel_hull`). 4: with the honest
        coast the tangents start at the cruise torque, far above the pulse torque, and the gap below the map
        grows; on two 30-km stretches of the training road trp (0 and 120 km) at 25 and 30 m/s, Eco-MPC's
        equal-speed saving against PI was 2.21 / 1.67 / 1.11 / 0.72 % with 3 tangents, 2.34 / 1.74 / 1.21 /
        0.61 % with 4 and 2.42 / 1.76 / 1.26 / 0.65 % with 5. Each line adds N rows to the QP: in a full
        two-vehicle run with 5 the AT-Eco-MPC step on the I-70 climb took 0.506 ms, over the 0.5 ms budget; 4
        is the compromise
    band_soft_linear : exact (L1) penalty of a speed-band violation [s per m/s]
    band_soft_quadratic : quadratic penalty of a band violation [s per (m/s)^2], > 0
    epigraph_soft_linear : exact penalty of an epigraph row [s per g]; far above the rows' multipliers
        (at most ``mu = 1/(1000 lambda)``, 0.5 s/g at lambda = 2e-3 kg/s), so that ``z`` never drops below
        the hull; the default holds for lambda >= 1e-5 kg/s
    epigraph_soft_quadratic : its quadratic penalty [s per g^2], > 0
    regularization_u : weight of ``|u|^2`` [s] (makes H definite in ``u``: the last torque only moves the
        terminal speed, which is priced linearly)
    regularization_z : weight of ``|z|^2`` [s per g^2] (H definite in ``z``; moves no fuel by more than
        ``rho_z z / mu``, 1e-6 g)
    hull_speed : "plan" (intercepts at the previous plan's speeds, shifted one segment) or "current"
        (at the measured speed for every stage)
    coast : :class:`CoastRule`
    speed_feedback : trim lambda by the average-speed error (:class:`SpeedFeedback`); False keeps lambda
    feedback : the feedback's gains
    daqp_primal_tol : DAQP's primal tolerance for the eco QP (the epigraph rows' exact penalty turns a
        violation within DAQP's default 1e-6 into an objective mismatch that the validation would reject)
    climb_torque : bound the plan's torque by the force the powertrain delivers in any gear: the smallest
        ``T6_max(V)`` (:func:`ecocruise.model.max_tractive_torque_6th_nm`) over the speed band, a
        conservative constant per set point (any planned torque is deliverable at every speed the band
        allows, in the gear the plant's schedule engages), never below ``MPCConfig.torque_max_nm``: 574 Nm at
        30 m/s and 605 Nm at 25 m/s with the default band, where 6th gear alone gives 249.5 Nm. Above the
        engine's 6th-gear range the hull's top tangent continues (the 6th-gear map, which overstates a
        kickdown's fuel by about a tenth). Below the band (a climb has forced the vehicle out of it, as on 4 % a
        loaded truck) a step plans with ``T6_max`` at the measured speed, what the lower gears give there, if that
        is more. False keeps ``MPCConfig.torque_max_nm`` (6th gear's force: a climb the car could hold is then
        lost)
    """

    n_tangents: int = 4
    band_soft_linear: float = 20.0
    band_soft_quadratic: float = 200.0
    epigraph_soft_linear: float = 1.0e3
    epigraph_soft_quadratic: float = 1.0e5
    regularization_u: float = 1e-6
    regularization_z: float = 1e-6
    hull_speed: str = "current"
    coast: CoastRule = field(default_factory=CoastRule)
    speed_feedback: bool = True
    feedback: SpeedFeedback = field(default_factory=SpeedFeedback)
    daqp_primal_tol: float = 1e-9
    climb_torque: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.n_tangents, (int, np.integer)) or self.n_tangents < 1:
            raise ValueError(f"EcoSettings.n_tangents must be an integer >= 1, got {self.n_tangents!r}")
        _check_positive(self, ("band_soft_quadratic", "epigraph_soft_linear", "epigraph_soft_quadratic",
                               "daqp_primal_tol"))
        _check_positive(self, ("band_soft_linear", "regularization_u"), allow_zero=True)
        _check_positive(self, ("regularization_z",))
        if self.hull_speed not in ("plan", "current"):
            raise ValueError(f"EcoSettings.hull_speed must be 'plan' or 'current', got {self.hull_speed!r}")
        if not isinstance(self.coast, CoastRule):
            raise ValueError("EcoSettings.coast must be a CoastRule")
        if not isinstance(self.feedback, SpeedFeedback):
            raise ValueError("EcoSettings.feedback must be a SpeedFeedback")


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
    row_matrix : (N + L N, 2N) A: band rows, then the epigraph rows line by line
    soft_linear, soft_quadratic : (N + L N,) the rows' penalty weights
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
        epi = out[n:].reshape(-1, n)
        np.multiply.outer(self._epi_slopes, x[:n], out=epi)
        np.subtract(x[n:], epi, out=epi)
        return out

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
                  v_min_mps: float, v_max_mps: float, torque_up_nm: float | None = None) -> tuple[SoftQP, np.ndarray]:
        """:meth:`build`, and the free response dV(1..N+1) [m/s] it computed (the predicted speeds reuse it)."""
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
        epi = lower[n:].reshape(-1, n)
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
                 settings: EcoSettings, torque_max_nm: float | None = None) -> CondensedEco:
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
    rows = np.zeros((n * (1 + n_lines), 2 * n))
    rows[:n, :n] = big_s[1:]
    eye = np.eye(n)
    for j, beta in enumerate(hull.slopes_g_per_nm):
        rows[n * (1 + j):n * (2 + j), :n] = -beta * s * eye
        rows[n * (1 + j):n * (2 + j), n:] = eye
    soft_linear = np.concatenate([np.full(n, settings.band_soft_linear),
                                  np.full(n * n_lines, settings.epigraph_soft_linear)])
    soft_quadratic = np.concatenate([np.full(n, settings.band_soft_quadratic),
                                     np.full(n * n_lines, settings.epigraph_soft_quadratic)])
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
                  _upper_template=np.concatenate([np.zeros(n), epi_upper]), _speed_matrix=big_s.copy(),
                  _epi_slopes=hull.slopes_g_per_nm * s,
                  _hessian_u=np.ascontiguousarray(hessian[:n, :n]))
    for arr in arrays.values():
        arr.setflags(write=False)
    return CondensedEco(model=model, hull=hull, steady=steady, horizon=n, torque_scale_nm=s, prediction=pred,
                        z_max_g=z_max, hull_speed_range_mps=v_range, torque_max_nm=t_max,
                        _hessian_z=float(hessian[n, n]), _regularization_u=float(settings.regularization_u),
                        _time_coefficients=(ds / v0 ** 3, ds / v0 ** 2, n * ds / v0), **arrays)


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

    Notes
    -----
    H and A depend only on the set point (cached per set point), so DAQP warm-starts from the previous
    active set with new ``f`` and bounds at every step, whatever lambda does. When every backend fails
    the plan holds the measured speed (equilibrium torque on each previewed grade, clipped), as the LMPC.
    """

    def __init__(self, params: VehicleParams, v_ref_mps: float = 30.0,
                 config: MPCConfig | None = None, settings: EcoSettings | None = None) -> None:
        self.params = params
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
                                                                               self.settings))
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
                 v_ref_mps: float | None = None, hull_speeds_mps: ArrayLike | None = None) -> SoftQP:
        """The :class:`~ecocruise.control.SoftQP` of one step (what :meth:`solve` hands to the backend).

        Parameters
        ----------
        v_mps : measured speed [m/s]
        grade_preview : (N,) grades of the next N segments [rise/run]
        lambda_kg_s : price of time [kg/s], > 0
        v_ref_mps : set point [m/s]; None keeps the current one
        hull_speeds_mps : (N,) speeds for the hull intercepts [m/s]; None: ``v_mps`` for every stage
        """
        return self._build(v_mps, grade_preview, lambda_kg_s, v_ref_mps, hull_speeds_mps)[0]

    def _build(self, v_mps: float, grade_preview: ArrayLike, lambda_kg_s: float, v_ref_mps: float | None,
               hull_speeds_mps: ArrayLike | None) -> tuple[SoftQP, np.ndarray, float | np.ndarray, np.ndarray]:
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
        qp, free = self.condensed._assemble(float(v_mps), g, float(lambda_kg_s), vh, self.v_min_mps,
                                            self.v_max_mps, up)
        return qp, g, vh, free

    def solve(self, v_mps: float, grade_preview: ArrayLike, lambda_kg_s: float, v_ref_mps: float | None = None,
              hull_speeds_mps: ArrayLike | None = None) -> EcoSolution:
        """Solve the eco QP of one step (arguments as :meth:`build_qp`); never raises for a solver failure."""
        t0 = time.perf_counter()
        qp, g, vh, free = self._build(v_mps, grade_preview, lambda_kg_s, v_ref_mps, hull_speeds_mps)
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
        slack_max = max(self.v_min_mps - float(np.minimum.reduce(ahead)),
                        float(np.maximum.reduce(ahead)) - self.v_max_mps, 0.0)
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
    """Receding-horizon eco law of one set point: trim lambda, solve, apply the coast rule."""

    def __init__(self, solver: EcoMPC) -> None:
        self.solver = solver
        self.settings = solver.settings
        self.reset()

    def reset(self) -> None:
        self._coast = CoastState()
        self._feedback = FeedbackState()
        self._plan_speeds: np.ndarray | None = None
        self._plan_avg_speed_mps: float | None = None

    def nominal_weight(self) -> float:
        return self.solver.steady.lambda0_kg_s

    @property
    def coast_entries(self) -> int:
        """Coast entries since the last reset."""
        return self._coast.entries

    def _trimmed(self, obs: Any, weight: float) -> float:
        if not self.settings.speed_feedback:
            return weight
        trim, self._feedback = self.settings.feedback.update(self._feedback, float(obs.time_s), float(obs.v_avg_mps),
                                                             self.solver.v_ref_mps, self._plan_avg_speed_mps)
        return weight * math.exp(trim)

    @property
    def trim(self) -> float:
        """The last speed-holding trim, ``log(lambda / lambda_in)`` [-]."""
        return self._feedback.trim

    def step(self, obs: Any, grade_preview: np.ndarray, weight: float) -> MPCStep:
        lam = self._trimmed(obs, float(weight))
        v = float(obs.v_mps)
        plan = self.settings.hull_speed == "plan"
        sol = self.solver.solve(v, grade_preview, lam, hull_speeds_mps=self._plan_speeds if plan else None)
        if plan:
            # The next step's segment k is this plan's segment k+1; the last one repeats the terminal speed.
            self._plan_speeds = np.concatenate([sol.v_mps[2:], sol.v_mps[-1:]])
        if self.settings.feedback.plan_gain_per_mps:
            n = sol.v_mps.size - 1
            self._plan_avg_speed_mps = float(n / np.add.reduce(1.0 / sol.v_mps[:n]))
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

    def make_law(self, params: VehicleParams, v_ref_mps: float, config: MPCConfig) -> _EcoLaw:
        """An :class:`EcoMPC` at ``v_ref_mps`` [m/s] behind the eco law."""
        return _EcoLaw(EcoMPC(params, v_ref_mps, config, self.settings))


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
