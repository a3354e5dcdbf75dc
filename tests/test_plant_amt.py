"""The plant with a 40 t long-haul truck behind a 12-speed AMT: dry clutch, traction-interrupting shifts, diesel."""

from __future__ import annotations

import math

import numpy as np
import pytest

from _truck import RATED_POWER_W, RPM, TRACTION_INTERRUPTION_S, drag_coefficients, truck, truck_plant_params
from ecocruise.model import (
    FORD_ESCAPE_2015,
    DriveMode,
    Road,
    ShiftSchedule,
    engine_fuel_rate_in_gear_kg_h,
    engine_speed_shift_schedule,
    equilibrium_torque_nm,
    fuel_rate_kg_h,
    gear_for_force,
    max_sustained_speed_mps,
    motoring_torque_nm,
    peak_brake_efficiency,
    scheduled_fuel_rate_kg_h,
    zero_load_fuel_rate_kg_h,
)
from ecocruise.plant import GASOLINE_LHV_J_PER_KG, Plant, PlantParams

TRUCK = truck()
PT = TRUCK.powertrain
C = PT.final_drive / PT.wheel_radius_m          # engine speed per vehicle speed and unit gear ratio [rad/m]
C12 = PT.top_gear_ratio / PT.wheel_radius_m
AUDIT_TOL = 1e-9                                # the audit closes to round-off on these drives
CUT, DRIVE, NEUTRAL = DriveMode.CUT, DriveMode.DRIVE, DriveMode.NEUTRAL


def road(pieces: list[tuple[float, float]]) -> Road:
    """Road from (length [m], grade) pieces on the 30 m grid."""
    return Road("truck", 30.0, np.concatenate([np.full(int(round(L / 30.0)), gr) for L, gr in pieces]))


def flat(length_m: float = 12_000.0) -> Road:
    return road([(length_m, 0.0)])


def t_eq(v: float, grade: float = 0.0) -> float:
    return float(equilibrium_torque_nm(v, grade, TRUCK))


def road_load_n(v: float, grade: float = 0.0) -> float:
    th = math.atan(grade)
    return PT.mass_kg * (TRUCK.alpha1 * math.sin(th) + TRUCK.alpha2 * math.cos(th) + TRUCK.alpha4 * v * v)


def audit_closes(plant: Plant) -> None:
    a = plant.energy_audit()
    assert a.relative_residual < AUDIT_TOL
    for name in ("driveline_loss_j", "converter_loss_j", "brake_j", "rolling_j", "aero_j"):
        assert getattr(a, name) >= 0.0, name
    assert abs(a.shift_loss_j) < 1e-6  # the AMT's clutch closes with the speeds matched
    assert a.fuel_energy_j == plant.state.fuel_kg * 42.7e6  # the diesel's own heating value


def speed_tracker(plant: Plant, v_ref: float, n: int, ds: float = 30.0, kp: float = 3000.0,
                  p_max_w: float = 340e3) -> list:
    """A P controller on speed with a flat-road feed-forward, the request capped at ``p_max_w`` at the crank."""
    logs = []
    for _ in range(n):
        v = plant.state.v_mps
        t6 = min(t_eq(v) + kp * (v_ref - v), p_max_w / (C12 * v))
        logs.append(plant.advance(t6, ds))
    return logs


# ---------------------------------------------------------------------------------------------------
# The truck and its schedule
# ---------------------------------------------------------------------------------------------------

