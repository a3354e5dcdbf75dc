"""What the DP is asked and what it answers: its options, results and errors.

:class:`DPBounds` (the problem's bounds, eq. 8c-i) and :class:`DPGrid` (discretization and solver options)
state a problem; :class:`DPSolution` and :class:`DPFrontier` hold the answers of
:func:`~ecocruise.optimal.solve_dp` and :func:`~ecocruise.optimal.dp_frontier`, with the bound activity of
:class:`DPActiveBounds`; the errors and warnings are those the solvers raise and issue. They are kept apart
from the solvers (:mod:`ecocruise.optimal`, :mod:`ecocruise.optimal`, :mod:`ecocruise.optimal`)
because every caller of the DP handles them while only the solvers need the numerics. The methods and the
discretization are described in :mod:`ecocruise.optimal`, which re-exports every public name here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..model import l_per_100km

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
]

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
        engine's cut point (its motoring torque at the wheel) the friction brakes act; a ``T <= 0`` burns the
        least fuel over the driveline modes (:func:`~ecocruise.model.least_fuel_rate_kg_h`). A cut point
        below ``torque_min_nm`` leaves out the in-gear coast move.
        ``torque_max_nm = None``: the powertrain's capability at the stage's start speed, ``T6_max(V)``
        (:func:`~ecocruise.model.max_tractive_torque_6th_nm`; the engine's 249.5 Nm peak with
        ``DPGrid(gear_model="sixth")``). A number caps that: the bound is ``min(torque_max_nm, T6_max(V))``.
    cap_below_band
        True (default): the cap holds at every speed. False: below ``v_min_mps`` the bound is ``T6_max(V)``
        alone, as the eco MPC plans there (:attr:`~ecocruise.control.EcoSettings.climb_torque`): a vehicle that a
        climb forces out of its band (a loaded truck on 4 %) pulls with what its lower gears give at that speed,
        where the band's cap would let it slow to a stall.
    v_init_mps
        Initial speed and average speed ``Vi`` (8h-i) [m/s].
    v_avg_target_mps
        Terminal average-speed target, the lower bound of (8g) [m/s] (the paper's ``Vref``).
    v_final_min_mps, v_final_max_mps
        Optional tighter bounds on the terminal speed ``V(P)`` [m/s]; None gives the paper's (8f),
        ``[v_min_mps, v_max_mps]``. ``v_final_min_mps = Vi`` stops the optimum from spending the kinetic
        energy of the start (a fair comparison with a controller that ends at its set point).
    arrival_min_s
        Optional earliest arrival time at each grid point ``k = 0..P`` [s] (``-inf``: free), the same constraint
        as the eco MPC's behind a lead (``t(s) >= T_lead(s + d0) + t_gap``,
        :func:`ecocruise.model.lead_arrival_min_s`): the clairvoyant optimum behind a known lead. Only the
        exact method enforces it (it is a per-stage bound on its lag state).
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
    cap_below_band: bool = True
    arrival_min_s: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.arrival_min_s is not None:
            arr = tuple(float(x) for x in self.arrival_min_s)
            if not arr or any(math.isnan(x) or x == math.inf for x in arr):
                raise ValueError("arrival_min_s must be times [s] (or -inf where free), one per grid point")
            object.__setattr__(self, "arrival_min_s", arr)
        if not isinstance(self.cap_below_band, bool):
            raise ValueError(f"cap_below_band must be a bool, got {self.cap_below_band!r}")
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
               v_final_max_mps: float | None = None, cap_below_band: bool = True) -> DPBounds:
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
                   v_final_min_mps=v_final_min_mps, v_final_max_mps=v_final_max_mps, cap_below_band=cap_below_band)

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
        Also offer, from every state, the coast moves, which end between speed nodes (their successor value
        interpolated linearly in speed): in gear with the injection cut (``T`` the cut point, zero fuel) and,
        where the vehicle may, neutral (``T = 0``, idle fuel); with the ideal coast model the one free coast
        at ``T = 0``. Without them a coast must round to a node, by braking (lost kinetic energy) or a little
        torque (fuel of the bridge, or idle), which costs an error of first order in ``v_step_mps``.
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
        model (eq. 2 everywhere, 249.5 Nm bound). See the notes of :mod:`ecocruise.optimal`.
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
        coast move (see :attr:`modes`), whose end speed lies between nodes.
    v_avg_mps
        Average speed ``S(k)/t(k)``, ``P + 1`` values [m/s]; ``v_avg_mps[0] = Vi`` (eq. 8i).
    time_s
        Cumulative time at the grid points, ``P + 1`` values starting at 0 [s] (eq. 8b).
    torque_nm
        Engine torque of each stage, ``P`` values [Nm], 6th-gear-equivalent at the wheel (brakes included): from
        the discrete dynamics (eq. 8a inverted), or a coast move's exactly (the cut point
        :func:`~ecocruise.model.cut_torque_6th_nm` in gear, 0 in neutral).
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
        speed on the stage's grade (``"climb"``) or :func:`~ecocruise.model.gear_for_force` of the torque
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
    modes
        Driveline mode of each stage, ``P`` values (int8 :class:`~ecocruise.model.DriveMode`): ``CUT`` or
        ``NEUTRAL`` for a coast move (torque exactly the cut point, or 0), and for a grid move the mode
        :func:`~ecocruise.model.least_fuel_rate_kg_h` bills its torque in (``CUT`` with the brakes at or below
        the cut point, ``NEUTRAL`` with the brakes or ``DRIVE`` on the bridge between it and 0, ``DRIVE`` above
        0). A controller replaying the plan commands this mode with :attr:`torque_nm`.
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
    modes: np.ndarray

    @property
    def coasting(self) -> np.ndarray:
        """Stages without engine drive, ``P`` booleans: mode ``CUT`` or ``NEUTRAL`` (then ``T <= 0``; the
        friction brakes may add to the coast)."""
        return self.modes != 0  # DriveMode.DRIVE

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
