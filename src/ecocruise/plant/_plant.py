"""High-fidelity nonlinear time-domain vehicle plant: the closed-loop test bench of paper section 6.

The paper tests its controllers on a nonlinear Simulink model (longitudinal dynamics, driveline with a
six-speed automatic, clutches and torque converter, engine torque and crankshaft dynamics) that is not
public. This module is our counterpart; it also drives a truck with an automated manual transmission (a dry
clutch and traction-interrupting shifts, see *Driveline model*). It integrates the vehicle in time with a
fixed small step (:attr:`PlantParams.dt_s`, 10 ms) between controller updates, which happen once per
position step.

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

With the request comes a driveline mode (:class:`~ecocruise.model.DriveMode`, ``Plant.advance(T6, ds,
mode)``): ``DRIVE``, the above; ``CUT``, a closed pedal in gear (the engine motoring with the injection
cut, the friction brakes only for the part of the desired wheel force below the engine-braking force, a
request above it not delivered); ``NEUTRAL``, the driveline open (the brakes for a negative request). See
*Coasting* under the driveline model.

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
:class:`~ecocruise.model.VehicleParams` times the same ``m`` (gravity ``m*alpha1*sin(theta)``, rolling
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
  :func:`~ecocruise.model.engine_fuel_rate_kg_h`, the package's one fuel map.
* Coasting, the deceleration fuel cut-off (DFCO) and neutral, after the vehicle's coast model
  (``VehicleParams.coast_model``, :mod:`ecocruise.model`). With the honest model (the default) no coast
  is free:

  - *Closed pedal, in gear.* The pedal is closed when the engine torque request is at or below the motoring
    torque ``T_mot(w) = -(c0 + c1 w + c2 w^2)`` (mode ``DRIVE``, the request clipped there, the brakes
    adding the rest of the wheel force) or always (mode ``CUT``). The engine controller then cuts the
    injection once the pedal has been closed for :attr:`PlantParams.dfco_entry_delay_s` while the engine
    spins above :attr:`PlantParams.dfco_reengage_speed_rad_s`. While cut, a step burns exactly nothing and
    the engine delivers its motoring torque at its current speed, which brakes the car through the
    driveline: the combustion part of the torque vanishes at once (the lag models the build-up of
    combustion, and there is none), and a later positive request rises through the lag from the motoring
    torque. With the injection on and the pedal closed (the entry delay, or the engine at or below the
    re-engagement speed, where the idle governor may need fuel) the engine fires at its least load, 0 Nm
    at the crank, on the map's ``T = 0+`` rate, and the brakes add what the request asks below that.
  - *Fuelled overrun.* A ``DRIVE`` request between the motoring torque and zero is fuelled and delivered:
    :func:`~ecocruise.model.engine_fuel_rate_kg_h` prices it on the straight bridge from zero fuel at
    the motoring torque to the map's ``T = 0+`` rate. A 0 Nm request therefore coasts in gear on the
    ``T = 0+`` rate, not for nothing.
  - *Neutral* (mode ``NEUTRAL``, where :func:`~ecocruise.model.neutral_available`): the driveline opens,
    the wheels see no engine torque, only the road load and the brakes (``max(0, -F)`` for a desired wheel
    force ``F``). The decoupled engine falls at its motoring torque with the fuel cut until it reaches idle,
    then holds the idle speed at 0 Nm on ``Powertrain.idle_fuel_kg_h``. The transmission holds its gear (a
    shift under way completes at once) and the converter opens; the turbine stays lumped into the vehicle
    side. Any other mode first re-engages, for ``Powertrain.neutral_reengage_s``: the wheels still see no
    engine torque (the brakes act as in neutral), the engine is raised on fuel from its speed to the gear's
    synchronous speed ``c i_g V`` (at least idle), its torque ``J dw/dt`` priced by the fuel map, then the
    clutch closes with the speeds matched (no slip loss), the converter locked if the lock-up rule says so;
    the torque lag then starts from 0 Nm and the DFCO timer afresh. Only then does the requested mode apply.

  With the ideal coast model (:data:`~ecocruise.model.IDEAL_COAST`, the paper model's labelled
  convention) the plant is the earlier free-coast one, bit for bit: the pedal is closed at a request at or
  below zero, the cut engine's torque has its positive part removed at once and falls through the lag
  toward the request, never below motoring (a 0 Nm coast is a free roll with no engine drag), a fuelled
  engine at ``T <= 0`` burns the map's ``T = 0+`` rate, ``CUT`` commands 0 Nm with the brakes below it, and
  ``NEUTRAL`` does not exist. That plant replays the DP optimum of the ideal model on the model's fuel
  within 0.2 % once the torque lag is removed (``torque_time_constant_s`` -> 1e-6 s) or compensated.
* Torque converter: K-factor capacity ``T_pump = (omega_e / K)^2`` below the coupling point, a torque ratio
  falling linearly from the stall ratio to 1 at the coupling point, a fluid coupling above it whose capacity
  vanishes at speed ratio 1, and the mirror image on overrun. It locks up above a vehicle speed per gear
  (momentum-conserving engagement; the slip energy is booked as converter loss) and opens below it minus a
  hysteresis.
* Transmission: the gears of ``Powertrain.gear_ratios`` (the car's six), clutch-to-clutch shifts with a
  torque phase (the torque hands over from the off-going to the on-coming clutch, the "torque hole" of an
  upshift) and an inertia phase (the input shaft speed ramps to the new gear's synchronous speed while a
  clutch slips). Upshifts run torque phase then
  inertia phase, downshifts the reverse. Positive input torque flows through the higher of the two gears
  during the shift, negative through the lower one, which keeps every clutch's slip loss non-negative.
* Shift schedule: upshift and downshift lines over vehicle speed and pedal (engine torque request over
  full-load torque) with hysteresis, a minimum time in gear, kickdown when the request exceeds the gear's
  capability (to the highest lower gear that can deliver it, skipping gears if need be), an upshift guard
  (the next gear must deliver the request with margin) and rev protection.
* Automated manual transmission (AMT; a truck's 12-speed, ``Powertrain.converter = None`` and
  ``ShiftSchedule.traction_interruption_s > 0``). *Dry clutch:* in gear the clutch is closed whenever the
  gear's engine speed ``c i_g V`` is at or above idle (no lock-up speed, no hysteresis); below it (a stall-like
  case on a highway) it opens, the wheels get no engine torque and the engine idles on the governor, and it
  closes again, momentum-conserving (the small slip booked as converter loss), once the gear's speed is back
  at idle. No launch from standstill is modelled. *Shifts interrupt traction:* for
  ``traction_interruption_s`` (VECTO's ``TracInt``) the clutch is open: the wheels see the road load and the
  brakes only (``max(0, -F)``, as in neutral), and the engine is driven linearly toward the new gear's
  synchronous speed (at least idle), its torque ``J dw/dt`` priced by the fuel map and at least at
  ``Powertrain.idle_fuel_kg_h``; with a closed pedal, above the re-engagement speed, while the engine only
  has to slow down, the injection is cut instead. The clutch then closes with the speeds matched (no slip
  loss, nothing in ``shift_loss_j``) and the torque lag restarts from the engine's synchronising torque
  (within its motoring and full-load limits), so after an upshift the torque rises from about the motoring
  torque. A re-engagement after a neutral coast first selects the schedule's gear for the speed reached
  (an automatic re-engages the gear it held). Shift lines at engine speeds for many gears:
  :func:`~ecocruise.model.engine_speed_shift_schedule`. With ``traction_interruption_s = 0`` and a
  converter (the car) none of this applies and the plant is bit for bit the automatic's.

Integration
-----------
Semi-implicit Euler with the step held fixed (a step is shortened so that a re-engagement or a traction
interruption ends on its time); the speed update is explicit, the engine speed with the
converter open is linearly implicit in the converter and governor torques (they are stiff at 10 ms).
Positions advance with the mean speed of the step, and every power in the energy audit is the force or
torque used by the step times the mean speed of the step, so the audit closes to round-off (a locked inertia
phase included: the engine's inertia is charged the speed change its moving ratio gives over the step); its
residual therefore checks the bookkeeping of all terms.

The parameters and results are in :mod:`ecocruise.plant` and the vectorized physics in
:mod:`ecocruise.plant`; this module holds the time integration (:class:`Plant`) and re-exports
every public name of both.
"""