def test_truck_is_the_vecto_vehicle() -> None:
    assert PT.converter is None and PT.n_gears == 12
    assert PT.shift.traction_interruption_s == TRACTION_INTERRUPTION_S == 1.0
    assert TRUCK.alpha0 == pytest.approx(PT.top_gear_ratio * 0.95 / (PT.wheel_radius_m * PT.mass_kg), rel=1e-12)
    # The quadratic motoring fit stays within 12 Nm (8 %) of the file's drag torque.
    c0, c1, c2 = drag_coefficients()
    assert min(c0, c1, c2) >= 0.0
    rpm = np.array([560, 600, 800, 1000, 1200, 1400, 1600, 1800, 2000, 2100])
    drag = np.array([-149, -148, -149, -160, -179, -203, -235, -264, -301, -320])
    err = motoring_torque_nm(rpm * RPM, TRUCK) - drag
    assert np.max(np.abs(err)) < 12.0
    # The idle is the .vmap's measured point at 560 rpm and 0 Nm, which is the gridded map's zero-load rate too.
    assert PT.idle_fuel_kg_h == 1.256
    assert float(zero_load_fuel_rate_kg_h(PT.idle_speed_rad_s, TRUCK)) == pytest.approx(1.256, rel=1e-12)
    assert 1.0 < PT.idle_fuel_kg_h < 1.3  # kg/h; the file's measured 0 Nm point at idle is 1.256 kg/h
    # About 46 % at best (PROVENANCE.md: 182.5 g/kWh at 1200 rpm, 1600 Nm) with the diesel's 42.7 MJ/kg.
    assert peak_brake_efficiency(TRUCK) == pytest.approx(0.46, abs=0.005)


def test_engine_speed_schedule_places_lines_at_engine_speeds() -> None:
    sh = PT.shift
    ratios = PT.gear_ratios
    for j in range(11):
        assert C * ratios[j] * sh.upshift_light_mps[j] == pytest.approx(1200.0 * RPM, rel=1e-12)
        assert C * ratios[j] * sh.upshift_heavy_mps[j] == pytest.approx(1700.0 * RPM, rel=1e-12)
        assert C * ratios[j + 1] * sh.downshift_light_mps[j] == pytest.approx(800.0 * RPM, rel=1e-12)
        # The truck's heavy-pedal downshift at 1000 rpm, where its 2300 Nm plateau begins (its vehicle file).
        assert C * ratios[j + 1] * sh.downshift_heavy_mps[j] == pytest.approx(1000.0 * RPM, rel=1e-12)
    # The 11 <-> 12 pair (ratio step 1.28) keeps the car's 1 m/s hysteresis and more.
    assert sh.upshift_light_mps[-1] - sh.downshift_light_mps[-1] > 2.5
    assert sh.upshift_heavy_mps[-1] - sh.downshift_heavy_mps[-1] > 2.5
    # 1150 rpm up / 900 rpm down would land an upshift below the downshift line: refused.
    with pytest.raises(ValueError, match="hunt"):
        engine_speed_shift_schedule(ratios, PT.final_drive, PT.wheel_radius_m, upshift_light_rpm=1150.0,
                                    downshift_light_rpm=900.0)


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf])
def test_traction_interruption_is_validated(bad: float) -> None:
    with pytest.raises(ValueError, match="traction_interruption_s"):
        ShiftSchedule(traction_interruption_s=bad)


def test_audit_heating_value_is_the_maps() -> None:
    car = Plant(flat(600.0), PlantParams(vehicle=FORD_ESCAPE_2015), v0_mps=25.0)
    car.advance(100.0, 300.0)
    assert car.energy_audit().fuel_energy_j == car.state.fuel_kg * GASOLINE_LHV_J_PER_KG  # polynomial: 43 MJ/kg
    tr = Plant(flat(600.0), truck_plant_params(), v0_mps=22.0)
    tr.advance(t_eq(22.0), 300.0)
    assert tr.energy_audit().fuel_energy_j == tr.state.fuel_kg * 42.7e6


