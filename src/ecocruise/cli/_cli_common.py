"""Options and output that the ``ecocruise`` commands share.

Number parsing for argparse, the stdout/stderr conventions (one JSON object under ``--json``, logs on
stderr), the road source (``--road``, ``--ds``, ``--smooth-window``) and the trajectory/plot outputs
(``--out``), the coast model (``--coast-model``), the DP bound options and the MPC formulation option.
They are kept apart from the command groups (:mod:`ecocruise.cli`, :mod:`ecocruise.cli`,
:mod:`ecocruise.cli`) because several groups use each of them; the parser and the error handling
are in :mod:`ecocruise.cli`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .._json import jsonable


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


# ---------------------------------------------------------------------------------------------------
# road source and outputs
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
    from ..model import check_preview, load_road

    road = load_road(args.road, ds_m=args.ds, smooth_window_m=args.smooth_window)
    if min_length_m > 0:
        check_preview(road, int(np.ceil(min_length_m / road.ds_m - 1e-9)), source=args.road)
    return road


def _closed_loop_length_m(ds_m: float) -> float:
    """Shortest road for a closed-loop run: the 3-km evaluation margin (the longest preview) plus one MPC horizon."""
    from ..control import DEFAULT_EVAL_MARGIN_M, MPCConfig

    return DEFAULT_EVAL_MARGIN_M + MPCConfig().horizon * ds_m


def _write_outputs(args: argparse.Namespace, payload: dict[str, Any], text: str, stem: str,
                   columns: dict[str, np.ndarray], plot: Callable[[Path], Path]) -> str:
    """Write ``--out DIR/stem.csv`` (the columns) and ``DIR/stem.png`` (``plot(path)``); list them in the payload."""
    from ..evaluation import write_csv

    out = Path(args.out)
    csv = write_csv(out / f"{stem}.csv", columns)
    png = plot(out / f"{stem}.png")
    payload["files"] = [str(csv), str(png)]
    return text + f"\nwrote {csv} and {png}"


# ---------------------------------------------------------------------------------------------------
# the coast model
# ---------------------------------------------------------------------------------------------------

def _add_coast_model(p: argparse.ArgumentParser) -> None:
    """``--coast-model honest|ideal``, beside every vehicle option: the coast physics every loaded vehicle gets."""
    from ..model import COAST_MODELS, HONEST_COAST

    p.add_argument("--coast-model", choices=tuple(COAST_MODELS), default=HONEST_COAST.name,
                   help="coast physics of the vehicle: 'honest' (default: engine braking in gear with the injection "
                        "cut, the fuelled bridge to zero load, neutral coasting where the vehicle allows it) or "
                        "'ideal' (the paper's convention: a free coast at 0 Nm that burns nothing, no neutral)")


def _with_coast_model(args: argparse.Namespace, vehicle):  # noqa: ANN001, ANN202
    """``vehicle`` with the coast model of ``--coast-model`` (the vehicle itself where it has it already, or where
    the command has no such option)."""
    import dataclasses

    from ..model import coast_model_named

    name = getattr(args, "coast_model", None)
    if name is None or vehicle.coast_model == coast_model_named(name):
        return vehicle
    return dataclasses.replace(vehicle, coast_model=coast_model_named(name))


# ---------------------------------------------------------------------------------------------------
# dp bounds and the MPC formulation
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


def _dp_bounds_given(args: argparse.Namespace) -> bool:
    """Whether any DP bound option was given (else each path keeps its own default bounds)."""
    return any(getattr(args, flag[2:].replace("-", "_")) is not None for flag, _ in _DP_BOUND_FLAGS)


def _dp_bounds(args: argparse.Namespace):  # noqa: ANN202
    from ..model._vehicle import braking_torque_bound_nm
    from ..optimal import DPBounds

    v = args.v_ref
    low = braking_torque_bound_nm(args.vehicle_params) if args.torque_min is None else args.torque_min
    b = DPBounds.around(v, torque_min_nm=low,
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


def _add_formulation(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--formulation", choices=("eco", "paper"), default="eco", help="MPC formulation; " + what)
