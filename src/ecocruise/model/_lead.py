"""A lead vehicle ahead of the ego: its speed over time, where it starts, and when it enters the lane.

A :class:`LeadTrajectory` is the lead's speed as a function of time (piecewise linear between samples, held
at its last value after the end); its position is the trapezoidal integral of that speed, so that position
and speed always agree. A :class:`LeadScenario` places it: either at ``initial_gap_m`` ahead of the ego at
``t = 0``, or, for a cut-in, entering the lane at ``appears_s`` at a time gap ``appear_time_gap_s`` ahead of
the ego, wherever the ego is then (before that time the lane ahead is empty).

Gaps are bumper to bumper [m]: the lead's position is that of its rear, the ego's that of its front.

The plant runs in the space domain and cannot stop, so a lead must keep moving: its speed may not fall below
:data:`MIN_LEAD_SPEED_MPS`. Trajectories come from files (:func:`load_lead_csv`) or from the scenario
builders here (:func:`constant_lead`, :func:`hard_braking_lead`, :func:`cycle_lead`, :func:`cut_in_lead`);
a lead driving its own cruise control on the same road is built by the control layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["lead_arrival_min_s", "LeadTrajectory", "LeadScenario", "LeadFileError", "MIN_LEAD_SPEED_MPS",
           "load_lead_csv", "constant_lead", "hard_braking_lead", "cycle_lead", "cut_in_lead",
           "HARD_BRAKING_DECEL_MPS2", "HARD_BRAKING_FRACTION", "CUT_IN_TIME_GAP_S", "read_speed_cycle",
           "packaged_cycle_path"]

#: The slowest a lead may drive [m/s]: the space-domain plant cannot follow it to a stop.
MIN_LEAD_SPEED_MPS = 5.0
#: The hard-braking lead brakes at this rate [m/s^2] ...
HARD_BRAKING_DECEL_MPS2 = 3.0
#: ... from its cruise speed to this fraction of it [-].
HARD_BRAKING_FRACTION = 0.6
#: A cut-in vehicle enters the lane at this time gap ahead of the ego [s].
CUT_IN_TIME_GAP_S = 0.8


class LeadFileError(ValueError):
    """A lead trajectory (file or request) that cannot be used. The message is one line naming the file."""

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))


@dataclass(frozen=True)
class LeadTrajectory:
    """The lead's speed over time.

    Parameters
    ----------
    time_s : sample times [s], strictly increasing, the first at 0
    speed_mps : the lead's speed at each sample [m/s], at least :data:`MIN_LEAD_SPEED_MPS`
    name : a label for reports
    source : where it came from (a file, a scenario)
    """

    time_s: np.ndarray
    speed_mps: np.ndarray
    name: str = "lead"
    source: str = ""
    _distance_m: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=float)
        v = np.asarray(self.speed_mps, dtype=float)
        where = f"lead {self.name!r}" + (f" ({self.source})" if self.source else "")
        if t.ndim != 1 or v.ndim != 1 or t.size != v.size or t.size < 2:
            raise ValueError(f"{where}: time_s and speed_mps must be 1-D arrays of the same length >= 2")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise ValueError(f"{where}: time and speed must be finite")
        if t[0] != 0.0:
            raise ValueError(f"{where}: time must start at 0 s, got {t[0]:g} s")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise ValueError(f"{where}: time goes backwards or repeats at sample {i} ({t[i - 1]:g} -> {t[i]:g} s)")
        slow = np.flatnonzero(v < MIN_LEAD_SPEED_MPS)
        if slow.size:
            i = int(slow[0])
            raise ValueError(f"{where}: speed {v[i]:g} m/s at {t[i]:g} s is below {MIN_LEAD_SPEED_MPS:g} m/s "
                             "(the space-domain plant cannot follow a lead to a stop)")
        object.__setattr__(self, "time_s", t)
        object.__setattr__(self, "speed_mps", v)
        dist = np.concatenate(([0.0], np.cumsum(np.diff(t) * 0.5 * (v[1:] + v[:-1]))))
        object.__setattr__(self, "_distance_m", dist)

    @property
    def duration_s(self) -> float:
        """Time of the last sample [s]; the speed holds after it."""
        return float(self.time_s[-1])

    def speed_at(self, t_s: float | np.ndarray) -> np.ndarray:
        """The lead's speed [m/s] at time ``t_s`` [s] (held at the ends)."""
        return np.interp(t_s, self.time_s, self.speed_mps)

    def accel_at(self, t_s: float) -> float:
        """The lead's acceleration [m/s^2] at ``t_s`` [s] (that of the sample interval; 0 after the end)."""
        t = float(t_s)
        if t >= self.time_s[-1] or t < 0.0:
            return 0.0
        i = int(np.searchsorted(self.time_s, t, side="right")) - 1
        return float((self.speed_mps[i + 1] - self.speed_mps[i]) / (self.time_s[i + 1] - self.time_s[i]))

    def distance_at(self, t_s: float | np.ndarray) -> np.ndarray:
        """Distance the lead has driven since ``t = 0`` [m] at ``t_s`` [s]: the integral of :meth:`speed_at`."""
        t = np.asarray(t_s, dtype=float)
        tt, vv, dd = self.time_s, self.speed_mps, self._distance_m
        i = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, tt.size - 2)
        h = np.clip(t, 0.0, tt[-1]) - tt[i]
        slope = (vv[i + 1] - vv[i]) / (tt[i + 1] - tt[i])
        inside = dd[i] + h * (vv[i] + 0.5 * slope * h)
        return np.where(t > tt[-1], dd[-1] + vv[-1] * (t - tt[-1]), inside)


