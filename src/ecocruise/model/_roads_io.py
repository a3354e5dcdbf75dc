"""Road profiles from files (CSV, GPX, drive cycles) and the built-in roads, validated and put on the ds grid.

Every loader ends in a :class:`~ecocruise.model.Road` on a uniform grid of step ``ds_m`` starting at the
first sample (the road's position 0 is the first sample's distance). The grid covers
``n = floor(L / ds)`` whole segments of the profile's length ``L``; the remainder (< ``ds``) is dropped
rather than extrapolated.

Two kinds of input are understood:

* **grade** samples (``grade_percent`` or ``grade`` [rise/run]): the grade of sample ``i`` holds from its
  distance up to the next sample's (piecewise constant, forward; the last sample only closes the
  profile). :func:`resample_grade` averages it onto the segments with exact length weights, so the
  elevation at every grid point, and so the total elevation change, is that of the input profile.
  Grade is not smoothed unless a window is asked for.
* **elevation** samples (``elevation_m``): interpolated linearly to the grid points, smoothed (measured
  elevation is noisy and quantized; differentiated raw, the -8 .. +7 % I-70 record gives up to +19 %),
  then differenced (:func:`grade_from_elevation`). The default window is :data:`DEFAULT_SMOOTH_WINDOW_M`.

Beside the profile, a road may carry the posted **speed limit** of each segment (a CSV column
``speed_limit_mps``, ``speed_limit_kmh`` or ``speed_limit_mph``; GPX point extensions ``speed_limit_mps``,
``speed_limit_kmh`` or OSM's ``maxspeed``), held forward from its sample and put on the segments at the lowest
limit within each (:func:`~ecocruise.model.resample_speed_limit`), and, from a GPX track's
positions, the horizontal **curvature** of each segment
(:func:`~ecocruise.model.curvature_from_positions`).

Every problem with an input file is a :class:`RoadDataError` (a ``ValueError``) whose message is one line
naming the file; steep but plausible grades give a :class:`RoadDataWarning`.
"""

from __future__ import annotations

import csv
import dataclasses
import warnings
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from scipy.ndimage import gaussian_filter1d

from ._road import DEFAULT_DS_M, SYNTHETIC_SPECS, Road, synthetic_road
from ._road_geometry import (
    DEFAULT_CURVATURE_WINDOW_M,
    SPEED_LIMIT_COLUMNS,
    curvature_from_positions,
    extension_speed_limit,
    local_plane_m,
    parse_speed_limit,
    resample_speed_limit,
)

__all__ = [
    "RoadDataError",
    "RoadDataWarning",
    "BUILTIN_ROADS",
    "DEFAULT_SMOOTH_WINDOW_M",
    "GRADE_WARN_LIMIT",
    "GRADE_ERROR_LIMIT",
    "builtin_road",
    "load_road",
    "load_csv_road",
    "load_gpx_road",
    "load_drive_cycle_csv",
    "write_csv_road",
    "resample_grade",
    "grade_from_elevation",
    "smooth_elevation",
    "check_preview",
]

#: Default smoothing window [m] for elevation input: a Gaussian with sigma = window / 4. 400 m removes the
#: 0.18 m barometric steps of the I-70 record (grades then -7.3 .. +6.9 %, as signed on that road) while
#: attenuating a 3-km hill's grade by only about 2 %.
DEFAULT_SMOOTH_WINDOW_M = 400.0
#: |grade| [rise/run] above which a profile loads with a :class:`RoadDataWarning`.
GRADE_WARN_LIMIT = 0.08
#: |grade| [rise/run] above which a profile is rejected (a unit mix-up or unsmoothed noise, not a highway).
GRADE_ERROR_LIMIT = 0.15

_GRADE_COLUMNS = {"grade_percent": 0.01, "grade": 1.0}  # column -> factor to rise/run
_ELEVATION_COLUMN = "elevation_m"
_ARP_RESOURCE = "epa_phase2_highway_grade.csv"


class RoadDataError(ValueError):
    """A road file or road request that cannot be used. The message is one line naming the file."""

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))


class RoadDataWarning(UserWarning):
    """A road profile that loads but is suspicious (grades above :data:`GRADE_WARN_LIMIT`)."""


# ---------------------------------------------------------------------------------------------------
# Built-in roads
# ---------------------------------------------------------------------------------------------------

_SYNTHETIC_ROLES = {
    "trp": "synthetic training road profile (paper's TRP)",
    "rp1": "synthetic test road profile 1 (paper's RP1; long rolling hills)",
    "rp2": "synthetic test road profile 2 (paper's RP2; short choppy hills, more flats)",
    "flat": "level road",
}


