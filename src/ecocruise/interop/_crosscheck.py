"""Independent fuel cross-check of ecocruise's runs with NREL FASTSim 3 (a second, unrelated fuel model).

ecocruise books fuel with one map (:func:`~ecocruise.model.fuel_rate_kg_h`, inside the gear-shifting plant).
A saving measured on that map may be a property of the map. This module drives the *same speed traces*
(time, speed, position of a :class:`~ecocruise.control.SimResult` or of the trajectory CSV that
``ecocruise simulate --out DIR`` writes) through FASTSim 3's conventional vehicle on the same road grade and
compares the fuel, the savings against PI and the ranking of the controllers under both models.

FASTSim is an optional dependency, imported lazily: ``pip install -e ".[fastsim]"`` (``fastsim>=3.1``,
Apache-2.0, runs offline). The vehicle is FASTSim's "2016 FORD Escape 4cyl 2WD", read by path from
``shared/fastsim/2016_FORD_Escape_4cyl_2WD_f3.yaml`` (see :func:`default_vehicle_path`); it is not shipped
with the package.

How a trace is driven (:func:`fastsim_fuel`)
--------------------------------------------
* **Lead-in.** FASTSim starts at rest. A flat lead-in accelerates at ``lead_in_accel_mps2`` (1 m/s^2, in
  1-s steps) to the trace's first speed and holds it ``lead_in_hold_s`` (10 s) so that the engine's power
  ramp settles; its fuel, distance and time are subtracted (and reported).
* **Time steps.** Then FASTSim steps from trace point to trace point (about 1.2 s per 30-m segment at
  25 m/s): it sees the speed at every segment boundary, piecewise linear in time between them.
* **Grade.** FASTSim 3.1 books the ascent power as ``m g_F grade v_mean`` over a step of ``dt`` (``v_mean``
  the mean of the step's start and end speeds, ``g_F = 9.8`` m/s^2, no ``sin(atan(.))``), so the distance
  it covers in step ``i`` is ``d_i = v_mean_i dt_i``. The grade of step ``i`` is the road's elevation change
  between the trace's positions, ``dh_i = h(s_i) - h(s_{i-1})``, over that distance: ``grade_i = dh_i / d_i``.
  FASTSim then climbs exactly the road's net elevation change (the segment's own grade would not: ``d_i``
  differs from 30 m wherever the speed is not linear in time). :class:`AscentCheck` compares FASTSim's
  ascent energy with ``m g_F (h_end - h_start)``; a mismatch beyond ``ascent_tol_j`` raises.
* **Power ramp and trace misses.** FASTSim limits the rise of the engine power by ``pwr_ramp_lag_seconds``;
  the database's 6 s made FASTSim miss a DP trace by 0.035 m/s and mis-book the climb (ascent -0.16 MJ
  instead of -1.91 MJ on rp1), so the vehicle is used with a 1 s ramp (the shared file has 1 s;
  :func:`shipped_vehicle` sets and records it). FASTSim runs with its ``AllowChecked`` trace-miss option
  and a speed tolerance of ``trace_miss_tol_mps`` (0.01 m/s); a larger miss raises :class:`TraceMissError`,
  and the achieved speeds are checked again afterwards.
* **Fuel.** FASTSim's fuel energy [J] divided by :data:`FASTSIM_LHV_J_PER_KG` = 43.2 MJ/kg, the lower heating
  value of FASTSim's own gasoline (the vehicle file's ``specific_energy_joules_per_kilogram``; ecocruise's
  plant uses 43.0 MJ/kg only for its energy audit, its fuel map is in kg). With it and ecocruise's
  0.745 kg/L the shipped Escape gives 48.9 / 44.0 / 35.2 mpg in steady cruise at 21.6 / 25 / 30 m/s.

The matched vehicle (:func:`matched_vehicle`)
---------------------------------------------
The shipped Escape is lighter than ecocruise's (1894 kg with 0.815 kg m^2 per wheel vs an effective
2000 kg), has its own road load and no fuel cut. The matched variant keeps FASTSim's engine (efficiency
over output power fraction, 125 kW, 700 W auxiliary load) and transmission (0.92) and takes ecocruise's
body: mass ``Powertrain.mass_kg`` (the effective mass, so no wheel inertia), rolling and drag coefficients
fitted by least squares to :func:`ecocruise.plant.road_load_forces_n` over 20-34 m/s (FASTSim has no
linear term: the fit is within 0.7 %), and FASTSim's deceleration fuel cut on, like ecocruise's
``T <= 0`` cut. Only the fuel model then differs; it gives 44.7 / 39.9 / 32.2 mpg at 21.6 / 25 / 30 m/s.

Comparison (:func:`crosscheck`)
-------------------------------
Both models' fuel is kinetic-energy corrected (:mod:`ecocruise.control`): ecocruise's with its own
``k``; FASTSim's with its own marginal fuel per wheel joule in steady cruise at the set point, measured in
FASTSim (a +-0.5 % grade probe), and its kinetic mass. Savings are against PI at the same set point ("as
run") and against a PI line fitted in each model's fuel (:func:`ecocruise.evaluation.fit_pi_line`, "at
equal speed"); the two models' orderings are compared with Kendall's tau.

FASTSim itself (the lazy import, the vehicle file, the shipped and matched vehicles, one cycle run) is in
:mod:`ecocruise.interop`; this module holds the speed traces, the run of one trace and the
comparison of a set of runs, and re-exports every public name of the other.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..control import DEFAULT_EVAL_MARGIN_M, SimResult, ke_corrected_fuel_kg
from ..evaluation import PILine, RoadExperiment, fit_pi_line, saving_pct
from ..model import FORD_ESCAPE_2015, Road, VehicleParams
from ._crosscheck_fastsim import (
    FASTSIM_LHV_J_PER_KG,
    VEHICLE_FILE_NAME,
    VEHICLE_PATH_ENV,
    FastsimVehicle,
    RoadLoadFit,
    TraceMissError,
    _lead_in,
    _run_cycle,
    default_vehicle_path,
    fastsim_marginal_fuel_kg_per_j,
    fastsim_version,
    fit_road_load,
    import_fastsim,
    matched_vehicle,
    shipped_vehicle,
)

__all__ = [
    "FASTSIM_LHV_J_PER_KG", "FASTSIM_GRAVITY_MPS2", "VEHICLE_FILE_NAME", "VEHICLE_PATH_ENV",
    "TraceMissError", "AscentMismatchError", "fastsim_crosschecks",
    "default_vehicle_path", "import_fastsim", "fastsim_version",
    "RoadLoadFit", "FastsimVehicle", "shipped_vehicle", "matched_vehicle", "fit_road_load",
    "SpeedTrace", "as_trace", "AscentCheck", "FastsimRun", "fastsim_fuel", "fastsim_marginal_fuel_kg_per_j",
    "CrossCheckRow", "CrossCheck", "crosscheck",
]

#: Gravitational acceleration of FASTSim 3.1's ascent and rolling forces [m/s^2] (measured: 0.196 W per kg,
#: per m/s and per 2 % grade).
FASTSIM_GRAVITY_MPS2 = 9.8


class AscentMismatchError(RuntimeError):
    """FASTSim's ascent energy disagrees with ``m g dh`` of the road (the grade was mis-booked)."""


