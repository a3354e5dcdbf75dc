"""A speed-tracking driver on the plant: a standard drive cycle (speed over time) driven by the nonlinear vehicle.

The independent checks of a vehicle against published figures (the EPA highway cycle's raw economy) need the
plant to follow a time trace, not a road at a set speed. :func:`drive_cycle` does what a chassis-dynamometer
driver does: it looks at the trace a moment ahead and asks for the tractive effort that the trace's
acceleration and the road load need, plus a correction of the speed error.

The driver
----------
Every ``control_dt_s`` (0.1 s) it requests the 6th-gear-equivalent torque (the plant's input, eq. 1)::

    T6 = [ a_ref + alpha2 + alpha3 V + alpha4 V^2 + alpha1 grade + (V_ref(t + dt) - V) / tau ] / alpha0

with ``a_ref`` the trace's acceleration over the next control interval and ``tau`` = ``tracking_time_s``
(1 s): a feed-forward of the paper's road-load model (the plant's road load is the same one) and a first-order
correction of the error. The plant then advances by the distance the vehicle covers in ``control_dt_s`` at its
current speed (its interface is in distance, :meth:`~ecocruise.plant.Plant.advance`); the trace is read at the
plant's own clock, so the time steps need not be exact. A request below the motoring torque brakes.

Standstill
----------
The plant is a rolling vehicle (it stalls below :data:`~ecocruise.plant.STALL_SPEED_MPS`, it has no launch
clutch model). The driver therefore drives the part of the trace between the first and the last sample at or
above ``min_speed_mps`` (1 m/s); it starts the plant there in steady state. The time before and after (the
cycle's standstill and its first and last crawl, 9 s of the 765 s HWFET) is charged at the engine's idle fuel
rate (``Powertrain.idle_fuel_kg_h``) and its distance (the trapezoid of the trace, 2.2 m on HWFET) is added, so
that the economy is that of the whole cycle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..model import MILE_M, S_PER_H, US_GALLON_L, Road, VehicleParams
from ..plant import STALL_SPEED_MPS, Plant, PlantParams, PlantStalled

__all__ = ["SpeedCycle", "load_speed_cycle", "CycleRun", "drive_cycle"]


@dataclass(frozen=True)
class SpeedCycle:
    """A drive cycle: speed over time on a grade.

    Attributes
    ----------
    name : label
    time_s : (n,) sample times [s], strictly increasing
    speed_mps : (n,) speeds [m/s], >= 0
    grade : (n,) grades [rise/run]
    """

    name: str
    time_s: np.ndarray
    speed_mps: np.ndarray
    grade: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=float)
        v = np.asarray(self.speed_mps, dtype=float)
        g = np.asarray(self.grade, dtype=float)
        if t.ndim != 1 or t.size < 2 or v.shape != t.shape or g.shape != t.shape:
            raise ValueError("time_s, speed_mps and grade must be 1-D arrays of the same length (>= 2)")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v)) and np.all(np.isfinite(g))):
            raise ValueError(f"cycle {self.name!r}: time, speed and grade must be finite")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"cycle {self.name!r}: time_s must be strictly increasing")
        if np.any(v < 0):
            raise ValueError(f"cycle {self.name!r}: speed_mps must be >= 0")
        for name, a in (("time_s", t), ("speed_mps", v), ("grade", g)):
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def distance_m(self) -> float:
        """Trapezoidal distance of the trace [m]."""
        return float(np.trapezoid(self.speed_mps, self.time_s))


def load_speed_cycle(path: str | Path) -> SpeedCycle:
    """A drive cycle from a CSV: FASTSim's columns (``cycSecs`` [s], ``cycMps`` [m/s], optional ``cycGrade``
    [rise/run]) or ecocruise's (``time_s``, ``speed_mps``, optional ``grade``).

    Raises
    ------
    ValueError
        One line naming the file and the problem (missing column, a bad number, time not increasing).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    lines = [ln.strip() for ln in path.read_text(encoding="utf-8-sig").splitlines() if ln.strip()]
    if len(lines) < 3:
        raise ValueError(f"{path}: needs a header and at least 2 rows")
    header = [h.strip() for h in lines[0].split(",")]
    names = {"time": ("cycSecs", "time_s"), "speed": ("cycMps", "speed_mps"), "grade": ("cycGrade", "grade")}
    cols: dict[str, int] = {}
    for key, options in names.items():
        found = [header.index(o) for o in options if o in header]
        if found:
            cols[key] = found[0]
        elif key != "grade":
            raise ValueError(f"{path}: no column {' or '.join(repr(o) for o in options)} (header: {lines[0]})")
    rows = []
    for n, ln in enumerate(lines[1:], start=2):
        parts = ln.split(",")
        try:
            rows.append([float(parts[cols[k]]) if k in cols else 0.0 for k in ("time", "speed", "grade")])
        except (ValueError, IndexError):
            raise ValueError(f"{path}: line {n}: not a number in {ln!r}") from None
    a = np.array(rows)
    try:
        return SpeedCycle(name=path.stem, time_s=a[:, 0], speed_mps=a[:, 1], grade=a[:, 2])
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


