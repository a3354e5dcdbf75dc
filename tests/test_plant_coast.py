"""Honest coasting in the plant: engine braking on a cut, the fuelled bridge, neutral and its re-engagement,
the energy audit in every mode, and the ideal coast model as the earlier free coast (:mod:`ecocruise.model`)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ecocruise.model import (
    FORD_ESCAPE_2015,
    IDEAL_COAST,
    DriveMode,
    Road,
    cut_torque_6th_nm,
    engine_fuel_rate_kg_h,
    motoring_torque_nm,
    step_speed,
)
from ecocruise.plant import Plant, PlantParams, PlantStalled, SegmentLog

VEH = FORD_ESCAPE_2015
PLANT = PlantParams(vehicle=VEH)
PT = VEH.powertrain
IDEAL = dataclasses.replace(VEH, coast_model=IDEAL_COAST)
#: A vehicle whose motoring torque has a quadratic term (3.2 Nm more drag at 200 rad/s).
QUAD = dataclasses.replace(VEH, powertrain=dataclasses.replace(PT, motoring_nm_per_rad_s2=8e-5))
DRIVE, CUT, NEUTRAL = DriveMode.DRIVE, DriveMode.CUT, DriveMode.NEUTRAL
W_IDLE = PT.idle_speed_rad_s
C = PT.final_drive / PT.wheel_radius_m


def flat(length_m: float = 6000.0) -> Road:
    return Road("flat", 30.0, np.zeros(int(length_m / 30.0)))


def duration(log: SegmentLog) -> float:
    return log.t_end_s - log.t_start_s


def road_load_only_v(v0: float, distance_m: float, vehicle=VEH) -> float:
    """Speed after ``distance_m`` on a flat road with no tractive force, eq. 1 in fine steps (mass m)."""
    v = v0
    for _ in range(int(distance_m / 0.5)):
        v = float(step_speed(v, 0.0, 0.0, vehicle, ds_m=0.5))
    return v


def road_load_n(v: float, vehicle=VEH) -> float:
    m = vehicle.powertrain.mass_kg
    return m * (vehicle.alpha2 + vehicle.alpha3 * v + vehicle.alpha4 * v * v)


def audit_ok(plant: Plant, tol: float = 1e-6) -> None:
    a = plant.energy_audit()
    assert abs(a.residual_j) <= tol * max(a.engine_work_abs_j, abs(a.kinetic_change_j), 1.0)


# ---------------------------------------------------------------------------------------------------
# (a) Engine braking during a cut
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("mode, t6", [(CUT, 0.0), (CUT, 80.0), (DRIVE, -200.0)])
def test_cut_engine_delivers_its_motoring_torque(mode: DriveMode, t6: float) -> None:
    """CUT, or DRIVE below the cut point: no fuel and the engine at the vehicle's own motoring torque."""
    plant = Plant(flat(), PlantParams(vehicle=QUAD), v0_mps=28.0)
    plant.advance(100.0, 30.0)
    for _ in range(40):
        w0 = plant.state.omega_e_rad_s
        log = plant.advance(t6, 0.25, mode)  # one step each
        assert log.n_steps == 1 and log.fuel_kg == 0.0 and log.mode_end == CUT
        assert log.fuel_cut_time_s == pytest.approx(duration(log), abs=1e-12)
        assert log.engine_torque_mean_nm == pytest.approx(float(motoring_torque_nm(w0, QUAD)), rel=1e-12)
    assert QUAD.powertrain.motoring_nm_per_rad_s2 * w0 ** 2 > 2.0  # the quadratic term is felt
    if mode is CUT and t6 >= 0.0:
        assert log.brake_force_mean_n == 0.0  # a request above engine braking is not delivered, not braked
    if t6 < 0.0:
        assert log.brake_force_mean_n > 0.0 and log.brake_energy_j > 0.0
    audit_ok(plant)


def test_cut_decelerates_more_than_road_load() -> None:
    plant = Plant(flat(), PLANT, v0_mps=25.0)
    for _ in range(20):
        log = plant.advance(0.0, 30.0, CUT)
        assert log.fuel_kg == 0.0
    v_rl = road_load_only_v(25.0, 600.0)
    assert plant.state.v_mps < v_rl - 0.5
    # Engine braking in 6th (locked) at the end: the wheel sees T_mot / eta^2 in 6th-gear terms.
    assert log.torque_delivered_nm == pytest.approx(float(cut_torque_6th_nm(log.v_mean_mps, VEH)), rel=0.02)
    audit_ok(plant)


