"""Driveline schedules: the transmission's shift schedule and the torque converter.

Parameters of a vehicle (they travel with :class:`~ecocruise.model.Powertrain` and in its vehicle file) that
only the nonlinear plant (:mod:`ecocruise.plant`) and the gear-aware torque limits of
:mod:`ecocruise.model` read.

Two kinds of transmission are described by the same data:

* a **planetary automatic** (the paper's car): a :class:`TorqueConverter` with lock-up and clutch-to-clutch
  powershifts (``ShiftSchedule.traction_interruption_s = 0``, a torque phase and an inertia phase);
* an **automated manual transmission** (AMT, a long-haul truck's 12-speed): no converter
  (``Powertrain.converter = None``) but a dry clutch, closed in gear whenever the gear's engine speed is at
  or above idle, and shifts that interrupt traction for ``ShiftSchedule.traction_interruption_s`` (the clutch
  opens, the gearbox shifts, the engine synchronises, the clutch closes). Its shift lines follow engine
  speeds rather than vehicle speeds: :func:`engine_speed_shift_schedule` places them for any number of gears.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["ShiftSchedule", "TorqueConverter", "engine_speed_shift_schedule"]

_INF = math.inf


def _finite(name: str, value: float) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")


def _positive(name: str, value: float) -> None:
    _finite(name, value)
    if value <= 0:
        raise ValueError(f"{name} must be positive, got {value!r}")


@dataclass(frozen=True)
class ShiftSchedule:
    """Gear-shift schedule of the transmission control unit and shift-transient timing.

    The lines are indexed by the lower gear of a pair: ``upshift_*[j]`` is the ``j+1 -> j+2`` upshift
    speed and ``downshift_*[j]`` the ``j+2 -> j+1`` downshift speed (``j = 0..n_gears-2``). A line is linear
    in pedal between its light-pedal value (pedal <= ``pedal_light``) and its heavy-pedal value (pedal >=
    ``pedal_heavy``), where pedal = requested engine torque / full-load torque at the current gear's engine
    speed.

    Parameters
    ----------
    upshift_light_mps, upshift_heavy_mps
        Upshift speeds [m/s] at light and heavy pedal.
    downshift_light_mps, downshift_heavy_mps
        Downshift speeds [m/s] at light and heavy pedal; each must lie below the upshift speed of the same
        pair by at least ``min_hysteresis_mps`` (the speed hysteresis that prevents hunting).
    pedal_light, pedal_heavy
        Pedal breakpoints of the lines [-].
    kickdown_pedal
        Kickdown when the pedal exceeds this value, i.e. the request exceeds what the gear can deliver [-].
    upshift_max_pedal
        An upshift happens only if the pedal in the next gear would stay below this value [-]; it must be
        below ``kickdown_pedal`` (pedal hysteresis between kickdown and upshift).
    min_time_in_gear_s
        Minimum time between the end of a shift and the start of the next [s] (rev protection excepted).
    torque_phase_s, inertia_phase_s
        Durations of the torque handover and of the speed synchronisation of a powershift [s] (unused when
        ``traction_interruption_s > 0``).
    max_engine_speed_fraction
        Forced upshift above this fraction of the rev limit; a downshift never targets a gear whose engine
        speed would exceed it [-].
    min_hysteresis_mps
        Smallest allowed gap between the up- and downshift lines of a pair [m/s].
    traction_interruption_s
        Duration of an automated manual transmission's shift [s], >= 0 (VECTO's ``TracInt``). 0 (the default):
        a clutch-to-clutch powershift with a torque phase and an inertia phase (an automatic). > 0: the clutch
        opens, the gearbox shifts and the engine is synchronised to the new gear's speed while the wheels get no
        engine torque (road load and any requested braking only); then the clutch closes with the speeds
        matched, and the engine's torque builds up again from where the synchronisation left it.

    Notes
    -----
    The defaults keep 6th gear at steady cruise from 20 to 33 m/s on grades within +-3 % (at 33 m/s and
    +3 % the pedal is 0.965, at 20 m/s and +3 % the 6->5 line sits at 18.3 m/s) and kick down on a +5 %
    climb at 30 m/s (275.9 Nm in 6th gear against a 235 Nm full load at 2005 rpm). Note that any request
    above 235 Nm at 30 m/s (the 6th-gear full load there, below the 249.5 Nm peak) kicks down. After a kickdown the
    vehicle returns to 6th once the request drops enough for 6th to carry it below ``upshift_max_pedal``.

    A kickdown targets the highest lower gear that can deliver the request (within the rev limit), so it may
    skip gears, as a truck's AMT does on a climb; the schedule's own downshift lines step one gear at a time.
    For a transmission with many gears and close ratio steps see :func:`engine_speed_shift_schedule`.
    """

    upshift_light_mps: tuple[float, ...] = (4.5, 7.5, 11.0, 14.5, 18.0)
    upshift_heavy_mps: tuple[float, ...] = (13.0, 20.0, 30.0, 38.0, 45.0)
    downshift_light_mps: tuple[float, ...] = (2.5, 5.0, 8.0, 10.5, 13.0)
    downshift_heavy_mps: tuple[float, ...] = (6.0, 11.0, 17.0, 20.0, 18.5)
    pedal_light: float = 0.2
    pedal_heavy: float = 0.9
    kickdown_pedal: float = 1.0
    upshift_max_pedal: float = 0.9
    min_time_in_gear_s: float = 2.0
    torque_phase_s: float = 0.15
    inertia_phase_s: float = 0.25
    max_engine_speed_fraction: float = 0.95
    min_hysteresis_mps: float = 1.0
    traction_interruption_s: float = 0.0

    def __post_init__(self) -> None:
        lines = (self.upshift_light_mps, self.upshift_heavy_mps, self.downshift_light_mps,
                 self.downshift_heavy_mps)
        n = len(self.upshift_light_mps)
        if n < 1 or any(len(line) != n for line in lines):
            raise ValueError("the four shift lines must have the same length n_gears - 1 (>= 1)")
        for line in lines:
            for x in line:
                _finite("shift line speed", x)
                if x <= 0:
                    raise ValueError(f"shift line speeds must be positive, got {line}")
        for name in ("pedal_light", "pedal_heavy", "kickdown_pedal", "upshift_max_pedal",
                     "min_time_in_gear_s", "max_engine_speed_fraction", "min_hysteresis_mps"):
            _finite(name, getattr(self, name))
        if not 0 <= self.pedal_light < self.pedal_heavy:
            raise ValueError(
                f"need 0 <= pedal_light < pedal_heavy, got {self.pedal_light}, {self.pedal_heavy}")
        if self.kickdown_pedal <= 0:
            raise ValueError("kickdown_pedal must be positive")
        if not 0 < self.upshift_max_pedal < self.kickdown_pedal:
            raise ValueError("need 0 < upshift_max_pedal < kickdown_pedal (pedal hysteresis)")
        if self.min_time_in_gear_s < 0:
            raise ValueError("min_time_in_gear_s must be >= 0")
        _positive("torque_phase_s", self.torque_phase_s)
        _positive("inertia_phase_s", self.inertia_phase_s)
        if not 0 < self.max_engine_speed_fraction <= 1:
            raise ValueError("max_engine_speed_fraction must be in (0, 1]")
        if self.min_hysteresis_mps < 0:
            raise ValueError("min_hysteresis_mps must be >= 0")
        _finite("traction_interruption_s", self.traction_interruption_s)
        if self.traction_interruption_s < 0:
            raise ValueError(f"traction_interruption_s must be >= 0 (0: a powershift), got "
                             f"{self.traction_interruption_s}")
        for j in range(n):
            for up, dn, which in ((self.upshift_light_mps[j], self.downshift_light_mps[j], "light"),
                                  (self.upshift_heavy_mps[j], self.downshift_heavy_mps[j], "heavy")):
                if up - dn < self.min_hysteresis_mps:
                    raise ValueError(
                        f"{which}-pedal downshift {j + 2}->{j + 1} at {dn} m/s must lie at least "
                        f"{self.min_hysteresis_mps} m/s below the upshift {j + 1}->{j + 2} at {up} m/s")

    @property
    def shift_duration_s(self) -> float:
        """Total duration of a shift transient [s]: the traction interruption of an AMT, else both phases."""
        if self.traction_interruption_s > 0:
            return self.traction_interruption_s
        return self.torque_phase_s + self.inertia_phase_s


@dataclass(frozen=True)
class TorqueConverter:
    """Torque converter with lock-up clutch.

    Parameters
    ----------
    k_factor
        Capacity factor K [rad/s per sqrt(Nm)]: pump torque ``(omega_e / K)^2`` below the coupling point.
        The default 15.5 (148 rpm/sqrt(Nm)) gives a stall speed of about 2300 rpm at full load.
    stall_torque_ratio
        Turbine/pump torque ratio at stall (speed ratio 0) [-], >= 1.
    coupling_speed_ratio
        Speed ratio (turbine/pump) of the coupling point, in (0, 1) [-].
    lockup_speed_mps
        Vehicle speed above which the lock-up clutch engages, per gear 1..n [m/s]; ``inf`` never locks.
    unlock_hysteresis_mps
        The clutch opens below the lock-up speed minus this [m/s].

    Notes
    -----
    With speed ratio ``SR = omega_t / omega_e``: for ``SR <= SR_c`` the pump torque is ``(omega_e/K)^2`` and
    the torque ratio ``TR = TR_s + (1 - TR_s) SR / SR_c``; for ``SR_c < SR <= 1`` the unit is a fluid
    coupling (``TR = 1``) whose capacity falls linearly to zero, ``(omega_e/K)^2 (1 - SR)/(1 - SR_c)``;
    on overrun (``SR > 1``) the same law applies with pump and turbine exchanged and the torque negative.
    """

    k_factor: float = 15.5
    stall_torque_ratio: float = 2.0
    coupling_speed_ratio: float = 0.85
    lockup_speed_mps: tuple[float, ...] = (_INF, _INF, 8.0, 10.0, 13.0, 16.0)
    unlock_hysteresis_mps: float = 1.5

    def __post_init__(self) -> None:
        _positive("k_factor", self.k_factor)
        _finite("stall_torque_ratio", self.stall_torque_ratio)
        if self.stall_torque_ratio < 1:
            raise ValueError(f"stall_torque_ratio must be >= 1, got {self.stall_torque_ratio}")
        _finite("coupling_speed_ratio", self.coupling_speed_ratio)
        if not 0 < self.coupling_speed_ratio < 1:
            raise ValueError(f"coupling_speed_ratio must be in (0, 1), got {self.coupling_speed_ratio}")
        if len(self.lockup_speed_mps) < 1:
            raise ValueError("lockup_speed_mps needs one speed per gear")
        for x in self.lockup_speed_mps:
            if not isinstance(x, (int, float)) or math.isnan(x) or x <= 0:
                raise ValueError(f"lock-up speeds must be positive (inf: never), got {self.lockup_speed_mps}")
        _finite("unlock_hysteresis_mps", self.unlock_hysteresis_mps)
        if self.unlock_hysteresis_mps < 0:
            raise ValueError("unlock_hysteresis_mps must be >= 0")


def engine_speed_shift_schedule(gear_ratios: tuple[float, ...] | list[float], final_drive: float,
                                wheel_radius_m: float, *, upshift_light_rpm: float = 1200.0,
                                upshift_heavy_rpm: float = 1700.0, downshift_light_rpm: float = 800.0,
                                downshift_heavy_rpm: float = 1200.0, min_hysteresis_mps: float = 0.1,
                                **fields: float) -> ShiftSchedule:
    """A shift schedule whose lines are engine speeds, as a truck's AMT strategy places them, for any gear count.

    Each upshift line ``j+1 -> j+2`` sits at the vehicle speed where the engine reaches the upshift speed in the
    *lower* gear of the pair, ``V = omega_up r / (i_{j+1} i_fd)``; each downshift line ``j+2 -> j+1`` where it
    falls to the downshift speed in the *higher* gear, ``V = omega_down r / (i_{j+2} i_fd)``. Between light and
    heavy pedal the schedule interpolates linearly as for any :class:`ShiftSchedule`, so the engine-speed line
    moves with the pedal too. VECTO's AMT shift polygons are the same idea drawn over engine torque.

    Parameters
    ----------
    gear_ratios : transmission ratios, 1st to top gear, decreasing [-]
    final_drive : axle ratio [-]
    wheel_radius_m : dynamic tyre radius [m]
    upshift_light_rpm, upshift_heavy_rpm : engine speed of the upshift in the lower gear at light / heavy pedal
    downshift_light_rpm, downshift_heavy_rpm : engine speed of the downshift in the higher gear at light /
        heavy pedal
    min_hysteresis_mps : the schedule's :attr:`ShiftSchedule.min_hysteresis_mps` [m/s]
    **fields : any other :class:`ShiftSchedule` field (pedal breakpoints, timings, ``traction_interruption_s``)

    Returns
    -------
    ShiftSchedule

    Raises
    ------
    ValueError
        On bad ratios or speeds, or where an upshift would land the engine at or below the downshift line of the
        same pair (the schedule would hunt): ``upshift_rpm * i_{j+2} / i_{j+1}`` must exceed ``downshift_rpm``
        for every pair, light and heavy.

    Notes
    -----
    The defaults suit a 12.7 L long-haul diesel (idle 560 rpm, 2300 Nm from 1000 to 1400 rpm, 350 kW at
    1800 rpm) behind a 12-speed AMT with ratio steps of 1.25-1.30:

    * *Upshift at 1200 rpm (light) / 1700 rpm (heavy pedal).* After an upshift the engine turns 1/1.25-1/1.30 as
      fast, 920-960 rpm at light pedal and 1310-1360 rpm at heavy pedal, still inside the low-speed torque
      plateau and above the downshift lines (800 and 1200 rpm): no hunting. A light-pedal upshift as low as
      1150 rpm would land at 885 rpm, which with a 900 rpm downshift line would hunt.
    * *Downshift at 800 rpm (light) / 1200 rpm (heavy).* With the default pedal breakpoints (0.2 and 0.9) top
      gear holds at steady 22-25 m/s on the flat and up to +1 % for a 40 t truck (on +1 % at 22 m/s the
      pedal is about 0.7, the 12->11 line there about 1090 rpm, against 1114 rpm in 12th); a heavier
      downshift line (1300 rpm) would drop the truck out of top gear at 22 m/s on +1 % and lie within
      0.6 m/s of the 11->12 heavy upshift line.
    * *Hysteresis.* Between 11th (1.28) and 12th (1.00) the lines lie 2.7 m/s (light) and 2.5 m/s (heavy)
      apart; in the low gears, where the vehicle is slow, an engine-speed gap is only a few tenths of a m/s
      (1st/2nd: 0.21 m/s at heavy pedal), so the default ``min_hysteresis_mps`` is 0.1 m/s rather than the
      car's 1.0 m/s (which no engine-speed schedule can meet in 1st gear at 1-2 m/s).

    Kickdown (a request beyond the gear's full load) picks the highest gear that can deliver it and so may skip
    gears, as VECTO's ``SkipGears`` allows.
    """
    ratios = tuple(float(x) for x in gear_ratios)
    if len(ratios) < 2:
        raise ValueError(f"gear_ratios needs at least 2 gears, got {len(ratios)}")
    for x in ratios:
        _positive("gear ratio", x)
    if any(b >= a for a, b in zip(ratios, ratios[1:], strict=False)):
        raise ValueError(f"gear_ratios must decrease from 1st to top gear, got {ratios}")
    _positive("final_drive", final_drive)
    _positive("wheel_radius_m", wheel_radius_m)
    speeds = {"upshift_light_rpm": upshift_light_rpm, "upshift_heavy_rpm": upshift_heavy_rpm,
              "downshift_light_rpm": downshift_light_rpm, "downshift_heavy_rpm": downshift_heavy_rpm}
    for name, value in speeds.items():
        _positive(name, value)
    for up, dn, which in ((upshift_light_rpm, downshift_light_rpm, "light"),
                          (upshift_heavy_rpm, downshift_heavy_rpm, "heavy")):
        for j in range(len(ratios) - 1):
            landed = up * ratios[j + 1] / ratios[j]
            if landed <= dn:
                raise ValueError(
                    f"{which}-pedal upshift {j + 1}->{j + 2} at {up:g} rpm lands at {landed:.0f} rpm, not above the "
                    f"downshift line at {dn:g} rpm: the schedule would hunt")
    k = final_drive / wheel_radius_m  # engine speed per vehicle speed and unit gear ratio [rad/m]
    rpm = math.pi / 30.0

    def line(w_rpm: float, offset: int) -> tuple[float, ...]:
        return tuple(w_rpm * rpm / (k * ratios[j + offset]) for j in range(len(ratios) - 1))

    return ShiftSchedule(upshift_light_mps=line(upshift_light_rpm, 0), upshift_heavy_mps=line(upshift_heavy_rpm, 0),
                         downshift_light_mps=line(downshift_light_rpm, 1),
                         downshift_heavy_mps=line(downshift_heavy_rpm, 1), min_hysteresis_mps=min_hysteresis_mps,
                         **fields)
