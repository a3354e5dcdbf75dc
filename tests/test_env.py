"""The Gymnasium environment ecocruise/EcoCruise-v0: API conformance, determinism, and equality with simulate."""

from __future__ import annotations

import functools
import math
import subprocess
import sys
import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from ecocruise.control import (  # noqa: E402
    PI,
    EcoLMPC,
    simulate,  # noqa: E402
)
from ecocruise.interop.gym import ENV_ID, EcoCruiseEnv, RewardConfig, run_policy  # noqa: E402
from ecocruise.model import (  # noqa: E402
    FORD_ESCAPE_2015,
    Road,
    SyntheticRoadSpec,
    load_road,  # noqa: E402
)

REL_TOL = 1e-9


@pytest.fixture(scope="module")
def road6():
    """The first 6 km of rp1: 200 segments, a 100-segment episode with the 3-km preview."""
    return load_road("rp1").segment(0, 6000)


def _short_synthetic() -> SyntheticRoadSpec:
    return SyntheticRoadSpec(length_m=4500.0, seed=0, section_length_range_m=(1000.0, 2000.0), lead_in_m=300.0)


def test_registered_and_check_env(road6):
    assert ENV_ID in gymnasium.registry
    env = gymnasium.make(ENV_ID, roads=(road6, _short_synthetic()), v_ref_range_mps=(24.0, 30.0))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space.*")
        check_env(env.unwrapped)
    env.close()


def test_check_env_normalized_and_powertrain_bound(road6):
    env = EcoCruiseEnv(roads=road6, torque_max_nm=None, normalize_action=True, n_preview=20)
    check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (4 + 20,)
    assert env.action_space.low[0] == -1.0 and env.action_space.high[0] == 1.0
    env.reset(seed=0)
    # +1 is the powertrain's force at the current speed (T6_max(V), above the 249.5 Nm of 6th gear).
    assert env.action_to_torque_nm(np.array([1.0])) > 249.5
    assert env.action_to_torque_nm(np.array([-1.0])) == -250.0