# ---------------------------------------------------------------------------------------------------
# (b) The fuelled bridge between the motoring torque and zero
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("t6", [-20.0, -10.0, -1.0, 0.0])
def test_drive_between_motoring_and_zero_burns_the_bridge(t6: float) -> None:
    plant = Plant(flat(), PlantParams(vehicle=QUAD), v0_mps=27.0)
    assert float(cut_torque_6th_nm(27.0, QUAD)) < t6 <= 0.0
    plant.advance(t6, 30.0)
    for _ in range(10):
        log = plant.advance(t6, 0.25)
        assert log.n_steps == 1 and log.fuel_cut_time_s == 0.0 and log.mode_end == DRIVE
        assert log.brake_force_mean_n == 0.0
        te = log.engine_torque_mean_nm
        assert te == pytest.approx(t6 * PT.driveline_efficiency ** 2, abs=0.01)  # the lag has settled
        rate = float(engine_fuel_rate_kg_h(log.omega_e_mean_rad_s, te, QUAD))
        assert rate > 0.0
        assert log.fuel_kg == pytest.approx(rate * duration(log) / 3600.0, rel=1e-12)
    audit_ok(plant)


# ---------------------------------------------------------------------------------------------------
# (c) Neutral, (d) re-engagement
# ---------------------------------------------------------------------------------------------------

def test_neutral_rolls_on_road_load_with_the_engine_idling_on_fuel() -> None:
    plant = Plant(flat(), PLANT, v0_mps=25.0)
    m_v = plant.params.vehicle_side_mass_kg
    gear = plant.state.gear
    first = plant.advance(-50.0, 30.0, NEUTRAL)  # a negative request in neutral is braked
    assert first.brake_force_mean_n == pytest.approx(50.0 * C * PT.gear_ratios[-1] * PT.driveline_efficiency,
                                                     rel=1e-12)
    assert first.fuel_cut_time_s == 0.0 and first.neutral_time_s == pytest.approx(duration(first), abs=1e-12)
    for _ in range(5):
        log = plant.advance(0.0, 30.0, NEUTRAL)
    s = plant.state
    assert s.neutral and not s.reengaging and not s.fuel_cut and s.gear == gear and not s.converter_locked
    assert s.omega_e_rad_s == W_IDLE and s.engine_torque_nm == 0.0
    assert log.mode_end == NEUTRAL and log.brake_force_mean_n == 0.0 and log.n_shifts == 0
    # The engine has long reached idle: the segment burns the idle rate exactly.
    assert log.fuel_kg == pytest.approx(PT.idle_fuel_kg_h * duration(log) / 3600.0, rel=1e-12)
    # No engine torque at the wheel: one step's acceleration is the road load over the vehicle-side mass.
    v0 = s.v_mps
    one = plant.advance(0.0, 0.2, NEUTRAL)
    assert one.n_steps == 1
    assert (one.v_end_mps - v0) / duration(one) == pytest.approx(-road_load_n(v0) / m_v, rel=1e-9)
    audit_ok(plant)


def test_neutral_engine_falls_at_its_motoring_torque_unfuelled() -> None:
    plant = Plant(flat(), PlantParams(vehicle=QUAD), v0_mps=30.0)
    w0 = plant.state.omega_e_rad_s
    log = plant.advance(0.0, 0.25, NEUTRAL)
    assert log.n_steps == 1 and log.fuel_kg == 0.0
    assert log.engine_torque_mean_nm == pytest.approx(float(motoring_torque_nm(w0, QUAD)), rel=1e-12)
    assert plant.state.omega_e_rad_s == pytest.approx(
        w0 + float(motoring_torque_nm(w0, QUAD)) * duration(log) / PT.engine_inertia_kgm2, rel=1e-12)
    fuel = 0.0
    t = 0.0
    while plant.state.omega_e_rad_s > W_IDLE:
        log = plant.advance(0.0, 0.25, NEUTRAL)
        fuel += log.fuel_kg
        t += duration(log)
    assert fuel == 0.0 and 0.3 < t < 2.0  # about 1 s from 2000 rpm to idle


