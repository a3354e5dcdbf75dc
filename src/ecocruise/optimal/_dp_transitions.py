"""The DP's stage transitions: speed grid, banded stage costs and coasting moves (both methods).

:func:`_build_transitions` discretizes the problem once per road, bounds and grid: the speed nodes (extended
past the band when it is soft), the torque-feasible moves between nodes with their fuel (the least fuel over
the driveline modes at ``T <= 0``, the DP's gear model ``DPGrid.gear_model`` above), and the coasting moves
that end between nodes (in gear with the injection cut, and in neutral where the vehicle may). Both methods
(:mod:`ecocruise.optimal`, :mod:`ecocruise.optimal`) and every target of a frontier solve on the
same :class:`_Transitions`, so this is kept apart from either method. The discretization is described in
:mod:`ecocruise.optimal`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from ..model import (
    S_PER_H,
    DriveMode,
    Road,
    VehicleParams,
    cut_torque_6th_nm,
    engine_fuel_rate_in_gear_kg_h,
    equilibrium_torque_nm,
    fuel_rate_kg_h,
    gear_for_force,
    gear_request_limits_6th_nm,
    least_fuel_rate_kg_h,
    max_tractive_torque_6th_nm,
    neutral_available,
    neutral_fuel_rate_kg_h,
    reengage_fuel_kg,
    step_speed,
    torque_for_step_nm,
)
from ._dp_types import _BIG, _EPS_NM, DPBounds, DPGrid, DPInfeasibleError, _BandInfeasible

#: Lowest speed of a soft speed grid [m/s]: a road that pushes the speed at the torque bound below it cannot be
#: climbed (the space-domain model divides by V, and its explicit Euler step is meaningless near a stop).
_SOFT_FLOOR_MPS = 1.0


@dataclass(frozen=True, eq=False)
class _Transitions:
    """Speed grid, banded stage costs of grid-to-grid transitions and the coasting transitions.

    ``cost[k, i, b]`` is the fuel [kg] of going from node ``i`` to node ``i + d_lo[k] + b`` over stage ``k``
    (inf when the torque is out of bounds or the node is off the grid). Coast move ``m`` (driveline mode
    ``coast_modes[m]``: ``CUT`` at the cut point ``T6_cut(V)``, ``NEUTRAL`` at ``T6 = 0``) from node ``i``
    lands at ``coast_v[m, k, i]``, between nodes ``coast_j[m, k, i]`` and ``coast_j[m, k, i] + 1`` with weight
    ``coast_w[m, k, i]`` on the upper one (``coast_j = -1``: not available), and burns ``coast_fuel[m, i]``
    [kg] (``coast_free[m]``: zero everywhere). With a soft band, ``pen[i]``
    is the penalty [kg] of a point ``k = 1..P-1`` at node ``i`` and ``pen_final[i]`` that of the terminal point
    (both zero, and unused, with the hard band); nodes ``i_lo .. i_hi`` lie inside the speed band.

    Where the vehicle may coast in neutral (``has_open``) the DP's state carries the driveline: engaged (0) or
    open (1). ``grid_neutral[k, i, b]`` marks the grid moves billed in neutral with the brakes (they, and the
    neutral coast, leave the driveline open), and ``reengage_kg[i]`` is the re-engagement cost ``R(V)`` [kg]
    (:func:`~ecocruise.model.reengage_fuel_kg`) that an in-gear move from the open state pays at its start
    speed. Both None without neutral (one state, the driveline always engaged).
    """

    v: np.ndarray
    i0: int
    final_ok: np.ndarray
    ds_m: float
    dt_s: np.ndarray
    d_lo: np.ndarray
    cost: np.ndarray
    coast_j: np.ndarray
    coast_w: np.ndarray
    coast_v: np.ndarray
    coast_fuel: np.ndarray
    coast_modes: tuple[int, ...]
    coast_free: tuple[bool, ...]
    grade: np.ndarray
    params: VehicleParams
    torque_min_nm: float
    torque_cap_nm: float
    tmax_node: np.ndarray
    coast: bool
    gear_model: str
    soft: bool
    band_mps: tuple[float, float]
    final_range_mps: tuple[float, float]
    pen: np.ndarray
    pen_final: np.ndarray
    i_lo: int
    i_hi: int
    w_lin: float
    w_quad: float
    climb_maybe: np.ndarray
    grid_neutral: np.ndarray | None = None
    reengage_kg: np.ndarray | None = None

    @property
    def has_open(self) -> bool:
        """Whether the state carries the open driveline (the vehicle may coast in neutral)."""
        return self.reengage_kg is not None

    def coast_opens(self, m: int) -> bool:
        """Whether coast move ``m`` leaves the driveline open (the neutral coast)."""
        return self.coast_modes[m] == DriveMode.NEUTRAL

    def reengage_at(self, v_mps: np.ndarray) -> np.ndarray:
        """Re-engagement cost ``R`` [kg] at start speed(s) ``v_mps`` [m/s] (nodes or not)."""
        return reengage_fuel_kg(v_mps, self.params)

    @property
    def n_stages(self) -> int:
        return int(self.cost.shape[0])

    @property
    def n_v(self) -> int:
        return int(self.v.size)

    @property
    def n_band(self) -> int:
        return int(self.cost.shape[2])

    @property
    def v_step(self) -> float:
        return float(self.v[1] - self.v[0])

    @property
    def n_coast(self) -> int:
        """Coast moves offered (0 with ``DPGrid(coast=False)`` or torque bounds that exclude them)."""
        return len(self.coast_modes) if self.coast else 0

    def coast_torque(self, m: int, v_mps: np.ndarray) -> np.ndarray:
        """Torque [Nm] of coast move ``m`` from start speed(s) ``v_mps`` [m/s]: the cut point, or 0 in neutral."""
        return _coast_torque(self.coast_modes[m], v_mps, self.params)

    def coast_stage_fuel(self, m: int, v_mps: np.ndarray) -> np.ndarray:
        """Fuel [kg] of coast move ``m`` from start speed(s) ``v_mps`` [m/s]."""
        return _coast_fuel(self.coast_modes[m], v_mps, self.params, self.ds_m)

    def torque_max_at(self, v_mps: np.ndarray) -> np.ndarray:
        """Upper torque bound [Nm] of a stage that starts at speed(s) ``v_mps`` [m/s].

        Exact at the speed nodes; between two nodes (only a coast ends there) the smaller of their two
        values, which never exceeds ``T6_max`` (checked on 0.1 m/s grids over 9-39 m/s) and falls below it only
        in the one cell where a gear leaves the rev-limit band (``T6_max`` jumps down there). Evaluating
        ``T6_max`` at every state off the grid would cost more than the rest of the forward pass.
        """
        x = (np.asarray(v_mps, dtype=float) - self.v[0]) / self.v_step
        return self._torque_max_from(x, np.floor(x + 1e-9).astype(np.int64))

    def _torque_max_from(self, x: np.ndarray, base: np.ndarray) -> np.ndarray:
        """:meth:`torque_max_at` from the grid coordinate ``x`` of the speeds and its floor ``base``."""
        last = self.n_v - 1
        j = np.minimum(np.maximum(base, 0), last)
        t = self.tmax_node
        between = np.minimum(t[j], t[np.minimum(j + 1, last)])
        return np.where(np.abs(x - j) < 1e-9, t[j], between)

    def stage_fuel(self, v_mps: np.ndarray, torque_nm: np.ndarray, grade: np.ndarray,
                   k: int | None = None) -> np.ndarray:
        """Fuel [kg] of a stage on ``grade`` at start speed ``v_mps`` [m/s] and torque ``torque_nm`` [Nm]
        (``k``: the stage, whose precomputed flag may skip the gear evaluation)."""
        model = self.gear_model
        if model == "climb" and k is not None and not self.climb_maybe[k]:
            model = "sixth"  # no speed of the grid climbs here: top gear bills every request
        return _stage_fuel(v_mps, torque_nm, grade, self.params, self.ds_m, model)

    def gears(self, v_mps: np.ndarray, torque_nm: np.ndarray, grade: np.ndarray) -> np.ndarray:
        """Gear each stage's fuel is billed at (top gear everywhere with ``gear_model="sixth"``)."""
        v = np.asarray(v_mps, dtype=float)
        t = np.asarray(torque_nm, dtype=float)
        gear = _billed_gear(v, t, grade, self.params, self.gear_model)
        shape = np.broadcast_shapes(v.shape, t.shape, np.shape(grade))
        return np.full(shape, self.params.powertrain.n_gears) if gear is None else np.broadcast_to(gear, shape).copy()

    def violation_mps(self, v_mps: np.ndarray, final: bool = False) -> np.ndarray:
        """Distance [m/s] of speeds outside the speed band (``final``: the terminal speed range)."""
        lo, hi = self.final_range_mps if final else self.band_mps
        v = np.asarray(v_mps, dtype=float)
        return np.maximum(lo - v, 0.0) + np.maximum(v - hi, 0.0)

    def penalty_kg(self, s_mps: np.ndarray) -> np.ndarray:
        """Soft-band penalty [kg] of violations ``s_mps`` [m/s] at one point each."""
        return self.w_lin * s_mps + 0.5 * self.w_quad * s_mps * s_mps

    def arrival_penalty(self, v_mps: np.ndarray) -> np.ndarray:
        """Penalty [kg] of the point each stage arrives at, from speeds ``(..., P+1)``: ``(..., P)``."""
        s = self.violation_mps(v_mps[..., 1:])
        s[..., -1] = self.violation_mps(v_mps[..., -1], final=True)
        return self.penalty_kg(s)

    def candidates(self, k: int, v_mps: np.ndarray, with_neutral: bool = False):  # noqa: ANN201
        """Grid successors of (continuous) speeds ``v_mps`` ``(K,)`` over stage ``k``.

        Returns node indices ``(K, C)`` and stage fuel ``(K, C)`` [kg], inf where the torque is out of
        bounds or the node is off the grid; with ``with_neutral`` also whether each move is billed in
        neutral (it leaves the driveline open).
        """
        nv = self.n_v
        x = (v_mps - self.v[0]) / self.v_step
        base = np.floor(x + 1e-9).astype(np.int64)
        t_max = self._torque_max_from(x, base)[:, None]
        j = base[:, None] + (int(self.d_lo[k]) + np.arange(self.n_band + 1))[None, :]
        ok = (j >= 0) & (j < nv)
        j = np.minimum(np.maximum(j, 0), nv - 1)
        vk = v_mps[:, None]
        torque = torque_for_step_nm(vk, self.v[j], self.grade[k], self.params, self.ds_m)
        ok &= (torque >= self.torque_min_nm - _EPS_NM) & (torque <= t_max + _EPS_NM)
        fuel = np.where(ok, self.stage_fuel(vk, torque, self.grade[k], k), np.inf)
        if not with_neutral:
            return j, fuel
        return j, fuel, _grid_modes(vk, torque, self.params) == DriveMode.NEUTRAL

    def coast_landing(self, k: int, v_mps: np.ndarray, m: int = 0
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Coast move ``m`` over stage ``k`` from speeds ``v_mps``: next speed, lower node, weight, availability
        and the stage fuel [kg]."""
        t6 = self.coast_torque(m, v_mps)
        vc = step_speed(v_mps, t6, self.grade[k], self.params, self.ds_m)
        x = (vc - self.v[0]) / self.v_step
        ok = (x >= -1e-9) & (x <= self.n_v - 1 + 1e-9) & self.coast & (t6 >= self.torque_min_nm - _EPS_NM)
        x = np.minimum(np.maximum(x, 0.0), self.n_v - 1.0)
        jl = np.minimum(x.astype(np.int64), self.n_v - 2)
        return np.asarray(vc, dtype=float), jl, x - jl, ok, self.coast_stage_fuel(m, v_mps)


def _coast_modes(params: VehicleParams) -> tuple[int, ...]:
    """The coast moves a vehicle offers: in gear with the injection cut, and neutral where it may coast in it.

    With the ideal coast model the cut point is 0 Nm and there is no neutral: the one free coast at ``T = 0``.
    """
    return (int(DriveMode.CUT), int(DriveMode.NEUTRAL)) if neutral_available(params) else (int(DriveMode.CUT),)


def _coast_torque(mode: int, v_mps: np.ndarray, params: VehicleParams) -> np.ndarray:
    """Torque [Nm] of a coast in ``mode`` from start speed(s) ``v_mps``: the cut point ``T6_cut(V)`` (the
    engine motoring in gear, zero fuel) or 0 (neutral: the wheels see no engine torque)."""
    if mode == DriveMode.CUT:
        return cut_torque_6th_nm(v_mps, params)
    return np.zeros(np.shape(v_mps))


def _coast_fuel(mode: int, v_mps: np.ndarray, params: VehicleParams, ds_m: float) -> np.ndarray:
    """Fuel [kg] of a coast stage in ``mode`` from start speed(s) ``v_mps``: none with the injection cut, the
    idle rate over the stage's time in neutral (the DP's stage convention ``ds * rate / (3600 V)``)."""
    v = np.asarray(v_mps, dtype=float)
    if mode == DriveMode.CUT:
        return np.zeros(v.shape)
    return ds_m * neutral_fuel_rate_kg_h(params) / (S_PER_H * v)


def _least_rate(torque_nm: np.ndarray, rate_kg_h: np.ndarray, idle_kg_h: float) -> np.ndarray:
    """The least fuel rate [kg/h] over the driveline modes from the in-gear rate ``rate_kg_h`` of
    :func:`~ecocruise.model.fuel_rate_kg_h`: where ``T <= 0`` and the bridge burns more than the idle rate
    ``idle_kg_h`` (inf: no neutral), neutral with the brakes.

    The rate of :func:`~ecocruise.model.least_fuel_rate_kg_h`, bit for bit (at or below the cut point the
    in-gear rate is already zero), without evaluating the map twice: the stage costs of every transition
    pass through here.
    """
    if not math.isfinite(idle_kg_h):
        return rate_kg_h
    low = (torque_nm <= 0.0) & (rate_kg_h > idle_kg_h)
    return np.where(low, idle_kg_h, rate_kg_h) if low.any() else rate_kg_h


def _grid_modes(v_mps: np.ndarray, torque_nm: np.ndarray, params: VehicleParams) -> np.ndarray:
    """Driveline mode (int8 :class:`~ecocruise.model.DriveMode`) of grid stages: the mode
    :func:`~ecocruise.model.least_fuel_rate_kg_h` chooses for the torque (``DRIVE`` above 0)."""
    return np.asarray(least_fuel_rate_kg_h(v_mps, torque_nm, params)[1], dtype=np.int8)


def _billed_gear(v: np.ndarray, t: np.ndarray, grade: np.ndarray, params: VehicleParams, gear_model: str
                 ) -> np.ndarray | None:
    """Gear whose fuel a stage is billed at (start speed [m/s], torque [Nm], grade [-]); None: top gear
    everywhere. ``"schedule"``: :func:`~ecocruise.model.gear_for_force` of the request; ``"climb"``: where
    top gear cannot carry the request, the gear that holds the start speed on the stage's grade."""
    if gear_model == "sixth":
        return None
    top = params.powertrain.n_gears
    # Top gear first, from the speeds alone (a lane's speed is shared by all its candidate torques). A request
    # T <= 0 is billed at the least fuel over the driveline modes, which is written for top gear.
    lo, hi = gear_request_limits_6th_nm(v, params, params.powertrain.shift, gear=top)
    low = ~((t >= lo) & (t <= hi)) & (t > 0.0)
    if not low.any():
        return None
    if gear_model == "climb":
        return np.where(low, gear_for_force(v, equilibrium_torque_nm(v, grade, params), params,
                                            params.powertrain.shift), top)
    vb, tb, low = np.broadcast_arrays(v, t, low)
    gear = np.full(low.shape, top)
    gear[low] = gear_for_force(vb[low], tb[low], params, params.powertrain.shift)
    return gear


