"""The powertrain at any gear: tractive capability, the scheduled gear and its fuel, checked against the plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecocruise.model import (
    DEFAULT_MAX_ENGINE_SPEED_FRACTION,
    FORD_ESCAPE_2015,
    Road,
    ShiftSchedule,
    engine_fuel_rate_in_gear_kg_h,
    engine_fuel_rate_kg_h,
    engine_speed_rad_s,
    equilibrium_torque_nm,
    fuel_rate_kg_h,
    full_load_torque_nm,
    gear_for_force,
    gear_request_limits_6th_nm,
    max_tractive_torque_6th_nm,
    scheduled_fuel_rate_kg_h,
)
from ecocruise.plant import Plant, PlantParams

P = FORD_ESCAPE_2015
PT = P.powertrain
RATIOS = PT.gear_ratios


def _t6_max_by_hand(v: float, fraction: float = 0.95) -> float:
    """The definition, one gear at a time."""
    best = -math.inf
    for g in range(1, PT.n_gears + 1):
        w = float(engine_speed_rad_s(v, P, g))
        if PT.idle_speed_rad_s <= w <= fraction * PT.max_speed_rad_s:
            best = max(best, float(full_load_torque_nm(w, P)) * RATIOS[g - 1] / RATIOS[-1])
    if float(engine_speed_rad_s(v, P, 1)) < PT.idle_speed_rad_s:
        best = max(best, float(full_load_torque_nm(PT.idle_speed_rad_s, P)) * RATIOS[0] / RATIOS[-1])
    if best == -math.inf:
        best = float(full_load_torque_nm(engine_speed_rad_s(v, P, PT.n_gears), P))
    return best


def _t6_hold(v: float, grade: float) -> float:
    """The plant's steady request on ``grade`` at ``v`` (its road loads use sin and cos of the slope angle)."""
    th = math.atan(grade)
    f = PT.mass_kg * (P.alpha1 * math.sin(th) + P.alpha2 * math.cos(th) + P.alpha3 * v + P.alpha4 * v * v)
    return f * PT.wheel_radius_m / (RATIOS[-1] * PT.final_drive * PT.driveline_efficiency)


# ---------------------------------------------------------------------------------------------------
# T6_max(V)
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("v", [0.5, 1.0, 1.9, 5.0, 12.0, 17.0, 20.0, 22.0, 25.0, 28.0, 30.0, 33.0, 45.0, 70.0,
                               91.0, 95.0, 120.0])
def test_max_tractive_torque_is_the_best_gear_within_limits(v):
    assert float(max_tractive_torque_6th_nm(v, P)) == pytest.approx(_t6_max_by_hand(v), rel=1e-12)


def test_max_tractive_torque_figures():
    # 6th gear alone gives 212 Nm at 25 m/s and 235 Nm at 30 m/s (below the 249.5 Nm peak); 5th, 4th and 3rd
    # deliver far more force: at 25 m/s 3rd gear (4280 rpm, 246 Nm) gives 631 Nm in 6th-gear terms.
    assert float(full_load_torque_nm(engine_speed_rad_s(25.0, P), P)) == pytest.approx(212.0, abs=0.5)
    assert float(max_tractive_torque_6th_nm(25.0, P)) == pytest.approx(631.1, abs=0.1)
    assert float(max_tractive_torque_6th_nm(30.0, P)) == pytest.approx(602.3, abs=0.1)
    v = np.linspace(2.0, 60.0, 300)
    assert np.all(max_tractive_torque_6th_nm(v, P) > 249.5)


def test_max_tractive_torque_ends():
    # Below first gear's idle speed: first gear at idle (the converter's multiplication left out).
    at_idle = float(full_load_torque_nm(PT.idle_speed_rad_s, P)) * RATIOS[0] / RATIOS[-1]
    np.testing.assert_allclose(max_tractive_torque_6th_nm([0.2, 1.0, 1.5], P), at_idle, rtol=1e-12)
    # Above 6th gear's speed fraction no gear is within limits: 6th gear's own full load (the table's end).
    assert float(max_tractive_torque_6th_nm(100.0, P)) == pytest.approx(PT.full_load_nm[-1])


def test_max_tractive_torque_shapes_and_fraction():
    assert max_tractive_torque_6th_nm(25.0, P).shape == ()
    assert max_tractive_torque_6th_nm(np.ones((2, 3)) * 25.0, P).shape == (2, 3)
    # A lower speed fraction drops 3rd gear at 25 m/s (4280 rpm > 0.6 * 6500): 4th (483.6 Nm) is then the best.
    assert float(max_tractive_torque_6th_nm(25.0, P, 0.6)) == pytest.approx(_t6_max_by_hand(25.0, 0.6))
    assert float(max_tractive_torque_6th_nm(25.0, P, 0.6)) < float(max_tractive_torque_6th_nm(25.0, P))
    with pytest.raises(ValueError, match="max_engine_speed_fraction"):
        max_tractive_torque_6th_nm(25.0, P, 1.5)


