"""The ``ecocruise`` commands that list and describe the inputs: ``roads``, ``road``, ``vehicles``, ``vehicle``.

They compute nothing with a controller; they show the built-in roads and vehicles, and the figures (and a
plot) of one road or one vehicle. The parser that registers them is in :mod:`ecocruise.cli`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ._cli_common import _add_coast_model, _add_road_source, _emit, _load_road, _log, _with_coast_model

# ---------------------------------------------------------------------------------------------------
# roads / road
# ---------------------------------------------------------------------------------------------------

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
    from ..model import BUILTIN_ROADS, builtin_road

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
        from ..evaluation import plot_road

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


def _setup_road(p: argparse.ArgumentParser) -> None:
    _add_road_source(p, flag=None)
    p.add_argument("--plot", metavar="FILE.png", help="write elevation and grade over distance to a PNG")


# ---------------------------------------------------------------------------------------------------
# vehicles / vehicle
# ---------------------------------------------------------------------------------------------------

def cmd_vehicles(args: argparse.Namespace) -> int:
    from ..model import BUILTIN_VEHICLES, builtin_vehicle, summarize_vehicle

    rows = []
    for name, description in BUILTIN_VEHICLES.items():
        summary = summarize_vehicle(_with_coast_model(args, builtin_vehicle(name))).to_json()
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
    p.add_argument("--write", metavar="FILE.toml", help="write the vehicle as a vehicle file (a template to edit; "
                                                         "the coast model is not part of it)")
    p.add_argument("--reference", metavar="SET", default=None,
                   help="run the independent checks of this reference set (escape, line-haul; a built-in "
                        "vehicle has its own by default)")
    p.add_argument("--no-checks", action="store_true", help="skip the independent checks (HWFET on the plant, "
                                                             "FASTSim)")
    _add_coast_model(p)


def _reference_checks(args: argparse.Namespace, veh: Any, payload: dict[str, Any]) -> list[str]:
    """Run the vehicle's independent checks into ``payload["checks"]``; the report lines."""
    from ..interop import REFERENCE_SETS, reference_set_for, run_reference_checks

    if args.no_checks:
        return []
    if args.reference is not None:
        if args.reference not in REFERENCE_SETS:
            raise ValueError(f"--reference {args.reference}: unknown reference set (known: "
                             f"{', '.join(REFERENCE_SETS)})")
        ref = REFERENCE_SETS[args.reference]
    else:
        ref = reference_set_for(payload["key"])
        if ref is None:
            return ["  independent checks: none for this vehicle (--reference SET names one)"]
    _log(args, f"independent checks ({ref.name}) ...")
    checks = [c.to_json() for c in run_reference_checks(veh, ref)]
    payload["checks"] = {"reference": ref.name, "results": checks}
    lines = [f"  independent checks ({ref.description}):"]
    for c in checks:
        if c["skipped"]:
            lines.append(f"    {c['name']}: skipped ({c['skipped']})")
            continue
        verdict = "held" if c["held"] else "NOT held"
        lines.append(f"    {c['name']}: {c['value']:.2f} against {c['reference']:.2f} {c['unit']} "
                     f"({c['reference_source']}): ratio {c['ratio']:.3f}, band {c['band'][0]:g}-{c['band'][1]:g}, "
                     f"{verdict}")
    return lines


def cmd_vehicle(args: argparse.Namespace) -> int:
    from ..model import load_vehicle, summarize_vehicle, vehicle_key, write_vehicle

    veh = _with_coast_model(args, load_vehicle(args.vehicle_input))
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
    if summary["neutral_available"]:
        neutral = f"allowed, a gear re-engaged in {summary['neutral_reengage_s']:g} s"
    elif summary["neutral_coasting"]:
        neutral = f"allowed by the vehicle, but the {summary['coast_model']} coast model has none"
    else:
        neutral = "not allowed (the driveline stays closed)"
    lines += [f"  coasting ({summary['coast_model']} coast model): idle fuel {summary['idle_fuel_kg_h']:.3f} kg/h "
              f"(what a neutral coast burns); neutral coasting {neutral}",
              "  coast on the flat, pedal off (in gear: injection cut, engine braking at the cut torque; in neutral: "
              "road load alone):"]
    for c in summary["coast"]:
        lines.append(f"    {c['speed_mps']:5.1f} m/s: cut torque {c['cut_torque_nm']:.1f} Nm; deceleration in gear "
                     f"{c['cut_deceleration_mps2']:.3f} m/s^2, in neutral {c['neutral_deceleration_mps2']:.3f} m/s^2")
    if summary.get("fuel_map_source"):
        lines.append(f"  source: {summary['fuel_map_source']}")
    lines += _reference_checks(args, veh, payload)
    files = []
    if args.plot:
        from ..evaluation._report import plot_vehicle_map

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
