"""One MPC controller, composed of a formulation and a weight source.

An MPC cruise controller is two choices:

- **the formulation** (:class:`~ecocruise.control.MPCFormulation`): the problem it solves at every update, the
  paper's LMPC of eqs. 5-6 (:class:`~ecocruise.control.PaperFormulation`, weight gamma) or the eco MPC
  (:class:`~ecocruise.control.EcoFormulation`, fuel per distance with the cut-off plus a price of time lambda
  [kg/s], a coast rule and speed holding), each with its settings;
- **the weight source**: where the weight of each update comes from, fixed (:class:`FixedWeight`), a schedule
  along the road from inverse optimization of the DP optimum (:class:`WeightSchedule`, the paper's PT-MPC) or
  a network that predicts it from the grade preview (:class:`PredictedWeight`, the paper's AT-MPC).

:class:`MPCController` takes one of each. The six names of the paper and of the eco formulation are shorthands
that build it: :func:`LMPC`, :func:`PTMPC`, :func:`ATMPC` (the paper's formulation unless told otherwise) and
:func:`EcoLMPC`, :func:`EcoPTMPC`, :func:`EcoATMPC` (the eco formulation, whose tuned prices are held to
:data:`TUNED_LAMBDA_RATIO_RANGE` times the nominal lambda0 of the set point).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ..model import Road, VehicleParams
from ._controllers import ControlOutput, Observation
from ._eco import EcoFormulation, eco_formulation
from ._formulations import make_formulation
from ._limits import RoutePreview, SpeedCeiling, SpeedLimitPolicy, band_top_profile, set_speed_profile
from ._mpc import ControlLaw, MPCConfig, MPCFormulation
from ._safety import SpacingPolicy

__all__ = ["MPCController", "WeightSource", "FixedWeight", "WeightSchedule", "PredictedWeight", "GammaPredictor",
           "TUNED_LAMBDA_RATIO_RANGE", "LMPC", "PTMPC", "ATMPC", "EcoLMPC", "EcoPTMPC", "EcoATMPC"]


class GammaPredictor(Protocol):
    """Anything that predicts the MPC weight from a grade preview and the set point (the neural tuner).

    For the paper's AT-MPC the weight is gamma [-]; for AT-Eco-MPC it is the relative price of time
    ``lambda / lambda0(Vref)`` [-]. A predictor may say which by a ``target`` attribute ("gamma" or
    "lambda_ratio", as :class:`~ecocruise.tuning.GammaTuner` does); a controller refuses the other one.
    """

    n_preview: int

    def predict_one(self, grade_preview: np.ndarray, v_ref_mps: float) -> float:
        """The weight [-] for the preview grades [rise/run] and set point [m/s]."""


#: Band of the *tuned* price of time around the nominal lambda0(Vref) [-]: PT- and AT-Eco-MPC hold
#: ``lambda / lambda0`` within it before the speed-holding trim. The inverse optimization of the DP finds
#: ``lambda / lambda0`` in 0.94-1.87 (2.5-97.5 %) over the first 80 km of the training road trp at 20-32 m/s;
#: its tail beyond 1.5 (to 12 at 20 m/s) comes from windows where the DP rides its speed band downhill and the
#: price of time is barely identified. Unbounded, those prices made PT-Eco-MPC average 0.114 m/s above Vref on
#: rp1 at 20 m/s; within this band it holds the set speed (see the reproduce report).
TUNED_LAMBDA_RATIO_RANGE = (2.0 / 3.0, 1.5)


def _check_ratio_range(ratio_range: tuple[float, float] | None) -> tuple[float, float] | None:
    if ratio_range is None:
        return None
    try:
        lo, hi = (float(r) for r in ratio_range)
    except (TypeError, ValueError):
        raise ValueError(f"ratio_range must be (low, high) or None, got {ratio_range!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= 1.0 <= hi):
        raise ValueError(f"ratio_range must satisfy 0 < low <= 1 <= high (finite), got {ratio_range!r}")
    return lo, hi


# ---------------------------------------------------------------------------------------------------
# Weight sources
# ---------------------------------------------------------------------------------------------------

@runtime_checkable
class WeightSource(Protocol):
    """Where an MPC controller's weight comes from at each update.

    Attributes
    ----------
    name : the controller's label with this source ("LMPC(gamma=0.003)", "PT-MPC", "AT-MPC", ...)
    n_preview : grades ahead the source reads (0: none)
    weights_bounded : updates of the current run whose weight :attr:`ratio_range` changed
    """

    name: str
    n_preview: int
    weights_bounded: int

    def reset(self, road: Road, v_ref_mps: float, formulation: MPCFormulation) -> None:
        """Prepare for a run on ``road`` at ``v_ref_mps`` [m/s] (check lengths, zero the counts)."""

    def weight(self, obs: Observation, road: Road, v_ref_mps: float, law: ControlLaw) -> float:
        """The weight of this update, in the formulation's unit (``law.nominal_weight()`` is its lambda0)."""