def _synthetic_description(name: str) -> str:
    spec = SYNTHETIC_SPECS[name]
    role = _SYNTHETIC_ROLES.get(name, "synthetic road")
    if spec.flat_fraction >= 1.0:
        return f"{role}, {spec.length_m / 1000:g} km, grade 0"
    return f"{role}, {spec.length_m / 1000:g} km, |grade| <= {100 * spec.max_grade:g} %, seed {spec.seed}"


#: Built-in road name -> one-line description.
BUILTIN_ROADS: dict[str, str] = {name: _synthetic_description(name) for name in SYNTHETIC_SPECS}
BUILTIN_ROADS["arp"] = ("actual road profile: US EPA GHG Phase 2 highway grade cycle, 20 km, +-5 % "
                        "(package data; stand-in for the paper's ARP, M39 NB Michigan, which is not public)")


def builtin_road(name: str, ds_m: float = DEFAULT_DS_M) -> Road:
    """A built-in road (:data:`BUILTIN_ROADS`) on a grid of step ``ds_m`` [m].

    Raises
    ------
    RoadDataError
        If ``name`` is not a built-in road (the message lists the known ones).
    """
    _check_ds(ds_m, name)
    if name in SYNTHETIC_SPECS:
        spec = SYNTHETIC_SPECS[name]
        if spec.ds_m != ds_m:
            spec = dataclasses.replace(spec, ds_m=float(ds_m))
        return synthetic_road(name, spec)
    if name == "arp":
        ref = resources.files("ecocruise").joinpath("data", _ARP_RESOURCE)
        with resources.as_file(ref) as path:
            road = load_csv_road(path, ds_m=ds_m, name="arp")
        return _renamed(road, source=f"ecocruise package data {_ARP_RESOURCE} (US EPA GHG Phase 2)")
    raise RoadDataError(f"{name}: unknown built-in road (known: {', '.join(BUILTIN_ROADS)})")


# ---------------------------------------------------------------------------------------------------
# Dispatch
# ---------------------------------------------------------------------------------------------------

def load_road(name_or_path: str | Path, ds_m: float = DEFAULT_DS_M, smooth_window_m: float | None = None,
              name: str | None = None, curvature_window_m: float = DEFAULT_CURVATURE_WINDOW_M) -> Road:
    """A road from a built-in name or a file (``.gpx``; ``.csv``, a drive cycle if it has ``time_s``).

    Parameters
    ----------
    name_or_path : built-in road name (:data:`BUILTIN_ROADS`) or file path
    ds_m : position step [m]
    smooth_window_m : smoothing window [m]; ``None`` smooths elevation input with
        :data:`DEFAULT_SMOOTH_WINDOW_M` and leaves grade input as is; ``0`` never smooths
    name : road name (default: the built-in name or the file stem)
    curvature_window_m : window [m] of a GPX track's curvature (:func:`load_gpx_road`)

    Notes
    -----
    A built-in name wins over a file of the same name in the working directory (write ``./rp1`` for the
    file). Smoothing a built-in road on request treats its grid elevation as elevation input.

    Raises
    ------
    RoadDataError
        For an unknown name, a missing or unreadable file, or invalid content.
    """
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_ROADS:
        _check_window(smooth_window_m, name_or_path)
        road = builtin_road(name_or_path, ds_m)
        if smooth_window_m:
            grade, h0 = grade_from_elevation(road.positions_m, road.elevation_m, ds_m, smooth_window_m)
            road = _make_road(name_or_path, grade, h0, ds_m, name or road.name, source=road.source)
        return _renamed(road, name=name) if name else road
    path = Path(name_or_path)
    if not path.exists():
        raise RoadDataError(f"{path}: no such file, and not a built-in road "
                            f"(known: {', '.join(BUILTIN_ROADS)})")
    suffix = path.suffix.lower()
    if suffix == ".gpx":
        return load_gpx_road(path, ds_m, smooth_window_m, name, curvature_window_m)
    if suffix == ".csv":
        table = _read_csv(path)
        if "time_s" in table.columns:
            return _drive_cycle_from_table(table, ds_m, smooth_window_m, name)
        return _csv_road_from_table(table, ds_m, smooth_window_m, name)
    raise RoadDataError(f"{path}: unsupported file type {path.suffix!r} (expected .csv or .gpx, or a "
                        f"built-in road: {', '.join(BUILTIN_ROADS)})")


