"""The ``ecocruise`` command.

Every command accepts ``--json`` and then prints exactly one JSON object on stdout; logs, warnings and
progress go to stderr. Bad input (a malformed road file, impossible bounds) prints one line
``ecocruise: error: ...`` on stderr and exits with code 2, without a traceback (set ``ECOCRUISE_DEBUG=1``
to see one).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from ._json import jsonable

EXIT_USAGE = 2
#: Exit code after Ctrl-C (128 + SIGINT, as shells report it).
EXIT_INTERRUPTED = 130


class _ArgumentParser(argparse.ArgumentParser):
    """argparse, but usage errors are one line and exit 2 like every other input error."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"ecocruise: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(EXIT_USAGE)


def _finite_float(text: str) -> float:
    """argparse type: a finite number (``inf`` and ``nan`` parse as floats but are no speed, weight or length)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def _emit(args: argparse.Namespace, payload: dict[str, Any], text: str) -> None:
    if args.json:
        sys.stdout.write(json.dumps(jsonable(payload), allow_nan=False) + "\n")
    else:
        sys.stdout.write(text.rstrip("\n") + "\n")


def _log(args: argparse.Namespace, message: str) -> None:
    """A progress/log line on stderr (kept under --json too: stdout stays a single JSON object)."""
    sys.stderr.write(message + "\n")


def _check_output_path(path: str | None, flag: str, folder: bool) -> None:
    """Fail on an unusable output path before any work: ``folder`` paths must be (or become) folders, others files.

    Raises ``ValueError`` naming the option when the path exists with the wrong kind, or when the nearest
    existing folder above it cannot be written.
    """
    if path is None:
        return
    p = Path(path).expanduser()
    if p.exists():
        if folder and not p.is_dir():
            raise ValueError(f"{flag} {path}: exists and is not a folder")
        if not folder and p.is_dir():
            raise ValueError(f"{flag} {path}: is a folder; give a file name such as {Path(path) / 'plot.png'}")
        target = p if p.is_dir() else p.parent
    else:
        target = p.parent
        while not target.exists() and target != target.parent:
            target = target.parent
        if not target.is_dir():
            raise ValueError(f"{flag} {path}: {target} is not a folder")
    if not os.access(target, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {path}: {target} is not writable")


def _check_set_point(v_ref_mps: float, vehicle=None) -> None:  # noqa: ANN001
    """A set point must be positive and one the vehicle can hold on the flat (else one error line, exit 2)."""
    from .vehicle import FORD_ESCAPE_2015, max_sustained_speed_mps

    if v_ref_mps <= 0:
        raise ValueError(f"--v-ref must be a positive speed [m/s], got {v_ref_mps:g}")
    top = max_sustained_speed_mps(FORD_ESCAPE_2015 if vehicle is None else vehicle)
    if v_ref_mps > top:
        raise ValueError(f"--v-ref {v_ref_mps:g} m/s is above the {top:.1f} m/s the vehicle can sustain on the flat "
                         "in any gear")


def _add_vehicle(p: argparse.ArgumentParser, repeat: bool = False) -> None:
    """``--vehicle NAME|FILE``: a built-in vehicle or a vehicle file; ``_main`` loads it into ``args.vehicle_params``
    (or, repeatable, ``args.vehicles_params``) before the work, so that a bad file is one error line, exit 2."""
    what = ("vehicle: a built-in name (see 'ecocruise vehicles') or a vehicle file (.toml, see 'ecocruise vehicle'); "
            "default paper-escape, the paper's")
    if repeat:
        p.add_argument("--vehicle", dest="vehicle_specs", action="append", default=None, metavar="NAME|FILE",
                       help=what + " (repeatable: each vehicle is run and compared; a full run without it runs every "
                                   "built-in vehicle)")
    else:
        p.add_argument("--vehicle", dest="vehicle_spec", default=None, metavar="NAME|FILE", help=what)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
    sys.stderr.write(f"ecocruise: warning: {message}\n")


# ---------------------------------------------------------------------------------------------------
# roads / road
# ---------------------------------------------------------------------------------------------------

def _add_road_source(p: argparse.ArgumentParser, flag: str | None = "--road") -> None:
    what = "built-in road name (see 'ecocruise roads') or a .csv/.gpx file"
    if flag is None:
        p.add_argument("road", metavar="NAME|FILE", help=what)
    else:
        p.add_argument(flag, dest="road", required=True, metavar="NAME|FILE", help=what)
    p.add_argument("--ds", type=_finite_float, default=30.0, metavar="M", help="position step [m] (default 30)")
    p.add_argument("--smooth-window", type=_finite_float, default=None, metavar="M",
                   help="smoothing window [m] for the profile (elevation input is always smoothed; default window "
                        "documented in roads_io)")


def _reloadable_input(arg: str) -> str:
    """A ``--road`` or ``--vehicle`` argument as it can be loaded again from elsewhere: a built-in name, or an
    absolute path."""
    path = Path(arg).expanduser()
    return str(path.resolve()) if path.exists() else arg


def _load_road(args: argparse.Namespace, min_length_m: float = 0.0):  # noqa: ANN202
    """Load the road of ``--road``; a road shorter than ``min_length_m`` (e.g. a preview) is an input error."""
    from .roads_io import check_preview, load_road

    road = load_road(args.road, ds_m=args.ds, smooth_window_m=args.smooth_window)
    if min_length_m > 0:
        check_preview(road, int(np.ceil(min_length_m / road.ds_m - 1e-9)), source=args.road)
    return road


def _closed_loop_length_m(ds_m: float) -> float:
    """Shortest road for a closed-loop run: the 3-km evaluation margin (the longest preview) plus one MPC horizon."""
    from .mpc import MPCConfig
    from .simulate import DEFAULT_EVAL_MARGIN_M

    return DEFAULT_EVAL_MARGIN_M + MPCConfig().horizon * ds_m


def _write_outputs(args: argparse.Namespace, payload: dict[str, Any], text: str, stem: str,
                   columns: dict[str, np.ndarray], plot: Callable[[Path], Path]) -> str:
    """Write ``--out DIR/stem.csv`` (the columns) and ``DIR/stem.png`` (``plot(path)``); list them in the payload."""
    from .report import write_csv

    out = Path(args.out)
    csv = write_csv(out / f"{stem}.csv", columns)
    png = plot(out / f"{stem}.png")
    payload["files"] = [str(csv), str(png)]
    return text + f"\nwrote {csv} and {png}"


def _road_payload(road) -> dict[str, Any]:  # noqa: ANN001
    st = road.stats()
    return {
        "road": road.name, "source": road.source, "length_m": st.length_m, "ds_m": st.ds_m,
        "n_segments": st.n_segments, "grade_min": st.grade_min, "grade_max": st.grade_max,
        "grade_mean_abs": st.grade_mean_abs, "grade_std": st.grade_std,
        "elevation_gain_m": st.elevation_gain_m, "elevation_loss_m": st.elevation_loss_m,
        "elevation_min_m": st.elevation_min_m, "elevation_max_m": st.elevation_max_m,
    }


def cmd_roads(args: argparse.Namespace) -> int:
    from .roads_io import BUILTIN_ROADS, builtin_road

    rows = []
    for name, description in BUILTIN_ROADS.items():
        st = builtin_road(name).stats()
        rows.append({"name": name, "description": description, "length_m": st.length_m,
                     "grade_min": st.grade_min, "grade_max": st.grade_max})
    text = "\n".join(f"{r['name']:<5} {r['length_m'] / 1000:7.1f} km  grade {100 * r['grade_min']:+5.1f} .. "
                     f"{100 * r['grade_max']:+5.1f} %  {r['description']}" for r in rows)
    _emit(args, {"roads": rows}, text)
    return 0


def cmd_road(args: argparse.Namespace) -> int:
    road = _load_road(args)
    payload = _road_payload(road)
    if args.plot:
        from .report import plot_road

        payload["plot"] = str(plot_road(road, args.plot))
    text = (f"road {road.name} ({road.source or 'built-in'})\n"
            f"  length        {payload['length_m'] / 1000:.2f} km ({road.n_segments} x {road.ds_m:g} m)\n"
            f"  grade         {100 * payload['grade_min']:+.2f} .. {100 * payload['grade_max']:+.2f} %, "
            f"mean |grade| {100 * payload['grade_mean_abs']:.2f} %, std {100 * payload['grade_std']:.2f} %\n"
            f"  elevation     +{payload['elevation_gain_m']:.0f} m / -{payload['elevation_loss_m']:.0f} m "
            f"({payload['elevation_min_m']:.0f} .. {payload['elevation_max_m']:.0f} m)")
    if args.plot:
        text += f"\n  plot          {payload['plot']}"
    _emit(args, payload, text)
    return 0


# ---------------------------------------------------------------------------------------------------
# dp
# ---------------------------------------------------------------------------------------------------

def _float_list(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one number")
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"every value must be a finite number, got {text!r}")
    return values


#: The DP's bound options (``dp`` and ``simulate``), flag -> help.
_DP_BOUND_FLAGS = (
    ("--v-min", "lowest speed [m/s] (default Vref-3)"),
    ("--v-max", "highest speed [m/s] (default Vref+3)"),
    ("--v-avg-min", "lowest average speed [m/s] (default Vref-1.5)"),
    ("--v-avg-max", "highest average speed [m/s] (default Vref+1.5)"),
    ("--torque-min", "lowest torque [Nm] (default -250)"),
    ("--torque-max", "highest 6th-gear-equivalent torque [Nm] (default: what the powertrain delivers at each "
                     "speed in any gear, T6_max(V))"),
    ("--v-init", "initial speed [m/s] (default Vref)"),
)
_DP_METHOD_HELP = "1-D DP with a multiplier on time (default) or the exact 2-D DP over speed and lag"


def _add_dp_bounds(p: argparse.ArgumentParser, prefix: str = "") -> None:
    for flag, what in _DP_BOUND_FLAGS:
        p.add_argument(flag, type=_finite_float, default=None, metavar="X", help=prefix + what)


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


def _dp_bounds_given(args: argparse.Namespace) -> bool:
    """Whether any DP bound option was given (else each path keeps its own default bounds)."""
    return any(getattr(args, flag[2:].replace("-", "_")) is not None for flag, _ in _DP_BOUND_FLAGS)


def _dp_bounds(args: argparse.Namespace):  # noqa: ANN202
    from .dp import DPBounds

    v = args.v_ref
    b = DPBounds.around(v, torque_min_nm=-250.0 if args.torque_min is None else args.torque_min,
                        torque_max_nm=args.torque_max,
                        v_init_mps=args.v_init)
    changes = {k: getattr(args, a) for k, a in (("v_min_mps", "v_min"), ("v_max_mps", "v_max"),
                                                ("v_avg_min_mps", "v_avg_min"), ("v_avg_max_mps", "v_avg_max"))
               if getattr(args, a) is not None}
    if changes:
        import dataclasses

        b = dataclasses.replace(b, **changes)
    b.check_reference(v)
    return b


def _economy(fuel_kg: float, distance_m: float) -> dict[str, float]:
    from .units import l_per_100km, mpg_us

    return {"fuel_l_per_100km": l_per_100km(fuel_kg, distance_m), "mpg": mpg_us(fuel_kg, distance_m)}


# ---------------------------------------------------------------------------------------------------
# vehicles / vehicle
# ---------------------------------------------------------------------------------------------------

def cmd_vehicles(args: argparse.Namespace) -> int:
    from .vehicle_io import BUILTIN_VEHICLES, builtin_vehicle
    from .vehicle_summary import summarize_vehicle

    rows = []
    for name, description in BUILTIN_VEHICLES.items():
        summary = summarize_vehicle(builtin_vehicle(name)).to_json()
        rows.append({"key": name, "description": description, **summary})
    lines = [f"{'name':16s} {'mass kg':>8s} {'fuel map':10s} {'peak eff':>8s}  steady-cruise economy  description"]
    for r in rows:
        economy = ", ".join(f"{c['mpg']:.1f}" for c in r["cruise"])
        speeds = "/".join(f"{c['speed_mps']:g}" for c in r["cruise"])
        lines.append(f"{r['key']:16s} {r['mass_kg']:8.0f} {r['fuel_map_kind']:10s} "
                     f"{100 * r['peak_brake_efficiency']:7.1f}%  {economy} mpg @ {speeds} m/s  {r['description']}")
    _emit(args, {"vehicles": rows}, "\n".join(lines))
    return 0


def _setup_vehicle(p: argparse.ArgumentParser) -> None:
    p.add_argument("vehicle_input", metavar="NAME|FILE", help="built-in vehicle name (see 'ecocruise vehicles') or a "
                                                              "vehicle file (.toml)")
    p.add_argument("--plot", metavar="FILE.png", help="write the engine's BSFC map with the full-load curve and the "
                                                      "top-gear cruise line to a PNG")
    p.add_argument("--write", metavar="FILE.toml", help="write the vehicle as a vehicle file (a template to edit)")


def cmd_vehicle(args: argparse.Namespace) -> int:
    from .vehicle_io import load_vehicle, vehicle_key, write_vehicle
    from .vehicle_summary import summarize_vehicle

    veh = load_vehicle(args.vehicle_input)
    summary = summarize_vehicle(veh).to_json()
    payload: dict[str, Any] = {"key": vehicle_key(veh), **summary}
    lines = [f"{veh.name} ({payload['key']})",
             f"  mass {summary['mass_kg']:.0f} kg; road load alpha0..4 = "
             + ", ".join(f"{a:.5g}" for a in summary["alphas"]),
             f"  gears {', '.join(f'{g:g}' for g in summary['gear_ratios'])}; final drive "
             f"{summary['final_drive']:.4f}; wheel radius {summary['wheel_radius_m']:.3f} m",
             f"  fuel map: {summary['fuel_map_kind']}; peak full-load torque {summary['peak_torque_nm']:.1f} Nm; "
             f"peak brake efficiency {100 * summary['peak_brake_efficiency']:.1f} %",
             "  steady cruise on the flat:"]
    for c in summary["cruise"]:
        lines.append(f"    {c['speed_mps']:5.1f} m/s: gear {c['gear']}, {c['engine_speed_rpm']:.0f} rpm, "
                     f"{c['torque_nm']:.1f} Nm, {c['fuel_rate_kg_h']:.3f} kg/h = {c['l_per_100km']:.2f} L/100 km "
                     f"= {c['mpg']:.1f} mpg")
    if summary.get("fuel_map_source"):
        lines.append(f"  source: {summary['fuel_map_source']}")
    files = []
    if args.plot:
        from .report import plot_vehicle_map

        files.append(str(plot_vehicle_map(veh, args.plot)))
    if args.write:
        target = Path(args.write).expanduser()
        if target.is_dir():
            raise ValueError(f"--write {target} is a folder")
        write_vehicle(veh, target)
        files.append(str(target))
    if files:
        payload["files"] = files
        lines.append("wrote " + " and ".join(files))
    _emit(args, payload, "\n".join(lines))
    return 0


def cmd_dp(args: argparse.Namespace) -> int:
    from .dp import DPGrid, dp_frontier, solve_dp

    road = _load_road(args)
    bounds = _dp_bounds(args)
    grid = DPGrid() if args.v_step is None else DPGrid(v_step_mps=args.v_step)
    veh = args.vehicle_params
    _log(args, f"ecocruise: DP ({args.method}) on {road.name}, {road.length_m / 1000:.1f} km, Vref {args.v_ref:g} m/s "
               f"({veh.name})")
    sol = solve_dp(road, args.v_ref, veh, bounds=bounds, method=args.method, grid=grid)
    payload: dict[str, Any] = {
        "road": road.name, "v_ref_mps": args.v_ref, "vehicle": veh.name, "method": sol.method,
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
        from .report import plot_dp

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


def _add_formulation(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--formulation", choices=("eco", "paper"), default="eco", help="MPC formulation; " + what)


def cmd_inverse(args: argparse.Namespace) -> int:
    from .experiments import pretuned_gamma
    from .mpc import MPCConfig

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
    payload = {**inv.summary(), "dp_runtime_s": pre.dp.runtime_s}
    text = (f"inverse optimization on {road.name} at {args.v_ref:g} m/s: {inv.n_windows} windows, gamma median "
            f"{payload['gamma_median']:.3e} (p05 {payload['gamma_p05']:.3e}, p95 {payload['gamma_p95']:.3e}), "
            f"zero {100 * payload['gamma_zero_fraction']:.1f} %, residual median {payload['residual_median']:.3f}, "
            f"{inv.runtime_s:.2f} s (DP {pre.dp.runtime_s:.2f} s)")
    if args.out:
        from .report import plot_inverse

        text = _write_outputs(args, payload, text, f"gamma_{road.name}", {
            "position_m": inv.position_m, "gamma": inv.gamma, "relative_residual": inv.relative_residual,
            "status": inv.status, "n_active_torque": inv.n_active_torque, "n_active_speed": inv.n_active_speed},
            lambda path: plot_inverse(inv, road, path))
    _emit(args, payload, text)
    return 0


def _inverse_eco(args: argparse.Namespace, road) -> int:  # noqa: ANN001
    from .inverse import pretuned_weight
    from .mpc import MPCConfig

    veh = args.vehicle_params
    pre = pretuned_weight(road, args.v_ref, veh, formulation="eco")
    inv = pre.inverse
    lam0 = pre.formulation.make_law(veh, args.v_ref, MPCConfig.for_vehicle(veh)).nominal_weight()
    payload = {"formulation": "eco", **inv.summary(), "lambda0_kg_s": lam0, "dp_runtime_s": pre.dp.runtime_s}
    text = (f"inverse optimization (eco) on {road.name} at {args.v_ref:g} m/s: {inv.n_windows} windows, lambda median "
            f"{payload['lambda_median_kg_s']:.3e} kg/s = {payload['lambda_median_kg_s'] / lam0:.3f} lambda0 "
            f"(p05 {payload['lambda_p05_kg_s'] / lam0:.3f}, p95 {payload['lambda_p95_kg_s'] / lam0:.3f}), "
            f"degenerate {100 * payload['degenerate_fraction']:.1f} %, poor fits "
            f"{100 * payload['poor_fit_fraction']:.1f} %, residual median {payload['residual_median']:.3f}, "
            f"{inv.runtime_s:.2f} s (DP {pre.dp.runtime_s:.2f} s)")
    if args.out:
        from .report import plot_inverse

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
    from .experiments import CONTROLLER_KINDS

    _add_road_source(p)
    p.add_argument("--v-ref", type=_finite_float, required=True, metavar="MPS", help="set point Vref [m/s]")
    p.add_argument("--controller", choices=CONTROLLER_KINDS, required=True,
                   help="pi: cruise control; lmpc: MPC with a fixed weight (--lambda, or --gamma with --formulation "
                        "paper); dp: DP torque open loop; ptmpc: the weight from inverse optimization of the DP; "
                        "atmpc: the weight from the neural tuner")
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


def _sim_payload(res) -> dict[str, Any]:  # noqa: ANN001
    keys = ("road", "controller", "v_ref_mps", "distance_m", "time_s", "avg_speed_mps", "fuel_kg",
            "fuel_l_per_100km", "mpg", "v_start_mps", "v_end_mps", "ke_correction_kg", "fuel_ke_kg",
            "fuel_cut_time_s", "coast_entries", "gear_shifts", "solve_ms_median", "solve_ms_p99", "solver_fallbacks",
            "solver_failures", "step_ms_median", "step_ms_p99", "speed_violation_max_mps", "energy_residual_rel",
            "runtime_s")
    summary = res.summary()
    return {k: summary[k] for k in keys}


def cmd_simulate(args: argparse.Namespace) -> int:
    from .experiments import make_controller
    from .mpc import MPCConfig
    from .simulate import DEFAULT_EVAL_MARGIN_M, simulate

    eco = args.formulation == "eco"
    if eco and args.lambda_kg_s is not None and args.lambda_kg_s <= 0:
        raise ValueError(f"--lambda must be a positive price of time [kg/s], got {args.lambda_kg_s:g}")
    road = _load_road(args, min_length_m=_closed_loop_length_m(args.ds))
    veh = args.vehicle_params
    cfg = MPCConfig.for_vehicle(veh, terminal_weight=args.terminal_weight)
    tuner = None
    if args.controller == "atmpc":
        from .dataset import default_tuner

        tuner = default_tuner(args.model, log=lambda m: _log(args, m), progress=not args.json,
                              formulation=args.formulation, vehicle=veh)
        rng = tuner.v_ref_range_mps
        if rng is not None and not rng[0] <= args.v_ref <= rng[1] and not args.allow_extrapolation:
            raise ValueError(f"--v-ref {args.v_ref:g} m/s is outside the {rng[0]:g}..{rng[1]:g} m/s its network was "
                             "trained on; retrain with 'ecocruise train --set-points ...' or pass "
                             "--allow-extrapolation")
    dp = pretuned = None
    if args.controller in ("dp", "ptmpc") and (args.dp_method != "lagrange" or _dp_bounds_given(args)):
        from .dp import solve_dp
        from .inverse import pretuned_weight

        bounds = _dp_bounds(args) if _dp_bounds_given(args) else None
        if args.controller == "dp":
            dp = solve_dp(road, args.v_ref, veh, bounds=bounds, method=args.dp_method)
        else:
            pretuned = pretuned_weight(road, args.v_ref, veh, mpc_config=cfg, formulation=args.formulation,
                                       dp_bounds=bounds, dp_method=args.dp_method)
    ctrl = make_controller(args.controller, road, args.v_ref, veh, gamma=args.lambda_kg_s if eco else args.gamma,
                           mpc_config=cfg, tuner=tuner, formulation=args.formulation, dp=dp, pretuned=pretuned,
                           speed_feedback=False if args.no_speed_feedback else None)
    _log(args, f"ecocruise: {ctrl.name} on {road.name} ({road.length_m / 1000:.1f} km) at {args.v_ref:g} m/s, "
               f"{veh.name}")
    from .plant import PlantParams

    res = simulate(road, ctrl, args.v_ref, plant_params=PlantParams(vehicle=veh), progress=not args.json)
    payload = _sim_payload(res)
    payload["vehicle"] = veh.name
    text = (f"{res.controller} on {res.road_name} (first {payload['distance_m'] / 1000:.2f} km): avg "
            f"{payload['avg_speed_mps']:.3f} m/s (ends at {payload['v_end_mps']:.2f}), "
            f"fuel {payload['fuel_kg']:.4f} kg "
            f"({payload['fuel_ke_kg']:.4f} kg kinetic-energy corrected) = "
            f"{payload['fuel_l_per_100km']:.3f} L/100 km = {payload['mpg']:.2f} mpg, {payload['gear_shifts']} shifts")
    if np.isfinite(payload["solve_ms_median"]):
        text += (f", QP solve {payload['solve_ms_median']:.3f} ms median / {payload['solve_ms_p99']:.3f} ms p99, "
                 f"{payload['solver_fallbacks']} fallbacks")
    if args.out:
        from .report import plot_simulation, simulation_columns, write_json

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


# ---------------------------------------------------------------------------------------------------
# train
# ---------------------------------------------------------------------------------------------------

def _setup_train(p: argparse.ArgumentParser) -> None:
    from .dataset import DEFAULT_SET_POINTS_MPS, QUICK_LENGTH_M, QUICK_MAX_EPOCHS
    from .tuner import TunerConfig

    _add_formulation(p, "the weight the network learns: 'eco' (default), the eco MPC's relative price of time "
                        "lambda/lambda0; 'paper', the paper LMPC's gamma")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="model directory (default: the user's default model of the formulation, which 'simulate "
                        "--controller atmpc' uses without --model)")
    p.add_argument("--set-points", type=_float_list, default=None, metavar="V1,V2,...",
                   help="speed set points [m/s] (default " + ",".join(f"{v:g}" for v in DEFAULT_SET_POINTS_MPS) + ")")
    p.add_argument("--road", default="trp", metavar="NAME|FILE", help="training road (default trp, the paper's)")
    p.add_argument("--length-km", type=_finite_float, default=None, metavar="KM",
                   help=f"use only the first KM km of the road (default: all of it; {QUICK_LENGTH_M / 1000:g} with "
                        "--quick)")
    p.add_argument("--epochs", type=int, default=None, metavar="N",
                   help=f"most training epochs (default {TunerConfig().max_epochs}; {QUICK_MAX_EPOCHS} with --quick)")
    p.add_argument("--quick", action="store_true",
                   help=f"a short run: the first {QUICK_LENGTH_M / 1000:g} km of the road at the same set points and "
                        f"{QUICK_MAX_EPOCHS} epochs")
    p.add_argument("--scheduler", metavar="ADDR", default=None,
                   help="compute the DP units on a Dask distributed cluster, e.g. tcp://HOST:8786 (needs the "
                        "'cluster' extra; default: a local process pool)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="size of the local process pool (default: the CPU count)")


def cmd_train(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from .dataset import QUICK_LENGTH_M, QUICK_MAX_EPOCHS, DatasetSpec, default_model_dir, train_tuner, training_summary
    from .tuner import TunerConfig
    from .tuner import target_of_formulation as tuner_target

    t0 = time.perf_counter()
    length_m = args.length_km * 1000.0 if args.length_km is not None else (QUICK_LENGTH_M if args.quick else None)
    veh = args.vehicle_params
    spec_kw: dict[str, Any] = {"road": args.road, "length_m": length_m, "formulation": args.formulation,
                               "params": veh}
    if args.set_points is not None:
        spec_kw["set_points_mps"] = tuple(args.set_points)
    spec = DatasetSpec(**spec_kw)
    epochs = args.epochs if args.epochs is not None else (QUICK_MAX_EPOCHS if args.quick else None)
    cfg = TunerConfig() if epochs is None else TunerConfig(max_epochs=epochs)
    out = Path(args.out).expanduser() if args.out else default_model_dir(args.formulation, veh)
    where = "all of it" if length_m is None else f"first {length_m / 1000:g} km"
    _log(args, f"ecocruise: training the {tuner_target(args.formulation)} tuner ({args.formulation} formulation) "
               f"for {veh.name} on {spec.road} ({where}) at "
               f"{','.join(f'{v:g}' for v in spec.set_points_mps)} m/s, at most {cfg.max_epochs} epochs, into {out}")
    tuner, report, ds = train_tuner(spec, cfg, out_dir=out, scheduler=args.scheduler, progress=not args.json,
                                    max_workers=args.workers, log=lambda m: _log(args, m))
    payload = training_summary(tuner, report, ds, out, time.perf_counter() - t0)
    text = (f"trained the {tuner.target} tuner ({args.formulation} formulation) on {payload['n_samples']} samples "
            f"({ds.road_name}, "
            f"{len(spec.set_points_mps)} set points) in {payload['runtime_s']:.1f} s "
            f"(dataset {payload['dataset_runtime_s']:.1f} s, {payload['units_cached']} of "
            f"{payload['units_cached'] + payload['units_computed']} units cached; {payload['epochs_run']} epochs)\n"
            f"  test MSE {payload['test_mse']:.3e} (scaled {payload['test_mse_scaled']:.3e}), "
            f"MAE {payload['test_mae']:.3e} (scaled {payload['test_mae_scaled']:.3e})\n"
            f"  model in {out}")
    _emit(args, payload, text)
    return 0


# ---------------------------------------------------------------------------------------------------
# reproduce
# ---------------------------------------------------------------------------------------------------

def _setup_reproduce(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", metavar="DIR", default="ecocruise-reproduce",
                   help="output folder (default ./ecocruise-reproduce)")
    p.add_argument("--quick", action="store_true",
                   help="smoke-test size: the first 12 km of each road, 4 fixed gammas, the quick network (kept "
                        "apart from the default model); under a minute on two cores")
    p.add_argument("--scheduler", metavar="ADDR", default=None,
                   help="compute the network's training set and the evaluation grid on a Dask distributed cluster, "
                        "e.g. tcp://HOST:8786 (default: a local process pool)")
    p.add_argument("--set-points", type=_float_list, default=None, metavar="V1,V2,...",
                   help="also evaluate every road at these set points [m/s] (full run default 20,25,30; --quick "
                        "default none: each road at its own set point only)")
    p.add_argument("--serial", action="store_true",
                   help="run the evaluation grid in this process instead of a local process pool")
    p.add_argument("--dp-method", choices=("lagrange", "exact"), default="lagrange",
                   help="the evaluation grid's DP (pre-tuned weights, DP replay, frontier): " + _DP_METHOD_HELP
                        + "; 'exact' enforces the per-step average-speed bounds that 'lagrange' only reports")
    p.add_argument("--dp-speed-halfwidth", type=_finite_float, default=None, metavar="MPS",
                   help="speed band of the grid's DPs, Vref +- MPS (default 3; soft where a road cannot keep it)")
    p.add_argument("--crosscheck", choices=("fastsim",), default=None,
                   help="also drive every run through NREL FASTSim (the matched vehicle; needs the fastsim extra) and "
                        "report both models' savings")
    p.add_argument("--road", dest="roads", action="append", default=None, metavar="NAME|FILE",
                   help="evaluate this road instead of the paper's rp1, rp2 and arp (repeatable; each needs a "
                        "--v-ref, paired in order)")
    p.add_argument("--v-ref", dest="v_refs", action="append", type=_finite_float, default=None, metavar="MPS",
                   help="set point [m/s] of the --road at the same position")


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .experiments import ReproduceConfig, check_case
    from .reproduce import reproduce
    from .roads_io import load_road

    roads_in, v_refs = args.roads or [], args.v_refs or []
    if len(roads_in) != len(v_refs):
        raise ValueError(f"--road and --v-ref must come in pairs: got {len(roads_in)} --road and {len(v_refs)} "
                         "--v-ref")
    cfg = ReproduceConfig.quick_run() if args.quick else ReproduceConfig.full()
    changes: dict[str, object] = {}
    if args.set_points is not None:
        changes["set_points_mps"] = tuple(args.set_points)
    if args.serial:
        changes["executor"] = "serial"
    if args.dp_method != "lagrange":
        changes["dp_method"] = args.dp_method
    if args.dp_speed_halfwidth is not None:
        changes["dp_speed_halfwidth_mps"] = args.dp_speed_halfwidth
    if args.crosscheck is not None:
        from . import crosscheck as cc

        try:
            cc.import_fastsim()  # fail before the long work
        except ImportError as exc:
            raise ValueError(str(exc).splitlines()[0]) from None
        changes["crosscheck"] = args.crosscheck
    if changes:
        cfg = dataclasses.replace(cfg, **changes)
    cases = None
    if roads_in:
        cases = []
        for name, v in zip(roads_in, v_refs, strict=True):
            road = load_road(name)
            check_case(road, v, cfg)  # bad input fails here, before the network is trained
            cases.append((road, v))
    quiet = bool(args.json)

    def log(message: str) -> None:
        _log(args, message if message.startswith("ecocruise:") else f"ecocruise: {message}")

    from .vehicle_io import BUILTIN_VEHICLES, builtin_vehicle

    vehicles = list(args.vehicles_params)
    if not vehicles:
        # The full run compares every built-in vehicle (does a conclusion depend on the fuel map?); the quick one
        # is the smoke test of the paper's.
        vehicles = [builtin_vehicle(n) for n in (BUILTIN_VEHICLES if not args.quick else ("paper-escape",))]
    if len(vehicles) > 1:
        return _reproduce_vehicles(args, vehicles, cfg, cases, log)
    cfg = dataclasses.replace(cfg, vehicle=vehicles[0])
    res = reproduce(args.out, scheduler=args.scheduler, roads=cases, progress=not quiet, log=None if quiet else log,
                    config=cfg)
    payload = res.to_json()
    _emit(args, payload, "\n".join(_reproduce_lines(args, res)))
    return 0


def _reproduce_vehicles(args: argparse.Namespace, vehicles: list, cfg, cases, log) -> int:  # noqa: ANN001
    """``reproduce`` with several vehicles: each one's run, then the table of their equal-speed savings."""
    from .reproduce import reproduce_vehicles

    quiet = bool(args.json)
    comp = reproduce_vehicles(args.out, vehicles, config=cfg, scheduler=args.scheduler, roads=cases,
                              progress=not quiet, log=None if quiet else log)
    lines: list[str] = []
    for res in comp.results.values():
        lines += [f"== {res.config.vehicle.name}"] + _reproduce_lines(args, res)
    lines.append("equal-speed savings against each vehicle's own PI line [%]:")
    keys = list(comp.results)
    lines.append(f"  {'case':9s} {'controller':12s} " + " ".join(f"{k:>16s}" for k in keys))
    table: dict[tuple[str, str], dict[str, float]] = {}
    for r in comp.rows:
        table.setdefault((f"{r['road']}@{r['v_ref_mps']:g}", str(r["controller"])), {})[str(r["vehicle_key"])] = \
            float(r["saving_vs_pi_equal_speed_pct"])
    for (case, ctrl), by_vehicle in table.items():
        cells = " ".join(f"{by_vehicle.get(k, math.nan):+16.2f}" for k in keys)
        lines.append(f"  {case:9s} {ctrl:12s} {cells}")
    lines.append(f"  comparison: {comp.files['comparison_html']}")
    _emit(args, comp.to_json(), "\n".join(lines))
    return 0


