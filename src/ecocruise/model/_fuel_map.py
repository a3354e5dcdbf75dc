"""Engine fuel maps: the paper's polynomial (eq. 2) and a tabulated, measured map.

A vehicle carries one of them as :attr:`ecocruise.model.VehicleParams.fuel_map`; every module reads fuel
through the vehicle (:func:`ecocruise.model.fuel_rate_kg_h`, :func:`ecocruise.model.engine_fuel_rate_kg_h`),
and the eco MPC's fuel hull (:mod:`ecocruise.control`) through the few methods both classes share. The two
differ in the speed they are written over (:attr:`speed_coordinate`): the paper's polynomial over the vehicle
speed in top gear [m/s], a measured map over engine speed [rad/s]. :mod:`ecocruise.model` converts.

Both share, over their own speed coordinate ``w`` and the engine torque ``T`` [Nm]:

- ``rate_kg_h(w, T)``: fuel mass flow [kg/h], zero at and below zero torque (fuel cut-off on overrun);
- ``torque_slope_kg_h_per_nm(w, T)``: d mdot / dT of the fuelled map (a subgradient where it has kinks);
- ``conjugate_kg_h(w, k, torque_cap_nm)``: ``min over 0 < T <= cap of mdot(w, T) - k T`` [kg/h], what the
  supporting line of slope ``k`` of the hull needs;
- ``best_efficiency_torque_nm(w)``: the torque of least fuel per unit torque, where the secant through the
  origin touches the map.

The hull's lines support the lower convex envelope of the map in torque (with the cut-off point at the
origin). The polynomial is convex itself (``lambda3 > 0``); a measured map need not be (a real engine's fuel
rate bends down at part load, as throttling losses fall), so the tabulated map keeps its measured shape for
the DP and the plant, and gives the hull its convex envelope (:class:`TabulatedFuelMap`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import BSpline

__all__ = ["PolynomialFuelMap", "TabulatedFuelMap", "FUEL_MAP_QUANTITIES", "FuelMap"]

#: What the values of a :class:`TabulatedFuelMap` are.
FUEL_MAP_QUANTITIES = ("bsfc_g_per_kwh", "fuel_rate_g_per_s")

_KG_H_PER_G_S = 3.6
_J_PER_KWH = 3.6e6


def _number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _positive(name: str, value: object) -> float:
    x = _number(name, value)
    if x <= 0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    return x


# ---------------------------------------------------------------------------------------------------
# The paper's polynomial
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PolynomialFuelMap:
    """The paper's fuel map (eq. 2, Table 1), over the vehicle speed in top gear.

    Parameters
    ----------
    lambda0 .. lambda5
        ``mdot = l0 + l1*V + l2*Te + l3*Te^2 + l4*Te*V + l5*V^2`` in [kg/h] with V [m/s] (the vehicle speed in
        6th gear, standing for the engine speed) and Te [Nm]. ``lambda3 > 0``: convex in torque.
    """

    lambda0: float = 0.5352
    lambda1: float = -0.03021
    lambda2: float = 0.00062
    lambda3: float = 5.503e-5
    lambda4: float = 0.00079
    lambda5: float = 0.00131

    kind: ClassVar[str] = "polynomial"
    #: The speed the map is written over: the vehicle speed in top gear [m/s].
    speed_coordinate: ClassVar[str] = "vehicle_speed_top_gear_mps"

    def __post_init__(self) -> None:
        for name in ("lambda0", "lambda1", "lambda2", "lambda3", "lambda4", "lambda5"):
            _number(name, getattr(self, name))
        if self.lambda3 <= 0:
            raise ValueError("lambda3 must be > 0 so that the fuel map is convex in torque")

    def in_torque(self, v_mps: ArrayLike) -> tuple[np.ndarray, np.ndarray, float]:
        """Eq. 2 at fixed speed as ``mdot = a + b T + c T^2`` [kg/h]: returns ``(a(V), b(V), c)``."""
        v = np.asarray(v_mps, dtype=float)
        a = self.lambda0 + self.lambda1 * v + self.lambda5 * v * v
        return a, self.lambda2 + self.lambda4 * v, float(self.lambda3)

    def rate_kg_h(self, v_mps: ArrayLike, torque_nm: ArrayLike) -> np.ndarray:
        """Eq. 2 [kg/h], clamped at >= 0 and zero for ``Te <= 0`` (the engine cuts fuel on overrun)."""
        v = np.asarray(v_mps, dtype=float)
        t = np.asarray(torque_nm, dtype=float)
        mdot = (self.lambda0 + self.lambda1 * v + self.lambda2 * t + self.lambda3 * t * t + self.lambda4 * t * v
                + self.lambda5 * v * v)
        return np.where(t > 0.0, np.maximum(mdot, 0.0), 0.0)

    def torque_slope_kg_h_per_nm(self, v_mps: ArrayLike, torque_nm: ArrayLike) -> np.ndarray:
        """``d mdot / dT = b(V) + 2 c T`` [kg/h per Nm]."""
        _, b, c = self.in_torque(v_mps)
        return b + 2.0 * c * np.asarray(torque_nm, dtype=float)

    def conjugate_kg_h(self, v_mps: ArrayLike, slope_kg_h_per_nm: ArrayLike,
                       torque_cap_nm: float | None = None) -> np.ndarray:
        """``min over T > 0 of a + b T + c T^2 - k T`` = ``a - max(k - b, 0)^2 / (4c)`` [kg/h] (no cap needed).

        ``v_mps`` and ``slope_kg_h_per_nm`` broadcast against each other.
        """
        a, b, c = self.in_torque(v_mps)
        excess = np.maximum(np.asarray(slope_kg_h_per_nm, dtype=float) - b, 0.0)
        return a - excess * excess / (4.0 * c)

    def best_efficiency_torque_nm(self, v_mps: ArrayLike, torque_cap_nm: float | None = None) -> np.ndarray:
        """``T* = sqrt(a(V) / c)`` [Nm], where ``mdot / T = a/T + b + c T`` is least (the cap is not applied: the
        hull needs the plan's bound above T*)."""
        a, _, c = self.in_torque(v_mps)
        return np.sqrt(np.maximum(a, 0.0) / c)

    def best_efficiency_torque_at_nm(self, v_mps: float, torque_cap_nm: float | None = None) -> float:
        """:meth:`best_efficiency_torque_nm` at one speed, in scalar arithmetic (the MPC's coast rule, every step)."""
        v = float(v_mps)
        return math.sqrt(max(self.lambda0 + v * (self.lambda1 + self.lambda5 * v), 0.0) / self.lambda3)

    def tangent_torque_nm(self, v_mps: ArrayLike, vertex_torque_nm: ArrayLike, vertex_rate_kg_h: ArrayLike,
                          torque_cap_nm: float | None = None) -> np.ndarray:
        """Torque [Nm] > 0 where the line from the point ``(T0, f0)`` [Nm, kg/h] below the map touches it.

        The minimum of ``(mdot(T) - f0) / (T - T0)`` over ``T > max(T0, 0)``: with ``mdot = a + b T + c T^2`` the
        stationarity ``c T^2 - 2 c T0 T - b T0 - (a - f0) = 0`` gives ``T = T0 + sqrt(T0^2 + (b T0 + a - f0)/c)``;
        ``(0, 0)`` gives :meth:`best_efficiency_torque_nm`. The cap is not applied (as there).
        """
        a, b, c = self.in_torque(v_mps)
        t0 = np.asarray(vertex_torque_nm, dtype=float)
        f0 = np.asarray(vertex_rate_kg_h, dtype=float)
        # A stationary point at or below zero torque lies on the polynomial's extension, not on the fuelled map:
        # then the least ratio over T > 0 is at T -> 0+ (returned as 0).
        return np.maximum(t0 + np.sqrt(np.maximum(t0 * t0 + (b * t0 + a - f0) / c, 0.0)), 0.0)


# ---------------------------------------------------------------------------------------------------
# A tabulated, measured map
# ---------------------------------------------------------------------------------------------------

#: Refinement of the smoothed map over the uniform working grid: 8 fine cells per measured cell.
_REFINE = 8


def _lower_convex_envelope(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Values at ``x`` of the greatest convex function below the points ``(x, y)`` (x increasing)."""
    hull: list[int] = []
    for i in range(x.size):
        while len(hull) >= 2:
            i0, i1 = hull[-2], hull[-1]
            # Drop i1 when it lies on or above the chord from i0 to i.
            if (y[i1] - y[i0]) * (x[i] - x[i0]) >= (y[i] - y[i0]) * (x[i1] - x[i0]):
                hull.pop()
            else:
                break
        hull.append(i)
    return np.interp(x, x[hull], y[hull])


def _uniform_axis(x: np.ndarray) -> np.ndarray:
    """A uniform axis over ``[x0, xn]`` whose step is at most the smallest step of ``x``."""
    n = int(math.ceil((x[-1] - x[0]) / float(np.min(np.diff(x))) - 1e-9))
    return np.linspace(x[0], x[-1], n + 1)


def _schoenberg_matrix(n_nodes: int, h: float, x0: float, x_eval: np.ndarray) -> np.ndarray:
    """Matrix ``M`` (x_eval.size, n_nodes) of Schoenberg's quadratic variation-diminishing spline.

    For values ``c_j`` at the uniform nodes ``x0 + j h`` the spline is ``sum_j c_j B_j(x)`` with quadratic
    B-splines whose Greville points are the nodes; ghost values ``2 c_0 - c_1`` and ``2 c_n - c_(n-1)`` (a
    linear continuation) complete its support at the ends, and are folded into ``M``. It is C1, exact for
    linear data, equal to the data at both ends, convex where the values are a convex sequence and monotone
    where they are monotone (the operator is a positive combination of the values, partition of unity).
    """
    n = n_nodes
    # Knots t_k = x0 + (k - 2.5) h, k = 0..n+4, for the n+2 coefficients c_-1 .. c_n+1 (Greville = nodes).
    knots = x0 + (np.arange(n + 5) - 2.5) * h
    xe = np.clip(x_eval, x0, x0 + (n - 1) * h)
    b = BSpline.design_matrix(xe, knots, 2).toarray()  # (m, n + 2)
    fold = np.zeros((n + 2, n))
    fold[1:-1, :] = np.eye(n)
    fold[0, 0], fold[0, 1] = 2.0, -1.0
    fold[-1, -1], fold[-1, -2] = 2.0, -1.0
    return b @ fold


@dataclass(frozen=True)
class TabulatedFuelMap:
    """A measured fuel map over engine speed and torque, smoothly interpolated, with its convex envelope in torque.

    Parameters
    ----------
    speed_rpm : (n,) engine speeds of the grid [rpm], strictly increasing, > 0
    torque_nm : (m,) brake torques of the grid [Nm], strictly increasing, > 0 (the measured loads; the zero-torque
        column is extrapolated, see the notes), m >= 2
    values : (n, m) the map at ``(speed_rpm[i], torque_nm[j])``: BSFC [g/kWh] or fuel rate [g/s], all > 0
    quantity : ``"bsfc_g_per_kwh"`` or ``"fuel_rate_g_per_s"`` (:data:`FUEL_MAP_QUANTITIES`)
    torque_scale : factor on the torque axis [-] (ADVISOR's ``fc_trq_scale``): an engine of another size with the
        same brake-specific consumption at the same relative load, so the fuel rate scales with it
    lower_heating_value_mj_per_kg : the fuel's lower heating value [MJ/kg] (efficiencies and energy audits)
    fuel_density_kg_per_l : the fuel's density [kg/L] (volumetric economy)
    source : where the figures come from (attribution)

    Notes
    -----
    How the map is built (once, cached on the instance), all in fuel rate ``mdot = BSFC * T * omega``:

    1. **Zero torque.** The fuel rate is extended from the two lowest loads linearly to ``T = 0`` (the Willans
       line: the fuel an engine burns to overcome its own friction). It must stay positive there; at and below
       zero torque the map is zero (the fuel cut-off, as in the paper's eq. 2).
    2. **Smooth.** The values, resampled linearly onto a uniform grid with the data's smallest steps, are
       smoothed by Schoenberg's quadratic variation-diminishing spline along each axis (scipy ``BSpline``): C1,
       exact for Willans lines, a positive combination of the values, so it keeps the data's monotonicity and
       its convexity in torque wherever the data have it (it adds no wiggles). It departs from the measured
       points by an eighth of their local second difference.
    3. **Fast.** The spline is sampled on a grid 8 times finer and evaluated bilinearly (slope jumps of an
       eighth of a cell's curvature). The DP, the plant and every fuel figure burn this map.
    4. **Convex for the hull.** The eco MPC's hull needs a map convex in torque; a measured one is not quite:
       at part load the fuel rate bends down as throttling losses fall (the 1.9 L map shipped with the package
       lies up to 4.7 % above its convex envelope between 1500 and 3000 rpm, up to 13 % at 5500-6000 rpm). The
       hull's supporting lines (:meth:`conjugate_kg_h`, :meth:`torque_slope_kg_h_per_nm`) and the best-efficiency
       torque are those of the lower convex envelope in torque of each grid row, which bounds the map from below
       and touches it wherever it is convex. The envelope of a bilinear map is taken on its samples, exact
       between them.

    Outside the grid the map is extended safely, never below what the data imply: below the first speed the rates
    are the first speed's, above the last one they go on along the last cell's slope in speed, and above the last
    load the fuel rate goes on along its last slope in torque (never falling, so no optimiser gains by planning
    past it; the working grid and its envelope run on to 1.5 times the last load); the powertrain's full-load
    curve and rev limit bound what the plant runs.
    """

    speed_rpm: tuple[float, ...]
    torque_nm: tuple[float, ...]
    values: tuple[tuple[float, ...], ...]
    quantity: str = "bsfc_g_per_kwh"
    torque_scale: float = 1.0
    lower_heating_value_mj_per_kg: float = 42.6
    fuel_density_kg_per_l: float = 0.749
    source: str = ""

    kind: ClassVar[str] = "tabulated"
    #: The speed the map is written over: the engine speed [rad/s].
    speed_coordinate: ClassVar[str] = "engine_speed_rad_s"

    def __post_init__(self) -> None:
        for axis in ("speed_rpm", "torque_nm"):
            vals = getattr(self, axis)
            if not isinstance(vals, tuple):
                object.__setattr__(self, axis, tuple(float(x) for x in vals))
                vals = getattr(self, axis)
            for x in vals:
                _positive(axis, x)
            if len(vals) < 2:
                raise ValueError(f"{axis} needs at least 2 values, got {len(vals)}")
            if any(b <= a for a, b in zip(vals, vals[1:], strict=False)):
                raise ValueError(f"{axis} must be strictly increasing, got {list(vals)}")
        rows = self.values
        if not isinstance(rows, tuple) or not all(isinstance(r, tuple) for r in rows):
            rows = tuple(tuple(float(x) for x in r) for r in np.asarray(rows, dtype=float))
            object.__setattr__(self, "values", rows)
        if len(rows) != len(self.speed_rpm) or any(len(r) != len(self.torque_nm) for r in rows):
            raise ValueError(f"values must have one row per speed ({len(self.speed_rpm)}) and one column per torque "
                             f"({len(self.torque_nm)})")
        for i, r in enumerate(rows):
            for j, x in enumerate(r):
                if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x) or x <= 0:
                    raise ValueError(f"values[{i}][{j}] (at {self.speed_rpm[i]:g} rpm, {self.torque_nm[j]:g} Nm) "
                                     f"must be a finite positive number, got {x!r}")
        if self.quantity not in FUEL_MAP_QUANTITIES:
            raise ValueError(f"quantity must be one of {', '.join(FUEL_MAP_QUANTITIES)}, got {self.quantity!r}")
        _positive("torque_scale", self.torque_scale)
        _positive("lower_heating_value_mj_per_kg", self.lower_heating_value_mj_per_kg)
        _positive("fuel_density_kg_per_l", self.fuel_density_kg_per_l)
        if not isinstance(self.source, str):
            raise ValueError("source must be a string")
        f0 = self._measured_rate_g_s()[1][:, 0]
        if np.any(f0 <= 0):
            i = int(np.argmax(f0 <= 0))
            raise ValueError(f"the map burns no fuel at zero torque at {self.speed_rpm[i]:g} rpm (its two lowest "
                             "loads extrapolate to <= 0): a fuelled engine needs fuel to overcome its friction")

    # -- construction -----------------------------------------------------------------------------

    def _measured_rate_g_s(self) -> tuple[np.ndarray, np.ndarray]:
        """Torque axis with the zero column [Nm] and the fuel rate there [g/s], (n, m + 1), before convexifying."""
        w = np.asarray(self.speed_rpm) * (math.pi / 30.0)
        t = np.asarray(self.torque_nm) * self.torque_scale
        v = np.asarray(self.values, dtype=float)
        if self.quantity == "bsfc_g_per_kwh":
            rate = v * t[None, :] * w[:, None] / _J_PER_KWH
        else:
            rate = v * self.torque_scale
        slope = (rate[:, 1] - rate[:, 0]) / (t[1] - t[0])
        f0 = rate[:, 0] - slope * t[0]
        return np.concatenate([[0.0], t]), np.column_stack([f0, rate])

    @functools.cached_property
    def _grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(omega [rad/s], torque [Nm], fuel rate [g/s] (n_w, n_t), slope beyond the last load [g/s/Nm] (n_w,))."""
        t_src, rate = self._measured_rate_g_s()
        w_src = np.asarray(self.speed_rpm) * (math.pi / 30.0)
        wu, tu = _uniform_axis(w_src), _uniform_axis(t_src)
        on_t = np.array([np.interp(tu, t_src, r) for r in rate])
        uni = np.array([np.interp(wu, w_src, col) for col in on_t.T]).T
        wf = np.linspace(wu[0], wu[-1], _REFINE * (wu.size - 1) + 1)
        tf = np.linspace(tu[0], tu[-1], _REFINE * (tu.size - 1) + 1)
        mw = _schoenberg_matrix(wu.size, wu[1] - wu[0], wu[0], wf)
        mt = _schoenberg_matrix(tu.size, tu[1] - tu[0], tu[0], tf)
        fine = mw @ uni @ mt.T
        end_slope = (fine[:, -1] - fine[:, -2]) / (tf[-1] - tf[-2])
        # The grid goes on along the last slope to half again the last load, so that the convex envelope (taken on
        # the grid) also covers torques a little past the data, where a plan's torque bound may lie.
        dt = tf[1] - tf[0]
        ext = dt * np.arange(1, int(math.ceil(0.5 * tf[-1] / dt)) + 1)
        fine = np.hstack([fine, fine[:, -1:] + end_slope[:, None] * ext[None, :]])
        tf = np.concatenate([tf, tf[-1] + ext])
        for a in (wf, tf, fine, end_slope):
            a.setflags(write=False)
        return wf, tf, fine, end_slope

    def grid_g_s(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The working grid: engine speeds [rad/s], torques [Nm] and the smoothed convex fuel rate [g/s]."""
        wf, tf, fine, _ = self._grid
        return wf, tf, fine

    # -- evaluation -------------------------------------------------------------------------------

    def _speed_weights(self, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cell index and weight in speed; beyond the last speed the weight exceeds 1 (linear extrapolation)."""
        wf = self._grid[0]
        dw = wf[1] - wf[0]
        x = (np.maximum(omega, wf[0]) - wf[0]) / dw
        i = np.minimum(x.astype(np.intp), wf.size - 2)
        return i, x - i

    def _end_slope(self, i: np.ndarray, s: np.ndarray) -> np.ndarray:
        """The slope in torque beyond the last load [g/s per Nm], interpolated in speed like the map."""
        end = self._grid[3]
        return end[i] * (1.0 - s) + end[i + 1] * s

    def rows_g_s(self, omega_rad_s: ArrayLike) -> np.ndarray:
        """Fuel rate [g/s] at every grid torque at engine speeds ``omega_rad_s``: shape ``omega.shape + (n_t,)``."""
        fine = self._grid[2]
        i, s = self._speed_weights(np.asarray(omega_rad_s, dtype=float))
        s = s[..., None]
        return fine[i] * (1.0 - s) + fine[i + 1] * s

    def rate_g_s_fuelled(self, omega_rad_s: ArrayLike, torque_nm: ArrayLike) -> np.ndarray:
        """The fuelled map [g/s] (no cut-off): ``T <= 0`` gives the zero-torque rate, beyond the last load the
        last slope."""
        wf, tf, fine, _ = self._grid
        w, t = np.broadcast_arrays(np.asarray(omega_rad_s, dtype=float), np.asarray(torque_nm, dtype=float))
        i, s = self._speed_weights(w)
        dt = tf[1] - tf[0]
        y = np.clip(t, 0.0, tf[-1]) / dt
        j = np.minimum(y.astype(np.intp), tf.size - 2)
        r = y - j
        lo = fine[i, j] * (1.0 - r) + fine[i, j + 1] * r
        hi = fine[i + 1, j] * (1.0 - r) + fine[i + 1, j + 1] * r
        return lo * (1.0 - s) + hi * s + np.maximum(t - tf[-1], 0.0) * self._end_slope(i, s)

    def rate_kg_h(self, omega_rad_s: ArrayLike, torque_nm: ArrayLike) -> np.ndarray:
        """Fuel mass flow [kg/h] at engine speed [rad/s] and torque [Nm]; zero at and below zero torque."""
        t = np.asarray(torque_nm, dtype=float)
        return np.where(t > 0.0, _KG_H_PER_G_S * self.rate_g_s_fuelled(omega_rad_s, t), 0.0)

    def _envelope_rows(self, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unique engine speeds of ``omega`` (flattened) and the lower convex envelope in torque of the map's grid
        row at each [g/s]: the envelope of the map at that speed itself (interpolated in speed first)."""
        tf = self._grid[1]
        speeds, inverse = np.unique(omega.ravel(), return_inverse=True)
        rows = self.rows_g_s(speeds)
        env = np.array([_lower_convex_envelope(tf, r) for r in np.atleast_2d(rows)])
        return inverse, env

    def convex_rate_kg_h(self, omega_rad_s: ArrayLike, torque_nm: ArrayLike,
                         torque_cap_nm: float | None = None) -> np.ndarray:
        """The lower convex envelope in torque of the fuelled map at each engine speed [kg/h] (no cut-off).

        Piecewise linear between the working grid's torques (the map's own samples at that speed), beyond its end
        along the map's last slope. Not on the QP's hot path (the hull's lines come from :meth:`conjugate_kg_h`).
        With ``torque_cap_nm`` the envelope is that of the map over ``0 < T <= cap`` only (the samples below the
        cap and the cap itself, where :meth:`conjugate_kg_h` takes its minimum), linear beyond the cap along its
        last piece: the envelope of the torques a plan may ask for, at or above the uncapped one.
        """
        w, t = np.broadcast_arrays(np.asarray(omega_rad_s, dtype=float), np.asarray(torque_nm, dtype=float))
        tt = t.ravel()
        out = np.empty(tt.size)
        if torque_cap_nm is not None:
            speeds, inverse = np.unique(w.ravel(), return_inverse=True)
            t_nodes, rows = self._rows_to_cap(speeds, float(torque_cap_nm))
            for k in range(speeds.size):
                sel = inverse == k
                env = _lower_convex_envelope(t_nodes, rows[k])
                x = np.clip(tt[sel], 0.0, None)
                end = (env[-1] - env[-2]) / (t_nodes[-1] - t_nodes[-2])
                out[sel] = np.interp(x, t_nodes, env) + np.maximum(x - t_nodes[-1], 0.0) * end
            return _KG_H_PER_G_S * out.reshape(w.shape)
        tf = self._grid[1]
        inverse, env = self._envelope_rows(w)
        for k in range(env.shape[0]):
            sel = inverse == k
            out[sel] = np.interp(np.clip(tt[sel], 0.0, tf[-1]), tf, env[k])
        i, s = self._speed_weights(w.ravel())
        out += np.maximum(tt - tf[-1], 0.0) * self._end_slope(i, s)
        return _KG_H_PER_G_S * out.reshape(w.shape)

    def torque_slope_kg_h_per_nm(self, omega_rad_s: ArrayLike, torque_nm: ArrayLike) -> np.ndarray:
        """Slope in torque [kg/h per Nm] of the map's lower convex envelope at ``T`` (a subgradient: the slope of
        its grid cell, the right derivative at a sample), what a supporting line of the hull needs."""
        tf = self._grid[1]
        w, t = np.broadcast_arrays(np.asarray(omega_rad_s, dtype=float), np.asarray(torque_nm, dtype=float))
        inverse, env = self._envelope_rows(w)
        dt = tf[1] - tf[0]
        tt = t.ravel()
        j = np.clip((np.maximum(tt, 0.0) / dt).astype(np.intp), 0, tf.size - 2)
        cell = (env[inverse, j + 1] - env[inverse, j]) / dt
        i, s = self._speed_weights(w.ravel())
        slope = np.where(tt >= tf[-1], self._end_slope(i, s), cell)
        return _KG_H_PER_G_S * slope.reshape(w.shape)

    def conjugate_kg_h(self, omega_rad_s: ArrayLike, slope_kg_h_per_nm: ArrayLike,
                       torque_cap_nm: float | None = None) -> np.ndarray:
        """``min over 0 < T <= cap of mdot(omega, T) - k T`` [kg/h]; ``omega`` and ``k`` broadcast.

        The map is piecewise linear in torque between grid samples, so the minimum lies on a sample, the limit
        ``T -> 0+`` or the cap (default: the working grid's end, 1.5 times the last load; beyond it the map goes on
        linearly). It is the same for the map and for its lower convex envelope.
        """
        w, k = np.broadcast_arrays(np.asarray(omega_rad_s, dtype=float), np.asarray(slope_kg_h_per_nm, dtype=float))
        t_nodes, rows = self._rows_to_cap(w, torque_cap_nm)
        return np.min(_KG_H_PER_G_S * rows - k[..., None] * t_nodes, axis=-1)

    def _rows_to_cap(self, w: np.ndarray, torque_cap_nm: float | None) -> tuple[np.ndarray, np.ndarray]:
        """The grid torques below the cap and the cap itself [Nm], and the fuelled map there [g/s] (w.shape + (n,))."""
        tf = self._grid[1]
        cap = float(tf[-1]) if torque_cap_nm is None else float(torque_cap_nm)
        t_nodes = np.append(tf[tf < cap], cap)
        rows = self.rows_g_s(w)[..., : t_nodes.size - 1]
        at_cap = self.rate_g_s_fuelled(w, np.full(np.shape(w), cap))
        return t_nodes, np.concatenate([rows, np.asarray(at_cap)[..., None]], axis=-1)

    def best_efficiency_torque_nm(self, omega_rad_s: ArrayLike, torque_cap_nm: float | None = None) -> np.ndarray:
        """Torque [Nm] of least fuel per unit torque at engine speed ``omega_rad_s``, a grid sample or the cap
        (default the working grid's end): where the secant from the origin touches the map."""
        t_nodes, rows = self._rows_to_cap(np.asarray(omega_rad_s, dtype=float), torque_cap_nm)
        return t_nodes[1:][np.argmin(rows[..., 1:] / t_nodes[1:], axis=-1)]

    def tangent_torque_nm(self, omega_rad_s: ArrayLike, vertex_torque_nm: ArrayLike, vertex_rate_kg_h: ArrayLike,
                          torque_cap_nm: float | None = None) -> np.ndarray:
        """Torque [Nm] > 0 where the line from the point ``(T0, f0)`` [Nm, kg/h] below the map touches it: the grid
        sample (or the cap) of least ``(mdot(T) - f0) / (T - T0)``, as :meth:`best_efficiency_torque_nm` for
        ``(0, 0)``; ``omega``, ``T0`` and ``f0`` broadcast."""
        w, t0, f0 = np.broadcast_arrays(np.asarray(omega_rad_s, dtype=float),
                                        np.asarray(vertex_torque_nm, dtype=float),
                                        np.asarray(vertex_rate_kg_h, dtype=float))
        t_nodes, rows = self._rows_to_cap(w, torque_cap_nm)
        ratio = (_KG_H_PER_G_S * rows[..., 1:] - f0[..., None]) / (t_nodes[1:] - t0[..., None])
        return t_nodes[1:][np.argmin(ratio, axis=-1)]

    def best_efficiency_torque_at_nm(self, omega_rad_s: float, torque_cap_nm: float | None = None) -> float:
        """:meth:`best_efficiency_torque_nm` at one engine speed [Nm], bit for bit, in the arithmetic of one speed.

        The coast rule asks for it at every controller step. The candidates' torques, the map's rows below the
        cap and the interpolation of the cap's column are fixed per cap and kept (:meth:`_best_candidates`);
        what is left per call is the speed interpolation of one row, in the same operations as
        :meth:`rows_g_s` and :meth:`rate_g_s_fuelled`, so that the argmin sees the same numbers.
        """
        t_pos, rows, j, r, beyond = self._best_candidates(torque_cap_nm)
        wf, _, fine, end = self._grid
        x = (max(float(omega_rad_s), float(wf[0])) - wf[0]) / (wf[1] - wf[0])
        i = min(int(x), wf.size - 2)
        s = x - i
        fuel = rows[i] * (1.0 - s) + rows[i + 1] * s
        lo = fine[i, j] * (1.0 - r) + fine[i, j + 1] * r
        hi = fine[i + 1, j] * (1.0 - r) + fine[i + 1, j + 1] * r
        fuel[-1] = lo * (1.0 - s) + hi * s + beyond * (end[i] * (1.0 - s) + end[i + 1] * s)
        return float(t_pos[np.argmin(fuel[1:] / t_pos)])

    @functools.cached_property
    def _best_candidate_cache(self) -> dict:
        return {}

    def _best_candidates(self, torque_cap_nm: float | None) -> tuple[np.ndarray, np.ndarray, int, float, float]:
        """For one cap: the candidate torques above 0 [Nm], the map's rows at the grid torques below the cap with a
        slot for the cap [g/s], and the cap's torque cell, weight and excess over the grid's end (as in
        :meth:`rate_g_s_fuelled`)."""
        _, tf, fine, _ = self._grid
        cap = float(tf[-1]) if torque_cap_nm is None else float(torque_cap_nm)
        cached = self._best_candidate_cache.get(cap)
        if cached is None:
            below = tf < cap
            t_pos = np.append(tf[below], cap)[1:]
            rows = np.hstack([fine[:, below], np.zeros((fine.shape[0], 1))])
            y = min(max(cap, 0.0), float(tf[-1])) / (tf[1] - tf[0])
            j = min(int(y), tf.size - 2)
            cached = (t_pos, rows, j, y - j, max(cap - float(tf[-1]), 0.0))
            self._best_candidate_cache[cap] = cached
        return cached

    def speed_range_rad_s(self) -> tuple[float, float]:
        """The engine speeds the map covers [rad/s]."""
        return float(self.speed_rpm[0]) * math.pi / 30.0, float(self.speed_rpm[-1]) * math.pi / 30.0


#: Either fuel map (what :class:`ecocruise.model.VehicleParams` accepts).
FuelMap = PolynomialFuelMap | TabulatedFuelMap
