"""Coasting on the command line: bad coasting fields of a vehicle file, ``--coast-model`` and its record."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ecocruise.cli import main
from ecocruise.model import builtin_vehicle, cut_torque_6th_nm, vehicle_to_toml


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def hills_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4 km stretch of rp1 as a grade CSV (a DP on it takes a tenth of a second)."""
    from ecocruise.model import synthetic_road, write_csv_road

    path = tmp_path_factory.mktemp("roads") / "hills.csv"
    write_csv_road(synthetic_road("rp1").segment(12_000, 16_000, name="hills"), path)
    return path


PAPER_TEXT = vehicle_to_toml(builtin_vehicle("paper-escape"))

#: (id, the edit of the paper's file, the field the message names, a fragment of the problem)
BAD_COASTING = [
    ("idle-zero", ("idle_fuel_kg_h = 0.5", "idle_fuel_kg_h = 0.0"), "powertrain.coasting.idle_fuel_kg_h",
     "finite positive"),
    ("idle-negative", ("idle_fuel_kg_h = 0.5", "idle_fuel_kg_h = -1"), "powertrain.coasting.idle_fuel_kg_h",
     "finite positive"),
    ("idle-nan", ("idle_fuel_kg_h = 0.5", "idle_fuel_kg_h = nan"), "powertrain.coasting.idle_fuel_kg_h", "nan"),
    ("idle-string", ("idle_fuel_kg_h = 0.5", 'idle_fuel_kg_h = "half"'), "powertrain.coasting.idle_fuel_kg_h",
     "must be a number"),
    ("neutral-not-bool", ("neutral_coasting = true", 'neutral_coasting = "true"'),
     "powertrain.coasting.neutral_coasting", "must be a boolean"),
    ("reengage-with-neutral-forbidden", ("neutral_coasting = true", "neutral_coasting = false"),
     "powertrain.coasting.neutral_reengage_s", "neutral_coasting = false forbids neutral coasting"),
    ("reengage-negative", ("neutral_reengage_s = 0.5", "neutral_reengage_s = -0.5"),
     "powertrain.coasting.neutral_reengage_s", "finite positive"),
]


@pytest.mark.parametrize("edit, field, problem", [b[1:] for b in BAD_COASTING], ids=[b[0] for b in BAD_COASTING])
def test_a_bad_coasting_field_is_one_error_line_exit_2(capsys, tmp_path, edit, field, problem):  # noqa: ANN001
    old, new = edit
    assert PAPER_TEXT.count(old) == 1
    bad = tmp_path / "coaster.toml"
    bad.write_text(PAPER_TEXT.replace(old, new), encoding="utf-8")
    for argv in (("vehicle", str(bad)), ("dp", "--road", "rp1", "--v-ref", "25", "--vehicle", str(bad)),
                 ("simulate", "--road", "rp1", "--v-ref", "25", "--controller", "pi", "--vehicle", str(bad))):
        for json_flag in ((), ("--json",)):
            code, out, err = run(capsys, *argv, *json_flag)
            assert code == 2 and out == "" and err.count("\n") == 1, (argv, err)
            assert err.startswith(f"ecocruise: error: {bad}: {field}: "), err
            assert problem in err, err


def test_a_version_1_file_runs_with_neutral_forbidden(capsys, tmp_path):
    i = PAPER_TEXT.index("# Coasting:")
    j = PAPER_TEXT.index("\n\n", i)
    v1 = tmp_path / "old.toml"
    v1.write_text((PAPER_TEXT[:i] + PAPER_TEXT[j + 2:]).replace("version = 2", "version = 1"), encoding="utf-8")
    code, out, err = run(capsys, "vehicle", str(v1), "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["neutral_coasting"] is False and d["neutral_available"] is False
    assert d["idle_fuel_kg_h"] == pytest.approx(0.361, abs=1e-3)  # the polynomial's own rate at idle
    assert d["key"].startswith("custom-")  # not the built-in: its coasting differs
    code, _, err = run(capsys, "vehicle", str(tmp_path / "missing.toml"), "--json")
    assert code == 2 and "no such file" in err


def test_vehicle_shows_the_coast_model_and_the_cut_torque(capsys):
    for model in ("honest", "ideal"):
        code, out, err = run(capsys, "vehicle", "paper-escape", "--coast-model", model, "--json")
        assert code == 0, err
        d = json.loads(out)
        assert d["coast_model"] == model
        assert d["key"] == ("paper-escape" if model == "honest" else "paper-escape-ideal-coast")
        veh = builtin_vehicle("paper-escape")
        if model == "ideal":
            import dataclasses

            from ecocruise.model import IDEAL_COAST

            veh = dataclasses.replace(veh, coast_model=IDEAL_COAST)
        assert [c["cut_torque_nm"] for c in d["coast"]] == [float(cut_torque_6th_nm(v, veh)) for v in (20, 25, 30)]
    code, out, _ = run(capsys, "vehicle", "crossover-1p4t", "--no-checks")
    assert code == 0
    assert "coasting (honest coast model): idle fuel 0.310 kg/h" in out
    assert "30.0 m/s: cut torque" in out and "in neutral" in out
    code, out, _ = run(capsys, "vehicles", "--coast-model", "ideal", "--json")
    assert code == 0 and {r["coast_model"] for r in json.loads(out)["vehicles"]} == {"ideal"}


def test_coast_model_reaches_the_vehicle_of_a_command(capsys, hills_csv, monkeypatch):
    fuel = {}
    for model in ("honest", "ideal"):
        code, out, err = run(capsys, "dp", "--road", str(hills_csv), "--v-ref", "25", "--coast-model", model,
                             "--json")
        assert code == 0, err
        d = json.loads(out)
        assert d["coast_model"] == model and d["vehicle"].startswith("2015")
        fuel[model] = d["fuel_kg"]
    # The ideal model's free coast burns nothing below zero torque and has no engine braking: less fuel.
    assert fuel["ideal"] < fuel["honest"]
    # The loaded vehicle itself carries the model (what every command computes with).
    seen = {}

    def fake_solve_dp(road, v_ref, veh, **kwargs):  # noqa: ANN001, ANN003, ANN202
        seen["coast_model"] = veh.coast_model.name
        raise RuntimeError("stop here")

    monkeypatch.setattr("ecocruise.optimal.solve_dp", fake_solve_dp)  # the command imports it from the face
    code, _, err = run(capsys, "dp", "--road", str(hills_csv), "--v-ref", "25", "--vehicle", "crossover-1p4t",
                       "--coast-model", "ideal")
    assert code == 1 and "stop here" in err and seen == {"coast_model": "ideal"}
    with pytest.raises(SystemExit) as exc:  # argparse's own errors
        main(["dp", "--road", str(hills_csv), "--v-ref", "25", "--coast-model", "free"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1 and "invalid choice" in err