# Speed traces
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class SpeedTrace:
    """A run's speed trace over its evaluated stretch, with ecocruise's fuel for it.

    Attributes
    ----------
    controller : the controller's name (``SimResult.controller``, or the CLI kind of a CSV, e.g. "pi")
    road_name : the road's name
    v_ref_mps : the set point [m/s]
    position_m, time_s, v_mps : position [m], time [s] and speed [m/s] at the grid points of the evaluated
        stretch (``n_eval + 1`` of them, from the start of the road)
    ecocruise_fuel_kg, ecocruise_fuel_ke_kg : ecocruise's fuel and kinetic-energy-corrected fuel over it [kg]
    source : "SimResult" or the CSV path
    """

    controller: str
    road_name: str
    v_ref_mps: float
    position_m: np.ndarray
    time_s: np.ndarray
    v_mps: np.ndarray
    ecocruise_fuel_kg: float
    ecocruise_fuel_ke_kg: float
    source: str = "SimResult"

    def __post_init__(self) -> None:
        arrays = {}
        for name in ("position_m", "time_s", "v_mps"):
            a = np.array(getattr(self, name), dtype=float).ravel()
            a.setflags(write=False)
            arrays[name] = a
            object.__setattr__(self, name, a)
        n = arrays["time_s"].size
        if n < 2 or any(a.size != n for a in arrays.values()):
            raise ValueError("a speed trace needs at least two points of equal-length position, time and speed")
        if not all(np.all(np.isfinite(a)) for a in arrays.values()):
            raise ValueError("the speed trace contains NaN or infinite values")
        if np.any(np.diff(arrays["time_s"]) <= 0) or np.any(np.diff(arrays["position_m"]) <= 0):
            raise ValueError("the speed trace's time and position must increase")
        if np.any(arrays["v_mps"] <= 0):
            raise ValueError("the speed trace must stay above 0 m/s (a cruise)")
        if not (math.isfinite(self.v_ref_mps) and self.v_ref_mps > 0):
            raise ValueError(f"v_ref_mps must be positive, got {self.v_ref_mps!r}")

    @property
    def label(self) -> str:
        """``"controller @ v_ref m/s"``."""
        return f"{self.controller} @ {self.v_ref_mps:g} m/s"

    @property
    def distance_m(self) -> float:
        """Length of the stretch [m]."""
        return float(self.position_m[-1] - self.position_m[0])

    @property
    def duration_s(self) -> float:
        """Time over the stretch [s]."""
        return float(self.time_s[-1] - self.time_s[0])

    @property
    def avg_speed_mps(self) -> float:
        """Average speed over the stretch [m/s]."""
        return self.distance_m / self.duration_s

    @classmethod
    def from_sim_result(cls, res: SimResult) -> SpeedTrace:
        """The evaluated stretch of a :class:`~ecocruise.control.SimResult` (``n_eval`` segments)."""
        e = slice(0, res.n_eval + 1)
        return cls(controller=res.controller, road_name=res.road_name, v_ref_mps=res.v_ref_mps,
                   position_m=res.position_m[e], time_s=res.time_s[e], v_mps=res.v_mps[e],
                   ecocruise_fuel_kg=res.metrics.fuel_kg, ecocruise_fuel_ke_kg=res.metrics.fuel_ke_kg)

    @classmethod
    def from_csv(cls, path: str | os.PathLike[str], v_ref_mps: float, controller: str | None = None,
                 road_name: str | None = None, eval_margin_m: float = DEFAULT_EVAL_MARGIN_M,
                 params: VehicleParams = FORD_ESCAPE_2015) -> SpeedTrace:
        """Read the trajectory CSV of ``ecocruise simulate --out DIR``
        (:func:`ecocruise.evaluation.simulation_columns`).

        Parameters
        ----------
        path : the CSV (columns ``position_m``, ``time_s``, ``v_mps``, ``fuel_kg_cum`` at least)
        v_ref_mps : the run's set point [m/s] (the CSV does not carry it; the kinetic-energy correction needs it)
        controller, road_name : default from the file name ``sim_<road>_<controller>.csv``, else the stem
        eval_margin_m : the run's evaluation margin [m] (``simulate``'s default, 3 km): the stretch is the
            first ``n - round(margin / ds)`` segments, as in :func:`~ecocruise.control.simulate`
        params : ecocruise's vehicle, for the kinetic-energy correction (the default plant's)
        """
        path = Path(path)
        with path.open() as fh:
            header = fh.readline().strip().split(",")
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        cols = {name: data[:, j] for j, name in enumerate(header)}
        missing = {"position_m", "time_s", "v_mps", "fuel_kg_cum"} - set(cols)
        if missing:
            raise ValueError(f"{path}: not an ecocruise trajectory CSV, missing column(s) {sorted(missing)}")
        pos = cols["position_m"]
        n = pos.size - 1
        if n < 1:
            raise ValueError(f"{path}: needs at least two rows")
        ds = float(pos[1] - pos[0])
        n_eval = n - int(round(eval_margin_m / ds))
        if n_eval < 1:
            raise ValueError(f"{path}: {n * ds:.0f} m is shorter than the evaluation margin of {eval_margin_m:.0f} m")
        stem = path.stem
        parts = stem.split("_")
        if parts[0] == "sim" and len(parts) >= 3:
            ctrl_default, road_default = parts[-1], "_".join(parts[1:-1])
        else:
            ctrl_default, road_default = stem, stem
        e = slice(0, n_eval + 1)
        v = cols["v_mps"][e]
        fuel = float(cols["fuel_kg_cum"][n_eval])
        fuel_ke, _, _ = ke_corrected_fuel_kg(fuel, float(v[0]), float(v[-1]), float(v_ref_mps), params)
        return cls(controller=controller or ctrl_default, road_name=road_name or road_default,
                   v_ref_mps=float(v_ref_mps), position_m=pos[e], time_s=cols["time_s"][e], v_mps=v,
                   ecocruise_fuel_kg=fuel, ecocruise_fuel_ke_kg=float(fuel_ke), source=str(path))


