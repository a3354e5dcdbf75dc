"""What a run is worth: fuel accounting (the PI line at equal average speed, the kinetic-energy
correction), the experiments and their cases, the claims, :func:`reproduce` and its report, and the benchmarks
of the controller step.

May import the layers below: model, plant, optimal, control, tuning.
"""

from __future__ import annotations

from ._accounting import (
    PLANT_FRONTIER_TOLERANCE_PCT,
    Frontier,
    FrontierGap,
    PILine,
    fit_pi_line,
    frontier_gap,
    saving_pct,
)
from ._bench import (
    GAMMA_FIXED,
    GAMMA_RANGE,
    LAMBDA_RANGE_REL,
    V_REF_MPS,
    EcoBenchmark,
    LMPCBenchmark,
    main,
    run_eco_benchmark,
    run_lmpc_benchmark,
    run_pipeline_benchmarks,
)
from ._cases import (
    PAPER_CASES,
    VEHICLE_SET_POINTS,
    CruiseSetPoints,
    paper_cases,
    vehicle_set_points,
    with_vehicle_set_points,
)
from ._claims import FULL_RUN_COMMAND, QUICK_DECIDES, Claim, evaluate_claims
from ._config import (
    FORMULATIONS,
    PAPER_STEP_MS,
    QUICK_MODEL_DIRNAME,
    QUICK_ROAD_LENGTH_M,
    ClaimCriteria,
    ReproduceConfig,
)
from ._cycle_drive import CycleRun, SpeedCycle, drive_cycle, load_speed_cycle
from ._experiments import (
    CONTROLLER_KINDS,
    RESULT_COLUMNS,
    ControllerRun,
    EvalCase,
    RoadExperiment,
    check_case,
    evaluate_grid,
    evaluate_road,
    evaluation_stretch,
    expand_cases,
    frontier_targets,
    gamma_sweep,
    make_controller,
)
from ._report import (
    plot_dp,
    plot_fuel_economy,
    plot_inverse,
    plot_network,
    plot_road,
    plot_simulation,
    plot_trajectories,
    reproduce_html,
    save_figure,
    simulation_columns,
    vehicles_html,
    write_csv,
    write_json,
    write_reproduce_html,
    write_table_csv,
    write_vehicles_html,
)
from ._reproduce import (
    COMPARISON_CONTROLLERS,
    COMPARISON_FILES,
    OUTPUT_FILES,
    PARTIAL_DIRNAME,
    VEHICLES_DIRNAME,
    NetworkOutcome,
    PendingNetwork,
    ReproduceResult,
    VehicleComparison,
    comparison_rows,
    obtain_network,
    reproduce,
    reproduce_vehicles,
)
from ._steptiming import TIMED_LABEL, StepTiming, time_steps_alone
from ._traffic_grid import (
    LIMIT_COLUMNS,
    TRAFFIC_COLUMNS,
    LimitRun,
    TrafficResult,
    TrafficRun,
    limit_layout,
    limits_claims,
    limits_grid,
    traffic_claims,
    traffic_grid,
)

__all__ = [
    "FULL_RUN_COMMAND", "QUICK_DECIDES",
    "TRAFFIC_COLUMNS", "TrafficResult", "TrafficRun", "traffic_claims", "traffic_grid", "LIMIT_COLUMNS", "LimitRun",
    "limit_layout", "limits_claims", "limits_grid",
    "COMPARISON_CONTROLLERS", "COMPARISON_FILES", "CONTROLLER_KINDS", "Claim", "ClaimCriteria", "ControllerRun",
    "CruiseSetPoints", "CycleRun", "EcoBenchmark", "EvalCase", "FORMULATIONS", "Frontier", "FrontierGap",
    "GAMMA_FIXED", "GAMMA_RANGE", "LAMBDA_RANGE_REL", "LMPCBenchmark", "NetworkOutcome", "OUTPUT_FILES",
    "PAPER_CASES", "PAPER_STEP_MS", "PARTIAL_DIRNAME", "PILine", "PLANT_FRONTIER_TOLERANCE_PCT", "PendingNetwork",
    "QUICK_MODEL_DIRNAME", "QUICK_ROAD_LENGTH_M", "RESULT_COLUMNS", "ReproduceConfig", "ReproduceResult",
    "RoadExperiment", "SpeedCycle", "StepTiming", "TIMED_LABEL", "VEHICLES_DIRNAME", "VEHICLE_SET_POINTS",
    "V_REF_MPS", "VehicleComparison", "check_case", "comparison_rows", "drive_cycle", "evaluate_claims",
    "evaluate_grid", "evaluate_road", "evaluation_stretch", "expand_cases", "fit_pi_line", "frontier_gap",
    "frontier_targets", "gamma_sweep", "load_speed_cycle", "main", "make_controller", "obtain_network",
    "paper_cases", "plot_dp", "plot_fuel_economy", "plot_inverse", "plot_network", "plot_road", "plot_simulation",
    "plot_trajectories", "reproduce", "reproduce_html", "reproduce_vehicles", "run_eco_benchmark",
    "run_lmpc_benchmark", "run_pipeline_benchmarks", "save_figure", "saving_pct", "simulation_columns",
    "time_steps_alone", "vehicle_set_points", "vehicles_html", "with_vehicle_set_points", "write_csv", "write_json",
    "write_reproduce_html", "write_table_csv", "write_vehicles_html",
]
