"""Speed limits and curves: the set speed capped by the limit ahead, and the ceiling no controller can pass.

A road may carry a posted limit per segment and, where its positions are known, a curve speed
(:meth:`ecocruise.model.Road.speed_cap_mps`: ``min(limit, sqrt(a_lat / kappa))``). Two speed profiles follow
from the caps, both of the kinematic form

``v(s)^2 = min( (cap(s) + offset)^2,  min_{s' > s} (cap(s') + offset)^2 + 2 a (s' - s) )``

(at every position the speed from which a lower cap ahead is reached by decelerating at ``a``; exact and O(1)
per query with the running minimum over the segments ahead, :class:`SpeedCeiling`):

* the **set speed**: ``min(Vref, v(s))`` with ``offset = 0`` and the comfortable ``set_decel_mps2`` (0.5 m/s^2,
  what a driver's coast-down to a sign looks like): the PI and the ACC track it, the eco MPC's band follows it
  and its speed holding counts its time deficit against the time the set speed would take (``T_ref(x) =
  int_0^x ds / v_set``); the same profile without the top ``Vref`` and with ``offset = allowance -
  2 filter_margin`` (0.4 m/s) is the highest speed a controller aims for (the MPC band's top, the PI's brake
  speed), a margin below the ceiling;
* the **ceiling** on the plant: ``offset = allowance - filter_margin`` (1.0 - 0.3 m/s) and half the ego's
  braking limit (3 m/s^2 for the cars, 1.8 for the truck): every ``filter_period_s`` the filter between the
  controller and the plant caps the request so that the speed at the end of the period is at most the ceiling
  there (``a <= (v_c(s + v dt)^2 - v^2) / (2 v dt)``, turned into a torque through eq. 1), so that no point of a
  run passes ``cap + allowance`` whatever the controller asks. A controller that respects the set speed never
  meets it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..model import DEFAULT_LATERAL_ACCEL_MPS2, Road, VehicleParams
from ._safety import ego_brake_limit_mps2

__all__ = ["SpeedLimitPolicy", "SpeedCeiling", "set_speed_profile", "band_top_profile", "plant_ceiling",
           "RoutePreview"]


@dataclass(frozen=True)
class SpeedLimitPolicy:
    """How the controllers and the plant's filter respect a road's speed caps (module notes).

    Parameters
    ----------
    allowance_mps : no point of a run may exceed the cap by more than this [m/s]
    lateral_accel_mps2 : lateral-acceleration limit of the curve speed [m/s^2]
    set_decel_mps2 : the set speed comes down to a lower cap ahead at this deceleration [m/s^2]
    filter_margin_mps : the plant's ceiling sits this far below ``cap + allowance`` [m/s] (the torque lag and the
        filter's period), ``< allowance_mps``
    filter_decel_fraction : the ceiling's deceleration, as a share of the ego's braking limit [-]
    filter_period_s : how often the filter acts [s]
    """

    allowance_mps: float = 1.0
    lateral_accel_mps2: float = DEFAULT_LATERAL_ACCEL_MPS2
    set_decel_mps2: float = 0.5
    filter_margin_mps: float = 0.3
    filter_decel_fraction: float = 0.5
    filter_period_s: float = 0.1

    def __post_init__(self) -> None:
        for name in ("allowance_mps", "lateral_accel_mps2", "set_decel_mps2", "filter_margin_mps",
                     "filter_decel_fraction", "filter_period_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"SpeedLimitPolicy.{name} must be a finite number > 0, got {value!r}")
        if self.filter_margin_mps >= self.allowance_mps:
            raise ValueError("SpeedLimitPolicy.filter_margin_mps must be below allowance_mps")
        if self.filter_decel_fraction > 1.0:
            raise ValueError("SpeedLimitPolicy.filter_decel_fraction must be <= 1 (a share of the brakes)")


class SpeedCeiling:
    """A kinematic speed profile under per-segment caps (module notes).

    Parameters
    ----------
    cap_mps : (n,) cap of each segment [m/s] (``inf``: none)
    ds_m : segment length [m]
    decel_mps2 : deceleration towards a lower cap ahead [m/s^2]
    offset_mps : added to every cap [m/s]
    top_mps : the profile never exceeds this [m/s] (``inf``: no top)
    """

    def __init__(self, cap_mps: ArrayLike, ds_m: float, decel_mps2: float, offset_mps: float = 0.0,
                 top_mps: float = math.inf) -> None:
        cap = np.asarray(cap_mps, dtype=float) + offset_mps
        self.ds_m, self.decel_mps2 = float(ds_m), float(decel_mps2)
        self.cap_sq = np.minimum(cap, top_mps) ** 2
        n = cap.size
        starts = np.arange(n) * self.ds_m
        # W_i = min_{j > i} cap_j^2 + 2 a s_j: what the caps ahead allow at a position of segment i.
        term = self.cap_sq + 2.0 * self.decel_mps2 * starts
        ahead = np.minimum.accumulate(term[::-1])[::-1]
        self._ahead = np.append(ahead[1:], np.inf)
        grid = np.arange(n + 1) * self.ds_m
        starts_v = self.at(grid[:-1])
        mid = self.at(grid[:-1] + 0.5 * self.ds_m)
        # The speed at each segment's end, within that segment (a lower cap after it starts at its start).
        ends_v = self._speed(np.arange(n), grid[1:])
        # Simpson on each segment: the time the profile takes from the start to each grid point [s].
        seg_t = self.ds_m / 6.0 * (1.0 / starts_v + 4.0 / mid + 1.0 / np.maximum(ends_v, 1e-9))
        self._time_grid = np.concatenate([[0.0], np.cumsum(seg_t)])

    def _speed(self, i: np.ndarray, s: np.ndarray) -> np.ndarray:
        """The profile's speed [m/s] at positions ``s`` [m] taken within segments ``i``."""
        return np.sqrt(np.maximum(np.minimum(self.cap_sq[i], self._ahead[i] - 2.0 * self.decel_mps2 * s), 0.0))

    def at(self, position_m: ArrayLike) -> np.ndarray:
        """The profile's speed [m/s] at ``position_m`` [m] (the last segment's past the end)."""
        s = np.asarray(position_m, dtype=float)
        return self._speed(np.clip(np.floor(s / self.ds_m + 1e-9).astype(int), 0, self.cap_sq.size - 1), s)

    def time_to_s(self, position_m: float) -> float:
        """The time the profile takes from the start to ``position_m`` [m] [s]."""
        s = float(position_m)
        k = int(min(max(math.floor(s / self.ds_m + 1e-9), 0), self.cap_sq.size - 1))
        rest = s - k * self.ds_m
        if rest <= 0.0:
            return float(self._time_grid[min(k, self._time_grid.size - 1)])
        v_a, v_m, v_b = self.at(np.array([k * self.ds_m, k * self.ds_m + 0.5 * rest, s]))
        return float(self._time_grid[k] + rest / 6.0 * (1.0 / v_a + 4.0 / v_m + 1.0 / v_b))