def _reproduce_lines(args: argparse.Namespace, res) -> list[str]:  # noqa: ANN001
    """The text summary of one vehicle's ``reproduce``: every row, the claims, the report's path."""
    lines = [f"reproduce{' (quick)' if args.quick else ''}: {len(res.roads)} road and set-point cases in "
             f"{res.timings_s['total_s']:.0f} s (network {res.network.source}, {res.network.runtime_s:.0f} s), "
             f"{res.config.vehicle.name}",
             "  fuel_ke: kinetic-energy-corrected; 'eq-speed %': saving vs the PI line at the run's own speed; "
             "'gap %': to the plant frontier",
             f"  {'road':9s} {'controller':20s} {'avg m/s':>8s} {'fuel_ke kg':>10s} {'eq-speed %':>10s} "
             f"{'gap %':>7s} {'step ms':>8s}"]
    for row in res.rows():
        def f(key: str, fmt: str, r=row) -> str:  # noqa: ANN001
            v = r[key]
            return format(v, fmt) if isinstance(v, float) and math.isfinite(v) else "-"
        case = f"{row['road']}@{row['v_ref_mps']:g}"
        lines.append(f"  {case:9s} {row['controller']:20s} {f('avg_speed_mps', '8.3f')} {f('fuel_ke_kg', '10.4f')} "
                     f"{f('saving_vs_pi_equal_speed_pct', '+10.2f')}{'*' if row['pi_line_extrapolated'] else ' '}"
                     f"{f('gap_to_plant_frontier_pct', '+7.2f')}{'*' if row['gap_extrapolated'] else ' '}"
                     f"{f('step_ms_median', '8.3f')}")
    for c in res.claims:
        verdict = "n/a" if c.held is None else ("held" if c.held else "NOT held")
        lines.append(f"  claim {c.key}: {verdict} -- {c.measured}")
    lines.append(f"  report: {res.files['report_html']}")
    return lines


