"""Deceleration fuel cut-off (DFCO) of the plant: injection state, torque while cut, entry delay,
re-engagement, and the DP optimum replayed on the plant against the DP's model fuel.

The cut-off logic is tested under both coast models: the ideal one (a closed pedal is a request at or below
zero, the cut engine coasts at 0 Nm) and the honest one with the pedal closed by mode ``CUT`` (the cut
engine delivers its motoring torque). The honest engine braking itself is tested in ``test_plant_coast``."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from ecocruise.control import DPReplay, simulate
from ecocruise.model import (
    FORD_ESCAPE_2015,
    IDEAL_COAST,
    DriveMode,
    Road,
    cut_torque_6th_nm,
    engine_fuel_rate_kg_h,
    equilibrium_torque_nm,
    kinetic_energy_j,
    load_road,
    marginal_fuel_kg_per_j,
    motoring_torque_nm,
)
from ecocruise.optimal import solve_dp
from ecocruise.plant import Plant, PlantParams, SegmentLog

VEH = FORD_ESCAPE_2015
IDEAL = dataclasses.replace(VEH, coast_model=IDEAL_COAST)
PT = VEH.powertrain
PARAMS = PlantParams(vehicle=VEH)
PARAMS_IDEAL = PlantParams(vehicle=IDEAL)
DRIVE, CUT = DriveMode.DRIVE, DriveMode.CUT
#: (coast model, plant parameters, mode that closes the pedal at a request <= 0)
COASTS = [pytest.param(IDEAL, DRIVE, id="ideal"), pytest.param(VEH, CUT, id="honest-cut")]
W_RE = PARAMS.dfco_reengage_speed_rad_s
DT = PARAMS.dt_s
TAU = PT.torque_time_constant_s
#: The map's T = 0+ rate [kg/h] is what a fuelled engine burns at T <= 0; its minimum over engine speed.
MDOT_0PLUS_MIN_KG_H = 0.36


def flat(length_m: float = 6000.0) -> Road:
    return Road("flat", 30.0, np.zeros(int(length_m / 30.0)))


def t_mot(omega: float) -> float:
    return -(PT.motoring_nm_at_idle + PT.motoring_nm_per_rad_s * omega)


def duration(log: SegmentLog) -> float:
    return log.t_end_s - log.t_start_s


# ---------------------------------------------------------------------------------------------------
# Parameters and state
# ---------------------------------------------------------------------------------------------------

def test_dfco_defaults() -> None:
    assert PARAMS.dfco_entry_delay_s == 0.0  # the paper's model: a closed pedal burns nothing at once
    assert PARAMS.dfco_reengage_speed_rad_s == pytest.approx(1000.0 * math.pi / 30.0, rel=1e-12)
    assert PT.idle_speed_rad_s < W_RE < PT.max_speed_rad_s


@pytest.mark.parametrize("kw", [
    {"dfco_entry_delay_s": -0.1}, {"dfco_entry_delay_s": math.nan}, {"dfco_entry_delay_s": math.inf},
    {"dfco_reengage_speed_rad_s": PT.idle_speed_rad_s}, {"dfco_reengage_speed_rad_s": 50.0},
    {"dfco_reengage_speed_rad_s": PT.max_speed_rad_s}, {"dfco_reengage_speed_rad_s": math.nan},
    {"dfco_reengage_speed_rad_s": "1000"},
])
def test_invalid_dfco_parameters_raise_value_error(kw: dict) -> None:
    with pytest.raises(ValueError, match="dfco_"):
        PlantParams(vehicle=VEH, **kw)


def test_initial_state_reports_the_cut() -> None:
    assert not Plant(flat(), PARAMS, v0_mps=30.0).state.fuel_cut
    # Ideal: holding 30 m/s on -5 % needs T < 0, a closed pedal.
    downhill = Plant(Road("down", 30.0, np.full(100, -0.05)), PARAMS_IDEAL, v0_mps=30.0)
    assert downhill.state.fuel_cut and downhill.state.engine_torque_nm < 0.0
    log = downhill.advance(downhill.state.engine_torque_nm, 30.0)  # the steady closed pedal stays cut
    assert log.fuel_kg == 0.0 and log.fuel_cut_time_s == pytest.approx(duration(log), abs=1e-9)
    # Honest: -5 % at 30 m/s needs about the cut point itself; -8 % needs engine braking and the brakes.
    t6 = float(equilibrium_torque_nm(30.0, -0.08, VEH))
    assert t6 < float(cut_torque_6th_nm(30.0, VEH))
    downhill = Plant(Road("down", 30.0, np.full(100, -0.08)), PARAMS, v0_mps=30.0)
    s = downhill.state
    assert s.fuel_cut and s.engine_torque_nm == pytest.approx(float(motoring_torque_nm(s.omega_e_rad_s, VEH)))
    log = downhill.advance(t6, 30.0)
    assert log.fuel_kg == 0.0 and log.fuel_cut_time_s == pytest.approx(duration(log), abs=1e-9)
    assert log.brake_force_mean_n > 0.0 and abs(log.v_end_mps - 30.0) < 0.01


# ---------------------------------------------------------------------------------------------------
# Closed pedal: no fuel, torque without a combustion part
# ---------------------------------------------------------------------------------------------------

def test_coast_entry_burns_no_fuel_ideal() -> None:
    """Ideal model, 140 -> 0 Nm at 30 m/s: no fuel, and the cut engine coasts at exactly 0 Nm."""
    plant = Plant(flat(), PARAMS_IDEAL, v0_mps=30.0)
    for _ in range(5):
        plant.advance(140.0, 30.0)
    assert not plant.state.fuel_cut and plant.state.engine_torque_nm == pytest.approx(140.0, abs=1e-3)
    f0 = plant.state.fuel_kg
    logs = [plant.advance(0.0, 3.0) for _ in range(50)]
    assert plant.state.fuel_kg - f0 == 0.0
    for log in logs:
        assert log.fuel_kg == 0.0
        assert log.fuel_cut_time_s == pytest.approx(duration(log), abs=1e-9)
        assert log.engine_torque_mean_nm == 0.0  # the positive part vanished at the first step
    assert plant.state.fuel_cut
    # One DP-sized stage does the same.
    plant = Plant(flat(), PARAMS_IDEAL, v0_mps=30.0)
    plant.advance(140.0, 30.0)
    log = plant.advance(0.0, 30.0)
    assert log.fuel_kg == 0.0 and log.fuel_cut_time_s == pytest.approx(duration(log), abs=1e-9)


def test_coast_entry_burns_no_fuel_and_brakes_on_the_engine_honest() -> None:
    """Honest model, 140 Nm -> CUT at 30 m/s: no fuel from the first step, the engine at its motoring torque."""
    plant = Plant(flat(), PARAMS, v0_mps=30.0)
    for _ in range(5):
        plant.advance(140.0, 30.0)
    f0 = plant.state.fuel_kg
    logs = [plant.advance(0.0, 3.0, CUT) for _ in range(50)]
    assert plant.state.fuel_kg - f0 == 0.0
    for log in logs:
        assert log.fuel_kg == 0.0 and log.mode_end == CUT
        assert log.fuel_cut_time_s == pytest.approx(duration(log), abs=1e-9)
        # The torque is the motoring torque at each step's start speed; the mean lies within a step's fall.
        assert log.engine_torque_mean_nm == pytest.approx(t_mot(log.omega_e_mean_rad_s), abs=0.01)
    assert plant.state.fuel_cut


def test_torque_while_cut_stays_between_motoring_and_zero_and_rises_through_the_lag_ideal() -> None:
    plant = Plant(flat(), PARAMS_IDEAL, v0_mps=30.0)
    plant.advance(140.0, 30.0)
    first = plant.advance(-100.0, 0.25)  # one step (0.25 m at 30 m/s is under 10 ms)
    assert first.n_steps == 1 and first.engine_torque_mean_nm == 0.0  # 140 Nm -> 0 at once, no lag
    for _ in range(60):
        log = plant.advance(-100.0, 1.0)
        s = plant.state
        # The state's torque is the last step's, held to motoring at the step's start speed, which is up to
        # ~0.03 rad/s above the end speed reported (0.08 Nm s/rad of motoring slope: < 0.003 Nm).
        assert t_mot(s.omega_e_rad_s) - 0.01 <= s.engine_torque_nm <= 0.0
        assert t_mot(log.omega_e_mean_rad_s) - 0.01 <= log.engine_torque_mean_nm <= 0.0
        assert log.fuel_kg == 0.0 and s.fuel_cut
    # -100 Nm in 6th is below motoring: the torque fell through the lag to motoring, the brakes do the rest.
    assert plant.state.engine_torque_nm == pytest.approx(t_mot(plant.state.omega_e_rad_s), abs=0.05)
    assert log.brake_force_mean_n > 0.0
    te0 = plant.state.engine_torque_nm
    # Tip-in: injection resumes at once (the first step burns the T = 0+ rate), the torque rises from te0.
    cmd = 100.0
    tip = plant.advance(cmd, 0.25)
    assert tip.n_steps == 1 and tip.fuel_cut_time_s == 0.0 and not plant.state.fuel_cut
    assert tip.engine_torque_mean_nm == pytest.approx(te0, abs=1e-9) and tip.fuel_kg > 0.0
    # The lag of a positive request is unchanged: T = cmd + (te0 - cmd) exp(-t / tau), exact at the steps.
    t = duration(tip)
    for _ in range(5):
        log = plant.advance(cmd, 0.2)  # one step each above 20 m/s
        assert log.n_steps == 1
        assert plant.state.engine_torque_nm == pytest.approx(cmd + (te0 - cmd) * math.exp(-t / TAU), abs=1e-9)
        t += duration(log)
    assert te0 < 0.0 < plant.state.engine_torque_nm < cmd


def test_torque_while_cut_is_motoring_at_once_and_rises_through_the_lag_honest() -> None:
    plant = Plant(flat(), PARAMS, v0_mps=30.0)
    plant.advance(140.0, 30.0)
    w0 = plant.state.omega_e_rad_s
    first = plant.advance(-100.0, 0.25)  # one step: 140 Nm -> motoring at once (no combustion, no lag)
    assert first.n_steps == 1 and first.engine_torque_mean_nm == pytest.approx(t_mot(w0), rel=1e-12)
    assert first.fuel_kg == 0.0 and first.brake_force_mean_n > 0.0
    for _ in range(20):
        plant.advance(-100.0, 1.0)
    te0 = plant.state.engine_torque_nm
    assert te0 == pytest.approx(t_mot(plant.state.omega_e_rad_s), abs=0.01)
    tip = plant.advance(100.0, 0.25)  # injection resumes; the lag starts from the motoring torque
    assert tip.n_steps == 1 and tip.fuel_cut_time_s == 0.0 and not plant.state.fuel_cut
    assert tip.engine_torque_mean_nm == pytest.approx(te0, abs=1e-9)
    t = duration(tip)
    for _ in range(5):
        log = plant.advance(100.0, 0.2)
        assert plant.state.engine_torque_nm == pytest.approx(100.0 + (te0 - 100.0) * math.exp(-t / TAU),
                                                             abs=1e-9)
        t += duration(log)


def test_fuel_resumes_on_the_first_positive_request() -> None:
    plant = Plant(flat(), PARAMS_IDEAL, v0_mps=30.0)
    plant.advance(0.0, 30.0)
    assert plant.state.fuel_cut
    log = plant.advance(50.0, 0.25)
    assert log.n_steps == 1 and log.fuel_cut_time_s == 0.0 and not plant.state.fuel_cut
    omega = plant.state.omega_e_rad_s
    rate = float(engine_fuel_rate_kg_h(omega, math.ulp(0.0), VEH))  # the T = 0+ rate at T <= 0, fuelled
    assert log.fuel_kg == pytest.approx(rate * duration(log) / 3600.0, rel=1e-3)
    # Honest: the first fuelled step after a cut is priced by the bridge at the torque it delivers.
    plant = Plant(flat(), PARAMS, v0_mps=30.0)
    plant.advance(0.0, 30.0, CUT)
    assert plant.state.fuel_cut
    for _ in range(3):
        log = plant.advance(50.0, 0.25)
        assert log.n_steps == 1 and log.fuel_cut_time_s == 0.0 and not plant.state.fuel_cut
        rate = float(engine_fuel_rate_kg_h(log.omega_e_mean_rad_s, log.engine_torque_mean_nm, VEH))
        assert log.fuel_kg == pytest.approx(rate * duration(log) / 3600.0, rel=1e-12, abs=1e-15)


# ---------------------------------------------------------------------------------------------------
# Property: over any request sequence the cut follows the rule
# ---------------------------------------------------------------------------------------------------

_request = st.one_of(st.floats(-60.0, 0.0), st.just(0.0), st.floats(20.0, 200.0))
_segment = st.tuples(_request, st.floats(0.5, 30.0))


@pytest.mark.parametrize("vehicle, closing", COASTS)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(v0=st.floats(16.0, 33.0), delay=st.sampled_from([0.0, 0.05, 0.3, 1.0]),
       segments=st.lists(_segment, min_size=1, max_size=10))
def test_no_fuel_with_a_closed_pedal_after_the_delay(vehicle, closing, v0: float, delay: float,
                                                     segments: list[tuple[float, float]]) -> None:
    plant = Plant(flat(), PlantParams(vehicle=vehicle, dfco_entry_delay_s=delay), v0_mps=v0)
    t_closed = 0.0  # the plant starts on a positive request (flat road)
    margin = 1.0    # rad/s: the engine speed is sampled at segment ends only
    for req, dist in segments:
        s0 = plant.state
        log = plant.advance(req, dist, DRIVE if req > 0 else closing)
        s1 = plant.state
        dur = duration(log)
        assert 0.0 <= log.fuel_cut_time_s <= dur + 1e-12
        if req > 0:
            assert log.fuel_cut_time_s == 0.0 and not s1.fuel_cut
            if closing == DRIVE:
                assert log.fuel_kg >= MDOT_0PLUS_MIN_KG_H * dur / 3600.0 * (1 - 1e-9)  # every step fuelled
            else:
                # Honest: a tip-in after a cut rises from the motoring torque, on the bridge's fuel.
                assert log.fuel_kg >= 0.0
            t_closed = 0.0
            continue
        # Closed pedal. Without a shift the engine speed is monotone in the segment (the speed falls).
        steady = log.n_shifts == 0 and not s0.shifting and s0.converter_locked and s1.converter_locked
        high = steady and s0.omega_e_rad_s > W_RE + margin and s1.omega_e_rad_s > W_RE + margin
        low = steady and s0.omega_e_rad_s <= W_RE and s1.omega_e_rad_s <= W_RE
        left = delay - t_closed  # delay still to run at the segment's start [s]
        if high:
            expected = dur - max(left, 0.0)
            # The cut starts on the first step boundary at or after the delay.
            assert expected - DT - 1e-9 <= log.fuel_cut_time_s <= max(expected, 0.0) + 1e-9
            event("closed pedal, engine above re-engagement: " + ("cut" if left <= 1e-12 else "in the delay"))
            if left <= 1e-12:
                assert log.fuel_kg == 0.0
                assert log.fuel_cut_time_s == pytest.approx(dur, abs=1e-9)
                assert s1.fuel_cut
            elif dur < left:
                assert log.fuel_cut_time_s == 0.0 and log.fuel_kg > 0.0 and not s1.fuel_cut
        if low:
            event("closed pedal, engine below re-engagement")
            assert log.fuel_cut_time_s == 0.0 and log.fuel_kg > 0.0 and not s1.fuel_cut
        t_closed += dur
    audit = plant.energy_audit()
    assert abs(audit.residual_j) < 1e-3 * max(audit.engine_work_abs_j, abs(audit.kinetic_change_j))


# ---------------------------------------------------------------------------------------------------
# Entry delay and re-engagement
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("vehicle, closing", COASTS)
def test_entry_delay_is_honoured_across_segments(vehicle, closing) -> None:
    delay = 1.0
    plant = Plant(flat(), PlantParams(vehicle=vehicle, dfco_entry_delay_s=delay), v0_mps=30.0)
    for _ in range(5):
        plant.advance(140.0, 30.0)
    t_closed = 0.0
    fuel_in_delay = 0.0
    cut_total = 0.0
    while t_closed < 3.0:
        log = plant.advance(0.0, 3.0, closing)  # ~0.1 s segments: the delay spans about ten of them
        dur = duration(log)
        if t_closed + dur <= delay - DT:
            assert log.fuel_cut_time_s == 0.0 and log.fuel_kg > 0.0
            fuel_in_delay += log.fuel_kg
        elif t_closed >= delay:
            assert log.fuel_kg == 0.0 and log.fuel_cut_time_s == pytest.approx(dur, abs=1e-9)
        cut_total += log.fuel_cut_time_s
        t_closed += dur
    assert plant.state.fuel_cut
    assert cut_total == pytest.approx(t_closed - delay, abs=DT + 1e-9)
    # Fuelled during the delay: the lagged torque tail, then at least the T = 0+ rate.
    rate_0plus = float(engine_fuel_rate_kg_h(plant.state.omega_e_rad_s, math.ulp(0.0), VEH))
    assert fuel_in_delay > 0.9 * rate_0plus * (delay - DT) / 3600.0

    # A positive request restarts the timer: 0.6 s closed, a short tip-in, then a full delay again.
    plant = Plant(flat(), PlantParams(vehicle=vehicle, dfco_entry_delay_s=delay), v0_mps=30.0)
    plant.advance(0.0, 18.0, closing)
    plant.advance(40.0, 3.0)
    t_closed = 0.0
    while t_closed < 1.5:
        log = plant.advance(0.0, 3.0, closing)
        if t_closed + duration(log) <= delay - DT:
            assert log.fuel_cut_time_s == 0.0
        t_closed += duration(log)
    assert plant.state.fuel_cut


@pytest.mark.parametrize("vehicle, closing", COASTS)
def test_injection_resumes_at_the_reengagement_speed_and_the_idle_governor_keeps_working(vehicle,
                                                                                          closing) -> None:
    """Coasting (closed pedal) up a 3 % grade from 22 m/s down to 3 m/s: the cut ends at the re-engagement
    speed, downshifts lift the engine above it again, and with the converter open the governor holds idle."""
    plant = Plant(Road("up", 30.0, np.full(60, 0.03)), PlantParams(vehicle=vehicle), v0_mps=22.0)
    resumed = recut = False
    fuel_low = 0.0
    while plant.state.v_mps > 3.0:
        s0 = plant.state
        log = plant.advance(0.0, 1.0, closing)
        s1 = plant.state
        assert s1.omega_e_rad_s >= PT.idle_speed_rad_s * (1 - 1e-3)
        steady = log.n_shifts == 0 and not s0.shifting and not s1.shifting
        if closing == CUT:
            # Honest: with the converter open the fuelled closed pedal (0 Nm) lifts the engine off its
            # motoring torque, so its speed can cross the re-engagement speed within a segment and cut for a
            # few steps; the segment-end speeds say which side it was on only with the converter locked.
            steady = steady and s0.converter_locked and s1.converter_locked
        if steady and min(s0.omega_e_rad_s, s1.omega_e_rad_s) > W_RE + 1.0:
            assert log.fuel_kg == 0.0 and log.fuel_cut_time_s == pytest.approx(duration(log), abs=1e-9)
            recut |= resumed
        if steady and max(s0.omega_e_rad_s, s1.omega_e_rad_s) <= W_RE:
            assert log.fuel_cut_time_s == 0.0 and not s1.fuel_cut
            if s0.engine_torque_nm >= 0.0:
                # Fuelled at 0 Nm or above (honest: once the lag has risen from the motoring torque, on the
                # bridge's fuel, to the fuelled closed pedal's 0 Nm).
                assert log.fuel_kg >= MDOT_0PLUS_MIN_KG_H * duration(log) / 3600.0 * (1 - 1e-9)
            else:
                assert log.fuel_kg > 0.0
            resumed = True
            fuel_low += log.fuel_kg
    assert resumed and recut and fuel_low > 0.0
    assert plant.state.gear <= 2 and not plant.state.converter_locked


# ---------------------------------------------------------------------------------------------------
# DP optimum replayed on the plant
# ---------------------------------------------------------------------------------------------------

# The replays below plan and drive with the ideal coast model: its DP plans a closed-pedal stage as free
# and its plant coasts free, so the plant must land on the model's fuel. (The honest DP plans in modes the
# replay of a torque sequence does not carry.)

#: A plant without the engine's torque lag: the plain open-loop replay then lands on the model's fuel.
_NO_LAG = PlantParams(vehicle=dataclasses.replace(
    IDEAL, powertrain=dataclasses.replace(PT, torque_time_constant_s=1e-6)))


def _replay_gap(road: Road, v_ref: float, params: PlantParams,
                lag_s: float = 0.0) -> tuple[float, float, np.ndarray, object]:
    """Plant fuel at the road's end over the DP's model fuel, raw and with the kinetic-energy note."""
    sol = solve_dp(road, v_ref, IDEAL)
    res = simulate(road, DPReplay(sol.torque_nm, lag_s=lag_s), v_ref, plant_params=params)
    fuel = float(res.fuel_kg_cum[-1])
    # The model ends at sol.v_mps[-1], the plant a little off it: charge the difference of stored kinetic
    # energy at the model's marginal fuel price in steady cruise.
    de = float(kinetic_energy_j(res.v_mps[-1], IDEAL) - kinetic_energy_j(sol.v_mps[-1], IDEAL))
    fuel_ke = fuel - float(marginal_fuel_kg_per_j(v_ref, IDEAL)) * de
    return fuel / sol.fuel_kg - 1.0, fuel_ke / sol.fuel_kg - 1.0, np.diff(res.fuel_kg_cum), sol


@pytest.fixture(scope="module")
def rp1_12k() -> Road:
    return load_road("rp1").segment(0, 12000, name="rp1-12k")


def test_dp_replay_closed_pedal_stages_burn_nothing(rp1_12k) -> None:
    sol = solve_dp(rp1_12k, 30.0, IDEAL)
    coast = sol.torque_nm <= 0
    assert coast.sum() >= 40  # 48 closed-pedal stages, 15 coast entries
    plant = Plant(rp1_12k, PARAMS_IDEAL, v0_mps=30.0)
    logs = [plant.advance(float(t), rp1_12k.ds_m) for t in sol.torque_nm]
    for log, closed in zip(logs, coast, strict=True):
        if closed:
            assert log.fuel_kg == 0.0 and log.fuel_cut_time_s == pytest.approx(duration(log), abs=1e-9)
        else:
            assert log.fuel_cut_time_s == 0.0 and log.fuel_kg > 0.0
    assert plant.state.n_shifts == 0


def test_dp_replay_without_torque_lag_matches_model_fuel_quick(rp1_12k) -> None:
    """With the torque lag removed the plant burns the DP's model fuel: DFCO closed the coast gap."""
    raw, ke, seg_fuel, sol = _replay_gap(rp1_12k, 30.0, _NO_LAG)
    assert seg_fuel[sol.torque_nm <= 0].sum() == 0.0
    assert abs(raw) < 0.002 and abs(ke) < 0.002  # measured -0.03 %


