"""High-fidelity nonlinear time-domain vehicle plant: the closed-loop test bench of paper section 6.

The paper tests its controllers on a nonlinear Simulink model (longitudinal dynamics, driveline with a
six-speed automatic, clutches and torque converter, engine torque and crankshaft dynamics) that is not
public. This module is our counterpart. It integrates the vehicle in time with a fixed small step
(:attr:`PlantParams.dt_s`, 10 ms) between controller updates, which happen once per position step.

Control interface
-----------------
A controller requests tractive effort as a *6th-gear-equivalent engine torque* ``T6`` [Nm], the input of
the paper's model (eq. 1). The desired wheel force is ``F = T6 * i6 * i_fd * eta / r`` for any sign of
``T6`` (eq. 1 is linear in ``Te``). The powertrain converts it to the gear engaged (ratio ``i_g``, during a
shift the instantaneous ratio of the input shaft): the engine torque request is ``F * r / (i_g * i_fd * eta)``
when ``F >= 0`` and ``F * r * eta / (i_g * i_fd)`` when ``F < 0`` (power then flows from the wheels to the
engine, so the driveline loss is on the other side). The request is clipped to the engine's full-load and
motoring torques at the current engine speed; a request below the motoring torque engages the friction
brakes with the difference between the desired wheel force and what the engine delivers. The torque
converter's torque multiplication is not compensated: with the converter open the wheel force exceeds the
request by the torque ratio, as with a pedal that maps to engine torque.

Masses and rotating inertia
---------------------------
``Powertrain.mass_kg`` (2000 kg) is the paper's *effective* mass in 6th gear, the mass behind
``alpha0 = i6 i_fd eta / (r m)``. The plant splits it into the crank side, ``J_e`` =
``Powertrain.engine_inertia_kgm2`` (crankshaft, flywheel, converter impeller), and the vehicle side
``m_v = m - J_e (i6 i_fd / r)^2 eta`` (body, wheels, turbine and gearbox reflected to the wheel, all lumped
into one translating mass). With the converter locked in gear ``g`` the effective mass is
``m_v + J_e (i_g i_fd / r)^2 eta``, exactly ``m`` in 6th gear; with the converter open the engine spins on its
own. On overrun (power flowing from the wheels to the engine) the crank inertia is reflected through
``1/eta`` instead, 1.5 kg (0.08 %) more in 6th gear. Every road load is the per-mass coefficient of
:class:`~ecocruise.vehicle.VehicleParams` times the same ``m`` (gravity ``m*alpha1*sin(theta)``, rolling
``m*alpha2*cos(theta)``, linear ``m*alpha3*V``, drag ``m*alpha4*V^2``, ``theta = atan(grade)``), so that
``alpha1 = 9.81`` holds and in 6th gear with the converter locked the plant's acceleration is eq. 1,
``a = alpha0*T - alpha1*sin(theta) - alpha2*cos(theta) - alpha3*V - alpha4*V^2``, and its steady state the
paper's equilibrium (the sin/cos differ from eq. 1's ``phi`` and 1 by < 0.13 % at 5 % grade). Positions
are distances along the road; the integrated elevation uses ``sin(theta)``.

Driveline model
---------------
* Engine: first-order lag of the delivered torque behind the clipped request
  (``Powertrain.torque_time_constant_s``); full-load and motoring limits over engine speed; a rev limiter;
  an idle governor that holds the engine at idle when the converter is open. Fuel is
  :func:`~ecocruise.vehicle.engine_fuel_rate_kg_h`, the package's one fuel map.
* Deceleration fuel cut-off (DFCO), as the engine controller does it: injection stops when the torque
  request is at or below zero (closed pedal) for at least :attr:`PlantParams.dfco_entry_delay_s` and the
  engine spins above :attr:`PlantParams.dfco_reengage_speed_rad_s`; it resumes on a positive request or when
  the engine speed falls to the re-engagement speed (so the idle governor, which acts near idle, always has
  fuel; a downshift that lifts the engine above it cuts again). While cut, a step burns exactly nothing and
  the delivered torque has no combustion part: its positive part vanishes at once, it falls toward the
  request through the lag and never below the motoring torque, and a positive request raises it through the
  lag from there. With the injection on, the map applies at ``T > 0``; at ``T <= 0`` (entry delay, low
  engine speed, the first steps of a tip-in) the engine burns the map's ``T = 0+`` rate, the map's zero
  there standing for the cut it does not have.
  Before the cut-off the engine stayed fuelled after every closed-pedal request while the lagged torque
  decayed to 0 (it snaps to its command within 1e-3 Nm): about 1.5 s at up to the ``T = 0+`` rate of
  0.6-0.8 kg/h. A 140 -> 0 Nm coast entry at 30.6 m/s cost 0.39 g (0.30 g at 25.2 m/s), and in the DP
  optimum (``solve_dp(road, v_ref)``) replayed on the plant the closed-pedal stages burnt 23.6 g on rp1
  (204 stages, 69 coast entries), 13.3 g on rp2 and 17.3 g on arp, where the DP's model burns none: the plant
  ended 1.05 %, 0.50 % and 1.75 % above the model's fuel. They now burn nothing, and the plant ends
  0.55 %, 0.26 % and 0.83 % *below* it: the 0.1 s lag still holds the torque back on every tip-in after a
  coast, which the lagged torque tail of the coast entry no longer gives back, so the plant drives a little
  slower than the DP planned (up to 0.39 m/s, the road 5.1 s, 2.9 s and 5.8 s longer) and burns less. With
  the lag removed (``torque_time_constant_s`` -> 1e-6 s) the replay lands within 0.07 % of the model.
* Torque converter: K-factor capacity ``T_pump = (omega_e / K)^2`` below the coupling point, a torque ratio
  falling linearly from the stall ratio to 1 at the coupling point, a fluid coupling above it whose capacity
  vanishes at speed ratio 1, and the mirror image on overrun. It locks up above a vehicle speed per gear
  (momentum-conserving engagement; the slip energy is booked as converter loss) and opens below it minus a
  hysteresis.
* Transmission: six gears, clutch-to-clutch shifts with a torque phase (the torque hands over from the
  off-going to the on-coming clutch, the "torque hole" of an upshift) and an inertia phase (the input shaft
  speed ramps to the new gear's synchronous speed while a clutch slips). Upshifts run torque phase then
  inertia phase, downshifts the reverse. Positive input torque flows through the higher of the two gears
  during the shift, negative through the lower one, which keeps every clutch's slip loss non-negative.
* Shift schedule: upshift and downshift lines over vehicle speed and pedal (engine torque request over
  full-load torque) with hysteresis, a minimum time in gear, kickdown when the request exceeds the gear's
  capability, an upshift guard (the next gear must deliver the request with margin) and rev protection.

Integration
-----------
Semi-implicit Euler with the step held fixed; the speed update is explicit, the engine speed with the
converter open is linearly implicit in the converter and governor torques (they are stiff at 10 ms).
Positions advance with the mean speed of the step, and every power in the energy audit is the force or
torque used by the step times the mean speed of the step, so the audit closes to round-off except for the
small kinematic mismatch of a locked inertia phase; its residual therefore checks the bookkeeping of all
terms.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .driveline import ShiftSchedule, TorqueConverter, _finite, _positive
from .road import Road
from .units import S_PER_H
from .vehicle import FORD_ESCAPE_2015, VehicleParams, engine_fuel_rate_kg_h

__all__ = [
    "ShiftSchedule",
    "TorqueConverter",
    "PlantParams",
    "PlantState",
    "SegmentLog",
    "EnergyAudit",
    "Plant",
    "PlantStalled",
    "GASOLINE_LHV_J_PER_KG",
    "STALL_SPEED_MPS",
    "converter_torques_nm",
    "road_load_forces_n",
    "shift_line_speed_mps",
]

#: Lower heating value of gasoline [J/kg], for the fuel-energy line of the audit.
GASOLINE_LHV_J_PER_KG = 43.0e6
#: Below this vehicle speed [m/s] the plant raises :class:`PlantStalled`.
STALL_SPEED_MPS = 0.5
#: Torque [Nm] at which a fuelled engine that delivers ``T <= 0`` is charged: the smallest positive float, so
#: that it burns the map's limit from above, ``mdot(omega, 0+)``, the least fuel that keeps it running.
_T_FUELLED_MIN_NM = math.ulp(0.0)

_INF = math.inf


class PlantStalled(RuntimeError):
    """The vehicle slowed below :data:`STALL_SPEED_MPS`; a cruise simulation cannot continue."""


# ---------------------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PlantParams:
    """Parameters of the nonlinear plant.

    Parameters
    ----------
    vehicle
        Paper coefficients and powertrain (:data:`~ecocruise.vehicle.FORD_ESCAPE_2015`).
    dt_s
        Integration step [s], in (0, 0.05].
    shift
        Shift schedule and transient timing; None (the default): the vehicle's, ``vehicle.powertrain.shift``.
    converter
        Torque converter and lock-up schedule; None (the default): the vehicle's,
        ``vehicle.powertrain.converter``.
    brake_max_n
        Largest friction-brake force [N].
    idle_governor_gain_nm_s_per_rad
        Proportional gain of the idle-speed governor [Nm s/rad] (on top of a feed-forward of the converter
        load).
    dfco_entry_delay_s
        Deceleration fuel cut-off: time the torque request must stay at or below zero before injection
        stops [s], >= 0. The default 0 cuts at once, which is what the paper's model assumes (its fuel map
        burns nothing at ``T <= 0``, so the DP plans a closed-pedal stage as free); a production calibration
        delays the cut by a fraction of a second to a few seconds for drivability. During the delay the
        engine is fuelled: it burns the map's rate while the lagged torque decays, then the ``T = 0+`` rate.
        The timer runs over consecutive closed-pedal :meth:`Plant.advance` calls and restarts on a positive
        request.
    dfco_reengage_speed_rad_s
        Engine speed [rad/s] at or below which injection resumes with a closed pedal (and above which it
        may be cut); must lie between ``Powertrain.idle_speed_rad_s`` and ``Powertrain.max_speed_rad_s``.
        The default, 1000 rpm (104.7 rad/s), is 250 rpm above the 750 rpm idle, a typical warm-engine
        value (production engines resume at roughly 900-1300 rpm): the margin lets combustion restart before
        the engine, no longer carried by the wheels once the converter opens, sinks to idle, where the idle
        governor needs fuel. In the paper's cruise band (20-33 m/s in 6th gear, 1340-2200 rpm) the engine
        is always above it, so every closed-pedal stage of a cruise runs with the injection cut; in 6th gear
        the cut ends below 15.0 m/s.
    """

    vehicle: VehicleParams = FORD_ESCAPE_2015
    dt_s: float = 0.01
    shift: ShiftSchedule | None = None
    converter: TorqueConverter | None = None
    brake_max_n: float = 15_000.0
    idle_governor_gain_nm_s_per_rad: float = 5.0
    dfco_entry_delay_s: float = 0.0
    dfco_reengage_speed_rad_s: float = 1000.0 * 2.0 * math.pi / 60.0

    def __post_init__(self) -> None:
        if not isinstance(self.vehicle, VehicleParams):
            raise ValueError("vehicle must be a VehicleParams")
        # The schedules belong to the vehicle; an explicit one here overrides it (a calibration study).
        if self.shift is None:
            object.__setattr__(self, "shift", self.vehicle.powertrain.shift)
        if self.converter is None:
            object.__setattr__(self, "converter", self.vehicle.powertrain.converter)
        if not isinstance(self.shift, ShiftSchedule) or not isinstance(self.converter, TorqueConverter):
            raise ValueError("shift must be a ShiftSchedule and converter a TorqueConverter")
        _positive("dt_s", self.dt_s)
        if self.dt_s > 0.05:
            raise ValueError(f"dt_s must be <= 0.05 s for the shift and engine transients, got {self.dt_s}")
        _finite("brake_max_n", self.brake_max_n)
        if self.brake_max_n < 0:
            raise ValueError("brake_max_n must be >= 0")
        _positive("idle_governor_gain_nm_s_per_rad", self.idle_governor_gain_nm_s_per_rad)
        _finite("dfco_entry_delay_s", self.dfco_entry_delay_s)
        if self.dfco_entry_delay_s < 0:
            raise ValueError(f"dfco_entry_delay_s must be >= 0, got {self.dfco_entry_delay_s}")
        _finite("dfco_reengage_speed_rad_s", self.dfco_reengage_speed_rad_s)
        pt = self.vehicle.powertrain
        if not pt.idle_speed_rad_s < self.dfco_reengage_speed_rad_s < pt.max_speed_rad_s:
            raise ValueError(
                f"dfco_reengage_speed_rad_s must lie above the idle speed {pt.idle_speed_rad_s:.2f} rad/s (the "
                f"idle governor needs fuel) and below the rev limit {pt.max_speed_rad_s:.2f} rad/s, got "
                f"{self.dfco_reengage_speed_rad_s}")
        n = self.vehicle.powertrain.n_gears
        if len(self.shift.upshift_light_mps) != n - 1:
            raise ValueError(f"the shift schedule has {len(self.shift.upshift_light_mps) + 1} gears, "
                             f"the powertrain {n}")
        if len(self.converter.lockup_speed_mps) != n:
            raise ValueError(f"converter.lockup_speed_mps needs {n} speeds (one per gear), "
                             f"got {len(self.converter.lockup_speed_mps)}")
        if self.vehicle_side_mass_kg <= 0:
            raise ValueError("engine inertia reflected in top gear exceeds the effective mass")

    @property
    def vehicle_side_mass_kg(self) -> float:
        """Translating mass downstream of the converter, ``m - J_e (i6 i_fd / r)^2 eta`` [kg]."""
        pt = self.vehicle.powertrain
        c = pt.top_gear_ratio / pt.wheel_radius_m
        return pt.mass_kg - pt.engine_inertia_kgm2 * c * c * pt.driveline_efficiency


# ---------------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PlantState:
    """Snapshot of the plant.

    Attributes
    ----------
    time_s : simulated time [s]
    position_m : distance travelled along the road [m]
    v_mps : vehicle speed [m/s]
    gear : engaged gear 1..n (during a shift the off-going gear)
    omega_e_rad_s : engine speed [rad/s]
    engine_torque_nm : delivered engine torque [Nm]
    converter_locked : lock-up clutch engaged
    fuel_kg : fuel burnt since the start [kg]
    elevation_m : elevation integrated as ``dh = V sin(theta) dt`` from the road's elevation at the start [m]
    n_shifts : shifts started since the start
    shifting : a shift is in progress
    target_gear : the gear being engaged (equals ``gear`` when not shifting)
    fuel_cut : injection cut by the deceleration fuel cut-off in the last step (for a new plant: the steady
        state it starts in has a closed pedal and the engine above the re-engagement speed)
    """

    time_s: float
    position_m: float
    v_mps: float
    gear: int
    omega_e_rad_s: float
    engine_torque_nm: float
    converter_locked: bool
    fuel_kg: float
    elevation_m: float
    n_shifts: int
    shifting: bool = False
    target_gear: int = 0
    fuel_cut: bool = False


@dataclass(frozen=True)
class SegmentLog:
    """What happened over one :meth:`Plant.advance` call; means are time-weighted.

    Attributes
    ----------
    t_start_s, t_end_s : time at start and end [s]
    position_end_m : position at the end [m]
    v_end_mps : speed at the end [m/s]
    v_mean_mps : distance over time [m/s]
    torque_request_nm : the 6th-gear-equivalent request ``T6`` held over the segment [Nm]
    torque_delivered_nm : mean delivered tractive effort incl. brakes as 6th-gear-equivalent torque,
        ``(F_wheel - F_brake + (m - m_v) a) * r / (i6 i_fd eta)`` [Nm]: the wheel force plus the inertia
        force of the crank-side parts that the paper's effective mass ``m`` includes, i.e. the torque that
        explains the acceleration in eq. 1 form, ``m a = T r^-1 i6 i_fd eta - F_road``. In steady state it is
        the wheel-force torque; in 6th gear, converter locked, it is the engine torque.
    engine_torque_mean_nm : mean engine torque [Nm]
    omega_e_mean_rad_s : mean engine speed [rad/s]
    gear_end : gear at the end
    n_shifts : shifts started in the segment
    fuel_kg : fuel burnt in the segment [kg]
    brake_force_mean_n : mean friction-brake force (magnitude) [N]
    converter_locked_end : lock-up state at the end
    n_steps : integration steps taken
    fuel_cut_time_s : time with the injection cut (deceleration fuel cut-off) in the segment [s]
    """

    t_start_s: float
    t_end_s: float
    position_end_m: float
    v_end_mps: float
    v_mean_mps: float
    torque_request_nm: float
    torque_delivered_nm: float
    engine_torque_mean_nm: float
    omega_e_mean_rad_s: float
    gear_end: int
    n_shifts: int
    fuel_kg: float
    brake_force_mean_n: float
    converter_locked_end: bool
    n_steps: int
    fuel_cut_time_s: float = 0.0


@dataclass(frozen=True)
class EnergyAudit:
    """Cumulative energy balance since the plant was built [J].

    ``engine_work_j = kinetic_change_j + rotational_kinetic_change_j + potential_change_j + rolling_j
    + linear_j + aero_j + driveline_loss_j + converter_loss_j + shift_loss_j + brake_j + residual_j``.

    Attributes
    ----------
    fuel_energy_j : fuel burnt times :data:`GASOLINE_LHV_J_PER_KG`
    engine_work_j : net crank work, integral of ``T_e omega_e dt`` (negative when motoring)
    engine_work_abs_j : integral of ``|T_e omega_e| dt``, the scale of ``relative_residual``
    kinetic_change_j : change of ``m_v V^2 / 2`` (vehicle side)
    rotational_kinetic_change_j : change of ``J_e omega_e^2 / 2`` (crank side)
    potential_change_j : ``m g`` times the elevation change
    rolling_j, linear_j, aero_j : work against rolling, linear and aerodynamic resistance
    driveline_loss_j : gear-mesh loss (efficiency eta)
    converter_loss_j : fluid slip plus lock-up engagement loss
    shift_loss_j : clutch slip during shifts
    brake_j : friction-brake work
    residual_j : what the terms above leave unexplained
    relative_residual : ``|residual_j| / engine_work_abs_j``
    """

    fuel_energy_j: float
    engine_work_j: float
    engine_work_abs_j: float
    kinetic_change_j: float
    rotational_kinetic_change_j: float
    potential_change_j: float
    rolling_j: float
    linear_j: float
    aero_j: float
    driveline_loss_j: float
    converter_loss_j: float
    shift_loss_j: float
    brake_j: float
    residual_j: float
    relative_residual: float


# ---------------------------------------------------------------------------------------------------
# Pure physics (vectorized); the integrator uses scalar twins of these, tested against them
# ---------------------------------------------------------------------------------------------------

def road_load_forces_n(v_mps: ArrayLike, grade: ArrayLike,
                       vehicle: VehicleParams = FORD_ESCAPE_2015) -> tuple[np.ndarray, ...]:
    """Road loads [N]: gravity, rolling, linear and aerodynamic, each positive when it opposes motion.

    Parameters
    ----------
    v_mps : speed [m/s]
    grade : road grade [rise/run]
    vehicle : coefficients; forces are ``Powertrain.mass_kg`` times the per-mass alphas

    Returns
    -------
    (gravity, rolling, linear, aero) in [N]

    Notes
    -----
    ``theta = atan(grade)``; ``F = m (alpha1 sin(theta), alpha2 cos(theta), alpha3 V, alpha4 V^2)``, which
    reduces to eq. 1's ``m (alpha1 phi + alpha2 + alpha3 V + alpha4 V^2)`` for small grades.
    """
    v = np.asarray(v_mps, dtype=float)
    g = np.asarray(grade, dtype=float)
    m = vehicle.powertrain.mass_kg
    inv = 1.0 / np.sqrt(1.0 + g * g)
    return (m * vehicle.alpha1 * g * inv, m * vehicle.alpha2 * inv, m * vehicle.alpha3 * v,
            m * vehicle.alpha4 * v * v)


def converter_torques_nm(omega_pump_rad_s: ArrayLike, omega_turbine_rad_s: ArrayLike,
                         converter: TorqueConverter | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pump and turbine torques [Nm] of the open torque converter.

    Parameters
    ----------
    omega_pump_rad_s : pump (engine) speed [rad/s], > 0
    omega_turbine_rad_s : turbine (transmission input) speed [rad/s], >= 0
    converter : converter parameters; default the paper vehicle's

    Returns
    -------
    (pump torque, turbine torque) [Nm]; positive when the engine drives the turbine.

    Notes
    -----
    See :class:`TorqueConverter` for the K-factor, torque-ratio and fluid-coupling laws.
    """
    if converter is None:
        converter = FORD_ESCAPE_2015.powertrain.converter
    wp = np.asarray(omega_pump_rad_s, dtype=float)
    wt = np.asarray(omega_turbine_rad_s, dtype=float)
    k2 = converter.k_factor ** 2
    src = converter.coupling_speed_ratio
    trs = converter.stall_torque_ratio
    drive = wt <= wp
    with np.errstate(divide="ignore", invalid="ignore"):
        sr = np.where(drive, wt / wp, wp / wt)
    cap = np.where(sr <= src, 1.0, (1.0 - sr) / (1.0 - src))
    w_ref = np.where(drive, wp, wt)
    tp = np.where(drive, 1.0, -1.0) * w_ref * w_ref / k2 * cap
    tr = np.where(drive & (sr < src), trs + (1.0 - trs) * sr / src, 1.0)
    return tp, tr * tp


