"""Speed of the nonlinear plant: rp1 (36 km) at 30 m/s under a proportional speed hold.

The closed loop of paper section 6 must fit the MPC into a <= 15 s budget per rp1 run, so the plant's
share is targeted at <= 5 s (120k steps of 10 ms). Figures: median wall time of the rp1 drive, steps per
second and microseconds per step, and the ratio against a baseline in the same run: the barest time
stepping of eq. 1 (explicit Euler, same dt, same number of steps) in plain Python, the floor of any scalar
time-domain plant.

Run ``python benchmarks/bench_plant.py [--repeats N]``; prints JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from ecocruise.model import FORD_ESCAPE_2015, equilibrium_torque_nm, synthetic_road
from ecocruise.plant import Plant, PlantParams

V_REF_MPS = 30.0
KP_NM_PER_MPS = 200.0
T_MIN_NM, T_MAX_NM = -600.0, 300.0


def drive_rp1() -> dict[str, float]:
    """One closed-loop rp1 drive: ``T6 = T_eq(Vref, flat) + Kp (Vref - V)``, one update per 30 m."""
    road = synthetic_road("rp1")
    plant = Plant(road, PlantParams(vehicle=FORD_ESCAPE_2015), v0_mps=V_REF_MPS)
    t_ff = float(equilibrium_torque_nm(V_REF_MPS, 0.0, FORD_ESCAPE_2015))
    steps = 0
    t0 = time.perf_counter()
    for _ in range(road.n_segments):
        v = plant.state.v_mps
        t6 = min(max(t_ff + KP_NM_PER_MPS * (V_REF_MPS - v), T_MIN_NM), T_MAX_NM)
        steps += plant.advance(t6, road.ds_m).n_steps
    wall = time.perf_counter() - t0
    s = plant.state
    audit = plant.energy_audit()
    return {"wall_s": wall, "steps": steps, "sim_time_s": s.time_s, "fuel_kg": s.fuel_kg, "shifts": s.n_shifts,
            "relative_residual": audit.relative_residual}


def baseline_euler(n_steps: int, dt: float = 0.01) -> float:
    """Wall time [s] of ``n_steps`` explicit-Euler steps of eq. 1 with a proportional torque, plain Python."""
    p = FORD_ESCAPE_2015
    v, x = V_REF_MPS, 0.0
    t_ff = float(equilibrium_torque_nm(V_REF_MPS, 0.0, FORD_ESCAPE_2015))
    t0 = time.perf_counter()
    for _ in range(n_steps):
        torque = t_ff + KP_NM_PER_MPS * (V_REF_MPS - v)
        a = p.alpha0 * torque - p.alpha2 - p.alpha3 * v - p.alpha4 * v * v
        x += v * dt
        v += a * dt
    return time.perf_counter() - t0


def main(repeats: int = 3) -> dict[str, float]:
    """Median figures over ``repeats`` drives; returns a dict of figures."""
    runs = [drive_rp1() for _ in range(repeats)]
    steps = runs[0]["steps"]
    base = [baseline_euler(steps) for _ in range(repeats)]
    wall = statistics.median(r["wall_s"] for r in runs)
    wall_base = statistics.median(base)
    return {
        "rp1_wall_s_median": wall,
        "rp1_steps": steps,
        "rp1_sim_time_s": runs[0]["sim_time_s"],
        "steps_per_s": steps / wall,
        "us_per_step": wall / steps * 1e6,
        "baseline_euler_wall_s_median": wall_base,
        "ratio_to_baseline": wall / wall_base,
        "target_wall_s": 5.0,
        "meets_target": wall <= 5.0,
        "rp1_fuel_kg": runs[0]["fuel_kg"],
        "rp1_shifts": runs[0]["shifts"],
        "rp1_energy_relative_residual": runs[0]["relative_residual"],
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    print(json.dumps(main(parser.parse_args().repeats), indent=2))
