"""Tests of the nonlinear time-domain plant (paper section 6 test bench)."""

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
    ShiftSchedule,
    TorqueConverter,
    acceleration_mps2,
    cut_torque_6th_nm,
    engine_fuel_rate_kg_h,
    equilibrium_torque_nm,
    fuel_rate_kg_h,
    full_load_torque_nm,
    step_speed,
)
from ecocruise.plant import (
    STALL_SPEED_MPS,
    Plant,
    PlantParams,
    PlantStalled,
    converter_torques_nm,
    road_load_forces_n,
    shift_line_speed_mps,
)
from ecocruise.plant._plant import _converter_scalar, _interp_scalar

VEH = FORD_ESCAPE_2015
PLANT = PlantParams(vehicle=VEH)
PT = VEH.powertrain
C6 = PT.top_gear_ratio / PT.wheel_radius_m  # engine speed per vehicle speed in 6th [rad/m]


def const_road(grade: float, length_m: float = 6000.0) -> Road:
    return Road("const", 30.0, np.full(int(length_m / 30.0), grade))


def piecewise_road(pieces: list[tuple[float, float]]) -> Road:
    """Road from (length [m], grade) pieces on the 30 m grid."""
    g = np.concatenate([np.full(int(round(L / 30.0)), gr) for L, gr in pieces])
    return Road("pieces", 30.0, g)


def t_eq(v: float, grade: float = 0.0) -> float:
    return float(equilibrium_torque_nm(v, grade, VEH))


def speed_hold(plant: Plant, v_ref: float, n: int, kp: float = 200.0, t_lo: float = -900.0,
               t_hi: float = 300.0, ds: float = 30.0) -> list:
    """Proportional speed hold with grade feed-forward; returns the segment logs."""
    logs = []
    for _ in range(n):
        s = plant.state
        grade = float(plant.road.grade_at(s.position_m))
        t6 = min(max(t_eq(v_ref, grade) + kp * (v_ref - s.v_mps), t_lo), t_hi)
        logs.append(plant.advance(t6, ds))
    return logs


# ---------------------------------------------------------------------------------------------------
# Tier 1: analytic steady state and consistency with the paper's space-domain model
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("v, grade", [(25.0, 0.0), (25.0, 0.02), (30.0, 0.0), (20.0, 0.03), (33.0, 0.03),
                                      (20.0, -0.03), (33.0, -0.03), (22.0, 0.01)])
def test_equilibrium_request_holds_speed_in_sixth_locked(v: float, grade: float) -> None:
    plant = Plant(const_road(grade), PLANT, v0_mps=v)
    s0 = plant.state
    assert s0.gear == 6 and s0.converter_locked
    assert s0.omega_e_rad_s == pytest.approx(v * C6, rel=1e-12)
    t = t_eq(v, grade)
    engine = t if t >= 0 else t * PT.driveline_efficiency ** 2  # overrun: the loss sits on the wheel side
    assert s0.engine_torque_nm == pytest.approx(engine, rel=5e-4, abs=0.05)  # sin/cos(atan(phi)) vs phi
    for _ in range(20):
        log = plant.advance(t_eq(v, grade))
    s = plant.state
    assert s.gear == 6 and s.converter_locked and s.n_shifts == 0
    # Drift: eq. 1 uses phi where the plant uses sin/cos(atan(phi)); the difference is < 5e-5 m/s^2.
    assert abs(s.v_mps - v) < 0.01 * v
    assert abs(s.v_mps - v) < 5e-3
    assert log.torque_delivered_nm == pytest.approx(t_eq(v, grade), rel=1e-3, abs=1e-6)


def test_initial_engine_torque_is_the_equilibrium_torque() -> None:
    for v, grade in [(25.0, 0.0), (30.0, 0.02)]:
        plant = Plant(const_road(grade), PLANT, v0_mps=v)
        assert plant.state.engine_torque_nm == pytest.approx(t_eq(v, grade), rel=1e-3)


@pytest.mark.parametrize("v0, dT, grade, n", [(25.0, 40.0, 0.0, 10), (25.0, -60.0, 0.0, 10),
                                              (30.0, 50.0, 0.02, 20), (22.0, -40.0, 0.02, 20)])