def as_trace(run: SimResult | SpeedTrace) -> SpeedTrace:
    """A :class:`SpeedTrace` of ``run`` (a SimResult or a SpeedTrace; read CSVs with :meth:`SpeedTrace.from_csv`)."""
    if isinstance(run, SpeedTrace):
        return run
    if isinstance(run, SimResult):
        return SpeedTrace.from_sim_result(run)
    raise TypeError(f"expected a SimResult or a SpeedTrace, got {type(run).__name__} "
                    "(read a trajectory CSV with SpeedTrace.from_csv(path, v_ref_mps))")


# ---------------------------------------------------------------------------------------------------
# One run through FASTSim
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class AscentCheck:
    """FASTSim's ascent energy against the road's potential energy change.

    Attributes
    ----------
    energy_j : FASTSim's ascent energy over the trace (``energy_ascent_joules``, lead-in excluded) [J]
    expected_j : ``m g_F (h_end - h_start)`` [J]
    elevation_change_m : ``h_end - h_start`` of the road between the trace's first and last positions [m]
    mass_kg, gravity_mps2 : the vehicle mass [kg] and FASTSim's gravity [m/s^2]
    tolerance_j : largest accepted ``|energy_j - expected_j|`` [J] (inf: not enforced)
    """

    energy_j: float
    expected_j: float
    elevation_change_m: float
    mass_kg: float
    gravity_mps2: float
    tolerance_j: float

    @property
    def error_j(self) -> float:
        """``energy_j - expected_j`` [J]."""
        return self.energy_j - self.expected_j

    @property
    def ok(self) -> bool:
        """Whether the error is within the tolerance."""
        return abs(self.error_j) <= self.tolerance_j

    def summary(self) -> dict[str, object]:
        """JSON-ready description."""
        return {"energy_j": self.energy_j, "expected_j": self.expected_j, "error_j": self.error_j,
                "elevation_change_m": self.elevation_change_m, "mass_kg": self.mass_kg,
                "gravity_mps2": self.gravity_mps2, "tolerance_j": self.tolerance_j, "ok": self.ok}