@dataclass(frozen=True)
class LeadScenario:
    """Where the lead is relative to the ego.

    Parameters
    ----------
    trajectory : the lead's speed over time
    initial_gap_m : the gap ahead of the ego at ``t = 0`` [m] (> 0: a lead behind the ego is an error);
        None for a cut-in
    appears_s : a cut-in: the time the lead enters the lane [s] (0: it is there from the start)
    appear_time_gap_s : a cut-in: the time gap [s] ahead of the ego at which it enters; its gap then is
        this times the ego's speed
    """

    trajectory: LeadTrajectory
    initial_gap_m: float | None = 50.0
    appears_s: float = 0.0
    appear_time_gap_s: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.trajectory, LeadTrajectory):
            raise ValueError("LeadScenario.trajectory must be a LeadTrajectory")
        if (self.initial_gap_m is None) == (self.appear_time_gap_s is None):
            raise ValueError("a lead needs exactly one of initial_gap_m (placed at t = 0) and appear_time_gap_s "
                             "(a cut-in)")
        if self.initial_gap_m is not None and not (math.isfinite(self.initial_gap_m) and self.initial_gap_m > 0):
            raise ValueError(f"the lead must start ahead of the ego: initial_gap_m must be > 0 m, got "
                             f"{self.initial_gap_m!r}")
        if self.appear_time_gap_s is not None and not (math.isfinite(self.appear_time_gap_s)
                                                       and self.appear_time_gap_s > 0):
            raise ValueError(f"appear_time_gap_s must be > 0 s, got {self.appear_time_gap_s!r}")
        if not (math.isfinite(self.appears_s) and self.appears_s >= 0):
            raise ValueError(f"appears_s must be >= 0 s, got {self.appears_s!r}")
        if self.initial_gap_m is not None and self.appears_s != 0.0:
            raise ValueError("a lead placed at t = 0 (initial_gap_m) is there from the start: appears_s must be 0")

    @property
    def name(self) -> str:
        return self.trajectory.name

    @property
    def is_cut_in(self) -> bool:
        return self.appear_time_gap_s is not None


def lead_arrival_min_s(scenario: LeadScenario, positions_m: np.ndarray, t_gap_s: float, standstill_m: float,
                       recovery_s: float = 10.0) -> np.ndarray:
    """The earliest time [s] the ego may reach each of ``positions_m`` [m] behind a known lead.

    The ego keeps the time gap when it reaches position ``s`` no earlier than the lead's rear passed ``s +
    standstill_m``, plus ``t_gap_s``: ``t(s) >= T_lead(s + d0) + t_gap`` (the eco MPC's constraint, and with this
    the DP's, a clairvoyant optimum behind the lead). A lead that starts closer than that (its arrival gap
    ``tau0`` below ``t_gap``) is given the gap ``tau0 + (t_gap - tau0) min(1, t / recovery_s)`` at the time ``t =
    s / v0`` the ego would reach ``s`` at its start speed ``v0`` (the lead's). Positions the lead had passed
    before ``t = 0`` take their times back at its start speed.

    Raises
    ------
    ValueError
        For a cut-in (where it enters depends on the ego) or a non-positive time gap.
    """
    if scenario.is_cut_in:
        raise ValueError("a cut-in enters at a gap that depends on the ego: it has no arrival times known ahead")
    if not (math.isfinite(t_gap_s) and t_gap_s > 0):
        raise ValueError(f"t_gap_s must be > 0 s, got {t_gap_s!r}")
    traj = scenario.trajectory
    gap0 = float(scenario.initial_gap_m)
    x = np.asarray(positions_m, dtype=float) + standstill_m - gap0   # distance the lead must have driven [m]
    v0 = float(traj.speed_mps[0])
    # The lead's distance on a fine time grid out to the farthest position (it holds its last speed after its end).
    t_end = max(traj.duration_s, traj.duration_s + (float(x.max()) - float(traj._distance_m[-1])) / traj.speed_mps[-1])
    tt = np.linspace(0.0, t_end + 1.0, int(10 * (t_end + 1.0)) + 2)
    dd = traj.distance_at(tt)
    t_lead = np.where(x >= 0.0, np.interp(x, dd, tt), x / v0)
    tau0 = (gap0 - standstill_m) / v0
    tau = np.full_like(x, float(t_gap_s))
    if tau0 < t_gap_s:
        t_reach = np.asarray(positions_m, dtype=float) / v0
        tau = tau0 + (t_gap_s - tau0) * np.minimum(1.0, t_reach / recovery_s)
    return t_lead + tau


