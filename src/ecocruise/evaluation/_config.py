"""The settings of a reproduction: :class:`ReproduceConfig` (what runs, on which vehicle, how) and the
thresholds of its claims (:class:`ClaimCriteria`).

The experiments, the cases and the claims all read these; they live apart so that each of those modules
imports the configuration and none imports another back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..control import MPCConfig
from ..model import VehicleParams, builtin_vehicle

__all__ = ["FORMULATIONS", "PAPER_STEP_MS", "ClaimCriteria", "ReproduceConfig", "QUICK_ROAD_LENGTH_M",
           "QUICK_MODEL_DIRNAME"]

#: MPC formulations: the paper's LMPC (eqs. 5-6) and the eco formulation (:mod:`ecocruise.control`).
FORMULATIONS = ("paper", "eco")

#: The paper's median MPC step (IPOPT in MATLAB, section 6) [ms].
PAPER_STEP_MS = 80.0


@dataclass(frozen=True)
class ClaimCriteria:
    """Thresholds that decide whether each of the paper's claims holds in a run (printed in the report).

    Parameters
    ----------
    dp_vs_pi_pct : range [%] of the mean equal-speed saving of the DP replay against PI that matches the
        paper's "about 4 %"
    close_to_ptmpc_pp : AT-MPC's plant-frontier gap may differ from PT-MPC's by at most this [percentage points]
    close_to_frontier_pct : AT-MPC's |gap| to the plant frontier may be at most this [%]
    gamma_regret_pp : a fixed gamma is "good" on a road when its gap is within this of the road's best fixed
        gamma [percentage points]
    step_ms_max : AT-MPC's median controller step must stay below this [ms] (a tenth of the paper's 80 ms)
    speed_tolerance_mps : a cruise control holds the set speed on average: an eco run may average at most this
        far from Vref [m/s]
    dp_share_min : the AT-Eco-MPC should capture at least this share of the plant DP's equal-speed saving [-]
    at_eco_saving_goals_pct : (road, saving [%]) pairs: the AT-Eco-MPC's equal-speed saving against PI at the
        road's own set point must reach these (the eco formulation's goals on rp1 and arp)
    at_eco_step_ms_max : the AT-Eco-MPC's median controller step (features + network + QP) goal [ms]
    """

    dp_vs_pi_pct: tuple[float, float] = (2.0, 6.0)
    close_to_ptmpc_pp: float = 1.0
    close_to_frontier_pct: float = 2.0
    gamma_regret_pp: float = 0.5
    step_ms_max: float = 8.0
    speed_tolerance_mps: float = 0.1
    dp_share_min: float = 0.7
    at_eco_saving_goals_pct: tuple[tuple[str, float], ...] = (("rp1", 1.2), ("arp", 1.5))
    at_eco_step_ms_max: float = 0.5

    def __post_init__(self) -> None:
        for road, goal in self.at_eco_saving_goals_pct:
            if not isinstance(road, str) or not math.isfinite(goal):
                raise ValueError(f"at_eco_saving_goals_pct must be (road name, finite saving [%]) pairs, got "
                                 f"{self.at_eco_saving_goals_pct}")
        lo, hi = self.dp_vs_pi_pct
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"dp_vs_pi_pct must be an increasing finite pair, got {self.dp_vs_pi_pct}")
        for name in ("close_to_ptmpc_pp", "close_to_frontier_pct", "gamma_regret_pp", "step_ms_max",
                     "speed_tolerance_mps", "dp_share_min", "at_eco_step_ms_max"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive number, got {value}")


@dataclass(frozen=True)
class ReproduceConfig:
    """Settings of :func:`~ecocruise.evaluation.reproduce`.

    Parameters
    ----------
    n_gammas : fixed LMPC weights in the sweep (the paper's figure shows several; the full run sweeps 8, the
        quick run 4)
    gamma_percentiles : the sweep spans these percentiles of the nonzero inverse-optimization gammas [%]
    n_frontier : DP frontier points (target average speeds)
    frontier_halfwidth_mps : the targets span ``Vref +- frontier_halfwidth_mps`` [m/s]
    road_length_m : built-in (and user) roads longer than this are cut to their first ``road_length_m``
        [m] (the quick run); None keeps them whole
    eval_margin_m : the metrics, and the frontier, cover each road up to its end minus this [m]
    dataset_spec : the tuner's training set (a :class:`~ecocruise.tuning.DatasetSpec`); None: the default
        full set (trp at six set points)
    tuner_config : the network's training settings (a :class:`~ecocruise.tuning.TunerConfig`); None: the
        default (paper Table 2)
    model_dir : where the trained network is kept; None: the user's default model (full run) or a quick
        model in its own folder of the cache, which never replaces the default one
    dataset_executor : how missing training-set units are computed: "local" (a process pool) or "serial"
        (this process); a Dask scheduler given to :func:`~ecocruise.evaluation.reproduce` takes precedence
    mpc_config : the LMPC settings shared by LMPC, PT-MPC and AT-MPC
    criteria : thresholds of the claims table
    quick : whether this is the quick (smoke-test) configuration; recorded in the results
    set_points_mps : set points [m/s] evaluated on every road besides its own (paper) set point; the room for
        eco-driving grows at lower speed (full run: 20, 25, 30; quick run: none)
    pi_line_offsets_mps : PI's set points on each road and set point, as offsets from Vref [m/s]; must include 0
        (that PI run is the "PI" row) and span the runs' average speeds (the paper LMPC runs up to 1 m/s fast)
    pi_line_degree : degree of the PI line's polynomial fit
    pi_brake_offset_mps : the downhill brake offset of every PI of the run, the "PI" row and the PI line's runs
        [m/s], >= 0 (:attr:`~ecocruise.control.PIGains.brake_offset_mps`): 0 (default) brakes at Vref, the paper's
        PI; a vehicle with its own cruise may have one (:data:`~ecocruise.evaluation.VEHICLE_SET_POINTS`, the
        truck's downhill speed control)
    executor : where the evaluation grid runs: "local" (a process pool), "serial" (this process); a Dask
        scheduler given to :func:`~ecocruise.evaluation.reproduce` takes precedence
    max_workers : size of the local pool (default: the CPU count)
    formulations : the MPC formulations evaluated (:data:`FORMULATIONS`): "paper" runs the fixed-gamma LMPC
        sweep, PT-MPC and AT-MPC of the paper; "eco" runs the eco MPC with its average-speed feedback
        ("Eco-MPC", lambda trimmed around lambda0(Vref)) and a sweep of fixed prices of time without feedback
    eco_lambda_factors : the fixed prices of time of that sweep, as factors of lambda0(Vref) [-]
    dp_method : the evaluation grid's DP (the pre-tuned weights, the replay and the frontier): "lagrange" (a
        multiplier on time; its per-step average-speed bounds are reported, not enforced) or "exact" (the
        2-D DP over speed and time lag, which enforces them; several times slower). The networks' training
        sets always use "lagrange" (:data:`ecocruise.tuning._dataset.DP_METHOD`)
    dp_speed_halfwidth_mps : the speed band of every DP of the grid, ``Vref +- this`` [m/s] (the pre-tuned weights'
        DPs, the replay's and the frontier's; :meth:`~ecocruise.optimal.DPBounds.around`); the DP makes it soft only
        where a road cannot be driven inside it
    crosscheck : "fastsim" drives every run of the grid through NREL FASTSim as well
        (:mod:`ecocruise.interop`, the matched vehicle) and reports both models' savings; None (default) skips it
    traffic : also run the traffic scenarios (:func:`~ecocruise.evaluation.traffic_grid`: each road's own case
        behind each built-in lead, the ACC against the eco MPCs) and decide the traffic goals
    vehicle : the vehicle of the whole run (DP, MPCs, plant, the networks' training sets); default the built-in
        registry's paper vehicle, ``builtin_vehicle("paper-escape")`` (:mod:`ecocruise.model` loads others from
        vehicle files)
    """

    n_gammas: int = 8
    gamma_percentiles: tuple[float, float] = (5.0, 95.0)
    n_frontier: int = 7
    frontier_halfwidth_mps: float = 1.4
    road_length_m: float | None = None
    eval_margin_m: float = 3000.0
    dataset_spec: object | None = None
    tuner_config: object | None = None
    model_dir: str | None = None
    dataset_executor: str = "local"
    mpc_config: MPCConfig | None = None
    criteria: ClaimCriteria = ClaimCriteria()
    quick: bool = False
    set_points_mps: tuple[float, ...] = (20.0, 25.0, 30.0)
    pi_line_offsets_mps: tuple[float, ...] = (-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5)
    pi_line_degree: int = 2
    pi_brake_offset_mps: float = 0.0
    executor: str = "local"
    max_workers: int | None = None
    formulations: tuple[str, ...] = ("paper", "eco")
    eco_lambda_factors: tuple[float, ...] = (0.985, 1.0, 1.015, 1.03, 1.045)
    dp_method: str = "lagrange"
    crosscheck: str | None = None
    traffic: bool = False
    dp_speed_halfwidth_mps: float = 3.0
    vehicle: VehicleParams = field(default_factory=lambda: builtin_vehicle("paper-escape"))

    def __post_init__(self) -> None:
        if not isinstance(self.vehicle, VehicleParams):
            raise ValueError(f"vehicle must be a VehicleParams, got {type(self.vehicle).__name__}")
        if not (isinstance(self.dp_speed_halfwidth_mps, int | float) and math.isfinite(self.dp_speed_halfwidth_mps)
                and self.dp_speed_halfwidth_mps > 0):
            raise ValueError(f"dp_speed_halfwidth_mps must be a positive speed [m/s], got "
                             f"{self.dp_speed_halfwidth_mps!r}")
        if self.crosscheck not in (None, "fastsim"):
            raise ValueError(f"crosscheck must be 'fastsim' or None, got {self.crosscheck!r}")
        if self.dp_method not in ("lagrange", "exact"):
            raise ValueError(f"dp_method must be 'lagrange' or 'exact', got {self.dp_method!r}")
        for name, low in (("n_gammas", 1), ("n_frontier", 2)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if not math.isfinite(self.frontier_halfwidth_mps) or not 0 < self.frontier_halfwidth_mps < 1.5:
            # DPBounds.around keeps the average speed within Vref +- 1.5 m/s.
            raise ValueError(f"frontier_halfwidth_mps must be in (0, 1.5), got {self.frontier_halfwidth_mps}")
        if self.road_length_m is not None and (not math.isfinite(self.road_length_m)
                                               or self.road_length_m <= self.eval_margin_m):
            raise ValueError(f"road_length_m must exceed eval_margin_m ({self.eval_margin_m} m), got "
                             f"{self.road_length_m}")
        if not math.isfinite(self.eval_margin_m) or self.eval_margin_m < 0:
            raise ValueError(f"eval_margin_m must be >= 0, got {self.eval_margin_m}")
        lo, hi = self.gamma_percentiles
        if not 0.0 <= lo < hi <= 100.0:
            raise ValueError(f"gamma_percentiles must satisfy 0 <= low < high <= 100, got {self.gamma_percentiles}")
        if self.dataset_executor not in ("local", "serial"):
            raise ValueError(f"dataset_executor must be 'local' or 'serial', got {self.dataset_executor!r}")
        if self.executor not in ("local", "serial"):
            raise ValueError(f"executor must be 'local' or 'serial', got {self.executor!r}")
        for v in self.set_points_mps:
            if not isinstance(v, int | float) or not math.isfinite(v) or not 5.0 <= v <= 50.0:
                raise ValueError(f"set_points_mps must be finite speeds within 5..50 m/s, got {self.set_points_mps}")
        offs = self.pi_line_offsets_mps
        if (not all(isinstance(o, int | float) and math.isfinite(o) for o in offs) or 0.0 not in offs
                or len(set(offs)) != len(offs) or len(offs) < self.pi_line_degree + 2):
            raise ValueError(f"pi_line_offsets_mps must be {self.pi_line_degree + 2} or more distinct finite offsets "
                             f"including 0, got {offs}")
        if (isinstance(self.pi_brake_offset_mps, bool) or not isinstance(self.pi_brake_offset_mps, int | float)
                or not math.isfinite(self.pi_brake_offset_mps) or self.pi_brake_offset_mps < 0):
            raise ValueError(f"pi_brake_offset_mps must be a finite speed >= 0 m/s, got {self.pi_brake_offset_mps!r}")
        if self.max_workers is not None and (isinstance(self.max_workers, bool) or not isinstance(self.max_workers, int)
                                             or self.max_workers < 1):
            raise ValueError(f"max_workers must be a positive integer or None, got {self.max_workers!r}")
        if not self.formulations or any(f not in FORMULATIONS for f in self.formulations):
            raise ValueError(f"formulations must be some of {FORMULATIONS}, got {self.formulations}")
        if not all(isinstance(f, int | float) and math.isfinite(f) and f > 0 for f in self.eco_lambda_factors):
            raise ValueError(f"eco_lambda_factors must be positive finite numbers, got {self.eco_lambda_factors}")

    @classmethod
    def full(cls) -> ReproduceConfig:
        """The paper's experiment: whole roads, eight gammas, the default network."""
        return cls()

    @classmethod
    def quick_run(cls) -> ReproduceConfig:
        """The smoke test: the first 12 km of each road, four gammas, the quick network.

        The quick network is that of ``ecocruise train --quick`` (:meth:`DatasetSpec.quick
        <ecocruise.tuning.DatasetSpec.quick>`: the first 30 km of trp at the six set points,
        :data:`~ecocruise.tuning.QUICK_MAX_EPOCHS` epochs), kept in its own folder of the cache.
        """
        from ..tuning import QUICK_MAX_EPOCHS, DatasetSpec, TunerConfig

        return cls(n_gammas=4, road_length_m=QUICK_ROAD_LENGTH_M, quick=True, dataset_spec=DatasetSpec.quick(),
                   set_points_mps=(), pi_line_offsets_mps=(-1.0, -0.5, 0.0, 0.5, 1.0), eco_lambda_factors=(1.0, 1.03),
                   tuner_config=TunerConfig(max_epochs=QUICK_MAX_EPOCHS))


#: Test roads are cut to their first this many metres in the quick run [m].
QUICK_ROAD_LENGTH_M = 12000.0
#: Folder of the quick network inside the user's cache (the default model lives in ``model``).
QUICK_MODEL_DIRNAME = "quick-model"