# ---------------------------------------------------------------------------------------------------
# Steady cruise
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("v", [22.0, 25.0])
@pytest.mark.parametrize("grade", [0.0, 0.01, -0.01])
def test_steady_cruise_holds_top_gear_with_the_clutch_closed(v: float, grade: float) -> None:
    plant = Plant(road([(6000.0, grade)]), truck_plant_params(), v0_mps=v)
    t6 = t_eq(v, grade)
    assert plant.state.gear == 12 and plant.state.converter_locked
    log = None
    for _ in range(20):
        log = plant.advance(t6, 30.0)
    s = plant.state
    assert s.gear == 12 and s.converter_locked and s.n_shifts == 0
    assert s.v_mps == pytest.approx(v, abs=1e-3)
    assert s.omega_e_rad_s == pytest.approx(C12 * s.v_mps, rel=1e-12)
    rate = log.fuel_kg / (log.t_end_s - log.t_start_s) * 3600.0
    assert rate == pytest.approx(float(engine_fuel_rate_in_gear_kg_h(v, t6, 12, TRUCK)), rel=5e-3)
    # The steady-state functions agree: the top gear's map, and the schedule's gear (12th) for the request.
    assert rate == pytest.approx(float(fuel_rate_kg_h(v, t6, TRUCK)), rel=5e-3)
    assert int(gear_for_force(v, t6, TRUCK, PT.shift)) == 12
    assert rate == pytest.approx(float(scheduled_fuel_rate_kg_h(v, t6, TRUCK, PT.shift)), rel=5e-3)
    audit_closes(plant)


def test_steady_cruise_fuel_figures() -> None:
    # 40 t on the flat in 12th: 18.5 kg/h at 22 m/s (80 km/h), 23.4 kg/h at 25 m/s (28 and 31 L/100 km).
    assert float(engine_fuel_rate_in_gear_kg_h(22.0, t_eq(22.0), 12, TRUCK)) == pytest.approx(18.5, abs=0.1)
    assert float(engine_fuel_rate_in_gear_kg_h(25.0, t_eq(25.0), 12, TRUCK)) == pytest.approx(23.4, abs=0.1)


# ---------------------------------------------------------------------------------------------------
# A shift interrupts traction
# ---------------------------------------------------------------------------------------------------

def test_upshift_interrupts_traction_then_closes_without_slip() -> None:
    plant = Plant(flat(), truck_plant_params(), v0_mps=12.0)
    assert plant.state.gear == 10
    t6 = 1200.0  # light enough that 10th is kept, then an upshift under load
    while plant.state.v_mps < 14.5:
        plant.advance(t6, 1.0)
    assert not plant.state.shifting
    for _ in range(5000):
        log = plant.advance(t6, 0.1)  # one step each (< 10 ms): a shift starts at the end of one
        assert log.n_steps == 1
        if plant.state.shifting:
            break
    s0 = plant.state
    assert s0.shifting and s0.target_gear == s0.gear + 1 == 11
    t_start = s0.time_s
    fuel0 = s0.fuel_kg
    steps = 0
    while True:
        s = plant.state
        log = plant.advance(t6, 0.1)  # one step; the step that ends the interruption may be followed by another
        assert log.brake_force_mean_n == 0.0
        if not plant.state.shifting:
            break
        # The whole step without traction: the speed falls by the road load alone.
        h = log.t_end_s - log.t_start_s
        a = (log.v_end_mps - s.v_mps) / h
        assert a == pytest.approx(-road_load_n(s.v_mps) / plant.params.vehicle_side_mass_kg, rel=1e-9)
        steps += 1
        t_last = log.t_end_s
    s1 = plant.state
    assert steps > 100
    assert t_last - t_start < TRACTION_INTERRUPTION_S <= log.t_end_s - t_start + 1e-9
    assert s1.gear == 11 and s1.converter_locked and not s1.shifting
    # The clutch closes with the speeds matched: no slip, no engagement loss.
    assert s1.omega_e_rad_s == pytest.approx(C * PT.gear_ratios[10] * s1.v_mps, rel=1e-12)
    a = plant.energy_audit()
    assert a.converter_loss_j == 0.0
    # The engine was fuelled at least at idle while it synchronised (the pedal stayed open).
    assert s1.fuel_kg - fuel0 >= PT.idle_fuel_kg_h * TRACTION_INTERRUPTION_S / 3600.0 * (1 - 1e-9)
    # Then traction returns: the engine torque builds up through its lag toward the request in 11th.
    plant.advance(t6, 30.0)
    assert plant.state.engine_torque_nm == pytest.approx(t6 / PT.gear_ratios[10], rel=0.05)
    audit_closes(plant)