def _stage_fuel(v_mps: np.ndarray, torque_nm: np.ndarray, grade: np.ndarray, params: VehicleParams, ds_m: float,
                gear_model: str) -> np.ndarray:
    """Fuel [kg] of grid stages (start speed [m/s], torque [Nm], grade [-]) under ``gear_model``.

    ``T <= 0``: the least fuel over the driveline modes (:func:`~ecocruise.model.least_fuel_rate_kg_h`: the
    injection cut with the brakes, the bridge, or neutral with the brakes). ``T > 0``: eq. 2 in top gear (the
    bits of :func:`~ecocruise.model.stage_fuel_kg`), the engine map in the billed gear elsewhere. The same
    gears and bits as :func:`_build_transitions` with :func:`_scheduled_costs` (the same request limits,
    evaluated per entry).
    """
    v = np.asarray(v_mps, dtype=float)
    t = np.asarray(torque_nm, dtype=float)
    rate = _least_rate(t, fuel_rate_kg_h(v, t, params), neutral_fuel_rate_kg_h(params))
    gear = _billed_gear(v, t, grade, params, gear_model)
    if gear is not None:
        down = gear != params.powertrain.n_gears
        if down.any():
            vb, tb, down = np.broadcast_arrays(v, t, down)
            rate = np.array(np.broadcast_to(rate, down.shape))
            rate[down] = engine_fuel_rate_in_gear_kg_h(vb[down], tb[down], gear[down], params)
    # The expression of stage_fuel_kg, so that a stage in top gear costs the same bits.
    return ds_m * rate / (S_PER_H * v)