@dataclass(frozen=True)
class FastsimRun:
    """A speed trace driven through FASTSim (lead-in subtracted).

    Attributes
    ----------
    controller, road_name, v_ref_mps : the run's
    vehicle : name and variant of the FASTSim vehicle
    fuel_kg : FASTSim's fuel over the trace, ``fuel_energy_j / lhv_j_per_kg`` [kg]
    fuel_energy_j : FASTSim's fuel energy over the trace [J]
    lhv_j_per_kg : the lower heating value used [J/kg] (:data:`FASTSIM_LHV_J_PER_KG`)
    ke_factor_kg_per_j : FASTSim's marginal fuel per wheel joule at ``v_ref_mps``
        (:func:`fastsim_marginal_fuel_kg_per_j`) [kg/J]
    kinetic_mass_kg : mass of FASTSim's kinetic energy (mass plus the wheels' inertia) [kg]
    ke_correction_kg : ``-k (E_kin(v_end) - E_kin(v_start))`` [kg]
    fuel_ke_kg : ``fuel_kg + ke_correction_kg`` [kg]
    distance_m : distance FASTSim covered over the trace (its ``dist_meters``) [m]
    trace_distance_m : the trace's own distance [m] (per-km figures use it, as both models drove it)
    time_s : FASTSim's time over the trace [s]
    v_start_mps, v_end_mps : the trace's first and last speeds [m/s]
    lead_in_fuel_kg, lead_in_distance_m, lead_in_time_s : what the subtracted lead-in burnt [kg], covered [m]
        and took [s]
    max_trace_miss_mps : largest ``|achieved - prescribed|`` speed, lead-in included [m/s]
    trace_miss_tol_mps : the tolerance it was held to [m/s]
    ascent : :class:`AscentCheck`
    fuel_cut_time_s : time with FASTSim's engine off (its fuel cut) over the trace [s]
    n_steps : FASTSim time steps over the trace
    runtime_s : wall time of the FASTSim run [s]
    """

    controller: str
    road_name: str
    v_ref_mps: float
    vehicle: str
    fuel_kg: float
    fuel_energy_j: float
    lhv_j_per_kg: float
    ke_factor_kg_per_j: float
    kinetic_mass_kg: float
    ke_correction_kg: float
    fuel_ke_kg: float
    distance_m: float
    trace_distance_m: float
    time_s: float
    v_start_mps: float
    v_end_mps: float
    lead_in_fuel_kg: float
    lead_in_distance_m: float
    lead_in_time_s: float
    max_trace_miss_mps: float
    trace_miss_tol_mps: float
    ascent: AscentCheck
    fuel_cut_time_s: float
    n_steps: int
    runtime_s: float

    @property
    def label(self) -> str:
        """``"controller @ v_ref m/s"``."""
        return f"{self.controller} @ {self.v_ref_mps:g} m/s"

    @property
    def fuel_ke_kg_per_km(self) -> float:
        """Kinetic-energy-corrected fuel per km of the trace [kg/km]."""
        return 1000.0 * self.fuel_ke_kg / self.trace_distance_m

    @property
    def distance_rel_error(self) -> float:
        """``(distance_m - trace_distance_m) / trace_distance_m`` [-] (FASTSim books ``v_end dt`` per step)."""
        return (self.distance_m - self.trace_distance_m) / self.trace_distance_m

    def summary(self) -> dict[str, object]:
        """JSON-ready description."""
        from ..model import mpg_us

        return {"controller": self.controller, "road": self.road_name, "v_ref_mps": self.v_ref_mps,
                "vehicle": self.vehicle, "fuel_kg": self.fuel_kg, "fuel_energy_j": self.fuel_energy_j,
                "lhv_j_per_kg": self.lhv_j_per_kg, "mpg": mpg_us(self.fuel_kg, self.trace_distance_m),
                "ke_factor_kg_per_j": self.ke_factor_kg_per_j, "kinetic_mass_kg": self.kinetic_mass_kg,
                "ke_correction_kg": self.ke_correction_kg, "fuel_ke_kg": self.fuel_ke_kg,
                "fuel_ke_kg_per_km": self.fuel_ke_kg_per_km, "distance_m": self.distance_m,
                "trace_distance_m": self.trace_distance_m, "distance_rel_error": self.distance_rel_error,
                "time_s": self.time_s, "v_start_mps": self.v_start_mps, "v_end_mps": self.v_end_mps,
                "lead_in_fuel_kg": self.lead_in_fuel_kg, "lead_in_distance_m": self.lead_in_distance_m,
                "lead_in_time_s": self.lead_in_time_s, "max_trace_miss_mps": self.max_trace_miss_mps,
                "trace_miss_tol_mps": self.trace_miss_tol_mps, "ascent": self.ascent.summary(),
                "fuel_cut_time_s": self.fuel_cut_time_s, "n_steps": self.n_steps, "runtime_s": self.runtime_s}


