"""Following a lead vehicle safely: the spacing policy, the safe distance, and the safety filter on the plant.

Spacing (ISO 15622's terms)
---------------------------
The ego keeps at least the time gap ``t_gap`` (default 1.5 s; ISO 15622 asks an ACC to offer at least one
setting between 1.5 and 2.2 s and none below 0.8 s) plus a standstill distance ``d0``:
``d_des(v) = d0 + t_gap v``. Below it the following is *close*: the share of distance spent there is reported.

The safe distance
-----------------
The hard floor is the distance the ego needs to stop behind a lead that brakes at its limit ``a_l`` from now
on, while the ego reacts after ``t_r`` and then brakes at its own limit ``a_e``:

``d_safe(v, v_l) = d0 + v t_r + max(0, v^2 / (2 a_e) - v_l^2 / (2 a_l))``

(the responsibility-sensitive-safety distance of Shalev-Shwartz et al., 2017, with equal stopping margins).
A gap below ``d_stop = d0 + max(0, v^2 / (2 a_e) - v_l^2 / (2 a_l))`` (no reaction left) is a *violation*:
if the lead braked at its limit then, no braking of the ego could keep ``d0``.

Braking limits: ``a_e`` is the ego's friction-brake force over its mass, at most 6 m/s^2 (a firm stop a
production ACC's emergency braking may command on a dry road, well below the 8-9 m/s^2 of the tyres): 6 m/s^2
for the cars, 3.67 m/s^2 for the 40 t truck (its 150 kN). ``a_l`` defaults to ``a_e``: a lead that brakes
no harder than the ego can (set it higher for a truck behind cars).

The safety filter
-----------------
It sits between every controller and the plant and cannot be bypassed: it caps the torque request so that
``h = gap - d_safe`` stays nonnegative, as a control barrier function, ``dh/dt >= -k h``:

``a <= [(v_l - v) + (v_l / a_l) a_lead + k h] / (t_r + v / a_e)``   (while ``v^2/a_e > v_l^2/a_l``),

where ``a_lead`` is the lead's measured acceleration. The cap on the acceleration becomes a cap on the
6th-gear-equivalent torque through eq. 1, ``T6 = T6_eq(v, grade) + a / alpha0``; below the engine's braking
the plant's friction brakes deliver it. The filter acts every ``filter_period_s`` (0.1 s, the radar's and the
brake controller's cycle), which with the brakes' immediate action is covered by ``t_r`` (0.3 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..model import LeadScenario, VehicleParams, equilibrium_torque_nm

__all__ = ["SpacingPolicy", "safe_distance_m", "stopping_distance_m", "SafetyFilter", "LeadTracker",
           "FollowingMetrics", "ego_brake_limit_mps2", "T_GAP_RANGE_S", "EGO_BRAKE_CAP_MPS2"]

#: The settable range of the time gap [s] (ISO 15622: no setting below 0.8 s).
T_GAP_RANGE_S = (0.8, 3.0)
#: The ego's braking limit is its brakes' force over its mass, at most this [m/s^2].
EGO_BRAKE_CAP_MPS2 = 6.0


def ego_brake_limit_mps2(params: VehicleParams) -> float:
    """The ego's braking limit [m/s^2]: its friction-brake force over its mass, at most
    :data:`EGO_BRAKE_CAP_MPS2`."""
    pt = params.powertrain
    return float(min(pt.brake_max_n / pt.mass_kg, EGO_BRAKE_CAP_MPS2))


@dataclass(frozen=True)
class SpacingPolicy:
    """The following distance and the safe distance (see the module notes).

    Parameters
    ----------
    t_gap_s : time gap [s] the ego keeps behind a lead, within :data:`T_GAP_RANGE_S`
    standstill_m : standstill distance ``d0`` [m]
    reaction_s : the safety layer's reaction time ``t_r`` [s]
    ego_brake_mps2 : the ego's braking limit ``a_e`` [m/s^2]; None: :func:`ego_brake_limit_mps2` of the vehicle
    lead_brake_mps2 : the lead's braking limit ``a_l`` [m/s^2]; None: the ego's
    filter_period_s : how often the safety filter acts [s]
    barrier_rate_per_s : the barrier's rate ``k`` [1/s]: how fast the filter lets the gap approach ``d_safe``
    """

    t_gap_s: float = 1.5
    standstill_m: float = 5.0
    reaction_s: float = 0.3
    ego_brake_mps2: float | None = None
    lead_brake_mps2: float | None = None
    filter_period_s: float = 0.1
    barrier_rate_per_s: float = 1.0

    def __post_init__(self) -> None:
        lo, hi = T_GAP_RANGE_S
        if not (math.isfinite(self.t_gap_s) and lo <= self.t_gap_s <= hi):
            raise ValueError(f"t_gap_s must be within {lo:g}-{hi:g} s, got {self.t_gap_s!r}")
        for name in ("standstill_m", "reaction_s", "filter_period_s", "barrier_rate_per_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"SpacingPolicy.{name} must be > 0, got {value!r}")
        for name in ("ego_brake_mps2", "lead_brake_mps2"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"SpacingPolicy.{name} must be > 0 m/s^2 (or None), got {value!r}")
        if self.filter_period_s > self.reaction_s:
            raise ValueError("SpacingPolicy.filter_period_s must not exceed reaction_s (the reaction time covers "
                             "the filter's period)")

    def limits(self, params: VehicleParams) -> tuple[float, float]:
        """``(a_e, a_l)`` [m/s^2] for the ego ``params``."""
        a_e = ego_brake_limit_mps2(params) if self.ego_brake_mps2 is None else float(self.ego_brake_mps2)
        return a_e, (a_e if self.lead_brake_mps2 is None else float(self.lead_brake_mps2))

    def desired_gap_m(self, v_mps: ArrayLike) -> np.ndarray:
        """``d0 + t_gap v`` [m] at the ego's speed ``v_mps`` [m/s]."""
        return self.standstill_m + self.t_gap_s * np.asarray(v_mps, dtype=float)


