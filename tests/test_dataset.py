"""Training-set generation: work units, cache, executors (serial, process pool, real Dask cluster), training."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import ecocruise.evaluation._experiments as experiments
from ecocruise.cli import main
from ecocruise.control import MPCConfig
from ecocruise.model import FORD_ESCAPE_2015
from ecocruise.tuning import (
    DEFAULT_SET_POINTS_MPS,
    N_PREVIEW,
    DaskUnavailableError,
    DatasetBuildError,
    DatasetSpec,
    GammaDataset,
    GammaTuner,
    InverseConfig,
    InverseStatus,
    TunerConfig,
    build_dataset,
    default_tuner,
    feature_vector,
    train_tuner,
)
from ecocruise.tuning import _dataset as dsm
from ecocruise.tuning import _dataset_units as dataset_units
from ecocruise.tuning import _inverse as inverse_module

#: 12 km of trp: the first 6 km are level (every target 0), the next ones hilly. 400 segments, DP < 0.5 s.
TINY = DatasetSpec(length_m=12_000.0, set_points_mps=(25.0, 30.0))
TINY_FIT = TunerConfig(hidden_layers=(32, 16), max_epochs=25, patience=25, learning_rate_init=0.05, batch_size=32)


def _arrays_equal(a: GammaDataset, b: GammaDataset) -> None:
    for name in ("X", "y", "set_point_mps", "position_m", "segment_index"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.unit_hashes == b.unit_hashes
    assert a.spec_hash == b.spec_hash


class _CountingDP:
    """Wraps the DP that the unit computation calls, counting calls (and optionally failing some)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, fail_at_mps: float | None = None) -> None:
        self.calls: list[float] = []
        real = inverse_module.solve_dp

        def wrapper(road, v_ref_mps, *args, **kwargs):  # noqa: ANN001, ANN202
            self.calls.append(float(v_ref_mps))
            if fail_at_mps is not None and v_ref_mps == fail_at_mps:
                raise RuntimeError(f"injected DP failure at {v_ref_mps}")
            return real(road, v_ref_mps, *args, **kwargs)

        monkeypatch.setattr(inverse_module, "solve_dp", wrapper)  # the chain compute_unit runs (pretuned_gamma)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[GammaDataset, Path]:
    cache = tmp_path_factory.mktemp("cache")
    return build_dataset(TINY, cache_dir=cache, executor="serial", progress=False), cache


# ---------------------------------------------------------------------------------------------------
# Specification and hashing
# ---------------------------------------------------------------------------------------------------

def test_default_spec_is_the_papers_training_set() -> None:
    spec = DatasetSpec()
    assert spec.road == "trp" and spec.length_m is None
    sp = spec.set_points_mps
    assert sp == DEFAULT_SET_POINTS_MPS
    assert len(sp) >= 6 and min(sp) == 20.0 and max(sp) == 32.0 and 25.0 in sp and 30.0 in sp
    assert DatasetSpec.quick().length_m == dsm.QUICK_LENGTH_M
    assert DatasetSpec.quick().set_points_mps == sp


