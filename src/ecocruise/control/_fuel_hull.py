"""The eco formulation's fuel model: the convex hull of the fuel over torque, and steady-cruise optimality.

:mod:`ecocruise.control` builds its QP on these: the fuel per 30-m segment as the maximum of a few lines in the
torque (:class:`FuelHull`: zero up to the in-gear cut point, the coast lines through the cut point and the
neutral point up to the pulse torque, tangents of the map above it; :func:`coast_geometry`, with the coast
physics of :mod:`ecocruise.model`), re-evaluated at each step's speed, and the price of time
``lambda0(Vref)`` at which steady cruise at the set point is the QP's optimum (:func:`steady_cruise`,
:func:`nominal_lambda_kg_s`). The lines, their placement and the derivations are documented with each function.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..model import (
    S_PER_H,
    LinearModel,
    PolynomialFuelMap,
    VehicleParams,
    cut_torque_6th_nm,
    equilibrium_torque_nm,
    fuel_map_speed,
    fuel_rate_kg_h,
    least_fuel_rate_kg_h,
    linearize,
    neutral_fuel_rate_kg_h,
)

__all__ = ["best_efficiency_torque_nm", "best_efficiency_torque_at_nm", "CoastGeometry", "coast_geometry",
           "FuelHull", "fuel_hull", "SteadyCruise", "steady_cruise", "nominal_lambda_kg_s"]

#: Grams per kilogram: the QP measures fuel in grams (about 1.3 g per 30-m segment at 30 m/s).
_G_PER_KG = 1000.0
#: Speed step of a measured map's intercept table [m/s] (:attr:`FuelHull._intercept_table`).
_TABLE_STEP_MPS = 0.02


# ---------------------------------------------------------------------------------------------------
# The fuel map over torque at a fixed speed, and its convex hull
# ---------------------------------------------------------------------------------------------------

def _polynomial(params: VehicleParams) -> PolynomialFuelMap | None:
    """The paper's polynomial when the vehicle has it: its hull has closed forms (and fast paths)."""
    fm = params.fuel_map
    return fm if isinstance(fm, PolynomialFuelMap) else None


def best_efficiency_torque_nm(v_mps: ArrayLike, params: VehicleParams,
                              torque_cap_nm: float | None = None) -> np.ndarray:
    """Torque [Nm] of least fuel per unit torque at speed ``v_mps`` [m/s] (6th gear).

    Notes
    -----
    For the paper's map, at fixed speed eq. 2 is ``mdot = a + b T + c T^2`` (a > 0: fuel at zero torque while
    fuelled). The ratio ``mdot / T = a/T + b + c T`` is least at ``T* = sqrt(a/c)``, where the line through
    the origin touches the map: with the fuel cut-off (zero fuel at T <= 0) that line, the secant from the
    origin, is the convex hull of the map on ``[0, T*]``. 121 Nm at 30 m/s, 104 Nm at 25 m/s. A measured map
    gives the grid torque of least ``mdot / T`` at the top-gear engine speed, up to ``torque_cap_nm`` (the plan's
    torque bound; default the map's working grid): a Willans-like map burns least per unit torque at its largest.
    """
    return params.fuel_map.best_efficiency_torque_nm(fuel_map_speed(v_mps, params), torque_cap_nm)


def best_efficiency_torque_at_nm(v_mps: float, params: VehicleParams,
                                 torque_cap_nm: float | None = None) -> float:
    """:func:`best_efficiency_torque_nm` at one speed [m/s], in scalar arithmetic where the map allows (every step)."""
    fm = params.fuel_map
    if isinstance(fm, PolynomialFuelMap):
        return fm.best_efficiency_torque_at_nm(float(v_mps))
    return fm.best_efficiency_torque_at_nm(float(fuel_map_speed(float(v_mps), params)), torque_cap_nm)


