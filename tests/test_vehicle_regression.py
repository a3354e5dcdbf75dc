"""The paper's vehicle read from its shipped vehicle file gives the results of the constants it replaced.

``data/paper_vehicle_regression.json`` holds figures computed by the code before vehicles became data (the
constants of Table 1 wired into every module). The same figures from ``builtin_vehicle("paper-escape")``, the
vehicle file, must be bit-identical to those of ``FORD_ESCAPE_2015`` in this process, and agree with the stored
ones to 1e-12 (the stored ones come from another machine's floating point) under the ideal coast model, the
convention of that code (:mod:`ecocruise.model`).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from ecocruise.control import EcoFormulation, EcoLMPC, EcoSettings, SpeedFeedback, simulate
from ecocruise.control import _fuel_hull as fuel_hull
from ecocruise.evaluation import make_controller
from ecocruise.model import (
    FORD_ESCAPE_2015,
    IDEAL_COAST,
    builtin_vehicle,
    engine_fuel_rate_kg_h,
    fuel_rate_kg_h,
    linearize,
    load_road,
    marginal_fuel_kg_per_j,
)
from ecocruise.optimal import solve_dp
from ecocruise.plant import PlantParams

#: The speed-holding feedback the stored figures were computed with (its defaults have changed since, and so has
#: the hull's number of tangents, 3 then; this test is about the vehicle, so it keeps the stored figures' settings).
STORED_FEEDBACK = SpeedFeedback(gain_per_s=0.01, integral_gain_per_s2=5e-5, plan_gain_per_mps=0.0)
STORED = json.loads((Path(__file__).parent / "data" / "paper_vehicle_regression.json").read_text())


def _figures(params) -> dict:  # noqa: ANN001
    road = load_road("rp1").segment(0.0, 9000.0, name="rp1_9km")
    out: dict = {}
    dp = solve_dp(road, 30.0, params)
    out["dp_fuel_kg"] = float(dp.fuel_kg)
    out["dp_time_s"] = float(dp.total_time_s)
    out["dp_torque_nm_first10"] = [float(x) for x in dp.torque_nm[:10]]
    for kind, form in (("pi", "paper"), ("lmpc", "paper"), ("lmpc", "eco")):
        if form == "eco":
            ctrl = EcoLMPC(0.003, params=params, formulation=EcoFormulation(EcoSettings(feedback=STORED_FEEDBACK,
                                                                                        n_tangents=3)))
        else:
            ctrl = make_controller(kind, road, 30.0, params, formulation=form)
        r = simulate(road, ctrl, 30.0, plant_params=PlantParams(vehicle=params))
        out[f"{kind}_{form}"] = {"fuel_kg": float(r.fuel_kg_cum[-1]), "v_end_mps": float(r.v_mps[-1]),
                                 "fuel_ke_kg": float(r.metrics.fuel_ke_kg),
                                 "avg_speed_mps": float(r.metrics.avg_speed_mps)}
    hull = fuel_hull.fuel_hull(params, 30.0)
    out["hull_slopes_g_per_nm"] = [float(x) for x in hull.slopes_g_per_nm]
    out["hull_intercepts_g_at_28"] = [float(x) for x in hull.intercepts_g(28.0)]
    out["lambda0_kg_s_25"] = float(fuel_hull.nominal_lambda_kg_s(25.0, params))
    lm = linearize(params, 30.0)
    out["linearize_30"] = {k: float(getattr(lm, k)) for k in ("a", "b1", "b2", "c0", "c1", "c2", "fit_rmse_kg_h")}
    out["marginal_fuel_kg_per_j_30"] = float(marginal_fuel_kg_per_j(30.0, params))
    out["fuel_rate_kg_h"] = [float(x) for x in fuel_rate_kg_h(np.array([20.0, 25.0, 30.0]),
                                                              np.array([60.0, 0.0, 150.0]), params)]
    out["engine_fuel_rate_kg_h"] = [float(x) for x in engine_fuel_rate_kg_h(np.array([150.0, 250.0]),
                                                                            np.array([80.0, 200.0]), params)]
    return out


@pytest.fixture(scope="module")
def from_file():
    return _figures(builtin_vehicle("paper-escape"))


def test_the_vehicle_file_is_the_constants():
    assert builtin_vehicle("paper-escape") == FORD_ESCAPE_2015


def test_results_from_the_file_are_bit_identical_to_the_constants(from_file):
    assert from_file == _figures(FORD_ESCAPE_2015)  # exact float equality, every figure


def _flat(d: dict, prefix: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        elif isinstance(v, list):
            out.update({f"{prefix}{k}[{i}]": float(x) for i, x in enumerate(v)})
        elif isinstance(v, int | float):
            out[prefix + k] = float(v)
    return out


def test_results_match_the_code_before_vehicles_were_data():
    # The stored figures predate the honest coast physics: they are the ideal coast model's (the paper's free
    # coast), which stays reproducible as that labelled option.
    ideal = dataclasses.replace(builtin_vehicle("paper-escape"), coast_model=IDEAL_COAST)
    stored, now = _flat(STORED), _flat(_figures(ideal))
    assert stored.keys() <= now.keys() | {"v_ref_mps"}
    for key, value in stored.items():
        if key == "v_ref_mps":
            continue
        # The eco MPC's closed loop runs a QP per step, whose last bits depend on the CPU's BLAS kernels: its
        # figures differ from the stored ones by up to 2.4e-11 (relative) on another machine. Everything else
        # is the vehicle's arithmetic, reproduced to the last bits.
        rel = 1e-9 if key.startswith("lmpc_eco.") else 1e-12
        assert now[key] == pytest.approx(value, rel=rel, abs=1e-15), key
