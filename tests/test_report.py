"""Report helpers: strict JSON, CSV tables, the mpg <-> L/100 km axis, the network figure."""

from __future__ import annotations

import csv
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from ecocruise.evaluation import _report as report
from ecocruise.model import l_per_100km, mpg_us


def test_jsonable_makes_strict_json():
    obj = {"a": np.float64(1.5), "b": math.nan, "c": [np.int32(3), np.inf], "d": np.array([1.0, np.nan]),
           "e": (np.bool_(True), None), 1: "x"}
    out = report.jsonable(obj)
    assert out == {"a": 1.5, "b": None, "c": [3, None], "d": [1.0, None], "e": [True, None], "1": "x"}
    assert type(out["c"][0]) is int and type(out["e"][0]) is bool
    json.dumps(out, allow_nan=False)  # would raise on NaN


def test_write_json_is_strict_and_atomic(tmp_path):
    p = report.write_json(tmp_path / "sub" / "r.json", {"x": math.nan, "y": [np.float32(2.0)]})
    text = p.read_text()
    assert "NaN" not in text and json.loads(text) == {"x": None, "y": [2.0]}
    assert [f.name for f in p.parent.iterdir()] == ["r.json"]


def test_write_table_csv_round_trip(tmp_path):
    rows = [{"name": "PI", "v": 1.0 / 3.0, "flag": True, "n": 2, "missing": None},
            {"name": "DP", "v": math.nan, "flag": False, "n": 0}]
    p = report.write_table_csv(tmp_path / "t.csv", rows, ("name", "v", "flag", "n", "missing"))
    with p.open(newline="") as fh:
        back = list(csv.DictReader(fh))
    assert back[0] == {"name": "PI", "v": repr(1.0 / 3.0), "flag": "true", "n": "2", "missing": ""}
    assert float(back[0]["v"]) == 1.0 / 3.0  # full precision
    assert back[1]["v"] == "" and back[1]["flag"] == "false" and back[1]["missing"] == ""


def test_l100km_axis_constant_matches_units():
    fuel, dist = 0.8, 17_000.0
    assert l_per_100km(fuel, dist) * mpg_us(fuel, dist) == pytest.approx(report._L100_TIMES_MPG, rel=1e-12)
    assert report._L100_TIMES_MPG == pytest.approx(235.2146, abs=1e-4)


def _fake_network(with_test_rows: bool):
    rep = SimpleNamespace(train_loss=np.array([0.1, 0.05, 0.04]), val_loss=np.array([0.12, 0.06, 0.07]),
                          best_epoch=2)
    tuner = SimpleNamespace(metrics=SimpleNamespace(mse_scaled=1e-3, mae_scaled=2e-2))
    a = np.linspace(0.0, 0.004, 50) if with_test_rows else None
    return SimpleNamespace(report=rep, tuner=tuner, test_actual=a, test_predicted=None if a is None else a * 1.1)


@pytest.mark.parametrize("with_test_rows", [True, False])
def test_plot_network_writes_a_png(tmp_path, with_test_rows):
    p = report.plot_network(_fake_network(with_test_rows), tmp_path / "n.png")
    assert p.read_bytes()[:4] == b"\x89PNG" and p.stat().st_size > 5_000