# ---------------------------------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class _Table:
    """The columns of a CSV file as strings, with the file line number of each data row."""

    path: Path
    columns: dict[str, list[str]]
    lines: list[int]

    def require(self, names: Sequence[str]) -> None:
        missing = [c for c in names if c not in self.columns]
        if missing:
            raise RoadDataError(f"{self.path}: column {missing[0]!r} is missing "
                                f"(found: {', '.join(self.columns)})")

    def numeric(self, column: str) -> np.ndarray:
        """Column as floats; a non-number or a non-finite value is an error naming its row."""
        cells = self.columns[column]
        try:
            values = np.array(cells, dtype=float)
        except ValueError:
            for cell, line in zip(cells, self.lines, strict=True):
                try:
                    float(cell)
                except ValueError:
                    raise RoadDataError(f"{self.path}: row {line}: column {column!r} value {cell!r} is not a "
                                        f"number") from None
            raise  # unreachable: one cell must have failed
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            i = int(bad[0])
            raise RoadDataError(f"{self.path}: row {self.lines[i]}: column {column!r} is "
                                f"{cells[i].strip()!r} (values must be finite)")
        return values

    def speed_limits(self, column: str) -> np.ndarray:
        """A speed-limit column (:data:`SPEED_LIMIT_COLUMNS`) in m/s, ``inf`` where a cell is empty, ``inf``
        or ``none``; a non-number, NaN, negative or too low limit is an error naming its row."""
        unit = SPEED_LIMIT_COLUMNS[column]
        values = np.empty(len(self.lines))
        for i, (cell, line) in enumerate(zip(self.columns[column], self.lines, strict=True)):
            try:
                values[i] = parse_speed_limit(cell, unit)
            except ValueError as exc:
                raise RoadDataError(f"{self.path}: row {line}: {exc}") from None
        return values


