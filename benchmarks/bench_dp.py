"""Benchmarks of the DP global optimum (paper section 4): runtime, memory and accuracy.

Targets (on the 2-core development machine, which other work shares):

* ``lagrange`` on trp (270 km, 9000 stages) <= 10 s;
* ``exact`` on rp1 (36 km) <= 60 s;
* peak memory of ``exact`` on trp <= 4 GB (``ru_maxrss`` of a fresh subprocess);
* the exact-vs-lagrange fuel difference on rp1.

Run ``python benchmarks/bench_dp.py`` (add ``--study`` for the grid convergence table, ``--quick`` to skip
the long exact run on trp). Prints medians and JSON; the load average before and after is reported
because other processes compete for the two cores.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import textwrap
import time

from ecocruise.model import FORD_ESCAPE_2015, synthetic_road
from ecocruise.optimal import DPGrid, solve_dp

V_REF_MPS = 30.0


def _timed(fn, repeats: int) -> tuple[float, float, object]:
    """Median wall and CPU time [s] of ``repeats`` calls and the last result."""
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return statistics.median(walls), statistics.median(cpus), out


def _exact_trp_in_subprocess() -> dict:
    """Exact DP on trp in a fresh interpreter: runtime, fuel and peak resident memory."""
    code = textwrap.dedent(f"""
        import json, resource, time
        from ecocruise.optimal import solve_dp
        from ecocruise.model import synthetic_road
        road = synthetic_road("trp")
        t = time.perf_counter()
        sol = solve_dp(road, {V_REF_MPS}, method="exact")
        wall = time.perf_counter() - t
        print(json.dumps({{"wall_s": wall, "fuel_kg": sol.fuel_kg, "avg_speed_mps": sol.avg_speed_mps,
                           "storage": sol.storage, "n_tau_nodes_max": sol.n_tau_nodes_max,
                           "n_dp_passes": sol.n_dp_passes, "n_fallback_steps": sol.n_fallback_steps,
                           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}}))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _study(road) -> list[dict]:
    """Fuel and runtime over the speed and lag grid steps (the basis of the DPGrid defaults)."""
    rows = []
    for dv in (0.2, 0.1, 0.05, 0.025):
        w, _, sol = _timed(lambda dv=dv: solve_dp(road, V_REF_MPS, FORD_ESCAPE_2015, grid=DPGrid(v_step_mps=dv)), 1)
        rows.append({"method": "lagrange", "v_step_mps": dv, "fuel_kg": sol.fuel_kg, "wall_s": w})
    for dv, coast in ((0.1, False), (0.05, False)):
        w, _, sol = _timed(lambda dv=dv, c=coast: solve_dp(road, V_REF_MPS, FORD_ESCAPE_2015,
                                                           grid=DPGrid(v_step_mps=dv, coast=c)), 1)
        rows.append({"method": "lagrange", "v_step_mps": dv, "coast": False, "fuel_kg": sol.fuel_kg, "wall_s": w})
    for h in (0.2, 0.1, 0.05):
        w, _, sol = _timed(lambda h=h: solve_dp(road, V_REF_MPS, FORD_ESCAPE_2015, method="exact",
                                                grid=DPGrid(tau_step_s=h)), 1)
        rows.append({"method": "exact", "v_step_mps": 0.1, "tau_step_s": h, "fuel_kg": sol.fuel_kg, "wall_s": w})
    return rows


def main(study: bool = False, quick: bool = False) -> dict:
    """Run the benchmarks and return their figures."""
    figures: dict = {"load_avg_start": os.getloadavg(), "cpu_count": os.cpu_count()}
    trp, rp1 = synthetic_road("trp"), synthetic_road("rp1")

    w, c, lag_trp = _timed(lambda: solve_dp(trp, V_REF_MPS, FORD_ESCAPE_2015, method="lagrange"), 3)
    figures["lagrange_trp"] = {"wall_s_median": w, "cpu_s_median": c, "target_s": 10.0, "fuel_kg": lag_trp.fuel_kg,
                               "avg_speed_mps": lag_trp.avg_speed_mps, "lambda_kg_per_s": lag_trp.lambda_,
                               "n_dp_passes": lag_trp.n_dp_passes, "dual_gap_pct": lag_trp.dual_gap_pct,
                               "n_v_avg_violations": lag_trp.n_v_avg_violations}

    w_l, c_l, lag_rp1 = _timed(lambda: solve_dp(rp1, V_REF_MPS, FORD_ESCAPE_2015, method="lagrange"), 3)
    w_e, c_e, ex_rp1 = _timed(lambda: solve_dp(rp1, V_REF_MPS, FORD_ESCAPE_2015, method="exact"), 2)
    figures["lagrange_rp1"] = {"wall_s_median": w_l, "cpu_s_median": c_l, "fuel_kg": lag_rp1.fuel_kg,
                               "avg_speed_mps": lag_rp1.avg_speed_mps, "dual_gap_pct": lag_rp1.dual_gap_pct}
    figures["exact_rp1"] = {"wall_s_median": w_e, "cpu_s_median": c_e, "target_s": 60.0, "fuel_kg": ex_rp1.fuel_kg,
                            "avg_speed_mps": ex_rp1.avg_speed_mps, "lambda_kg_per_s": ex_rp1.lambda_,
                            "n_tau_nodes_max": ex_rp1.n_tau_nodes_max, "storage": ex_rp1.storage}
    figures["rp1_exact_minus_lagrange_pct"] = 100.0 * (ex_rp1.fuel_kg - lag_rp1.fuel_kg) / lag_rp1.fuel_kg
    figures["rp1_exact_over_lagrange_time"] = w_e / w_l

    if not quick:
        figures["exact_trp"] = dict(_exact_trp_in_subprocess(), target_peak_rss_mb=4096.0)
        figures["trp_exact_minus_lagrange_pct"] = (
            100.0 * (figures["exact_trp"]["fuel_kg"] - lag_trp.fuel_kg) / lag_trp.fuel_kg)
    if study:
        figures["grid_study_rp1"] = _study(rp1)
    figures["load_avg_end"] = os.getloadavg()
    return figures


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--study", action="store_true", help="also run the grid convergence study on rp1")
    parser.add_argument("--quick", action="store_true", help="skip the exact run on trp (minutes)")
    args = parser.parse_args()
    print(json.dumps(main(study=args.study, quick=args.quick), indent=2))
