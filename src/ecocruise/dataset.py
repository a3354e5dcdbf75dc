"""Training set of the weight tuner: DP, inverse optimization and features per road and set point (paper sections 5-6).

A *work unit* is one (road, set point) pair: the global fuel optimum by dynamic programming
(:func:`ecocruise.dp.solve_dp`, Lagrange method), then the MPC weight at every step by inverse optimization
of that optimum against the MPC that will use it (:func:`ecocruise.inverse.pretuned_weight`): ``gamma(k)``
of the paper's LMPC (:func:`ecocruise.inverse.inverse_gamma`) or, with ``DatasetSpec(formulation="eco")``,
the price of time ``lambda(k)`` of the eco MPC (:func:`ecocruise.inverse_eco.inverse_lambda`). A
:class:`DatasetSpec` lists the units (by default the 270-km ``trp`` road at six set points, 20-32 m/s);
:func:`build_dataset` computes the missing ones on an executor (serial, a local process pool, or a Dask
distributed cluster), caches each under a content hash and assembles a :class:`GammaDataset` of features and
targets. :func:`train_tuner` fits a :class:`~ecocruise.tuner.GammaTuner` on it and :func:`default_tuner`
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
(:func:`ecocruise.fuel_hull.nominal_lambda_kg_s`: the price at which steady cruise at Vref is optimal),
divided by its geometric mean over the unit's rows and held to
:data:`ecocruise.controllers.TUNED_LAMBDA_RATIO_RANGE`, the band the AT-Eco-MPC applies online. The ratio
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

Features are computed at assembly by :func:`ecocruise.tuner.road_features`, the function the controller uses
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
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import functools
import hashlib
import io
import json
import math
import os
import sys
import tempfile
import time
import warnings
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from ._atomic import atomic_path
from .dp import DPBounds, DPBoundsViolationWarning, DPGrid
from .executors import EXECUTORS, DaskUnavailableError, Progress, resolve_executor, run_tasks
from .inverse import InverseConfig, InverseStatus, pretuned_weight
from .mpc import MPCConfig, MPCFormulation, make_formulation
from .road import Road
from .tuner import (
    DEFAULT_FEATURE_SPEC,
    TARGETS,
    FeatureSpec,
    GammaTuner,
    TrainingReport,
    TunerConfig,
    road_features,
    target_of_formulation,
)
from .vehicle import FORD_ESCAPE_2015, VehicleParams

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

#: Version of the unit computation (:func:`compute_unit`, the row selection) and of the cache layout; bump it
#: when their meaning changes. Changes of the DP, inverse-optimization, MPC, vehicle and road code are caught
#: by :func:`code_fingerprint` without it.
CODE_VERSION = 2
#: The paper's set points (section 6): six, spanning 20-32 m/s, including 25 and 30 [m/s].
DEFAULT_SET_POINTS_MPS = (20.0, 22.0, 25.0, 28.0, 30.0, 32.0)
#: Road length of the quick mode (``ecocruise train --quick``): the first 30 km of ``trp`` [m].
QUICK_LENGTH_M = 30_000.0
#: Epochs of the quick mode.
QUICK_MAX_EPOCHS = 40
#: DP method of every unit.
DP_METHOD = "lagrange"
#: Source modules whose text enters :func:`code_fingerprint`: those a unit's result is computed by. The road
#: profile itself is hashed, and features are computed at assembly, so roads_io and tuner are not among them.
_SOURCE_MODULES = ("dp", "inverse", "inverse_eco", "eco", "fuel_hull", "fuel_map", "driveline", "mpc", "qp", "road",
                   "vehicle")
_UNIT_FORMAT = "ecocruise-gamma-unit"
_DATASET_FORMAT = "ecocruise-gamma-dataset"
_DATASET_FORMAT_VERSION = 1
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
# Hashing
# ---------------------------------------------------------------------------------------------------

@functools.cache
def code_fingerprint() -> str:
    """Digest of :data:`CODE_VERSION` and the source of the modules a unit's result depends on.

    Computed once per process from the files on disk; a Dask worker returns its own, and the client refuses
    results from code that differs from its own.
    """
    from . import __version__

    h = hashlib.sha256(f"{_UNIT_FORMAT}:{CODE_VERSION}".encode())
    pkg = Path(__file__).resolve().parent
    for name in _SOURCE_MODULES:
        h.update(name.encode())
        try:
            h.update((pkg / f"{name}.py").read_bytes())
        except OSError:  # no sources (e.g. a bytecode-only install): the package version stands in
            h.update(__version__.encode())
    return h.hexdigest()[:16]


def _canonical(obj: object) -> object:
    """JSON-ready, order-stable form of parameters: dataclasses by field, arrays by digest."""
    if isinstance(obj, Road):
        return _road_fingerprint(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out: dict[str, object] = {"__class__": type(obj).__qualname__}
        for f in dataclasses.fields(obj):
            if f.init:
                out[f.name] = _canonical(getattr(obj, f.name))
        return out
    if isinstance(obj, enum.Enum):
        return _canonical(obj.value)
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return repr(float(obj))  # exact round trip; also keeps nan/inf JSON-safe
    if isinstance(obj, tuple | list):
        return [_canonical(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): _canonical(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        return {"dtype": a.dtype.str, "shape": list(a.shape), "sha256": hashlib.sha256(a.tobytes()).hexdigest()}
    raise TypeError(f"cannot hash a {type(obj).__name__} into a cache key")


def _road_fingerprint(road: Road) -> dict[str, object]:
    """What the DP sees of a road: its grade profile (bytes, little-endian float64) and step; not its name."""
    g = np.ascontiguousarray(road.grade, dtype="<f8")
    return {"ds_m": repr(float(road.ds_m)), "n_segments": int(g.size),
            "grade_sha256": hashlib.sha256(g.tobytes()).hexdigest()}


def _digest(payload: object) -> str:
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


# ---------------------------------------------------------------------------------------------------
# Specification and work units
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class WorkUnit:
    """One (road, set point) computation: DP, then inverse optimization.

    Parameters
    ----------
    road : the road the DP is solved on (the whole profile travels with the unit, so remote workers need no files)
    v_ref_mps : set point [m/s]
    params : vehicle model
    mpc_config : the MPC settings whose KKT system the inverse optimization uses
    dp_bounds : DP bounds
    dp_grid : DP discretization
    inverse_config : inverse-optimization settings (:class:`~ecocruise.inverse.InverseConfig` for the paper
        formulation, :class:`~ecocruise.inverse_eco.EcoInverseConfig` for eco)
    formulation : the MPC formulation whose weight is recovered
    """

    road: Road
    v_ref_mps: float
    params: VehicleParams
    mpc_config: MPCConfig
    dp_bounds: DPBounds
    dp_grid: DPGrid
    inverse_config: object
    formulation: MPCFormulation = field(default_factory=lambda: make_formulation("paper"))

    @functools.cached_property
    def key(self) -> str:
        """Content hash naming the unit's cache file (see the module notes)."""
        return _digest({"format": _UNIT_FORMAT, "code_version": CODE_VERSION, "code": code_fingerprint(),
                        "road": _road_fingerprint(self.road), "v_ref_mps": repr(float(self.v_ref_mps)),
                        "params": _canonical(self.params), "mpc_config": _canonical(self.mpc_config),
                        "dp_method": DP_METHOD, "dp_bounds": _canonical(self.dp_bounds),
                        "dp_grid": _canonical(self.dp_grid), "inverse_config": _canonical(self.inverse_config),
                        "formulation": _canonical(self.formulation)})


