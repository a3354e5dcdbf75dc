"""Training set of the weight tuner: DP, inverse optimization and features per road and set point (paper sections 5-6).

A *work unit* is one (road, set point) pair: the global fuel optimum by dynamic programming
(:func:`ecocruise.optimal.solve_dp`, Lagrange method), then the MPC weight at every step by inverse optimization
of that optimum against the MPC that will use it (:func:`ecocruise.tuning.pretuned_weight`): ``gamma(k)``
of the paper's LMPC (:func:`ecocruise.tuning.inverse_gamma`) or, with ``DatasetSpec(formulation="eco")``,
the price of time ``lambda(k)`` of the eco MPC (:func:`ecocruise.tuning.inverse_lambda`). A
:class:`DatasetSpec` lists the units (by default the 270-km ``trp`` road at six set points, 20-32 m/s);
:func:`build_dataset` computes the missing ones on an executor (serial, a local process pool, or a Dask
distributed cluster), caches each under a content hash and assembles a :class:`GammaDataset` of features and
targets. :func:`train_tuner` fits a :class:`~ecocruise.tuning.GammaTuner` on it and :func:`default_tuner`
provides the user's default model, training it on first use.

Rows kept
---------
Row ``k`` of a unit (segment ``k``, position ``k*ds``) enters the dataset when

* its inverse-optimization window is full (``InverseResult.valid``: ``k <= P - N``; the last ``N`` steps
  only hold the last window's gamma),
* its window is identifiable (status not ``DEGENERATE``: there gamma is interpolated from the neighbours,
  not recovered, so it is no training target), and
* its 3-km feature preview lies on the road (``k + n_preview <= P``): past the end the preview is padded
  with the last grade, a road that does not exist. On the full ``trp`` this drops 40 of 9000 steps.

``CLIPPED_NEGATIVE`` windows stay, with their target ``gamma = 0``: that is the recovered weight (eq. 12b).

Eco targets
-----------
For the eco formulation the target is the *relative* price of time: ``lambda(k) / lambda0(Vref)`` [-]
(:func:`ecocruise.control.nominal_lambda_kg_s`: the price at which steady cruise at Vref is optimal),
divided by its geometric mean over the unit's rows and held to
:data:`ecocruise.control.TUNED_LAMBDA_RATIO_RANGE`, the band the AT-Eco-MPC applies online. The ratio
puts all set points on one scale (lambda0 grows 3x from 20 to 32 m/s) and lets the controller use the
lambda0 of its own vehicle. The unit's mean is removed because the level of the price of time is the
multiplier of the average-speed constraint, which the controller's speed feedback sets online: the DP's
prices sit 5-14 % above lambda0 on trp (the coasts of the closed loop are not the DP's), and a network that
learnt that level made AT-Eco-MPC average 0.11 m/s above Vref on rp1 at 30 m/s, the feedback spending the
road on undoing it; without it, +0.07 m/s, with the same saving. What the network learns is where along
the road time is dearer or cheaper than on average. Only windows whose lambda was recovered (status ``OK``) and fits
(not ``poor_fit``) are rows: the eco inverse fills the other windows from their neighbours, which is no
training target, and at 20 m/s a quarter of the windows fit poorly (the DP rides its speed band downhill
there and the price of time is barely identified).

Features are computed at assembly by :func:`ecocruise.tuning.road_features`, the function the controller uses
online, from the road the unit was solved on; the cache holds only what the DP and the inverse optimization
produce.

Caching
-------
The cache key of a unit is the SHA-256 of a canonical JSON of everything its result depends on: the grade
profile's bytes and step, the set point, the vehicle parameters, the MPC configuration (it fixes the KKT
system), the DP bounds, grid and method, the inverse-optimization settings, :data:`CODE_VERSION` and a
fingerprint of the source of the modules the computation runs through (so that editing the DP or the
inverse optimization invalidates old results without a manual version bump). Each result is written as an
npz without pickled objects, atomically (temporary file, then rename), as soon as it is computed, so a rerun
reuses it and an interrupted run resumes; an unreadable or mismatching cache file is recomputed.

Remote workers (Dask) only compute and return arrays: the client checks that they ran the same code
(fingerprint) and writes the cache, so workers need no shared file system.

Modules
-------
This module builds the dataset on an executor and holds the training and the default model; the work
units (specification, keys, computation, cache files) are in :mod:`ecocruise.tuning` and the
assembly of their results into a :class:`GammaDataset` in :mod:`ecocruise.tuning`. Every public
name of both is re-exported here.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .._atomic import atomic_path
from ..model import FORD_ESCAPE_2015, VehicleParams
from ._dataset_assembly import BuildStats, GammaDataset, UnitSummary, _assemble
from ._dataset_units import (
    CODE_VERSION,
    DEFAULT_SET_POINTS_MPS,
    QUICK_LENGTH_M,
    DatasetSpec,
    UnitResult,
    WorkUnit,
    _read_cached,
    _write_cached,
    code_fingerprint,
    compute_unit,
)
from ._dataset_units import DP_METHOD as DP_METHOD
from ._executors import EXECUTORS, DaskUnavailableError, Progress, resolve_executor, run_tasks
from ._tuner import GammaTuner, TrainingReport, TunerConfig, target_of_formulation

__all__ = [
    "CODE_VERSION",
    "DEFAULT_SET_POINTS_MPS",
    "QUICK_LENGTH_M",
    "QUICK_MAX_EPOCHS",
    "EXECUTORS",
    "DatasetSpec",
    "WorkUnit",
    "UnitResult",
    "UnitSummary",
    "BuildStats",
    "GammaDataset",
    "DatasetBuildError",
    "DaskUnavailableError",
    "cache_dir",
    "default_model_dir",
    "code_fingerprint",
    "compute_unit",
    "build_dataset",
    "train_tuner",
    "fit_tuner",
    "training_summary",
    "default_tuner",
]

#: Epochs of the quick mode.
QUICK_MAX_EPOCHS = 40
#: Measured costs for the first-use time estimate, on the 2-core machine shared with other jobs: DP + inverse
#: per segment and set point on one core [s] (5.7 s for the 9000 segments of trp idle, 10-20 s busy), and one
#: training epoch per sample [s] (40 epochs of 5406 samples in 5 s).
_UNIT_S_PER_SEGMENT = 1.2e-3
_EPOCH_S_PER_SAMPLE = 3e-5


class DatasetBuildError(RuntimeError):
    """Some work units failed; the others were computed and cached (a rerun resumes)."""


def _stderr_log(message: str) -> None:
    sys.stderr.write(message + "\n")


# ---------------------------------------------------------------------------------------------------
# Executors
# ---------------------------------------------------------------------------------------------------

def _user_cache_dir() -> Path:
    env = os.environ.get("ECOCRUISE_CACHE")
    d = Path(env).expanduser() if env else Path.home() / ".cache" / "ecocruise"
    created = not d.exists()
    try:
        d.mkdir(parents=True, exist_ok=True)
        # A folder that exists but cannot be written (or /proc) fails here, before any work is done.
        with tempfile.NamedTemporaryFile(dir=d, prefix=".probe-"):
            pass
    except OSError as exc:
        if created and d.is_dir():
            with contextlib.suppress(OSError):
                d.rmdir()  # leave nothing behind
        where = "ECOCRUISE_CACHE" if env else "the default cache folder"
        raise ValueError(f"the cache folder {d} ({where}) is unusable: {exc.strerror or exc}") from None
    return d


def cache_dir() -> Path:
    """The user's ecocruise cache: ``$ECOCRUISE_CACHE`` or ``~/.cache/ecocruise`` (created on demand)."""
    return _user_cache_dir()