def test_torque_step_matches_space_domain_model(v0: float, dT: float, grade: float, n: int) -> None:
    """A held torque step in 6th gear: the plant's speed change equals eq. 3a iterated (1-2 %)."""
    plant = Plant(const_road(grade), PLANT, v0_mps=v0)
    t6 = t_eq(v0, grade) + dT
    v_paper = v0
    v_fine = v0
    for _ in range(n):
        log = plant.advance(t6)
        v_paper = float(step_speed(v_paper, t6, grade, VEH, ds_m=30.0))
        for _ in range(60):
            v_fine = float(step_speed(v_fine, t6, grade, VEH, ds_m=0.5))
    assert log.gear_end == 6 and log.converter_locked_end and plant.state.n_shifts == 0
    dv = plant.state.v_mps - v0
    # The 30 m explicit Euler of the paper carries its own ~1 % error; the fine reference isolates the
    # plant's only other difference, the 0.1 s engine-torque lag.
    assert dv == pytest.approx(v_paper - v0, rel=0.025)
    assert dv == pytest.approx(v_fine - v0, rel=0.012)


def test_instantaneous_acceleration_is_eq1() -> None:
    """Once the torque lag has settled, the plant's acceleration in 6th locked is eq. 1 (sin/cos aside)."""
    grade = 0.02
    plant = Plant(const_road(grade), PLANT, v0_mps=26.0)
    t6 = t_eq(26.0, grade) + 30.0
    plant.advance(t6, 30.0)
    s0 = plant.state
    log = plant.advance(t6, 1.0)
    a_plant = (log.v_end_mps - s0.v_mps) / (log.t_end_s - log.t_start_s)
    theta = math.atan(grade)
    v = 0.5 * (s0.v_mps + log.v_end_mps)
    a_ref = float(acceleration_mps2(v, t6, 0.0, VEH)) - VEH.alpha1 * math.sin(theta) - VEH.alpha2 * (
        math.cos(theta) - 1.0)
    assert a_plant == pytest.approx(a_ref, rel=2e-3)


def test_fuel_rate_at_steady_30_mps_is_the_paper_map() -> None:
    plant = Plant(const_road(0.0), PLANT, v0_mps=30.0)
    log = None
    for _ in range(10):
        log = plant.advance(t_eq(30.0))
    rate = log.fuel_kg / (log.t_end_s - log.t_start_s) * 3600.0
    assert t_eq(30.0) == pytest.approx(120.2, abs=0.05)
    assert rate == pytest.approx(float(fuel_rate_kg_h(30.0, t_eq(30.0), VEH)), rel=1e-6)
    assert rate == pytest.approx(4.52, abs=0.01)


def test_advance_lands_on_the_target_position() -> None:
    plant = Plant(const_road(0.01), PLANT, v0_mps=27.0)
    pos = 0.0
    for d in (30.0, 7.5, 0.3, 30.0, 12.345):
        log = plant.advance(t_eq(27.0, 0.01) + 20.0, d)
        pos += d
        assert log.position_end_m == pytest.approx(pos, abs=1e-9)
        assert plant.state.position_m == log.position_end_m
        assert log.v_mean_mps == pytest.approx(d / (log.t_end_s - log.t_start_s), rel=1e-12)
        assert log.n_steps == math.ceil(d / (log.v_mean_mps * 0.01) - 1e-6)


# ---------------------------------------------------------------------------------------------------
# Tier 2: transmission, converter, brakes, idle
# ---------------------------------------------------------------------------------------------------

def test_steep_climb_kicks_down_and_returns_to_sixth() -> None:
    """+5 % at 30 m/s needs 275.7 Nm in 6th, above the 235 Nm full load at 2005 rpm: one kickdown to 5th."""
    assert t_eq(30.0, 0.05) == pytest.approx(275.7, abs=0.3)
    assert float(full_load_torque_nm(30.0 * C6, VEH)) < t_eq(30.0, 0.05)
    road = piecewise_road([(300.0, 0.0), (3000.0, 0.05), (3000.0, 0.0)])
    plant = Plant(road, PLANT, v0_mps=30.0)
    logs = speed_hold(plant, 30.0, 100)
    gears = [log.gear_end for log in logs]
    assert gears[5] == 6
    assert 5 in gears[10:100] and min(gears) == 5
    shifts_on_climb = sum(log.n_shifts for log in logs[:100])
    assert shifts_on_climb == 1
    on_climb = [log.v_end_mps for log in logs[15:100]]
    assert max(abs(v - 30.0) for v in on_climb) < 0.3
    logs += speed_hold(plant, 30.0, 90)
    assert plant.state.gear == 6 and plant.state.converter_locked
    assert plant.state.n_shifts == 2