class _Bounded:
    """The tuned-weight band of the schedule and the network: ``weight`` held to ``ratio_range * nominal``."""

    ratio_range: tuple[float, float] | None = None
    weights_bounded: int = 0

    def _bounded(self, weight: float, law: ControlLaw) -> float:
        if self.ratio_range is None:
            return weight
        nominal = law.nominal_weight()
        held = min(max(weight, self.ratio_range[0] * nominal), self.ratio_range[1] * nominal)
        if held != weight:
            self.weights_bounded += 1
        return held


class FixedWeight:
    """The same weight at every update: ``value`` (gamma, or lambda [kg/s] for the eco formulation), or None for
    the formulation's nominal weight at the set point (the eco MPC's lambda0(Vref))."""

    n_preview = 0
    weights_bounded = 0

    def __init__(self, value: float | None) -> None:
        if value is not None and (not math.isfinite(value) or value < 0):
            raise ValueError(f"the weight must be a finite number >= 0, got {value}")
        self.value = None if value is None else float(value)
        self.name = "LMPC" if value is None else f"LMPC(gamma={value:g})"

    def reset(self, road: Road, v_ref_mps: float, formulation: MPCFormulation) -> None:
        pass

    def weight(self, obs: Observation, road: Road, v_ref_mps: float, law: ControlLaw) -> float:
        return self.value if self.value is not None else law.nominal_weight()


class WeightSchedule(_Bounded):
    """The weight by road segment, ``values`` (e.g. gamma(k) or lambda(k) from inverse optimization of the DP
    optimum of the same road and set point: the pre-tuned MPC), held to ``ratio_range`` times the nominal weight
    (None: unbounded)."""

    n_preview = 0
    name = "PT-MPC"

    def __init__(self, values: np.ndarray, ratio_range: tuple[float, float] | None = None) -> None:
        g = np.asarray(values, dtype=float)
        if g.ndim != 1 or g.size == 0 or not np.all(np.isfinite(g)) or np.any(g < 0):
            raise ValueError("the weight schedule must be a non-empty 1-D array of finite values >= 0")
        self.values = g
        self.ratio_range = _check_ratio_range(ratio_range)

    def reset(self, road: Road, v_ref_mps: float, formulation: MPCFormulation) -> None:
        if self.values.size != road.n_segments:
            raise ValueError(f"{self.name} has {self.values.size} weights but road {road.name!r} has "
                             f"{road.n_segments} segments")
        self.weights_bounded = 0

    def weight(self, obs: Observation, road: Road, v_ref_mps: float, law: ControlLaw) -> float:
        return self._bounded(float(self.values[min(obs.index, self.values.size - 1)]), law)


class PredictedWeight(_Bounded):
    """The weight predicted at each update from the grade preview and the set point (the auto-tuned MPC).

    Parameters
    ----------
    predictor : a :class:`GammaPredictor`, e.g. a :class:`~ecocruise.tuning.GammaTuner`
    relative : the predictor gives the weight relative to the formulation's nominal weight (the eco tuner's
        ``lambda / lambda0(Vref)``), which the source multiplies by it; False: the weight itself (gamma)
    ratio_range : band of the predicted weight relative to the nominal one (None: unbounded)
    """

    name = "AT-MPC"

    def __init__(self, predictor: GammaPredictor, relative: bool = False,
                 ratio_range: tuple[float, float] | None = None) -> None:
        target = getattr(predictor, "target", None)
        expected = "lambda_ratio" if relative else "gamma"
        if target is not None and target != expected:
            # a predictor without ``target`` is taken on trust
            raise ValueError(f"the predictor was trained to predict {target!r}, but this controller needs "
                             f"{expected!r} (train it with the matching --formulation)")
        self.predictor = predictor
        self.relative = bool(relative)
        self.ratio_range = _check_ratio_range(ratio_range)
        self.n_preview = int(predictor.n_preview)

    def reset(self, road: Road, v_ref_mps: float, formulation: MPCFormulation) -> None:
        road.require_preview(self.n_preview)
        self.weights_bounded = 0

    def weight(self, obs: Observation, road: Road, v_ref_mps: float, law: ControlLaw) -> float:
        preview = road.preview_grade(obs.index, self.n_preview)
        w = float(self.predictor.predict_one(preview, v_ref_mps))
        return self._bounded(w * law.nominal_weight() if self.relative else w, law)


# ---------------------------------------------------------------------------------------------------
# The controller
# ---------------------------------------------------------------------------------------------------