def stopping_distance_m(v_mps: ArrayLike, v_lead_mps: ArrayLike, standstill_m: float, a_ego_mps2: float,
                        a_lead_mps2: float) -> np.ndarray:
    """``d0 + max(0, v^2/(2 a_e) - v_l^2/(2 a_l))`` [m]: the gap below which a lead braking at its limit
    ``a_lead_mps2`` cannot be avoided by the ego braking at ``a_ego_mps2`` at once."""
    v = np.asarray(v_mps, dtype=float)
    vl = np.asarray(v_lead_mps, dtype=float)
    return standstill_m + np.maximum(0.0, v * v / (2.0 * a_ego_mps2) - vl * vl / (2.0 * a_lead_mps2))


def safe_distance_m(v_mps: ArrayLike, v_lead_mps: ArrayLike, policy: SpacingPolicy,
                    params: VehicleParams) -> np.ndarray:
    """``d_safe = d0 + v t_r + max(0, v^2/(2 a_e) - v_l^2/(2 a_l))`` [m] (module notes)."""
    a_e, a_l = policy.limits(params)
    return (stopping_distance_m(v_mps, v_lead_mps, policy.standstill_m, a_e, a_l)
            + policy.reaction_s * np.asarray(v_mps, dtype=float))


class LeadTracker:
    """The lead's position, speed and acceleration at a time of the run, as the ego's radar sees them.

    A lead placed at ``t = 0`` is ``initial_gap_m`` ahead of the ego's start; a cut-in is anchored when it
    appears, ``appear_time_gap_s`` times the ego's speed ahead of the ego's front.
    """

    def __init__(self, scenario: LeadScenario) -> None:
        self.scenario = scenario
        self._anchor: float | None = scenario.initial_gap_m  # lead position at t = 0 (or its appearance)
        self._t_anchor = 0.0

    def present(self, t_s: float) -> bool:
        return t_s >= self.scenario.appears_s

    def observe(self, t_s: float, ego_position_m: float, ego_speed_mps: float) -> tuple[float, float, float] | None:
        """``(gap_m, lead_speed_mps, lead_accel_mps2)`` at ``t_s`` [s], or None while the lane ahead is empty."""
        sc = self.scenario
        if not self.present(t_s):
            return None
        traj = sc.trajectory
        if self._anchor is None:  # a cut-in enters now
            self._anchor = ego_position_m + sc.appear_time_gap_s * ego_speed_mps
            self._t_anchor = t_s
        x_lead = self._anchor + float(traj.distance_at(t_s) - traj.distance_at(self._t_anchor))
        return x_lead - ego_position_m, float(traj.speed_at(t_s)), traj.accel_at(t_s)


