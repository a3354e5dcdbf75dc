"""The eco MPC behind a lead: the time gap as a constraint on arrival times, and the lead's prediction.

In the space domain a time gap is a constraint on *when* the ego reaches each position. With the lead's rear
passing position ``x`` at time ``T_l(x)``, the ego keeps the gap ``t_gap`` plus the standstill distance ``d0``
when it reaches every position ``s`` no earlier than

``t_e(s) >= T_l(s + d0) + t_gap``

(at equal speeds ``v`` this is the gap ``d0 + t_gap v`` of :class:`~ecocruise.control.SpacingPolicy`). The
ego's arrival at the end of the plan's segment k is ``t0 + sum_{i<=k} ds / V(i)``: the segment times the price
of time already weighs. Each ``ds / V`` is replaced by its tangent at the measured speed ``Vh``, ``ds/Vh -
ds/Vh^2 (V - Vh)``, which lies below the convex ``ds / V``: the linear row never lets the plan arrive earlier
than the true constraint allows. With ``V = V0 + o + S u`` (:mod:`ecocruise.control._eco_qp`) the row of stage
k = 2..N is

``-(sum_{i<=k} S[i] u) >= [R_k - k ds/Vh + (ds/Vh^2) sum_{i<=k} (V0 + o_i - Vh)] / (ds/Vh^2)``,

with ``R_k = T_l(s0 + k ds + d0) + t_gap,k - t0`` the required time from now: one fixed row matrix (the
running sums of the speed matrix) and a lower side per step. The rows are soft (:class:`FollowSettings`
weights, in seconds of shortfall) so that a plan that cannot keep the gap (a cut-in) still has a solution; the
safety filter on the plant keeps the hard floor whatever the plan does.

The lead's prediction
---------------------
Positions the lead has passed take their times from the lead's track, as the ego's radar recorded it at each
update (a position passed before the first record is extrapolated back at the lead's present speed). Ahead of
the lead, it is predicted to keep its measured acceleration for ``accel_window_s`` (2 s, openpilot's
longitudinal planner extrapolates the lead the same way over its first seconds) and its speed after that,
never below ``min_speed_mps``; the prediction is made anew at every update.

The required gap
----------------
When the ego is closer than ``t_gap`` (a cut-in, a lead that braked), the required gap starts at the present one
and reaches ``t_gap`` linearly over ``recovery_s`` (10 s) of the ego's time: the plan opens the gap gently
instead of braking hard for a constraint it cannot meet at once.

Speed holding behind a lead
---------------------------
While the plan is held back by the lead (a gap row within ``limited_slack_s`` of its side), the set speed
cannot be held and is not the law's to hold: the speed-holding feedback holds its state, and the time lost
against Vref meanwhile (``dt - dx / Vref``) is left out of the time deficit it corrects (so that the ego does not
race to make up the lead's pace once the road is clear). With a 1.8 km horizon a plan is held back by a slower
lead even when it is still far: the end of the plan would reach it.
"""

from __future__ import annotations

import numpy as np

from ._eco_settings import FollowSettings

__all__ = ["LeadTrack", "lead_travel_time_s", "gap_row_lower"]


def lead_travel_time_s(distance_m: np.ndarray, v_lead_mps: float, a_lead_mps2: float, window_s: float,
                       min_speed_mps: float) -> np.ndarray:
    """Time [s] the predicted lead takes to cover ``distance_m`` [m] (>= 0) from now (module notes).

    Constant acceleration ``a_lead_mps2`` for ``window_s`` [s] (until it reaches ``min_speed_mps``), then constant
    speed.
    """
    d = np.maximum(np.asarray(distance_m, dtype=float), 0.0)
    v = max(float(v_lead_mps), min_speed_mps)
    a = float(a_lead_mps2) if window_s > 0 else 0.0
    if a < 0.0:
        t_w = min(window_s, (v - min_speed_mps) / -a)
    else:
        t_w = window_s if a > 0.0 else 0.0
    v_end = v + a * t_w
    d_w = v * t_w + 0.5 * a * t_w * t_w
    out = np.empty_like(d)
    inside = d <= d_w
    if a != 0.0 and np.any(inside):
        # d = v t + a t^2 / 2 on the window: the root that is reached first.
        out[inside] = 2.0 * d[inside] / (v + np.sqrt(np.maximum(v * v + 2.0 * a * d[inside], 0.0)))
    elif np.any(inside):
        out[inside] = d[inside] / v
    out[~inside] = t_w + (d[~inside] - d_w) / v_end
    return out