@dataclass(frozen=True)
class DatasetSpec:
    """What the training set is made of.

    Parameters
    ----------
    road : built-in road name or road file (:func:`ecocruise.roads_io.load_road`); the paper trains on ``trp``
    set_points_mps : speed set points [m/s] (the paper's six, 20-32 m/s with 25 and 30, by default)
    length_m : use only the first ``length_m`` metres of the road [m]; None: the whole road
    params : vehicle model
    mpc_config : the MPC that will use the weights (its KKT system and speed band)
    dp_grid : DP discretization
    inverse_config : inverse-optimization settings (None: the defaults of the formulation,
        :class:`~ecocruise.inverse.InverseConfig` or :class:`~ecocruise.inverse_eco.EcoInverseConfig`)
    ds_m : position step of road, DP, MPC and features [m] (the tuner's features are defined at 30 m)
    feature_spec : tuner input definition
    dp_speed_halfwidth_mps : DP speed bounds ``Vref +- this`` [m/s] (:meth:`DPBounds.around`)
    dp_avg_speed_halfwidth_mps : DP average-speed bounds ``Vref +- this`` [m/s]
    formulation : "paper" (the LMPC's gamma, default), "eco" (the eco MPC's relative price of time, see the
        module notes) or an :class:`~ecocruise.mpc.MPCFormulation`; stored as the strategy object
    """

    road: str = "trp"
    set_points_mps: tuple[float, ...] = DEFAULT_SET_POINTS_MPS
    length_m: float | None = None
    params: VehicleParams = FORD_ESCAPE_2015
    mpc_config: MPCConfig = field(default_factory=MPCConfig)
    dp_grid: DPGrid = field(default_factory=DPGrid)
    inverse_config: object = None
    ds_m: float = DEFAULT_FEATURE_SPEC.ds_m
    feature_spec: FeatureSpec = DEFAULT_FEATURE_SPEC
    dp_speed_halfwidth_mps: float = 3.0
    dp_avg_speed_halfwidth_mps: float = 1.5
    formulation: str | MPCFormulation = "paper"

    def __post_init__(self) -> None:
        form = make_formulation(self.formulation)
        object.__setattr__(self, "formulation", form)
        if form.name == "eco":
            from .inverse_eco import EcoInverseConfig

            config_type: type = EcoInverseConfig
        else:
            config_type = InverseConfig
        if self.inverse_config is None:
            object.__setattr__(self, "inverse_config", config_type())
        elif not isinstance(self.inverse_config, config_type):
            raise ValueError(f"the {form.name} formulation needs inverse_config to be a {config_type.__name__}, "
                             f"got {type(self.inverse_config).__name__}")
        if not isinstance(self.road, str) or not self.road:
            raise ValueError(f"road must be a built-in road name or a file path, got {self.road!r}")
        try:
            sp = tuple(float(v) for v in self.set_points_mps)
        except (TypeError, ValueError):
            raise ValueError(f"set_points_mps must be a sequence of speeds [m/s], got {self.set_points_mps!r}") \
                from None
        if not sp:
            raise ValueError("set_points_mps is empty")
        if any(not math.isfinite(v) or v <= 0 for v in sp):
            raise ValueError(f"set points must be finite positive speeds [m/s], got {sp}")
        if len(set(sp)) != len(sp):
            raise ValueError(f"set points must be distinct, got {sp}")
        object.__setattr__(self, "set_points_mps", sp)
        if self.length_m is not None:
            if not math.isfinite(self.length_m) or self.length_m <= 0:
                raise ValueError(f"length_m must be a positive length [m] or None, got {self.length_m!r}")
            object.__setattr__(self, "length_m", float(self.length_m))
        if not math.isfinite(self.ds_m) or self.ds_m <= 0:
            raise ValueError(f"ds_m must be a positive step [m], got {self.ds_m!r}")
        if abs(self.ds_m - self.feature_spec.ds_m) > 1e-9 * self.ds_m:
            raise ValueError(f"ds_m = {self.ds_m:g} m differs from the feature step {self.feature_spec.ds_m:g} m")
        if abs(self.ds_m - self.mpc_config.ds_m) > 1e-9 * self.ds_m:
            raise ValueError(f"ds_m = {self.ds_m:g} m differs from the MPC step {self.mpc_config.ds_m:g} m")
        for name in ("dp_speed_halfwidth_mps", "dp_avg_speed_halfwidth_mps"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive speed [m/s], got {value!r}")

    @classmethod
    def quick(cls, **changes: object) -> DatasetSpec:
        """The quick mode: the first :data:`QUICK_LENGTH_M` of ``trp`` at the six set points."""
        changes.setdefault("length_m", QUICK_LENGTH_M)
        return cls(**changes)  # type: ignore[arg-type]

    def load_road(self) -> Road:
        """The road of the spec (shortened to ``length_m``), checked long enough for at least one row."""
        from .roads_io import load_road

        road = load_road(self.road, ds_m=self.ds_m)
        if self.length_m is not None:
            if self.length_m > road.length_m + 1e-9 * road.length_m:
                raise ValueError(f"length_m = {self.length_m:.0f} m exceeds the {road.length_m:.0f} m of road "
                                 f"{road.name!r}")
            road = road.segment(0.0, self.length_m, name=f"{road.name}[0:{self.length_m / 1000:g}km]")
        need = max(self.feature_spec.n_preview, self.mpc_config.horizon) + 1
        if road.n_segments < need:
            raise ValueError(f"road {road.name!r} has {road.n_segments} segments of {self.ds_m:g} m; the dataset "
                             f"needs at least {need} ({need * self.ds_m:.0f} m: a full preview and MPC window)")
        return road

    def dp_bounds(self, v_ref_mps: float) -> DPBounds:
        """The DP bounds of the unit at ``v_ref_mps`` [m/s]: the MPC's torque bounds (for the eco formulation its
        climbing bound, :func:`ecocruise.inverse_eco.eco_dp_bounds`) and the spec's speed widths."""
        if self.formulation.name == "eco":
            from .inverse_eco import eco_dp_bounds

            return eco_dp_bounds(v_ref_mps, self.params, self.mpc_config, self.formulation,  # type: ignore[arg-type]
                                 speed_halfwidth_mps=self.dp_speed_halfwidth_mps,
                                 avg_speed_halfwidth_mps=self.dp_avg_speed_halfwidth_mps)
        return DPBounds.around(v_ref_mps, speed_halfwidth_mps=self.dp_speed_halfwidth_mps,
                               avg_speed_halfwidth_mps=self.dp_avg_speed_halfwidth_mps,
                               torque_min_nm=self.mpc_config.torque_min_nm,
                               torque_max_nm=self.mpc_config.torque_max_nm)

    def units(self, road: Road | None = None) -> list[WorkUnit]:
        """The work units, one per set point (``road`` defaults to :meth:`load_road`)."""
        r = self.load_road() if road is None else road
        return [WorkUnit(road=r, v_ref_mps=v, params=self.params, mpc_config=self.mpc_config,
                         dp_bounds=self.dp_bounds(v), dp_grid=self.dp_grid, inverse_config=self.inverse_config,
                         formulation=self.formulation)
                for v in self.set_points_mps]

    def spec_hash(self, road: Road | None = None) -> str:
        """Content hash of the whole dataset: its units' keys, the feature definition and the row selection."""
        units = self.units(road)
        return _digest({"format": _DATASET_FORMAT, "version": _DATASET_FORMAT_VERSION, "code_version": CODE_VERSION,
                        "units": [u.key for u in units], "feature_spec": _canonical(self.feature_spec),
                        "rows": _ROWS[self.formulation.name]})


# ---------------------------------------------------------------------------------------------------
# Unit computation and cache
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class UnitResult:
    """What one work unit produces (and its cache file holds), over all ``P`` steps of the road.

    Attributes
    ----------
    key : the unit's content hash
    v_ref_mps : set point [m/s]
    formulation : name of the MPC formulation whose weight was recovered ("paper" or "eco")
    weight : recovered weight per step, shape (P,): gamma [-] (paper) or lambda [kg/s] (eco)
    status : :class:`~ecocruise.inverse.InverseStatus` per step, shape (P,)
    relative_residual : inverse-optimization residual per step [-], shape (P,)
    poor_fit : the window's relative residual exceeds the inverse's ``poor_fit_threshold``, shape (P,)
    nominal_weight : the formulation's nominal weight at the set point, the eco lambda0(Vref) [kg/s] of the
        very MPC the inverse used (nan for the paper's LMPC, which has none)
    dp_v_mps : DP speed at the P+1 grid points [m/s]
    dp_torque_nm : DP torque per step [Nm], shape (P,)
    dp_fuel_kg : DP fuel over the road [kg]
    dp_avg_speed_mps : DP average speed [m/s]
    n_v_avg_violations : points where the Lagrange DP breaks the per-step average-speed bounds
    dp_runtime_s, inverse_runtime_s : computation times [s]
    code : :func:`code_fingerprint` of the process that computed it
    package_version : ecocruise version of that process
    """

    key: str
    v_ref_mps: float
    formulation: str
    weight: np.ndarray
    status: np.ndarray
    relative_residual: np.ndarray
    poor_fit: np.ndarray
    nominal_weight: float
    dp_v_mps: np.ndarray
    dp_torque_nm: np.ndarray
    dp_fuel_kg: float
    dp_avg_speed_mps: float
    n_v_avg_violations: int
    dp_runtime_s: float
    inverse_runtime_s: float
    code: str
    package_version: str

    _ARRAYS = ("weight", "status", "relative_residual", "poor_fit", "dp_v_mps", "dp_torque_nm")
    _FLOATS = ("v_ref_mps", "nominal_weight", "dp_fuel_kg", "dp_avg_speed_mps", "dp_runtime_s", "inverse_runtime_s")
    _STRINGS = ("key", "formulation", "code", "package_version")

    @property
    def n_steps(self) -> int:
        """P, the number of road segments."""
        return int(self.weight.size)

    def to_npz_bytes(self) -> bytes:
        """The result as npz bytes (plain arrays and 0-d strings; loadable with ``allow_pickle=False``)."""
        arrays: dict[str, np.ndarray] = {"format": np.array(_UNIT_FORMAT)}
        arrays.update({k: np.asarray(getattr(self, k)) for k in self._ARRAYS})
        arrays.update({k: np.array(float(getattr(self, k))) for k in self._FLOATS})
        arrays.update({k: np.array(str(getattr(self, k))) for k in self._STRINGS})
        arrays["n_v_avg_violations"] = np.array(int(self.n_v_avg_violations))
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        return buf.getvalue()

    @classmethod
    def from_npz(cls, path: str | os.PathLike) -> UnitResult:
        """Read a cache file; raises ``ValueError`` if it is not a well-formed unit result."""
        try:
            with np.load(path, allow_pickle=False) as z:
                if str(z["format"]) != _UNIT_FORMAT:
                    raise ValueError(f"{path}: not an ecocruise unit file")
                kw: dict[str, object] = {k: np.array(z[k]) for k in cls._ARRAYS}
                kw.update({k: float(z[k]) for k in cls._FLOATS})
                kw.update({k: str(z[k]) for k in cls._STRINGS})
                kw["n_v_avg_violations"] = int(z["n_v_avg_violations"])
        except (OSError, KeyError, EOFError, zipfile.BadZipFile, TypeError) as exc:
            raise ValueError(f"{path}: unreadable unit file ({exc!r})") from exc
        res = cls(**kw)  # type: ignore[arg-type]
        p = res.n_steps
        if (res.weight.ndim != 1 or res.status.shape != (p,) or res.relative_residual.shape != (p,)
                or res.poor_fit.shape != (p,)
                or res.dp_v_mps.shape != (p + 1,) or res.dp_torque_nm.shape != (p,)):
            raise ValueError(f"{path}: inconsistent array shapes")
        return res


def compute_unit(unit: WorkUnit) -> UnitResult:
    """DP (Lagrange) on the unit's road and set point, then the weight by inverse optimization of its formulation.

    This is the function executors run (in a worker process or on a Dask worker); it returns arrays and
    writes nothing. The Lagrange DP's per-step average-speed violations are counted in the result instead of
    being warned about from a worker.
    """
    from . import __version__

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DPBoundsViolationWarning)
        pre = pretuned_weight(unit.road, unit.v_ref_mps, unit.params, unit.mpc_config, unit.formulation,
                              dp_bounds=unit.dp_bounds, dp_grid=unit.dp_grid, inverse_config=unit.inverse_config,
                              dp_method=DP_METHOD)
    dp, inv = pre.dp, pre.inverse
    return UnitResult(
        key=unit.key, v_ref_mps=float(unit.v_ref_mps), formulation=unit.formulation.name,
        weight=np.asarray(inv.weight, dtype=float), status=np.asarray(inv.status, dtype=np.int8),
        relative_residual=np.asarray(inv.relative_residual, dtype=float),
        poor_fit=np.asarray(inv.poor_fit, dtype=bool),
        nominal_weight=unit.formulation.make_law(unit.params, unit.v_ref_mps, unit.mpc_config).nominal_weight(),
        dp_v_mps=np.asarray(dp.v_mps, dtype=float), dp_torque_nm=np.asarray(dp.torque_nm, dtype=float),
        dp_fuel_kg=float(dp.fuel_kg), dp_avg_speed_mps=float(dp.avg_speed_mps),
        n_v_avg_violations=int(dp.n_v_avg_violations), dp_runtime_s=float(dp.runtime_s),
        inverse_runtime_s=float(inv.runtime_s), code=code_fingerprint(), package_version=__version__)


