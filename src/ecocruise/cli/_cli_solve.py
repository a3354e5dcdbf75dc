"""The ``ecocruise`` commands that solve on one road: ``dp``, ``inverse``, ``simulate``.

The global DP optimum (and its frontier), the MPC weight recovered from it by inverse optimization, and one
controller's closed loop on the plant, each at one set point. The pipeline commands that run many of them
(``train``, ``reproduce``) are in :mod:`ecocruise.cli`; the parser is in :mod:`ecocruise.cli`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from ._cli_common import (
    _DP_METHOD_HELP,
    _add_dp_bounds,
    _add_formulation,
    _add_road_source,
    _closed_loop_length_m,
    _dp_bounds,
    _dp_bounds_given,
    _emit,
    _finite_float,
    _float_list,
    _load_road,
    _log,
    _reloadable_input,
    _write_outputs,
)

# ---------------------------------------------------------------------------------------------------
# dp
# ---------------------------------------------------------------------------------------------------

def _setup_dp(p: argparse.ArgumentParser) -> None:
    _add_road_source(p)
    p.add_argument("--v-ref", type=_finite_float, required=True, metavar="MPS", help="set point Vref [m/s]")
    p.add_argument("--method", choices=("lagrange", "exact"), default="lagrange", help=_DP_METHOD_HELP)
    _add_dp_bounds(p)
    p.add_argument("--v-step", type=_finite_float, default=None, metavar="MPS",
                   help="speed grid step [m/s] (default 0.1)")
    p.add_argument("--frontier", type=_float_list, default=None, metavar="V1,V2,...",
                   help="also solve at these target average speeds [m/s] (the DP frontier)")
    p.add_argument("--out", metavar="DIR", help="write the trajectory (CSV) and a plot into DIR")


def _economy(fuel_kg: float, distance_m: float) -> dict[str, float]:
    from ..model import l_per_100km, mpg_us

    return {"fuel_l_per_100km": l_per_100km(fuel_kg, distance_m), "mpg": mpg_us(fuel_kg, distance_m)}


def cmd_dp(args: argparse.Namespace) -> int:
    from ..optimal import DPGrid, dp_frontier, solve_dp

    road = _load_road(args)
    bounds = _dp_bounds(args)
    grid = DPGrid() if args.v_step is None else DPGrid(v_step_mps=args.v_step)
    veh = args.vehicle_params
    _log(args, f"ecocruise: DP ({args.method}) on {road.name}, {road.length_m / 1000:.1f} km, Vref {args.v_ref:g} m/s "
               f"({veh.name})")
    sol = solve_dp(road, args.v_ref, veh, bounds=bounds, method=args.method, grid=grid)
    payload: dict[str, Any] = {
        "road": road.name, "v_ref_mps": args.v_ref, "vehicle": veh.name, "coast_model": veh.coast_model.name,
        "method": sol.method,
        "distance_m": sol.distance_m,
        "time_s": sol.total_time_s, "avg_speed_mps": sol.avg_speed_mps, "fuel_kg": sol.fuel_kg,
        **_economy(sol.fuel_kg, sol.distance_m), "runtime_s": sol.runtime_s, "lambda_kg_per_s": sol.lambda_,
        "n_v_nodes": sol.n_v_nodes, "n_tau_nodes_max": sol.n_tau_nodes_max,
        "active_bounds": list(sol.active.names()), "n_v_avg_violations": sol.n_v_avg_violations}
    text = (f"DP {sol.method} on {road.name}: {sol.distance_m / 1000:.2f} km in {sol.total_time_s:.1f} s "
            f"(avg {sol.avg_speed_mps:.3f} m/s), fuel {sol.fuel_kg:.4f} kg = {payload['fuel_l_per_100km']:.3f} "
            f"L/100 km = {payload['mpg']:.2f} mpg; {sol.runtime_s:.2f} s")
    if args.frontier:
        fr = dp_frontier(road, args.v_ref, args.frontier, veh, bounds=bounds, method=args.method, grid=grid)
        payload["frontier"] = [{"avg_speed_mps": float(v), "fuel_kg": float(f)}
                               for v, f in zip(fr.avg_speed_mps, fr.fuel_kg, strict=True)]
        text += "\nfrontier:" + "".join(f"\n  {p['avg_speed_mps']:.3f} m/s  {p['fuel_kg']:.4f} kg"
                                        for p in payload["frontier"])
    if args.out:
        from ..evaluation import plot_dp

        text = _write_outputs(args, payload, text, f"dp_{road.name}", {
            "position_m": sol.position_m, "v_mps": sol.v_mps, "v_avg_mps": sol.v_avg_mps, "time_s": sol.time_s,
            "torque_nm": sol.torque_nm, "stage_fuel_kg": sol.stage_fuel_kg}, lambda path: plot_dp(sol, road, path))
    _emit(args, payload, text)
    return 0


# ---------------------------------------------------------------------------------------------------
# inverse
# ---------------------------------------------------------------------------------------------------

def _setup_inverse(p: argparse.ArgumentParser) -> None:
    _add_road_source(p)
    p.add_argument("--v-ref", type=_finite_float, required=True, metavar="MPS", help="set point Vref [m/s]")
    _add_formulation(p, "the weight recovered: 'eco' (default), the price of time lambda(k) [kg/s] of the eco MPC; "
                        "'paper', the paper LMPC's gamma(k)")
    p.add_argument("--terminal-weight", type=_finite_float, default=0.0, metavar="W",
                   help="paper LMPC terminal-speed weight (0 = the paper's formulation)")
    p.add_argument("--out", metavar="DIR", help="write the weight per step (CSV) and a plot into DIR")


def cmd_inverse(args: argparse.Namespace) -> int:
    from ..control import MPCConfig
    from ..tuning import pretuned_gamma

    if args.formulation == "eco" and args.terminal_weight != 0.0:
        raise ValueError("--terminal-weight is a paper LMPC setting; the eco MPC prices its terminal kinetic energy "
                         "itself (use --formulation paper)")
    road = _load_road(args, min_length_m=MPCConfig().horizon * args.ds)
    _log(args, f"ecocruise: DP and inverse optimization ({args.formulation} formulation) on {road.name} at Vref "
               f"{args.v_ref:g} m/s")
    if args.formulation == "eco":
        return _inverse_eco(args, road)
    veh = args.vehicle_params
    pre = pretuned_gamma(road, args.v_ref, veh, mpc_config=MPCConfig.for_vehicle(veh,
                                                                            terminal_weight=args.terminal_weight))
    inv = pre.inverse
    payload = {**inv.summary(), "dp_runtime_s": pre.dp.runtime_s, "vehicle": veh.name,
               "coast_model": veh.coast_model.name}
    text = (f"inverse optimization on {road.name} at {args.v_ref:g} m/s: {inv.n_windows} windows, gamma median "
            f"{payload['gamma_median']:.3e} (p05 {payload['gamma_p05']:.3e}, p95 {payload['gamma_p95']:.3e}), "
            f"zero {100 * payload['gamma_zero_fraction']:.1f} %, residual median {payload['residual_median']:.3f}, "
            f"{inv.runtime_s:.2f} s (DP {pre.dp.runtime_s:.2f} s)")
    if args.out:
        from ..evaluation import plot_inverse

        text = _write_outputs(args, payload, text, f"gamma_{road.name}", {
            "position_m": inv.position_m, "gamma": inv.gamma, "relative_residual": inv.relative_residual,
            "status": inv.status, "n_active_torque": inv.n_active_torque, "n_active_speed": inv.n_active_speed},
            lambda path: plot_inverse(inv, road, path))
    _emit(args, payload, text)
    return 0


def _inverse_eco(args: argparse.Namespace, road) -> int:  # noqa: ANN001
    from ..control import MPCConfig
    from ..tuning import pretuned_weight

    veh = args.vehicle_params
    pre = pretuned_weight(road, args.v_ref, veh, formulation="eco")
    inv = pre.inverse
    lam0 = pre.formulation.make_law(veh, args.v_ref, MPCConfig.for_vehicle(veh)).nominal_weight()
    payload = {"formulation": "eco", **inv.summary(), "lambda0_kg_s": lam0, "dp_runtime_s": pre.dp.runtime_s,
               "vehicle": veh.name, "coast_model": veh.coast_model.name}
    text = (f"inverse optimization (eco) on {road.name} at {args.v_ref:g} m/s: {inv.n_windows} windows, lambda median "
            f"{payload['lambda_median_kg_s']:.3e} kg/s = {payload['lambda_median_kg_s'] / lam0:.3f} lambda0 "
            f"(p05 {payload['lambda_p05_kg_s'] / lam0:.3f}, p95 {payload['lambda_p95_kg_s'] / lam0:.3f}), "
            f"degenerate {100 * payload['degenerate_fraction']:.1f} %, poor fits "
            f"{100 * payload['poor_fit_fraction']:.1f} %, residual median {payload['residual_median']:.3f}, "
            f"{inv.runtime_s:.2f} s (DP {pre.dp.runtime_s:.2f} s)")
    if args.out:
        from ..evaluation import plot_inverse

        text = _write_outputs(args, payload, text, f"lambda_{road.name}", {
            "position_m": inv.position_m, "lambda_kg_s": inv.lambda_kg_s, "lambda_ratio": inv.lambda_kg_s / lam0,
            "relative_residual": inv.relative_residual, "status": inv.status, "poor_fit": inv.poor_fit.astype(int),
            "n_active_torque": inv.n_active_torque, "n_active_speed": inv.n_active_speed, "n_coast": inv.n_coast},
            lambda path: plot_inverse(inv, road, path))
    _emit(args, payload, text)
    return 0


# ---------------------------------------------------------------------------------------------------
# simulate
# ---------------------------------------------------------------------------------------------------

def _setup_simulate(p: argparse.ArgumentParser) -> None:
    from ..evaluation import CONTROLLER_KINDS

    _add_road_source(p)
    p.add_argument("--v-ref", type=_finite_float, required=True, metavar="MPS", help="set point Vref [m/s]")
    p.add_argument("--controller", choices=CONTROLLER_KINDS, required=True,
                   help="pi: cruise control; acc: the PI with a constant-time-gap ACC over it (the baseline "
                        "follower behind --lead); lmpc: MPC with a fixed weight (--lambda, or --gamma with "
                        "--formulation paper); dp: DP torque open loop; ptmpc: the weight from inverse optimization "
                        "of the DP; atmpc: the weight from the neural tuner")
    _add_formulation(p, "'eco' (default): fuel per distance with the fuel cut-off, a price of time lambda, coasting "
                        "and average-speed holding; 'paper': the paper's LMPC with its weight gamma, as published")
    p.add_argument("--gamma", type=_finite_float, default=0.003,
                   help="paper LMPC fuel weight (default 0.003)")
    p.add_argument("--lambda", dest="lambda_kg_s", type=_finite_float, default=None, metavar="KG_S",
                   help="eco lmpc: price of time [kg/s] (default: the nominal lambda0(Vref) at which steady cruise "
                        "is optimal)")
    p.add_argument("--no-speed-feedback", action="store_true",
                   help="eco: do not trim lambda to hold the average speed (the run then drifts off Vref)")
    p.add_argument("--terminal-weight", type=_finite_float, default=0.0, metavar="W",
                   help="LMPC terminal-speed weight (0 = the paper's formulation)")
    p.add_argument("--dp-method", choices=("lagrange", "exact"), default="lagrange",
                   help="dp and ptmpc: the DP's method; " + _DP_METHOD_HELP)
    _add_dp_bounds(p, "dp and ptmpc: the DP's ")
    p.add_argument("--model", metavar="DIR", help="AT-MPC tuner model directory (default: the user's trained model "
                                                  "of the formulation, trained on first use)")
    p.add_argument("--allow-extrapolation", action="store_true",
                   help="let AT-MPC run at a set point outside the range its network was trained on (otherwise an "
                        "error: the network's gamma there is a guess)")
    p.add_argument("--out", metavar="DIR", help="write the trajectory (CSV) and a plot into DIR")
    p.add_argument("--lead", metavar="NAME|FILE",
                   help="a lead vehicle ahead: a built-in (pi-cruise, hard-brake, hwfet, cut-in) or a CSV file with "
                        "time_s (or distance_m) and speed_mps; a safety filter keeps every controller at the safe "
                        "distance behind it")
    p.add_argument("--t-gap", type=_finite_float, default=1.5, metavar="S",
                   help="time gap to the lead [s] (0.8-3, default 1.5)")
    p.add_argument("--lead-gap", type=_finite_float, default=None, metavar="M",
                   help="the lead's gap ahead of the ego at the start [m] (a file lead: default 100; built-ins: their "
                        "own, see docs/traffic.md)")
    p.add_argument("--lead-speed", type=_finite_float, default=None, metavar="MPS",
                   help="the built-in lead's speed [m/s] (pi-cruise: its set point, default 0.9 Vref; hard-brake and "
                        "cut-in: default Vref; hwfet: its average, default 0.95 Vref)")


def _lead_scenario(args: argparse.Namespace, road, veh, pi_gains):  # noqa: ANN001, ANN202
    """The lead and spacing policy of ``--lead`` (None, None without one)."""
    from dataclasses import replace

    from ..control import BUILTIN_LEADS, SpacingPolicy, builtin_lead
    from ..model import LeadScenario, load_lead_csv

    lead_given = args.lead is not None
    if not lead_given:
        if args.lead_gap is not None or args.lead_speed is not None:
            raise ValueError("--lead-gap and --lead-speed need --lead")
        return None, None
    policy = SpacingPolicy(t_gap_s=args.t_gap)
    if args.lead_gap is not None and not args.lead_gap > 0:
        raise ValueError(f"--lead-gap must be > 0 m (the lead starts ahead of the ego), got {args.lead_gap:g}")
    if args.lead in BUILTIN_LEADS:
        lead = builtin_lead(args.lead, road, args.v_ref, veh, policy=policy, lead_speed_mps=args.lead_speed,
                            pi_gains=pi_gains)
        if args.lead_gap is not None:
            if lead.is_cut_in:
                raise ValueError("--lead-gap does not apply to the cut-in lead (it enters 0.8 s ahead of the ego)")
            lead = replace(lead, initial_gap_m=args.lead_gap)
        return lead, policy
    if args.lead_speed is not None:
        raise ValueError("--lead-speed applies to the built-in leads; a lead file gives its own speeds")
    traj = load_lead_csv(args.lead)
    return LeadScenario(traj, initial_gap_m=100.0 if args.lead_gap is None else args.lead_gap), policy


def _sim_payload(res) -> dict[str, Any]:  # noqa: ANN001
    keys = ("road", "controller", "v_ref_mps", "distance_m", "time_s", "avg_speed_mps", "fuel_kg",
            "fuel_l_per_100km", "mpg", "v_start_mps", "v_end_mps", "ke_correction_kg", "fuel_ke_kg",
            "fuel_cut_time_s", "neutral_time_s", "drive_distance_m", "cut_distance_m", "neutral_distance_m",
            "mode_switches_per_km", "brake_energy_j", "coast_entries", "gear_shifts", "solve_ms_median", "solve_ms_p99",
            "solver_fallbacks",
            "solver_failures", "step_ms_median", "step_ms_p99", "speed_violation_max_mps", "energy_residual_rel",
            "runtime_s")
    summary = res.summary()
    return {k: summary[k] for k in keys}


def cmd_simulate(args: argparse.Namespace) -> int:
    from ..control import DEFAULT_EVAL_MARGIN_M, MPCConfig, simulate
    from ..evaluation import make_controller

    eco = args.formulation == "eco"
    if eco and args.lambda_kg_s is not None and args.lambda_kg_s <= 0:
        raise ValueError(f"--lambda must be a positive price of time [kg/s], got {args.lambda_kg_s:g}")
    road = _load_road(args, min_length_m=_closed_loop_length_m(args.ds))
    veh = args.vehicle_params
    cfg = MPCConfig.for_vehicle(veh, terminal_weight=args.terminal_weight)
    tuner = None
    if args.controller == "atmpc":
        from ..tuning import default_tuner

        tuner = default_tuner(args.model, log=lambda m: _log(args, m), progress=not args.json,
                              formulation=args.formulation, vehicle=veh)
        rng = tuner.v_ref_range_mps
        if rng is not None and not rng[0] <= args.v_ref <= rng[1] and not args.allow_extrapolation:
            raise ValueError(f"--v-ref {args.v_ref:g} m/s is outside the {rng[0]:g}..{rng[1]:g} m/s its network was "
                             "trained on; retrain with 'ecocruise train --set-points ...' or pass "
                             "--allow-extrapolation")
    dp = pretuned = None
    if args.controller in ("dp", "ptmpc") and (args.dp_method != "lagrange" or _dp_bounds_given(args)):
        from ..optimal import solve_dp
        from ..tuning import pretuned_weight

        bounds = _dp_bounds(args) if _dp_bounds_given(args) else None
        if args.controller == "dp":
            dp = solve_dp(road, args.v_ref, veh, bounds=bounds, method=args.dp_method)
        else:
            pretuned = pretuned_weight(road, args.v_ref, veh, mpc_config=cfg, formulation=args.formulation,
                                       dp_bounds=bounds, dp_method=args.dp_method)
    from ..control import PIGains
    from ..evaluation import vehicle_set_points

    # The vehicle's own PI baseline where it has one (the truck's downhill speed control), as reproduce runs it.
    sp = vehicle_set_points(veh)
    pi_gains = PIGains.for_vehicle(veh, brake_offset_mps=sp.pi_brake_offset_mps) if sp is not None else None
    lead, spacing = _lead_scenario(args, road, veh, pi_gains)
    ctrl = make_controller(args.controller, road, args.v_ref, veh, gamma=args.lambda_kg_s if eco else args.gamma,
                           mpc_config=cfg, tuner=tuner, formulation=args.formulation, dp=dp, pretuned=pretuned,
                           speed_feedback=False if args.no_speed_feedback else None, pi_gains=pi_gains,
                           spacing=spacing)
    _log(args, f"ecocruise: {ctrl.name} on {road.name} ({road.length_m / 1000:.1f} km) at {args.v_ref:g} m/s, "
               f"{veh.name}")
    from ..plant import PlantParams

    res = simulate(road, ctrl, args.v_ref, plant_params=PlantParams(vehicle=veh), progress=not args.json,
                   lead=lead, spacing=spacing)
    payload = _sim_payload(res)
    payload["vehicle"] = veh.name
    payload["coast_model"] = veh.coast_model.name
    text = (f"{res.controller} on {res.road_name} (first {payload['distance_m'] / 1000:.2f} km): avg "
            f"{payload['avg_speed_mps']:.3f} m/s (ends at {payload['v_end_mps']:.2f}), "
            f"fuel {payload['fuel_kg']:.4f} kg "
            f"({payload['fuel_ke_kg']:.4f} kg kinetic-energy corrected) = "
            f"{payload['fuel_l_per_100km']:.3f} L/100 km = {payload['mpg']:.2f} mpg, {payload['gear_shifts']} shifts")
    if np.isfinite(payload["solve_ms_median"]):
        text += (f", QP solve {payload['solve_ms_median']:.3f} ms median / {payload['solve_ms_p99']:.3f} ms p99, "
                 f"{payload['solver_fallbacks']} fallbacks")
    if res.following is not None:
        from dataclasses import asdict

        f = res.following
        payload["following"] = asdict(f)
        text += (f"; behind lead {f.lead!r}: gap >= {f.min_gap_m:.1f} m, time gap >= {f.min_time_gap_s:.2f} s, "
                 f"{f.close_time_s:.1f} s ({100 * f.close_distance_share:.1f} % of the distance) below "
                 f"{f.t_gap_s:g} s, "
                 f"{f.violations} safe-distance violations, safety filter active {f.filter_active_s:.1f} s")
    if res.limits is not None:
        from dataclasses import asdict

        lim = res.limits
        payload["limits"] = asdict(lim)
        text += (f"; speed limits: at most {lim.max_excess_mps:+.2f} m/s over the cap (allowance "
                 f"{lim.allowance_mps:g}), {lim.violations} violations, ceiling active {lim.filter_active_s:.1f} s")
    if args.out:
        from ..evaluation import plot_simulation, simulation_columns, write_json

        stem = f"sim_{road.name}_{args.controller}"
        text = _write_outputs(args, payload, text, stem, simulation_columns(res),
                              lambda path: plot_simulation([res], path, road))
        # The run's description beside its trajectory: what 'ecocruise crosscheck' needs to drive it again
        # (the set point, the road's source, the evaluated stretch).
        side = write_json(Path(args.out) / f"{stem}.json",
                          {**payload, "kind": args.controller, "formulation": args.formulation,
                           "vehicle_input": _reloadable_input(args.vehicle_spec or "paper-escape"),
                           "road_source": road.source, "road_input": _reloadable_input(args.road), "ds_m": road.ds_m,
                           "smooth_window_m": args.smooth_window, "eval_margin_m": DEFAULT_EVAL_MARGIN_M})
        payload["files"].append(str(side))
    _emit(args, payload, text)
    return 0