def test_kickdown_skips_gears() -> None:
    # A 7 % climb starts behind a flat 30 m: a request for 340 kW at 22 m/s is beyond 12th and 11th, so the
    # AMT kicks down from 12th straight to 10th.
    plant = Plant(road([(30.0, 0.0), (3000.0, 0.07)]), truck_plant_params(), v0_mps=22.0)
    plant.advance(t_eq(22.0), 30.0)
    assert plant.state.gear == 12
    plant.advance(340e3 / (C12 * 22.0), 1.0)
    s = plant.state
    assert s.shifting and s.gear == 12 and s.target_gear == 10


# ---------------------------------------------------------------------------------------------------
# A climb and the return to cruise
# ---------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def climb() -> tuple[Plant, list, list]:
    """3 km of 7 % at 40 t from 22 m/s, then 6 km of flat, under a P controller on 22 m/s capped at 340 kW."""
    plant = Plant(road([(3000.0, 0.07), (6000.0, 0.0)]), truck_plant_params(), v0_mps=22.0)
    up = speed_tracker(plant, 22.0, 100)
    after = speed_tracker(plant, 22.0, 150)
    return plant, up, after


def test_climb_downshifts_and_settles_at_the_power_limit(climb) -> None:
    plant, up, _ = climb
    gears = [log.gear_end for log in up]
    assert min(gears) == 7                        # 12 -> 7 on the way down, without stalling
    assert sum(log.n_shifts for log in up) >= 5
    v_settled = up[-1].v_end_mps
    # The speed 340 kW at the crank holds on 7 %: 10.5 m/s (38 km/h), in 7th at 1800 rpm; the truck's
    # steady-state limit over all gears at the full 350 kW is 10.6 m/s.
    assert v_settled == pytest.approx(10.48, abs=0.02)
    assert max_sustained_speed_mps(TRUCK, 0.07) == pytest.approx(10.6, abs=0.05)
    assert v_settled < max_sustained_speed_mps(TRUCK, 0.07)
    assert up[-1].omega_e_mean_rad_s * up[-1].engine_torque_mean_nm == pytest.approx(340e3, rel=2e-3)
    assert 340e3 < RATED_POWER_W


def test_climb_returns_to_cruise_in_top_gear(climb) -> None:
    plant, _, after = climb
    s = plant.state
    assert s.gear == 12 and s.converter_locked
    assert s.v_mps == pytest.approx(22.0, abs=0.02)
    assert sum(log.n_shifts for log in after) == 5  # 7 -> 12, one gear at a time
    audit_closes(plant)
    a = plant.energy_audit()
    assert a.potential_change_j == pytest.approx(PT.mass_kg * 9.81 * 0.07 / math.sqrt(1.0049) * 3000.0, rel=1e-3)


# ---------------------------------------------------------------------------------------------------
# Coasting: in gear with the injection cut, and in neutral
# ---------------------------------------------------------------------------------------------------

def test_cut_coast_brakes_at_the_drag_torque_and_burns_nothing() -> None:
    plant = Plant(flat(), truck_plant_params(), v0_mps=22.0)
    for _ in range(40):
        w0 = plant.state.omega_e_rad_s
        log = plant.advance(0.0, 0.2, CUT)  # one step each
        assert log.n_steps == 1 and log.fuel_kg == 0.0 and log.mode_end == CUT
        assert log.engine_torque_mean_nm == pytest.approx(float(motoring_torque_nm(w0, TRUCK)), rel=1e-12)
    # On down to 15.8 m/s, where the 12 -> 11 line (800 rpm) shifts down with traction interrupted; the engine
    # is raised on fuel to 11th's speed, then the cut goes on.
    logs = [plant.advance(0.0, 30.0, CUT) for _ in range(45)]
    assert plant.state.gear == 11 and plant.state.fuel_cut
    for log in logs:
        if log.n_shifts == 0 and log.gear_end == 12:
            assert log.fuel_kg == 0.0 and log.fuel_cut_time_s == pytest.approx(log.t_end_s - log.t_start_s)
    shift = next(log for log in logs if log.n_shifts)
    assert shift.fuel_kg > 0.0
    # Engine braking: the truck slows faster than by road load alone.
    v = plant.state.v_mps
    log = plant.advance(0.0, 30.0, CUT)
    dv_dt = (log.v_end_mps - v) / (log.t_end_s - log.t_start_s)
    assert dv_dt < -road_load_n(v) / PT.mass_kg * 1.15
    audit_closes(plant)


