"""The traffic scenario grid's goals, decided from its runs (analytic cases of the criteria)."""

from __future__ import annotations

import dataclasses

import pytest

from ecocruise.evaluation import TrafficResult, TrafficRun, traffic_claims


def _run(controller: str, lead: str, **kw) -> TrafficRun:
    base = dict(road="rp1", v_ref_mps=25.0, lead=lead, controller=controller, fuel_ke_kg=1.0, time_s=1000.0,
                avg_speed_mps=24.0, saving_vs_acc_pct=0.0, arrival_ratio=1.0, min_gap_m=40.0, min_time_gap_s=1.7,
                close_distance_share=0.0, end_time_gap_s=1.7, violations=0, filter_active_s=0.0,
                max_decel_mps2=1.0, step_ms_median=0.3)
    base.update(kw)
    return TrafficRun(**base)


def _grid(**eco_kw) -> TrafficResult:
    eco = {"saving_vs_acc_pct": 2.0, "fuel_ke_kg": 0.98, "arrival_ratio": 1.002, **eco_kw}
    runs = [_run("ACC", "pi-cruise"), _run("Eco-MPC", "pi-cruise", **eco),
            _run("ACC", "cut-in", min_time_gap_s=0.8, max_decel_mps2=3.0),
            _run("Eco-MPC", "cut-in", min_time_gap_s=0.78, max_decel_mps2=1.2)]
    return TrafficResult(runs=tuple(runs), t_gap_s=1.5, vehicle="car")


def _claims(grid: TrafficResult, quick: bool = False) -> dict:
    return {c.key: c for c in traffic_claims(grid, quick=quick)}


def test_a_clean_grid_holds_every_goal():
    c = _claims(_grid())
    assert all(c[k].held is True for k in ("traffic_safe", "traffic_gap", "traffic_saving", "traffic_step"))
    assert c["traffic_saving"].value == pytest.approx(2.0)
    assert all(claim.decided_by for claim in c.values())


@pytest.mark.parametrize(("change", "key"), [
    (dict(violations=1), "traffic_safe"),
    (dict(min_time_gap_s=0.95), "traffic_gap"),
    (dict(close_distance_share=0.06), "traffic_gap"),
    (dict(arrival_ratio=1.02), "traffic_saving"),        # a saving bought by arriving 2 % later does not count
    (dict(saving_vs_acc_pct=-0.1), "traffic_saving"),
    (dict(step_ms_median=1.2), "traffic_step"),
])
def test_each_goal_fails_on_its_own_criterion(change, key):
    c = _claims(_grid(**change))
    assert c[key].held is False
    assert all(claim.held is True for k, claim in c.items() if k != key)


def test_a_cut_in_that_brakes_too_hard_or_does_not_recover_fails_safety():
    for change in (dict(max_decel_mps2=3.3), dict(end_time_gap_s=1.2)):
        grid = _grid()
        runs = list(grid.runs)
        runs[3] = dataclasses.replace(runs[3], **change)
        assert _claims(dataclasses.replace(grid, runs=tuple(runs)))["traffic_safe"].held is False


def test_a_quick_run_decides_only_the_step():
    c = _claims(_grid(), quick=True)
    assert c["traffic_step"].held is True
    assert all(c[k].held is None and c[k].not_decided for k in ("traffic_safe", "traffic_gap", "traffic_saving"))


def _limit(controller: str, **kw):
    from ecocruise.evaluation import LimitRun

    base = dict(road="rp1+limits", v_ref_mps=25.0, controller=controller, fuel_ke_kg=1.0, avg_speed_mps=24.0,
                saving_vs_pi_line_pct=float("nan"), pi_line_extrapolated=False, max_excess_mps=0.7, violations=0,
                filter_active_s=0.0, step_ms_median=0.2, set_speed_avg_mps=24.05)
    base.update(kw)
    return LimitRun(**base)


def test_limit_claims_fail_on_a_violation_or_a_loss_to_the_pi_line():
    from ecocruise.evaluation import limits_claims

    ok = (_limit("PI@25"), _limit("Eco-MPC", saving_vs_pi_line_pct=1.5))
    c = {x.key: x for x in limits_claims(ok)}
    assert c["limits_respected"].held is True and c["limits_saving"].held is True
    c = {x.key: x for x in limits_claims((_limit("PI@25", violations=2, max_excess_mps=1.3), ok[1]))}
    assert c["limits_respected"].held is False and c["limits_saving"].held is True
    c = {x.key: x for x in limits_claims((ok[0], _limit("Eco-MPC", saving_vs_pi_line_pct=-0.2)))}
    assert c["limits_saving"].held is False
    assert c["limits_holds_speed"].held is True  # 0.05 m/s below the capped set speed's average
    c = {x.key: x for x in limits_claims((ok[0], _limit("Eco-MPC", saving_vs_pi_line_pct=1.0, avg_speed_mps=23.9)))}
    assert c["limits_holds_speed"].held is False and c["limits_saving"].held is True


def test_the_limit_layout():
    import numpy as np

    from ecocruise.evaluation import limit_layout
    from ecocruise.model import Road

    road = limit_layout(Road("r", 30.0, np.zeros(1200)), 25.0)
    cap = road.speed_limit_mps
    assert cap[0] == 26.0 and cap[-1] == 26.0
    assert np.count_nonzero(np.isclose(cap, 26.0 - 20 / 3.6)) == 100  # 3 km at 20 km/h lower, from 9 km
    assert cap[300] == pytest.approx(26.0 - 20 / 3.6) and cap[299] == 26.0
    assert np.count_nonzero(np.isclose(cap, 26.0 - 10 / 3.6)) == round(2000 / 30)