def test_reimport_does_not_fail():
    # In a fresh interpreter: reloading here would leave this module's classes stale.
    code = ("import importlib, gymnasium, ecocruise.interop.gym as m; importlib.reload(m); "
            "env = gymnasium.make('ecocruise.interop.gym:ecocruise/EcoCruise-v0', n_preview=5); env.reset(seed=0); "
            "print(type(env.unwrapped).__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "EcoCruiseEnv"


def test_observation_layout(road6):
    env = EcoCruiseEnv(roads=road6, v_ref_mps=27.0, n_preview=100)
    obs, info = env.reset(seed=1)
    assert obs.dtype == np.float64 and obs.shape == (104,)
    assert obs[0] == pytest.approx(27.0) and obs[1] == pytest.approx(27.0) and obs[2] == 27.0
    assert obs[3] == info["gear"] == 6
    np.testing.assert_array_equal(obs[4:], road6.grade[:100])
    obs, _, _, _, info = env.step(np.array([100.0]))
    np.testing.assert_array_equal(obs[4:], road6.grade[1:101])
    assert info["segment"] == 1 and info["distance_m"] == 30.0
    assert info["time_s"] > 0 and info["fuel_kg"] > 0 and info["segment_fuel_kg"] == info["fuel_kg"]
    assert env.n_steps == 100


def test_determinism_under_seed(road6):
    kwargs = {"roads": (road6, "flat", _short_synthetic()), "v_ref_range_mps": (22.0, 31.0), "n_preview": 30}
    a, b = EcoCruiseEnv(**kwargs), EcoCruiseEnv(**kwargs)
    rng = np.random.default_rng(7)
    actions = rng.uniform(-250.0, 249.5, size=(25, 1))
    for seed in (3, 11):
        oa, ia = a.reset(seed=seed)
        ob, ib = b.reset(seed=seed)
        np.testing.assert_array_equal(oa, ob)
        assert ia == ib
        for act in actions:
            ra, rb = a.step(act), b.step(act)
            np.testing.assert_array_equal(ra[0], rb[0])
            assert ra[1:] == rb[1:]
    # Another seed draws another episode (road or set point).
    draws = {(a.reset(seed=s)[1]["road"], a.v_ref_mps) for s in range(6)}
    assert len(draws) > 1


def test_synthetic_draws_depend_on_seed():
    env = EcoCruiseEnv(roads=_short_synthetic(), n_preview=10)
    names = {env.reset(seed=s)[1]["road"] for s in range(4)}
    assert len(names) == 4
    g1 = env.reset(seed=5)[0]
    g2 = env.reset(seed=5)[0]
    np.testing.assert_array_equal(g1, g2)


@pytest.fixture(scope="module")
def tiny_tuners(tmp_path_factory):
    """Small networks of both formulations (12 km of trp at one set point), for AT-MPC through the env."""
    from ecocruise.tuning import DatasetSpec, TunerConfig, train_tuner

    out = {}
    for formulation in ("paper", "eco"):
        spec = DatasetSpec(length_m=12_000.0, set_points_mps=(30.0,), formulation=formulation)
        out[formulation], _, _ = train_tuner(spec, TunerConfig(hidden_layers=(8,), max_epochs=3), executor="serial",
                                             progress=False, cache_dir=tmp_path_factory.mktemp("env-cache"),
                                             log=lambda m: None)
    return out


def _at_mpc(tuners):  # noqa: ANN202
    from ecocruise.control import ATMPC

    return ATMPC(tuners["paper"], params=FORD_ESCAPE_2015)


def _at_eco_mpc(tuners):  # noqa: ANN202
    from ecocruise.control import EcoATMPC

    return EcoATMPC(tuners["eco"], params=FORD_ESCAPE_2015)


@pytest.mark.parametrize("make", [lambda: PI(params=FORD_ESCAPE_2015), lambda: EcoLMPC(params=FORD_ESCAPE_2015),
                                  _at_mpc, _at_eco_mpc],
                         ids=["PI", "Eco-MPC", "AT-MPC", "AT-Eco-MPC"])
def test_controller_through_env_matches_simulate(road6, make, request):
    if make in (_at_mpc, _at_eco_mpc):
        tuners = request.getfixturevalue("tiny_tuners")
        make = functools.partial(make, tuners)
    ref = simulate(road6, make(), 30.0)
    m = ref.metrics
    env = EcoCruiseEnv(roads=road6, v_ref_mps=30.0)
    run = run_policy(env, make(), seed=0)
    assert run.truncated and not run.terminated and run.n_steps == ref.n_eval
    for got, want in ((run.fuel_kg, m.fuel_kg), (run.time_s, m.time_s), (run.distance_m, m.distance_m),
                      (run.fuel_ke_kg, m.fuel_ke_kg), (run.avg_speed_mps, m.avg_speed_mps)):
        assert math.isclose(got, want, rel_tol=REL_TOL, abs_tol=0.0), (got, want)
    # In fact the same plant calls: the trajectories agree bit for bit.
    np.testing.assert_array_equal(run.v_mps, ref.v_mps[:ref.n_eval + 1])
    np.testing.assert_array_equal(run.elapsed_s, ref.time_s[:ref.n_eval + 1])
    np.testing.assert_array_equal(run.gear, ref.gear[:ref.n_eval + 1])


def test_reward_sums_to_ke_corrected_fuel(road6):
    cfg = RewardConfig(reward_per_kg=1.0, time_price_kg_s=0.0, band_penalty_kg_per_m=0.0)
    for mode in ("step", "terminal"):
        env = EcoCruiseEnv(roads=road6, v_ref_mps=30.0, reward=dataclass_replace(cfg, ke_correction=mode))
        env.reset(seed=0)
        total = 0.0
        torque = [140.0] * 40 + [-50.0] * 60  # climb above Vref, then coast: the correction is not small
        for t in torque:
            _, r, term, trunc, info = env.step(np.array([t]))
            total += r
        assert trunc and not term
        fuel_ke = info["fuel_ke_kg"]
        assert abs(info["ke_correction_kg"]) > 1e-3
        assert math.isclose(-total, fuel_ke, rel_tol=1e-12)
    env = EcoCruiseEnv(roads=road6, reward=dataclass_replace(cfg, ke_correction="none"))
    env.reset(seed=0)
    total = sum(env.step(np.array([120.0]))[1] for _ in range(env.n_steps))
    assert math.isclose(-total, env.plant.state.fuel_kg, rel_tol=1e-12)


def test_time_and_band_terms(road6):
    cfg = RewardConfig(time_price_kg_s=2e-3, band_half_width_mps=1.0, band_penalty_kg_per_m=0.01)
    env = EcoCruiseEnv(roads=road6, v_ref_mps=30.0, reward=cfg)
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.array([120.0]))
    assert info["cost_time_kg"] == pytest.approx(2e-3 * info["segment_time_s"])
    assert info["cost_band_kg"] == 0.0
    for _ in range(6):  # a hard brake leaves the 1 m/s band (30 of them would stop the car, engine braking added)
        _, r, _, _, info = env.step(np.array([-250.0]))
    assert info["cost_band_kg"] > 0
    parts = sum(info[k] for k in ("cost_fuel_kg", "cost_ke_kg", "cost_time_kg", "cost_band_kg", "cost_stall_kg"))
    assert r == pytest.approx(-1000.0 * parts)
    # None: the eco MPC's nominal lambda0 (1.912e-3 kg/s at 30 m/s with the honest coast model).
    _, info = EcoCruiseEnv(roads=road6, v_ref_mps=30.0).reset(seed=0)
    assert info["time_price_kg_s"] == pytest.approx(1.912e-3, rel=1e-3)


