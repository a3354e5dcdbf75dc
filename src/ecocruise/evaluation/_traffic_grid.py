"""Traffic scenarios: each test road with each built-in lead, the eco MPCs against the baseline ACC.

Every scenario runs the ego behind one lead (:data:`~ecocruise.control.BUILTIN_LEADS`) at the case's set point
with the same spacing policy and the same safety filter for every controller: the baseline ACC (the
vehicle's PI with a constant-time-gap law), the Eco-MPC (its nominal price of time, trimmed to hold the set
speed) and, with a trained network, the AT-Eco-MPC, both keeping the time gap by their arrival-time rows
(:mod:`ecocruise.control`). Fuel is kinetic-energy corrected; the saving is against the ACC *at the same
arrival time*: the lead sets the pace, so every follower arrives within a few tenths of a percent of the others,
and a saving is counted only where the arrival time is within 1 % of the ACC's.

The goals each scenario grid decides (:func:`traffic_claims`):

* no violation of the safe distance on the plant, for every controller and lead; after the cut-in the gap
  recovers to ``t_gap`` with no deceleration beyond 3 m/s^2;
* behind the lead on PI cruise, the eco MPCs keep a time gap of at least 1.0 s everywhere and ``t_gap`` on at
  least 95 % of the distance, and use less fuel than the ACC at the same arrival time;
* the eco MPC's step median with the lead at most 1 ms.

Behind the lead on PI cruise the grid also gives the clairvoyant optimum: the exact DP with the lead's arrival
times as its bounds (the same constraint as the eco MPC's), arriving 0.1 % after the ACC, replayed on the plant
behind the lead (``DP replay (known lead)``).

Speed limits (:func:`limits_grid`): the test roads carry no posted limits, so each is given the layout of
:func:`limit_layout` (a posted limit 1 m/s above the set point, where a driver sets a cruise control, a 3 km zone
20 km/h lower from a quarter of the road and a 2 km zone 10 km/h lower from two thirds of it). The PI (at the
set point and 1 and 0.5 m/s either side of it, the *PI line*), the Eco-MPC and the AT-Eco-MPC drive it; the goals:
no point above the cap plus its allowance for any of them, and each eco MPC at most the PI line's fuel at its own
average speed (interpolated, or extrapolated from the two nearest points and marked).
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from ..control import (
    ACC,
    BUILTIN_LEADS,
    EcoATMPC,
    EcoLMPC,
    PIGains,
    SimResult,
    SpacingPolicy,
    builtin_lead,
    simulate,
)
from ..model import Road, VehicleParams
from ._claims import Claim

__all__ = ["TrafficRun", "TrafficResult", "traffic_grid", "traffic_claims", "TRAFFIC_COLUMNS", "LimitRun",
           "limit_layout", "limits_grid", "limits_claims", "LIMIT_COLUMNS"]

#: A follower's arrival time may differ from the ACC's by at most this share for its saving to count [-].
ARRIVAL_TOLERANCE = 0.01
#: The deceleration a cut-in may cause at most [m/s^2].
CUT_IN_DECEL_MAX_MPS2 = 3.0
#: Behind the lead on PI cruise: the smallest time gap anywhere [s] and the share of the distance at t_gap.
MIN_TIME_GAP_S = 1.0
AT_GAP_SHARE_MIN = 0.95
#: The eco MPC's step median with a lead, at most [ms].
STEP_MS_MAX = 1.0

TRAFFIC_COLUMNS = ("road", "v_ref_mps", "lead", "controller", "fuel_ke_kg", "time_s", "avg_speed_mps",
                   "saving_vs_acc_pct", "arrival_ratio", "min_gap_m", "min_time_gap_s", "close_distance_share",
                   "end_time_gap_s", "violations", "filter_active_s", "max_decel_mps2", "step_ms_median",
                   "close_time_s")


@dataclass(frozen=True)
class TrafficRun:
    """One follower in one scenario (the evaluated stretch, KE-corrected fuel).

    Attributes
    ----------
    road, v_ref_mps, lead, controller : the scenario and the follower
    fuel_ke_kg, time_s, avg_speed_mps : fuel [kg], time [s] and average speed [m/s]
    saving_vs_acc_pct : ``100 (1 - fuel / fuel_ACC)`` [%] (0 for the ACC itself)
    arrival_ratio : time over the ACC's time [-]
    min_gap_m, min_time_gap_s, close_distance_share, violations, filter_active_s, max_decel_mps2 : the
        :class:`~ecocruise.control.FollowingMetrics`
    end_time_gap_s : the time gap at the end of the evaluated stretch [s] (a cut-in's recovery)
    step_ms_median : the controller's step median [ms]
    close_time_s : time at a time gap below ``t_gap`` [s]
    """

    road: str
    v_ref_mps: float
    lead: str
    controller: str
    fuel_ke_kg: float
    time_s: float
    avg_speed_mps: float
    saving_vs_acc_pct: float
    arrival_ratio: float
    min_gap_m: float
    min_time_gap_s: float
    close_distance_share: float
    end_time_gap_s: float
    violations: int
    filter_active_s: float
    max_decel_mps2: float
    step_ms_median: float
    close_time_s: float = 0.0

    @property
    def eco(self) -> bool:
        """An eco MPC (not the baseline ACC, not the clairvoyant DP's replay)."""
        return "Eco" in self.controller


@dataclass(frozen=True, eq=False)
class TrafficResult:
    """The scenario grid: one :class:`TrafficRun` per road, lead and controller, and the spacing it kept.

    ``showcase`` holds the runs of the first road behind the lead on PI cruise (for the report's figure).
    """

    runs: tuple[TrafficRun, ...]
    t_gap_s: float
    vehicle: str
    showcase: tuple[SimResult, ...] = ()
    limits: tuple[LimitRun, ...] = ()

    def rows(self) -> list[dict[str, object]]:
        return [asdict(r) for r in self.runs]

    def limit_rows(self) -> list[dict[str, object]]:
        return [asdict(r) for r in self.limits]

    def to_json(self) -> dict[str, object]:
        return {"t_gap_s": self.t_gap_s, "vehicle": self.vehicle, "runs": self.rows(), "limits": self.limit_rows()}


LIMIT_COLUMNS = ("road", "v_ref_mps", "controller", "fuel_ke_kg", "avg_speed_mps", "saving_vs_pi_line_pct",
                 "pi_line_extrapolated", "max_excess_mps", "violations", "filter_active_s", "step_ms_median",
                 "set_speed_avg_mps")
#: An eco run under the caps holds the capped set speed's average within this [m/s] (as on a free road).
LIMIT_SPEED_TOLERANCE_MPS = 0.1
#: The PI line's set points under the caps: the set point plus these [m/s].
LIMIT_PI_OFFSETS_MPS = (-1.0, -0.5, 0.0, 0.5, 1.0)


@dataclass(frozen=True)
class LimitRun:
    """One controller on a road under :func:`limit_layout`'s caps (the evaluated stretch, KE-corrected fuel).

    Attributes
    ----------
    road, v_ref_mps, controller : the case and the controller (``PI@23.5`` for the PI line's points)
    fuel_ke_kg, avg_speed_mps : fuel [kg] and average speed [m/s]
    saving_vs_pi_line_pct : ``100 (1 - fuel / PI line at the same average speed)`` [%] (nan for the PI line)
    pi_line_extrapolated : the average speed lies outside the PI line's (extrapolated from its two nearest points)
    max_excess_mps, violations, filter_active_s : the :class:`~ecocruise.control.LimitMetrics`
    step_ms_median : the controller's step median [ms]
    set_speed_avg_mps : the average speed of the set speed capped by the limits over the same stretch [m/s]
        (:func:`~ecocruise.control.set_speed_profile` at ``v_ref_mps``: what a cruise control holds there)
    """

    road: str
    v_ref_mps: float
    controller: str
    fuel_ke_kg: float
    avg_speed_mps: float
    saving_vs_pi_line_pct: float
    pi_line_extrapolated: bool
    max_excess_mps: float
    violations: int
    filter_active_s: float
    step_ms_median: float
    set_speed_avg_mps: float = math.nan


def limit_layout(road: Road, v_ref_mps: float) -> Road:
    """``road`` with the evaluation's speed limits (module notes): posted ``Vref + 1`` m/s, a 3 km zone 20 km/h
    lower from a quarter of the road and a 2 km zone 10 km/h lower from two thirds of it (never below 5 m/s)."""
    import dataclasses

    n = road.n_segments
    cap = np.full(n, v_ref_mps + 1.0)
    for start, length_m, drop_kmh in ((0.25, 3000.0, 20.0), (2.0 / 3.0, 2000.0, 10.0)):
        i0 = int(start * n)
        cap[i0:i0 + int(round(length_m / road.ds_m))] = max(v_ref_mps + 1.0 - drop_kmh / 3.6, 5.0)
    return dataclasses.replace(road, speed_limit_mps=cap, name=f"{road.name}+limits")


def _pi_line_at(speeds: np.ndarray, fuels: np.ndarray, v: float) -> tuple[float, bool]:
    """The PI line's fuel at the average speed ``v``: interpolated, or extrapolated from its two nearest points."""
    order = np.argsort(speeds)
    s, f = speeds[order], fuels[order]
    if s[0] <= v <= s[-1]:
        return float(np.interp(v, s, f)), False
    i = (0, 1) if v < s[0] else (-2, -1)
    slope = (f[i[1]] - f[i[0]]) / (s[i[1]] - s[i[0]])
    return float(f[i[0]] + slope * (v - s[i[0]])), True


def limits_grid(cases: list[tuple[Road, float]], vehicle: VehicleParams, tuner=None,  # noqa: ANN001
                pi_gains: PIGains | None = None, eval_margin_m: float = 1800.0) -> tuple[LimitRun, ...]:
    """Every case under :func:`limit_layout` (module notes): the PI line, the Eco-MPC and the AT-Eco-MPC."""
    from ..control import PI, SpeedLimitPolicy, set_speed_profile

    out: list[LimitRun] = []
    for road0, v_ref in cases:
        road = limit_layout(road0, float(v_ref))
        line = [(f"PI@{v_ref + o:g}", simulate(road, PI(gains=pi_gains, params=vehicle), v_ref + o,
                                               eval_margin_m=eval_margin_m)) for o in LIMIT_PI_OFFSETS_MPS]
        eco = [("Eco-MPC", simulate(road, EcoLMPC(params=vehicle), v_ref, eval_margin_m=eval_margin_m))]
        if tuner is not None:
            eco.append(("AT-Eco-MPC", simulate(road, EcoATMPC(tuner, params=vehicle), v_ref,
                                               eval_margin_m=eval_margin_m)))
        profile = set_speed_profile(road, float(v_ref), SpeedLimitPolicy())
        stretch_m = line[0][1].metrics.distance_m
        set_avg = stretch_m / profile.time_to_s(stretch_m)
        speeds = np.array([r.metrics.avg_speed_mps for _, r in line])
        fuels = np.array([r.metrics.fuel_ke_kg for _, r in line])
        for name, res in line + eco:
            m, lim = res.metrics, res.limits
            saving, extrapolated = math.nan, False
            if not name.startswith("PI@"):
                pi_fuel, extrapolated = _pi_line_at(speeds, fuels, m.avg_speed_mps)
                saving = 100.0 * (1.0 - m.fuel_ke_kg / pi_fuel)
            out.append(LimitRun(road=road.name, v_ref_mps=float(v_ref), controller=name, fuel_ke_kg=m.fuel_ke_kg,
                                avg_speed_mps=m.avg_speed_mps, saving_vs_pi_line_pct=saving,
                                pi_line_extrapolated=extrapolated, max_excess_mps=lim.max_excess_mps,
                                violations=lim.violations, filter_active_s=lim.filter_active_s,
                                step_ms_median=m.step_ms_median, set_speed_avg_mps=set_avg))
    return tuple(out)


def limits_claims(runs: tuple[LimitRun, ...], quick: bool = False) -> tuple[Claim, ...]:
    """The speed-limit goals (module notes) as claims, and the eco runs' speed holding under the caps; a quick run
    decides none of them."""
    if not runs:
        return ()
    not_quick = ("12 km roads: 'ecocruise reproduce --traffic' on the whole roads decides it" if quick else "")
    worst = max(runs, key=lambda r: r.max_excess_mps)
    n_viol = sum(r.violations for r in runs)
    eco = [r for r in runs if not r.controller.startswith("PI@")]
    least = min(eco, key=lambda r: r.saving_vs_pi_line_pct)
    worst_hold = max(eco, key=lambda r: abs(r.avg_speed_mps - r.set_speed_avg_mps))
    off = [r for r in eco if abs(r.avg_speed_mps - r.set_speed_avg_mps) > LIMIT_SPEED_TOLERANCE_MPS]
    return (
        Claim(key="limits_holds_speed", paper="(speed limits) the eco MPC holds the capped set speed on average",
              criterion=f"|average speed - the capped set speed's average| <= {LIMIT_SPEED_TOLERANCE_MPS:g} m/s, "
                        "every eco run under the limits",
              measured="; ".join(f"{r.controller} {r.road}: {r.avg_speed_mps - r.set_speed_avg_mps:+.3f} m/s"
                                 for r in eco)
                       + (f" (off: {', '.join(f'{r.controller} {r.road}' for r in off)})" if off else ""),
              value=abs(worst_hold.avg_speed_mps - worst_hold.set_speed_avg_mps),
              held=None if quick else not off, decided_by=f"{worst_hold.controller} on {worst_hold.road}",
              not_decided=not_quick),
        Claim(key="limits_respected", paper="(speed limits) no controller passes a limit by more than the allowance",
              criterion="0 points above cap + allowance (1 m/s), every controller on every road under the limits",
              measured=f"{n_viol} violations; at most {worst.max_excess_mps:+.2f} m/s over the cap",
              value=float(worst.max_excess_mps), held=None if quick else n_viol == 0,
              decided_by=f"{worst.controller} on {worst.road}", not_decided=not_quick),
        Claim(key="limits_saving", paper="(speed limits) the eco MPC never burns more than PI under the same limits",
              criterion="KE-corrected fuel at most the PI line's (PI under the same limits) at the eco run's "
                        "average speed, every eco run",
              measured="; ".join(f"{r.controller} {r.road}: {r.saving_vs_pi_line_pct:+.2f} %"
                                 + ("*" if r.pi_line_extrapolated else "") for r in eco),
              value=least.saving_vs_pi_line_pct, held=None if quick else least.saving_vs_pi_line_pct >= 0.0,
              decided_by=f"{least.controller} on {least.road}", not_decided=not_quick),
    )


#: The label of the clairvoyant DP's replay behind the lead.
DP_LABEL = "DP replay (known lead)"


def _clairvoyant_dp(road: Road, v_ref: float, vehicle: VehicleParams, lead, spacing: SpacingPolicy,  # noqa: ANN001
                    eval_margin_m: float, acc: dict[str, float]) -> dict[str, float] | None:
    """The fuel optimum behind the known lead on the evaluated stretch, replayed on the plant behind it.

    The exact DP takes the lead's arrival times as per-stage bounds (``DPBounds.arrival_min_s``,
    :func:`~ecocruise.model.lead_arrival_min_s`) and a terminal average speed that arrives 0.1 % after the ACC
    (which rides on the constraint; the lag grid needs that slack), within the eco MPC's speed band's top and
    down to half the set point. None where no profile meets the bounds.
    """
    from ..control import DPReplay, MPCConfig
    from ..model import lead_arrival_min_s
    from ..optimal import DPBounds, DPInfeasibleError, solve_dp
    from ..plant import PlantParams

    stretch = road.segment(0.0, road.length_m - eval_margin_m)
    arrival = lead_arrival_min_s(lead, stretch.positions_m, spacing.t_gap_s, spacing.standstill_m)
    target = acc["avg_speed_mps"] / 1.001
    v_lo = max(5.0, 0.5 * v_ref)
    bounds = DPBounds(v_min_mps=v_lo, v_max_mps=v_ref + 3.0, v_avg_min_mps=v_lo, v_avg_max_mps=v_ref + 3.0,
                      torque_min_nm=MPCConfig.for_vehicle(vehicle).torque_min_nm, torque_max_nm=None, v_init_mps=v_ref,
                      v_avg_target_mps=min(target, v_ref + 3.0), arrival_min_s=tuple(arrival))
    try:
        sol = solve_dp(stretch, v_ref, vehicle, bounds, method="exact")
    except DPInfeasibleError:
        return None
    pt = vehicle.powertrain
    replay = DPReplay(sol.torque_nm, lag_s=pt.torque_time_constant_s, modes=sol.modes, reengage_s=pt.neutral_reengage_s)
    _, m = _run(stretch, v_ref, replay, lead, spacing, 0.0, PlantParams(vehicle=vehicle))
    return m


def _run(road: Road, v_ref: float, ctrl, lead, spacing: SpacingPolicy,  # noqa: ANN001
         eval_margin_m: float, plant_params=None) -> tuple[SimResult, dict[str, float]]:  # noqa: ANN001
    res = simulate(road, ctrl, v_ref, lead=lead, spacing=spacing, eval_margin_m=eval_margin_m,
                   plant_params=plant_params)
    f = res.following
    n = res.n_eval
    end_tg = float(res.gap_m[n] / max(res.v_mps[n], 1e-9)) if res.gap_m is not None else math.nan
    return res, dict(fuel_ke_kg=res.metrics.fuel_ke_kg, time_s=res.metrics.time_s,
                     avg_speed_mps=res.metrics.avg_speed_mps, min_gap_m=f.min_gap_m, min_time_gap_s=f.min_time_gap_s,
                     close_distance_share=f.close_distance_share, end_time_gap_s=end_tg, violations=f.violations,
                     filter_active_s=f.filter_active_s, max_decel_mps2=f.max_decel_mps2, close_time_s=f.close_time_s,
                     step_ms_median=res.metrics.step_ms_median)


def traffic_grid(cases: list[tuple[Road, float]], vehicle: VehicleParams, tuner=None,  # noqa: ANN001
                 leads: tuple[str, ...] = BUILTIN_LEADS, spacing: SpacingPolicy | None = None,
                 pi_gains: PIGains | None = None, eval_margin_m: float = 1800.0,
                 progress: bool = False, log: Callable[[str], None] | None = None,
                 limits: bool = True) -> TrafficResult:
    """Run every ``(road, v_ref [m/s])`` case behind every lead of ``leads`` (module notes).

    Parameters
    ----------
    cases : the roads and set points
    vehicle : the ego (and the lead on PI cruise)
    tuner : the eco network (a :class:`~ecocruise.tuning.GammaTuner` trained with the eco formulation) for the
        AT-Eco-MPC; None runs the ACC and the Eco-MPC only
    leads : built-in lead names
    spacing : the spacing policy of every follower and of the safety filter (default
        :class:`~ecocruise.control.SpacingPolicy`)
    pi_gains : the PI of the ACC and of the lead on PI cruise (the vehicle's own baseline, e.g. a truck's downhill
        speed control; None: :meth:`~ecocruise.control.PIGains.for_vehicle`)
    eval_margin_m : the metrics stop this far before each road's end [m]
    progress : a tqdm bar on stderr
    log : one line per scenario
    limits : also run the speed-limit cases (:func:`limits_grid`)
    """
    spacing = SpacingPolicy() if spacing is None else spacing
    say = log if log is not None else (lambda _m: None)
    runs: list[TrafficRun] = []
    showcase: tuple[SimResult, ...] = ()
    work = [(road, float(v), name) for road, v in cases for name in leads]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(work), desc="traffic scenarios", unit="scenario", leave=False)
    try:
        for road, v_ref, name in work:
            lead = builtin_lead(name, road, v_ref, vehicle, spacing, pi_gains=pi_gains)
            followers = [ACC(params=vehicle, policy=spacing, pi_gains=pi_gains),
                         EcoLMPC(params=vehicle, spacing=spacing)]
            if tuner is not None:
                followers.append(EcoATMPC(tuner, params=vehicle, spacing=spacing))
            results = [_run(road, v_ref, c, lead, spacing, eval_margin_m) for c in followers]
            base = results[0][1]
            for ctrl, (_res, m) in zip(followers, results, strict=True):
                runs.append(TrafficRun(road=road.name, v_ref_mps=v_ref, lead=name, controller=ctrl.name,
                                       saving_vs_acc_pct=100.0 * (1.0 - m["fuel_ke_kg"] / base["fuel_ke_kg"]),
                                       arrival_ratio=m["time_s"] / base["time_s"], **m))
            if not showcase and name == "pi-cruise":
                showcase = tuple(r for r, _ in results)
            eco = runs[-1]
            if name == "pi-cruise":
                dp = _clairvoyant_dp(road, v_ref, vehicle, lead, spacing, eval_margin_m, base)
                if dp is None:
                    say(f"traffic {road.name}@{v_ref:g} behind {name}: the DP with the known lead found no profile")
                else:
                    runs.append(TrafficRun(road=road.name, v_ref_mps=v_ref, lead=name, controller=DP_LABEL,
                                           saving_vs_acc_pct=100.0 * (1.0 - dp["fuel_ke_kg"] / base["fuel_ke_kg"]),
                                           arrival_ratio=dp["time_s"] / base["time_s"], **dp))
            say(f"traffic {road.name}@{v_ref:g} behind {name}: {eco.controller} {eco.saving_vs_acc_pct:+.2f} % vs "
                f"ACC at {eco.arrival_ratio:.4f} of its time, min time gap {eco.min_time_gap_s:.2f} s, "
                f"{sum(r.violations for r in runs[-len(followers):])} violations")
            if bar is not None:
                bar.update()
    finally:
        if bar is not None:
            bar.close()
    limit_runs: tuple[LimitRun, ...] = ()
    if limits:
        limit_runs = limits_grid(cases, vehicle, tuner, pi_gains, eval_margin_m)
        for r in limit_runs:
            if not r.controller.startswith("PI@"):
                say(f"limits {r.road}@{r.v_ref_mps:g}: {r.controller} {r.saving_vs_pi_line_pct:+.2f} % vs the PI line "
                    f"at {r.avg_speed_mps:.2f} m/s, at most {r.max_excess_mps:+.2f} m/s over a cap")
    return TrafficResult(runs=tuple(runs), t_gap_s=spacing.t_gap_s, vehicle=vehicle.name, showcase=showcase,
                         limits=limit_runs)


def traffic_claims(traffic: TrafficResult, quick: bool = False) -> tuple[Claim, ...]:
    """The traffic goals (module notes) as claims. A quick run (12 km roads) decides only the step time."""
    runs = traffic.runs
    eco = [r for r in runs if r.eco]
    behind_pi = [r for r in eco if r.lead == "pi-cruise"]
    cut_in = [r for r in runs if r.lead == "cut-in"]
    not_quick = ("12 km roads: the traffic grid of 'ecocruise reproduce --traffic' on the whole roads decides it"
                 if quick else "")
    claims: list[Claim] = []
    n_viol = sum(r.violations for r in runs)
    worst_decel = max((r.max_decel_mps2 for r in cut_in), default=math.nan)
    worst_end = min((r.end_time_gap_s for r in cut_in), default=math.nan)
    closest = min(runs, key=lambda r: r.min_time_gap_s)
    safe_by = (f"{sum(r.violations > 0 for r in runs)} runs with a violation" if n_viol else
               f"closest: {closest.controller} on {closest.road} behind {closest.lead}, time gap "
               f"{closest.min_time_gap_s:.2f} s")
    held = n_viol == 0 and (not cut_in or (worst_decel <= CUT_IN_DECEL_MAX_MPS2 + 0.05
                                           and worst_end >= traffic.t_gap_s))
    claims.append(Claim(
        key="traffic_safe", paper="(traffic) no controller ever comes closer than the safe distance",
        criterion=f"0 safe-distance violations over {len(runs)} runs; after the cut-in the time gap back at "
                  f">= t_gap = {traffic.t_gap_s:g} s and no deceleration beyond {CUT_IN_DECEL_MAX_MPS2:g} m/s^2",
        measured=f"{n_viol} violations; cut-in: hardest deceleration {worst_decel:.2f} m/s^2, time gap at the end "
                 f">= {worst_end:.2f} s", value=float(n_viol),
        held=None if quick else held, decided_by=safe_by, not_decided=not_quick))
    if behind_pi:
        tg_run = min(behind_pi, key=lambda r: r.min_time_gap_s)
        tg = tg_run.min_time_gap_s
        close = max(r.close_distance_share for r in behind_pi)
        claims.append(Claim(
            key="traffic_gap", paper="(traffic) the eco MPC keeps its time gap behind a lead on PI cruise",
            criterion=f"time gap >= {MIN_TIME_GAP_S:g} s everywhere and >= t_gap on >= "
                      f"{100 * AT_GAP_SHARE_MIN:g} % of the distance, every eco run behind the PI-cruise lead",
            measured=f"smallest time gap {tg:.2f} s; at most {100 * close:.1f} % of the distance below t_gap",
            value=tg, held=None if quick else (tg >= MIN_TIME_GAP_S and close <= 1.0 - AT_GAP_SHARE_MIN),
            decided_by=f"{tg_run.controller} on {tg_run.road}@{tg_run.v_ref_mps:g}: {tg:.2f} s",
            not_decided=not_quick))
        same_time = [r for r in behind_pi if abs(r.arrival_ratio - 1.0) <= ARRIVAL_TOLERANCE]
        worst = min(behind_pi, key=lambda r: r.saving_vs_acc_pct)
        claims.append(Claim(
            key="traffic_saving", paper="(traffic) behind a lead the eco MPC burns less than an ACC",
            criterion=f"KE-corrected fuel below the ACC's at an arrival time within {100 * ARRIVAL_TOLERANCE:g} % "
                      "of its, every eco run behind the PI-cruise lead",
            measured="; ".join(f"{r.controller} {r.road}@{r.v_ref_mps:g}: {r.saving_vs_acc_pct:+.2f} % "
                               f"(time x{r.arrival_ratio:.4f})" for r in behind_pi),
            value=worst.saving_vs_acc_pct,
            held=None if quick else (len(same_time) == len(behind_pi) and worst.saving_vs_acc_pct > 0.0),
            decided_by=f"{worst.controller} on {worst.road}@{worst.v_ref_mps:g}", not_decided=not_quick))
    if eco:
        slow = max(eco, key=lambda r: r.step_ms_median)
        claims.append(Claim(
            key="traffic_step", paper="(traffic) the eco MPC with a lead steps in real time",
            criterion=f"step median <= {STEP_MS_MAX:g} ms with the lead, every eco run",
            measured=f"at most {slow.step_ms_median:.3f} ms ({slow.controller} on {slow.road} behind {slow.lead})",
            value=slow.step_ms_median, held=slow.step_ms_median <= STEP_MS_MAX,
            decided_by=f"{slow.controller} on {slow.road}@{slow.v_ref_mps:g} behind {slow.lead}"))
    return tuple(claims) + limits_claims(traffic.limits, quick)


def traffic_html(traffic: TrafficResult, figure_uri: str | None = None) -> str:
    """The report's traffic section: the scenario table (and the showcase figure's data URI, if given)."""
    e = html.escape
    parts = [f"<h2>Traffic: {e(traffic.vehicle)} behind each built-in lead, t_gap = {traffic.t_gap_s:g} s</h2>",
             "<p class='small'>Every follower has the same spacing policy and the same safety filter on the plant. "
             "Savings are KE-corrected against the baseline ACC of the same scenario, whose arrival time the "
             "followers share (the ratio is given).</p>",
             "<div class='tw' style='overflow-x:auto'><table><thead><tr><th class='l'>road</th><th>Vref [m/s]</th>"
             "<th class='l'>lead</th>"
             "<th class='l'>controller</th><th>fuel KE [kg]</th><th>saving vs ACC [%]</th><th>time / ACC's</th>"
             "<th>min gap [m]</th><th>min time gap [s]</th><th>below t_gap [% of distance / s]</th><th>violations</th>"
             "<th>filter active [s]</th><th>hardest decel [m/s^2]</th><th>step median [ms]</th></tr></thead><tbody>"]
    for r in traffic.runs:
        parts.append(f"<tr><td class='l'>{e(r.road)}</td><td>{r.v_ref_mps:g}</td><td class='l'>{e(r.lead)}</td>"
                     f"<td class='l'>{e(r.controller)}</td><td>{r.fuel_ke_kg:.4f}</td>"
                     f"<td>{r.saving_vs_acc_pct:+.2f}</td><td>{r.arrival_ratio:.4f}</td><td>{r.min_gap_m:.1f}</td>"
                     f"<td>{r.min_time_gap_s:.2f}</td>"
                     f"<td>{100 * r.close_distance_share:.1f} / {r.close_time_s:.1f}</td>"
                     f"<td>{r.violations}</td><td>{r.filter_active_s:.1f}</td><td>{r.max_decel_mps2:.2f}</td>"
                     f"<td>{r.step_ms_median:.3f}</td></tr>")
    parts.append("</tbody></table></div>")
    if traffic.limits:
        parts.append("<h3>Speed limits (posted Vref + 1 m/s, a 3 km zone 20 km/h lower, a 2 km zone 10 km/h lower)</h3>"
                     "<div class='tw' style='overflow-x:auto'><table><thead><tr><th class='l'>road</th>"
                     "<th>Vref [m/s]</th><th class='l'>controller</th><th>avg speed [m/s]</th><th>fuel KE [kg]</th>"
                     "<th>saving vs PI line at equal speed [%]</th><th>avg - capped set speed's avg [m/s]</th>"
                     "<th>max over cap [m/s]</th><th>violations</th>"
                     "<th>ceiling active [s]</th><th>step median [ms]</th></tr></thead><tbody>")
        for r in traffic.limits:
            star = "*" if r.pi_line_extrapolated else ""
            parts.append(f"<tr><td class='l'>{e(r.road)}</td><td>{r.v_ref_mps:g}</td><td class='l'>{e(r.controller)}"
                         f"</td><td>{r.avg_speed_mps:.3f}</td><td>{r.fuel_ke_kg:.4f}</td>"
                         f"<td>{r.saving_vs_pi_line_pct:+.2f}{star}</td>"
                         f"<td>{r.avg_speed_mps - r.set_speed_avg_mps:+.3f}</td><td>{r.max_excess_mps:+.2f}</td>"
                         f"<td>{r.violations}</td><td>{r.filter_active_s:.1f}</td><td>{r.step_ms_median:.3f}</td></tr>")
        parts.append("</tbody></table></div>")
    if figure_uri:
        parts.append(f"<h3>Gap and time gap behind the lead on PI cruise ({e(traffic.runs[0].road)})</h3>"
                     f"<img alt='traffic' src='{figure_uri}'>")
    return "".join(parts)


def traffic_summary(traffic: TrafficResult) -> dict[str, float]:
    """Headline figures: the smallest eco saving behind the PI-cruise lead, violations, the slowest step."""
    eco = [r for r in traffic.runs if r.eco]
    pi = [r for r in eco if r.lead == "pi-cruise"]
    return {"runs": float(len(traffic.runs)), "violations": float(sum(r.violations for r in traffic.runs)),
            "min_eco_saving_vs_acc_pct": float(min((r.saving_vs_acc_pct for r in pi), default=np.nan)),
            "max_eco_step_ms_median": float(max((r.step_ms_median for r in eco), default=np.nan))}
