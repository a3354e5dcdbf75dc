"""Traffic: the baseline follower (a constant-time-gap ACC) and the built-in lead vehicles.

The ACC
-------
A production adaptive cruise control: the vehicle's own PI cruise control holds the set speed on a free road,
and a constant-time-gap law takes over when the lead is closer or slower,

``a_gap = k_d (gap - d_des(v)) + k_v (v_l - v)``,  ``d_des(v) = d0 + t_gap v``,

held within ``[-3, +1]`` m/s^2 (ISO 15622's comfort bounds: its ACC may decelerate at most 3.5 m/s^2), and
turned into a torque request through eq. 1 at the road's grade, ``T6 = T6_eq(v, grade) + a_gap / alpha0``. The
lower of the two requests wins; while the gap law wins, the PI's integrator holds, so that it resumes where it
was once the lead has gone. The gains ``k_d = 0.15 s^-2`` and ``k_v = 0.6 s^-1`` are the middle of the
ranges of the constant-time-gap literature (Rajamani, *Vehicle Dynamics and Control*, ch. 6): a well damped
gap loop that settles in about 10 s. It updates 10 times per segment, as the PI does.

Built-in leads (:data:`BUILTIN_LEADS`)
--------------------------------------
- ``pi-cruise``: a vehicle like the ego on its PI cruise control at another set point (default 90 % of the
  ego's), driven on the same road by :func:`simulate`, 100 m ahead at the start;
- ``hard-brake``: cruising at the ego's set point at the desired gap, it brakes at 3 m/s^2 at 60 s to 60 % of
  its speed, holds 30 s and recovers at 0.5 m/s^2;
- ``hwfet``: the EPA highway cycle's speed variations (765 s, packaged), scaled to a 95 % of Vref average,
  100 m ahead;
- ``cut-in``: a vehicle at the ego's set point cuts in at 60 s, 0.8 s ahead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..model import (
    LeadScenario,
    LeadTrajectory,
    Road,
    VehicleParams,
    cut_in_lead,
    cycle_lead,
    equilibrium_torque_nm,
    hard_braking_lead,
    packaged_cycle_path,
    read_speed_cycle,
)
from ._controllers import PI, ControlOutput, Observation, PIGains
from ._limits import SpeedLimitPolicy
from ._safety import SpacingPolicy

__all__ = ["ACC", "ACCGains", "BUILTIN_LEADS", "builtin_lead", "pi_cruise_lead"]

#: The built-in lead vehicles (module notes).
BUILTIN_LEADS = ("pi-cruise", "hard-brake", "hwfet", "cut-in")


@dataclass(frozen=True)
class ACCGains:
    """Gains of the ACC's constant-time-gap law (module notes).

    Parameters
    ----------
    gap_gain_per_s2 : ``k_d`` [1/s^2], on the gap error
    speed_gain_per_s : ``k_v`` [1/s], on the relative speed
    decel_max_mps2 : deceleration bound of the law [m/s^2]
    accel_max_mps2 : acceleration bound of the law [m/s^2]
    """

    gap_gain_per_s2: float = 0.15
    speed_gain_per_s: float = 0.6
    decel_max_mps2: float = 3.0
    accel_max_mps2: float = 1.0

    def __post_init__(self) -> None:
        for name in ("gap_gain_per_s2", "speed_gain_per_s", "decel_max_mps2", "accel_max_mps2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ACCGains.{name} must be > 0, got {value!r}")


@dataclass
class ACC:
    """A constant-time-gap adaptive cruise control over the vehicle's PI cruise control (module notes).

    ``params`` (keyword, required): the vehicle. ``policy``: the spacing (its ``t_gap_s`` and ``standstill_m``).
    ``pi_gains``: the cruise PI's gains (None: :meth:`PIGains.for_vehicle`). ``limits``: how its PI keeps a
    road's speed limits and curves (:class:`~ecocruise.control.SpeedLimitPolicy`).
    """

    params: VehicleParams = field(kw_only=True)
    policy: SpacingPolicy = field(default_factory=SpacingPolicy)
    gains: ACCGains = field(default_factory=ACCGains)
    pi_gains: PIGains | None = None
    substeps: int = 10
    name: str = "ACC"
    limits: SpeedLimitPolicy = field(default_factory=SpeedLimitPolicy)
    _pi: PI = field(init=False, repr=False)
    _road: Road | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self._pi = PI(gains=self.pi_gains, params=self.params, substeps=self.substeps, limits=self.limits)

    def reset(self, road: Road, v_ref_mps: float) -> None:
        self._pi.reset(road, v_ref_mps)
        self._road = road

    def gap_accel_mps2(self, obs: Observation) -> float:
        """The constant-time-gap law's acceleration [m/s^2] (module notes); inf without a lead."""
        if obs.gap_m is None or obs.lead_speed_mps is None:
            return math.inf
        g = self.gains
        d_des = float(self.policy.desired_gap_m(obs.v_mps))
        a = g.gap_gain_per_s2 * (obs.gap_m - d_des) + g.speed_gain_per_s * (obs.lead_speed_mps - obs.v_mps)
        return min(max(a, -g.decel_max_mps2), g.accel_max_mps2)

    def act(self, obs: Observation) -> ControlOutput:
        pi = self._pi
        integral = pi._integral
        out = pi.act(obs)
        a_gap = self.gap_accel_mps2(obs)
        if not math.isfinite(a_gap):
            return out
        road = self._road
        grade = float(road.grade_at(obs.position_m)) if road is not None else 0.0
        t_gap = float(equilibrium_torque_nm(obs.v_mps, grade, self.params)) + a_gap / self.params.alpha0
        if t_gap >= out.torque_nm:
            return out
        pi._integral = integral  # the gap law wins: the cruise integrator holds
        return ControlOutput(torque_nm=t_gap, compute_s=out.compute_s)