def default_model_dir(formulation: str, vehicle: VehicleParams) -> Path:
    """Where the default AT-MPC tuner of ``formulation`` ("paper" or "eco") for ``vehicle`` lives.

    For the paper's vehicle ``cache_dir()/model`` for the paper's gamma and ``cache_dir()/model-eco``
    for the eco formulation's relative price of time; for another vehicle ``model-<key>`` and ``model-<key>-eco``
    with its :func:`~ecocruise.model.vehicle_key` (a built-in's name, or ``custom-`` and a content hash), so
    that each vehicle has its own networks.
    """
    target_of_formulation(formulation)  # refuses an unknown formulation
    return _user_cache_dir() / model_dirname(formulation, vehicle)


def model_dirname(formulation: str, vehicle: VehicleParams, base: str = "model") -> str:
    """``base``, ``-<vehicle key>`` unless the vehicle is the paper's, ``-<formulation>`` unless it is "paper"."""
    from ..model import vehicle_key

    name = base
    if vehicle != FORD_ESCAPE_2015:
        name += f"-{vehicle_key(vehicle)}"
    return name if formulation == "paper" else f"{name}-{formulation}"


def build_dataset(spec: DatasetSpec | None = None, cache_dir: str | os.PathLike | None = None,
                  executor: str = "local", scheduler: str | None = None, progress: bool = True,
                  max_workers: int | None = None, connect_timeout_s: float = 30.0,
                  log: Callable[[str], None] = _stderr_log) -> GammaDataset:
    """Compute (or read from the cache) every work unit of ``spec`` and assemble the training set.

    Parameters
    ----------
    spec : what to build (default :class:`DatasetSpec` ``()``: all of ``trp`` at the paper's six set points)
    cache_dir : cache root; unit results go to ``cache_dir/units/<key>.npz`` (default :func:`cache_dir`)
    executor : "local" (a process pool of ``max_workers``, default the CPU count), "serial" (this process) or
        "dask" (needs ``scheduler``)
    scheduler : address of a Dask distributed scheduler, e.g. ``"tcp://10.0.0.5:8786"``; implies
        ``executor="dask"``. Workers need ecocruise (the same code: checked) and return arrays; this process
        writes the cache.
    progress : tqdm progress bar over the units on stderr
    max_workers : size of the local pool
    connect_timeout_s : how long to wait for the Dask scheduler [s]
    log : where messages go (default: stderr)

    Returns
    -------
    GammaDataset

    Raises
    ------
    DatasetBuildError
        If some units failed (the others are cached, so a rerun only redoes the failed ones).
    DaskUnavailableError
        If ``scheduler`` is given and dask.distributed is not installed.
    """
    t0 = time.perf_counter()
    spec = DatasetSpec() if spec is None else spec
    executor = resolve_executor(executor, scheduler)
    if max_workers is not None and (isinstance(max_workers, bool) or not isinstance(max_workers, int)
                                    or max_workers < 1):
        raise ValueError(f"max_workers must be a positive integer or None, got {max_workers!r}")
    road = spec.load_road()
    units = spec.units(road)
    root = Path(cache_dir).expanduser() if cache_dir is not None else _user_cache_dir()
    units_dir = root / "units"
    units_dir.mkdir(parents=True, exist_ok=True)

    results: dict[str, UnitResult] = {}
    for u in units:
        res = _read_cached(units_dir, u, log)
        if res is not None:
            results[u.key] = res
    n_cached = len(results)
    todo = [u for u in units if u.key not in results]
    failures: list[str] = []
    expected_code = code_fingerprint()

    bar = Progress(len(units), n_cached, f"{spec.formulation.name} dataset {road.name}", progress)

    def on_done(i: int, outcome: UnitResult | BaseException) -> None:
        unit = todo[i]
        if isinstance(outcome, BaseException):
            failures.append(f"{unit.v_ref_mps:g} m/s: {type(outcome).__name__}: {outcome}")
        elif outcome.code != expected_code or outcome.key != unit.key:
            failures.append(f"{unit.v_ref_mps:g} m/s: the worker runs other ecocruise code (fingerprint "
                            f"{outcome.code}, version {outcome.package_version}; here {expected_code})")
        else:
            _write_cached(units_dir, unit, outcome)
            results[unit.key] = outcome
        bar.update()

    try:
        run_tasks(compute_unit, todo, executor=executor, scheduler=scheduler, on_done=on_done, started=bar.start,
                  max_workers=max_workers, connect_timeout_s=connect_timeout_s, key_prefix="ecocruise-unit")
    finally:
        bar.close()
    if failures:
        raise DatasetBuildError(f"{len(failures)} of {len(units)} dataset units failed (the other "
                                f"{len(units) - len(failures)} are cached in {units_dir}): " + "; ".join(failures))
    build = BuildStats(executor=executor, n_units=len(units), n_cached=n_cached, n_computed=len(todo),
                       runtime_s=time.perf_counter() - t0)
    return _assemble(spec, road, [results[u.key] for u in units], spec.spec_hash(road), build)


