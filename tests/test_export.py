"""Tests of the ONNX export of the tuner network: onnxruntime reproduces GammaTuner.predict, clip and metadata."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")

from ecocruise import __version__  # noqa: E402
from ecocruise.interop import DEFAULT_OPSET, INPUT_NAME, export_onnx, feature_layout  # noqa: E402
from ecocruise.tuning import GammaTuner, TunerConfig  # noqa: E402

N_FEATURES = 101
RTOL = 1e-6


def _data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random grade previews [rise/run] with a set point in 20..32 m/s, and a smooth target >= 0."""
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.normal(0.0, 0.02, (n, N_FEATURES - 1)), rng.uniform(20.0, 32.0, n)])
    y = 1e-3 * (1.0 + np.tanh(20.0 * X[:, :10].mean(axis=1) + 0.2 * (X[:, -1] - 26.0)))
    return X, y


@pytest.fixture(scope="module")
def tuner() -> GammaTuner:
    t = GammaTuner()
    t.fit(*_data(400, seed=0), TunerConfig(hidden_layers=(16, 8), max_epochs=5, seed=1))
    return t


def _session(path: Path):  # noqa: ANN202 - an onnxruntime InferenceSession
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1  # tiny graphs: no thread pool
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


def _run(path: Path, X: np.ndarray) -> np.ndarray:
    sess = _session(path)
    return sess.run(None, {INPUT_NAME: np.asarray(X, dtype=np.float64)})[0]


