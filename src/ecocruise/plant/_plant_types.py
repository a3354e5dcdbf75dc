"""What the plant is given and what it reports: its parameters, state, segment log and energy audit.

:class:`PlantParams` (vehicle, time step, shift schedule, converter, brakes, idle governor, fuel cut-off)
configures a :class:`~ecocruise.plant.Plant`; :class:`PlantState`, :class:`SegmentLog` and
:class:`EnergyAudit` are what it reports, and :class:`PlantStalled` what it raises. They are the plant's
interface, kept apart from the time integration in :mod:`ecocruise.plant` that fills them. The model is
described in :mod:`ecocruise.plant`, which re-exports every public name here.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..model import ShiftSchedule, TorqueConverter, VehicleParams
from ..model._driveline import _finite, _positive

__all__ = [
    "PlantParams",
    "PlantState",
    "SegmentLog",
    "EnergyAudit",
    "PlantStalled",
    "GASOLINE_LHV_J_PER_KG",
    "STALL_SPEED_MPS",
]

#: Lower heating value of gasoline [J/kg], for the fuel-energy line of the audit where the vehicle's fuel map
#: states none (the paper's polynomial); a tabulated map's own ``lower_heating_value_mj_per_kg`` is used otherwise.
GASOLINE_LHV_J_PER_KG = 43.0e6
#: Below this vehicle speed [m/s] the plant raises :class:`PlantStalled`.
STALL_SPEED_MPS = 0.5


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
        The vehicle's coefficients and powertrain (no default: e.g. :data:`~ecocruise.model.FORD_ESCAPE_2015`, the
        paper's).
    dt_s
        Integration step [s], in (0, 0.05].
    shift
        Shift schedule and transient timing; None (the default): the vehicle's, ``vehicle.powertrain.shift``.
    converter
        Torque converter and lock-up schedule; None (the default): the vehicle's,
        ``vehicle.powertrain.converter``, which is itself None for a dry clutch (an AMT; the field then stays
        None). A converter given here overrides the vehicle's; a converter-equipped vehicle cannot be turned
        into a dry-clutch one here (give its ``Powertrain`` ``converter=None`` instead).
    brake_max_n
        Largest friction-brake force [N]; None (the default): the vehicle's, ``Powertrain.brake_max_n``.
    idle_governor_gain_nm_s_per_rad
        Proportional gain of the idle-speed governor [Nm s/rad] (on top of a feed-forward of the converter
        load).
    dfco_entry_delay_s
        Deceleration fuel cut-off: time the pedal must stay closed before injection stops [s], >= 0. The
        pedal is closed in mode ``CUT`` and, in ``DRIVE``, when the engine torque request is at or below the
        motoring torque (honest coast model) or at or below zero (ideal). The default 0 cuts at once; a
        production calibration delays the cut by a fraction of a second to a few seconds for drivability.
        During the delay the engine is fuelled: it burns the map's rate while the lagged torque decays to
        0 Nm, then the ``T = 0+`` rate (the brakes add any wheel force asked below it). The timer runs over
        consecutive closed-pedal :meth:`Plant.advance` calls (and steps) and restarts when the pedal opens
        and after a neutral coast.
    dfco_reengage_speed_rad_s
        Engine speed [rad/s] at or below which injection resumes with a closed pedal (and above which it
        may be cut); must lie between ``Powertrain.idle_speed_rad_s`` and ``Powertrain.max_speed_rad_s``.
        None (the default): the vehicle's, ``Powertrain.fuel_cut_min_speed_rad_s``. The car's default, 1000 rpm
        (104.7 rad/s), is 250 rpm above the 750 rpm idle, a typical warm-engine
        value (production engines resume at roughly 900-1300 rpm): the margin lets combustion restart before
        the engine, no longer carried by the wheels once the converter opens, sinks to idle, where the idle
        governor needs fuel. In the paper's cruise band (20-33 m/s in 6th gear, 1340-2200 rpm) the engine
        is always above it, so every closed-pedal stage of a cruise runs with the injection cut; in 6th gear
        the cut ends below 15.0 m/s.
    """

    vehicle: VehicleParams
    dt_s: float = 0.01
    shift: ShiftSchedule | None = None
    converter: TorqueConverter | None = None
    brake_max_n: float | None = None
    idle_governor_gain_nm_s_per_rad: float = 5.0
    dfco_entry_delay_s: float = 0.0
    dfco_reengage_speed_rad_s: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.vehicle, VehicleParams):
            raise ValueError("vehicle must be a VehicleParams")
        # The schedules belong to the vehicle; an explicit one here overrides it (a calibration study).
        if self.shift is None:
            object.__setattr__(self, "shift", self.vehicle.powertrain.shift)
        if self.converter is None:
            object.__setattr__(self, "converter", self.vehicle.powertrain.converter)
        # So do the brakes and the engine controller's fuel-cut speed.
        if self.brake_max_n is None:
            object.__setattr__(self, "brake_max_n", float(self.vehicle.powertrain.brake_max_n))
        if self.dfco_reengage_speed_rad_s is None:
            object.__setattr__(self, "dfco_reengage_speed_rad_s",
                               float(self.vehicle.powertrain.fuel_cut_min_speed_rad_s))
        if not isinstance(self.shift, ShiftSchedule) or not (self.converter is None
                                                              or isinstance(self.converter, TorqueConverter)):
            raise ValueError("shift must be a ShiftSchedule and converter a TorqueConverter (None: a dry clutch)")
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
        if self.converter is not None and len(self.converter.lockup_speed_mps) != n:
            raise ValueError(f"converter.lockup_speed_mps needs {n} speeds (one per gear), "
                             f"got {len(self.converter.lockup_speed_mps)}")
        if self.vehicle_side_mass_kg <= 0:
            raise ValueError("engine inertia reflected in top gear exceeds the effective mass")

    @property
    def vehicle_side_mass_kg(self) -> float:
        """Translating mass downstream of the converter (or clutch), ``m - J_e (i6 i_fd / r)^2 eta`` [kg]."""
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
    converter_locked : lock-up clutch engaged (without a converter: the dry clutch closed in gear)
    fuel_kg : fuel burnt since the start [kg]
    elevation_m : elevation integrated as ``dh = V sin(theta) dt`` from the road's elevation at the start [m]
    n_shifts : shifts started since the start
    shifting : a shift is in progress
    target_gear : the gear being engaged (equals ``gear`` when not shifting)
    fuel_cut : injection cut by the deceleration fuel cut-off in the last step, in gear (for a new plant: the
        steady state it starts in has a closed pedal and the engine above the re-engagement speed); False in
        neutral
    neutral : the driveline is open: a neutral coast, or the re-engagement that ends it
    reengaging : the gear is being re-engaged after a neutral coast (``neutral`` is True too)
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
    neutral: bool = False
    reengaging: bool = False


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
    converter_locked_end : lock-up (or dry-clutch) state at the end
    n_steps : integration steps taken
    fuel_cut_time_s : time with the injection cut (deceleration fuel cut-off) in gear in the segment [s]; a
        neutral coast is not counted here
    neutral_time_s : time with the driveline open (neutral coast and re-engagement) in the segment [s]
    brake_energy_j : friction-brake work in the segment [J]
    mode_end : the :class:`~ecocruise.model.DriveMode` in force at the end (int): ``NEUTRAL`` while the
        driveline is open or re-engaging, ``CUT`` while the injection is cut in gear, else ``DRIVE``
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
    neutral_time_s: float = 0.0
    brake_energy_j: float = 0.0
    mode_end: int = 0