def shift_line_speed_mps(pedal: ArrayLike, light_mps: float, heavy_mps: float, pedal_light: float,
                         pedal_heavy: float) -> np.ndarray:
    """Speed [m/s] of a shift line at ``pedal`` [-]: linear between its light and heavy values."""
    f = np.clip((np.asarray(pedal, dtype=float) - pedal_light) / (pedal_heavy - pedal_light), 0.0, 1.0)
    return light_mps + (heavy_mps - light_mps) * f


def _converter_scalar(we: float, wt: float, inv_k2: float, trs: float,
                      src: float) -> tuple[float, float, float]:
    """Pump torque [Nm], its derivative with respect to pump speed [Nm s/rad] and torque ratio [-]."""
    if wt <= we:
        sr = wt / we
        if sr <= src:
            return we * we * inv_k2, 2.0 * we * inv_k2, trs + (1.0 - trs) * sr / src
        q = inv_k2 / (1.0 - src)
        return (we * we - we * wt) * q, (2.0 * we - wt) * q, 1.0
    sr = we / wt
    if sr <= src:
        return -wt * wt * inv_k2, 0.0, 1.0
    q = inv_k2 / (1.0 - src)
    return -(wt * wt - wt * we) * q, wt * q, 1.0


def _interp_scalar(x: float, xs: list[float], ys: list[float], slopes: list[float]) -> float:
    """``np.interp`` for one float (clamped at the ends) without numpy's per-call overhead."""
    j = bisect_right(xs, x)
    if j <= 0:
        return ys[0]
    if j >= len(xs):
        return ys[-1]
    return ys[j - 1] + slopes[j - 1] * (x - xs[j - 1])


