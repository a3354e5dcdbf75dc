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
  (torque from :func:`~ecocruise.vehicle.torque_for_step_nm`, exact for the discrete dynamics; a torque
  outside ``[Tmin, Tmax]`` is infeasible; only the band of reachable next nodes is stored, per stage) and
  the coast ``T = 0`` (fuel cut), which ends between nodes; its successor value is interpolated linearly
  in speed. Without the coast a fuel-cut descent must round to a node every stage, by braking or by a
  little torque that pays the fuel map's step at ``T = 0+``, a first-order error in ``v_step``
  (``DPGrid(coast=False)`` gives the pure grid problem). The forward passes re-optimize at the actual,
  continuous speed over the stored value functions.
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
  (:func:`~ecocruise.vehicle.max_tractive_torque_6th_nm`: full load times ``i_g / i6``, over the gears
  within idle and 95 % of the rev limit; 602 Nm at 30 m/s in 3rd gear), instead of the engine's 249.5 Nm
  peak in 6th gear (about 1.57 kN at the wheel). An explicit ``DPBounds.torque_max_nm`` caps it:
  ``T <= min(torque_max_nm, T6_max(V))``.
* Fuel: where the schedule holds 6th gear for the stage's torque at its start speed
  (:func:`~ecocruise.vehicle.gear_for_force`, the rule of ``Plant._initial_gear``), eq. 2 itself, bit for
  bit. Elsewhere the engine map (:func:`~ecocruise.vehicle.engine_fuel_rate_in_gear_kg_h`: engine torque
  ``T i6 / i_g`` at the engine speed of the gear) in the gear given by ``gear_model``:

  ``"climb"`` (default)
      the gear that holds the start speed on the stage's grade, ``gear_for_force(V, T_eq(V, phi))``: on a
      climb steeper than 6th gear can hold (+4 % at 30 m/s needs 245 Nm, 6th gives 235 Nm) the plant's
      kickdown gear, which burns 8-12 % less than eq. 2 extrapolated in 6th; off such climbs 6th gear,
      whatever the torque (eq. 2 extrapolated, as in the paper's model).
  ``"schedule"``
      the request's own gear, ``gear_for_force(V, T)``. The optimum then pulses: one-stage requests near
      full load in 4th gear (about 470 Nm at 29 m/s, a stage of about 1 s) between coasts beat steady
      cruise, as full load in a low gear burns as little per unit of work as the best cruise point in 6th,
      and coasting burns nothing; on rp1 it burns 2.6 % less than the 6th-gear model (96 one-stage pulses
      in the first 12 km). The plant cannot follow such pulses (2 s minimum time in gear, 0.4 s per shift),
      so this model is not the default.
  ``"sixth"``
      the paper's model: eq. 2 everywhere, and ``T <= 249.5`` Nm (the engine's peak) unless
      ``torque_max_nm`` says otherwise.

  With ``"climb"`` the built-in roads change only on their steepest climbs: the DP fuel falls by 0.70 %
  (rp1, 30 m/s), 0.14 % (rp2) and 0.18 % (arp, 25 m/s); the first 12 km of rp1 have no such climb and give
  the same bits as the 6th-gear model.