@dataclass(frozen=True)
class CoastGeometry:
    """Where the fuel hull's coasting part lies at given speeds (6th-gear-equivalent torques, arrays).

    Attributes
    ----------
    cut_torque_nm : the in-gear cut point ``T6_cut(V)`` [Nm] (zero fuel; 0 with the ideal coast model)
    neutral_rate_kg_h : fuel rate of a neutral coast (idle) [kg/h]; inf where the vehicle cannot coast in neutral
    neutral_on_hull : the neutral point ``(0, idle)`` lies below the line from the cut point to the map, so that
        the hull runs cut point -> neutral point -> map
    vertex_torque_nm : the coast vertex the pulse line starts from: 0 (neutral) where ``neutral_on_hull``, else
        the cut point [Nm]
    vertex_rate_kg_h : its fuel rate [kg/h] (idle, or 0 at the cut point)
    pulse_torque_nm : where the line from the vertex touches the map [Nm]: the torque of the bursts between
        coasts that the hull prices (the paper's map with the ideal model: ``T* = sqrt(a/c)``)
    """

    cut_torque_nm: np.ndarray
    neutral_rate_kg_h: np.ndarray
    neutral_on_hull: np.ndarray
    vertex_torque_nm: np.ndarray
    vertex_rate_kg_h: np.ndarray
    pulse_torque_nm: np.ndarray


def coast_geometry(v_mps: ArrayLike, params: VehicleParams, torque_cap_nm: float | None = None) -> CoastGeometry:
    """The coasting corner of the lower convex envelope of the segment fuel over torque at speeds ``v_mps``.

    Parameters
    ----------
    v_mps : speeds [m/s]
    params : vehicle (its fuel map and coast model, :mod:`ecocruise.model`)
    torque_cap_nm : the plan's torque bound [Nm] (a measured map's tangent search stops there)

    Notes
    -----
    The fuel a segment can be driven with at a mean torque ``T`` is the lower convex envelope, over ``T``, of
    the points the driveline offers: zero at and below the cut point ``T6_cut`` (engine braking in gear, brakes
    below), the neutral point ``(0, idle)`` where neutral is allowed, and the map above zero (a time mix of two
    modes delivers any torque between them at the mix of their fuel). The bridge between the cut point and the
    map's ``T = 0+`` rate lies on the chord of two of those points, so it never adds to the envelope. Let
    ``Tc`` be where the line from the cut point touches the map and ``s_c`` its slope: the neutral point is on
    the envelope when ``idle < s_c |T6_cut|``, and the pulse line then starts from it instead. Per unit fuel the
    division by the speed is common to all points, so the geometry holds for the fuel rate and the segment fuel
    alike.
    """
    v = np.asarray(v_mps, dtype=float)
    fm = params.fuel_map
    w = fuel_map_speed(v, params)
    t_cut = cut_torque_6th_nm(v, params)
    zero = np.zeros(v.shape)
    t_c = fm.tangent_torque_nm(w, t_cut, zero, torque_cap_nm)
    slope_c = fuel_rate_kg_h(v, t_c, params) / (t_c - t_cut)
    idle = neutral_fuel_rate_kg_h(params)
    neutral_rate = np.full(v.shape, idle)
    if np.isfinite(idle):
        on = idle < slope_c * -t_cut
        t_n = fm.tangent_torque_nm(w, zero, neutral_rate, torque_cap_nm)
        pulse = np.where(on, t_n, t_c)
    else:
        on = np.zeros(v.shape, dtype=bool)
        pulse = t_c
    return CoastGeometry(cut_torque_nm=t_cut, neutral_rate_kg_h=neutral_rate, neutral_on_hull=on,
                         vertex_torque_nm=np.where(on, 0.0, t_cut), vertex_rate_kg_h=np.where(on, idle, 0.0),
                         pulse_torque_nm=np.asarray(pulse, dtype=float))