def _previews(tuner: GammaTuner, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` random grade previews and set points inside the tuner's training range (no extrapolation)."""
    rng = np.random.default_rng(seed)
    lo, hi = tuner.v_ref_range_mps
    return rng.normal(0.0, 0.03, (n, N_FEATURES - 1)), rng.uniform(lo, hi, n)


def _max_rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))


def test_matches_predict_one_on_random_previews(tuner: GammaTuner, tmp_path: Path) -> None:
    path = export_onnx(tuner, tmp_path / "gamma.onnx")
    assert path == tmp_path / "gamma.onnx" and path.is_file()
    grades, v_refs = _previews(tuner, 1000, seed=2)
    X = np.column_stack([grades, v_refs])
    ref = np.array([tuner.predict_one(g, v) for g, v in zip(grades, v_refs, strict=True)])
    out = _run(path, X)
    assert out.shape == (1000,) and out.dtype == np.float64
    assert np.all(ref > 0), "the comparison should be on unclipped values (see the clip test for zeros)"
    np.testing.assert_allclose(out, ref, rtol=RTOL, atol=0.0)
    print(f"max relative error vs predict_one: {_max_rel_err(out, ref):.3e}")
    # ... and the batch prediction, as one run and as one-row runs
    np.testing.assert_allclose(out, tuner.predict(X), rtol=RTOL, atol=0.0)
    np.testing.assert_allclose(_run(path, X[:1]), tuner.predict(X[:1]), rtol=RTOL, atol=0.0)


def test_clip_at_zero(tuner: GammaTuner, tmp_path: Path) -> None:
    grades, v_refs = _previews(tuner, 200, seed=3)
    X = np.column_stack([grades, v_refs])
    # Shift the output bias so that about half of the raw outputs are negative.
    raw = tuner.predict(X, clip=False)
    bias = [b.copy() for b in tuner.intercepts]
    bias[-1] = bias[-1] - np.median(raw) * tuner.y_scale
    shifted = dataclasses.replace(tuner, intercepts=bias)
    raw = shifted.predict(X, clip=False)
    neg = raw < 0
    assert 50 < neg.sum() < 150
    out = _run(export_onnx(shifted, tmp_path / "shifted.onnx"), X)
    assert np.all(out[neg] == 0.0)
    np.testing.assert_allclose(out[~neg], raw[~neg], rtol=RTOL, atol=0.0)
    np.testing.assert_allclose(out, shifted.predict(X), rtol=RTOL, atol=1e-15)
    k = int(np.argmin(raw))
    assert shifted.predict_one(grades[k], v_refs[k]) == 0.0 and out[k] == 0.0


def test_metadata_and_signature(tuner: GammaTuner, tmp_path: Path) -> None:
    path = export_onnx(tuner, tmp_path / "sub" / "gamma.onnx")  # the folder is created
    model = onnx.load(str(path))
    onnx.checker.check_model(model, full_check=True)
    assert [o.version for o in model.opset_import if o.domain in ("", "ai.onnx")] == [DEFAULT_OPSET]
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["ecocruise_version"] == __version__
    assert meta["target"] == "gamma" and meta["formulation"] == "paper"
    assert meta["feature_layout"] == "101 features: grades [rise/run] of segments k..k+99 at 30 m, then Vref [m/s]"
    assert meta["feature_layout"] == feature_layout(tuner.spec)
    assert json.loads(meta["v_ref_range_mps"]) == pytest.approx(list(tuner.v_ref_range_mps), rel=1e-15)
    assert json.loads(meta["layer_sizes"]) == [101, 16, 8, 1]
    assert json.loads(meta["feature_spec"]) == tuner.spec.to_json()
    assert meta["n_features"] == "101" and meta["output_name"] == "gamma" and meta["input_name"] == INPUT_NAME
    # onnxruntime sees the same metadata, a float64 (batch, 101) input and a float64 (batch,) output
    sess = _session(path)
    assert sess.get_modelmeta().custom_metadata_map["target"] == "gamma"
    (inp,), (outp,) = sess.get_inputs(), sess.get_outputs()
    assert (inp.name, inp.type, inp.shape[1]) == (INPUT_NAME, "tensor(double)", 101)
    assert (outp.name, outp.type, len(outp.shape)) == ("gamma", "tensor(double)", 1)
    # written atomically: nothing but the model is left in the folder
    assert sorted(p.name for p in path.parent.iterdir()) == ["gamma.onnx"]


def test_lambda_ratio_tuner_round_trip(tuner: GammaTuner, tmp_path: Path) -> None:
    eco = dataclasses.replace(tuner, target="lambda_ratio", estimator=None)
    loaded = GammaTuner.load(eco.save(tmp_path / "model-eco"), expected_target="lambda_ratio")
    path = export_onnx(loaded, tmp_path / "eco.onnx")
    model = onnx.load(str(path))
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["target"] == "lambda_ratio" and meta["formulation"] == "eco" and meta["output_name"] == "lambda_ratio"
    sess = _session(path)
    assert sess.get_outputs()[0].name == "lambda_ratio"
    grades, v_refs = _previews(tuner, 100, seed=4)
    X = np.column_stack([grades, v_refs])
    np.testing.assert_allclose(sess.run(["lambda_ratio"], {INPUT_NAME: X})[0], loaded.predict(X), rtol=RTOL,
                               atol=0.0)


def test_overwrites_existing_file_and_older_opset(tuner: GammaTuner, tmp_path: Path) -> None:
    path = tmp_path / "gamma.onnx"
    path.write_bytes(b"not a model")
    export_onnx(tuner, path, opset=13)
    assert [o.version for o in onnx.load(str(path)).opset_import] == [13]
    X = np.column_stack(_previews(tuner, 10, seed=5))
    np.testing.assert_allclose(_run(path, X), tuner.predict(X), rtol=RTOL, atol=0.0)


def test_refuses_unfitted_tuner_and_bad_opset(tuner: GammaTuner, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unfitted"):
        export_onnx(GammaTuner(), tmp_path / "x.onnx")
    with pytest.raises(ValueError, match="unfitted"):
        export_onnx(GammaTuner(target="lambda_ratio"), tmp_path / "x.onnx")
    for bad in (5, 10_000, 17.0, True):
        with pytest.raises(ValueError, match="opset"):
            export_onnx(tuner, tmp_path / "x.onnx", opset=bad)
    with pytest.raises(TypeError):
        export_onnx(object(), tmp_path / "x.onnx")  # type: ignore[arg-type]
    assert not any(tmp_path.iterdir())


def test_missing_onnx_names_the_extra(tuner: GammaTuner, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "onnx", None)  # makes "import onnx" raise ImportError
    with pytest.raises(ImportError, match=r'pip install -e "\.\[onnx\]"'):
        export_onnx(tuner, tmp_path / "x.onnx")
    assert not (tmp_path / "x.onnx").exists()


def test_cli_export_model(tuner: GammaTuner, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                          capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from ecocruise.cli import main

    model = tmp_path / "model"
    tuner.save(model)
    out = tmp_path / "net.onnx"
    assert main(["export-model", "--onnx", str(out), "--model", str(model), "--formulation", "paper", "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["target"] == "gamma" and payload["onnx"] == str(out) and out.stat().st_size == payload["bytes"]
    grades, v_refs = _previews(tuner, 20, 5)
    X = np.column_stack([grades, v_refs])
    np.testing.assert_allclose(_run(out, X), tuner.predict(X), rtol=1e-9, atol=0)
    # The default formulation is eco: a gamma network is refused in one line, and so is a missing default model.
    assert main(["export-model", "--onnx", str(tmp_path / "x.onnx"), "--model", str(model), "--json"]) == 2
    _, err = capsys.readouterr()
    assert err.count("\n") == 1 and "gamma" in err
    monkeypatch.setenv("ECOCRUISE_CACHE", str(tmp_path / "cache"))
    assert main(["export-model", "--onnx", str(tmp_path / "y.onnx"), "--json"]) == 2
    _, err = capsys.readouterr()
    assert err.count("\n") == 1 and "ecocruise train --formulation eco" in err
    assert main(["export-model", "--onnx", str(tmp_path / "z.txt"), "--model", str(model), "--json"]) == 2
    assert ".onnx" in capsys.readouterr().err