# ---------------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------------

def load_lead_csv(path: str | Path, name: str | None = None) -> LeadTrajectory:
    """A lead trajectory from a CSV file: ``time_s`` [s] or ``distance_m`` [m], and ``speed_mps`` [m/s].

    Time (or distance) must increase strictly from its first row; a file by distance is turned into time by
    ``t_i = t_{i-1} + 2 (s_i - s_{i-1}) / (v_i + v_{i-1})``. Blank lines and lines starting with ``#`` are
    skipped. The first sample's time (or distance) is taken as the origin.

    Raises
    ------
    LeadFileError
        One line naming the file and the problem: missing columns, a non-number, time or distance that goes
        backwards, a speed below :data:`MIN_LEAD_SPEED_MPS`.
    """
    from ._roads_io import RoadDataError, _read_csv

    path = Path(path)
    if not path.is_file():
        raise LeadFileError(f"{path}: no such file")
    try:
        table = _read_csv(path)
        if "speed_mps" not in table.columns or not ({"time_s", "distance_m"} & set(table.columns)):
            raise LeadFileError(f"{path}: a lead file needs columns time_s (or distance_m) and speed_mps "
                                f"(found: {', '.join(table.columns)})")
        v = table.numeric("speed_mps")
        axis = "time_s" if "time_s" in table.columns else "distance_m"
        x = table.numeric(axis)
    except RoadDataError as exc:
        raise LeadFileError(str(exc)) from None
    if x.size < 2:
        raise LeadFileError(f"{path}: a lead file needs at least two rows")
    back = np.flatnonzero(np.diff(x) <= 0)
    if back.size:
        i = int(back[0]) + 1
        word = "time" if axis == "time_s" else "distance"
        raise LeadFileError(f"{path}: row {table.lines[i]}: {word} goes backwards or repeats "
                            f"({x[i - 1]:g} -> {x[i]:g})")
    slow = np.flatnonzero(v < MIN_LEAD_SPEED_MPS)
    if slow.size:
        i = int(slow[0])
        raise LeadFileError(f"{path}: row {table.lines[i]}: speed {v[i]:g} m/s is below "
                            f"{MIN_LEAD_SPEED_MPS:g} m/s (the space-domain plant cannot follow a lead to a stop)")
    x = x - x[0]
    t = x if axis == "time_s" else np.concatenate(([0.0], np.cumsum(2.0 * np.diff(x) / (v[1:] + v[:-1]))))
    return LeadTrajectory(t, v, name=name or path.stem, source=str(path))


def packaged_cycle_path(name: str) -> Path:
    """The drive cycle ``name`` shipped with the package (``hwfet``; see ``data/PROVENANCE.md``)."""
    path = Path(__file__).resolve().parents[1] / "data" / "cycles" / f"{name}.csv"
    if not path.is_file():
        raise LeadFileError(f"{path}: no packaged drive cycle {name!r}")
    return path


