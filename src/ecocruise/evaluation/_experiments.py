"""The paper's experiments: building controllers from the offline pipeline, and the evaluation grid.

This is the layer that chains the modules (DP -> inverse optimization -> PT-MPC; tuner -> AT-MPC) so that the
CLI and the report never compute anything of their own. The evaluation grid (roads x set points x
controllers x gamma sweep x PI line x plant frontier) is a list of independent tasks that runs on the same
executors as the training set (:func:`ecocruise.tuning.run_tasks`: a local process pool by default, a Dask
cluster with a scheduler address), with one progress bar; the comparison of the runs is
the accounting module's, the paper's claims the claims module's, and the settings live in the configuration module.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from ..control import ACC, ATMPC, LMPC, PI, PTMPC, Controller, DPReplay, MPCConfig, PIGains, SpacingPolicy
from ..model import FORD_ESCAPE_2015, Road, VehicleParams, mpg_us
from ..optimal import DPBounds, DPSolution, dp_frontier, solve_dp
from ..plant import PlantParams
from ..tuning import InverseResult, PretunedGamma, Progress, pretuned_gamma, run_tasks
from ._accounting import (
    PLANT_FRONTIER_TOLERANCE_PCT,
    Frontier,
    FrontierGap,
    PILine,
    fit_pi_line,
    saving_pct,
)
from ._cases import (
    FORMULATIONS,
)
from ._config import ReproduceConfig

__all__ = ["CONTROLLER_KINDS", "make_controller", "gamma_sweep", "ControllerRun", "RoadExperiment",
           "RESULT_COLUMNS", "frontier_targets", "evaluation_stretch", "check_case", "EvalCase", "expand_cases",
           "evaluate_grid", "evaluate_road"]

#: Controller names accepted by :func:`make_controller` and the CLI.
CONTROLLER_KINDS = ("pi", "acc", "lmpc", "dp", "ptmpc", "atmpc")
#: The grid's run kinds in the eco formulation -> (controller kind, average-speed feedback).
_ECO_KINDS = {"eco": ("lmpc", True), "eco_lmpc": ("lmpc", False), "eco_ptmpc": ("ptmpc", True),
              "eco_atmpc": ("atmpc", True)}


def make_controller(kind: str, road: Road, v_ref_mps: float, params: VehicleParams = FORD_ESCAPE_2015,
                    gamma: float | None = 0.003, mpc_config: MPCConfig | None = None,
                    pretuned: PretunedGamma | None = None, tuner=None,  # noqa: ANN001
                    dp: DPSolution | None = None, formulation: str = "paper",
                    speed_feedback: bool | None = None, pi_gains: PIGains | None = None,
                    spacing: SpacingPolicy | None = None) -> Controller:
    """Build a controller by name (see :data:`CONTROLLER_KINDS`) in an MPC formulation (:data:`FORMULATIONS`).

    Parameters
    ----------
    kind : "pi", "acc" (the PI with a constant-time-gap ACC over it: the baseline follower), "lmpc" (a fixed
        weight), "dp" (DP replay, compensating the engine's torque lag), "ptmpc" (the weight from inverse
        optimization of the DP of this road), "atmpc" (the weight from ``tuner``)
    road, v_ref_mps : road and set point [m/s]
    gamma : the fixed weight of "lmpc": the paper's gamma, or the eco formulation's price of time lambda
        [kg/s] (None: the nominal lambda0(Vref) at which steady cruise is optimal)
    pretuned : DP + inverse result to reuse for "ptmpc" (computed if None), and for "dp" without ``dp``
    dp : the DP optimum that "dp" replays (default: ``pretuned``'s, else solved with the vehicle's own bounds)
    formulation : "paper" (the paper's LMPC, reproducible as published) or "eco" (fuel per distance with the
        cut-off, a price of time, the coast rule and the average-speed feedback)
    speed_feedback : eco only: the average-speed trim of lambda on (default) or off
    spacing : the time gap behind a lead: the policy of "acc" (None: :class:`~ecocruise.control.SpacingPolicy`)
        and of the eco MPCs, whose plan keeps it (None: blind to leads; the paper's LMPC never sees it)
    pi_gains : the gains of "pi" and of the cruise PI of "acc" (None:
        :meth:`PIGains.for_vehicle <ecocruise.control.PIGains.for_vehicle>` of ``params``, no brake offset)
    """
    if kind not in CONTROLLER_KINDS:
        raise ValueError(f"unknown controller {kind!r}; choose from {', '.join(CONTROLLER_KINDS)}")
    if formulation not in FORMULATIONS:
        raise ValueError(f"unknown MPC formulation {formulation!r}; choose from {', '.join(FORMULATIONS)}")
    if kind == "pi":
        return PI(gains=pi_gains, params=params)
    if kind == "acc":
        return ACC(params=params, pi_gains=pi_gains, policy=SpacingPolicy() if spacing is None else spacing)
    if kind == "dp":
        sol = dp if dp is not None else (pretuned.dp if pretuned is not None else solve_dp(road, v_ref_mps, params))
        # The replay compensates the engine's torque lag (a feed-forward), so that the plant drives the plan.
        return DPReplay(sol.torque_nm, lag_s=params.powertrain.torque_time_constant_s, modes=sol.modes,
                        reengage_s=params.powertrain.neutral_reengage_s)
    if formulation == "eco":
        from ..control import EcoATMPC, EcoLMPC, EcoPTMPC

        if kind == "lmpc":
            return EcoLMPC(gamma, params=params, config=mpc_config, speed_feedback=speed_feedback, spacing=spacing)
        if kind == "atmpc":
            if tuner is None:
                raise ValueError("AT-MPC in eco form needs a trained lambda tuner")
            return EcoATMPC(tuner, params=params, config=mpc_config, speed_feedback=speed_feedback,
                            spacing=spacing)
        from ..tuning import pretuned_weight

        pre = pretuned if pretuned is not None else pretuned_weight(road, v_ref_mps, params, mpc_config, "eco")
        return EcoPTMPC(np.asarray(pre.inverse.weight), params=params, config=mpc_config,
                        speed_feedback=speed_feedback, spacing=spacing)
    if kind == "lmpc":
        return LMPC(0.003 if gamma is None else gamma, params=params, config=mpc_config)
    if kind == "atmpc":
        if tuner is None:
            raise ValueError("AT-MPC needs a trained tuner (see 'ecocruise train')")
        return ATMPC(tuner, params=params, config=mpc_config)
    pre = pretuned if pretuned is not None else pretuned_gamma(road, v_ref_mps, params, mpc_config)
    return PTMPC(np.asarray(pre.inverse.gamma), params=params, config=mpc_config)


# ===================================================================================================
# The evaluation grid of ``reproduce`` (:mod:`ecocruise.evaluation`)
# ===================================================================================================

def gamma_sweep(inverse: InverseResult, n: int, percentiles: tuple[float, float] = (5.0, 95.0)) -> np.ndarray:
    """``n`` fixed LMPC weights, log-spaced over the spread of the nonzero gammas of an inverse optimization.

    The bounds are the ``percentiles`` of the nonzero gammas of the full windows (a gamma of exactly 0 is
    where the bound on it is active, and a log sweep cannot include it). Without any nonzero gamma the
    sweep spans one decade either side of the paper's 0.003.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    lo_q, hi_q = percentiles
    if not 0.0 <= lo_q < hi_q <= 100.0:
        raise ValueError(f"percentiles must satisfy 0 <= low < high <= 100, got {percentiles}")
    g = np.asarray(inverse.gamma)[inverse.valid]
    g = g[np.isfinite(g) & (g > 0)]
    if g.size == 0:
        lo, hi = 3e-4, 3e-2
    else:
        lo, hi = float(np.percentile(g, lo_q)), float(np.percentile(g, hi_q))
        if hi <= lo * 1.01:  # a degenerate spread still gets a sweep: a factor of 10 around it
            lo, hi = lo / np.sqrt(10.0), lo * np.sqrt(10.0)
    return np.geomspace(lo, hi, n) if n > 1 else np.array([float(np.sqrt(lo * hi))])


@dataclass(frozen=True, eq=False)
class ControllerRun:
    """One controller on one road at one set point: its closed-loop run and how it compares.

    Attributes
    ----------
    road, label, kind : road name, controller label ("PI", "DP", "LMPC(gamma=...)", "PT-MPC", "AT-MPC") and
        kind (:data:`CONTROLLER_KINDS`)
    v_ref_mps : the set point [m/s]
    gamma : the fixed weight of an LMPC: gamma (paper), lambda [kg/s] (eco sweep); nan otherwise
    sim : the :class:`~ecocruise.control.SimResult` (None if the run raised; see ``error``)
    gap : kinetic-energy-corrected fuel above the *plant* frontier at the run's own average speed
    model_gap : the same against the DP's model frontier
    saving_vs_pi_pct : ``100*(fuel_PI - fuel)/fuel_PI``, raw fuel as run [%]
    saving_vs_pi_equal_speed_pct : ``100 * (1 - fuel_ke_per_km / PI_line(v_avg))`` [%]: the saving against
        PI at the run's own average speed, on the plant (see :mod:`ecocruise.evaluation`)
    pi_line_extrapolated : the run's average speed lies outside the PI line's measured range
    avg_speed_diff_to_pi_mps : the run's average speed minus PI's at the same set point [m/s]
    error : the message of an exception that ended the run, else None
    """

    road: str
    label: str
    kind: str
    gamma: float
    sim: object | None
    gap: FrontierGap
    saving_vs_pi_pct: float
    saving_vs_pi_equal_speed_pct: float = math.nan
    model_gap: FrontierGap = FrontierGap(math.nan, math.nan, False)
    pi_line_extrapolated: bool = False
    avg_speed_diff_to_pi_mps: float = math.nan
    v_ref_mps: float = math.nan
    error: str | None = None

    @property
    def metrics(self):  # noqa: ANN201 - SimMetrics | None
        """The run's :class:`~ecocruise.control.SimMetrics` (None if it raised)."""
        return None if self.sim is None else self.sim.metrics

    @property
    def formulation(self) -> str:
        """The MPC formulation of the run: "paper", "eco", or "" for PI and the DP replay."""
        if self.kind in _ECO_KINDS:
            return "eco"
        return "paper" if self.kind in ("lmpc", "ptmpc", "atmpc") else ""

    @property
    def below_plant_frontier(self) -> bool:
        """The run lands more than :data:`~ecocruise.evaluation.PLANT_FRONTIER_TOLERANCE_PCT` below the plant
        frontier: a defect to investigate (the frontier is the optimum of the same plant's model), not a result."""
        return bool(math.isfinite(self.gap.gap_pct) and self.gap.gap_pct < -PLANT_FRONTIER_TOLERANCE_PCT)

    def row(self) -> dict[str, object]:
        """The run as one flat row of ``results.json`` / ``results.csv``."""
        m = self.metrics
        nan = math.nan

        def get(name: str) -> float:
            return nan if m is None else getattr(m, name)

        dist = get("distance_m")
        fke = get("fuel_ke_kg")
        return {"road": self.road, "v_ref_mps": self.v_ref_mps, "controller": self.label, "kind": self.kind,
                "formulation": self.formulation, "gamma": self.gamma, "distance_m": dist, "time_s": get("time_s"),
                "avg_speed_mps": get("avg_speed_mps"),
                "fuel_kg": get("fuel_kg"), "fuel_l_per_100km": get("fuel_l_per_100km"), "mpg": get("mpg"),
                "v_end_mps": get("v_end_mps"), "ke_correction_kg": get("ke_correction_kg"), "fuel_ke_kg": fke,
                "mpg_ke": nan if m is None else mpg_us(fke, dist),
                "saving_vs_pi_equal_speed_pct": self.saving_vs_pi_equal_speed_pct,
                "pi_line_extrapolated": self.pi_line_extrapolated,
                "avg_speed_diff_to_pi_mps": self.avg_speed_diff_to_pi_mps,
                "gap_to_plant_frontier_pct": self.gap.gap_pct, "gap_extrapolated": self.gap.extrapolated,
                "below_plant_frontier": self.below_plant_frontier,
                "gap_to_dp_frontier_pct": self.model_gap.gap_pct, "saving_vs_pi_pct": self.saving_vs_pi_pct,
                "gear_shifts": -1 if m is None else int(m.gear_shifts),
                "fuel_cut_time_s": get("fuel_cut_time_s"), "coast_entries": -1 if m is None else int(m.coast_entries),
                "neutral_time_s": get("neutral_time_s"), "drive_distance_m": get("drive_distance_m"),
                "cut_distance_m": get("cut_distance_m"), "neutral_distance_m": get("neutral_distance_m"),
                "mode_switches_per_km": get("mode_switches_per_km"), "brake_energy_j": get("brake_energy_j"),
                "solve_ms_median": get("solve_ms_median"), "solve_ms_p99": get("solve_ms_p99"),
                "step_ms_median": get("step_ms_median"), "step_ms_p99": get("step_ms_p99"),
                "solver_fallbacks": -1 if m is None else int(m.solver_fallbacks),
                "solver_failures": -1 if m is None else int(m.solver_failures),
                "speed_violation_max_mps": get("speed_violation_max_mps"),
                "runtime_s": nan if self.sim is None else float(self.sim.runtime_s),
                # Filled by reproduce --crosscheck fastsim (ReproduceResult.rows); nan without it.
                "fastsim_fuel_ke_kg": nan, "fastsim_saving_vs_pi_equal_speed_pct": nan,
                "error": self.error}


#: Columns of ``results.csv`` (the keys of :meth:`ControllerRun.row`).
RESULT_COLUMNS = (
    "road", "v_ref_mps", "controller", "kind", "formulation", "gamma", "distance_m", "time_s", "avg_speed_mps",
    "fuel_kg", "fuel_l_per_100km", "mpg", "v_end_mps", "ke_correction_kg", "fuel_ke_kg", "mpg_ke",
    "saving_vs_pi_equal_speed_pct", "pi_line_extrapolated", "avg_speed_diff_to_pi_mps", "gap_to_plant_frontier_pct",
    "gap_extrapolated", "below_plant_frontier", "gap_to_dp_frontier_pct", "saving_vs_pi_pct", "gear_shifts",
    "fuel_cut_time_s", "coast_entries", "neutral_time_s", "drive_distance_m", "cut_distance_m", "neutral_distance_m",
    "mode_switches_per_km", "brake_energy_j", "solve_ms_median", "solve_ms_p99", "step_ms_median", "step_ms_p99",
    "solver_fallbacks", "solver_failures", "speed_violation_max_mps", "runtime_s", "fastsim_fuel_ke_kg",
    "fastsim_saving_vs_pi_equal_speed_pct", "error")


@dataclass(frozen=True, eq=False)
class RoadExperiment:
    """Everything the evaluation grid computed on one road at one set point.

    Attributes
    ----------
    road : the road driven (cut to ``road_length_m`` in the quick run)
    v_ref_mps : set point [m/s]
    primary : whether this is the road's own (paper) set point; the claims use those
    evaluated : the stretch the metrics and the frontier cover (``road`` minus its last ``eval_margin_m``)
    frontier : the DP frontier on ``evaluated`` (terminal speed >= Vref), on the model and replayed on the
        plant, kinetic-energy corrected
    pi_line : PI's fuel_ke per km against average speed (None if too few PI runs finished)
    pretuned : DP over the whole road within the LMPC's torque bounds and gamma(k) by inverse optimization
        (PT-MPC); None where the paper's formulation was not evaluated
    pretuned_eco : the eco MPC's lambda(k) by inverse optimization (PT-Eco-MPC,
        :class:`~ecocruise.tuning.PretunedLambda`); None where the eco formulation was not evaluated
    dp : the vehicle's DP optimum over the whole road (its own torque range), replayed open loop ("DP")
    gammas : the fixed LMPC weights swept [-]
    predicted_gamma : the paper network's gamma at every segment of ``road`` [-] (nan without it)
    predicted_lambda_ratio : the eco network's ``lambda / lambda0`` at every segment of ``road`` [-] (nan
        without it)
    runs : PI, DP replay, each LMPC, PT-MPC, AT-MPC, and the eco runs
    pi_runs : PI at each of the PI line's set points (one of them is the "PI" run)
    timings_s : compute time of each stage on this road, summed over its tasks [s]
    warnings : warnings raised while computing (DP per-step bound reports, set-point extrapolation)
    """

    road: Road
    v_ref_mps: float
    evaluated: Road
    frontier: Frontier | None
    pretuned: PretunedGamma | None
    gammas: np.ndarray
    predicted_gamma: np.ndarray
    runs: tuple[ControllerRun, ...]
    timings_s: dict[str, float]
    warnings: tuple[str, ...] = ()
    primary: bool = True
    pi_line: PILine | None = None
    pi_runs: tuple[ControllerRun, ...] = ()
    dp: DPSolution | None = None
    predicted_lambda_ratio: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pretuned_eco: object | None = None

    @property
    def key(self) -> str:
        """``road@Vref``, e.g. ``rp1@30``: names the experiment in logs, tables and claims."""
        return f"{self.road.name}@{self.v_ref_mps:g}"

    def run(self, label: str) -> ControllerRun:
        """The run with this label (KeyError if none)."""
        for r in self.runs:
            if r.label == label:
                return r
        raise KeyError(f"no run {label!r} on {self.key} (have {', '.join(r.label for r in self.runs)})")

    @property
    def eco_sweep_runs(self) -> tuple[ControllerRun, ...]:
        """The eco MPC runs at a fixed price of time without the speed feedback, by increasing lambda."""
        return tuple(sorted((r for r in self.runs if r.kind == "eco_lmpc"), key=lambda r: r.gamma))

    @property
    def lmpc_runs(self) -> tuple[ControllerRun, ...]:
        """The fixed-gamma LMPC runs, by increasing gamma."""
        return tuple(sorted((r for r in self.runs if r.kind == "lmpc"), key=lambda r: r.gamma))

    @property
    def best_lmpc(self) -> ControllerRun | None:
        """The fixed-gamma LMPC with the largest equal-speed saving against PI (by the plant-frontier gap when
        no PI line is at hand; None if none finished)."""
        ok = [r for r in self.lmpc_runs if math.isfinite(r.saving_vs_pi_equal_speed_pct)]
        if ok:
            return max(ok, key=lambda r: r.saving_vs_pi_equal_speed_pct)
        ok = [r for r in self.lmpc_runs if math.isfinite(r.gap.gap_pct)]
        return min(ok, key=lambda r: r.gap.gap_pct) if ok else None

    @property
    def best_at_sweep_edge(self) -> bool:
        """Whether the best fixed gamma is the smallest or largest one swept (the optimum may lie beyond)."""
        best = self.best_lmpc
        runs = self.lmpc_runs
        return best is not None and len(runs) > 1 and best.gamma in (runs[0].gamma, runs[-1].gamma)

    def frontier_points(self) -> list[dict[str, float]]:
        """The frontier as rows (targets, model and plant average speed and fuel, consumption, economy)."""
        return [] if self.frontier is None else self.frontier.points(self.evaluated.length_m)

    def summary(self) -> dict[str, object]:
        """JSON-ready description of the experiment (without the per-controller rows)."""
        best = self.best_lmpc
        pre = self.pretuned
        return {"road": self.road.name, "key": self.key, "source": self.road.source, "v_ref_mps": self.v_ref_mps,
                "primary": self.primary, "length_m": self.road.length_m, "evaluated_m": self.evaluated.length_m,
                "frontier": self.frontier_points(),
                "plant_vs_model_frontier_max_pct": (math.nan if self.frontier is None else
                                                    float(np.nanmax(np.abs(self.frontier.plant_vs_model_pct),
                                                                    initial=math.nan))),
                "pi_line": None if self.pi_line is None else self.pi_line.summary(),
                "gammas": [float(g) for g in self.gammas],
                "best_lmpc_gamma": math.nan if best is None else best.gamma,
                "best_lmpc_at_sweep_edge": self.best_at_sweep_edge,
                "inverse": None if pre is None else pre.inverse.summary(),
                "dp_replay_source": None if self.dp is None else {"fuel_kg_model": self.dp.fuel_kg,
                                                                  "avg_speed_mps_model": self.dp.avg_speed_mps,
                                                                  "distance_m": self.dp.distance_m},
                "predicted_gamma_median": _median(self.predicted_gamma),
                "predicted_lambda_ratio_median": _median(self.predicted_lambda_ratio),
                "timings_s": dict(self.timings_s), "warnings": list(self.warnings)}


# ---------------------------------------------------------------------------------------------------
# One road
# ---------------------------------------------------------------------------------------------------

def _noop(message: str) -> None:
    pass


def _median(values: np.ndarray) -> float:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else math.nan


def frontier_targets(v_ref_mps: float, n: int, halfwidth_mps: float) -> np.ndarray:
    """``n`` target average speeds evenly spread over ``v_ref_mps +- halfwidth_mps`` [m/s]."""
    return np.linspace(v_ref_mps - halfwidth_mps, v_ref_mps + halfwidth_mps, n)


def evaluation_stretch(road: Road, eval_margin_m: float) -> Road:
    """The part of ``road`` every metric covers: all but its last ``eval_margin_m`` [m] (whole segments)."""
    n_eval = road.n_segments - int(round(eval_margin_m / road.ds_m))
    if n_eval < 2:
        raise ValueError(f"road {road.name!r} is {road.length_m:.0f} m long: it must be longer than the "
                         f"evaluation margin of {eval_margin_m:.0f} m plus two segments")
    return road.segment(0.0, n_eval * road.ds_m, name=f"{road.name}[0:{n_eval * road.ds_m:.0f}]")


def check_case(road: Road, v_ref_mps: float, config: ReproduceConfig | None = None) -> None:
    """Raise ``ValueError`` if ``road`` at ``v_ref_mps`` cannot go through :func:`~ecocruise.evaluation.reproduce`."""
    cfg = config if config is not None else ReproduceConfig()
    if not math.isfinite(v_ref_mps) or not 5.0 <= v_ref_mps <= 50.0:
        raise ValueError(f"v_ref for road {road.name!r} must be within 5..50 m/s, got {v_ref_mps}")
    mpc = cfg.mpc_config if cfg.mpc_config is not None else MPCConfig.for_vehicle(cfg.vehicle)
    if abs(road.ds_m - mpc.ds_m) > 1e-9 * mpc.ds_m:
        raise ValueError(f"road {road.name!r} has {road.ds_m:g} m segments; the MPC and the tuner use "
                         f"{mpc.ds_m:g} m")
    from ..tuning import N_PREVIEW

    need_m = cfg.eval_margin_m + mpc.horizon * road.ds_m
    if road.length_m < need_m - 1e-9 * need_m:
        raise ValueError(f"road {road.name!r} is {road.length_m:.0f} m long; reproduce needs at least {need_m:.0f} m "
                         f"(the {cfg.eval_margin_m:.0f} m evaluation margin plus one MPC horizon)")
    road.require_preview(max(mpc.horizon, N_PREVIEW))
    evaluation_stretch(road, cfg.eval_margin_m)


@dataclass(frozen=True)
class EvalCase:
    """One road at one set point of the evaluation grid.

    Attributes
    ----------
    road : the road (driven whole)
    v_ref_mps : set point [m/s]
    primary : the road's own (paper) set point, which the claims use
    """

    road: Road
    v_ref_mps: float
    primary: bool = True

    @property
    def key(self) -> str:
        """``road@Vref``."""
        return f"{self.road.name}@{self.v_ref_mps:g}"


def expand_cases(cases: list[tuple[Road, float]], set_points_mps: tuple[float, ...] = ()) -> list[EvalCase]:
    """Each ``(road, Vref)`` as its primary case, then the road at every other set point of ``set_points_mps``."""
    out: list[EvalCase] = []
    for road, v in cases:
        out.append(EvalCase(road, float(v), True))
        for sp in sorted(set(float(x) for x in set_points_mps)):
            if abs(sp - float(v)) > 1e-9:
                out.append(EvalCase(road, sp, False))
    return out


# -- the grid's tasks (module level and frozen, so that a process pool or a Dask worker can run them) ----------

@dataclass(frozen=True)
class _PretuneTask:
    case: int
    road: Road
    v_ref_mps: float
    params: VehicleParams
    mpc_config: MPCConfig
    eco: bool = False
    dp_method: str = "lagrange"
    dp_speed_halfwidth_mps: float = 3.0
    paper: bool = True


@dataclass(frozen=True)
class _FrontierTask:
    case: int
    evaluated: Road
    v_ref_mps: float
    targets_mps: tuple[float, ...]
    params: VehicleParams
    dp_method: str = "lagrange"
    dp_speed_halfwidth_mps: float = 3.0


@dataclass(frozen=True)
class _RunTask:
    case: int
    label: str
    kind: str
    road: Road
    v_ref_mps: float
    set_point_mps: float
    gamma: float
    params: VehicleParams
    mpc_config: MPCConfig
    eval_margin_m: float
    pretuned: PretunedGamma | None = None
    tuner: object | None = None
    dp: DPSolution | None = None
    pi_gains: PIGains | None = None


@dataclass(frozen=True)
class _TaskOutcome:
    value: object
    warnings: tuple[str, ...]
    runtime_s: float


def _frontier_on_plant(task: _FrontierTask) -> Frontier:
    """DP frontier on the evaluated stretch, each optimum replayed open loop on the plant, KE-corrected."""
    from ..control import ke_corrected_fuel_kg, simulate

    v_ref, params = task.v_ref_mps, task.params
    fr = dp_frontier(task.evaluated, v_ref, np.asarray(task.targets_mps), params,
                     bounds=DPBounds.around(v_ref, speed_halfwidth_mps=task.dp_speed_halfwidth_mps,
                                            v_final_min_mps=v_ref), method=task.dp_method)
    n = len(fr.solutions)
    model_ke = np.array([ke_corrected_fuel_kg(s.fuel_kg, float(s.v_mps[0]), float(s.v_mps[-1]), v_ref, params)[0]
                         for s in fr.solutions])
    plant = {k: np.full(n, math.nan) for k in ("v", "f", "fke", "vend")}
    for i, sol in enumerate(fr.solutions):
        try:
            replay = DPReplay(sol.torque_nm, lag_s=params.powertrain.torque_time_constant_s, modes=sol.modes,
                        reengage_s=params.powertrain.neutral_reengage_s)
            res = simulate(task.evaluated, replay,
                           v_ref, plant_params=PlantParams(vehicle=params), eval_margin_m=0.0)
        except Exception:  # noqa: BLE001 - a failed replay leaves a hole in the plant frontier (nan), not a crash
            continue
        m = res.metrics
        plant["v"][i], plant["f"][i], plant["fke"][i], plant["vend"][i] = (m.avg_speed_mps, m.fuel_kg, m.fuel_ke_kg,
                                                                           m.v_end_mps)
    return Frontier(target_avg_speed_mps=np.asarray(fr.target_avg_speed_mps, dtype=float),
                    model_avg_speed_mps=np.asarray(fr.avg_speed_mps, dtype=float),
                    model_fuel_kg=np.asarray(fr.fuel_kg, dtype=float), model_fuel_ke_kg=model_ke,
                    plant_avg_speed_mps=plant["v"], plant_fuel_kg=plant["f"], plant_fuel_ke_kg=plant["fke"],
                    plant_v_end_mps=plant["vend"])


def _grid_task(task: object) -> _TaskOutcome:
    """Run one task of the evaluation grid; warnings are caught and returned with the result."""
    from ..control import simulate

    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as wlist:
        warnings.simplefilter("always")
        if isinstance(task, _PretuneTask):
            # The DP the LMPC learns from is held to the LMPC's torque bounds; the DP that is replayed is the
            # vehicle's own optimum (it may climb with a kickdown's force).
            cfg = task.mpc_config
            half = task.dp_speed_halfwidth_mps
            pre = None
            if task.paper:  # the paper's formulation is evaluated (a vehicle may run the eco one alone)
                pre = pretuned_gamma(task.road, task.v_ref_mps, task.params, task.mpc_config,
                                     dp_method=task.dp_method,
                                     dp_bounds=DPBounds.around(task.v_ref_mps, speed_halfwidth_mps=half,
                                                               torque_min_nm=cfg.torque_min_nm,
                                                               torque_max_nm=cfg.torque_max_nm))
            vehicle_dp = solve_dp(task.road, task.v_ref_mps, task.params, method=task.dp_method,
                                  bounds=DPBounds.around(task.v_ref_mps, speed_halfwidth_mps=half,
                                                         torque_min_nm=cfg.torque_min_nm))
            pre_eco = None
            if task.eco:
                from ..tuning import eco_dp_bounds, pretuned_lambda

                # The eco MPC climbs with the powertrain's force (its bound, a constant per set point, lies
                # near T6_max), so its lambda(k) comes from the vehicle's own optimum whenever that stays within
                # the bound (it does on every built-in road); otherwise from a DP held to the bound.
                eco_bounds = eco_dp_bounds(task.v_ref_mps, task.params, task.mpc_config, speed_halfwidth_mps=half)
                within = float(np.max(vehicle_dp.torque_nm)) <= eco_bounds.torque_max_nm
                pre_eco = pretuned_lambda(task.road, task.v_ref_mps, task.params, task.mpc_config,
                                          dp=vehicle_dp if within else None, dp_method=task.dp_method,
                                          dp_bounds=eco_bounds)
            value: object = (pre, vehicle_dp, pre_eco)
        elif isinstance(task, _FrontierTask):
            value = _frontier_on_plant(task)
        elif isinstance(task, _RunTask):
            if task.kind in _ECO_KINDS:
                kind, feedback = _ECO_KINDS[task.kind]
                ctrl = make_controller(kind, task.road, task.set_point_mps, task.params,
                                       gamma=task.gamma if math.isfinite(task.gamma) else None,
                                       mpc_config=task.mpc_config, pretuned=task.pretuned, tuner=task.tuner,
                                       formulation="eco", speed_feedback=feedback)
            else:
                ctrl = make_controller(task.kind, task.road, task.set_point_mps, task.params, gamma=task.gamma,
                                       mpc_config=task.mpc_config, pretuned=task.pretuned, tuner=task.tuner,
                                       dp=task.dp, pi_gains=task.pi_gains)
            value = simulate(task.road, ctrl, task.set_point_mps, plant_params=PlantParams(vehicle=task.params),
                             eval_margin_m=task.eval_margin_m)
        else:
            raise TypeError(f"unknown grid task {type(task).__name__}")
    caught = tuple(sorted({f"{w.category.__name__}: {w.message}" for w in wlist}))
    return _TaskOutcome(value, caught, time.perf_counter() - t0)


def _tuner_map(tuner) -> dict:  # noqa: ANN001
    """The networks of :func:`evaluate_grid` by formulation name (see its ``tuner`` parameter)."""
    if tuner is None:
        return {}
    if isinstance(tuner, dict):
        unknown = [f for f in tuner if f not in FORMULATIONS]
        if unknown:
            raise ValueError(f"unknown formulation(s) {unknown} among the networks; choose from {FORMULATIONS}")
        return dict(tuner)
    from ..tuning import TARGETS

    return {TARGETS.get(getattr(tuner, "target", "gamma"), "paper"): tuner}


def _check_tuner(tuner, formulation: str) -> None:  # noqa: ANN001
    from ..tuning import TARGETS

    target = getattr(tuner, "target", None)
    if target is not None and TARGETS.get(target) != formulation:
        raise ValueError(f"the {formulation} AT-MPC got a network that predicts {target!r}")


def _error_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def evaluate_grid(cases: list[EvalCase], tuner, config: ReproduceConfig | None = None,  # noqa: ANN001
                  params: VehicleParams | None = None, executor: str | None = None,
                  scheduler: str | None = None, progress: bool = False, log=_noop,  # noqa: ANN001
                  on_started=None) -> tuple[RoadExperiment, ...]:  # noqa: ANN001
    """Every controller on every case, compared on the plant: the evaluation grid of ``reproduce``.

    Parameters
    ----------
    cases : the roads and set points (:func:`expand_cases`)
    tuner : the AT-MPC networks: a mapping of formulation name ("paper", "eco") to a
        :class:`~ecocruise.tuning.GammaTuner`, or one tuner (the formulation its ``target`` says, else "paper");
        each may be a zero-argument callable returning it (called after the first wave, which needs none). Every
        formulation in ``config.formulations`` needs its network: AT-MPC (paper) predicts gamma, AT-Eco-MPC
        the relative price of time
    on_started : called once the first wave's workers run (e.g. to start fitting the network beside them)
    config : settings (default :class:`ReproduceConfig`)
    params : vehicle model of the DP, the MPCs and the plant (default ``config.vehicle``)
    executor : "local" (process pool), "serial"; default ``config.executor``; a ``scheduler`` means Dask
    scheduler : Dask scheduler address
    progress : one tqdm bar over all tasks on stderr
    log : callable taking one message line

    Returns
    -------
    tuple of RoadExperiment, one per case in order

    Notes
    -----
    Two waves of independent tasks. The first: per case, the DP over the whole road with gamma(k) by inverse
    optimization; the DP frontier on the evaluated stretch (terminal speed >= Vref, so that no optimum counts
    the starting kinetic energy as saved fuel), each optimum replayed on the plant; and PI at every set point
    of the PI line (every PI with ``config.pi_brake_offset_mps``). The second, which needs the first's DP and
    gammas: the DP replay, the fixed-gamma LMPC sweep, PT-MPC and AT-MPC. Every run starts at Vref and is judged
    on the evaluated stretch with kinetic-energy-corrected fuel; its equal-speed saving is taken against the PI
    line and its gap against the plant frontier (:mod:`ecocruise.evaluation`). The result does not depend on the
    executor.
    """
    cfg = config if config is not None else ReproduceConfig()
    params = cfg.vehicle if params is None else params
    mpc_cfg = cfg.mpc_config if cfg.mpc_config is not None else MPCConfig.for_vehicle(params)
    ex_name = executor if executor is not None else cfg.executor
    for c in cases:
        check_case(c.road, c.v_ref_mps, cfg)
    n_c = len(cases)
    evaluated = [evaluation_stretch(c.road, cfg.eval_margin_m) for c in cases]
    offsets = sorted(float(o) for o in cfg.pi_line_offsets_mps)
    # Every PI of the grid, the "PI" row and the PI line's, is the same cruise control (the brake offset of a
    # vehicle with a downhill speed control, the truck's).
    pi_gains = PIGains.for_vehicle(params, brake_offset_mps=cfg.pi_brake_offset_mps)
    eco = "eco" in cfg.formulations
    paper = "paper" in cfg.formulations
    n_second = n_c * (1 + (cfg.n_gammas + 2 if paper else 0) + (3 + len(cfg.eco_lambda_factors) if eco else 0))
    tuners = _tuner_map(tuner)
    missing = [f for f in cfg.formulations if f not in tuners]
    if missing:
        raise ValueError(f"no AT-MPC network for the formulation(s) {', '.join(missing)}")
    wave1: list[object] = []
    for i, c in enumerate(cases):
        wave1.append(_PretuneTask(i, c.road, c.v_ref_mps, params, mpc_cfg, eco="eco" in cfg.formulations,
                                  dp_method=cfg.dp_method, dp_speed_halfwidth_mps=cfg.dp_speed_halfwidth_mps,
                                  paper="paper" in cfg.formulations))
        wave1.append(_FrontierTask(i, evaluated[i], c.v_ref_mps,
                                   tuple(float(x) for x in frontier_targets(c.v_ref_mps, cfg.n_frontier,
                                                                            cfg.frontier_halfwidth_mps)), params,
                                   dp_method=cfg.dp_method, dp_speed_halfwidth_mps=cfg.dp_speed_halfwidth_mps))
        for o in offsets:
            label = "PI" if o == 0.0 else f"PI({c.v_ref_mps + o:g})"
            wave1.append(_RunTask(i, label, "pi", c.road, c.v_ref_mps, c.v_ref_mps + o, math.nan, params, mpc_cfg,
                                  cfg.eval_margin_m, pi_gains=pi_gains))
    bar = Progress(len(wave1) + n_second, 0, "evaluation grid", progress, unit="task")
    caught: list[set[str]] = [set() for _ in cases]
    timings: list[dict[str, float]] = [dict.fromkeys(("dp_inverse_s", "frontier_s", "pi_line_s", "simulations_s"),
                                                     0.0) for _ in cases]

    def say(message: str) -> None:
        bar.write(message, log)

    def describe(task: object) -> str:
        c = cases[task.case]  # type: ignore[attr-defined]
        if isinstance(task, _PretuneTask):
            return f"{c.key}: DP + inverse"
        if isinstance(task, _FrontierTask):
            return f"{c.key}: frontier"
        return f"{c.key}: {task.label}"  # type: ignore[attr-defined]

    def started() -> None:
        bar.start()
        if on_started is not None and not hooked:
            hooked.append(True)
            on_started()

    hooked: list[bool] = []

    def run_wave(tasks: list[object]) -> list[object]:
        def done(j: int, outcome: object) -> None:
            task = tasks[j]
            i = task.case  # type: ignore[attr-defined]
            if isinstance(outcome, _TaskOutcome):
                caught[i].update(outcome.warnings)
                stage = ("dp_inverse_s" if isinstance(task, _PretuneTask) else "frontier_s"
                         if isinstance(task, _FrontierTask) else "pi_line_s" if task.kind == "pi"  # type: ignore
                         else "simulations_s")
                timings[i][stage] += outcome.runtime_s
                v = outcome.value
                if isinstance(task, _RunTask):
                    m = v.metrics  # type: ignore[attr-defined]
                    say(f"{cases[i].key}: {task.label:18s} avg {m.avg_speed_mps:.3f} m/s, {m.fuel_kg:.4f} kg "
                        f"({m.fuel_ke_kg:.4f} KE-corrected), {m.mpg:.2f} mpg, {m.gear_shifts} shifts, "
                        f"step {m.step_ms_median:.3f} ms ({outcome.runtime_s:.1f} s)")
            else:
                say(f"{describe(task)} failed: {_error_text(outcome)}")  # type: ignore[arg-type]
            bar.update(describe(task))

        return run_tasks(_grid_task, tasks, executor=ex_name, scheduler=scheduler, on_done=done, started=started,
                         max_workers=cfg.max_workers, key_prefix="ecocruise-grid")

    try:
        out1 = run_wave(wave1)
        pre: list[PretunedGamma] = []
        vehicle_dp: list[DPSolution] = []
        pre_eco: list[object] = []
        fronts: list[Frontier] = []
        pi_runs: list[list[tuple[_RunTask, object]]] = [[] for _ in cases]
        for task, outcome in zip(wave1, out1, strict=True):
            i = task.case  # type: ignore[attr-defined]
            if isinstance(task, _RunTask):
                pi_runs[i].append((task, outcome))
                continue
            if not isinstance(outcome, _TaskOutcome):
                raise outcome  # type: ignore[misc] - without the DP or the frontier there is nothing to compare
            if isinstance(task, _PretuneTask):
                pre.append(outcome.value[0])  # type: ignore[index]
                vehicle_dp.append(outcome.value[1])  # type: ignore[index]
                pre_eco.append(outcome.value[2])  # type: ignore[index]
            else:
                fronts.append(outcome.value)  # type: ignore[arg-type]
        gammas = [np.zeros(0) if p is None else gamma_sweep(p.inverse, cfg.n_gammas, cfg.gamma_percentiles)
                  for p in pre]
        tuners = {f: (t() if callable(t) and not hasattr(t, "predict_one") else t) for f, t in tuners.items()}
        for f in cfg.formulations:
            _check_tuner(tuners[f], f)
        for i, c in enumerate(cases):
            p, fr = pre[i], fronts[i]
            ok = fr.plant_ok
            within = ("" if p is None else f"; {p.dp.fuel_kg:.4f} kg within the MPC's torque bounds")
            dp_s = vehicle_dp[i].runtime_s + (0.0 if p is None else p.dp.runtime_s)
            sweep = "" if p is None else f"; gamma sweep {gammas[i][0]:.3g}..{gammas[i][-1]:.3g}"
            say(f"{c.key}: DP {vehicle_dp[i].fuel_kg:.4f} kg (model{within}) in {dp_s:.1f} s; frontier "
                f"{fr.model_fuel_ke_kg.min():.4f}..{fr.model_fuel_ke_kg.max():.4f} kg KE-corrected over "
                f"{fr.model_avg_speed_mps.min():.2f}..{fr.model_avg_speed_mps.max():.2f} m/s, on the plant within "
                f"{np.nanmax(np.abs(fr.plant_vs_model_pct), initial=math.nan):.3f} % ({int(ok.sum())}/{ok.size} "
                f"replays){sweep}")
        wave2: list[object] = []
        for i, c in enumerate(cases):
            plan: list[tuple[str, str, float]] = [("DP", "dp", 0.0)]
            if paper:
                plan += [(f"LMPC(gamma={g:.3g})", "lmpc", float(g)) for g in gammas[i]]
                plan += [("PT-MPC", "ptmpc", 0.0), ("AT-MPC", "atmpc", 0.0)]
            if eco:
                from ..control import nominal_lambda_kg_s

                lam0 = float(nominal_lambda_kg_s(c.v_ref_mps, params))
                plan += [("Eco-MPC", "eco", math.nan), ("PT-Eco-MPC", "eco_ptmpc", math.nan),
                         ("AT-Eco-MPC", "eco_atmpc", math.nan)]
                plan += [(f"Eco-LMPC(lambda={f:g}*lambda0)", "eco_lmpc", f * lam0) for f in cfg.eco_lambda_factors]
            for label, kind, gamma in plan:
                wave2.append(_RunTask(i, label, kind, c.road, c.v_ref_mps, c.v_ref_mps, gamma, params, mpc_cfg,
                                      cfg.eval_margin_m,
                                      pretuned=pre[i] if kind == "ptmpc" else (pre_eco[i] if kind == "eco_ptmpc"
                                                                               else None),
                                      tuner=tuners.get("paper") if kind == "atmpc" else (
                                          tuners.get("eco") if kind == "eco_atmpc" else None),
                                      dp=vehicle_dp[i] if kind == "dp" else None))
        out2 = run_wave(wave2)
    finally:
        bar.close()
    main_runs: list[list[tuple[_RunTask, object]]] = [[] for _ in cases]
    for task, outcome in zip(wave2, out2, strict=True):
        main_runs[task.case].append((task, outcome))  # type: ignore[attr-defined]

    experiments = []
    for i, c in enumerate(cases):
        ex = _assemble_case(c, evaluated[i], pre[i], fronts[i], gammas[i], pi_runs[i], main_runs[i], tuners, cfg,
                            params, timings[i], tuple(sorted(caught[i])))
        experiments.append(replace(ex, dp=vehicle_dp[i], pretuned_eco=pre_eco[i]))
    for ex in experiments:
        for message in ex.warnings:
            # The Lagrange DP's per-step average-speed report is about bounds it does not enforce by design
            # ('reproduce --dp-method exact' enforces them): it stays in the report's warnings, and only the
            # others are logged.
            if not message.startswith("DPBoundsViolationWarning"):
                log(f"{ex.key}: warning: {message}")
    return tuple(experiments)


def _assemble_case(case: EvalCase, evaluated: Road, pre: PretunedGamma | None, frontier: Frontier,
                   gammas: np.ndarray,
                   pi_outcomes: list[tuple[_RunTask, object]], outcomes: list[tuple[_RunTask, object]],
                   tuners: dict, cfg: ReproduceConfig, params: VehicleParams, timings: dict[str, float],
                   caught: tuple[str, ...]) -> RoadExperiment:
    """One case's runs compared: the PI line, equal-speed savings and frontier gaps."""
    from ..control import ke_corrected_fuel_kg

    v_ref = case.v_ref_mps
    # PI at the PI line's set points. Their fuel is KE-corrected at this case's Vref, like every run it is
    # compared with (k differs by < 1 % over the line's span, a negligible share of a small correction).
    pts = []
    for task, outcome in pi_outcomes:
        if isinstance(outcome, _TaskOutcome):
            m = outcome.value.metrics  # type: ignore[attr-defined]
            fke = ke_corrected_fuel_kg(m.fuel_kg, m.v_start_mps, m.v_end_mps, v_ref, params)[0]
            pts.append((task.set_point_mps, m.avg_speed_mps, 1000.0 * fke / m.distance_m))
    pi_line = None
    if len(pts) >= cfg.pi_line_degree + 2:
        sp, v, f = (np.array(x) for x in zip(*pts, strict=True))
        pi_line = fit_pi_line(sp, v, f, degree=cfg.pi_line_degree)
    pi_main = next((o for t, o in pi_outcomes if t.label == "PI"), None)
    pi_sim = pi_main.value if isinstance(pi_main, _TaskOutcome) else None

    def compare(task: _RunTask, outcome: object) -> ControllerRun:
        if not isinstance(outcome, _TaskOutcome):
            nan_gap = FrontierGap(math.nan, math.nan, False)
            return ControllerRun(road=case.road.name, label=task.label, kind=task.kind,
                                 gamma=task.gamma if task.kind in ("lmpc", "eco_lmpc") else math.nan, sim=None,
                                 gap=nan_gap, saving_vs_pi_pct=math.nan, v_ref_mps=v_ref,
                                 error=_error_text(outcome))  # type: ignore[arg-type]
        res = outcome.value
        m = res.metrics  # type: ignore[attr-defined]
        fke = ke_corrected_fuel_kg(m.fuel_kg, m.v_start_mps, m.v_end_mps, v_ref, params)[0]
        eq = math.nan if pi_line is None else pi_line.saving_pct(m.avg_speed_mps, 1000.0 * fke / m.distance_m)
        return ControllerRun(
            road=case.road.name, label=task.label, kind=task.kind,
            gamma=task.gamma if task.kind in ("lmpc", "eco_lmpc") else math.nan, sim=res,
            gap=frontier.plant_gap(m.avg_speed_mps, fke), model_gap=frontier.model_gap(m.avg_speed_mps, fke),
            saving_vs_pi_pct=math.nan if pi_sim is None else saving_pct(pi_sim.metrics.fuel_kg, m.fuel_kg),
            saving_vs_pi_equal_speed_pct=eq,
            pi_line_extrapolated=bool(pi_line is not None and pi_line.extrapolated(m.avg_speed_mps)),
            avg_speed_diff_to_pi_mps=math.nan if pi_sim is None else m.avg_speed_mps - pi_sim.metrics.avg_speed_mps,
            v_ref_mps=v_ref)

    pi_runs = tuple(compare(t, o) for t, o in pi_outcomes)
    runs = tuple([next(r for r in pi_runs if r.label == "PI")] + [compare(t, o) for t, o in outcomes])
    timings = dict(timings)
    timings["total_s"] = float(sum(timings.values()))
    nan_road = np.full(case.road.n_segments, math.nan)
    predicted = {f: (np.asarray(t.predict_road(case.road, v_ref), dtype=float) if hasattr(t, "predict_road")
                     else nan_road) for f, t in tuners.items()}
    return RoadExperiment(road=case.road, v_ref_mps=v_ref, evaluated=evaluated, frontier=frontier, pretuned=pre,
                          gammas=gammas, predicted_gamma=predicted.get("paper", nan_road),
                          predicted_lambda_ratio=predicted.get("eco", nan_road),
                          runs=runs, timings_s=timings, warnings=caught, primary=case.primary, pi_line=pi_line,
                          pi_runs=pi_runs)


def evaluate_road(road: Road, v_ref_mps: float, tuner, config: ReproduceConfig | None = None,  # noqa: ANN001
                  params: VehicleParams = FORD_ESCAPE_2015, log=_noop, executor: str = "serial") -> RoadExperiment:  # noqa: ANN001
    """The paper's comparison on one road at one set point (:func:`evaluate_grid` of one case)."""
    return evaluate_grid([EvalCase(road, float(v_ref_mps), True)], tuner, config, params, executor=executor,
                         log=log)[0]