def _profile(road: Road, policy: SpeedLimitPolicy, decel_mps2: float, offset_mps: float,
             top_mps: float = math.inf) -> SpeedCeiling | None:
    """A :class:`SpeedCeiling` under ``road``'s caps at the policy's lateral acceleration; None without caps."""
    cap = road.speed_cap_mps(policy.lateral_accel_mps2)
    return None if cap is None else SpeedCeiling(cap, road.ds_m, decel_mps2, offset_mps, top_mps)


def set_speed_profile(road: Road, v_ref_mps: float, policy: SpeedLimitPolicy) -> SpeedCeiling | None:
    """The set speed ``min(Vref, v(s))`` under ``road``'s caps (module notes); None for a road without caps."""
    return _profile(road, policy, policy.set_decel_mps2, 0.0, float(v_ref_mps))


def band_top_profile(road: Road, policy: SpeedLimitPolicy) -> SpeedCeiling | None:
    """The highest speed a controller aims for under the caps, ``v(s)`` with ``offset = allowance -
    2 filter_margin`` (a margin below the plant's ceiling, so that a controller that aims there does not ride on
    it) and the set speed's deceleration (module notes): the MPCs' band top and the PI's brake speed; None for a
    road without caps."""
    return _profile(road, policy, policy.set_decel_mps2, policy.allowance_mps - 2.0 * policy.filter_margin_mps)


def plant_ceiling(road: Road, policy: SpeedLimitPolicy, params: VehicleParams) -> SpeedCeiling | None:
    """The ceiling the plant's filter keeps (module notes); None for a road without caps."""
    return _profile(road, policy, policy.filter_decel_fraction * ego_brake_limit_mps2(params),
                    policy.allowance_mps - policy.filter_margin_mps)


@dataclass(frozen=True)
class RoutePreview:
    """What an MPC law sees of the speed caps at an update.

    Attributes
    ----------
    set_speed_mps : (N,) the capped set speed at the ends of the plan's segments 1..N (the speeds V(2..N+1)) [m/s]
    band_top_mps : (N,) the highest speed the plan may reach there (:func:`band_top_profile`) [m/s]
    reference_time_s : the time the capped set speed takes from the start to here [s]
    """

    set_speed_mps: np.ndarray
    band_top_mps: np.ndarray
    reference_time_s: float
