"""Tests of the gamma tuner: features, training, prediction, metrics and the pickle-free model files."""

from __future__ import annotations

import dataclasses
import io
import json
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.preprocessing import MinMaxScaler

from ecocruise.model import Road, SyntheticRoadSpec, synthetic_road
from ecocruise.tuning import (
    DEFAULT_FEATURE_SPEC,
    N_PREVIEW,
    FeatureSpec,
    GammaTuner,
    SetPointExtrapolationWarning,
    TunerConfig,
    feature_vector,
    road_features,
    tuner_metrics,
)

SET_POINTS_MPS = (20.0, 25.0, 30.0)
TINY = TunerConfig(hidden_layers=(32, 16), batch_size=32, max_epochs=25, patience=25, learning_rate_init=0.03,
                   seed=3)


def synthetic_gamma(X: np.ndarray) -> np.ndarray:
    """A smooth stand-in for inverse-optimization targets: gamma in ~1e-4..5e-3 from mean grade and set point."""
    mean_grade = X[:, :-1].mean(axis=1)
    z = 1.5 * (X[:, -1] - 25.0) / 5.0 - 40.0 * mean_grade
    return 1e-4 + 4.9e-3 / (1.0 + np.exp(-z))


@pytest.fixture(scope="module")
def road() -> Road:
    return synthetic_road("small", SyntheticRoadSpec(length_m=15_000.0, seed=7, flat_fraction=0.1,
                                                     section_length_range_m=(2000.0, 4000.0)))


@pytest.fixture(scope="module")
def data(road: Road) -> tuple[np.ndarray, np.ndarray]:
    X = np.vstack([road_features(road, v) for v in SET_POINTS_MPS])
    return X, synthetic_gamma(X)


@pytest.fixture(scope="module")
def fitted(data: tuple[np.ndarray, np.ndarray]) -> GammaTuner:
    tuner = GammaTuner()
    tuner.fit(*data, TINY)
    return tuner


# -- features ----------------------------------------------------------------------------------------

def test_feature_spec_default_is_paper_preview() -> None:
    assert DEFAULT_FEATURE_SPEC == FeatureSpec(n_preview=100, ds_m=30.0, includes_v_ref=True, version=1)
    assert DEFAULT_FEATURE_SPEC.n_features == 101
    assert DEFAULT_FEATURE_SPEC.preview_length_m == pytest.approx(3000.0, abs=1e-9)
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULT_FEATURE_SPEC.n_preview = 50  # type: ignore[misc]


@pytest.mark.parametrize("kwargs", [{"n_preview": 0}, {"ds_m": -30.0}, {"ds_m": float("nan")},
                                    {"version": 2}, {"includes_v_ref": 1}])