def test_reengagement_lasts_its_time_burns_fuel_and_ends_with_matched_speeds() -> None:
    plant = Plant(flat(), PLANT, v0_mps=25.0)
    plant.advance(0.0, 120.0, NEUTRAL)
    assert plant.state.omega_e_rad_s == W_IDLE
    t_open = fuel = 0.0
    while True:
        log = plant.advance(60.0, 0.5)
        s = plant.state
        t_open += log.neutral_time_s
        if log.neutral_time_s > 0.0:
            fuel += log.fuel_kg
            assert log.brake_force_mean_n == 0.0
        if not s.neutral:
            break
        assert s.reengaging and log.mode_end == NEUTRAL and log.fuel_cut_time_s == 0.0
        assert s.engine_torque_nm > 0.0  # raising the engine
    assert t_open == pytest.approx(PT.neutral_reengage_s, abs=1e-9)
    assert fuel > 0.0
    ig = PT.gear_ratios[s.gear - 1]
    assert s.omega_e_rad_s == pytest.approx(C * ig * s.v_mps, rel=1e-12)
    assert s.converter_locked and log.mode_end == DRIVE
    audit_ok(plant)
    # The request applies afterwards, built through the lag from 0 Nm.
    log = plant.advance(60.0, 30.0)
    assert log.neutral_time_s == 0.0 and 0.0 < log.engine_torque_mean_nm < 60.0


def test_reengagement_while_engine_still_falling_and_back_to_neutral() -> None:
    plant = Plant(flat(), PLANT, v0_mps=28.0)
    plant.advance(0.0, 3.0, NEUTRAL)  # the engine has not reached idle
    assert plant.state.omega_e_rad_s > W_IDLE
    log = plant.advance(0.0, 3.0, CUT)  # re-engaging
    assert plant.state.reengaging and log.neutral_time_s == pytest.approx(duration(log), abs=1e-12)
    log = plant.advance(0.0, 3.0, NEUTRAL)  # aborted: open again
    assert plant.state.neutral and not plant.state.reengaging
    logs = [plant.advance(0.0, 3.0, CUT) for _ in range(10)]
    assert sum(lg.neutral_time_s for lg in logs) == pytest.approx(PT.neutral_reengage_s, abs=1e-9)
    assert logs[-1].mode_end == CUT and logs[-1].fuel_kg == 0.0
    audit_ok(plant)


def test_neutral_during_a_shift_completes_it() -> None:
    plant = Plant(flat(), PLANT, v0_mps=30.0)
    assert plant.state.gear == 6
    for _ in range(100):  # a heavy request kicks down
        plant.advance(300.0, 0.5)
        if plant.state.shifting:
            break
    assert plant.state.shifting
    target = plant.state.target_gear
    plant.advance(0.0, 10.0, NEUTRAL)
    s = plant.state
    assert not s.shifting and s.gear == target and s.neutral
    audit_ok(plant)


def test_neutral_unavailable_raises() -> None:
    for veh in (IDEAL, dataclasses.replace(VEH, powertrain=dataclasses.replace(PT, neutral_coasting=False))):
        plant = Plant(flat(), PlantParams(vehicle=veh), v0_mps=25.0)
        with pytest.raises(ValueError, match="neutral"):
            plant.advance(0.0, 30.0, NEUTRAL)
        assert plant.state.time_s == 0.0
    plant = Plant(flat(), PLANT, v0_mps=25.0)
    with pytest.raises(ValueError, match="mode"):
        plant.advance(0.0, 30.0, 7)
    assert plant.advance(0.0, 1.0, 2).mode_end == NEUTRAL  # the int of a DriveMode is accepted


# ---------------------------------------------------------------------------------------------------
# (e) The audit closes in every mode
# ---------------------------------------------------------------------------------------------------

_mode = st.sampled_from([DRIVE, CUT, NEUTRAL])
_seg = st.tuples(_mode, st.one_of(st.floats(-400.0, 0.0), st.just(0.0), st.floats(0.0, 300.0)),
                 st.floats(0.3, 40.0))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(v0=st.floats(8.0, 33.0), segments=st.lists(_seg, min_size=1, max_size=12),
       quad=st.booleans())
