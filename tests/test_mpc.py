"""Tests of the linear MPC (paper section 3, eqs. 5-6)."""

from __future__ import annotations

import functools
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecocruise.control import LinearMPC, MPCConfig
from ecocruise.model import FORD_ESCAPE_2015, LinearModel, equilibrium_torque_nm, synthetic_road

quadprog = pytest.importorskip("quadprog")

N = 60


@functools.cache
def shared_mpc(v_ref_mps: float = 30.0) -> LinearMPC:
    """One controller per set point for the read-only tests (its DAQP workspace warm-starts across them)."""
    return LinearMPC(FORD_ESCAPE_2015, v_ref_mps)


@functools.cache
def rp1_grade() -> np.ndarray:
    return synthetic_road("rp1").grade


# ---------------------------------------------------------------------------------------------------
# An independent solve of the LMPC: speeds by simulation, torques in Nm, explicit slacks, quadprog
# ---------------------------------------------------------------------------------------------------

def reference_lmpc(lm: LinearModel, v1: float, grade: np.ndarray, gamma: float, v_ref: float, cfg: MPCConfig,
                   scale: float = 40.0) -> tuple[np.ndarray, float]:
    """Torques [Nm] and objective of eq. 5-6 with soft speed bounds, built without ecocruise.control."""
    n = grade.size

    def simulate(dT: np.ndarray) -> np.ndarray:
        dv = [v1 - lm.v0_mps]
        for k in range(n):
            dv.append(float(lm.step(dv[-1], dT[k], grade[k])))
        return np.array(dv)

    free = simulate(np.zeros(n))
    # Unit responses in a torque unit of `scale` Nm (other than the MPC's) for conditioning.
    S = np.column_stack([simulate(scale * np.eye(n)[j]) - free for j in range(n)])
    # Objective as a sum of squares |M x + b|^2 in x = dT / scale.
    blocks_M = [np.sqrt(gamma) * (lm.c1 * S[:n] + lm.c2 * scale * np.eye(n)),
                -S.mean(axis=0)[None, :],
                np.sqrt(cfg.regularization) * (scale / cfg.torque_scale_nm) * np.eye(n)]
    blocks_b = [np.sqrt(gamma) * (lm.c0 + lm.c1 * free[:n]),
                np.array([v_ref - lm.v0_mps - free.mean()]),
                np.zeros(n)]
    if cfg.terminal_weight > 0:
        blocks_M.append(np.sqrt(cfg.terminal_weight) * S[n][None, :])
        blocks_b.append(np.sqrt(cfg.terminal_weight) * np.array([lm.v0_mps + free[n] - v_ref]))
    M, b = np.vstack(blocks_M), np.concatenate(blocks_b)
    w, q = cfg.soft_linear_weight, cfg.soft_quadratic_weight
    nz = 3 * n
    G = np.zeros((nz, nz))
    G[:n, :n] = 2 * M.T @ M
    G[n:, n:] = q * np.eye(2 * n)
    lin = np.concatenate([2 * M.T @ b, np.full(2 * n, w)])
    v_free = lm.v0_mps + free[1:]
    v_min, v_max = v_ref - cfg.band_below_mps, v_ref + cfg.band_above_mps
    t_lo = (cfg.torque_min_nm - lm.torque0_nm) / scale
    t_hi = (cfg.torque_max_nm - lm.torque0_nm) / scale
    eye, zero = np.eye(n), np.zeros((n, n))
    C = np.block([[eye, zero, zero], [-eye, zero, zero],
                  [S[1:], eye, zero],           # V(k) + sl >= Vmin
                  [-S[1:], zero, eye],          # V(k) - su <= Vmax
                  [zero, eye, zero], [zero, zero, eye]])
    d = np.concatenate([np.full(n, t_lo), np.full(n, -t_hi), v_min - v_free, v_free - v_max, np.zeros(2 * n)])
    z, fval, *_ = quadprog.solve_qp(G, -lin, C.T, d)
    return lm.torque0_nm + scale * z[:n], float(fval + b @ b)