def _read_csv(path: Path) -> _Table:
    """Parse a CSV with a header row; blank lines and lines starting with '#' are skipped."""
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            raw = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise RoadDataError(f"{path}: cannot read CSV ({exc})") from None
    rows = [(i + 1, r) for i, r in enumerate(raw)
            if any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    if not rows:
        raise RoadDataError(f"{path}: empty file (a header row such as 'distance_m,elevation_m' is required)")
    header_line, header = rows[0]
    names = [c.strip().lower() for c in header]
    if any(_is_number(c) for c in names):
        raise RoadDataError(f"{path}: line {header_line}: a header row is required (found numbers: "
                            f"{', '.join(header)})")
    if len(set(names)) != len(names) or "" in names:
        raise RoadDataError(f"{path}: line {header_line}: column names must be unique and non-empty "
                            f"(found: {', '.join(header)})")
    columns: dict[str, list[str]] = {n: [] for n in names}
    lines = []
    for line, r in rows[1:]:
        if len(r) != len(names):
            raise RoadDataError(f"{path}: row {line}: {len(r)} fields, the header has {len(names)}")
        for n, cell in zip(names, r, strict=True):
            columns[n].append(cell)
        lines.append(line)
    return _Table(path=path, columns=columns, lines=lines)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _value_column(table: _Table) -> str:
    """The one profile column of a table: ``elevation_m``, ``grade_percent`` or ``grade``."""
    found = [c for c in (_ELEVATION_COLUMN, *_GRADE_COLUMNS) if c in table.columns]
    if not found:
        raise RoadDataError(f"{table.path}: no profile column: expected one of elevation_m, grade_percent, "
                            f"grade (found: {', '.join(table.columns)})")
    if len(found) > 1:
        raise RoadDataError(f"{table.path}: several profile columns ({', '.join(found)}); keep one")
    return found[0]


def _speed_limit_column(table: _Table) -> str | None:
    """The table's speed-limit column (:data:`SPEED_LIMIT_COLUMNS`), None without one."""
    found = [c for c in SPEED_LIMIT_COLUMNS if c in table.columns]
    if len(found) > 1:
        raise RoadDataError(f"{table.path}: several speed-limit columns ({', '.join(found)}); keep one")
    return found[0] if found else None


def load_csv_road(path: str | Path, ds_m: float = DEFAULT_DS_M, smooth_window_m: float | None = None,
                  name: str | None = None) -> Road:
    """A road from a CSV with a header, ``distance_m`` [m] and one of ``elevation_m`` [m],
    ``grade_percent`` [%] or ``grade`` [rise/run], and optionally the posted speed limit in one of
    ``speed_limit_mps`` [m/s], ``speed_limit_kmh`` [km/h] or ``speed_limit_mph`` [mph].

    Parameters
    ----------
    path : CSV file
    ds_m : position step [m]
    smooth_window_m : smoothing window [m] (see :func:`load_road`)
    name : road name (default: the file stem)

    Notes
    -----
    Other columns are ignored. Distances must not decrease; rows at the same distance are merged into
    their mean. Grade samples hold forward to the next row (see the module docstring).

    A speed limit holds forward from its row to the next; each segment gets the lowest limit in force
    anywhere within it (:func:`~ecocruise.model.resample_speed_limit`). An empty cell, ``inf``
    or ``none`` posts no limit there. The road carries ``speed_limit_mps`` only if some segment has a limit.

    Raises
    ------
    RoadDataError
        For a missing file, missing or ambiguous columns, non-numeric or non-finite cells, decreasing
        distance, fewer than two distinct points, a profile shorter than one segment, |grade| above
        :data:`GRADE_ERROR_LIMIT`; for a speed limit that is no number, NaN, negative or below
        :data:`~ecocruise.model.MIN_SPEED_LIMIT_MPS` (5 m/s) after conversion.
    """
    path = Path(path)
    if not path.is_file():
        raise RoadDataError(f"{path}: no such file")
    return _csv_road_from_table(_read_csv(path), ds_m, smooth_window_m, name)


def _csv_road_from_table(table: _Table, ds_m: float, smooth_window_m: float | None, name: str | None) -> Road:
    if "distance_m" not in table.columns and "time_s" in table.columns:
        raise RoadDataError(f"{table.path}: column 'distance_m' is missing (found: "
                            f"{', '.join(table.columns)}; a drive cycle with time_s needs speed_mps and "
                            f"load_drive_cycle_csv)")
    table.require(["distance_m"])
    column = _value_column(table)
    limit_column = _speed_limit_column(table)
    distance = table.numeric("distance_m")
    values = table.numeric(column)
    limits = None if limit_column is None else table.speed_limits(limit_column)
    kind = "elevation" if column == _ELEVATION_COLUMN else "grade"
    if kind == "grade":
        values = values * _GRADE_COLUMNS[column]
    road = _road_from_samples(table.path, distance, values, kind, ds_m, smooth_window_m, name,
                              labels=[f"row {n}" for n in table.lines])
    if limits is None:
        return road
    # After the profile's checks: the distances are known to be non-decreasing and to span the grid.
    return _with_segment_fields(road, speed_limit_mps=_posted(resample_speed_limit(distance, limits, ds_m,
                                                                                   road.n_segments)))


def write_csv_road(road: Road, path: str | Path, column: str = "grade_percent") -> Path:
    """Write ``road`` as a CSV that :func:`load_csv_road` reads back to the same road.

    Parameters
    ----------
    road : the road
    path : output file
    column : ``grade_percent``, ``grade`` or ``elevation_m``. Grades are written at the grid points
        (segment starts, plus the end point repeating the last grade, which closes the profile); elevation
        at the grid points (read back with ``smooth_window_m=0`` to get the same grades).

    Notes
    -----
    A road with speed limits gets a ``speed_limit_mps`` column too, written like the grades (each
    segment's limit at its start, ``inf`` where none is posted), which reads back to the same limits. The
    curvature is not written: a CSV has no positions to take it from.
    """
    path = Path(path)
    s = road.positions_m
    if column == _ELEVATION_COLUMN:
        values = road.elevation_m
    elif column in _GRADE_COLUMNS:
        values = np.append(road.grade, road.grade[-1]) / _GRADE_COLUMNS[column]
    else:
        raise ValueError(f"column must be elevation_m, grade_percent or grade, got {column!r}")
    header = ["distance_m", column]
    rows = [[f"{a:.6f}", repr(float(b))] for a, b in zip(s, values, strict=True)]
    if road.speed_limit_mps is not None:
        header.append("speed_limit_mps")
        limits = np.append(road.speed_limit_mps, road.speed_limit_mps[-1])
        for row, limit in zip(rows, limits, strict=True):
            row.append(repr(float(limit)))
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(rows)
    return path


# ---------------------------------------------------------------------------------------------------
# Drive cycles
# ---------------------------------------------------------------------------------------------------

def load_drive_cycle_csv(path: str | Path, ds_m: float = DEFAULT_DS_M, smooth_window_m: float | None = None,
                         name: str | None = None) -> Road:
    """The road of a drive cycle CSV: ``time_s`` [s], ``speed_mps`` [m/s] and ``grade_percent`` [%],
    ``grade`` [rise/run] or ``elevation_m`` [m].

    Notes
    -----
    Distance is the trapezoidal integral of speed over time,
    ``s_i = s_{i-1} + (t_i - t_{i-1}) (v_i + v_{i-1}) / 2``. Samples at which the vehicle has not moved
    (stops, repeated times) share a distance and are merged into their mean. Time must not decrease and
    speed must not be negative.

    Raises
    ------
    RoadDataError
        As :func:`load_csv_road`, and for decreasing time or negative speed.
    """
    path = Path(path)
    if not path.is_file():
        raise RoadDataError(f"{path}: no such file")
    return _drive_cycle_from_table(_read_csv(path), ds_m, smooth_window_m, name)


def _drive_cycle_from_table(table: _Table, ds_m: float, smooth_window_m: float | None,
                            name: str | None) -> Road:
    table.require(["time_s", "speed_mps"])
    column = _value_column(table)
    t = table.numeric("time_s")
    v = table.numeric("speed_mps")
    values = table.numeric(column)
    if t.size and np.any(np.diff(t) < 0):
        i = int(np.flatnonzero(np.diff(t) < 0)[0]) + 1
        raise RoadDataError(f"{table.path}: row {table.lines[i]}: time_s decreases "
                            f"({t[i - 1]:g} -> {t[i]:g} s)")
    if np.any(v < 0):
        i = int(np.flatnonzero(v < 0)[0])
        raise RoadDataError(f"{table.path}: row {table.lines[i]}: speed_mps is negative ({v[i]:g} m/s)")
    distance = np.concatenate([[0.0], np.cumsum(np.diff(t) * 0.5 * (v[1:] + v[:-1]))]) if t.size else t
    kind = "elevation" if column == _ELEVATION_COLUMN else "grade"
    if kind == "grade":
        values = values * _GRADE_COLUMNS[column]
    return _road_from_samples(table.path, distance, values, kind, ds_m, smooth_window_m, name,
                              labels=[f"row {n}" for n in table.lines], warn_repeats=False)


# ---------------------------------------------------------------------------------------------------
# GPX
# ---------------------------------------------------------------------------------------------------

def load_gpx_road(path: str | Path, ds_m: float = DEFAULT_DS_M, smooth_window_m: float | None = None,
                  name: str | None = None, curvature_window_m: float = DEFAULT_CURVATURE_WINDOW_M) -> Road:
    """A road from the elevation, positions and speed-limit tags of a GPX file's points.

    The points are those of all tracks and their segments in file order; a file without track points
    falls back to its routes, then its waypoints. Distance is the horizontal great-circle (haversine,
    :func:`gpxpy.geo.haversine_distance`) distance between consecutive points; elevation is smoothed
    like any elevation input (:func:`grade_from_elevation`).

    Parameters
    ----------
    path : GPX file
    ds_m : position step [m]
    smooth_window_m : smoothing window of the elevation [m] (see :func:`load_road`)
    name : road name (default: the file stem)
    curvature_window_m : centred window [m] over which the heading change gives the curvature
        (:data:`~ecocruise.model.DEFAULT_CURVATURE_WINDOW_M`, 90 m; widen it for a noisy recorded track)

    Notes
    -----
    The road's ``curvature_per_m`` comes from the points' positions on a plane around the first point
    (:func:`~ecocruise.model.curvature_from_positions`). Its ``speed_limit_mps`` comes from
    the points' extension elements, nested or not, in any namespace: ``speed_limit_mps`` [m/s],
    ``speed_limit_kmh`` [km/h] or OSM's ``maxspeed`` (km/h, or ``"NN mph"``; a value that is no number,
    such as ``none`` or ``signals``, posts no limit). A point's limit holds forward to the next point that
    carries one, and each segment gets the lowest limit within it; the road has limits only if some point
    carries one.

    Raises
    ------
    RoadDataError
        For an unreadable or invalid GPX, no points, a point without elevation, a speed limit that is no
        number, negative or below :data:`~ecocruise.model.MIN_SPEED_LIMIT_MPS` (naming the point), and the
        profile checks of :func:`load_csv_road`.
    """
    import gpxpy
    import gpxpy.geo

    path = Path(path)
    if not path.is_file():
        raise RoadDataError(f"{path}: no such file")
    try:
        with path.open(encoding="utf-8") as fh:
            gpx = gpxpy.parse(fh)
    except Exception as exc:  # gpxpy raises GPXXMLSyntaxException, GPXException, XML and decode errors
        raise RoadDataError(f"{path}: not a valid GPX file ({type(exc).__name__}: {exc})") from None
    points: list = []
    labels: list[str] = []
    for ti, track in enumerate(gpx.tracks, 1):
        for si, seg in enumerate(track.segments, 1):
            points += seg.points
            labels += [f"track {ti} segment {si} point {pi}" for pi in range(1, len(seg.points) + 1)]
    if not points:
        for ri, route in enumerate(gpx.routes, 1):
            points += route.points
            labels += [f"route {ri} point {pi}" for pi in range(1, len(route.points) + 1)]
    if not points:
        points = list(gpx.waypoints)
        labels = [f"waypoint {pi}" for pi in range(1, len(points) + 1)]
    if not points:
        raise RoadDataError(f"{path}: no track, route or waypoint points")
    for p, label in zip(points, labels, strict=True):
        if p.elevation is None:
            raise RoadDataError(f"{path}: {label} has no elevation (a road profile needs <ele> on every "
                                f"point)")
    if not (np.isfinite(curvature_window_m) and curvature_window_m >= 0):
        raise RoadDataError(f"{path}: curvature window must be >= 0 m, got {curvature_window_m}")
    limits = _gpx_speed_limits(path, points, labels)
    elevation = np.array([p.elevation for p in points], dtype=float)
    step = [gpxpy.geo.haversine_distance(a.latitude, a.longitude, b.latitude, b.longitude)
            for a, b in zip(points[:-1], points[1:], strict=True)]
    distance = np.concatenate([[0.0], np.cumsum(step)])
    road = _road_from_samples(path, distance, elevation, "elevation", ds_m, smooth_window_m, name, labels)
    x, y = local_plane_m([p.latitude for p in points], [p.longitude for p in points])
    curvature = curvature_from_positions(distance, x, y, ds_m, road.n_segments, curvature_window_m)
    speed_limit = None if limits is None else _posted(resample_speed_limit(distance, limits, ds_m,
                                                                           road.n_segments))
    return _with_segment_fields(road, speed_limit_mps=speed_limit, curvature_per_m=curvature)


def _gpx_speed_limits(path: Path, points: Sequence, labels: Sequence[str]) -> np.ndarray | None:
    """The speed limit in force at each point [m/s], each held forward to the next point that carries one
    (``inf`` before the first); None when no point carries one."""
    limits = np.full(len(points), np.inf)
    carried = False
    current = np.inf
    for i, (point, label) in enumerate(zip(points, labels, strict=True)):
        try:
            limit = extension_speed_limit(getattr(point, "extensions", None) or ())
        except ValueError as exc:
            raise RoadDataError(f"{path}: {label}: {exc}") from None
        if limit is not None:
            carried = True
            current = limit
        limits[i] = current
    return limits if carried else None


# ---------------------------------------------------------------------------------------------------
# Profile processing
# ---------------------------------------------------------------------------------------------------

def _check_ds(ds_m: float, what: object) -> None:
    if not np.isfinite(ds_m) or ds_m <= 0:
        raise RoadDataError(f"{what}: ds_m must be a positive number of metres, got {ds_m}")


def _check_window(window_m: float | None, what: object) -> None:
    if window_m is not None and (not np.isfinite(window_m) or window_m < 0):
        raise RoadDataError(f"{what}: smoothing window must be >= 0 m, got {window_m}")


def _grid_size(length_m: float, ds_m: float) -> int:
    """Whole segments in ``length_m`` (a length within 1e-9 ds of a multiple counts as that multiple)."""
    return int(np.floor(length_m / ds_m + 1e-9))


def _as_profile(distance_m: ArrayLike, values: ArrayLike, ds_m: float) -> tuple[np.ndarray, np.ndarray]:
    d = np.asarray(distance_m, dtype=float).ravel()
    x = np.asarray(values, dtype=float).ravel()
    if d.shape != x.shape:
        raise ValueError(f"distance and values differ in length ({d.size} vs {x.size})")
    if d.size < 2:
        raise ValueError(f"a profile needs at least two points, got {d.size}")
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(x))):
        raise ValueError("distance and values must be finite")
    if np.any(np.diff(d) <= 0):
        raise ValueError("distance must be strictly increasing")
    if not np.isfinite(ds_m) or ds_m <= 0:
        raise ValueError(f"ds_m must be positive, got {ds_m}")
    if _grid_size(d[-1] - d[0], ds_m) < 1:
        raise ValueError(f"profile of {d[-1] - d[0]:g} m is shorter than one segment of {ds_m:g} m")
    return d, x


