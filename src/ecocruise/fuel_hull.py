"""The eco formulation's fuel model: the convex hull of the fuel map over torque, and steady-cruise optimality.

:mod:`ecocruise.eco` builds its QP on these: the fuel per 30-m segment as the maximum of a few lines in the
torque (:class:`FuelHull`: zero for ``T <= 0``, the secant through the origin up to the best-efficiency torque,
tangents above it), re-evaluated at each step's speed, and the price of time ``lambda0(Vref)`` at which steady
cruise at the set point is the QP's optimum (:func:`steady_cruise`, :func:`nominal_lambda_kg_s`). The lines,
their placement and the derivations are documented with each function.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .fuel_map import PolynomialFuelMap
from .units import S_PER_H
from .vehicle import (
    FORD_ESCAPE_2015,
    LinearModel,
    VehicleParams,
    equilibrium_torque_nm,
    fuel_map_speed,
    fuel_rate_kg_h,
    linearize,
)

__all__ = ["best_efficiency_torque_nm", "best_efficiency_torque_at_nm", "FuelHull", "fuel_hull", "SteadyCruise",
           "steady_cruise", "nominal_lambda_kg_s"]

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


def best_efficiency_torque_nm(v_mps: ArrayLike, params: VehicleParams = FORD_ESCAPE_2015,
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


def best_efficiency_torque_at_nm(v_mps: float, params: VehicleParams = FORD_ESCAPE_2015,
                                 torque_cap_nm: float | None = None) -> float:
    """:func:`best_efficiency_torque_nm` at one speed [m/s], in scalar arithmetic where the map allows (every step)."""
    fm = params.fuel_map
    if isinstance(fm, PolynomialFuelMap):
        return fm.best_efficiency_torque_at_nm(float(v_mps))
    return fm.best_efficiency_torque_at_nm(float(fuel_map_speed(float(v_mps), params)), torque_cap_nm)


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
    slopes_g_per_nm : (L,) ``beta_j`` [g per Nm per segment], increasing; line 0 is the secant through the
        origin, lines 1.. tangents of the map above the best-efficiency torque
    tangent_torques_nm : (L,) torque where line j touches the map at ``v_ref_mps`` [Nm] (line 0: T*)
    torque_max_nm : the largest torque the QP plans [Nm]; a measured map's lines support its hull up to there

    Notes
    -----
    Why these lines: the exact hull of the map with the cut-off is 0 for T <= 0, the secant ``s(V) T`` on
    ``[0, T*]`` and the map itself above T* (:func:`best_efficiency_torque_nm`). The zero line is the bound
    ``z >= 0`` of the QP; the secant is kept exactly (it prices the torque of pulse-and-glide: a low
    average torque is worth the secant's fuel when delivered as bursts at T* and coasts); above T* a few
    tangents bound the convex map from below with a gap of at most ``c (d/2)^2`` for touch points ``d``
    apart (:func:`fuel_hull`; 0.019 kg/h, 0.2 % of the fuel at those torques, for three tangents at
    30 m/s). When the flat-road equilibrium
    torque at ``v_ref_mps`` lies above T* one tangent touches there, so that the hull's slope at steady
    cruise (which fixes lambda0 and the terminal value, :func:`steady_cruise`) is the map's.

    The slopes are fixed at ``v_ref_mps`` so that the QP's row matrix never changes; at another speed the
    lines stay supporting lines of that speed's hull (a lower bound, zero for T <= 0), but the secant's
    slope is no longer that speed's. Against the exact hull, on torques >= 50 Nm, the model is at most
    0.35, 0.59 and 0.93 % lower at the set point at 30, 25 and 20 m/s (the tangents' gap), 0.45, 0.84 and
    1.5 % within 1 m/s of it, and 1.0, 1.8 and 4.2 % at the band's edges (3 m/s off), the most at low
    speed, where the secant's slope per metre changes fastest with speed.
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
        The supporting line of slope beta of the exact hull at speed V has the intercept
        ``min(0, min_{T>0} f_V(T) - beta T)`` with ``f_V = scale(V) mdot(V, T)``: for the paper's map
        (``mdot = a + b T + c T^2``) ``scale(V) * min(0, a - max(beta/scale(V) - b, 0)^2 / (4c))``, for a
        measured map the minimum over its grid up to the plan's torque bound
        (:meth:`~ecocruise.fuel_map.TabulatedFuelMap.conjugate_kg_h`). It is never positive, so every line is
        below zero for T <= 0 and the hull model vanishes there.
        """
        v = np.asarray(v_mps, dtype=float)[..., None]
        scale = self._scale(v)
        conj = self.params.fuel_map.conjugate_kg_h(fuel_map_speed(v, self.params), self.slopes_g_per_nm / scale,
                                                   self.torque_max_nm)
        return scale * np.minimum(conj, 0.0)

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
        np.minimum(excess, 0.0, out=excess)
        excess *= (_G_PER_KG * self.ds_m / S_PER_H) / v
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
        out = []
        for beta in self._slopes:
            excess = max(beta / scale - b, 0.0)
            out.append(scale * min(a - excess * excess / c4, 0.0))
        return np.array(out)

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
        """The segment fuel of the map with the cut-off [g]: ``1000 ds mdot(V, T) / (3600 V)`` (eq. 2)."""
        t = np.asarray(torque_nm, dtype=float)
        v = np.asarray(v_mps, dtype=float)
        p = _polynomial(self.params)
        if p is None:
            return self._scale(v) * fuel_rate_kg_h(v, t, self.params)
        a, b, c = p.in_torque(v)
        return np.where(t > 0.0, self._scale(v) * np.maximum(a + b * t + c * t * t, 0.0), 0.0)

    def exact_hull_g(self, torque_nm: ArrayLike, v_mps: ArrayLike) -> np.ndarray:
        """The exact convex hull of :meth:`map_fuel_g` over torque at speed V [g] (0, secant, map)."""
        t = np.asarray(torque_nm, dtype=float)
        v = np.asarray(v_mps, dtype=float)
        t_star = best_efficiency_torque_nm(v, self.params, self.torque_max_nm)
        secant = self.map_fuel_g(t_star, v) / t_star
        if _polynomial(self.params) is not None:
            above = self.map_fuel_g(t, v)
        else:  # a measured map: its lower convex envelope in torque (it may bend down at part load)
            above = self._scale(v) * self.params.fuel_map.convex_rate_kg_h(fuel_map_speed(v, self.params), t)
        return np.where(t <= 0.0, 0.0, np.where(t <= t_star, secant * t, above))

    def slope_at_g_per_nm(self, torque_nm: float) -> float:
        """Slope [g/Nm] of the hull model at speed ``v_ref_mps`` and torque ``torque_nm`` > 0 (the active line)."""
        c = self.intercepts_g(self.v_ref_mps)
        values = self.slopes_g_per_nm * float(torque_nm) + c
        return float(self.slopes_g_per_nm[int(np.argmax(values))])