# ---------------------------------------------------------------------------------------------------
# bench
# ---------------------------------------------------------------------------------------------------

def _setup_bench(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=500, help="receding-horizon steps (default 500)")
    p.add_argument("--no-ipopt", action="store_true", help="skip the CasADi + IPOPT comparison")
    p.add_argument("--lmpc-only", action="store_true",
                   help="only the LMPC step (skip DP and inverse on trp, closed-loop LMPC and AT-MPC on rp1)")
    p.add_argument("--model", metavar="DIR", help="tuner for the AT-MPC step, DIR-eco that of the AT-Eco-MPC step "
                                                  "(default: the user's trained models)")


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import main as bench_main

    if args.steps < 10:
        raise ValueError(f"--steps must be >= 10, got {args.steps}")
    import importlib.util

    ipopt = not args.no_ipopt
    note = ""
    if ipopt and importlib.util.find_spec("casadi") is None:
        ipopt = False
        note = (" (IPOPT skipped: CasADi is not installed; pip install -e \".[bench]\" adds it)")
    _log(args, f"ecocruise: LMPC benchmark, {args.steps} steps on rp1" + (" (+ IPOPT)" if ipopt else note))
    payload = bench_main(args.steps, ipopt=ipopt, pipeline=not args.lmpc_only, model_dir=args.model,
                         params=args.vehicle_params)
    if note:
        payload["ipopt_skipped"] = "CasADi is not installed (the 'bench' extra)"
    text = "\n".join(f"{k:40s} {v:.4g}" if isinstance(v, float) else f"{k:40s} {v}" for k, v in payload.items())
    _emit(args, payload, text)
    return 0


