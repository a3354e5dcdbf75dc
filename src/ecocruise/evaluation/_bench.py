"""Speed of the LMPC step (condensed QP + DAQP) against CasADi + IPOPT on the identical problems.

500 consecutive receding-horizon steps along rp1 at Vref = 30 m/s: each step builds and solves the LMPC
(paper eqs. 5-6, N = 60) and applies the first torque to the nonlinear space-domain model
(``vehicle.step_speed``). The same (speed, preview, gamma) triples are then solved with IPOPT, the
paper's solver, on the uncondensed formulation (speeds, torques and the speed-bound slacks as
variables, the dynamics as equality constraints) with the identical objective, soft-bound penalty and
regularization. Two gamma schedules: fixed gamma = 0.0025 (the LMPC; the paper used 0.002-0.003) and a
new gamma every step in 0.001-0.005 (AT-MPC-like; DAQP then refactorizes H every step).

Figures: LMPC step wall time (the whole ``LinearMPC.solve`` call: QP build, DAQP, validation, result;
median and p99), its build and solve parts, IPOPT's solve time (median), the speedup of the medians, the
largest relative difference between the LMPC's optimal objective and the objective of IPOPT's plan
(both in the exact LMPC objective; IPOPT's own reported value, which includes its 1e-8 bound relaxation
of the slacks, is listed too) and the largest torque difference. Targets: median <= 0.5 ms, p99 <= 2 ms, >= 30x IPOPT.

The eco formulation (:mod:`ecocruise.control`) is timed the same way (:func:`run_eco_benchmark`): 500 steps of
:class:`~ecocruise.control.EcoMPC` along rp1 at 30 m/s with lambda0(30) fixed and with a new lambda every step
in ``[0.8, 1.25] lambda0`` (what the speed-holding trim does, within a wider range), the first torque passed
through the coast rule and applied to the same space-domain model; IPOPT solves the identical eco problems
uncondensed (speeds, torques, segment fuel and band slacks as variables; the epigraph rows as hard
inequalities, which the QP's exact penalty makes equivalent). Targets: median <= 0.5 ms, >= 30x IPOPT.

Used by ``ecocruise bench`` and ``benchmarks/bench_mpc.py``; CasADi is the optional ``bench`` extra.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .._blas import single_threaded_blas
from ..control import LinearMPC, MPCConfig, SoftQP
from ..model import FORD_ESCAPE_2015, Road, VehicleParams, step_speed, synthetic_road

V_REF_MPS = 30.0
GAMMA_FIXED = 0.0025
GAMMA_RANGE = (0.001, 0.005)
#: The eco benchmark's varying price of time, relative to lambda0(Vref).
LAMBDA_RANGE_REL = (0.8, 1.25)


@dataclass(frozen=True)
class LMPCBenchmark:
    """Result of :func:`run_lmpc_benchmark`; times in milliseconds, NaN where IPOPT was not run."""

    road: str
    n_steps: int
    gamma_schedule: str
    lmpc_step_ms_median: float
    lmpc_step_ms_p99: float
    lmpc_build_ms_median: float
    lmpc_solve_ms_median: float
    daqp_iterations_median: float
    n_fallbacks: int
    n_failures: int
    n_soft_violations: int
    ipopt_step_ms_median: float
    ipopt_step_ms_p99: float
    speedup_vs_ipopt: float
    max_rel_objective_diff: float
    max_rel_objective_diff_ipopt_reported: float
    max_torque_diff_nm: float
    ipopt_failures: int

    def as_dict(self) -> dict[str, float | int | str]:
        """Plain dict of the figures."""
        return asdict(self)


def _gamma_schedule(kind: str, n_steps: int, seed: int = 0) -> np.ndarray:
    if kind == "fixed":
        return np.full(n_steps, GAMMA_FIXED)
    if kind == "varying":
        return np.random.default_rng(seed).uniform(*GAMMA_RANGE, n_steps)
    raise ValueError(f"gamma schedule must be 'fixed' or 'varying', got {kind!r}")


class _IpoptQP:
    """A parametric CasADi NLP solved by IPOPT whose variables are ``[dV(1..N+1), dT(1..N), ...]``."""

    def _setup(self, name: str, nlp: dict, tol: float | None, bounds: tuple[np.ndarray, ...], n: int,
               torque0_nm: float) -> None:
        import casadi as ca

        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                # The problem is a QP: tell IPOPT, which is the fair setting for it.
                "ipopt.hessian_constant": "yes", "ipopt.jac_c_constant": "yes", "ipopt.jac_d_constant": "yes"}
        if tol is not None:
            opts["ipopt.tol"] = tol
        self.solver = ca.nlpsol(name, "ipopt", nlp, opts)
        self.lbx, self.ubx, self.lbg, self.ubg = bounds
        self.n = n
        self.torque0_nm = torque0_nm

    def _run(self, p: np.ndarray) -> tuple[float, np.ndarray, float, bool]:
        """(objective, torques [Nm], solve time [s], success) for the parameters ``p``, from a zero start."""
        t0 = time.perf_counter()
        sol = self.solver(x0=np.zeros(self.lbx.size), p=p, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        elapsed = time.perf_counter() - t0
        ok = bool(self.solver.stats()["success"])
        x = np.asarray(sol["x"]).ravel()
        return float(sol["f"]), self.torque0_nm + x[self.n + 1:2 * self.n + 1], elapsed, ok


class _IpoptLMPC(_IpoptQP):
    """The LMPC of one controller, uncondensed, as a parametric CasADi NLP solved by IPOPT."""

    def __init__(self, mpc: LinearMPC, tol: float | None = None) -> None:
        import casadi as ca

        cfg, cond, lm = mpc.config, mpc.condensed, mpc.linear_model
        n = cfg.horizon
        v = ca.SX.sym("dv", n + 1)        # speed deviations dV(1..N+1) [m/s]
        u = ca.SX.sym("dT", n)            # torque deviations [Nm]
        sl = ca.SX.sym("sl", n)           # slacks of V(2..N+1) >= Vmin
        su = ca.SX.sym("su", n)           # slacks of V(2..N+1) <= Vmax
        p_v1 = ca.SX.sym("v1")
        p_phi = ca.SX.sym("phi", n)
        p_gamma = ca.SX.sym("gamma")
        fuel = lm.c0 + lm.c1 * v[:n] + lm.c2 * u
        mean_err = (V_REF_MPS - lm.v0_mps) - ca.sum1(v) / (n + 1)
        w, q = cfg.soft_linear_weight, cfg.soft_quadratic_weight
        obj = (p_gamma * ca.sumsqr(fuel) + mean_err ** 2
               + cfg.terminal_weight * (lm.v0_mps + v[n] - V_REF_MPS) ** 2
               + cfg.regularization * ca.sumsqr(u / cond.torque_scale_nm)
               + w * (ca.sum1(sl) + ca.sum1(su)) + 0.5 * q * (ca.sumsqr(sl) + ca.sumsqr(su)))
        dyn = v[1:] - (lm.a * v[:n] + lm.b1 * u + lm.b2 * p_phi)
        band_lo = (mpc.v_min_mps - lm.v0_mps) - (v[1:] + sl)   # <= 0
        band_hi = v[1:] - su - (mpc.v_max_mps - lm.v0_mps)     # <= 0
        g = ca.vertcat(v[0] - p_v1 + lm.v0_mps, dyn, band_lo, band_hi)
        x = ca.vertcat(v, u, sl, su)
        nlp = {"x": x, "p": ca.vertcat(p_v1, p_phi, p_gamma), "f": obj, "g": g}
        inf = np.inf
        t_lo, t_hi = cfg.torque_min_nm - lm.torque0_nm, cfg.torque_max_nm - lm.torque0_nm
        bounds = (np.concatenate([np.full(n + 1, -inf), np.full(n, t_lo), np.zeros(2 * n)]),
                  np.concatenate([np.full(n + 1, inf), np.full(n, t_hi), np.full(2 * n, inf)]),
                  np.concatenate([np.zeros(n + 1), np.full(2 * n, -inf)]), np.zeros(3 * n + 1))
        self._setup("lmpc", nlp, tol, bounds, n, lm.torque0_nm)

    def solve(self, v1_mps: float, grade: np.ndarray, gamma: float,
              qp: SoftQP | None = None) -> tuple[float, np.ndarray, float, bool]:
        """(objective, torques [Nm], solve time [s], success); ``qp`` is not needed (the LMPC's data are fixed)."""
        return self._run(np.concatenate([[v1_mps], grade, [gamma]]))


@dataclass
class _Steps:
    """What a receding-horizon benchmark loop recorded per step."""

    step_s: list[float]
    build_s: list[float]
    solve_s: list[float]
    iterations: list[int]
    objectives: list[float]
    torques: list[np.ndarray]
    problems: list[tuple[float, np.ndarray, float, SoftQP]]
    n_soft: int


def _receding_horizon(solve: Callable[[float, np.ndarray, float], tuple[Any, float]], last_qp: Callable[[], SoftQP],
                      road: Road, weights: np.ndarray, horizon: int, params: VehicleParams,
                      ds_m: float) -> _Steps:
    """Run ``solve(v, preview, weight) -> (solution, applied torque)`` along ``road`` from V_REF_MPS.

    The whole ``solve`` call is timed; the applied torque moves the nonlinear space-domain model
    (``vehicle.step_speed``) to the next step.
    """
    rec = _Steps([], [], [], [], [], [], [], 0)
    v = V_REF_MPS
    # One BLAS thread, as in the closed-loop simulation (ecocruise.control): the step's products are small.
    with single_threaded_blas():
        for k, weight in enumerate(weights):
            preview = road.grade[k:k + horizon]
            t0 = time.perf_counter()
            sol, applied = solve(v, preview, float(weight))
            rec.step_s.append(time.perf_counter() - t0)
            rec.build_s.append(sol.build_time_s)
            rec.solve_s.append(sol.solve_time_s)
            rec.iterations.append(sol.iterations)
            rec.objectives.append(sol.objective)
            rec.torques.append(sol.torque_nm)
            rec.problems.append((v, preview, float(weight), last_qp()))
            rec.n_soft += int(sol.soft_violation)
            v = float(step_speed(v, applied, road.grade[k], params, ds_m))
    return rec


def _compare_with_ipopt(reference: Any, rec: _Steps, plan_x: Callable[[SoftQP, np.ndarray], np.ndarray],
                        torques: slice = slice(None)) -> dict[str, float | int]:
    """Solve every recorded problem with ``reference`` (an IPOPT model) and compare.

    ``plan_x(qp, torques)`` maps IPOPT's torque plan to the QP's variables, so that both plans are scored in
    the exact objective of the QP the MPC solved (IPOPT's own value includes its 1e-8 bound relaxation of the
    slacks, each worth ``-w * 1e-8``; it is listed too). ``torques`` selects the planned torques whose
    largest difference is reported.
    """
    ip_s, diffs, diffs_reported, tdiffs = [], [], [], []
    failures = 0
    for (v1, preview, weight, qp), obj, torque in zip(rec.problems, rec.objectives, rec.torques, strict=True):
        f, t_ip, elapsed, ok = reference.solve(v1, preview, weight, qp)
        ip_s.append(elapsed)
        failures += int(not ok)
        f_plan = qp.objective(plan_x(qp, t_ip))
        diffs.append(abs(f_plan - obj) / max(abs(obj), 1e-12))
        diffs_reported.append(abs(f - obj) / max(abs(obj), 1e-12))
        tdiffs.append(float(np.abs(t_ip - torque)[torques].max()))
    ip_ms = 1e3 * np.array(ip_s)
    return dict(ipopt_step_ms_median=float(np.median(ip_ms)), ipopt_step_ms_p99=float(np.percentile(ip_ms, 99)),
                speedup_vs_ipopt=float(np.median(ip_ms)) / (1e3 * float(np.median(rec.step_s))),
                max_rel_objective_diff=float(max(diffs)),
                max_rel_objective_diff_ipopt_reported=float(max(diffs_reported)),
                max_torque_diff_nm=float(max(tdiffs)), ipopt_failures=failures)


_NO_IPOPT = dict(ipopt_step_ms_median=float("nan"), ipopt_step_ms_p99=float("nan"), speedup_vs_ipopt=float("nan"),
                 max_rel_objective_diff=float("nan"), max_rel_objective_diff_ipopt_reported=float("nan"),
                 max_torque_diff_nm=float("nan"), ipopt_failures=0)


def run_lmpc_benchmark(n_steps: int = 500, gamma_schedule: str = "fixed", road_name: str = "rp1",
                       params: VehicleParams = FORD_ESCAPE_2015, config: MPCConfig | None = None,
                       ipopt: bool = True, ipopt_tol: float | None = None) -> LMPCBenchmark:
    """Time ``n_steps`` receding-horizon LMPC steps along a road, and IPOPT on the same problems.

    Parameters
    ----------
    n_steps : receding-horizon steps (30 m each)
    gamma_schedule : "fixed" (gamma = 0.0025) or "varying" (a new gamma in 0.001-0.005 every step)
    road_name : a :func:`ecocruise.model.synthetic_road` name
    params : vehicle
    config : LMPC settings (default :class:`MPCConfig`)
    ipopt : also solve the identical problems with CasADi + IPOPT (skipped if casadi is missing)
    ipopt_tol : IPOPT's ``tol``; None keeps its default (1e-8), which bounds the objective agreement
    """
    road = synthetic_road(road_name)
    cfg = MPCConfig.for_vehicle(params) if config is None else config
    n = cfg.horizon
    if n_steps < 1 or n_steps + n > road.n_segments:
        raise ValueError(f"n_steps must be in 1..{road.n_segments - n} for road {road_name!r}")
    gammas = _gamma_schedule(gamma_schedule, n_steps)
    mpc = LinearMPC(params, V_REF_MPS, cfg)

    def solve(v: float, preview: np.ndarray, gamma: float) -> tuple[Any, float]:
        sol = mpc.solve(v, preview, gamma)
        return sol, sol.first_torque_nm

    rec = _receding_horizon(solve, lambda: mpc.last_qp, road, gammas, n, params, cfg.ds_m)
    step_ms = 1e3 * np.array(rec.step_s)
    cmp = dict(_NO_IPOPT)
    if ipopt:
        try:
            reference = _IpoptLMPC(mpc, ipopt_tol)
        except ImportError:
            reference = None
        if reference is not None:
            cond = mpc.condensed
            cmp = _compare_with_ipopt(reference, rec, lambda qp, t: (t - cond.torque0_nm) / cond.torque_scale_nm)
    return LMPCBenchmark(
        road=road_name, n_steps=n_steps, gamma_schedule=gamma_schedule,
        lmpc_step_ms_median=float(np.median(step_ms)), lmpc_step_ms_p99=float(np.percentile(step_ms, 99)),
        lmpc_build_ms_median=1e3 * float(np.median(rec.build_s)),
        lmpc_solve_ms_median=1e3 * float(np.median(rec.solve_s)),
        daqp_iterations_median=float(np.median(rec.iterations)), n_fallbacks=mpc.n_fallbacks,
        n_failures=mpc.n_failures, n_soft_violations=rec.n_soft, **cmp)


@dataclass(frozen=True)
class EcoBenchmark:
    """Result of :func:`run_eco_benchmark`; times in milliseconds, NaN where IPOPT was not run.

    ``lambda0_kg_s`` is the nominal price of time at the set point; ``n_coasts`` the coast entries of the
    coast rule along the run; ``lmpc_step_ms_median`` the paper LMPC's step on the same machine just before
    (gamma = 0.0025, same road and steps), so that the two formulations compare on equal footing;
    ``max_torque_diff_nm`` covers the first N - 1 planned torques (the last one is a flat direction of
    the objective on the secant).
    """

    road: str
    n_steps: int
    lambda_schedule: str
    lambda0_kg_s: float
    eco_step_ms_median: float
    eco_step_ms_p99: float
    eco_build_ms_median: float
    eco_solve_ms_median: float
    daqp_iterations_median: float
    n_fallbacks: int
    n_failures: int
    n_soft_violations: int
    n_coasts: int
    lmpc_step_ms_median: float
    ipopt_step_ms_median: float
    ipopt_step_ms_p99: float
    speedup_vs_ipopt: float
    max_rel_objective_diff: float
    max_rel_objective_diff_ipopt_reported: float
    max_torque_diff_nm: float
    ipopt_failures: int

    def as_dict(self) -> dict[str, float | int | str]:
        """Plain dict of the figures."""
        return asdict(self)


class _IpoptEco(_IpoptQP):
    """The eco QP of one :class:`~ecocruise.control.EcoMPC`, uncondensed, as a parametric CasADi NLP for IPOPT.

    Variables: speed deviations dV(1..N+1) [m/s], torque deviations dT [Nm], segment fuel z [g] and the band
    slacks; the dynamics (eq. 6a) as equalities, the epigraph rows ``z_k - beta_j dT_k >= lower`` as hard
    inequalities with the step's lower bounds as parameters (the QP's exact penalty makes them equivalent).
    The objective is the QP's: second-order segment times, ``mu`` times fuel minus the terminal value, the
    regularization and the band's soft penalty.
    """

    def __init__(self, eco: Any, tol: float | None = None) -> None:
        import casadi as ca

        cfg, st, cond = eco.config, eco.settings, eco.condensed
        lm, hull = cond.model, cond.hull
        n, n_lines, s = cfg.horizon, hull.n_lines, cond.torque_scale_nm
        v0, ds = lm.v0_mps, lm.ds_m
        v = ca.SX.sym("dv", n + 1)
        u = ca.SX.sym("dT", n)
        z = ca.SX.sym("z", n)
        sl = ca.SX.sym("sl", n)
        su = ca.SX.sym("su", n)
        p_v1 = ca.SX.sym("v1")
        p_phi = ca.SX.sym("phi", n)
        p_mu = ca.SX.sym("mu")
        p_epi = ca.SX.sym("epi", n * n_lines)
        time_s = ca.sum1(ds / v0 - (ds / v0 ** 2) * v[:n] + (ds / v0 ** 3) * v[:n] ** 2)
        k_val = cond.steady.terminal_value_g_per_mps
        w, q = st.band_soft_linear, st.band_soft_quadratic
        obj = (time_s + p_mu * (ca.sum1(z) - k_val * v[n]) + st.regularization_u * ca.sumsqr(u / s)
               + st.regularization_z * ca.sumsqr(z) + w * (ca.sum1(sl) + ca.sum1(su))
               + 0.5 * q * (ca.sumsqr(sl) + ca.sumsqr(su)))
        dyn = v[1:] - (lm.a * v[:n] + lm.b1 * u + lm.b2 * p_phi)
        band_lo = (eco.v_min_mps - v0) - (v[1:] + sl)
        band_hi = v[1:] - su - (eco.v_max_mps - v0)
        epi = ca.vertcat(*[p_epi[j * n:(j + 1) * n] - (z - float(beta) * u)
                           for j, beta in enumerate(hull.slopes_g_per_nm)])
        g = ca.vertcat(v[0] - p_v1 + v0, dyn, band_lo, band_hi, epi)
        nlp = {"x": ca.vertcat(v, u, z, sl, su), "p": ca.vertcat(p_v1, p_phi, p_mu, p_epi), "f": obj, "g": g}
        inf = np.inf
        t0 = lm.torque0_nm
        bounds = (np.concatenate([np.full(n + 1, -inf), np.full(n, cfg.torque_min_nm - t0), np.zeros(3 * n)]),
                  np.concatenate([np.full(n + 1, inf), np.full(n, cfg.torque_max_nm - t0), np.full(3 * n, inf)]),
                  np.concatenate([np.zeros(n + 1), np.full(2 * n + n * n_lines, -inf)]),
                  np.zeros(3 * n + 1 + n * n_lines))
        self._setup("eco", nlp, tol, bounds, n, t0)

    def solve(self, v1_mps: float, grade: np.ndarray, lambda_kg_s: float,
              qp: SoftQP) -> tuple[float, np.ndarray, float, bool]:
        """(objective, torques [Nm], solve time [s], success) of the problem ``qp`` was built from."""
        return self._run(np.concatenate([[v1_mps], grade, [1.0 / (1000.0 * lambda_kg_s)], qp.lower[self.n:]]))


def _eco_plan_x(cond: Any) -> Callable[[SoftQP, np.ndarray], np.ndarray]:
    """Map a torque plan to the eco QP's ``[u, z]`` with ``z`` the least fuel the epigraph rows allow."""
    n, s, t0 = cond.horizon, cond.torque_scale_nm, cond.torque0_nm
    slopes = cond.hull.slopes_g_per_nm

    def plan_x(qp: SoftQP, torque_nm: np.ndarray) -> np.ndarray:
        u = (np.asarray(torque_nm, dtype=float) - t0) / s
        lines = qp.lower[n:].reshape(-1, n) + np.outer(slopes, s * u)
        return np.concatenate([u, np.maximum(lines.max(axis=0), 0.0)])

    return plan_x


def run_eco_benchmark(n_steps: int = 500, lambda_schedule: str = "fixed", road_name: str = "rp1",
                      params: VehicleParams = FORD_ESCAPE_2015, config: MPCConfig | None = None,
                      ipopt: bool = True, ipopt_tol: float | None = None, settings: Any = None) -> EcoBenchmark:
    """Time ``n_steps`` receding-horizon eco-MPC steps along a road, and IPOPT on the identical problems.

    Parameters
    ----------
    n_steps : receding-horizon steps (30 m each)
    lambda_schedule : "fixed" (lambda0 of the set point) or "varying" (a new lambda every step, uniform in
        :data:`LAMBDA_RANGE_REL` times lambda0)
    road_name : a :func:`ecocruise.model.synthetic_road` name
    params, config : vehicle and the shared MPC settings
    ipopt : also solve the identical problems with CasADi + IPOPT (skipped if casadi is missing)
    ipopt_tol : IPOPT's ``tol`` (None: its default 1e-8)
    settings : :class:`ecocruise.control.EcoSettings` (None: defaults); the coast rule acts on the applied torque
    """
    from ..control import CoastState, EcoMPC

    road = synthetic_road(road_name)
    cfg = MPCConfig.for_vehicle(params) if config is None else config
    n = cfg.horizon
    if n_steps < 1 or n_steps + n > road.n_segments:
        raise ValueError(f"n_steps must be in 1..{road.n_segments - n} for road {road_name!r}")
    eco = EcoMPC(params, V_REF_MPS, cfg, settings)
    lam0 = eco.steady.lambda0_kg_s
    if lambda_schedule == "fixed":
        lambdas = np.full(n_steps, lam0)
    elif lambda_schedule == "varying":
        lambdas = lam0 * np.random.default_rng(0).uniform(*LAMBDA_RANGE_REL, n_steps)
    else:
        raise ValueError(f"lambda schedule must be 'fixed' or 'varying', got {lambda_schedule!r}")
    coast = eco.settings.coast
    state = [CoastState()]

    def solve(v: float, preview: np.ndarray, lam: float) -> tuple[Any, float]:
        sol = eco.solve(v, preview, lam)
        applied, _, state[0] = coast.apply(state[0], sol.first_torque_nm, eco.condensed.hull.coast_at(v),
                                           params.coast_model.engine_braking)
        return sol, applied

    lmpc = run_lmpc_benchmark(n_steps, "fixed", road_name, params, cfg, ipopt=False)
    rec = _receding_horizon(solve, lambda: eco.last_qp, road, lambdas, n, params, cfg.ds_m)
    step_ms = 1e3 * np.array(rec.step_s)
    cmp = dict(_NO_IPOPT)
    if ipopt:
        try:
            reference = _IpoptEco(eco, ipopt_tol)
        except ImportError:
            reference = None
        if reference is not None:
            # The last torque moves only the terminal speed, which is priced linearly: on the secant it is a
            # flat direction of the objective, set by the 1e-6 regularizations, so it is left out of the
            # torque comparison (the objectives are compared in full).
            cmp = _compare_with_ipopt(reference, rec, _eco_plan_x(eco.condensed), torques=slice(0, -1))
    return EcoBenchmark(
        road=road_name, n_steps=n_steps, lambda_schedule=lambda_schedule, lambda0_kg_s=lam0,
        eco_step_ms_median=float(np.median(step_ms)), eco_step_ms_p99=float(np.percentile(step_ms, 99)),
        eco_build_ms_median=1e3 * float(np.median(rec.build_s)),
        eco_solve_ms_median=1e3 * float(np.median(rec.solve_s)),
        daqp_iterations_median=float(np.median(rec.iterations)), n_fallbacks=eco.n_fallbacks,
        n_failures=eco.n_failures, n_soft_violations=rec.n_soft, n_coasts=state[0].entries,
        lmpc_step_ms_median=lmpc.lmpc_step_ms_median, **cmp)


def run_pipeline_benchmarks(model_dir: str | None = None,
                            params: VehicleParams = FORD_ESCAPE_2015) -> dict[str, float | int | str]:
    """The pipeline's figures, timed in the same run: DP (lagrange) and inverse optimization on trp at
    30 m/s, a closed-loop LMPC run on rp1, and the AT-MPC and AT-Eco-MPC steps (features + network + QP) on rp1
    when trained tuners exist (``model_dir`` is the paper's; the eco one is ``model_dir + "-eco"``, by default
    the user's default models).

    Targets: DP lagrange on trp <= 10 s; the whole trp inverse in seconds (<= 0.5 ms per window); closed-loop
    LMPC on rp1 <= 15 s; AT-MPC step median <= 1 ms; AT-Eco-MPC step median <= 0.5 ms. ``params``: the vehicle
    (its own default models when ``model_dir`` is None).
    """
    from ..control import ATMPC, LMPC, EcoATMPC, simulate
    from ..optimal import solve_dp
    from ..plant import PlantParams
    from ..tuning import inverse_gamma, kkt_structure

    out: dict[str, float | int | str] = {}
    trp = synthetic_road("trp")
    dp = solve_dp(trp, 30.0, params)
    out["dp_lagrange_trp_s"] = dp.runtime_s
    inv = inverse_gamma(kkt_structure(LinearMPC(params, 30.0)), dp.v_mps, dp.torque_nm, ds_m=trp.ds_m)
    out["inverse_trp_s"] = inv.runtime_s
    out["inverse_ms_per_window"] = 1e3 * inv.runtime_s / inv.n_windows
    rp1 = synthetic_road("rp1")
    plant = PlantParams(vehicle=params)
    lmpc = simulate(rp1, LMPC(0.003, params=params), 30.0, plant_params=plant)
    out["lmpc_closed_loop_rp1_s"] = lmpc.runtime_s
    from ..tuning import GammaTuner, default_model_dir, target_of_formulation

    for prefix, formulation, controller in (("atmpc", "paper", ATMPC), ("at_eco", "eco", EcoATMPC)):
        if model_dir is None:
            path = default_model_dir(formulation, params)
        else:
            path = model_dir if formulation == "paper" else f"{model_dir}-{formulation}"
        try:
            tuner = GammaTuner.load(path, expected_target=target_of_formulation(formulation))
        except (OSError, ValueError) as exc:
            reason = str(exc).splitlines()[0]
            out[f"{prefix}_step_ms_median"] = (f"skipped: no trained tuner ({reason}); run 'ecocruise train "
                                               f"--formulation {formulation}'")
            continue
        run = simulate(rp1, controller(tuner, params=params), 30.0, plant_params=plant).metrics
        out[f"{prefix}_step_ms_median"] = run.step_ms_median
        out[f"{prefix}_step_ms_p99"] = run.step_ms_p99
        out[f"{prefix}_solve_ms_median"] = run.solve_ms_median
    return out


def main(n_steps: int = 500, ipopt: bool = True, pipeline: bool = True,
         model_dir: str | None = None, eco: bool = True,
         params: VehicleParams = FORD_ESCAPE_2015) -> dict[str, float | int | str]:
    """Both gamma schedules of the LMPC step (the headline figures are the fixed-gamma LMPC's), both lambda
    schedules of the eco MPC step (keys ``eco_...`` and ``eco_varying_...``) unless ``eco`` is False, then
    the pipeline figures of :func:`run_pipeline_benchmarks` unless ``pipeline`` is False; all on ``params``."""
    fixed = run_lmpc_benchmark(n_steps, "fixed", params=params, ipopt=ipopt)
    varying = run_lmpc_benchmark(n_steps, "varying", params=params, ipopt=ipopt)
    out: dict[str, float | int | str] = fixed.as_dict()
    for key, value in varying.as_dict().items():
        if key not in ("road", "n_steps", "gamma_schedule"):
            out[f"varying_gamma_{key}"] = value
    met = fixed.lmpc_step_ms_median <= 0.5 and fixed.lmpc_step_ms_p99 <= 2.0 and not fixed.speedup_vs_ipopt < 30.0
    if eco:
        for schedule, prefix in (("fixed", "eco_"), ("varying", "eco_varying_")):
            res = run_eco_benchmark(n_steps, schedule, params=params, ipopt=ipopt)
            for key, value in res.as_dict().items():
                if key not in ("road", "n_steps"):
                    out[prefix + key.removeprefix("eco_")] = value
            if schedule == "fixed":
                met = met and res.eco_step_ms_median <= 0.5 and not res.speedup_vs_ipopt < 30.0
    if pipeline:
        out.update(run_pipeline_benchmarks(model_dir, params))
        at = out.get("atmpc_step_ms_median")
        at_eco = out.get("at_eco_step_ms_median")
        met = (met and float(out["dp_lagrange_trp_s"]) <= 10.0 and float(out["inverse_ms_per_window"]) <= 0.5
               and float(out["lmpc_closed_loop_rp1_s"]) <= 15.0 and (not isinstance(at, float) or at <= 1.0)
               and (not isinstance(at_eco, float) or at_eco <= 0.5))
    out["targets_met"] = "yes" if met else "no"
    return out
