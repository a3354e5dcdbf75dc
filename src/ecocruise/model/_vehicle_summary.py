"""Steady cruise and a vehicle's summary: what it burns holding a constant speed, and the figures that identify it.

The fuel of steady cruise is taken in the gear the plant's shift schedule keeps at that speed and load
(:func:`~ecocruise.model.scheduled_fuel_rate_kg_h`); :func:`summarize_vehicle` gathers a vehicle's
coefficients, driveline, fuel map, peak brake efficiency, steady-cruise economy and coasting physics (idle fuel
rate, neutral permission, the coast model, the in-gear cut torque and the coast decelerations,
:func:`coast_figures`) in one record (what ``ecocruise vehicle`` prints and the report's header names).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ._fuel_map import TabulatedFuelMap
from ._gears import gear_for_force, scheduled_fuel_rate_kg_h
from ._units import GASOLINE_DENSITY_KG_PER_L, MILE_M, S_PER_H, US_GALLON_L
from ._vehicle import (
    VehicleParams,
    _finite_positive,
    acceleration_mps2,
    cut_torque_6th_nm,
    equilibrium_torque_nm,
    neutral_available,
    peak_brake_efficiency,
)

__all__ = ["steady_cruise_fuel_rate_kg_h", "CruiseEconomy", "steady_cruise_economy", "CoastFigures",
           "coast_figures", "VehicleSummary", "summarize_vehicle"]

#: Cruise speeds of the default economy figures [m/s].
_CRUISE_SPEEDS_MPS = (20.0, 25.0, 30.0)


def steady_cruise_fuel_rate_kg_h(v_mps: ArrayLike, params: VehicleParams,
                                 grade: ArrayLike = 0.0) -> np.ndarray:
    """Fuel rate [kg/h] of holding speed ``v_mps`` [m/s] on the constant ``grade`` [rise/run].

    Parameters
    ----------
    v_mps : vehicle speed [m/s]
    params : vehicle coefficients and powertrain
    grade : road grade [rise/run], broadcast against ``v_mps``

    Returns
    -------
    numpy.ndarray
        :func:`scheduled_fuel_rate_kg_h` at the equilibrium torque :func:`equilibrium_torque_nm` [kg/h]: the
        wheel force that holds the speed, delivered in the gear the plant's shift schedule holds for it. Where
        that is top gear this is eq. 2 exactly (the paper's cruise in 6th).
    """
    v = np.asarray(v_mps, dtype=float)
    return scheduled_fuel_rate_kg_h(v, equilibrium_torque_nm(v, grade, params), params)


@dataclass(frozen=True)
class CruiseEconomy:
    """Steady cruise at one speed on a constant grade.

    Attributes
    ----------
    speed_mps : vehicle speed [m/s]
    torque_nm : equilibrium 6th-gear-equivalent torque ``T6`` [Nm] (eq. 1 with a = 0)
    gear : the gear the shift schedule holds (1-based)
    engine_speed_rpm : locked engine speed in that gear [rpm] (the converter taken as locked)
    fuel_rate_kg_h : fuel mass flow [kg/h]
    fuel_kg_per_100km : fuel mass per distance [kg/100 km]
    l_per_100km : fuel volume per distance [L/100 km]
    mpg : fuel economy [US miles per gallon]
    engine_torque_nm : engine torque in that gear, ``T6 i6 / i_g`` [Nm]
    grade : road grade [rise/run]
    """

    speed_mps: float
    torque_nm: float
    gear: int
    engine_speed_rpm: float
    fuel_rate_kg_h: float
    fuel_kg_per_100km: float
    l_per_100km: float
    mpg: float
    engine_torque_nm: float
    grade: float = 0.0

    def to_json(self) -> dict[str, float | int]:
        """The record as a JSON-ready dict (plain floats and an int)."""
        return {"speed_mps": self.speed_mps, "torque_nm": self.torque_nm, "gear": self.gear,
                "engine_speed_rpm": self.engine_speed_rpm, "fuel_rate_kg_h": self.fuel_rate_kg_h,
                "fuel_kg_per_100km": self.fuel_kg_per_100km, "l_per_100km": self.l_per_100km, "mpg": self.mpg,
                "engine_torque_nm": self.engine_torque_nm, "grade": self.grade}


def _fuel_density_kg_per_l(params: VehicleParams, density_kg_per_l: float | None) -> float:
    """The fuel density [kg/L] for volume figures: the override, the tabulated map's own, or the package's."""
    if density_kg_per_l is not None:
        _finite_positive("density_kg_per_l", density_kg_per_l)
        return float(density_kg_per_l)
    fm = params.fuel_map
    if isinstance(fm, TabulatedFuelMap):
        return float(fm.fuel_density_kg_per_l)
    # The density of units.mpg_us and units.l_per_100km, so that these figures agree with the rest of the package.
    return GASOLINE_DENSITY_KG_PER_L


def steady_cruise_economy(params: VehicleParams,
                          speeds_mps: ArrayLike = _CRUISE_SPEEDS_MPS,
                          density_kg_per_l: float | None = None, grade: float = 0.0) -> list[CruiseEconomy]:
    """Steady-cruise fuel economy at each of ``speeds_mps`` [m/s] on the constant ``grade`` [rise/run].

    Parameters
    ----------
    params : vehicle coefficients and powertrain
    speeds_mps : cruise speeds [m/s], each finite and positive
    density_kg_per_l : fuel density for the volume figures [kg/L]; None: the tabulated map's
        ``fuel_density_kg_per_l``, or for the paper's polynomial the package's gasoline density
        (:data:`ecocruise.model.GASOLINE_DENSITY_KG_PER_L`, that of :func:`ecocruise.model.mpg_us`)
    grade : road grade [rise/run]

    Returns
    -------
    list of CruiseEconomy
        One per speed, in the order given.

    Notes
    -----
    The fuel rate is :func:`steady_cruise_fuel_rate_kg_h`; fuel per distance ``mdot / V``. The paper's vehicle
    gives 63.9, 53.8 and 41.8 mpg at 21.6, 25 and 30 m/s on the flat, all in 6th gear. A speed the vehicle
    cannot hold on the grade (:func:`max_sustained_speed_mps`) gets the figures of the gear
    :func:`gear_for_force` falls back to, which no steady cruise reaches.
    """
    v = np.atleast_1d(np.asarray(speeds_mps, dtype=float))
    if v.ndim != 1 or v.size == 0 or np.any(~np.isfinite(v)) or np.any(v <= 0):
        raise ValueError(f"speeds_mps must be finite positive speeds, got {speeds_mps!r}")
    if not np.isfinite(grade):
        raise ValueError(f"grade must be finite, got {grade!r}")
    density = _fuel_density_kg_per_l(params, density_kg_per_l)
    pt = params.powertrain
    t6 = equilibrium_torque_nm(v, grade, params)
    gear = gear_for_force(v, t6, params)
    rate = scheduled_fuel_rate_kg_h(v, t6, params)
    ratio = np.asarray(pt.gear_ratios, dtype=float)[gear - 1]
    w = v * ratio * pt.final_drive / pt.wheel_radius_m
    kg_per_100km = rate / (S_PER_H * v) * 1e5
    l_100 = kg_per_100km / density
    with np.errstate(divide="ignore"):
        mpg = np.where(l_100 > 0, (1e5 / MILE_M) / (l_100 / US_GALLON_L), np.inf)
    return [CruiseEconomy(speed_mps=float(v[i]), torque_nm=float(t6[i]), gear=int(gear[i]),
                          engine_speed_rpm=float(w[i] * 30.0 / np.pi), fuel_rate_kg_h=float(rate[i]),
                          fuel_kg_per_100km=float(kg_per_100km[i]), l_per_100km=float(l_100[i]),
                          mpg=float(mpg[i]), engine_torque_nm=float(t6[i] * pt.gear_ratios[-1] / ratio[i]),
                          grade=float(grade))
            for i in range(v.size)]


@dataclass(frozen=True)
class CoastFigures:
    """How the vehicle coasts at one speed on the flat, pedal off, in gear with the injection cut and in neutral.

    Attributes
    ----------
    speed_mps : vehicle speed [m/s]
    cut_torque_nm : the in-gear cut point ``T6_cut`` [Nm] (:func:`~ecocruise.model.cut_torque_6th_nm`; the
        engine's motoring torque seen at the wheel, 6th-gear equivalent; 0 with the ideal coast model)
    cut_deceleration_mps2 : deceleration in gear with the injection cut [m/s^2], positive when slowing: road load
        plus engine braking, ``-a(V, T6_cut, 0)`` (eq. 1)
    neutral_deceleration_mps2 : deceleration in neutral [m/s^2], positive when slowing: the road load alone,
        ``-a(V, 0, 0)`` (the physics of an open driveline, given whether or not the vehicle and the coast model
        offer neutral)
    """

    speed_mps: float
    cut_torque_nm: float
    cut_deceleration_mps2: float
    neutral_deceleration_mps2: float

    def to_json(self) -> dict[str, float]:
        """The record as a JSON-ready dict of plain floats."""
        return {"speed_mps": self.speed_mps, "cut_torque_nm": self.cut_torque_nm,
                "cut_deceleration_mps2": self.cut_deceleration_mps2,
                "neutral_deceleration_mps2": self.neutral_deceleration_mps2}


def coast_figures(params: VehicleParams,
                  speeds_mps: ArrayLike = _CRUISE_SPEEDS_MPS) -> list[CoastFigures]:
    """The cut torque and the coast decelerations on the flat at each of ``speeds_mps`` [m/s], with the vehicle's
    coast model (``params.coast_model``).

    Parameters
    ----------
    params : vehicle coefficients, powertrain and coast model
    speeds_mps : speeds [m/s], each finite and positive

    Returns
    -------
    list of CoastFigures
        One per speed, in the order given. The in-gear coast brakes harder than the neutral one by the engine
        braking ``alpha0 |T6_cut|`` (none with the ideal coast model, where the two are equal).
    """
    v = np.atleast_1d(np.asarray(speeds_mps, dtype=float))
    if v.ndim != 1 or v.size == 0 or np.any(~np.isfinite(v)) or np.any(v <= 0):
        raise ValueError(f"speeds_mps must be finite positive speeds, got {speeds_mps!r}")
    t_cut = cut_torque_6th_nm(v, params)
    cut = -acceleration_mps2(v, t_cut, 0.0, params)
    neutral = -acceleration_mps2(v, 0.0, 0.0, params)
    return [CoastFigures(speed_mps=float(v[i]), cut_torque_nm=float(t_cut[i]), cut_deceleration_mps2=float(cut[i]),
                         neutral_deceleration_mps2=float(neutral[i])) for i in range(v.size)]


@dataclass(frozen=True)
class VehicleSummary:
    """The figures that identify a vehicle: coefficients, driveline, fuel map and steady-cruise economy.

    Attributes
    ----------
    name : the vehicle's name
    mass_kg : effective mass in top gear [kg] (``Powertrain.mass_kg``)
    alphas : eq. 1 coefficients ``(alpha0, .., alpha4)`` [1/(kg m), m/s^2, m/s^2, 1/s, 1/m]
    gear_ratios : transmission ratios, 1st to top [-]
    final_drive : final-drive ratio [-]
    wheel_radius_m : rolling radius [m]
    fuel_map_kind : ``"polynomial"`` (the paper's eq. 2) or ``"tabulated"`` (a measured map)
    fuel_map_source : the tabulated map's attribution; None for the polynomial
    peak_torque_nm : maximum of the full-load curve [Nm]
    peak_brake_efficiency : :func:`peak_brake_efficiency` [-]
    fuel_density_kg_per_l : the density behind the volume figures [kg/L]
    cruise : steady-cruise economy on the flat (:func:`steady_cruise_economy`)
    coast_model : the name of the vehicle's coast model (``"honest"`` or ``"ideal"``, :mod:`ecocruise.model`)
    idle_fuel_kg_h : fuel rate of the warm engine idling [kg/h], what a neutral coast burns
    neutral_coasting : the vehicle's driveline may open to coast in neutral (``Powertrain.neutral_coasting``)
    neutral_available : neutral coasting is offered: the vehicle allows it and the coast model has it
    neutral_reengage_s : time to re-engage a gear after a neutral coast [s]
    coast : the cut torque and the coast decelerations on the flat at the cruise speeds (:func:`coast_figures`)
    """

    name: str
    mass_kg: float
    alphas: tuple[float, float, float, float, float]
    gear_ratios: tuple[float, ...]
    final_drive: float
    wheel_radius_m: float
    fuel_map_kind: str
    fuel_map_source: str | None
    peak_torque_nm: float
    peak_brake_efficiency: float
    fuel_density_kg_per_l: float
    cruise: tuple[CruiseEconomy, ...]
    coast_model: str = "honest"
    idle_fuel_kg_h: float = 0.5
    neutral_coasting: bool = True
    neutral_available: bool = True
    neutral_reengage_s: float = 0.5
    coast: tuple[CoastFigures, ...] = ()

    def to_json(self) -> dict[str, object]:
        """The summary as a JSON-ready dict: plain floats, ints, strings, lists and None."""
        return {"name": self.name, "mass_kg": self.mass_kg, "alphas": list(self.alphas),
                "gear_ratios": list(self.gear_ratios), "final_drive": self.final_drive,
                "wheel_radius_m": self.wheel_radius_m, "fuel_map_kind": self.fuel_map_kind,
                "fuel_map_source": self.fuel_map_source, "peak_torque_nm": self.peak_torque_nm,
                "peak_brake_efficiency": self.peak_brake_efficiency,
                "fuel_density_kg_per_l": self.fuel_density_kg_per_l,
                "cruise": [c.to_json() for c in self.cruise], "coast_model": self.coast_model,
                "idle_fuel_kg_h": self.idle_fuel_kg_h, "neutral_coasting": self.neutral_coasting,
                "neutral_available": self.neutral_available, "neutral_reengage_s": self.neutral_reengage_s,
                "coast": [c.to_json() for c in self.coast]}


def summarize_vehicle(params: VehicleParams,
                      speeds_mps: ArrayLike = _CRUISE_SPEEDS_MPS) -> VehicleSummary:
    """Summarize ``params``: its coefficients, driveline, fuel map, flat-road cruise economy and coasting physics at
    ``speeds_mps``.

    Parameters
    ----------
    params : vehicle coefficients, powertrain and coast model
    speeds_mps : cruise speeds of the economy and coast figures [m/s]

    Returns
    -------
    VehicleSummary
    """
    pt = params.powertrain
    fm = params.fuel_map
    return VehicleSummary(
        name=params.name, mass_kg=float(pt.mass_kg),
        alphas=tuple(float(getattr(params, f"alpha{i}")) for i in range(5)),
        gear_ratios=tuple(float(g) for g in pt.gear_ratios), final_drive=float(pt.final_drive),
        wheel_radius_m=float(pt.wheel_radius_m), fuel_map_kind=str(fm.kind),
        fuel_map_source=fm.source if isinstance(fm, TabulatedFuelMap) else None,
        peak_torque_nm=pt.peak_torque_nm, peak_brake_efficiency=peak_brake_efficiency(params),
        fuel_density_kg_per_l=_fuel_density_kg_per_l(params, None),
        cruise=tuple(steady_cruise_economy(params, speeds_mps)), coast_model=params.coast_model.name,
        idle_fuel_kg_h=float(pt.idle_fuel_kg_h), neutral_coasting=bool(pt.neutral_coasting),
        neutral_available=neutral_available(params), neutral_reengage_s=float(pt.neutral_reengage_s),
        coast=tuple(coast_figures(params, speeds_mps)))