def test_default_speed_fraction_is_the_plants():
    assert DEFAULT_MAX_ENGINE_SPEED_FRACTION == ShiftSchedule().max_engine_speed_fraction == 0.95


# ---------------------------------------------------------------------------------------------------
# The scheduled gear
# ---------------------------------------------------------------------------------------------------

def test_gear_for_force_is_the_plants_initial_gear():
    """Same rule as ``Plant._initial_gear`` over the whole operating range (random speeds and requests)."""
    plant = Plant(Road("flat", 30.0, np.zeros(10)), PlantParams(vehicle=P), v0_mps=25.0)
    rng = np.random.default_rng(7)
    v = rng.uniform(1.0, 60.0, 3000)
    t6 = rng.uniform(-300.0, 1300.0, 3000)
    ours = gear_for_force(v, t6, P)
    theirs = np.array([plant._initial_gear(float(a), float(b)) for a, b in zip(v, t6, strict=True)])
    np.testing.assert_array_equal(ours, theirs)
    assert set(np.unique(ours)) == {1, 2, 3, 4, 5, 6}


def test_gear_for_force_figures():
    # Cruise holds 6th; above 6th gear's full load (212 Nm at 25 m/s) the schedule kicks down to 5th, then
    # 4th once 5th is out of force; below 18.5 m/s a heavy pedal downshifts on the line already.
    assert int(gear_for_force(25.0, 120.0, P)) == 6
    assert int(gear_for_force(25.0, 211.0, P)) == 6
    assert int(gear_for_force(25.0, 214.0, P)) == 5
    assert int(gear_for_force(25.0, 330.0, P)) == 4
    assert int(gear_for_force(17.0, 170.0, P)) == 5
    assert int(gear_for_force(30.0, -100.0, P)) == 6
    assert gear_for_force(np.full((2, 3), 25.0), 100.0, P).shape == (2, 3)
    # The schedule is a parameter: a kickdown at 80 % pedal leaves 6th earlier.
    assert int(gear_for_force(25.0, 180.0, P, ShiftSchedule(kickdown_pedal=0.8, upshift_max_pedal=0.7))) == 5


def test_gear_request_limits_give_the_gear():
    v = np.linspace(5.0, 45.0, 81)[:, None]
    t6 = np.linspace(-200.0, 900.0, 111)[None, :]
    lo, hi = gear_request_limits_6th_nm(v, P)
    assert lo.shape == hi.shape == (6, 81, 1)
    ok = (t6[None] >= lo) & (t6[None] <= hi)
    highest = np.where(ok.any(axis=0), 6 - np.argmax(ok[::-1], axis=0), 0)
    gear = gear_for_force(v, t6, P)
    np.testing.assert_array_equal(gear[highest > 0], highest[highest > 0])
    lo6, hi6 = gear_request_limits_6th_nm(v, P, gear=6)
    np.testing.assert_array_equal(hi6, hi[-1])
    with pytest.raises(ValueError, match="gear"):
        gear_request_limits_6th_nm(25.0, P, gear=7)


def test_every_force_up_to_t6_max_is_delivered():
    """A request up to T6_max(V) gets a gear whose engine torque is within its full load (kickdown pedal 1)."""
    v = np.repeat(np.linspace(15.0, 40.0, 51), 60)
    t6 = np.tile(np.linspace(0.0, 1.0, 60), 51) * max_tractive_torque_6th_nm(v, P)
    gear = gear_for_force(v, t6, P)
    ratio = np.asarray(RATIOS)[gear - 1]
    w = v * ratio * PT.final_drive / PT.wheel_radius_m
    assert np.all(t6 * RATIOS[-1] / ratio <= full_load_torque_nm(np.maximum(w, PT.idle_speed_rad_s), P) + 1e-9)
    assert np.all(w <= 0.95 * PT.max_speed_rad_s + 1e-9)


# ---------------------------------------------------------------------------------------------------
# Fuel in a gear
# ---------------------------------------------------------------------------------------------------

def test_engine_fuel_rate_in_gear():
    v, t6 = 25.0, 240.0
    for g in range(1, 7):
        w = v * RATIOS[g - 1] * PT.final_drive / PT.wheel_radius_m
        expect = float(engine_fuel_rate_kg_h(w, t6 * RATIOS[-1] / RATIOS[g - 1], P))
        assert float(engine_fuel_rate_in_gear_kg_h(v, t6, g, P)) == pytest.approx(expect, rel=1e-12)
    # In 6th gear it is eq. 2 at (V, T6), up to the rounding of V -> omega -> V.
    assert float(engine_fuel_rate_in_gear_kg_h(v, t6, 6, P)) == pytest.approx(float(fuel_rate_kg_h(v, t6, P)),
                                                                              rel=1e-13)
    # On overrun the engine torque is T6 eta^2 i6 / i_g: above the motoring torque it burns the bridge's fuel,
    # at or below it nothing (the injection cut).
    w4 = v * RATIOS[3] * PT.final_drive / PT.wheel_radius_m
    te = -50.0 * PT.driveline_efficiency ** 2 * RATIOS[-1] / RATIOS[3]
    assert float(engine_fuel_rate_in_gear_kg_h(v, -50.0, 4, P)) == pytest.approx(
        float(engine_fuel_rate_kg_h(w4, te, P)), rel=1e-12)
    assert float(engine_fuel_rate_in_gear_kg_h(v, -50.0, 4, P)) > 0.0
    assert float(engine_fuel_rate_in_gear_kg_h(v, -150.0, 4, P)) == 0.0
    np.testing.assert_allclose(engine_fuel_rate_in_gear_kg_h([20.0, 30.0], 200.0, np.array([5, 4]), P),
                               [engine_fuel_rate_in_gear_kg_h(20.0, 200.0, 5, P),
                                engine_fuel_rate_in_gear_kg_h(30.0, 200.0, 4, P)])
    for bad in (0, 7, 2.5):
        with pytest.raises(ValueError, match="gear"):
            engine_fuel_rate_in_gear_kg_h(v, t6, bad, P)


