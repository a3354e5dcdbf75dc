"""The eco MPC's step behind a lead and under speed caps, against the same step on an empty road (same run).

Each case drives the first 12 km of rp1 at 25 m/s on the plant (``simulate``); the figures are the medians of the
controller's step (features, QP build and solve, the coast rule) and their ratio to the free road's, with the
plant's filters (the safety filter every 0.1 s behind the lead, the speed ceiling under the caps) outside the
timed step. Run ``python benchmarks/bench_traffic.py [--vehicle NAME] [--repeat N]``; prints JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

from ecocruise.control import EcoLMPC, SpacingPolicy, builtin_lead, simulate
from ecocruise.model import builtin_road, builtin_vehicle


def main(vehicle: str = "paper-escape", repeat: int = 3) -> dict[str, object]:
    veh = builtin_vehicle(vehicle)
    road = builtin_road("rp1").segment(0, 12000.0)
    pol = SpacingPolicy()
    caps = np.full(road.n_segments, 26.0)
    caps[100:200] = 19.4
    capped = dataclasses.replace(road, speed_limit_mps=caps)
    cases = {
        "free": lambda: simulate(road, EcoLMPC(params=veh), 25.0),
        "lead_pi_cruise": lambda: simulate(road, EcoLMPC(params=veh, spacing=pol), 25.0,
                                           lead=builtin_lead("pi-cruise", road, 25.0, veh, pol), spacing=pol),
        "lead_hard_brake": lambda: simulate(road, EcoLMPC(params=veh, spacing=pol), 25.0,
                                            lead=builtin_lead("hard-brake", road, 25.0, veh, pol), spacing=pol),
        "speed_caps": lambda: simulate(capped, EcoLMPC(params=veh), 25.0),
    }
    medians: dict[str, float] = {}
    for name, run in cases.items():
        medians[name] = float(np.median([run().metrics.step_ms_median for _ in range(repeat)]))
    return {"vehicle": veh.name, "road": road.name, "v_ref_mps": 25.0, "repeat": repeat,
            "step_ms_median": medians,
            "ratio_to_free": {k: v / medians["free"] for k, v in medians.items() if k != "free"}}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicle", default="paper-escape")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    print(json.dumps(main(args.vehicle, args.repeat), indent=2))