def test_full_request_on_climb_downshifts() -> None:
    plant = Plant(piecewise_road([(60.0, 0.0), (3000.0, 0.05)]), PLANT, v0_mps=30.0)
    plant.advance(t_eq(30.0), 60.0)
    assert plant.state.gear == 6
    plant.advance(300.0, 90.0)
    assert plant.state.gear < 6
    assert plant.state.n_shifts >= 1


def test_gentle_hills_stay_in_sixth() -> None:
    s = np.arange(400) * 30.0
    road = Road("gentle", 30.0, 0.025 * np.sin(2 * np.pi * s / 3000.0))
    for v_ref in (20.0, 26.0, 33.0):
        plant = Plant(road, PLANT, v0_mps=v_ref)
        logs = speed_hold(plant, v_ref, 200, kp=150.0)
        assert plant.state.n_shifts == 0
        assert all(log.gear_end == 6 and log.converter_locked_end for log in logs)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(v=st.floats(8.0, 33.0), grade=st.floats(-0.05, 0.06))
def test_no_shift_hunting_at_constant_conditions(v: float, grade: float) -> None:
    """Constant grade, constant equilibrium request: at most one shift (a settling one), never hunting."""
    plant = Plant(const_road(grade, 1200.0), PLANT, v0_mps=v)
    for _ in range(20):
        plant.advance(t_eq(v, grade))
    assert plant.state.n_shifts <= 1


def test_min_time_in_gear_separates_shifts() -> None:
    """A launch under heavy request upshifts through the gears no faster than the minimum time in gear."""
    plant = Plant(const_road(0.0, 3000.0), PLANT, v0_mps=3.0)
    starts, last = [], 0
    while plant.state.v_mps < 30.0 and plant.state.position_m < 2500.0:
        log = plant.advance(400.0, 0.5)
        if plant.state.n_shifts != last:
            assert log.n_shifts == 1
            starts.append(log.t_start_s)
            last = plant.state.n_shifts
    assert len(starts) >= 3
    sh = ShiftSchedule()
    # Shifts are counted when they start; logs here last < 0.2 s.
    assert np.all(np.diff(starts) >= sh.min_time_in_gear_s + sh.shift_duration_s - 0.2)


def test_brakes_engage_below_motoring_and_fuel_is_cut() -> None:
    road = piecewise_road([(150.0, 0.0), (3000.0, -0.06)])
    plant = Plant(road, PLANT, v0_mps=25.0)
    logs = speed_hold(plant, 25.0, 40)
    steady = logs[10:]
    t6 = steady[-1].torque_request_nm
    motoring_6th = -(PT.motoring_nm_at_idle + PT.motoring_nm_per_rad_s * 25.0 * C6)
    assert t6 * VEH.powertrain.driveline_efficiency ** 2 < motoring_6th  # the engine alone cannot hold it
    assert all(log.brake_force_mean_n > 100.0 for log in steady)
    assert all(log.fuel_kg == 0.0 for log in steady)
    assert all(log.engine_torque_mean_nm < 0.0 for log in steady)
    assert steady[-1].torque_delivered_nm == pytest.approx(t6, rel=5e-3)
    assert abs(plant.state.v_mps - 25.0) < 0.05


