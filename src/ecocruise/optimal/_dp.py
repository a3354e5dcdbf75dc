"""Global fuel optimum over a whole road by dynamic programming (paper section 4, eqs. 7-8).

The problem (eq. 7-8) minimizes the total fuel ``sum_k ds * mdot(V(k), T(k)) / V(k)`` over the road,
subject to the explicit-Euler space-domain dynamics (eq. 8a), the time and average-speed dynamics (eq. 8b,
``t(k+1) = t(k) + ds/V(k)``, ``Vavg(k) = S(k)/t(k)``), bounds on speed, average speed and torque (8c-e),
terminal bounds (8f-g) and the initial condition ``V(1) = Vavg(1) = Vi`` (8h-i). Points are indexed
``k = 0..P`` here (``S(k) = k*ds``, ``t(0) = 0``, ``Vavg(0) = Vi`` by convention), stages ``k = 0..P-1``.

Two methods return the same :class:`DPSolution`:

``method="lagrange"``
    A 1-D DP over the speed with stage cost ``fuel + lambda * ds/V`` and a batched bracketing search on
    the multiplier ``lambda`` [kg/s] (the marginal fuel of one second saved) so that the terminal average
    speed reaches its target (``lambda = 0`` when the fuel optimum already does; ``lambda < 0`` when the
    fuel optimum is faster than ``Vavg_max``). ``T(lambda)`` is a non-increasing step function; the jump
    left at the root (a whole flat stretch switching speed node at once) is filled by splicing the paths
    of neighbouring multipliers (one switch, scored for every pair and every stage). Exact up to that
    remaining duality gap (reported as :attr:`DPSolution.dual_gap_pct`) whenever the per-step
    average-speed bounds (8d) are inactive: they are not enforced, but checked on the result, counted in
    ``n_v_avg_violations`` and warned about (:class:`DPBoundsViolationWarning`). If no path lands in the
    terminal band (degenerate problems), the solve is handed to the exact method (``fallback``).
``method="exact"``
    A 2-D DP over speed and the schedule lag ``tau = t - S/Vs`` (``Vs`` the terminal average-speed target,
    ``Vref`` by default). ``tau`` replaces ``Vavg`` exactly (``Vavg = S/(S/Vs + tau)``) and moves by
    ``ds/V - ds/Vs`` per stage, so the per-step bounds (8d) become the lag bounds
    ``S(1/Vavg_max - 1/Vs) <= tau <= S(1/Vavg_min - 1/Vs)`` and the terminal bound (8g) becomes
    ``S_P(1/Vavg_max - 1/Vs) <= tau_P <= 0``.

Discretization
--------------
* Speed: nodes ``Vi + n*v_step`` inside ``[Vmin, Vmax]``. From a node the moves are the next speed nodes
  (torque from :func:`~ecocruise.model.torque_for_step_nm`, exact for the discrete dynamics; a torque
  outside ``[Tmin, Tmax]`` is infeasible; only the band of reachable next nodes is stored, per stage) and
  the coast moves, which end between nodes; their successor value is interpolated linearly in speed.
  The forward passes re-optimize at the actual, continuous speed over the stored value functions.
* Driveline modes (:mod:`ecocruise.model`, the vehicle's ``coast_model``): a grid move with ``T > 0``
  drives, billed as below; one with ``T <= 0`` is billed the least fuel over the modes that deliver its
  torque (:func:`~ecocruise.model.least_fuel_rate_kg_h`: in gear with the injection cut and the brakes at
  or below the cut point ``T6_cut(V)``, the fuelled bridge or neutral with the brakes between it and 0). The
  coast moves are the two ways to lift off without braking: **in gear, cut** (``T = T6_cut(V)`` at the
  stage's start speed, the engine's drag, zero fuel) and, where the vehicle may
  (:func:`~ecocruise.model.neutral_available`), **neutral** (``T = 0``, the idle fuel
  ``Powertrain.idle_fuel_kg_h`` over the stage time, ``ds * rate / (3600 V)`` as every stage). With the ideal
  coast model (the paper's convention) the cut point is 0 Nm, every ``T <= 0`` is free and there is no
  neutral: one free coast at ``T = 0``. The Lagrange method's price of time applies to a coast as to any stage
  (it depends on the start speed only). Without the coast moves a coast must round to a node every stage, by
  braking or by a little torque that pays the bridge or the idle, a first-order error in ``v_step``
  (``DPGrid(coast=False)`` gives the pure grid problem). :attr:`DPSolution.modes` reports the mode of every
  stage.
* Driveline state (where :func:`~ecocruise.model.neutral_available`): the state carries whether the
  driveline is engaged or open, in both methods (the Lagrange values are ``(P+1, 2L, n_v)``, the exact ones
  stacked over the two states). A neutral coast, and a grid move billed in neutral with the brakes, leave it
  open; any in-gear move (drive, the bridge, the cut coast or a cut with the brakes) from the open state pays
  the re-engagement cost ``R(V)`` at the stage's start speed (:func:`~ecocruise.model.reengage_fuel_kg`:
  the plant's 0.5 s of raising the engine, fuelled, from idle to the synchronous speed, less the idle fuel the
  neutral stage was already billed for that time). The road starts engaged; ending open costs nothing. The
  reported ``fuel_kg`` and ``stage_fuel_kg`` include ``R`` on the stage that re-engages. Without it the DP
  glided for single stages between pulses, each re-engagement unpriced (about 0.13-0.2 g on the 1.9 L SUV at
  22-27 m/s, as much as 1-2 s of idle). Without neutral (the ideal coast model, or a driveline that may not
  coast in it) there is one state and the results are those of the one-state DP, bit for bit.
* Lag (exact method): for every stage ``k`` and speed node ``i`` the feasible lags form an interval
  ``[lo_k(i), hi_k(i)]``, computed exactly in continuous ``tau`` by a backward recursion of the
  reachable-set bounds, ``hi_k(i) = min(G_hi(k), max_j hi_{k+1}(j) - delta_i)`` over torque-feasible next
  nodes ``j`` (likewise ``lo``), where ``G`` intersects the per-step average-speed bounds, the
  forward-reachable lags from ``tau_0 = 0`` and the lag window ``[-lag_window_s, lag_window_s]``. The
  value of a row is stored on one global lag grid ``m * tau_step`` (the same nodes for every speed, so
  interpolation weights never differ between the successors compared) restricted to its interval, plus
  two ghost nodes that make the linear interpolant exact at the interval ends. A lag outside a row's
  interval is infeasible, so no penalty leaks through interpolation into feasible states. The interval
  recursion is a hull (a lag inside it could need two different successors for its two limits); such a
  state keeps an infeasible value and a forward pass that reaches one falls back to a feasible successor
  (``n_fallback_steps``).
* Memory (exact): all value functions are kept when they fit ``memory_budget_mb``; otherwise every
  ``M``-th stage is kept (``M ~ sqrt(P)``) and each segment is recomputed once during the forward pass
  (about twice the backward work, ``O(sqrt(P))`` stages in memory).

Powertrain: torque bound and fuel (``DPGrid.gear_model``)
---------------------------------------------------------
The torque ``T`` of eq. 8 is the 6th-gear-equivalent request of every controller, the wheel force
``T i6 i_fd eta / r``; the plant delivers it in the gear its shift schedule engages. The DP plans with that
powertrain, not with 6th gear alone:

* Upper torque bound (8e): ``T <= T6_max(V)``, the most force any gear delivers at the stage's start speed
  (:func:`~ecocruise.model.max_tractive_torque_6th_nm`: full load times ``i_g / i6``, over the gears
  within idle and 95 % of the rev limit; 602 Nm at 30 m/s in 3rd gear), instead of the engine's 249.5 Nm
  peak in 6th gear (about 1.57 kN at the wheel). An explicit ``DPBounds.torque_max_nm`` caps it:
  ``T <= min(torque_max_nm, T6_max(V))``.
* Fuel: where the schedule holds 6th gear for the stage's torque at its start speed
  (:func:`~ecocruise.model.gear_for_force`, the rule of ``Plant._initial_gear``), eq. 2 itself, bit for
  bit. Elsewhere the engine map (:func:`~ecocruise.model.engine_fuel_rate_in_gear_kg_h`: engine torque
  ``T i6 / i_g`` at the engine speed of the gear) in the gear given by ``gear_model``:

  ``"climb"`` (default)
      the gear that holds the start speed on the stage's grade, ``gear_for_force(V, T_eq(V, phi))``: on a
      climb steeper than 6th gear can hold (+4 % at 30 m/s needs 245 Nm, 6th gives 235 Nm) the plant's
      kickdown gear, which burns 8-12 % less than eq. 2 extrapolated in 6th; off such climbs 6th gear,
      whatever the torque (eq. 2 extrapolated, as in the paper's model).
  ``"schedule"``
      the request's own gear, ``gear_for_force(V, T)``. With the ideal (free) coast the optimum then
      pulses: one-stage requests near full load in 4th gear (about 470 Nm at 29 m/s, a stage of about 1 s)
      between coasts beat steady cruise, as full load in a low gear burns as little per unit of work as the
      best cruise point in 6th, and the coast burns nothing; on rp1 it burns 2.6 % less than the 6th-gear
      model (96 one-stage pulses in the first 12 km). The honest coast (drag or idle fuel) leaves far fewer
      pulses, but the plant cannot follow such pulses at all (2 s minimum time in gear, 0.4 s per shift), so
      this model is not the default. A request ``T <= 0`` is billed in top gear in every model (the least
      fuel over the modes is written for it).
  ``"sixth"``
      the paper's model: eq. 2 everywhere, and ``T <= 249.5`` Nm (the engine's peak) unless
      ``torque_max_nm`` says otherwise.

  With ``"climb"`` the built-in roads change only on their steepest climbs: the DP fuel falls by 0.70 %
  (rp1, 30 m/s), 0.14 % (rp2) and 0.18 % (arp, 25 m/s); the first 12 km of rp1 have no such climb and give
  the same bits as the 6th-gear model.

Soft speed band (``DPGrid.soft_speed_band``)
--------------------------------------------
A climb steeper than the torque bound can hold pushes every speed profile below ``Vmin``; a hard band
(8c, 8f) then has no path. As in the MPC (:mod:`ecocruise.control`), the band is soft: a speed ``V(k)``,
``k = 1..P``, outside ``[Vmin, Vmax]`` by ``s`` [m/s] costs ``w1 s + w2 s^2 / 2`` [kg] per stage
(``soft_linear_kg_per_mps``, ``soft_quadratic_kg_per_mps2``; the terminal speed against its own range
``[v_final_min, v_final_max]``). The speed grid is extended below ``Vmin`` (above ``Vmax``) as far as the
torque bounds force the speed (a forward pass at the torque bound on the grid) plus ``soft_margin_mps``,
and with the band soft the Lagrange multiplier search stops at ``soft_lambda_max_kg_per_s``: a terminal
average-speed target that the forced climbs make unreachable is then missed by as little as that price
of time allows (an exact penalty ``lambda_max * max(0, t_P - S_P/Vs)`` on the trip time), instead of
failing. The weights are exact penalties on the built-in roads: the linear weight (50 g per m/s per stage)
is 15 times the largest speed-bound multiplier there (the terminal bound, where ending 1 m/s slower frees
the kinetic energy ``m V`` worth about 3.3 g of fuel at 30 m/s; inside the roads the multipliers stay below
0.6 g per m/s), and the multiplier cap (0.05 kg/s) is 26 times the largest time multiplier (0.0019 kg/s,
rp1 at 30 m/s) and above the search's whole starting ladder up to 40 m/s. So wherever the hard band is
feasible on those roads the soft optimum is the hard one (``"always"`` gives the same speeds on rp1).
``"auto"`` (default) solves the hard problem and softens the band only when it has no path, so a feasible
problem is solved exactly as with the hard band;
``"always"`` solves the soft problem from the start; ``"off"`` raises :class:`DPInfeasibleError`. The
solution reports the violation (:attr:`DPSolution.speed_violation_max_mps`, its position and time
integral, and the penalty) and a :class:`DPSpeedBandWarning`. Infeasible then means bounds that
contradict themselves, or a road the vehicle cannot climb at all (the speed at the torque bound falls to
1 m/s). The exact method softens the speed band the same way; its per-step and terminal average-speed
bounds (the lag bounds) stay hard and raise :class:`DPInfeasibleError` when they cannot be met.

Grid defaults (:class:`DPGrid`), from a convergence study on rp1 at 30 m/s (see ``benchmarks/bench_dp.py``):
``v_step_mps = 0.1`` (fuel within about 0.1 % of the grid-converged value, 0.8 s for lagrange on rp1),
``tau_step_s = 0.05`` (exact within about 0.05 % of lagrange, 10 s on rp1; 0.1 s halves the time and
doubles that gap), ``lag_window_s = 30`` (the optimal lag on the built-in roads stays within +-6 s; the
window is reported in :attr:`DPSolution.active` when it binds).

The code is split by that structure: :mod:`ecocruise.optimal` holds the options, results and errors,
:mod:`ecocruise.optimal` the discretization both methods share, :mod:`ecocruise.optimal` and
:mod:`ecocruise.optimal` the two methods; this module holds the public entry points (:func:`solve_dp`,
:func:`dp_frontier`) and the result assembly, and re-exports every public name of the others (and the
private helpers that the tests call).
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from ..model import DriveMode, Road, VehicleParams, torque_for_step_nm
from ..model._vehicle import braking_torque_bound_nm
from ._dp_exact import _solve_exact
from ._dp_lagrange import _lagrange_values as _lagrange_values
from ._dp_lagrange import _solve_lagrange
from ._dp_transitions import _build_transitions, _grid_modes, _initial_transitions, _Transitions
from ._dp_transitions import _speed_grid as _speed_grid
from ._dp_transitions import _stage_fuel as _stage_fuel
from ._dp_types import (
    _EPS_NM,
    _EPS_S,
    GEAR_MODELS,
    SOFT_BAND_MODES,
    DPActiveBounds,
    DPBounds,
    DPBoundsViolationWarning,
    DPFallbackWarning,
    DPFrontier,
    DPGrid,
    DPInfeasibleError,
    DPSolution,
    DPSpeedBandWarning,
    _BandInfeasible,
    _BandMissed,
)

__all__ = [
    "DPBounds",
    "DPGrid",
    "DPActiveBounds",
    "DPSolution",
    "DPFrontier",
    "DPInfeasibleError",
    "DPBoundsViolationWarning",
    "DPFallbackWarning",
    "DPSpeedBandWarning",
    "GEAR_MODELS",
    "SOFT_BAND_MODES",
    "solve_dp",
    "dp_frontier",
]

#: Methods accepted by :func:`solve_dp`.
METHODS = ("lagrange", "exact")


def _active_bounds(tr: _Transitions, bounds: DPBounds, grid: DPGrid, v: np.ndarray, t: np.ndarray,
                   method: str, lam: float) -> tuple[DPActiveBounds, int]:
    """Bound activity along a trajectory with cumulative times ``t`` [s]; also counts (8d) violations."""
    s = np.arange(v.size) * tr.ds_m
    tk = t[1:]
    # Within the lag resolution, and never looser than 0.1 % of the elapsed time (early points).
    tol = np.minimum(grid.tau_step_s, 1e-3 * tk)
    t_lo = s[1:] / bounds.v_avg_max_mps
    t_hi = s[1:] / bounds.v_avg_min_mps
    dv = tr.v_step
    g, par, ds = tr.grade, tr.params, tr.ds_m
    vn = v[1:]
    at_top = vn >= tr.v[tr.i_hi] - 1e-9
    at_bottom = vn <= tr.v[tr.i_lo] + 1e-9
    up_bad = torque_for_step_nm(v[:-1], vn + dv, g, par, ds) > tr.torque_max_at(v[:-1]) + _EPS_NM
    dn_bad = torque_for_step_nm(v[:-1], vn - dv, g, par, ds) < bounds.torque_min_nm - _EPS_NM
    lag = tk - s[1:] / bounds.v_avg_target_mps
    violations = int(np.sum((tk > t_hi + _EPS_S) | (tk < t_lo - _EPS_S)))
    t_p, s_p, tol_p = float(t[-1]), float(s[-1]), float(tol[-1])
    active = DPActiveBounds(
        v_min=int(np.sum(at_bottom)), v_max=int(np.sum(at_top)),
        torque_min=int(np.sum(dn_bad & ~at_bottom)), torque_max=int(np.sum(up_bad & ~at_top)),
        v_avg_min=int(np.sum(tk >= t_hi - tol)), v_avg_max=int(np.sum(tk <= t_lo + tol)),
        terminal_target=bool(t_p >= s_p / bounds.v_avg_target_mps - tol_p or (method == "lagrange" and lam > 0)),
        terminal_v_avg_max=bool(t_p <= s_p / bounds.v_avg_max_mps + tol_p),
        lag_window=int(np.sum(np.abs(lag) >= grid.lag_window_s - tol)) if method == "exact" else 0)
    return active, violations


def _violations(tr: _Transitions, v: np.ndarray) -> tuple[float, float, float, float, float]:
    """Speed-band violation of a trajectory: max [m/s], its position [m], time integral [m], terminal-range
    violation [m/s] and the soft penalty [kg] (0 with the hard band)."""
    s = tr.violation_mps(v[1:])
    s_max = float(s.max())
    k = int(np.argmax(s))
    pos = (k + 1) * tr.ds_m if s_max > 0.0 else float("nan")
    integral = float(np.sum(s * tr.ds_m / v[:-1]))
    final = float(tr.violation_mps(v[-1], final=True))
    penalty = float(tr.arrival_penalty(v).sum()) if tr.soft else 0.0
    return s_max, pos, integral, final, penalty


def _solve_on(road: Road, v_ref_mps: float, bounds: DPBounds, method: str, grid: DPGrid, tr: _Transitions,
              t0: float) -> DPSolution:
    """Solve on the given transitions (hard or soft band)."""
    params = tr.params
    p = tr.n_stages
    fallback = ""
    if method == "lagrange":
        try:
            v, move, lam, passes, dual = _solve_lagrange(tr, bounds, grid, road.length_m)
            info = {"n_tau_nodes_max": 0, "passes": passes, "fallbacks": 0, "storage": "values"}
        except _BandMissed as exc:
            # Degenerate problems (e.g. fuel-free descents, where T(lambda) jumps across the whole band)
            # can leave the band between two multipliers: solve the constraint directly instead.
            fallback = f"exact ({exc})"
            method = "exact"
            warnings.warn(f"lagrange DP on {road.name!r}: {exc}; fell back to method='exact'",
                          DPFallbackWarning, stacklevel=4)
    if method == "exact":
        v, move, lam, info = _solve_exact(tr, bounds, grid)
        dual = float("nan")
    # A coast stage has its move's torque exactly (the cut point, or 0 in neutral); recomputing it from the
    # speeds could land a rounding error above the cut point and bill the bridge, or on T = 0+ and bill the fuel
    # map's step there (eq. 2 jumps from 0 to about lambda0 + lambda1 V + lambda5 V^2 at T = 0+).
    torque = torque_for_step_nm(v[:-1], v[1:], road.grade, params, tr.ds_m)
    modes = np.full(p, DriveMode.DRIVE, dtype=np.int8)
    coasts = [np.flatnonzero(move == c) for c in range(tr.n_coast)]
    for c, at in enumerate(coasts):
        torque[at] = tr.coast_torque(c, v[:-1][at])
    fuel = tr.stage_fuel(v[:-1], torque, road.grade)
    grid_at = move < 0
    modes[grid_at] = _grid_modes(v[:-1][grid_at], torque[grid_at], params)
    for c, at in enumerate(coasts):
        # The move's own fuel: a neutral coast burns the idle rate even where the bridge at T = 0 burns less.
        fuel[at] = tr.coast_stage_fuel(c, v[:-1][at])
        modes[at] = tr.coast_modes[c]
    if tr.has_open:
        # The re-engagement: a stage in gear after a neutral one pays R(V) at its start speed (the road starts
        # engaged), the cost the DP's driveline state priced.
        reeng = np.zeros(p, dtype=bool)
        reeng[1:] = (modes[:-1] == DriveMode.NEUTRAL) & (modes[1:] != DriveMode.NEUTRAL)
        fuel[reeng] += tr.reengage_at(v[:-1][reeng])
    t = np.concatenate([[0.0], np.cumsum(tr.ds_m / v[:-1])])
    pos = np.arange(p + 1) * tr.ds_m
    v_avg = np.concatenate([[bounds.v_init_mps], pos[1:] / t[1:]])
    vf_lo, vf_hi = bounds.final_speed_range_mps
    speeds_ok = (v.min() >= tr.v[0] - 1e-9 and v.max() <= tr.v[-1] + 1e-9) if tr.soft else (
        v.min() >= bounds.v_min_mps - 1e-9 and v.max() <= bounds.v_max_mps + 1e-9
        and vf_lo - 1e-9 <= v[-1] <= vf_hi + 1e-9)
    if not (np.all(torque >= bounds.torque_min_nm - 1e-6) and np.all(torque <= tr.torque_max_at(v[:-1]) + 1e-6)
            and speeds_ok):
        raise RuntimeError(f"internal error: the {method} DP returned a trajectory outside its bounds")
    active, violations = _active_bounds(tr, bounds, grid, v, t, method, lam)
    if method == "lagrange" and violations:
        warnings.warn(f"lagrange DP on {road.name!r}: {violations} of {p} points violate the per-step "
                      f"average-speed bounds [{bounds.v_avg_min_mps}, {bounds.v_avg_max_mps}] m/s "
                      f"(min {v_avg[1:].min():.3f}, max {v_avg[1:].max():.3f}), which the Lagrange method "
                      f"does not enforce; use method='exact' (solve_dp, dp_frontier) to enforce them",
                      DPBoundsViolationWarning, stacklevel=4)
    s_max, s_pos, s_int, s_final, penalty = _violations(tr, v)
    avg = float(pos[-1] / t[-1])
    shortfall = max(bounds.v_avg_target_mps - avg, avg - bounds.v_avg_max_mps, 0.0)
    shortfall = shortfall if shortfall > 1e-9 else 0.0
    if tr.soft and (s_max > 0.0 or s_final > 0.0 or shortfall > 0.0):
        warnings.warn(f"{method} DP on {road.name!r}: the torque bounds cannot hold the speed band "
                      f"[{bounds.v_min_mps}, {bounds.v_max_mps}] m/s; the least-violating optimum leaves it by up "
                      f"to {s_max:.2f} m/s (at s = {s_pos:.0f} m; {s_int:.1f} m in time integral), ends "
                      f"{s_final:.2f} m/s outside the terminal range and {shortfall:.3f} m/s outside the terminal "
                      f"average-speed bounds", DPSpeedBandWarning, stacklevel=4)
    gear = tr.gears(v[:-1], torque, road.grade)
    for arr in (pos, v, v_avg, t, torque, fuel, gear, modes):
        arr.setflags(write=False)
    return DPSolution(
        road_name=road.name, method=method, v_ref_mps=float(v_ref_mps), bounds=bounds, grid=grid,
        position_m=pos, v_mps=v, v_avg_mps=v_avg, time_s=t, torque_nm=torque, stage_fuel_kg=fuel,
        fuel_kg=float(fuel.sum()), dual_bound_kg=float(dual), lambda_=float(lam), n_v_nodes=tr.n_v,
        n_tau_nodes_max=int(info["n_tau_nodes_max"]), n_stages=p, active=active,
        n_v_avg_violations=violations, n_dp_passes=int(info["passes"]),
        n_fallback_steps=int(info["fallbacks"]), storage=str(info["storage"]), fallback=fallback,
        runtime_s=time.perf_counter() - t0, gear=gear, soft_band=tr.soft, speed_violation_max_mps=s_max,
        speed_violation_position_m=s_pos, speed_violation_integral_m=s_int, final_speed_violation_mps=s_final,
        speed_penalty_kg=penalty, avg_speed_shortfall_mps=shortfall, modes=modes)


def _solve(road: Road, v_ref_mps: float, params: VehicleParams, bounds: DPBounds, method: str, grid: DPGrid,
           tr: _Transitions | None = None) -> tuple[DPSolution, _Transitions]:
    """Solve on ``tr`` (built if None); in ``"auto"`` mode a hard band without a path is solved again soft.
    Returns the solution and the transitions it used."""
    t0 = time.perf_counter()
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    bounds.check_reference(v_ref_mps)
    if bounds.arrival_min_s is not None and method != "exact":
        raise ValueError("arrival_min_s (a known lead) is a constraint on arrival times that only "
                         "method='exact' enforces")
    if tr is None:
        tr = _initial_transitions(road, params, bounds, grid)
    try:
        return _solve_on(road, v_ref_mps, bounds, method, grid, tr, t0), tr
    except _BandInfeasible:
        if grid.soft_speed_band != "auto" or tr.soft:
            raise
    tr = _build_transitions(road, params, bounds, grid, soft=True)
    return _solve_on(road, v_ref_mps, bounds, method, grid, tr, t0), tr


def solve_dp(road: Road, v_ref_mps: float, params: VehicleParams,
             bounds: DPBounds | None = None, method: str = "lagrange", grid: DPGrid | None = None) -> DPSolution:
    """Minimum-fuel speed profile over a whole road (paper section 4).

    Parameters
    ----------
    road : the road (its ``ds_m`` is the DP's position step)
    v_ref_mps : cruise set point Vref [m/s]
    params : vehicle model
    bounds : problem bounds; default :meth:`DPBounds.around` ``(v_ref_mps)``
    method : ``"lagrange"`` (1-D DP and a multiplier search) or ``"exact"`` (2-D DP over speed and lag)
    grid : discretization and solver options; default :class:`DPGrid` ``()``

    Returns
    -------
    DPSolution

    Raises
    ------
    ValueError
        For inconsistent bounds or an unknown method.
    DPInfeasibleError
        When no speed profile meets the bounds (a subclass of ``ValueError``): bounds that contradict each
        other, a road the vehicle cannot climb with the torque bounds, or (exact method; lagrange with the
        hard band) average-speed bounds that cannot be met. With the default ``DPGrid(soft_speed_band="auto")``
        a climb that only pushes the speed out of the band gives the least-violating optimum instead (see
        :attr:`DPSolution.speed_violation_max_mps`; a :class:`DPSpeedBandWarning` is issued).

    Warns
    -----
    DPBoundsViolationWarning
        Lagrange: the per-step average-speed bounds (8d), which it does not enforce, are violated.
    DPSpeedBandWarning
        The soft speed band, or the soft terminal average-speed target, is violated.
    DPFallbackWarning
        A Lagrange solve was handed to the exact method.

    Notes
    -----
    Minimizes eq. 7, ``sum_k ds * mdot(V(k), T(k)) / V(k)``, subject to eq. 8a-i; see the module docstring
    for the two methods, the powertrain model (torque bound and fuel of the gear engaged) and the soft
    speed band.
    """
    bounds = DPBounds.around(v_ref_mps, torque_min_nm=braking_torque_bound_nm(params)) if bounds is None else bounds
    grid = DPGrid() if grid is None else grid
    return _solve(road, v_ref_mps, params, bounds, method, grid)[0]


def dp_frontier(road: Road, v_ref_mps: float, target_avg_speeds_mps: np.ndarray | list[float],
                params: VehicleParams, bounds: DPBounds | None = None,
                method: str = "lagrange", grid: DPGrid | None = None) -> DPFrontier:
    """Minimum fuel at each terminal average-speed target: the fuel-vs-speed frontier.

    Parameters
    ----------
    road, v_ref_mps, params, method, grid
        As for :func:`solve_dp`.
    target_avg_speeds_mps
        Terminal average-speed targets [m/s], each inside ``[v_avg_min, v_avg_max]``.
    bounds
        Speed, torque and average-speed bounds (default around ``v_ref_mps``); only the terminal target
        moves between the solutions.

    Returns
    -------
    DPFrontier
    """
    bounds = DPBounds.around(v_ref_mps, torque_min_nm=braking_torque_bound_nm(params)) if bounds is None else bounds
    grid = DPGrid() if grid is None else grid
    targets = np.sort(np.asarray(target_avg_speeds_mps, dtype=float).ravel())
    if targets.size < 1:
        raise ValueError("target_avg_speeds_mps is empty")
    per_target = [bounds.with_target(float(v)) for v in targets]  # validates every target
    bounds.check_reference(v_ref_mps)
    tr = _initial_transitions(road, params, bounds, grid)
    sols = []
    for b in per_target:
        # A soft band found necessary for one target serves the others (only the terminal target moves).
        sol, tr = _solve(road, v_ref_mps, params, b, method, grid, tr=tr)
        sols.append(sol)
    sols = tuple(sols)
    return DPFrontier(target_avg_speed_mps=targets, avg_speed_mps=np.array([s.avg_speed_mps for s in sols]),
                      fuel_kg=np.array([s.fuel_kg for s in sols]), solutions=sols)
