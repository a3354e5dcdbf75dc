"""Tests of ecocruise.model: resampling, smoothing, CSV/GPX/drive-cycle loaders, validation, built-ins."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from pathlib import Path

import gpxpy
import gpxpy.geo
import gpxpy.gpx
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ecocruise.model import (
    BUILTIN_ROADS,
    DEFAULT_SMOOTH_WINDOW_M,
    SYNTHETIC_SPECS,
    Road,
    RoadDataError,
    RoadDataWarning,
    builtin_road,
    check_preview,
    grade_from_elevation,
    load_csv_road,
    load_drive_cycle_csv,
    load_gpx_road,
    load_road,
    resample_grade,
    smooth_elevation,
    write_csv_road,
)

SHARED_ROADS = Path(__file__).resolve().parents[2] / "shared" / "roads"
#: Mean Earth radius [m] (IUGG), the reference the GPX test points are laid out with.
EARTH_MEAN_RADIUS_M = 6_371_008.8


def shared_file(name: str) -> Path:
    path = SHARED_ROADS / name
    if not path.is_file():
        pytest.skip(f"shared road data {path} not available (checkout without ../shared/roads)")
    return path


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def exact_elevation(d: np.ndarray, g: np.ndarray, x: float) -> float:
    """Elevation change from d[0] to x of grade g[i] held on [d[i], d[i+1]) (plain loop, the reference)."""
    total = 0.0
    for i in range(len(d) - 1):
        lo, hi = d[i], min(d[i + 1], x)
        if hi > lo:
            total += g[i] * (hi - lo)
    return total


# -- resample_grade -------------------------------------------------------------------------------------

def test_resample_grade_small_case_by_hand() -> None:
    g = resample_grade([0.0, 45.0, 90.0], [0.02, 0.04, 0.9], 30.0)  # the last value only closes the profile
    np.testing.assert_allclose(g, [0.02, 0.03, 0.04], rtol=0, atol=1e-15)


def test_resample_grade_drops_the_partial_last_segment_and_keeps_the_offset() -> None:
    g = resample_grade([1000.0, 1050.0, 1075.0], [0.01, -0.01, 0.0], 30.0)
    np.testing.assert_allclose(g, [0.01, (20 * 0.01 - 10 * 0.01) / 30], rtol=0, atol=1e-15)


def test_resample_grade_on_the_grid_is_unchanged() -> None:
    d = np.arange(11) * 30.0
    g = np.linspace(-0.03, 0.04, 11)
    np.testing.assert_array_equal(resample_grade(d, g, 30.0), g[:10])


@settings(max_examples=150, deadline=None)
@given(steps=st.lists(st.floats(0.5, 200.0), min_size=1, max_size=60),
       grades=st.lists(st.floats(-0.12, 0.12), min_size=61, max_size=61),
       ds=st.floats(5.0, 100.0), d0=st.floats(-1000.0, 1000.0))
def test_resample_grade_preserves_elevation_at_every_grid_point(steps: list[float], grades: list[float],
                                                                ds: float, d0: float) -> None:
    """Property: the resampled road's elevation equals the exact integral of the input at all grid points,
    and over a profile whose length is a whole number of segments the total elevation change is exact."""
    d = d0 + np.concatenate([[0.0], np.cumsum(steps)])
    assume(d[-1] - d[0] >= ds)
    g_in = np.array(grades[: d.size])
    g = resample_grade(d, g_in, ds)
    n = int(np.floor((d[-1] - d[0]) / ds + 1e-9))
    assert g.size == n
    h = np.concatenate([[0.0], np.cumsum(g * ds)])
    scale = float(np.sum(np.abs(g_in[:-1]) * np.diff(d))) + 1e-12
    for k in range(0, n + 1, max(1, n // 7)):
        assert h[k] == pytest.approx(exact_elevation(d, g_in, d[0] + k * ds), abs=1e-9 * scale + 1e-12)
    # close the profile on a whole number of segments: the total elevation change is then exact
    d_closed = np.append(d, d[0] + (n + 1) * ds)
    g_closed = np.append(g_in, 0.0)
    g2 = resample_grade(d_closed, g_closed, ds)
    total = float(np.sum(g_closed[:-1] * np.diff(d_closed)))
    assert g2.size == n + 1
    assert float(np.sum(g2) * ds) == pytest.approx(total, abs=1e-9 * scale + 1e-12)


def test_resample_grade_rejects_bad_arrays() -> None:
    with pytest.raises(ValueError, match="strictly increasing"):
        resample_grade([0.0, 50.0, 50.0], [0.0, 0.0, 0.0], 30.0)
    with pytest.raises(ValueError, match="shorter than one segment"):
        resample_grade([0.0, 20.0], [0.0, 0.0], 30.0)
    with pytest.raises(ValueError, match="differ in length"):
        resample_grade([0.0, 50.0], [0.0], 30.0)


# -- grade_from_elevation and smoothing -------------------------------------------------------------------

A_M, L_M = 20.0, 3000.0  # sinusoidal hill: amplitude [m], wavelength [m]
PEAK = A_M * 2 * np.pi / L_M  # peak grade, 4.19 %


def sine_profile(phase: float = 0.0, length_m: float = 12_000.0) -> tuple[np.ndarray, np.ndarray]:
    s = np.arange(0.0, length_m + 1e-9, 10.0)
    return s, 500.0 + A_M * np.sin(2 * np.pi * s / L_M + phase)


def sine_grade(s: np.ndarray, phase: float = 0.0) -> np.ndarray:
    return PEAK * np.cos(2 * np.pi * s / L_M + phase)


def test_grade_from_elevation_without_smoothing_recovers_the_analytic_grade() -> None:
    s, h = sine_profile(phase=1.0)
    g, h0 = grade_from_elevation(s, h, 30.0, smooth_window_m=0.0)
    mid = (np.arange(g.size) + 0.5) * 30.0
    assert g.size == 400
    # the segment mean of cos differs from its midpoint value by (pi ds / L)^2 / 6 = 1.6e-4 relative
    np.testing.assert_allclose(g, sine_grade(mid, 1.0), rtol=0, atol=5e-4 * PEAK)
    assert h0 == pytest.approx(h[0], abs=1e-9)


@pytest.mark.parametrize("phase", [0.0, 1.0])
def test_default_smoothing_keeps_a_3km_hill(phase: float) -> None:
    s, h = sine_profile(phase)
    g, h0 = grade_from_elevation(s, h, 30.0)  # default window
    mid = (np.arange(g.size) + 0.5) * 30.0
    inner = (mid > DEFAULT_SMOOTH_WINDOW_M) & (mid < mid[-1] - DEFAULT_SMOOTH_WINDOW_M)
    true = sine_grade(mid, phase)
    # Gaussian, sigma = window / 4 = 100 m: a wavelength-L sinusoid is scaled by exp(-(2 pi sigma / L)^2 / 2)
    gain = math.exp(-0.5 * (2 * np.pi * DEFAULT_SMOOTH_WINDOW_M / 4 / L_M) ** 2)
    np.testing.assert_allclose(g[inner], gain * true[inner], rtol=0, atol=1e-3 * PEAK)
    np.testing.assert_allclose(g[inner], true[inner], rtol=0, atol=0.03 * PEAK)
    np.testing.assert_allclose(g, true, rtol=0, atol=0.15 * PEAK)  # ends: documented mirror blending
    assert h0 == pytest.approx(h[0], abs=1e-9)  # odd reflection keeps the end elevations


def test_smoothing_removes_barometric_quantization() -> None:
    """Elevation rounded to 0.18 m steps, like the I-70 record: raw grades are off by up to 0.6 %,
    smoothed ones by under 3 % of the peak grade inside the road."""
    s, h = sine_profile()
    hq = np.round(h / 0.18) * 0.18
    mid = (np.arange(400) + 0.5) * 30.0
    inner = (mid > 400) & (mid < mid[-1] - 400)
    raw, _ = grade_from_elevation(s, hq, 30.0, 0.0)
    smooth, _ = grade_from_elevation(s, hq, 30.0, None)
    assert np.max(np.abs(raw - sine_grade(mid))) > 0.1 * PEAK
    assert np.max(np.abs(smooth - sine_grade(mid))[inner]) < 0.03 * PEAK


@settings(max_examples=40, deadline=None)
@given(h=st.lists(st.floats(-100.0, 100.0), min_size=30, max_size=200), window=st.floats(0.0, 800.0))
def test_smoothing_keeps_end_elevations_and_constant_grades(h: list[float], window: float) -> None:
    """Property: on a profile longer than the kernel, smoothing keeps both end elevations (so the total
    elevation change) and leaves a straight line as it is."""
    ds = 30.0
    x = np.array(h)
    assume(len(x) * ds > window + 2 * ds)
    y = smooth_elevation(x, ds, window)
    assert y[0] == pytest.approx(x[0], abs=1e-9) and y[-1] == pytest.approx(x[-1], abs=1e-9)
    line = 3.0 + 0.04 * ds * np.arange(len(x))
    np.testing.assert_allclose(smooth_elevation(line, ds, window), line, rtol=0, atol=1e-9)


def test_smooth_elevation_rejects_negative_window() -> None:
    with pytest.raises(ValueError, match="window"):
        smooth_elevation(np.zeros(10), 30.0, -1.0)


# -- CSV loading ---------------------------------------------------------------------------------------------

def test_csv_grade_percent_road(tmp_path: Path) -> None:
    p = write(tmp_path / "hill.csv", "distance_m,grade_percent\n0,1\n45,3\n90,0\n")
    road = load_csv_road(p)
    np.testing.assert_allclose(road.grade, [0.01, 0.02, 0.03], rtol=0, atol=1e-15)
    assert road.name == "hill" and road.source == str(p) and road.ds_m == 30.0
    assert road.elevation0_m == 0.0
    assert load_csv_road(p, name="other").name == "other"


def test_csv_header_is_case_and_space_insensitive_extra_columns_ignored(tmp_path: Path) -> None:
    p = write(tmp_path / "x.csv", "# exported\n Distance_m , GRADE ,lat\n0,0.01,1\n\n30,0.02,2\n60,0,3\n")
    np.testing.assert_allclose(load_csv_road(p).grade, [0.01, 0.02], rtol=0, atol=1e-15)


def test_csv_elevation_road_and_repeated_distances_merged(tmp_path: Path) -> None:
    p = write(tmp_path / "elev.csv", "distance_m,elevation_m\n0,100\n30,101\n30,103\n60,102\n90,102\n")
    with pytest.warns(RoadDataWarning, match=r"1 point\(s\) repeat the distance .*row 4, 30 m.*averaged"):
        road = load_csv_road(p, smooth_window_m=0)
    np.testing.assert_allclose(road.elevation_m, [100, 102, 102, 102], rtol=0, atol=1e-12)
    np.testing.assert_allclose(road.grade, [2 / 30, 0.0, 0.0], rtol=0, atol=1e-12)


def test_csv_grade_on_the_grid_is_used_as_is_unless_smoothing_is_asked(tmp_path: Path) -> None:
    road = builtin_road("rp2")
    p = write_csv_road(road, tmp_path / "rp2.csv")
    back = load_csv_road(p)
    np.testing.assert_allclose(back.grade, road.grade, rtol=0, atol=1e-15)
    smoothed = load_csv_road(p, smooth_window_m=600.0)
    assert np.max(np.abs(smoothed.grade - road.grade)) > 1e-3
    assert np.max(np.abs(smoothed.grade)) < np.max(np.abs(road.grade))
    assert smoothed.elevation_m[-1] - smoothed.elevation_m[0] == pytest.approx(
        road.elevation_m[-1] - road.elevation_m[0], abs=1e-6)


def test_write_csv_road_round_trips_through_elevation(tmp_path: Path) -> None:
    road = builtin_road("rp1")
    back = load_csv_road(write_csv_road(road, tmp_path / "rp1.csv", "elevation_m"), smooth_window_m=0)
    np.testing.assert_allclose(back.grade, road.grade, rtol=0, atol=1e-9)
    assert back.elevation0_m == pytest.approx(road.elevation0_m, abs=1e-9)
    with pytest.raises(ValueError, match="column"):
        write_csv_road(road, tmp_path / "bad.csv", "slope")


def test_ds_changes_the_grid_not_the_profile(tmp_path: Path) -> None:
    road = builtin_road("rp1")
    p = write_csv_road(road, tmp_path / "rp1.csv")
    fine = load_csv_road(p, ds_m=10.0)
    assert fine.n_segments == 3 * road.n_segments
    np.testing.assert_allclose(fine.elevation_m[::3], road.elevation_m - road.elevation0_m, rtol=0, atol=1e-9)


# -- drive cycles --------------------------------------------------------------------------------------------

def test_drive_cycle_distance_is_trapezoidal_and_stops_are_merged(tmp_path: Path) -> None:
    """Speed ramps linearly (trapezoid integration is exact), stops for 10 s, ramps again; elevation is
    3 % of the distance travelled, so every grade is 3 % and the stop leaves no trace."""
    t = np.arange(0.0, 121.0)
    v = np.where(t <= 50, 0.4 * t, np.where(t <= 60, 0.0, 0.4 * (t - 60)))
    v[50] = 0.0  # the first ramp ends in a stop at t = 50
    s = np.concatenate([[0.0], np.cumsum(np.diff(t) * 0.5 * (v[1:] + v[:-1]))])
    rows = "\n".join(f"{a:g},{b:.6f},{0.03 * c:.9f}" for a, b, c in zip(t, v, s, strict=True))
    p = write(tmp_path / "cycle.csv", "time_s,speed_mps,elevation_m\n" + rows + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RoadDataWarning)  # a drive cycle's stops repeat distances by nature
        road = load_drive_cycle_csv(p, smooth_window_m=0)
    assert road.length_m == pytest.approx(np.floor(s[-1] / 30) * 30, abs=1e-9)
    np.testing.assert_allclose(road.grade, 0.03, rtol=0, atol=1e-6)
    assert load_road(p, smooth_window_m=0).n_segments == road.n_segments  # dispatch on the time_s column


def test_drive_cycle_with_grade_column(tmp_path: Path) -> None:
    p = write(tmp_path / "c.csv", "time_s,speed_mps,grade_percent\n0,10,2\n3,10,2\n6,10,-1\n9,10,-1\n")
    road = load_drive_cycle_csv(p)
    np.testing.assert_allclose(road.grade, [0.02, 0.02, -0.01], rtol=0, atol=1e-15)


# -- GPX -----------------------------------------------------------------------------------------------------

def gpx_along(direction: str, n_points: int, spacing_m: float,
              elevation: Callable[[float], float]) -> list[tuple[float, float, float]]:
    """Points ``spacing_m`` apart on a sphere of the mean Earth radius: along a meridian or the equator."""
    step_deg = math.degrees(spacing_m / EARTH_MEAN_RADIUS_M)
    s = np.arange(n_points) * spacing_m
    if direction == "meridian":
        return [(45.0 + i * step_deg, 11.0, float(elevation(x))) for i, x in enumerate(s)]
    return [(0.0, -30.0 + i * step_deg, float(elevation(x))) for i, x in enumerate(s)]


def write_gpx(path: Path, points: list[tuple[float, float, float | None]], kind: str = "track",
              n_parts: int = 1) -> Path:
    gpx = gpxpy.gpx.GPX()
    chunks = np.array_split(np.arange(len(points)), n_parts)
    if kind == "track":
        for j, chunk in enumerate(chunks):  # two tracks, segments split between them, all in file order
            if j == 0 or j == (n_parts + 1) // 2:
                track = gpxpy.gpx.GPXTrack()
                gpx.tracks.append(track)
            seg = gpxpy.gpx.GPXTrackSegment()
            track.segments.append(seg)
            seg.points += [gpxpy.gpx.GPXTrackPoint(*points[i]) for i in chunk]
    elif kind == "route":
        route = gpxpy.gpx.GPXRoute()
        route.points += [gpxpy.gpx.GPXRoutePoint(*p) for p in points]
        gpx.routes.append(route)
    else:
        gpx.waypoints += [gpxpy.gpx.GPXWaypoint(*p) for p in points]
    path.write_text(gpx.to_xml(), encoding="utf-8")
    return path


def hill(s: np.ndarray | float) -> np.ndarray | float:
    return 500.0 + 20.0 * np.sin(2 * np.pi * np.asarray(s) / 4000.0)


@pytest.mark.parametrize("direction", ["meridian", "equator"])
def test_gpx_track_loads_back_to_the_profile(tmp_path: Path, direction: str) -> None:
    p = write_gpx(tmp_path / f"{direction}.gpx", gpx_along(direction, 1001, 10.0, hill), n_parts=4)
    road = load_gpx_road(p, smooth_window_m=0)
    assert road.length_m == pytest.approx(10_000.0, rel=5e-3)
    assert road.name == direction and road.source == str(p)
    # gpxpy measures on a sphere of its own radius; map the road's positions back to the mean-radius ones
    s_true = road.positions_m * EARTH_MEAN_RADIUS_M / gpxpy.geo.EARTH_RADIUS
    np.testing.assert_allclose(road.elevation_m, hill(s_true), rtol=0, atol=0.05)
    smoothed = load_road(p)  # default smoothing: a 4-km hill loses about 1 % of its height
    np.testing.assert_allclose(smoothed.elevation_m, hill(s_true), rtol=0, atol=0.5)


@pytest.mark.parametrize("kind", ["route", "waypoint"])
def test_gpx_falls_back_to_routes_and_waypoints(tmp_path: Path, kind: str) -> None:
    p = write_gpx(tmp_path / "r.gpx", gpx_along("meridian", 101, 30.0, lambda s: 100.0 + 0.02 * s), kind=kind)
    road = load_gpx_road(p, smooth_window_m=0)
    assert road.length_m == pytest.approx(3000.0, rel=5e-3)
    expected = 0.02 * EARTH_MEAN_RADIUS_M / gpxpy.geo.EARTH_RADIUS  # gpxpy's larger sphere stretches distance
    np.testing.assert_allclose(road.grade, expected, rtol=0, atol=1e-9)


def test_gpx_suffix_is_case_insensitive(tmp_path: Path) -> None:
    p = write_gpx(tmp_path / "UP.GPX", gpx_along("meridian", 101, 30.0, lambda s: 0.01 * s))
    assert load_road(p).n_segments == 100


# -- validation: every bad input is a one-line RoadDataError naming the file ------------------------------

GOOD_HEAD = "distance_m,elevation_m\n"
BAD_CSV = {
    "missing_distance": ("elevation_m\n1\n2\n", "'distance_m' is missing"),
    "unknown_profile_column": ("distance_m,height_ft\n0,1\n100,2\n", "no profile column"),
    "two_profile_columns": ("distance_m,elevation_m,grade\n0,1,0\n100,2,0\n", "several profile columns"),
    "non_numeric": (GOOD_HEAD + "0,1\n30,abc\n60,2\n", "row 3"),
    "empty_cell": (GOOD_HEAD + "0,1\n30,\n60,2\n", "row 3"),
    "nan": (GOOD_HEAD + "0,1\n30,nan\n60,2\n", "row 3"),
    "inf_distance": (GOOD_HEAD + "0,1\ninf,1\n", "row 3"),
    "decreasing_distance": (GOOD_HEAD + "0,1\n60,1\n30,1\n90,1\n", "row 4: distance decreases"),
    "one_point": (GOOD_HEAD + "0,1\n", "at least two"),
    "same_distance": (GOOD_HEAD + "10,1\n10,2\n", "same distance"),
    "no_rows": (GOOD_HEAD, "at least two"),
    "no_header": ("0,1\n30,2\n", "header row is required"),
    "empty_file": ("", "empty file"),
    "ragged_row": (GOOD_HEAD + "0,1\n30,2,3\n", "row 3: 3 fields"),
    "duplicate_column": ("distance_m,distance_m,grade\n0,0,0\n", "unique"),
    "too_steep": ("distance_m,grade_percent\n0,2\n300,20\n600,0\n", "beyond +-15 %"),
    "grade_in_percent": ("distance_m,grade\n0,2\n300,3\n600,0\n", "beyond +-15 %"),
    "noisy_elevation_unsmoothed": (GOOD_HEAD + "0,100\n30,106\n60,100\n90,106\n", "beyond +-15 %"),
    "shorter_than_a_segment": (GOOD_HEAD + "0,1\n20,1\n", "shorter than one segment"),
    "drive_cycle_without_speed": ("time_s,grade\n0,0\n10,0\n", "'distance_m' is missing"),
}


def assert_one_line_naming(exc: pytest.ExceptionInfo, path: Path | str, fragment: str) -> None:
    message = str(exc.value)
    assert str(path) in message, message
    assert "\n" not in message, message
    assert fragment in message, message


@pytest.mark.parametrize("case", list(BAD_CSV))
def test_bad_csv_is_a_one_line_error_naming_the_file(tmp_path: Path, case: str) -> None:
    text, fragment = BAD_CSV[case]
    p = write(tmp_path / f"{case}.csv", text)
    kwargs = {"smooth_window_m": 0} if case == "noisy_elevation_unsmoothed" else {}
    with pytest.raises(RoadDataError) as exc:
        load_csv_road(p, **kwargs)
    assert_one_line_naming(exc, p, fragment)
    if case != "drive_cycle_without_speed":  # load_road sends that one to the drive-cycle loader
        with pytest.raises(RoadDataError) as exc:
            load_road(p, **kwargs)
        assert_one_line_naming(exc, p, fragment)


BAD_CYCLES = {
    "decreasing_time": ("time_s,speed_mps,grade\n0,10,0\n5,10,0\n4,10,0\n", "row 4: time_s decreases"),
    "negative_speed": ("time_s,speed_mps,grade\n0,10,0\n5,-1,0\n10,10,0\n", "row 3: speed_mps is negative"),
    "missing_speed": ("time_s,speed_kmh,grade\n0,10,0\n5,10,0\n", "'speed_mps' is missing"),
    "never_moves": ("time_s,speed_mps,grade\n0,0,0\n5,0,0\n10,0,0\n", "same distance"),
    "no_profile": ("time_s,speed_mps\n0,10\n10,10\n", "no profile column"),
}


@pytest.mark.parametrize("case", list(BAD_CYCLES))
def test_bad_drive_cycle_is_a_one_line_error_naming_the_file(tmp_path: Path, case: str) -> None:
    text, fragment = BAD_CYCLES[case]
    p = write(tmp_path / f"{case}.csv", text)
    for loader in (load_drive_cycle_csv, load_road):
        with pytest.raises(RoadDataError) as exc:
            loader(p)
        assert_one_line_naming(exc, p, fragment)


def test_bad_gpx_files(tmp_path: Path) -> None:
    pts = gpx_along("meridian", 20, 30.0, lambda s: 100.0)
    pts[12] = (pts[12][0], pts[12][1], None)  # two tracks of 10 points: the 3rd of track 2
    cases = {
        write_gpx(tmp_path / "noele.gpx", pts, n_parts=2): "track 2 segment 1 point 3 has no elevation",
        write(tmp_path / "broken.gpx", "<gpx><trk><trkseg><trkpt lat="): "not a valid GPX",
        write(tmp_path / "empty.gpx", gpxpy.gpx.GPX().to_xml()): "no track, route or waypoint",
        write_gpx(tmp_path / "one.gpx", pts[:1]): "at least two",
    }
    for p, fragment in cases.items():
        with pytest.raises(RoadDataError) as exc:
            load_gpx_road(p)
        assert_one_line_naming(exc, p, fragment)


def test_missing_files_and_unknown_names(tmp_path: Path) -> None:
    missing = tmp_path / "nothere.csv"
    for loader in (load_road, load_csv_road, load_gpx_road, load_drive_cycle_csv):
        with pytest.raises(RoadDataError) as exc:
            loader(missing)
        assert_one_line_naming(exc, missing, "no such file")
    with pytest.raises(RoadDataError) as exc:
        load_road("m39")
    assert_one_line_naming(exc, "m39", "not a built-in road (known: trp, rp1, rp2, flat, arp)")
    with pytest.raises(RoadDataError) as exc:
        builtin_road("m39")
    assert_one_line_naming(exc, "m39", "known: trp, rp1, rp2, flat, arp")
    txt = write(tmp_path / "road.txt", GOOD_HEAD + "0,1\n100,1\n")
    with pytest.raises(RoadDataError) as exc:
        load_road(txt)
    assert_one_line_naming(exc, txt, "unsupported file type '.txt'")


def test_bad_ds_and_window(tmp_path: Path) -> None:
    p = write(tmp_path / "ok.csv", GOOD_HEAD + "0,1\n100,1\n")
    for kwargs, fragment in [({"ds_m": 0.0}, "ds_m"), ({"ds_m": float("nan")}, "ds_m"),
                             ({"smooth_window_m": -5.0}, "smoothing window")]:
        with pytest.raises(RoadDataError) as exc:
            load_csv_road(p, **kwargs)
        assert_one_line_naming(exc, p, fragment)
    with pytest.raises(RoadDataError) as exc:
        load_road("rp1", smooth_window_m=-5.0)
    assert_one_line_naming(exc, "rp1", "smoothing window")


def test_steep_grade_warns_with_one_line_naming_the_file(tmp_path: Path) -> None:
    p = write(tmp_path / "steep.csv", "distance_m,grade_percent\n0,2\n300,10\n600,0\n")
    with pytest.warns(RoadDataWarning) as record:
        road = load_csv_road(p)
    message = str(record[0].message)
    assert str(p) in message and "\n" not in message and "+10.0 % at 300 m" in message
    assert road.grade.max() == pytest.approx(0.10, abs=1e-12)


def test_moderate_grades_do_not_warn(tmp_path: Path) -> None:
    p = write(tmp_path / "ok.csv", "distance_m,grade_percent\n0,2\n300,7.9\n600,0\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_csv_road(p)


def test_check_preview(tmp_path: Path) -> None:
    p = write(tmp_path / "short.csv", "distance_m,grade_percent\n0,1\n900,1\n")
    road = load_csv_road(p)
    check_preview(road, 30, p)  # exactly long enough
    with pytest.raises(RoadDataError) as exc:
        check_preview(road, 100, p)
    assert_one_line_naming(exc, p, "shorter than the requested preview of 100 x 30 m = 3000 m")
    with pytest.raises(RoadDataError) as exc:
        check_preview(road, 100)  # defaults to the road's source
    assert_one_line_naming(exc, p, "shorter than the requested preview")
    assert isinstance(exc.value, ValueError)


# -- built-in roads ------------------------------------------------------------------------------------------

def test_builtin_names_and_descriptions() -> None:
    assert set(BUILTIN_ROADS) == set(SYNTHETIC_SPECS) | {"arp"}
    for name, text in BUILTIN_ROADS.items():
        assert text and "\n" not in text, name
    assert "M39" in BUILTIN_ROADS["arp"] and "EPA" in BUILTIN_ROADS["arp"]


@pytest.mark.parametrize("name", list(SYNTHETIC_SPECS))
def test_builtin_synthetic_roads_match_road_module(name: str) -> None:
    from ecocruise.model import synthetic_road

    np.testing.assert_array_equal(builtin_road(name).grade, synthetic_road(name).grade)
    fine = builtin_road(name, ds_m=15.0)
    assert fine.ds_m == 15.0 and fine.length_m == pytest.approx(SYNTHETIC_SPECS[name].length_m, abs=1e-6)
    assert load_road(name, name="renamed").name == "renamed"


def test_builtin_arp_is_the_epa_highway_profile() -> None:
    road = builtin_road("arp")
    assert road.name == "arp" and "epa_phase2_highway_grade.csv" in road.source
    assert road.length_m == pytest.approx(20_050.0, rel=5e-3)
    assert np.max(np.abs(road.grade)) <= 0.05 + 1e-12
    assert road.grade.max() > 0.04 and road.grade.min() < -0.04
    assert isinstance(load_road("arp"), Road)


def test_builtin_arp_smoothing_on_request() -> None:
    raw = builtin_road("arp")
    np.testing.assert_array_equal(load_road("arp").grade, raw.grade)
    smooth = load_road("arp", smooth_window_m=400.0)
    assert smooth.n_segments == raw.n_segments
    assert np.max(np.abs(smooth.grade)) < np.max(np.abs(raw.grade))
    assert smooth.elevation_m[-1] == pytest.approx(raw.elevation_m[-1], abs=1e-6)


# -- real road data (../shared/roads) ------------------------------------------------------------------------

def test_shared_epa_file_equals_the_packaged_road() -> None:
    road = load_csv_road(shared_file("epa_phase2_highway_grade.csv"))
    arp = builtin_road("arp")
    assert road.n_segments == arp.n_segments
    np.testing.assert_allclose(road.grade, arp.grade, rtol=0, atol=1e-15)
    np.testing.assert_allclose(road.elevation_m, arp.elevation_m, rtol=0, atol=1e-9)


def test_i70_loads_with_realistic_grades() -> None:
    path = shared_file("i70_golden_to_vail.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # its grades (about -8 .. +7 %) must not trip the 8 % warning
        road = load_road(path)
    raw = np.loadtxt(path, delimiter=",", skiprows=1)
    assert road.length_m == pytest.approx(139_700.0, rel=5e-3)
    assert np.max(np.abs(road.grade)) <= 0.085
    assert road.grade.max() > 0.05 and road.grade.min() < -0.05
    # smoothing keeps the ends and follows the measured profile within a few metres
    assert road.elevation0_m == pytest.approx(raw[0, 1], abs=1e-6)
    measured = np.interp(road.positions_m, raw[:, 0], raw[:, 1])
    assert np.max(np.abs(road.elevation_m - measured)) < 8.0
    # unsmoothed, the barometric steps give grades far outside the road's real range
    with pytest.raises(RoadDataError, match="beyond"):
        load_road(path, smooth_window_m=0)