def pi_cruise_lead(road: Road, speed_mps: float, params: VehicleParams,
                   pi_gains: PIGains | None = None) -> LeadTrajectory:
    """A lead like ``params`` on its PI cruise control at ``speed_mps`` [m/s] over ``road`` (it slows on the
    climbs as a cruise control does), as a trajectory over time."""
    from ._simulate import simulate

    res = simulate(road, PI(gains=pi_gains, params=params), speed_mps, eval_margin_m=0.0)
    return LeadTrajectory(res.time_s, np.maximum(res.v_mps, 5.0), name="pi-cruise",
                          source=f"{params.name} on PI cruise at {speed_mps:g} m/s on {road.name}")


def builtin_lead(name: str, road: Road, v_ref_mps: float, params: VehicleParams,
                 policy: SpacingPolicy | None = None, lead_speed_mps: float | None = None,
                 pi_gains: PIGains | None = None) -> LeadScenario:
    """The built-in lead ``name`` (:data:`BUILTIN_LEADS`) ahead of an ego at ``v_ref_mps`` [m/s] on ``road``.

    ``lead_speed_mps``: the lead's set point for ``pi-cruise`` (default 90 % of ``v_ref_mps``) and its cruise
    speed for ``hard-brake`` and ``cut-in`` (default ``v_ref_mps``) and ``hwfet`` (default 95 % of it).
    """
    policy = SpacingPolicy() if policy is None else policy
    if name == "pi-cruise":
        speed = 0.9 * v_ref_mps if lead_speed_mps is None else lead_speed_mps
        return LeadScenario(pi_cruise_lead(road, speed, params, pi_gains), initial_gap_m=100.0)
    if name == "hard-brake":
        speed = v_ref_mps if lead_speed_mps is None else lead_speed_mps
        return LeadScenario(hard_braking_lead(speed), initial_gap_m=float(policy.desired_gap_m(v_ref_mps)))
    if name == "hwfet":
        t, v = read_speed_cycle(packaged_cycle_path("hwfet"))
        speed = 0.95 * v_ref_mps if lead_speed_mps is None else lead_speed_mps
        return LeadScenario(cycle_lead(t, v, speed, name="hwfet"), initial_gap_m=100.0)
    if name == "cut-in":
        return cut_in_lead(v_ref_mps if lead_speed_mps is None else lead_speed_mps)
    raise ValueError(f"unknown lead {name!r}; choose from {', '.join(BUILTIN_LEADS)} or give a CSV file")