def test_neutral_coast_idles_on_fuel_and_rolls_by_road_load() -> None:
    plant = Plant(flat(), truck_plant_params(), v0_mps=22.0)
    plant.advance(0.0, 60.0, NEUTRAL)  # the engine falls to idle
    assert plant.state.neutral and plant.state.omega_e_rad_s == PT.idle_speed_rad_s
    for _ in range(20):
        s = plant.state
        log = plant.advance(0.0, 0.2, NEUTRAL)
        h = log.t_end_s - log.t_start_s
        assert log.fuel_kg == pytest.approx(PT.idle_fuel_kg_h * h / 3600.0, rel=1e-12)
        a = (log.v_end_mps - s.v_mps) / h
        assert a == pytest.approx(-road_load_n(s.v_mps) / plant.params.vehicle_side_mass_kg, rel=1e-9)
    for _ in range(40):
        plant.advance(0.0, 30.0, NEUTRAL)
    assert plant.state.gear == 12  # the gear is only preselected in neutral
    audit_closes(plant)
    # Re-engage at 15.8 m/s: the AMT selects the gear for that speed (11th), synchronises in 1.0 s without traction,
    # closes the clutch with the speeds matched and then holds the speed.
    v = plant.state.v_mps
    assert 15.0 < v < 16.5
    t0 = plant.state.time_s
    log = plant.advance(t_eq(v), 0.5)
    assert plant.state.reengaging and plant.state.gear == 11
    while plant.state.neutral:
        plant.advance(t_eq(v), 0.5)
    s = plant.state
    assert s.time_s - t0 == pytest.approx(PT.neutral_reengage_s, abs=0.05)
    assert s.converter_locked and s.gear == 11
    assert s.omega_e_rad_s == pytest.approx(C * PT.gear_ratios[10] * s.v_mps, rel=1e-12)
    for _ in range(10):
        plant.advance(t_eq(plant.state.v_mps), 30.0)
    assert plant.state.n_shifts == 0 and plant.state.gear == 11
    audit_closes(plant)


def test_open_clutch_below_idle_idles_the_engine() -> None:
    # In 12th below 11 m/s the gear's engine speed is under idle: the clutch opens and the engine idles; the
    # schedule has long shifted down by then, so this is the stall-like case of a truck held in top gear.
    sh = engine_speed_shift_schedule(PT.gear_ratios, PT.final_drive, PT.wheel_radius_m, downshift_light_rpm=300.0,
                                     downshift_heavy_rpm=400.0, upshift_light_rpm=500.0, upshift_heavy_rpm=600.0,
                                     traction_interruption_s=1.0)
    plant = Plant(flat(), PlantParams(vehicle=TRUCK, shift=sh, dfco_reengage_speed_rad_s=700.0 * RPM),
                  v0_mps=10.0)
    s = plant.state
    assert s.gear == 12 and not s.converter_locked and s.omega_e_rad_s == PT.idle_speed_rad_s
    log = plant.advance(500.0, 30.0)
    assert plant.state.omega_e_rad_s == pytest.approx(PT.idle_speed_rad_s, rel=1e-6)
    assert log.v_end_mps < 10.0  # no engine torque reaches the wheels
    audit_closes(plant)