@dataclass(frozen=True, eq=False)
class FuelHull:
    """Convex piecewise-linear lower hull of the segment fuel [g] over torque, lines of fixed slope.

    Build with :func:`fuel_hull`. Line j is ``beta_j T + c_j(V)`` [g] with the slope ``beta_j`` fixed and the
    intercept ``c_j(V)`` that makes it the supporting line of the exact hull at speed V (:meth:`intercepts_g`);
    the hull model is ``max(0, max_j beta_j T + c_j(V))``.

    Attributes
    ----------
    params : vehicle
    v_ref_mps : speed at which the slopes are chosen [m/s]
    ds_m : segment length [m]
    slopes_g_per_nm : (L,) ``beta_j`` [g per Nm per segment], increasing: the coast lines (cut point to neutral
        point where it is on the hull; the pulse line from the coast vertex, the secant through the origin with
        the ideal coast model), then tangents of the map above the pulse torque
    tangent_torques_nm : (L,) torque where line j touches the map at ``v_ref_mps`` [Nm] (0 for the line to the
        neutral point; T* for the pulse line)
    torque_max_nm : the largest torque the QP plans [Nm]; a measured map's lines support its hull up to there

    Notes
    -----
    Why these lines: the exact hull (:func:`coast_geometry`) is 0 up to the in-gear cut point ``T6_cut(V) < 0``
    (engine braking), then, where the neutral point ``(0, idle)`` lies on it, the line to that point (a time mix
    of engine braking and rolling free), the pulse line from the coast vertex to where it touches the map at the
    pulse torque T*, and the map itself above T*. The zero line is the bound ``z >= 0`` of the QP; the coast
    lines are kept exactly (they price pulse-and-glide: a low average torque is worth their fuel when
    delivered as bursts at T* and coasts); above T* a few
    tangents bound the convex map from below with a gap of at most ``c (d/2)^2`` for touch points ``d``
    apart (:func:`fuel_hull`; 0.019 kg/h, 0.2 % of the fuel at those torques, for three tangents at
    30 m/s). When the flat-road equilibrium
    torque at ``v_ref_mps`` lies above T* one tangent touches there, so that the hull's slope at steady
    cruise (which fixes lambda0 and the terminal value, :func:`steady_cruise`) is the map's.

    The slopes are fixed at ``v_ref_mps`` so that the QP's row matrix never changes; at another speed the
    lines stay supporting lines of that speed's hull (a lower bound, zero at and below the cut point), but the
    coast lines' slopes are no longer that speed's. With the ideal coast model (the secant through the origin)
    the model is, against the exact hull on torques >= 50 Nm, at most 0.35, 0.59 and 0.93 % lower at the set
    point at 30, 25 and 20 m/s (the tangents' gap), 0.45, 0.84 and 1.5 % within 1 m/s of it, and 1.0, 1.8 and
    4.2 % at the band's edges (3 m/s off); with the honest one at the set point 0.76, 1.5 and 2.6 % at 30, 25
    and 20 m/s (the tangents then start at the cruise torque, far above the pulse torque, and the gap below
    the first tangent grows).
    """

    params: VehicleParams
    v_ref_mps: float
    ds_m: float
    slopes_g_per_nm: np.ndarray
    tangent_torques_nm: np.ndarray
    torque_max_nm: float = 249.5

    @property
    def n_lines(self) -> int:
        """L, the number of sloped lines (the zero line is separate)."""
        return int(self.slopes_g_per_nm.size)

    def _scale(self, v: np.ndarray) -> np.ndarray:
        """Grams per segment per (kg/h) at speed v: ``1000 ds / (3600 V)``."""
        return _G_PER_KG * self.ds_m / (S_PER_H * v)

    def intercepts_g(self, v_mps: ArrayLike) -> np.ndarray:
        """Intercepts ``c_j(V)`` [g] of the lines at speeds ``v_mps`` [m/s]: shape ``v.shape + (L,)``.

        Notes
        -----
        The supporting line of slope beta of the exact hull at speed V (:func:`coast_geometry`) has the intercept
        ``min(-beta T6_cut(V), idle_g(V), min_{T>0} f_V(T) - beta T)`` with ``f_V = scale(V) mdot(V, T)`` and
        ``idle_g = scale(V) idle`` (inf without neutral): the support of the zero half-line ending at the cut
        point, of the neutral point and of the map; for the paper's map (``mdot = a + b T + c T^2``) the last is
        ``scale(V) (a - max(beta/scale(V) - b, 0)^2 / (4c))``, for a measured map the minimum over its grid up to
        the plan's torque bound (:meth:`~ecocruise.model.TabulatedFuelMap.conjugate_kg_h`). Every line is
        at or below zero at the cut point, so the hull model vanishes at and below it (with the ideal coast model
        the cut point is the origin and the intercept ``min(0, conj)``).
        """
        v = np.asarray(v_mps, dtype=float)[..., None]
        scale = self._scale(v)
        conj = self.params.fuel_map.conjugate_kg_h(fuel_map_speed(v, self.params), self.slopes_g_per_nm / scale,
                                                   self.torque_max_nm)
        return np.minimum(scale * conj, self._coast_support_g(v))

    def _coast_support_g(self, v: np.ndarray) -> np.ndarray:
        """The coast points' part of every line's intercept [g] at speeds ``v`` (``v.shape[:-1] + (1,)`` or scalar):
        ``min(-beta_j T6_cut(V), idle_g(V))``, the support of the zero half-line up to the cut point and of the
        neutral point (0 and inf with the ideal coast model, so that the intercept is ``min(0, conj)``)."""
        params = self.params
        support = -self.slopes_g_per_nm * cut_torque_6th_nm(v, params)
        idle = neutral_fuel_rate_kg_h(params)
        if np.isfinite(idle):
            support = np.minimum(support, self._scale(v) * idle)
        return support

    def intercepts_by_line_g(self, v_mps: np.ndarray) -> np.ndarray:
        """:meth:`intercepts_g` of a 1-D speed array laid out line by line, shape ``(L, v.size)``.

        The same formula, arranged for the QP's row order with few array operations (it runs every step):
        ``beta / scale(V) - b(V) = V (kappa - l4) - l2`` with ``kappa = 3600 beta / (1000 ds)``.
        """
        p = _polynomial(self.params)
        v = np.asarray(v_mps, dtype=float)
        if p is None:
            return self._tabled_by_line_g(v)
        kappa = self.slopes_g_per_nm * (S_PER_H / (_G_PER_KG * self.ds_m)) - p.lambda4
        excess = np.multiply.outer(kappa, v)
        excess -= p.lambda2
        np.maximum(excess, 0.0, out=excess)
        excess *= excess
        excess *= -0.25 / p.lambda3
        excess += p.lambda0 + v * (p.lambda1 + p.lambda5 * v)
        excess *= (_G_PER_KG * self.ds_m / S_PER_H) / v
        np.minimum(excess, self._coast_support_g(v[:, None]).T, out=excess)
        return excess

    def intercepts_at_g(self, v_mps: float) -> np.ndarray:
        """:meth:`intercepts_g` at one speed [m/s], shape ``(L,)``, in scalar arithmetic (it runs every step)."""
        p = _polynomial(self.params)
        v = float(v_mps)
        if p is None:
            grid, table = self._intercept_table
            if not grid[0] <= v <= grid[-1]:
                return self._tabled_by_line_g(np.array([v]))[:, 0]
            # _tabled_by_line_g's interpolation, in the same operations, on one column pair.
            x = (v - grid[0]) / _TABLE_STEP_MPS
            i = min(int(x), grid.size - 2)
            r = x - i
            return table[:, i] * (1.0 - r) + table[:, i + 1] * r
        scale = _G_PER_KG * self.ds_m / (S_PER_H * v)
        a = p.lambda0 + v * (p.lambda1 + p.lambda5 * v)
        b = p.lambda2 + p.lambda4 * v
        c4 = 4.0 * p.lambda3
        cut, idle_g = self._coast_point_at(v, scale)
        out = []
        for beta in self._slopes:
            excess = max(beta / scale - b, 0.0)
            out.append(min(scale * (a - excess * excess / c4), -beta * cut, idle_g))
        return np.array(out)

    def _coast_point_at(self, v: float, scale: float) -> tuple[float, float]:
        """The cut point [Nm] and the neutral point's fuel [g] (inf without neutral) at one speed, in scalars."""
        params = self.params
        pt = params.powertrain
        if params.coast_model.engine_braking:
            w = v * pt.top_gear_ratio / pt.wheel_radius_m
            eta = pt.driveline_efficiency
            mot = pt.motoring_nm_at_idle + w * (pt.motoring_nm_per_rad_s + pt.motoring_nm_per_rad_s2 * w)
            cut = -mot / (eta * eta)
        else:
            cut = 0.0
        idle = neutral_fuel_rate_kg_h(params)
        return cut, (scale * idle if math.isfinite(idle) else math.inf)

    @functools.cached_property
    def _intercept_table(self) -> tuple[np.ndarray, np.ndarray]:
        """For a measured map: :meth:`intercepts_g` on a fine speed grid around the set point, line by line.

        The exact intercepts take a minimum over the map's torque grid at every speed, several times the cost of
        the rest of a step; they are continuous and piecewise smooth in the speed, so the QP reads them from this
        table (linear interpolation, speeds 0.02 m/s apart over ``v_ref -+ 15`` m/s; on the shipped 1.9 L map
        the error is below 2.4e-4 g per segment, 0.03 % of a segment's fuel, within 5 m/s of set points of 20, 25
        and 30 m/s) and computes them exactly outside it.
        """
        grid = np.arange(max(1.0, self.v_ref_mps - 15.0), self.v_ref_mps + 15.0 + 1e-9, _TABLE_STEP_MPS)
        table = np.ascontiguousarray(self.intercepts_g(grid).T)
        for a in (grid, table):
            a.setflags(write=False)
        return grid, table

    def coast_at(self, v_mps: float) -> tuple[float, float, float, bool]:
        """The coast geometry at one speed [m/s] (it runs every step): ``(cut point [Nm], vertex [Nm], pulse torque
        [Nm], neutral on the hull)`` of :func:`coast_geometry`.

        With the ideal coast model the cut point and the vertex are the origin and the pulse torque is the map's
        best-efficiency torque, exactly (:func:`best_efficiency_torque_at_nm`); otherwise read from a table over
        the speed (linear interpolation, 0.02 m/s apart over ``v_ref -+ 15`` m/s; exact outside it), since a
        measured map's tangent search costs several times a step.
        """
        v = float(v_mps)
        if not self.params.coast_model.engine_braking and not math.isfinite(neutral_fuel_rate_kg_h(self.params)):
            return 0.0, 0.0, best_efficiency_torque_at_nm(v, self.params, self.torque_max_nm), False
        grid, table = self._coast_table
        if not grid[0] <= v <= grid[-1]:
            g = coast_geometry(np.array([v]), self.params, self.torque_max_nm)
            return (float(g.cut_torque_nm[0]), float(g.vertex_torque_nm[0]), float(g.pulse_torque_nm[0]),
                    bool(g.neutral_on_hull[0]))
        x = (v - grid[0]) / _TABLE_STEP_MPS
        i = min(int(x), grid.size - 2)
        r = x - i
        row = table[:, i] * (1.0 - r) + table[:, i + 1] * r
        return float(row[0]), float(row[1]), float(row[2]), bool(row[3] >= 0.5)

    @functools.cached_property
    def _coast_table(self) -> tuple[np.ndarray, np.ndarray]:
        """:func:`coast_geometry` on the speed grid of :attr:`_intercept_table`: rows cut, vertex, pulse, neutral."""
        grid = np.arange(max(1.0, self.v_ref_mps - 15.0), self.v_ref_mps + 15.0 + 1e-9, _TABLE_STEP_MPS)
        g = coast_geometry(grid, self.params, self.torque_max_nm)
        table = np.vstack([g.cut_torque_nm, g.vertex_torque_nm, g.pulse_torque_nm, g.neutral_on_hull.astype(float)])
        for a in (grid, table):
            a.setflags(write=False)
        return grid, table

    def _tabled_by_line_g(self, v: np.ndarray) -> np.ndarray:
        grid, table = self._intercept_table
        if v.size == 0 or v.min() < grid[0] or v.max() > grid[-1]:
            return np.ascontiguousarray(self.intercepts_g(v).T)
        x = (v - grid[0]) / _TABLE_STEP_MPS
        i = np.minimum(x.astype(np.intp), grid.size - 2)
        r = x - i
        return table[:, i] * (1.0 - r) + table[:, i + 1] * r

    @functools.cached_property
    def _slopes(self) -> tuple[float, ...]:
        return tuple(float(b) for b in self.slopes_g_per_nm)

    def fuel_g(self, torque_nm: ArrayLike, v_mps: ArrayLike) -> np.ndarray:
        """The hull model ``max(0, max_j beta_j T + c_j(V))`` [g] (what the QP's ``z`` equals at its optimum)."""
        t = np.asarray(torque_nm, dtype=float)
        lines = self.slopes_g_per_nm * t[..., None] + self.intercepts_g(np.broadcast_to(v_mps, t.shape))
        return np.maximum(lines.max(axis=-1), 0.0)

    def map_fuel_g(self, torque_nm: ArrayLike, v_mps: ArrayLike) -> np.ndarray:
        """The segment fuel [g] of the least-fuel mode at torque T: ``1000 ds mdot(V, T) / (3600 V)`` with eq. 2 (or
        the measured map) above zero and :func:`~ecocruise.model.least_fuel_rate_kg_h` at and below it (the
        bridge, the neutral point and the cut; zero at ``T <= 0`` with the ideal coast model)."""
        t = np.asarray(torque_nm, dtype=float)
        v = np.asarray(v_mps, dtype=float)
        p = _polynomial(self.params)
        low = self._scale(v) * least_fuel_rate_kg_h(v, np.minimum(t, 0.0), self.params)[0]
        if p is None:
            return np.where(t > 0.0, self._scale(v) * fuel_rate_kg_h(v, t, self.params), low)
        a, b, c = p.in_torque(v)
        return np.where(t > 0.0, self._scale(v) * np.maximum(a + b * t + c * t * t, 0.0), low)

    def exact_hull_g(self, torque_nm: ArrayLike, v_mps: ArrayLike) -> np.ndarray:
        """The exact lower convex envelope of :meth:`map_fuel_g` over torque at speed V [g] (:func:`coast_geometry`):
        zero up to the cut point, the line to the neutral point where it is on the hull, the pulse line to T*,
        the map (a measured map's convex envelope over ``T <= torque_max_nm``, the plan's range) above."""
        t = np.asarray(torque_nm, dtype=float)
        v = np.asarray(v_mps, dtype=float)
        t, v = np.broadcast_arrays(t, v)
        geo = coast_geometry(v, self.params, self.torque_max_nm)
        scale = self._scale(v)
        t_star, t0 = geo.pulse_torque_nm, geo.vertex_torque_nm
        f0 = scale * geo.vertex_rate_kg_h
        f_star = self.map_fuel_g(t_star, v)
        if _polynomial(self.params) is not None:
            above = self.map_fuel_g(t, v)
        else:
            # A measured map: its lower convex envelope in torque (it may bend down at part load) over the torques
            # the plan may ask for, up to the hull's bound, where the lines' supporting minimum is taken
            # (TabulatedFuelMap.conjugate_kg_h); a turbo engine's row goes on cheaper beyond it at low speed.
            above = scale * self.params.fuel_map.convex_rate_kg_h(fuel_map_speed(v, self.params), t,
                                                                   self.torque_max_nm)
        cut = geo.cut_torque_nm
        with np.errstate(divide="ignore", invalid="ignore"):
            pulse = f0 + (f_star - f0) * (t - t0) / (t_star - t0)
            to_neutral = f0 * (t - cut) / (t0 - cut)
        hull = np.where(t <= t_star, pulse, above)
        hull = np.where(geo.neutral_on_hull & (t <= t0), to_neutral, hull)
        return np.where(t <= cut, 0.0, hull)

    def slope_at_g_per_nm(self, torque_nm: float) -> float:
        """Slope [g/Nm] of the hull model at speed ``v_ref_mps`` and torque ``torque_nm`` > 0 (the active line)."""
        c = self.intercepts_g(self.v_ref_mps)
        values = self.slopes_g_per_nm * float(torque_nm) + c
        return float(self.slopes_g_per_nm[int(np.argmax(values))])


