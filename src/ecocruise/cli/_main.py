"""The ``ecocruise`` command.

Every command accepts ``--json`` and then prints exactly one JSON object on stdout; logs, warnings and
progress go to stderr. Bad input (a malformed road file, impossible bounds) prints one line
``ecocruise: error: ...`` on stderr and exits with code 2, without a traceback (set ``ECOCRUISE_DEBUG=1``
to see one).

This module holds the parser, the checks made before any work and the error handling; the commands are in
:mod:`ecocruise.cli` (roads, road, vehicles, vehicle), :mod:`ecocruise.cli` (dp, inverse,
simulate) and :mod:`ecocruise.cli` (train, reproduce, bench, export-model, crosscheck), with the
options they share in :mod:`ecocruise.cli`.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

from .._version import __version__
from ._cli_common import _add_coast_model, _with_coast_model
from ._cli_inputs import _setup_road, _setup_vehicle, cmd_road, cmd_roads, cmd_vehicle, cmd_vehicles
from ._cli_pipeline import (
    _setup_bench,
    _setup_crosscheck,
    _setup_export,
    _setup_reproduce,
    _setup_train,
    cmd_bench,
    cmd_crosscheck,
    cmd_export,
    cmd_reproduce,
    cmd_train,
)
from ._cli_solve import _setup_dp, _setup_inverse, _setup_simulate, cmd_dp, cmd_inverse, cmd_simulate

EXIT_USAGE = 2
#: Exit code after Ctrl-C (128 + SIGINT, as shells report it).
EXIT_INTERRUPTED = 130


class _ArgumentParser(argparse.ArgumentParser):
    """argparse, but usage errors are one line and exit 2 like every other input error."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"ecocruise: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(EXIT_USAGE)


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


def _check_set_point(v_ref_mps: float, vehicle) -> None:  # noqa: ANN001
    """A set point must be positive and one the vehicle can hold on the flat (else one error line, exit 2)."""
    from ..model import max_sustained_speed_mps

    if v_ref_mps <= 0:
        raise ValueError(f"--v-ref must be a positive speed [m/s], got {v_ref_mps:g}")
    top = max_sustained_speed_mps(vehicle)
    if v_ref_mps > top:
        raise ValueError(f"--v-ref {v_ref_mps:g} m/s is above the {top:.1f} m/s the vehicle can sustain on the flat "
                         "in any gear")


def _add_vehicle(p: argparse.ArgumentParser, repeat: bool = False) -> None:
    """``--vehicle NAME|FILE``: a built-in vehicle or a vehicle file; ``_main`` loads it into ``args.vehicle_params``
    (or, repeatable, ``args.vehicles_params``) before the work, so that a bad file is one error line, exit 2.
    With it ``--coast-model``, which ``_main`` applies to every vehicle loaded."""
    what = ("vehicle: a built-in name (see 'ecocruise vehicles') or a vehicle file (.toml, see 'ecocruise vehicle'); "
            "default paper-escape, the paper's")
    if repeat:
        p.add_argument("--vehicle", dest="vehicle_specs", action="append", default=None, metavar="NAME|FILE",
                       help=what + " (repeatable: each vehicle is run and compared; a full run without it runs every "
                                   "built-in vehicle)")
    else:
        p.add_argument("--vehicle", dest="vehicle_spec", default=None, metavar="NAME|FILE", help=what)
    _add_coast_model(p)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
    sys.stderr.write(f"ecocruise: warning: {message}\n")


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
        ("vehicles", "list the built-in vehicles", _add_coast_model, cmd_vehicles),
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
            from ..model import load_vehicle

            args.vehicle_params = _with_coast_model(args, load_vehicle(args.vehicle_spec or "paper-escape"))
            vehicles = [args.vehicle_params]
        elif hasattr(args, "vehicle_specs"):
            from ..model import load_vehicle

            args.vehicles_params = [_with_coast_model(args, load_vehicle(v)) for v in args.vehicle_specs or []]
            vehicles = args.vehicles_params
        if not vehicles:
            from ..model import builtin_vehicle

            vehicles = [builtin_vehicle("paper-escape")]  # a command without a vehicle checks the paper's
        for veh in vehicles:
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