def fuel_hull(params: VehicleParams, v_ref_mps: float, ds_m: float = 30.0, n_tangents: int = 3,
              torque_max_nm: float = 249.5) -> FuelHull:
    """The lines of the eco QP's fuel hull at ``v_ref_mps`` [m/s] (see :class:`FuelHull` for why these).

    Parameters
    ----------
    params : vehicle (eq. 2 coefficients)
    v_ref_mps : speed at which the slopes are chosen, the set point [m/s]
    ds_m : segment length [m]
    n_tangents : tangents above the best-efficiency torque T*, >= 1
    torque_max_nm : largest torque the QP may plan [Nm] (the last tangent touches there)

    Returns
    -------
    FuelHull
        Line 0 the secant through the origin (slope ``f(T*)/T*``, touching at T*), lines 1..n_tangents tangents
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
    t_star = float(best_efficiency_torque_nm(v, params, torque_max_nm))
    if not torque_max_nm > t_star:
        raise ValueError(f"torque_max_nm = {torque_max_nm} must exceed the best-efficiency torque {t_star:.1f} Nm")
    t_eq = float(equilibrium_torque_nm(v, 0.0, params))
    # Touch points a spacing d apart from the first one, the last d/2 below torque_max_nm: the gap is at most
    # c (d/2)^2 both between two tangents and beyond the last one, the least for that many lines.
    first, k = (t_eq, n_tangents - 1) if t_star < t_eq < torque_max_nm else (t_star, n_tangents)
    spacing = (torque_max_nm - first) / (k + 0.5)
    points = first + spacing * np.arange(1 if first == t_star else 0, k + 1)
    scale = _G_PER_KG * ds_m / (S_PER_H * v)
    torques = np.concatenate([[t_star], points])
    poly = _polynomial(params)
    if poly is not None:
        _, b, c = poly.in_torque(v)
        slopes = scale * (b + 2.0 * c * torques)  # the secant's slope equals the map's slope at T*
    else:
        # A measured map is piecewise linear between grid samples: the secant's slope is f(T*)/T* (a subgradient
        # at the sample T*), the tangents' the slope of the cell they touch.
        f_star = float(fuel_rate_kg_h(v, t_star, params))
        slopes = scale * np.concatenate([[f_star / t_star], np.asarray(
            params.fuel_map.torque_slope_kg_h_per_nm(fuel_map_speed(v, params), points), dtype=float)])
        slopes = np.maximum.accumulate(slopes)  # convex map: nondecreasing slopes (guards rounding at a kink)
    for arr in (slopes, torques):
        arr.setflags(write=False)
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
    on the QP's hull: 55.3 g/MJ at 30 m/s and 56.2 g/MJ at 25 m/s, the secant's slope, since T0 lies below
    T* there (120 < 121 Nm, 92 < 104 Nm; the map's own slope at T0 gives 55.2 and 53.8 g/MJ,
    :func:`ecocruise.vehicle.marginal_fuel_kg_per_j`), and the map's at 32 m/s (T0 = 133 > 129 Nm).
    lambda0 is 1.918e-3 kg/s at 30 m/s and 1.153e-3 kg/s at 25 m/s.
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


def nominal_lambda_kg_s(v_ref_mps: float, params: VehicleParams = FORD_ESCAPE_2015, ds_m: float = 30.0,
                        n_tangents: int = 3, torque_max_nm: float = 249.5) -> float:
    """lambda0(Vref) [kg/s] of :func:`steady_cruise` for the default model at ``v_ref_mps`` [m/s]."""
    model = linearize(params, v_ref_mps, ds_m=ds_m)
    return steady_cruise(params, model, fuel_hull(params, v_ref_mps, ds_m, n_tangents, torque_max_nm)).lambda0_kg_s