# ---------------------------------------------------------------------------------------------------
# Training and the default model
# ---------------------------------------------------------------------------------------------------

def training_summary(tuner: GammaTuner, report: TrainingReport, dataset: GammaDataset,
                     model_dir: str | os.PathLike | None, runtime_s: float) -> dict[str, object]:
    """The figures of a training run, as written to ``metrics.json`` and printed by ``ecocruise train --json``."""
    m = report.metrics
    b = dataset.build
    return {
        "formulation": tuner.formulation, "target": tuner.target,
        "n_samples": dataset.n_samples, "test_mse_scaled": m.mse_scaled, "test_mae_scaled": m.mae_scaled,
        "test_mse": m.mse, "test_mae": m.mae, "n_test": m.n_samples, "runtime_s": runtime_s,
        "model_dir": None if model_dir is None else str(model_dir), "road": dataset.road_name,
        "set_points_mps": [v for v, _ in dataset.n_per_set_point],
        "n_per_set_point": [[v, c] for v, c in dataset.n_per_set_point],
        "gamma_zero_fraction": float(np.mean(dataset.y <= 0.0)), "gamma_max": float(dataset.y.max()),
        "epochs_run": report.epochs_run, "best_epoch": report.best_epoch, "stopped_early": report.stopped_early,
        "final_train_loss": float(report.train_loss[-1]), "best_val_loss": float(report.val_loss.min()),
        "training_runtime_s": report.runtime_s, "dataset_runtime_s": None if b is None else b.runtime_s,
        "units_cached": None if b is None else b.n_cached, "units_computed": None if b is None else b.n_computed,
        "executor": None if b is None else b.executor, "spec_hash": dataset.spec_hash,
        "hidden_layers": list(tuner.config.hidden_layers) if tuner.config is not None else None,
    }