def fastsim_fuel(trace: SimResult | SpeedTrace, road: Road, vehicle: FastsimVehicle | None = None, *,
                 lead_in_accel_mps2: float = 1.0, lead_in_hold_s: float = 10.0, trace_miss_tol_mps: float = 0.01,
                 ascent_tol_j: float | None = 1000.0,
                 lhv_j_per_kg: float = FASTSIM_LHV_J_PER_KG, trace_miss_dist_m: float = 1.0) -> FastsimRun:
    """FASTSim's fuel for a speed trace on ``road`` (see the module notes for the method).

    Parameters
    ----------
    trace : a :class:`~ecocruise.control.SimResult` (its evaluated stretch) or a :class:`SpeedTrace`
    road : the road the trace was driven on; the grade comes from its elevation between the trace's positions
    vehicle : the FASTSim vehicle (default :func:`matched_vehicle`; :func:`shipped_vehicle` for FASTSim's own
        Escape)
    lead_in_accel_mps2 : acceleration of the flat lead-in from rest [m/s^2] (in 1-s steps)
    lead_in_hold_s : hold at the trace's first speed before it starts [s]
    trace_miss_tol_mps : largest accepted miss of the speed trace [m/s]
    trace_miss_dist_m : largest accepted miss of the distance along the trace [m] (a vehicle short of power
        falls behind on a climb; the fuel is then that of the distance FASTSim drove)
    ascent_tol_j : largest accepted ``|ascent energy - m g dh|`` [J]; None: report only
    lhv_j_per_kg : lower heating value that turns FASTSim's fuel energy into fuel mass [J/kg]

    Returns
    -------
    FastsimRun

    Raises
    ------
    TraceMissError
        FASTSim missed the speed trace by more than ``trace_miss_tol_mps`` (lead-in included).
    AscentMismatchError
        FASTSim's ascent energy is more than ``ascent_tol_j`` off ``m g_F dh``.
    ValueError
        The trace leaves the road.
    """
    t0 = time.perf_counter()
    tr = as_trace(trace)
    veh = matched_vehicle(params=FORD_ESCAPE_2015) if vehicle is None else vehicle
    if not (math.isfinite(trace_miss_tol_mps) and trace_miss_tol_mps > 0):
        raise ValueError(f"trace_miss_tol_mps must be positive, got {trace_miss_tol_mps!r}")
    if tr.position_m[0] < -1e-9 or tr.position_m[-1] > road.length_m + 1e-6:
        raise ValueError(f"the trace ({tr.position_m[0]:.0f}..{tr.position_m[-1]:.0f} m) leaves road {road.name!r} "
                         f"(0..{road.length_m:.0f} m)")
    v0 = float(tr.v_mps[0])
    t_lead, v_lead = _lead_in(v0, lead_in_accel_mps2, lead_in_hold_s)
    lead = t_lead.size - 1  # index of the last lead-in point = the trace's first point
    dt = np.diff(tr.time_s)
    v_mean = 0.5 * (tr.v_mps[:-1] + tr.v_mps[1:])
    h = road.elevation_at(tr.position_m)
    grade_trace = np.diff(h) / (v_mean * dt)
    time_all = np.concatenate([t_lead, t_lead[-1] + (tr.time_s[1:] - tr.time_s[0])])
    speed_all = np.concatenate([v_lead, tr.v_mps[1:]])
    grade_all = np.concatenate([np.zeros(t_lead.size), grade_trace])
    hist = _run_cycle(veh, time_all, speed_all, grade_all, trace_miss_tol_mps, elevation0_m=float(h[0]),
                      tol_dist_m=trace_miss_dist_m)

    e_fuel = hist["energy_fuel_j"]
    fuel_j = float(e_fuel[-1] - e_fuel[lead])
    fuel = fuel_j / lhv_j_per_kg
    k = fastsim_marginal_fuel_kg_per_j(veh, tr.v_ref_mps, lhv_j_per_kg, lead_in_accel_mps2)
    m_kin = veh.kinetic_mass_kg
    ke_corr = -k * 0.5 * m_kin * (float(tr.v_mps[-1]) ** 2 - v0 ** 2)
    dh = float(h[-1] - h[0])
    ascent = AscentCheck(energy_j=float(hist["energy_ascent_j"][-1] - hist["energy_ascent_j"][lead]),
                         expected_j=veh.mass_kg * FASTSIM_GRAVITY_MPS2 * dh, elevation_change_m=dh,
                         mass_kg=veh.mass_kg, gravity_mps2=FASTSIM_GRAVITY_MPS2,
                         tolerance_j=math.inf if ascent_tol_j is None else float(ascent_tol_j))
    if not ascent.ok:
        raise AscentMismatchError(f"FASTSim's ascent energy {ascent.energy_j / 1e6:.4f} MJ is "
                                  f"{ascent.error_j / 1e3:.2f} kJ off m g dh = {ascent.expected_j / 1e6:.4f} MJ "
                                  f"(tolerance {ascent.tolerance_j / 1e3:g} kJ) for {tr.label} on {road.name}")
    steps = np.diff(hist["time_s"])[lead:]
    off = hist["fc_on"][lead + 1:] < 0.5
    return FastsimRun(
        controller=tr.controller, road_name=road.name, v_ref_mps=tr.v_ref_mps, vehicle=f"{veh.name} [{veh.variant}]",
        fuel_kg=fuel, fuel_energy_j=fuel_j, lhv_j_per_kg=float(lhv_j_per_kg), ke_factor_kg_per_j=float(k),
        kinetic_mass_kg=m_kin, ke_correction_kg=float(ke_corr), fuel_ke_kg=float(fuel + ke_corr),
        distance_m=float(hist["dist_m"][-1] - hist["dist_m"][lead]), trace_distance_m=tr.distance_m,
        time_s=float(hist["time_s"][-1] - hist["time_s"][lead]), v_start_mps=v0, v_end_mps=float(tr.v_mps[-1]),
        lead_in_fuel_kg=float(e_fuel[lead]) / lhv_j_per_kg, lead_in_distance_m=float(hist["dist_m"][lead]),
        lead_in_time_s=float(hist["time_s"][lead]), max_trace_miss_mps=float(hist["max_miss_mps"]),
        trace_miss_tol_mps=float(trace_miss_tol_mps), ascent=ascent, fuel_cut_time_s=float(np.sum(steps[off])),
        n_steps=int(tr.time_s.size - 1), runtime_s=time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------------
# Cross-check of a set of runs
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CrossCheckRow:
    """One run under both fuel models.

    Attributes
    ----------
    label, controller, v_ref_mps : the run
    is_reference : whether it is a PI run (the reference of the savings)
    avg_speed_mps, distance_m : the trace's average speed [m/s] and distance [m] (the same for both models)
    ecocruise_fuel_kg, ecocruise_fuel_ke_kg : ecocruise's fuel and kinetic-energy-corrected fuel [kg]
    fastsim_fuel_kg, fastsim_fuel_ke_kg : FASTSim's [kg]
    fuel_ratio : ``fastsim_fuel_ke_kg / ecocruise_fuel_ke_kg`` [-]
    saving_as_run_pct_ecocruise, saving_as_run_pct_fastsim : saving against PI at the same set point, in each
        model's corrected fuel per km [%] (nan without such a PI run; 0 for that PI run)
    saving_equal_speed_pct_ecocruise, saving_equal_speed_pct_fastsim : saving against each model's PI line at
        the run's own average speed [%] (nan without a PI line)
    extrapolated : the average speed lies outside the PI line's range
    fastsim : the full :class:`FastsimRun`
    """

    label: str
    controller: str
    v_ref_mps: float
    is_reference: bool
    avg_speed_mps: float
    distance_m: float
    ecocruise_fuel_kg: float
    ecocruise_fuel_ke_kg: float
    fastsim_fuel_kg: float
    fastsim_fuel_ke_kg: float
    fuel_ratio: float
    saving_as_run_pct_ecocruise: float
    saving_as_run_pct_fastsim: float
    saving_equal_speed_pct_ecocruise: float
    saving_equal_speed_pct_fastsim: float
    extrapolated: bool
    fastsim: FastsimRun = field(repr=False)

    @property
    def ecocruise_fuel_ke_kg_per_km(self) -> float:
        """ecocruise's corrected fuel per km [kg/km]."""
        return 1000.0 * self.ecocruise_fuel_ke_kg / self.distance_m

    @property
    def fastsim_fuel_ke_kg_per_km(self) -> float:
        """FASTSim's corrected fuel per km [kg/km]."""
        return 1000.0 * self.fastsim_fuel_ke_kg / self.distance_m

    def summary(self) -> dict[str, object]:
        """JSON-ready description (FASTSim's details under ``"fastsim"``)."""
        return {"label": self.label, "controller": self.controller, "v_ref_mps": self.v_ref_mps,
                "is_reference": self.is_reference, "avg_speed_mps": self.avg_speed_mps,
                "distance_m": self.distance_m, "ecocruise_fuel_kg": self.ecocruise_fuel_kg,
                "ecocruise_fuel_ke_kg": self.ecocruise_fuel_ke_kg,
                "ecocruise_fuel_ke_kg_per_km": self.ecocruise_fuel_ke_kg_per_km,
                "fastsim_fuel_kg": self.fastsim_fuel_kg, "fastsim_fuel_ke_kg": self.fastsim_fuel_ke_kg,
                "fastsim_fuel_ke_kg_per_km": self.fastsim_fuel_ke_kg_per_km, "fuel_ratio": self.fuel_ratio,
                "saving_as_run_pct_ecocruise": self.saving_as_run_pct_ecocruise,
                "saving_as_run_pct_fastsim": self.saving_as_run_pct_fastsim,
                "saving_equal_speed_pct_ecocruise": self.saving_equal_speed_pct_ecocruise,
                "saving_equal_speed_pct_fastsim": self.saving_equal_speed_pct_fastsim,
                "extrapolated": self.extrapolated, "fastsim": self.fastsim.summary()}


@dataclass(frozen=True)
class CrossCheck:
    """A set of runs on one road under ecocruise's and FASTSim's fuel models.

    Attributes
    ----------
    road_name : the road
    vehicle : the FASTSim vehicle's :meth:`FastsimVehicle.summary`
    fastsim_version : the installed FASTSim version
    lhv_j_per_kg : the lower heating value of FASTSim's fuel mass [J/kg]
    rows : one :class:`CrossCheckRow` per run, in the order given
    pi_line_ecocruise, pi_line_fastsim : the PI lines in each model's fuel (None with fewer than 3 PI runs)
    kendall_tau_fuel, kendall_tau_fuel_pvalue : Kendall's tau (and its p-value) between the two models'
        orderings of all runs by corrected fuel per km
    kendall_tau_saving, kendall_tau_saving_pvalue : the same for the non-PI runs' equal-speed savings (nan
        with fewer than two such runs or no PI line)
    """

    road_name: str
    vehicle: dict[str, object]
    fastsim_version: str
    lhv_j_per_kg: float
    rows: tuple[CrossCheckRow, ...]
    pi_line_ecocruise: PILine | None
    pi_line_fastsim: PILine | None
    kendall_tau_fuel: float
    kendall_tau_fuel_pvalue: float
    kendall_tau_saving: float
    kendall_tau_saving_pvalue: float

    def row(self, label: str) -> CrossCheckRow:
        """The row of ``label`` (``"controller @ v_ref m/s"``)."""
        for r in self.rows:
            if r.label == label:
                return r
        raise KeyError(f"no run {label!r}; runs: {', '.join(r.label for r in self.rows)}")

    @property
    def fuel_ratio_range(self) -> tuple[float, float]:
        """Smallest and largest FASTSim / ecocruise corrected-fuel ratio over the runs [-]."""
        ratios = [r.fuel_ratio for r in self.rows]
        return float(min(ratios)), float(max(ratios))

    def summary(self) -> dict[str, object]:
        """JSON-ready description."""
        lo, hi = self.fuel_ratio_range
        return {"road": self.road_name, "vehicle": self.vehicle, "fastsim_version": self.fastsim_version,
                "lhv_j_per_kg": self.lhv_j_per_kg, "runs": [r.summary() for r in self.rows],
                "pi_line_ecocruise": None if self.pi_line_ecocruise is None else self.pi_line_ecocruise.summary(),
                "pi_line_fastsim": None if self.pi_line_fastsim is None else self.pi_line_fastsim.summary(),
                "fuel_ratio_min": lo, "fuel_ratio_max": hi,
                "kendall_tau_fuel": self.kendall_tau_fuel, "kendall_tau_fuel_pvalue": self.kendall_tau_fuel_pvalue,
                "kendall_tau_saving": self.kendall_tau_saving,
                "kendall_tau_saving_pvalue": self.kendall_tau_saving_pvalue}


def _kendall(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    if len(a) < 2:
        return math.nan, math.nan
    from scipy.stats import kendalltau

    res = kendalltau(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    return float(res.statistic), float(res.pvalue)


def crosscheck(runs: Iterable[SimResult | SpeedTrace], road: Road, vehicle: FastsimVehicle | None = None, *,
               reference: str = "PI", degree: int | None = None, **fastsim_options: Any) -> CrossCheck:
    """Each run's fuel under ecocruise's and FASTSim's models, the savings against PI and the rank agreement.

    Parameters
    ----------
    runs : SimResults or :class:`SpeedTrace` s on ``road``: PI at several set points (for the PI line, at least
        3) and the controllers to compare
    road : the road they were driven on
    vehicle : the FASTSim vehicle (default :func:`matched_vehicle`)
    reference : the controller name of the PI runs (compared case-insensitively, so a CSV's "pi" counts)
    degree : degree of the PI lines (default 2 with at least 4 PI runs, else 1)
    **fastsim_options : passed to :func:`fastsim_fuel` (``lead_in_accel_mps2``, ``trace_miss_tol_mps``, ...)

    Returns
    -------
    CrossCheck
    """
    traces = [as_trace(r) for r in runs]
    if not traces:
        raise ValueError("crosscheck needs at least one run")
    labels = [t.label for t in traces]
    if len(set(labels)) != len(labels):
        raise ValueError(f"runs must be distinct (controller, set point) pairs, got {labels}")
    veh = matched_vehicle(params=FORD_ESCAPE_2015) if vehicle is None else vehicle
    fs_runs = [fastsim_fuel(t, road, veh, **fastsim_options) for t in traces]
    is_ref = [t.controller.lower() == reference.lower() for t in traces]
    ref_idx = [i for i, r in enumerate(is_ref) if r]
    dist = np.array([t.distance_m for t in traces])
    eco_pk = np.array([1000.0 * t.ecocruise_fuel_ke_kg for t in traces]) / dist
    fs_pk = np.array([1000.0 * f.fuel_ke_kg for f in fs_runs]) / dist
    avg = np.array([t.avg_speed_mps for t in traces])

    line_e = line_f = None
    if len(ref_idx) >= 3:
        deg = (2 if len(ref_idx) >= 4 else 1) if degree is None else degree
        sp = np.array([traces[i].v_ref_mps for i in ref_idx])
        line_e = fit_pi_line(sp, avg[ref_idx], eco_pk[ref_idx], degree=deg)
        line_f = fit_pi_line(sp, avg[ref_idx], fs_pk[ref_idx], degree=deg)

    rows = []
    for i, (t, f) in enumerate(zip(traces, fs_runs, strict=True)):
        same = [j for j in ref_idx if abs(traces[j].v_ref_mps - t.v_ref_mps) < 1e-9]
        if same:
            j = same[0]
            as_run_e, as_run_f = saving_pct(eco_pk[j], eco_pk[i]), saving_pct(fs_pk[j], fs_pk[i])
        else:
            as_run_e = as_run_f = math.nan
        if line_e is not None and line_f is not None:
            eq_e = line_e.saving_pct(avg[i], eco_pk[i])
            eq_f = line_f.saving_pct(avg[i], fs_pk[i])
            extrap = line_e.extrapolated(avg[i])
        else:
            eq_e = eq_f = math.nan
            extrap = False
        rows.append(CrossCheckRow(
            label=t.label, controller=t.controller, v_ref_mps=t.v_ref_mps, is_reference=is_ref[i],
            avg_speed_mps=float(avg[i]), distance_m=float(dist[i]), ecocruise_fuel_kg=t.ecocruise_fuel_kg,
            ecocruise_fuel_ke_kg=t.ecocruise_fuel_ke_kg, fastsim_fuel_kg=f.fuel_kg, fastsim_fuel_ke_kg=f.fuel_ke_kg,
            fuel_ratio=f.fuel_ke_kg / t.ecocruise_fuel_ke_kg, saving_as_run_pct_ecocruise=float(as_run_e),
            saving_as_run_pct_fastsim=float(as_run_f), saving_equal_speed_pct_ecocruise=float(eq_e),
            saving_equal_speed_pct_fastsim=float(eq_f), extrapolated=bool(extrap), fastsim=f))

    tau_f, p_f = _kendall(eco_pk, fs_pk)
    others = [r for r in rows if not r.is_reference]
    if line_e is not None and len(others) >= 2:
        tau_s, p_s = _kendall([r.saving_equal_speed_pct_ecocruise for r in others],
                              [r.saving_equal_speed_pct_fastsim for r in others])
    else:
        tau_s = p_s = math.nan
    return CrossCheck(road_name=road.name, vehicle=veh.summary(), fastsim_version=fastsim_version(),
                      lhv_j_per_kg=fs_runs[0].lhv_j_per_kg, rows=tuple(rows), pi_line_ecocruise=line_e,
                      pi_line_fastsim=line_f, kendall_tau_fuel=tau_f, kendall_tau_fuel_pvalue=p_f,
                      kendall_tau_saving=tau_s, kendall_tau_saving_pvalue=p_s)


def fastsim_crosschecks(roads: tuple[RoadExperiment, ...], say) -> dict[str, dict[str, object]]:  # noqa: ANN001
    """Every case's runs (the PI line's and the controllers') under FASTSim's matched vehicle; a case that
    FASTSim cannot drive (a trace miss, a missing vehicle file) reports its error instead of ending the run.

    The ``crosscheck`` runner of :func:`ecocruise.evaluation.reproduce` for ``ReproduceConfig(crosscheck="fastsim")``.
    ``say`` logs one line.
    """
    from .._json import jsonable

    import_fastsim()  # the extra is missing: one error line, before any FASTSim work
    path = default_vehicle_path()
    if path is None:
        raise ValueError(f"--crosscheck fastsim: the FASTSim vehicle {VEHICLE_FILE_NAME} was not found (set "
                         f"${VEHICLE_PATH_ENV})")
    vehicle = matched_vehicle(shipped_vehicle(path), FORD_ESCAPE_2015)
    out: dict[str, dict[str, object]] = {}
    for ex in roads:
        sims = [r.sim for r in ex.pi_runs if r.sim is not None]
        sims += [r.sim for r in ex.runs if r.sim is not None and r.kind != "pi"]
        try:
            check = crosscheck(sims, ex.road, vehicle)
        except (TraceMissError, AscentMismatchError, ValueError) as exc:
            out[ex.key] = {"error": f"{type(exc).__name__}: {exc}"}
            say(f"{ex.key}: FASTSim cross-check failed: {exc}")
            continue
        out[ex.key] = jsonable(check.summary())
        lo, hi = check.fuel_ratio_range
        say(f"{ex.key}: FASTSim cross-check of {len(sims)} runs: fuel ratio {lo:.3f}-{hi:.3f}, Kendall tau "
            f"{check.kendall_tau_fuel:.2f} (fuel) / {check.kendall_tau_saving:.2f} (equal-speed saving)")
    return out
