"""Closed loop: PI tracking, metrics window, energy audit, DP replay, error handling."""

from __future__ import annotations

import numpy as np
import pytest

from ecocruise.control import PI, DPReplay, PIGains, simulate
from ecocruise.model import (
    FORD_ESCAPE_2015,
    Road,
    SyntheticRoadSpec,
    equilibrium_torque_nm,
    l_per_100km,
    mpg_us,
    synthetic_road,
)
from ecocruise.plant import PlantParams

#: The plant of the paper's vehicle, for the controllers that carry no vehicle (the DP replay, scripted drivers).
PLANT = PlantParams(vehicle=FORD_ESCAPE_2015)


@pytest.fixture(scope="module")
def gentle() -> Road:
    return synthetic_road("gentle", SyntheticRoadSpec(length_m=12_000.0, seed=7, max_grade=0.02))


@pytest.fixture(scope="module")
def pi_gentle(gentle):
    return simulate(gentle, PI(params=FORD_ESCAPE_2015), 30.0)


def test_pi_holds_set_speed_on_gentle_grades(pi_gentle):
    assert np.max(np.abs(pi_gentle.v_mps - 30.0)) < 0.5
    assert pi_gentle.metrics.avg_speed_mps == pytest.approx(30.0, abs=0.05)
    assert pi_gentle.metrics.gear_shifts == 0
    assert np.all(pi_gentle.gear == 6)


def test_metrics_window_and_units(pi_gentle, gentle):
    m = pi_gentle.metrics
    assert pi_gentle.n_eval == gentle.n_segments - 100
    assert m.distance_m == pytest.approx(gentle.length_m - 3000.0)
    assert m.time_s == pytest.approx(pi_gentle.time_s[pi_gentle.n_eval])
    assert m.fuel_kg == pytest.approx(pi_gentle.fuel_kg_cum[pi_gentle.n_eval])
    assert m.fuel_l_per_100km == pytest.approx(l_per_100km(m.fuel_kg, m.distance_m))
    assert m.mpg == pytest.approx(mpg_us(m.fuel_kg, m.distance_m))
    assert np.all(np.diff(pi_gentle.time_s) > 0)
    assert np.all(np.diff(pi_gentle.fuel_kg_cum) >= 0)
    # arrays have the documented lengths
    n = gentle.n_segments
    assert pi_gentle.v_mps.shape == (n + 1,) and pi_gentle.torque_request_nm.shape == (n,)
    assert np.isnan(m.solve_ms_median) and m.solver_fallbacks == 0


def test_energy_audit_closes(pi_gentle):
    assert abs(pi_gentle.metrics.energy_residual_rel) < 1e-4
    e = pi_gentle.energy
    assert e.engine_work_j > 0 and e.aero_j > 0 and e.rolling_j > 0


def test_fuel_rate_on_flat_matches_map():
    flat = Road("flat", 30.0, np.zeros(200))
    t0 = float(equilibrium_torque_nm(30.0, 0.0, FORD_ESCAPE_2015))
    res = simulate(flat, DPReplay(np.full(200, t0)), 30.0, plant_params=PLANT)
    np.testing.assert_allclose(res.v_mps, 30.0, atol=0.01)
    assert np.median(res.fuel_rate_kg_h) == pytest.approx(4.52, abs=0.01)


def test_pi_gains_and_limits_validated():
    with pytest.raises(ValueError):
        PIGains(kp_nm_per_mps=0.0)
    with pytest.raises(ValueError):
        PIGains(torque_min_nm=10.0, torque_max_nm=5.0)


def test_anti_windup_limits_integrator():
    # A long steep climb saturates a PI capped at 6th gear's full load: after the climb it must not overshoot far
    # (integrator frozen).
    grade = np.concatenate([np.zeros(50), np.full(150, 0.07), np.zeros(250)])
    pi = PI(gains=PIGains(torque_max_nm=249.5), params=FORD_ESCAPE_2015)
    res = simulate(Road("wall", 30.0, grade), pi, 30.0, eval_margin_m=0.0)
    assert res.torque_request_nm.max() == pytest.approx(249.5, abs=0.5)
    after = res.v_mps[260:]
    assert after.max() < 30.0 + 1.5