def train_tuner(spec: DatasetSpec | None = None, tuner_config: TunerConfig | None = None,
                out_dir: str | os.PathLike | None = None, executor: str = "local", scheduler: str | None = None,
                progress: bool = True, cache_dir: str | os.PathLike | None = None, max_workers: int | None = None,
                log: Callable[[str], None] = _stderr_log) -> tuple[GammaTuner, TrainingReport, GammaDataset]:
    """Build the dataset of ``spec``, fit a tuner on it and (with ``out_dir``) save everything.

    Parameters
    ----------
    spec : the training set (default :class:`DatasetSpec` ``()``)
    tuner_config : training settings (default :class:`~ecocruise.tuning.TunerConfig` ``()``, paper Table 2)
    out_dir : if given, receives ``model.npz`` + ``manifest.json`` (:meth:`GammaTuner.save`), the dataset
        (``dataset.npz`` + ``dataset.json``, whose rows the report's test indices refer to) and
        ``metrics.json`` (:func:`training_summary`)
    executor, scheduler, progress, cache_dir, max_workers, log : as :func:`build_dataset`

    Returns
    -------
    (GammaTuner, TrainingReport, GammaDataset)
    """
    t0 = time.perf_counter()
    spec = DatasetSpec() if spec is None else spec
    ds = build_dataset(spec, cache_dir=cache_dir, executor=executor, scheduler=scheduler, progress=progress,
                       max_workers=max_workers, log=log)
    tuner, report = fit_tuner(ds, spec, tuner_config, out_dir=out_dir, log=log, started_s=t0)
    return tuner, report, ds


def fit_tuner(ds: GammaDataset, spec: DatasetSpec, tuner_config: TunerConfig | None = None,
              out_dir: str | os.PathLike | None = None, log: Callable[[str], None] = _stderr_log,
              started_s: float | None = None) -> tuple[GammaTuner, TrainingReport]:
    """Fit a tuner on a built training set and (with ``out_dir``) save it: the second half of :func:`train_tuner`.

    It runs in this process on one core, so a caller may run it beside other work (``reproduce`` fits the
    network while the first wave of its evaluation grid runs on the process pool). ``started_s`` is the
    ``time.perf_counter()`` at which the whole training began (for the runtime in ``metrics.json``).
    """
    t0 = time.perf_counter() if started_s is None else started_s
    cfg = TunerConfig() if tuner_config is None else tuner_config
    log(f"ecocruise: fitting the {ds.target} tuner on {ds.n_samples} samples ({ds.road_name}, "
        f"{len(spec.set_points_mps)} set points), at most {cfg.max_epochs} epochs")
    tuner = GammaTuner(spec=spec.feature_spec, target=ds.target)
    report = tuner.fit(ds.X, ds.y, cfg)
    if out_dir is not None:
        out = Path(out_dir).expanduser()
        # The dataset goes first and the model's manifest last: a model directory whose manifest loads is whole.
        ds.save(out / "dataset.npz")
        tuner.save(out)
        summary = training_summary(tuner, report, ds, out, time.perf_counter() - t0)
        with atomic_path(out / "metrics.json") as tmp:
            tmp.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return tuner, report


