"""The ``ecocruise`` commands of the whole pipeline: ``train``, ``reproduce``, ``bench``, ``export-model``,
``crosscheck``.

They build the training set and train the tuner, reproduce the paper's results end to end, time the MPCs
and the pipeline, export a trained network to ONNX and cross-check saved runs under FASTSim; they are kept
apart from the one-road commands of :mod:`ecocruise.cli`. The parser is in :mod:`ecocruise.cli`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

from ._cli_common import _DP_METHOD_HELP, _add_formulation, _emit, _finite_float, _float_list, _log, _with_coast_model

# ---------------------------------------------------------------------------------------------------
# train
# ---------------------------------------------------------------------------------------------------

def _setup_train(p: argparse.ArgumentParser) -> None:
    from ..tuning import DEFAULT_SET_POINTS_MPS, QUICK_LENGTH_M, QUICK_MAX_EPOCHS, TunerConfig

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

    from ..tuning import (
        QUICK_LENGTH_M,
        QUICK_MAX_EPOCHS,
        DatasetSpec,
        TunerConfig,
        default_model_dir,
        train_tuner,
        training_summary,
    )
    from ..tuning import target_of_formulation as tuner_target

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
    payload["vehicle"] = veh.name
    payload["coast_model"] = veh.coast_model.name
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
    p.add_argument("--traffic", action="store_true",
                   help="also run each road's case behind each built-in lead (pi-cruise, hard-brake, hwfet, cut-in): "
                        "the ACC against the eco MPCs, with the safety filter; traffic.csv, fig6_traffic.png")
    p.add_argument("--road", dest="roads", action="append", default=None, metavar="NAME|FILE",
                   help="evaluate this road instead of the paper's rp1, rp2 and arp (repeatable; each needs a "
                        "--v-ref, paired in order)")
    p.add_argument("--v-ref", dest="v_refs", action="append", type=_finite_float, default=None, metavar="MPS",
                   help="set point [m/s] of the --road at the same position")


def cmd_reproduce(args: argparse.Namespace) -> int:
    from ..evaluation import ReproduceConfig, check_case, reproduce
    from ..model import load_road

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
        from ..interop import _crosscheck as cc

        try:
            cc.import_fastsim()  # fail before the long work
        except ImportError as exc:
            raise ValueError(str(exc).splitlines()[0]) from None
        changes["crosscheck"] = args.crosscheck
    if args.traffic:
        changes["traffic"] = True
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

    from ..model import BUILTIN_VEHICLES, builtin_vehicle

    vehicles = list(args.vehicles_params)
    if not vehicles:
        # The full run compares every built-in vehicle (does a conclusion depend on the fuel map?); the quick one
        # is the smoke test of the paper's.
        vehicles = [_with_coast_model(args, builtin_vehicle(n))
                    for n in (BUILTIN_VEHICLES if not args.quick else ("paper-escape",))]
    if len(vehicles) > 1:
        return _reproduce_vehicles(args, vehicles, cfg, cases, log)
    cfg = dataclasses.replace(cfg, vehicle=vehicles[0])
    res = reproduce(args.out, scheduler=args.scheduler, roads=cases, progress=not quiet, log=None if quiet else log,
                    config=cfg, crosscheck=_crosscheck_runner(cfg))
    # The JSON is results.json itself; its settings name the vehicle and its key, which carries a coast model
    # other than the honest one.
    payload = res.to_json()
    _emit(args, payload, "\n".join(_reproduce_lines(args, res)))
    return 0


def _crosscheck_runner(cfg):  # noqa: ANN001, ANN202
    """The runner of ``cfg.crosscheck`` (None when none is asked for)."""
    if cfg.crosscheck is None:
        return None
    from ..interop import fastsim_crosschecks

    return fastsim_crosschecks


def _reproduce_vehicles(args: argparse.Namespace, vehicles: list, cfg, cases, log) -> int:  # noqa: ANN001
    """``reproduce`` with several vehicles: each one's run, then the table of their equal-speed savings."""
    from ..evaluation import reproduce_vehicles

    quiet = bool(args.json)
    comp = reproduce_vehicles(args.out, vehicles, config=cfg, scheduler=args.scheduler, roads=cases,
                              progress=not quiet, log=None if quiet else log, crosscheck=_crosscheck_runner(cfg))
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
    from ..evaluation import FULL_RUN_COMMAND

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
        lines.append(f"  claim {c.key}: {c.verdict} -- {c.measured}")
    if any(c.not_decided for c in res.claims):
        lines.append(f"  a quick run decides only the step times; the full run decides the rest: {FULL_RUN_COMMAND}")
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
    from ..evaluation import main as bench_main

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
    payload["vehicle"] = args.vehicle_params.name
    payload["coast_model"] = args.vehicle_params.coast_model.name
    text = "\n".join(f"{k:40s} {v:.4g}" if isinstance(v, float) else f"{k:40s} {v}" for k, v in payload.items())
    _emit(args, payload, text)
    return 0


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
    from ..tuning import GammaTuner, default_model_dir, target_of_formulation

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
    from ..interop import export_onnx  # imports onnx itself, lazily: a missing extra raises ImportError below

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
        from ..interop import _crosscheck as cc

        cc.import_fastsim()
    except ImportError as exc:
        raise ValueError(str(exc).splitlines()[0]) from None
    from .._json import jsonable
    from ..model import builtin_vehicle, load_road

    runs = _crosscheck_runs(args.runs)
    paper = builtin_vehicle("paper-escape")  # FASTSim's Escape is matched to the paper's car, whose runs these are
    vehicle_path = args.fastsim_vehicle or cc.default_vehicle_path()
    if vehicle_path is None or not Path(vehicle_path).is_file():
        raise ValueError(f"FASTSim vehicle file {vehicle_path or cc.VEHICLE_FILE_NAME} not found (give "
                         "--fastsim-vehicle FILE)")
    base = cc.shipped_vehicle(vehicle_path)
    vehicle = cc.matched_vehicle(base, paper) if args.vehicle == "matched" else base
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
                                         road_name=road.name, eval_margin_m=float(meta.get("eval_margin_m", 3000.0)),
                                         params=paper)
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