def test_feature_spec_rejects_invalid(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        FeatureSpec(**kwargs)


def test_road_features_rows_equal_preview(road: Road) -> None:
    v = 27.5
    F = road_features(road, v)
    n = road.n_segments
    assert F.shape == (n, N_PREVIEW + 1)
    for k in (0, 1, 2, 57, n - 101, n - 100, n - 99, n - 50, n - 2, n - 1):
        expected = feature_vector(road.preview(k, N_PREVIEW).grade, v)
        np.testing.assert_array_equal(F[k], expected)
    # Row k starts with the grade of the segment under the vehicle at s in [k*ds, (k+1)*ds).
    k = 123
    assert F[k, 0] == pytest.approx(float(road.grade_at((k + 0.5) * road.ds_m)), abs=0)
    assert F[k, 99] == pytest.approx(float(road.grade_at((k + 99.5) * road.ds_m)), abs=0)
    # Past the end the window repeats the last grade, as Road.preview.
    np.testing.assert_array_equal(F[n - 1, :-1], np.full(N_PREVIEW, road.grade[-1]))
    np.testing.assert_array_equal(F[:, -1], np.full(n, v))


def test_road_features_other_lengths_and_short_road(road: Road) -> None:
    F = road_features(road, 22.0, n_preview=7)
    spec = FeatureSpec(n_preview=7)
    for k in (0, 3, road.n_segments - 4, road.n_segments - 1):
        np.testing.assert_array_equal(F[k], feature_vector(road.preview(k, 7).grade, 22.0, spec))
    short = Road(name="short", ds_m=30.0, grade=np.zeros(50))
    with pytest.raises(ValueError, match="shorter"):
        road_features(short, 25.0)


@pytest.mark.parametrize("grade, v", [(np.zeros(99), 25.0), (np.zeros((100, 1)), 25.0),
                                      (np.r_[np.zeros(99), np.nan], 25.0), (np.zeros(100), 0.0),
                                      (np.zeros(100), float("inf"))])
def test_feature_vector_rejects_invalid(grade: np.ndarray, v: float) -> None:
    with pytest.raises(ValueError):
        feature_vector(grade, v)


# -- configuration -----------------------------------------------------------------------------------

def test_default_config_is_table2() -> None:
    cfg = TunerConfig()
    assert cfg.hidden_layers == (250, 80, 16)
    assert cfg.l2 == pytest.approx(1e-5, rel=1e-12)
    assert cfg.test_fraction == pytest.approx(0.2, abs=0)
    assert cfg.validation_fraction == pytest.approx(0.05, abs=0)


@pytest.mark.parametrize("kwargs", [{"hidden_layers": ()}, {"hidden_layers": (10, 0)}, {"l2": -1.0},
                                    {"learning_rate_init": 0.0}, {"momentum": 1.0}, {"batch_size": 0},
                                    {"max_epochs": 0}, {"patience": 0}, {"test_fraction": 1.0},
                                    {"validation_fraction": 0.0}, {"seed": -1}])
def test_config_rejects_invalid(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        TunerConfig(**kwargs)


# -- training ----------------------------------------------------------------------------------------

def test_training_lowers_loss_and_reports_consistently(fitted: GammaTuner,
                                                       data: tuple[np.ndarray, np.ndarray]) -> None:
    X, _ = data
    r = fitted.report
    assert r is not None
    assert r.epochs_run == len(r.train_loss) == len(r.val_loss) == len(r.objective)
    assert r.train_loss[-1] < 0.2 * r.train_loss[0]
    assert r.val_loss.min() < 0.2 * r.val_loss[0]
    assert r.best_epoch == int(np.argmin(r.val_loss)) + 1
    assert r.n_train + r.n_validation + r.n_test == X.shape[0]
    assert r.n_test == pytest.approx(0.2 * X.shape[0], abs=1)
    assert r.n_validation == pytest.approx(0.05 * (X.shape[0] - r.n_test), abs=1)
    assert np.intersect1d(r.test_index, r.validation_index).size == 0
    assert r.runtime_s > 0
    assert fitted.layer_sizes == (101, 32, 16, 1)
    assert fitted.v_ref_range_mps == (20.0, 30.0)


def test_scalers_are_min_max_of_training_part(fitted: GammaTuner, data: tuple[np.ndarray, np.ndarray]) -> None:
    X, y = data
    r = fitted.report
    train = np.setdiff1d(np.arange(X.shape[0]), np.union1d(r.test_index, r.validation_index))
    assert train.size == r.n_train
    sx = MinMaxScaler().fit(X[train])
    sy = MinMaxScaler().fit(y[train, None])
    np.testing.assert_allclose(fitted.x_min, sx.min_, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fitted.x_scale, sx.scale_, rtol=1e-12)
    assert fitted.y_min == pytest.approx(sy.min_[0], rel=1e-12)
    assert fitted.y_scale == pytest.approx(sy.scale_[0], rel=1e-12)


def test_predict_matches_sklearn(fitted: GammaTuner, data: tuple[np.ndarray, np.ndarray]) -> None:
    X, _ = data
    r = fitted.report
    train = np.setdiff1d(np.arange(X.shape[0]), np.union1d(r.test_index, r.validation_index))
    # Independent scalers: sklearn's own MinMaxScaler refitted on the training rows.
    sx = MinMaxScaler().fit(X[train])
    sy = MinMaxScaler().fit(synthetic_gamma(X[train])[:, None])
    sk = sy.inverse_transform(fitted.estimator.predict(sx.transform(X))[:, None])[:, 0]
    ours = fitted.predict(X, clip=False)
    np.testing.assert_allclose(ours, sk, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(fitted.predict(X), np.maximum(ours, 0.0))


def test_fit_keeps_best_validation_weights(fitted: GammaTuner, data: tuple[np.ndarray, np.ndarray]) -> None:
    X, y = data
    r = fitted.report
    val = r.validation_index
    ys_hat = fitted.predict(X[val], clip=False) * fitted.y_scale + fitted.y_min
    ys = y[val] * fitted.y_scale + fitted.y_min
    assert float(np.mean((ys_hat - ys) ** 2)) == pytest.approx(r.val_loss.min(), rel=1e-9)


def test_default_architecture_trains(data: tuple[np.ndarray, np.ndarray]) -> None:
    tuner = GammaTuner()
    r = tuner.fit(*data, TunerConfig(max_epochs=2, patience=2))
    assert tuner.layer_sizes == (101, 250, 80, 16, 1)
    assert r.epochs_run == 2
    assert np.all(np.isfinite(r.val_loss))


def test_early_stopping_on_patience(data: tuple[np.ndarray, np.ndarray]) -> None:
    # min_rel_improvement close to 1 makes every epoch after the first count as no progress.
    cfg = dataclasses.replace(TINY, max_epochs=30, patience=3, min_rel_improvement=0.999)
    r = GammaTuner().fit(*data, cfg)
    assert r.stopped_early
    assert r.epochs_run == 4


@pytest.mark.parametrize("which", ["negative", "nan", "shape", "constant"])
def test_fit_rejects_bad_data(which: str, data: tuple[np.ndarray, np.ndarray]) -> None:
    X, y = data[0].copy(), data[1].copy()
    if which == "negative":
        y[3] = -1e-4
    elif which == "nan":
        X[5, 2] = np.nan
    elif which == "shape":
        X = X[:, :-1]
    else:
        y[:] = 1e-3
    with pytest.raises(ValueError):
        GammaTuner().fit(X, y, TINY)


# -- prediction --------------------------------------------------------------------------------------

def test_predict_one_and_predict_road_agree(fitted: GammaTuner, road: Road) -> None:
    v = 25.0
    full = fitted.predict_road(road, v)
    assert full.shape == (road.n_segments,)
    for k in (0, 10, road.n_segments - 1):
        g = fitted.predict_one(road.preview(k, N_PREVIEW).grade, v)
        assert isinstance(g, float)
        assert g == pytest.approx(full[k], rel=1e-12, abs=1e-15)
    other = Road(name="ds25", ds_m=25.0, grade=road.grade)
    with pytest.raises(ValueError, match="ds_m"):
        fitted.predict_road(other, v)


def test_predictions_are_clipped_at_zero(fitted: GammaTuner, data: tuple[np.ndarray, np.ndarray]) -> None:
    X, _ = data
    shifted = dataclasses.replace(fitted, intercepts=[*fitted.intercepts[:-1], fitted.intercepts[-1] - 50.0])
    assert np.all(shifted.predict(X, clip=False) < 0)
    np.testing.assert_array_equal(shifted.predict(X), np.zeros(X.shape[0]))
    assert shifted.predict_one(X[0, :-1], X[0, -1]) == 0.0


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-0.12, 0.12), min_size=100, max_size=100), st.floats(20.0, 30.0))
def test_prediction_nonnegative_property(fitted: GammaTuner, grades: list[float], v: float) -> None:
    g = fitted.predict_one(np.array(grades), v)
    assert g >= 0.0
    raw = fitted.predict(feature_vector(np.array(grades), v), clip=False)[0]
    assert g == pytest.approx(max(raw, 0.0), rel=1e-12, abs=1e-15)