@dataclass(eq=False)
class MPCController:
    """Receding-horizon cruise control: at each update the weight source gives the weight, the formulation's
    law solves its QP over the grade preview, and the first planned torque is requested.

    Parameters
    ----------
    formulation : :class:`~ecocruise.control.MPCFormulation` (or "paper" / "eco" with default settings)
    weights : a :class:`WeightSource`
    params : vehicle
    config : shared MPC settings (None: :meth:`MPCConfig.for_vehicle` of ``params``)
    name : label of the runs (None: the weight source's)
    spacing : the time gap to keep behind a lead (:class:`~ecocruise.control.SpacingPolicy`); None: the plan
        is blind to leads (the safety filter of :func:`~ecocruise.control.simulate` still keeps the gap safe).
        The eco formulation binds its plan's arrival times to the lead's; the paper's does not use it
    limits : how the road's speed limits and curves enter the plan (:class:`~ecocruise.control.SpeedLimitPolicy`):
        on a road with caps the eco formulation's band follows the capped set speed and its speed holding the
        time that set speed takes; the paper's LMPC keeps its published band (the plant's ceiling holds it)

    Attributes
    ----------
    law : the formulation's control law of the current set point (None before the first reset)
    coast_entries : coast phases entered in the current run (0 for formulations without a coast rule)
    weights_bounded : updates of the current run whose tuned weight the source's band changed
    """

    formulation: MPCFormulation
    weights: WeightSource
    params: VehicleParams
    config: MPCConfig | None = None
    name: str | None = None
    spacing: SpacingPolicy | None = None
    limits: SpeedLimitPolicy = field(default_factory=SpeedLimitPolicy)
    substeps: int = field(default=1, init=False)
    law: ControlLaw | None = field(default=None, init=False, repr=False)
    coast_entries: int = field(default=0, init=False)
    _v_ref: float = field(default=math.nan, init=False, repr=False)
    _road: Road | None = field(default=None, init=False, repr=False)
    _profiles: tuple[SpeedCeiling, SpeedCeiling] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.params, VehicleParams):
            raise ValueError(f"params must be a VehicleParams, got {type(self.params).__name__}")
        self.formulation = make_formulation(self.formulation)
        if not isinstance(self.weights, WeightSource):
            raise ValueError(f"weights must be a WeightSource, got {type(self.weights).__name__}")
        if self.config is None:
            self.config = MPCConfig.for_vehicle(self.params)
        if self.name is None:
            self.name = self.weights.name

    @property
    def weights_bounded(self) -> int:
        return self.weights.weights_bounded

    def reset(self, road: Road, v_ref_mps: float) -> None:
        road.require_preview(self.config.horizon)
        self.weights.reset(road, v_ref_mps, self.formulation)
        if self.law is None or v_ref_mps != self._v_ref:
            self.law = self.formulation.make_law(self.params, v_ref_mps, self.config, self.spacing)
        self.law.reset()
        self._v_ref = float(v_ref_mps)
        self._road = road
        self.coast_entries = 0
        set_speed = set_speed_profile(road, v_ref_mps, self.limits)
        self._profiles = None if set_speed is None else (set_speed, band_top_profile(road, self.limits))

    def act(self, obs: Observation) -> ControlOutput:
        t0 = time.perf_counter()
        weight = self.weights.weight(obs, self._road, self._v_ref, self.law)
        preview = self._road.preview_grade(obs.index, self.config.horizon)
        if self._profiles is None:
            step = self.law.step(obs, preview, weight)
        else:
            set_speed, top = self._profiles
            ahead = obs.position_m + self.config.ds_m * np.arange(1, self.config.horizon + 1)
            route = RoutePreview(set_speed_mps=set_speed.at(ahead), band_top_mps=top.at(ahead),
                                 reference_time_s=set_speed.time_to_s(obs.position_m))
            step = self.law.step(obs, preview, weight, route)
        self.coast_entries = step.coast_entries
        return ControlOutput(torque_nm=step.torque_nm, gamma=step.weight, compute_s=time.perf_counter() - t0,
                             solve_s=step.solve_time_s, fallback=step.fallback, failed=step.failed,
                             coast_entries=step.coast_entries, mode=step.mode)


# ---------------------------------------------------------------------------------------------------
# The paper's names and their eco twins: shorthands for an MPCController
# ---------------------------------------------------------------------------------------------------

def _check_price_of_time(values: np.ndarray) -> None:
    v = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise ValueError("the eco MPC's price of time lambda [kg/s] must be finite and > 0")


