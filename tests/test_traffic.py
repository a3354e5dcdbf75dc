"""Lead vehicles, the spacing policy, the safety filter on the plant and the baseline ACC."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecocruise.cli import main
from ecocruise.control import (
    ACC,
    PI,
    EcoLMPC,
    SafetyFilter,
    SpacingPolicy,
    builtin_lead,
    ego_brake_limit_mps2,
    safe_distance_m,
    simulate,
    stopping_distance_m,
)
from ecocruise.model import (
    LeadFileError,
    LeadScenario,
    LeadTrajectory,
    Road,
    builtin_vehicle,
    constant_lead,
    cut_in_lead,
    hard_braking_lead,
    load_lead_csv,
)

CAR = builtin_vehicle("paper-escape")
TRUCK = builtin_vehicle("truck-40t")


def flat(length_m: float = 12000.0) -> Road:
    return Road("flat", 30.0, np.zeros(int(length_m / 30.0)))


# --- analytic cases -----------------------------------------------------------------------------------

def test_safe_distance_formula():
    pol = SpacingPolicy(standstill_m=5.0, reaction_s=0.3, ego_brake_mps2=6.0, lead_brake_mps2=8.0)
    # 25 m/s behind 20 m/s: 5 + 25*0.3 + 625/12 - 400/16 = 5 + 7.5 + 52.083 - 25
    assert float(safe_distance_m(25.0, 20.0, pol, CAR)) == pytest.approx(39.5833333, abs=1e-6)
    # a faster lead: no stopping term
    assert float(safe_distance_m(20.0, 30.0, pol, CAR)) == pytest.approx(5.0 + 6.0, abs=1e-12)
    assert float(stopping_distance_m(25.0, 25.0, 5.0, 6.0, 6.0)) == pytest.approx(5.0, abs=1e-12)


def test_braking_limits_of_the_vehicles():
    assert ego_brake_limit_mps2(CAR) == pytest.approx(6.0)  # 15 kN on the car: capped at 6 m/s^2
    pt = TRUCK.powertrain
    assert ego_brake_limit_mps2(TRUCK) == pytest.approx(pt.brake_max_n / pt.mass_kg)  # 150 kN / 40.9 t = 3.67
    assert 3.6 < ego_brake_limit_mps2(TRUCK) < 3.7


def test_lead_distance_is_the_integral_of_its_speed():
    lead = hard_braking_lead(25.0, brake_at_s=60.0, decel_mps2=3.0, to_fraction=0.6)
    t_end_brake = 60.0 + 10.0 / 3.0
    assert float(lead.distance_at(60.0)) == pytest.approx(1500.0, abs=1e-9)
    assert float(lead.distance_at(t_end_brake)) == pytest.approx(1500.0 + (25.0 + 15.0) / 2 * 10.0 / 3.0, abs=1e-9)
    assert float(lead.speed_at(t_end_brake)) == pytest.approx(15.0)
    assert lead.accel_at(61.0) == pytest.approx(-3.0)
    t = np.linspace(0.0, 200.0, 20001)
    numeric = np.concatenate(([0.0], np.cumsum(np.diff(t) * 0.5 * (lead.speed_at(t)[1:] + lead.speed_at(t)[:-1]))))
    np.testing.assert_allclose(lead.distance_at(t), numeric, atol=1e-6)


def test_lead_csv_by_distance_becomes_time(tmp_path):
    f = tmp_path / "lead.csv"
    f.write_text("distance_m,speed_mps\n0,20\n1000,20\n1500,30\n")
    lead = load_lead_csv(f)
    np.testing.assert_allclose(lead.time_s, [0.0, 50.0, 50.0 + 500.0 / 25.0])


@pytest.mark.parametrize(("content", "fragment"), [
    ("time_s,speed_mps\n0,20\n5,21\n4,22\n", "time goes backwards"),
    ("distance_m,speed_mps\n0,20\n100,21\n50,22\n", "distance goes backwards"),
    ("time_s,speed_mps\n0,20\n10,2\n", "below 5 m/s"),
    ("time_s,v\n0,20\n10,20\n", "needs columns"),
    ("time_s,speed_mps\n0,20\n", "at least two rows"),
])
def test_bad_lead_files(tmp_path, content, fragment):
    f = tmp_path / "lead.csv"
    f.write_text(content)
    with pytest.raises(LeadFileError, match=fragment) as exc:
        load_lead_csv(f)
    assert "lead.csv" in str(exc.value) and "\n" not in str(exc.value)


def test_lead_scenario_validation():
    traj = constant_lead(20.0)
    with pytest.raises(ValueError, match="ahead of the ego"):
        LeadScenario(traj, initial_gap_m=-5.0)
    with pytest.raises(ValueError, match="ahead of the ego"):
        LeadScenario(traj, initial_gap_m=0.0)
    with pytest.raises(ValueError, match="backwards"):
        LeadTrajectory(np.array([0.0, 2.0, 1.0]), np.array([20.0, 20.0, 20.0]))
    with pytest.raises(ValueError, match="0.8-3"):
        SpacingPolicy(t_gap_s=0.5)


# --- invariants -----------------------------------------------------------------------------------------

@settings(max_examples=200, deadline=None)
@given(v=st.floats(5.0, 40.0), vl=st.floats(5.0, 40.0), gap=st.floats(1.0, 200.0), dgap=st.floats(0.1, 50.0),
       al=st.floats(-3.0, 2.0))
def test_filter_cap_grows_with_the_gap_and_never_asks_beyond_the_brakes(v, vl, gap, dgap, al):
    filt = SafetyFilter(SpacingPolicy(), CAR)
    a1 = filt.accel_cap_mps2(v, gap, vl, al)
    a2 = filt.accel_cap_mps2(v, gap + dgap, vl, al)
    assert a2 >= a1 - 1e-12
    assert a1 >= -ego_brake_limit_mps2(CAR) - 1e-12


# --- closed loop on the plant ----------------------------------------------------------------------------

def test_filter_keeps_a_lead_blind_pi_behind_a_hard_braking_lead():
    road = flat()
    lead = builtin_lead("hard-brake", road, 25.0, CAR)
    free = simulate(road, PI(params=CAR), 25.0, eval_margin_m=0.0)
    # Without the filter the PI, which does not see the lead, would drive into it (a test that the scenario
    # needs the filter at all): the lead brakes from 25 to 15 m/s at 60 s and the PI holds 25 m/s.
    x_lead = lead.initial_gap_m + lead.trajectory.distance_at(free.time_s)
    assert np.min(x_lead - free.position_m) < 0.0
    res = simulate(road, PI(params=CAR), 25.0, lead=lead, eval_margin_m=0.0)
    f = res.following
    assert f.violations == 0 and f.min_margin_m >= 0.0
    assert f.filter_active_s > 100.0  # measured 434 s (it follows the lead the rest of the road)
    # The audit closes: 5.7e-8 of the engine work is left over the filter's many short, braked advances (4e-14
    # with a lead far ahead); within about three times that.
    assert res.metrics.energy_residual_rel < 1e-12
    assert np.nanmin(res.gap_m) >= f.min_gap_m - 1e-9 >= 5.0 - 1e-9


@pytest.mark.parametrize("vehicle", [CAR, TRUCK], ids=["car", "truck"])
def test_acc_follows_a_slower_lead_at_its_time_gap(vehicle):
    road = flat(15000.0)
    pol = SpacingPolicy(t_gap_s=1.5)
    lead = LeadScenario(constant_lead(18.0), initial_gap_m=100.0)
    res = simulate(road, ACC(params=vehicle, policy=pol), 22.0, lead=lead, spacing=pol, eval_margin_m=0.0)
    f = res.following
    assert f.violations == 0 and f.filter_active_s == 0.0
    assert f.min_time_gap_s >= 1.5  # measured 1.78 on both (5 m + 1.5 s at 18 m/s)
    # Settled behind the lead: its speed and the desired gap d0 + t_gap v (measured within 1e-9 m and m/s).
    assert res.v_mps[-1] == pytest.approx(18.0, abs=0.01)
    assert res.gap_m[-1] == pytest.approx(5.0 + 1.5 * 18.0, abs=0.05)


@pytest.mark.parametrize("vehicle", [CAR, TRUCK], ids=["car", "truck"])
def test_cut_in_gap_recovers_without_hard_braking(vehicle):
    road = flat(12000.0)
    v_ref = 22.0
    lead = cut_in_lead(v_ref, appears_s=60.0)
    res = simulate(road, ACC(params=vehicle), v_ref, lead=lead, eval_margin_m=0.0)
    f = res.following
    assert f.violations == 0
    assert f.min_time_gap_s == pytest.approx(0.8, abs=0.02)  # it enters at 0.8 s
    assert f.max_decel_mps2 <= 3.0 + 0.05  # the ACC's comfort bound (measured 2.996 car, 2.998 truck)
    assert res.gap_m[-1] / res.v_mps[-1] >= 1.5  # recovered to t_gap (measured 1.73 car, 2.07 truck)
    assert f.close_distance_share < 0.03  # measured 0.010 car, 0.009 truck
    # The time below t_gap is that distance at the speeds driven (a few seconds after the cut-in).
    assert 0.0 < f.close_time_s < 0.05 * res.metrics.time_s
    assert f.close_time_s == pytest.approx(f.close_distance_share * f.following_distance_m / 22.0, rel=0.15)


@pytest.mark.parametrize("name", ["pi-cruise", "hard-brake", "hwfet", "cut-in"])
def test_every_builtin_lead_is_safe_for_the_eco_mpc(name):
    road = Road("hill", 30.0, 0.03 * np.sin(np.arange(500) * 30.0 / 1500.0), elevation0_m=100.0)
    lead = builtin_lead(name, road, 25.0, CAR)
    res = simulate(road, EcoLMPC(params=CAR), 25.0, lead=lead, eval_margin_m=0.0)
    assert res.following.violations == 0 and res.following.min_margin_m >= 0.0
    assert res.metrics.energy_residual_rel < 1e-12


# --- the command line ------------------------------------------------------------------------------------

def test_cli_simulate_with_a_lead(capsys):
    code = main(["simulate", "--road", "arp", "--v-ref", "25", "--controller", "acc", "--lead", "hard-brake",
                 "--t-gap", "2", "--json"])
    out, _ = capsys.readouterr()
    assert code == 0
    payload = json.loads(out)
    f = payload["following"]
    assert f["lead"] == "hard-brake" and f["t_gap_s"] == 2.0 and f["violations"] == 0
    assert f["min_time_gap_s"] >= 1.9


@pytest.mark.parametrize(("argv", "fragment"), [
    (["--lead", "LEADFILE"], "time goes backwards"),
    (["--lead", "hard-brake", "--lead-gap", "-5"], "--lead-gap must be > 0"),
    (["--lead", "hard-brake", "--t-gap", "0.5"], "0.8-3"),
    (["--lead", "nosuch.csv"], "nosuch.csv"),
    (["--lead-gap", "20"], "need --lead"),
])
def test_cli_bad_lead_input_is_one_line_exit_2(capsys, tmp_path, argv, fragment):
    bad = tmp_path / "lead.csv"
    bad.write_text("time_s,speed_mps\n0,20\n5,21\n4,22\n")
    argv = [str(bad) if a == "LEADFILE" else a for a in argv]
    code = main(["simulate", "--road", "arp", "--v-ref", "25", "--controller", "pi", *argv, "--json"])
    _, err = capsys.readouterr()
    assert code == 2
    assert err.count("\n") == 1 and fragment in err
