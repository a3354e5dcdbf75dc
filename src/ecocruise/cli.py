"""The ``ecocruise`` command.

Every command accepts ``--json`` and then prints exactly one JSON object on stdout; logs, warnings and
progress go to stderr. Bad input (a malformed road file, impossible bounds) prints one line
``ecocruise: error: ...`` on stderr and exits with code 2, without a traceback (set ``ECOCRUISE_DEBUG=1``
to see one).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from . import __version__

EXIT_USAGE = 2


class _ArgumentParser(argparse.ArgumentParser):
    """argparse, but usage errors are one line and exit 2 like every other input error."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"ecocruise: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(EXIT_USAGE)


def _jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays and non-finite floats to strict JSON values (NaN/inf -> null)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


def _emit(args: argparse.Namespace, payload: dict[str, Any], text: str) -> None:
    if args.json:
        sys.stdout.write(json.dumps(_jsonable(payload), allow_nan=False) + "\n")
    else:
        sys.stdout.write(text.rstrip("\n") + "\n")


def _log(args: argparse.Namespace, message: str) -> None:
    """A progress/log line on stderr (kept under --json too: stdout stays a single JSON object)."""
    sys.stderr.write(message + "\n")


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
    p.add_argument("--ds", type=float, default=30.0, metavar="M", help="position step [m] (default 30)")
    p.add_argument("--smooth-window", type=float, default=None, metavar="M",
                   help="smoothing window [m] for the profile (elevation input is always smoothed; default window "
                        "documented in roads_io)")


def _load_road(args: argparse.Namespace):  # noqa: ANN202
    from .roads_io import load_road

    return load_road(args.road, ds_m=args.ds, smooth_window_m=args.smooth_window)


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
# entry point
# ---------------------------------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``ecocruise`` command."""
    parser = _ArgumentParser(prog="ecocruise", description="Ecological cruise control: DP optimum, inverse-"
                             "optimization tuning and the auto-tuned MPC (AT-MPC).")
    parser.add_argument("--version", action="version", version=f"ecocruise {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_ArgumentParser)
    commands: list[tuple[str, str, Callable[[argparse.ArgumentParser], None], Callable[..., int]]] = [
        ("roads", "list the built-in roads", lambda p: None, cmd_roads),
        ("road", "figures (and a plot) of one road", _setup_road, cmd_road),
    ]
    for name, help_text, setup, func in commands:
        p = sub.add_parser(name, help=help_text, description=help_text)
        setup(p)
        p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
        p.set_defaults(func=func)
    return parser


def _setup_road(p: argparse.ArgumentParser) -> None:
    _add_road_source(p, flag=None)
    p.add_argument("--plot", metavar="FILE.png", help="write elevation and grade over distance to a PNG")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ecocruise`` command; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    warnings.showwarning = _show_warning
    try:
        return int(args.func(args))
    except (ValueError, OSError) as exc:
        if os.environ.get("ECOCRUISE_DEBUG"):
            raise
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        sys.stderr.write(f"ecocruise: error: {message}\n")
        return EXIT_USAGE
    except KeyboardInterrupt:
        sys.stderr.write("ecocruise: interrupted\n")
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
