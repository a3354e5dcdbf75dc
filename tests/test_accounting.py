"""How runs are compared: the PI line fit and equal-speed savings, the frontier on the model and the plant."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecocruise.evaluation import Frontier, fit_pi_line


def _quadratic_line(v: np.ndarray) -> np.ndarray:
    return 0.03 + 0.001 * (v - 25.0) + 0.0001 * (v - 25.0) ** 2 + 0.035


def test_pi_line_reproduces_an_exact_quadratic():
    v = np.array([23.5, 24.0, 24.5, 25.0, 25.5, 26.0, 26.5])
    line = fit_pi_line(v, v, _quadratic_line(v))
    assert line.residual_rms_pct == pytest.approx(0.0, abs=1e-9)
    assert line.residual_max_pct == pytest.approx(0.0, abs=1e-9)
    x = 25.3
    assert float(line.fuel_ke_kg_per_km_at(x)) == pytest.approx(float(_quadratic_line(np.array(x))), rel=1e-12)
    assert float(line.slope_kg_per_km_per_mps(x)) == pytest.approx(0.001 + 0.0002 * 0.3, rel=1e-9)
    assert line.is_monotone()
    # A run at the line's own fuel saves nothing; 1 % less fuel per km saves 1 %.
    f = float(line.fuel_ke_kg_per_km_at(x))
    assert line.saving_pct(x, f) == pytest.approx(0.0, abs=1e-12)
    assert line.saving_pct(x, 0.99 * f) == pytest.approx(1.0, abs=1e-9)
    assert not line.extrapolated(x) and line.extrapolated(27.0) and line.extrapolated(23.0)
    assert math.isnan(line.saving_pct(math.nan, f))
    s = line.summary()
    assert s["degree"] == 2 and s["monotone"] is True and len(s["avg_speed_mps"]) == 7


def test_pi_line_residual_reports_noise_and_sorts_by_speed():
    v = np.array([26.0, 24.0, 25.0, 24.5, 25.5])
    f = _quadratic_line(v) * np.array([1.002, 1.0, 0.998, 1.001, 1.0])
    line = fit_pi_line(v + 10.0, v, f)  # set points need not equal the speeds achieved
    assert np.all(np.diff(line.avg_speed_mps) > 0)
    assert line.set_points_mps[0] == pytest.approx(34.0)
    assert 0.01 < line.residual_rms_pct < 0.2
    assert line.residual_max_pct >= line.residual_rms_pct


def test_pi_line_detects_a_non_monotone_fit():
    v = np.linspace(24.0, 26.0, 5)
    line = fit_pi_line(v, v, 0.07 - 0.002 * (v - 25.0) ** 2)  # falls on both sides of the middle
    assert not line.is_monotone()


@pytest.mark.parametrize("kwargs,match", [
    ({"set_points_mps": [25.0, 26.0, 27.0], "avg_speed_mps": [25.0, 26.0, 27.0],
      "fuel_ke_kg_per_km": [0.05, 0.06, 0.07]}, "at least 4"),
    ({"set_points_mps": [25.0] * 4, "avg_speed_mps": [25.0] * 4, "fuel_ke_kg_per_km": [0.05] * 4}, "span"),
    ({"set_points_mps": [24, 25, 26, 27], "avg_speed_mps": [24, 25, math.nan, 27],
      "fuel_ke_kg_per_km": [0.05, 0.06, 0.07, 0.08]}, "finite"),
    ({"set_points_mps": [24, 25, 26, 27], "avg_speed_mps": [24, 25, 26, 27],
      "fuel_ke_kg_per_km": [0.05, -0.06, 0.07, 0.08]}, "positive"),
])
def test_pi_line_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        fit_pi_line(**kwargs)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.02, 0.2), st.floats(1e-4, 5e-3), st.floats(0.0, 0.99), st.floats(20.0, 32.0))
def test_pi_line_savings_are_zero_on_the_line_and_scale_with_fuel(c0, c1, curvature, v0):
    c2 = curvature * c1 / 3.0  # rising over the whole +-1.5 m/s span, as fuel per km does
    v = v0 + np.linspace(-1.5, 1.5, 7)
    f = c0 + c1 * (v - v0) + c2 * (v - v0) ** 2
    line = fit_pi_line(v, v, f)
    for x in (v0 - 1.2, v0, v0 + 0.7):
        ref = c0 + c1 * (x - v0) + c2 * (x - v0) ** 2
        assert line.saving_pct(x, ref) == pytest.approx(0.0, abs=1e-8)
        assert line.saving_pct(x, 0.98 * ref) == pytest.approx(2.0, abs=1e-8)
    assert line.is_monotone()


def _frontier(plant_offset_pct: float = 0.0, hole: bool = False) -> Frontier:
    v = np.array([29.0, 30.0, 31.0])
    f = np.array([1.0, 1.1, 1.3])
    pf = f * (1 + plant_offset_pct / 100.0)
    if hole:
        pf = pf.copy()
        pf[1] = math.nan
    return Frontier(target_avg_speed_mps=v, model_avg_speed_mps=v, model_fuel_kg=f, model_fuel_ke_kg=f,
                    plant_avg_speed_mps=v.copy(), plant_fuel_kg=pf, plant_fuel_ke_kg=pf, plant_v_end_mps=v.copy())


def test_frontier_gaps_on_the_model_and_on_the_plant():
    fr = _frontier(plant_offset_pct=1.0)
    assert fr.model_gap(29.5, 1.05).gap_pct == pytest.approx(0.0, abs=1e-10)
    assert fr.plant_gap(29.5, 1.05 * 1.01).gap_pct == pytest.approx(0.0, abs=1e-10)
    assert fr.plant_vs_model_pct == pytest.approx([1.0, 1.0, 1.0], abs=1e-10)
    rows = fr.points(3000.0)
    assert len(rows) == 3 and rows[0]["plant_vs_model_pct"] == pytest.approx(1.0, abs=1e-10)
    assert rows[0]["mpg_ke"] > 0 and rows[0]["fuel_ke_kg"] == 1.0


def test_a_failed_replay_is_a_hole_in_the_plant_frontier():
    fr = _frontier(hole=True)
    assert fr.plant_ok.tolist() == [True, False, True]
    assert fr.plant_gap(30.0, 1.15).gap_pct == pytest.approx(0.0, abs=1e-10)  # interpolated across the hole
    assert math.isnan(fr.plant_vs_model_pct[1])
    only_one = _frontier(hole=True)
    object.__setattr__(only_one, "plant_fuel_ke_kg", np.array([1.0, math.nan, math.nan]))
    assert math.isnan(only_one.plant_gap(30.0, 1.1).gap_pct)


def test_frontier_optima_at_the_same_speed_count_once():
    # On a climb the vehicle cannot drive faster: every target above its best speed ends at it. Those optima are one
    # point, with their least fuel; a frontier of one distinct speed gives no gap, never an error.
    from ecocruise.evaluation import frontier_gap

    gap = frontier_gap(np.array([20.0, 21.0, 21.0, 21.0]), np.array([1.0, 1.2, 1.1, 1.3]), 20.5, 1.05)
    assert gap.frontier_fuel_kg == pytest.approx(1.05) and gap.gap_pct == pytest.approx(0.0, abs=1e-12)
    assert not gap.extrapolated
    one = frontier_gap(np.array([21.0, 21.0]), np.array([1.1, 1.2]), 21.0, 1.1)
    assert np.isnan(one.gap_pct) and not one.extrapolated