def test_set_point_outside_training_range_warns(fitted: GammaTuner, data: tuple[np.ndarray, np.ndarray]) -> None:
    X, _ = data
    grade = X[0, :-1]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fitted.predict_one(grade, 25.0)
        fitted.predict(X)
    with pytest.warns(SetPointExtrapolationWarning):
        fitted.predict_one(grade, 33.0)
    Xo = X.copy()
    Xo[:, -1] = 15.0
    with pytest.warns(SetPointExtrapolationWarning):
        out = fitted.predict(Xo)
    assert np.all(out >= 0)


def test_unfitted_tuner_refuses() -> None:
    with pytest.raises(RuntimeError):
        GammaTuner().predict(np.zeros((1, 101)))


# -- metrics -----------------------------------------------------------------------------------------

def test_metrics_hand_computation() -> None:
    y = np.array([1.0, 2.0, 3.0, 5.0])
    p = np.array([1.5, 2.0, 2.0, 5.5])
    # Scaler of targets in [1, 5]: y_s = (y - 1)/4 = y*0.25 - 0.25.
    m = tuner_metrics(y, p, y_min=-0.25, y_scale=0.25)
    assert m.mse == pytest.approx((0.25 + 0.0 + 1.0 + 0.25) / 4, rel=1e-12)
    assert m.mae == pytest.approx((0.5 + 0.0 + 1.0 + 0.5) / 4, rel=1e-12)
    assert m.mse_scaled == pytest.approx((0.125**2 + 0.25**2 + 0.125**2) / 4, rel=1e-12)
    assert m.mae_scaled == pytest.approx((0.125 + 0.25 + 0.125) / 4, rel=1e-12)
    assert m.n_samples == 4
    with pytest.raises(ValueError):
        tuner_metrics(y, p[:3], -0.25, 0.25)
    with pytest.raises(ValueError):
        tuner_metrics(y, p, -0.25, 0.0)