# ---------------------------------------------------------------------------------------------------
# Plant
# ---------------------------------------------------------------------------------------------------

class _Ledger:
    """Cumulative energy flows [J] and integrated elevation change [m] (``dh``)."""

    __slots__ = ("eng", "eng_abs", "roll", "lin", "aero", "mesh", "conv", "shift", "brake", "dh")

    def __init__(self) -> None:
        for name in self.__slots__:
            setattr(self, name, 0.0)


class Plant:
    """Nonlinear time-domain vehicle on a road, advanced one controller update at a time.

    Parameters
    ----------
    road : the road; ``road.grade_at(position)`` gives the grade (the last grade past the end)
    params : plant parameters
    v0_mps : initial speed [m/s], > :data:`STALL_SPEED_MPS`
    position_m : initial position [m]

    Notes
    -----
    The plant starts in steady state at ``v0_mps`` on the grade at ``position_m``: the request that holds
    the speed, the gear the schedule keeps for it (the highest gear that can deliver it above its downshift
    line), the converter locked if above the gear's lock-up speed, the engine torque at its equilibrium.
    """

    def __init__(self, road: Road, params: PlantParams = PlantParams(), v0_mps: float = 25.0,
                 position_m: float = 0.0) -> None:
        if not isinstance(road, Road):
            raise ValueError("road must be a Road")
        if not isinstance(params, PlantParams):
            raise ValueError("params must be a PlantParams")
        _finite("v0_mps", v0_mps)
        if v0_mps <= STALL_SPEED_MPS:
            raise ValueError(f"v0_mps must exceed the stall speed {STALL_SPEED_MPS} m/s, got {v0_mps}")
        _finite("position_m", position_m)
        if position_m < 0:
            raise ValueError(f"position_m must be >= 0, got {position_m}")
        self._road = road
        self._params = params
        veh = params.vehicle
        pt = veh.powertrain
        tc = params.converter

        # Constants, as plain floats and lists for the scalar inner loop.
        self._ratios = [float(x) for x in pt.gear_ratios]
        self._n_gears = pt.n_gears
        self._c = pt.final_drive / pt.wheel_radius_m
        self._eta = pt.driveline_efficiency
        self._J = pt.engine_inertia_kgm2
        self._m_r = pt.mass_kg
        self._m_v = params.vehicle_side_mass_kg
        self._w_idle = pt.idle_speed_rad_s
        self._w_max = pt.max_speed_rad_s
        self._fl_w = [float(x) * 2.0 * math.pi / 60.0 for x in pt.full_load_rpm]
        self._fl_t = [float(x) for x in pt.full_load_nm]
        self._fl_s = [(self._fl_t[j + 1] - self._fl_t[j]) / (self._fl_w[j + 1] - self._fl_w[j])
                      for j in range(len(self._fl_w) - 1)]
        self._lock_v = [float(x) for x in tc.lockup_speed_mps]
        g = road.grade
        inv = 1.0 / np.sqrt(1.0 + g * g)
        self._sin = (g * inv).tolist()
        self._cos = inv.tolist()
        self._inv_ds = 1.0 / road.ds_m
        self._nseg = road.n_segments

        # State.
        self._t = 0.0
        self._pos = float(position_m)
        self._v = float(v0_mps)
        self._elev = float(road.elevation_at(position_m))
        self._fuel = 0.0
        self._n_shifts = 0
        self._phase = 0          # 0: no shift; 1, 2: first and second phase of a shift
        self._t_phase = 0.0
        self._g_to = 0
        self._t_in_gear = _INF   # a plant in steady state has been in gear for long
        self._acc = 0.0
        self._brake = 0.0
        self._e = _Ledger()

        k = self._seg_index(self._pos)
        sth, cth = self._sin[k], self._cos[k]
        v = self._v
        f_res = self._m_r * (veh.alpha1 * sth + veh.alpha2 * cth + veh.alpha3 * v + veh.alpha4 * v * v)
        t6 = f_res / (self._c * pt.gear_ratios[-1] * self._eta)
        self._gear = self._initial_gear(v, t6)
        ig = self._ratios[self._gear - 1]
        self._locked = v >= self._lock_v[self._gear - 1]
        w_in = self._c * ig * v
        t_req = self._t_req(t6, ig)
        if self._locked:
            we = w_in
            te = min(max(t_req, self._t_mot(we)), self._t_full(we))
        else:
            we, te = self._open_equilibrium(w_in, t_req)
        self._we = we
        self._te = te
        self._te_eff = te
        # Deceleration fuel cut-off: time with a closed pedal [s] and the injection state. A plant that
        # starts in steady state on a closed pedal has held it for long, like its time in gear.
        self._w_reengage = params.dfco_reengage_speed_rad_s
        self._t_closed = _INF if t6 <= 0.0 else 0.0
        self._cut = t6 <= 0.0 and we > self._w_reengage
        self._v0 = v
        self._we0 = we
        self._elev0 = self._elev

    # -- small helpers ------------------------------------------------------------------------
    def _seg_index(self, pos: float) -> int:
        k = int(pos * self._inv_ds + 1e-9)
        return k if k < self._nseg else self._nseg - 1

    def _t_full(self, w: float) -> float:
        return _interp_scalar(w, self._fl_w, self._fl_t, self._fl_s)

    def _t_mot(self, w: float) -> float:
        pt = self._params.vehicle.powertrain
        w = max(w, 0.0)
        return -(pt.motoring_nm_at_idle + pt.motoring_nm_per_rad_s * w + pt.motoring_nm_per_rad_s2 * w * w)

    def _t_req(self, t6: float, i_k: float) -> float:
        """Engine torque request [Nm] for the 6th-gear-equivalent request ``t6`` at input ratio ``i_k``."""
        i6 = self._ratios[-1]
        return t6 * i6 / i_k if t6 >= 0 else t6 * self._eta * self._eta * i6 / i_k

    def _line(self, pedal: float, light: float, heavy: float) -> float:
        sh = self._params.shift
        f = (pedal - sh.pedal_light) / (sh.pedal_heavy - sh.pedal_light)
        f = 0.0 if f < 0.0 else (1.0 if f > 1.0 else f)
        return light + (heavy - light) * f

    def _initial_gear(self, v: float, t6: float) -> int:
        sh = self._params.shift
        w_lim = sh.max_engine_speed_fraction * self._w_max
        for g in range(self._n_gears, 0, -1):
            w = self._c * self._ratios[g - 1] * v
            if w > w_lim:
                break  # lower gears only spin faster
            pedal = self._t_req(t6, self._ratios[g - 1]) / self._t_full(max(w, self._w_idle))
            if pedal > sh.kickdown_pedal:
                continue
            if g > 1 and v < self._line(pedal, sh.downshift_light_mps[g - 2], sh.downshift_heavy_mps[g - 2]):
                continue
            return g
        # Nothing qualifies (a request beyond every gear): the lowest gear within the rev limit.
        for g in range(1, self._n_gears + 1):
            if self._c * self._ratios[g - 1] * v <= w_lim:
                return g
        return self._n_gears

    def _open_equilibrium(self, w_in: float, t_req: float) -> tuple[float, float]:
        """Engine speed and torque holding the turbine torque at ``t_req`` with the converter open."""
        tc = self._params.converter
        inv_k2, trs, src = 1.0 / tc.k_factor ** 2, tc.stall_torque_ratio, tc.coupling_speed_ratio
        lo = max(w_in, self._w_idle)
        tp, _, tr = _converter_scalar(lo, w_in, inv_k2, trs, src)
        if t_req <= tr * tp:
            return lo, min(max(tp, self._t_mot(lo)), self._t_full(lo))
        hi = self._w_max
        for _ in range(80):  # bisection: the turbine torque rises with pump speed at fixed turbine speed
            mid = 0.5 * (lo + hi)
            tp, _, tr = _converter_scalar(mid, w_in, inv_k2, trs, src)
            if tr * tp < t_req:
                lo = mid
            else:
                hi = mid
        we = 0.5 * (lo + hi)
        tp, _, _ = _converter_scalar(we, w_in, inv_k2, trs, src)
        return we, min(tp, self._t_full(we))

    # -- public API ----------------------------------------------------------------------------
    @property
    def road(self) -> Road:
        """The road driven."""
        return self._road

    @property
    def params(self) -> PlantParams:
        """The plant parameters."""
        return self._params

    @property
    def state(self) -> PlantState:
        """Snapshot of the current state."""
        return PlantState(time_s=self._t, position_m=self._pos, v_mps=self._v, gear=self._gear,
                          omega_e_rad_s=self._we, engine_torque_nm=self._te_eff, converter_locked=self._locked,
                          fuel_kg=self._fuel, elevation_m=self._elev, n_shifts=self._n_shifts,
                          shifting=self._phase != 0, target_gear=self._g_to if self._phase else self._gear,
                          fuel_cut=self._cut)

    def energy_audit(self) -> EnergyAudit:
        """Cumulative energy balance since construction; see :class:`EnergyAudit`."""
        e = self._e
        ke = 0.5 * self._m_v * (self._v ** 2 - self._v0 ** 2)
        ke_rot = 0.5 * self._J * (self._we ** 2 - self._we0 ** 2)
        pe = self._m_r * self._params.vehicle.alpha1 * e.dh
        terms = (ke, ke_rot, pe, e.roll, e.lin, e.aero, e.mesh, e.conv, e.shift, e.brake)
        residual = e.eng - math.fsum(terms)
        scale = e.eng_abs
        return EnergyAudit(
            fuel_energy_j=self._fuel * GASOLINE_LHV_J_PER_KG, engine_work_j=e.eng, engine_work_abs_j=scale,
            kinetic_change_j=ke, rotational_kinetic_change_j=ke_rot, potential_change_j=pe, rolling_j=e.roll,
            linear_j=e.lin, aero_j=e.aero, driveline_loss_j=e.mesh, converter_loss_j=e.conv,
            shift_loss_j=e.shift, brake_j=e.brake, residual_j=residual,
            relative_residual=abs(residual) / scale if scale > 0 else 0.0)

    def _shift_kinematics(self, h: float) -> tuple[float, float, float, float]:
        """Input ratio at step start and end, output ratios for positive and negative input torque."""
        sh = self._params.shift
        i_from = self._ratios[self._gear - 1]
        i_to = self._ratios[self._g_to - 1]
        up = self._g_to > self._gear
        hi = i_from if i_from > i_to else i_to
        lo = i_to if i_from > i_to else i_from
        torque_phase = (self._phase == 1) == up
        t = self._t_phase
        if torque_phase:
            ik = i_from if up else i_to
            lam = min(t / sh.torque_phase_s, 1.0)
            return ik, ik, (1.0 - lam) * i_from + lam * i_to, hi
        f0 = min(t / sh.inertia_phase_s, 1.0)
        f1 = min((t + h) / sh.inertia_phase_s, 1.0)
        return i_from + (i_to - i_from) * f0, i_from + (i_to - i_from) * f1, lo, hi

    def _start_shift(self, g_to: int) -> None:
        self._phase = 1
        self._t_phase = 0.0
        self._g_to = g_to
        self._n_shifts += 1

    def _tcu(self, t6: float) -> None:
        """Transmission control after a step: shift progress, schedule, lock-up."""
        sh = self._params.shift
        if self._phase:
            dur = sh.torque_phase_s if (self._phase == 1) == (self._g_to > self._gear) else sh.inertia_phase_s
            if self._t_phase >= dur - 1e-9:
                if self._phase == 1:
                    self._phase = 2
                    self._t_phase = 0.0
                else:
                    self._phase = 0
                    self._gear = self._g_to
                    self._t_in_gear = 0.0
            return
        g, v, c = self._gear, self._v, self._c
        ratios = self._ratios
        w_lim = sh.max_engine_speed_fraction * self._w_max
        w_g = c * ratios[g - 1] * v
        if g < self._n_gears and w_g > w_lim:
            self._start_shift(g + 1)  # rev protection ignores the minimum time in gear
            return
        if self._t_in_gear >= sh.min_time_in_gear_s:
            pedal = self._t_req(t6, ratios[g - 1]) / self._t_full(w_g)
            if g > 1 and pedal > sh.kickdown_pedal:
                target = 0
                for g2 in range(g - 1, 0, -1):
                    w2 = c * ratios[g2 - 1] * v
                    if w2 > w_lim:
                        break
                    target = g2
                    if self._t_req(t6, ratios[g2 - 1]) <= self._t_full(w2):
                        break
                if target:
                    self._start_shift(target)
                    return
            elif g > 1 and v < self._line(pedal, sh.downshift_light_mps[g - 2],
                                          sh.downshift_heavy_mps[g - 2]):
                if c * ratios[g - 2] * v <= w_lim:
                    self._start_shift(g - 1)
                    return
            elif g < self._n_gears and v > self._line(pedal, sh.upshift_light_mps[g - 1],
                                                      sh.upshift_heavy_mps[g - 1]):
                w2 = c * ratios[g] * v
                if (w2 > self._w_idle
                        and self._t_req(t6, ratios[g]) / self._t_full(w2) < sh.upshift_max_pedal):
                    self._start_shift(g + 1)
                    return
        # Lock-up clutch.
        ig = ratios[g - 1]
        w_in = c * ig * v
        if self._locked:
            v_unlock = self._lock_v[g - 1] - self._params.converter.unlock_hysteresis_mps
            if v < v_unlock or w_in < 1.02 * self._w_idle:
                self._locked = False
        elif v >= self._lock_v[g - 1] and w_in >= 1.02 * self._w_idle:
            # Engagement conserves angular momentum; the kinetic energy lost heats the lock-up clutch.
            jr = self._J * c * ig
            m_eff = self._m_v + jr * c * ig
            v_new = (self._m_v * v + jr * self._we) / m_eff
            w_new = c * ig * v_new
            loss = 0.5 * (self._m_v * v * v + self._J * self._we ** 2 - self._m_v * v_new ** 2
                          - self._J * w_new ** 2)
            self._e.conv += loss
            self._v = v_new
            self._we = w_new
            self._locked = True

    def advance(self, torque_request_nm: float, distance_m: float = 30.0) -> SegmentLog:
        """Hold the request ``torque_request_nm`` while the vehicle travels ``distance_m``.

        Parameters
        ----------
        torque_request_nm : 6th-gear-equivalent torque request ``T6`` [Nm] (see the module notes)
        distance_m : distance to travel [m], > 0

        Returns
        -------
        SegmentLog

        Raises
        ------
        PlantStalled
            If the speed drops below :data:`STALL_SPEED_MPS` (the state stays at the stall point and every
            later call raises too).
        ValueError
            On a non-finite request or a non-positive distance.

        Notes
        -----
        Fixed steps of ``dt_s``; the last one is shortened so that the position lands on the target.
        """
        t6 = float(torque_request_nm)
        if not math.isfinite(t6):
            raise ValueError(f"torque_request_nm must be finite, got {torque_request_nm!r}")
        distance_m = float(distance_m)
        if not math.isfinite(distance_m) or distance_m <= 0:
            raise ValueError(f"distance_m must be positive, got {distance_m}")
        if self._v < STALL_SPEED_MPS:
            raise PlantStalled(f"vehicle already stalled at position {self._pos:.1f} m (v = {self._v:.3f} m/s)")
        p = self._params
        veh = p.vehicle
        pt = veh.powertrain
        tc = p.converter
        c, eta, J, m_r, m_v = self._c, self._eta, self._J, self._m_r, self._m_v
        m_rot = m_r - m_v
        inv_eta = 1.0 / eta
        a1, a2, a3, a4 = m_r * veh.alpha1, m_r * veh.alpha2, m_r * veh.alpha3, m_r * veh.alpha4
        mot0, mot1, mot2 = pt.motoring_nm_at_idle, pt.motoring_nm_per_rad_s, pt.motoring_nm_per_rad_s2
        w_idle, w_max = self._w_idle, self._w_max
        fl_w, fl_t, fl_s = self._fl_w, self._fl_t, self._fl_s
        n_fl = len(fl_w)
        sin_l, cos_l, inv_ds, nseg = self._sin, self._cos, self._inv_ds, self._nseg
        inv_k2, trs, src = 1.0 / tc.k_factor ** 2, tc.stall_torque_ratio, tc.coupling_speed_ratio
        kgov = p.idle_governor_gain_nm_s_per_rad
        b_max = p.brake_max_n
        dt = p.dt_s
        tau = pt.torque_time_constant_s
        beta_dt = -math.expm1(-dt / tau)
        i6 = self._ratios[-1]
        f_des = t6 * c * i6 * eta
        # Engine torque request = kreq / i_k (see _t_req).
        kreq = t6 * i6 if t6 >= 0 else t6 * eta * eta * i6
        # Deceleration fuel cut-off: a closed pedal (request <= 0, the engine request has the same sign) cuts
        # the injection once the entry delay has run, while the engine spins above the re-engagement speed.
        closed = t6 <= 0.0
        w_re = self._w_reengage
        delay = p.dfco_entry_delay_s - 1e-9  # the timer is a sum of steps; do not miss the step it lands on
        t_closed = self._t_closed if closed else 0.0
        cut = self._cut
        t_cut = 0.0
        e = self._e
        e_eng = e_abs = e_roll = e_lin = e_aero = e_mesh = e_conv = e_shift = e_brake = e_dh = 0.0

        t_start = self._t
        pos = self._pos
        target = pos + distance_m
        n_shifts0 = self._n_shifts
        s_te = s_we = s_brake = s_fw = 0.0
        ws: list[float] = []
        ts: list[float] = []
        hs: list[float] = []
        n_steps = 0
        while True:
            rem = target - self._pos
            if rem <= 1e-9:
                break
            v = self._v
            acc_prev = self._acc
            h = dt
            beta = beta_dt
            last = False
            if v * dt + 0.5 * acc_prev * dt * dt >= rem:
                disc = v * v + 2.0 * acc_prev * rem
                h = 2.0 * rem / (v + math.sqrt(disc if disc > 0.0 else 0.0))
                if h > dt:
                    h = dt
                beta = -math.expm1(-h / tau)
                last = True
            pos = self._pos
            k = int(pos * inv_ds + 1e-9)
            if k >= nseg:
                k = nseg - 1
            sth = sin_l[k]
            cth = cos_l[k]
            g = self._gear
            if self._phase:
                ik, ik_end, iop, ion = self._shift_kinematics(h)
            else:
                ik = ik_end = iop = ion = self._ratios[g - 1]
            we = self._we
            te = self._te
            locked = self._locked
            cut = closed and t_closed >= delay and we > w_re

            # Engine torque command (lagged below) and brakes.
            t_req = kreq / ik
            j = bisect_right(fl_w, we)
            if j <= 0:
                t_full = fl_t[0]
            elif j >= n_fl:
                t_full = fl_t[-1]
            else:
                t_full = fl_t[j - 1] + fl_s[j - 1] * (we - fl_w[j - 1])
            t_mot = -(mot0 + mot1 * we + mot2 * we * we)
            if t_req > t_full:
                t_cmd = t_full
            elif t_req < t_mot:
                t_cmd = t_mot
            else:
                t_cmd = t_req
            if we >= w_max and t_cmd > t_mot:
                t_cmd = t_mot
            if cut:
                # No fuel, no combustion: the positive part of the lagged torque vanishes at once, the rest stays
                # above motoring. The lag state restarts from here, so a positive request later rises from <= 0.
                if te > 0.0:
                    te = 0.0
                elif te < t_mot:
                    te = t_mot
            if t_req < t_mot:
                brake = (te * c * ik * (eta if te >= 0.0 else inv_eta)) - f_des
                brake = 0.0 if brake < 0.0 else (b_max if brake > b_max else brake)
            else:
                brake = 0.0
            f_g = a1 * sth
            f_r = a2 * cth
            f_l = a3 * v
            f_a = a4 * v * v
            f_ext = f_g + f_r + f_l + f_a + brake

            if locked:
                x = te - J * c * v * (ik_end - ik) / h
                if x * m_v + J * c * ik * f_ext >= 0.0:
                    gw = c * iop * eta
                    io = iop
                    ed = eta
                else:
                    gw = c * ion * inv_eta
                    io = ion
                    ed = inv_eta
                acc = (x * gw - f_ext) / (m_v + J * c * ik * gw)
                t_in = x - J * c * ik * acc
                te_eff = te
                v1 = v + acc * h
                we1 = c * ik_end * v1
                w_in_mid = 0.5 * (we + we1)
            else:
                w_in = c * ik * v
                tp, kp, tr = _converter_scalar(we, w_in, inv_k2, trs, src)
                dw = h * (te - tp) / (J + h * kp)
                te_eff = te
                if not cut and tp + kp * dw + kgov * (w_idle - we - dw) > te:
                    # Idle governor: the delivered torque is max(lagged torque, governor) at the step's end.
                    tg0 = tp + kgov * (w_idle - we)
                    dw = h * (tg0 - tp) / (J + h * (kp + kgov))
                    te_eff = tg0 - kgov * dw
                    if te_eff > t_full:
                        te_eff = t_full
                        dw = h * (t_full - tp) / (J + h * kp)
                tp_eff = te_eff - J * dw / h
                t_in = tr * tp_eff
                if t_in >= 0.0:
                    io = iop
                    ed = eta
                else:
                    io = ion
                    ed = inv_eta
                gw = c * io * ed
                acc = (t_in * gw - f_ext) / m_v
                v1 = v + acc * h
                we1 = we + dw
                w_in_mid = 0.5 * (w_in + c * ik_end * v1)
                e_conv += (tp_eff * 0.5 * (we + we1) - t_in * w_in_mid) * h

            vm = 0.5 * (v + v1)
            wm = 0.5 * (we + we1)
            ds = vm * h
            f_w = t_in * gw
            pw = te_eff * wm * h
            e_eng += pw
            e_abs += pw if pw >= 0.0 else -pw
            e_roll += f_r * ds
            e_lin += f_l * ds
            e_aero += f_a * ds
            e_brake += brake * ds
            e_dh += sth * ds
            w_out = c * io * vm
            e_shift += t_in * (w_in_mid - w_out) * h
            e_mesh += t_in * w_out * (1.0 - ed) * h
            s_te += te_eff * h
            s_we += wm * h
            s_brake += brake * h
            s_fw += (f_w - brake + m_rot * acc) * h
            if cut:
                t_cut += h  # a cut step burns exactly nothing: it stays out of the fuel-map call
            else:
                # With the injection on, the engine burns at least the map's T = 0+ rate: the map's zero at
                # T <= 0 stands for the cut, which this step does not have (entry delay, low engine speed).
                ws.append(wm)
                ts.append(te_eff if te_eff > 0.0 else _T_FUELLED_MIN_NM)
                hs.append(h)
            if closed:
                t_closed += h
            n_steps += 1

            self._v = v1
            self._we = we1
            te_next = te + (t_cmd - te) * beta
            # A converged lag lands on its command (within 1e-3 Nm) instead of creeping toward it for ever.
            self._te = t_cmd if abs(te_next - t_cmd) < 1e-3 else te_next
            self._te_eff = te_eff
            self._acc = acc
            self._brake = brake
            self._t += h
            self._pos = target if (last or pos + ds >= target) else pos + ds
            if self._phase:
                self._t_phase += h
            else:
                self._t_in_gear += h
            if v1 < STALL_SPEED_MPS:
                self._t_closed = t_closed
                self._cut = cut
                self._elev += e_dh
                self._flush(e, e_eng, e_abs, e_roll, e_lin, e_aero, e_mesh, e_conv, e_shift, e_brake, e_dh)
                self._fuel += self._fuel_kg(ws, ts, hs)
                raise PlantStalled(f"vehicle stalled at position {self._pos:.1f} m, t = {self._t:.2f} s "
                                   f"(v = {v1:.3f} m/s, gear {self._gear}, request {t6:.1f} Nm)")
            self._tcu(t6)
            if self._pos >= target:
                break

        self._t_closed = t_closed
        self._cut = cut
        self._elev += e_dh
        self._flush(e, e_eng, e_abs, e_roll, e_lin, e_aero, e_mesh, e_conv, e_shift, e_brake, e_dh)
        fuel = self._fuel_kg(ws, ts, hs)
        self._fuel += fuel
        dur = self._t - t_start
        inv_t = 1.0 / dur if dur > 0 else 0.0
        return SegmentLog(
            t_start_s=t_start, t_end_s=self._t, position_end_m=self._pos, v_end_mps=self._v,
            v_mean_mps=distance_m * inv_t, torque_request_nm=t6,
            torque_delivered_nm=s_fw * inv_t / (c * i6 * eta), engine_torque_mean_nm=s_te * inv_t,
            omega_e_mean_rad_s=s_we * inv_t, gear_end=self._gear, n_shifts=self._n_shifts - n_shifts0,
            fuel_kg=fuel, brake_force_mean_n=s_brake * inv_t, converter_locked_end=self._locked,
            n_steps=n_steps, fuel_cut_time_s=t_cut)

    @staticmethod
    def _flush(e: _Ledger, eng: float, eng_abs: float, roll: float, lin: float, aero: float, mesh: float,
               conv: float, shift: float, brake: float, dh: float) -> None:
        e.eng += eng
        e.eng_abs += eng_abs
        e.roll += roll
        e.lin += lin
        e.aero += aero
        e.mesh += mesh
        e.conv += conv
        e.shift += shift
        e.brake += brake
        e.dh += dh

    def _fuel_kg(self, ws: list[float], ts: list[float], hs: list[float]) -> float:
        """Fuel [kg] of the steps logged, one vectorized call of the package's fuel map."""
        if not ws:
            return 0.0
        rate = engine_fuel_rate_kg_h(np.asarray(ws), np.asarray(ts), self._params.vehicle)
        return float(np.dot(rate, np.asarray(hs))) / S_PER_H