def _unit_path(units_dir: Path, unit: WorkUnit) -> Path:
    return units_dir / f"{unit.key}.npz"


def _read_cached(units_dir: Path, unit: WorkUnit, log: Callable[[str], None]) -> UnitResult | None:
    path = _unit_path(units_dir, unit)
    if not path.is_file():
        return None
    try:
        res = UnitResult.from_npz(path)
    except ValueError as exc:
        log(f"ecocruise: cached unit {path.name} is unreadable ({exc}); recomputing it")
        return None
    if res.key != unit.key or res.n_steps != unit.road.n_segments:
        log(f"ecocruise: cached unit {path.name} does not match its key; recomputing it")
        return None
    return res


def _write_cached(units_dir: Path, unit: WorkUnit, res: UnitResult) -> Path:
    payload = res.to_npz_bytes()
    path = _unit_path(units_dir, unit)
    with atomic_path(path) as tmp:
        tmp.write_bytes(payload)
    return path


# ---------------------------------------------------------------------------------------------------
# Dataset
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class UnitSummary:
    """Headline figures of one unit in a dataset.

    Attributes
    ----------
    v_ref_mps : set point [m/s]
    key : the unit's content hash
    n_rows : rows it contributes to the dataset
    n_steps : road segments P
    n_degenerate : full windows dropped as unidentifiable
    n_padded_preview : full, identifiable windows dropped because their preview runs past the road end
    n_poor_fit : eco: recovered windows dropped because they fit poorly (always 0 for the paper's gamma)
    gamma_zero_fraction : share of its rows with target 0 [-]
    dp_fuel_kg, dp_avg_speed_mps : DP optimum [kg], [m/s]
    n_v_avg_violations : DP points outside the per-step average-speed bounds
    dp_runtime_s, inverse_runtime_s : computation times when it was computed [s]
    """

    v_ref_mps: float
    key: str
    n_rows: int
    n_steps: int
    n_degenerate: int
    n_padded_preview: int
    n_poor_fit: int
    gamma_zero_fraction: float
    dp_fuel_kg: float
    dp_avg_speed_mps: float
    n_v_avg_violations: int
    dp_runtime_s: float
    inverse_runtime_s: float


