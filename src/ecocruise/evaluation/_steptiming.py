"""The auto-tuned eco MPC's step, timed alone after the evaluation grid.

The grid's runs share the machine: a pool of worker processes, one per core, and the networks' fits beside
its first wave. The step medians of those runs measure the controller *and* what ran beside it. The step
goal is about the controller, so
:func:`~ecocruise.evaluation.reproduce` reruns the AT-Eco-MPC of every case in its own process once the
grid's pool has closed, with one BLAS thread (as :func:`~ecocruise.control.simulate` runs every closed
loop), and times that run. It is the same controller on the same inputs, so it makes the same decisions;
:attr:`StepTiming.identical` checks that bit for bit against the grid's run.

Each case is timed ``repeats`` times (five by default, as :func:`timeit.repeat`), round robin over the
cases so that the repeats of one case lie apart in time (half a minute for the twelve cases of a full run),
and its fastest run stands, as :mod:`timeit` takes the fastest repeat: what else runs on the machine only
ever adds time to a run, never removes it. Every repeat's median is kept
(:attr:`StepTiming.repeat_step_ms_medians`).

Repeats remove bursts; they cannot remove the machine's own drift over minutes. On this project's 2-core
machine the same run alone took 0.36 ms per step at one moment and 0.68 ms twenty minutes later (the
AT-Eco-MPC on rp1 at 30 m/s), while two closed loops side by side took 0.40 and 0.41 ms against 0.39 ms for
one alone (the SUV's on arp at 25 m/s); in a full run the five repeats of the AT-Eco-MPC on the first 40 km
of I-70 at 30 m/s, half a minute apart, took 0.433, 0.418, 0.447, 0.750 and 0.418 ms. A step time is a
measurement of the controller on a machine at a time; the report says where it was taken.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..control import MPCConfig
from ..model import VehicleParams
from ..plant import PlantParams
from ..tuning import Progress
from ._experiments import RoadExperiment, make_controller

__all__ = ["StepTiming", "time_steps_alone", "TIMED_LABEL"]

#: The controller whose step is timed alone (the one the step goal is about).
TIMED_LABEL = "AT-Eco-MPC"


@dataclass(frozen=True)
class StepTiming:
    """One case's controller step, timed alone.

    Attributes
    ----------
    key : the case (``road@Vref``)
    label : the controller
    step_ms_median, step_ms_p99 : the controller step (features + network + QP) alone, of the fastest
        repeat [ms]
    solve_ms_median : the QP solve alone, of the fastest repeat [ms]
    grid_step_ms_median : the same controller's median step in the grid, beside the other workers [ms]
    identical : every rerun's torque requests equal the grid run's, bit for bit
    runtime_s : wall time of the reruns [s]
    repeat_step_ms_medians : the median step of each repeat, in the order run [ms]
    """

    key: str
    label: str
    step_ms_median: float
    step_ms_p99: float
    solve_ms_median: float
    grid_step_ms_median: float
    identical: bool
    runtime_s: float
    repeat_step_ms_medians: tuple[float, ...] = ()


def time_steps_alone(cases: Sequence[RoadExperiment], tuner, params: VehicleParams,  # noqa: ANN001
                     mpc_config: MPCConfig | None = None, eval_margin_m: float = 3000.0, progress: bool = False,
                     log: Callable[[str], None] | None = None, repeats: int = 5) -> dict[str, StepTiming]:
    """Rerun each case's AT-Eco-MPC in this process and time its steps (see the module's notes).

    Parameters
    ----------
    cases : the grid's experiments; those without a finished AT-Eco-MPC run are skipped
    tuner : the eco network the grid's AT-Eco-MPC used
    params, mpc_config, eval_margin_m : as the grid ran them (``mpc_config`` None: the vehicle's defaults)
    progress : a tqdm bar on stderr
    log : where to report a rerun that differs from the grid's run
    repeats : runs per case, round robin over the cases; the fastest stands (>= 1)

    Returns
    -------
    dict
        :class:`StepTiming` by case key.
    """
    from ..control import simulate

    if not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be an integer >= 1, got {repeats!r}")
    cfg = mpc_config if mpc_config is not None else MPCConfig.for_vehicle(params)
    todo = [ex for ex in cases if any(r.label == TIMED_LABEL and r.sim is not None for r in ex.runs)]
    bar = Progress(len(todo) * repeats, 0, "step timing", progress, unit="run")
    grids = {ex.key: ex.run(TIMED_LABEL).sim for ex in todo}
    metrics: dict[str, list] = {ex.key: [] for ex in todo}
    same = {ex.key: True for ex in todo}
    runtime = {ex.key: 0.0 for ex in todo}
    try:
        for _ in range(repeats):
            for ex in todo:
                ctrl = make_controller("atmpc", ex.road, ex.v_ref_mps, params, mpc_config=cfg, tuner=tuner,
                                       formulation="eco")
                t0 = time.perf_counter()
                res = simulate(ex.road, ctrl, ex.v_ref_mps, plant_params=PlantParams(vehicle=params),
                               eval_margin_m=eval_margin_m)
                runtime[ex.key] += time.perf_counter() - t0
                metrics[ex.key].append(res.metrics)
                if same[ex.key] and not np.array_equal(res.torque_request_nm,
                                                       grids[ex.key].torque_request_nm):  # type: ignore[union-attr]
                    same[ex.key] = False
                    if log is not None:
                        bar.write(f"{ex.key}: the {TIMED_LABEL} timed alone did not repeat the grid's run", log)
                bar.update(ex.key)
    finally:
        bar.close()
    out: dict[str, StepTiming] = {}
    for ex in todo:
        runs = metrics[ex.key]
        m = min(runs, key=lambda r: r.step_ms_median)
        out[ex.key] = StepTiming(key=ex.key, label=TIMED_LABEL, step_ms_median=m.step_ms_median,
                                 step_ms_p99=m.step_ms_p99, solve_ms_median=m.solve_ms_median,
                                 grid_step_ms_median=grids[ex.key].metrics.step_ms_median,  # type: ignore[union-attr]
                                 identical=same[ex.key], runtime_s=runtime[ex.key],
                                 repeat_step_ms_medians=tuple(r.step_ms_median for r in runs))
    return out