def _torque_cap(bounds: DPBounds, params: VehicleParams, gear_model: str) -> float:
    """The explicit torque cap [Nm]: ``torque_max_nm``, or none (schedule) / the engine's peak (sixth)."""
    if bounds.torque_max_nm is not None:
        return float(bounds.torque_max_nm)
    return float(params.powertrain.peak_torque_nm) if gear_model == "sixth" else math.inf


def _floor(bounds: DPBounds) -> float:
    """The speed below which the torque cap is lifted [m/s] (:attr:`DPBounds.cap_below_band`; -inf: never)."""
    return -math.inf if bounds.cap_below_band else float(bounds.v_min_mps)


def _torque_max(v_mps: np.ndarray, params: VehicleParams, gear_model: str, cap_nm: float,
                v_floor_mps: float = -math.inf) -> np.ndarray:
    """Upper torque bound [Nm] at start speed(s) ``v_mps``: ``min(cap, T6_max(V))`` (schedule) or ``cap``.

    Below ``v_floor_mps`` (the band's floor where :attr:`DPBounds.cap_below_band` is False) the cap is lifted to
    ``T6_max(V)`` itself.
    """
    v = np.asarray(v_mps, dtype=float)
    if gear_model == "sixth":
        return np.full(v.shape, cap_nm)
    t6 = max_tractive_torque_6th_nm(v, params, params.powertrain.shift.max_engine_speed_fraction)
    return np.where(v < v_floor_mps, t6, np.minimum(t6, cap_nm))


