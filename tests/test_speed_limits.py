"""Speed limits and curves: the capped set speed, the plant's ceiling and the controllers under them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecocruise.control import (
    ACC,
    PI,
    ControlOutput,
    EcoLMPC,
    SpeedCeiling,
    SpeedLimitPolicy,
    set_speed_profile,
    simulate,
)
from ecocruise.model import Road, builtin_vehicle, curve_speed_mps

CAR = builtin_vehicle("paper-escape")
TRUCK = builtin_vehicle("truck-40t")


def zoned(n: int = 400, grade_amp: float = 0.03, zone=(150, 220), zone_mps: float = 19.4,
          posted_mps: float = 27.0) -> Road:
    """A hilly road with a posted limit and a lower zone (a village) in the middle."""
    limit = np.full(n, posted_mps)
    limit[zone[0]:zone[1]] = zone_mps
    return Road("zoned", 30.0, grade_amp * np.sin(np.arange(n) * 30.0 / 1500.0), elevation0_m=100.0,
                speed_limit_mps=limit)


# --- the profiles: analytic cases and invariants ------------------------------------------------------------

def test_ceiling_decelerates_to_a_lower_cap_ahead():
    cap = np.array([30.0] * 10 + [20.0] * 5 + [30.0] * 5)
    c = SpeedCeiling(cap, 30.0, 0.5)
    # 100 m before the 20 m/s zone (at 300 m): sqrt(20^2 + 2 * 0.5 * 100) = 22.36 m/s
    assert float(c.at(200.0)) == pytest.approx(math.sqrt(400.0 + 100.0), abs=1e-12)
    assert float(c.at(310.0)) == pytest.approx(20.0, abs=1e-12)
    assert float(c.at(460.0)) == pytest.approx(30.0, abs=1e-12)  # after the zone the cap rises at once
    # The set speed is topped by Vref; an offset lifts every cap.
    assert float(SpeedCeiling(cap, 30.0, 0.5, top_mps=25.0).at(0.0)) == pytest.approx(25.0)
    assert float(SpeedCeiling(cap, 30.0, 0.5, offset_mps=0.7).at(310.0)) == pytest.approx(20.7)


@settings(max_examples=50, deadline=None)
@given(caps=st.lists(st.floats(5.0, 40.0), min_size=2, max_size=30), s=st.floats(0.0, 900.0),
       a=st.floats(0.2, 4.0))
def test_ceiling_is_the_brute_force_minimum_over_the_caps_ahead(caps, s, a):
    cap = np.asarray(caps)
    c = SpeedCeiling(cap, 30.0, a)
    s = min(s, cap.size * 30.0 - 1e-6)
    i = int(s // 30.0)
    starts = np.arange(cap.size) * 30.0
    later = starts > s
    brute = min(cap[i] ** 2, float(np.min(cap[later] ** 2 + 2 * a * (starts[later] - s), initial=np.inf)))
    assert float(c.at(s)) == pytest.approx(math.sqrt(brute), rel=1e-12)


def test_reference_time_is_the_integral_of_the_profile():
    cap = np.array([30.0] * 10 + [15.0] * 5 + [30.0] * 5)
    c = SpeedCeiling(cap, 30.0, 0.5, top_mps=25.0)
    s = np.linspace(0.0, 555.0, 200001)
    exact = float(np.sum(np.diff(s) / c.at(0.5 * (s[1:] + s[:-1]))))
    assert c.time_to_s(555.0) == pytest.approx(exact, rel=1e-6)  # Simpson per segment


def test_curve_speed_and_the_cap_of_a_road():
    assert float(curve_speed_mps(1 / 200.0, 2.0)) == pytest.approx(20.0)
    assert math.isinf(float(curve_speed_mps(0.0)))
    road = Road("bend", 30.0, np.zeros(6), speed_limit_mps=[25.0] * 6, curvature_per_m=[0, 0, 1 / 100, 0, 0, 0])
    np.testing.assert_allclose(road.speed_cap_mps(2.0), [25, 25, math.sqrt(200.0), 25, 25, 25])


def test_a_limit_below_five_mps_is_refused_with_the_position():
    with pytest.raises(ValueError, match=r"speed limit of 4 at 30 m"):
        Road("slow", 30.0, np.zeros(3), speed_limit_mps=[20.0, 4.0, 20.0])
    with pytest.raises(ValueError, match="below|must be"):
        SpeedLimitPolicy(allowance_mps=0.2, filter_margin_mps=0.3)


# --- on the plant ----------------------------------------------------------------------------------------

class FullThrottle:
    """A controller that always asks for everything: only the plant's ceiling keeps it within the limits."""

    substeps = 1
    name = "full-throttle"

    def __init__(self, params) -> None:  # noqa: ANN001
        self.params = params

    def reset(self, road, v_ref_mps) -> None:  # noqa: ANN001
        pass

    def act(self, obs) -> ControlOutput:  # noqa: ANN001
        return ControlOutput(torque_nm=1.0e5, compute_s=0.0)