Soft speed band (``DPGrid.soft_speed_band``)
--------------------------------------------
A climb steeper than the torque bound can hold pushes every speed profile below ``Vmin``; a hard band
(8c, 8f) then has no path. As in the MPC (:mod:`ecocruise.mpc`), the band is soft: a speed ``V(k)``,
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
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, replace

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .plant import ShiftSchedule
from .road import Road
from .units import S_PER_H, l_per_100km
from .vehicle import (
    FORD_ESCAPE_2015,
    VehicleParams,
    engine_fuel_rate_in_gear_kg_h,
    equilibrium_torque_nm,
    fuel_rate_kg_h,
    gear_for_force,
    gear_request_limits_6th_nm,
    max_tractive_torque_6th_nm,
    stage_fuel_kg,
    step_speed,
    torque_for_step_nm,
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
#: Powertrain models of the DP (``DPGrid.gear_model``).
GEAR_MODELS = ("climb", "schedule", "sixth")
#: Speed-band modes of the DP (``DPGrid.soft_speed_band``).
SOFT_BAND_MODES = ("auto", "always", "off")

#: Finite stand-in for an infeasible value-function node [kg]; nodes at or above half of it are infeasible.
_BIG = 1.0e6
#: Tolerance on lag comparisons [s].
_EPS_S = 1.0e-9
#: Tolerance on torque-bound checks [Nm].
_EPS_NM = 1.0e-9
#: Lagrange paths (nearest the root multiplier) spliced pairwise at the end of the search.
_N_SPLICE_PATHS = 10
#: Absolute width [kg/s] below which a multiplier bracket is closed (T(lambda) may jump right at 0).
_LAMBDA_ATOL = 1e-9
#: Most sweeps of the multiplier search.
_MAX_SWEEPS = 40
#: Lowest speed of a soft speed grid [m/s]: a road that pushes the speed at the torque bound below it cannot be
#: climbed (the space-domain model divides by V, and its explicit Euler step is meaningless near a stop).
_SOFT_FLOOR_MPS = 1.0


class DPInfeasibleError(ValueError):
    """The DP has no feasible path for the given road, bounds and grid."""


class DPBoundsViolationWarning(UserWarning):
    """A Lagrange DP solution violates the per-step average-speed bounds it does not enforce."""


class DPFallbackWarning(UserWarning):
    """A Lagrange DP solve was handed to the exact method (see ``DPSolution.fallback``)."""


class DPSpeedBandWarning(UserWarning):
    """The torque bounds cannot hold the (soft) speed band: the optimum violates it (see ``DPSolution``)."""


class _BandInfeasible(DPInfeasibleError):
    """No path keeps the speed band with the torque bounds (the soft band applies)."""


class _BandMissed(Exception):
    """The multiplier search found no path inside the terminal average-speed band (duality gap)."""


def _finite(name: str, value: float) -> None:
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")


# ---------------------------------------------------------------------------------------------------
# Options
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DPBounds:
    """Bounds of the DP problem (paper eq. 8c-i).

    Parameters
    ----------
    v_min_mps, v_max_mps
        Speed bounds (8c, 8f) [m/s].
    v_avg_min_mps, v_avg_max_mps
        Per-step average-speed bounds (8d) [m/s]; ``v_avg_max_mps`` is also the terminal upper bound (8g).
    torque_min_nm, torque_max_nm
        Torque bounds (8e) [Nm], 6th-gear-equivalent (the wheel force ``T i6 i_fd eta / r``). Below the
        engine's motoring torque the friction brakes act; the fuel map burns nothing for ``T <= 0``.
        ``torque_max_nm = None``: the powertrain's capability at the stage's start speed, ``T6_max(V)``
        (:func:`~ecocruise.vehicle.max_tractive_torque_6th_nm`; the engine's 249.5 Nm peak with
        ``DPGrid(gear_model="sixth")``). A number caps that: the bound is ``min(torque_max_nm, T6_max(V))``.
    v_init_mps
        Initial speed and average speed ``Vi`` (8h-i) [m/s].
    v_avg_target_mps
        Terminal average-speed target, the lower bound of (8g) [m/s] (the paper's ``Vref``).
    v_final_min_mps, v_final_max_mps
        Optional tighter bounds on the terminal speed ``V(P)`` [m/s]; None gives the paper's (8f),
        ``[v_min_mps, v_max_mps]``. ``v_final_min_mps = Vi`` stops the optimum from spending the kinetic
        energy of the start (a fair comparison with a controller that ends at its set point).
    """

    v_min_mps: float
    v_max_mps: float
    v_avg_min_mps: float
    v_avg_max_mps: float
    torque_min_nm: float
    torque_max_nm: float | None
    v_init_mps: float
    v_avg_target_mps: float
    v_final_min_mps: float | None = None
    v_final_max_mps: float | None = None

    def __post_init__(self) -> None:
        for name in ("v_min_mps", "v_max_mps", "v_avg_min_mps", "v_avg_max_mps", "torque_min_nm",
                     "v_init_mps", "v_avg_target_mps"):
            _finite(name, getattr(self, name))
        if self.torque_max_nm is not None:
            _finite("torque_max_nm", self.torque_max_nm)
        if self.v_min_mps <= 0:
            raise ValueError(f"v_min_mps must be > 0 (the space-domain model divides by V), got {self.v_min_mps}")
        if self.v_min_mps >= self.v_max_mps:
            raise ValueError(f"v_min_mps ({self.v_min_mps}) must be < v_max_mps ({self.v_max_mps})")
        if self.v_avg_min_mps <= 0 or self.v_avg_min_mps > self.v_avg_max_mps:
            raise ValueError(f"need 0 < v_avg_min_mps <= v_avg_max_mps, got [{self.v_avg_min_mps}, "
                             f"{self.v_avg_max_mps}]")
        if self.torque_max_nm is not None and self.torque_min_nm >= self.torque_max_nm:
            raise ValueError(f"torque_min_nm ({self.torque_min_nm}) must be < torque_max_nm ({self.torque_max_nm})")
        if not self.v_min_mps <= self.v_init_mps <= self.v_max_mps:
            raise ValueError(f"v_init_mps = {self.v_init_mps} outside the speed bounds "
                             f"[{self.v_min_mps}, {self.v_max_mps}] (eq. 8c/8h)")
        if not self.v_avg_min_mps <= self.v_init_mps <= self.v_avg_max_mps:
            raise ValueError(f"v_init_mps = {self.v_init_mps} outside the average-speed bounds "
                             f"[{self.v_avg_min_mps}, {self.v_avg_max_mps}] (Vavg(1) = Vi, eq. 8d/8i)")
        if self.v_avg_target_mps > self.v_avg_max_mps:
            raise ValueError(f"terminal average-speed target {self.v_avg_target_mps} is above "
                             f"v_avg_max_mps = {self.v_avg_max_mps} (eq. 8g is empty)")
        if self.v_avg_target_mps < self.v_avg_min_mps:
            raise ValueError(f"terminal average-speed target {self.v_avg_target_mps} is below "
                             f"v_avg_min_mps = {self.v_avg_min_mps}")
        if self.v_avg_target_mps > self.v_max_mps:
            raise ValueError(f"terminal average-speed target {self.v_avg_target_mps} is above v_max_mps = "
                             f"{self.v_max_mps}: no speed profile can reach it")
        for name in ("v_final_min_mps", "v_final_max_mps"):
            value = getattr(self, name)
            if value is not None:
                _finite(name, value)
                if not self.v_min_mps <= value <= self.v_max_mps:
                    raise ValueError(f"{name} = {value} outside the speed bounds [{self.v_min_mps}, "
                                     f"{self.v_max_mps}]")
        if self.final_speed_range_mps[0] > self.final_speed_range_mps[1]:
            raise ValueError(f"v_final_min_mps ({self.v_final_min_mps}) must be <= v_final_max_mps "
                             f"({self.v_final_max_mps})")

    @property
    def final_speed_range_mps(self) -> tuple[float, float]:
        """Bounds on the terminal speed ``V(P)`` [m/s] (eq. 8f, or the tighter optional ones)."""
        lo = self.v_min_mps if self.v_final_min_mps is None else self.v_final_min_mps
        hi = self.v_max_mps if self.v_final_max_mps is None else self.v_final_max_mps
        return float(lo), float(hi)

    @classmethod
    def around(cls, v_ref_mps: float, speed_halfwidth_mps: float = 3.0, avg_speed_halfwidth_mps: float = 1.5,
               torque_min_nm: float = -250.0, torque_max_nm: float | None = None, v_init_mps: float | None = None,
               v_avg_target_mps: float | None = None, v_final_min_mps: float | None = None,
               v_final_max_mps: float | None = None) -> DPBounds:
        """The paper's default bounds around a set point ``v_ref_mps`` [m/s].

        Speed in ``Vref +- speed_halfwidth_mps``, average speed in ``Vref +- avg_speed_halfwidth_mps``,
        torque in ``[torque_min_nm, torque_max_nm]`` (None: up to the powertrain's ``T6_max(V)``), ``Vi = Vref``
        and terminal target ``Vref`` unless given; the terminal speed bounds default to the speed bounds.
        """
        _finite("v_ref_mps", v_ref_mps)
        for name, value in (("speed_halfwidth_mps", speed_halfwidth_mps),
                            ("avg_speed_halfwidth_mps", avg_speed_halfwidth_mps)):
            _finite(name, value)
            if value <= 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        return cls(v_min_mps=v_ref_mps - speed_halfwidth_mps, v_max_mps=v_ref_mps + speed_halfwidth_mps,
                   v_avg_min_mps=v_ref_mps - avg_speed_halfwidth_mps,
                   v_avg_max_mps=v_ref_mps + avg_speed_halfwidth_mps,
                   torque_min_nm=torque_min_nm, torque_max_nm=torque_max_nm,
                   v_init_mps=v_ref_mps if v_init_mps is None else v_init_mps,
                   v_avg_target_mps=v_ref_mps if v_avg_target_mps is None else v_avg_target_mps,
                   v_final_min_mps=v_final_min_mps, v_final_max_mps=v_final_max_mps)

    def with_target(self, v_avg_target_mps: float) -> DPBounds:
        """The same bounds with another terminal average-speed target [m/s]."""
        return replace(self, v_avg_target_mps=float(v_avg_target_mps))

    def check_reference(self, v_ref_mps: float) -> None:
        """Raise ``ValueError`` if the set point ``v_ref_mps`` [m/s] lies outside the speed bounds."""
        _finite("v_ref_mps", v_ref_mps)
        if not self.v_min_mps <= v_ref_mps <= self.v_max_mps:
            raise ValueError(f"v_ref_mps = {v_ref_mps} outside the speed bounds [{self.v_min_mps}, "
                             f"{self.v_max_mps}]")


@dataclass(frozen=True)
class DPGrid:
    """Discretization and solver options of the DP.

    Parameters
    ----------
    v_step_mps
        Speed grid step [m/s]; nodes are ``Vi + n*v_step_mps`` inside the speed bounds.
    tau_step_s
        Spacing of the global lag grid of the exact method [s].
    lag_window_s
        The exact method keeps ``|tau| <= lag_window_s`` [s] (an artificial bound, reported when active).
    lambda_batch
        Multipliers evaluated together per sweep of the Lagrange search (vectorized DP passes).
    lambda_rtol
        Relative width of the final multiplier bracket [-].
    coast
        Also offer, from every state, the coasting move ``T = 0`` (fuel cut), which ends between speed
        nodes; its successor value is interpolated linearly in speed. Without it a coast must round to a
        node, by braking (lost kinetic energy) or a little torque (fuel at ``T > 0+``), which costs an
        error of first order in ``v_step_mps``.
    lambda_max_kg_per_s
        Largest multiplier tried before the target is declared unreachable [kg/s].
    memory_budget_mb
        Memory the exact method may use for stored value functions before it switches to checkpoints [MB].
    chunk_stages
        Stages per chunk when the transition costs are precomputed.
    gear_model
        ``"climb"`` (default) and ``"schedule"``: torque bound ``T6_max(V)``, eq. 2 where the plant's schedule
        holds 6th gear and the engine map in a lower gear elsewhere (``"climb"``: the gear that holds the start
        speed on the stage's grade; ``"schedule"``: the request's own gear); ``"sixth"``: the paper's 6th-gear
        model (eq. 2 everywhere, 249.5 Nm bound). See the module notes.
    soft_speed_band
        ``"auto"``: the speed band turns soft only when the hard band has no path; ``"always"``: soft from
        the start; ``"off"``: hard (no path raises :class:`DPInfeasibleError`).
    soft_linear_kg_per_mps, soft_quadratic_kg_per_mps2
        Penalty of a speed ``s`` [m/s] outside the band at one point (one stage): ``w1 s + w2 s^2 / 2``
        [kg]; ``w1`` [kg/(m/s)] > 0, ``w2`` [kg/(m/s)^2] >= 0.
    soft_margin_mps
        A soft speed grid reaches this far beyond the speed bounds and beyond the speeds the torque bounds
        force [m/s].
    soft_lambda_max_kg_per_s
        With the soft band, the largest multiplier of the terminal average-speed target [kg/s] (the price of
        a second of trip time beyond the target time); past it the target is missed and reported instead.
    """

    v_step_mps: float = 0.1
    tau_step_s: float = 0.05
    lag_window_s: float = 30.0
    lambda_batch: int = 8
    lambda_rtol: float = 1.0e-3
    coast: bool = True
    lambda_max_kg_per_s: float = 10.0
    memory_budget_mb: float = 1024.0
    chunk_stages: int = 512
    gear_model: str = "climb"
    soft_speed_band: str = "auto"
    soft_linear_kg_per_mps: float = 0.05
    soft_quadratic_kg_per_mps2: float = 0.01
    soft_margin_mps: float = 1.0
    soft_lambda_max_kg_per_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("v_step_mps", "tau_step_s", "lag_window_s", "lambda_rtol", "lambda_max_kg_per_s",
                     "memory_budget_mb", "soft_linear_kg_per_mps", "soft_margin_mps", "soft_lambda_max_kg_per_s"):
            value = getattr(self, name)
            _finite(name, value)
            if value <= 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if not isinstance(self.lambda_batch, int) or self.lambda_batch < 2:
            raise ValueError(f"lambda_batch must be an integer >= 2, got {self.lambda_batch!r}")
        if not isinstance(self.coast, bool):
            raise ValueError(f"coast must be a bool, got {self.coast!r}")
        if not isinstance(self.chunk_stages, int) or self.chunk_stages < 1:
            raise ValueError(f"chunk_stages must be a positive integer, got {self.chunk_stages!r}")
        _finite("soft_quadratic_kg_per_mps2", self.soft_quadratic_kg_per_mps2)
        if self.soft_quadratic_kg_per_mps2 < 0:
            raise ValueError(f"soft_quadratic_kg_per_mps2 must be >= 0, got {self.soft_quadratic_kg_per_mps2}")
        if self.gear_model not in GEAR_MODELS:
            raise ValueError(f"gear_model must be one of {GEAR_MODELS}, got {self.gear_model!r}")
        if self.soft_speed_band not in SOFT_BAND_MODES:
            raise ValueError(f"soft_speed_band must be one of {SOFT_BAND_MODES}, got {self.soft_speed_band!r}")


# ---------------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DPActiveBounds:
    """Which bounds the returned trajectory touches, as counts of points or stages.

    Attributes
    ----------
    v_min, v_max
        Points ``k = 1..P`` at (or, with a soft band, beyond) the lowest / highest speed node of the band.
    torque_min, torque_max
        Stages whose next speed is the lowest / highest node the torque bound allows.
    v_avg_min, v_avg_max
        Points ``k = 1..P`` whose time ``t(k)`` lies within ``tol(k) = min(tau_step_s, 1e-3 t(k))`` of the
        per-step average-speed bound (8d), or beyond it (Lagrange only, see ``n_v_avg_violations``).
    terminal_target
        The terminal time is within ``tol(P)`` of the target time ``S_P / v_avg_target`` (8g, lower), or
        the Lagrange multiplier is positive.
    terminal_v_avg_max
        The terminal time is within ``tol(P)`` of ``S_P / v_avg_max`` (8g, upper).
    lag_window
        Points within ``tol(k)`` of the exact method's lag window (0 for Lagrange).
    """

    v_min: int
    v_max: int
    torque_min: int
    torque_max: int
    v_avg_min: int
    v_avg_max: int
    terminal_target: bool
    terminal_v_avg_max: bool
    lag_window: int

    def names(self) -> tuple[str, ...]:
        """Names of the bounds active anywhere."""
        return tuple(name for name in ("v_min", "v_max", "torque_min", "torque_max", "v_avg_min", "v_avg_max",
                                       "terminal_target", "terminal_v_avg_max", "lag_window")
                     if getattr(self, name))


@dataclass(frozen=True, eq=False)
class DPSolution:
    """Optimal speed trajectory of the DP and its figures.

    Attributes
    ----------
    road_name, method, v_ref_mps, bounds, grid
        What was solved: road, ``"lagrange"`` or ``"exact"``, set point [m/s], bounds and grid.
    position_m
        Grid points ``S(k) = k*ds``, ``P + 1`` values [m].
    v_mps
        Speed at the grid points, ``P + 1`` values [m/s]; ``v_mps[0] = Vi``. Speed nodes, except after a
        coasting stage (``T = 0``), whose end speed lies between nodes.
    v_avg_mps
        Average speed ``S(k)/t(k)``, ``P + 1`` values [m/s]; ``v_avg_mps[0] = Vi`` (eq. 8i).
    time_s
        Cumulative time at the grid points, ``P + 1`` values starting at 0 [s] (eq. 8b).
    torque_nm
        Engine torque of each stage, ``P`` values [Nm], from the discrete dynamics (eq. 8a inverted).
    stage_fuel_kg
        Fuel of each stage, ``P`` values [kg]; ``fuel_kg`` is their sum (eq. 7).
    dual_bound_kg
        Lagrange: the weak-duality value ``F(meet) - lambda * slack`` [kg] of the bracket's meeting
        multiplier. With ``DPGrid(coast=False)`` no path on the same speed grid that meets the terminal
        target burns less (with or without the per-step bounds), so it bounds the gap left by the discrete
        multiplier search (:attr:`dual_gap_pct`); with coasting it is an estimate. With a soft band it bounds
        fuel plus ``speed_penalty_kg``. nan for exact, and for a soft target missed at the multiplier cap.
    lambda_
        Multiplier of the terminal average-speed constraint [kg/s]: the one found (lagrange) or the
        median slope ``dJ/dtau`` of the value function along the trajectory (exact; nan if unavailable).
    n_v_nodes, n_tau_nodes_max, n_stages
        Speed nodes, most lag nodes of a stage (0 for lagrange), stages ``P``.
    active
        Bounds touched by the trajectory.
    n_v_avg_violations
        Points ``k = 1..P`` violating the per-step average-speed bounds (only Lagrange can have any).
    n_dp_passes
        Backward DP passes run (each Lagrange sweep counts one; the exact method 1, or 2 with checkpoints).
    n_fallback_steps
        Exact forward-pass steps that found no finite value and took a feasible fallback successor.
    storage
        ``"all"`` or ``"checkpoint"`` (exact value functions), ``"values"`` (lagrange, all stages).
    fallback
        Empty, or why a requested Lagrange solve was handed to the exact method (``method`` then reads
        ``"exact"``): the multiplier search can miss a narrow terminal band on degenerate problems.
    runtime_s
        Wall-clock time of the solve [s].
    gear
        Gear each stage's fuel is billed at, ``P`` values: top gear where the plant's schedule holds it for
        the stage's torque at its start speed, else (``DPGrid.gear_model``) the gear that holds the start
        speed on the stage's grade (``"climb"``) or :func:`~ecocruise.vehicle.gear_for_force` of the torque
        (``"schedule"``); all top gear with ``"sixth"``.
    soft_band
        The speed band was soft (``soft_speed_band="always"``, or ``"auto"`` and the hard band had no path).
    speed_violation_max_mps
        Largest distance of a speed ``V(k)``, ``k = 1..P``, outside ``[v_min_mps, v_max_mps]`` [m/s] (0: none).
    speed_violation_position_m
        Where it occurs [m] (nan when there is none).
    speed_violation_integral_m
        Time integral of the violation, ``sum_k s(k) ds / V(k-1)`` over ``k = 1..P`` [m]: how far the vehicle
        falls behind (or runs ahead of) the band's edge.
    final_speed_violation_mps
        Distance of ``V(P)`` outside the terminal speed range (:attr:`DPBounds.final_speed_range_mps`) [m/s].
    speed_penalty_kg
        Soft-band penalty of the trajectory, not included in ``fuel_kg`` [kg].
    avg_speed_shortfall_mps
        Distance of the terminal average speed outside ``[v_avg_target_mps, v_avg_max_mps]`` (8g) [m/s]; only a
        soft band can leave it above 0 (the multiplier cap ``soft_lambda_max_kg_per_s``).
    """

    road_name: str
    method: str
    v_ref_mps: float
    bounds: DPBounds
    grid: DPGrid
    position_m: np.ndarray
    v_mps: np.ndarray
    v_avg_mps: np.ndarray
    time_s: np.ndarray
    torque_nm: np.ndarray
    stage_fuel_kg: np.ndarray
    fuel_kg: float
    dual_bound_kg: float
    lambda_: float
    n_v_nodes: int
    n_tau_nodes_max: int
    n_stages: int
    active: DPActiveBounds
    n_v_avg_violations: int
    n_dp_passes: int
    n_fallback_steps: int
    storage: str
    fallback: str
    runtime_s: float
    gear: np.ndarray
    soft_band: bool
    speed_violation_max_mps: float
    speed_violation_position_m: float
    speed_violation_integral_m: float
    final_speed_violation_mps: float
    speed_penalty_kg: float
    avg_speed_shortfall_mps: float

    @property
    def distance_m(self) -> float:
        """Road length covered [m]."""
        return float(self.position_m[-1] - self.position_m[0])

    @property
    def total_time_s(self) -> float:
        """Trip time [s]."""
        return float(self.time_s[-1])

    @property
    def avg_speed_mps(self) -> float:
        """Average speed over the road ``S_P / t_P`` [m/s]."""
        return self.distance_m / self.total_time_s

    @property
    def dual_gap_pct(self) -> float:
        """How far ``fuel_kg`` (plus a soft band's ``speed_penalty_kg``) lies above :attr:`dual_bound_kg` [%]
        (Lagrange; nan for exact)."""
        return 100.0 * (self.fuel_kg + self.speed_penalty_kg - self.dual_bound_kg) / self.dual_bound_kg

    @property
    def l_per_100km(self) -> float:
        """Fuel consumption [L/100 km]."""
        return l_per_100km(self.fuel_kg, self.distance_m)


@dataclass(frozen=True, eq=False)
class DPFrontier:
    """Minimum fuel over the terminal average-speed target: the reference curve for every controller.

    Attributes
    ----------
    target_avg_speed_mps
        Terminal average-speed targets, increasing [m/s].
    avg_speed_mps
        Average speed the optimum achieves at each target (>= the target) [m/s].
    fuel_kg
        Minimum fuel at each target [kg]; non-decreasing up to solver resolution.
    solutions
        The :class:`DPSolution` of each target.
    """

    target_avg_speed_mps: np.ndarray
    avg_speed_mps: np.ndarray
    fuel_kg: np.ndarray
    solutions: tuple[DPSolution, ...]

    def fuel_at(self, avg_speed_mps: float | np.ndarray) -> float | np.ndarray:
        """Frontier fuel [kg] at average speed(s) [m/s]: least fuel for an average speed at least that.

        Piecewise-linear in the targets through the running maximum of ``fuel_kg`` (so monotone even
        where grid noise makes two neighbours swap); nan outside the range of the targets.
        """
        x = np.asarray(avg_speed_mps, dtype=float)
        f = np.maximum.accumulate(self.fuel_kg)
        out = np.interp(x, self.target_avg_speed_mps, f)
        out = np.where((x < self.target_avg_speed_mps[0] - 1e-12) | (x > self.target_avg_speed_mps[-1] + 1e-12),
                       np.nan, out)
        return float(out) if out.ndim == 0 else out

    def gap_pct(self, avg_speed_mps: float | np.ndarray, fuel_kg: float | np.ndarray) -> float | np.ndarray:
        """Fuel above the frontier at the same average speed [%]: ``100*(fuel - F(v))/F(v)``."""
        ref = np.asarray(self.fuel_at(avg_speed_mps), dtype=float)
        out = 100.0 * (np.asarray(fuel_kg, dtype=float) - ref) / ref
        return float(out) if out.ndim == 0 else out


# ---------------------------------------------------------------------------------------------------
# Transitions (shared by both methods and by all targets of a frontier)
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class _Transitions:
    """Speed grid, banded stage costs of grid-to-grid transitions and the coasting transitions.

    ``cost[k, i, b]`` is the fuel [kg] of going from node ``i`` to node ``i + d_lo[k] + b`` over stage ``k``
    (inf when the torque is out of bounds or the node is off the grid). Coasting from node ``i`` (``T = 0``,
    fuel cut) lands at ``coast_v[k, i]``, between nodes ``coast_j[k, i]`` and ``coast_j[k, i] + 1`` with
    weight ``coast_w[k, i]`` on the upper one (``coast_j = -1``: not available). With a soft band, ``pen[i]``
    is the penalty [kg] of a point ``k = 1..P-1`` at node ``i`` and ``pen_final[i]`` that of the terminal point
    (both zero, and unused, with the hard band); nodes ``i_lo .. i_hi`` lie inside the speed band.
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

    def candidates(self, k: int, v_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid successors of (continuous) speeds ``v_mps`` ``(K,)`` over stage ``k``.

        Returns node indices ``(K, C)`` and stage fuel ``(K, C)`` [kg], inf where the torque is out of
        bounds or the node is off the grid.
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
        return j, np.where(ok, self.stage_fuel(vk, torque, self.grade[k], k), np.inf)

    def coast_landing(self, k: int, v_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Coasting (``T = 0``) from speeds ``v_mps``: next speed, lower node, weight and availability."""
        vc = step_speed(v_mps, 0.0, self.grade[k], self.params, self.ds_m)
        x = (vc - self.v[0]) / self.v_step
        ok = (x >= -1e-9) & (x <= self.n_v - 1 + 1e-9) & self.coast
        x = np.minimum(np.maximum(x, 0.0), self.n_v - 1.0)
        jl = np.minimum(x.astype(np.int64), self.n_v - 2)
        return np.asarray(vc, dtype=float), jl, x - jl, ok


#: The shift schedule the DP's gear model follows: the plant's default.
_SCHEDULE = ShiftSchedule()


def _billed_gear(v: np.ndarray, t: np.ndarray, grade: np.ndarray, params: VehicleParams, gear_model: str
                 ) -> np.ndarray | None:
    """Gear whose fuel a stage is billed at (start speed [m/s], torque [Nm], grade [-]); None: top gear
    everywhere. ``"schedule"``: :func:`~ecocruise.vehicle.gear_for_force` of the request; ``"climb"``: where
    top gear cannot carry the request, the gear that holds the start speed on the stage's grade."""
    if gear_model == "sixth":
        return None
    top = params.powertrain.n_gears
    # Top gear first, from the speeds alone (a lane's speed is shared by all its candidate torques).
    lo, hi = gear_request_limits_6th_nm(v, params, _SCHEDULE, gear=top)
    low = ~((t >= lo) & (t <= hi))
    if not low.any():
        return None
    if gear_model == "climb":
        return np.where(low, gear_for_force(v, equilibrium_torque_nm(v, grade, params), params, _SCHEDULE), top)
    vb, tb, low = np.broadcast_arrays(v, t, low)
    gear = np.full(low.shape, top)
    gear[low] = gear_for_force(vb[low], tb[low], params, _SCHEDULE)
    return gear


def _stage_fuel(v_mps: np.ndarray, torque_nm: np.ndarray, grade: np.ndarray, params: VehicleParams, ds_m: float,
                gear_model: str) -> np.ndarray:
    """Fuel [kg] of stages (start speed [m/s], torque [Nm], grade [-]) under ``gear_model``: eq. 2 in top
    gear (the bits of :func:`~ecocruise.vehicle.stage_fuel_kg`), the engine map in the billed gear elsewhere.

    The same gears and bits as :func:`_scheduled_costs` (the same request limits, evaluated per entry).
    """
    v = np.asarray(v_mps, dtype=float)
    t = np.asarray(torque_nm, dtype=float)
    rate = fuel_rate_kg_h(v, t, params)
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


def _torque_max(v_mps: np.ndarray, params: VehicleParams, gear_model: str, cap_nm: float) -> np.ndarray:
    """Upper torque bound [Nm] at start speed(s) ``v_mps``: ``min(cap, T6_max(V))`` (schedule) or ``cap``."""
    v = np.asarray(v_mps, dtype=float)
    if gear_model == "sixth":
        return np.full(v.shape, cap_nm)
    return np.minimum(max_tractive_torque_6th_nm(v, params, _SCHEDULE.max_engine_speed_fraction), cap_nm)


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
            tmax_cache[n] = float(_torque_max(vi + dv * n, params, grid.gear_model, cap_nm))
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
    (:func:`~ecocruise.vehicle.gear_request_limits_6th_nm`). Same gear and the same bits as
    :meth:`_Transitions.stage_fuel` at every entry (same limits, same scan from the top gear down), at the
    price of node-wise limits instead of per-entry ones.
    """
    n = lim_lo.shape[0]
    held = (torque >= lim_lo[-1][None, :, None]) & (torque <= lim_hi[-1][None, :, None])
    use = ok & ~held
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
        gear[todo] = gear_for_force(v[node[todo]], t[todo], params, _SCHEDULE)  # its rule when none qualifies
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
    tmax_node = _torque_max(v, params, gear_model, cap)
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
    rows = np.arange(nv)
    cols = np.arange(n_band)
    v3 = v[None, :, None]
    t_hi = tmax_node[None, :, None] + _EPS_NM
    lims = gear_request_limits_6th_nm(v, params, _SCHEDULE) if gear_model != "sixth" else None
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
    for k0 in range(0, g.size, grid.chunk_stages):
        k1 = min(k0 + grid.chunk_stages, g.size)
        di = d_index[k0:k1]
        resist = a1 * g[k0:k1, None, None] + a2 + a3 * v3 + a4 * v3 * v3
        torque = (x_tab[di] + resist) / a0
        ok = on_tab[di] & (torque >= bounds.torque_min_nm - _EPS_NM) & (torque <= t_hi)
        chunk = np.where(ok, stage_fuel_kg(v3, torque, params, ds), np.inf)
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
    vc = step_speed(v[None, :], 0.0, g[:, None], params, ds)
    x = (vc - v[0]) / dv
    c_ok = (x >= -1e-9) & (x <= nv - 1 + 1e-9) & coast
    x = np.clip(x, 0.0, nv - 1.0)
    coast_j = np.minimum(x.astype(np.int64), nv - 2)
    coast_w = x - coast_j
    band = (float(bounds.v_min_mps), float(bounds.v_max_mps))
    i_lo = int(np.argmax(v >= band[0] - 1e-9))
    i_hi = int(nv - 1 - np.argmax(v[::-1] <= band[1] + 1e-9))
    tr = _Transitions(v=v, i0=i0, final_ok=final_ok, ds_m=ds, dt_s=ds / v, d_lo=d_lo, cost=cost,
                      coast_j=np.where(c_ok, coast_j, -1), coast_w=coast_w, coast_v=vc, grade=g, params=params,
                      torque_min_nm=float(bounds.torque_min_nm), torque_cap_nm=cap, tmax_node=tmax_node,
                      coast=coast, gear_model=gear_model, soft=soft, band_mps=band,
                      final_range_mps=(float(vf_lo), float(vf_hi)), pen=np.zeros(nv), pen_final=np.zeros(nv),
                      i_lo=i_lo, i_hi=i_hi, w_lin=float(grid.soft_linear_kg_per_mps),
                      w_quad=float(grid.soft_quadratic_kg_per_mps2), climb_maybe=climb_maybe)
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


# ---------------------------------------------------------------------------------------------------
# Lagrange method: 1-D DP over V with fuel + lambda * time
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class _LagrangePoint:
    """One evaluated multiplier: |lambda| [kg/s], speeds (P+1), stage fuel and coasting flags (P), trip
    time [s] and, with a soft band, the penalty of each stage's arrival point (P) [kg] (None: hard band)."""

    lam: float
    v: np.ndarray
    fuel: np.ndarray
    coast: np.ndarray
    time_s: float
    pen: np.ndarray | None = None

    @property
    def score(self) -> np.ndarray:
        """Per-stage objective [kg]: fuel, plus the soft-band penalty."""
        return self.fuel if self.pen is None else self.fuel + self.pen


def _lagrange_values(tr: _Transitions, lams: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Backward DP for a batch of multipliers.

    Returns the values ``(P+1, L, n_v)`` [kg] of fuel + lambda * time and the policy of the grid states
    ``(P, L, n_v)`` (band column of the next node, or ``n_band`` for the coast). Infeasible nodes hold
    values >= ``_BIG / 2`` (finite, so that interpolating a coasting successor never forms ``0 * inf``).
    """
    n_l, nv, nb, p = lams.size, tr.n_v, tr.n_band, tr.n_stages
    pad = nv + nb
    jp = np.full((n_l, nv + 2 * pad), np.inf)
    win = sliding_window_view(jp, nb, axis=1)
    time_cost = lams[:, None] * tr.dt_s[None, :]
    values = np.empty((p + 1, n_l, nv))
    policy = np.empty((p, n_l, nv), dtype=np.int16 if nb < 32000 else np.int32)
    values[p] = tr.pen_final if tr.soft else np.where(tr.final_ok, 0.0, _BIG)
    jp[:, pad:pad + nv] = values[p]
    tot = np.empty((n_l, nv, nb))
    flat = tot.reshape(n_l * nv, nb)
    rows = np.arange(n_l * nv)
    # Per-stage constants hoisted out of the loop (it runs P times per sweep).
    d_lo = tr.d_lo.tolist()
    c_ok = tr.coast_j >= 0
    c_any = c_ok.any(axis=1).tolist() if tr.coast else [False] * p
    c_jl = np.where(c_ok, tr.coast_j, 0)
    for k in range(p - 1, -1, -1):
        s0 = pad + d_lo[k]
        np.add(tr.cost[k][None, :, :], win[:, s0:s0 + nv, :], out=tot)
        b = flat.argmin(axis=1)
        jk = flat[rows, b].reshape(n_l, nv)
        b = b.reshape(n_l, nv)
        if c_any[k]:
            ok = c_ok[k]
            jl = c_jl[k]
            jn = values[k + 1]
            j0 = jn[:, jl]
            cv = j0 + tr.coast_w[k][None, :] * (jn[:, jl + 1] - j0)
            use = ok[None, :] & (cv < jk)
            jk = np.where(use, cv, jk)
            b = np.where(use, nb, b)
        policy[k] = b
        jk += time_cost
        if tr.soft:
            jk += tr.pen  # the penalty of point k, paid on leaving it (the same for every move)
        np.minimum(jk, _BIG, out=jk)
        values[k] = jk
        # The window view aliases jp, so the new stage is written only after the gather above.
        jp[:, pad:pad + nv] = jk
    return values, policy


def _lagrange_step(tr: _Transitions, k: int, v_mps: np.ndarray, j_next: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Best move over stage ``k`` from any speeds ``v_mps`` ``(K,)`` against values ``j_next`` ``(K, n_v)``.

    Returns the next speeds [m/s], the stage fuel [kg], whether the move is the coast and the next node
    (-1 after a coast).
    """
    ar = np.arange(v_mps.size)
    j, fuel = tr.candidates(k, v_mps)
    tot = fuel + j_next[ar[:, None], j]
    m = tot.argmin(axis=1)
    best = tot[ar, m]
    node = j[ar, m]
    v_next = tr.v[node]
    f = fuel[ar, m]
    use = np.zeros(v_mps.size, dtype=bool)
    if tr.coast:
        vc, jl, a, ok = tr.coast_landing(k, v_mps)
        cv = j_next[ar, jl] + a * (j_next[ar, jl + 1] - j_next[ar, jl])
        use = ok & (cv < best)
        if use.any():
            v_next = np.where(use, vc, v_next)
            f = np.where(use, 0.0, f)
            node = np.where(use, -1, node)
    return v_next, f, use, node


def _node_index(tr: _Transitions, v_mps: np.ndarray | float) -> np.ndarray:
    """Speed node of each speed, -1 where it lies between nodes (after a coast)."""
    x = (np.asarray(v_mps, dtype=float) - tr.v[0]) / tr.v_step
    n = np.rint(x)
    return np.where(np.abs(x - n) < 1e-9, n, -1).astype(np.int64)


def _rollout(tr: _Transitions, values: np.ndarray, policy: np.ndarray, v_start: np.ndarray, k_start: int,
             lanes: np.ndarray, head: _LagrangePoint | None = None, switch: np.ndarray | None = None,
             merge: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Forward pass of ``K`` states from stage ``k_start``; lane ``q`` uses multiplier ``lanes[q]``.

    Grid states follow the stored policy; states between nodes (after a coast) re-optimize against the
    stored values. With ``head`` and ``switch``, lane ``q`` copies ``head`` until stage ``switch[q]``.
    With ``merge`` (the speeds of a path that follows the same policy), a lane that reaches the same
    state stops there, since it would follow that path from then on. Returns speeds ``(K, P+1)``, stage
    fuel and coasting flags ``(K, P)`` (filled from ``k_start``) and the stage where each lane stopped.
    """
    p, nb, nv = tr.n_stages, tr.n_band, tr.n_v
    n_k = v_start.size
    v = np.zeros((n_k, p + 1))
    fuel = np.zeros((n_k, p))
    coast = np.zeros((n_k, p), dtype=bool)
    v[:, k_start] = v_start
    node = _node_index(tr, v_start)
    head_node = _node_index(tr, head.v) if head is not None else None
    end = np.full(n_k, p)
    live = np.ones(n_k, dtype=bool)
    # Speeds padded so that the (discarded) grid move of a lane between nodes never indexes off the grid.
    pad = nv + nb
    v_pad = np.concatenate([np.full(pad, tr.v[0]), tr.v, np.full(pad, tr.v[-1])])
    for k in range(k_start, p):
        nd = np.maximum(node, 0)
        b = policy[k][lanes, nd]
        nxt = nd + (int(tr.d_lo[k]) + b)
        vk = v_pad[nxt + pad]
        is_c = b == nb
        if is_c.any():
            vk = np.where(is_c, tr.coast_v[k, nd], vk)
            fk = np.where(is_c, 0.0, tr.cost[k][nd, np.minimum(b, nb - 1)])
            nxt = np.where(is_c, -1, nxt)
        else:
            fk = tr.cost[k][nd, b]
        ck = is_c
        off = np.flatnonzero((node < 0) & live)
        if off.size:
            vo, fo, co, no = _lagrange_step(tr, k, v[off, k], values[k + 1][lanes[off]])
            vk[off], fk[off], ck[off], nxt[off] = vo, fo, co, no
        if head is not None:
            copy = k < switch
            if copy.any():
                vk = np.where(copy, head.v[k + 1], vk)
                fk = np.where(copy, head.fuel[k], fk)
                ck = np.where(copy, head.coast[k], ck)
                nxt = np.where(copy, head_node[k + 1], nxt)
        v[:, k + 1], fuel[:, k], coast[:, k] = vk, fk, ck
        node = nxt
        if merge is not None:
            done = live & (vk == merge[k + 1]) & (switch <= k + 1)
            if done.any():
                end[done] = k + 1
                live &= ~done
                if not live.any():
                    break
    return v, fuel, coast, end


def _steady_lambda(params: VehicleParams, v_mps: float) -> float:
    """Multiplier [kg/s] that makes steady cruise at ``v_mps`` on a level road stationary.

    Notes
    -----
    With fuel per metre ``f(V) = mdot(V, T_eq(V)) / V`` the Lagrangian per metre ``f(V) + lambda/V`` is
    stationary at ``lambda = V^2 f'(V)``; it seeds the multiplier search.
    """
    h = 1e-3 * v_mps
    v = np.array([v_mps - h, v_mps + h])
    f = stage_fuel_kg(v, torque_for_step_nm(v, v, 0.0, params, 1.0), params, 1.0)
    return float(v_mps**2 * (f[1] - f[0]) / (2 * h))


def _path_splices(tr: _Transitions, paths: list[_LagrangePoint], meets
                  ) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Least-fuel path meeting the target among the evaluated paths and their single switches.

    Returns (speeds, coasting flags, objective [kg]: fuel plus a soft band's penalty), or None if none meets it.

    Notes
    -----
    ``T(lambda)`` jumps where a whole stretch (a long flat, say) switches speed node at once; neighbouring
    multipliers then bracket the target with paths that are both (nearly) optimal for the Lagrangian at
    the root. Following path ``A`` up to node ``k`` and path ``B`` from node ``k + 1`` on, joined by the
    one stage ``A[k] -> B[k+1]`` (kept only if its torque is within bounds), gives trip times that fill
    the jump in steps of about one stage's time difference. Every ordered pair and every ``k`` is scored
    at once from prefix and suffix sums.
    """
    ds = tr.ds_m
    best_f, best = np.inf, None
    scores = [q.score for q in paths]
    for q, sc in zip(paths, scores, strict=True):
        if meets(q.time_s) and sc.sum() < best_f:
            best_f, best = float(sc.sum()), (q.v, q.coast)
    pre = [(np.concatenate([[0.0], np.cumsum(ds / q.v[:-1])]), np.concatenate([[0.0], np.cumsum(sc)]))
           for q, sc in zip(paths, scores, strict=True)]
    suf = [(np.concatenate([np.cumsum((ds / q.v[:-1])[::-1])[::-1], [0.0]]),
            np.concatenate([np.cumsum(sc[::-1])[::-1], [0.0]])) for q, sc in zip(paths, scores, strict=True)]
    for ia, qa in enumerate(paths):
        for ib, qb in enumerate(paths):
            if ia == ib:
                continue
            t = pre[ia][0][1:] + suf[ib][0][1:]
            ok = meets(t)
            if not ok.any():
                continue
            torque = torque_for_step_nm(qa.v[:-1], qb.v[1:], tr.grade, tr.params, ds)
            ok &= (torque >= tr.torque_min_nm - _EPS_NM) & (torque <= tr.torque_max_at(qa.v[:-1]) + _EPS_NM)
            junction = tr.stage_fuel(qa.v[:-1], torque, tr.grade)
            if qb.pen is not None:
                junction = junction + qb.pen  # the junction arrives at B's point k + 1
            f = pre[ia][1][:-1] + junction + suf[ib][1][1:]
            f = np.where(ok, f, np.inf)
            k = int(np.argmin(f))
            if f[k] < best_f:
                best_f = float(f[k])
                v = np.concatenate([qa.v[:k + 1], qb.v[k + 1:]])
                coast = np.concatenate([qa.coast[:k], [False], qb.coast[k + 1:]])
                best = (v, coast)
    if best is None:
        return None
    return best[0], best[1], best_f


def _solve_lagrange(tr: _Transitions, bounds: DPBounds, grid: DPGrid, distance_m: float
                    ) -> tuple[np.ndarray, np.ndarray, float, int, float]:
    """Multiplier search. Returns speeds (P+1) [m/s], coasting flags (P), lambda [kg/s], DP passes and the
    dual value [kg].

    Notes
    -----
    The trip time ``T(lambda)`` is non-increasing. Each sweep evaluates ``lambda_batch`` multipliers in
    one vectorized backward pass: first 0 and a geometric ladder around the steady-cruise multiplier, then
    (after expanding if needed) points clustered around the secant root inside the bracket ``[lo, hi]``
    (``lo`` misses the target, ``hi`` meets it) until ``hi - lo <= lambda_rtol * hi`` or ``T(hi)`` is
    within 1e-6 of the target time. The jump of ``T`` left inside the
    bracket (whole flat stretches switch speed node at once) is filled by :func:`_path_splices`.
    Weak duality bounds what is left: a path with ``T <= T_target`` burns at least
    ``F(hi) - lambda_hi * (T_target - T(hi))`` when ``hi`` minimizes the Lagrangian exactly (grid
    transitions only); with coasting the interpolated successor values make it an estimate. With a soft band
    ``F`` includes the speed penalty, and the multipliers stop at ``soft_lambda_max_kg_per_s``: if the target
    is still missed there, the path of that multiplier is returned (it minimizes fuel, penalty and
    ``lambda_max * max(0, T - T_target)``), with a nan dual value.
    """
    t_max = distance_m / bounds.v_avg_target_mps
    t_min = distance_m / bounds.v_avg_max_mps
    n_l = grid.lambda_batch
    passes = 0
    evaluated: list[_LagrangePoint] = []

    def sweep(lams: np.ndarray) -> list[_LagrangePoint]:
        nonlocal passes
        passes += 1
        values, policy = _lagrange_values(tr, lams)
        if values[0, 0, tr.i0] >= _BIG / 2:
            raise (DPInfeasibleError if tr.soft else _BandInfeasible)(
                "no feasible speed profile: the torque and speed bounds cannot be met over the whole road")
        n_l = lams.size
        v, fuel, coast, _ = _rollout(tr, values, policy, np.full(n_l, tr.v[tr.i0]), 0, np.arange(n_l))
        times = tr.ds_m * np.sum(1.0 / v[:, :-1], axis=1)
        pen = tr.arrival_penalty(v) if tr.soft else [None] * n_l
        new = [_LagrangePoint(abs(float(lam)), v[n], fuel[n], coast[n], float(times[n]), pen[n])
               for n, lam in enumerate(lams)]
        evaluated.extend(new)
        return new

    # A soft band makes the terminal target soft too: the multiplier stops at a price of time.
    lam_cap = grid.soft_lambda_max_kg_per_s if tr.soft else grid.lambda_max_kg_per_s
    lam0 = max(abs(_steady_lambda(tr.params, bounds.v_avg_target_mps)), 1e-6)
    ladder = np.concatenate([[0.0], lam0 * np.geomspace(1.0 / 3.0, 3.0, n_l - 1)])
    if tr.soft:
        ladder = np.unique(np.minimum(ladder, lam_cap))
    pts = sweep(ladder)
    t0 = pts[0].time_s
    if t_min - 1e-9 <= t0 <= t_max + 1e-9:
        return pts[0].v, pts[0].coast, 0.0, passes, float(pts[0].score.sum())
    # Too slow: search lambda > 0; too fast: lambda < 0 (a reward on time).
    sign = 1.0 if t0 > t_max else -1.0
    if sign < 0:
        pts = sweep(-ladder)

    def meets(t: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t)
        return t <= t_max + 1e-9 if sign > 0 else t >= t_min - 1e-9

    def bracket(points: list[_LagrangePoint], fail: _LagrangePoint) -> tuple[_LagrangePoint, _LagrangePoint | None]:
        ok = [bool(meets(q.time_s)) for q in points]
        if not any(ok):
            return points[-1], None
        first = ok.index(True)
        return (points[first - 1] if first > 0 else fail), points[first]

    fail, meet = bracket(pts, pts[0])
    while meet is None:
        if tr.soft and fail.lam >= lam_cap * (1.0 - 1e-12):
            return fail.v, fail.coast, sign * fail.lam, passes, float("nan")
        if fail.lam >= lam_cap:
            side = "target" if sign > 0 else "maximum"
            v_best = distance_m / fail.time_s
            raise DPInfeasibleError(
                f"terminal average speed {side} cannot be met: with lambda = {sign * fail.lam:.3g} kg/s the "
                f"average speed is {v_best:.3f} m/s, needed "
                + (f">= {bounds.v_avg_target_mps}" if sign > 0 else f"<= {bounds.v_avg_max_mps}")
                + " m/s (widen the speed or torque bounds)")
        lams = fail.lam * np.geomspace(4.0, 4.0**n_l, n_l)
        if tr.soft:
            lams = np.unique(np.minimum(lams, lam_cap))
        fail, meet = bracket(sweep(sign * lams), fail)
    t_goal = t_max if sign > 0 else t_min
    while (meet.lam - fail.lam > grid.lambda_rtol * meet.lam + _LAMBDA_ATOL
           and abs(meet.time_s - t_goal) > 1e-6 * t_goal and passes < _MAX_SWEEPS):
        # Cluster the next multipliers around the secant root of T(lambda) inside the bracket.
        width = meet.lam - fail.lam
        span = abs(fail.time_s - meet.time_s)
        frac = abs(fail.time_s - t_goal) / span if span > 0 else 0.5
        lams = fail.lam + width * (frac + 0.125 * np.linspace(-1.0, 1.0, n_l))
        lams = np.unique(np.clip(lams, fail.lam + 1e-3 * width, meet.lam - 1e-3 * width))
        new_fail, new_meet = bracket(sweep(sign * lams), fail)
        fail, meet = new_fail, (new_meet if new_meet is not None else meet)
    meet_time = meet.time_s
    slack = t_max - meet_time if sign > 0 else meet_time - t_min
    dual = float(meet.score.sum()) - meet.lam * max(slack, 0.0)
    # The paths of the multipliers nearest the root, spliced pairwise (fill the jump of T at the root).
    near = sorted(evaluated, key=lambda q: abs(q.lam - 0.5 * (fail.lam + meet.lam)))[:_N_SPLICE_PATHS]
    def in_band(t: np.ndarray | float) -> np.ndarray:
        # Both terminal average-speed bounds (8g): a splice must not overshoot the other side.
        t = np.asarray(t)
        return (t <= t_max + 1e-9) & (t >= t_min - 1e-9)

    found = _path_splices(tr, near, in_band)
    if found is None:
        raise _BandMissed(f"no Lagrange path (or splice) has its terminal average speed in "
                          f"[{bounds.v_avg_target_mps}, {bounds.v_avg_max_mps}] m/s")
    v, coast, _ = found
    return v, coast, sign * meet.lam, passes, dual


# ---------------------------------------------------------------------------------------------------
# Exact method: 2-D DP over V and the schedule lag tau
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class _LagSets:
    """Feasible lag intervals per stage and speed node, and the lag grid of each stage.

    Row ``(k, i)`` may take lags in ``[lo[k, i], hi[k, i]]`` (``feas[k, i]`` False: none; then ``lo = 0``,
    ``hi = -1`` so that every query fails). Lag node ``m`` sits at ``tau = m*h`` for every stage and row;
    the row keeps the nodes ``m_l .. m_r`` inside its interval and two ghost slots ``m_l - 1`` and
    ``m_r + 1`` whose values continue the linear interpolant to the exact interval ends (see
    :func:`_assemble`). Stage ``k`` stores the slots ``m0[k] .. m0[k] + n[k] - 1``.
    """

    lo: np.ndarray
    hi: np.ndarray
    feas: np.ndarray
    m_l: np.ndarray
    m_r: np.ndarray
    m0: np.ndarray
    n: np.ndarray
    h: float
    v_sched_mps: float
    delta: np.ndarray


def _lag_sets(tr: _Transitions, bounds: DPBounds, grid: DPGrid) -> _LagSets:
    """Feasible-lag intervals by a backward recursion of the reachable-set bounds (grid transitions)."""
    p, nv, ds, h = tr.n_stages, tr.n_v, tr.ds_m, grid.tau_step_s
    vs = bounds.v_avg_target_mps
    delta = tr.dt_s - ds / vs
    s = np.arange(p + 1) * ds
    # Per-step average-speed bounds (8d) as lag bounds; tau_0 = 0 (t = S = 0).
    g_lo = s * (1.0 / bounds.v_avg_max_mps - 1.0 / vs)
    g_hi = s * (1.0 / bounds.v_avg_min_mps - 1.0 / vs)
    g_hi[-1] = min(g_hi[-1], 0.0)  # terminal target (8g)
    # Forward-reachable lags: tau_1 = delta(Vi), then at most one extreme delta per stage.
    k = np.arange(p + 1)
    r_lo = np.where(k == 0, 0.0, delta[tr.i0] + (k - 1) * delta.min())
    r_hi = np.where(k == 0, 0.0, delta[tr.i0] + (k - 1) * delta.max())
    g_lo = np.maximum.reduce([g_lo, r_lo, np.full(p + 1, -grid.lag_window_s)])
    g_hi = np.minimum.reduce([g_hi, r_hi, np.full(p + 1, grid.lag_window_s)])
    lo = np.empty((p + 1, nv))
    hi = np.empty((p + 1, nv))
    lo[p], hi[p] = g_lo[p], np.where(tr.final_ok, g_hi[p], -np.inf)
    for kk in range(p - 1, -1, -1):
        fin = np.isfinite(tr.cost[kk])
        ok1 = lo[kk + 1] <= hi[kk + 1] + _EPS_S
        hv, pad = _band_view(np.where(ok1, hi[kk + 1], -np.inf), tr.n_band, -np.inf)
        lv, _ = _band_view(np.where(ok1, lo[kk + 1], np.inf), tr.n_band, np.inf)
        s0 = pad + int(tr.d_lo[kk])
        nxt_hi = np.where(fin, hv[s0:s0 + nv], -np.inf).max(axis=1)
        nxt_lo = np.where(fin, lv[s0:s0 + nv], np.inf).min(axis=1)
        hi[kk] = np.minimum(g_hi[kk], nxt_hi - delta)
        lo[kk] = np.maximum(g_lo[kk], nxt_lo - delta)
    feas = hi - lo >= -_EPS_S
    hi = np.where(feas, np.maximum(hi, lo), -1.0)
    lo = np.where(feas, lo, 0.0)
    m_l = np.where(feas, np.ceil(lo / h - 1e-9), 0).astype(np.int64)
    m_r = np.where(feas, np.floor(hi / h + 1e-9), 0).astype(np.int64)
    m0 = np.where(feas, m_l - 1, np.iinfo(np.int64).max).min(axis=1)
    m1 = np.where(feas, m_r + 1, np.iinfo(np.int64).min).max(axis=1)
    none = ~feas.any(axis=1)
    m0 = np.where(none, 0, m0)
    m1 = np.where(none, 1, m1)
    return _LagSets(lo=lo, hi=hi, feas=feas, m_l=m_l, m_r=m_r, m0=m0, n=m1 - m0 + 1, h=h, v_sched_mps=vs,
                    delta=delta)


def _assemble(ls: _LagSets, k: int, nodes: np.ndarray, v_lo: np.ndarray, v_hi: np.ndarray) -> np.ndarray:
    """Stored value array of stage ``k`` from the values at its lag nodes and at the interval ends.

    Slots outside a row's ``m_l - 1 .. m_r + 1`` hold the infeasible marker. The ghost slot below
    ``m_l`` gets the value that makes linear interpolation between it and node ``m_l`` pass through
    ``(lo, v_lo)`` (likewise above ``m_r``), so uniform interpolation on the global grid is exact at the
    feasibility boundary and never mixes in values from outside it.
    """
    h, m0 = ls.h, int(ls.m0[k])
    feas, lo, hi, m_l, m_r = ls.feas[k], ls.lo[k], ls.hi[k], ls.m_l[k], ls.m_r[k]
    cols = m0 + np.arange(nodes.shape[1])[None, :]
    out = np.where(feas[:, None] & (cols >= m_l[:, None]) & (cols <= m_r[:, None]), nodes, _BIG)
    rows = np.arange(out.shape[0])

    def ghost(v_node: np.ndarray, v_end: np.ndarray, gap: np.ndarray) -> np.ndarray:
        bad = (v_node >= _BIG / 2) | (v_end >= _BIG / 2)
        far = gap > 1e-6 * h
        g = np.where(far, v_node + (v_end - v_node) * h / np.where(far, gap, 1.0), v_node)
        return np.where(bad, _BIG, g)

    inner = feas & (m_l <= m_r)
    r = rows[inner]
    if r.size:
        cl, cr = m_l[r] - m0, m_r[r] - m0
        out[r, cl - 1] = ghost(out[r, cl], v_lo[r], m_l[r] * h - lo[r])
        out[r, cr + 1] = ghost(out[r, cr], v_hi[r], hi[r] - m_r[r] * h)
    # An interval inside one cell: both slots of the cell carry the line through its two ends.
    r = rows[feas & (m_l > m_r)]
    if r.size:
        width = hi[r] - lo[r]
        far = width > 1e-6 * h
        slope = np.where(far, (v_hi[r] - v_lo[r]) / np.where(far, width, 1.0), 0.0)
        bad = (v_lo[r] >= _BIG / 2) | (v_hi[r] >= _BIG / 2)
        out[r, m_r[r] - m0] = np.where(bad, _BIG, v_lo[r] + slope * (m_r[r] * h - lo[r]))
        out[r, m_l[r] - m0] = np.where(bad, _BIG, v_lo[r] + slope * (m_l[r] * h - lo[r]))
    return out


def _terminal_values(tr: _Transitions, ls: _LagSets, p: int) -> np.ndarray:
    nv, n = ls.feas.shape[1], int(ls.n[p])
    if tr.soft:
        pen = tr.pen_final
        return _assemble(ls, p, np.repeat(pen[:, None], n, axis=1), pen, pen)
    zero = np.zeros(nv)
    return _assemble(ls, p, np.zeros((nv, n)), zero, zero)


def _exact_stage(tr: _Transitions, ls: _LagSets, k: int, j_next: np.ndarray) -> np.ndarray:
    """Stored value array of stage ``k`` ``(n_v, n[k])`` from that of stage ``k + 1`` (Bellman step).

    ``J_k(i, tau) = min_j cost_k(i, j) + J_{k+1}(j, tau + delta_i)`` at the lag nodes and interval ends
    of every row, over the grid successors ``j`` and the coasting successor (bilinear in speed and lag).
    ``J_{k+1}`` is interpolated linearly on the global lag grid; a lag outside the interval of ``j``
    makes ``j`` infeasible.
    """
    h = ls.h
    n0, n1 = int(ls.n[k]), int(ls.n[k + 1])
    m0_0, m0_1 = int(ls.m0[k]), int(ls.m0[k + 1])
    feas0 = ls.feas[k]
    lo1, hi1 = ls.lo[k + 1] - _EPS_S, ls.hi[k + 1] + _EPS_S
    # Query lags after this stage: [lo, nodes m0..m0+n0-1, hi] of each row plus its lag increment.
    s = np.empty((tr.n_v, n0 + 2))
    s[:, 0] = ls.lo[k]
    s[:, 1:-1] = (m0_0 + np.arange(n0)) * h
    s[:, -1] = ls.hi[k]
    s += ls.delta[:, None]
    # One global grid for every successor: the weights depend on the query only, not on the successor.
    x = s / h - m0_1
    np.clip(x, 0.0, n1 - 1, out=x)
    idx = np.minimum(x.astype(np.intp), n1 - 2)
    w = x - idx
    cost = tr.cost[k]
    fin = np.isfinite(cost) & feas0[:, None]
    jf = j_next.ravel()
    out = np.full(s.shape, np.inf)
    d0 = int(tr.d_lo[k])
    for b in range(tr.n_band):
        rows = np.flatnonzero(fin[:, b])
        if rows.size == 0:
            continue
        if rows[-1] - rows[0] + 1 == rows.size:
            rows = slice(int(rows[0]), int(rows[-1]) + 1)  # the usual contiguous case: views, not copies
            nxt = np.arange(rows.start + d0 + b, rows.stop + d0 + b)
        else:
            nxt = rows + (d0 + b)
        sr = s[rows]
        bad = sr < lo1[nxt][:, None]
        bad |= sr > hi1[nxt][:, None]
        flat = idx[rows] + (nxt * n1)[:, None]
        a0 = jf.take(flat)
        flat += 1
        val = jf.take(flat)
        val -= a0
        val *= w[rows]
        val += a0
        val += cost[rows, b][:, None]
        val[bad] = np.inf
        if isinstance(rows, slice):
            np.minimum(out[rows], val, out=out[rows])
        else:
            out[rows] = np.minimum(out[rows], val)
    rows = np.flatnonzero((tr.coast_j[k] >= 0) & feas0)
    if rows.size:
        jl = tr.coast_j[k, rows]
        a = tr.coast_w[k, rows][:, None]
        sr = s[rows]
        bad = (sr < lo1[jl][:, None]) | (sr > hi1[jl][:, None])
        bad |= ((sr < lo1[jl + 1][:, None]) | (sr > hi1[jl + 1][:, None])) & (a > 1e-12)
        flat = idx[rows] + (jl * n1)[:, None]
        wr = w[rows]
        v_lo = jf.take(flat)
        v_lo += wr * (jf.take(flat + 1) - v_lo)
        flat += n1
        v_up = jf.take(flat)
        v_up += wr * (jf.take(flat + 1) - v_up)
        val = v_lo + a * (v_up - v_lo)  # coasting burns no fuel (T = 0 is cut off)
        val[bad] = np.inf
        out[rows] = np.minimum(out[rows], val)
    if tr.soft:
        out += tr.pen[:, None]  # the penalty of point k, paid on leaving it (the same for every move)
    np.minimum(out, _BIG, out=out)
    return _assemble(ls, k, out[:, 1:-1], out[:, 0], out[:, -1])


def _interp_rows(j_next: np.ndarray, ls: _LagSets, k1: int, rows: np.ndarray, s: float
                 ) -> tuple[np.ndarray, np.ndarray, int]:
    """Values of rows ``rows`` of stage ``k1`` at lag ``s`` [s], whether ``s`` is in their interval, and
    the lower slot used."""
    n1 = int(ls.n[k1])
    inside = (s >= ls.lo[k1, rows] - _EPS_S) & (s <= ls.hi[k1, rows] + _EPS_S)
    x = min(max(s / ls.h - int(ls.m0[k1]), 0.0), n1 - 1.0)
    idx = min(int(x), n1 - 2)
    w = x - idx
    a0 = j_next[rows, idx]
    a1 = j_next[rows, idx + 1]
    return a0 + w * (a1 - a0), inside, idx


def _exact_step(tr: _Transitions, ls: _LagSets, k: int, v_mps: float, tau_s: float, j_next: np.ndarray
                ) -> tuple[float, float, bool, bool]:
    """Best move over stage ``k`` from the continuous state ``(v_mps, tau_s)``.

    Returns the next speed [m/s], the next lag [s], whether the move is the coast and whether a fallback
    was needed.
    """
    s = tau_s + tr.ds_m / v_mps - tr.ds_m / ls.v_sched_mps
    j, fuel = tr.candidates(k, np.array([v_mps]))
    j, fuel = j[0], fuel[0]
    val, inside, _ = _interp_rows(j_next, ls, k + 1, j, s)
    tot = np.where(inside & np.isfinite(fuel), fuel + val, np.inf)
    m = int(np.argmin(tot))
    best = tot[m]
    if tr.coast:
        vc, jl, a, ok = tr.coast_landing(k, np.array([v_mps]))
        if ok[0]:
            rows = np.array([jl[0], jl[0] + 1])
            cv, cin, _ = _interp_rows(j_next, ls, k + 1, rows, s)
            c_ok = cin[0] and (cin[1] or a[0] <= 1e-12)
            c_val = cv[0] + a[0] * (cv[1] - cv[0])
            if c_ok and c_val < best:
                lo = max(ls.lo[k + 1, rows[0]], ls.lo[k + 1, rows[1]]) if a[0] > 1e-12 else ls.lo[k + 1, rows[0]]
                hi = min(ls.hi[k + 1, rows[0]], ls.hi[k + 1, rows[1]]) if a[0] > 1e-12 else ls.hi[k + 1, rows[0]]
                return float(vc[0]), float(np.clip(s, lo, hi)), True, False
    fallback = not best < _BIG / 2
    if fallback:
        ok = inside & np.isfinite(fuel)
        if not ok.any():
            raise DPInfeasibleError(f"exact DP forward pass left the feasible set at stage {k}")
        m = int(np.argmax(ok))
    jm = int(j[m])
    return float(tr.v[jm]), float(np.clip(s, ls.lo[k + 1, jm], ls.hi[k + 1, jm])), False, fallback


def _solve_exact(tr: _Transitions, bounds: DPBounds, grid: DPGrid
                 ) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """2-D DP over speed and lag. Returns speeds (P+1) [m/s], coasting flags (P), the implied multiplier
    [kg/s] and run figures."""
    ls = _lag_sets(tr, bounds, grid)
    p, nv = tr.n_stages, tr.n_v
    i0 = tr.i0
    if not (ls.feas[0, i0] and ls.lo[0, i0] - _EPS_S <= 0.0 <= ls.hi[0, i0] + _EPS_S):
        if not tr.soft and _lagrange_values(tr, np.zeros(1))[0][0, 0, i0] >= _BIG / 2:
            # Not the lag bounds: no path keeps the speed band at all.
            raise _BandInfeasible("no feasible speed profile: the torque and speed bounds cannot be met over "
                                  "the whole road")
        raise DPInfeasibleError(
            "no feasible speed profile: from Vi the terminal average-speed target and the per-step "
            "average-speed bounds cannot all be met with the speed and torque bounds "
            f"(lag window +-{grid.lag_window_s} s)")
    stage_bytes = nv * ls.n * 8
    checkpoint = float(stage_bytes.sum()) / 2**20 > grid.memory_budget_mb
    seg = max(1, int(math.ceil(math.sqrt(p)))) if checkpoint else 1
    if checkpoint:
        need_mb = float(stage_bytes.max()) * (p // seg + seg + 2) / 2**20
        if need_mb > grid.memory_budget_mb:
            warnings.warn(f"exact DP needs about {need_mb:.0f} MB even with checkpoints (budget "
                          f"{grid.memory_budget_mb:.0f} MB); coarsen tau_step_s or lag_window_s", stacklevel=3)
    stored: dict[int, np.ndarray] = {}
    j_terminal = _terminal_values(tr, ls, p)
    jn = j_terminal
    for k in range(p - 1, -1, -1):
        jn = _exact_stage(tr, ls, k, jn)
        if not checkpoint or k % seg == 0:
            stored[k] = jn
    passes = 1
    v0, _, _ = _interp_rows(stored[0], ls, 0, np.array([i0]), 0.0)
    if not v0[0] < _BIG / 2:
        raise DPInfeasibleError("no feasible speed profile for the exact DP (the value at Vi is infeasible)")

    def value(k: int) -> np.ndarray:
        return j_terminal if k == p else stored[k]

    v = np.empty(p + 1)
    v[0] = tr.v[i0]
    coast = np.zeros(p, dtype=bool)
    tau = 0.0
    fallbacks = 0
    slopes = []
    seg_start = 0
    while seg_start < p:
        seg_end = min(seg_start + seg, p)
        if checkpoint:
            # Recompute the values of stages seg_start+1 .. seg_end-1 from the checkpoint at seg_end.
            jseg = value(seg_end)
            for k in range(seg_end - 1, seg_start, -1):
                jseg = _exact_stage(tr, ls, k, jseg)
                stored[k] = jseg
            if seg_end - seg_start > 1:
                passes = 2
        for k in range(seg_start, seg_end):
            jn = value(k + 1)
            v[k + 1], tau, coast[k], fb = _exact_step(tr, ls, k, float(v[k]), tau, jn)
            fallbacks += int(fb)
            if k + 1 < p:
                # Slope dJ/dtau of the nearest speed row at the new state: the implied multiplier.
                i = int(np.clip(round((v[k + 1] - tr.v[0]) / tr.v_step), 0, nv - 1))
                x = min(max(tau / ls.h - int(ls.m0[k + 1]), 0.0), ls.n[k + 1] - 1.0)
                idx = min(int(x), int(ls.n[k + 1]) - 2)
                a0, a1 = jn[i, idx], jn[i, idx + 1]
                if a0 < _BIG / 2 and a1 < _BIG / 2:
                    slopes.append((a1 - a0) / ls.h)
        if checkpoint:
            for k in range(seg_start + 1, seg_end):
                stored.pop(k, None)
        seg_start = seg_end
    lam = float(np.median(slopes)) if slopes else float("nan")
    info = {"n_tau_nodes_max": int(ls.n.max()), "passes": passes, "fallbacks": fallbacks,
            "storage": "checkpoint" if checkpoint else "all"}
    return v, coast, lam, info


# ---------------------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------------------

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
            v, coast, lam, passes, dual = _solve_lagrange(tr, bounds, grid, road.length_m)
            info = {"n_tau_nodes_max": 0, "passes": passes, "fallbacks": 0, "storage": "values"}
        except _BandMissed as exc:
            # Degenerate problems (e.g. fuel-free descents, where T(lambda) jumps across the whole band)
            # can leave the band between two multipliers: solve the constraint directly instead.
            fallback = f"exact ({exc})"
            method = "exact"
            warnings.warn(f"lagrange DP on {road.name!r}: {exc}; fell back to method='exact'",
                          DPFallbackWarning, stacklevel=4)
    if method == "exact":
        v, coast, lam, info = _solve_exact(tr, bounds, grid)
        dual = float("nan")
    # A coasting stage has T = 0 exactly; recomputing it from the speeds could land on T = 0+ and bill the
    # fuel map's cut-off step (eq. 2 jumps from 0 to about lambda0 + lambda1 V + lambda5 V^2 at T = 0+).
    torque = np.where(coast, 0.0, torque_for_step_nm(v[:-1], v[1:], road.grade, params, tr.ds_m))
    fuel = tr.stage_fuel(v[:-1], torque, road.grade)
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
    for arr in (pos, v, v_avg, t, torque, fuel, gear):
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
        speed_penalty_kg=penalty, avg_speed_shortfall_mps=shortfall)


def _solve(road: Road, v_ref_mps: float, params: VehicleParams, bounds: DPBounds, method: str, grid: DPGrid,
           tr: _Transitions | None = None) -> tuple[DPSolution, _Transitions]:
    """Solve on ``tr`` (built if None); in ``"auto"`` mode a hard band without a path is solved again soft.
    Returns the solution and the transitions it used."""
    t0 = time.perf_counter()
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    bounds.check_reference(v_ref_mps)
    if tr is None:
        tr = _initial_transitions(road, params, bounds, grid)
    try:
        return _solve_on(road, v_ref_mps, bounds, method, grid, tr, t0), tr
    except _BandInfeasible:
        if grid.soft_speed_band != "auto" or tr.soft:
            raise
    tr = _build_transitions(road, params, bounds, grid, soft=True)
    return _solve_on(road, v_ref_mps, bounds, method, grid, tr, t0), tr


def solve_dp(road: Road, v_ref_mps: float, params: VehicleParams = FORD_ESCAPE_2015,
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
    bounds = DPBounds.around(v_ref_mps) if bounds is None else bounds
    grid = DPGrid() if grid is None else grid
    return _solve(road, v_ref_mps, params, bounds, method, grid)[0]


def dp_frontier(road: Road, v_ref_mps: float, target_avg_speeds_mps: np.ndarray | list[float],
                params: VehicleParams = FORD_ESCAPE_2015, bounds: DPBounds | None = None,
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
    bounds = DPBounds.around(v_ref_mps) if bounds is None else bounds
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