@dataclass(frozen=True)
class BuildStats:
    """How a dataset was built.

    Attributes
    ----------
    executor : "serial", "local" or "dask"
    n_units : work units
    n_cached : units read from the cache
    n_computed : units computed in this build
    runtime_s : wall time of the build [s]
    """

    executor: str
    n_units: int
    n_cached: int
    n_computed: int
    runtime_s: float


@dataclass(frozen=True, eq=False)
class GammaDataset:
    """Features and weight targets of the tuner, with their provenance.

    Attributes
    ----------
    X : features, shape (n, feature_spec.n_features): 100 grades [rise/run] then the set point [m/s]
    y : targets [-], shape (n,): gamma (``target == "gamma"``) or lambda / lambda0(Vref) ("lambda_ratio")
    set_point_mps : set point of each row [m/s]
    position_m : road position of each row, ``segment_index * ds`` [m]
    segment_index : road segment ``k`` of each row (``X[i]`` is the preview starting at segment ``k``)
    road_name : the road (with the part used)
    ds_m : position step [m]
    feature_spec : the feature definition of ``X``
    spec_hash : :meth:`DatasetSpec.spec_hash`
    unit_hashes : the keys of the units, in set-point order
    n_per_set_point : ``(set point [m/s], rows)`` pairs
    units : per-unit figures
    package_version : ecocruise version that built it
    created_utc : ISO 8601 time of the build
    build : how it was built (None when loaded from a file written without it)
    target : what ``y`` holds (:data:`ecocruise.tuner.TARGETS`)
    """

    X: np.ndarray
    y: np.ndarray
    set_point_mps: np.ndarray
    position_m: np.ndarray
    segment_index: np.ndarray
    road_name: str
    ds_m: float
    feature_spec: FeatureSpec
    spec_hash: str
    unit_hashes: tuple[str, ...]
    n_per_set_point: tuple[tuple[float, int], ...]
    units: tuple[UnitSummary, ...] = ()
    package_version: str = ""
    created_utc: str = ""
    build: BuildStats | None = None
    target: str = "gamma"

    def __post_init__(self) -> None:
        if self.target not in TARGETS:
            raise ValueError(f"target must be one of {sorted(TARGETS)}, got {self.target!r}")
        n = self.y.shape[0] if np.ndim(self.y) == 1 else -1
        if n < 0:
            raise ValueError(f"y must be 1-D, got shape {np.shape(self.y)}")
        if np.shape(self.X) != (n, self.feature_spec.n_features):
            raise ValueError(f"X must have shape ({n}, {self.feature_spec.n_features}), got {np.shape(self.X)}")
        for name in ("set_point_mps", "position_m", "segment_index"):
            if np.shape(getattr(self, name)) != (n,):
                raise ValueError(f"{name} must have shape ({n},), got {np.shape(getattr(self, name))}")
        if sum(c for _, c in self.n_per_set_point) != n:
            raise ValueError("n_per_set_point does not add up to the number of rows")

    @property
    def n_samples(self) -> int:
        """Number of rows."""
        return int(self.y.size)

    # -- persistence ----------------------------------------------------------------------------
    def _metadata(self) -> dict[str, object]:
        return {"road_name": self.road_name, "ds_m": self.ds_m, "feature_spec": self.feature_spec.to_json(),
                "spec_hash": self.spec_hash, "unit_hashes": list(self.unit_hashes),
                "n_per_set_point": [[v, c] for v, c in self.n_per_set_point],
                "units": [dataclasses.asdict(u) for u in self.units], "package_version": self.package_version,
                "created_utc": self.created_utc, "target": self.target,
                "build": None if self.build is None else dataclasses.asdict(self.build)}

    def save(self, path: str | os.PathLike) -> Path:
        """Write the arrays to ``path`` (compressed npz, no pickle) and the metadata beside it (suffix ``.json``).

        Both files are written atomically, the npz first; the sidecar holds the npz's SHA-256, so a pair from
        two different saves is refused by :meth:`load`. Returns the npz path.
        """
        p = Path(path)
        if p.suffix != ".npz":
            raise ValueError(f"dataset path must end in .npz, got {p}")
        buf = io.BytesIO()
        # Compressed: consecutive rows are shifted copies of one grade profile (44 MB -> 0.8 MB for trp).
        np.savez_compressed(buf, X=self.X, y=self.y, set_point_mps=self.set_point_mps, position_m=self.position_m,
                            segment_index=self.segment_index)
        payload = buf.getvalue()
        meta = {"format": _DATASET_FORMAT, "format_version": _DATASET_FORMAT_VERSION,
                "npz_sha256": hashlib.sha256(payload).hexdigest(), "n_samples": self.n_samples, **self._metadata()}
        with atomic_path(p) as tmp:
            tmp.write_bytes(payload)
        with atomic_path(p.with_suffix(".json")) as tmp:
            tmp.write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
        return p

    @classmethod
    def load(cls, path: str | os.PathLike) -> GammaDataset:
        """Read a dataset written by :meth:`save`; raises ``ValueError`` on a missing, altered or malformed file."""
        p = Path(path)
        side = p.with_suffix(".json")
        for f in (p, side):
            if not f.is_file():
                raise ValueError(f"dataset {p}: missing {f.name}")
        try:
            meta = json.loads(side.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"dataset {p}: {side.name} is not valid JSON ({exc})") from exc
        if not isinstance(meta, dict) or meta.get("format") != _DATASET_FORMAT \
                or meta.get("format_version") != _DATASET_FORMAT_VERSION:
            raise ValueError(f"dataset {p}: not an {_DATASET_FORMAT} version {_DATASET_FORMAT_VERSION} file")
        payload = p.read_bytes()
        if hashlib.sha256(payload).hexdigest() != meta.get("npz_sha256"):
            raise ValueError(f"dataset {p}: npz checksum does not match {side.name} (file changed)")
        try:
            with np.load(io.BytesIO(payload), allow_pickle=False) as z:
                arrays = {k: np.array(z[k]) for k in ("X", "y", "set_point_mps", "position_m", "segment_index")}
            build = meta.get("build")
            return cls(**arrays, road_name=str(meta["road_name"]), ds_m=float(meta["ds_m"]),
                       feature_spec=FeatureSpec.from_json(meta["feature_spec"]), spec_hash=str(meta["spec_hash"]),
                       unit_hashes=tuple(str(h) for h in meta["unit_hashes"]),
                       n_per_set_point=tuple((float(v), int(c)) for v, c in meta["n_per_set_point"]),
                       units=tuple(UnitSummary(**u) for u in meta.get("units", [])),
                       package_version=str(meta.get("package_version", "")),
                       created_utc=str(meta.get("created_utc", "")), target=str(meta.get("target", "gamma")),
                       build=None if build is None else BuildStats(**build))
        except (KeyError, TypeError, zipfile.BadZipFile) as exc:
            raise ValueError(f"dataset {p}: malformed ({exc!r})") from exc