def test_road_shorter_than_margin_rejected():
    with pytest.raises(ValueError, match="shorter"):
        simulate(Road("short", 30.0, np.zeros(50)), PI(params=FORD_ESCAPE_2015), 30.0)


def test_bad_set_point_rejected(gentle):
    with pytest.raises(ValueError):
        simulate(gentle, PI(params=FORD_ESCAPE_2015), -1.0)


def test_dp_replay_length_checked(gentle):
    with pytest.raises(ValueError, match="segments"):
        simulate(gentle, DPReplay(np.zeros(10)), 30.0, plant_params=PLANT)


def test_a_controller_without_a_vehicle_needs_the_plant(gentle):
    """The DP replay carries no vehicle: the plant is not guessed (it once fell back to the paper's car)."""
    with pytest.raises(ValueError, match="plant_params"):
        simulate(gentle, DPReplay(np.zeros(gentle.n_segments)), 30.0)


def test_rp1_pi_completes():
    res = simulate(synthetic_road("rp1"), PI(params=FORD_ESCAPE_2015), 30.0)
    assert res.metrics.avg_speed_mps == pytest.approx(30.0, abs=0.1)
    assert res.metrics.fuel_l_per_100km == pytest.approx(5.3, abs=0.6)


def test_lmpc_gamma_sweep_on_rp1_trades_speed_for_fuel():
    """Closed loop on rp1: a larger fuel weight gives less fuel and a lower average speed (paper section 3)."""
    from ecocruise.control import LMPC

    road = synthetic_road("rp1")
    runs = [simulate(road, LMPC(g, params=FORD_ESCAPE_2015), 30.0).metrics for g in (0.0005, 0.002, 0.005, 0.01)]
    fuel = [m.fuel_kg for m in runs]
    speed = [m.avg_speed_mps for m in runs]
    assert all(a > b for a, b in zip(fuel, fuel[1:], strict=False))
    assert all(a > b for a, b in zip(speed, speed[1:], strict=False))
    assert all(m.solver_fallbacks == 0 and m.solver_failures == 0 for m in runs)
    assert max(m.solve_ms_median for m in runs) < 5.0


# --- kinetic-energy-corrected fuel --------------------------------------------------------------------------

def test_ke_correction_credits_exactly_k_times_the_energy_stored():
    from ecocruise.control import ke_corrected_fuel_kg
    from ecocruise.model import kinetic_energy_j, marginal_fuel_kg_per_j

    p = FORD_ESCAPE_2015
    fuel_ke, corr, k = ke_corrected_fuel_kg(1.0, 30.0, 31.0, 30.0, p)
    de = 0.5 * p.powertrain.mass_kg * (31.0 ** 2 - 30.0 ** 2)  # 61 kJ
    assert k == float(marginal_fuel_kg_per_j(30.0, p))
    # A run that ends 1 m/s faster than it started has k*dE of its fuel still in the vehicle.
    assert corr == pytest.approx(-k * de, rel=1e-12)
    assert fuel_ke == pytest.approx(1.0 - k * de, rel=1e-12)
    assert float(kinetic_energy_j(31.0, p) - kinetic_energy_j(30.0, p)) == pytest.approx(de, rel=1e-12)
    # Ending slower than the start is charged for the energy spent; ending at the start speed changes nothing.
    assert ke_corrected_fuel_kg(1.0, 30.0, 29.0, 30.0, p)[1] > 0
    assert ke_corrected_fuel_kg(1.0, 30.0, 30.0, 30.0, p)[0] == 1.0