@dataclass(frozen=True)
class CycleRun:
    """A drive cycle driven on the plant (:func:`drive_cycle`).

    Attributes
    ----------
    cycle : the cycle's name
    vehicle : the vehicle's name
    time_s, v_mps, v_ref_mps : the driven part, at each control update [s], [m/s]
    fuel_kg : fuel of the whole cycle [kg] (driven part plus idle before and after)
    distance_m : distance of the whole cycle [m] (driven part plus the trace's distance before and after)
    idle_time_s : time charged at idle fuel (before and after the driven part) [s]
    idle_fuel_kg : the fuel of that time [kg]
    trace_distance_m : the trace's own distance [m]
    max_speed_error_mps, rms_speed_error_mps : tracking error over the driven part [m/s]
    n_shifts : shifts of the driven part
    stalled : the plant stalled (the run ended early; figures are of what was driven)
    """

    cycle: str
    vehicle: str
    time_s: np.ndarray
    v_mps: np.ndarray
    v_ref_mps: np.ndarray
    fuel_kg: float
    distance_m: float
    idle_time_s: float
    idle_fuel_kg: float
    trace_distance_m: float
    max_speed_error_mps: float
    rms_speed_error_mps: float
    n_shifts: int
    fuel_density_kg_per_l: float
    stalled: bool

    @property
    def mpg(self) -> float:
        """Raw (unadjusted) economy [miles per US gallon] at the fuel map's density."""
        litres = self.fuel_kg / self.fuel_density_kg_per_l
        return (self.distance_m / MILE_M) / (litres / US_GALLON_L) if litres > 0 else math.inf

    @property
    def l_per_100km(self) -> float:
        """Consumption [L/100 km]."""
        return 1e5 * self.fuel_kg / self.fuel_density_kg_per_l / self.distance_m

    def to_json(self) -> dict[str, object]:
        """The scalar figures, JSON-ready."""
        return {"cycle": self.cycle, "vehicle": self.vehicle, "fuel_kg": self.fuel_kg,
                "distance_m": self.distance_m, "mpg": self.mpg, "l_per_100km": self.l_per_100km,
                "idle_time_s": self.idle_time_s, "idle_fuel_kg": self.idle_fuel_kg,
                "trace_distance_m": self.trace_distance_m, "max_speed_error_mps": self.max_speed_error_mps,
                "rms_speed_error_mps": self.rms_speed_error_mps, "n_shifts": self.n_shifts,
                "stalled": self.stalled}


def _density(params: VehicleParams) -> float:
    from ..model._vehicle_summary import _fuel_density_kg_per_l

    return _fuel_density_kg_per_l(params, None)