def fuel_hull(params: VehicleParams, v_ref_mps: float, ds_m: float = 30.0, n_tangents: int = 3,
              torque_max_nm: float | None = None) -> FuelHull:
    """The lines of the eco QP's fuel hull at ``v_ref_mps`` [m/s] (see :class:`FuelHull` for why these).

    Parameters
    ----------
    params : vehicle (eq. 2 coefficients)
    v_ref_mps : speed at which the slopes are chosen, the set point [m/s]
    ds_m : segment length [m]
    n_tangents : tangents above the best-efficiency torque T*, >= 1
    torque_max_nm : largest torque the QP may plan [Nm] (the last tangent touches there); None: the vehicle's peak
        torque (``MPCConfig.for_vehicle``'s bound, 249.5 Nm for the paper's vehicle)

    Returns
    -------
    FuelHull
        Where the neutral point lies on the hull (:func:`coast_geometry`), first the line from the cut point to
        the neutral point (touching at 0 Nm). Then the pulse line from the coast vertex (the neutral point, or
        the cut point ``(T6_cut, 0)``; the origin with the ideal coast model, the paper's secant) to where it
        touches the map at the pulse torque T*, and n_tangents tangents
        touching at ``T* + j d``, j = 1..n_tangents, with ``d = (torque_max_nm - T*) / (n_tangents + 1/2)``;
        when the flat-road equilibrium torque ``T_eq`` lies above T*, the first tangent touches at ``T_eq``
        and the others at ``T_eq + j d`` with ``d = (torque_max_nm - T_eq) / (n_tangents - 1/2)``. The last
        one touches ``d/2`` below ``torque_max_nm``, so that the largest gap below the map, ``c (d/2)^2``, is
        the same between tangents and beyond the last one (the least maximum gap for that many lines).
    """
    if not isinstance(n_tangents, (int, np.integer)) or n_tangents < 1:
        raise ValueError(f"n_tangents must be an integer >= 1, got {n_tangents!r}")
    for name, value in (("v_ref_mps", v_ref_mps), ("ds_m", ds_m)):
        if not np.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    v = float(v_ref_mps)
    if torque_max_nm is None:
        torque_max_nm = float(params.powertrain.peak_torque_nm)
    geo = coast_geometry(np.array([v]), params, torque_max_nm)
    t_star = float(geo.pulse_torque_nm[0])
    t_vertex, f_vertex = float(geo.vertex_torque_nm[0]), float(geo.vertex_rate_kg_h[0])
    if not torque_max_nm > t_star:
        raise ValueError(f"torque_max_nm = {torque_max_nm} must exceed the pulse torque {t_star:.1f} Nm")
    t_eq = float(equilibrium_torque_nm(v, 0.0, params))
    # Touch points a spacing d apart from the first one, the last d/2 below torque_max_nm: the gap is at most
    # c (d/2)^2 both between two tangents and beyond the last one, the least for that many lines.
    first, k = (t_eq, n_tangents - 1) if t_star < t_eq < torque_max_nm else (t_star, n_tangents)
    spacing = (torque_max_nm - first) / (k + 0.5)
    points = first + spacing * np.arange(1 if first == t_star else 0, k + 1)
    scale = _G_PER_KG * ds_m / (S_PER_H * v)
    torques = np.concatenate([[t_star], points])
    poly = _polynomial(params)
    f_star = float(fuel_rate_kg_h(v, t_star, params))
    pulse_chord = (f_star - f_vertex) / (t_star - t_vertex)  # [kg/h per Nm]
    if poly is not None:
        _, b, c = poly.in_torque(v)
        slopes = scale * (b + 2.0 * c * torques)  # a tangent pulse line's slope is the map's slope at T*
        if t_star <= 0.0:  # the pulse line ends at the map's T = 0+ corner: it is the chord, not a tangent
            slopes[0] = scale * pulse_chord
    else:
        # A measured map is piecewise linear between grid samples: the pulse line's slope is its chord from the
        # coast vertex (a subgradient at the sample T*), the tangents' the slope of the cell they touch.
        slopes = scale * np.concatenate([[pulse_chord], np.asarray(
            params.fuel_map.torque_slope_kg_h_per_nm(fuel_map_speed(v, params), points), dtype=float)])
        slopes = np.maximum.accumulate(slopes)  # convex map: nondecreasing slopes (guards rounding at a kink)
    if bool(geo.neutral_on_hull[0]):
        # The hull's first line joins the cut point to the neutral point (a time mix of engine braking and
        # rolling free); it touches at the neutral vertex.
        t_cut = float(geo.cut_torque_nm[0])
        slopes = np.concatenate([[scale * f_vertex / -t_cut], slopes])
        torques = np.concatenate([[0.0], torques])
    return FuelHull(params=params, v_ref_mps=v, ds_m=float(ds_m), slopes_g_per_nm=slopes, tangent_torques_nm=torques,
                    torque_max_nm=float(torque_max_nm))