def resample_grade(distance_m: ArrayLike, grade: ArrayLike, ds_m: float) -> np.ndarray:
    """Grade samples onto the segments of a uniform grid, by exact length-weighted averaging.

    Parameters
    ----------
    distance_m : sample distances [m], strictly increasing; the grid starts at ``distance_m[0]``
    grade : grade at each sample [rise/run]; ``grade[i]`` holds on ``[distance_m[i], distance_m[i+1])``
        (the last value closes the profile and is not used)
    ds_m : grid step [m]

    Returns
    -------
    grade of each of the ``floor((distance_m[-1] - distance_m[0]) / ds_m)`` segments [rise/run]

    Notes
    -----
    With ``H(s)`` the exact (piecewise-linear) elevation of the piecewise-constant input,
    ``grade_k = (H(s_{k+1}) - H(s_k)) / ds``: the elevation at every grid point equals the input's, so the
    total elevation change over the grid is preserved exactly.
    """
    d, g = _as_profile(distance_m, grade, ds_m)
    n = _grid_size(d[-1] - d[0], ds_m)
    steps = np.diff(d)
    if np.allclose(steps, ds_m, rtol=0.0, atol=1e-9 * ds_m):
        return g[:n].copy()  # already on the grid: take the values as they are, without rounding noise
    h = np.concatenate([[0.0], np.cumsum(g[:-1] * steps)])
    s = d[0] + np.arange(n + 1) * ds_m
    return np.diff(np.interp(s, d, h)) / ds_m