@dataclass(frozen=True)
class EnergyAudit:
    """Cumulative energy balance since the plant was built [J].

    ``engine_work_j = kinetic_change_j + rotational_kinetic_change_j + potential_change_j + rolling_j
    + linear_j + aero_j + driveline_loss_j + converter_loss_j + shift_loss_j + brake_j + residual_j``.

    Attributes
    ----------
    fuel_energy_j : fuel burnt times the fuel's lower heating value: the vehicle's tabulated fuel map's
        ``lower_heating_value_mj_per_kg`` (42.7 MJ/kg for a diesel, 42.6 for the shipped 1.9 L gasoline map), or
        :data:`GASOLINE_LHV_J_PER_KG` for a map that states none (the paper's polynomial)
    engine_work_j : net crank work, integral of ``T_e omega_e dt`` (negative when motoring)
    engine_work_abs_j : integral of ``|T_e omega_e| dt``, the scale of ``relative_residual``
    kinetic_change_j : change of ``m_v V^2 / 2`` (vehicle side)
    rotational_kinetic_change_j : change of ``J_e omega_e^2 / 2`` (crank side)
    potential_change_j : ``m g`` times the elevation change
    rolling_j, linear_j, aero_j : work against rolling, linear and aerodynamic resistance
    driveline_loss_j : gear-mesh loss (efficiency eta)
    converter_loss_j : fluid slip plus lock-up engagement loss (for a dry clutch, the slip of its closing
        after the engine idled below the gear's speed)
    shift_loss_j : clutch slip during shifts (none in an AMT's traction interruption: its clutch closes with
        the speeds matched)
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
