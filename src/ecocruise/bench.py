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

Used by ``ecocruise bench`` and ``benchmarks/bench_mpc.py``; CasADi is the optional ``bench`` extra.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from .mpc import LinearMPC, MPCConfig
from .road import synthetic_road
from .vehicle import FORD_ESCAPE_2015, VehicleParams, step_speed

V_REF_MPS = 30.0
GAMMA_FIXED = 0.0025
GAMMA_RANGE = (0.001, 0.005)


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


class _IpoptLMPC:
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
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                # The problem is a QP: tell IPOPT, which is the fair setting for it.
                "ipopt.hessian_constant": "yes", "ipopt.jac_c_constant": "yes", "ipopt.jac_d_constant": "yes"}
        if tol is not None:
            opts["ipopt.tol"] = tol
        self.solver = ca.nlpsol("lmpc", "ipopt", nlp, opts)
        inf = np.inf
        t_lo, t_hi = cfg.torque_min_nm - lm.torque0_nm, cfg.torque_max_nm - lm.torque0_nm
        self.lbx = np.concatenate([np.full(n + 1, -inf), np.full(n, t_lo), np.zeros(2 * n)])
        self.ubx = np.concatenate([np.full(n + 1, inf), np.full(n, t_hi), np.full(2 * n, inf)])
        self.lbg = np.concatenate([np.zeros(n + 1), np.full(2 * n, -inf)])
        self.ubg = np.zeros(3 * n + 1)
        self.n = n
        self.torque0_nm = lm.torque0_nm

    def solve(self, v1_mps: float, grade: np.ndarray, gamma: float) -> tuple[float, np.ndarray, float, bool]:
        """(objective, torques [Nm], solve time [s], success)."""
        p = np.concatenate([[v1_mps], grade, [gamma]])
        t0 = time.perf_counter()
        sol = self.solver(x0=np.zeros(self.lbx.size), p=p, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        elapsed = time.perf_counter() - t0
        ok = bool(self.solver.stats()["success"])
        x = np.asarray(sol["x"]).ravel()
        torque = self.torque0_nm + x[self.n + 1:2 * self.n + 1]
        return float(sol["f"]), torque, elapsed, ok


def run_lmpc_benchmark(n_steps: int = 500, gamma_schedule: str = "fixed", road_name: str = "rp1",
                       params: VehicleParams = FORD_ESCAPE_2015, config: MPCConfig | None = None,
                       ipopt: bool = True, ipopt_tol: float | None = None) -> LMPCBenchmark:
    """Time ``n_steps`` receding-horizon LMPC steps along a road, and IPOPT on the same problems.

    Parameters
    ----------
    n_steps : receding-horizon steps (30 m each)
    gamma_schedule : "fixed" (gamma = 0.0025) or "varying" (a new gamma in 0.001-0.005 every step)
    road_name : a :func:`ecocruise.road.synthetic_road` name
    params : vehicle
    config : LMPC settings (default :class:`MPCConfig`)
    ipopt : also solve the identical problems with CasADi + IPOPT (skipped if casadi is missing)
    ipopt_tol : IPOPT's ``tol``; None keeps its default (1e-8), which bounds the objective agreement
    """
    road = synthetic_road(road_name)
    cfg = MPCConfig() if config is None else config
    n = cfg.horizon
    if n_steps < 1 or n_steps + n > road.n_segments:
        raise ValueError(f"n_steps must be in 1..{road.n_segments - n} for road {road_name!r}")
    gammas = _gamma_schedule(gamma_schedule, n_steps)
    mpc = LinearMPC(params, V_REF_MPS, cfg)
    v = V_REF_MPS
    step_s, build_s, solve_s, iters, objectives, problems, torques = [], [], [], [], [], [], []
    n_soft = 0
    for k in range(n_steps):
        preview = road.grade[k:k + n]
        t0 = time.perf_counter()
        sol = mpc.solve(v, preview, float(gammas[k]))
        step_s.append(time.perf_counter() - t0)
        build_s.append(sol.build_time_s)
        solve_s.append(sol.solve_time_s)
        iters.append(sol.iterations)
        objectives.append(sol.objective)
        torques.append(sol.torque_nm)
        problems.append((v, preview, float(gammas[k]), mpc.last_qp))
        n_soft += int(sol.soft_violation)
        v = float(step_speed(v, sol.first_torque_nm, road.grade[k], params, cfg.ds_m))
    step_ms = 1e3 * np.array(step_s)

    nan = float("nan")
    ipopt_ms_median = ipopt_ms_p99 = speedup = rel_diff = rel_diff_reported = torque_diff = nan
    ipopt_failures = 0
    if ipopt:
        try:
            reference = _IpoptLMPC(mpc, ipopt_tol)
        except ImportError:
            reference = None
        if reference is not None:
            ip_s, diffs, diffs_reported, tdiffs = [], [], [], []
            cond = mpc.condensed
            for (v1, preview, gamma, qp), obj, torque in zip(problems, objectives, torques, strict=True):
                f, t_ip, elapsed, ok = reference.solve(v1, preview, gamma)
                ip_s.append(elapsed)
                ipopt_failures += int(not ok)
                # IPOPT's reported f includes its bound relaxation (slacks down to -1e-8, each worth
                # -w * 1e-8); its plan is compared in the exact LMPC objective instead.
                f_plan = qp.objective((t_ip - cond.torque0_nm) / cond.torque_scale_nm)
                diffs.append(abs(f_plan - obj) / max(abs(obj), 1e-12))
                diffs_reported.append(abs(f - obj) / max(abs(obj), 1e-12))
                tdiffs.append(float(np.abs(t_ip - torque).max()))
            ip_ms = 1e3 * np.array(ip_s)
            ipopt_ms_median, ipopt_ms_p99 = float(np.median(ip_ms)), float(np.percentile(ip_ms, 99))
            speedup = ipopt_ms_median / float(np.median(step_ms))
            rel_diff, rel_diff_reported = float(max(diffs)), float(max(diffs_reported))
            torque_diff = float(max(tdiffs))

    return LMPCBenchmark(
        road=road_name, n_steps=n_steps, gamma_schedule=gamma_schedule,
        lmpc_step_ms_median=float(np.median(step_ms)), lmpc_step_ms_p99=float(np.percentile(step_ms, 99)),
        lmpc_build_ms_median=1e3 * float(np.median(build_s)), lmpc_solve_ms_median=1e3 * float(np.median(solve_s)),
        daqp_iterations_median=float(np.median(iters)), n_fallbacks=mpc.n_fallbacks, n_failures=mpc.n_failures,
        n_soft_violations=n_soft, ipopt_step_ms_median=ipopt_ms_median, ipopt_step_ms_p99=ipopt_ms_p99,
        speedup_vs_ipopt=speedup, max_rel_objective_diff=rel_diff,
        max_rel_objective_diff_ipopt_reported=rel_diff_reported, max_torque_diff_nm=torque_diff,
        ipopt_failures=ipopt_failures)


def run_pipeline_benchmarks(model_dir: str | None = None) -> dict[str, float | int | str]:
    """The later issues' figures, timed in the same run: DP (lagrange) and inverse optimization on trp at
    30 m/s, a closed-loop LMPC run on rp1, and the AT-MPC step on rp1 when a trained tuner exists.

    Targets: DP lagrange on trp <= 10 s; the whole trp inverse in seconds (<= 0.5 ms per window); closed-loop
    LMPC on rp1 <= 15 s; AT-MPC step median <= 1 ms.
    """
    from .controllers import ATMPC, LMPC
    from .dp import solve_dp
    from .inverse import inverse_gamma, kkt_structure
    from .simulate import simulate

    out: dict[str, float | int | str] = {}
    trp = synthetic_road("trp")
    dp = solve_dp(trp, 30.0)
    out["dp_lagrange_trp_s"] = dp.runtime_s
    inv = inverse_gamma(kkt_structure(LinearMPC(FORD_ESCAPE_2015, 30.0)), dp.v_mps, dp.torque_nm, ds_m=trp.ds_m)
    out["inverse_trp_s"] = inv.runtime_s
    out["inverse_ms_per_window"] = 1e3 * inv.runtime_s / inv.n_windows
    rp1 = synthetic_road("rp1")
    lmpc = simulate(rp1, LMPC(0.003), 30.0)
    out["lmpc_closed_loop_rp1_s"] = lmpc.runtime_s
    from .dataset import default_model_dir
    from .tuner import GammaTuner

    path = model_dir if model_dir is not None else default_model_dir()
    try:
        tuner = GammaTuner.load(path)
    except (OSError, ValueError) as exc:
        reason = str(exc).splitlines()[0]
        out["atmpc_step_ms_median"] = f"skipped: no trained tuner ({reason}); run 'ecocruise train'"
    else:
        at = simulate(rp1, ATMPC(tuner), 30.0).metrics
        out["atmpc_step_ms_median"] = at.step_ms_median
        out["atmpc_step_ms_p99"] = at.step_ms_p99
    return out


def main(n_steps: int = 500, ipopt: bool = True, pipeline: bool = True,
         model_dir: str | None = None) -> dict[str, float | int | str]:
    """Both gamma schedules of the LMPC step (the headline figures are the fixed-gamma LMPC's), then the
    pipeline figures of :func:`run_pipeline_benchmarks` unless ``pipeline`` is False."""
    fixed = run_lmpc_benchmark(n_steps, "fixed", ipopt=ipopt)
    varying = run_lmpc_benchmark(n_steps, "varying", ipopt=ipopt)
    out: dict[str, float | int | str] = fixed.as_dict()
    for key, value in varying.as_dict().items():
        if key not in ("road", "n_steps", "gamma_schedule"):
            out[f"varying_gamma_{key}"] = value
    met = fixed.lmpc_step_ms_median <= 0.5 and fixed.lmpc_step_ms_p99 <= 2.0 and not fixed.speedup_vs_ipopt < 30.0
    if pipeline:
        out.update(run_pipeline_benchmarks(model_dir))
        at = out.get("atmpc_step_ms_median")
        met = (met and float(out["dp_lagrange_trp_s"]) <= 10.0 and float(out["inverse_ms_per_window"]) <= 0.5
               and float(out["lmpc_closed_loop_rp1_s"]) <= 15.0 and (not isinstance(at, float) or at <= 1.0))
    out["targets_met"] = "yes" if met else "no"
    return out