def test_run_metrics_carry_the_ke_correction(pi_gentle):
    from ecocruise.model import kinetic_energy_j, marginal_fuel_kg_per_j

    m = pi_gentle.metrics
    assert m.v_start_mps == pi_gentle.v_mps[0]
    assert m.v_end_mps == pi_gentle.v_mps[pi_gentle.n_eval]
    k = float(marginal_fuel_kg_per_j(30.0, FORD_ESCAPE_2015))
    de = float(kinetic_energy_j(m.v_end_mps, FORD_ESCAPE_2015) - kinetic_energy_j(m.v_start_mps, FORD_ESCAPE_2015))
    assert m.ke_factor_kg_per_j == k
    assert m.ke_correction_kg == pytest.approx(-k * de, rel=1e-12, abs=1e-15)
    assert m.fuel_ke_kg == pytest.approx(m.fuel_kg - k * de, rel=1e-12)
    assert m.fuel_ke_kg_per_km == pytest.approx(1000.0 * m.fuel_ke_kg / m.distance_m)
    s = pi_gentle.summary()
    assert s["fuel_ke_kg"] == m.fuel_ke_kg and s["v_end_mps"] == m.v_end_mps


class _CoastAtTheEnd:
    """PI, except that it coasts from ``coast_from_m`` on (0 Nm in ``mode``; rolling free in neutral by default): a
    run that differs only in a final coast-down."""

    def __init__(self, coast_from_m: float, mode: int = 2) -> None:
        self.inner = PI(params=FORD_ESCAPE_2015)
        self.coast_from_m = coast_from_m
        self.mode = mode
        self.substeps = self.inner.substeps
        self.name = "PI+coast"

    def reset(self, road, v_ref_mps):  # noqa: ANN001, ANN201
        self.inner.reset(road, v_ref_mps)

    def act(self, obs):  # noqa: ANN001, ANN201
        from ecocruise.control import ControlOutput

        out = self.inner.act(obs)
        return ControlOutput(torque_nm=0.0, mode=self.mode) if obs.position_m >= self.coast_from_m - 1e-9 else out


def test_a_final_coast_down_costs_the_same_after_the_ke_correction(gentle, pi_gentle):
    m_pi = pi_gentle.metrics
    coast = simulate(gentle, _CoastAtTheEnd(m_pi.distance_m - 90.0), 30.0, plant_params=PLANT)
    m_c = coast.metrics
    assert m_c.v_end_mps < m_pi.v_end_mps - 1.0  # it did coast down, by 1.5 m/s
    raw = abs(m_c.fuel_kg - m_pi.fuel_kg) / m_pi.fuel_kg
    corrected = abs(m_c.fuel_ke_kg - m_pi.fuel_ke_kg) / m_pi.fuel_ke_kg
    assert raw > 0.01  # the raw fuel books the coast as a saving of over 1 %
    assert corrected < 0.001  # rolling free exchanges kinetic energy for road load: the corrected fuel agrees
    # In gear with the injection cut the engine's drag wastes part of that energy: the correction charges it
    # (+0.2 % measured).
    cut = simulate(gentle, _CoastAtTheEnd(m_pi.distance_m - 90.0, mode=1), 30.0, plant_params=PLANT).metrics
    assert cut.v_end_mps < m_c.v_end_mps - 0.2
    assert cut.fuel_ke_kg > m_pi.fuel_ke_kg * 1.001


def test_a_longer_coast_down_agrees_at_equal_average_speed(gentle, pi_gentle):
    """A 150-m coast also drives slower; against PI at the same average speed the corrected fuel agrees (within the
    idle fuel of the neutral coast and the PI line's fit: -0.12 % measured)."""
    from ecocruise.evaluation import fit_pi_line

    m_pi = pi_gentle.metrics
    m_c = simulate(gentle, _CoastAtTheEnd(m_pi.distance_m - 150.0), 30.0, plant_params=PLANT).metrics
    runs = [simulate(gentle, PI(params=FORD_ESCAPE_2015), v).metrics for v in (29.0, 29.5, 30.5, 31.0)] + [m_pi]
    line = fit_pi_line(np.array([m.avg_speed_mps for m in runs]), np.array([m.avg_speed_mps for m in runs]),
                       np.array([1000.0 * m.fuel_ke_kg / m.distance_m for m in runs]))
    assert abs(m_c.fuel_kg - m_pi.fuel_kg) / m_pi.fuel_kg > 0.02
    assert abs(line.saving_pct(m_c.avg_speed_mps, 1000.0 * m_c.fuel_ke_kg / m_c.distance_m)) < 0.15


