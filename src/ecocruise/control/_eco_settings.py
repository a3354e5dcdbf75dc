"""The eco formulation's settings: the QP's weights, the coast rule, the speed-holding feedback and the
following of a lead (what :class:`ecocruise.control.EcoFormulation` passes to its solver and its law)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model import DriveMode
from ._qp import _frozen_record

__all__ = ["CoastRule", "CoastState", "SpeedFeedback", "FeedbackState", "FollowSettings", "EcoSettings"]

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
class FollowSettings:
    """How the eco MPC follows a lead (:mod:`ecocruise.control._eco_lead`).

    Parameters
    ----------
    accel_window_s : the lead keeps its measured acceleration this long in the prediction [s], >= 0
        (0: constant speed)
    min_speed_mps : the predicted lead never slows below this [m/s], > 0
    recovery_s : time over which a gap below ``t_gap`` is required to recover [s], > 0
    gap_soft_linear : exact penalty of a gap row [s per s of shortfall]
    gap_soft_quadratic : its quadratic penalty [s per s^2], > 0
    limited_slack_s : a plan whose arrival at some stage is within this of the required time is held back by
        the lead [s]
    """

    accel_window_s: float = 2.0
    min_speed_mps: float = 1.0
    recovery_s: float = 10.0
    gap_soft_linear: float = 100.0
    gap_soft_quadratic: float = 1000.0
    limited_slack_s: float = 0.3

    def __post_init__(self) -> None:
        _check_positive(self, ("min_speed_mps", "recovery_s", "gap_soft_quadratic", "limited_slack_s"))
        _check_positive(self, ("accel_window_s", "gap_soft_linear"), allow_zero=True)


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
    following : how the plan follows a lead, where the controller is given a spacing policy
        (:class:`~ecocruise.control.FollowSettings`)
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
    following: FollowSettings = field(default_factory=FollowSettings)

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
        if not isinstance(self.following, FollowSettings):
            raise ValueError("EcoSettings.following must be a FollowSettings")