def LMPC(gamma: float, params: VehicleParams, config: MPCConfig | None = None,
         formulation: MPCFormulation | str | None = None) -> MPCController:
    """The MPC with a fixed weight ``gamma``: the paper's LMPC of eqs. 5-6 unless ``formulation`` says otherwise
    ("eco" or an :class:`~ecocruise.control.EcoFormulation`: ``gamma`` is then the price of time [kg/s])."""
    return MPCController(make_formulation(formulation), FixedWeight(gamma), params, config)


def PTMPC(gamma_by_index: np.ndarray, params: VehicleParams, config: MPCConfig | None = None,
          formulation: MPCFormulation | str | None = None) -> MPCController:
    """Pre-tuned MPC: gamma(k) for every road segment, from inverse optimization of the DP optimum of the same
    road and set point (:mod:`ecocruise.tuning`); ``formulation`` as :func:`LMPC`."""
    return MPCController(make_formulation(formulation), WeightSchedule(gamma_by_index), params, config)


def ATMPC(predictor: GammaPredictor, params: VehicleParams, config: MPCConfig | None = None,
          formulation: MPCFormulation | str | None = None) -> MPCController:
    """Auto-tuned MPC: each update predicts gamma from the grade preview and the set point (the paper's AT-MPC);
    ``formulation`` as :func:`LMPC`."""
    return MPCController(make_formulation(formulation), PredictedWeight(predictor), params, config)


def EcoLMPC(lambda_kg_s: float | None = None, *, params: VehicleParams, config: MPCConfig | None = None,
            formulation: EcoFormulation | str | None = None, speed_feedback: bool | None = None,
            spacing: SpacingPolicy | None = None) -> MPCController:
    """Eco MPC with a fixed price of time, trimmed to hold the average speed.

    Parameters
    ----------
    lambda_kg_s : price of time [kg/s]; None (default): the nominal lambda0(Vref) at which steady cruise is
        optimal (:func:`ecocruise.control.steady_cruise`)
    params, config : vehicle and the shared MPC settings (:class:`ecocruise.control.MPCConfig`)
    formulation : an :class:`ecocruise.control.EcoFormulation` (default settings if None)
    speed_feedback : switch the average-speed trim of lambda on or off (None: as the formulation says, on by
        default)
    spacing : keep this time gap behind a lead (:class:`MPCController`); None: blind to leads
    """
    if lambda_kg_s is not None:
        _check_price_of_time(np.asarray(float(lambda_kg_s)))
    name = "Eco-MPC" if lambda_kg_s is None else f"Eco-MPC(lambda={lambda_kg_s:g})"
    return MPCController(eco_formulation(formulation, speed_feedback), FixedWeight(lambda_kg_s), params, config,
                         name, spacing)


def EcoPTMPC(lambda_by_index: np.ndarray, *, params: VehicleParams, config: MPCConfig | None = None,
             formulation: EcoFormulation | str | None = None, speed_feedback: bool | None = None,
             ratio_range: tuple[float, float] | None = TUNED_LAMBDA_RATIO_RANGE,
             spacing: SpacingPolicy | None = None) -> MPCController:
    """Eco MPC with the price of time by road index, ``lambda_by_index`` [kg/s] (e.g. from inverse optimization
    of the DP), held to ``ratio_range`` times lambda0(Vref) (:data:`TUNED_LAMBDA_RATIO_RANGE`; None: unbounded)
    and trimmed to hold the average speed; other arguments as :func:`EcoLMPC`."""
    source = WeightSchedule(lambda_by_index, ratio_range)
    _check_price_of_time(source.values)
    return MPCController(eco_formulation(formulation, speed_feedback), source, params, config, "PT-Eco-MPC", spacing)


def EcoATMPC(predictor: GammaPredictor, *, params: VehicleParams, config: MPCConfig | None = None,
             formulation: EcoFormulation | str | None = None, speed_feedback: bool | None = None,
             ratio_range: tuple[float, float] | None = TUNED_LAMBDA_RATIO_RANGE,
             spacing: SpacingPolicy | None = None) -> MPCController:
    """Eco MPC with the price of time predicted each update, trimmed to hold the average speed.

    ``predictor`` predicts the *relative* price of time ``lambda / lambda0(Vref)`` [-] (a
    :class:`~ecocruise.tuning.GammaTuner` trained with ``formulation="eco"``, whose target is that ratio); the
    controller multiplies it by the nominal lambda0 of its vehicle and set point and holds it to ``ratio_range``
    (:data:`TUNED_LAMBDA_RATIO_RANGE`; None: unbounded). Other arguments as :func:`EcoLMPC`.
    """
    source = PredictedWeight(predictor, relative=True, ratio_range=ratio_range)
    return MPCController(eco_formulation(formulation, speed_feedback), source, params, config, "AT-Eco-MPC", spacing)