CASES = {
    # (speed [m/s], grade preview, gamma): interior/sagging, torque bound active, soft bound violated
    "rolling_hills": (30.4, lambda: rp1_grade()[100:100 + N], 0.0025),
    "steep_uphill_max_torque": (30.0, lambda: np.full(N, 0.055), 0.002),
    "below_band_soft_violation": (25.0, lambda: np.linspace(0.0, 0.03, N), 0.003),
    "downhill_min_side": (32.5, lambda: np.full(N, -0.05), 0.004),
}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("terminal_weight", [0.0, 0.05])
def test_lmpc_equals_independent_solve(case: str, terminal_weight: float) -> None:
    v1, grade_fn, gamma = CASES[case]
    grade = grade_fn()
    cfg = MPCConfig(terminal_weight=terminal_weight)
    mpc = LinearMPC(FORD_ESCAPE_2015, 30.0, cfg)
    sol = mpc.solve(v1, grade, gamma)
    torque_ref, obj_ref = reference_lmpc(mpc.linear_model, v1, grade, gamma, 30.0, cfg)
    assert sol.status in ("optimal", "soft_optimal") and sol.backend == "daqp" and not sol.fallback_used
    scale = max(1.0, np.abs(torque_ref).max())
    np.testing.assert_allclose(sol.torque_nm, torque_ref, rtol=0, atol=1e-6 * scale)
    assert sol.objective == pytest.approx(obj_ref, rel=1e-6, abs=1e-9)
    # Each case exercises the activity it is named after.
    if case == "steep_uphill_max_torque":
        assert np.isclose(sol.torque_nm, cfg.torque_max_nm, atol=1e-6).sum() >= 5
    if case == "below_band_soft_violation":
        assert sol.soft_violation and sol.slack_max_mps > 0.1 and sol.status == "soft_optimal"
    if case in ("rolling_hills", "downhill_min_side"):
        assert not sol.soft_violation
    if case == "rolling_hills" and terminal_weight == 0.0:
        # The mean-speed objective sags to the (met, active) lower bound at the horizon end.
        assert sol.v_mps[-1] == pytest.approx(mpc.v_min_mps, abs=1e-6)


def test_solution_is_consistent_with_the_linear_model() -> None:
    mpc = shared_mpc()
    grade = rp1_grade()[300:300 + N]
    sol = mpc.solve(29.3, grade, 0.003)
    lm = mpc.linear_model
    assert sol.v_mps.shape == (N + 1,) and sol.torque_nm.shape == (N,) and sol.fuel_kg_h_pred.shape == (N,)
    assert sol.v_mps[0] == pytest.approx(29.3, abs=1e-12)
    dv = sol.v_mps - lm.v0_mps
    dT = sol.torque_nm - lm.torque0_nm
    np.testing.assert_allclose(dv[1:], lm.step(dv[:-1], dT, grade), atol=1e-10)
    np.testing.assert_allclose(sol.fuel_kg_h_pred, lm.fuel_kg_h(dv[:-1], dT), rtol=1e-12)
    assert sol.first_torque_nm == sol.torque_nm[0]
    assert sol.mean_speed_mps == pytest.approx(sol.v_mps.mean())
    assert sol.gamma == 0.003 and sol.v_ref_mps == 30.0 and sol.success
    assert sol.build_time_s > 0 and sol.solve_time_s > 0


def test_multipliers_of_the_used_solution_satisfy_stationarity() -> None:
    """The exposed QP and duals rebuild the KKT stationarity condition (what the inverse optimization uses)."""
    mpc = LinearMPC(FORD_ESCAPE_2015)
    sol = mpc.solve(30.0, np.concatenate([np.full(30, 0.055), np.full(30, -0.05)]), 0.003)
    qp, res = mpc.last_qp, mpc.last_result
    assert res is not None and res.backend == "daqp"
    resid = qp.H @ sol.u + qp.f + res.dual_bounds + qp.A.T @ res.dual_rows
    np.testing.assert_allclose(resid, 0.0, atol=1e-8)
    assert np.any(res.dual_bounds > 0)                        # the torque limit binds on the climb
    assert np.any(res.dual_rows != 0)                         # a speed bound binds
    assert np.all(np.abs(res.dual_rows) <= mpc.config.soft_linear_weight + 1e-9) == (not sol.soft_violation)


@settings(max_examples=60, deadline=None)
@given(v=st.floats(18.0, 42.0), gamma=st.floats(0.0, 0.02),
       grade=st.lists(st.floats(-0.07, 0.07), min_size=N, max_size=N))