def read_speed_cycle(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``(time_s, speed_mps)`` of a drive-cycle CSV: FASTSim's columns ``cycSecs`` and ``cycMps``, or ours,
    ``time_s`` and ``speed_mps``."""
    from ._roads_io import RoadDataError, _read_csv

    path = Path(path)
    try:
        table = _read_csv(path)
        names = ("cycsecs", "cycmps") if "cycsecs" in table.columns else ("time_s", "speed_mps")
        table.require(list(names))
        return table.numeric(names[0]), table.numeric(names[1])
    except RoadDataError as exc:
        raise LeadFileError(str(exc)) from None


# ---------------------------------------------------------------------------------------------------
# Scenarios
# ---------------------------------------------------------------------------------------------------

def _check_speed(speed_mps: float, what: str) -> float:
    s = float(speed_mps)
    if not (math.isfinite(s) and s >= MIN_LEAD_SPEED_MPS):
        raise ValueError(f"{what} must be at least {MIN_LEAD_SPEED_MPS:g} m/s, got {speed_mps!r}")
    return s


def constant_lead(speed_mps: float, duration_s: float = 3600.0, name: str = "constant") -> LeadTrajectory:
    """A lead at a constant speed ``speed_mps`` [m/s]."""
    v = _check_speed(speed_mps, "the lead's speed")
    return LeadTrajectory(np.array([0.0, float(duration_s)]), np.array([v, v]), name=name,
                          source=f"constant {v:g} m/s")


def hard_braking_lead(speed_mps: float, brake_at_s: float = 60.0, decel_mps2: float = HARD_BRAKING_DECEL_MPS2,
                      to_fraction: float = HARD_BRAKING_FRACTION, hold_s: float = 30.0,
                      recover_mps2: float = 0.5) -> LeadTrajectory:
    """A lead cruising at ``speed_mps`` [m/s] that brakes at ``decel_mps2`` [m/s^2] at ``brake_at_s`` [s] down to
    ``to_fraction`` of its speed, holds that for ``hold_s`` [s], then accelerates back at ``recover_mps2``."""
    v = _check_speed(speed_mps, "the lead's speed")
    if not (0.0 < to_fraction < 1.0) or decel_mps2 <= 0 or recover_mps2 <= 0 or brake_at_s < 0 or hold_s < 0:
        raise ValueError("hard_braking_lead needs 0 < to_fraction < 1, positive rates and non-negative times")
    v_low = _check_speed(v * to_fraction, "the lead's braked speed")
    t1 = float(brake_at_s)
    t2 = t1 + (v - v_low) / decel_mps2
    t3 = t2 + hold_s
    t4 = t3 + (v - v_low) / recover_mps2
    t = np.array([0.0, t1, t2, t3, t4, t4 + 3600.0])
    if t1 == 0.0:
        t, s = t[1:], np.array([v, v_low, v_low, v, v])
    else:
        s = np.array([v, v, v_low, v_low, v, v])
    return LeadTrajectory(t, s, name="hard-brake",
                          source=f"{v:g} m/s, brakes at {decel_mps2:g} m/s^2 to {to_fraction:g} of it at {t1:g} s")


def cycle_lead(time_s: np.ndarray, speed_mps: np.ndarray, cruise_mps: float, name: str = "cycle",
               moving_fraction: float = 0.5) -> LeadTrajectory:
    """A lead that replays a drive cycle's speed variations around ``cruise_mps`` [m/s].

    The cycle's part between the first and the last time it is above ``moving_fraction`` of its top speed
    (the cruise part, without its start and stop) is scaled so that its time-averaged speed is
    ``cruise_mps``: ``v_lead = cruise * v_cycle / mean(v_cycle)``. Speeds below :data:`MIN_LEAD_SPEED_MPS`
    after the scaling are an error.
    """
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    cruise = _check_speed(cruise_mps, "the cruise speed")
    above = np.flatnonzero(v >= moving_fraction * float(np.max(v)))
    if above.size < 2:
        raise ValueError("the cycle has no moving part to replay")
    i0, i1 = int(above[0]), int(above[-1])
    t, v = t[i0:i1 + 1] - t[i0], v[i0:i1 + 1]
    mean = float(np.trapezoid(v, t) / (t[-1] - t[0]))
    return LeadTrajectory(t, cruise * v / mean, name=name,
                          source=f"cycle {name} scaled to a {cruise:g} m/s average")


def cut_in_lead(speed_mps: float, appears_s: float = 60.0,
                time_gap_s: float = CUT_IN_TIME_GAP_S) -> LeadScenario:
    """A vehicle at ``speed_mps`` [m/s] that cuts in at ``appears_s`` [s], ``time_gap_s`` [s] ahead of the ego."""
    v = _check_speed(speed_mps, "the cut-in vehicle's speed")
    traj = LeadTrajectory(np.array([0.0, 7200.0]), np.array([v, v]), name="cut-in",
                          source=f"{v:g} m/s, cuts in at {appears_s:g} s at a {time_gap_s:g} s gap")
    return LeadScenario(traj, initial_gap_m=None, appears_s=float(appears_s), appear_time_gap_s=float(time_gap_s))