@dataclass(frozen=True)
class SafetyFilter:
    """Caps a controller's torque request so that the gap stays above :func:`safe_distance_m` (module notes).

    Parameters
    ----------
    policy : the spacing policy
    params : the ego vehicle
    """

    policy: SpacingPolicy
    params: VehicleParams

    def accel_cap_mps2(self, v_mps: float, gap_m: float, v_lead_mps: float, a_lead_mps2: float) -> float:
        """The largest acceleration [m/s^2] that keeps ``dh/dt >= -k h``, at least ``-a_e``."""
        pol = self.policy
        a_e, a_l = pol.limits(self.params)
        v, vl = max(v_mps, 0.0), max(v_lead_mps, 0.0)
        h = gap_m - float(safe_distance_m(v, vl, pol, self.params))
        stopping_term = v * v / (2.0 * a_e) > vl * vl / (2.0 * a_l)
        lead_term = (vl / a_l) * a_lead_mps2 if stopping_term else 0.0
        denom = pol.reaction_s + (v / a_e if stopping_term else 0.0)
        cap = ((vl - v) + lead_term + pol.barrier_rate_per_s * h) / denom
        return max(cap, -a_e)

    def torque_cap_nm(self, v_mps: float, grade: float, accel_cap_mps2: float) -> float:
        """The 6th-gear-equivalent torque [Nm] of the acceleration ``accel_cap_mps2`` at ``v_mps`` on ``grade``
        (eq. 1)."""
        p = self.params
        return float(equilibrium_torque_nm(v_mps, grade, p)) + accel_cap_mps2 / p.alpha0


@dataclass(frozen=True)
class FollowingMetrics:
    """How a run followed its lead (over the evaluated stretch, while a lead was present).

    Attributes
    ----------
    lead : the lead's name
    t_gap_s : the policy's time gap [s]
    min_gap_m : smallest gap [m]
    min_time_gap_s : smallest gap over the ego's speed [s]
    close_distance_share : share of the distance driven with a lead [-] at a time gap below ``t_gap``
    violations : filter periods with the gap below the stopping distance (module notes)
    min_margin_m : smallest ``gap - d_stop`` [m] (negative: a violation)
    filter_active_s : time the safety filter capped the request [s]
    max_filter_decel_mps2 : the hardest deceleration the filter commanded [m/s^2] (0 if it never acted)
    following_distance_m : distance driven with a lead present [m]
    max_decel_mps2 : the ego's hardest deceleration on the plant with a lead present [m/s^2], over one filter
        period
    close_time_s : time driven with a lead at a time gap below ``t_gap`` [s]
    """

    lead: str
    t_gap_s: float
    min_gap_m: float
    min_time_gap_s: float
    close_distance_share: float
    violations: int
    min_margin_m: float
    filter_active_s: float
    max_filter_decel_mps2: float
    following_distance_m: float
    max_decel_mps2: float = 0.0
    close_time_s: float = 0.0