def smooth_elevation(elevation_m: ArrayLike, ds_m: float, window_m: float) -> np.ndarray:
    """Zero-phase Gaussian smoothing of an elevation profile on a uniform grid.

    Parameters
    ----------
    elevation_m : elevation at the grid points [m]
    ds_m : grid step [m]
    window_m : window [m]; the Gaussian's standard deviation is ``window_m / 4`` (95 % of the weight lies
        within the window) and it is truncated at +-4 sigma. ``0`` returns a copy.

    Notes
    -----
    The ends are padded by point reflection (``h(s0 - x) = 2 h(s0) - h(s0 + x)``). With a symmetric kernel
    that keeps the end elevations exactly (on a profile longer than the kernel's half-width, 4 sigma), so
    the total elevation change is preserved, and a constant grade is kept up to the ends; a grade that
    changes within half a window of an end is averaged with its mirror image there (on a 3-km sinusoid
    with the default window, up to about 13 % of the peak grade at an end, 2 % inside).
    """
    h = np.asarray(elevation_m, dtype=float)
    if not np.isfinite(window_m) or window_m < 0:
        raise ValueError(f"smoothing window must be >= 0 m, got {window_m}")
    sigma = window_m / 4.0 / ds_m  # in samples
    if sigma < 0.25:  # the kernel would be a delta function on this grid
        return h.copy()
    pad = int(np.ceil(4.0 * sigma)) + 1
    padded = np.pad(h, pad, mode="reflect", reflect_type="odd")
    return gaussian_filter1d(padded, sigma, mode="nearest", truncate=4.0)[pad:-pad]