@pytest.mark.parametrize("ideal", [False, True], ids=["honest", "ideal"])
def test_small_negative_request_is_delivered_by_the_engine_alone(ideal: bool) -> None:
    """-5 Nm at 28 m/s lies between the motoring torque (-33 Nm in 6th) and zero: the engine delivers it, no
    brakes. Honest model: fuelled on the bridge's rate at the delivered torque; ideal: cut, no fuel."""
    veh = dataclasses.replace(VEH, coast_model=IDEAL_COAST) if ideal else VEH
    plant = Plant(const_road(0.0), PlantParams(vehicle=veh), v0_mps=28.0)
    plant.advance(-5.0)
    log = plant.advance(-5.0)
    assert log.brake_force_mean_n == 0.0 and log.brake_energy_j == 0.0
    assert log.engine_torque_mean_nm == pytest.approx(-5.0 * PT.driveline_efficiency ** 2, rel=1e-3)
    if ideal:
        assert log.fuel_kg == 0.0 and log.fuel_cut_time_s > 0.0
    else:
        assert log.fuel_cut_time_s == 0.0 and log.mode_end == DriveMode.DRIVE
        rate = float(engine_fuel_rate_kg_h(log.omega_e_mean_rad_s, log.engine_torque_mean_nm, VEH))
        m0 = float(engine_fuel_rate_kg_h(log.omega_e_mean_rad_s, math.ulp(0.0), VEH))
        assert 0.0 < rate < m0
        assert log.fuel_kg == pytest.approx(rate * (log.t_end_s - log.t_start_s) / 3600.0, rel=1e-3)
    # On overrun the crank inertia is reflected through 1/eta: m_eff is 1.5 kg above m, worth 0.1 Nm here.
    assert log.torque_delivered_nm == pytest.approx(-5.0, abs=0.15)


def test_braking_to_a_stop_raises_plant_stalled() -> None:
    plant = Plant(const_road(0.0), PLANT, v0_mps=15.0)
    with pytest.raises(PlantStalled, match="stalled"):
        for _ in range(200):
            plant.advance(-1500.0)
    assert plant.state.v_mps < STALL_SPEED_MPS
    with pytest.raises(PlantStalled):
        plant.advance(100.0)
    assert isinstance(PlantStalled("x"), RuntimeError)


def test_brake_force_is_limited() -> None:
    params = PlantParams(vehicle=VEH, brake_max_n=2000.0)
    plant = Plant(const_road(0.0), params, v0_mps=25.0)
    log = plant.advance(-5000.0)
    assert 0.0 < log.brake_force_mean_n <= 2000.0 + 1e-9


def test_engine_idles_with_open_converter_at_low_speed() -> None:
    """Zero request at low speed on a climb: the converter opens, the engine never drops below idle."""
    plant = Plant(const_road(0.04, 3000.0), PLANT, v0_mps=8.0)
    w_min = math.inf
    for _ in range(60):
        plant.advance(0.0, 5.0)
        w_min = min(w_min, plant.state.omega_e_rad_s)
    s = plant.state
    assert not s.converter_locked and s.gear == 1
    assert w_min >= PT.idle_speed_rad_s * (1 - 1e-9)
    assert s.omega_e_rad_s == pytest.approx(PT.idle_speed_rad_s, rel=1e-3)
    assert s.engine_torque_nm > 0.0  # the governor fuels the engine against the creep load
    assert s.v_mps > STALL_SPEED_MPS  # the converter's creep torque holds the car on 4 %


def test_low_initial_speed_starts_in_a_low_gear_with_open_converter() -> None:
    plant = Plant(const_road(0.0), PLANT, v0_mps=5.0)
    s = plant.state
    assert s.gear <= 3 and not s.converter_locked
    assert s.omega_e_rad_s >= PT.idle_speed_rad_s


# ---------------------------------------------------------------------------------------------------
# Tier 2: energy audit
# ---------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def hilly_drive() -> tuple[Plant, list]:
    """Launch from 6 m/s to 25 m/s, then hills of +-6 %: shifts, lock-up events, engine braking, brakes."""
    road = piecewise_road([(1200.0, 0.0), (900.0, 0.06), (300.0, 0.0), (900.0, -0.06), (600.0, 0.02),
                           (600.0, -0.03), (600.0, 0.0)])
    plant = Plant(road, PLANT, v0_mps=6.0)
    logs = speed_hold(plant, 25.0, 170, kp=250.0)
    return plant, logs