def drive_cycle(cycle: SpeedCycle, params: VehicleParams, *, control_dt_s: float = 0.1,
                tracking_time_s: float = 1.0, min_speed_mps: float = 1.0,
                plant_params: PlantParams | None = None) -> CycleRun:
    """Drive ``cycle`` with the vehicle ``params`` on the plant (module notes for the driver and standstill).

    Parameters
    ----------
    cycle : the trace
    params : the vehicle
    control_dt_s : driver update interval [s], > 0
    tracking_time_s : time constant of the speed-error correction [s], > 0
    min_speed_mps : the plant drives the trace between the first and last samples at or above it [m/s],
        above the plant's stall speed
    plant_params : plant settings; None: ``PlantParams(vehicle=params)``
    """
    for name, x in (("control_dt_s", control_dt_s), ("tracking_time_s", tracking_time_s)):
        if not (math.isfinite(x) and x > 0):
            raise ValueError(f"{name} must be a finite positive number, got {x!r}")
    if not (math.isfinite(min_speed_mps) and min_speed_mps > STALL_SPEED_MPS):
        raise ValueError(f"min_speed_mps must exceed the stall speed {STALL_SPEED_MPS} m/s, got {min_speed_mps!r}")
    pp = PlantParams(vehicle=params) if plant_params is None else plant_params
    if pp.vehicle != params:
        raise ValueError("plant_params.vehicle must be params")
    t, v, g = cycle.time_s, cycle.speed_mps, cycle.grade
    moving = np.flatnonzero(v >= min_speed_mps)
    if moving.size < 2:
        raise ValueError(f"cycle {cycle.name!r} never reaches {min_speed_mps} m/s")
    i0, i1 = int(moving[0]), int(moving[-1])
    t0, t1 = float(t[i0]), float(t[i1])
    # The road of the driven part, in distance, from the trace (the grade at the trace's own positions).
    s_trace = np.concatenate([[0.0], np.cumsum(np.diff(t) * 0.5 * (v[1:] + v[:-1]))])
    s0 = float(s_trace[i0])
    span = float(s_trace[i1] - s0)
    ds = 10.0
    n_seg = max(int(math.ceil((span + 200.0) / ds)), 2)
    pos = s0 + ds * (np.arange(n_seg) + 0.5)
    road = Road(name=cycle.name, ds_m=ds, grade=np.interp(pos, s_trace, g), elevation0_m=0.0)
    plant = Plant(road, pp, v0_mps=float(v[i0]), position_m=0.0)
    a = params
    times, speeds, refs = [], [], []
    stalled = False
    while True:
        st = plant.state
        now = t0 + st.time_s
        if now >= t1 - 1e-9:
            break
        vref_next = float(np.interp(min(now + control_dt_s, t1), t, v))
        vref_now = float(np.interp(now, t, v))
        grade = float(np.interp(s0 + st.position_m, s_trace, g))
        acc_ref = (vref_next - vref_now) / control_dt_s
        vv = st.v_mps
        resist = a.alpha2 + a.alpha3 * vv + a.alpha4 * vv * vv + a.alpha1 * grade
        t6 = (acc_ref + resist + (vref_next - vv) / tracking_time_s) / a.alpha0
        times.append(now)
        speeds.append(vv)
        refs.append(vref_now)
        step = max(vv * min(control_dt_s, t1 - now), 1e-3)
        try:
            plant.advance(t6, step)
        except PlantStalled:
            stalled = True
            break
    st = plant.state
    v_arr, r_arr = np.asarray(speeds), np.asarray(refs)
    err = v_arr - r_arr
    idle_time = float(t0 - t[0] + t[-1] - (t0 + st.time_s))
    idle_fuel = max(idle_time, 0.0) * params.powertrain.idle_fuel_kg_h / S_PER_H
    outside = float(s_trace[i0] + s_trace[-1] - s_trace[i1])
    return CycleRun(cycle=cycle.name, vehicle=params.name, time_s=np.asarray(times), v_mps=v_arr, v_ref_mps=r_arr,
                    fuel_kg=float(st.fuel_kg + idle_fuel), distance_m=float(st.position_m + outside),
                    idle_time_s=max(idle_time, 0.0), idle_fuel_kg=idle_fuel, trace_distance_m=cycle.distance_m,
                    max_speed_error_mps=float(np.max(np.abs(err))) if err.size else 0.0,
                    rms_speed_error_mps=float(np.sqrt(np.mean(err * err))) if err.size else 0.0,
                    n_shifts=int(st.n_shifts), fuel_density_kg_per_l=_density(params), stalled=stalled)
