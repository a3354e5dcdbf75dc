"""Vehicle model of the paper: longitudinal dynamics, fuel map, space-domain step and linearization.

The model is the one of Abtahi, Rabbani & Nazari, *An Automatic Tuning MPC with Application to
Ecological Cruise Control* (section 2, Table 1): a 2015 Ford Escape with the 1.6 L EcoBoost engine and
the 6F35 six-speed automatic, cruising in 6th gear.

Every physics function is a pure, vectorized numpy function of arrays in SI units; `VehicleParams`
bundles the coefficients and offers the same functions as methods. One fuel map per vehicle,
``VehicleParams.fuel_map`` (the paper's polynomial or a measured table, :mod:`ecocruise.model`), read
through :func:`fuel_rate_kg_h` and :func:`engine_fuel_rate_kg_h`, serves every module (DP, MPC fit, plant).
Vehicles other than the paper's come from vehicle files (:mod:`ecocruise.model`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from ._coasting import HONEST_COAST, CoastModel, DriveMode
from ._driveline import ShiftSchedule, TorqueConverter
from ._fuel_map import PolynomialFuelMap, TabulatedFuelMap
from ._units import S_PER_H, rpm_to_rad_s

__all__ = [
    "Powertrain",
    "VehicleParams",
    "LinearModel",
    "FORD_ESCAPE_2015",
    "acceleration_mps2",
    "dv_ds",
    "step_speed",
    "torque_for_step_nm",
    "equilibrium_torque_nm",
    "fuel_rate_kg_h",
    "stage_fuel_kg",
    "kinetic_energy_j",
    "marginal_fuel_kg_per_j",
    "engine_speed_rad_s",
    "vehicle_speed_from_engine_mps",
    "engine_fuel_rate_kg_h",
    "full_load_torque_nm",
    "motoring_torque_nm",
    "zero_load_fuel_rate_kg_h",
    "cut_torque_6th_nm",
    "neutral_fuel_rate_kg_h",
    "neutral_available",
    "least_fuel_rate_kg_h",
    "reengage_fuel_kg",
    "linearize",
    "fuel_map_speed",
    "peak_brake_efficiency",
]


def _finite_positive(name: str, value: float) -> None:
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")


# ---------------------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------------------

#: 6F35 gear ratios, 1st..6th [-].
GEAR_RATIOS_6F35 = (4.584, 2.964, 1.912, 1.446, 1.000, 0.746)

#: Full-load torque of the 1.6 L EcoBoost over engine speed: 184 lb-ft (249.5 Nm) plateau from
#: 2500 to 4000 rpm, 178 hp (133 kW) at 5700 rpm. Engine speeds [rpm] and torques [Nm].
_FULL_LOAD_RPM = (700.0, 1000.0, 1500.0, 2000.0, 2500.0, 4000.0, 5000.0, 5700.0, 6500.0)
_FULL_LOAD_NM = (125.0, 150.0, 200.0, 235.0, 249.5, 249.5, 238.0, 223.0, 185.0)


@dataclass(frozen=True)
class Powertrain:
    """Driveline and engine parameters for the high-fidelity plant.

    Parameters
    ----------
    mass_kg
        Effective vehicle mass in 6th gear [kg] (body plus rotating inertias reflected to the wheel).
    wheel_radius_m
        Rolling radius [m]; 235/55R17 gives about 0.345 m.
    gear_ratios
        Transmission ratios, 1st to 6th [-].
    final_drive
        Final-drive ratio [-].
    driveline_efficiency
        Transmission plus final-drive efficiency eta [-].
    full_load_rpm, full_load_nm
        Full-load engine torque curve: engine speeds [rpm] (increasing) and torques [Nm].
    motoring_nm_at_idle, motoring_nm_per_rad_s, motoring_nm_per_rad_s2
        Motoring (engine-braking, fuel cut) torque magnitude, ``T_mot(w) = -(c0 + c1*w + c2*w^2)`` [Nm],
        [Nm s/rad], [Nm s^2/rad^2].
    idle_speed_rad_s, max_speed_rad_s
        Idle and rev-limit engine speeds [rad/s].
    engine_inertia_kgm2
        Crankshaft, flywheel and converter-impeller inertia [kg m^2].
    torque_time_constant_s
        First-order lag of the delivered engine torque behind the request [s].
    shift
        The transmission's shift schedule (:class:`~ecocruise.model.ShiftSchedule`), one line per upshift.
    converter
        The torque converter and its lock-up schedule (:class:`~ecocruise.model.TorqueConverter`), or None
        for a driveline without one, an automated manual transmission's dry clutch: closed in gear whenever the
        gear's engine speed is at or above idle, open (the engine idling, the wheels seeing no engine torque)
        below it. An AMT's shifts interrupt traction (``ShiftSchedule.traction_interruption_s``).
    idle_fuel_kg_h
        Fuel rate of the warm engine idling at ``idle_speed_rad_s`` with no load [kg/h], > 0: what neutral
        coasting burns (:mod:`ecocruise.model`). The paper's Table 1 gives none; the default 0.5 kg/h is a
        warm 1.5-2.0 L gasoline engine's idle (0.6-0.8 L/h, 0.45-0.6 kg/h at 0.745 kg/L), above the paper's
        polynomial extrapolated to idle (0.36 kg/h at 11.2 m/s in 6th gear), which the polynomial was not fit
        for. The README reports the sensitivity of the savings over 0.3-0.8 kg/h.
    neutral_coasting
        The driveline may open to coast in neutral (an automatic's "coasting" or "EcoRoll" function). False:
        the controllers can only coast in gear, with the injection cut.
    neutral_reengage_s
        Time to re-engage a gear after a neutral coast [s], > 0: the engine is raised from idle to the
        gear's synchronous speed (fuelled) while the wheels still see no engine torque, then the clutch closes
        without slip. The default 0.5 s is a synchronizing shift of a modern automatic.
    fuel_cut_min_speed_rad_s
        Engine speed [rad/s] at or below which the engine controller resumes injection with a closed pedal (and
        above which it may cut it), between idle and the rev limit: the plant's deceleration fuel cut-off
        (:class:`~ecocruise.plant.PlantParams`). The default, 1000 rpm, is a warm gasoline engine's (production
        engines resume at roughly 900-1300 rpm); a heavy diesel idling at 560 rpm resumes lower.
    brake_max_n
        Largest friction-brake force at the wheels [N], > 0 (the default 15 kN is 0.76 g for the paper's car).

    Notes
    -----
    The paper's tractive coefficient is ``alpha0 = i6 * i_fd * eta / (r * m)`` (eq. 1 with the 6th-gear
    ratio). With the 6F35's i6 = 0.746, r = 0.345 m, eta = 0.90 and m = 2000 kg the final drive that
    reproduces Table 1's alpha0 = 0.00315 1/(kg m) exactly is
    ``i_fd = alpha0 * r * m / (i6 * eta) = 0.00315 * 0.345 * 2000 / (0.746 * 0.90) = 3.2373``, which is
    within the range of the Escape's production final drives. The remaining Table 1 coefficients map to
    ``alpha1 = g``, ``alpha2 = g * C_rr`` (C_rr = 0.00564), ``alpha3`` a linear (tyre/bearing) loss and
    ``alpha4 = rho * Cd * A / (2 m)`` (rho * Cd * A = 1.131 kg/m).
    """

    mass_kg: float = 2000.0
    wheel_radius_m: float = 0.345
    gear_ratios: tuple[float, ...] = GEAR_RATIOS_6F35
    final_drive: float = 0.00315 * 0.345 * 2000.0 / (0.746 * 0.90)
    driveline_efficiency: float = 0.90
    full_load_rpm: tuple[float, ...] = _FULL_LOAD_RPM
    full_load_nm: tuple[float, ...] = _FULL_LOAD_NM
    motoring_nm_at_idle: float = 12.0
    motoring_nm_per_rad_s: float = 0.08
    idle_speed_rad_s: float = float(rpm_to_rad_s(750.0))
    max_speed_rad_s: float = float(rpm_to_rad_s(6500.0))
    engine_inertia_kgm2: float = 0.16
    torque_time_constant_s: float = 0.10
    motoring_nm_per_rad_s2: float = 0.0
    shift: ShiftSchedule = field(default_factory=ShiftSchedule)
    converter: TorqueConverter | None = field(default_factory=TorqueConverter)
    idle_fuel_kg_h: float = 0.5
    neutral_coasting: bool = True
    neutral_reengage_s: float = 0.5
    fuel_cut_min_speed_rad_s: float = float(rpm_to_rad_s(1000.0))
    brake_max_n: float = 15_000.0

    def __post_init__(self) -> None:
        for name in ("mass_kg", "wheel_radius_m", "final_drive", "idle_speed_rad_s", "max_speed_rad_s",
                     "engine_inertia_kgm2", "torque_time_constant_s", "idle_fuel_kg_h", "neutral_reengage_s",
                     "fuel_cut_min_speed_rad_s", "brake_max_n"):
            _finite_positive(name, getattr(self, name))
        if not isinstance(self.neutral_coasting, bool):
            raise ValueError(f"neutral_coasting must be a bool, got {self.neutral_coasting!r}")
        if not 0 < self.driveline_efficiency <= 1:
            raise ValueError(f"driveline_efficiency must be in (0, 1], got {self.driveline_efficiency}")
        if len(self.gear_ratios) < 1 or any(not np.isfinite(g) or g <= 0 for g in self.gear_ratios):
            raise ValueError(f"gear_ratios must be positive numbers, got {self.gear_ratios}")
        if any(a <= b for a, b in zip(self.gear_ratios, self.gear_ratios[1:], strict=False)):
            raise ValueError(f"gear_ratios must decrease from 1st to top gear, got {self.gear_ratios}")
        if len(self.full_load_rpm) != len(self.full_load_nm) or len(self.full_load_rpm) < 2:
            raise ValueError("full_load_rpm and full_load_nm must have the same length (>= 2)")
        if np.any(np.diff(self.full_load_rpm) <= 0):
            raise ValueError("full_load_rpm must be strictly increasing")
        if min(self.full_load_nm) <= 0:
            raise ValueError("full_load_nm must be positive")
        for name in ("motoring_nm_at_idle", "motoring_nm_per_rad_s", "motoring_nm_per_rad_s2"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0 (motoring torques are magnitudes), "
                                 f"got {value!r}")
        if self.max_speed_rad_s <= self.idle_speed_rad_s:
            raise ValueError("max_speed_rad_s must exceed idle_speed_rad_s")
        if not self.idle_speed_rad_s < self.fuel_cut_min_speed_rad_s < self.max_speed_rad_s:
            raise ValueError(f"fuel_cut_min_speed_rad_s ({self.fuel_cut_min_speed_rad_s!r}) must lie above the idle "
                             f"speed ({self.idle_speed_rad_s!r}) and below the rev limit ({self.max_speed_rad_s!r})")
        if not isinstance(self.shift, ShiftSchedule) or not (self.converter is None
                                                              or isinstance(self.converter, TorqueConverter)):
            raise ValueError("shift must be a ShiftSchedule and converter a TorqueConverter (None: a dry clutch)")
        if len(self.shift.upshift_light_mps) != self.n_gears - 1:
            raise ValueError(f"the shift schedule has {len(self.shift.upshift_light_mps) + 1} gears, "
                             f"gear_ratios {self.n_gears}")
        if self.converter is not None and len(self.converter.lockup_speed_mps) != self.n_gears:
            raise ValueError(f"converter.lockup_speed_mps needs {self.n_gears} speeds (one per gear), "
                             f"got {len(self.converter.lockup_speed_mps)}")
        # Full load must stay above the motoring curve, or the engine could not be fuelled at all there.
        w = rpm_to_rad_s(np.asarray(self.full_load_rpm))
        mot = self.motoring_nm_at_idle + self.motoring_nm_per_rad_s * w + self.motoring_nm_per_rad_s2 * w * w
        if np.any(np.asarray(self.full_load_nm) <= -mot):
            raise ValueError("full_load_nm must lie above the motoring torque at every speed")

    @property
    def n_gears(self) -> int:
        """Number of forward gears."""
        return len(self.gear_ratios)

    @property
    def top_gear_ratio(self) -> float:
        """Overall ratio engine-to-wheel in top gear, ``i6 * i_fd`` [-]."""
        return self.gear_ratios[-1] * self.final_drive

    @property
    def peak_torque_nm(self) -> float:
        """Maximum of the full-load curve [Nm]."""
        return float(max(self.full_load_nm))

    @property
    def alpha0(self) -> float:
        """Tractive coefficient implied by the driveline, ``i6 * i_fd * eta / (r * m)`` [1/(kg m)]."""
        return self.top_gear_ratio * self.driveline_efficiency / (self.wheel_radius_m * self.mass_kg)


@dataclass(frozen=True)
class VehicleParams:
    """Coefficients of the paper's vehicle model (Table 1) plus the powertrain of the plant.

    Parameters
    ----------
    alpha0 .. alpha4
        Eq. 1, ``a = alpha0*Te - alpha1*phi - alpha2 - alpha3*V - alpha4*V^2`` with a [m/s^2], Te [Nm],
        phi the grade [rise/run], V [m/s]. Units: alpha0 [1/(kg m)], alpha1 [m/s^2], alpha2 [m/s^2],
        alpha3 [1/s], alpha4 [1/m].
    fuel_map
        The engine's fuel map: the paper's eq. 2 polynomial (:class:`~ecocruise.model.PolynomialFuelMap`,
        Table 1's coefficients by default) or a measured table (:class:`~ecocruise.model.TabulatedFuelMap`).
        ``lambda0 .. lambda5`` read the polynomial's coefficients.
    powertrain
        Driveline and engine of the plant; its implied alpha0 must equal ``alpha0`` (0.1 %).
    name
        Human-readable name.
    coast_model
        The coast physics every layer applies to this vehicle (:mod:`ecocruise.model`): the honest one by
        default; :data:`~ecocruise.model.IDEAL_COAST` reproduces the paper model's free coast.
    """

    alpha0: float = 0.00315
    alpha1: float = 9.81
    alpha2: float = 0.05536
    alpha3: float = 0.00229
    alpha4: float = 2.8272e-4
    fuel_map: PolynomialFuelMap | TabulatedFuelMap = field(default_factory=PolynomialFuelMap)
    powertrain: Powertrain = field(default_factory=Powertrain)
    name: str = "2015 Ford Escape 1.6 L EcoBoost"
    coast_model: CoastModel = HONEST_COAST

    def __post_init__(self) -> None:
        for name in ("alpha0", "alpha1", "alpha2", "alpha3", "alpha4"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        if not isinstance(self.fuel_map, PolynomialFuelMap | TabulatedFuelMap):
            raise ValueError(f"fuel_map must be a PolynomialFuelMap or a TabulatedFuelMap, got "
                             f"{type(self.fuel_map).__name__}")
        if not isinstance(self.powertrain, Powertrain):
            raise ValueError("powertrain must be a Powertrain")
        if not isinstance(self.coast_model, CoastModel):
            raise ValueError(f"coast_model must be a CoastModel, got {type(self.coast_model).__name__}")
        _finite_positive("alpha0", self.alpha0)
        _finite_positive("alpha1", self.alpha1)
        for name in ("alpha2", "alpha3", "alpha4"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} is a resistance coefficient and must be >= 0")
        implied = self.powertrain.alpha0
        if abs(implied - self.alpha0) > 1e-3 * self.alpha0:
            raise ValueError(
                f"powertrain implies alpha0 = i6*i_fd*eta/(r*m) = {implied:.6g} but alpha0 = {self.alpha0:.6g}; "
                "change final_drive, mass_kg, wheel_radius_m or driveline_efficiency to match")

    def _poly(self, name: str) -> float:
        fm = self.fuel_map
        if not isinstance(fm, PolynomialFuelMap):
            raise AttributeError(f"{name}: the vehicle {self.name!r} has a tabulated fuel map, not the paper's "
                                 "polynomial")
        return getattr(fm, name)

    # The paper's eq. 2 coefficients, for a vehicle with the polynomial map.
    lambda0 = property(lambda self: self._poly("lambda0"), doc="Eq. 2 coefficient [kg/h].")
    lambda1 = property(lambda self: self._poly("lambda1"), doc="Eq. 2 coefficient [kg/h per m/s].")
    lambda2 = property(lambda self: self._poly("lambda2"), doc="Eq. 2 coefficient [kg/h per Nm].")
    lambda3 = property(lambda self: self._poly("lambda3"), doc="Eq. 2 coefficient [kg/h per Nm^2].")
    lambda4 = property(lambda self: self._poly("lambda4"), doc="Eq. 2 coefficient [kg/h per Nm m/s].")
    lambda5 = property(lambda self: self._poly("lambda5"), doc="Eq. 2 coefficient [kg/h per (m/s)^2].")

    @classmethod
    def ford_escape_2015(cls) -> VehicleParams:
        """The paper's vehicle: 2015 Ford Escape, 1.6 L EcoBoost, 6F35 automatic (Table 1)."""
        return cls()

    # Thin wrappers so that a params object reads naturally in user code.
    def acceleration_mps2(self, v_mps: ArrayLike, torque_nm: ArrayLike, grade: ArrayLike) -> np.ndarray:
        """Eq. 1 acceleration [m/s^2]; see :func:`acceleration_mps2`."""
        return acceleration_mps2(v_mps, torque_nm, grade, self)

    def fuel_rate_kg_h(self, v_mps: ArrayLike, torque_nm: ArrayLike) -> np.ndarray:
        """Eq. 2 fuel rate [kg/h] with fuel cut-off; see :func:`fuel_rate_kg_h`."""
        return fuel_rate_kg_h(v_mps, torque_nm, self)

    def equilibrium_torque_nm(self, v_mps: ArrayLike, grade: ArrayLike = 0.0) -> np.ndarray:
        """Steady-state 6th-gear torque [Nm]; see :func:`equilibrium_torque_nm`."""
        return equilibrium_torque_nm(v_mps, grade, self)

    def linearize(self, v0_mps: float, ds_m: float = 30.0) -> LinearModel:
        """Linear model and fuel fit around ``v0_mps``; see :func:`linearize`."""
        return linearize(self, v0_mps, ds_m=ds_m)


#: The paper's vehicle.
FORD_ESCAPE_2015 = VehicleParams()


# ---------------------------------------------------------------------------------------------------
# Longitudinal dynamics
# ---------------------------------------------------------------------------------------------------

def acceleration_mps2(v_mps: ArrayLike, torque_nm: ArrayLike, grade: ArrayLike,
                      params: VehicleParams) -> np.ndarray:
    """Longitudinal acceleration in 6th gear [m/s^2].

    Parameters
    ----------
    v_mps : speed [m/s]
    torque_nm : engine torque (6th-gear equivalent) [Nm]
    grade : road grade [rise/run]
    params : vehicle coefficients

    Notes
    -----
    Paper eq. 1: ``a = alpha0*Te - alpha1*phi - alpha2 - alpha3*V - alpha4*V^2``.
    """
    v = np.asarray(v_mps, dtype=float)
    p = params
    return (p.alpha0 * np.asarray(torque_nm, dtype=float) - p.alpha1 * np.asarray(grade, dtype=float)
            - p.alpha2 - p.alpha3 * v - p.alpha4 * v * v)


def dv_ds(v_mps: ArrayLike, torque_nm: ArrayLike, grade: ArrayLike,
          params: VehicleParams) -> np.ndarray:
    """Space-domain speed derivative dV/ds [1/s] (paper eq. 3a): ``a / V``."""
    return acceleration_mps2(v_mps, torque_nm, grade, params) / np.asarray(v_mps, dtype=float)


def step_speed(v_mps: ArrayLike, torque_nm: ArrayLike, grade: ArrayLike,
               params: VehicleParams, ds_m: float = 30.0) -> np.ndarray:
    """Speed after one position step [m/s], explicit Euler of eq. 3a.

    Notes
    -----
    ``V(k+1) = V(k) + ds*(a0*T/V - a1*phi/V - a2/V - a3 - a4*V)`` (eq. 3a; eq. 8a of the DP).
    """
    v = np.asarray(v_mps, dtype=float)
    return v + ds_m * dv_ds(v, torque_nm, grade, params)


def torque_for_step_nm(v_mps: ArrayLike, v_next_mps: ArrayLike, grade: ArrayLike,
                       params: VehicleParams, ds_m: float = 30.0) -> np.ndarray:
    """Torque [Nm] that takes speed ``v_mps`` to ``v_next_mps`` in one step: the inverse of :func:`step_speed`.

    Notes
    -----
    Solving eq. 3a (explicit Euler) for Te:
    ``Te = [(V' - V) * V / ds + alpha1*phi + alpha2 + alpha3*V + alpha4*V^2] / alpha0``.
    """
    v = np.asarray(v_mps, dtype=float)
    dv = np.asarray(v_next_mps, dtype=float) - v
    p = params
    resist = p.alpha1 * np.asarray(grade, dtype=float) + p.alpha2 + p.alpha3 * v + p.alpha4 * v * v
    return (dv * v / ds_m + resist) / p.alpha0


def equilibrium_torque_nm(v_mps: ArrayLike, grade: ArrayLike,
                          params: VehicleParams) -> np.ndarray:
    """Torque [Nm] that holds speed ``v_mps`` [m/s] constant on ``grade`` [rise/run] (eq. 1 with a = 0)."""
    v = np.asarray(v_mps, dtype=float)
    p = params
    return (p.alpha1 * np.asarray(grade, dtype=float) + p.alpha2 + p.alpha3 * v + p.alpha4 * v * v) / p.alpha0


# ---------------------------------------------------------------------------------------------------
# Fuel
# ---------------------------------------------------------------------------------------------------

def fuel_rate_kg_h(v_mps: ArrayLike, torque_nm: ArrayLike,
                   params: VehicleParams) -> np.ndarray:
    """Engine fuel mass flow [kg/h] in 6th gear, the one fuel map of the package, with the vehicle's coast model.

    Parameters
    ----------
    v_mps : vehicle speed [m/s] (stands for engine speed through the 6th-gear ratio)
    torque_nm : 6th-gear-equivalent torque ``T6`` [Nm] (eq. 1's ``Te``)
    params : vehicle coefficients

    Notes
    -----
    ``T6 > 0``: the vehicle's fuel map (``params.fuel_map``) at the top-gear engine speed: for the paper's vehicle
    eq. 2, ``mdot = l0 + l1*V + l2*Te + l3*Te^2 + l4*Te*V + l5*V^2``, clamped at >= 0; for a measured map the
    table at ``omega = V i6 i_fd / r``. ``T6 <= 0`` with the honest coast model (:mod:`ecocruise.model`):
    the engine in gear is fuelled along the straight bridge from zero fuel at the cut point
    ``T6_cut(V)`` (:func:`cut_torque_6th_nm`, the motoring torque) to the map's ``T = 0+`` rate ``m0(V)``,
    ``mdot = m0 (T6 - T6_cut) / (0 - T6_cut)``, and burns nothing at or below the cut point (injection cut;
    the brakes add any torque below it). With the ideal coast model every ``T6 <= 0`` burns nothing.
    """
    rate = params.fuel_map.rate_kg_h(fuel_map_speed(v_mps, params), torque_nm)
    if not params.coast_model.fuelled_bridge:
        return rate
    return _with_bridge(rate, v_mps, torque_nm, lambda v: cut_torque_6th_nm(v, params),
                        lambda v: params.fuel_map.rate_kg_h(fuel_map_speed(v, params), _T_ZERO_PLUS))


def _with_bridge(rate: np.ndarray, x: ArrayLike, torque_nm: ArrayLike, cut_of, zero_plus_of) -> np.ndarray:  # noqa: ANN001
    """``rate`` [kg/h] with the bridge at torques <= 0: ``m0(x) (T - T_cut(x)) / (0 - T_cut(x))`` clipped to
    ``[0, m0]``, with the cut point ``cut_of(x)`` < 0 and the ``T = 0+`` rate ``zero_plus_of(x)`` at the speed
    coordinates ``x`` of those torques (the one formula of the 6th-gear and the engine forms)."""
    t = np.asarray(torque_nm, dtype=float)
    low = t <= 0.0
    if not np.any(low):
        return rate
    xb, tb, low = np.broadcast_arrays(np.asarray(x, dtype=float), t, low)
    rate = np.array(np.broadcast_to(rate, low.shape), dtype=float)
    xl = xb[low]
    t_cut = cut_of(xl)
    rate[low] = zero_plus_of(xl) * np.clip((tb[low] - t_cut) / -t_cut, 0.0, 1.0)
    return rate


#: The smallest positive torque [Nm]: a map read there gives its limit from above, ``mdot(omega, 0+)``.
_T_ZERO_PLUS = float(np.nextafter(0.0, 1.0))


def braking_torque_bound_nm(params: VehicleParams) -> float:
    """The default lower torque bound of the plans (MPCs, DPs) [Nm]: the paper's -250 Nm for its vehicle, and for any
    other the torque that asks for the same deceleration, ``-250 alpha0_paper / alpha0`` (eq. 1: ``250 alpha0`` =
    0.79 m/s^2, 0.08 g). The crossover gets -235 Nm, the 40 t truck -6390 Nm (32 kN at its wheels)."""
    return -250.0 * (FORD_ESCAPE_2015.alpha0 / float(params.alpha0))


def cut_torque_6th_nm(v_mps: ArrayLike, params: VehicleParams) -> np.ndarray:
    """The in-gear cut point [Nm]: the 6th-gear-equivalent torque of the engine motoring in top gear at ``v_mps``.

    ``T6_cut(V) = T_mot(w6(V)) / eta^2`` (honest coast model): the motoring torque :func:`motoring_torque_nm` at
    the top-gear engine speed, seen at the wheel through the driveline on overrun (wheel force
    ``T_mot i6 i_fd / (r eta)`` = eq. 1's ``T6 i6 i_fd eta / r``). 0 with the ideal coast model (a free coast).
    Negative: about -35.5 Nm at 30 m/s for the paper's vehicle.
    """
    v = np.asarray(v_mps, dtype=float)
    if not params.coast_model.engine_braking:
        return np.zeros(v.shape)
    eta = params.powertrain.driveline_efficiency
    return motoring_torque_nm(engine_speed_rad_s(v, params), params) / (eta * eta)


def neutral_available(params: VehicleParams) -> bool:
    """Whether ``params`` may coast in neutral: its coast model has neutral and its driveline allows it."""
    return bool(params.coast_model.neutral and params.powertrain.neutral_coasting)


def neutral_fuel_rate_kg_h(params: VehicleParams) -> float:
    """Fuel rate [kg/h] of a neutral coast: the engine idling (``Powertrain.idle_fuel_kg_h``); inf without neutral."""
    return float(params.powertrain.idle_fuel_kg_h) if neutral_available(params) else np.inf


def least_fuel_rate_kg_h(v_mps: ArrayLike, torque_nm: ArrayLike, params: VehicleParams
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Least fuel rate [kg/h] of delivering ``T6`` at ``v_mps`` over the driveline modes, and the mode chosen.

    Parameters
    ----------
    v_mps : vehicle speed [m/s]
    torque_nm : 6th-gear-equivalent torque ``T6`` [Nm] at the wheel, brakes included
    params : vehicle

    Returns
    -------
    (rate [kg/h], mode) : ``mode`` holds :class:`~ecocruise.model.DriveMode` values (int8): ``CUT`` at or
        below the cut point (zero fuel, brakes for the rest); between it and zero the cheaper of ``DRIVE`` (the
        bridge, :func:`fuel_rate_kg_h`) and ``NEUTRAL`` with the brakes (idle fuel, where
        :func:`neutral_available`); ``DRIVE`` above zero (the map). With the ideal coast model this is
        :func:`fuel_rate_kg_h` with ``CUT`` at ``T6 <= 0``.
    """
    t = np.asarray(torque_nm, dtype=float)
    v = np.asarray(v_mps, dtype=float)
    rate = np.asarray(fuel_rate_kg_h(v, t, params), dtype=float)
    t_cut = cut_torque_6th_nm(v, params)
    shape = np.broadcast_shapes(rate.shape, t.shape, t_cut.shape)
    mode = np.full(shape, DriveMode.DRIVE, dtype=np.int8)
    cut = np.broadcast_to(t <= t_cut, shape)
    mode[cut] = DriveMode.CUT
    idle = neutral_fuel_rate_kg_h(params)
    if np.isfinite(idle):
        neutral = np.broadcast_to((t <= 0.0) & (rate > idle), shape) & ~cut
        if neutral.any():
            rate = np.array(np.broadcast_to(rate, shape))
            rate[neutral] = idle
            mode[neutral] = DriveMode.NEUTRAL
    return np.broadcast_to(rate, shape), mode


def reengage_fuel_kg(v_mps: ArrayLike, params: VehicleParams, gear: int | None = None
                     ) -> np.ndarray:
    """Extra fuel [kg] of re-engaging a gear after a neutral coast at ``v_mps``, over idling for as long.

    Parameters
    ----------
    v_mps : vehicle speed [m/s] when the re-engagement starts
    params : vehicle (its ``Powertrain.neutral_reengage_s``, ``engine_inertia_kgm2``, ``idle_speed_rad_s`` and
        ``idle_fuel_kg_h``)
    gear : the gear engaged (1-based); top gear if None

    Returns
    -------
    np.ndarray
        ``R(V)`` [kg]; zero where the vehicle has no neutral (:func:`neutral_available`).

    Notes
    -----
    The plant's re-engagement (:class:`~ecocruise.plant.Plant`): for ``t_re = neutral_reengage_s`` the wheels
    still see no engine torque while the engine is raised, fuelled, from idle to the gear's synchronous speed
    ``w_sync = V i_g i_fd / r`` (at least idle), then the clutch closes. With that linear speed ramp the engine
    delivers ``T = J (w_sync - w_idle) / t_re`` to its own inertia; its fuel is the map
    (:func:`engine_fuel_rate_kg_h`) at the ramp's mean speed ``(w_idle + w_sync) / 2`` and that torque, times
    ``t_re``. A neutral coast is billed the idle rate over its whole time, so the extra over idling is that fuel
    less ``idle_fuel_kg_h * t_re``. The sign is kept: where the map's rate at the ramp point is below the idle
    rate (low speeds of a polynomial map) re-engaging burns less than idling would. Checked against the plant
    in ``tests/test_dp_coast.py``.
    """
    v = np.asarray(v_mps, dtype=float)
    if not neutral_available(params):
        return np.zeros(v.shape)
    pt = params.powertrain
    t_re = float(pt.neutral_reengage_s)
    w_idle = float(pt.idle_speed_rad_s)
    w_sync = np.maximum(engine_speed_rad_s(v, params, gear), w_idle)
    torque = pt.engine_inertia_kgm2 * (w_sync - w_idle) / t_re
    ramp = engine_fuel_rate_kg_h(0.5 * (w_idle + w_sync), torque, params)
    return (ramp - pt.idle_fuel_kg_h) * t_re / S_PER_H


def fuel_map_speed(v_mps: ArrayLike, params: VehicleParams) -> np.ndarray:
    """The speed coordinate of the vehicle's fuel map at top-gear vehicle speed ``v_mps`` [m/s].

    The paper's polynomial is written over the vehicle speed itself (returned unchanged); a measured map over
    the engine speed in top gear [rad/s] (:func:`engine_speed_rad_s`).
    """
    if params.fuel_map.speed_coordinate == PolynomialFuelMap.speed_coordinate:
        return np.asarray(v_mps, dtype=float)
    return engine_speed_rad_s(v_mps, params)


def peak_brake_efficiency(params: VehicleParams, lhv_j_per_kg: float | None = None) -> float:
    """Highest brake efficiency ``T omega / (mdot LHV)`` [-] of the fuel map below the full-load curve.

    Searched on a grid of engine speeds from idle to the rev limit (within a measured map's speed axis) and torques
    up to full load. ``lhv_j_per_kg``:
    the fuel's lower heating value [J/kg]; default the tabulated map's own, or 43.0 MJ/kg (gasoline, the plant's
    audit) for the polynomial.
    """
    fm = params.fuel_map
    pt = params.powertrain
    if lhv_j_per_kg is None:
        lhv_j_per_kg = fm.lower_heating_value_mj_per_kg * 1e6 if isinstance(fm, TabulatedFuelMap) else 43.0e6
    w_lo, w_hi = pt.idle_speed_rad_s, pt.max_speed_rad_s
    if isinstance(fm, TabulatedFuelMap):  # only where the map has data: beyond it the rates are extrapolations
        m_lo, m_hi = fm.speed_range_rad_s()
        w_lo, w_hi = max(w_lo, m_lo), min(w_hi, m_hi)
    w = np.linspace(w_lo, w_hi, 241)
    frac = np.linspace(0.01, 1.0, 200)
    ww = np.repeat(w[:, None], frac.size, axis=1)
    tt = full_load_torque_nm(w, params)[:, None] * frac[None, :]
    rate_kg_s = engine_fuel_rate_kg_h(ww, tt, params) / S_PER_H
    with np.errstate(divide="ignore", invalid="ignore"):
        eff = np.where(rate_kg_s > 0, ww * tt / (rate_kg_s * lhv_j_per_kg), 0.0)
    return float(np.max(eff))


def stage_fuel_kg(v_mps: ArrayLike, torque_nm: ArrayLike, params: VehicleParams,
                  ds_m: float = 30.0) -> np.ndarray:
    """Fuel burnt over one position step [kg]: ``ds * mdot(V, Te) / (3600 * V)`` (eq. 3b times ds)."""
    v = np.asarray(v_mps, dtype=float)
    return ds_m * fuel_rate_kg_h(v, torque_nm, params) / (S_PER_H * v)


def kinetic_energy_j(v_mps: ArrayLike, params: VehicleParams) -> np.ndarray:
    """Kinetic energy [J] of the vehicle at ``v_mps`` [m/s]: ``m V^2 / 2`` with the effective mass ``m``.

    ``m`` = ``Powertrain.mass_kg``, the paper's effective mass in 6th gear (rotating inertia included, the
    mass behind ``alpha0``), so that the energy is the one eq. 1 stores and returns.
    """
    v = np.asarray(v_mps, dtype=float)
    return 0.5 * params.powertrain.mass_kg * v * v


def marginal_fuel_kg_per_j(v_ref_mps: ArrayLike, params: VehicleParams) -> np.ndarray:
    """Marginal fuel per joule of wheel work in steady cruise on the flat at ``v_ref_mps`` [kg/J].

    The price at which kinetic energy is exchanged for fuel: a run that ends faster than it started has
    stored energy that it has not yet paid for, and one that ends slower has spent energy it did not burn.

    Notes
    -----
    In 6th gear the wheel force is ``m alpha0 Te`` (eq. 1), so the wheel power at speed ``V`` is
    ``P = m alpha0 Te V`` and ``dP/dTe = m alpha0 V``. The fuel map (eq. 2) gives
    ``d mdot/dTe = l2 + 2 l3 Te + l4 V`` [kg/h per Nm]. At the steady-cruise torque ``Te0(V)``
    (eq. 1 with a = 0 on the flat) the marginal fuel per joule at the wheel is

    ``k = (l2 + 2 l3 Te0 + l4 V) / (3600 m alpha0 V)``.

    For the paper's vehicle ``k`` = 55.2 g/MJ at 30 m/s and 53.8 g/MJ at 25 m/s. It is the slope of fuel
    against wheel work at the operating point every controller cruises about, so a small change of stored
    kinetic energy ``dE`` is worth ``k dE`` of fuel (:func:`ecocruise.control.simulate` books it as
    ``fuel_ke_kg``).
    """
    v = np.asarray(v_ref_mps, dtype=float)
    p = params
    t0 = equilibrium_torque_nm(v, 0.0, p)
    # A central difference of the package's fuel map rather than the polynomial's derivative, so that any
    # fuel map works; the map is smooth at the cruise torque and the difference is exact for a quadratic.
    h = 1e-2
    dmdot_dt = (fuel_rate_kg_h(v, t0 + h, p) - fuel_rate_kg_h(v, t0 - h, p)) / (2.0 * h)
    return dmdot_dt / (S_PER_H * p.powertrain.mass_kg * p.alpha0 * v)


# ---------------------------------------------------------------------------------------------------
# Engine maps over engine speed (for the plant)
# ---------------------------------------------------------------------------------------------------

def engine_speed_rad_s(v_mps: ArrayLike, params: VehicleParams,
                       gear: int | None = None) -> np.ndarray:
    """Engine speed [rad/s] at vehicle speed ``v_mps`` with the clutch locked in ``gear`` (1-based; top if None)."""
    pt = params.powertrain
    g = pt.n_gears if gear is None else gear
    if not 1 <= g <= pt.n_gears:
        raise ValueError(f"gear must be in 1..{pt.n_gears}, got {gear}")
    ratio = pt.gear_ratios[g - 1] * pt.final_drive
    return np.asarray(v_mps, dtype=float) * ratio / pt.wheel_radius_m


def vehicle_speed_from_engine_mps(omega_e_rad_s: ArrayLike, params: VehicleParams) -> np.ndarray:
    """The 6th-gear vehicle speed [m/s] that corresponds to engine speed ``omega_e_rad_s`` [rad/s]."""
    return np.asarray(omega_e_rad_s, dtype=float) * params.powertrain.wheel_radius_m / params.powertrain.top_gear_ratio


def engine_fuel_rate_kg_h(omega_e_rad_s: ArrayLike, torque_nm: ArrayLike,
                          params: VehicleParams) -> np.ndarray:
    """Engine fuel map over engine speed [rad/s] and engine torque [Nm] -> [kg/h], with the vehicle's coast model.

    Notes
    -----
    The paper's eq. 2 is written over vehicle speed in 6th gear; the engine map follows by substituting
    ``V = omega_e * r / (i6 * i_fd)``, so every gear uses the same engine map and a downshift changes the
    fuel rate only through the engine's operating point. A measured map is written over engine speed already.
    At ``T <= 0`` (honest coast model): zero at or below the motoring torque ``T_mot(omega)`` (the injection
    cut) and the straight bridge to the map's ``T = 0+`` rate between (:mod:`ecocruise.model`); with the
    ideal coast model nothing.
    """
    fm = params.fuel_map
    w = np.asarray(omega_e_rad_s, dtype=float)

    def _map(w_: np.ndarray, t_: ArrayLike) -> np.ndarray:
        if fm.speed_coordinate == PolynomialFuelMap.speed_coordinate:
            return fm.rate_kg_h(vehicle_speed_from_engine_mps(w_, params), t_)
        return fm.rate_kg_h(w_, t_)

    rate = _map(w, torque_nm)
    if not params.coast_model.fuelled_bridge:
        return rate
    return _with_bridge(rate, w, torque_nm, lambda w_: motoring_torque_nm(w_, params),
                        lambda w_: _map(w_, _T_ZERO_PLUS))


def full_load_torque_nm(omega_e_rad_s: ArrayLike, params: VehicleParams) -> np.ndarray:
    """Full-load (wide-open throttle) engine torque [Nm] at engine speed [rad/s], linear in the table."""
    pt = params.powertrain
    return np.interp(np.asarray(omega_e_rad_s, dtype=float), rpm_to_rad_s(np.asarray(pt.full_load_rpm)),
                     np.asarray(pt.full_load_nm))


def zero_load_fuel_rate_kg_h(omega_e_rad_s: ArrayLike, params: VehicleParams) -> np.ndarray:
    """The fuel map's zero-load rate [kg/h] at engine speed [rad/s]: its limit from above, ``mdot(omega, 0+)``,
    the least fuel that keeps the engine running in gear (the upper end of the coast model's bridge)."""
    return engine_fuel_rate_kg_h(omega_e_rad_s, _T_ZERO_PLUS, params)


def motoring_torque_nm(omega_e_rad_s: ArrayLike, params: VehicleParams) -> np.ndarray:
    """Motoring (fuel cut, closed throttle) engine torque [Nm], negative: ``-(c0 + c1*omega + c2*omega^2)``."""
    pt = params.powertrain
    w = np.maximum(np.asarray(omega_e_rad_s, dtype=float), 0.0)
    return -(pt.motoring_nm_at_idle + pt.motoring_nm_per_rad_s * w + pt.motoring_nm_per_rad_s2 * w * w)


# ---------------------------------------------------------------------------------------------------
# Linearization for the LMPC (paper section 3, eq. 6a)
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LinearModel:
    """Linear space-domain model and linear fuel fit around a cruise point.

    Attributes
    ----------
    v0_mps, torque0_nm
        Linearization point: speed [m/s] and the flat-road 6th-gear equilibrium torque there [Nm].
    ds_m
        Position step [m].
    a, b1, b2
        Eq. 6a in deviations: ``dV(k+1) = a*dV(k) + b1*dT(k) + b2*phi(k)``; a [-], b1 [m/s/Nm], b2 [m/s].
    c0, c1, c2
        Linear fuel fit ``mf* = c0 + c1*dV + c2*dT`` of the absolute fuel rate: c0 [kg/h], c1 [kg/h per m/s],
        c2 [kg/h per Nm].
    fit_rmse_kg_h
        Root-mean-square error of the fuel fit over its region [kg/h].
    fit_speed_range_mps, fit_torque_range_nm
        The operating region the fuel fit was made over.
    """

    v0_mps: float
    torque0_nm: float
    ds_m: float
    a: float
    b1: float
    b2: float
    c0: float
    c1: float
    c2: float
    fit_rmse_kg_h: float
    fit_speed_range_mps: tuple[float, float]
    fit_torque_range_nm: tuple[float, float]

    def step(self, dv_mps: ArrayLike, dtorque_nm: ArrayLike, grade: ArrayLike) -> np.ndarray:
        """Next speed deviation [m/s] of eq. 6a."""
        return (self.a * np.asarray(dv_mps, dtype=float) + self.b1 * np.asarray(dtorque_nm, dtype=float)
                + self.b2 * np.asarray(grade, dtype=float))

    def fuel_kg_h(self, dv_mps: ArrayLike, dtorque_nm: ArrayLike) -> np.ndarray:
        """Linear fuel-rate fit [kg/h] in deviation variables."""
        return self.c0 + self.c1 * np.asarray(dv_mps, dtype=float) + self.c2 * np.asarray(dtorque_nm, dtype=float)


def linearize(params: VehicleParams, v0_mps: float, ds_m: float = 30.0,
              fit_speed_halfwidth_mps: float = 3.0,
              fit_torque_range_nm: tuple[float, float] | None = None,
              n_fit: int = 41) -> LinearModel:
    """Linearize the space-domain model at ``v0_mps`` and fit the fuel map linearly (paper section 3).

    Parameters
    ----------
    params : vehicle coefficients
    v0_mps : linearization speed [m/s], normally the set point Vref
    ds_m : position step [m]
    fit_speed_halfwidth_mps : the fuel fit covers ``v0 +- halfwidth`` [m/s] (the MPC's default speed band)
    fit_torque_range_nm : torque range of the fit [Nm]; default ``(0.05*Tpk, Tpk)`` with Tpk the peak
        engine torque, i.e. the fuelled part of the map where a cruising engine operates
    n_fit : grid points per axis for the least-squares fit

    Returns
    -------
    LinearModel

    Notes
    -----
    With ``f(V, T, phi) = V + ds*(a0*T/V - a1*phi/V - a2/V - a3 - a4*V)`` (eq. 3a, explicit Euler) and the
    flat-road equilibrium ``T0 = (a2 + a3*V0 + a4*V0^2)/a0``, the Jacobian at ``(V0, T0, 0)`` gives eq. 6a:
    ``A = 1 + ds*(-a0*T0/V0^2 + a2/V0^2 - a4)``, ``B1 = ds*a0/V0``, ``B2 = -ds*a1/V0``. Because
    ``f(V0, T0, 0) = V0`` the model needs no affine term in deviations. The fuel fit
    ``mf* = c0 + c1*dV + c2*dT`` is the least-squares plane through eq. 2 on a uniform grid over the region.
    """
    _finite_positive("v0_mps", v0_mps)
    _finite_positive("ds_m", ds_m)
    if n_fit < 2:
        raise ValueError("n_fit must be >= 2")
    p = params
    t0 = float(equilibrium_torque_nm(v0_mps, 0.0, p))
    a = 1.0 + ds_m * (-p.alpha0 * t0 / v0_mps**2 + p.alpha2 / v0_mps**2 - p.alpha4)
    b1 = ds_m * p.alpha0 / v0_mps
    b2 = -ds_m * p.alpha1 / v0_mps

    tpk = p.powertrain.peak_torque_nm
    t_lo, t_hi = fit_torque_range_nm if fit_torque_range_nm is not None else (0.05 * tpk, tpk)
    if not t_hi > t_lo > 0:
        raise ValueError(f"fit_torque_range_nm must satisfy 0 < low < high (fuelled region), got {(t_lo, t_hi)}")
    v_lo = max(v0_mps - fit_speed_halfwidth_mps, 0.5)
    v_hi = v0_mps + fit_speed_halfwidth_mps
    vv, tt = np.meshgrid(np.linspace(v_lo, v_hi, n_fit), np.linspace(t_lo, t_hi, n_fit))
    y = fuel_rate_kg_h(vv, tt, p).ravel()
    design = np.column_stack([np.ones(y.size), (vv - v0_mps).ravel(), (tt - t0).ravel()])
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    rmse = float(np.sqrt(np.mean((design @ coef - y) ** 2)))
    return LinearModel(v0_mps=float(v0_mps), torque0_nm=t0, ds_m=float(ds_m), a=float(a), b1=float(b1),
                       b2=float(b2), c0=float(coef[0]), c1=float(coef[1]), c2=float(coef[2]),
                       fit_rmse_kg_h=rmse, fit_speed_range_mps=(v_lo, v_hi), fit_torque_range_nm=(t_lo, t_hi))