def test_torque_bounds_are_never_violated(v: float, gamma: float, grade: list[float]) -> None:
    mpc = shared_mpc()
    sol = mpc.solve(v, np.array(grade), gamma)
    assert sol.success
    assert np.all(sol.torque_nm >= mpc.config.torque_min_nm) and np.all(sol.torque_nm <= mpc.config.torque_max_nm)
    assert np.all(np.isfinite(sol.v_mps))


def test_vanishing_gamma_tracks_the_set_point() -> None:
    mpc = shared_mpc()
    for start in (0, 250, 600):
        sol = mpc.solve(30.0, rp1_grade()[start:start + N], 1e-9)
        assert sol.mean_speed_mps == pytest.approx(30.0, abs=1e-3)
    # gamma = 0 is allowed (the regularization keeps the QP strictly convex).
    assert mpc.solve(31.0, rp1_grade()[:N], 0.0).mean_speed_mps == pytest.approx(30.0, abs=1e-3)


def test_larger_gamma_means_less_fuel_and_lower_speed() -> None:
    mpc = shared_mpc()
    grade = rp1_grade()[400:400 + N]
    gammas = [0.0002, 0.0005, 0.001, 0.002, 0.003, 0.005, 0.008, 0.012]
    sols = [mpc.solve(30.0, grade, g) for g in gammas]
    fuel_sq = np.array([np.sum(s.fuel_kg_h_pred ** 2) for s in sols])
    fuel = np.array([np.sum(s.fuel_kg_h_pred) for s in sols])
    mean_v = np.array([s.mean_speed_mps for s in sols])
    # sum mf*^2 is the gamma-weighted term: non-increasing in gamma for any convex problem.
    assert np.all(np.diff(fuel_sq) < 0)
    assert np.all(np.diff(fuel) < 0)
    assert np.all(np.diff(mean_v) < 0)
    assert mean_v[-1] < 30.0 - 0.1  # the sweep spans a visible trade-off


def test_gamma_changes_each_step_match_fresh_solves() -> None:
    """Warm-started DAQP with a new H every step equals a cold controller at every step."""
    mpc = LinearMPC(FORD_ESCAPE_2015)
    grade = rp1_grade()
    v = 30.0
    for k, gamma in enumerate([0.001, 0.004, 0.004, 0.002, 0.005, 0.0015]):
        preview = grade[10 * k:10 * k + N]
        warm = mpc.solve(v, preview, gamma)
        cold = LinearMPC(FORD_ESCAPE_2015).solve(v, preview, gamma)
        np.testing.assert_allclose(warm.torque_nm, cold.torque_nm, atol=1e-7)
        v = float(warm.v_mps[1])


def test_reference_change_relinearizes_and_caches() -> None:
    mpc = LinearMPC(FORD_ESCAPE_2015, v_ref_mps=30.0)
    model_30 = mpc.linear_model
    sol = mpc.solve(25.0, np.zeros(N), 0.002, v_ref_mps=25.0)
    assert mpc.v_ref_mps == 25.0 and mpc.linear_model.v0_mps == 25.0
    assert sol.v_ref_mps == 25.0
    assert sol.mean_speed_mps == pytest.approx(25.0, abs=0.5)  # measured 24.83 m/s (-0.169)
    assert mpc.v_min_mps == 22.0 and mpc.v_max_mps == 28.0
    mpc.solve(30.0, np.zeros(N), 0.002, v_ref_mps=30.0)
    assert mpc.linear_model is model_30


def test_terminal_weight_pulls_the_final_speed_to_the_set_point() -> None:
    grade = rp1_grade()[100:100 + N]
    plain = LinearMPC(FORD_ESCAPE_2015).solve(30.0, grade, 0.003)
    term = LinearMPC(FORD_ESCAPE_2015, config=MPCConfig(terminal_weight=1.0)).solve(30.0, grade, 0.003)
    assert abs(term.v_mps[-1] - 30.0) < 0.5 * abs(plain.v_mps[-1] - 30.0)


