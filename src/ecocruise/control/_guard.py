"""The filters between a controller and the plant: the safety filter behind a lead and the speed ceiling of a
road's caps, applied every filter period whoever drives (:func:`~ecocruise.control.simulate`, the Gymnasium
environment of :mod:`ecocruise.interop`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..model import Road, equilibrium_torque_nm
from ..plant import Plant
from ._limits import SpeedCeiling, SpeedLimitPolicy
from ._safety import FollowingMetrics, LeadTracker, SafetyFilter, stopping_distance_m

__all__ = ["PlantGuard", "LimitMetrics", "accumulate"]


@dataclass(frozen=True)
class LimitMetrics:
    """How a run kept the road's speed caps (over the evaluated stretch, checked every filter period).

    Attributes
    ----------
    allowance_mps : the policy's allowance over the cap [m/s]
    max_excess_mps : the largest speed above the cap [m/s] (negative: always below it; nan: no cap on the stretch)
    violations : filter periods above ``cap + allowance``
    filter_active_s : time the plant's ceiling capped the request [s]
    """

    allowance_mps: float
    max_excess_mps: float
    violations: int
    filter_active_s: float


def accumulate(acc: dict[str, float], log, torque_nm: float) -> None:  # noqa: ANN001
    """Add one plant advance to the segment's time-weighted sums."""
    dt = log.t_end_s - log.t_start_s
    acc["treq"] += torque_nm * dt
    acc["tdel"] += log.torque_delivered_nm * dt
    acc["teng"] += log.engine_torque_mean_nm * dt
    acc["weng"] += log.omega_e_mean_rad_s * dt
    acc["brake"] += log.brake_force_mean_n * dt
    acc["cut"] += log.fuel_cut_time_s
    acc["neutral"] += log.neutral_time_s
    acc["brake_j"] += log.brake_energy_j


class PlantGuard:
    """The filters between the controller and the plant: it advances the plant in pieces of one filter period,
    each with the request capped by the :class:`SafetyFilter` behind a lead and by the speed ceiling of the
    road's caps, and keeps the following and the speed-limit statistics."""

    def __init__(self, plant: Plant, road: Road, tracker: LeadTracker | None, safety: SafetyFilter | None,
                 ceiling: SpeedCeiling | None, limits: SpeedLimitPolicy) -> None:
        self.plant, self.tracker, self.safety, self.road = plant, tracker, safety, road
        self.ceiling, self.limits = ceiling, limits
        self.period_s = limits.filter_period_s if safety is None else safety.policy.filter_period_s
        if safety is not None:
            self.a_e, self.a_l = safety.policy.limits(safety.params)
        self.cap = road.speed_cap_mps(limits.lateral_accel_mps2)
        self.min_gap = self.min_tgap = self.min_margin = math.inf
        self.close_m = self.close_s = self.follow_m = self.active_s = self.max_decel = self.max_ego_decel = 0.0
        self.violations = 0
        self.limit_excess = -math.inf  # stays -inf while no piece has met a finite cap
        self.limit_violations = 0
        self.limit_active_s = 0.0

    def advance(self, torque_nm: float, distance_m: float, mode: int, acc: dict[str, float] | None,
                evaluated: bool, seen: tuple[float, float, float] | None) -> object:
        """Advance ``distance_m`` [m] under the filters; ``seen`` is the lead as the controller saw it now.

        ``acc``: the segment's running sums that :func:`simulate` keeps (None: none); ``evaluated``: the piece
        counts in the following and limit statistics.
        """
        plant, safety = self.plant, self.safety
        left = distance_m
        log = None
        first = True
        vehicle = plant.params.vehicle
        while left > 1e-9:
            st = plant.state
            v = max(st.v_mps, 0.1)
            piece = min(left, max(v * self.period_s, 0.05))
            if left - piece < 0.05 * piece:
                piece = left  # no sliver at the end of the segment
            if not first and self.tracker is not None:  # the first piece starts where the controller looked
                seen = self.tracker.observe(st.time_s, st.position_m, st.v_mps)
            first = False
            request = torque_nm
            grade = float(self.road.grade_at(st.position_m))
            if seen is not None:
                gap, vl, al = seen
                cap_a = safety.accel_cap_mps2(st.v_mps, gap, vl, al)
                cap = safety.torque_cap_nm(st.v_mps, grade, cap_a)
                if cap < request:
                    request = cap
                if evaluated:
                    self._record(st.v_mps, gap, vl, piece, request < torque_nm, cap_a)
            limited = False
            if self.ceiling is not None:
                # The speed at the end of the piece at most the ceiling there, at a constant deceleration.
                v_end = float(self.ceiling.at(st.position_m + piece))
                a_cap = (v_end * v_end - st.v_mps * st.v_mps) / (2.0 * piece)
                cap = float(equilibrium_torque_nm(st.v_mps, grade, vehicle)) + a_cap / vehicle.alpha0
                if cap < request:
                    request, limited = cap, True
                if evaluated:
                    self._check_limit(st.v_mps, st.position_m)
            v_before = st.v_mps
            log = plant.advance(request, piece, mode)
            if evaluated:
                dt = log.t_end_s - log.t_start_s
                if seen is not None:
                    self.active_s += dt if request < torque_nm and not limited else 0.0
                    if dt > 0:
                        self.max_ego_decel = max(self.max_ego_decel, (v_before - plant.state.v_mps) / dt)
                self.limit_active_s += dt if limited else 0.0
            if acc is not None:
                accumulate(acc, log, request)
            left -= piece
        return log

    def _check_limit(self, v: float, position_m: float) -> None:
        cap = float(self.cap[self.road.index_at(position_m)])
        if math.isfinite(cap):
            self.limit_excess = max(self.limit_excess, v - cap)
            self.limit_violations += int(v > cap + self.limits.allowance_mps)

    def limit_metrics(self) -> LimitMetrics:
        return LimitMetrics(allowance_mps=self.limits.allowance_mps,
                            max_excess_mps=self.limit_excess if math.isfinite(self.limit_excess) else math.nan,
                            violations=self.limit_violations, filter_active_s=self.limit_active_s)

    def _record(self, v: float, gap: float, vl: float, piece: float, active: bool, cap_a: float) -> None:
        pol = self.safety.policy
        d_stop = float(stopping_distance_m(v, vl, pol.standstill_m, self.a_e, self.a_l))
        self.min_gap = min(self.min_gap, gap)
        self.min_tgap = min(self.min_tgap, gap / max(v, 1e-9))
        self.min_margin = min(self.min_margin, gap - d_stop)
        self.violations += int(gap < d_stop)
        self.follow_m += piece
        if gap < pol.t_gap_s * v:
            self.close_m += piece
            self.close_s += piece / max(v, 0.1)
        if active:
            self.max_decel = max(self.max_decel, -cap_a)

    def metrics(self, name: str) -> FollowingMetrics:
        pol = self.safety.policy
        nan = math.nan
        return FollowingMetrics(
            lead=name, t_gap_s=pol.t_gap_s, min_gap_m=self.min_gap if self.follow_m else nan,
            min_time_gap_s=self.min_tgap if self.follow_m else nan,
            close_distance_share=self.close_m / self.follow_m if self.follow_m else 0.0,
            violations=self.violations, min_margin_m=self.min_margin if self.follow_m else nan,
            filter_active_s=self.active_s, max_filter_decel_mps2=self.max_decel, following_distance_m=self.follow_m,
            max_decel_mps2=self.max_ego_decel, close_time_s=self.close_s)