def test_audit_closes_for_any_mode_sequence(v0: float, segments: list, quad: bool) -> None:
    s = np.arange(300) * 30.0
    road = Road("hills", 30.0, 0.04 * np.sin(2 * np.pi * s / 2400.0))
    veh = QUAD if quad else VEH
    plant = Plant(road, PlantParams(vehicle=veh), v0_mps=v0)
    for mode, t6, dist in segments:
        try:
            log = plant.advance(t6, dist, mode)
        except PlantStalled:
            break
        st_ = plant.state
        dur = duration(log)
        assert 0.0 <= log.neutral_time_s <= dur + 1e-12 and 0.0 <= log.fuel_cut_time_s <= dur + 1e-12
        assert log.neutral_time_s + log.fuel_cut_time_s <= dur + 1e-9  # neutral is not a cut in gear
        assert log.fuel_kg >= 0.0 and log.brake_energy_j >= 0.0
        assert st_.omega_e_rad_s >= W_IDLE * (1 - 1e-6)
        assert (log.mode_end == NEUTRAL) == st_.neutral
        if mode is NEUTRAL:
            assert st_.neutral and not st_.reengaging and log.fuel_cut_time_s == 0.0
            assert log.neutral_time_s == pytest.approx(dur, abs=1e-9)
    a = plant.energy_audit()
    assert abs(a.residual_j) < 1e-3 * max(a.engine_work_abs_j, abs(a.kinetic_change_j), 1.0)
    assert a.brake_j >= 0.0 and a.converter_loss_j >= -1e-9 and a.shift_loss_j >= -1e-6


# ---------------------------------------------------------------------------------------------------
# (f) The coast probe, (g) the ideal model
# ---------------------------------------------------------------------------------------------------

def _probe(vehicle, mode: DriveMode) -> tuple[Plant, list[SegmentLog]]:
    plant = Plant(flat(), PlantParams(vehicle=vehicle), v0_mps=25.0)
    return plant, [plant.advance(0.0, 30.0, mode) for _ in range(20)]


def test_coast_probe_no_coast_is_free() -> None:
    """Flat road, 25 m/s, 0 Nm for 600 m with the honest model: either the car slows at least 0.5 m/s more
    than road load alone, or it rolls (nearly) free and burns fuel for it."""
    v_rl = road_load_only_v(25.0, 600.0)
    # In gear, fuelled at 0 Nm: the map's T = 0+ rate all along (after the 0.1 s torque lag).
    plant, logs = _probe(VEH, DRIVE)
    assert abs(plant.state.v_mps - v_rl) < 0.1
    for log in logs[1:]:
        m0 = float(engine_fuel_rate_kg_h(log.omega_e_mean_rad_s, math.ulp(0.0), VEH))
        assert log.fuel_kg == pytest.approx(m0 * duration(log) / 3600.0, rel=2e-3)
        assert log.fuel_cut_time_s == 0.0
    assert plant.state.fuel_kg > 0.36 * plant.state.time_s / 3600.0
    # In gear with the injection cut: engine braking.
    plant, logs = _probe(VEH, CUT)
    assert plant.state.fuel_kg == 0.0 and plant.state.v_mps < v_rl - 0.5
    # Neutral: road load alone (the vehicle-side mass, 0.6 % lighter than m) on the idle fuel.
    plant, logs = _probe(VEH, NEUTRAL)
    assert abs(plant.state.v_mps - v_rl) < 0.1
    t_at_idle = sum(duration(lg) for lg in logs[1:])
    assert plant.state.fuel_kg >= PT.idle_fuel_kg_h * t_at_idle / 3600.0 * (1 - 1e-12)
    assert plant.state.fuel_kg <= PT.idle_fuel_kg_h * plant.state.time_s / 3600.0


def test_ideal_model_coasts_free_at_zero_torque() -> None:
    plant, logs = _probe(IDEAL, DRIVE)
    assert plant.state.fuel_kg == 0.0
    assert all(lg.engine_torque_mean_nm == 0.0 and lg.mode_end == CUT for lg in logs)
    assert abs(plant.state.v_mps - road_load_only_v(25.0, 600.0)) < 0.1
    # CUT under the ideal model is the same free coast (its cut point is 0 Nm); a negative request brakes.
    plant, logs = _probe(IDEAL, CUT)
    assert plant.state.fuel_kg == 0.0 and all(lg.engine_torque_mean_nm == 0.0 for lg in logs)
    log = plant.advance(-30.0, 30.0, CUT)
    assert log.brake_force_mean_n > 0.0 and log.engine_torque_mean_nm == 0.0