def _speed_grid(bounds: DPBounds, v_step_mps: float, lo_mps: float | None = None, hi_mps: float | None = None
                ) -> tuple[np.ndarray, int]:
    """Nodes ``Vi + n*v_step`` inside ``[lo, hi]`` (default: the speed bounds) and the index of ``Vi``."""
    vi = bounds.v_init_mps
    lo = bounds.v_min_mps if lo_mps is None else lo_mps
    hi = bounds.v_max_mps if hi_mps is None else hi_mps
    n_lo = math.ceil((lo - vi) / v_step_mps - 1e-9)
    n_hi = math.floor((hi - vi) / v_step_mps + 1e-9)
    if n_hi - n_lo < 1:
        raise ValueError(f"v_step_mps = {v_step_mps} leaves fewer than 2 speed nodes in "
                         f"[{bounds.v_min_mps}, {bounds.v_max_mps}]")
    n = np.arange(n_lo, n_hi + 1)
    return vi + v_step_mps * n, int(-n_lo)


def _soft_speed_range(road: Road, params: VehicleParams, bounds: DPBounds, grid: DPGrid, cap_nm: float
                      ) -> tuple[float, float]:
    """Speed range [m/s] of a soft speed grid: the band, widened to the speeds the torque bounds force.

    Notes
    -----
    Two forward passes on the speed nodes from ``Vi``: ``u`` moves to the highest node reachable at the upper
    torque bound but not above ``Vmax`` (when the lower bound allows that), ``l`` to the lowest node
    reachable at the lower bound but not below ``Vmin``. Each is a grid path, so the grid
    ``[min(Vmin, min u), max(Vmax, max l)]`` (plus ``soft_margin_mps``) holds a path from ``Vi`` to the end.
    """
    dv, vi, ds = grid.v_step_mps, bounds.v_init_mps, road.ds_m
    t_min = bounds.torque_min_nm
    tmax_cache: dict[int, float] = {}

    def t_max(n: int) -> float:
        if n not in tmax_cache:
            tmax_cache[n] = float(_torque_max(vi + dv * n, params, grid.gear_model, cap_nm, _floor(bounds)))
        return tmax_cache[n]

    def step(n: int, torque: float, grade: float) -> float:
        return float(step_speed(vi + dv * n, torque, grade, params, ds))

    def below(x: float) -> int:
        return math.floor((x - vi) / dv + 1e-9)

    def above(x: float) -> int:
        return math.ceil((x - vi) / dv - 1e-9)

    n_top, n_bottom, n_floor = below(bounds.v_max_mps), above(bounds.v_min_mps), above(_SOFT_FLOOR_MPS)
    u = lo_ = 0
    u_min = lo_max = 0
    for k, gk in enumerate(road.grade.tolist()):
        up = step(u, t_max(u), gk)
        if not up > _SOFT_FLOOR_MPS:
            raise DPInfeasibleError(
                f"no feasible speed profile: road {road.name!r} cannot be climbed with the torque bounds: at "
                f"the upper bound the speed falls below {_SOFT_FLOOR_MPS} m/s at stage {k} "
                f"(s = {k * ds:.0f} m, grade {gk:+.3f})")
        u = max(above(step(u, t_min, gk)), min(n_top, below(up)))
        u_min = min(u_min, u)
        # The lowest path only bounds the grid from above; below the floor it no longer matters.
        up = step(lo_, t_max(lo_), gk)
        lo_ = max(n_floor, min(below(up) if up > _SOFT_FLOOR_MPS else n_floor,
                               max(n_bottom, above(step(lo_, t_min, gk)))))
        lo_max = max(lo_max, lo_)
    lo = max(min(bounds.v_min_mps, vi + dv * u_min) - grid.soft_margin_mps, _SOFT_FLOOR_MPS)
    hi = max(bounds.v_max_mps, vi + dv * lo_max) + grid.soft_margin_mps
    return lo, hi