def test_stall_terminates():
    env = EcoCruiseEnv(roads=Road("steep", 30.0, np.full(200, 0.10)), n_preview=10)
    env.reset(seed=0)
    for _ in range(env.n_steps):
        _, r, term, trunc, info = env.step(np.array([-250.0]))  # brake on a 10 % climb
        if term or trunc:
            break
    assert term and not trunc and info["stalled"] and info["cost_stall_kg"] == 1.0
    assert info["distance_m"] < 300.0 and "fuel_ke_kg" in info
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([0.0]))


def dataclass_replace(cfg: RewardConfig, **changes) -> RewardConfig:  # noqa: ANN003
    import dataclasses

    return dataclasses.replace(cfg, **changes)


@pytest.mark.parametrize("field, value, match", [
    ("reward_per_kg", 0.0, "reward_per_kg"),
    ("reward_per_kg", math.inf, "reward_per_kg"),
    ("ke_correction", "sometimes", "ke_correction"),
    ("time_price_kg_s", -1e-3, "time_price_kg_s"),
    ("time_price_kg_s", math.nan, "time_price_kg_s"),
    ("band_half_width_mps", 0.0, "band_half_width_mps"),
    ("band_penalty_kg_per_m", -1.0, "band_penalty_kg_per_m"),
    ("stall_penalty_kg", -1.0, "stall_penalty_kg"),
    ("band_penalty_kg_per_m", "a lot", "band_penalty_kg_per_m"),
])
def test_reward_config_validation(field, value, match):
    with pytest.raises(ValueError, match=match):
        RewardConfig(**{field: value})


def test_env_argument_validation(road6):
    with pytest.raises(ValueError, match="shorter|leaves no segment"):
        EcoCruiseEnv(roads=road6.segment(0, 3000))
    with pytest.raises(ValueError, match="not both"):
        EcoCruiseEnv(roads=road6, v_ref_mps=30.0, v_ref_range_mps=(20.0, 30.0))
    with pytest.raises(ValueError, match="n_preview"):
        EcoCruiseEnv(roads=road6, n_preview=0)
    with pytest.raises(ValueError, match="torque_min_nm"):
        EcoCruiseEnv(roads=road6, torque_min_nm=300.0)
    with pytest.raises(ValueError, match="render"):
        EcoCruiseEnv(roads=road6, render_mode="human")
    env = EcoCruiseEnv(roads=road6, n_preview=10)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([0.0]))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([math.nan]))
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"speed": 3})
    _, info = env.reset(options={"v_ref_mps": 25.0, "v0_mps": 22.0})
    assert info["v_ref_mps"] == 25.0 and info["v_mps"] == 22.0


@pytest.mark.parametrize("name", ["paper-escape", "crossover-1p4t"])
def test_coast_probe_no_free_coast(name: str):
    """The probe of a user: flat road, 25 m/s, a 0 Nm request for 600 m through the env. The honest car either
    slows at least 0.5 m/s more than road load alone (engine braking in gear) or rolls free and burns at least
    its idle fuel; never both free and fuel-free, as the ideal coast model (road load alone, no fuel) does."""
    import dataclasses

    from ecocruise.model import IDEAL_COAST, builtin_vehicle
    from ecocruise.plant import PlantParams

    veh = builtin_vehicle(name)
    flat = Road("flat", 30.0, np.zeros(200))

    def probe(vehicle):  # noqa: ANN001, ANN202
        env = EcoCruiseEnv(roads=flat, v_ref_mps=25.0, n_preview=10, plant_params=PlantParams(vehicle=vehicle))
        env.reset(seed=0)
        for _ in range(20):
            _, _, term, trunc, info = env.step(np.array([0.0]))
            assert not term
        st = env.plant.state
        return st.v_mps, st.fuel_kg, st.time_s

    v_free, fuel_free, _ = probe(dataclasses.replace(veh, coast_model=IDEAL_COAST))
    assert fuel_free == 0.0   # the former convention: road load alone, for nothing
    v, fuel, t = probe(veh)
    idle_kg = veh.powertrain.idle_fuel_kg_h * t / 3600.0
    assert v < v_free - 0.5 or (v >= v_free - 0.5 and fuel >= 0.99 * idle_kg), (v, v_free, fuel, idle_kg)
    assert fuel > 0.0