def test_flat_road_steady_state_at_gamma_zero() -> None:
    """At Vi = Vref on a flat road with gamma -> 0 the plan holds the equilibrium torque."""
    sol = LinearMPC(FORD_ESCAPE_2015).solve(30.0, np.zeros(N), 0.0)
    np.testing.assert_allclose(sol.torque_nm, equilibrium_torque_nm(30.0, 0.0, FORD_ESCAPE_2015), atol=1e-3)
    np.testing.assert_allclose(sol.v_mps, 30.0, atol=1e-6)


# ---------------------------------------------------------------------------------------------------
# Failures and fallback
# ---------------------------------------------------------------------------------------------------

class _BrokenModel:
    """A daqp.Model stand-in: solves with the real DAQP, then corrupts the answer as asked."""

    def __init__(self, mode: str, real_daqp) -> None:  # noqa: ANN001
        self._mode = mode
        self._model = real_daqp.Model()
        self.settings = self._model.settings

    def setup(self, *args, **kwargs):  # noqa: ANN002, ANN003, ANN201
        return self._model.setup(*args, **kwargs)

    def update(self, *args, **kwargs):  # noqa: ANN002, ANN003, ANN201
        return self._model.update(*args, **kwargs)

    def soft_weights(self, *args, **kwargs):  # noqa: ANN002, ANN003, ANN201
        return self._model.soft_weights(*args, **kwargs)

    def solve(self):  # noqa: ANN201
        x, fval, exitflag, info = self._model.solve()
        if self._mode == "exitflag":
            return x, fval, -4, info
        if self._mode == "nan":
            return np.full_like(x, np.nan), fval, 1, info
        if self._mode == "wrong_objective":
            return x, fval + 10.0, 1, info
        raise RuntimeError("solver crashed")


def _break_daqp(mpc: LinearMPC, mode: str) -> None:
    real = mpc.primary._daqp
    mpc.primary._daqp = SimpleNamespace(Model=lambda: _BrokenModel(mode, real))
    mpc.primary.reset()


@pytest.mark.parametrize("mode", ["exitflag", "nan", "wrong_objective", "exception"])
def test_forced_daqp_failure_falls_back_and_is_counted(mode: str) -> None:
    grade = np.linspace(0.0, 0.03, N)
    reference = LinearMPC(FORD_ESCAPE_2015).solve(25.0, grade, 0.003)  # includes a violated soft bound
    mpc = LinearMPC(FORD_ESCAPE_2015)
    _break_daqp(mpc, mode)
    sol = mpc.solve(25.0, grade, 0.003)
    assert sol.fallback_used and sol.backend == "scipy" and sol.success
    assert mpc.n_fallbacks == 1 and mpc.n_failures == 0 and mpc.n_solves == 1
    np.testing.assert_allclose(sol.torque_nm, reference.torque_nm, atol=1e-6 * 250)
    assert sol.objective == pytest.approx(reference.objective, rel=1e-8)
    assert mpc.last_primary_result is not None and mpc.last_primary_result.backend == "daqp"
    assert mpc.n_restarts == 1  # the broken workspace was tried once from scratch before the fallback


def test_an_unusable_warm_answer_is_solved_again_cold_before_the_fallback() -> None:
    grade = np.linspace(0.0, 0.03, N)
    reference = LinearMPC(FORD_ESCAPE_2015).solve(25.0, grade, 0.003)
    mpc = LinearMPC(FORD_ESCAPE_2015)
    real = mpc.primary._daqp
    models = []

    def model():  # noqa: ANN202  # the first workspace is broken, the one the restart sets up is sound
        models.append(_BrokenModel("wrong_objective", real) if not models else real.Model())
        return models[-1]

    mpc.primary._daqp = SimpleNamespace(Model=model)
    mpc.primary.reset()
    sol = mpc.solve(25.0, grade, 0.003)
    assert len(models) == 2 and sol.backend == "daqp" and not sol.fallback_used and sol.success
    assert (mpc.n_solves, mpc.n_restarts, mpc.n_fallbacks, mpc.n_failures) == (1, 1, 0, 0)
    np.testing.assert_allclose(sol.torque_nm, reference.torque_nm, atol=1e-9 * 250)


