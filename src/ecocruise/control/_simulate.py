"""Closed-loop simulation of a controller on the nonlinear plant over a road -> :class:`SimResult`.

The controller is called at the start of every ``ds`` segment (the paper's one update per 30 m), or
``controller.substeps`` times per segment; between updates the plant integrates with its own small time
step. The run covers the whole road (previews past the end are padded with the last grade); the metrics
cover the road up to its end minus ``eval_margin_m`` (default 3 km, the longest preview), so that every
controller is judged on the same stretch and none profits from the padded end.

Kinetic-energy-corrected fuel
-----------------------------
Runs end the evaluated stretch at different speeds. A run that ends faster than it started has burnt fuel
into kinetic energy that is still in the vehicle (it has not been spent on the road yet, and a later coast
gets it back); one that ends slower has driven on stored energy instead of fuel. Every comparison therefore
uses

``fuel_ke_kg = fuel_kg - k * (E_kin(v_end) - E_kin(v_start))``, ``E_kin = m V^2 / 2``,

i.e. the stored energy gained is credited and the stored energy spent is charged at ``k``. (With the
opposite sign a run that coasts down at the end of the stretch would be credited twice: once for the fuel it
did not burn and once for the energy it spent; the test bench checks that a final coast-down leaves
``fuel_ke_kg`` unchanged within 0.1 %.)

with ``k`` [kg/J] the model's marginal fuel per joule at the wheel in steady cruise at Vref
(:func:`~ecocruise.model.marginal_fuel_kg_per_j`: 55.2 g/MJ at 30 m/s, 53.8 g/MJ at 25 m/s) and ``m`` the
effective mass (:func:`~ecocruise.model.kinetic_energy_j`). The raw ``fuel_kg`` stays alongside.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from .._blas import single_threaded_blas
from ..model import (
    S_PER_H,
    DriveMode,
    LeadScenario,
    Road,
    VehicleParams,
    kinetic_energy_j,
    l_per_100km,
    marginal_fuel_kg_per_j,
    mpg_us,
)
from ..plant import EnergyAudit, Plant, PlantParams
from ._controllers import Controller, Observation
from ._guard import LimitMetrics, PlantGuard, accumulate
from ._limits import SpeedLimitPolicy, plant_ceiling
from ._safety import FollowingMetrics, LeadTracker, SafetyFilter, SpacingPolicy

__all__ = ["SimMetrics", "SimResult", "simulate", "ke_corrected_fuel_kg", "DEFAULT_EVAL_MARGIN_M"]

#: Metrics stop this far before the road end [m]: the tuner's 3-km preview is the longest one.
DEFAULT_EVAL_MARGIN_M = 3000.0


@dataclass(frozen=True)
class SimMetrics:
    """Summary of a closed-loop run over the evaluated stretch.

    Attributes
    ----------
    distance_m, time_s, avg_speed_mps : evaluated distance [m], time [s], average speed [m/s]
    fuel_kg, fuel_l_per_100km, mpg : fuel [kg], consumption [L/100 km], economy [US mpg]
    gear_shifts : number of gear changes
    solve_ms_median, solve_ms_p99 : QP solve time per update [ms] (nan without a QP)
    step_ms_median, step_ms_p99 : whole controller decision per update [ms]
    solver_fallbacks : updates where the primary QP solver failed and the fallback answered
    solver_failures : updates where every solver failed (the controller held its last torque)
    speed_violation_max_mps : largest excursion outside [Vref - band, Vref + band] [m/s]
    speed_violation_integral_m : time integral of the excursion [m/s * s = m]
    speed_rms_error_mps : RMS of V - Vref over the segments [m/s]
    energy_residual_rel : energy-audit residual relative to the engine work [-]
    v_start_mps, v_end_mps : speed at the start and at the end of the evaluated stretch [m/s]
    ke_factor_kg_per_j : ``k``, the marginal fuel per wheel joule in steady cruise at Vref [kg/J]
    ke_correction_kg : ``-k * (E_kin(v_end) - E_kin(v_start))`` [kg] (negative for a run that ends faster)
    fuel_ke_kg : ``fuel_kg + ke_correction_kg``, the figure every comparison uses [kg]
    fuel_cut_time_s : time with the injection cut in gear (deceleration fuel cut-off, engine braking) over the
        stretch [s]
    coast_entries : coast phases the controller's coast rule entered over the stretch (the eco MPC; 0 otherwise)
    neutral_time_s : time with the driveline open (neutral coasting, re-engagement included) [s]
    drive_distance_m, cut_distance_m, neutral_distance_m : distance driven fuelled in gear, with the injection
        cut in gear and in neutral [m] (each segment's length shared by its time in each mode)
    mode_switches_per_km : changes of the plant's driveline mode (drive, cut, neutral, at each controller
        update) per km [1/km]
    brake_energy_j : friction-brake work over the stretch [J]
    """

    distance_m: float
    time_s: float
    avg_speed_mps: float
    fuel_kg: float
    fuel_l_per_100km: float
    mpg: float
    gear_shifts: int
    solve_ms_median: float
    solve_ms_p99: float
    step_ms_median: float
    step_ms_p99: float
    solver_fallbacks: int
    solver_failures: int
    speed_violation_max_mps: float
    speed_violation_integral_m: float
    speed_rms_error_mps: float
    energy_residual_rel: float
    v_start_mps: float
    v_end_mps: float
    ke_factor_kg_per_j: float
    ke_correction_kg: float
    fuel_ke_kg: float
    fuel_cut_time_s: float
    coast_entries: int = 0
    neutral_time_s: float = 0.0
    drive_distance_m: float = 0.0
    cut_distance_m: float = 0.0
    neutral_distance_m: float = 0.0
    mode_switches_per_km: float = 0.0
    brake_energy_j: float = 0.0

    @property
    def fuel_ke_kg_per_km(self) -> float:
        """Kinetic-energy-corrected fuel per distance [kg/km]."""
        return 1000.0 * self.fuel_ke_kg / self.distance_m


@dataclass(frozen=True, eq=False)
class SimResult:
    """Trajectories of a closed-loop run and its metrics.

    Arrays over grid points (length ``n + 1``): ``position_m``, ``time_s``, ``v_mps``, ``v_avg_mps``, ``gear``,
    ``fuel_kg_cum``. Arrays over segments (length ``n``): ``torque_request_nm`` (mean 6th-gear-equivalent
    request), ``torque_delivered_nm`` (6th-gear-equivalent tractive torque delivered, brakes included),
    ``engine_torque_nm``, ``engine_speed_rad_s``, ``fuel_rate_kg_h`` (segment mean), ``brake_force_n``,
    ``gamma`` (nan without an MPC), ``compute_ms``, ``solve_ms``, ``fallback``, ``failed``, ``fuel_cut_s`` (time
    with the injection cut in gear in the segment), ``neutral_s`` (time in neutral), ``mode`` (the plant's
    :class:`~ecocruise.model.DriveMode` at the segment's end).
    ``n_eval`` is the number of segments the metrics cover.
    With a lead vehicle: ``gap_m`` and ``lead_speed_mps`` at each grid point (nan while the lane ahead is empty)
    and ``following`` (:class:`~ecocruise.control.FollowingMetrics`); None without one.
    On a road with speed limits or curves: ``speed_cap_mps`` (the cap of each segment, length ``n``) and ``limits``
    (:class:`LimitMetrics`); None without.
    """

    road_name: str
    controller: str
    v_ref_mps: float
    v_band_mps: float
    position_m: np.ndarray
    time_s: np.ndarray
    v_mps: np.ndarray
    v_avg_mps: np.ndarray
    gear: np.ndarray
    fuel_kg_cum: np.ndarray
    torque_request_nm: np.ndarray
    torque_delivered_nm: np.ndarray
    engine_torque_nm: np.ndarray
    engine_speed_rad_s: np.ndarray
    fuel_rate_kg_h: np.ndarray
    brake_force_n: np.ndarray
    gamma: np.ndarray
    compute_ms: np.ndarray
    solve_ms: np.ndarray
    fallback: np.ndarray
    failed: np.ndarray
    n_shifts: np.ndarray
    fuel_cut_s: np.ndarray
    n_eval: int
    metrics: SimMetrics
    energy: EnergyAudit
    runtime_s: float
    neutral_s: np.ndarray | None = None
    mode: np.ndarray | None = None
    gap_m: np.ndarray | None = None
    lead_speed_mps: np.ndarray | None = None
    following: FollowingMetrics | None = None
    speed_cap_mps: np.ndarray | None = None
    limits: LimitMetrics | None = None

    def summary(self) -> dict[str, float | int | str]:
        """The headline figures as a flat mapping (for JSON and tables); with a lead, its following metrics
        too (prefixed ``following_``), with speed caps the limit metrics (prefixed ``limits_``)."""
        m = self.metrics
        out = self._summary(m)
        if self.following is not None:
            out.update({f"following_{k}": v for k, v in asdict(self.following).items()})
        if self.limits is not None:
            out.update({f"limits_{k}": v for k, v in asdict(self.limits).items()})
        return out

    def _summary(self, m: SimMetrics) -> dict[str, float | int | str]:
        return {"road": self.road_name, "controller": self.controller, "v_ref_mps": self.v_ref_mps,
                "distance_m": m.distance_m, "time_s": m.time_s, "avg_speed_mps": m.avg_speed_mps,
                "fuel_kg": m.fuel_kg, "fuel_l_per_100km": m.fuel_l_per_100km, "mpg": m.mpg,
                "gear_shifts": m.gear_shifts, "solve_ms_median": m.solve_ms_median, "solve_ms_p99": m.solve_ms_p99,
                "step_ms_median": m.step_ms_median, "step_ms_p99": m.step_ms_p99,
                "solver_fallbacks": m.solver_fallbacks, "solver_failures": m.solver_failures,
                "speed_violation_max_mps": m.speed_violation_max_mps,
                "speed_violation_integral_m": m.speed_violation_integral_m,
                "speed_rms_error_mps": m.speed_rms_error_mps, "energy_residual_rel": m.energy_residual_rel,
                "v_start_mps": m.v_start_mps, "v_end_mps": m.v_end_mps, "ke_correction_kg": m.ke_correction_kg,
                "fuel_ke_kg": m.fuel_ke_kg, "fuel_cut_time_s": m.fuel_cut_time_s, "coast_entries": m.coast_entries,
                "neutral_time_s": m.neutral_time_s, "drive_distance_m": m.drive_distance_m,
                "cut_distance_m": m.cut_distance_m, "neutral_distance_m": m.neutral_distance_m,
                "mode_switches_per_km": m.mode_switches_per_km, "brake_energy_j": m.brake_energy_j,
                "runtime_s": self.runtime_s}


def ke_corrected_fuel_kg(fuel_kg: float, v_start_mps: float, v_end_mps: float, v_ref_mps: float,
                         params: VehicleParams) -> tuple[float, float, float]:
    """Kinetic-energy-corrected fuel of a run (see the module notes).

    Parameters
    ----------
    fuel_kg : fuel burnt [kg]
    v_start_mps, v_end_mps : speed at the start and the end of the run [m/s]
    v_ref_mps : set point [m/s]; ``k`` is taken in steady cruise there
    params : the vehicle model

    Returns
    -------
    (fuel_ke_kg, correction_kg, k_kg_per_j)
        ``correction_kg = -k * (E_kin(v_end) - E_kin(v_start))``: negative for a run that ends faster than it
        started (the stored energy is credited), positive for one that ends slower.
    """
    k = float(marginal_fuel_kg_per_j(v_ref_mps, params))
    de = float(kinetic_energy_j(v_end_mps, params) - kinetic_energy_j(v_start_mps, params))
    corr = -k * de
    return float(fuel_kg) + corr, corr, k


def _percentile(values: np.ndarray, q: float) -> float:
    v = values[np.isfinite(values)]
    return float(np.percentile(v, q)) if v.size else math.nan


def simulate(road: Road, controller: Controller, v_ref_mps: float, plant_params: PlantParams | None = None,
             v0_mps: float | None = None, v_band_mps: float = 3.0,
             eval_margin_m: float = DEFAULT_EVAL_MARGIN_M, progress: bool = False,
             lead: LeadScenario | None = None, spacing: SpacingPolicy | None = None,
             limits: SpeedLimitPolicy | None = None) -> SimResult:
    """Run ``controller`` in closed loop with the nonlinear plant over ``road``.

    Parameters
    ----------
    road : the road; must be longer than ``eval_margin_m``
    controller : any :class:`~ecocruise.control.Controller`
    v_ref_mps : speed set point [m/s]
    plant_params : plant parameters (default :class:`~ecocruise.plant.PlantParams` of the controller's vehicle, its
        ``params`` attribute; required for a controller without one, such as
        :class:`~ecocruise.control.DPReplay`)
    v0_mps : initial speed [m/s] (default ``v_ref_mps``, the paper's ``Vi = Vref``)
    v_band_mps : half-width of the speed band used for the violation metrics [m/s]
    eval_margin_m : metrics stop this far before the end of the road [m]
    progress : show a tqdm progress bar on stderr
    lead : a lead vehicle ahead (None: an empty road). The controller sees its gap, speed and acceleration in
        its :class:`~ecocruise.control.Observation`, and the :class:`~ecocruise.control.SafetyFilter` caps
        every request between the controller and the plant, every ``spacing.filter_period_s``
    spacing : the spacing policy of the lead (default :class:`~ecocruise.control.SpacingPolicy`)
    limits : how the road's speed limits and curves are kept on the plant (default
        :class:`~ecocruise.control.SpeedLimitPolicy`): on a road with caps the filter keeps every point below
        ``cap + allowance`` whatever the controller asks (:func:`~ecocruise.control.plant_ceiling`)

    Returns
    -------
    SimResult
    """
    if not math.isfinite(v_ref_mps) or v_ref_mps <= 0:
        raise ValueError(f"v_ref_mps must be positive, got {v_ref_mps}")
    if eval_margin_m < 0:
        raise ValueError("eval_margin_m must be >= 0")
    n = road.n_segments
    n_eval = n - int(round(eval_margin_m / road.ds_m))
    if n_eval < 1:
        raise ValueError(f"road {road.name!r} is {road.length_m:.0f} m long, shorter than the evaluation margin "
                         f"of {eval_margin_m:.0f} m (the longest preview)")
    t_start = time.perf_counter()
    if plant_params is None:
        vehicle = getattr(controller, "params", None)
        if not isinstance(vehicle, VehicleParams):
            raise ValueError(f"controller {getattr(controller, 'name', type(controller).__name__)!r} has no vehicle "
                             "(a params attribute): give plant_params")
        plant_params = PlantParams(vehicle=vehicle)
    params = plant_params
    v0 = float(v_ref_mps if v0_mps is None else v0_mps)
    plant = Plant(road, params, v0_mps=v0)
    controller.reset(road, v_ref_mps)
    sub = max(int(getattr(controller, "substeps", 1)), 1)
    ds_sub = road.ds_m / sub

    time_s = np.zeros(n + 1)
    v = np.zeros(n + 1)
    gear = np.zeros(n + 1, dtype=int)
    fuel_cum = np.zeros(n + 1)
    seg = {k: np.zeros(n) for k in ("treq", "tdel", "teng", "weng", "brake", "compute", "solve", "gamma", "cut",
                                    "neutral", "brake_j")}
    mode = np.zeros(n, dtype=np.int8)
    switches = np.zeros(n, dtype=int)
    last_mode = int(DriveMode.CUT if plant.state.fuel_cut else DriveMode.DRIVE)
    fallback = np.zeros(n, dtype=bool)
    failed = np.zeros(n, dtype=bool)
    shifts = np.zeros(n, dtype=int)
    coasts = np.zeros(n + 1, dtype=int)  # the controller's running count of coast entries, at each grid point
    st = plant.state
    v[0], gear[0] = st.v_mps, st.gear
    tracker = guard = None
    gap = v_lead = None
    limits = SpeedLimitPolicy() if limits is None else limits
    ceiling = plant_ceiling(road, limits, params.vehicle)
    if lead is not None:
        spacing = SpacingPolicy() if spacing is None else spacing
        tracker = LeadTracker(lead)
        gap, v_lead = np.full(n + 1, np.nan), np.full(n + 1, np.nan)
        seen = tracker.observe(0.0, 0.0, v0)
        if seen is not None:
            gap[0], v_lead[0] = seen[0], seen[1]
    if lead is not None or ceiling is not None:
        guard = PlantGuard(plant, road, tracker, None if lead is None else SafetyFilter(spacing, params.vehicle),
                       ceiling, limits)

    iterator = range(n)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc=f"{controller.name} on {road.name}", unit="seg", leave=False)
    # The controllers' kernels are small (matrix-vector products of a few hundred rows): a multi-threaded
    # OpenBLAS only adds its hand-off to every product, and on a shared machine its threads spin (the
    # AT-Eco-MPC step on rp1 took 0.99 instead of 0.84 ms with two threads on the 2-core machine, one run
    # each). One thread for the loop.
    with single_threaded_blas():
        for k in iterator:
            acc = dict.fromkeys(("treq", "tdel", "teng", "weng", "brake", "compute", "solve", "cut", "neutral",
                                 "brake_j"), 0.0)
            gam = math.nan
            solved = False
            for j in range(sub):
                st = plant.state
                seen = tracker.observe(st.time_s, st.position_m, st.v_mps) if tracker is not None else None
                obs = Observation(index=k, position_m=st.position_m, time_s=st.time_s, v_mps=st.v_mps,
                                  v_avg_mps=st.position_m / st.time_s if st.time_s > 0 else v0, gear=st.gear,
                                  gap_m=None if seen is None else seen[0],
                                  lead_speed_mps=None if seen is None else seen[1],
                                  lead_accel_mps2=None if seen is None else seen[2])
                out = controller.act(obs)
                if guard is None:
                    log = plant.advance(out.torque_nm, ds_sub, out.mode)
                    accumulate(acc, log, out.torque_nm)
                else:
                    log = guard.advance(out.torque_nm, ds_sub, out.mode, acc, k < n_eval, seen)
                switches[k] += int(log.mode_end != last_mode)
                last_mode = log.mode_end
                acc["compute"] += out.compute_s
                if math.isfinite(out.solve_s):
                    acc["solve"] += out.solve_s
                    solved = True
                if j == 0:
                    gam = out.gamma
                coasts[k + 1] = out.coast_entries
                fallback[k] |= out.fallback
                failed[k] |= out.failed
                shifts[k] += log.n_shifts
            st = plant.state
            time_s[k + 1], v[k + 1], gear[k + 1], fuel_cum[k + 1] = st.time_s, st.v_mps, st.gear, st.fuel_kg
            if tracker is not None:
                seen = tracker.observe(st.time_s, st.position_m, st.v_mps)
                if seen is not None:
                    gap[k + 1], v_lead[k + 1] = seen[0], seen[1]
            seg_t = time_s[k + 1] - time_s[k]
            for key in ("treq", "tdel", "teng", "weng", "brake"):
                seg[key][k] = acc[key] / seg_t
            seg["compute"][k] = acc["compute"] * 1e3
            seg["solve"][k] = acc["solve"] * 1e3 if solved else math.nan
            seg["gamma"][k] = gam
            seg["cut"][k] = acc["cut"]
            seg["neutral"][k] = acc["neutral"]
            seg["brake_j"][k] = acc["brake_j"]
            mode[k] = last_mode

    position = road.positions_m.copy()
    with np.errstate(invalid="ignore", divide="ignore"):
        v_avg = np.where(time_s > 0, position / np.where(time_s > 0, time_s, 1.0), v0)
    fuel_rate = np.diff(fuel_cum) / np.diff(time_s) * S_PER_H

    e = slice(0, n_eval)
    dist = float(position[n_eval])
    t_eval = float(time_s[n_eval])
    fuel = float(fuel_cum[n_eval])
    dt_seg = np.diff(time_s)[e]
    v_mid = 0.5 * (v[:-1] + v[1:])[e]
    excursion = np.maximum.reduce([np.zeros_like(v_mid), (v_ref_mps - v_band_mps) - v_mid,
                                   v_mid - (v_ref_mps + v_band_mps)])
    audit = plant.energy_audit()
    # Each segment's length is shared among the modes by the time the plant spent in each.
    seg_len = np.diff(position)[e]
    cut_share = np.clip(seg["cut"][e] / dt_seg, 0.0, 1.0)
    neutral_share = np.clip(seg["neutral"][e] / dt_seg, 0.0, 1.0 - cut_share)
    drive_share = 1.0 - cut_share - neutral_share
    fuel_ke, ke_corr, ke_k = ke_corrected_fuel_kg(fuel, float(v[0]), float(v[n_eval]), v_ref_mps, params.vehicle)
    metrics = SimMetrics(
        distance_m=dist, time_s=t_eval, avg_speed_mps=dist / t_eval, fuel_kg=fuel,
        fuel_l_per_100km=l_per_100km(fuel, dist), mpg=mpg_us(fuel, dist), gear_shifts=int(shifts[e].sum()),
        solve_ms_median=_percentile(seg["solve"][e], 50), solve_ms_p99=_percentile(seg["solve"][e], 99),
        step_ms_median=_percentile(seg["compute"][e], 50), step_ms_p99=_percentile(seg["compute"][e], 99),
        solver_fallbacks=int(fallback[e].sum()), solver_failures=int(failed[e].sum()),
        speed_violation_max_mps=float(excursion.max(initial=0.0)),
        speed_violation_integral_m=float(np.sum(excursion * dt_seg)),
        speed_rms_error_mps=float(np.sqrt(np.mean((v[1:n_eval + 1] - v_ref_mps) ** 2))),
        energy_residual_rel=float(audit.relative_residual), v_start_mps=float(v[0]), v_end_mps=float(v[n_eval]),
        ke_factor_kg_per_j=ke_k, ke_correction_kg=ke_corr, fuel_ke_kg=fuel_ke,
        fuel_cut_time_s=float(seg["cut"][e].sum()), coast_entries=int(coasts[n_eval]),
        neutral_time_s=float(seg["neutral"][e].sum()), drive_distance_m=float(np.sum(seg_len * drive_share)),
        cut_distance_m=float(np.sum(seg_len * cut_share)), neutral_distance_m=float(np.sum(seg_len * neutral_share)),
        mode_switches_per_km=float(1000.0 * switches[e].sum() / dist), brake_energy_j=float(seg["brake_j"][e].sum()))
    return SimResult(
        road_name=road.name, controller=controller.name, v_ref_mps=float(v_ref_mps), v_band_mps=float(v_band_mps),
        position_m=position, time_s=time_s, v_mps=v, v_avg_mps=v_avg, gear=gear, fuel_kg_cum=fuel_cum,
        torque_request_nm=seg["treq"], torque_delivered_nm=seg["tdel"], engine_torque_nm=seg["teng"],
        engine_speed_rad_s=seg["weng"], fuel_rate_kg_h=fuel_rate, brake_force_n=seg["brake"], gamma=seg["gamma"],
        compute_ms=seg["compute"], solve_ms=seg["solve"], fallback=fallback, failed=failed, n_shifts=shifts,
        fuel_cut_s=seg["cut"],
        n_eval=n_eval, metrics=metrics, energy=audit, runtime_s=time.perf_counter() - t_start,
        neutral_s=seg["neutral"], mode=mode, gap_m=gap, lead_speed_mps=v_lead,
        following=None if tracker is None else guard.metrics(lead.name),
        speed_cap_mps=road.speed_cap_mps(limits.lateral_accel_mps2),
        limits=None if ceiling is None else guard.limit_metrics())
