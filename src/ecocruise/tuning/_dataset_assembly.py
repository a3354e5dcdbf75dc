"""The training set as assembled from unit results: :class:`GammaDataset` and the rows each unit gives.

Assembly selects the rows of every unit (see "Rows kept" and "Eco targets" in :mod:`ecocruise.tuning`),
computes their features from the road with :func:`ecocruise.tuning.road_features`, and stacks them into a
:class:`GammaDataset` (saved and loaded as one npz) with per-unit :class:`UnitSummary` s and the
:class:`BuildStats` of the build. It works on results already computed, so it sits between the units
(:mod:`ecocruise.tuning`) and the build that computes them (:mod:`ecocruise.tuning`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from .._atomic import atomic_path
from ..model import Road
from ._dataset_units import _DATASET_FORMAT, _DATASET_FORMAT_VERSION, DatasetSpec, UnitResult
from ._formulation_tuning import tuning_of
from ._inverse import InverseStatus
from ._tuner import TARGETS, FeatureSpec, road_features, target_of_formulation

__all__ = [
    "UnitSummary",
    "BuildStats",
    "GammaDataset",
]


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
    target : what ``y`` holds (:data:`ecocruise.tuning.TARGETS`)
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


def _unit_rows(road: Road, res: UnitResult, spec: FeatureSpec) -> tuple[np.ndarray, np.ndarray, UnitSummary]:
    """Segment indices of the rows a unit contributes (see :mod:`ecocruise.tuning`), their targets and its summary."""
    p = road.n_segments
    k = np.arange(p)
    full = res.status != InverseStatus.END_OF_ROAD
    identifiable = full & (res.status != InverseStatus.DEGENERATE)
    identifiable, n_poor = tuning_of(res.formulation).identifiable(res.status, res.poor_fit, identifiable,
                                                                   k + spec.n_preview <= p)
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
    ``rows`` (the unit's dataset rows), held to the tuned band (see :mod:`ecocruise.tuning`)."""
    return tuning_of(res.formulation).targets(res.weight, res.nominal_weight, rows)


def _assemble(spec: DatasetSpec, road: Road, results: Sequence[UnitResult], spec_hash: str,
              build: BuildStats) -> GammaDataset:
    from .._version import __version__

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