def _estimate_minutes(spec: DatasetSpec, cfg: TunerConfig) -> float:
    """Rough wall time of a first training run [min], from measured per-segment and per-sample costs."""
    n_seg = (spec.length_m if spec.length_m is not None else 270_000.0) / spec.ds_m
    n_sp = len(spec.set_points_mps)
    dp_s = n_seg * n_sp * _UNIT_S_PER_SEGMENT / max(1, min(os.cpu_count() or 1, n_sp))
    fit_s = cfg.max_epochs * n_seg * n_sp * _EPOCH_S_PER_SAMPLE
    return (dp_s + fit_s) / 60.0


def default_tuner(model_dir: str | os.PathLike | None = None, log: Callable[[str], None] = _stderr_log, *,
                  spec: DatasetSpec | None = None, tuner_config: TunerConfig | None = None,
                  executor: str = "local", progress: bool = True, formulation: str = "paper",
                  vehicle: VehicleParams | None = None) -> GammaTuner:
    """The AT-MPC tuner of ``formulation``: ``model_dir`` if given, else the user's default model, trained on
    first use.

    Parameters
    ----------
    model_dir : a model directory (:meth:`GammaTuner.save`); it must load and predict ``formulation``'s
        weight, else ``ValueError``
    log : where messages go (default: stderr)
    spec, tuner_config : what the default model is trained on and how (default: all of ``trp`` at the six
        set points in ``formulation``, :class:`~ecocruise.tuning.TunerConfig` ``()``); only used when it has
        to be trained
    formulation : "paper" (gamma) or "eco" (lambda / lambda0); the default models are kept apart
        (:func:`default_model_dir`)
    vehicle : whose default model; its training set is that vehicle's. None: the vehicle of ``spec``; one of the
        two is needed unless ``model_dir`` is given (no vehicle is assumed)
    executor, progress : as :func:`build_dataset`, for that training

    Returns
    -------
    GammaTuner

    Notes
    -----
    The default model lives in :func:`default_model_dir` (``$ECOCRUISE_CACHE/model`` or
    ``~/.cache/ecocruise/model``). It is loaded when present; one that does not load (another format or
    feature definition, an altered or truncated file) is retrained, with a message. ``ecocruise train``
    writes the same directory, so it also reproduces or refreshes the default model.
    """
    wanted = target_of_formulation(formulation)
    if model_dir is not None:
        return GammaTuner.load(model_dir, expected_target=wanted)
    if vehicle is None and spec is None:
        raise ValueError("default_tuner needs the vehicle whose default model it is (vehicle=, or a spec)")
    veh = spec.params if vehicle is None else vehicle
    target = default_model_dir(formulation, veh)
    if (target / "manifest.json").exists() or (target / "model.npz").exists():
        try:
            return GammaTuner.load(target, expected_target=wanted)
        except ValueError as exc:
            log(f"ecocruise: the default AT-MPC tuner in {target} is unusable ({exc}); retraining it")
    s = DatasetSpec(formulation=formulation, params=veh) if spec is None else spec
    if s.params != veh:
        raise ValueError(f"the training set is for the vehicle {s.params.name!r}, not {veh.name!r}")
    if s.formulation.name != formulation:
        raise ValueError(f"the training set is in the {s.formulation.name} formulation, not {formulation!r}")
    cfg = TunerConfig() if tuner_config is None else tuner_config
    km = (s.length_m / 1000.0) if s.length_m is not None else None
    where = f"the first {km:g} km of {s.road}" if km is not None else s.road
    log(f"ecocruise: training the default AT-MPC tuner ({formulation} formulation) on {where} at "
        f"{len(s.set_points_mps)} set points "
        f"into {target} (one-off, ~{max(1, math.ceil(_estimate_minutes(s, cfg)))} min; "
        f"'ecocruise train' does the same explicitly)")
    tuner, _, _ = train_tuner(s, cfg, out_dir=target, executor=executor, progress=progress, log=log)
    return tuner
