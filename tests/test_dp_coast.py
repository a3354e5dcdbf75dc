"""The DP's driveline modes: in-gear cut, neutral and drive, brute-forced on tiny roads for every coast model."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ecocruise.model import (
    FORD_ESCAPE_2015,
    IDEAL_COAST,
    DriveMode,
    Road,
    cut_torque_6th_nm,
    least_fuel_rate_kg_h,
    neutral_available,
    neutral_fuel_rate_kg_h,
    reengage_fuel_kg,
    stage_fuel_kg,
    step_speed,
    synthetic_road,
    torque_for_step_nm,
)
from ecocruise.optimal import DPBounds, DPGrid, solve_dp
from ecocruise.optimal import _dp as dp

HONEST = FORD_ESCAPE_2015
NO_NEUTRAL = dataclasses.replace(HONEST, powertrain=dataclasses.replace(HONEST.powertrain, neutral_coasting=False))
IDEAL = dataclasses.replace(HONEST, coast_model=IDEAL_COAST)
VEHICLES = {"honest": HONEST, "no_neutral": NO_NEUTRAL, "ideal": IDEAL}
VI = 25.0
DS = 30.0


def _fuel(v: np.ndarray, t: np.ndarray, params) -> np.ndarray:  # noqa: ANN001
    """Stage fuel [kg] of grid moves from the vehicle module alone: the least fuel over the modes at T <= 0,
    eq. 2 in top gear above (the tiny roads never need a lower gear)."""
    least = DS * least_fuel_rate_kg_h(v, t, params)[0] / (3600.0 * v)
    return np.where(t <= 0.0, least, stage_fuel_kg(v, np.maximum(t, 1e-300), params, DS))


def _coast_moves(params) -> list[tuple[int, object]]:  # noqa: ANN001
    """(mode, torque of a start speed) of every coast move the vehicle offers."""
    moves = [(int(DriveMode.CUT), lambda v: cut_torque_6th_nm(v, params))]
    if neutral_available(params):
        moves.append((int(DriveMode.NEUTRAL), lambda v: np.zeros(np.shape(v))))
    return moves


def _enumerate(road: Road, bounds: DPBounds, v_step: float, params, per_step: bool = True):  # noqa: ANN001
    """Every sequence of moves (a grid node, or a coast move landing between nodes) from ``Vi``, in continuous
    speed, the driveline engaged at the start; a move in gear after one in neutral pays the re-engagement
    :func:`reengage_fuel_kg` at its start speed. Returns the least fuel [kg] meeting the bounds."""
    nodes, i0 = dp._speed_grid(bounds, v_step)
    lo, hi = bounds.final_speed_range_mps
    v = np.array([nodes[i0]])
    fuel = np.zeros(1)
    time = np.zeros(1)
    ok_avg = np.ones(1, dtype=bool)
    opened = np.zeros(1, dtype=bool)
    n = road.n_segments
    for k in range(n):
        g = road.grade[k]
        vs, fs, os_ = [], [], []
        r = np.where(opened, reengage_fuel_kg(v, params), 0.0)
        # Grid moves: every node, the torque from the dynamics.
        t = torque_for_step_nm(v[:, None], nodes[None, :], g, params, DS)
        okg = (t >= bounds.torque_min_nm - 1e-9) & (t <= 400.0)
        vv = np.broadcast_to(nodes[None, :], t.shape)
        neu = least_fuel_rate_kg_h(np.broadcast_to(v[:, None], t.shape), t, params)[1] == DriveMode.NEUTRAL
        ff = np.where(okg, _fuel(np.broadcast_to(v[:, None], t.shape), t, params), np.inf)
        vs.append(vv)
        fs.append(np.where(neu, ff, ff + r[:, None]))
        os_.append(neu)
        for mode, torque in _coast_moves(params):
            t6 = torque(v)
            vc = step_speed(v, t6, g, params, DS)
            okc = (vc >= nodes[0] - 1e-9) & (vc <= nodes[-1] + 1e-9) & (t6 >= bounds.torque_min_nm)
            fc = np.zeros(v.size) if mode == DriveMode.CUT else DS * neutral_fuel_rate_kg_h(params) / (3600.0 * v)
            if mode == DriveMode.CUT:
                fc = fc + r
            vs.append(vc[:, None])
            fs.append(np.where(okc, fc, np.inf)[:, None])
            os_.append(np.full((v.size, 1), mode == DriveMode.NEUTRAL))
        vnew = np.concatenate(vs, axis=1)
        onew = np.concatenate(os_, axis=1)
        fnew = fuel[:, None] + np.concatenate(fs, axis=1)
        tnew = np.broadcast_to((time + DS / v)[:, None], vnew.shape)
        avg = DS * (k + 1) / tnew
        oknew = np.broadcast_to(ok_avg[:, None], vnew.shape).copy()
        if per_step:
            oknew &= (avg >= bounds.v_avg_min_mps - 1e-12) & (avg <= bounds.v_avg_max_mps + 1e-12)
        keep = np.isfinite(fnew) & oknew
        v, fuel, time, ok_avg, opened = vnew[keep], fnew[keep], tnew[keep], oknew[keep], onew[keep]
    avg = DS * n / time
    final = (v >= lo - 1e-9) & (v <= hi + 1e-9) & (avg >= bounds.v_avg_target_mps - 1e-12) \
        & (avg <= bounds.v_avg_max_mps + 1e-12)
    return float(np.min(np.where(final, fuel, np.inf)))


def _exact_landing_road(params, v_step: float, grades: tuple[float, ...]) -> Road:  # noqa: ANN001
    """A road whose first grade lands the neutral (0 Nm) coast from ``Vi`` exactly one node below ``Vi``."""
    p = params
    phi = (v_step * VI / DS - p.alpha2 - p.alpha3 * VI - p.alpha4 * VI * VI) / p.alpha1
    return Road("tiny", DS, np.array((phi, *grades)))


#: The node step that makes the in-gear cut from Vi land exactly two nodes below the neutral coast.
V_STEP_EXACT = float(DS * HONEST.alpha0 * -cut_torque_6th_nm(VI, HONEST) / VI / 2.0)


def _bounds(v_final_min: float | None, target: float = VI - 1.0) -> DPBounds:
    """Tiny bounds; the default average-speed target is out of reach of the speed band (inactive)."""
    return DPBounds(v_min_mps=VI - 6 * V_STEP_EXACT, v_max_mps=VI + 3 * V_STEP_EXACT, v_avg_min_mps=VI - 1.5,
                    v_avg_max_mps=VI + 5.0, torque_min_nm=-250.0, torque_max_nm=None, v_init_mps=VI,
                    v_avg_target_mps=target, v_final_min_mps=v_final_min)


@pytest.mark.parametrize("method", ["lagrange", "exact"])
@pytest.mark.parametrize("vehicle", list(VEHICLES))
@pytest.mark.parametrize("second_grade, v_final_min", [(-0.01, None), (0.0, VI - 2 * V_STEP_EXACT),
                                                       (0.02, VI - 4 * V_STEP_EXACT), (-0.03, VI)])
def test_dp_equals_brute_force_over_every_mode(method, vehicle, second_grade, v_final_min):
    """Two stages where the DP's interpolated coast values are exact: the first stage's coasts land on nodes,
    the second's on the terminal value (zero inside the terminal range). The DP's fuel is the least of every
    sequence of grid and coast moves, for every coast model."""
    params = VEHICLES[vehicle]
    road = _exact_landing_road(params, V_STEP_EXACT, (second_grade,))
    bounds = _bounds(v_final_min)
    best = _enumerate(road, bounds, V_STEP_EXACT, params)
    sol = solve_dp(road, VI, params, bounds=bounds, method=method,
                   grid=DPGrid(v_step_mps=V_STEP_EXACT, tau_step_s=0.01))
    assert sol.fuel_kg == pytest.approx(best, rel=1e-9, abs=1e-15)
    _check_modes(sol, road, params)


@pytest.mark.parametrize("vehicle", list(VEHICLES))
@pytest.mark.parametrize("target", [VI - 1.0, VI - 0.05])
def test_dp_is_a_feasible_move_sequence_on_four_stages(vehicle, target):
    """Four stages: later coasts land between nodes, where the DP's values are interpolated. Its path is one of
    the enumerated sequences (never below their optimum) and close to the optimum."""
    params = VEHICLES[vehicle]
    road = _exact_landing_road(params, V_STEP_EXACT, (-0.02, 0.01, -0.01))
    bounds = _bounds(VI - 3 * V_STEP_EXACT, target)
    best = _enumerate(road, bounds, V_STEP_EXACT, params)
    for method in ("lagrange", "exact"):
        sol = solve_dp(road, VI, params, bounds=bounds, method=method,
                       grid=DPGrid(v_step_mps=V_STEP_EXACT, tau_step_s=0.01))
        assert best - 1e-12 <= sol.fuel_kg <= best * 1.02 + 1e-12
        _check_modes(sol, road, params)


def _check_modes(sol, road: Road, params) -> None:  # noqa: ANN001
    """The modes match the torques and the fuel; coasts land where their physics says."""
    v, t, m = sol.v_mps[:-1], sol.torque_nm, sol.modes
    assert m.dtype == np.int8 and m.shape == t.shape
    assert set(np.unique(m)) <= {int(DriveMode.DRIVE), int(DriveMode.CUT), int(DriveMode.NEUTRAL)}
    np.testing.assert_allclose(step_speed(v, t, road.grade, params, road.ds_m), sol.v_mps[1:], atol=1e-9)
    cut = cut_torque_6th_nm(v, params)
    # The stage that leaves neutral in gear carries the re-engagement cost; the rest is the mode's own fuel.
    reeng = np.zeros(m.size, dtype=bool)
    reeng[1:] = (m[:-1] == DriveMode.NEUTRAL) & (m[1:] != DriveMode.NEUTRAL)
    own = sol.stage_fuel_kg - np.where(reeng, reengage_fuel_kg(v, params), 0.0)
    assert np.all(t[m == DriveMode.CUT] <= cut[m == DriveMode.CUT] + 1e-9)
    np.testing.assert_allclose(own[m == DriveMode.CUT], 0.0, atol=1e-15)
    assert np.all(t[m == DriveMode.NEUTRAL] <= 0.0)
    neutral = m == DriveMode.NEUTRAL
    np.testing.assert_allclose(sol.stage_fuel_kg[neutral],
                               road.ds_m * neutral_fuel_rate_kg_h(params) / (3600.0 * v[neutral]), rtol=1e-15)
    drive = m == DriveMode.DRIVE
    assert np.all(t[drive] > cut[drive])
    np.testing.assert_array_equal(sol.coasting, m != DriveMode.DRIVE)
    # Every stage but a neutral coast at exactly 0 Nm bills the mode least_fuel_rate_kg_h chooses.
    chosen = least_fuel_rate_kg_h(v, t, params)[1]
    coast_n = neutral & (t == 0.0)
    np.testing.assert_array_equal(m[~coast_n], chosen[~coast_n])
    if not neutral_available(params):
        assert not np.any(neutral)


@pytest.mark.parametrize("vehicle", list(VEHICLES))
def test_coast_moves_land_where_their_physics_says(vehicle):
    """A cut coast lands at step_speed(v, T6_cut(v), grade), a neutral one at step_speed(v, 0, grade)."""
    params = VEHICLES[vehicle]
    x = np.arange(40) * DS
    road = Road("rolling", DS, 0.03 * np.sin(2 * np.pi * x / 600.0))
    bounds = DPBounds.around(25.0)
    tr = dp._build_transitions(road, params, bounds, DPGrid(v_step_mps=0.2))
    modes = tr.coast_modes
    assert modes == ((int(DriveMode.CUT), int(DriveMode.NEUTRAL)) if vehicle == "honest" else (int(DriveMode.CUT),))
    for c, mode in enumerate(modes):
        t6 = cut_torque_6th_nm(tr.v, params) if mode == DriveMode.CUT else np.zeros(tr.n_v)
        if vehicle == "ideal":
            assert np.all(t6 == 0.0)
        np.testing.assert_array_equal(tr.coast_v[c], step_speed(tr.v[None, :], t6[None, :], road.grade[:, None],
                                                               params, DS))
        ok = tr.coast_j[c] >= 0
        assert ok.any()
        land = tr.v[tr.coast_j[c]] + tr.coast_w[c] * tr.v_step
        np.testing.assert_allclose(land[ok], tr.coast_v[c][ok], atol=1e-9)
        expect = 0.0 if mode == DriveMode.CUT else DS * neutral_fuel_rate_kg_h(params) / (3600.0 * tr.v)
        np.testing.assert_allclose(tr.coast_fuel[c], expect, rtol=1e-15)
    # Off the grid (the forward passes) the same physics at the continuous speed.
    vq = np.array([24.03, 25.17])
    for c, mode in enumerate(modes):
        vc, _, _, _, fc = tr.coast_landing(5, vq, c)
        t6 = cut_torque_6th_nm(vq, params) if mode == DriveMode.CUT else 0.0
        np.testing.assert_array_equal(vc, step_speed(vq, t6, road.grade[5], params, DS))


@pytest.fixture(scope="module")
def rp1_piece() -> Road:
    return synthetic_road("rp1").segment(0.0, 6000.0)


@pytest.mark.parametrize("method", ["lagrange", "exact"])
def test_modes_on_rp1_piece(rp1_piece, method):
    """On a real hill the honest optimum coasts in neutral (at 30 m/s idling beats the engine's drag there); without
    neutral it never gets NEUTRAL (on this hill it does not lift off at all); the ideal one coasts only at 0 Nm in
    CUT. Each costs what its modes say."""
    sols = {name: solve_dp(rp1_piece, 30.0, params, method=method) for name, params in VEHICLES.items()}
    for name, sol in sols.items():
        _check_modes(sol, rp1_piece, VEHICLES[name])
    honest, no_neutral, ideal = sols["honest"], sols["no_neutral"], sols["ideal"]
    assert np.any(honest.modes == DriveMode.NEUTRAL)
    assert not np.any(no_neutral.modes == DriveMode.NEUTRAL)
    assert np.all(ideal.torque_nm[ideal.modes == DriveMode.CUT] <= 0.0)
    assert not np.any(ideal.modes == DriveMode.NEUTRAL)
    # Free coasting is a relaxation of the honest physics, and neutral an extra option of the driveline.
    assert ideal.fuel_kg < honest.fuel_kg <= no_neutral.fuel_kg * (1 + 1e-3)


@pytest.mark.parametrize("vehicle_name", ["crossover-1p4t", "paper-escape"])
@pytest.mark.parametrize("v0", [22.0, 27.0])
def test_reengage_fuel_matches_the_plant(vehicle_name, v0):
    """reengage_fuel_kg is the plant's extra fuel over idling while it re-engages after a neutral glide (one
    NEUTRAL segment, then DRIVE on a flat road), within 15 %."""
    from ecocruise.model import builtin_vehicle
    from ecocruise.plant import Plant, PlantParams

    params = builtin_vehicle(vehicle_name)
    pt = params.powertrain
    plant = Plant(Road("flat", DS, np.zeros(40)), PlantParams(vehicle=params), v0_mps=v0)
    plant.advance(0.0, 300.0, DriveMode.NEUTRAL)  # long enough for the engine to settle at idle
    v_start = plant.state.v_mps
    fuel = t_re = 0.0
    for _ in range(400):
        seg = plant.advance(0.0, 0.05, DriveMode.DRIVE)
        if seg.neutral_time_s <= 0.0:
            break
        fuel += seg.fuel_kg
        t_re += seg.neutral_time_s
    assert t_re == pytest.approx(pt.neutral_reengage_s, rel=1e-6)
    extra = fuel - pt.idle_fuel_kg_h * t_re / 3600.0
    r = float(reengage_fuel_kg(v_start, params))
    assert r > 0.0
    assert r == pytest.approx(extra, rel=0.15)


def test_reengage_fuel_is_zero_without_neutral():
    v = np.array([15.0, 25.0, 35.0])
    np.testing.assert_array_equal(reengage_fuel_kg(v, NO_NEUTRAL), 0.0)
    np.testing.assert_array_equal(reengage_fuel_kg(v, IDEAL), 0.0)


@pytest.mark.parametrize("method", ["lagrange", "exact"])
def test_long_glide_pays_one_reengagement(method):
    """A descent glided in neutral over several stages, then a flat in gear: the fuel is the sum of the modes'
    own fuel plus one R at the stage that re-engages."""
    road = Road("dip", DS, np.array([0.0] * 5 + [-0.025] * 6 + [0.0] * 10))
    sol = solve_dp(road, VI, HONEST, method=method)
    m = sol.modes
    reeng = np.flatnonzero((m[:-1] == DriveMode.NEUTRAL) & (m[1:] != DriveMode.NEUTRAL)) + 1
    assert np.sum(m == DriveMode.NEUTRAL) >= 3
    assert reeng.size == 1
    k = int(reeng[0])
    assert np.all(m[k - 3:k] == DriveMode.NEUTRAL)
    _check_modes(sol, road, HONEST)
    v, t = sol.v_mps[:-1], sol.torque_nm
    own = np.where(m == DriveMode.NEUTRAL, DS * neutral_fuel_rate_kg_h(HONEST) / (3600.0 * v),
                   _fuel(v, t, HONEST))
    assert sol.fuel_kg == pytest.approx(own.sum() + float(reengage_fuel_kg(v[k], HONEST)), rel=1e-9)