def _scheduled_costs(cost: np.ndarray, ok: np.ndarray, torque: np.ndarray, v: np.ndarray, lim_lo: np.ndarray,
                     lim_hi: np.ndarray, params: VehicleParams, ds_m: float, grade: np.ndarray | None) -> None:
    """Replace, in place, the eq. 2 fuel of ``cost`` ``(K, n_v, n_band)`` by the fuel in the scheduled gear
    wherever the schedule would not hold top gear.

    ``lim_lo``, ``lim_hi`` ``(n_gears, n_v)``: the request limits of every gear at the nodes
    (:func:`~ecocruise.model.gear_request_limits_6th_nm`). Same gear and the same bits as
    :meth:`_Transitions.stage_fuel` at every entry (same limits, same scan from the top gear down), at the
    price of node-wise limits instead of per-entry ones.
    """
    n = lim_lo.shape[0]
    held = (torque >= lim_lo[-1][None, :, None]) & (torque <= lim_hi[-1][None, :, None])
    use = ok & ~held & (torque > 0.0)  # T <= 0: the least fuel over the modes (see _billed_gear)
    nb = cost.shape[2]
    if grade is not None:
        # The gear that holds the start speed on the stage's grade (top gear off the climbs) bills every
        # request the top gear cannot carry.
        t_eq = equilibrium_torque_nm(v[None, :], grade[:, None], params)
        eq_top = (t_eq >= lim_lo[-1][None, :]) & (t_eq <= lim_hi[-1][None, :])
        use &= ~eq_top[:, :, None]
        idx = np.flatnonzero(use)
        if idx.size == 0:
            return
        node = (idx // nb) % v.size
        t = t_eq.reshape(-1)[idx // nb]
    else:
        idx = np.flatnonzero(use)
        if idx.size == 0:
            return
        node = (idx // nb) % v.size
        t = torque.reshape(-1)[idx]
    gear = np.zeros(idx.size, dtype=np.int64)
    todo = np.arange(idx.size)
    for g in range(n - 1, 0, -1):
        if todo.size == 0:
            break
        nd = node[todo]
        tt = t[todo]
        hit = (tt >= lim_lo[g - 1][nd]) & (tt <= lim_hi[g - 1][nd])
        gear[todo[hit]] = g
        todo = todo[~hit]
    if todo.size:
        # Its rule when none qualifies.
        gear[todo] = gear_for_force(v[node[todo]], t[todo], params, params.powertrain.shift)
    low = gear != n
    idx, node, gear = idx[low], node[low], gear[low]
    vv = v[node]
    t = torque.reshape(-1)[idx]
    np.put(cost, idx, ds_m * engine_fuel_rate_in_gear_kg_h(vv, t, gear, params) / (S_PER_H * vv))


def _build_transitions(road: Road, params: VehicleParams, bounds: DPBounds, grid: DPGrid, soft: bool = False
                       ) -> _Transitions:
    """Speed grid and stage costs; ``soft``: the grid and penalties of the soft speed band."""
    gear_model = grid.gear_model
    cap = _torque_cap(bounds, params, gear_model)
    lo_v = hi_v = None
    if soft:
        lo_v, hi_v = _soft_speed_range(road, params, bounds, grid, cap)
    v, i0 = _speed_grid(bounds, grid.v_step_mps, lo_v, hi_v)
    nv, ds, dv = v.size, road.ds_m, grid.v_step_mps
    g = road.grade
    tmax_node = _torque_max(v, params, gear_model, cap, _floor(bounds))
    if not np.all(bounds.torque_min_nm < tmax_node):
        raise ValueError(f"torque_min_nm = {bounds.torque_min_nm} Nm is not below the upper torque bound "
                         f"({tmax_node.min():.1f} Nm at {v[np.argmin(tmax_node)]:.2f} m/s)")
    # Band of reachable next-node offsets per stage, from the torque bounds (eq. 8a is monotone in T).
    vn_lo = step_speed(v[None, :], bounds.torque_min_nm, g[:, None], params, ds)
    vn_hi = step_speed(v[None, :], tmax_node[None, :], g[:, None], params, ds)
    d_lo = np.ceil((vn_lo - v[None, :]) / dv - 1e-9).min(axis=1)
    d_hi = np.floor((vn_hi - v[None, :]) / dv + 1e-9).max(axis=1)
    d_lo = np.clip(d_lo, -(nv - 1), nv - 1).astype(np.int64)
    d_hi = np.clip(d_hi, -(nv - 1), nv - 1).astype(np.int64)
    bad = np.flatnonzero(d_hi < d_lo)
    if bad.size:
        k = int(bad[0])
        raise (DPInfeasibleError if soft else _BandInfeasible)(
            f"no feasible speed profile: road {road.name!r}, stage {k} (s = {k * ds:.0f} m, grade {g[k]:+.3f}): "
            f"no speed node in [{v[0]:.2f}, {v[-1]:.2f}] m/s is reachable with torque in "
            f"[{bounds.torque_min_nm}, {tmax_node.max():.1f}] Nm")
    n_band = int((d_hi - d_lo).max()) + 1
    cost = np.empty((g.size, nv, n_band))
    has_open = neutral_available(params)
    grid_neutral = np.zeros((g.size, nv, n_band), dtype=bool) if has_open else None
    rows = np.arange(nv)
    cols = np.arange(n_band)
    v3 = v[None, :, None]
    t_hi = tmax_node[None, :, None] + _EPS_NM
    lims = gear_request_limits_6th_nm(v, params, params.powertrain.shift) if gear_model != "sixth" else None
    climb_maybe = np.ones(g.size, dtype=bool)
    if gear_model == "climb":
        # Stages where some speed of the grid range may need a gear below top to hold it (25 Nm of margin:
        # between two nodes the equilibrium torque and the top gear's limits move by a few Nm at most).
        t_eq = equilibrium_torque_nm(v[None, :], g[:, None], params)
        climb_maybe = np.any((t_eq > lims[1][-1][None, :] - 25.0) | (t_eq < lims[0][-1][None, :] + 25.0), axis=1)
    # Eq. 8a inverted, T = (dV V / ds + resist(V, phi)) / alpha0, in the operations of torque_for_step_nm (the
    # same bits): its speed-change term depends on the stage only through the band offset d_lo, of which a road
    # has a few dozen, so it is tabulated once per offset and gathered per chunk.
    offsets, d_index = np.unique(d_lo, return_inverse=True)
    j_tab = rows[None, :, None] + offsets[:, None, None] + cols[None, None, :]
    on_tab = (j_tab >= 0) & (j_tab < nv)
    dv_tab = v[np.clip(j_tab, 0, nv - 1)] - v3
    x_tab = dv_tab * v3 / ds
    del j_tab, dv_tab
    a1, a2, a3, a4, a0 = params.alpha1, params.alpha2, params.alpha3, params.alpha4, params.alpha0
    idle = neutral_fuel_rate_kg_h(params)
    for k0 in range(0, g.size, grid.chunk_stages):
        k1 = min(k0 + grid.chunk_stages, g.size)
        di = d_index[k0:k1]
        resist = a1 * g[k0:k1, None, None] + a2 + a3 * v3 + a4 * v3 * v3
        torque = (x_tab[di] + resist) / a0
        ok = on_tab[di] & (torque >= bounds.torque_min_nm - _EPS_NM) & (torque <= t_hi)
        # The expression of stage_fuel_kg (the same bits in top gear), with the least fuel over the modes at T <= 0.
        rate = fuel_rate_kg_h(v3, torque, params)
        chunk = np.where(ok, ds * _least_rate(torque, rate, idle) / (S_PER_H * v3), np.inf)
        if has_open:
            # The moves _least_rate bills in neutral with the brakes (least_fuel_rate_kg_h's NEUTRAL).
            grid_neutral[k0:k1] = ok & (torque <= 0.0) & (rate > idle)
        if lims is not None:
            if gear_model == "schedule":
                _scheduled_costs(chunk, ok, torque, v, lims[0], lims[1], params, ds, None)
            else:
                # Only the stages where some speed may climb (a few per cent of a rolling road).
                ks = np.flatnonzero(climb_maybe[k0:k1])
                if ks.size:
                    sub = chunk[ks]
                    _scheduled_costs(sub, ok[ks], torque[ks], v, lims[0], lims[1], params, ds, g[k0 + ks])
                    chunk[ks] = sub
        cost[k0:k1] = chunk
    vf_lo, vf_hi = bounds.final_speed_range_mps
    final_ok = (v >= vf_lo - 1e-9) & (v <= vf_hi + 1e-9)
    if not final_ok.any():
        raise DPInfeasibleError(f"no speed node (step {dv} m/s from Vi = {bounds.v_init_mps}) lies in the "
                                f"terminal speed range [{vf_lo}, {vf_hi}] m/s")
    coast = bool(grid.coast and bounds.torque_min_nm <= 0.0 <= float(tmax_node.min()))
    modes = _coast_modes(params)
    coast_j = np.empty((len(modes), g.size, nv), dtype=np.int64)
    coast_w = np.empty((len(modes), g.size, nv))
    coast_v = np.empty((len(modes), g.size, nv))
    coast_fuel = np.empty((len(modes), nv))
    for m, mode in enumerate(modes):
        t6 = _coast_torque(mode, v, params)
        vc = step_speed(v[None, :], t6[None, :], g[:, None], params, ds)
        x = (vc - v[0]) / dv
        # A cut point below the lower torque bound is no move (the bound is a brake limit, not a drag limit).
        c_ok = (x >= -1e-9) & (x <= nv - 1 + 1e-9) & coast & (t6 >= bounds.torque_min_nm - _EPS_NM)[None, :]
        x = np.clip(x, 0.0, nv - 1.0)
        jl = np.minimum(x.astype(np.int64), nv - 2)
        coast_j[m] = np.where(c_ok, jl, -1)
        coast_w[m] = x - jl
        coast_v[m] = vc
        coast_fuel[m] = _coast_fuel(mode, v, params, ds)
    coast_free = tuple(bool(not np.any(coast_fuel[m])) for m in range(len(modes)))
    band = (float(bounds.v_min_mps), float(bounds.v_max_mps))
    i_lo = int(np.argmax(v >= band[0] - 1e-9))
    i_hi = int(nv - 1 - np.argmax(v[::-1] <= band[1] + 1e-9))
    tr = _Transitions(v=v, i0=i0, final_ok=final_ok, ds_m=ds, dt_s=ds / v, d_lo=d_lo, cost=cost,
                      coast_j=coast_j, coast_w=coast_w, coast_v=coast_v, coast_fuel=coast_fuel,
                      coast_modes=modes, coast_free=coast_free, grade=g, params=params,
                      torque_min_nm=float(bounds.torque_min_nm), torque_cap_nm=cap, tmax_node=tmax_node,
                      coast=coast, gear_model=gear_model, soft=soft, band_mps=band,
                      final_range_mps=(float(vf_lo), float(vf_hi)), pen=np.zeros(nv), pen_final=np.zeros(nv),
                      i_lo=i_lo, i_hi=i_hi, w_lin=float(grid.soft_linear_kg_per_mps),
                      w_quad=float(grid.soft_quadratic_kg_per_mps2), climb_maybe=climb_maybe,
                      grid_neutral=grid_neutral, reengage_kg=reengage_fuel_kg(v, params) if has_open else None)
    if soft:
        # Every terminal node is allowed, at the penalty of its distance to the terminal speed range.
        tr = replace(tr, final_ok=np.ones(nv, dtype=bool), pen=tr.penalty_kg(tr.violation_mps(v)),
                     pen_final=tr.penalty_kg(tr.violation_mps(v, final=True)))
        worst = float(tr.pen.max()) * g.size + float(tr.pen_final.max())
        if worst >= _BIG / 10:
            # Values at or above _BIG / 2 mark infeasible states: a penalty sum near it would be read as one.
            raise ValueError(f"soft speed band: the penalties could add up to {worst:.3g} kg on road {road.name!r}, "
                             f"too close to the DP's infeasibility marker ({_BIG:g}); lower "
                             f"soft_linear_kg_per_mps / soft_quadratic_kg_per_mps2")
    return tr


def _initial_transitions(road: Road, params: VehicleParams, bounds: DPBounds, grid: DPGrid) -> _Transitions:
    """Transitions of the hard band (soft with ``soft_speed_band="always"``, or when the hard band has no
    reachable node at some stage and the mode is ``"auto"``)."""
    try:
        return _build_transitions(road, params, bounds, grid, soft=grid.soft_speed_band == "always")
    except _BandInfeasible:
        if grid.soft_speed_band != "auto":
            raise
        return _build_transitions(road, params, bounds, grid, soft=True)


def _band_view(x: np.ndarray, n_band: int, fill: float) -> tuple[np.ndarray, int]:
    """Sliding windows over ``x`` (last axis) padded with ``fill``: ``win[..., pad + i + d, b] = x[..., i+d+b]``."""
    n = x.shape[-1]
    pad = n + n_band
    xp = np.full(x.shape[:-1] + (n + 2 * pad,), fill)
    xp[..., pad:pad + n] = x
    return sliding_window_view(xp, n_band, axis=-1), pad