@pytest.mark.parametrize("piece_m", [30.0, 2.0])
def test_energy_audit_closes_to_round_off_through_locked_shifts(piece_m) -> None:
    """Drive and brake in turn on the flat: the locked converter shifts up and down (inertia phases with the
    engine tied to the wheels), and the audit still closes to round-off (measured 1.3e-16 and 3.2e-16)."""
    plant = Plant(const_road(0.0, 6000.0), PLANT, v0_mps=22.0)
    for i in range(int(6000.0 / piece_m)):
        plant.advance((150.0, -50.0)[i % 2], piece_m)
    assert plant.state.n_shifts >= 4
    assert plant.energy_audit().relative_residual < 1e-13


def test_energy_audit_closes_over_hilly_drive(hilly_drive) -> None:
    plant, logs = hilly_drive
    a = plant.energy_audit()
    assert plant.state.n_shifts >= 4
    assert sum(log.brake_force_mean_n for log in logs) > 0
    assert a.converter_loss_j > 0 and a.shift_loss_j > 0 and a.brake_j > 0
    assert abs(a.residual_j) < 0.005 * a.engine_work_abs_j
    assert a.relative_residual < 1e-12
    for name in ("driveline_loss_j", "converter_loss_j", "shift_loss_j", "brake_j", "rolling_j", "linear_j",
                 "aero_j"):
        assert getattr(a, name) >= 0.0, name
    assert 0.0 < a.engine_work_j < a.fuel_energy_j
    assert a.kinetic_change_j == pytest.approx(0.5 * plant.params.vehicle_side_mass_kg
                                               * (plant.state.v_mps ** 2 - 36.0), rel=1e-12)


def test_elevation_integrates_the_road(hilly_drive) -> None:
    plant, _ = hilly_drive
    s = plant.state
    ref = float(plant.road.elevation_at(s.position_m))
    climb = 0.06 * 1800 + 0.02 * 600 + 0.03 * 600
    # The plant integrates sin(atan(phi)) along the path; the road uses phi per horizontal step (< 0.2 %).
    assert abs(s.elevation_m - ref) < 2e-3 * climb
    a = plant.energy_audit()
    dh = s.elevation_m - float(plant.road.elevation_at(0.0))
    assert a.potential_change_j == pytest.approx(PT.mass_kg * VEH.alpha1 * dh, rel=1e-9)


def test_shift_transient_reduces_delivered_torque() -> None:
    """A kickdown's inertia phase diverts engine torque to spin the engine up: the delivered torque dips."""
    plant = Plant(piecewise_road([(30.0, 0.0), (3000.0, 0.05)]), PLANT, v0_mps=30.0)
    plant.advance(t_eq(30.0), 30.0)
    dips = []
    for _ in range(30):
        log = plant.advance(260.0, 1.5)
        dips.append((log.n_shifts, log.torque_delivered_nm))
        if plant.state.gear == 5 and not plant.state.shifting:
            break
    assert any(n for n, _ in dips)
    assert min(t for _, t in dips) < 0.9 * 260.0
    assert dips[-1][1] == pytest.approx(260.0, rel=0.05)
    assert plant.energy_audit().shift_loss_j > 0


@settings(max_examples=20, deadline=None)
@given(t6=st.floats(-600.0, 350.0), v0=st.floats(12.0, 33.0), grade=st.floats(-0.05, 0.05))
def test_invariants_for_any_held_request(t6: float, v0: float, grade: float) -> None:
    plant = Plant(const_road(grade, 600.0), PLANT, v0_mps=v0)
    try:
        logs = [plant.advance(t6, 45.0) for _ in range(3)]
    except PlantStalled:
        return
    s = plant.state
    assert s.position_m == pytest.approx(135.0, abs=1e-9)
    assert 1 <= s.gear <= 6
    assert s.omega_e_rad_s >= PT.idle_speed_rad_s * (1 - 1e-6)
    assert s.omega_e_rad_s <= PT.max_speed_rad_s * 1.02
    for log in logs:
        assert log.brake_force_mean_n >= 0.0 and log.fuel_kg >= 0.0
        assert log.engine_torque_mean_nm <= PT.peak_torque_nm + 1e-9
    v_hi = max(v0, s.v_mps)  # a held request on a constant grade: the speed is monotone
    if (t6 <= float(cut_torque_6th_nm(v_hi, VEH)) - 0.5 and s.gear == 6
            and s.omega_e_rad_s > plant.params.dfco_reengage_speed_rad_s
            and all(log.converter_locked_end and log.n_shifts == 0 and log.gear_end == 6 for log in logs)):
        # Fuel cut on a closed pedal, a request below the motoring torque (an open converter idles, fuelled;
        # so does an engine at or below the re-engagement speed). Locked and without a shift the engine speed
        # is monotone: it was above the re-engagement speed, and the request below motoring, all along.
        assert logs[-1].fuel_kg == 0.0
    audit = plant.energy_audit()
    # At a request near 0 Nm (a closed pedal cuts the injection, and a request of 1e-50 Nm does no work either)
    # the engine does next to no work and relative_residual loses its scale. The residual (round-off, the
    # kinematic mismatch of a locked inertia phase) is judged against the larger of the engine work and the
    # kinetic energy given up.
    assert abs(audit.residual_j) < 0.005 * max(audit.engine_work_abs_j, abs(audit.kinetic_change_j))


