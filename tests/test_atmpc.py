"""AT-MPC in closed loop: a small tuner trained in the test drives the LMPC on rp1 and arp."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ecocruise.cli import main
from ecocruise.controllers import ATMPC
from ecocruise.dataset import DatasetSpec, train_tuner
from ecocruise.roads_io import builtin_road
from ecocruise.simulate import simulate
from ecocruise.tuner import GammaTuner, TunerConfig

V_REF_MPS = 25.0


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> tuple[GammaTuner, Path]:
    """The paper's architecture, trained briefly on 12 km of trp at three set points around V_REF_MPS."""
    spec = DatasetSpec(length_m=12_000.0, set_points_mps=(20.0, 25.0, 30.0))
    out = tmp_path_factory.mktemp("atmpc_model")
    tuner, _, _ = train_tuner(spec, TunerConfig(max_epochs=8), out_dir=out, executor="serial", progress=False,
                              cache_dir=tmp_path_factory.mktemp("atmpc_cache"), log=lambda m: None)
    return tuner, out


def test_tuner_is_a_gamma_predictor(model: tuple[GammaTuner, Path]) -> None:
    tuner, _ = model
    assert tuner.n_preview == tuner.spec.n_preview == 100


@pytest.mark.parametrize("road_name", ["rp1", "arp"])
def test_atmpc_runs_and_uses_the_tuners_gamma(model: tuple[GammaTuner, Path], road_name: str) -> None:
    tuner, _ = model
    road = builtin_road(road_name)
    res = simulate(road, ATMPC(tuner), V_REF_MPS)
    m = res.metrics
    assert res.controller == "AT-MPC"
    assert m.solver_failures == 0
    assert np.all(np.isfinite(res.solve_ms)), "every step must solve a QP"
    assert np.all(np.isfinite(res.gamma)) and np.all(res.gamma >= 0)
    # gamma at segment k is the network's output for the preview starting at k (no off-by-one).
    for k in range(0, road.n_segments, 97):
        expected = tuner.predict_one(road.preview(k, tuner.n_preview).grade, V_REF_MPS)
        assert res.gamma[k] == pytest.approx(expected, rel=1e-9, abs=1e-15)
    # The step time (features + network + QP) is recorded, and covers the QP solve.
    assert np.all(res.compute_ms > 0) and np.isfinite(m.step_ms_median) and np.isfinite(m.step_ms_p99)
    assert np.all(res.compute_ms >= res.solve_ms)
    assert m.step_ms_median >= m.solve_ms_median
    # A working cruise controller: it holds the average speed and keeps the band.
    assert m.avg_speed_mps == pytest.approx(V_REF_MPS, abs=1.0)
    assert m.speed_violation_max_mps < 0.5


def test_cli_simulate_atmpc_with_model(model: tuple[GammaTuner, Path], capsys: pytest.CaptureFixture[str]) -> None:
    _, out = model
    code = main(["simulate", "--road", "arp", "--v-ref", str(V_REF_MPS), "--controller", "atmpc", "--model",
                 str(out), "--json"])
    stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    payload = json.loads(stdout)
    assert payload["controller"] == "AT-MPC" and payload["solver_failures"] == 0
    assert payload["step_ms_median"] > 0


def test_cli_atmpc_outside_the_trained_range_needs_allow_extrapolation(model: tuple[GammaTuner, Path],
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    _, out = model  # trained on 20..30 m/s
    argv = ["simulate", "--road", "arp", "--v-ref", "33", "--controller", "atmpc", "--model", str(out), "--json"]
    code = main(argv)
    stdout, stderr = capsys.readouterr()
    assert code == 2 and stdout == ""
    assert stderr.count("\n") == 1 and "outside the 20..30 m/s" in stderr and "--allow-extrapolation" in stderr
    assert main([*argv, "--allow-extrapolation"]) == 0
    assert json.loads(capsys.readouterr().out)["v_ref_mps"] == 33.0
