"""The second built-in vehicle through the whole paper pipeline (heavy: behind the ``slow`` marker)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from ecocruise.evaluation import ReproduceConfig, paper_cases, reproduce
from ecocruise.model import builtin_vehicle, load_road

I70 = Path(__file__).resolve().parents[2] / "shared" / "roads" / "i70_golden_to_vail.csv"


@pytest.mark.slow
@pytest.mark.skipif(not I70.is_file(), reason="../shared/roads is absent (a user's clone)")
def test_second_vehicle_completes_the_full_reproduce(tmp_path):
    """rp1, rp2, arp and the I-70 climb (its first 40 km, up the Front Range) on the crossover (a measured map).

    As ``ecocruise reproduce --vehicle crossover-1p4t`` does: the vehicle's networks come from the user's cache
    (``$ECOCRUISE_CACHE``), trained there on first use.
    """
    suv = builtin_vehicle("crossover-1p4t")
    cfg = dataclasses.replace(ReproduceConfig.full(), vehicle=suv)
    climb = load_road(I70).segment(0.0, 40_000.0, name="i70_climb")
    res = reproduce(tmp_path / "out", roads=[*paper_cases(), (climb, 25.0)], config=cfg, progress=False)
    assert res.config.vehicle == suv
    assert {ex.road.name for ex in res.roads} == {"rp1", "rp2", "arp", "i70_climb"}
    rows = res.rows()
    assert not [r for r in rows if r["error"]], "every run completes"
    kinds = {(r["road"], r["v_ref_mps"]): set() for r in rows}
    for r in rows:
        assert math.isfinite(r["fuel_ke_kg"]) and r["fuel_ke_kg"] > 0 and math.isfinite(r["avg_speed_mps"])
        kinds[(r["road"], r["v_ref_mps"])].add(r["controller"])
    for case, ctrls in kinds.items():  # every controller of both formulations ran on every case
        assert {"PI", "DP", "PT-MPC", "AT-MPC", "Eco-MPC", "PT-Eco-MPC", "AT-Eco-MPC"} <= ctrls, case
    assert {n.formulation for n in res.networks.values()} == {"paper", "eco"}
    assert all("crossover-1p4t" in n.model_dir for n in res.networks.values())
    # A cruise control holds the set speed on average: an eco run with the feedback more than 0.1 m/s off Vref
    # is a defect, on every road and set point.
    eco = [r for r in rows if r["controller"] in ("Eco-MPC", "PT-Eco-MPC", "AT-Eco-MPC")]
    assert len(eco) == 3 * len(kinds)
    off = [(r["road"], r["v_ref_mps"], r["controller"], round(r["avg_speed_mps"] - r["v_ref_mps"], 3)) for r in eco
           if abs(r["avg_speed_mps"] - r["v_ref_mps"]) > 0.1]
    assert not off, off
    assert "<b>Vehicle:</b> Compact crossover, 1.4 L turbo" in (tmp_path / "out" / "report.html").read_text()