#: The row selection of each formulation (part of the dataset's hash; see the module notes).
_ROWS = {"paper": "valid, not degenerate, full preview",
         "eco": "recovered (OK), not poor fit, full preview; target lambda/lambda0 over its geometric mean, held "
                "to the tuned band"}


def _unit_rows(road: Road, res: UnitResult, spec: FeatureSpec) -> tuple[np.ndarray, np.ndarray, UnitSummary]:
    """Segment indices of the rows a unit contributes (see the module notes), their targets and its summary."""
    p = road.n_segments
    k = np.arange(p)
    full = res.status != InverseStatus.END_OF_ROAD
    identifiable = full & (res.status != InverseStatus.DEGENERATE)
    n_poor = 0
    if res.formulation == "eco":
        # Only recovered lambdas are targets: the eco inverse fills every other window from its neighbours.
        recovered = res.status == InverseStatus.OK
        n_poor = int(np.sum(recovered & res.poor_fit & (k + spec.n_preview <= p)))
        identifiable = recovered & ~res.poor_fit
    keep = identifiable & (k + spec.n_preview <= p)
    idx = k[keep]
    target = _targets(res, idx)[idx]
    summary = UnitSummary(
        v_ref_mps=res.v_ref_mps, key=res.key, n_rows=int(idx.size), n_steps=p,
        n_degenerate=int(np.sum(full & (res.status == InverseStatus.DEGENERATE))),
        n_padded_preview=int(np.sum(identifiable & ~keep)), n_poor_fit=n_poor,
        gamma_zero_fraction=float(np.mean(target <= 0.0)) if idx.size else math.nan,
        dp_fuel_kg=res.dp_fuel_kg, dp_avg_speed_mps=res.dp_avg_speed_mps,
        n_v_avg_violations=res.n_v_avg_violations, dp_runtime_s=res.dp_runtime_s,
        inverse_runtime_s=res.inverse_runtime_s)
    return idx, target, summary