def grade_from_elevation(distance_m: ArrayLike, elevation_m: ArrayLike, ds_m: float,
                         smooth_window_m: float | None = None) -> tuple[np.ndarray, float]:
    """Grade of each grid segment from elevation samples.

    Parameters
    ----------
    distance_m : sample distances [m], strictly increasing; the grid starts at ``distance_m[0]``
    elevation_m : elevation at each sample [m]
    ds_m : grid step [m]
    smooth_window_m : smoothing window [m] (:func:`smooth_elevation`); ``None`` takes
        :data:`DEFAULT_SMOOTH_WINDOW_M`, ``0`` does not smooth

    Returns
    -------
    grade : grade of each of the ``floor(length / ds)`` segments [rise/run]
    elevation0_m : smoothed elevation at the start of the grid [m]

    Notes
    -----
    Elevation is interpolated linearly to the grid points ``s_k``, smoothed, and
    ``grade_k = (h_{k+1} - h_k) / ds``, so the road's elevation at the grid points is the smoothed profile.
    """
    d, h = _as_profile(distance_m, elevation_m, ds_m)
    window = DEFAULT_SMOOTH_WINDOW_M if smooth_window_m is None else float(smooth_window_m)
    n = _grid_size(d[-1] - d[0], ds_m)
    s = d[0] + np.arange(n + 1) * ds_m
    hs = smooth_elevation(np.interp(s, d, h), ds_m, window)
    return np.diff(hs) / ds_m, float(hs[0])