def test_dp_replay_lag_compensation_is_a_feed_forward_on_tip_ins():
    from ecocruise.control import Observation

    road = Road(name="r", ds_m=30.0, grade=np.zeros(4))
    ctrl = DPReplay(np.array([100.0, 0.0, 120.0, 80.0]), lag_s=0.1)
    ctrl.reset(road, 30.0)

    def at(k: int) -> float:
        return ctrl.act(Observation(index=k, position_m=30.0 * k, time_s=float(k), v_mps=30.0, v_avg_mps=30.0,
                                    gear=6)).torque_nm

    assert at(0) == 100.0  # the plant starts in steady state: nothing to compensate
    assert at(1) == 0.0  # a closed pedal is sent as it is (the fuel cut takes the torque away at once)
    assert at(2) == pytest.approx(120.0 + 120.0 * 0.1 * 30.0 / 30.0)  # tip-in from a cut engine: T0 = 0
    assert at(3) == pytest.approx(80.0 - 40.0 * 0.1)  # a lagged decrease is compensated too
    assert DPReplay(np.array([100.0, 0.0, 120.0])).act(
        Observation(index=2, position_m=60.0, time_s=2.0, v_mps=30.0, v_avg_mps=30.0, gear=6)).torque_nm == 120.0
    with pytest.raises(ValueError, match="lag_s"):
        DPReplay(np.array([1.0]), lag_s=-0.1)


# --- climbing: PI asks for the force the powertrain has in any gear ---------------------------------------

def _grade_road(grade: float, length_m: float = 13_000.0) -> Road:
    return Road(name=f"grade{100 * grade:g}", ds_m=30.0, grade=np.full(int(length_m / 30.0), grade))


@pytest.mark.parametrize("v_ref,grade", [(25.0, 0.06), (25.0, 0.07), (25.0, 0.08), (20.0, 0.10)])
def test_pi_holds_the_set_speed_on_steep_constant_grades(v_ref, grade):
    """The average over 10 km of constant grade within 0.5 m/s (with the 6th-gear cap: 19.6, 11.0 and 2.2 m/s
    at 6, 7 and 8 % and 25 m/s, 1.4 m/s at 10 % and 20 m/s), and the set speed itself once the kickdown is done."""
    res = simulate(_grade_road(grade), PI(params=FORD_ESCAPE_2015), v_ref)
    assert abs(res.metrics.avg_speed_mps - v_ref) < 0.5  # measured 0.03-0.04 m/s below
    steady = res.v_mps[100: res.n_eval + 1]  # after the first 3 km: the start-up transient of the integrator
    assert np.max(np.abs(steady - v_ref)) < 0.1
    assert res.metrics.gear_shifts >= 1 and res.gear[-1] < 6  # it kicked down to deliver the force


def test_pi_climbs_fourteen_percent_without_stalling():
    res = simulate(_grade_road(0.14, 6_000.0), PI(params=FORD_ESCAPE_2015), 20.0)
    assert res.metrics.avg_speed_mps > 15.0 and res.gear[-1] <= 3


def test_the_old_sixth_gear_cap_could_not_climb():
    capped = simulate(_grade_road(0.07), PI(gains=PIGains(torque_max_nm=249.5), params=FORD_ESCAPE_2015), 25.0)
    assert capped.metrics.avg_speed_mps < 15.0  # measured 11.0 m/s: 6th gear's full-load force


