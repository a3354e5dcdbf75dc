"""Road profiles on a uniform position grid, synthetic hilly roads and preview windows.

A :class:`Road` holds the grade of each ``ds``-long segment: segment ``k`` runs from ``s_k = k*ds`` to
``s_{k+1}`` and has grade ``grade[k]`` [rise/run]. That is the discretization of the paper's
space-domain model (eq. 3 and 8a): stage ``k`` of the DP or MPC uses ``phi(k) = grade[k]``.
Elevation is defined at the ``n_segments + 1`` grid points by ``h_{k+1} = h_k + grade[k]*ds``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "Road",
    "MIN_SPEED_LIMIT_MPS",
    "DEFAULT_LATERAL_ACCEL_MPS2",
    "curve_speed_mps",
    "Preview",
    "RoadStats",
    "SyntheticRoadSpec",
    "SYNTHETIC_SPECS",
    "synthetic_road",
    "synthetic_grade",
]

#: Default position step [m] (paper section 2).
DEFAULT_DS_M = 30.0
#: The lowest speed limit a road may carry [m/s] (the space-domain plant and controllers cannot stop).
MIN_SPEED_LIMIT_MPS = 5.0
#: Default lateral-acceleration limit of the curve speed [m/s^2] (a comfortable highway curve; the ISO 15622
#: ACC's own bound in curves is 2-3 m/s^2).
DEFAULT_LATERAL_ACCEL_MPS2 = 2.0


def curve_speed_mps(curvature_per_m: ArrayLike, lateral_accel_mps2: float = DEFAULT_LATERAL_ACCEL_MPS2) -> np.ndarray:
    """``sqrt(a_lat / kappa)`` [m/s]: the speed at which a curve of curvature ``curvature_per_m`` [1/m] takes the
    lateral acceleration ``lateral_accel_mps2`` [m/s^2]; ``inf`` on a straight (``kappa = 0``)."""
    if not (np.isfinite(lateral_accel_mps2) and lateral_accel_mps2 > 0):
        raise ValueError(f"lateral_accel_mps2 must be > 0, got {lateral_accel_mps2!r}")
    k = np.asarray(curvature_per_m, dtype=float)
    with np.errstate(divide="ignore"):
        return np.where(k > 0, np.sqrt(lateral_accel_mps2 / np.where(k > 0, k, 1.0)), np.inf)


@dataclass(frozen=True)
class Preview:
    """Grade preview ahead of a position.

    Attributes
    ----------
    grade : grade of the next ``n`` segments [rise/run]
    start_index : index of the first segment
    n_padded : how many trailing values lie past the road end (filled with the last grade)
    """

    grade: np.ndarray
    start_index: int
    n_padded: int

    @property
    def padded(self) -> bool:
        """True when the window reaches past the end of the road."""
        return self.n_padded > 0


@dataclass(frozen=True)
class RoadStats:
    """Summary figures of a road. Grades are fractions [rise/run]; lengths and heights [m]."""

    name: str
    length_m: float
    ds_m: float
    n_segments: int
    grade_min: float
    grade_max: float
    grade_mean_abs: float
    grade_std: float
    elevation_gain_m: float
    elevation_loss_m: float
    elevation_min_m: float
    elevation_max_m: float


@dataclass(frozen=True, eq=False)
class Road:
    """A road on a uniform position grid.

    Parameters
    ----------
    name : label used in results and figures
    ds_m : position step [m]
    grade : grade of each segment [rise/run], length ``n_segments`` (>= 1)
    elevation0_m : elevation at the start [m]
    source : where the profile came from (file path, generator), for provenance
    speed_limit_mps : posted speed limit of each segment [m/s], length ``n_segments``, each >=
        :data:`~ecocruise.model.MIN_SPEED_LIMIT_MPS` (``inf`` where none is posted); None: no limits
    curvature_per_m : horizontal curvature of each segment [1/m] (>= 0, from the road's positions: a GPX
        track); None: unknown (no curve limits)
    """

    name: str
    ds_m: float
    grade: np.ndarray
    elevation0_m: float = 0.0
    source: str = ""
    speed_limit_mps: np.ndarray | None = None
    curvature_per_m: np.ndarray | None = None
    _elevation: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not np.isfinite(self.ds_m) or self.ds_m <= 0:
            raise ValueError(f"road {self.name!r}: ds_m must be positive, got {self.ds_m}")
        g = np.array(self.grade, dtype=float).ravel()
        if g.size < 1:
            raise ValueError(f"road {self.name!r}: needs at least one segment")
        if not np.all(np.isfinite(g)):
            raise ValueError(f"road {self.name!r}: grade contains NaN or infinite values")
        if not np.isfinite(self.elevation0_m):
            raise ValueError(f"road {self.name!r}: elevation0_m must be finite")
        g.setflags(write=False)
        for name, low, what in (("speed_limit_mps", MIN_SPEED_LIMIT_MPS, "a speed limit"),
                                ("curvature_per_m", 0.0, "a curvature")):
            values = getattr(self, name)
            if values is None:
                continue
            arr = np.array(values, dtype=float).ravel()
            if arr.size != g.size:
                raise ValueError(f"road {self.name!r}: {name} has {arr.size} values for {g.size} segments")
            bad = np.flatnonzero(~(arr >= low) | (np.isinf(arr) & (name == "curvature_per_m")))  # NaN fails >=
            if bad.size:
                k = int(bad[0])
                raise ValueError(f"road {self.name!r}: {what} of {arr[k]:g} at {k * self.ds_m:.0f} m "
                                 f"(must be >= {low:g}{' m/s' if low else ''} and not NaN)")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        elev = np.concatenate([[self.elevation0_m], self.elevation0_m + np.cumsum(g * self.ds_m)])
        elev.setflags(write=False)
        object.__setattr__(self, "grade", g)
        object.__setattr__(self, "_elevation", elev)

    # -- geometry -------------------------------------------------------------------------------
    @property
    def n_segments(self) -> int:
        """Number of ``ds`` segments."""
        return int(self.grade.size)

    @property
    def length_m(self) -> float:
        """Road length [m]."""
        return self.n_segments * self.ds_m

    @property
    def positions_m(self) -> np.ndarray:
        """Grid points ``s_k = k*ds`` [m], ``n_segments + 1`` of them."""
        return np.arange(self.n_segments + 1) * self.ds_m

    @property
    def elevation_m(self) -> np.ndarray:
        """Elevation at the grid points [m] (read-only)."""
        return self._elevation

    def index_at(self, position_m: ArrayLike) -> np.ndarray:
        """Segment index containing ``position_m`` [m]; positions past the end map to the last segment."""
        idx = np.floor(np.asarray(position_m, dtype=float) / self.ds_m + 1e-9).astype(int)
        return np.clip(idx, 0, self.n_segments - 1)

    def grade_at(self, position_m: ArrayLike) -> np.ndarray:
        """Grade [rise/run] at ``position_m`` [m] (piecewise constant; the last grade past the end)."""
        return self.grade[self.index_at(position_m)]

    def elevation_at(self, position_m: ArrayLike) -> np.ndarray:
        """Elevation [m] at ``position_m`` [m], linear between grid points, extrapolated with the last grade."""
        s = np.asarray(position_m, dtype=float)
        h = np.interp(s, self.positions_m, self._elevation)
        beyond = s > self.length_m
        return np.where(beyond, self._elevation[-1] + (s - self.length_m) * self.grade[-1], h)

    # -- speed limits and curves ----------------------------------------------------------------
    def speed_cap_mps(self, lateral_accel_mps2: float = DEFAULT_LATERAL_ACCEL_MPS2) -> np.ndarray | None:
        """The highest speed allowed on each segment [m/s]: the posted limit and, where the curvature is known,
        the curve's ``sqrt(a_lat / kappa)`` at the lateral acceleration ``lateral_accel_mps2`` [m/s^2]; ``inf``
        where neither binds; None for a road with neither limits nor curvature."""
        if self.speed_limit_mps is None and self.curvature_per_m is None:
            return None
        cap = np.full(self.n_segments, np.inf) if self.speed_limit_mps is None else self.speed_limit_mps.copy()
        if self.curvature_per_m is not None:
            cap = np.minimum(cap, curve_speed_mps(self.curvature_per_m, lateral_accel_mps2))
        return cap

    # -- preview --------------------------------------------------------------------------------
    def preview(self, index: int, n_steps: int) -> Preview:
        """Grades of the ``n_steps`` segments starting at segment ``index``, padded past the end.

        Parameters
        ----------
        index : first segment (0-based)
        n_steps : window length in segments (the MPC horizon N, or 100 for the paper's 3-km tuner preview)

        Raises
        ------
        ValueError
            If the index is outside the road or the road is shorter than the window.
        """
        if n_steps < 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps}")
        self.require_preview(n_steps)
        if not 0 <= index < self.n_segments:
            raise ValueError(f"road {self.name!r}: index {index} outside 0..{self.n_segments - 1}")
        stop = index + n_steps
        window = self.grade[index:stop]
        n_pad = max(0, stop - self.n_segments)
        if n_pad:
            window = np.concatenate([window, np.full(n_pad, self.grade[-1])])
        return Preview(grade=window, start_index=int(index), n_padded=int(n_pad))

    def preview_grade(self, index: int, n_steps: int) -> np.ndarray:
        """``preview(index, n_steps).grade`` without the :class:`Preview` record: the controllers take this
        at every step (a read-only view of :attr:`grade` when the window lies on the road)."""
        stop = index + n_steps
        if 0 <= index and n_steps >= 1 and stop <= self.grade.size:
            return self.grade[index:stop]
        return self.preview(index, n_steps).grade

    def require_preview(self, n_steps: int) -> None:
        """Raise ``ValueError`` if the road is shorter than a preview of ``n_steps`` segments."""
        if self.n_segments < n_steps:
            raise ValueError(
                f"road {self.name!r} is {self.length_m:.0f} m long, shorter than the requested preview of "
                f"{n_steps} x {self.ds_m:g} m = {n_steps * self.ds_m:.0f} m")

    # -- derived roads and figures --------------------------------------------------------------
    def segment(self, start_m: float, end_m: float, name: str | None = None) -> Road:
        """The part of the road between ``start_m`` and ``end_m`` [m] (whole segments)."""
        i0 = int(np.floor(start_m / self.ds_m + 1e-9))
        i1 = int(np.ceil(end_m / self.ds_m - 1e-9))
        i0 = max(i0, 0)
        i1 = min(i1, self.n_segments)
        if i1 <= i0:
            raise ValueError(f"road {self.name!r}: empty segment [{start_m}, {end_m}] m")
        return Road(name=name or f"{self.name}[{i0 * self.ds_m:.0f}:{i1 * self.ds_m:.0f}]", ds_m=self.ds_m,
                    grade=self.grade[i0:i1], elevation0_m=float(self._elevation[i0]), source=self.source,
                    speed_limit_mps=None if self.speed_limit_mps is None else self.speed_limit_mps[i0:i1],
                    curvature_per_m=None if self.curvature_per_m is None else self.curvature_per_m[i0:i1])

    def stats(self) -> RoadStats:
        """Length, grade range and spread, elevation gain and loss."""
        dh = np.diff(self._elevation)
        return RoadStats(
            name=self.name, length_m=self.length_m, ds_m=self.ds_m, n_segments=self.n_segments,
            grade_min=float(self.grade.min()), grade_max=float(self.grade.max()),
            grade_mean_abs=float(np.mean(np.abs(self.grade))), grade_std=float(np.std(self.grade)),
            elevation_gain_m=float(dh[dh > 0].sum()), elevation_loss_m=float(abs(dh[dh < 0].sum())),
            elevation_min_m=float(self._elevation.min()), elevation_max_m=float(self._elevation.max()))


# ---------------------------------------------------------------------------------------------------
# Synthetic roads (paper section 5: sums of sinusoids, several uphills, downhills and flats, |grade| <= 5 %)
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SyntheticRoadSpec:
    """Recipe for a deterministic synthetic hilly road.

    The road is cut into sections of random length; each is flat (probability ``flat_fraction``) or
    hilly. A hilly section's grade is a sum of ``n_components`` sinusoids with random wavelengths, phases
    and amplitudes, tapered to zero at the section ends with a raised cosine so that hills blend into the
    flats, and scaled to its own peak grade drawn in ``[min_peak_fraction, 1] * max_grade``. The steepest
    section reaches ``max_grade`` exactly.

    Parameters
    ----------
    length_m : road length [m]
    seed : random seed (the road is a pure function of the spec)
    max_grade : largest |grade| [rise/run]
    wavelength_range_m : range of sinusoid wavelengths [m]
    n_components : sinusoids per hilly section
    section_length_range_m : range of section lengths [m]
    flat_fraction : probability that a section is flat
    min_peak_fraction : smallest peak grade of a hilly section, as a fraction of ``max_grade``
    taper_m : length of the raised-cosine blend at each section end [m]
    lead_in_m : level stretch at the start [m]: a trip starts at its set point on level ground
    ds_m : position step [m]
    elevation0_m : starting elevation [m]
    """

    length_m: float
    seed: int
    max_grade: float = 0.05
    wavelength_range_m: tuple[float, float] = (1500.0, 6000.0)
    n_components: int = 3
    section_length_range_m: tuple[float, float] = (2000.0, 8000.0)
    flat_fraction: float = 0.25
    min_peak_fraction: float = 0.35
    taper_m: float = 400.0
    lead_in_m: float = 1000.0
    ds_m: float = DEFAULT_DS_M
    elevation0_m: float = 200.0

    def __post_init__(self) -> None:
        if self.length_m <= 0 or self.ds_m <= 0:
            raise ValueError("length_m and ds_m must be positive")
        if not 0 < self.max_grade <= 0.15:
            raise ValueError(f"max_grade must be in (0, 0.15], got {self.max_grade}")
        lo, hi = self.wavelength_range_m
        if not 0 < lo <= hi:
            raise ValueError(f"wavelength_range_m must satisfy 0 < low <= high, got {self.wavelength_range_m}")
        lo, hi = self.section_length_range_m
        if not 0 < lo <= hi:
            raise ValueError(f"section_length_range_m must satisfy 0 < low <= high, got {self.section_length_range_m}")
        if not 0 <= self.flat_fraction <= 1:
            raise ValueError("flat_fraction must be in [0, 1] (1 gives a level road)")
        if not 0 < self.min_peak_fraction <= 1:
            raise ValueError("min_peak_fraction must be in (0, 1]")
        if not 0 <= self.lead_in_m < self.length_m:
            raise ValueError("lead_in_m must be in [0, length_m)")
        if self.n_components < 1:
            raise ValueError("n_components must be >= 1")


#: The synthetic built-in roads. trp trains the tuner; rp1 and rp2 are unseen test roads built from other
#: seeds *and* other recipes (rp1: long rolling hills; rp2: short, choppy hills with more flats).
SYNTHETIC_SPECS: dict[str, SyntheticRoadSpec] = {
    "trp": SyntheticRoadSpec(length_m=270_000.0, seed=2701, wavelength_range_m=(1200.0, 7000.0), n_components=3,
                             section_length_range_m=(2000.0, 9000.0), flat_fraction=0.25),
    "rp1": SyntheticRoadSpec(length_m=36_000.0, seed=1101, wavelength_range_m=(2500.0, 6500.0), n_components=2,
                             section_length_range_m=(4000.0, 9000.0), flat_fraction=0.2, min_peak_fraction=0.5),
    "rp2": SyntheticRoadSpec(length_m=42_000.0, seed=2202, wavelength_range_m=(800.0, 3000.0), n_components=4,
                             section_length_range_m=(2000.0, 6000.0), flat_fraction=0.35, min_peak_fraction=0.3,
                             taper_m=250.0),
    "flat": SyntheticRoadSpec(length_m=21_000.0, seed=0, flat_fraction=1.0),
}


def synthetic_grade(spec: SyntheticRoadSpec) -> np.ndarray:
    """Grade of each segment [rise/run] for ``spec``, evaluated at segment midpoints."""
    rng = np.random.default_rng(spec.seed)
    n = int(round(spec.length_m / spec.ds_m))
    s = (np.arange(n) + 0.5) * spec.ds_m
    grade = np.zeros(n)
    # Section boundaries first, then their content, so that every section is drawn from the same stream.
    bounds = [spec.lead_in_m]
    while bounds[-1] < spec.length_m:
        bounds.append(bounds[-1] + rng.uniform(*spec.section_length_range_m))
    # A remainder shorter than the shortest section joins its neighbour: no stub of a hill at the end.
    if len(bounds) > 2 and spec.length_m - bounds[-2] < spec.section_length_range_m[0]:
        bounds.pop(-2)
    bounds[-1] = spec.length_m
    peaks: list[tuple[np.ndarray, float]] = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        flat = rng.uniform() < spec.flat_fraction
        lam = rng.uniform(*spec.wavelength_range_m, size=spec.n_components)
        phase = rng.uniform(0, 2 * np.pi, size=spec.n_components)
        amp = rng.uniform(0.3, 1.0, size=spec.n_components)
        peak = rng.uniform(spec.min_peak_fraction, 1.0)
        if flat or b <= a:
            continue
        mask = (s >= a) & (s < b)
        x = s[mask] - a
        g = (amp[:, None] * np.sin(2 * np.pi * x[None, :] / lam[:, None] + phase[:, None])).sum(axis=0)
        taper = np.ones_like(x)
        t = min(spec.taper_m, (b - a) / 2)
        rise = x < t
        taper[rise] = 0.5 * (1 - np.cos(np.pi * x[rise] / t))
        fall = x > (b - a) - t
        taper[fall] = 0.5 * (1 - np.cos(np.pi * ((b - a) - x[fall]) / t))
        g *= taper
        if np.max(np.abs(g)) > 0:
            g /= np.max(np.abs(g))
        peaks.append((mask, peak))
        grade[mask] = g * peak
    if peaks:
        grade /= max(p for _, p in peaks)  # the steepest section reaches max_grade exactly
    return grade * spec.max_grade


def synthetic_road(name: str, spec: SyntheticRoadSpec | None = None) -> Road:
    """Build a synthetic road: one of :data:`SYNTHETIC_SPECS` by name, or from an explicit ``spec``."""
    if spec is None:
        if name not in SYNTHETIC_SPECS:
            raise ValueError(f"unknown synthetic road {name!r}; known: {', '.join(SYNTHETIC_SPECS)}")
        spec = SYNTHETIC_SPECS[name]
    return Road(name=name, ds_m=spec.ds_m, grade=synthetic_grade(spec), elevation0_m=spec.elevation0_m,
                source=f"synthetic(seed={spec.seed})")
