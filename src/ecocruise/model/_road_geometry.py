"""Posted speed limits and horizontal curvature of road files, on the road's ``ds`` grid.

Speed limits
    A limit read at a sample (a CSV row, a GPX point) holds forward from that sample's distance to the next
    sample's, like a grade sample; the last sample only closes the profile. :func:`resample_speed_limit` puts
    them on the segments *conservatively*: each segment gets the lowest limit in force anywhere within it,
    so a reduction that starts inside a segment already binds at that segment's start (a controller that
    keeps to the segment's limit never exceeds a posted limit). ``inf`` is "no limit posted".

Curvature
    :func:`curvature_from_positions` takes the horizontal positions of a track (metres in a local plane,
    :func:`local_plane_m`), interpolates them at the grid points by distance, takes the heading of each
    segment and, for each segment, the unwrapped heading change across a centred window divided by the
    window's length. Differencing GPS positions point to point is useless for curvature: 1 m of position
    error over a 30 m segment is 0.03 rad of heading, which on its own reads as a 1-km radius; the window
    (:data:`DEFAULT_CURVATURE_WINDOW_M`) averages it down, at the cost of spreading curves shorter than the
    window over the window.

The readers (:mod:`ecocruise.model._roads_io`) add the file and row to the one-line messages raised here.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ._road import MIN_SPEED_LIMIT_MPS
from ._units import kmh_to_mps, mph_to_mps

__all__ = [
    "SPEED_LIMIT_COLUMNS",
    "DEFAULT_CURVATURE_WINDOW_M",
    "STRAIGHT_CURVATURE_PER_M",
    "parse_speed_limit",
    "parse_maxspeed",
    "extension_speed_limit",
    "resample_speed_limit",
    "local_plane_m",
    "curvature_from_positions",
]

#: Speed-limit column or GPX tag -> its unit as written in messages. A file gives at most one of them.
SPEED_LIMIT_COLUMNS: dict[str, str] = {"speed_limit_mps": "m/s", "speed_limit_kmh": "km/h",
                                       "speed_limit_mph": "mph"}
#: Centred window [m] over which the heading change of a GPX track is measured. Three 30 m segments: 1 m
#: (rms) of independent position noise on the grid points then reads as 3.7e-4 1/m rms, a radius of 2.7 km
#: (73 m/s at 2 m/s^2; 99.7 % of segments stay above 42 m/s), where the heading change from one segment to
#: the next would read seven times that. A curve shorter than the window is read with its turn angle over the
#: window; the arcs of highways (radii of 250 m and more, turning over 100 m and more) keep their own curvature.
DEFAULT_CURVATURE_WINDOW_M = 90.0
#: Curvature [1/m] below which a track counts as straight (radius above 10 km; its curve speed at 0.5 m/s^2
#: would be 70 m/s). It keeps the projection's own bending (about 2e-7 1/m) and rounding out of the speed cap.
STRAIGHT_CURVATURE_PER_M = 1.0e-4

_TO_MPS = {"m/s": lambda v: v, "km/h": kmh_to_mps, "mph": mph_to_mps}
_NO_LIMIT = {"", "inf", "+inf", "infinity", "none"}
#: An OSM maxspeed value: a number, km/h unless a unit follows (https://wiki.openstreetmap.org/wiki/Key:maxspeed).
_MAXSPEED = re.compile(r"^\s*(\d+(?:\.\d*)?)\s*(mph|km/h|kmh|kph)?\s*$", re.IGNORECASE)
#: gpxpy's sphere: the haversine distances of a track are measured on it, so the plane is laid out on it too.
_EARTH_RADIUS_M = 6_378_137.0


# ---------------------------------------------------------------------------------------------------
# Speed limits
# ---------------------------------------------------------------------------------------------------

def _checked_limit(value: float, unit: str) -> float:
    """``value`` [``unit``] in m/s, or ValueError with the problem (negative, NaN, below the lowest limit)."""
    if math.isnan(value):
        raise ValueError("speed limit is NaN (write a number, or leave it empty, inf or none for no limit)")
    if value < 0:
        raise ValueError(f"speed limit {value:g} {unit} is negative")
    mps = float(_TO_MPS[unit](value))
    if mps < MIN_SPEED_LIMIT_MPS:
        shown = f"{value:g} {unit}" if unit == "m/s" else f"{value:g} {unit} ({mps:.3g} m/s)"
        raise ValueError(f"speed limit {shown} is below {MIN_SPEED_LIMIT_MPS:g} m/s (the lowest a road may carry)")
    return mps


def parse_speed_limit(text: str, unit: str = "m/s") -> float:
    """A speed limit written as ``text`` in ``unit`` (``m/s``, ``km/h`` or ``mph``), in m/s.

    An empty cell, ``inf`` or ``none`` is no limit (``inf``).

    Raises
    ------
    ValueError
        With a one-line description of the problem: not a number, NaN, negative, or below
        :data:`~ecocruise.model.MIN_SPEED_LIMIT_MPS` after conversion.
    """
    cell = text.strip()
    if cell.lower() in _NO_LIMIT:
        return math.inf
    try:
        value = float(cell)
    except ValueError:
        raise ValueError(f"speed limit {cell!r} is not a number (write a limit in {unit}, or leave it empty, "
                         f"inf or none for no limit)") from None
    return _checked_limit(value, unit)


def parse_maxspeed(text: str) -> float:
    """An OpenStreetMap ``maxspeed`` value in m/s: ``"80"`` (km/h), ``"50 mph"``, ``"80 km/h"``.

    Several values separated by ``;`` (lanes, conditions) give the lowest. A value that is no number
    (``none``, ``signals``, ``walk``, ``RU:urban``) posts no limit we can use: ``inf``.

    Raises
    ------
    ValueError
        For a number below :data:`~ecocruise.model.MIN_SPEED_LIMIT_MPS` after conversion.
    """
    best = math.inf
    for part in text.split(";"):
        m = _MAXSPEED.match(part)
        if m is None:
            continue
        unit = "mph" if (m.group(2) or "").lower() == "mph" else "km/h"
        best = min(best, _checked_limit(float(m.group(1)), unit))
    return best


def extension_speed_limit(elements: Iterable[Any]) -> float | None:
    """The speed limit [m/s] carried by a GPX point's extension elements, or None when none carries one.

    Every element is walked, nested ones too, and matched on its local tag name (any namespace, any case):
    ``speed_limit_mps`` [m/s], ``speed_limit_kmh`` [km/h] or OSM's ``maxspeed`` (:func:`parse_maxspeed`).
    Several tags give the lowest; a tag that posts no limit (``none``) gives ``inf``.

    Raises
    ------
    ValueError
        As :func:`parse_speed_limit` and :func:`parse_maxspeed`.
    """
    found: list[float] = []
    for root in elements:
        for el in root.iter():
            if not isinstance(el.tag, str):  # comments and processing instructions
                continue
            tag = el.tag.rsplit("}", 1)[-1].lower()
            text = el.text or ""
            if tag == "maxspeed":
                found.append(parse_maxspeed(text))
            elif tag in ("speed_limit_mps", "speed_limit_kmh"):
                found.append(parse_speed_limit(text, SPEED_LIMIT_COLUMNS[tag]))
    return min(found) if found else None


def resample_speed_limit(distance_m: ArrayLike, limit_mps: ArrayLike, ds_m: float, n_segments: int) -> np.ndarray:
    """Speed limits held forward from their samples onto ``n_segments`` segments, the lowest in each.

    Parameters
    ----------
    distance_m : sample distances [m], non-decreasing; the grid starts at ``distance_m[0]``
    limit_mps : limit at each sample [m/s] (``inf``: none); ``limit_mps[i]`` holds on
        ``[distance_m[i], distance_m[i+1])`` (the last value closes the profile and is not used)
    ds_m : grid step [m]
    n_segments : segments of the grid

    Returns
    -------
    limit of each segment [m/s]: the lowest in force anywhere within it (``inf`` where none is)

    Notes
    -----
    A limit that starts or ends within ``1e-9 ds`` of a grid point counts as starting or ending on it (a
    file written at the grid points reads back unchanged). Samples that repeat a distance hold over no
    length, but still count in the segment where they lie: the conservative reading of a limit that changes
    twice at one place.
    """
    d = np.asarray(distance_m, dtype=float).ravel()
    lim = np.asarray(limit_mps, dtype=float).ravel()
    if d.shape != lim.shape or d.size < 2:
        raise ValueError(f"need as many distances as limits, at least two (got {d.size} and {lim.size})")
    out = np.full(int(n_segments), np.inf)
    if n_segments < 1:
        return out
    rel = (d - d[0]) / ds_m
    first = np.floor(rel[:-1] + 1e-9).astype(int)  # segment holding the start of each sample's stretch
    last = np.ceil(rel[1:] - 1e-9).astype(int) - 1  # last segment starting before the stretch ends
    last = np.maximum(last, first)  # a stretch of no length lies in its start's segment
    keep = first < n_segments
    first, last, values = first[keep], np.minimum(last[keep], n_segments - 1), lim[:-1][keep]
    counts = last - first + 1
    offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    np.minimum.at(out, np.repeat(first, counts) + offsets, np.repeat(values, counts))
    return out


# ---------------------------------------------------------------------------------------------------
# Curvature
# ---------------------------------------------------------------------------------------------------

def local_plane_m(latitude_deg: ArrayLike, longitude_deg: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """East and north positions [m] of points on an equirectangular plane around the first point.

    Notes
    -----
    Distances on it are true along the first point's parallel and every meridian, and off by the ratio of
    the latitudes' cosines elsewhere: a fraction of a percent over a road's north-south extent of tens of km.
    That scale changes slowly, so it bends a straight road by about ``tan(lat) / R_earth`` (2e-7 1/m at
    45 degrees), far below :data:`STRAIGHT_CURVATURE_PER_M`. The sphere is gpxpy's (6378137 m), on which the
    track's distances are measured.
    """
    lat = np.radians(np.asarray(latitude_deg, dtype=float).ravel())
    lon = np.radians(np.asarray(longitude_deg, dtype=float).ravel())
    # Longitude differences wrapped to (-pi, pi], so that a track across the antimeridian stays continuous.
    dlon = np.angle(np.exp(1j * (lon - lon[0])))
    return _EARTH_RADIUS_M * np.cos(lat[0]) * dlon, _EARTH_RADIUS_M * (lat - lat[0])


def curvature_from_positions(distance_m: ArrayLike, x_m: ArrayLike, y_m: ArrayLike, ds_m: float,
                             n_segments: int, window_m: float = DEFAULT_CURVATURE_WINDOW_M) -> np.ndarray:
    """Horizontal curvature of each grid segment [1/m] from a track's plane positions.

    Parameters
    ----------
    distance_m : distance of each track point along the track [m], non-decreasing (points at a repeated
        distance are averaged); the grid starts at ``distance_m[0]``
    x_m, y_m : plane positions of the points [m] (:func:`local_plane_m`)
    ds_m : grid step [m]
    n_segments : segments of the grid (``floor(length / ds)``)
    window_m : centred window [m] over which the heading change is taken (at least two segments are used)

    Returns
    -------
    curvature of each segment [1/m], >= 0; 0 on a straight (below :data:`STRAIGHT_CURVATURE_PER_M`) and on
    a one-segment road

    Notes
    -----
    The positions are interpolated linearly in distance at the grid points; segment ``k``'s heading
    ``theta_k`` (unwrapped) belongs to its midpoint ``c_k``. With ``theta(s)`` linear between midpoints,
    ``kappa_k = |theta(c_k + w/2) - theta(c_k - w/2)| / w``: the mean curvature over the window, exact
    (``1/R``) inside a circular arc longer than the window. Near the road's ends the window is cut to the
    midpoints there and the change divided by what is left of it.
    """
    if not (np.isfinite(window_m) and window_m >= 0):
        raise ValueError(f"curvature window must be >= 0 m, got {window_m}")
    n = int(n_segments)
    if n < 2:
        return np.zeros(max(n, 0))
    d = np.asarray(distance_m, dtype=float).ravel()
    x = np.asarray(x_m, dtype=float).ravel()
    y = np.asarray(y_m, dtype=float).ravel()
    new = np.concatenate([[True], np.diff(d) > 0])
    if not new.all():
        group = np.cumsum(new) - 1
        count = np.bincount(group)
        d, x, y = d[new], np.bincount(group, weights=x) / count, np.bincount(group, weights=y) / count
    s = d[0] + np.arange(n + 1) * ds_m
    xs, ys = np.interp(s, d, x), np.interp(s, d, y)
    heading = np.unwrap(np.arctan2(np.diff(ys), np.diff(xs)))
    mid = (np.arange(n) + 0.5) * ds_m
    half = 0.5 * max(float(window_m), 2.0 * ds_m)
    lo = np.clip(mid - half, mid[0], mid[-1])
    hi = np.clip(mid + half, mid[0], mid[-1])
    kappa = np.abs(np.interp(hi, mid, heading) - np.interp(lo, mid, heading)) / (hi - lo)
    kappa[kappa < STRAIGHT_CURVATURE_PER_M] = 0.0
    return kappa