# ---------------------------------------------------------------------------------------------------
# Tier 3: the scalar twins of the vectorized physics, converter laws, shift lines
# ---------------------------------------------------------------------------------------------------

def test_scalar_converter_matches_vectorized() -> None:
    tc = TorqueConverter()
    wp = np.array([80.0, 100.0, 150.0, 200.0, 200.0, 200.0, 200.0, 300.0, 150.0, 120.0])
    wt = np.array([0.0, 50.0, 127.5, 180.0, 199.0, 200.0, 210.0, 500.0, 100.0, 121.0])
    tp, tt = converter_torques_nm(wp, wt, tc)
    for j in range(wp.size):
        p, dp, tr = _converter_scalar(wp[j], wt[j], 1 / tc.k_factor ** 2, tc.stall_torque_ratio,
                                      tc.coupling_speed_ratio)
        assert p == pytest.approx(tp[j], rel=1e-12, abs=1e-12)
        assert tr * p == pytest.approx(tt[j], rel=1e-12, abs=1e-12)
        eps = 1e-6
        p2, _, _ = _converter_scalar(wp[j] + eps, wt[j], 1 / tc.k_factor ** 2, tc.stall_torque_ratio,
                                     tc.coupling_speed_ratio)
        assert dp == pytest.approx((p2 - p) / eps, rel=1e-4, abs=1e-6)
        assert dp >= 0.0


def test_converter_laws() -> None:
    tc = TorqueConverter()
    tp, tt = converter_torques_nm(np.array([200.0, 200.0, 200.0]), np.array([0.0, 200.0, 170.0]), tc)
    assert tp[0] == pytest.approx((200.0 / tc.k_factor) ** 2)
    assert tt[0] / tp[0] == pytest.approx(tc.stall_torque_ratio)
    assert tp[1] == 0.0 and tt[1] == 0.0
    assert tt[2] / tp[2] == pytest.approx(1.0)  # the coupling point
    sr = np.linspace(0.0, 1.3, 2601)
    tp, tt = converter_torques_nm(np.full_like(sr, 200.0), 200.0 * sr, tc)
    assert np.all(np.diff(tp) <= 1e-12)  # capacity falls as the turbine catches up, negative on overrun
    assert np.all(np.abs(np.diff(tp)) < 1.0)  # continuous (5.5 Nm per rad/s at most, steps of 0.1 rad/s)
    assert np.all(tp[sr > 1] < 0) and np.all(tt[sr < 1] > 0)
    assert np.all(tt * 200.0 * sr <= tp * 200.0 + 1e-9)  # turbine power never exceeds pump power


def test_scalar_full_load_lookup_matches_vehicle_map() -> None:
    plant = Plant(const_road(0.0), PLANT, v0_mps=25.0)
    for w in np.linspace(0.0, 800.0, 97):
        assert _interp_scalar(float(w), plant._fl_w, plant._fl_t, plant._fl_s) == pytest.approx(
            float(full_load_torque_nm(w, VEH)), rel=1e-12)


