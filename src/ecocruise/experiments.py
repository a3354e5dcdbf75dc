"""The paper's experiments: building controllers from the offline pipeline, gamma sweeps, the DP frontier.

This is the layer that chains the modules (DP -> inverse optimization -> PT-MPC; tuner -> AT-MPC) so that the
CLI and the report never compute anything of their own.
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .controllers import ATMPC, LMPC, PI, PTMPC, Controller, DPReplay
from .dp import DPBounds, DPFrontier, dp_frontier, solve_dp
from .inverse import InverseResult, PretunedGamma, pretuned_gamma
from .mpc import MPCConfig
from .road import Road
from .units import l_per_100km, mpg_us
from .vehicle import FORD_ESCAPE_2015, VehicleParams

__all__ = ["CONTROLLER_KINDS", "PretunedGamma", "pretuned_gamma", "make_controller",
           "PAPER_CASES", "PAPER_STEP_MS", "FrontierGap", "frontier_gap", "saving_pct", "gamma_sweep",
           "ClaimCriteria", "ReproduceConfig", "ControllerRun", "RoadExperiment", "NetworkOutcome", "Claim",
           "ReproduceResult", "RESULT_COLUMNS", "OUTPUT_FILES", "frontier_targets", "evaluation_stretch",
           "check_case", "evaluate_road", "evaluate_claims", "obtain_network", "paper_cases", "reproduce"]

#: Controller names accepted by :func:`make_controller` and the CLI.
CONTROLLER_KINDS = ("pi", "lmpc", "dp", "ptmpc", "atmpc")


def make_controller(kind: str, road: Road, v_ref_mps: float, params: VehicleParams = FORD_ESCAPE_2015,
                    gamma: float = 0.003, mpc_config: MPCConfig | None = None,
                    pretuned: PretunedGamma | None = None, tuner=None) -> Controller:  # noqa: ANN001
    """Build a controller by name (see :data:`CONTROLLER_KINDS`).

    Parameters
    ----------
    kind : "pi", "lmpc" (fixed ``gamma``), "dp" (DP replay), "ptmpc" (gamma from inverse optimization of the
        DP of this road), "atmpc" (gamma from ``tuner``, a :class:`~ecocruise.tuner.GammaTuner`)
    road, v_ref_mps : road and set point [m/s]
    gamma : the LMPC's fixed weight
    pretuned : DP + inverse result to reuse for "dp" and "ptmpc" (computed if None)
    """
    if kind not in CONTROLLER_KINDS:
        raise ValueError(f"unknown controller {kind!r}; choose from {', '.join(CONTROLLER_KINDS)}")
    if kind == "pi":
        return PI(params=params)
    if kind == "lmpc":
        return LMPC(gamma, params=params, config=mpc_config)
    if kind == "atmpc":
        if tuner is None:
            raise ValueError("AT-MPC needs a trained tuner (see 'ecocruise train')")
        return ATMPC(tuner, params=params, config=mpc_config)
    if kind == "dp":
        sol = pretuned.dp if pretuned is not None else solve_dp(road, v_ref_mps, params)
        return DPReplay(sol.torque_nm)
    pre = pretuned if pretuned is not None else pretuned_gamma(road, v_ref_mps, params, mpc_config)
    return PTMPC(np.asarray(pre.inverse.gamma), params=params, config=mpc_config)


# ===================================================================================================
# The paper's results section end to end (issue 7): ``reproduce``
# ===================================================================================================

#: The paper's test cases (section 7): road name and set point [m/s].
PAPER_CASES: tuple[tuple[str, float], ...] = (("rp1", 30.0), ("rp2", 30.0), ("arp", 25.0))

#: The paper's median MPC step (IPOPT in MATLAB, section 6) [ms].
PAPER_STEP_MS = 80.0


@dataclass(frozen=True)
class FrontierGap:
    """Fuel of a run against the DP frontier at the run's own average speed.

    Attributes
    ----------
    gap_pct : ``100*(fuel - F(v))/F(v)`` [%], ``F`` the frontier fuel at the run's average speed ``v``
    frontier_fuel_kg : ``F(v)`` [kg]
    extrapolated : ``v`` lay outside the frontier's speed range; ``F`` was extended linearly from the two
        nearest frontier points
    """

    gap_pct: float
    frontier_fuel_kg: float
    extrapolated: bool


def frontier_gap(frontier_speed_mps: np.ndarray, frontier_fuel_kg: np.ndarray, avg_speed_mps: float,
                 fuel_kg: float) -> FrontierGap:
    """Gap [%] of a run (``avg_speed_mps`` [m/s], ``fuel_kg`` [kg]) to a frontier given as points.

    Parameters
    ----------
    frontier_speed_mps : average speeds the frontier's optima achieve [m/s] (any order, >= 2 distinct)
    frontier_fuel_kg : their fuel [kg]
    avg_speed_mps, fuel_kg : the run's average speed [m/s] and fuel [kg] over the same stretch

    Notes
    -----
    The frontier is piecewise linear between its points, sorted by speed, through the running maximum of
    the fuel (least fuel for an average speed *at least* ``v``: a point that grid noise puts below a slower
    one is lifted to it, as :meth:`~ecocruise.dp.DPFrontier.fuel_at` does). Outside the range the two
    nearest points are extended linearly and the result is flagged ``extrapolated``.
    """
    v = np.asarray(frontier_speed_mps, dtype=float).ravel()
    f = np.asarray(frontier_fuel_kg, dtype=float).ravel()
    if v.shape != f.shape or v.size < 2 or not (np.all(np.isfinite(v)) and np.all(np.isfinite(f))):
        raise ValueError("the frontier needs at least two finite (speed, fuel) points of equal count")
    order = np.argsort(v, kind="stable")
    v, f = v[order], np.maximum.accumulate(f[order])
    if np.any(np.diff(v) <= 0):
        raise ValueError("frontier speeds must be distinct")
    if not (math.isfinite(avg_speed_mps) and math.isfinite(fuel_kg)):
        return FrontierGap(math.nan, math.nan, False)
    x = float(avg_speed_mps)
    extrapolated = x < v[0] or x > v[-1]
    if extrapolated:
        i = 0 if x < v[0] else v.size - 2
        ref = float(f[i] + (f[i + 1] - f[i]) * (x - v[i]) / (v[i + 1] - v[i]))
    else:
        ref = float(np.interp(x, v, f))
    return FrontierGap(gap_pct=100.0 * (float(fuel_kg) - ref) / ref, frontier_fuel_kg=ref,
                       extrapolated=bool(extrapolated))


def saving_pct(fuel_ref_kg: float, fuel_kg: float) -> float:
    """Fuel saved against a reference run [%]: ``100*(fuel_ref - fuel)/fuel_ref``."""
    return 100.0 * (fuel_ref_kg - fuel_kg) / fuel_ref_kg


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


@dataclass(frozen=True)
class ClaimCriteria:
    """Thresholds that decide whether each of the paper's claims holds in a run (printed in the report).

    Parameters
    ----------
    dp_vs_pi_pct : range [%] of the mean fuel-economy improvement of the DP replay over PI that matches the
        paper's "about 4 %"
    close_to_ptmpc_pp : AT-MPC's frontier gap may differ from PT-MPC's by at most this [percentage points]
    close_to_frontier_pct : AT-MPC's |gap| to the DP frontier may be at most this [%]
    gamma_regret_pp : a fixed gamma is "good" on a road when its gap is within this of the road's best fixed
        gamma [percentage points]
    step_ms_max : AT-MPC's median controller step must stay below this [ms] (a tenth of the paper's 80 ms)
    """

    dp_vs_pi_pct: tuple[float, float] = (2.0, 6.0)
    close_to_ptmpc_pp: float = 1.0
    close_to_frontier_pct: float = 2.0
    gamma_regret_pp: float = 0.5
    step_ms_max: float = 8.0

    def __post_init__(self) -> None:
        lo, hi = self.dp_vs_pi_pct
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"dp_vs_pi_pct must be an increasing finite pair, got {self.dp_vs_pi_pct}")
        for name in ("close_to_ptmpc_pp", "close_to_frontier_pct", "gamma_regret_pp", "step_ms_max"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive number, got {value}")


@dataclass(frozen=True)
class ReproduceConfig:
    """Settings of :func:`reproduce`.

    Parameters
    ----------
    n_gammas : fixed LMPC weights in the sweep (paper's figure: several; issue 7: >= 8, quick 4)
    gamma_percentiles : the sweep spans these percentiles of the nonzero inverse-optimization gammas [%]
    n_frontier : DP frontier points (target average speeds)
    frontier_halfwidth_mps : the targets span ``Vref +- frontier_halfwidth_mps`` [m/s]
    road_length_m : built-in (and user) roads longer than this are cut to their first ``road_length_m``
        [m] (the quick run); None keeps them whole
    eval_margin_m : the metrics, and the frontier, cover each road up to its end minus this [m]
    dataset_spec : the tuner's training set (a :class:`~ecocruise.dataset.DatasetSpec`); None: the default
        full set (trp at six set points)
    tuner_config : the network's training settings (a :class:`~ecocruise.tuner.TunerConfig`); None: the
        default (paper Table 2)
    model_dir : where the trained network is kept; None: the user's default model (full run) or a quick
        model in its own folder of the cache, which never replaces the default one
    dataset_executor : how missing training-set units are computed: "local" (a process pool) or "serial"
        (this process); a Dask scheduler given to :func:`reproduce` takes precedence
    mpc_config : the LMPC settings shared by LMPC, PT-MPC and AT-MPC
    criteria : thresholds of the claims table
    quick : whether this is the quick (smoke-test) configuration; recorded in the results
    """

    n_gammas: int = 8
    gamma_percentiles: tuple[float, float] = (5.0, 95.0)
    n_frontier: int = 7
    frontier_halfwidth_mps: float = 1.4
    road_length_m: float | None = None
    eval_margin_m: float = 3000.0
    dataset_spec: object | None = None
    tuner_config: object | None = None
    model_dir: str | None = None
    dataset_executor: str = "local"
    mpc_config: MPCConfig | None = None
    criteria: ClaimCriteria = ClaimCriteria()
    quick: bool = False

    def __post_init__(self) -> None:
        for name, low in (("n_gammas", 1), ("n_frontier", 2)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if not math.isfinite(self.frontier_halfwidth_mps) or not 0 < self.frontier_halfwidth_mps < 1.5:
            # DPBounds.around keeps the average speed within Vref +- 1.5 m/s.
            raise ValueError(f"frontier_halfwidth_mps must be in (0, 1.5), got {self.frontier_halfwidth_mps}")
        if self.road_length_m is not None and (not math.isfinite(self.road_length_m)
                                               or self.road_length_m <= self.eval_margin_m):
            raise ValueError(f"road_length_m must exceed eval_margin_m ({self.eval_margin_m} m), got "
                             f"{self.road_length_m}")
        if not math.isfinite(self.eval_margin_m) or self.eval_margin_m < 0:
            raise ValueError(f"eval_margin_m must be >= 0, got {self.eval_margin_m}")
        lo, hi = self.gamma_percentiles
        if not 0.0 <= lo < hi <= 100.0:
            raise ValueError(f"gamma_percentiles must satisfy 0 <= low < high <= 100, got {self.gamma_percentiles}")
        if self.dataset_executor not in ("local", "serial"):
            raise ValueError(f"dataset_executor must be 'local' or 'serial', got {self.dataset_executor!r}")

    @classmethod
    def full(cls) -> ReproduceConfig:
        """The paper's experiment: whole roads, eight gammas, the default network."""
        return cls()

    @classmethod
    def quick_run(cls) -> ReproduceConfig:
        """The smoke test: the first 12 km of each road, four gammas, the quick network.

        The quick network is that of ``ecocruise train --quick`` (:meth:`DatasetSpec.quick
        <ecocruise.dataset.DatasetSpec.quick>`: the first 30 km of trp at the six set points,
        :data:`~ecocruise.dataset.QUICK_MAX_EPOCHS` epochs), kept in its own folder of the cache.
        """
        from .dataset import QUICK_MAX_EPOCHS, DatasetSpec
        from .tuner import TunerConfig

        return cls(n_gammas=4, road_length_m=QUICK_ROAD_LENGTH_M, quick=True, dataset_spec=DatasetSpec.quick(),
                   tuner_config=TunerConfig(max_epochs=QUICK_MAX_EPOCHS))


#: Test roads are cut to their first this many metres in the quick run [m].
QUICK_ROAD_LENGTH_M = 12000.0
#: Folder of the quick network inside the user's cache (the default model lives in ``model``).
QUICK_MODEL_DIRNAME = "quick-model"


@dataclass(frozen=True, eq=False)
class ControllerRun:
    """One controller on one road: its closed-loop run and how it compares.

    Attributes
    ----------
    road, label, kind : road name, controller label ("PI", "DP", "LMPC(gamma=...)", "PT-MPC", "AT-MPC") and
        kind (:data:`CONTROLLER_KINDS`)
    gamma : the fixed weight of an LMPC (nan otherwise)
    sim : the :class:`~ecocruise.simulate.SimResult` (None if the run raised; see ``error``)
    gap : fuel above the DP frontier at the run's own average speed
    saving_vs_pi_pct : ``100*(fuel_PI - fuel)/fuel_PI`` at the actual figures [%]
    saving_vs_pi_gap_pp : PI's frontier gap minus this run's [percentage points]: the saving once both are
        brought to the same average speed along the frontier
    error : the message of an exception that ended the run, else None
    """

    road: str
    label: str
    kind: str
    gamma: float
    sim: object | None
    gap: FrontierGap
    saving_vs_pi_pct: float
    saving_vs_pi_gap_pp: float
    error: str | None = None

    @property
    def metrics(self):  # noqa: ANN201 - SimMetrics | None
        """The run's :class:`~ecocruise.simulate.SimMetrics` (None if it raised)."""
        return None if self.sim is None else self.sim.metrics

    def row(self) -> dict[str, object]:
        """The run as one flat row of ``results.json`` / ``results.csv``."""
        m = self.metrics
        nan = math.nan

        def get(name: str) -> float:
            return nan if m is None else getattr(m, name)

        return {"road": self.road, "controller": self.label, "kind": self.kind, "gamma": self.gamma,
                "distance_m": get("distance_m"), "time_s": get("time_s"), "avg_speed_mps": get("avg_speed_mps"),
                "fuel_kg": get("fuel_kg"), "fuel_l_per_100km": get("fuel_l_per_100km"), "mpg": get("mpg"),
                "gap_to_dp_frontier_pct": self.gap.gap_pct, "gap_extrapolated": self.gap.extrapolated,
                "saving_vs_pi_pct": self.saving_vs_pi_pct, "saving_vs_pi_gap_pp": self.saving_vs_pi_gap_pp,
                "gear_shifts": -1 if m is None else int(m.gear_shifts),
                "solve_ms_median": get("solve_ms_median"), "solve_ms_p99": get("solve_ms_p99"),
                "step_ms_median": get("step_ms_median"), "step_ms_p99": get("step_ms_p99"),
                "solver_fallbacks": -1 if m is None else int(m.solver_fallbacks),
                "solver_failures": -1 if m is None else int(m.solver_failures),
                "speed_violation_max_mps": get("speed_violation_max_mps"),
                "runtime_s": nan if self.sim is None else float(self.sim.runtime_s),
                "error": self.error}


#: Columns of ``results.csv`` (the keys of :meth:`ControllerRun.row`).
RESULT_COLUMNS = ("road", "controller", "kind", "gamma", "distance_m", "time_s", "avg_speed_mps", "fuel_kg",
                  "fuel_l_per_100km", "mpg", "gap_to_dp_frontier_pct", "gap_extrapolated", "saving_vs_pi_pct",
                  "saving_vs_pi_gap_pp", "gear_shifts", "solve_ms_median", "solve_ms_p99", "step_ms_median",
                  "step_ms_p99", "solver_fallbacks", "solver_failures", "speed_violation_max_mps", "runtime_s",
                  "error")


@dataclass(frozen=True, eq=False)
class RoadExperiment:
    """Everything :func:`reproduce` computed on one road.

    Attributes
    ----------
    road : the road driven (cut to ``road_length_m`` in the quick run)
    v_ref_mps : set point [m/s]
    evaluated : the stretch the metrics and the frontier cover (``road`` minus its last ``eval_margin_m``)
    frontier : DP frontier on ``evaluated`` (terminal speed >= Vref)
    pretuned : DP over the whole road (replayed open loop) and gamma(k) by inverse optimization (PT-MPC)
    gammas : the fixed LMPC weights swept [-]
    predicted_gamma : the network's gamma at every segment of ``road`` [-]
    runs : PI, DP replay, each LMPC, PT-MPC, AT-MPC
    timings_s : wall time of each stage on this road [s]
    warnings : warnings raised while computing (DP per-step bound reports, set-point extrapolation)
    """

    road: Road
    v_ref_mps: float
    evaluated: Road
    frontier: DPFrontier
    pretuned: PretunedGamma
    gammas: np.ndarray
    predicted_gamma: np.ndarray
    runs: tuple[ControllerRun, ...]
    timings_s: dict[str, float]
    warnings: tuple[str, ...] = ()

    def run(self, label: str) -> ControllerRun:
        """The run with this label (KeyError if none)."""
        for r in self.runs:
            if r.label == label:
                return r
        raise KeyError(f"no run {label!r} on {self.road.name} (have {', '.join(r.label for r in self.runs)})")

    @property
    def lmpc_runs(self) -> tuple[ControllerRun, ...]:
        """The fixed-gamma LMPC runs, by increasing gamma."""
        return tuple(sorted((r for r in self.runs if r.kind == "lmpc"), key=lambda r: r.gamma))

    @property
    def best_lmpc(self) -> ControllerRun | None:
        """The fixed-gamma LMPC with the smallest frontier gap (None if none finished)."""
        ok = [r for r in self.lmpc_runs if math.isfinite(r.gap.gap_pct)]
        return min(ok, key=lambda r: r.gap.gap_pct) if ok else None

    @property
    def best_at_sweep_edge(self) -> bool:
        """Whether the best fixed gamma is the smallest or largest one swept (the optimum may lie beyond)."""
        best = self.best_lmpc
        runs = self.lmpc_runs
        return best is not None and len(runs) > 1 and best.gamma in (runs[0].gamma, runs[-1].gamma)

    def frontier_points(self) -> list[dict[str, float]]:
        """The frontier as rows (target, achieved average speed, fuel, consumption, economy)."""
        dist = self.evaluated.length_m
        return [{"target_avg_speed_mps": float(t), "avg_speed_mps": float(v), "fuel_kg": float(f),
                 "fuel_l_per_100km": l_per_100km(float(f), dist), "mpg": mpg_us(float(f), dist)}
                for t, v, f in zip(self.frontier.target_avg_speed_mps, self.frontier.avg_speed_mps,
                                   self.frontier.fuel_kg, strict=True)]

    def summary(self) -> dict[str, object]:
        """JSON-ready description of the road's experiment (without the per-controller rows)."""
        best = self.best_lmpc
        return {"road": self.road.name, "source": self.road.source, "v_ref_mps": self.v_ref_mps,
                "length_m": self.road.length_m, "evaluated_m": self.evaluated.length_m,
                "frontier": self.frontier_points(), "gammas": [float(g) for g in self.gammas],
                "best_lmpc_gamma": math.nan if best is None else best.gamma,
                "best_lmpc_at_sweep_edge": self.best_at_sweep_edge,
                "inverse": self.pretuned.inverse.summary(),
                "dp_replay_source": {"fuel_kg_model": self.pretuned.dp.fuel_kg,
                                     "avg_speed_mps_model": self.pretuned.dp.avg_speed_mps,
                                     "distance_m": self.pretuned.dp.distance_m},
                "predicted_gamma_median": float(np.median(self.predicted_gamma)),
                "timings_s": dict(self.timings_s), "warnings": list(self.warnings)}


@dataclass(frozen=True, eq=False)
class NetworkOutcome:
    """The gamma network used by AT-MPC and how it was obtained.

    Attributes
    ----------
    tuner : the :class:`~ecocruise.tuner.GammaTuner`
    report : its :class:`~ecocruise.tuner.TrainingReport` (from the fit or the model manifest; may be None)
    test_actual, test_predicted : gamma on the test set, inverse optimization vs network (None when the
        training set is not at hand)
    model_dir : where the model is stored
    source : "trained" (fitted in this run) or "loaded" (a stored model that matched the settings)
    dataset : JSON-ready description of the training set
    runtime_s : wall time to obtain it [s]
    """

    tuner: object
    report: object | None
    test_actual: np.ndarray | None
    test_predicted: np.ndarray | None
    model_dir: str
    source: str
    dataset: dict[str, object]
    runtime_s: float

    def summary(self) -> dict[str, object]:
        """The network's test metrics and training figures, JSON-ready."""
        m = self.tuner.metrics
        out: dict[str, object] = {
            "model_dir": self.model_dir, "source": self.source, "runtime_s": self.runtime_s,
            "layer_sizes": list(self.tuner.layer_sizes),
            "v_ref_range_mps": None if self.tuner.v_ref_range_mps is None else list(self.tuner.v_ref_range_mps),
            "test_mse_scaled": math.nan if m is None else m.mse_scaled,
            "test_mae_scaled": math.nan if m is None else m.mae_scaled,
            "test_mse": math.nan if m is None else m.mse, "test_mae": math.nan if m is None else m.mae,
            "n_test": 0 if m is None else int(m.n_samples), "dataset": dict(self.dataset)}
        r = self.report
        if r is not None:
            out.update({"epochs_run": int(r.epochs_run), "best_epoch": int(r.best_epoch),
                        "n_train": int(r.n_train), "n_validation": int(r.n_validation),
                        "train_loss_final": float(r.train_loss[-1]) if r.train_loss.size else math.nan,
                        "val_loss_best": float(np.min(r.val_loss)) if r.val_loss.size else math.nan,
                        "fit_runtime_s": float(r.runtime_s)})
        return out


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims next to what the run measured.

    Attributes
    ----------
    key : short identifier
    paper : the claim in the paper's words
    criterion : what "held" means here, with its thresholds
    measured : the measured figures, in words
    value : the headline figure the criterion tests (units in ``criterion``)
    held : whether the criterion is met (None when it could not be evaluated)
    """

    key: str
    paper: str
    criterion: str
    measured: str
    value: float
    held: bool | None


@dataclass(frozen=True, eq=False)
class ReproduceResult:
    """Outcome of :func:`reproduce`: per-road experiments, the network, the claims, timings and files.

    Attributes
    ----------
    out_dir : output folder
    config : the settings used
    roads : one :class:`RoadExperiment` per road, in order
    network : the gamma network
    claims : the paper's claims, each held or not
    timings_s : wall time per stage [s] (network, each road, figures, report, total)
    files : output name -> path
    """

    out_dir: str
    config: ReproduceConfig
    roads: tuple[RoadExperiment, ...]
    network: NetworkOutcome
    claims: tuple[Claim, ...]
    timings_s: dict[str, float]
    files: dict[str, str]

    def rows(self) -> list[dict[str, object]]:
        """Every road's controller rows (``results.csv``)."""
        return [r.row() for ex in self.roads for r in ex.runs]

    def settings(self) -> dict[str, object]:
        """The settings that shaped the numbers, JSON-ready."""
        c = self.config
        from . import __version__

        mpc = c.mpc_config if c.mpc_config is not None else MPCConfig()
        return {"ecocruise_version": __version__, "quick": c.quick, "n_gammas": c.n_gammas,
                "gamma_percentiles": list(c.gamma_percentiles), "n_frontier": c.n_frontier,
                "frontier_halfwidth_mps": c.frontier_halfwidth_mps, "road_length_m": c.road_length_m,
                "eval_margin_m": c.eval_margin_m, "mpc_horizon": mpc.horizon,
                "mpc_terminal_weight": mpc.terminal_weight, "mpc_solver": mpc.solver,
                "frontier_method": "lagrange DP on each road minus its last eval_margin_m, terminal speed >= Vref",
                "dp_replay": "lagrange DP over the whole road at Vref, torque fed open loop to the plant",
                "criteria": {"dp_vs_pi_pct": list(c.criteria.dp_vs_pi_pct),
                             "close_to_ptmpc_pp": c.criteria.close_to_ptmpc_pp,
                             "close_to_frontier_pct": c.criteria.close_to_frontier_pct,
                             "gamma_regret_pp": c.criteria.gamma_regret_pp,
                             "step_ms_max": c.criteria.step_ms_max}}

    def to_json(self) -> dict[str, object]:
        """The whole result as one JSON-ready object (``results.json``; NaN stays NaN here)."""
        return {"settings": self.settings(), "results": self.rows(),
                "roads": [ex.summary() for ex in self.roads], "network": self.network.summary(),
                "claims": [asdict(c) for c in self.claims], "timings_s": dict(self.timings_s),
                "files": dict(self.files)}


# ---------------------------------------------------------------------------------------------------
# One road
# ---------------------------------------------------------------------------------------------------

def _noop(message: str) -> None:
    pass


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
    """Raise ``ValueError`` if ``road`` at ``v_ref_mps`` cannot go through :func:`reproduce`."""
    cfg = config if config is not None else ReproduceConfig()
    if not math.isfinite(v_ref_mps) or not 5.0 <= v_ref_mps <= 50.0:
        raise ValueError(f"v_ref for road {road.name!r} must be within 5..50 m/s, got {v_ref_mps}")
    mpc = cfg.mpc_config if cfg.mpc_config is not None else MPCConfig()
    if abs(road.ds_m - mpc.ds_m) > 1e-9 * mpc.ds_m:
        raise ValueError(f"road {road.name!r} has {road.ds_m:g} m segments; the MPC and the tuner use "
                         f"{mpc.ds_m:g} m")
    from .tuner import N_PREVIEW

    need_m = cfg.eval_margin_m + mpc.horizon * road.ds_m
    if road.length_m < need_m - 1e-9 * need_m:
        raise ValueError(f"road {road.name!r} is {road.length_m:.0f} m long; reproduce needs at least {need_m:.0f} m "
                         f"(the {cfg.eval_margin_m:.0f} m evaluation margin plus one MPC horizon)")
    road.require_preview(max(mpc.horizon, N_PREVIEW))
    evaluation_stretch(road, cfg.eval_margin_m)


def evaluate_road(road: Road, v_ref_mps: float, tuner, config: ReproduceConfig | None = None,  # noqa: ANN001
                  params: VehicleParams = FORD_ESCAPE_2015, log=_noop, tick=None) -> RoadExperiment:  # noqa: ANN001
    """The paper's comparison on one road: DP frontier, DP replay, PI, LMPC sweep, PT-MPC and AT-MPC.

    Parameters
    ----------
    road : the road (driven whole; metrics over all but its last ``config.eval_margin_m``)
    v_ref_mps : set point [m/s]
    tuner : the AT-MPC's :class:`~ecocruise.tuner.GammaTuner`
    config : settings (default :class:`ReproduceConfig`)
    params : vehicle model of the DP and the MPCs
    log : callable taking one message line
    tick : callable called with a short description after each unit of work (progress), or None

    Returns
    -------
    RoadExperiment

    Notes
    -----
    The frontier is computed by DP on the evaluated stretch itself, with the terminal speed bounded below by
    Vref (:meth:`DPBounds.around` ``(v_final_min_mps=Vref)``). Every controller starts at Vref and is judged
    up to the stretch's end, where it is still driving; a frontier free to end slow would count the
    starting kinetic energy as fuel saved, which no controller can bank. The DP that is replayed on the
    plant is solved over the whole road (as the controllers drive it) with the default bounds.
    """
    from .simulate import simulate

    cfg = config if config is not None else ReproduceConfig()
    mpc_cfg = cfg.mpc_config if cfg.mpc_config is not None else MPCConfig()
    check_case(road, v_ref_mps, cfg)
    tick = tick if tick is not None else _noop
    timings: dict[str, float] = {}
    caught: list[str] = []
    t_road = time.perf_counter()
    with warnings.catch_warnings(record=True) as wlist:
        warnings.simplefilter("always")
        pre = pretuned_gamma(road, v_ref_mps, params, mpc_cfg)
        timings["dp_s"] = pre.dp.runtime_s
        timings["inverse_s"] = pre.inverse.runtime_s
        tick(f"{road.name}: DP + inverse")
        ev = evaluation_stretch(road, cfg.eval_margin_m)
        t0 = time.perf_counter()
        frontier = dp_frontier(ev, v_ref_mps, frontier_targets(v_ref_mps, cfg.n_frontier, cfg.frontier_halfwidth_mps),
                               params, bounds=DPBounds.around(v_ref_mps, v_final_min_mps=v_ref_mps))
        timings["frontier_s"] = time.perf_counter() - t0
        tick(f"{road.name}: DP frontier")
        gammas = gamma_sweep(pre.inverse, cfg.n_gammas, cfg.gamma_percentiles)
        predicted = tuner.predict_road(road, v_ref_mps)
        log(f"{road.name}: DP {pre.dp.fuel_kg:.4f} kg (model) in {pre.dp.runtime_s:.1f} s; frontier "
            f"{frontier.fuel_kg.min():.4f}..{frontier.fuel_kg.max():.4f} kg over "
            f"{frontier.avg_speed_mps.min():.2f}..{frontier.avg_speed_mps.max():.2f} m/s in "
            f"{timings['frontier_s']:.1f} s; gamma sweep {gammas[0]:.3g}..{gammas[-1]:.3g}")
        plan: list[tuple[str, str, float]] = [("PI", "pi", math.nan), ("DP", "dp", math.nan)]
        plan += [(f"LMPC(gamma={g:.3g})", "lmpc", float(g)) for g in gammas]
        plan += [("PT-MPC", "ptmpc", math.nan), ("AT-MPC", "atmpc", math.nan)]
        sims: list[tuple[str, str, float, object | None, str | None]] = []
        t0 = time.perf_counter()
        for label, kind, gamma in plan:
            try:
                ctrl = make_controller(kind, road, v_ref_mps, params, gamma=0.0 if kind != "lmpc" else gamma,
                                       mpc_config=mpc_cfg, pretuned=pre, tuner=tuner)
                res = simulate(road, ctrl, v_ref_mps, eval_margin_m=cfg.eval_margin_m)
                sims.append((label, kind, gamma, res, None))
                m = res.metrics
                log(f"{road.name}: {label:18s} avg {m.avg_speed_mps:.3f} m/s, {m.fuel_kg:.4f} kg, {m.mpg:.2f} mpg, "
                    f"{m.gear_shifts} shifts, step {m.step_ms_median:.3f} ms ({res.runtime_s:.1f} s)")
            except Exception as exc:  # noqa: BLE001 - one failed run must not lose the others
                sims.append((label, kind, gamma, None, f"{type(exc).__name__}: {exc}"))
                log(f"{road.name}: {label} failed: {type(exc).__name__}: {exc}")
            tick(f"{road.name}: {label}")
        timings["simulations_s"] = time.perf_counter() - t0
        caught = sorted({f"{w.category.__name__}: {w.message}" for w in wlist})
    for message in caught:
        log(f"{road.name}: warning: {message}")

    def gap_of(res) -> FrontierGap:  # noqa: ANN001
        if res is None:
            return FrontierGap(math.nan, math.nan, False)
        return frontier_gap(frontier.avg_speed_mps, frontier.fuel_kg, res.metrics.avg_speed_mps,
                            res.metrics.fuel_kg)

    pi_res = sims[0][3]
    pi_gap = gap_of(pi_res)
    runs = []
    for label, kind, gamma, res, err in sims:
        gap = gap_of(res)
        if res is None or pi_res is None:
            saving, saving_gap = math.nan, math.nan
        else:
            saving = saving_pct(pi_res.metrics.fuel_kg, res.metrics.fuel_kg)
            saving_gap = pi_gap.gap_pct - gap.gap_pct
        runs.append(ControllerRun(road=road.name, label=label, kind=kind, gamma=gamma, sim=res, gap=gap,
                                  saving_vs_pi_pct=saving, saving_vs_pi_gap_pp=saving_gap, error=err))
    timings["total_s"] = time.perf_counter() - t_road
    return RoadExperiment(road=road, v_ref_mps=float(v_ref_mps), evaluated=ev, frontier=frontier, pretuned=pre,
                          gammas=gammas, predicted_gamma=np.asarray(predicted, dtype=float), runs=tuple(runs),
                          timings_s=timings, warnings=tuple(caught))


# ---------------------------------------------------------------------------------------------------
# The paper's claims
# ---------------------------------------------------------------------------------------------------

def _fmt_roads(values: dict[str, float], fmt: str = "{:+.2f}") -> str:
    return ", ".join(f"{k} {fmt.format(v)}" for k, v in values.items())


def _claim_dp_vs_pi(roads: tuple[RoadExperiment, ...], c: ClaimCriteria) -> Claim:
    lo, hi = c.dp_vs_pi_pct
    paper = "Comparing PI to DP, the best solution on the Pareto line, fuel economy improves by 4 % on average."
    criterion = (f"held if the mean over the roads of 100*(mpg_DP - mpg_PI)/mpg_PI, the DP optimum replayed open "
                 f"loop on the plant against PI, lies within {lo:g}..{hi:g} %")
    replay: dict[str, float] = {}
    bound: dict[str, float] = {}
    for ex in roads:
        dp, pi = ex.run("DP").metrics, ex.run("PI").metrics
        if dp is not None and pi is not None:
            replay[ex.road.name] = 100.0 * (dp.mpg - pi.mpg) / pi.mpg
        g = ex.run("PI").gap.gap_pct
        if math.isfinite(g):
            # fuel_PI = F(v_PI)*(1 + g/100), so the optimum's economy gain over PI at PI's speed is g itself.
            bound[ex.road.name] = g
    if not replay:
        return Claim("dp_vs_pi", paper, criterion, "DP replay or PI did not finish on any road", math.nan, None)
    mean = float(np.mean(list(replay.values())))
    measured = (f"DP replay vs PI: {_fmt_roads(replay)} %, mean {mean:+.2f} %. The DP frontier at PI's own "
                f"average speed (the model's optimum, no plant mismatch) beats PI by {_fmt_roads(bound)} %"
                + (f", mean {np.mean(list(bound.values())):+.2f} %" if bound else ""))
    return Claim("dp_vs_pi", paper, criterion, measured, mean, bool(lo <= mean <= hi))


def _claim_atmpc_close(roads: tuple[RoadExperiment, ...], c: ClaimCriteria) -> Claim:
    paper = ("AT-MPC produces a result close to DP on all road profiles, and close to PT-MPC (the network "
             "reproduces the inverse-optimization gammas).")
    criterion = (f"held if on every road |gap_AT - gap_PT| <= {c.close_to_ptmpc_pp:g} percentage points and "
                 f"|gap_AT| <= {c.close_to_frontier_pct:g} %, gaps to the DP frontier at each run's own speed")
    at: dict[str, float] = {}
    pt: dict[str, float] = {}
    for ex in roads:
        at[ex.road.name] = ex.run("AT-MPC").gap.gap_pct
        pt[ex.road.name] = ex.run("PT-MPC").gap.gap_pct
    if not all(math.isfinite(v) for v in (*at.values(), *pt.values())):
        return Claim("atmpc_close", paper, criterion, "AT-MPC or PT-MPC did not finish on every road", math.nan,
                     False)
    diff = {k: abs(at[k] - pt[k]) for k in at}
    worst = max(diff.values())
    held = all(diff[k] <= c.close_to_ptmpc_pp and abs(at[k]) <= c.close_to_frontier_pct for k in at)
    measured = (f"gap to the frontier, AT-MPC: {_fmt_roads(at)} %; PT-MPC: {_fmt_roads(pt)} %; "
                f"|AT - PT| largest {worst:.2f} pp")
    return Claim("atmpc_close", paper, criterion, measured, worst, bool(held))


def _claim_no_single_gamma(roads: tuple[RoadExperiment, ...], c: ClaimCriteria) -> Claim:
    paper = "A fixed value of gamma does not produce desirable results for all road profiles and set points."
    criterion = (f"held if no fixed gamma is within {c.gamma_regret_pp:g} pp of the best fixed gamma's gap on "
                 f"every road: gap(gamma) per road is interpolated linearly in log(gamma) between the swept "
                 f"values and tested at every swept gamma inside all roads' sweep ranges; if those ranges do not "
                 f"overlap, held if the best gamma differs between roads")
    curves = []
    for ex in roads:
        pts = [(math.log(r.gamma), r.gap.gap_pct) for r in ex.lmpc_runs if math.isfinite(r.gap.gap_pct)]
        if len(pts) >= 2:
            x, y = np.array(pts).T
            curves.append((ex.road.name, x, y, float(y.min()), float(math.exp(x[int(np.argmin(y))]))))
    if len(curves) < 2:
        return Claim("no_single_gamma", paper, criterion, "needs two roads with a finished gamma sweep", math.nan,
                     None)
    best = {name: g for name, _, _, _, g in curves}
    lo = max(x[0] for _, x, _, _, _ in curves)
    hi = min(x[-1] for _, x, _, _, _ in curves)
    if lo > hi:
        differ = len({round(math.log10(g), 6) for g in best.values()}) > 1
        measured = (f"best fixed gamma per road: {_fmt_roads(best, '{:.3g}')}; the sweep ranges do not overlap "
                    f"(no gamma was tried on every road)")
        return Claim("no_single_gamma", paper, criterion, measured, math.nan, bool(differ))
    cand = np.unique(np.concatenate([[lo, hi]] + [x[(x >= lo) & (x <= hi)] for _, x, _, _, _ in curves]))
    regret = np.max([np.interp(cand, x, y) - b for _, x, y, b, _ in curves], axis=0)
    i = int(np.argmin(regret))
    value = float(regret[i])
    edge = [ex.road.name for ex in roads if ex.best_at_sweep_edge]
    measured = (f"best fixed gamma per road: {_fmt_roads(best, '{:.3g}')}; the most universal gamma, "
                f"{math.exp(cand[i]):.3g}, is {value:.2f} pp above the best on its worst road"
                + (f" (on {', '.join(edge)} the best gamma is at the edge of the sweep)" if edge else ""))
    return Claim("no_single_gamma", paper, criterion, measured, value, bool(value > c.gamma_regret_pp))


def _claim_step_time(roads: tuple[RoadExperiment, ...], c: ClaimCriteria) -> Claim:
    paper = f"The median run time of each MPC step was {PAPER_STEP_MS / 1000:g} s (IPOPT, MATLAB)."
    criterion = (f"held if AT-MPC's median controller step (network + QP) is below {c.step_ms_max:g} ms on every "
                 f"road, i.e. at least {PAPER_STEP_MS / c.step_ms_max:g} times faster than the paper's")
    step = {ex.road.name: ex.run("AT-MPC").metrics.step_ms_median for ex in roads
            if ex.run("AT-MPC").metrics is not None}
    solve = {ex.road.name: ex.run("AT-MPC").metrics.solve_ms_median for ex in roads
             if ex.run("AT-MPC").metrics is not None}
    if len(step) < len(roads) or not step:
        return Claim("step_time", paper, criterion, "AT-MPC did not finish on every road", math.nan, False)
    worst = max(step.values())
    measured = (f"AT-MPC step median {_fmt_roads(step, '{:.3f}')} ms (QP solve alone {_fmt_roads(solve, '{:.3f}')} ms)"
                f"; {PAPER_STEP_MS / worst:.0f}x below the paper's 80 ms")
    return Claim("step_time", paper, criterion, measured, worst, bool(worst < c.step_ms_max))


def evaluate_claims(roads: tuple[RoadExperiment, ...], criteria: ClaimCriteria | None = None) -> tuple[Claim, ...]:
    """The paper's four claims of section 7, each decided from the measured numbers by ``criteria``."""
    c = criteria if criteria is not None else ClaimCriteria()
    return (_claim_dp_vs_pi(roads, c), _claim_atmpc_close(roads, c), _claim_no_single_gamma(roads, c),
            _claim_step_time(roads, c))


# ---------------------------------------------------------------------------------------------------
# The network
# ---------------------------------------------------------------------------------------------------

def _test_set(tuner, report, dataset) -> tuple[np.ndarray | None, np.ndarray | None]:  # noqa: ANN001
    """gamma of the test rows: (inverse optimization, network), or (None, None) without the rows."""
    if report is None or dataset is None or report.test_index.size == 0:
        return None, None
    idx = np.asarray(report.test_index, dtype=int)
    if idx.max(initial=-1) >= dataset.n_samples:
        return None, None
    return np.asarray(dataset.y[idx], dtype=float), np.asarray(tuner.predict(dataset.X[idx]), dtype=float)


def _dataset_info(dataset, spec) -> dict[str, object]:  # noqa: ANN001
    if dataset is None:
        return {"road": spec.road, "set_points_mps": list(spec.set_points_mps), "length_m": spec.length_m,
                "n_samples": None, "spec_hash": None}
    b = dataset.build
    return {"road": dataset.road_name, "set_points_mps": [v for v, _ in dataset.n_per_set_point],
            "length_m": spec.length_m, "n_samples": dataset.n_samples, "spec_hash": dataset.spec_hash,
            "units_cached": None if b is None else b.n_cached, "units_computed": None if b is None else b.n_computed,
            "build_runtime_s": None if b is None else b.runtime_s}


def obtain_network(config: ReproduceConfig, scheduler: str | None = None, progress: bool = True,
                   log=_noop) -> NetworkOutcome:  # noqa: ANN001
    """The AT-MPC network of a :func:`reproduce` run: a stored model when it fits, else trained now.

    Full run (``config.quick`` False): the model in ``config.model_dir`` or the user's default model
    (:func:`~ecocruise.dataset.default_model_dir`) is loaded when it loads, as
    :func:`~ecocruise.dataset.default_tuner` does; otherwise it is trained there by
    :func:`~ecocruise.dataset.train_tuner` on ``config.dataset_spec`` (the dataset's units are cached, so only
    missing ones are computed, on ``scheduler`` if given). Quick run: the same in the quick model's own
    folder (``cache_dir()/quick-model``), reused only if it was trained with the same settings on the same
    dataset (same content hash), so it never stands in for, or replaces, the default model.
    """
    from .dataset import DatasetSpec, GammaDataset, cache_dir, default_model_dir, train_tuner
    from .tuner import GammaTuner, TunerConfig

    t0 = time.perf_counter()
    spec = config.dataset_spec if config.dataset_spec is not None else DatasetSpec()
    tcfg = config.tuner_config if config.tuner_config is not None else TunerConfig()
    if config.model_dir is not None:
        model_dir = Path(config.model_dir).expanduser()
    else:
        model_dir = (cache_dir() / QUICK_MODEL_DIRNAME) if config.quick else default_model_dir()
    tuner = dataset = None
    if (model_dir / "manifest.json").exists():
        try:
            tuner = GammaTuner.load(model_dir)
        except ValueError as exc:
            log(f"network: the model in {model_dir} is unusable ({exc}); retraining it")
        else:
            try:
                dataset = GammaDataset.load(model_dir / "dataset.npz")
            except ValueError:
                dataset = None
            current = spec.spec_hash()
            same = dataset is not None and dataset.spec_hash == current
            if config.quick and not (same and tuner.config == tcfg):
                log(f"network: the quick model in {model_dir} was trained with other settings or code; retraining")
                tuner = dataset = None
            elif not same:
                log(f"network: note: the model in {model_dir} was trained on a dataset other than the current "
                    f"specification (settings or code changed); using it as it is ('ecocruise train' refreshes it)")
    if tuner is not None:
        report = tuner.report
        source = "loaded"
        log(f"network: loaded {model_dir}")
    else:
        km = "all" if spec.length_m is None else f"the first {spec.length_m / 1000:g} km"
        log(f"network: training on {km} of {spec.road} at {len(spec.set_points_mps)} set points, at most "
            f"{tcfg.max_epochs} epochs, into {model_dir}")
        tuner, report, dataset = train_tuner(spec, tcfg, out_dir=model_dir, executor=config.dataset_executor,
                                             scheduler=scheduler, progress=progress, log=log)
        source = "trained"
    actual, predicted = _test_set(tuner, report, dataset)
    runtime = time.perf_counter() - t0
    m = tuner.metrics
    if m is not None:
        log(f"network ({source}, {runtime:.1f} s): test MSE {m.mse_scaled:.3g} scaled / {m.mse:.3g}, MAE "
            f"{m.mae_scaled:.3g} scaled / {m.mae:.3g} on {m.n_samples} samples")
    return NetworkOutcome(tuner=tuner, report=report, test_actual=actual, test_predicted=predicted,
                          model_dir=str(model_dir), source=source, dataset=_dataset_info(dataset, spec),
                          runtime_s=runtime)


# ---------------------------------------------------------------------------------------------------
# reproduce
# ---------------------------------------------------------------------------------------------------

def paper_cases(road_length_m: float | None = None) -> list[tuple[Road, float]]:
    """The built-in test roads with the paper's set points (rp1 and rp2 at 30 m/s, arp at 25 m/s).

    ``road_length_m`` cuts each to its first metres (the quick run).
    """
    from .roads_io import builtin_road

    return [(_cut(builtin_road(name), road_length_m), v) for name, v in PAPER_CASES]


def _cut(road: Road, length_m: float | None) -> Road:
    if length_m is None or road.length_m <= length_m + 1e-9 * length_m:
        return road
    return road.segment(0.0, length_m, name=road.name)


#: Output files of :func:`reproduce` (name -> file inside the output folder).
OUTPUT_FILES = {"results_json": "results.json", "results_csv": "results.csv", "summary_csv": "run_summary.csv",
                "fig_fuel_economy": "fig1_fuel_economy.png", "fig_trajectories": "fig2_trajectories.png",
                "fig_gamma": "fig3_gamma.png", "fig_network": "fig4_network.png", "report_html": "report.html",
                "run_log": "run.log"}


def reproduce(out_dir: str | os.PathLike[str], quick: bool = False, scheduler: str | None = None,
              roads: list[tuple[Road, float]] | None = None, progress: bool = True, log=None,  # noqa: ANN001
              config: ReproduceConfig | None = None) -> ReproduceResult:
    """The paper's results section end to end: network, then every controller on every road, figures, report.

    Parameters
    ----------
    out_dir : output folder (created); every file is written atomically (see :data:`OUTPUT_FILES`)
    quick : the smoke-test settings (:meth:`ReproduceConfig.quick_run`) instead of the full ones
    scheduler : Dask scheduler address for the network's training set (the road runs stay local)
    roads : ``(road, v_ref [m/s])`` pairs; default the paper's (:func:`paper_cases`). Roads longer than
        ``config.road_length_m`` are cut to it.
    progress : tqdm progress bars on stderr
    log : callable taking one message line (they also go to ``run.log``); default: none
    config : settings; overrides ``quick`` when given

    Returns
    -------
    ReproduceResult

    Notes
    -----
    On each road (:func:`evaluate_road`): DP over the whole road, gamma(k) by inverse optimization, the DP
    frontier on the evaluated stretch (the road minus its last ``eval_margin_m``, terminal speed >= Vref), then
    PI, the DP replay, the LMPC sweep, PT-MPC and AT-MPC on the plant. Each run's gap to the frontier at its
    own average speed (:func:`frontier_gap`) and its saving against PI follow; :func:`evaluate_claims`
    decides the paper's claims.
    """
    from tqdm import tqdm

    from . import report as rp

    cfg = config if config is not None else (ReproduceConfig.quick_run() if quick else ReproduceConfig.full())
    out = Path(out_dir).expanduser()
    out.mkdir(parents=True, exist_ok=True)
    lines: list[str] = []
    user_log = log if log is not None else _noop

    def say(message: str) -> None:
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        lines.append(f"{stamp} {message}")
        if progress:
            # Clear and redraw any live progress bar around the line, so the two do not interleave.
            with tqdm.external_write_mode(file=sys.stderr):
                user_log(message)
        else:
            user_log(message)

    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    try:
        cases = roads if roads is not None else paper_cases()
        cases = [(_cut(r, cfg.road_length_m), float(v)) for r, v in cases]
        if not cases:
            raise ValueError("no roads to evaluate")
        for r, v in cases:  # fail on bad input before the long work
            check_case(r, v, cfg)
        names = [r.name for r, _ in cases]
        if len(set(names)) != len(names):
            raise ValueError(f"road names must be distinct (they key the results), got {names}")
        say(f"reproduce ({'quick' if cfg.quick else 'full'}) into {out}: "
            + ", ".join(f"{r.name} ({r.length_m / 1000:.1f} km, {v:g} m/s)" for r, v in cases))
        network = obtain_network(cfg, scheduler=scheduler, progress=progress, log=say)
        timings["network_s"] = network.runtime_s
        n_units = sum(2 + cfg.n_gammas + 3 for _ in cases)
        bar = tqdm(total=n_units, desc="reproduce", unit="run", file=sys.stderr, disable=not progress, leave=False)
        experiments: list[RoadExperiment] = []
        try:
            for r, v in cases:
                def tick(what: str) -> None:
                    bar.set_postfix_str(what, refresh=False)
                    bar.update(1)

                ex = evaluate_road(r, v, network.tuner, cfg, log=say, tick=tick)
                experiments.append(ex)
                timings[f"road_{r.name}_s"] = ex.timings_s["total_s"]
        finally:
            bar.close()
        roads_done = tuple(experiments)
        claims = evaluate_claims(roads_done, cfg.criteria)
        for c in claims:
            say(f"claim {c.key}: {'held' if c.held else ('n/a' if c.held is None else 'NOT held')} -- {c.measured}")
        files = {k: str(out / v) for k, v in OUTPUT_FILES.items()}
        t0 = time.perf_counter()
        rp.plot_fuel_economy(roads_done, files["fig_fuel_economy"])
        first = roads_done[0]
        rp.plot_trajectories(first, files["fig_trajectories"])
        rp.plot_inverse(first.pretuned.inverse, first.road, files["fig_gamma"], predicted=first.predicted_gamma)
        rp.plot_network(network, files["fig_network"])
        timings["figures_s"] = time.perf_counter() - t0
        timings["total_s"] = time.perf_counter() - t_start
        result = ReproduceResult(out_dir=str(out), config=cfg, roads=roads_done, network=network, claims=claims,
                                 timings_s=timings, files=files)
        t0 = time.perf_counter()
        rp.write_table_csv(files["results_csv"], result.rows(), RESULT_COLUMNS)
        rp.write_table_csv(files["summary_csv"], _summary_rows(result), ("section", "name", "value"))
        rp.write_reproduce_html(result, files["report_html"])
        timings["report_s"] = time.perf_counter() - t0
        timings["total_s"] = time.perf_counter() - t_start
        rp.write_json(files["results_json"], result.to_json())
        say(f"reproduce done in {timings['total_s']:.1f} s; results in {out}")
        return result
    finally:
        # The log is written last (or on failure, up to the failure), so the results never lack their log.
        from ._atomic import write_text_atomic

        write_text_atomic(out / OUTPUT_FILES["run_log"], "\n".join(lines) + "\n")


def _summary_rows(result: ReproduceResult) -> list[dict[str, object]]:
    """``run_summary.csv``: the network's test metrics, the claims and the timings as (section, name, value)."""
    rows: list[dict[str, object]] = []
    for k, v in result.network.summary().items():
        if not isinstance(v, dict | list):
            rows.append({"section": "network", "name": k, "value": v})
    for c in result.claims:
        rows.append({"section": "claim", "name": c.key, "value": "n/a" if c.held is None else ("held" if c.held
                                                                                             else "not held")})
        rows.append({"section": "claim_value", "name": c.key, "value": c.value})
    for k, v in result.timings_s.items():
        rows.append({"section": "timing_s", "name": k, "value": v})
    for ex in result.roads:
        for k, v in ex.timings_s.items():
            rows.append({"section": f"timing_s_{ex.road.name}", "name": k, "value": v})
    return rows