# ---------------------------------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------------------------------

# ---------------------------------------------------------------------------------------------------
# export-model
# ---------------------------------------------------------------------------------------------------

def _setup_export(p: argparse.ArgumentParser) -> None:
    p.add_argument("--onnx", metavar="FILE.onnx", required=True, help="the ONNX file to write")
    p.add_argument("--model", metavar="DIR", default=None,
                   help="the model directory (default: the user's trained model of --formulation)")
    _add_formulation(p, "the network exported: 'eco' (default), the relative price of time; 'paper', gamma "
                        "(with --model, a model of the other formulation is refused)")


def cmd_export(args: argparse.Namespace) -> int:
    from .dataset import default_model_dir
    from .tuner import GammaTuner, target_of_formulation

    target = Path(args.onnx).expanduser()
    if target.is_dir():
        raise ValueError(f"--onnx {target} is a folder")
    if target.suffix != ".onnx":
        raise ValueError(f"--onnx {target} must end in .onnx")
    model_dir = (Path(args.model).expanduser() if args.model
                 else default_model_dir(args.formulation, args.vehicle_params))
    try:
        tuner = GammaTuner.load(model_dir, expected_target=target_of_formulation(args.formulation))
    except ValueError as exc:
        veh = f" --vehicle {args.vehicle_spec}" if args.vehicle_spec else ""
        hint = "" if args.model else f" (train it with 'ecocruise train --formulation {args.formulation}{veh}')"
        raise ValueError(f"{exc}{hint}") from None
    from .export import export_onnx  # imports onnx itself, lazily: a missing extra raises ImportError below

    try:
        path = export_onnx(tuner, target)
    except ImportError as exc:
        raise ValueError(str(exc)) from None
    payload = {"onnx": str(path), "model_dir": str(model_dir), "target": tuner.target,
               "formulation": tuner.formulation, "n_features": tuner.spec.n_features,
               "layer_sizes": list(tuner.layer_sizes), "bytes": path.stat().st_size}
    text = (f"exported the {tuner.formulation} network ({tuner.target}; layers "
            f"{'-'.join(str(n) for n in tuner.layer_sizes)}) from {model_dir} to {path}")
    _emit(args, payload, text)
    return 0