def test_failure_of_every_backend_holds_speed_without_crashing() -> None:
    mpc = LinearMPC(FORD_ESCAPE_2015, config=MPCConfig(fallback="none"))
    _break_daqp(mpc, "exitflag")
    grade = np.full(N, 0.02)
    sol = mpc.solve(30.0, grade, 0.003)
    assert sol.status == "failed" and not sol.success and mpc.n_failures == 1 and mpc.n_fallbacks == 0
    np.testing.assert_allclose(sol.torque_nm,
                               np.clip(equilibrium_torque_nm(30.0, grade, FORD_ESCAPE_2015), -250.0, 249.5))
    assert np.all(np.isfinite(sol.v_mps)) and np.isfinite(sol.objective)
    mpc.reset_counters()
    assert mpc.n_solves == mpc.n_failures == mpc.n_fallbacks == 0


@pytest.mark.parametrize("solver", ["scipy", "quadprog"])
def test_other_primary_backends_give_the_same_plan(solver: str) -> None:
    grade = rp1_grade()[700:700 + N]
    ref = shared_mpc().solve(31.0, grade, 0.002)
    sol = LinearMPC(FORD_ESCAPE_2015, config=MPCConfig(solver=solver)).solve(31.0, grade, 0.002)
    assert sol.backend == solver and not sol.fallback_used
    np.testing.assert_allclose(sol.torque_nm, ref.torque_nm, atol=1e-6 * 250)


# ---------------------------------------------------------------------------------------------------
# Input validation
# ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs", [
    dict(horizon=0), dict(horizon=2.5), dict(ds_m=0.0), dict(v_band_mps=-1.0), dict(v_band_upper_mps=0.0),
    dict(torque_min_nm=100.0, torque_max_nm=50.0), dict(torque_max_nm=np.inf), dict(soft_quadratic_weight=0.0),
    dict(soft_linear_weight=-1.0), dict(terminal_weight=-0.1), dict(solver="cplex"), dict(fallback="magic"),
    dict(torque_scale_nm=0.0), dict(regularization=np.nan),
])
def test_invalid_config_raises(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        MPCConfig(**kwargs)


def test_invalid_solve_inputs_raise() -> None:
    mpc = shared_mpc()
    with pytest.raises(ValueError):
        mpc.solve(30.0, np.zeros(N - 1), 0.002)
    with pytest.raises(ValueError):
        mpc.solve(30.0, np.zeros(N), -0.001)
    with pytest.raises(ValueError):
        mpc.solve(np.nan, np.zeros(N), 0.002)
    with pytest.raises(ValueError):
        mpc.solve(30.0, np.full(N, np.nan), 0.002)
    with pytest.raises(ValueError):
        LinearMPC(FORD_ESCAPE_2015, v_ref_mps=2.0)  # no positive lower bound with the 3 m/s band
    with pytest.raises(ValueError):
        LinearMPC(FORD_ESCAPE_2015, config={"horizon": 10})


def test_asymmetric_band() -> None:
    mpc = LinearMPC(FORD_ESCAPE_2015, config=MPCConfig(v_band_mps=2.0, v_band_upper_mps=1.0))
    assert mpc.v_min_mps == 28.0 and mpc.v_max_mps == 31.0
    sol = mpc.solve(30.0, np.full(N, -0.04), 0.003)
    assert sol.v_mps.max() <= 31.0 + 1e-6


def test_the_paper_formulation_is_exactly_the_lmpc() -> None:
    """The controllers reach LinearMPC through the paper's law without changing a bit of the plan."""
    from ecocruise.control import PaperFormulation, make_formulation

    law = make_formulation("paper").make_law(FORD_ESCAPE_2015, 30.0, MPCConfig())
    ref = LinearMPC(FORD_ESCAPE_2015)
    grade = rp1_grade()
    v = 30.0
    for k in range(5):
        preview = grade[40 * k:40 * k + N]
        step = law.step(SimpleNamespace(v_mps=v), preview, 0.002 + 0.0005 * k)
        sol = ref.solve(v, preview, 0.002 + 0.0005 * k)
        assert step.torque_nm == sol.first_torque_nm and step.weight == 0.002 + 0.0005 * k
        np.testing.assert_array_equal(step.solution.torque_nm, sol.torque_nm)
        assert step.coast_entries == 0 and not step.failed and not step.fallback
        v = float(sol.v_mps[1])
    assert isinstance(law.solver, LinearMPC) and law.solver.n_solves == 5
    assert PaperFormulation().name == "paper" and PaperFormulation().weight_name == "gamma"
