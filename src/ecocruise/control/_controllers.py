"""Cruise controllers behind one protocol: an observation of the vehicle in, a torque request out.

Every controller requests tractive effort as a 6th-gear-equivalent engine torque [Nm] (the plant converts it
to the engaged gear). The closed loop in :mod:`ecocruise.control` calls :meth:`Controller.reset` once per run
and :meth:`Controller.act` at every update, ``substeps`` times per ``ds`` segment.

- :class:`PI`: a conventional cruise controller holding Vref (the paper's baseline), optionally with a truck's
  downhill speed control (:attr:`PIGains.brake_offset_mps`).
- :class:`DPReplay`: the DP torque fed open loop, as the paper does.

The MPC controllers are one class, composed of a formulation and a weight source
(:class:`~ecocruise.control.MPCController`, with the paper's names as shorthands).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ..model import FORD_ESCAPE_2015, DriveMode, Road, VehicleParams, equilibrium_torque_nm
from ._limits import SpeedCeiling, SpeedLimitPolicy, band_top_profile, set_speed_profile

__all__ = ["Observation", "ControlOutput", "Controller", "PI", "PIGains", "DPReplay"]


@dataclass(frozen=True)
class Observation:
    """What a controller sees at an update.

    Attributes
    ----------
    index : road segment the vehicle is entering (position = index*ds at a segment start)
    position_m : travelled distance [m]
    time_s : elapsed time [s]
    v_mps : measured speed [m/s]
    v_avg_mps : average speed since the start [m/s] (position/time; the set speed at t = 0)
    gear : engaged gear (1..6)
    gap_m : bumper-to-bumper gap to the lead vehicle [m] (None: no lead in the lane)
    lead_speed_mps : the lead's speed [m/s] (None: no lead)
    lead_accel_mps2 : the lead's acceleration [m/s^2] (None: no lead)
    """

    index: int
    position_m: float
    time_s: float
    v_mps: float
    v_avg_mps: float
    gear: int
    gap_m: float | None = None
    lead_speed_mps: float | None = None
    lead_accel_mps2: float | None = None


@dataclass(frozen=True)
class ControlOutput:
    """A controller's answer: the torque request and what it cost to compute.

    Attributes
    ----------
    torque_nm : 6th-gear-equivalent engine torque request [Nm]
    gamma : MPC fuel weight used at this update (nan for controllers without one)
    compute_s : wall time of the whole decision [s] (features + network + QP build + solve for AT-MPC)
    solve_s : wall time of the QP solve alone [s] (nan if no QP)
    fallback : the primary QP solver failed and the fallback answered
    failed : every solver failed; the controller held a safe torque instead
    coast_entries : coast phases entered so far in the run (the eco MPC's coast rule; 0 for the others)
    mode : the driveline mode requested with the torque (:class:`~ecocruise.model.DriveMode` value): DRIVE for
        every controller but the eco MPC's coast rule and the DP replay, which also command the in-gear cut and
        neutral, and a PI with a downhill brake offset, which commands the cut

    Notes
    -----
    ``gamma`` carries the tuned weight of the MPC's formulation: the paper's gamma [1/(kg/h)^2], or for the
    eco MPC the price of time lambda [kg/s] after its speed-holding trim.
    """

    torque_nm: float
    gamma: float = math.nan
    compute_s: float = 0.0
    solve_s: float = math.nan
    fallback: bool = False
    failed: bool = False
    coast_entries: int = 0
    mode: int = 0


@runtime_checkable
class Controller(Protocol):
    """The controller protocol of the closed loop."""

    name: str
    substeps: int

    def reset(self, road: Road, v_ref_mps: float) -> None:
        """Prepare for a run on ``road`` at set point ``v_ref_mps`` [m/s]."""

    def act(self, obs: Observation) -> ControlOutput:
        """The torque request for the next ``ds/substeps`` metres."""


# ---------------------------------------------------------------------------------------------------
# PI cruise control
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PIGains:
    """Gains of the PI cruise controller.

    Parameters
    ----------
    kp_nm_per_mps : proportional gain [Nm per m/s]
    ki_nm_per_m : integral gain [Nm per (m/s * s)] = [Nm/m]
    torque_min_nm : lower output limit [Nm]
    torque_max_nm : upper output limit [Nm], or None (default): what the powertrain delivers at the current speed
        in any gear, ``T6_max(V)`` (:func:`~ecocruise.model.max_tractive_torque_6th_nm`), so that a climb gets
        a kickdown's force, as a production cruise control that requests wheel torque does; the integrator
        stops at the limits (anti-windup)
    brake_offset_mps : downhill brake offset [m/s], >= 0 (default 0: the friction brakes hold Vref itself, the
        paper's PI). With an offset the PI is a cruise control with a downhill speed control ("brake cruise"):
        below ``Vref + brake_offset_mps`` it requests no less than the engine braking in gear with the injection
        cut, ``T6_cut(V)`` (:func:`~ecocruise.model.cut_torque_6th_nm`), and commands the cut there
        (:attr:`~ecocruise.model.DriveMode.CUT`), so a descent lets the vehicle gain speed on engine braking
        alone; above it the brakes hold ``Vref + brake_offset_mps`` with the gain ``kp_nm_per_mps`` on the
        overspeed, down to ``torque_min_nm``

    Notes
    -----
    In 6th gear ``dV/dt = alpha0*T + ...`` with alpha0 = 0.00315 1/(kg m), so ``kp = 100 Nm/(m/s)`` gives a
    proportional speed loop with time constant ``1/(alpha0*kp)`` ~ 3.2 s, and ``ki = 15 Nm/m`` an integral time
    ``kp/ki`` ~ 6.7 s: about critically damped, enough to reject a 2 % grade change (62 Nm) within
    +-0.5 m/s, and slow enough for the torque lag and shift transients. The feed-forward is the flat-road
    equilibrium torque at Vref: a conventional cruise control does not know the grade.

    A production truck's cruise control does not brake at the set speed: its downhill speed control lets the truck
    run up to a brake speed above it (by default typically 5 km/h, adjustable by the driver) on engine braking
    with the fuel cut, and brakes only above that. ``brake_offset_mps`` is that offset; the paper's car PI has
    none.
    """

    kp_nm_per_mps: float = 100.0
    ki_nm_per_m: float = 15.0
    torque_min_nm: float = -250.0
    torque_max_nm: float | None = None
    brake_offset_mps: float = 0.0

    def __post_init__(self) -> None:
        if self.kp_nm_per_mps <= 0 or self.ki_nm_per_m < 0:
            raise ValueError("PI gains must be kp > 0 and ki >= 0")
        if self.torque_max_nm is not None and not self.torque_min_nm < self.torque_max_nm:
            raise ValueError("torque_min_nm must be below torque_max_nm")
        if (isinstance(self.brake_offset_mps, bool) or not isinstance(self.brake_offset_mps, int | float)
                or not math.isfinite(self.brake_offset_mps) or self.brake_offset_mps < 0):
            raise ValueError(f"brake_offset_mps must be a finite speed >= 0 m/s, got {self.brake_offset_mps!r}")

    @classmethod
    def for_vehicle(cls, params: VehicleParams, brake_offset_mps: float = 0.0) -> PIGains:
        """The gains above for the vehicle ``params``: the same speed loop (time constants 3.2 s and 6.7 s) and the
        same braking deceleration as on the paper's vehicle, every torque scaled by ``alpha0_paper / alpha0``
        (eq. 1: the loop's gain on the speed is ``alpha0 kp``). The paper's vehicle gets exactly the defaults; the
        40 t truck, whose top-gear torque moves it 26 times less, 2560 Nm per m/s and a -6390 Nm bound.
        ``brake_offset_mps`` [m/s]: the downhill brake offset (0: none)."""
        k = FORD_ESCAPE_2015.alpha0 / float(params.alpha0)
        return cls(kp_nm_per_mps=100.0 * k, ki_nm_per_m=15.0 * k, torque_min_nm=-250.0 * k,
                   brake_offset_mps=brake_offset_mps)


#: Speeds [m/s] up to which :func:`_t_max_floor_nm` bounds T6_max(V) from below (far above any set point).
_T_MAX_FLOOR_SPEED_MPS = 80.0


@functools.lru_cache(maxsize=8)
def _t_max_floor_nm(params: VehicleParams) -> float:
    """A lower bound of ``T6_max(V)`` [Nm] over ``0 <= V <= 80 m/s``: below it PI's output can never be clipped.

    T6_max evaluates every gear (about 75 us); PI acts at 10 Hz, so it only evaluates it when its output could
    reach the bound. The minimum over a 1 mm/s grid, less 1 Nm (T6_max is piecewise linear in V with slopes of a
    few Nm per m/s, so it cannot dip further between grid points).
    """
    from ..model import max_tractive_torque_6th_nm

    v = np.arange(0.0, _T_MAX_FLOOR_SPEED_MPS + 1e-9, 1e-3)
    return float(np.min(max_tractive_torque_6th_nm(v, params))) - 1.0


@dataclass
class PI:
    """Conventional PI cruise controller holding the set speed, with conditional-integration anti-windup.

    ``params`` (keyword, required): the vehicle. ``gains`` None (the default): :meth:`PIGains.for_vehicle` of
    ``params`` (the paper's gains on its vehicle).
    With a downhill brake offset (``PIGains.brake_offset_mps``) its lower output limit is the engine's braking
    in gear, ``T6_cut(V)``, below ``Vref + offset`` (the request commands the cut there) and
    ``T6_cut(V) - kp (V - Vref - offset)`` above it, the friction brakes holding the brake speed.

    It updates ``substeps`` times per segment (default 10, i.e. every 3 m or 0.1 s at 30 m/s), like the
    continuous-time controller of a production cruise control.

    On a road with speed limits or curves it holds the set speed capped by the limit ahead
    (:func:`~ecocruise.control.set_speed_profile` of ``limits``), as a production cruise control with
    traffic-sign recognition does.
    """

    gains: PIGains | None = None
    params: VehicleParams = field(kw_only=True)
    substeps: int = 10
    name: str = "PI"
    limits: SpeedLimitPolicy = field(default_factory=SpeedLimitPolicy, kw_only=True)
    _integral: float = field(default=0.0, init=False, repr=False)
    _last_time: float = field(default=0.0, init=False, repr=False)
    _v_ref: float = field(default=30.0, init=False, repr=False)
    _feedforward: float = field(default=0.0, init=False, repr=False)
    _profile: SpeedCeiling | None = field(default=None, init=False, repr=False)
    _top: SpeedCeiling | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.gains is None:  # the paper's gains, scaled to the vehicle (PIGains.for_vehicle)
            self.gains = PIGains.for_vehicle(self.params)

    def reset(self, road: Road, v_ref_mps: float) -> None:
        self._integral = 0.0
        self._last_time = 0.0
        self._v_ref = float(v_ref_mps)
        self._feedforward = float(equilibrium_torque_nm(v_ref_mps, 0.0, self.params))
        self._profile = set_speed_profile(road, v_ref_mps, self.limits)
        self._top = band_top_profile(road, self.limits)

    def _t_max(self, v_mps: float) -> float:
        from ..model import max_tractive_torque_6th_nm

        return float(max_tractive_torque_6th_nm(v_mps, self.params))

    def act(self, obs: Observation) -> ControlOutput:
        t0 = time.perf_counter()
        g = self.gains
        v_set = self._v_ref if self._profile is None else float(self._profile.at(obs.position_m))
        err = v_set - obs.v_mps
        dt = max(obs.time_s - self._last_time, 0.0)
        self._last_time = obs.time_s
        candidate = self._integral + g.ki_nm_per_m * err * dt
        raw = self._feedforward + g.kp_nm_per_mps * err + candidate
        if g.torque_max_nm is not None:
            t_max = g.torque_max_nm
        elif raw <= _t_max_floor_nm(self.params) and obs.v_mps <= _T_MAX_FLOOR_SPEED_MPS:
            t_max = math.inf  # the bound cannot act (see _t_max_floor_nm): no need to evaluate it
        else:
            t_max = self._t_max(obs.v_mps)
        if g.brake_offset_mps > 0.0:
            return self._act_brake_cruise(obs, err, candidate, raw, t_max, t0, v_set)
        # Conditional integration: freeze the integrator while the output saturates in the error's direction.
        if (raw > t_max and err > 0) or (raw < g.torque_min_nm and err < 0):
            candidate = self._integral
        self._integral = candidate
        torque = min(max(self._feedforward + g.kp_nm_per_mps * err + self._integral, g.torque_min_nm), t_max)
        return ControlOutput(torque_nm=torque, compute_s=time.perf_counter() - t0)

    def _act_brake_cruise(self, obs: Observation, err: float, candidate: float, raw: float, t_max: float,
                          t0: float, v_set: float) -> ControlOutput:
        """The PI with a downhill speed control (``brake_offset_mps > 0``): the same loop, a different floor."""
        from ..model import cut_torque_6th_nm

        g = self.gains
        # Below the brake speed Vref + offset the floor is the engine's braking in gear with the fuel cut (no
        # friction brakes: a descent is let to gain speed); above it the brakes hold the brake speed by the
        # proportional gain on the overspeed, within the PI's braking bound.
        t_cut = float(cut_torque_6th_nm(obs.v_mps, self.params))
        brake_speed = v_set + g.brake_offset_mps
        if self._top is not None:  # never aim above the cap's allowance
            brake_speed = min(brake_speed, float(self._top.at(obs.position_m)))
        overspeed = obs.v_mps - brake_speed
        floor = t_cut - g.kp_nm_per_mps * overspeed if overspeed > 0.0 else t_cut
        floor = max(floor, g.torque_min_nm)
        # Conditional integration as above: while the output sits on the floor with the speed above Vref, the
        # integrator holds the value it had on the flat, so the PI resumes there once the descent ends.
        if (raw > t_max and err > 0) or (raw < floor and err < 0):
            candidate = self._integral
        self._integral = candidate
        torque = min(max(self._feedforward + g.kp_nm_per_mps * err + self._integral, floor), t_max)
        if torque > t_cut:
            return ControlOutput(torque_nm=torque, compute_s=time.perf_counter() - t0)
        # On the floor the pedal is closed: CUT has the plant cut the injection and brake only for what the request
        # asks below the engine braking at the speed of each plant step. Below the brake speed the request is
        # 0 Nm, which CUT does not deliver: engine braking alone. (T6_cut at the measured speed would brake a
        # fraction of a newton whenever the speed falls within the update, and in DRIVE it would be fuelled
        # whenever the speed rises.)
        return ControlOutput(torque_nm=torque if overspeed > 0.0 else 0.0, compute_s=time.perf_counter() - t0,
                             mode=int(DriveMode.CUT))


# ---------------------------------------------------------------------------------------------------
# DP replay
# ---------------------------------------------------------------------------------------------------

class DPReplay:
    """Feeds the DP-optimal torque of each segment to the plant open loop (as the paper does).

    Parameters
    ----------
    torque_nm : the DP torque per segment [Nm], length ``road.n_segments``
    lag_s : time constant [s] of the engine's torque lag to compensate (0: the plain open-loop replay)
    modes : the DP's driveline mode per segment (:class:`~ecocruise.model.DriveMode` values; None: DRIVE
        everywhere, the plant then cutting the injection at requests at or below the motoring torque)
    reengage_s : the driveline's re-engagement time after a neutral coast [s] (``Powertrain.neutral_reengage_s``)
        to anticipate (0: none)

    Notes
    -----
    The plant delivers a positive torque through a first-order lag of time constant ``tau`` (the engine's
    torque build-up), while the DP plans with torque steps. A step from ``T0`` to ``T1 > 0`` at a segment
    start therefore delivers ``T1 dt - (T1 - T0) tau`` of torque-time over the segment of duration ``dt``
    instead of ``T1 dt``; over a road with many coast/tip-in cycles the replay falls behind the plan (on rp1
    it ran 0.15 m/s slower). With ``lag_s = tau`` the replay requests the feed-forward
    ``T1 + (T1 - T0) tau / dt`` in the segment of the step, which delivers the planned torque-time to first order
    in ``tau/dt`` (about 0.1 at 30 m/s), and the plan itself in every later segment. ``T0`` is the previous
    planned torque, taken as 0 after a closed-pedal segment (a cut engine delivers no positive torque, so its
    torque starts from zero); a closed-pedal request (``T1 <= 0``) is sent as it is, since the fuel cut-off
    takes the torque away at once. ``dt`` is estimated as ``ds / v`` at the segment start.

    Leaving a neutral coast, the plant first re-engages the gear for ``reengage_s`` with no torque at the wheels
    (:mod:`ecocruise.model`), which the DP does not model: a pulse right after a coast would lose that much of
    its torque-time, and the pulses the DP plans there lie near full load, where no feed-forward can give it
    back. The replay therefore updates :attr:`substeps` times per segment and ends a neutral stage that a fuelled
    one follows by requesting the drive at 0 Nm once the distance left in it is within ``reengage_s`` at the
    current speed (half a substep rounded): the gear is in when the pulse begins, as a predictive cruise control
    would time it. Rolling in gear at 0 Nm, the car slows by its road load alone, as in neutral.
    """

    substeps = 4
    name = "DP"

    def __init__(self, torque_nm: np.ndarray, lag_s: float = 0.0, modes: np.ndarray | None = None,
                 reengage_s: float = 0.0) -> None:
        t = np.asarray(torque_nm, dtype=float)
        if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)):
            raise ValueError("torque_nm must be a non-empty 1-D array of finite values")
        if not math.isfinite(lag_s) or lag_s < 0:
            raise ValueError(f"lag_s must be a finite time >= 0 s, got {lag_s!r}")
        if not math.isfinite(reengage_s) or reengage_s < 0:
            raise ValueError(f"reengage_s must be a finite time >= 0 s, got {reengage_s!r}")
        self.reengage_s = float(reengage_s)
        m = np.zeros(t.size, dtype=np.int8) if modes is None else np.asarray(modes)
        if m.shape != t.shape or not np.all(np.isin(m, [int(x) for x in DriveMode])):
            raise ValueError("modes must hold one DriveMode value per torque")
        self.torque_nm = t
        self.modes = m.astype(np.int8)
        self.lag_s = float(lag_s)
        self._ds_m = 30.0

    def reset(self, road: Road, v_ref_mps: float) -> None:
        if self.torque_nm.size != road.n_segments:
            raise ValueError(f"DP replay has {self.torque_nm.size} torques but road {road.name!r} has "
                             f"{road.n_segments} segments")
        self._ds_m = float(road.ds_m)

    def act(self, obs: Observation) -> ControlOutput:
        k = min(obs.index, self.torque_nm.size - 1)
        t1 = float(self.torque_nm[k])
        mode = int(self.modes[k])
        if (mode == DriveMode.NEUTRAL and self.reengage_s > 0.0 and k + 1 < self.modes.size
                and self.modes[k + 1] == DriveMode.DRIVE):
            left_m = (k + 1) * self._ds_m - obs.position_m
            if left_m <= obs.v_mps * self.reengage_s + 0.5 * self._ds_m / self.substeps:
                return ControlOutput(torque_nm=0.0, mode=int(DriveMode.DRIVE))
        if t1 > 0.0 and obs.v_mps > 0.0 and mode == DriveMode.DRIVE:
            prev_fuelled = k > 0 and self.modes[k - 1] == DriveMode.DRIVE
            t0 = max(float(self.torque_nm[k - 1]), 0.0) if prev_fuelled else (t1 if k == 0 else 0.0)
            t1 += (t1 - t0) * self.lag_s * obs.v_mps / self._ds_m
        return ControlOutput(torque_nm=t1, mode=mode)