from __future__ import annotations

import math
from bisect import bisect_right

import numpy as np

from ..model import (
    S_PER_H,
    DriveMode,
    Road,
    ShiftSchedule,
    TabulatedFuelMap,
    TorqueConverter,
    engine_fuel_rate_kg_h,
    neutral_available,
)
from ..model._driveline import _finite
from ._plant_physics import _converter_scalar as _converter_scalar
from ._plant_physics import _interp_scalar as _interp_scalar
from ._plant_physics import converter_torques_nm, road_load_forces_n, shift_line_speed_mps
from ._plant_types import (
    GASOLINE_LHV_J_PER_KG,
    STALL_SPEED_MPS,
    EnergyAudit,
    PlantParams,
    PlantStalled,
    PlantState,
    SegmentLog,
)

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

#: Torque [Nm] at which a fuelled engine that delivers ``T <= 0`` is charged: the smallest positive float, so
#: that it burns the map's limit from above, ``mdot(omega, 0+)``, the least fuel that keeps it running.
_T_FUELLED_MIN_NM = math.ulp(0.0)

_INF = math.inf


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

    def __init__(self, road: Road, params: PlantParams, v0_mps: float = 25.0,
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
        # No converter: a dry clutch, closed whenever the gear's engine speed is at or above idle (no lock-up
        # speed, no hysteresis); a converter locks above its speed per gear and 2 % above idle.
        self._dry = tc is None
        self._lock_v = [0.0] * self._n_gears if tc is None else [float(x) for x in tc.lockup_speed_mps]
        self._unlock_hyst = 0.0 if tc is None else tc.unlock_hysteresis_mps
        self._lock_w = self._w_idle if tc is None else 1.02 * self._w_idle
        fm = veh.fuel_map
        # The fuel's lower heating value for the audit: the map's own where it states one.
        self._lhv = (fm.lower_heating_value_mj_per_kg * 1e6 if isinstance(fm, TabulatedFuelMap)
                     else GASOLINE_LHV_J_PER_KG)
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
        w_in = self._c * ig * v
        self._locked = w_in >= self._w_idle if self._dry else v >= self._lock_v[self._gear - 1]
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
        # The pedal is closed when the engine request is at or below the motoring torque (honest coast model),
        # or at or below zero (ideal model: the cut engine coasts at 0 Nm).
        closed0 = t_req <= self._t_mot(we) if veh.coast_model.engine_braking else t6 <= 0.0
        self._t_closed = _INF if closed0 else 0.0
        self._cut = closed0 and we > self._w_reengage
        # Driveline open (a neutral coast, or the re-engagement that ends it) and the re-engagement's clock.
        self._open = False
        self._reeng = False
        self._t_reeng = 0.0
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
        """Engine speed and torque holding the turbine torque at ``t_req`` with the converter open.

        With a dry clutch (open only below idle) the engine idles at 0 Nm and the wheels get nothing.
        """
        tc = self._params.converter
        if tc is None:
            return self._w_idle, 0.0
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
                          fuel_cut=self._cut, neutral=self._open, reengaging=self._reeng)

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
            fuel_energy_j=self._fuel * self._lhv, engine_work_j=e.eng, engine_work_abs_j=scale,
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
            if sh.traction_interruption_s > 0.0:
                return  # an AMT shift: the step that ends the traction interruption closes the clutch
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
            v_unlock = self._lock_v[g - 1] - self._unlock_hyst
            if v < v_unlock or w_in < self._lock_w:
                self._locked = False
        elif v >= self._lock_v[g - 1] and w_in >= self._lock_w:
            # Engagement conserves angular momentum; the kinetic energy lost heats the lock-up (or dry) clutch.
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

    def advance(self, torque_request_nm: float, distance_m: float = 30.0,
                mode: DriveMode | int = DriveMode.DRIVE) -> SegmentLog:
        """Hold the request ``torque_request_nm`` in driveline mode ``mode`` while the vehicle travels ``distance_m``.

        Parameters
        ----------
        torque_request_nm : 6th-gear-equivalent torque request ``T6`` [Nm] (see the module notes)
        distance_m : distance to travel [m], > 0
        mode : :class:`~ecocruise.model.DriveMode` (or its int): ``DRIVE`` (the engine as the request needs),
            ``CUT`` (closed pedal in gear: engine braking, the brakes for any part of the request below it) or
            ``NEUTRAL`` (driveline open, the brakes for a negative request); see the module notes. Leaving
            ``NEUTRAL`` first re-engages the gear (``Powertrain.neutral_reengage_s``).

        Returns
        -------
        SegmentLog

        Raises
        ------
        PlantStalled
            If the speed drops below :data:`STALL_SPEED_MPS` (the state stays at the stall point and every
            later call raises too).
        ValueError
            On a non-finite request, a non-positive distance, an unknown mode, or ``NEUTRAL`` for a vehicle
            that may not coast in neutral (:func:`~ecocruise.model.neutral_available`).

        Notes
        -----
        Fixed steps of ``dt_s``; the last one is shortened so that the position lands on the target, and the
        step that ends a re-engagement or an AMT's traction interruption so that it ends on its time.
        """
        t6 = float(torque_request_nm)
        if not math.isfinite(t6):
            raise ValueError(f"torque_request_nm must be finite, got {torque_request_nm!r}")
        distance_m = float(distance_m)
        if not math.isfinite(distance_m) or distance_m <= 0:
            raise ValueError(f"distance_m must be positive, got {distance_m}")
        try:
            mode = DriveMode(mode)
        except ValueError:
            raise ValueError(f"mode must be a DriveMode (DRIVE, CUT or NEUTRAL), got {mode!r}") from None
        p = self._params
        veh = p.vehicle
        if mode is DriveMode.NEUTRAL and not neutral_available(veh):
            raise ValueError(
                f"NEUTRAL requested for {veh.name!r}, which may not coast in neutral (coast model "
                f"{veh.coast_model.name!r}, Powertrain.neutral_coasting={veh.powertrain.neutral_coasting}); "
                "check neutral_available(vehicle) before commanding it")
        if self._v < STALL_SPEED_MPS:
            raise PlantStalled(f"vehicle already stalled at position {self._pos:.1f} m (v = {self._v:.3f} m/s)")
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
        dry = tc is None
        if dry:
            inv_k2 = trs = src = 0.0  # unused: an open dry clutch transmits nothing
        else:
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
        # The coast model: engine braking on a cut (honest) or a free coast at 0 Nm (ideal), and whether the
        # fuel map prices T <= 0 itself (the bridge) or a fuelled engine there is charged its T = 0+ rate.
        eb = veh.coast_model.engine_braking
        bridge = veh.coast_model.fuelled_bridge
        cut_mode = mode is DriveMode.CUT
        # Deceleration fuel cut-off: a closed pedal cuts the injection once the entry delay has run, while the
        # engine spins above the re-engagement speed. The pedal is closed in CUT, and in DRIVE when the engine
        # request is at or below the motoring torque (honest; decided per step, the motoring torque moves with
        # the engine speed) or at or below zero (ideal; the engine request has the sign of the request).
        closed = closed_seg = cut_mode or t6 <= 0.0
        w_re = self._w_reengage
        delay = p.dfco_entry_delay_s - 1e-9  # the timer is a sum of steps; do not miss the step it lands on
        t_closed = self._t_closed if (closed or eb) else 0.0
        cut = self._cut
        t_cut = 0.0
        # The driveline: open on a NEUTRAL request (a shift under way completes at once: the gear is only
        # preselected now); any other request first re-engages it.
        if mode is DriveMode.NEUTRAL:
            if not self._open:
                self._open = True
                self._locked = False
                if self._phase:
                    self._phase = 0
                    self._gear = self._g_to
                    self._t_in_gear = 0.0
            self._reeng = False
            self._t_reeng = 0.0
        elif self._open and not self._reeng:
            self._reeng = True
            self._t_reeng = 0.0
            if p.shift.traction_interruption_s > 0.0:
                # An AMT selects the gear for the speed reached while the clutch is still open (the schedule's
                # gear for the request, as at the start); an automatic re-engages the gear it held.
                self._gear = self._initial_gear(self._v, 0.0 if mode is DriveMode.CUT else t6)
        t_reeng_s = pt.neutral_reengage_s
        idle_rate = pt.idle_fuel_kg_h
        # An automated manual transmission's shift interrupts traction for t_ti (0: a powershift).
        t_ti = p.shift.traction_interruption_s
        ws_ti: list[float] = []  # the fuelled steps of a traction interruption: at least the idle rate
        ts_ti: list[float] = []
        hs_ti: list[float] = []
        t_open = 0.0
        t_idle = 0.0
        # The TCU sees a closed pedal in CUT (a request above engine braking is not delivered).
        t6_tcu = 0.0 if cut_mode else t6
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
            we = self._we
            te = self._te
            open_step = self._open
            if open_step:
                # Driveline open: the wheels see no engine torque, only the road load and the brakes (a negative
                # request is braked); the engine spins on its own, its torque all spent on its inertia.
                reeng = self._reeng
                if reeng:
                    r = t_reeng_s - self._t_reeng
                    if r < h:
                        h = r
                        last = False
                brake = -f_des
                brake = 0.0 if brake < 0.0 else (b_max if brake > b_max else brake)
                f_g = a1 * sth
                f_r = a2 * cth
                f_l = a3 * v
                f_a = a4 * v * v
                acc = -(f_g + f_r + f_l + f_a + brake) / m_v
                v1 = v + acc * h
                if reeng:
                    # Re-engagement: the engine is raised (fuelled) to the gear's synchronous speed, reached at
                    # the end, where the clutch closes without slip (an open converter: the engine at least idles).
                    ig = self._ratios[g - 1]
                    w_sync = c * ig * v1
                    w_tgt = w_sync if w_sync > w_idle else w_idle
                    done = h >= r - 1e-9
                    we1 = w_tgt if done else we + (w_tgt - we) * (h / r)
                    te_eff = J * (we1 - we) / h
                    self._t_reeng += h
                else:
                    # Neutral: the decoupled engine falls at its motoring torque with the fuel cut, then idles on
                    # fuel at 0 Nm. The step that reaches idle ends on it (its torque closes the audit).
                    done = False
                    if we > w_idle:
                        te_eff = -(mot0 + mot1 * we + mot2 * we * we)
                        we1 = we + te_eff * h / J
                        if we1 < w_idle:
                            we1 = w_idle
                            te_eff = J * (w_idle - we) / h
                    else:
                        we1 = w_idle
                        te_eff = J * (w_idle - we) / h
                        t_idle += h
                t_in = gw = w_in_mid = 0.0
                io = ed = 1.0
                t_cmd = te = 0.0  # no combustion lag state while open: a request builds from zero afterwards
                cut = closed = False
                t_closed = 0.0
                t_open += h
            elif t_ti > 0.0 and self._phase:
                # AMT shift, traction interrupted: the clutch is open, the wheels see only the road load and the
                # brakes (a negative request is braked), and the engine is driven toward the new gear's
                # synchronous speed (at least idle), reached when the interruption ends and the clutch closes.
                r = t_ti - self._t_phase
                if r < h:
                    h = r
                    last = False
                brake = -f_des
                brake = 0.0 if brake < 0.0 else (b_max if brake > b_max else brake)
                f_g = a1 * sth
                f_r = a2 * cth
                f_l = a3 * v
                f_a = a4 * v * v
                acc = -(f_g + f_r + f_l + f_a + brake) / m_v
                v1 = v + acc * h
                g_to = self._g_to
                w_sync = c * self._ratios[g_to - 1] * v1
                w_tgt = w_sync if w_sync > w_idle else w_idle
                done = h >= r - 1e-9
                we1 = w_tgt if done else we + (w_tgt - we) * (h / r)
                te_eff = J * (we1 - we) / h
                # The pedal as in gear (the new gear's request); a closed pedal cuts the injection as in gear
                # while the engine only has to slow down.
                t_mot = -(mot0 + mot1 * we + mot2 * we * we)
                if eb:
                    closed = cut_mode or kreq / self._ratios[g_to - 1] <= t_mot
                    if not closed:
                        t_closed = 0.0
                else:
                    closed = closed_seg
                cut = closed and t_closed >= delay and we > w_re and te_eff <= 0.0
                t_in = gw = w_in_mid = 0.0
                io = ed = 1.0
                t_cmd = te = te_eff  # the torque lag restarts from the engine's torque when the clutch closes
            else:
                if self._phase:
                    ik, ik_end, iop, ion = self._shift_kinematics(h)
                else:
                    ik = ik_end = iop = ion = self._ratios[g - 1]
                locked = self._locked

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
                if cut_mode:
                    t_cmd = t_mot if eb else 0.0
                elif t_req > t_full:
                    t_cmd = t_full
                elif t_req < t_mot:
                    t_cmd = t_mot
                else:
                    t_cmd = t_req
                if we >= w_max and t_cmd > t_mot:
                    t_cmd = t_mot
                if eb:
                    closed = cut_mode or t_req <= t_mot
                    if not closed:
                        t_closed = 0.0
                else:
                    closed = closed_seg
                cut = closed and t_closed >= delay and we > w_re
                if cut:
                    if eb:
                        # No fuel, no combustion: the engine delivers its motoring torque at once (what the lag
                        # shapes is combustion, and there is none); a positive request later rises from here.
                        te = t_mot
                    # Ideal model: the positive part of the lagged torque vanishes at once, the rest stays above
                    # motoring; with the lag toward a closed pedal's command (>= motoring, <= 0) it coasts at 0 Nm.
                    elif te > 0.0:
                        te = 0.0
                    elif te < t_mot:
                        te = t_mot
                elif closed and eb:
                    # Closed pedal with the injection on (entry delay, engine at or below the re-engagement
                    # speed): the engine fires at its least load, 0 Nm at the crank on the map's T = 0+ rate.
                    t_cmd = 0.0
                if cut_mode or (closed if eb else t_req < t_mot):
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
                    # The engine speed is tied to the wheels, c i v, and the ratio moves from ik to ik_end over
                    # the step: the engine's inertia takes J c (ik_end v1 - ik v) / h of its torque. With v1 =
                    # v + acc h that is x - J c ik_end acc, x = te - J c v (ik_end - ik) / h, so that the work
                    # balance of the step closes exactly in an inertia phase as well.
                    x = te - J * c * v * (ik_end - ik) / h
                    if x * m_v + J * c * ik_end * f_ext >= 0.0:
                        gw = c * iop * eta
                        io = iop
                        ed = eta
                    else:
                        gw = c * ion * inv_eta
                        io = ion
                        ed = inv_eta
                    acc = (x * gw - f_ext) / (m_v + J * c * ik_end * gw)
                    t_in = x - J * c * ik_end * acc
                    te_eff = te
                    v1 = v + acc * h
                    we1 = c * ik_end * v1
                    w_in_mid = 0.5 * (we + we1)
                else:
                    w_in = c * ik * v
                    if dry:
                        # An open dry clutch (the gear below idle) transmits nothing: the engine idles, its
                        # torque lag held at zero (no launch is modelled), the idle governor fuelling it.
                        tp = kp = 0.0
                        tr = 1.0
                        t_cmd = te = te_eff = 0.0
                    else:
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
                    t_in = 0.0 if dry else tr * tp_eff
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
            elif t_ti > 0.0 and self._phase and not open_step:
                ws_ti.append(wm)
                ts_ti.append(te_eff if (bridge or te_eff > 0.0) else _T_FUELLED_MIN_NM)
                hs_ti.append(h)
            elif open_step and not self._reeng:
                pass  # neutral: nothing while the engine falls to idle, the idle rate at idle (t_idle)
            else:
                # Fuelled. Ideal model: the engine burns at least the map's T = 0+ rate, the map's zero at
                # T <= 0 standing for the cut, which this step does not have. Honest: the map's bridge.
                ws.append(wm)
                ts.append(te_eff if (bridge or te_eff > 0.0) else _T_FUELLED_MIN_NM)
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
            if open_step and done:
                # The clutch closes with matched speeds (no slip loss); the converter locks if the usual rule
                # says so. The engine's torque lag starts from zero and the DFCO timer afresh.
                self._open = self._reeng = False
                self._locked = v1 >= self._lock_v[g - 1] and w_sync >= self._lock_w
            elif t_ti > 0.0 and self._phase and done:
                # The clutch closes with matched speeds (no slip loss): in the new gear if its speed is at or
                # above idle (else it stays open, the engine idling). The lag restarts from the engine's torque,
                # within its limits.
                self._phase = 0
                self._gear = g_to
                self._t_in_gear = 0.0
                self._locked = v1 >= self._lock_v[g_to - 1] and w_sync >= self._lock_w
                t_lo = -(mot0 + mot1 * we1 + mot2 * we1 * we1)
                t_hi = self._t_full(we1)
                self._te = t_lo if te_eff < t_lo else (t_hi if te_eff > t_hi else te_eff)
            if v1 < STALL_SPEED_MPS:
                self._t_closed = t_closed
                self._cut = cut
                self._elev += e_dh
                self._flush(e, e_eng, e_abs, e_roll, e_lin, e_aero, e_mesh, e_conv, e_shift, e_brake, e_dh)
                self._fuel += self._fuel_kg(ws, ts, hs) + idle_rate * t_idle / S_PER_H
                if ws_ti:
                    self._fuel += self._fuel_kg(ws_ti, ts_ti, hs_ti, idle_rate)
                raise PlantStalled(f"vehicle stalled at position {self._pos:.1f} m, t = {self._t:.2f} s "
                                   f"(v = {v1:.3f} m/s, gear {self._gear}, request {t6:.1f} Nm)")
            if not open_step:
                self._tcu(t6_tcu)
            if self._pos >= target:
                break

        self._t_closed = t_closed
        self._cut = cut
        self._elev += e_dh
        self._flush(e, e_eng, e_abs, e_roll, e_lin, e_aero, e_mesh, e_conv, e_shift, e_brake, e_dh)
        fuel = self._fuel_kg(ws, ts, hs) + idle_rate * t_idle / S_PER_H
        if ws_ti:
            fuel += self._fuel_kg(ws_ti, ts_ti, hs_ti, idle_rate)
        self._fuel += fuel
        dur = self._t - t_start
        inv_t = 1.0 / dur if dur > 0 else 0.0
        mode_end = DriveMode.NEUTRAL if self._open else (DriveMode.CUT if cut else DriveMode.DRIVE)
        return SegmentLog(
            t_start_s=t_start, t_end_s=self._t, position_end_m=self._pos, v_end_mps=self._v,
            v_mean_mps=distance_m * inv_t, torque_request_nm=t6,
            torque_delivered_nm=s_fw * inv_t / (c * i6 * eta), engine_torque_mean_nm=s_te * inv_t,
            omega_e_mean_rad_s=s_we * inv_t, gear_end=self._gear, n_shifts=self._n_shifts - n_shifts0,
            fuel_kg=fuel, brake_force_mean_n=s_brake * inv_t, converter_locked_end=self._locked,
            n_steps=n_steps, fuel_cut_time_s=t_cut, neutral_time_s=t_open, brake_energy_j=e_brake,
            mode_end=int(mode_end))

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

    def _fuel_kg(self, ws: list[float], ts: list[float], hs: list[float], floor_kg_h: float = 0.0) -> float:
        """Fuel [kg] of the steps logged, one vectorized call of the package's fuel map (at least ``floor_kg_h``)."""
        if not ws:
            return 0.0
        rate = engine_fuel_rate_kg_h(np.asarray(ws), np.asarray(ts), self._params.vehicle)
        if floor_kg_h > 0.0:
            rate = np.maximum(rate, floor_kg_h)
        return float(np.dot(rate, np.asarray(hs))) / S_PER_H