def test_dp_replay_matches_model_fuel_quick(rp1_12k) -> None:
    """The replay that compensates the torque lag burns the DP's model fuel on the real plant."""
    raw, ke, _, _ = _replay_gap(rp1_12k, 30.0, PARAMS_IDEAL, lag_s=PT.torque_time_constant_s)
    assert abs(raw) < 0.002 and abs(ke) < 0.002


def test_the_plain_open_loop_replay_falls_behind_the_plan(rp1_12k) -> None:
    """Without the lag compensation every tip-in after a coast loses about tau*T of torque-time."""
    raw, _, _, _ = _replay_gap(rp1_12k, 30.0, PARAMS_IDEAL)
    assert raw < -0.002  # measured -0.35 %: the plant ran slower than planned and burnt less


_ROADS = [("rp1", 30.0), ("rp2", 30.0), ("arp", 25.0)]


@pytest.mark.slow
@pytest.mark.parametrize("name, v_ref", _ROADS)
def test_dp_replay_without_torque_lag_matches_model_fuel(name: str, v_ref: float) -> None:
    raw, ke, seg_fuel, sol = _replay_gap(load_road(name), v_ref, _NO_LAG)
    assert seg_fuel[sol.torque_nm <= 0].sum() == 0.0
    assert abs(raw) < 0.002 and abs(ke) < 0.002  # measured -0.04 %, -0.02 %, -0.07 %


@pytest.mark.slow
@pytest.mark.parametrize("name, v_ref", _ROADS)
def test_dp_replay_matches_model_fuel(name: str, v_ref: float) -> None:
    # Measured +0.012 % (rp1), +0.004 % (rp2), +0.027 % (arp) with the lag-compensating replay.
    raw, ke, seg_fuel, sol = _replay_gap(load_road(name), v_ref, PARAMS_IDEAL,
                                        lag_s=PT.torque_time_constant_s)
    assert seg_fuel[sol.torque_nm <= 0].sum() == 0.0
    assert abs(raw) < 0.002 and abs(ke) < 0.002