class LeadTrack:
    """The lead's rear position over time, as the ego saw it at its updates (times and positions ascending)."""

    def __init__(self) -> None:
        self.time_s: list[float] = []
        self.position_m: list[float] = []

    def record(self, time_s: float, position_m: float) -> None:
        """Add the lead's rear ``position_m`` [m] at ``time_s`` [s]; a new lead that appears behind the last
        record (a cut-in) starts a new track."""
        if self.position_m and position_m < self.position_m[-1]:
            self.time_s.clear()
            self.position_m.clear()
        if self.time_s and time_s <= self.time_s[-1]:
            self.time_s[-1], self.position_m[-1] = float(time_s), float(position_m)
            return
        self.time_s.append(float(time_s))
        self.position_m.append(float(position_m))

    def passing_time_s(self, position_m: np.ndarray, v_lead_mps: float) -> np.ndarray:
        """When the lead's rear passed ``position_m`` [m] (at or behind its last record) [s]: interpolated on the
        track, extrapolated back at ``v_lead_mps`` before its start."""
        x = np.asarray(position_m, dtype=float)
        t = np.asarray(self.time_s)
        p = np.asarray(self.position_m)
        out = t[-1] - (p[-1] - x) / max(v_lead_mps, 0.1)
        if t.size > 1:
            on = x >= p[0]
            out[on] = np.interp(x[on], p, t)
            before = ~on
            out[before] = t[0] - (p[0] - x[before]) / max(v_lead_mps, 0.1)
        return out

    def clear(self) -> None:
        self.time_s.clear()
        self.position_m.clear()


def gap_row_lower(track: LeadTrack, settings: FollowSettings, t_gap_s: float, standstill_m: float,
                  ds_m: float, v0_mps: float, v1_mps: float, free: np.ndarray, time_s: float, position_m: float,
                  gap_m: float, v_lead_mps: float, a_lead_mps2: float) -> tuple[np.ndarray, np.ndarray]:
    """The lower sides of the gap rows k = 2..N (module notes) and the required arrival times ``R_k`` [s].

    Parameters
    ----------
    track : the lead's track, this update's position already recorded
    settings : the following settings
    t_gap_s, standstill_m : the spacing policy's time gap [s] and standstill distance [m]
    ds_m, v0_mps : segment length [m] and the QP's linearization speed [m/s]
    v1_mps : the ego's measured speed [m/s]
    free : (N+1,) the free response dV(1..N+1) [m/s] of the step
    time_s, position_m : the ego's time [s] and position [m]
    gap_m, v_lead_mps, a_lead_mps2 : the radar's gap [m], lead speed [m/s] and acceleration [m/s^2]

    Returns
    -------
    (lower, required) : (N-1,) each; ``required[k-2]`` is ``R_k`` [s] from now
    """
    n = free.size - 1
    k = np.arange(1, n + 1, dtype=float)
    offset = k * ds_m + standstill_m - gap_m      # position ahead of the lead's rear now [m]
    x = position_m + gap_m + offset
    passed = offset <= 0.0
    t_lead = np.empty(n)
    if np.any(passed):
        t_lead[passed] = track.passing_time_s(x[passed], v_lead_mps)
    ahead = ~passed
    t_lead[ahead] = time_s + lead_travel_time_s(offset[ahead], v_lead_mps, a_lead_mps2, settings.accel_window_s,
                                                settings.min_speed_mps)
    # The present gap, as an arrival-time gap: when the lead's rear passed the ego's position plus d0.
    if standstill_m - gap_m <= 0.0:
        now_gap = time_s - float(track.passing_time_s(np.array([position_m + standstill_m]), v_lead_mps)[0])
    else:
        now_gap = -float(lead_travel_time_s(np.array([standstill_m - gap_m]), v_lead_mps, a_lead_mps2,
                                            settings.accel_window_s, settings.min_speed_mps)[0])
    vh = max(float(v1_mps), 1.0)
    elapsed = k * ds_m / vh
    if now_gap < t_gap_s:
        tau = now_gap + (t_gap_s - now_gap) * np.minimum(1.0, elapsed / settings.recovery_s)
    else:
        tau = np.full(n, t_gap_s)
    required = (t_lead + tau - time_s)[1:]
    c = ds_m / (vh * vh)
    running = np.cumsum(v0_mps + free[:n] - vh)[1:]
    lower = (required - k[1:] * ds_m / vh + c * running) / c
    return np.maximum(lower, -1.0e4), required
