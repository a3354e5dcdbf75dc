"""Tests of ecocruise.model: the uniform-grid Road, previews, segments, stats and the synthetic roads."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecocruise.model import SYNTHETIC_SPECS, Road, SyntheticRoadSpec, synthetic_grade, synthetic_road

HILLY = ("trp", "rp1", "rp2")


def small_road() -> Road:
    """Five 30-m segments with known grades, starting at 100 m elevation."""
    return Road(name="small", ds_m=30.0, grade=np.array([0.01, -0.02, 0.0, 0.03, 0.05]), elevation0_m=100.0)


@pytest.fixture(scope="module")
def roads() -> dict[str, Road]:
    return {name: synthetic_road(name) for name in SYNTHETIC_SPECS}


def _runs(mask: np.ndarray) -> list[int]:
    """Lengths (in samples) of the runs of True in ``mask``."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1))


# -- construction and geometry ------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs", [
    {"ds_m": 0.0, "grade": [0.01]},
    {"ds_m": -30.0, "grade": [0.01]},
    {"ds_m": float("nan"), "grade": [0.01]},
    {"ds_m": 30.0, "grade": []},
    {"ds_m": 30.0, "grade": [0.01, float("nan")]},
    {"ds_m": 30.0, "grade": [0.01, float("inf")]},
    {"ds_m": 30.0, "grade": [0.01], "elevation0_m": float("nan")},
])
def test_road_rejects_invalid_parameters(kwargs: dict) -> None:
    with pytest.raises(ValueError, match="road 'bad'"):
        Road(name="bad", **kwargs)


