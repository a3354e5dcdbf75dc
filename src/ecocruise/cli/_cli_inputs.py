"""The ``ecocruise`` commands that list and describe the inputs: ``roads``, ``road``, ``vehicles``, ``vehicle``.

They compute nothing with a controller; they show the built-in roads and vehicles, and the figures (and a
plot) of one road or one vehicle. The parser that registers them is in :mod:`ecocruise.cli`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from ._cli_common import _add_coast_model, _add_road_source, _emit, _load_road, _log, _with_coast_model

# ---------------------------------------------------------------------------------------------------
# roads / road
# ---------------------------------------------------------------------------------------------------

#: Speed [m/s] below which a curve is reported where no limit is posted (144 km/h: above any posted highway
#: limit but the few unlimited roads', so a curve under it is one a driver slows for).
CURVE_REPORT_SPEED_MPS = 40.0


def _road_payload(road) -> dict[str, Any]:  # noqa: ANN001
    st = road.stats()
    return {
        "road": road.name, "source": road.source, "length_m": st.length_m, "ds_m": st.ds_m,
        "n_segments": st.n_segments, "grade_min": st.grade_min, "grade_max": st.grade_max,
        "grade_mean_abs": st.grade_mean_abs, "grade_std": st.grade_std,
        "elevation_gain_m": st.elevation_gain_m, "elevation_loss_m": st.elevation_loss_m,
        "elevation_min_m": st.elevation_min_m, "elevation_max_m": st.elevation_max_m,
        "speed_limits": _speed_limits_payload(road), "curve_limited": _curve_limited(road),
    }


def _speed_limits_payload(road) -> dict[str, Any] | None:  # noqa: ANN001
    """The posted limits and the speed cap (limits and curves at the default lateral acceleration); None for a
    road with neither limits nor curvature."""
    from ..model import DEFAULT_LATERAL_ACCEL_MPS2

    cap = road.speed_cap_mps(DEFAULT_LATERAL_ACCEL_MPS2)
    if cap is None:
        return None
    posted = np.full(road.n_segments, np.inf) if road.speed_limit_mps is None else road.speed_limit_mps
    finite = posted[np.isfinite(posted)]
    return {
        "min_mps": float(finite.min()) if finite.size else None,
        "max_mps": float(finite.max()) if finite.size else None,
        "posted_share": float(np.mean(np.isfinite(posted))),
        "cap_min_mps": float(cap.min()),  # inf (null in JSON) where nothing binds anywhere
        "limited_share": float(np.mean(np.isfinite(cap))),
        "lateral_accel_mps2": DEFAULT_LATERAL_ACCEL_MPS2,
    }


def _curve_limited(road) -> list[dict[str, Any]] | None:  # noqa: ANN001
    """Stretches of adjacent segments whose curve speed is below the posted limit (below
    :data:`CURVE_REPORT_SPEED_MPS` where none is posted); None where the curvature is unknown."""
    from ..model import DEFAULT_LATERAL_ACCEL_MPS2, curve_speed_mps

    if road.curvature_per_m is None:
        return None
    curve = curve_speed_mps(road.curvature_per_m, DEFAULT_LATERAL_ACCEL_MPS2)
    posted = np.full(road.n_segments, np.inf) if road.speed_limit_mps is None else road.speed_limit_mps
    below = curve < np.where(np.isfinite(posted), posted, CURVE_REPORT_SPEED_MPS)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], below.astype(np.int8), [0]])))
    stretches = []
    for i0, i1 in zip(edges[::2], edges[1::2], strict=True):
        limits = posted[i0:i1]
        stretches.append({
            "start_m": i0 * road.ds_m, "end_m": i1 * road.ds_m,
            "min_curve_speed_mps": float(curve[i0:i1].min()),
            "min_radius_m": float(1.0 / road.curvature_per_m[i0:i1].max()),
            "speed_limit_mps": float(limits.min()) if np.isfinite(limits).any() else None,
        })
    return stretches


def _limit_lines(payload: dict[str, Any]) -> list[str]:
    """The human-readable lines of the speed limits and curves of ``payload``."""
    lines = []
    limits = payload["speed_limits"]
    if limits is not None:
        if limits["min_mps"] is None:
            posted = "none posted"
        else:
            posted = (f"{3.6 * limits['min_mps']:.0f} .. {3.6 * limits['max_mps']:.0f} km/h ({limits['min_mps']:.1f} "
                      f".. {limits['max_mps']:.1f} m/s) posted on {100 * limits['posted_share']:.0f} % of the length")
        lines.append(f"  speed limits  {posted}; capped by a limit or a curve "
                     f"({limits['lateral_accel_mps2']:g} m/s^2) on {100 * limits['limited_share']:.0f} %")
    curves = payload["curve_limited"]
    if curves is not None:
        if not curves:
            lines.append(f"  curves        none slower than the posted limit (or {CURVE_REPORT_SPEED_MPS:g} m/s)")
        for c in curves:
            against = (f"limit {c['speed_limit_mps']:.1f} m/s" if c["speed_limit_mps"] is not None
                       else "no limit posted")
            lines.append(f"  curve         {c['start_m'] / 1000:.2f} .. {c['end_m'] / 1000:.2f} km: "
                         f"{c['min_curve_speed_mps']:.1f} m/s ({3.6 * c['min_curve_speed_mps']:.0f} km/h), "
                         f"radius {c['min_radius_m']:.0f} m ({against})")
    return lines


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
    for line in _limit_lines(payload):
        text += "\n" + line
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