def _targets(res: UnitResult, rows: np.ndarray) -> np.ndarray:
    """The training target of every step of a unit: gamma, or lambda / lambda0(Vref) over its geometric mean on
    ``rows`` (the unit's dataset rows), held to the tuned band (see the module notes)."""
    if res.formulation != "eco":
        return res.weight
    from .controllers import TUNED_LAMBDA_RATIO_RANGE

    lo, hi = TUNED_LAMBDA_RATIO_RANGE
    ratio = res.weight / res.nominal_weight
    level = float(np.exp(np.mean(np.log(ratio[rows])))) if rows.size else 1.0
    return np.clip(ratio / level, lo, hi)


def _assemble(spec: DatasetSpec, road: Road, results: Sequence[UnitResult], spec_hash: str,
              build: BuildStats) -> GammaDataset:
    from . import __version__

    fs = spec.feature_spec
    xs, ys, vs, ks, counts, summaries = [], [], [], [], [], []
    for v, res in zip(spec.set_points_mps, results, strict=True):
        idx, target, summary = _unit_rows(road, res, fs)
        feats = road_features(road, v, fs.n_preview)[idx]
        xs.append(feats if fs.includes_v_ref else feats[:, :-1])
        ys.append(target)
        vs.append(np.full(idx.size, v))
        ks.append(idx)
        counts.append((v, int(idx.size)))
        summaries.append(summary)
    k_all = np.concatenate(ks).astype(np.int64)
    return GammaDataset(
        target=target_of_formulation(spec.formulation.name), X=np.concatenate(xs), y=np.concatenate(ys),
        set_point_mps=np.concatenate(vs),
        position_m=k_all * road.ds_m, segment_index=k_all, road_name=road.name, ds_m=road.ds_m, feature_spec=fs,
        spec_hash=spec_hash, unit_hashes=tuple(r.key for r in results), n_per_set_point=tuple(counts),
        units=tuple(summaries), package_version=__version__,
        created_utc=datetime.now(UTC).isoformat(timespec="seconds"), build=build)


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