def test_elevation_is_cumulative_grade_times_ds() -> None:
    road = small_road()
    expected = 100.0 + np.array([0.0, 0.3, -0.3, -0.3, 0.6, 2.1])
    np.testing.assert_allclose(road.elevation_m, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(road.positions_m, [0, 30, 60, 90, 120, 150], rtol=0, atol=1e-12)
    assert road.n_segments == 5
    assert road.length_m == pytest.approx(150.0, abs=1e-12)
    with pytest.raises(ValueError):
        road.elevation_m[0] = 0.0  # read-only
    with pytest.raises(ValueError):
        road.grade[0] = 0.0


def test_grade_is_copied_from_the_input() -> None:
    g = np.array([0.01, 0.02])
    road = Road(name="copy", ds_m=10.0, grade=g)
    g[0] = 0.5
    assert road.grade[0] == pytest.approx(0.01, abs=1e-15)


def test_index_at_grid_points_and_limits() -> None:
    road = small_road()
    # 0.1 + 0.2 style rounding just below a grid point must still map to the segment starting there
    np.testing.assert_array_equal(road.index_at([0.0, 29.999, 30.0, 3 * (0.1 + 0.2) * 100.0, 149.9]),
                                  [0, 0, 1, 3, 4])
    np.testing.assert_array_equal(road.index_at([-5.0, 150.0, 1e6]), [0, 4, 4])


def test_grade_and_elevation_at_agree_with_elevation_profile() -> None:
    road = small_road()
    s = road.positions_m
    np.testing.assert_allclose(road.elevation_at(s), road.elevation_m, rtol=0, atol=1e-12)
    mid = s[:-1] + 0.5 * road.ds_m
    np.testing.assert_allclose(road.elevation_at(mid), 0.5 * (road.elevation_m[:-1] + road.elevation_m[1:]),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(road.grade_at(mid), road.grade, rtol=0, atol=0)
    # past the end: the last grade continues
    np.testing.assert_allclose(road.elevation_at(road.length_m + 10.0), road.elevation_m[-1] + 10.0 * 0.05,
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(road.grade_at(road.length_m + 10.0), 0.05, rtol=0, atol=0)


@settings(max_examples=60, deadline=None)
@given(grades=st.lists(st.floats(-0.1, 0.1), min_size=1, max_size=40), ds=st.floats(1.0, 100.0),
       frac=st.floats(0.05, 0.95), delta_frac=st.floats(0.001, 0.04))
def test_elevation_at_slope_is_grade_at(grades: list[float], ds: float, frac: float,
                                        delta_frac: float) -> None:
    """Inside any segment, the slope of elevation_at equals grade_at (property)."""
    road = Road(name="prop", ds_m=ds, grade=np.array(grades), elevation0_m=10.0)
    k = np.arange(road.n_segments)
    s = (k + frac) * ds
    delta = delta_frac * ds
    slope = (road.elevation_at(s + delta) - road.elevation_at(s)) / delta
    np.testing.assert_allclose(slope, road.grade_at(s), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(road.index_at(s), k)


# -- preview --------------------------------------------------------------------------------------------

def test_preview_inside_the_road_is_a_plain_window() -> None:
    road = small_road()
    p = road.preview(1, 3)
    np.testing.assert_array_equal(p.grade, road.grade[1:4])
    assert p.start_index == 1 and p.n_padded == 0 and not p.padded


def test_preview_past_the_end_is_padded_with_the_last_grade() -> None:
    road = small_road()
    p = road.preview(3, 4)
    assert p.grade.size == 4
    np.testing.assert_array_equal(p.grade, [0.03, 0.05, 0.05, 0.05])
    assert p.n_padded == 2 and p.padded
    assert road.preview(4, 5).n_padded == 4


def test_preview_rejects_bad_requests() -> None:
    road = small_road()
    with pytest.raises(ValueError, match="n_steps"):
        road.preview(0, 0)
    with pytest.raises(ValueError, match="index 5 outside"):
        road.preview(5, 2)
    with pytest.raises(ValueError, match="index -1 outside"):
        road.preview(-1, 2)
    with pytest.raises(ValueError, match="shorter than the requested preview"):
        road.preview(0, 6)


def test_require_preview() -> None:
    road = small_road()
    road.require_preview(5)  # exactly as long as the window: fine
    with pytest.raises(ValueError, match=r"150 m long, shorter than the requested preview of 6 x 30 m = 180"):
        road.require_preview(6)


# -- segment and stats ------------------------------------------------------------------------------------

def test_segment_is_continuous_with_the_parent(roads: dict[str, Road]) -> None:
    road = roads["rp1"]
    seg = road.segment(3000.0, 9000.0)
    assert seg.n_segments == 200 and seg.ds_m == road.ds_m
    np.testing.assert_allclose(seg.elevation_m, road.elevation_m[100:301], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(seg.grade, road.grade[100:300])
    assert seg.name == "rp1[3000:9000]" and seg.source == road.source
    # consecutive segments put back together are the road
    cuts = [0.0, 4980.0, 12000.0, 19980.0, road.length_m]  # on the grid: segment() rounds outward
    parts = [road.segment(a, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    np.testing.assert_array_equal(np.concatenate([p.grade for p in parts]), road.grade)
    for a, b in zip(parts[:-1], parts[1:], strict=True):
        assert b.elevation0_m == pytest.approx(a.elevation_m[-1], abs=1e-9)


def test_segment_rounds_outward_and_clips() -> None:
    road = small_road()
    seg = road.segment(35.0, 80.0, name="part")
    np.testing.assert_array_equal(seg.grade, road.grade[1:3])
    assert seg.name == "part"
    assert seg.elevation0_m == pytest.approx(road.elevation_m[1], abs=1e-12)
    np.testing.assert_array_equal(road.segment(-100.0, 1e6).grade, road.grade)
    with pytest.raises(ValueError, match="empty segment"):
        road.segment(90.0, 90.0)
    with pytest.raises(ValueError, match="empty segment"):
        road.segment(500.0, 600.0)


def test_stats_of_small_road() -> None:
    st_ = small_road().stats()
    assert st_.length_m == pytest.approx(150.0, abs=1e-12) and st_.n_segments == 5
    assert st_.grade_min == pytest.approx(-0.02, abs=1e-15)
    assert st_.grade_max == pytest.approx(0.05, abs=1e-15)
    assert st_.grade_mean_abs == pytest.approx(0.022, abs=1e-12)
    assert st_.elevation_gain_m == pytest.approx(0.3 + 0.9 + 1.5, abs=1e-9)
    assert st_.elevation_loss_m == pytest.approx(0.6, abs=1e-9)
    assert st_.elevation_min_m == pytest.approx(99.7, abs=1e-9)
    assert st_.elevation_max_m == pytest.approx(102.1, abs=1e-9)


@pytest.mark.parametrize("name", list(SYNTHETIC_SPECS))
def test_stats_gain_and_loss_match_elevation_endpoints(roads: dict[str, Road], name: str) -> None:
    road = roads[name]
    st_ = road.stats()
    net = road.elevation_m[-1] - road.elevation_m[0]
    assert st_.elevation_gain_m - st_.elevation_loss_m == pytest.approx(net, abs=1e-6)
    assert st_.elevation_gain_m >= 0 and st_.elevation_loss_m >= 0
    assert st_.elevation_min_m == pytest.approx(road.elevation_m.min(), abs=1e-9)
    assert st_.elevation_max_m == pytest.approx(road.elevation_m.max(), abs=1e-9)
    assert st_.length_m == pytest.approx(SYNTHETIC_SPECS[name].length_m, abs=1e-6)


# -- synthetic roads --------------------------------------------------------------------------------------

def test_synthetic_roads_are_deterministic() -> None:
    for name in SYNTHETIC_SPECS:
        a, b = synthetic_road(name), synthetic_road(name)
        np.testing.assert_array_equal(a.grade, b.grade)
        assert a.elevation0_m == b.elevation0_m and a.source == b.source


@pytest.mark.parametrize("name", HILLY)
def test_synthetic_grade_bound_is_reached(roads: dict[str, Road], name: str) -> None:
    g = roads[name].grade
    assert np.max(np.abs(g)) == pytest.approx(0.05, abs=1e-12)
    assert g.max() > 0.03 and g.min() < -0.03  # both uphill and downhill reach a good part of the bound


@pytest.mark.parametrize(("name", "n_up", "n_down", "n_flat"), [("trp", 30, 30, 5), ("rp1", 3, 3, 1),
                                                                ("rp2", 6, 6, 2)])
def test_synthetic_roads_have_uphills_downhills_and_flats(roads: dict[str, Road], name: str,
                                                         n_up: int, n_down: int, n_flat: int) -> None:
    """Hills steeper than 1 % for at least 300 m; flats level for at least 1 km."""
    road = roads[name]
    per_300m, per_km = int(300 / road.ds_m), int(1000 / road.ds_m)
    assert sum(r >= per_300m for r in _runs(road.grade > 0.01)) >= n_up
    assert sum(r >= per_300m for r in _runs(road.grade < -0.01)) >= n_down
    assert sum(r >= per_km for r in _runs(np.abs(road.grade) < 1e-12)) >= n_flat
    assert road.grade[0] == 0.0  # the first section is level (documented: trips start on level ground)


def test_synthetic_roads_differ_from_each_other(roads: dict[str, Road]) -> None:
    n = min(roads[name].n_segments for name in HILLY)
    for a, b in [("trp", "rp1"), ("trp", "rp2"), ("rp1", "rp2")]:
        assert np.max(np.abs(roads[a].grade[:n] - roads[b].grade[:n])) > 0.02
        assert abs(roads[a].stats().grade_std - roads[b].stats().grade_std) > 1e-4


def test_flat_road_is_level(roads: dict[str, Road]) -> None:
    road = roads["flat"]
    assert np.max(np.abs(road.grade)) == 0.0
    np.testing.assert_allclose(road.elevation_m, road.elevation0_m, rtol=0, atol=0)


def test_synthetic_road_on_another_grid_keeps_length_and_bound() -> None:
    spec = dataclasses.replace(SYNTHETIC_SPECS["rp1"], ds_m=10.0)
    road = synthetic_road("rp1", spec)
    assert road.n_segments == 3600 and road.ds_m == 10.0
    assert np.max(np.abs(road.grade)) == pytest.approx(0.05, abs=1e-12)
    # the same hills: the 30-m road's grades are close to the 10-m road's, sampled at the same midpoints
    coarse = synthetic_road("rp1").grade
    np.testing.assert_allclose(road.grade[1::3], coarse, rtol=0, atol=2e-3)


def test_synthetic_grade_respects_custom_bound() -> None:
    spec = SyntheticRoadSpec(length_m=20_000.0, seed=7, max_grade=0.03)
    g = synthetic_grade(spec)
    assert g.size == round(20_000 / 30) and np.max(np.abs(g)) == pytest.approx(0.03, abs=1e-12)


def test_unknown_synthetic_road() -> None:
    with pytest.raises(ValueError, match="unknown synthetic road 'nope'; known: trp"):
        synthetic_road("nope")


@pytest.mark.parametrize("kwargs", [
    {"length_m": 0.0}, {"ds_m": -1.0}, {"max_grade": 0.0}, {"max_grade": 0.2},
    {"wavelength_range_m": (500.0, 100.0)}, {"section_length_range_m": (0.0, 100.0)},
    {"flat_fraction": 1.5}, {"min_peak_fraction": 0.0}, {"n_components": 0},
])
def test_synthetic_spec_validation(kwargs: dict) -> None:
    base = {"length_m": 10_000.0, "seed": 1}
    with pytest.raises(ValueError):
        SyntheticRoadSpec(**{**base, **kwargs})
