"""PI's downhill brake offset: none is today's PI bit for bit; with one, a descent runs on engine braking up to the
brake speed Vref + offset and the brakes hold that speed (a truck cruise control's downhill speed control)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecocruise.control import PI, PIGains, simulate
from ecocruise.model import FORD_ESCAPE_2015, Road, builtin_vehicle

OFFSET_MPS = 5.0 / 3.6  # a common default of a truck's downhill speed control, 5 km/h
V_REF = 22.0
DS = 30.0


def _road(name: str, *stretches: tuple[int, float]) -> Road:
    """A road of ``(segments of 30 m, grade)`` stretches."""
    return Road(name, DS, np.concatenate([np.full(n, g) for n, g in stretches]))


# --- no offset: the PI of the paper ----------------------------------------------------------------------------

#: A hill for the car: 1.5 km flat, 1.5 km at +3 %, 1.5 km at -4 % (the PI brakes), then flat.
CAR_HILL = _road("hill", (50, 0.0), (50, 0.03), (50, -0.04), (150, 0.0))
#: ``simulate(CAR_HILL, PI(), 30.0)`` by the code before the brake offset existed.
CAR_HILL_BEFORE = {"fuel_kg": 0.25537427720030365, "fuel_ke_kg": 0.2553753986358822,
                   "brake_energy_j": 3225.640269716634}


def test_no_offset_is_the_pi_without_one_bit_for_bit():
    default = simulate(CAR_HILL, PI(params=FORD_ESCAPE_2015), 30.0)
    explicit = PIGains(kp_nm_per_mps=100.0, ki_nm_per_m=15.0, torque_min_nm=-250.0, torque_max_nm=None,
                       brake_offset_mps=0.0)
    assert PIGains.for_vehicle(FORD_ESCAPE_2015) == explicit
    run = simulate(CAR_HILL, PI(gains=explicit, params=FORD_ESCAPE_2015), 30.0)
    for name in ("v_mps", "time_s", "torque_request_nm", "brake_force_n", "fuel_kg_cum", "fuel_cut_s", "mode"):
        assert np.array_equal(getattr(run, name), getattr(default, name)), name
    # And the figures of the code before (another machine's floating point may differ in the last bits).
    for key, value in CAR_HILL_BEFORE.items():
        assert getattr(run.metrics, key) == pytest.approx(value, rel=1e-12), key
    assert run.metrics.brake_energy_j > 1e3  # it does brake at the set speed on the descent


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf, True, "1.4"])
def test_the_offset_must_be_a_finite_speed_of_at_least_zero(bad):
    with pytest.raises(ValueError, match="brake_offset_mps"):
        PIGains(brake_offset_mps=bad)
    with pytest.raises(ValueError, match="brake_offset_mps"):
        PIGains.for_vehicle(FORD_ESCAPE_2015, brake_offset_mps=bad)


def test_for_vehicle_keeps_the_gains_and_adds_the_offset():
    truck = builtin_vehicle("truck-40t")
    with_offset = PIGains.for_vehicle(truck, brake_offset_mps=OFFSET_MPS)
    assert with_offset.brake_offset_mps == OFFSET_MPS
    assert with_offset == PIGains(**{**PIGains.for_vehicle(truck).__dict__, "brake_offset_mps": OFFSET_MPS})


# --- the truck with an offset on its descents ------------------------------------------------------------------

#: 1.98 km flat, 300 m at -2 % (the truck gains about 1 m/s, below the brake speed), 3.3 km flat, 3 km at -4 %
#: (it reaches the brake speed), 8 km flat.
DESCENTS = _road("descents", (66, 0.0), (10, -0.02), (110, 0.0), (100, -0.04), (267, 0.0))
GENTLE = slice(66, 76)
STEEP = slice(186, 286)
AFTER = 286


@pytest.fixture(scope="module")
def truck_runs():
    truck = builtin_vehicle("truck-40t")
    return {off: simulate(DESCENTS, PI(gains=PIGains.for_vehicle(truck, brake_offset_mps=off), params=truck), V_REF,
                          eval_margin_m=0.0)
            for off in (0.0, OFFSET_MPS)}


def test_below_the_brake_speed_the_truck_never_brakes(truck_runs):
    run, without = truck_runs[OFFSET_MPS], truck_runs[0.0]
    v_seg = np.maximum(run.v_mps[:-1], run.v_mps[1:])
    below = v_seg < V_REF + OFFSET_MPS
    assert below[GENTLE].all()  # the gentle descent stays below it: 22.97 m/s at most (measured)
    assert np.all(run.brake_force_n[below] == 0.0)
    # Without the offset the PI brakes on both descents to hold Vref (4.4 kN on the gentle one, measured).
    assert without.brake_force_n[GENTLE].max() > 1000.0
    # With it the truck gains speed on the gentle descent instead (0.97 m/s measured, 0.41 m/s without).
    assert run.v_mps[GENTLE].max() > V_REF + 0.5 > without.v_mps[GENTLE].max()


def test_above_it_the_brakes_hold_the_brake_speed(truck_runs):
    run = truck_runs[OFFSET_MPS]
    # The proportional brake loop settles 0.806 m/s above the brake speed on the 4 % descent (measured): it needs
    # about 10 kN of brakes, 0.8 m/s of overspeed at the loop's gain.
    assert V_REF + OFFSET_MPS < run.v_mps.max() < V_REF + OFFSET_MPS + 2.4
    assert run.brake_force_n[STEEP].max() > 5000.0
    assert run.metrics.brake_energy_j < truck_runs[0.0].metrics.brake_energy_j


def test_the_fuel_is_cut_on_the_descents(truck_runs):
    run = truck_runs[OFFSET_MPS]
    dt = np.diff(run.time_s)
    # The injection is cut for most of each descent (the rest is the run-in from cruise torque to the cut).
    assert run.fuel_cut_s[GENTLE].sum() > 0.75 * dt[GENTLE].sum()  # 10.8 of 13.3 s measured
    assert run.fuel_cut_s[STEEP].sum() > 0.9 * dt[STEEP].sum()  # 123.3 of 124.4 s measured
    assert np.all(run.mode[STEEP][5:] == 1)  # CUT
    gentle_fuel = run.fuel_kg_cum[GENTLE.stop] - run.fuel_kg_cum[GENTLE.start]
    assert gentle_fuel < 0.2 * np.diff(run.fuel_kg_cum)[:GENTLE.start].mean() * (GENTLE.stop - GENTLE.start)


def test_the_integrator_does_not_wind_down_on_the_floor(truck_runs):
    # After 2 minutes on the engine-braking floor the truck returns to Vref without undershooting it: 21.915 m/s
    # at the least (measured; a wound-down integrator would drop it by metres per second). The PI that brakes at
    # Vref (no offset) dips to 21.17 m/s there.
    run = truck_runs[OFFSET_MPS]
    assert run.v_mps[AFTER:].min() > V_REF - 0.25
    assert run.v_mps[-1] == pytest.approx(V_REF, abs=0.02)


def test_the_command_line_runs_the_vehicles_own_pi_baseline(capsys, tmp_path):
    import json

    from ecocruise.cli import main
    from ecocruise.evaluation import vehicle_set_points
    from ecocruise.model import builtin_road, write_csv_road

    truck = builtin_vehicle("truck-40t")
    road = builtin_road("arp").segment(0, 9000.0)
    path = tmp_path / "arp9.csv"
    write_csv_road(road, path)
    assert main(["simulate", "--road", str(path), "--v-ref", "22", "--vehicle", "truck-40t", "--controller", "pi",
                 "--json"]) == 0
    cli = json.loads(capsys.readouterr().out)
    offset = vehicle_set_points(truck).pi_brake_offset_mps
    ref = simulate(road, PI(gains=PIGains.for_vehicle(truck, brake_offset_mps=offset), params=truck), 22.0)
    plain = simulate(road, PI(params=truck), 22.0)
    assert offset > 0 and cli["fuel_kg"] == pytest.approx(ref.metrics.fuel_kg, rel=1e-9)
    assert cli["fuel_kg"] != pytest.approx(plain.metrics.fuel_kg, rel=1e-3)  # not the PI that brakes at Vref