def test_driveline_modes_in_the_action(road6):
    """With ``driveline_modes=True`` an agent commands the torque and the mode: in gear with the injection cut the
    engine brakes for no fuel, in neutral the car rolls free on idle fuel; check_env accepts the Tuple space."""
    import dataclasses

    from gymnasium import spaces

    from ecocruise.model import FORD_ESCAPE_2015, IDEAL_COAST
    from ecocruise.plant import PlantParams

    env = EcoCruiseEnv(roads=road6, v_ref_mps=30.0, driveline_modes=True)
    assert isinstance(env.action_space, spaces.Tuple) and env.action_space[1].n == 3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
    runs = {}
    for mode in (0, 1, 2):
        env.reset(seed=0)
        env.step((np.array([120.0]), 0))
        f0 = env.plant.state.fuel_kg
        for _ in range(10):
            env.step((np.array([0.0]), mode))
        runs[mode] = (env.plant.state.v_mps, env.plant.state.fuel_kg - f0)
    assert runs[1][1] == 0.0 and runs[1][0] < runs[2][0] - 0.5       # engine braking, no fuel
    assert runs[2][1] > 0.0 and runs[0][1] > 0.0                      # idle fuel in neutral, T = 0+ in drive
    with pytest.raises(ValueError, match="mode index"):
        env.step((np.array([0.0]), 7))
    # A driveline that may not coast in neutral offers drive and the cut only.
    ideal = EcoCruiseEnv(roads=road6, driveline_modes=True,
                         plant_params=PlantParams(vehicle=dataclasses.replace(FORD_ESCAPE_2015,
                                                                                coast_model=IDEAL_COAST)))
    assert ideal.action_space[1].n == 2


# --- traffic and speed limits --------------------------------------------------------------------------------

def _hills() -> Road:
    return Road("hills", 30.0, 0.03 * np.sin(np.arange(400) * 30.0 / 1500.0), elevation0_m=100.0)


@pytest.mark.parametrize("lead", ["pi-cruise", "cut-in"])
def test_a_controller_behind_a_lead_gives_simulate_to_the_last_bit(lead):
    from ecocruise.control import ACC, SpacingPolicy, builtin_lead
    from ecocruise.plant import PlantParams

    road, pol = _hills(), SpacingPolicy()
    env = EcoCruiseEnv(roads=road, v_ref_mps=25.0, lead=lead, spacing=pol,
                       plant_params=PlantParams(vehicle=FORD_ESCAPE_2015))
    scenario = builtin_lead(lead, road, 25.0, FORD_ESCAPE_2015, pol)
    for make in (lambda: EcoLMPC(params=FORD_ESCAPE_2015, spacing=pol), lambda: ACC(params=FORD_ESCAPE_2015)):
        run = run_policy(env, make(), seed=0)
        res = simulate(road, make(), 25.0, lead=scenario, spacing=pol)
        assert run.fuel_kg == res.metrics.fuel_kg and run.time_s == res.metrics.time_s


def test_the_lead_in_the_observation_and_the_gap_penalty_in_the_reward():
    from ecocruise.model import LeadScenario, constant_lead, cut_in_lead

    env = EcoCruiseEnv(roads=_hills(), v_ref_mps=25.0, lead=cut_in_lead(25.0, appears_s=5.0), n_preview=20)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (4 + 2 + 20,)
    assert obs[4] == 500.0 and obs[5] == 0.0  # the lane ahead is empty before the cut-in
    while obs[4] == 500.0:
        obs, _, _, _, info = env.step(np.array([60.0]))
    # It cut in 0.8 s ahead at 5 s, within the segment just driven (measured 0.83 s at the segment's end).
    assert info["time_s"] < 7.0 and info["time_gap_s"] == pytest.approx(0.8, abs=0.05)
    assert obs[5] == pytest.approx(25.0 - info["v_mps"], abs=1e-12)
    assert info["cost_gap_kg"] > 0.0  # below t_gap: priced
    # Full throttle behind a slower lead: the safety filter keeps the distance whatever the action asks.
    env = EcoCruiseEnv(roads=_hills(), v_ref_mps=25.0, lead=LeadScenario(constant_lead(18.0), initial_gap_m=40.0),
                       torque_max_nm=None)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, info = env.step(np.array([1.0e4]))
        done = term or trunc
    f = info["following"]
    assert f["violations"] == 0 and f["filter_active_s"] > 0.0 and f["min_margin_m"] >= 0.0


def test_speed_caps_hold_on_the_plant_of_the_env():
    cap = np.full(400, 24.0)
    cap[150:250] = 16.0
    road = Road("zoned", 30.0, np.zeros(400), speed_limit_mps=cap)
    env = EcoCruiseEnv(roads=road, v_ref_mps=22.0, torque_max_nm=None)
    env.reset(seed=0)
    done, top = False, 0.0
    while not done:
        _, _, term, trunc, info = env.step(np.array([1.0e4]))
        k = min(int(info["distance_m"] // 30.0), 399)
        top = max(top, info["v_mps"] - cap[max(k - 1, 0)])
        done = term or trunc
    assert top <= 1.0  # the cap plus its allowance (the ceiling rides at +0.7 m/s)