def test_mode_metrics_add_up_and_count_the_plants_modes():
    """Per run: distance in drive, in-gear cut and neutral sum to the distance; times and switches match the
    modes the plant ran; the brake energy is the plant's."""
    from ecocruise.control import ControlOutput
    from ecocruise.model import DriveMode

    class Scripted:
        """Drive 40 segments, coast 20 in neutral, 20 with the injection cut, brake 5, drive the rest."""

        substeps = 1
        name = "scripted"

        def reset(self, road, v_ref_mps):  # noqa: ANN001, ANN201
            pass

        def act(self, obs):  # noqa: ANN001, ANN201
            k = obs.index
            if 40 <= k < 60:
                return ControlOutput(torque_nm=0.0, mode=int(DriveMode.NEUTRAL))
            if 60 <= k < 80:
                return ControlOutput(torque_nm=-40.0, mode=int(DriveMode.CUT))
            if 80 <= k < 85:
                return ControlOutput(torque_nm=-150.0)
            return ControlOutput(torque_nm=float(equilibrium_torque_nm(obs.v_mps, 0.0, FORD_ESCAPE_2015)) + 40.0)

    road = Road(name="flat", ds_m=30.0, grade=np.zeros(300))
    res = simulate(road, Scripted(), 28.0, plant_params=PLANT)
    m = res.metrics
    assert m.drive_distance_m + m.cut_distance_m + m.neutral_distance_m == pytest.approx(m.distance_m, rel=1e-12)
    assert m.neutral_distance_m == pytest.approx(20 * 30.0, abs=45.0)     # the re-engagement counts as neutral
    # The cut, then the brakes' closed pedal, until the engine falls to the cut-off's re-engagement speed.
    assert 15 * 30.0 < m.cut_distance_m < 25 * 30.0 + 45.0
    assert m.neutral_time_s == pytest.approx(float(res.neutral_s[:res.n_eval].sum()))
    assert m.fuel_cut_time_s > 0.0 and m.brake_energy_j > 1e4
    # drive -> neutral -> cut (through the re-engagement) -> drive at least, every change of the plant's mode
    # at an update counted (one update per segment here)
    seq = np.concatenate([[0], res.mode[:res.n_eval]])
    n_switch = int(np.count_nonzero(np.diff(seq)))
    assert n_switch >= 3
    assert m.mode_switches_per_km == pytest.approx(1000.0 * n_switch / m.distance_m, rel=1e-12)
    assert set(np.unique(res.mode[:res.n_eval])) == {0, 1, 2}


def test_dp_replay_re_engages_in_time_after_a_neutral_coast():
    """A neutral stage that a pulse follows ends with the drive at 0 Nm once the re-engagement time is left in it, so
    the pulse's torque is not lost to the re-engagement."""
    from ecocruise.control import Observation
    from ecocruise.model import DriveMode

    modes = np.array([0, 2, 0, 2, 2, 0], dtype=np.int8)
    ctrl = DPReplay(np.array([150.0, 0.0, 150.0, 0.0, 0.0, 150.0]), lag_s=0.1, modes=modes, reengage_s=0.5)
    ctrl.reset(Road(name="r", ds_m=30.0, grade=np.zeros(6)), 25.0)
    assert ctrl.substeps == 4

    def act(k: int, frac: float) -> tuple[float, int]:
        out = ctrl.act(Observation(index=k, position_m=30.0 * (k + frac), time_s=1.0, v_mps=25.0, v_avg_mps=25.0,
                                   gear=6))
        return out.torque_nm, out.mode

    assert act(1, 0.0) == (0.0, DriveMode.NEUTRAL)
    assert act(1, 0.5) == (0.0, DriveMode.DRIVE)     # 15 m left < 25 m/s * 0.5 s + 3.75 m: re-engage now
    assert act(3, 0.75) == (0.0, DriveMode.NEUTRAL)  # another neutral stage follows: keep rolling free
    assert act(4, 0.75) == (0.0, DriveMode.DRIVE)
    assert act(2, 0.0)[1] == DriveMode.DRIVE and act(2, 0.0)[0] > 150.0   # the lag's feed-forward, from 0 Nm
    without = DPReplay(np.array([150.0, 0.0, 150.0]), modes=np.array([0, 2, 0]), reengage_s=0.0)
    without.reset(Road(name="r", ds_m=30.0, grade=np.zeros(3)), 25.0)
    assert without.act(Observation(index=1, position_m=57.0, time_s=1.0, v_mps=25.0, v_avg_mps=25.0,
                                   gear=6)).mode == DriveMode.NEUTRAL
    with pytest.raises(ValueError, match="modes"):
        DPReplay(np.zeros(3), modes=np.array([0, 5, 0]))