# ---------------------------------------------------------------------------------------------------
# crosscheck
# ---------------------------------------------------------------------------------------------------

def _setup_crosscheck(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", metavar="RUN_DIR",
                   help="folders written by 'simulate --out' (each sim_*.csv with its sim_*.json), or such CSV files; "
                        "runs on the same road are compared together, PI at three or more set points makes the PI "
                        "line")
    p.add_argument("--vehicle", choices=("matched", "shipped"), default="matched",
                   help="FASTSim's vehicle: 'matched' (its Escape engine on ecocruise's mass and road load, with the "
                        "fuel cut; only the fuel model differs, default) or 'shipped' (FASTSim's Escape as it is)")
    p.add_argument("--fastsim-vehicle", metavar="FILE", default=None,
                   help="the FASTSim 3 vehicle file (default: shared/fastsim/2016_FORD_Escape_4cyl_2WD_f3.yaml, or "
                        "$ECOCRUISE_FASTSIM_VEHICLE)")


def _crosscheck_runs(items: list[str]) -> list[tuple[Path, dict[str, Any]]]:
    """(CSV, its JSON description) for every run named by the arguments (folders or CSV files)."""
    found: list[tuple[Path, dict[str, Any]]] = []
    for item in items:
        path = Path(item).expanduser()
        csvs = sorted(path.glob("sim_*.csv")) if path.is_dir() else [path]
        if not csvs or not csvs[0].exists():
            raise ValueError(f"{path}: no 'simulate --out' run (sim_*.csv) there")
        for csv in csvs:
            side = csv.with_suffix(".json")
            if not side.is_file():
                raise ValueError(f"{csv}: its description {side.name} is missing (written by 'simulate --out')")
            try:
                meta = json.loads(side.read_text(encoding="utf-8"))
                if not isinstance(meta["road_input"], str) or not math.isfinite(float(meta["v_ref_mps"])):
                    raise ValueError("road_input or v_ref_mps is malformed")
            except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{side}: not a 'simulate --out' description ({exc})") from None
            found.append((csv, meta))
    return found


