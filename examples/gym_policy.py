"""Score PI cruise control, the eco MPC and AT-Eco-MPC as policies of the Gymnasium environment ecocruise/EcoCruise-v0.

Needs the optional extra: pip install "gymnasium>=0.29".
Run: python examples/gym_policy.py   (about 5 s, plus a few minutes the first time, when the eco network is trained;
the numbers equal simulate's on the same road and set point)
"""

import gymnasium

import ecocruise.interop.gym  # noqa: F401  (registers ecocruise/EcoCruise-v0)
from ecocruise.control import PI, EcoATMPC, EcoLMPC
from ecocruise.interop.gym import run_policy
from ecocruise.model import FORD_ESCAPE_2015, load_road
from ecocruise.tuning import default_tuner

road = load_road("rp1").segment(0, 15_000)  # 15 km of rp1; the episode covers the first 12 km (3-km preview)
env = gymnasium.make("ecocruise/EcoCruise-v0", roads=road, v_ref_mps=30.0)
network = default_tuner(formulation="eco", vehicle=FORD_ESCAPE_2015)  # trained on first use
car = FORD_ESCAPE_2015
for controller in (PI(params=car), EcoLMPC(params=car), EcoATMPC(network, params=car)):
    run = run_policy(env, controller, seed=0)  # the controller acts on the env's state, substeps as in simulate
    print(f"{run.policy:8s} {run.distance_m / 1000:5.1f} km  fuel {1000 * run.fuel_kg:6.1f} g "
          f"(KE-corrected {1000 * run.fuel_ke_kg:6.1f} g)  avg speed {run.avg_speed_mps:5.2f} m/s  "
          f"return {run.total_reward:8.1f}")

# Any agent steps it with a torque request [Nm] per 30-m segment, e.g. a constant one:
obs, info = env.reset(seed=0)
total = 0.0
for _ in range(100):
    obs, reward, terminated, truncated, info = env.step([120.0])
    total += reward
print(f"constant 120 Nm for 100 segments: {info['distance_m']:.0f} m, fuel {1000 * info['fuel_kg']:.1f} g, "
      f"speed {info['v_mps']:.2f} m/s, return {total:.1f}")
env.close()
