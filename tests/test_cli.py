"""The `ecocruise` command: one JSON object under --json, one-line errors with exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ecocruise import __version__
from ecocruise.cli import main

SHARED_ROADS = Path(__file__).resolve().parents[2] / "shared" / "roads"


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_roads_json_lists_builtins(capsys):
    code, out, _ = run(capsys, "roads", "--json")
    assert code == 0
    payload = json.loads(out)
    names = {r["name"] for r in payload["roads"]}
    assert {"trp", "rp1", "rp2", "arp", "flat"} <= names
    trp = next(r for r in payload["roads"] if r["name"] == "trp")
    assert trp["length_m"] == pytest.approx(270_000.0)


def test_road_json_is_one_object(capsys, tmp_path):
    png = tmp_path / "arp.png"
    code, out, _ = run(capsys, "road", "arp", "--json", "--plot", str(png))
    assert code == 0
    assert out.count("\n") == 1
    payload = json.loads(out)
    assert payload["length_m"] == pytest.approx(20_040.0, abs=60.0)
    assert -0.051 < payload["grade_min"] < 0 < payload["grade_max"] < 0.051
    assert payload["elevation_gain_m"] > 0
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.skipif(not SHARED_ROADS.is_dir(), reason="../shared/roads is absent (a user's clone)")
def test_road_i70_figures(capsys):
    code, out, _ = run(capsys, "road", str(SHARED_ROADS / "i70_golden_to_vail.csv"), "--json")
    assert code == 0
    payload = json.loads(out)
    assert payload["length_m"] == pytest.approx(139_700.0, rel=0.005)
    assert -0.085 < payload["grade_min"] < -0.05 and 0.05 < payload["grade_max"] < 0.085


@pytest.mark.parametrize("content,fragment", [
    ("distance_m,elevation_m\n0,1\n30,abc\n", "abc"),
    ("a,b\n0,1\n30,2\n", "distance_m"),
    ("distance_m,grade_percent\n0,1\n", "two"),
])
def test_malformed_csv_one_line_exit_2(capsys, tmp_path, content, fragment):
    bad = tmp_path / "bad.csv"
    bad.write_text(content)
    code, out, err = run(capsys, "road", str(bad), "--json")
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("ecocruise: error:")
    assert "bad.csv" in err and fragment in err


def test_missing_file_and_unknown_road(capsys, tmp_path):
    code, _, err = run(capsys, "road", str(tmp_path / "nope.csv"))
    assert code == 2 and "nope.csv" in err and err.count("\n") == 1
    code, _, err = run(capsys, "road", "atlantis")
    assert code == 2 and "atlantis" in err


def test_usage_error_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["road"])
    assert exc.value.code == 2
    assert capsys.readouterr().err.count("\n") == 1