@pytest.mark.parametrize("vehicle", [CAR, TRUCK], ids=["car", "truck"])
def test_no_controller_passes_the_limit_plus_the_allowance(vehicle):
    road = zoned(posted_mps=24.0, zone_mps=15.0)
    v_ref = 22.0
    for ctrl in (FullThrottle(vehicle), PI(params=vehicle), ACC(params=vehicle), EcoLMPC(params=vehicle)):
        res = simulate(road, ctrl, v_ref, eval_margin_m=0.0)
        lim = res.limits
        assert lim.violations == 0, ctrl.name
        assert lim.max_excess_mps <= lim.allowance_mps, ctrl.name
        assert res.metrics.energy_residual_rel < 1e-12  # every joule, through the filter's short advances
    # Full throttle rides the ceiling, cap + allowance - margin = cap + 0.7 m/s.
    full = simulate(road, FullThrottle(vehicle), v_ref, eval_margin_m=0.0)
    assert 0.4 < full.limits.max_excess_mps <= 1.0
    assert full.limits.filter_active_s > 0.5 * full.metrics.time_s


def test_pi_holds_the_capped_set_speed_and_slows_before_the_zone():
    road = Road("flat", 30.0, np.zeros(400), speed_limit_mps=np.r_[np.full(150, 30.0), np.full(100, 20.0),
                                                                     np.full(150, 30.0)])
    res = simulate(road, PI(params=CAR), 25.0, eval_margin_m=0.0)
    zone = slice(170, 250)  # 20 segments into the zone, settled
    np.testing.assert_allclose(res.v_mps[zone], 20.0, atol=0.1)  # measured within 0.01 m/s
    assert res.v_mps[150] <= 20.0 + 1.0  # at the sign (measured 20.56)
    assert res.v_mps[-1] == pytest.approx(25.0, abs=0.1)  # back at Vref after the zone
    assert res.limits.violations == 0


def test_the_eco_mpc_band_follows_the_capped_set_speed():
    road = zoned()
    eco = simulate(road, EcoLMPC(params=CAR), 25.0)
    pi = simulate(road, PI(params=CAR), 25.0)
    assert eco.limits.violations == 0
    # The plan respects the caps: the plant's ceiling hardly acts (measured 3.0 s against 563 s of a band about
    # Vref on rp1).
    assert eco.limits.filter_active_s < 0.02 * eco.metrics.time_s
    # It holds the capped set speed's average as PI does (measured 24.15 against 24.06 m/s on rp1).
    assert eco.metrics.avg_speed_mps == pytest.approx(pi.metrics.avg_speed_mps, abs=0.3)


def test_eco_under_limits_uses_no_more_fuel_than_pi_at_equal_average_speed():
    """The PI line under the same limits (set speeds around Vref), interpolated at the eco run's average."""
    road = zoned()
    eco = simulate(road, EcoLMPC(params=CAR), 25.0)
    line = [simulate(road, PI(params=CAR), v) for v in (24.0, 25.0, 26.0)]
    speeds = np.array([r.metrics.avg_speed_mps for r in line])
    fuels = np.array([r.metrics.fuel_ke_kg for r in line])
    assert speeds.min() <= eco.metrics.avg_speed_mps <= speeds.max()
    pi_at_eco = float(np.interp(eco.metrics.avg_speed_mps, speeds, fuels))
    assert eco.metrics.fuel_ke_kg < pi_at_eco


def test_a_run_under_limits_reports_them():
    road = zoned()
    res = simulate(road, PI(params=CAR), 25.0)
    assert res.speed_cap_mps is not None and res.speed_cap_mps.size == road.n_segments
    assert "limits_violations" in res.summary()
    assert set_speed_profile(Road("plain", 30.0, np.zeros(100)), 25.0, SpeedLimitPolicy()) is None


def test_cli_simulate_on_a_road_with_limits_reports_them(tmp_path, capsys):
    import json

    from ecocruise.cli import main
    from ecocruise.model import write_csv_road

    n = 400
    limit = np.full(n, 26.0)
    limit[150:250] = 19.0
    path = write_csv_road(Road("zoned", 30.0, 0.02 * np.sin(np.arange(n) / 20.0), speed_limit_mps=limit),
                          tmp_path / "zoned.csv")
    code = main(["simulate", "--road", str(path), "--v-ref", "25", "--controller", "lmpc", "--json"])
    out, _ = capsys.readouterr()
    assert code == 0
    lim = json.loads(out)["limits"]
    assert lim["violations"] == 0 and lim["max_excess_mps"] <= lim["allowance_mps"]
