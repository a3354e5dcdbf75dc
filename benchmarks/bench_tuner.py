"""Benchmark of the gamma tuner: feature construction, training at the paper's scale, prediction latency.

The training set has the paper's size (the 270-km ``trp`` road at six set points, 54k x 101). Its targets are
a smooth synthetic stand-in for the inverse-optimization gamma (range ~3e-4..5e-3) -- the real targets come
from the DP and inverse-optimization modules -- so the accuracy figures show that the network and its SGD
settings fit a function of this kind, not that they reproduce the paper's numbers.

Run ``python benchmarks/bench_tuner.py`` (full training, a few minutes on 2 cores) or with ``--quick``
(10 epochs). Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings

import numpy as np
from _timing import median_time  # benchmarks/_timing.py (the script's own folder)

from ecocruise.model import synthetic_road
from ecocruise.tuning import N_PREVIEW, GammaTuner, TunerConfig, feature_vector, road_features

SET_POINTS_MPS = (20.0, 22.0, 24.0, 26.0, 28.0, 30.0)
#: Table 2 / section 6 figures of the paper (test set).
PAPER = {"mse_scaled": 3.03e-4, "mae_scaled": 7.90e-3, "mse": 1.647e-8, "mae": 5.79e-5}


def synthetic_gamma(X: np.ndarray) -> np.ndarray:
    """Stand-in target: a smooth function of the near and far preview grade, its roughness and the set point."""
    g, v = X[:, :-1], X[:, -1]
    w = np.exp(-np.arange(g.shape[1]) / 30.0)
    near = g @ (w / w.sum())
    z = 1.2 * (v - 25.0) / 5.0 - 50.0 * near - 25.0 * g.mean(axis=1) + 30.0 * np.abs(g).mean(axis=1)
    return 1e-4 + 4.9e-3 / (1.0 + np.exp(-z))


def main(quick: bool = False) -> dict:
    road = synthetic_road("trp")
    out: dict = {"n_segments": road.n_segments}

    # Feature construction: vectorized vs. one Road.preview per position.
    t_vec = median_time(lambda: road_features(road, 25.0), repeat=5, number=3)
    idx = range(0, road.n_segments, 10)
    t0 = time.perf_counter()
    loop = np.array([feature_vector(road.preview(k, N_PREVIEW).grade, 25.0) for k in idx])
    t_loop = (time.perf_counter() - t0) / len(idx) * road.n_segments
    if not np.array_equal(loop, road_features(road, 25.0)[::10]):
        raise RuntimeError("road_features disagrees with feature_vector(road.preview(...))")
    out["features_road_s"] = t_vec
    out["features_loop_road_s"] = t_loop
    out["features_speedup"] = t_loop / t_vec

    X = np.vstack([road_features(road, v) for v in SET_POINTS_MPS])
    y = synthetic_gamma(X)
    out["n_samples"] = int(X.shape[0])
    out["gamma_range"] = [float(y.min()), float(y.max())]

    cfg = TunerConfig(max_epochs=10, patience=10) if quick else TunerConfig()
    tuner = GammaTuner()
    report = tuner.fit(X, y, cfg)
    out["config"] = cfg.to_json()
    out["train_runtime_s"] = report.runtime_s
    out["epochs_run"] = report.epochs_run
    out["best_epoch"] = report.best_epoch
    out["stopped_early"] = report.stopped_early
    out["s_per_epoch"] = report.runtime_s / report.epochs_run
    out["loss_first_last"] = {"train": [float(report.train_loss[0]), float(report.train_loss[-1])],
                              "val": [float(report.val_loss[0]), float(report.val_loss[-1])]}
    m = report.metrics
    out["test_metrics"] = {"mse_scaled": m.mse_scaled, "mae_scaled": m.mae_scaled, "mse": m.mse, "mae": m.mae}
    out["paper_metrics"] = PAPER

    # Unseen road (other seed and recipe), same synthetic target.
    rp1 = synthetic_road("rp1")
    X1 = road_features(rp1, 26.0)
    err = tuner.predict(X1) - synthetic_gamma(X1)
    out["rp1_mae"] = float(np.mean(np.abs(err)))
    out["rp1_mse"] = float(np.mean(err**2))

    # Prediction latency: the controller's fast path vs. scikit-learn's predict on one row.
    grade = road.preview(1234, N_PREVIEW).grade
    x_s = (feature_vector(grade, 25.0) * tuner.x_scale + tuner.x_min)[None, :]
    est = tuner.estimator
    t_one = median_time(lambda: tuner.predict_one(grade, 25.0), repeat=7, number=2000)
    t_sk = median_time(lambda: est.predict(x_s), repeat=7, number=500)
    out["predict_one_us"] = t_one * 1e6
    out["sklearn_predict_one_row_us"] = t_sk * 1e6
    out["predict_one_speedup_vs_sklearn"] = t_sk / t_one
    out["predict_road_ms"] = median_time(lambda: tuner.predict_road(road, 25.0), repeat=5, number=3) * 1e3

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        tuner.save(d)
        out["save_ms"] = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        loaded = GammaTuner.load(d)
        out["load_ms"] = (time.perf_counter() - t0) * 1e3
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        if not np.array_equal(loaded.predict(X[:1000]), tuner.predict(X[:1000])):
            raise RuntimeError("loaded tuner predicts differently")
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="train 10 epochs only")
    print(json.dumps(main(quick=parser.parse_args().quick), indent=2))