def test_scheduled_fuel_is_eq2_bit_for_bit_in_top_gear():
    rng = np.random.default_rng(3)
    v = rng.uniform(15.0, 35.0, 5000)
    t6 = rng.uniform(-100.0, 700.0, 5000)
    sched = scheduled_fuel_rate_kg_h(v, t6, P)
    top = gear_for_force(v, t6, P) == 6
    assert 0.2 < top.mean() < 0.9
    np.testing.assert_array_equal(sched[top], fuel_rate_kg_h(v, t6, P)[top])
    gear = gear_for_force(v, t6, P)
    np.testing.assert_allclose(sched[~top], engine_fuel_rate_in_gear_kg_h(v[~top], t6[~top], gear[~top], P),
                               rtol=1e-15)


@pytest.mark.parametrize("v", [22.0, 25.0, 27.0, 30.0])
def test_kickdown_on_a_4pct_climb_burns_less_than_eq2_in_6th(v):
    """The plant's 5th gear holds a +4 % climb for 8.6-11.7 % less fuel than eq. 2 extrapolated in 6th."""
    t6 = float(equilibrium_torque_nm(v, 0.04, P))
    assert int(gear_for_force(v, t6, P)) == 5
    saving = 1.0 - float(scheduled_fuel_rate_kg_h(v, t6, P)) / float(fuel_rate_kg_h(v, t6, P))
    assert 0.08 < saving < 0.13


# ---------------------------------------------------------------------------------------------------
# Against the plant in steady state
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("v", [19.0, 21.0, 25.0, 30.0])
@pytest.mark.parametrize("grade", [0.05, 0.06, 0.07, 0.08])
def test_gear_and_fuel_match_the_plant_on_a_climb(v, grade):
    """Cruise in 6th on the flat, then hold the request that keeps ``v`` on the climb: the plant kicks down
    (and on the lines, downshifts) to the gear of :func:`gear_for_force`, and burns its fuel.

    Measured over the last 600 m of 3.6 km of climb: same gear in all 16 cases; the fuel rate is within
    0.001 % of ``engine_fuel_rate_in_gear_kg_h`` at the plant's mean speed, which the shift's torque hole
    leaves 0.01-0.03 m/s below ``v`` (within 0.15 % at ``v`` itself).
    """
    road = Road("climb", 30.0, np.concatenate([np.zeros(10), np.full(130, grade)]))
    plant = Plant(road, PlantParams(vehicle=P), v0_mps=v)
    for _ in range(10):
        plant.advance(_t6_hold(v, 0.0), 30.0)
    assert plant.state.gear == 6
    t6 = _t6_hold(v, grade)
    logs = [plant.advance(t6, 30.0) for _ in range(120)]
    tail = logs[-20:]
    dur = tail[-1].t_end_s - tail[0].t_start_s
    rate = sum(seg.fuel_kg for seg in tail) / dur * 3600.0
    v_mean = 600.0 / dur
    gear = int(gear_for_force(v, t6, P))
    assert gear < 6 and plant.state.gear == gear
    assert all(seg.gear_end == gear and seg.n_shifts == 0 for seg in tail)
    assert rate == pytest.approx(float(engine_fuel_rate_in_gear_kg_h(v_mean, t6, gear, P)), rel=1e-4)
    assert rate == pytest.approx(float(scheduled_fuel_rate_kg_h(v, t6, P)), rel=2e-3)
    assert abs(v_mean - v) < 0.05


def test_max_sustained_speed_is_where_the_force_runs_out():
    from ecocruise.model import equilibrium_torque_nm, max_sustained_speed_mps, max_tractive_torque_6th_nm

    top = max_sustained_speed_mps(P)
    assert 45.0 < top < 60.0  # 133 kW against the paper's road load
    assert max_tractive_torque_6th_nm(top, P) >= equilibrium_torque_nm(top, 0.0, P)
    assert max_tractive_torque_6th_nm(top + 0.02, P) < equilibrium_torque_nm(top + 0.02, 0.0, P)
    assert max_sustained_speed_mps(P, grade=0.05) < top
