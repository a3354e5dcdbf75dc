"""``reproduce``: the paper's results section end to end, from the network to the report.

It obtains the AT-MPC networks, one per formulation (:func:`obtain_network`: the paper's gamma, the eco
formulation's relative price of time), runs the evaluation grid of
:mod:`ecocruise.evaluation` over the roads and set points, decides the paper's claims
(:mod:`ecocruise.evaluation`), and writes the figures, tables and the HTML report (:mod:`ecocruise.evaluation`) into a
staging folder whose files are moved in together at the end.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..control import MPCConfig
from ..model import Road
from ._cases import _cut, vehicle_set_points, with_vehicle_set_points
from ._claims import Claim, evaluate_claims
from ._config import QUICK_MODEL_DIRNAME, ReproduceConfig
from ._experiments import (
    RESULT_COLUMNS,
    RoadExperiment,
    _noop,
    check_case,
    evaluate_grid,
    expand_cases,
)
from ._steptiming import StepTiming, time_steps_alone
from ._traffic_grid import LIMIT_COLUMNS, TRAFFIC_COLUMNS, TrafficResult, traffic_claims, traffic_grid

__all__ = ["NetworkOutcome", "PendingNetwork", "ReproduceResult", "OUTPUT_FILES", "PARTIAL_DIRNAME", "obtain_network",
           "reproduce", "reproduce_vehicles", "VehicleComparison", "comparison_rows", "COMPARISON_CONTROLLERS",
           "COMPARISON_FILES", "VEHICLES_DIRNAME"]


@dataclass(frozen=True, eq=False)
class NetworkOutcome:
    """A network used by AT-MPC (gamma, paper) or AT-Eco-MPC (lambda / lambda0, eco) and how it was obtained.

    Attributes
    ----------
    tuner : the :class:`~ecocruise.tuning.GammaTuner` (its ``target`` and ``formulation`` say which weight)
    report : its :class:`~ecocruise.tuning.TrainingReport` (from the fit or the model manifest; may be None)
    test_actual, test_predicted : the target on the test set, inverse optimization vs network (None when the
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

    @property
    def formulation(self) -> str:
        """"paper" or "eco": the formulation whose weight the network predicts."""
        return str(getattr(self.tuner, "formulation", "paper"))

    def summary(self) -> dict[str, object]:
        """The network's test metrics and training figures, JSON-ready."""
        m = self.tuner.metrics
        out: dict[str, object] = {
            "formulation": self.formulation, "target": str(getattr(self.tuner, "target", "gamma")),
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


@dataclass(frozen=True, eq=False)
class ReproduceResult:
    """Outcome of :func:`reproduce`: per-road experiments, the network, the claims, timings and files.

    Attributes
    ----------
    out_dir : output folder
    config : the settings used
    roads : one :class:`RoadExperiment` per road, in order
    networks : the AT-MPC networks by formulation ("paper", "eco"), those of ``config.formulations``
    claims : the paper's claims, each held or not
    timings_s : wall time per stage [s] (network, each road, figures, report, total)
    files : output name -> path
    crosschecks : with ``config.crosscheck == "fastsim"``, per case key (``rp1@30``) the
        :meth:`ecocruise.interop.CrossCheck.summary` of its runs under FASTSim, or ``{"error": ...}``
    step_timings : per case key, the AT-Eco-MPC's step timed alone after the grid
        (:class:`~ecocruise.evaluation.StepTiming`; empty without the eco formulation)
    traffic : with ``config.traffic``, the scenario grid (:class:`~ecocruise.evaluation.TrafficResult`)
    """

    out_dir: str
    config: ReproduceConfig
    roads: tuple[RoadExperiment, ...]
    networks: dict[str, NetworkOutcome]
    claims: tuple[Claim, ...]
    timings_s: dict[str, float]
    files: dict[str, str]
    crosschecks: dict[str, dict[str, object]] = field(default_factory=dict)
    step_timings: dict[str, StepTiming] = field(default_factory=dict)
    traffic: TrafficResult | None = None

    @property
    def network(self) -> NetworkOutcome:
        """The paper's gamma network (the eco one when the run evaluated only the eco formulation)."""
        return self.networks.get("paper") or next(iter(self.networks.values()))

    @property
    def tuners(self) -> dict[str, object]:
        """The networks' tuners by formulation (what :func:`~ecocruise.evaluation.evaluate_grid` takes)."""
        return {f: n.tuner for f, n in self.networks.items()}

    def rows(self) -> list[dict[str, object]]:
        """Every road's controller rows (``results.csv``), with FASTSim's figures where the cross-check ran."""
        rows = []
        for ex in self.roads:
            fs = {r["label"]: r for r in self.crosschecks.get(ex.key, {}).get("runs", [])}  # type: ignore[union-attr]
            for run in ex.runs:
                row = run.row()
                hit = fs.get(f"{run.sim.controller} @ {ex.v_ref_mps:g} m/s") if run.sim is not None else None
                if hit is not None:
                    row["fastsim_fuel_ke_kg"] = float(hit["fastsim_fuel_ke_kg"])
                    row["fastsim_saving_vs_pi_equal_speed_pct"] = float(hit["saving_equal_speed_pct_fastsim"])
                rows.append(row)
        return rows

    def settings(self) -> dict[str, object]:
        """The settings that shaped the numbers, JSON-ready."""
        c = self.config
        from .._version import __version__

        mpc = c.mpc_config if c.mpc_config is not None else MPCConfig.for_vehicle(c.vehicle)
        from ..model import vehicle_key

        return {"ecocruise_version": __version__, "quick": c.quick, "vehicle": c.vehicle.name,
                "vehicle_key": vehicle_key(c.vehicle), "coast_model": c.vehicle.coast_model.name,
                "idle_fuel_kg_h": c.vehicle.powertrain.idle_fuel_kg_h,
                "neutral_coasting": bool(c.vehicle.powertrain.neutral_coasting), "n_gammas": c.n_gammas,
                "gamma_percentiles": list(c.gamma_percentiles), "n_frontier": c.n_frontier,
                "frontier_halfwidth_mps": c.frontier_halfwidth_mps, "road_length_m": c.road_length_m,
                "eval_margin_m": c.eval_margin_m, "mpc_horizon": mpc.horizon,
                "mpc_terminal_weight": mpc.terminal_weight, "mpc_solver": mpc.solver,
                "frontier_method": f"{c.dp_method} DP on each road minus its last eval_margin_m, terminal speed >= "
                                   "Vref; each optimum replayed open loop on the plant (the plant frontier)",
                "dp_replay": f"{c.dp_method} DP over the whole road at Vref, torque fed open loop to the plant "
                             "(with the torque-lag feed-forward)",
                "fuel_comparison": "kinetic-energy-corrected fuel (fuel_ke_kg); equal-speed saving against the PI "
                                   "line; gap to the plant frontier",
                "set_points_mps": list(c.set_points_mps), "pi_line_offsets_mps": list(c.pi_line_offsets_mps),
                "pi_line_degree": c.pi_line_degree, "pi_brake_offset_mps": c.pi_brake_offset_mps,
                "executor": c.executor, "dp_method": c.dp_method,
                "dp_speed_halfwidth_mps": c.dp_speed_halfwidth_mps,
                "crosscheck": c.crosscheck, "traffic": c.traffic,
                "criteria": {"dp_vs_pi_pct": list(c.criteria.dp_vs_pi_pct),
                             "close_to_ptmpc_pp": c.criteria.close_to_ptmpc_pp,
                             "close_to_frontier_pct": c.criteria.close_to_frontier_pct,
                             "gamma_regret_pp": c.criteria.gamma_regret_pp,
                             "step_ms_max": c.criteria.step_ms_max,
                             "speed_tolerance_mps": c.criteria.speed_tolerance_mps,
                             "dp_share_min": c.criteria.dp_share_min,
                             "at_eco_saving_goals_pct": [list(g) for g in c.criteria.at_eco_saving_goals_pct],
                             "at_eco_step_ms_max": c.criteria.at_eco_step_ms_max},
                "formulations": list(c.formulations), "eco_lambda_factors": list(c.eco_lambda_factors)}

    def to_json(self) -> dict[str, object]:
        """The whole result as one JSON-ready object (``results.json``; NaN stays NaN here)."""
        return {"settings": self.settings(), "results": self.rows(),
                "roads": [ex.summary() for ex in self.roads], "network": self.network.summary(),
                "crosscheck": dict(self.crosschecks),
                "networks": {f: n.summary() for f, n in self.networks.items()},
                "claims": [{**asdict(c), "verdict": c.verdict} for c in self.claims], "timings_s": dict(self.timings_s),
                "step_timings": {k: asdict(t) for k, t in self.step_timings.items()},
                "traffic": None if self.traffic is None else self.traffic.to_json(),
                "files": dict(self.files)}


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


class PendingNetwork:
    """A network whose training set is built and whose fit is still to run (:meth:`finish`).

    :func:`obtain_network` returns one with ``defer_fit=True``, so that the single-threaded fit can run beside
    other work (the first wave of the evaluation grid) instead of leaving a core idle.
    """

    def __init__(self, finish) -> None:  # noqa: ANN001 - a zero-argument callable returning a NetworkOutcome
        self._finish = finish

    def finish(self) -> NetworkOutcome:
        """Fit the network, save it and return its :class:`NetworkOutcome`."""
        return self._finish()


def obtain_network(config: ReproduceConfig, scheduler: str | None = None, progress: bool = True,
                   log=_noop, defer_fit: bool = False,  # noqa: ANN001
                   formulation: str = "paper") -> NetworkOutcome | PendingNetwork:
    """The AT-MPC network of ``formulation`` for a :func:`reproduce` run: a stored model when it fits, else
    trained now.

    The training set is ``config.dataset_spec`` in ``formulation`` (the same road, set points and DP; the
    weight recovered is that formulation's). The eco network's folder is the paper one's with ``-eco``
    appended (``model-eco``, ``quick-model-eco``, or ``config.model_dir + "-eco"``).

    Full run (``config.quick`` False): the model in ``config.model_dir`` or the user's default model
    (:func:`~ecocruise.tuning.default_model_dir`) is loaded when it loads, as
    :func:`~ecocruise.tuning.default_tuner` does; otherwise it is trained there by
    :func:`~ecocruise.tuning.train_tuner` on ``config.dataset_spec`` (the dataset's units are cached, so only
    missing ones are computed, on ``scheduler`` if given). Quick run: the same in the quick model's own
    folder (``cache_dir()/quick-model``), reused only if it was trained with the same settings on the same
    dataset (same content hash), so it never stands in for, or replaces, the default model.

    With ``defer_fit`` a network that has to be trained comes back as a :class:`PendingNetwork`: its training
    set is built (on the process pool or ``scheduler``), its fit runs when :meth:`PendingNetwork.finish` is called.
    """
    import dataclasses

    from ..tuning import (
        DatasetSpec,
        GammaDataset,
        GammaTuner,
        TunerConfig,
        build_dataset,
        cache_dir,
        default_model_dir,
        fit_tuner,
        target_of_formulation,
    )
    from ..tuning._dataset import model_dirname

    t0 = time.perf_counter()
    target = target_of_formulation(formulation)
    spec = config.dataset_spec if config.dataset_spec is not None else DatasetSpec()
    if spec.formulation.name != formulation:
        spec = dataclasses.replace(spec, formulation=formulation, inverse_config=None)
    if spec.params != config.vehicle:  # the network learns the weights of the run's own vehicle
        spec = dataclasses.replace(spec, params=config.vehicle)
    # ... for the MPC the run evaluates (its torque bounds and band are the inverse optimization's KKT system).
    run_mpc = config.mpc_config if config.mpc_config is not None else MPCConfig.for_vehicle(config.vehicle)
    if spec.mpc_config != run_mpc:
        spec = dataclasses.replace(spec, mpc_config=run_mpc)
    tcfg = config.tuner_config if config.tuner_config is not None else TunerConfig()
    if config.model_dir is not None:
        base = Path(config.model_dir).expanduser()
        model_dir = base.with_name(model_dirname(formulation, config.vehicle, base=base.name))
    elif config.quick:
        model_dir = cache_dir() / model_dirname(formulation, config.vehicle, base=QUICK_MODEL_DIRNAME)
    else:
        model_dir = default_model_dir(formulation, config.vehicle)
    tuner = dataset = None
    if (model_dir / "manifest.json").exists():
        try:
            tuner = GammaTuner.load(model_dir, expected_target=target)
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
    def outcome(tuner, report, dataset, source: str) -> NetworkOutcome:  # noqa: ANN001
        actual, predicted = _test_set(tuner, report, dataset)
        runtime = time.perf_counter() - t0
        m = tuner.metrics
        if m is not None:
            log(f"network ({formulation}, {source}, {runtime:.1f} s): test MSE {m.mse_scaled:.3g} scaled / "
                f"{m.mse:.3g}, MAE "
                f"{m.mae_scaled:.3g} scaled / {m.mae:.3g} on {m.n_samples} samples")
        return NetworkOutcome(tuner=tuner, report=report, test_actual=actual, test_predicted=predicted,
                              model_dir=str(model_dir), source=source, dataset=_dataset_info(dataset, spec),
                              runtime_s=runtime)

    if tuner is not None:
        log(f"network ({formulation}): loaded {model_dir}")
        return outcome(tuner, tuner.report, dataset, "loaded")
    km = "all" if spec.length_m is None else f"the first {spec.length_m / 1000:g} km"
    log(f"network ({formulation}): training on {km} of {spec.road} at {len(spec.set_points_mps)} set points, at most "
        f"{tcfg.max_epochs} epochs, into {model_dir}")
    built = build_dataset(spec, executor=config.dataset_executor, scheduler=scheduler, progress=progress, log=log)

    def finish() -> NetworkOutcome:
        fitted, report = fit_tuner(built, spec, tcfg, out_dir=model_dir, log=log, started_s=t0)
        return outcome(fitted, report, built, "trained")

    return PendingNetwork(finish) if defer_fit else finish()


class _BackgroundFit:
    """Run a :class:`PendingNetwork`'s fit in a daemon thread (a Ctrl-C of the run does not wait for it)."""

    def __init__(self, pending: PendingNetwork) -> None:
        import threading

        self._pending = pending
        self._outcome: NetworkOutcome | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="ecocruise-network-fit", daemon=True)

    def _run(self) -> None:
        try:
            self._outcome = self._pending.finish()
        except BaseException as exc:  # noqa: BLE001 - handed to the thread that waits for the result
            self._error = exc

    def start(self) -> None:
        if self._thread.ident is None:
            self._thread.start()

    def result(self) -> NetworkOutcome:
        """Wait for the fit (starting it if it has not started) and return the network."""
        self.start()
        self._thread.join()
        if self._error is not None:
            raise self._error
        assert self._outcome is not None
        return self._outcome

    def tuner(self):  # noqa: ANN201 - a GammaTuner
        """The fitted network's tuner (waits for the fit)."""
        return self.result().tuner


# ---------------------------------------------------------------------------------------------------
# reproduce
# ---------------------------------------------------------------------------------------------------

#: Staging folder of a :func:`reproduce` run inside its output folder; what a failed run leaves behind.
PARTIAL_DIRNAME = ".partial"

#: Output files of :func:`reproduce` (name -> file inside the output folder).
OUTPUT_FILES = {"results_json": "results.json", "results_csv": "results.csv", "summary_csv": "run_summary.csv",
                "fig_fuel_economy": "fig1_fuel_economy.png", "fig_trajectories": "fig2_trajectories.png",
                "fig_gamma": "fig3_gamma.png", "fig_network": "fig4_network.png",
                "fig_savings": "fig5_savings_vs_set_point.png", "report_html": "report.html",
                "run_log": "run.log"}
#: The further files of a run with traffic scenarios (``ReproduceConfig.traffic``).
TRAFFIC_FILES = {"traffic_csv": "traffic.csv", "limits_csv": "speed_limits.csv", "fig_traffic": "fig6_traffic.png"}


def reproduce(out_dir: str | os.PathLike[str], quick: bool = False, scheduler: str | None = None,
              roads: list[tuple[Road, float]] | None = None, progress: bool = True, log=None,  # noqa: ANN001
              config: ReproduceConfig | None = None,
              crosscheck: Callable[[tuple[RoadExperiment, ...], Callable[[str], None]], dict] | None = None,
              ) -> ReproduceResult:
    """The paper's results section end to end: network, then every controller on every road, figures, report.

    Parameters
    ----------
    out_dir : output folder (created). The run writes into a staging folder inside it, ``.partial``, and moves
        its files (:data:`OUTPUT_FILES`) into ``out_dir`` together when it has finished, so an earlier complete
        run is never mixed with a partial one. A run that fails or is interrupted leaves its log, with the
        reason, in ``out_dir/.partial/run.log`` and the earlier run's files untouched.
    quick : the smoke-test settings (:meth:`ReproduceConfig.quick_run`) instead of the full ones
    scheduler : Dask scheduler address for the network's training set and the evaluation grid
    roads : ``(road, v_ref [m/s])`` pairs; default the paper's (:func:`~ecocruise.evaluation.paper_cases`), at the
        vehicle's own set point where it has one (:func:`~ecocruise.evaluation.vehicle_set_points`: the truck's
        22 m/s, with its extra and training set points). Roads longer than ``config.road_length_m`` are cut to
        it. Each road is also evaluated at ``config.set_points_mps``.
    progress : tqdm progress bars on stderr
    log : callable taking one message line (they also go to ``run.log``); default: none
    config : settings; overrides ``quick`` when given
    crosscheck : the cross-check of every case's runs against an independent model, required when
        ``config.crosscheck`` names one ("fastsim": :func:`ecocruise.interop.fastsim_crosschecks`, which the
        command line passes); it takes the finished cases and the log function and returns, per case key, a
        summary or ``{"error": ...}``

    Returns
    -------
    ReproduceResult

    Notes
    -----
    The evaluation grid (:func:`~ecocruise.evaluation.evaluate_grid`) runs on every road at its own set point and at
    ``config.set_points_mps``: DP over the whole road, gamma(k) by inverse optimization, the DP frontier on the
    evaluated stretch (the road minus its last ``eval_margin_m``, terminal speed >= Vref) on the model and
    replayed on the plant, the PI line, then the DP replay, the LMPC sweep, PT-MPC and AT-MPC on the plant.
    :func:`evaluate_claims` decides the paper's claims on the roads' own set points.
    """
    from tqdm import tqdm

    from . import _report as rp

    cfg = config if config is not None else (ReproduceConfig.quick_run() if quick else ReproduceConfig.full())
    if cfg.crosscheck is not None and crosscheck is None:
        # The cross-checks run other tools (ecocruise.interop, a layer above this one): the caller hands them in.
        raise ValueError(f"config.crosscheck={cfg.crosscheck!r} needs its runner: pass "
                         "crosscheck=ecocruise.interop.fastsim_crosschecks")
    import shutil

    out = Path(out_dir).expanduser()
    out.mkdir(parents=True, exist_ok=True)
    stage = out / PARTIAL_DIRNAME
    if stage.exists():
        shutil.rmtree(stage)  # a stale staging folder of an earlier, interrupted run
    stage.mkdir()
    finished = False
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
        # A vehicle with its own cruise (the truck) runs at its set points and trains at them.
        cfg, own_cases = with_vehicle_set_points(cfg, None)
        cases = roads if roads is not None else own_cases
        cases = [(_cut(r, cfg.road_length_m), float(v)) for r, v in cases]
        if not cases:
            raise ValueError("no roads to evaluate")
        for r, v in cases:  # fail on bad input before the long work
            check_case(r, v, cfg)
        names = [r.name for r, _ in cases]
        if len(set(names)) != len(names):
            raise ValueError(f"road names must be distinct (they key the results), got {names}")
        grid = expand_cases(cases, cfg.set_points_mps)
        say(f"reproduce ({'quick' if cfg.quick else 'full'}) into {out}: "
            + ", ".join(f"{r.name} ({r.length_m / 1000:.1f} km, {v:g} m/s)" for r, v in cases)
            + (f"; also at {', '.join(f'{x:g}' for x in cfg.set_points_mps)} m/s" if cfg.set_points_mps else ""))
        obtained = {f: obtain_network(cfg, scheduler=scheduler, progress=progress, log=say, defer_fit=True,
                                      formulation=f) for f in cfg.formulations}
        t0 = time.perf_counter()
        # Each fit is single-threaded: it runs beside the grid's first wave (which needs no network), on the
        # cores the fits would otherwise leave idle; the second wave waits for them.
        fits = {f: _BackgroundFit(o) for f, o in obtained.items() if isinstance(o, PendingNetwork)}

        def start_fits() -> None:
            for fit in fits.values():
                fit.start()

        tuners = {f: (fits[f].tuner if f in fits else o.tuner) for f, o in obtained.items()}
        roads_done = evaluate_grid(grid, tuners, cfg, scheduler=scheduler, progress=progress, log=say,
                                   on_started=start_fits if fits else None)
        networks = {f: (fits[f].result() if f in fits else o) for f, o in obtained.items()}
        timings["network_s"] = sum(n.runtime_s for n in networks.values())
        timings["grid_s"] = time.perf_counter() - t0
        for ex in roads_done:
            timings[f"road_{ex.key}_s"] = ex.timings_s["total_s"]
        step_timings: dict[str, StepTiming] = {}
        if "eco" in networks:
            # The step goal is about the controller, not the pool's load: rerun it alone (ecocruise.evaluation).
            t0 = time.perf_counter()
            step_timings = time_steps_alone(roads_done, networks["eco"].tuner, cfg.vehicle, cfg.mpc_config,
                                            cfg.eval_margin_m, progress=progress, log=say)
            timings["step_timing_s"] = time.perf_counter() - t0
        crosschecks: dict[str, dict[str, object]] = {}
        if cfg.crosscheck is not None:
            t0 = time.perf_counter()
            crosschecks = crosscheck(roads_done, say)
            timings["crosscheck_s"] = time.perf_counter() - t0
        claims = evaluate_claims(tuple(ex for ex in roads_done if ex.primary), cfg.criteria, all_cases=roads_done,
                                 step_timings=step_timings, quick=cfg.quick)
        traffic = None
        if cfg.traffic:
            t0 = time.perf_counter()
            from ..control import PIGains

            primary = [(ex.road, ex.v_ref_mps) for ex in roads_done if ex.primary]
            eco_tuner = networks["eco"].tuner if "eco" in networks else None
            traffic = traffic_grid(primary, cfg.vehicle, eco_tuner, eval_margin_m=cfg.eval_margin_m,
                                   pi_gains=PIGains.for_vehicle(cfg.vehicle, brake_offset_mps=cfg.pi_brake_offset_mps),
                                   progress=progress, log=say)
            claims = claims + traffic_claims(traffic, quick=cfg.quick)
            timings["traffic_s"] = time.perf_counter() - t0
        for c in claims:
            say(f"claim {c.key}: {c.verdict} -- {c.measured}" + (f" ({c.not_decided})" if c.not_decided else ""))
        outputs = {**OUTPUT_FILES, **(TRAFFIC_FILES if traffic is not None else {})}
        files = {k: str(out / v) for k, v in outputs.items()}
        staged = {k: str(stage / v) for k, v in outputs.items()}
        t0 = time.perf_counter()
        rp.plot_fuel_economy(tuple(ex for ex in roads_done if ex.primary), staged["fig_fuel_economy"])
        rp.plot_savings_vs_set_point(roads_done, staged["fig_savings"])
        first = roads_done[0]
        rp.plot_trajectories(first, staged["fig_trajectories"])
        if first.pretuned is not None:
            rp.plot_inverse(first.pretuned.inverse, first.road, staged["fig_gamma"], predicted=first.predicted_gamma)
        else:  # the eco formulation alone: its lambda(k), and the network's lambda/lambda0 times lambda0
            from ..control import nominal_lambda_kg_s

            lam0 = float(nominal_lambda_kg_s(first.v_ref_mps, cfg.vehicle))
            rp.plot_inverse(first.pretuned_eco.inverse, first.road, staged["fig_gamma"],
                            predicted=lam0 * np.asarray(first.predicted_lambda_ratio, dtype=float))
        rp.plot_network(tuple(networks.values()), staged["fig_network"])
        if traffic is not None and traffic.showcase:
            rp.plot_simulation(traffic.showcase, staged["fig_traffic"], primary[0][0])
        timings["figures_s"] = time.perf_counter() - t0
        timings["total_s"] = time.perf_counter() - t_start
        result = ReproduceResult(out_dir=str(out), config=cfg, roads=roads_done, networks=networks, claims=claims,
                                 timings_s=timings, files=files, crosschecks=crosschecks, step_timings=step_timings,
                                 traffic=traffic)
        t0 = time.perf_counter()
        rp.write_table_csv(staged["results_csv"], result.rows(), RESULT_COLUMNS)
        rp.write_table_csv(staged["summary_csv"], _summary_rows(result), ("section", "name", "value"))
        if traffic is not None:
            rp.write_table_csv(staged["traffic_csv"], traffic.rows(), TRAFFIC_COLUMNS)
            rp.write_table_csv(staged["limits_csv"], traffic.limit_rows(), LIMIT_COLUMNS)
        rp.write_reproduce_html(result, staged["report_html"], figures=staged)
        timings["report_s"] = time.perf_counter() - t0
        timings["total_s"] = time.perf_counter() - t_start
        rp.write_json(staged["results_json"], result.to_json())
        say(f"reproduce done in {timings['total_s']:.1f} s; results in {out}")
        finished = True
        return result
    except BaseException as exc:
        what = "interrupted (Ctrl-C)" if isinstance(exc, KeyboardInterrupt) else f"failed: {type(exc).__name__}: {exc}"
        lines.append(f"{time.strftime('%Y-%m-%d %H:%M:%S')} reproduce {what}; the files of any earlier complete run "
                     f"in {out} are untouched")
        raise
    finally:
        from .._atomic import write_text_atomic

        # The log is written last (or on failure, up to the failure), so the results never lack their log.
        write_text_atomic(stage / OUTPUT_FILES["run_log"], "\n".join(lines) + "\n")
        if finished:
            # Move the complete run in: each file by an atomic rename, all at once at the very end.
            for name in OUTPUT_FILES.values():
                os.replace(stage / name, out / name)
            _move_traffic_files(stage, out)
            shutil.rmtree(stage, ignore_errors=True)


def _move_traffic_files(stage: Path, out: Path) -> None:
    """Move a run's traffic files (:data:`TRAFFIC_FILES`) from ``stage`` into ``out``; where the run has none, an
    earlier run's in ``out`` go, as they do not belong to this one."""
    for name in TRAFFIC_FILES.values():
        if (stage / name).exists():
            os.replace(stage / name, out / name)
        elif (out / name).exists():
            os.remove(out / name)


def _summary_rows(result: ReproduceResult) -> list[dict[str, object]]:
    """``run_summary.csv``: the network's test metrics, the claims and the timings as (section, name, value)."""
    rows: list[dict[str, object]] = []
    for f, net in result.networks.items():
        for k, v in net.summary().items():
            if not isinstance(v, dict | list):
                rows.append({"section": "network" if f == "paper" else f"network_{f}", "name": k, "value": v})
    for c in result.claims:
        rows.append({"section": "claim", "name": c.key, "value": "not decided by a quick run" if c.not_decided else
                     "n/a" if c.held is None else ("held" if c.held else "not held")})
        rows.append({"section": "claim_value", "name": c.key, "value": c.value})
        rows.append({"section": "claim_decided_by", "name": c.key, "value": c.decided_by})
    for k, v in result.timings_s.items():
        rows.append({"section": "timing_s", "name": k, "value": v})
    for ex in result.roads:
        for k, v in ex.timings_s.items():
            rows.append({"section": f"timing_s_{ex.road.name}", "name": k, "value": v})
    return rows


# ---------------------------------------------------------------------------------------------------
# Several vehicles: the same run on each, and one table of their savings
# ---------------------------------------------------------------------------------------------------

#: The controllers of the vehicles' comparison table (each saving is against that vehicle's own PI line).
COMPARISON_CONTROLLERS = ("DP", "PT-MPC", "AT-MPC", "Eco-MPC", "PT-Eco-MPC", "AT-Eco-MPC")
#: Where the second and further vehicles' runs go inside the output folder.
VEHICLES_DIRNAME = "vehicles"
#: The comparison's files in the output folder.
COMPARISON_FILES = {"comparison_csv": "vehicle_comparison.csv", "comparison_html": "vehicles.html"}
#: Columns of ``vehicle_comparison.csv``.
COMPARISON_COLUMNS = ("vehicle", "vehicle_key", "coast_model", "road", "v_ref_mps", "controller", "formulation",
                      "avg_speed_mps", "fuel_ke_kg", "saving_vs_pi_equal_speed_pct", "pi_line_extrapolated")


@dataclass(frozen=True, eq=False)
class VehicleComparison:
    """Outcome of :func:`reproduce_vehicles`: one :class:`ReproduceResult` per vehicle and their savings side by side.

    Attributes
    ----------
    out_dir : output folder (the first vehicle's run; the others in ``vehicles/<key>/``)
    results : vehicle key -> that vehicle's run, in the order run
    summaries : vehicle key -> :meth:`ecocruise.model.VehicleSummary.to_json` (economy, peak efficiency)
    rows : the comparison table, one row per vehicle, case and controller (:data:`COMPARISON_COLUMNS`)
    files : output name -> path (each run's files are in its result)
    """

    out_dir: str
    results: dict[str, ReproduceResult]
    summaries: dict[str, dict[str, object]]
    rows: list[dict[str, object]]
    files: dict[str, str]

    def to_json(self) -> dict[str, object]:
        """JSON-ready: every vehicle's run, the vehicles' summaries and the comparison table."""
        return {"out_dir": self.out_dir, "vehicles": {k: r.to_json() for k, r in self.results.items()},
                "summaries": self.summaries, "comparison": self.rows, "files": self.files}


def comparison_rows(results: dict[str, ReproduceResult]) -> list[dict[str, object]]:
    """The equal-speed savings of :data:`COMPARISON_CONTROLLERS` per vehicle, road and set point."""
    rows: list[dict[str, object]] = []
    for key, res in results.items():
        for r in res.rows():
            if r["controller"] not in COMPARISON_CONTROLLERS:
                continue
            rows.append({"vehicle": res.config.vehicle.name, "vehicle_key": key,
                         "coast_model": res.config.vehicle.coast_model.name, "road": r["road"],
                         "v_ref_mps": r["v_ref_mps"], "controller": r["controller"], "formulation": r["formulation"],
                         "avg_speed_mps": r["avg_speed_mps"], "fuel_ke_kg": r["fuel_ke_kg"],
                         "saving_vs_pi_equal_speed_pct": r["saving_vs_pi_equal_speed_pct"],
                         "pi_line_extrapolated": r["pi_line_extrapolated"]})
    return rows


def reproduce_vehicles(out_dir: str | os.PathLike[str], vehicles, config: ReproduceConfig | None = None,  # noqa: ANN001
                       quick: bool = False, log=None, **kwargs) -> VehicleComparison:  # noqa: ANN001, ANN003
    """:func:`reproduce` on each of ``vehicles``, then a table of their equal-speed savings side by side.

    Parameters
    ----------
    out_dir : output folder. The first vehicle's run is written there as by :func:`reproduce`, each further one
        into ``out_dir/vehicles/<key>/`` (:func:`~ecocruise.model.vehicle_key`); ``vehicle_comparison.csv`` and
        ``vehicles.html`` compare them. Everything is computed in a staging folder (``out_dir/.partial-vehicles``)
        and moved in at the end, so an interrupted run leaves the earlier complete one as it was.
    vehicles : :class:`~ecocruise.model.VehicleParams`, built-in names or vehicle files, distinct
    config : settings shared by every vehicle (its ``vehicle`` is replaced); default as :func:`reproduce`
    quick, log, kwargs : as :func:`reproduce` (``scheduler``, ``roads``, ``progress``)

    Returns
    -------
    VehicleComparison

    Notes
    -----
    Each vehicle trains its own networks (the weights of the paper's formulation and the eco one are recovered
    from that vehicle's DP on trp) and is compared with its own PI line, so a saving is always at equal speed on
    the same vehicle. Whether a conclusion depends on the fuel map shows as a difference between its columns.
    """
    import shutil

    from ..model import load_vehicle, summarize_vehicle, vehicle_key
    from . import _report as rp

    cfg = config if config is not None else (ReproduceConfig.quick_run() if quick else ReproduceConfig.full())
    loaded = [load_vehicle(v) for v in vehicles]
    keys = [vehicle_key(v) for v in loaded]
    if not loaded:
        raise ValueError("no vehicles to reproduce")
    if len(set(keys)) != len(keys):
        raise ValueError(f"the vehicles must be distinct, got {keys}")
    out = Path(out_dir).expanduser()
    out.mkdir(parents=True, exist_ok=True)
    stage = out / ".partial-vehicles"
    if stage.exists():
        shutil.rmtree(stage)
    stage.mkdir()
    results: dict[str, ReproduceResult] = {}
    for i, (veh, key) in enumerate(zip(loaded, keys, strict=True)):
        sub = stage if i == 0 else stage / VEHICLES_DIRNAME / key
        if log is not None:
            log(f"vehicle {i + 1} of {len(loaded)}: {veh.name} ({key})")
        vkw = dict(kwargs)
        sp = vehicle_set_points(veh)
        if sp is not None and not cfg.quick and vkw.get("roads") is not None:
            # The roads given are driven at the vehicle's own set point (a truck does not cruise at 30 m/s).
            vkw["roads"] = [(road, sp.road_mps) for road, _ in vkw["roads"]]
        results[key] = reproduce(sub, config=dataclasses.replace(cfg, vehicle=veh), log=log, **vkw)
    summaries = {k: summarize_vehicle(r.config.vehicle).to_json() for k, r in results.items()}
    rows = comparison_rows(results)
    rp.write_table_csv(str(stage / COMPARISON_FILES["comparison_csv"]), rows, COMPARISON_COLUMNS)
    rp.write_vehicles_html(results, summaries, rows, str(stage / COMPARISON_FILES["comparison_html"]),
                           links={k: (OUTPUT_FILES["report_html"] if i == 0 else
                                      f"{VEHICLES_DIRNAME}/{k}/{OUTPUT_FILES['report_html']}")
                                  for i, k in enumerate(results)})
    # Move in: the first vehicle's files and the comparison by atomic renames, the other vehicles' folder whole.
    for name in (*OUTPUT_FILES.values(), *COMPARISON_FILES.values()):
        if (stage / name).exists():
            os.replace(stage / name, out / name)
    _move_traffic_files(stage, out)
    if (stage / VEHICLES_DIRNAME).exists():
        old = out / VEHICLES_DIRNAME
        if old.exists():
            trash = out / ".old-vehicles"
            shutil.rmtree(trash, ignore_errors=True)
            os.replace(old, trash)
            shutil.rmtree(trash, ignore_errors=True)
        os.replace(stage / VEHICLES_DIRNAME, old)
    shutil.rmtree(stage, ignore_errors=True)
    final = {}
    for i, (k, r) in enumerate(results.items()):
        where = out if i == 0 else out / VEHICLES_DIRNAME / k
        final[k] = dataclasses.replace(r, out_dir=str(where),
                                       files={n: str(where / Path(p).name) for n, p in r.files.items()})
    files = {n: str(out / v) for n, v in COMPARISON_FILES.items()}
    return VehicleComparison(out_dir=str(out), results=final, summaries=summaries, rows=rows, files=files)