def cmd_crosscheck(args: argparse.Namespace) -> int:
    try:
        from . import crosscheck as cc

        cc.import_fastsim()
    except ImportError as exc:
        raise ValueError(str(exc).splitlines()[0]) from None
    from .report import jsonable
    from .roads_io import load_road

    runs = _crosscheck_runs(args.runs)
    vehicle_path = args.fastsim_vehicle or cc.default_vehicle_path()
    if vehicle_path is None or not Path(vehicle_path).is_file():
        raise ValueError(f"FASTSim vehicle file {vehicle_path or cc.VEHICLE_FILE_NAME} not found (give "
                         "--fastsim-vehicle FILE)")
    base = cc.shipped_vehicle(vehicle_path)
    vehicle = cc.matched_vehicle(base) if args.vehicle == "matched" else base
    by_road: dict[tuple[str, float, float | None], list[tuple[Path, dict[str, Any]]]] = {}
    for csv, meta in runs:
        key = (str(meta["road_input"]), float(meta.get("ds_m", 30.0)), meta.get("smooth_window_m"))
        by_road.setdefault(key, []).append((csv, meta))
    results = []
    for (source, ds, window), group in by_road.items():
        try:
            road = load_road(source, ds_m=ds, smooth_window_m=window)
        except ValueError as exc:
            raise ValueError(f"{group[0][0]}: its road {source!r} cannot be loaded again ({exc})") from None
        traces = [cc.SpeedTrace.from_csv(csv, float(meta["v_ref_mps"]), controller=str(meta.get("controller")),
                                         road_name=road.name, eval_margin_m=float(meta.get("eval_margin_m", 3000.0)))
                  for csv, meta in group]
        _log(args, f"ecocruise: FASTSim ({args.vehicle} vehicle) on {road.name}: {len(traces)} runs")
        try:
            results.append(cc.crosscheck(traces, road, vehicle))
        except (cc.TraceMissError, cc.AscentMismatchError) as exc:
            raise ValueError(f"{road.name}: {exc}") from None
    payload = {"fastsim_version": cc.fastsim_version(), "vehicle": vehicle.summary(),
               "roads": [jsonable(r.summary()) for r in results]}
    lines = [f"FASTSim {payload['fastsim_version']} cross-check ({args.vehicle} vehicle); fuel kinetic-energy "
             "corrected in both models; savings against PI as run / at equal speed [%]"]
    for r in results:
        s = r.summary()
        lines.append(f"  {s['road']}: FASTSim/ecocruise fuel {s['fuel_ratio_min']:.3f}-{s['fuel_ratio_max']:.3f}, "
                     f"Kendall tau {s['kendall_tau_fuel']:.2f} (fuel order)")
        for row in s["runs"]:
            lines.append("    " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                            for k, v in row.items() if not isinstance(v, (dict, list))))
    _emit(args, payload, "\n".join(lines))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``ecocruise`` command."""
    parser = _ArgumentParser(prog="ecocruise", description="Ecological cruise control: DP optimum, inverse-"
                             "optimization tuning and the auto-tuned MPC (AT-MPC).")
    parser.add_argument("--version", action="version", version=f"ecocruise {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_ArgumentParser)
    commands: list[tuple[str, str, Callable[[argparse.ArgumentParser], None], Callable[..., int]]] = [
        ("roads", "list the built-in roads", lambda p: None, cmd_roads),
        ("vehicles", "list the built-in vehicles", lambda p: None, cmd_vehicles),
        ("vehicle", "figures of one vehicle (mass, road load, gears, cruise economy, peak efficiency) and a plot "
         "of its engine map", _setup_vehicle, cmd_vehicle),
        ("road", "figures (and a plot) of one road", _setup_road, cmd_road),
        ("dp", "global fuel optimum by dynamic programming (and the DP frontier)", _setup_dp, cmd_dp),
        ("inverse", "the MPC weight along a road (the eco price of time, or the paper's gamma) by inverse "
         "optimization of the DP optimum", _setup_inverse, cmd_inverse),
        ("simulate", "closed loop of a controller on the nonlinear plant", _setup_simulate, cmd_simulate),
        ("train", "build the training set (DP + inverse optimization) and train the AT-MPC tuner of a formulation",
         _setup_train, cmd_train),
        ("bench", "MPC step times (paper and eco) against CasADi + IPOPT, and the pipeline's timings", _setup_bench,
         cmd_bench),
        ("reproduce", "the paper's results end to end: every controller on rp1, rp2, arp, figures, HTML report",
         _setup_reproduce, cmd_reproduce),
        ("export-model", "export a trained AT-MPC network (with its input and output scaling) to ONNX",
         _setup_export, cmd_export),
        ("crosscheck", "the fuel of 'simulate --out' runs under NREL FASTSim, an independent model, beside ecocruise's",
         _setup_crosscheck, cmd_crosscheck),
    ]
    # Every command that computes with a vehicle takes --vehicle (crosscheck reads it from the runs' descriptions).
    with_vehicle = {"dp", "inverse", "simulate", "train", "bench", "export-model"}
    for name, help_text, setup, func in commands:
        p = sub.add_parser(name, help=help_text, description=help_text)
        setup(p)
        if name in with_vehicle:
            _add_vehicle(p)
        elif name == "reproduce":
            _add_vehicle(p, repeat=True)
        p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
        p.set_defaults(func=func)
    return parser


def _setup_road(p: argparse.ArgumentParser) -> None:
    _add_road_source(p, flag=None)
    p.add_argument("--plot", metavar="FILE.png", help="write elevation and grade over distance to a PNG")


def _interrupt_once(signum: int, frame: object) -> None:
    """SIGINT handler: the first Ctrl-C stops the run; later ones are ignored while it winds down (no traceback)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ecocruise`` command; returns the exit code."""
    previous = None
    if threading.current_thread() is threading.main_thread() and \
            signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        previous = signal.signal(signal.SIGINT, _interrupt_once)
    code = EXIT_USAGE
    try:
        code = _main(argv)
        return code
    finally:
        # After an interrupt Ctrl-C stays ignored: the process is about to exit, and a second one must not
        # print a traceback from the interpreter's shutdown.
        if previous is not None and code != EXIT_INTERRUPTED:
            signal.signal(signal.SIGINT, previous)


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    warnings.showwarning = _show_warning
    try:
        # Output paths are checked before the work, so that a long computation never ends in "File exists".
        _check_output_path(getattr(args, "out", None), "--out", folder=True)
        _check_output_path(getattr(args, "plot", None), "--plot", folder=False)
        # Vehicles are loaded before the work: a bad vehicle file is one error line naming the file and field.
        vehicles = []
        if hasattr(args, "vehicle_spec"):
            from .vehicle_io import load_vehicle

            args.vehicle_params = load_vehicle(args.vehicle_spec or "paper-escape")
            vehicles = [args.vehicle_params]
        elif hasattr(args, "vehicle_specs"):
            from .vehicle_io import load_vehicle

            args.vehicles_params = [load_vehicle(v) for v in args.vehicle_specs or []]
            vehicles = args.vehicles_params
        for veh in vehicles or [None]:
            if isinstance(getattr(args, "v_ref", None), float):
                _check_set_point(args.v_ref, veh)
            for v in getattr(args, "v_refs", None) or []:
                _check_set_point(v, veh)
        return int(args.func(args))
    except (ValueError, OSError, RuntimeError) as exc:
        if os.environ.get("ECOCRUISE_DEBUG"):
            raise
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        sys.stderr.write(f"ecocruise: error: {message}\n")
        # Bad input is exit 2; a run that failed on valid input (e.g. the vehicle stalled) is exit 1.
        return 1 if isinstance(exc, RuntimeError) else EXIT_USAGE
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C while it winds down prints no traceback
        sys.stderr.write("ecocruise: interrupted\n")
        return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