@pytest.mark.parametrize("kwargs", [
    {"set_points_mps": ()}, {"set_points_mps": (25.0, 25.0)}, {"set_points_mps": (-1.0,)},
    {"set_points_mps": (float("nan"),)}, {"length_m": 0.0}, {"length_m": -5.0}, {"ds_m": 20.0},
    {"mpc_config": MPCConfig(ds_m=20.0)}, {"road": ""}, {"dp_speed_halfwidth_mps": 0.0},
])
def test_spec_rejects_invalid(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        DatasetSpec(**kwargs)


def test_spec_rejects_too_short_or_too_long_roads() -> None:
    with pytest.raises(ValueError, match="needs at least"):
        DatasetSpec(length_m=2_000.0).load_road()
    with pytest.raises(ValueError, match="exceeds"):
        DatasetSpec(road="arp", length_m=500_000.0).load_road()


def test_unit_key_changes_with_every_input(monkeypatch: pytest.MonkeyPatch) -> None:
    road = TINY.load_road()
    base = TINY.units(road)[0]
    key = base.key
    assert key == TINY.units(road)[0].key, "the key must be deterministic"
    assert len({u.key for u in TINY.units(road)}) == 2
    variants = {
        "set point": dataclasses.replace(base, v_ref_mps=26.0),
        "mpc config": dataclasses.replace(base, mpc_config=MPCConfig(terminal_weight=0.1)),
        "inverse config": dataclasses.replace(base, inverse_config=InverseConfig(rows="speed")),
        "dp grid": dataclasses.replace(base, dp_grid=dataclasses.replace(base.dp_grid, v_step_mps=0.2)),
        "dp bounds": dataclasses.replace(base, dp_bounds=TINY.dp_bounds(25.0).with_target(24.5)),
        "params": dataclasses.replace(base, params=dataclasses.replace(base.params, alpha2=0.06)),
    }
    grade = np.array(road.grade)
    grade[123] += 1e-6
    variants["road profile"] = dataclasses.replace(base, road=dataclasses.replace(road, grade=grade))
    for what, unit in variants.items():
        assert unit.key != key, f"changing the {what} must change the key"
    # The name is no input of the computation.
    renamed = dataclasses.replace(base, road=dataclasses.replace(road, name="other"))
    assert renamed.key == key
    # Neither is a changed code version silently reused.
    monkeypatch.setattr(dataset_units, "CODE_VERSION", dataset_units.CODE_VERSION + 1)  # where the keys read it
    dsm.code_fingerprint.cache_clear()
    try:
        assert dataclasses.replace(base).key != key
    finally:
        monkeypatch.undo()
        dsm.code_fingerprint.cache_clear()
    assert dataclasses.replace(base).key == key
    assert TINY.spec_hash(road) != dataclasses.replace(TINY, set_points_mps=(25.0,)).spec_hash(road)


# ---------------------------------------------------------------------------------------------------
# Rows, features and targets
# ---------------------------------------------------------------------------------------------------

def test_features_align_with_positions_and_targets_with_inverse(built: tuple[GammaDataset, Path]) -> None:
    ds, _ = built
    road = TINY.load_road()
    p = road.n_segments
    assert ds.X.shape == (ds.n_samples, N_PREVIEW + 1)
    for v, count in ds.n_per_set_point:
        rows = np.flatnonzero(ds.set_point_mps == v)
        assert rows.size == count
        k = ds.segment_index[rows]
        np.testing.assert_array_equal(ds.position_m[rows], k * road.ds_m)
        for i, kk in zip(rows, k, strict=True):
            np.testing.assert_array_equal(ds.X[i], feature_vector(road.preview(int(kk), N_PREVIEW).grade, v))
        # Recomputation through experiments.pretuned_gamma: the targets are its gammas at the same k.
        pre = experiments.pretuned_gamma(road, v, FORD_ESCAPE_2015, dp_bounds=TINY.dp_bounds(v))
        inv = pre.inverse
        expected_k = np.flatnonzero(inv.valid & (inv.status != InverseStatus.DEGENERATE)
                                    & (np.arange(p) + N_PREVIEW <= p))
        np.testing.assert_array_equal(k, expected_k)
        np.testing.assert_allclose(ds.y[rows], inv.gamma[k], rtol=0, atol=1e-15)
    assert ds.segment_index.max() <= p - N_PREVIEW
    assert np.all(ds.y >= 0)
    assert 0.0 < float(np.mean(ds.y > 0)) < 1.0, "the tiny road must give both zero and positive targets"


def test_unit_summaries_count_what_was_dropped(built: tuple[GammaDataset, Path]) -> None:
    ds, _ = built
    for s, (v, c) in zip(ds.units, ds.n_per_set_point, strict=True):
        assert s.v_ref_mps == v and s.n_rows == c
        # Full windows: P - N + 1; of those the last N_PREVIEW - N have padded previews (none degenerate here).
        n_full = s.n_steps - MPCConfig().horizon + 1
        assert s.n_rows + s.n_degenerate + s.n_padded_preview == n_full
        assert s.dp_avg_speed_mps == pytest.approx(v, abs=1.5)
        assert s.dp_fuel_kg > 0


# ---------------------------------------------------------------------------------------------------
# Cache
# ---------------------------------------------------------------------------------------------------

def test_rebuild_reuses_the_cache_without_dp(built: tuple[GammaDataset, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    ds, cache = built
    counter = _CountingDP(monkeypatch)
    again = build_dataset(TINY, cache_dir=cache, executor="serial", progress=False)
    assert counter.calls == []
    assert again.build.n_cached == 2 and again.build.n_computed == 0
    _arrays_equal(ds, again)


def test_changed_config_misses_the_cache(built: tuple[GammaDataset, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    _, cache = built
    counter = _CountingDP(monkeypatch)
    other = dataclasses.replace(TINY, set_points_mps=(25.0,), inverse_config=InverseConfig(torque_active_tol_nm=1.0))
    out = build_dataset(other, cache_dir=cache, executor="serial", progress=False)
    assert counter.calls == [25.0]
    assert out.build.n_computed == 1


def test_interrupted_write_leaves_no_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real_write = Path.write_bytes

    def half_then_fail(self: Path, data: bytes) -> int:
        real_write(self, data[: len(data) // 2])
        raise OSError("disk full (injected)")

    monkeypatch.setattr(Path, "write_bytes", half_then_fail)
    spec = dataclasses.replace(TINY, set_points_mps=(25.0,))
    with pytest.raises(OSError, match="injected"):
        build_dataset(spec, cache_dir=tmp_path, executor="serial", progress=False)
    monkeypatch.undo()
    assert list((tmp_path / "units").iterdir()) == [], "neither a final nor a temporary file may remain"
    out = build_dataset(spec, cache_dir=tmp_path, executor="serial", progress=False)
    assert out.build.n_computed == 1
    assert len(list((tmp_path / "units").glob("*.npz"))) == 1


def test_failed_unit_is_reported_and_the_rerun_resumes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _CountingDP(monkeypatch, fail_at_mps=30.0)
    with pytest.raises(DatasetBuildError, match=r"1 of 2 .*30 m/s.*injected"):
        build_dataset(TINY, cache_dir=tmp_path, executor="serial", progress=False)
    assert len(list((tmp_path / "units").glob("*.npz"))) == 1
    monkeypatch.undo()
    counter = _CountingDP(monkeypatch)
    out = build_dataset(TINY, cache_dir=tmp_path, executor="serial", progress=False)
    assert counter.calls == [30.0]
    assert (out.build.n_cached, out.build.n_computed) == (1, 1)


def test_corrupt_cache_file_is_recomputed(built: tuple[GammaDataset, Path], tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    ds, cache = built
    spec = dataclasses.replace(TINY, set_points_mps=(25.0,))
    unit = spec.units()[0]
    (tmp_path / "units").mkdir()
    (tmp_path / "units" / f"{unit.key}.npz").write_bytes(b"not a zip file")
    messages: list[str] = []
    counter = _CountingDP(monkeypatch)
    out = build_dataset(spec, cache_dir=tmp_path, executor="serial", progress=False, log=messages.append)
    assert counter.calls == [25.0]
    assert any("unreadable" in m for m in messages)
    np.testing.assert_array_equal(out.y, ds.y[ds.set_point_mps == 25.0])


def test_results_from_other_code_are_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = dsm.compute_unit

    def foreign(unit):  # noqa: ANN001, ANN202
        return dataclasses.replace(real(unit), code="0000000000000000", package_version="9.9")

    monkeypatch.setattr(dsm, "compute_unit", foreign)
    spec = dataclasses.replace(TINY, set_points_mps=(25.0,))
    with pytest.raises(DatasetBuildError, match="other ecocruise code"):
        build_dataset(spec, cache_dir=tmp_path, executor="serial", progress=False)
    assert list((tmp_path / "units").glob("*.npz")) == []


def test_cache_dir_follows_the_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ECOCRUISE_CACHE", str(tmp_path / "c"))
    assert dsm.cache_dir() == tmp_path / "c" and (tmp_path / "c").is_dir()
    assert dsm.default_model_dir("paper", FORD_ESCAPE_2015) == tmp_path / "c" / "model"


# ---------------------------------------------------------------------------------------------------
# Dataset file
# ---------------------------------------------------------------------------------------------------

def test_dataset_save_load_roundtrip_and_tamper(built: tuple[GammaDataset, Path], tmp_path: Path) -> None:
    ds, _ = built
    path = ds.save(tmp_path / "d.npz")
    back = GammaDataset.load(path)
    _arrays_equal(ds, back)
    assert back.units == ds.units and back.build == ds.build and back.n_per_set_point == ds.n_per_set_point
    assert back.feature_spec == ds.feature_spec and back.created_utc == ds.created_utc
    meta = json.loads((tmp_path / "d.json").read_text())
    assert meta["n_samples"] == ds.n_samples and meta["spec_hash"] == ds.spec_hash
    with np.load(path, allow_pickle=False) as z:
        assert set(z.files) == {"X", "y", "set_point_mps", "position_m", "segment_index"}
    # A changed array is refused.
    other = dataclasses.replace(ds, y=ds.y * 2.0)
    other.save(tmp_path / "o.npz")
    (tmp_path / "o.json").write_text((tmp_path / "d.json").read_text())
    with pytest.raises(ValueError, match="checksum"):
        GammaDataset.load(tmp_path / "o.npz")
    with pytest.raises(ValueError, match="missing"):
        GammaDataset.load(tmp_path / "none.npz")
    with pytest.raises(ValueError, match=r"\.npz"):
        ds.save(tmp_path / "d.bin")


# ---------------------------------------------------------------------------------------------------
# Executors
# ---------------------------------------------------------------------------------------------------

def test_executor_arguments_are_checked(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="executor"):
        build_dataset(TINY, cache_dir=tmp_path, executor="threads", progress=False)
    with pytest.raises(ValueError, match="scheduler"):
        build_dataset(TINY, cache_dir=tmp_path, executor="dask", progress=False)
    with pytest.raises(ValueError, match="conflicts"):
        build_dataset(TINY, cache_dir=tmp_path, executor="serial", scheduler="tcp://127.0.0.1:1", progress=False)
    with pytest.raises(ValueError, match="max_workers"):
        build_dataset(TINY, cache_dir=tmp_path, max_workers=0, progress=False)


def test_missing_dask_gives_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # makes the import fail
    with pytest.raises(DaskUnavailableError, match="cluster"):
        build_dataset(TINY, cache_dir=tmp_path, scheduler="tcp://127.0.0.1:1", progress=False)


def test_local_process_pool_equals_serial(built: tuple[GammaDataset, Path], tmp_path: Path) -> None:
    ds, _ = built
    out = build_dataset(TINY, cache_dir=tmp_path, executor="local", max_workers=2, progress=False)
    assert out.build.executor == "local" and out.build.n_computed == 2
    _arrays_equal(ds, out)


def test_dask_cluster_equals_serial(built: tuple[GammaDataset, Path], dask_scheduler: str, tmp_path: Path) -> None:
    ds, _ = built
    out = build_dataset(TINY, cache_dir=tmp_path / "cache", scheduler=dask_scheduler, progress=False)
    assert out.build.executor == "dask" and out.build.n_computed == 2
    _arrays_equal(ds, out)
    # The client wrote the cache from the workers' arrays: a rerun is all hits, without the cluster.
    again = build_dataset(TINY, cache_dir=tmp_path / "cache", executor="serial", progress=False)
    assert again.build.n_cached == 2
    _arrays_equal(ds, again)


# ---------------------------------------------------------------------------------------------------
# Training and the default model
# ---------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def trained(built: tuple[GammaDataset, Path], tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    _, cache = built
    out = tmp_path_factory.mktemp("model")
    tuner, report, ds = train_tuner(TINY, TINY_FIT, out_dir=out, executor="serial", progress=False, cache_dir=cache,
                                    log=lambda m: None)
    return tuner, report, ds, out


def test_tiny_training_lowers_the_loss_and_writes_everything(trained) -> None:  # noqa: ANN001
    tuner, report, ds, out = trained
    assert ds.build.n_cached == 2, "training reuses the cached units"
    assert report.epochs_run >= 5
    assert report.train_loss[-1] < 0.7 * report.train_loss[0]
    assert report.val_loss.min() < report.val_loss[0]
    assert {"model.npz", "manifest.json", "dataset.npz", "dataset.json", "metrics.json"} <= {
        p.name for p in out.iterdir()}
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["n_samples"] == ds.n_samples
    assert metrics["test_mse"] == pytest.approx(report.metrics.mse, rel=1e-12)
    assert GammaDataset.load(out / "dataset.npz").n_samples == report.n_train + report.n_validation + report.n_test


def test_default_tuner_loads_a_given_model_dir(trained) -> None:  # noqa: ANN001
    tuner, _, ds, out = trained
    loaded = default_tuner(out, log=lambda m: pytest.fail(f"unexpected message {m}"))
    np.testing.assert_array_equal(loaded.predict(ds.X[:50]), tuner.predict(ds.X[:50]))
    assert loaded.n_preview == N_PREVIEW


def test_default_tuner_trains_once_and_retrains_a_tampered_model(trained, tmp_path: Path,  # noqa: ANN001
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    _, _, ds, _ = trained
    monkeypatch.setenv("ECOCRUISE_CACHE", str(tmp_path))
    spec = dataclasses.replace(TINY, set_points_mps=(25.0,))
    messages: list[str] = []
    first = default_tuner(log=messages.append, spec=spec, tuner_config=TINY_FIT, executor="serial", progress=False)
    assert any("training the default AT-MPC tuner" in m and "one-off" in m for m in messages)
    assert (tmp_path / "model" / "manifest.json").is_file()
    messages.clear()
    counter = _CountingDP(monkeypatch)
    second = default_tuner(log=messages.append, spec=spec, tuner_config=TINY_FIT, executor="serial", progress=False)
    assert messages == [] and counter.calls == []
    np.testing.assert_array_equal(first.predict(ds.X[:20]), second.predict(ds.X[:20]))
    # Tamper with the weights: the checksum no longer matches, the model is retrained (from the cached units).
    npz = tmp_path / "model" / "model.npz"
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF
    npz.write_bytes(bytes(data))
    third = default_tuner(log=messages.append, spec=spec, tuner_config=TINY_FIT, executor="serial", progress=False)
    assert any("unusable" in m and "retraining" in m for m in messages)
    assert counter.calls == []
    GammaTuner.load(tmp_path / "model")  # whole again
    np.testing.assert_allclose(third.predict(ds.X[:20]), first.predict(ds.X[:20]), rtol=1e-9, atol=1e-12)


def test_default_tuner_refuses_a_bad_explicit_model_dir(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="missing"):
        default_tuner(tmp_path)


def test_default_tuner_assumes_no_vehicle(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Without a model directory, a vehicle or a spec (which carries one) it has no default model to pick."""
    monkeypatch.setenv("ECOCRUISE_CACHE", str(tmp_path))
    with pytest.raises(ValueError, match="vehicle"):
        default_tuner(formulation="eco")
    assert list(tmp_path.iterdir()) == []  # nothing trained, nothing written


# ---------------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------------

def test_cli_train_json(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("ECOCRUISE_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "model"
    code = main(["train", "--json", "--set-points", "25,30", "--length-km", "12", "--epochs", "3", "--workers", "1",
                 "--out", str(out)])
    stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    payload = json.loads(stdout)
    for key in ("n_samples", "test_mse_scaled", "test_mae_scaled", "test_mse", "test_mae", "runtime_s", "model_dir",
                "epochs_run", "dataset_runtime_s", "units_cached", "units_computed"):
        assert key in payload, key
    assert payload["model_dir"] == str(out) and payload["epochs_run"] == 3
    assert payload["set_points_mps"] == [25.0, 30.0] and payload["units_computed"] == 2
    assert payload["n_samples"] > 0 and payload["test_mse"] >= 0
    # eco is the default formulation: the network learns the relative price of time.
    assert "fitting the lambda_ratio tuner" in stderr and payload["formulation"] == "eco"
    assert GammaTuner.load(out).target == "lambda_ratio"
    assert (tmp_path / "cache" / "units").is_dir()
    code = main(["train", "--json", "--formulation", "paper", "--set-points", "25", "--length-km", "12", "--epochs",
                 "3", "--workers", "1"])
    stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    paper = json.loads(stdout)
    assert paper["target"] == "gamma" and paper["model_dir"] == str(tmp_path / "cache" / "model")
    assert GammaTuner.load(tmp_path / "cache" / "model", expected_target="gamma").formulation == "paper"


def test_cli_train_rejects_bad_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--json", "--length-km", "-3"]) == 2
    assert "length_m" in capsys.readouterr().err
    assert main(["train", "--json", "--epochs", "0", "--length-km", "12"]) == 2
    assert "max_epochs" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------------
# The eco formulation: the relative price of time as the target
# ---------------------------------------------------------------------------------------------------

TINY_ECO = dataclasses.replace(TINY, formulation="eco", inverse_config=None)


@pytest.fixture(scope="module")
def built_eco(tmp_path_factory: pytest.TempPathFactory) -> tuple[GammaDataset, Path]:
    cache = tmp_path_factory.mktemp("cache-eco")
    return build_dataset(TINY_ECO, cache_dir=cache, executor="serial", progress=False), cache


def test_eco_spec_takes_the_eco_inverse_settings_and_keys_apart() -> None:
    from ecocruise.control import EcoFormulation, EcoSettings
    from ecocruise.tuning import EcoInverseConfig

    assert isinstance(TINY_ECO.formulation, EcoFormulation)
    assert isinstance(TINY_ECO.inverse_config, EcoInverseConfig)
    assert isinstance(TINY.inverse_config, InverseConfig) and TINY.formulation.name == "paper"
    with pytest.raises(ValueError, match="EcoInverseConfig"):
        DatasetSpec(formulation="eco", inverse_config=InverseConfig())
    with pytest.raises(ValueError, match="unknown MPC formulation"):
        DatasetSpec(formulation="fast")
    road = TINY.load_road()
    paper_key, eco_key = TINY.units(road)[0].key, TINY_ECO.units(road)[0].key
    assert paper_key != eco_key and TINY.spec_hash(road) != TINY_ECO.spec_hash(road)
    # The eco settings enter the key: another hull is another KKT system.
    other = dataclasses.replace(TINY_ECO, formulation=EcoFormulation(EcoSettings(n_tangents=2)))
    assert other.units(road)[0].key != eco_key


def test_eco_targets_are_recovered_lambda_ratios(built_eco: tuple[GammaDataset, Path]) -> None:
    from ecocruise.control import TUNED_LAMBDA_RATIO_RANGE
    from ecocruise.model import FORD_ESCAPE_2015
    from ecocruise.tuning import pretuned_weight

    ds, _ = built_eco
    assert ds.target == "lambda_ratio"
    road = TINY_ECO.load_road()
    p = road.n_segments
    lo, hi = TUNED_LAMBDA_RATIO_RANGE
    for v, _count in ds.n_per_set_point:
        rows = np.flatnonzero(ds.set_point_mps == v)
        pre = pretuned_weight(road, v, FORD_ESCAPE_2015, formulation="eco", dp_bounds=TINY_ECO.dp_bounds(v))
        inv = pre.inverse
        lam0 = pre.formulation.make_law(TINY_ECO.params, v, TINY_ECO.mpc_config).nominal_weight()
        expected_k = np.flatnonzero((inv.status == InverseStatus.OK) & ~inv.poor_fit & (np.arange(p) + N_PREVIEW <= p))
        np.testing.assert_array_equal(ds.segment_index[rows], expected_k)
        ratio = inv.weight[expected_k] / lam0
        np.testing.assert_allclose(ds.y[rows], np.clip(ratio / np.exp(np.mean(np.log(ratio))), lo, hi), rtol=1e-12)
        assert np.exp(np.mean(np.log(ds.y[rows]))) == pytest.approx(1.0, abs=0.02)  # the level is removed
    assert np.all((ds.y >= lo) & (ds.y <= hi))
    # The relative price does vary along the road.
    assert float(np.std(ds.y)) > 1e-3


def test_eco_dataset_roundtrip_keeps_the_target(built_eco: tuple[GammaDataset, Path], tmp_path: Path) -> None:
    ds, _ = built_eco
    path = ds.save(tmp_path / "eco.npz")
    back = GammaDataset.load(path)
    _arrays_equal(ds, back)
    assert back.target == "lambda_ratio"


def test_eco_tuner_is_kept_apart_and_refused_by_the_paper_controller(
        built_eco: tuple[GammaDataset, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from types import SimpleNamespace

    from ecocruise.control import ATMPC, EcoATMPC

    ds, _ = built_eco
    tuner, _ = dsm.fit_tuner(ds, TINY_ECO, TINY_FIT, out_dir=tmp_path / "m", log=lambda m: None)
    assert tuner.target == "lambda_ratio" and tuner.formulation == "eco"
    loaded = GammaTuner.load(tmp_path / "m", expected_target="lambda_ratio")
    assert loaded.target == "lambda_ratio"
    assert json.loads((tmp_path / "m" / "metrics.json").read_text())["formulation"] == "eco"
    with pytest.raises(ValueError, match="lambda_ratio"):
        GammaTuner.load(tmp_path / "m", expected_target="gamma")
    with pytest.raises(ValueError, match="trained to predict"):
        ATMPC(loaded, params=FORD_ESCAPE_2015)
    with pytest.raises(ValueError, match="trained to predict"):
        EcoATMPC(SimpleNamespace(n_preview=100, target="gamma", predict_one=lambda g, v: 1.0), params=FORD_ESCAPE_2015)
    EcoATMPC(loaded, params=FORD_ESCAPE_2015)
    monkeypatch.setenv("ECOCRUISE_CACHE", str(tmp_path / "cache"))
    assert dsm.default_model_dir("eco", FORD_ESCAPE_2015) != dsm.default_model_dir("paper", FORD_ESCAPE_2015)
    assert dsm.default_model_dir("eco", FORD_ESCAPE_2015).name == "model-eco"
    with pytest.raises(ValueError, match="formulation"):
        dsm.default_model_dir("fast", FORD_ESCAPE_2015)
