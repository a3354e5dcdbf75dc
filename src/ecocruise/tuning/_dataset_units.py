"""The work units of the training set: their specification, cache keys, computation and cache files.

A :class:`DatasetSpec` lists the (road, set point) :class:`WorkUnit` s; :func:`compute_unit` runs the DP
and the inverse optimization of one unit into a :class:`UnitResult`, which is cached as an npz under the
unit's content hash (:func:`code_fingerprint` covers the source of the modules the computation runs
through). This is everything a single unit needs, on the client or on a remote worker; the assembly of
the results into a dataset (:mod:`ecocruise.tuning`), the build on an executor and the training
(:mod:`ecocruise.tuning`) come above it. See :mod:`ecocruise.tuning` for the row selection and the cache.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import hashlib
import io
import json
import math
import os
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._atomic import atomic_path
from ..control import MPCConfig, MPCFormulation, make_formulation
from ..model import Road, VehicleParams, builtin_vehicle
from ..optimal import DPBounds, DPBoundsViolationWarning, DPGrid
from ._formulation_tuning import tuning_of
from ._pretune import pretuned_weight
from ._tuner import DEFAULT_FEATURE_SPEC, FeatureSpec

__all__ = [
    "CODE_VERSION",
    "DEFAULT_SET_POINTS_MPS",
    "QUICK_LENGTH_M",
    "DatasetSpec",
    "WorkUnit",
    "UnitResult",
    "code_fingerprint",
    "compute_unit",
]

#: Version of the unit computation (:func:`compute_unit`, the row selection) and of the cache layout; bump it
#: when their meaning changes. Changes of the DP, inverse-optimization, MPC, vehicle and road code are caught
#: by :func:`code_fingerprint` without it.
CODE_VERSION = 2
#: The paper's set points (section 6): six, spanning 20-32 m/s, including 25 and 30 [m/s].
DEFAULT_SET_POINTS_MPS = (20.0, 22.0, 25.0, 28.0, 30.0, 32.0)
#: Road length of the quick mode (``ecocruise train --quick``): the first 30 km of ``trp`` [m].
QUICK_LENGTH_M = 30_000.0
#: DP method of every unit.
DP_METHOD = "lagrange"
#: Source modules whose text enters :func:`code_fingerprint`: those a unit's result is computed by. The road
#: profile itself is hashed, and features are computed at assembly, so roads_io and tuner are not among them.
_SOURCE_MODULES = ("optimal/_dp", "optimal/_dp_types", "optimal/_dp_transitions", "optimal/_dp_lagrange",
                   "optimal/_dp_exact", "tuning/_inverse", "tuning/_inverse_eco", "tuning/_formulation_tuning",
                   "control/_eco", "control/_fuel_hull", "control/_mpc", "control/_qp", "control/_qp_fallback",
                   "model/_fuel_map", "model/_driveline", "model/_road", "model/_vehicle", "model/_gears",
                   "model/_coasting", "model/_units")
_UNIT_FORMAT = "ecocruise-gamma-unit"
_DATASET_FORMAT = "ecocruise-gamma-dataset"
_DATASET_FORMAT_VERSION = 1

#: The row selection of each formulation (part of the dataset's hash; see :mod:`ecocruise.tuning`).
_ROWS = {"paper": "valid, not degenerate, full preview",
         "eco": "recovered (OK), not poor fit, full preview; target lambda/lambda0 over its geometric mean, held "
                "to the tuned band"}


# ---------------------------------------------------------------------------------------------------
# Hashing
# ---------------------------------------------------------------------------------------------------

@functools.cache
def code_fingerprint() -> str:
    """Digest of :data:`CODE_VERSION` and the source of the modules a unit's result depends on.

    Computed once per process from the files on disk; a Dask worker returns its own, and the client refuses
    results from code that differs from its own.
    """
    from .._version import __version__

    h = hashlib.sha256(f"{_UNIT_FORMAT}:{CODE_VERSION}".encode())
    pkg = Path(__file__).resolve().parent.parent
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
    inverse_config : inverse-optimization settings (:class:`~ecocruise.tuning.InverseConfig` for the paper
        formulation, :class:`~ecocruise.tuning.EcoInverseConfig` for eco)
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
        """Content hash naming the unit's cache file (see :mod:`ecocruise.tuning`)."""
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
    road : built-in road name or road file (:func:`ecocruise.model.load_road`); the paper trains on ``trp``
    set_points_mps : speed set points [m/s] (the paper's six, 20-32 m/s with 25 and 30, by default)
    length_m : use only the first ``length_m`` metres of the road [m]; None: the whole road
    params : vehicle model; default the built-in registry's paper vehicle, ``builtin_vehicle("paper-escape")``
    mpc_config : the MPC that will use the weights (its KKT system and speed band); None: the vehicle's defaults,
        :meth:`MPCConfig.for_vehicle(params) <ecocruise.control.MPCConfig.for_vehicle>`
    dp_grid : DP discretization
    inverse_config : inverse-optimization settings (None: the defaults of the formulation,
        :class:`~ecocruise.tuning.InverseConfig` or :class:`~ecocruise.tuning.EcoInverseConfig`)
    ds_m : position step of road, DP, MPC and features [m] (the tuner's features are defined at 30 m)
    feature_spec : tuner input definition
    dp_speed_halfwidth_mps : DP speed bounds ``Vref +- this`` [m/s] (:meth:`DPBounds.around`)
    dp_avg_speed_halfwidth_mps : DP average-speed bounds ``Vref +- this`` [m/s]
    formulation : "paper" (the LMPC's gamma, default), "eco" (the eco MPC's relative price of time, see
        :mod:`ecocruise.tuning`) or an :class:`~ecocruise.control.MPCFormulation`; stored as the strategy object
    """

    road: str = "trp"
    set_points_mps: tuple[float, ...] = DEFAULT_SET_POINTS_MPS
    length_m: float | None = None
    params: VehicleParams = field(default_factory=lambda: builtin_vehicle("paper-escape"))
    mpc_config: MPCConfig | None = None
    dp_grid: DPGrid = field(default_factory=DPGrid)
    inverse_config: object = None
    ds_m: float = DEFAULT_FEATURE_SPEC.ds_m
    feature_spec: FeatureSpec = DEFAULT_FEATURE_SPEC
    dp_speed_halfwidth_mps: float = 3.0
    dp_avg_speed_halfwidth_mps: float = 1.5
    formulation: str | MPCFormulation = "paper"

    def __post_init__(self) -> None:
        if self.mpc_config is None:
            object.__setattr__(self, "mpc_config", MPCConfig.for_vehicle(self.params))
        form = make_formulation(self.formulation)
        object.__setattr__(self, "formulation", form)
        config_type = tuning_of(form).inverse_config_type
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
        from ..model import load_road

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
        climbing bound, :func:`ecocruise.tuning.eco_dp_bounds`) and the spec's speed widths."""
        return tuning_of(self.formulation).dp_bounds(
            v_ref_mps, self.params, self.mpc_config, self.formulation,  # type: ignore[arg-type]
            speed_halfwidth_mps=self.dp_speed_halfwidth_mps, avg_speed_halfwidth_mps=self.dp_avg_speed_halfwidth_mps)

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
    status : :class:`~ecocruise.tuning.InverseStatus` per step, shape (P,)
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
    from .._version import __version__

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
