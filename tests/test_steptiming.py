"""The AT-Eco-MPC's step timed alone: the same controller on the same inputs repeats the grid's run."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ecocruise.control import EcoLMPC, simulate
from ecocruise.evaluation import TIMED_LABEL, make_controller, time_steps_alone
from ecocruise.model import FORD_ESCAPE_2015 as P
from ecocruise.model import Road

#: A predictor of the relative price of time that leans on the grade ahead (a stand-in for the eco network).
PREDICTOR = SimpleNamespace(n_preview=100, target="lambda_ratio",
                            predict_one=lambda g, v: float(1.0 + 5.0 * np.mean(np.asarray(g)[:30])))


def _case(road: Road, v_ref: float, sim, label: str = TIMED_LABEL):  # noqa: ANN001, ANN202
    runs = (SimpleNamespace(label="PI", sim=None), SimpleNamespace(label=label, sim=sim))
    return SimpleNamespace(key=f"{road.name}@{v_ref:g}", road=road, v_ref_mps=v_ref, runs=runs,
                           run=lambda name: next(r for r in runs if r.label == name))


def test_the_rerun_repeats_the_grid_run_and_times_its_steps() -> None:
    s = (np.arange(200) + 0.5) * 30.0
    road = Road("rolling", 30.0, 0.02 * np.sin(2 * np.pi * s / 2000.0))
    grid = simulate(road, make_controller("atmpc", road, 25.0, P, tuner=PREDICTOR, formulation="eco"), 25.0,
                    eval_margin_m=0.0)
    other = simulate(road, EcoLMPC(params=P), 25.0, eval_margin_m=0.0)
    messages: list[str] = []
    cases = [_case(road, 25.0, grid), _case(Road("other", 30.0, road.grade), 25.0, other),
             _case(road, 30.0, None), _case(road, 20.0, grid, label="Eco-MPC")]
    out = time_steps_alone(cases, PREDICTOR, P, eval_margin_m=0.0, log=messages.append, repeats=2)
    assert set(out) == {"rolling@25", "other@25"}  # no finished AT-Eco-MPC run: nothing to time
    t = out["rolling@25"]
    assert t.identical and t.label == TIMED_LABEL and t.grid_step_ms_median == grid.metrics.step_ms_median
    assert 0 < t.solve_ms_median < t.step_ms_median <= t.step_ms_p99 and t.runtime_s > 0
    # Each case ran twice; the fastest repeat's median stands.
    assert len(t.repeat_step_ms_medians) == 2 and t.step_ms_median == min(t.repeat_step_ms_medians)
    # A grid run of another controller is not repeated, and the rerun says so.
    assert not out["other@25"].identical
    assert messages == [f"other@25: the {TIMED_LABEL} timed alone did not repeat the grid's run"]  # said once
    with pytest.raises(ValueError, match="repeats"):
        time_steps_alone(cases, PREDICTOR, P, repeats=0)
