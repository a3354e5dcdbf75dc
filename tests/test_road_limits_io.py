"""Speed limits and curvature of road files: the CSV limit columns, GPX curvature and extension tags, and what
``ecocruise road`` reports about them."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ecocruise.cli import main
from ecocruise.model import (
    DEFAULT_CURVATURE_WINDOW_M,
    MIN_SPEED_LIMIT_MPS,
    Road,
    RoadDataError,
    curvature_from_positions,
    curve_speed_mps,
    load_csv_road,
    load_gpx_road,
    load_road,
    mph_to_mps,
    resample_speed_limit,
    write_csv_road,
)

#: Mean Earth radius [m] (IUGG): the test tracks are laid out on it; the loader measures on gpxpy's 6378137 m
#: sphere, 0.11 % larger, which stretches every length (and radius) by that much.
EARTH_MEAN_RADIUS_M = 6_371_008.8


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# -- CSV ----------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("column,cells,expected_mps", [
    ("speed_limit_mps", ("25", "30.5", "inf"), (25.0, 30.5, math.inf)),
    ("speed_limit_kmh", ("90", "110", ""), (25.0, 110 / 3.6, math.inf)),
    ("speed_limit_mph", ("55", "65", "none"), (55 * 0.44704, 65 * 0.44704, math.inf)),
])
def test_csv_limit_in_each_unit(tmp_path: Path, column: str, cells: tuple[str, ...],
                                expected_mps: tuple[float, ...]) -> None:
    # Each limit on 90 m (three segments) of a 270 m road; the last row closes the profile.
    a, b, c = cells
    p = write(tmp_path / "r.csv", f"distance_m,grade_percent,{column}\n0,1,{a}\n90,0,{b}\n180,-1,{c}\n270,0,{c}\n")
    road = load_csv_road(p)
    np.testing.assert_allclose(road.speed_limit_mps, np.repeat(expected_mps, 3), rtol=1e-15)
    np.testing.assert_allclose(road.grade, np.repeat([0.01, 0.0, -0.01], 3), rtol=0, atol=1e-15)


def test_csv_without_limit_column_has_none(tmp_path: Path) -> None:
    road = load_csv_road(write(tmp_path / "r.csv", "distance_m,grade_percent\n0,1\n90,0\n"))
    assert road.speed_limit_mps is None and road.curvature_per_m is None and road.speed_cap_mps() is None


def test_csv_limit_column_with_no_limit_anywhere_gives_none(tmp_path: Path) -> None:
    road = load_csv_road(write(tmp_path / "r.csv", "distance_m,grade_percent,speed_limit_kmh\n0,1,\n45,0,inf\n"
                                                   "90,0,NONE\n"))
    assert road.speed_limit_mps is None


def test_lowest_limit_in_each_segment(tmp_path: Path) -> None:
    # Limits change mid-segment on the 30 m grid: 100 km/h on [0, 40), 60 on [40, 50), 120 on [50, 95),
    # none on [95, 150), 80 from 150 (the last row, which only closes the profile). Segment k = [30k, 30k+30)
    # takes the lowest limit in force anywhere within it:
    # [0,30): 100; [30,60): min(100, 60, 120) = 60; [60,90): 120; [90,120): min(120, none) = 120;
    # [120,150): none.
    p = write(tmp_path / "r.csv", "distance_m,elevation_m,speed_limit_kmh\n0,0,100\n40,0,60\n50,0,120\n95,0,\n"
                                  "150,0,80\n")
    road = load_csv_road(p, smooth_window_m=0)
    np.testing.assert_array_equal(road.speed_limit_mps, [100 / 3.6, 60 / 3.6, 120 / 3.6, 120 / 3.6, np.inf])


def test_limit_starting_on_a_grid_point_binds_from_there_only() -> None:
    # A reduction at exactly 60 m belongs to segment 2 alone; one at 60 m + 1e-12 (rounding) too.
    d = np.array([0.0, 60.0, 120.0])
    np.testing.assert_array_equal(resample_speed_limit(d, [30.0, 20.0, 20.0], 30.0, 4), [30, 30, 20, 20])
    np.testing.assert_array_equal(resample_speed_limit(d + [0, 1e-12, 0], [30.0, 20.0, 20.0], 30.0, 4),
                                  [30, 30, 20, 20])
    # A limit held over no length (two rows at one distance) still counts where it lies.
    np.testing.assert_array_equal(resample_speed_limit([0.0, 45.0, 45.0, 120.0], [30.0, 10.0, 25.0, 25.0], 30.0,
                                                       4), [30, 10, 25, 25])


def test_limit_holds_forward_across_a_coarse_profile() -> None:
    # One limit row every 100 m on a 30 m grid: segment [90, 120) sees both the first and the second limit.
    limits = resample_speed_limit([0.0, 100.0, 200.0, 300.0], [30.0, 20.0, 25.0, 25.0], 30.0, 10)
    np.testing.assert_array_equal(limits, [30, 30, 30, 20, 20, 20, 20, 25, 25, 25])


@pytest.mark.parametrize("column", ["grade_percent", "grade", "elevation_m"])
def test_csv_round_trip_keeps_the_limits(tmp_path: Path, column: str) -> None:
    n = 40
    limits = np.where(np.arange(n) % 10 < 6, 100 / 3.6, np.inf)
    limits[17:23] = 50 / 3.6
    road = Road(name="r", ds_m=30.0, grade=0.02 * np.sin(np.arange(n) / 5), speed_limit_mps=limits)
    path = write_csv_road(road, tmp_path / "r.csv", column=column)
    header = path.read_text().splitlines()[0]
    assert header == f"distance_m,{column},speed_limit_mps"
    back = load_csv_road(path, smooth_window_m=0)
    np.testing.assert_array_equal(back.speed_limit_mps, road.speed_limit_mps)
    np.testing.assert_allclose(back.grade, road.grade, rtol=0, atol=1e-12)  # measured 0 to 3e-16


def test_write_without_limits_writes_no_limit_column(tmp_path: Path) -> None:
    road = Road(name="r", ds_m=30.0, grade=np.zeros(3))
    assert write_csv_road(road, tmp_path / "r.csv").read_text().splitlines()[0] == "distance_m,grade_percent"


def test_segment_of_a_loaded_road_keeps_its_limits(tmp_path: Path) -> None:
    p = write(tmp_path / "r.csv", "distance_m,grade_percent,speed_limit_mps\n0,0,30\n300,0,20\n600,0,20\n")
    part = load_road(p).segment(240, 390)
    np.testing.assert_array_equal(part.speed_limit_mps, [30, 30, 20, 20, 20])


@pytest.mark.parametrize("cell,column,fragment", [
    ("4", "speed_limit_mps", "row 3: speed limit 4 m/s is below 5 m/s (the lowest a road may carry)"),
    ("10", "speed_limit_kmh", "row 3: speed limit 10 km/h (2.78 m/s) is below 5 m/s"),
    ("11", "speed_limit_mph", "row 3: speed limit 11 mph (4.92 m/s) is below 5 m/s"),
    ("0", "speed_limit_mps", "row 3: speed limit 0 m/s is below 5 m/s"),
    ("-50", "speed_limit_kmh", "row 3: speed limit -50 km/h is negative"),
    ("nan", "speed_limit_mps", "row 3: speed limit is NaN"),
    ("fast", "speed_limit_kmh", "row 3: speed limit 'fast' is not a number"),
])
def test_bad_csv_limit_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], cell: str, column: str,
                                   fragment: str) -> None:
    p = write(tmp_path / "roads.csv", f"distance_m,grade_percent,{column}\n0,0,30\n30,0,{cell}\n60,0,30\n")
    with pytest.raises(RoadDataError) as exc:
        load_csv_road(p)
    message = str(exc.value)
    assert "\n" not in message and message.startswith(f"{p}: ") and fragment in message
    code, out, err = run(capsys, "road", str(p), "--json")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("ecocruise: error:") and "roads.csv" in err and fragment in err


def test_limit_at_the_lowest_allowed_loads(tmp_path: Path) -> None:
    # 18 km/h is exactly MIN_SPEED_LIMIT_MPS after the conversion (18 / 3.6 == 5.0 in floating point).
    road = load_csv_road(write(tmp_path / "r.csv", "distance_m,grade,speed_limit_kmh\n0,0,18\n30,0,18\n"))
    assert road.speed_limit_mps[0] == MIN_SPEED_LIMIT_MPS


def test_two_limit_columns_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = write(tmp_path / "two.csv", "distance_m,grade,speed_limit_kmh,speed_limit_mph\n0,0,80,50\n30,0,80,50\n")
    with pytest.raises(RoadDataError, match=r"two\.csv: several speed-limit columns \(speed_limit_kmh, "
                                            r"speed_limit_mph\)"):
        load_csv_road(p)
    code, _, err = run(capsys, "road", str(p))
    assert code == 2 and err.count("\n") == 1 and "speed_limit_kmh, speed_limit_mph" in err


def test_existing_columns_still_refuse_empty_cells(tmp_path: Path) -> None:
    # The limit column's empty-means-none rule is its own: an empty grade is still an error.
    p = write(tmp_path / "r.csv", "distance_m,grade_percent,speed_limit_kmh\n0,,\n30,0,\n")
    with pytest.raises(RoadDataError, match="row 2: column 'grade_percent' value '' is not a number"):
        load_csv_road(p)


# -- GPX ----------------------------------------------------------------------------------------------------

def to_lat_lon(x_m: np.ndarray, y_m: np.ndarray, lat0_deg: float = 46.0,
               lon0_deg: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    """Plane positions [m] east and north of (lat0, lon0) as latitude and longitude on the mean-radius sphere."""
    lat = lat0_deg + np.degrees(y_m / EARTH_MEAN_RADIUS_M)
    lon = lon0_deg + np.degrees(x_m / (EARTH_MEAN_RADIUS_M * np.cos(np.radians(lat0_deg))))
    return lat, lon


def gpx_text(lat: np.ndarray, lon: np.ndarray, extensions: dict[int, str] | None = None,
             namespaces: str = "") -> str:
    """A GPX 1.1 track with <ele> on every point and, at the points given, an <extensions> body."""
    extensions = extensions or {}
    points = []
    for i, (a, b) in enumerate(zip(lat, lon, strict=True)):
        ext = f"<extensions>{extensions[i]}</extensions>" if i in extensions else ""
        points.append(f'<trkpt lat="{a:.10f}" lon="{b:.10f}"><ele>500</ele>{ext}</trkpt>')
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            f'<gpx version="1.1" creator="test" xmlns="http://www.topografix.com/GPX/1/1"{namespaces}>\n'
            '<trk><name>t</name><trkseg>\n' + "\n".join(points) + '\n</trkseg></trk></gpx>\n')


def arc_track(radius_m: float, lead_m: float = 600.0, turn_rad: float = math.pi / 2,
              spacing_m: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """Plane positions: ``lead_m`` straight east, a left arc of ``radius_m`` through ``turn_rad``, ``lead_m``
    straight on, points about ``spacing_m`` apart."""
    s1 = np.arange(0.0, lead_m, spacing_m)
    phi = np.arange(0.0, turn_rad, spacing_m / radius_m)
    s2 = np.arange(0.0, lead_m + spacing_m / 2, spacing_m)
    x = np.concatenate([s1, lead_m + radius_m * np.sin(phi), lead_m + radius_m * np.sin(turn_rad)
                        + s2 * np.cos(turn_rad)])
    y = np.concatenate([0 * s1, radius_m * (1 - np.cos(phi)), radius_m * (1 - np.cos(turn_rad))
                        + s2 * np.sin(turn_rad)])
    return x, y


def test_gpx_straight_track_has_no_curve(tmp_path: Path) -> None:
    # 3 km north-east (a bearing that crosses meridians and parallels) in 10 m steps.
    s = np.arange(0.0, 3000.0 + 1, 10.0)
    lat, lon = to_lat_lon(s * math.cos(0.6), s * math.sin(0.6))
    road = load_gpx_road(write(tmp_path / "straight.gpx", gpx_text(lat, lon)))
    assert road.n_segments == 100
    np.testing.assert_array_equal(road.curvature_per_m, 0.0)  # measured 2e-13 1/m before the straight floor
    assert road.speed_limit_mps is None
    np.testing.assert_array_equal(road.speed_cap_mps(), np.inf)


def test_gpx_arc_gives_its_curve_speed(tmp_path: Path) -> None:
    x, y = arc_track(200.0)
    lat, lon = to_lat_lon(x, y)
    road = load_gpx_road(write(tmp_path / "arc.gpx", gpx_text(lat, lon)))
    # The arc runs from 600 m to 600 + 314 m; inside it, more than half a window from its ends, the curve speed
    # is sqrt(2 * 200) = 20 m/s: measured 20.011 m/s (gpxpy's larger sphere reads the radius 0.11 % long), and
    # 20.22 m/s at the last of them, whose window's end takes its heading from the segment across the arc's end.
    s = (np.arange(road.n_segments) + 0.5) * road.ds_m
    inner = (s > 600 + DEFAULT_CURVATURE_WINDOW_M / 2) & (s < 914 - DEFAULT_CURVATURE_WINDOW_M / 2)
    assert inner.sum() >= 6
    v = curve_speed_mps(road.curvature_per_m[inner])
    np.testing.assert_allclose(v, 20.0, rtol=0.03)
    assert road.speed_cap_mps().min() == pytest.approx(20.0, rel=0.03)  # measured 20.01 m/s
    # The straights, a window away from the arc, are straight.
    far = (s < 600 - DEFAULT_CURVATURE_WINDOW_M) | (s > 914 + DEFAULT_CURVATURE_WINDOW_M)
    np.testing.assert_array_equal(road.curvature_per_m[far], 0.0)
    assert np.all(road.curvature_per_m >= 0)


def test_gpx_right_hand_arc_and_noise(tmp_path: Path) -> None:
    # A right-hand arc (clockwise: the curvature is unsigned) with 0.5 m of GPS noise on every 5 m point.
    x, y = arc_track(300.0)
    rng = np.random.default_rng(7)
    lat, lon = to_lat_lon(x + rng.normal(0, 0.5, x.size), -y + rng.normal(0, 0.5, y.size))
    road = load_gpx_road(write(tmp_path / "noisy.gpx", gpx_text(lat, lon)))
    s = (np.arange(road.n_segments) + 0.5) * road.ds_m
    arc_end = 600 + 300 * math.pi / 2
    inner = (s > 600 + 45) & (s < arc_end - 45)
    # sqrt(2 * 300) = 24.5 m/s; the noise moves the windowed reading by a few percent (measured 23.8-25.8 m/s).
    np.testing.assert_allclose(curve_speed_mps(road.curvature_per_m[inner]), math.sqrt(600), rtol=0.08)
    far = (s < 600 - 90) | (s > arc_end + 90)
    # On the straights the noise reads as radii of kilometres: no curve below 40 m/s (measured 61.8 m/s at least).
    assert curve_speed_mps(road.curvature_per_m[far]).min() > 40.0


def test_curvature_window_and_short_roads() -> None:
    # A 90-degree polyline corner: the turn angle spread over the window, whatever window is asked for.
    d = np.array([0.0, 300.0, 600.0])
    x, y = np.array([0.0, 300.0, 300.0]), np.array([0.0, 0.0, 300.0])
    for window in (90.0, 180.0):
        kappa = curvature_from_positions(d, x, y, 30.0, 20, window_m=window)
        assert kappa.max() == pytest.approx((math.pi / 2) / window, rel=1e-12)
        # The turn is spread over the window's width: about window/ds segments read it.
        assert np.count_nonzero(kappa) == pytest.approx(window / 30.0 + 1, abs=1)
    assert curvature_from_positions([0.0, 40.0], [0.0, 40.0], [0.0, 0.0], 30.0, 1).tolist() == [0.0]
    with pytest.raises(ValueError, match="window"):
        curvature_from_positions(d, x, y, 30.0, 20, window_m=-1.0)


NS = ' xmlns:osm="https://www.openstreetmap.org/" xmlns:ec="urn:ecocruise"'


@pytest.mark.parametrize("body,namespaces,expected_mps", [
    ("<speed_limit_mps>25</speed_limit_mps>", "", 25.0),
    ("<ec:speed_limit_kmh>90</ec:speed_limit_kmh>", NS, 25.0),
    ("<maxspeed>100</maxspeed>", "", 100 / 3.6),
    ("<osm:tags><osm:maxspeed>55 mph</osm:maxspeed></osm:tags>", NS, float(mph_to_mps(55.0))),
    ("<osm:tags><osm:way><osm:maxspeed>80 km/h</osm:maxspeed></osm:way></osm:tags>", NS, 80 / 3.6),
    ("<maxspeed>70;50</maxspeed>", "", 50 / 3.6),
])
def test_gpx_extension_limits(tmp_path: Path, body: str, namespaces: str, expected_mps: float) -> None:
    # 600 m straight north in 30 m steps; the limit starts at point 5 (120 m) and holds to the end.
    lat, lon = to_lat_lon(np.zeros(21), np.arange(21) * 30.0)
    road = load_gpx_road(write(tmp_path / "lim.gpx", gpx_text(lat, lon, {4: body}, namespaces)))
    lim = road.speed_limit_mps
    # No limit before the tagged point; it lies at 120.13 m on gpxpy's sphere, inside segment 4, which takes
    # its limit, as do all after it.
    assert np.all(np.isinf(lim[:4]))
    np.testing.assert_allclose(lim[4:], expected_mps, rtol=1e-12)


def test_gpx_limits_change_and_end(tmp_path: Path) -> None:
    lat, lon = to_lat_lon(np.zeros(31), np.arange(31) * 30.0)
    tags = {0: "<maxspeed>100</maxspeed>", 10: "<maxspeed>signals</maxspeed>", 20: "<maxspeed>50 mph</maxspeed>"}
    road = load_gpx_road(write(tmp_path / "chg.gpx", gpx_text(lat, lon, tags)))
    lim = road.speed_limit_mps
    # Point 11 lies at 300.3 m on gpxpy's sphere, so segment [300, 330) still carries 100 km/h for 0.3 m.
    np.testing.assert_allclose(lim[:11], 100 / 3.6)
    assert np.all(np.isinf(lim[11:20]))  # "signals": a variable limit, none we can use
    np.testing.assert_allclose(lim[20:], float(mph_to_mps(50.0)))


def test_gpx_without_usable_tags_has_no_limits(tmp_path: Path) -> None:
    lat, lon = to_lat_lon(np.zeros(11), np.arange(11) * 30.0)
    road = load_gpx_road(write(tmp_path / "none.gpx", gpx_text(lat, lon, {0: "<maxspeed>none</maxspeed>",
                                                                          3: "<hr>120</hr>"})))
    assert road.speed_limit_mps is None


@pytest.mark.parametrize("body,fragment", [
    ("<maxspeed>10</maxspeed>", "track 1 segment 1 point 4: speed limit 10 km/h (2.78 m/s) is below 5 m/s"),
    ("<speed_limit_mps>3</speed_limit_mps>", "track 1 segment 1 point 4: speed limit 3 m/s is below 5 m/s"),
    ("<speed_limit_kmh>quick</speed_limit_kmh>", "track 1 segment 1 point 4: speed limit 'quick' is not a number"),
])
def test_bad_gpx_limit_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], body: str,
                                   fragment: str) -> None:
    lat, lon = to_lat_lon(np.zeros(11), np.arange(11) * 30.0)
    p = write(tmp_path / "bad.gpx", gpx_text(lat, lon, {3: body}))
    with pytest.raises(RoadDataError) as exc:
        load_gpx_road(p)
    assert "\n" not in str(exc.value) and str(exc.value).startswith(f"{p}: ") and fragment in str(exc.value)
    code, out, err = run(capsys, "road", str(p), "--json")
    assert code == 2 and out == "" and err.count("\n") == 1 and "bad.gpx" in err and fragment in err


# -- ecocruise road -------------------------------------------------------------------------------------------

def test_road_json_reports_limits_and_curves(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # The R = 200 m arc under 90 km/h from its start, with no limit posted on the second half of the track.
    x, y = arc_track(200.0)
    lat, lon = to_lat_lon(x, y)
    d = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    free = int(np.searchsorted(d, 1200.0))
    p = write(tmp_path / "bend.gpx", gpx_text(lat, lon, {0: "<maxspeed>90</maxspeed>",
                                                         free: "<maxspeed>none</maxspeed>"}))
    code, out, _ = run(capsys, "road", str(p), "--json")
    assert code == 0 and out.count("\n") == 1
    payload = json.loads(out)
    assert payload["length_m"] == pytest.approx(1500.0, abs=40.0)
    limits = payload["speed_limits"]
    assert limits["min_mps"] == pytest.approx(25.0) and limits["max_mps"] == pytest.approx(25.0)
    assert limits["posted_share"] == pytest.approx(1200.0 / payload["length_m"], abs=0.03)  # measured 0.82
    assert limits["limited_share"] == pytest.approx(limits["posted_share"])  # the curve lies under the limit
    assert limits["cap_min_mps"] == pytest.approx(20.0, rel=0.03)  # measured 20.01 m/s
    assert limits["lateral_accel_mps2"] == 2.0
    (curve,) = payload["curve_limited"]
    # The curve speed is below 25 m/s (kappa above 1/312.5 m) where the centred 90 m window holds more than
    # 90 * 200 / 312.5 = 57.6 m of the arc [600, 915]: segment centres in (612.6, 902.4), segments [600, 900).
    assert (curve["start_m"], curve["end_m"]) == (600.0, 900.0)
    assert curve["min_curve_speed_mps"] == pytest.approx(20.0, rel=0.03)
    assert curve["min_radius_m"] == pytest.approx(200.0, rel=0.03)  # measured 200.2 m
    assert curve["speed_limit_mps"] == pytest.approx(25.0)
    code, out, _ = run(capsys, "road", str(p))
    assert code == 0
    assert "speed limits  90 .. 90 km/h" in out
    (line,) = [ln for ln in out.splitlines() if ln.startswith("  curve ")]
    assert "20.0 m/s" in line and "radius 200 m" in line and "limit 25.0 m/s" in line


def test_road_json_unlimited_curve_against_40_mps(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # A radius of 600 m gives 34.6 m/s: slower than the 40 m/s reported where nothing is posted.
    x, y = arc_track(600.0, turn_rad=math.pi / 3)
    lat, lon = to_lat_lon(x, y)
    code, out, _ = run(capsys, "road", str(write(tmp_path / "wide.gpx", gpx_text(lat, lon))), "--json")
    payload = json.loads(out)
    assert code == 0
    assert payload["speed_limits"]["min_mps"] is None and payload["speed_limits"]["posted_share"] == 0.0
    (curve,) = payload["curve_limited"]
    assert curve["speed_limit_mps"] is None
    assert curve["min_curve_speed_mps"] == pytest.approx(math.sqrt(1200.0), rel=0.03)  # measured 34.66 m/s
    # The arc runs from 600 m to 600 + 628 m; the window spreads its ends by up to half its width.
    assert 600.0 <= curve["start_m"] <= 660.0 and 1170.0 <= curve["end_m"] <= 1230.0  # measured 630, 1200 m


def test_road_json_without_limits_or_curvature(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, out, _ = run(capsys, "road", "rp1", "--json")
    payload = json.loads(out)
    assert code == 0 and payload["speed_limits"] is None and payload["curve_limited"] is None
    assert {"length_m", "grade_min", "grade_max", "elevation_gain_m"} <= set(payload)
    code, out, _ = run(capsys, "road", "rp1")
    assert "speed limits" not in out and "curve" not in out
    # A CSV with limits has no curvature: its limits are reported, its curves unknown (null).
    p = write(tmp_path / "lim.csv", "distance_m,grade_percent,speed_limit_kmh\n0,0,80\n150,0,\n300,0,\n")
    payload = json.loads(run(capsys, "road", str(p), "--json")[1])
    assert payload["speed_limits"]["min_mps"] == pytest.approx(80 / 3.6)
    assert payload["speed_limits"]["posted_share"] == pytest.approx(0.5)
    assert payload["curve_limited"] is None