def _merge_repeats(distance: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Samples at the same distance (distance must be non-decreasing) replaced by one with their mean."""
    new = np.concatenate([[True], np.diff(distance) > 0])
    if new.all():
        return distance, values
    group = np.cumsum(new) - 1
    mean = np.bincount(group, weights=values) / np.bincount(group)
    return distance[new], mean


def _road_from_samples(path: Path | str, distance: np.ndarray, values: np.ndarray, kind: str, ds_m: float,
                       smooth_window_m: float | None, name: str | None, labels: Sequence[str],
                       warn_repeats: bool = True) -> Road:
    """Validate samples read from ``path`` and build the road (``kind``: 'grade' or 'elevation').

    Samples at the same distance are averaged; for a profile file that is a :class:`RoadDataWarning` (a drive
    cycle's stops repeat distances by nature, so ``warn_repeats=False`` there).
    """
    path = Path(path)
    _check_ds(ds_m, path)
    _check_window(smooth_window_m, path)
    if distance.size < 2:
        raise RoadDataError(f"{path}: {distance.size} data point(s); a road profile needs at least two")
    back = np.flatnonzero(np.diff(distance) < 0)
    if back.size:
        i = int(back[0]) + 1
        raise RoadDataError(f"{path}: {labels[i]}: distance decreases "
                            f"({distance[i - 1]:g} -> {distance[i]:g} m)")
    repeats = np.flatnonzero(np.diff(distance) == 0)
    first_repeat = (labels[int(repeats[0]) + 1], float(distance[int(repeats[0]) + 1])) if repeats.size else None
    distance, values = _merge_repeats(distance, values)
    if distance.size < 2:
        raise RoadDataError(f"{path}: all points lie at the same distance; a road profile needs at least two")
    if first_repeat is not None and warn_repeats:
        # After the checks above, so that a file that is refused gets its one error line and no warning.
        warnings.warn(f"{path}: {repeats.size} point(s) repeat the distance of the point before (first at "
                      f"{first_repeat[0]}, {first_repeat[1]:g} m); their {kind} values were averaged",
                      RoadDataWarning, stacklevel=3)
    length = distance[-1] - distance[0]
    if _grid_size(length, ds_m) < 1:
        raise RoadDataError(f"{path}: road of {length:g} m is shorter than one segment of {ds_m:g} m")
    if kind == "elevation":
        grade, h0 = grade_from_elevation(distance, values, ds_m, smooth_window_m)
    else:
        grade = resample_grade(distance, values, ds_m)
        h0 = 0.0
        if smooth_window_m:
            s = np.arange(grade.size + 1) * ds_m
            grade, h0 = grade_from_elevation(s, np.concatenate([[0.0], np.cumsum(grade * ds_m)]), ds_m,
                                             smooth_window_m)
    return _make_road(path, grade, h0, ds_m, name or path.stem, source=str(path))


def _make_road(path: Path | str, grade: np.ndarray, h0: float, ds_m: float, name: str, source: str) -> Road:
    """Check the processed grade against the limits and build the road."""
    k = int(np.argmax(np.abs(grade)))
    peak = abs(float(grade[k]))
    where = f"{100 * grade[k]:+.1f} % at {k * ds_m:.0f} m"
    if peak > GRADE_ERROR_LIMIT:
        raise RoadDataError(f"{path}: grade reaches {where}, beyond +-{100 * GRADE_ERROR_LIMIT:g} % "
                            f"(percent in a 'grade' column, or elevation needing a wider smoothing window?)")
    if peak > GRADE_WARN_LIMIT:
        warnings.warn(f"{path}: grade reaches {where}, steeper than +-{100 * GRADE_WARN_LIMIT:g} % "
                      f"(the paper targets moderate grades without gear shifts)", RoadDataWarning,
                      stacklevel=4)
    return Road(name=name, ds_m=float(ds_m), grade=grade, elevation0_m=h0, source=source)


def _posted(limit_mps: np.ndarray) -> np.ndarray | None:
    """Segment limits as a road carries them: None where no segment has a posted limit."""
    return limit_mps if np.isfinite(limit_mps).any() else None


def _with_segment_fields(road: Road, speed_limit_mps: np.ndarray | None = None,
                         curvature_per_m: np.ndarray | None = None) -> Road:
    """``road`` with these per-segment speed limits and curvature (None keeps what it has)."""
    return Road(name=road.name, ds_m=road.ds_m, grade=road.grade, elevation0_m=road.elevation0_m,
                source=road.source,
                speed_limit_mps=road.speed_limit_mps if speed_limit_mps is None else speed_limit_mps,
                curvature_per_m=road.curvature_per_m if curvature_per_m is None else curvature_per_m)


def _renamed(road: Road, name: str | None = None, source: str | None = None) -> Road:
    return Road(name=name or road.name, ds_m=road.ds_m, grade=road.grade, elevation0_m=road.elevation0_m,
                source=road.source if source is None else source, speed_limit_mps=road.speed_limit_mps,
                curvature_per_m=road.curvature_per_m)


def check_preview(road: Road, n_steps: int, source: str | Path | None = None) -> None:
    """Raise :class:`RoadDataError` naming ``source`` (default: the road's source or name) if ``road`` is
    shorter than a preview of ``n_steps`` segments (:meth:`Road.require_preview`)."""
    try:
        road.require_preview(n_steps)
    except ValueError as exc:
        raise RoadDataError(f"{source or road.source or road.name}: {exc}") from None
