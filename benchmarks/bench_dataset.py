"""Benchmark of the training-set pipeline and the AT-MPC step.

1. The full ``trp`` dataset (270 km, six set points) from a cold cache, serially (the baseline) and on the
   local process pool, then from the warm cache (target: <= 10 min on the 2-core machine).
2. ``ecocruise train --quick`` end to end in a fresh process with a cold cache (target: < 2 min).
3. The AT-MPC step on rp1 at 25 m/s with the quick model: ``step_ms_median`` of a closed-loop run
   (features + network + QP; target <= 1 ms), with the network's share timed separately.
4. With ``--full-training``: the default tuner (Table 2, default :class:`~ecocruise.tuning._tuner.TunerConfig`) fitted
   on the full dataset, with its test metrics next to the paper's (several minutes).

Run ``python benchmarks/bench_dataset.py [--full-training] [--skip-serial]``; prints JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _timing import median_time  # benchmarks/_timing.py (the script's own folder)

from ecocruise.control import ATMPC, simulate
from ecocruise.model import FORD_ESCAPE_2015, builtin_road
from ecocruise.tuning import DatasetSpec, GammaTuner, TunerConfig, build_dataset, train_tuner

#: Section 6 of the paper, test set: MSE / MAE on scaled and original data.
PAPER = {"test_mse_scaled": 3.03e-4, "test_mae_scaled": 7.90e-3, "test_mse": 1.647e-8, "test_mae": 5.79e-5}


def bench_full_dataset(root: Path, serial: bool) -> tuple[dict, object]:
    out: dict = {}
    spec = DatasetSpec()
    if serial:
        t0 = time.perf_counter()
        ds_serial = build_dataset(spec, cache_dir=root / "serial", executor="serial", progress=False)
        out["full_dataset_serial_cold_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ds = build_dataset(spec, cache_dir=root / "local", executor="local", progress=False)
    out["full_dataset_local_cold_s"] = time.perf_counter() - t0
    out["local_workers"] = min(os.cpu_count() or 1, len(spec.set_points_mps))
    t0 = time.perf_counter()
    warm = build_dataset(spec, cache_dir=root / "local", executor="local", progress=False)
    out["full_dataset_warm_s"] = time.perf_counter() - t0
    assert warm.build.n_cached == len(spec.set_points_mps)
    if serial:
        out["local_speedup_vs_serial"] = out["full_dataset_serial_cold_s"] / out["full_dataset_local_cold_s"]
        out["local_equals_serial"] = bool(np.array_equal(ds.X, ds_serial.X) and np.array_equal(ds.y, ds_serial.y))
    out["full_dataset_n_samples"] = ds.n_samples
    out["full_dataset_n_per_set_point"] = [list(p) for p in ds.n_per_set_point]
    out["unit_dp_s"] = {f"{u.v_ref_mps:g}": round(u.dp_runtime_s, 2) for u in ds.units}
    out["unit_inverse_s"] = {f"{u.v_ref_mps:g}": round(u.inverse_runtime_s, 2) for u in ds.units}
    out["unit_gamma_zero_fraction"] = {f"{u.v_ref_mps:g}": round(u.gamma_zero_fraction, 3) for u in ds.units}
    out["unit_n_v_avg_violations"] = {f"{u.v_ref_mps:g}": u.n_v_avg_violations for u in ds.units}
    out["gamma_p50_p95_max"] = [float(np.median(ds.y)), float(np.percentile(ds.y, 95)), float(ds.y.max())]
    return out, ds


def bench_train_quick(root: Path) -> tuple[dict, Path]:
    model = root / "quick_model"
    env = {**os.environ, "ECOCRUISE_CACHE": str(root / "quick_cache")}
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "ecocruise.cli", "train", "--quick", "--json", "--out", str(model)],
                          env=env, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    payload = json.loads(proc.stdout)
    return {"train_quick_wall_s": wall, "train_quick_n_samples": payload["n_samples"],
            "train_quick_dataset_s": payload["dataset_runtime_s"], "train_quick_fit_s": payload["training_runtime_s"],
            "train_quick_epochs": payload["epochs_run"], "train_quick_test_mse_scaled": payload["test_mse_scaled"],
            "train_quick_test_mae_scaled": payload["test_mae_scaled"], "train_quick_test_mse": payload["test_mse"],
            "train_quick_test_mae": payload["test_mae"]}, model


def bench_atmpc_step(model_dir: Path) -> dict:
    tuner = GammaTuner.load(model_dir)
    road = builtin_road("rp1")
    v = 25.0
    res = simulate(road, ATMPC(tuner, params=FORD_ESCAPE_2015), v)
    m = res.metrics
    previews = [road.preview(k, tuner.n_preview).grade for k in range(0, road.n_segments, 7)]
    it = iter(range(10**9))

    def one() -> None:
        tuner.predict_one(previews[next(it) % len(previews)], v)

    net_s = median_time(one, repeat=7, number=500)
    feat_s = median_time(lambda: road.preview(5000 % road.n_segments, tuner.n_preview), repeat=7, number=2000)
    return {"atmpc_rp1_step_ms_median": m.step_ms_median, "atmpc_rp1_step_ms_p99": m.step_ms_p99,
            "atmpc_rp1_solve_ms_median": m.solve_ms_median, "atmpc_rp1_solver_failures": m.solver_failures,
            "atmpc_rp1_fuel_kg": m.fuel_kg, "atmpc_rp1_avg_speed_mps": m.avg_speed_mps,
            "network_predict_one_ms": net_s * 1e3, "preview_ms": feat_s * 1e3}


def bench_full_training(root: Path) -> dict:
    """The default model: train_tuner on the full dataset (cached by bench_full_dataset) with TunerConfig()."""
    tuner, report, ds = train_tuner(DatasetSpec(), TunerConfig(), out_dir=root / "full_model",
                                    cache_dir=root / "local", progress=False, log=lambda m: None)
    m = report.metrics
    ours = {"test_mse_scaled": m.mse_scaled, "test_mae_scaled": m.mae_scaled, "test_mse": m.mse, "test_mae": m.mae}
    return {"full_training_s": report.runtime_s, "full_training_epochs": report.epochs_run,
            "full_training_best_epoch": report.best_epoch, "full_training_stopped_early": report.stopped_early,
            "full_training_metrics": ours, "full_training_ratio_to_paper": {k: ours[k] / PAPER[k] for k in PAPER},
            "full_training_target_range": [float(ds.y.min()), float(ds.y.max())],
            "full_training_target_p99": float(np.percentile(ds.y, 99))}


def main(full_training: bool = False, serial: bool = True) -> dict:
    out: dict = {"cpu_count": os.cpu_count(), "paper": PAPER}
    with tempfile.TemporaryDirectory(prefix="ecocruise-bench-") as tmp:
        root = Path(tmp)
        figures, _ = bench_full_dataset(root, serial)
        out.update(figures)
        quick, model = bench_train_quick(root)
        out.update(quick)
        out.update(bench_atmpc_step(model))
        if full_training:
            out.update(bench_full_training(root))
    out["targets_met"] = {"full_dataset_le_600_s": out["full_dataset_local_cold_s"] <= 600.0,
                          "train_quick_lt_120_s": out["train_quick_wall_s"] < 120.0,
                          "atmpc_step_median_le_1_ms": out["atmpc_rp1_step_ms_median"] <= 1.0}
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full-training", action="store_true", help="also fit the default tuner on the full dataset")
    ap.add_argument("--skip-serial", action="store_true", help="skip the serial cold-cache baseline")
    a = ap.parse_args()
    print(json.dumps(main(full_training=a.full_training, serial=not a.skip_serial), indent=2))