# ---------------------------------------------------------------------------------------------------
# Steady cruise: the nominal price of time and the value of kinetic energy
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SteadyCruise:
    """Steady cruise at the set point in the eco QP's own model (:func:`steady_cruise`).

    Attributes
    ----------
    v_ref_mps : set point [m/s]
    torque_eq_nm : flat-road equilibrium torque [Nm]
    hull_slope_g_per_nm : slope of the hull model there [g per Nm per segment]
    lambda0_kg_s : price of time at which steady cruise is stationary [kg/s]
    terminal_value_g_per_mps : K, fuel value of the terminal speed [g per m/s of V(N+1)]
    ke_value_g_per_mj : the same per joule of kinetic energy, ``K / (m V0)`` [g/MJ]
    map_lambda_kg_s : the price of time at which steady cruise is stationary for the exact map's fuel per
        metre ``mdot(V, T_eq(V)) / V`` (reference; it includes the map's direct speed dependence, which the
        QP's per-step hull does not)
    """

    v_ref_mps: float
    torque_eq_nm: float
    hull_slope_g_per_nm: float
    lambda0_kg_s: float
    terminal_value_g_per_mps: float
    ke_value_g_per_mj: float
    map_lambda_kg_s: float


def steady_cruise(params: VehicleParams, model: LinearModel, hull: FuelHull) -> SteadyCruise:
    """The nominal price of time lambda0 and the terminal value that make steady cruise at V0 the QP's optimum.

    Parameters
    ----------
    params : vehicle
    model : the linear model at V0 = Vref (eq. 6a)
    hull : the fuel hull at V0

    Notes
    -----
    On a level road the steady plan ``V(k) = V0``, ``T(k) = T0`` is stationary for fuel + lambda * time
    exactly when the costate of the dynamics is constant. With ``h`` the hull's slope at T0 [g/Nm] and
    ``dV(k+1) = a dV(k) + b1 dT(k)`` (eq. 6a), stationarity in ``T(k)`` gives the costate ``p = -h/b1``, in
    ``V(k)`` (k = 2..N) ``lambda tau'(V0) = p (1 - a)`` with ``tau' = -ds/V0^2``, and in V(N+1) the terminal
    value ``K = -p``::

        lambda0 = h (1 - a) V0^2 / (b1 ds)  [g/s]  = V0 * hull slope [kg/h per Nm] * dT_eq/dV / 3600
        K       = h / b1                    [g per m/s]

    (``(1 - a)/b1 = dT_eq/dV = (a3 + 2 a4 V0)/a0``). This is the steady-cruise optimality of fuel/distance
    + lambda * time/distance in the QP's fuel model, ``V^2 d/dV [hull(T_eq(V))/ds]`` at V0. ``K`` per
    joule of kinetic energy, ``K / (m V0)``, is the marginal fuel per joule at the wheel in steady cruise
    on the QP's hull. With the honest coast model the paper's vehicle cruises above the pulse torque at every
    set point (T0 = 92 and 120 Nm against 42 and 75 Nm at 25 and 30 m/s, the pulse line starting from the
    neutral point), so the hull is the map there: 53.8 g/MJ at 25 m/s and 55.2 g/MJ at 30 m/s, the map's own
    slope (:func:`ecocruise.model.marginal_fuel_kg_per_j`); lambda0 is 1.104e-3 kg/s at 25 m/s and
    1.912e-3 kg/s at 30 m/s. With the ideal coast model (the secant through the origin, T* = 104 and 121 Nm)
    T0 lies below T*, and the secant's slope gives 56.2 and 55.3 g/MJ, lambda0 1.153e-3 and 1.918e-3 kg/s.
    """
    v0 = model.v0_mps
    t0 = model.torque0_nm
    h = hull.slope_at_g_per_nm(t0)
    lam_g_s = h * (1.0 - model.a) * v0 * v0 / (model.b1 * model.ds_m)
    k_val = h / model.b1
    mass = params.powertrain.mass_kg
    # Reference: stationarity of the exact map's fuel per metre (central difference, as the DP seeds it).
    dv = 1e-3 * v0
    vv = np.array([v0 - dv, v0 + dv])
    f_per_m = hull.map_fuel_g(equilibrium_torque_nm(vv, 0.0, params), vv) / hull.ds_m
    map_lam = float(v0 * v0 * (f_per_m[1] - f_per_m[0]) / (2.0 * dv)) / _G_PER_KG
    return SteadyCruise(v_ref_mps=float(v0), torque_eq_nm=float(t0), hull_slope_g_per_nm=h,
                        lambda0_kg_s=float(lam_g_s / _G_PER_KG), terminal_value_g_per_mps=float(k_val),
                        ke_value_g_per_mj=float(1e6 * k_val / (mass * v0)), map_lambda_kg_s=map_lam)


def nominal_lambda_kg_s(v_ref_mps: float, params: VehicleParams, ds_m: float = 30.0,
                        n_tangents: int = 3, torque_max_nm: float | None = None) -> float:
    """lambda0(Vref) [kg/s] of :func:`steady_cruise` for the default model at ``v_ref_mps`` [m/s]; ``torque_max_nm``
    None: the vehicle's peak torque (the eco MPC's hull bound, ``MPCConfig.for_vehicle``)."""
    model = linearize(params, v_ref_mps, ds_m=ds_m)
    return steady_cruise(params, model, fuel_hull(params, v_ref_mps, ds_m, n_tangents, torque_max_nm)).lambda0_kg_s