def test_road_loads_reduce_to_eq1() -> None:
    v = np.array([20.0, 30.0])
    fg, fr, fl, fa = road_load_forces_n(v, 0.0, VEH)
    total = (fg + fr + fl + fa) / PT.mass_kg
    assert np.allclose(total, -acceleration_mps2(v, 0.0, 0.0, VEH), rtol=1e-12)
    fg, fr, _, _ = road_load_forces_n(25.0, 0.05, VEH)
    assert float(fg) == pytest.approx(PT.mass_kg * 9.81 * math.sin(math.atan(0.05)), rel=1e-12)
    assert float(fr) == pytest.approx(PT.mass_kg * VEH.alpha2 * math.cos(math.atan(0.05)), rel=1e-12)


def test_shift_line_interpolation() -> None:
    plant = Plant(const_road(0.0), PLANT, v0_mps=25.0)
    sh = ShiftSchedule()
    for p in (-1.0, 0.0, 0.2, 0.5, 0.9, 1.5):
        ref = float(shift_line_speed_mps(p, 18.0, 45.0, sh.pedal_light, sh.pedal_heavy))
        assert plant._line(p, 18.0, 45.0) == pytest.approx(ref, rel=1e-12)
    assert float(shift_line_speed_mps(0.55, 18.0, 45.0, 0.2, 0.9)) == pytest.approx(31.5)


def test_sixth_gear_effective_mass_is_the_paper_mass() -> None:
    pp = PlantParams(vehicle=VEH)
    reflected = PT.engine_inertia_kgm2 * C6 ** 2 * PT.driveline_efficiency
    assert pp.vehicle_side_mass_kg + reflected == pytest.approx(PT.mass_kg, rel=1e-12)
    assert 0.99 * PT.mass_kg < pp.vehicle_side_mass_kg < PT.mass_kg


# ---------------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("make", [
    lambda: ShiftSchedule(min_time_in_gear_s=-1.0),
    lambda: ShiftSchedule(torque_phase_s=0.0),
    lambda: ShiftSchedule(inertia_phase_s=math.nan),
    lambda: ShiftSchedule(pedal_light=0.9, pedal_heavy=0.2),
    lambda: ShiftSchedule(upshift_max_pedal=1.1),
    lambda: ShiftSchedule(upshift_light_mps=(4.5, 7.5, 11.0, 14.5)),
    lambda: ShiftSchedule(downshift_light_mps=(2.5, 5.0, 8.0, 10.5, 17.5)),
    lambda: ShiftSchedule(max_engine_speed_fraction=1.5),
    lambda: TorqueConverter(k_factor=0.0),
    lambda: TorqueConverter(stall_torque_ratio=0.5),
    lambda: TorqueConverter(coupling_speed_ratio=1.0),
    lambda: TorqueConverter(lockup_speed_mps=(math.inf, -1.0, 8.0, 10.0, 13.0, 16.0)),
    lambda: TorqueConverter(unlock_hysteresis_mps=-1.0),
    lambda: PlantParams(vehicle=VEH, dt_s=0.0),
    lambda: PlantParams(vehicle=VEH, dt_s=0.2),
    lambda: PlantParams(vehicle=VEH, brake_max_n=-1.0),
    lambda: PlantParams(vehicle=VEH, idle_governor_gain_nm_s_per_rad=0.0),
    lambda: PlantParams(vehicle=VEH, converter=TorqueConverter(lockup_speed_mps=(math.inf, 8.0, 10.0))),
    lambda: Plant(const_road(0.0), PLANT, v0_mps=0.2),
    lambda: Plant(const_road(0.0), PLANT, v0_mps=math.inf),
    lambda: Plant(const_road(0.0), PLANT, position_m=-5.0),
])
def test_invalid_parameters_raise_value_error(make) -> None:
    with pytest.raises(ValueError):
        make()


def test_invalid_advance_arguments_raise_value_error() -> None:
    plant = Plant(const_road(0.0), PLANT, v0_mps=25.0)
    with pytest.raises(ValueError):
        plant.advance(math.nan)
    with pytest.raises(ValueError):
        plant.advance(100.0, 0.0)
    with pytest.raises(ValueError):
        plant.advance(100.0, -3.0)
    assert plant.state.time_s == 0.0