def default_model_dir(formulation: str = "paper", vehicle: VehicleParams | None = None) -> Path:
    """Where the default AT-MPC tuner of ``formulation`` for ``vehicle`` lives.

    For the paper's vehicle (the default) ``cache_dir()/model`` for the paper's gamma and ``cache_dir()/model-eco``
    for the eco formulation's relative price of time; for another vehicle ``model-<key>`` and ``model-<key>-eco``
    with its :func:`~ecocruise.vehicle_io.vehicle_key` (a built-in's name, or ``custom-`` and a content hash), so
    that each vehicle has its own networks.
    """
    target_of_formulation(formulation)  # refuses an unknown formulation
    return _user_cache_dir() / model_dirname(formulation, vehicle)


def model_dirname(formulation: str = "paper", vehicle: VehicleParams | None = None, base: str = "model") -> str:
    """``base``, ``-<vehicle key>`` unless the vehicle is the paper's, ``-<formulation>`` unless it is "paper"."""
    from .vehicle_io import vehicle_key

    name = base
    if vehicle is not None and vehicle != FORD_ESCAPE_2015:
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
    tuner_config : training settings (default :class:`~ecocruise.tuner.TunerConfig` ``()``, paper Table 2)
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
        set points in ``formulation``, :class:`~ecocruise.tuner.TunerConfig` ``()``); only used when it has
        to be trained
    formulation : "paper" (gamma) or "eco" (lambda / lambda0); the default models are kept apart
        (:func:`default_model_dir`)
    vehicle : whose default model (default the paper's vehicle); its training set is that vehicle's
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
    target = default_model_dir(formulation, vehicle)
    if (target / "manifest.json").exists() or (target / "model.npz").exists():
        try:
            return GammaTuner.load(target, expected_target=wanted)
        except ValueError as exc:
            log(f"ecocruise: the default AT-MPC tuner in {target} is unusable ({exc}); retraining it")
    veh = FORD_ESCAPE_2015 if vehicle is None else vehicle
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