def test_report_metrics_are_test_set_errors(fitted: GammaTuner, data: tuple[np.ndarray, np.ndarray]) -> None:
    X, y = data
    r = fitted.report
    t = r.test_index
    err = fitted.predict(X[t]) - y[t]
    assert r.metrics.n_samples == t.size == r.n_test
    assert r.metrics.mse == pytest.approx(float(np.mean(err**2)), rel=1e-12)
    assert r.metrics.mae == pytest.approx(float(np.mean(np.abs(err))), rel=1e-12)
    train = np.setdiff1d(np.arange(len(y)), np.union1d(t, r.validation_index))
    y_range = float(y[train].max() - y[train].min())
    assert r.metrics.mae_scaled == pytest.approx(r.metrics.mae / y_range, rel=1e-9)
    assert r.metrics.mse_scaled == pytest.approx(r.metrics.mse / y_range**2, rel=1e-9)
    # The tiny net learns the smooth target well within its range.
    assert r.metrics.mae < 0.1 * float(np.std(y))


# -- persistence -------------------------------------------------------------------------------------

def test_save_load_roundtrip(fitted: GammaTuner, data: tuple[np.ndarray, np.ndarray], tmp_path) -> None:
    X, _ = data
    d = fitted.save(tmp_path / "model")
    assert sorted(p.name for p in d.iterdir()) == ["manifest.json", "model.npz"]
    loaded = GammaTuner.load(d)
    np.testing.assert_allclose(loaded.predict(X), fitted.predict(X), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(loaded.predict(X, clip=False), fitted.predict(X, clip=False), rtol=1e-12,
                               atol=1e-12)
    assert loaded.spec == fitted.spec
    assert loaded.config == fitted.config
    assert loaded.metrics == fitted.metrics
    assert loaded.v_ref_range_mps == fitted.v_ref_range_mps
    np.testing.assert_array_equal(loaded.report.val_loss, fitted.report.val_loss)
    np.testing.assert_array_equal(loaded.report.test_index, fitted.report.test_index)
    assert loaded.estimator is None
    manifest = json.loads((d / "manifest.json").read_text())
    assert manifest["feature_spec"] == {"n_preview": 100, "ds_m": 30.0, "includes_v_ref": True, "version": 1}
    assert manifest["v_ref_range_mps"] == [20.0, 30.0]
    assert len(manifest["npz_sha256"]) == 64
    assert not list(d.glob("*.tmp*"))
    # Saving again over the same folder replaces both files.
    fitted.save(d)
    GammaTuner.load(d)


def _edit_manifest(d, fn) -> None:
    path = d / "manifest.json"
    m = json.loads(path.read_text())
    fn(m)
    path.write_text(json.dumps(m))


@pytest.mark.parametrize("edit, match", [
    (lambda m: m.update(npz_sha256="0" * 64), "checksum"),
    (lambda m: m["feature_spec"].update(n_preview=50), "features"),
    (lambda m: m["feature_spec"].update(ds_m=25.0), "features"),
    (lambda m: m["feature_spec"].update(includes_v_ref=False), "features"),
    (lambda m: m["feature_spec"].update(version=2), "not supported"),
    (lambda m: m["feature_spec"].update(extra=1), "fields"),
    (lambda m: m.update(format_version=99), "format"),
    (lambda m: m.update(format="something-else"), "format"),
    (lambda m: m.update(layer_sizes=[101, 16, 1]), "shapes"),
])
def test_tampered_manifest_is_refused(fitted: GammaTuner, tmp_path, edit, match: str) -> None:
    d = fitted.save(tmp_path / "model")
    _edit_manifest(d, edit)
    with pytest.raises(ValueError, match=match):
        GammaTuner.load(d)


def test_feature_spec_mismatch_refused_even_without_expected_spec(fitted: GammaTuner, tmp_path) -> None:
    d = fitted.save(tmp_path / "model")
    _edit_manifest(d, lambda m: m["feature_spec"].update(n_preview=50))
    with pytest.raises(ValueError, match="shapes"):
        GammaTuner.load(d, expected_spec=None)
    with pytest.raises(ValueError, match="features"):
        GammaTuner.load(fitted.save(tmp_path / "m2"), expected_spec=FeatureSpec(n_preview=50))


def test_tampered_npz_is_refused(fitted: GammaTuner, tmp_path) -> None:
    d = fitted.save(tmp_path / "model")
    npz = d / "model.npz"
    # A consistent, valid npz with one changed weight.
    with np.load(npz) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["coef_0"][0, 0] += 1e-3
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    npz.write_bytes(buf.getvalue())
    with pytest.raises(ValueError, match="checksum"):
        GammaTuner.load(d)
    # A flipped byte and a truncated file.
    d2 = fitted.save(tmp_path / "model2")
    raw = bytearray((d2 / "model.npz").read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (d2 / "model.npz").write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="checksum"):
        GammaTuner.load(d2)
    (d2 / "model.npz").write_bytes(bytes(raw[:100]))
    with pytest.raises(ValueError, match="checksum"):
        GammaTuner.load(d2)


def test_missing_or_corrupt_files_refused(fitted: GammaTuner, tmp_path) -> None:
    d = fitted.save(tmp_path / "model")
    (d / "manifest.json").write_text("{not json")
    with pytest.raises(ValueError, match="JSON"):
        GammaTuner.load(d)
    (d / "manifest.json").unlink()
    with pytest.raises(ValueError, match="missing"):
        GammaTuner.load(d)
