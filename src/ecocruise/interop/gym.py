"""A Gymnasium environment of the eco-driving problem on the nonlinear plant: ``ecocruise/EcoCruise-v0``.

This module is an optional extra: it imports :mod:`gymnasium` (``pip install "gymnasium>=0.29"``).
Importing it registers the environment, so that::

    import ecocruise.interop.gym  # noqa: F401  (registers the id)
    env = gymnasium.make("ecocruise/EcoCruise-v0", roads=("rp2",), v_ref_range_mps=(22.0, 30.0))

or, without the import, ``gymnasium.make("ecocruise.interop:ecocruise/EcoCruise-v0")``.

Dynamics
--------
One :meth:`EcoCruiseEnv.step` is one ``ds`` segment of the road (30 m for the built-in roads) on the same
:class:`~ecocruise.plant.Plant` and with the same integration as :func:`~ecocruise.control.simulate`: the
action, a 6th-gear-equivalent torque request ``T6`` [Nm], is held over the segment by one
``Plant.advance(T6, ds)`` call, exactly what ``simulate`` does for a controller with one update per segment
(``substeps = 1``, every MPC). :meth:`EcoCruiseEnv.step_controller` advances a segment with an
:class:`~ecocruise.control.Controller` instead: it calls ``controller.act`` ``controller.substeps``
times, each time on the :class:`~ecocruise.control.Observation` that ``simulate`` builds, and advances the
plant ``ds / substeps`` after each, which is how PI's 10 updates per segment run; :func:`run_policy` drives a
whole episode that way and reproduces ``simulate`` to the last bit.

Observation
-----------
A float64 vector (:data:`OBSERVATION_NAMES` for its first entries) ::

    [ V [m/s], V_avg [m/s], V_ref [m/s], gear [-], grade[k], ..., grade[k + n_preview - 1] [rise/run] ]

with ``V_avg`` = distance / time since the start (the initial speed at ``t = 0``, as the controllers see it),
``gear`` the engaged gear 1..n (the off-going one during a shift) and the grades of the next ``n_preview``
segments, starting with the one the vehicle is about to drive (default 100 segments = 3 km, the neural
tuner's preview). Bounds: speeds in ``[0, 100]`` m/s, grades in ``[-1, 1]``; values outside (not reachable on
the built-in roads: the vehicle tops out at 54 m/s on the flat) are clipped to the bounds, ``info`` carries
the true speed.

Behind a lead (``lead=``, a built-in name of :data:`~ecocruise.control.BUILTIN_LEADS`, built on each episode's
road and set point, or a :class:`~ecocruise.model.LeadScenario`) two entries follow ``gear``
(:data:`LEAD_OBSERVATION_NAMES`): the gap to the lead [m] and its speed relative to the ego, ``V_lead - V`` [m/s];
while the lane ahead is empty (before a cut-in) they read ``gap_max_m`` (500 m) and 0. Bounds: the gap in
``[0, gap_max_m]``, the relative speed in ``[-50, 50]`` m/s.

Action
------
``Box(low=torque_min_nm, high=torque_max_nm, shape=(1,))`` [Nm], default the MPCs' torque bounds for the vehicle
(:meth:`ecocruise.control.MPCConfig.for_vehicle`; ``[-250, 249.5]`` for the paper's, 249.5 Nm being its engine's peak
torque in top gear; a negative request brakes). An action outside the box is clipped into it. With
``torque_max_nm=None`` the upper bound is what the powertrain delivers at the current speed in any gear,
``T6_max(V)`` (:func:`~ecocruise.model.max_tractive_torque_6th_nm`, which a kickdown provides; PI's
default), evaluated at the segment start: the box then reaches to the largest ``T6_max`` over 0-80 m/s
(about 1530 Nm, first gear at low speed) and each request is clipped to ``T6_max(V)``. With
``normalize_action=True`` the box is ``[-1, 1]`` and maps linearly onto ``[torque_min_nm, upper]`` (``upper``
being ``torque_max_nm`` or ``T6_max(V)``). The torque goes to the plant in drive (:mod:`ecocruise.model`): a
request at or below the motoring torque closes the pedal in gear (engine braking, the brakes add the rest).
With ``driveline_modes=True`` the action is ``Tuple((box, Discrete(n)))``: the torque and the driveline mode,
``0`` drive, ``1`` in gear with the injection cut, ``2`` neutral (only where the vehicle may coast in neutral;
``n`` is 2 without it).

Reward
------
``reward = -reward_per_kg * (fuel + ke + time + band + stall)`` per segment, all terms in kg of fuel
(:class:`RewardConfig`):

* ``fuel``: the fuel the plant burnt over the segment [kg];
* ``ke``: the kinetic-energy correction of :mod:`ecocruise.control`, ``-k (E_kin(V_end) - E_kin(V_start))``
  with ``k = marginal_fuel_kg_per_j(V_ref)`` [kg/J] and ``E_kin = m V^2 / 2``: per segment
  (``ke_correction="step"``, default; it is the potential-based shaping ``Phi = -k E_kin``, which telescopes,
  so that the undiscounted episode sum of ``fuel + ke`` is the episode's ``fuel_ke_kg`` of ``simulate``), once
  at the last segment (``"terminal"``: the same episode sum) or not at all (``"none"``: raw fuel);
* ``time``: ``time_price_kg_s * dt`` with ``dt`` the segment time [s], the eco MPC's price of time
  (default: its nominal ``lambda0(V_ref)``, :func:`~ecocruise.control.nominal_lambda_kg_s`, at which steady
  cruise at the set point is optimal on the flat; 1.92e-3 kg/s at 30 m/s);
* ``band``: ``band_penalty_kg_per_m * excursion * dt``, ``excursion`` [m/s] being how far the segment's mid
  speed ``(V_start + V_end) / 2`` lies outside ``[V_ref - band, V_ref + band]``; the episode sum is the
  penalty times ``simulate``'s ``speed_violation_integral_m``;
* ``gap``: behind a lead, ``gap_penalty_kg_per_s2 * max(0, t_gap - gap / V) * dt`` at the segment's end: the
  time spent below the spacing policy's time gap, priced per second of shortfall;
* ``stall``: ``stall_penalty_kg`` once if the vehicle stalls (:class:`~ecocruise.plant.PlantStalled`).

The plant is driven through the same filters as in ``simulate`` (:class:`~ecocruise.control.PlantGuard`): behind
a lead the safety filter keeps the safe distance whatever the action asks, and on a road with speed limits or
curves the ceiling keeps every point within the cap plus its allowance.

Episodes
--------
:meth:`EcoCruiseEnv.reset` draws a road from ``roads`` (built-in names, file paths, :class:`~ecocruise.model.Road`
objects, or :class:`~ecocruise.model.SyntheticRoadSpec` templates / ``"synthetic"``, built with a seed drawn
from the environment's generator) and a set point (from ``v_ref_mps`` or uniformly in ``v_ref_range_mps``);
under ``reset(seed=...)`` everything is deterministic. The vehicle starts in steady state at ``v0_mps``
(default: the set point), as in ``simulate``. An episode covers the road up to its end minus ``end_margin_m``
(default: the preview, ``n_preview * ds``; 3 km = ``simulate``'s default evaluation margin), so the preview
never reaches past the road end; there the episode is **truncated** (``truncated=True``: the road goes on,
bootstrap from the last observation). It is **terminated** only by a stall.

Info
----
Every ``info`` holds ``road``, ``v_ref_mps``, ``segment`` (segments driven), ``distance_m`` (the grid point
``segment * ds``, as ``simulate`` reports distance; the stall point after a stall), ``position_m`` (the plant's
integrated position, equal to it within round-off), ``time_s``,
``fuel_kg`` (cumulative since the start), ``v_mps``, ``v_avg_mps``, ``gear``, and after a step also
``segment_fuel_kg``, ``segment_time_s``, ``torque_request_nm`` (time-mean request over the segment),
``cost_fuel_kg``, ``cost_ke_kg``, ``cost_time_kg``, ``cost_band_kg``, ``cost_gap_kg``, ``cost_stall_kg`` and
``stalled``; behind a lead also ``gap_m``, ``lead_speed_mps`` and ``time_gap_s`` (None while the lane is empty).
At the episode end it adds ``fuel_ke_kg``, ``ke_correction_kg``, ``ke_factor_kg_per_j`` (as
:func:`~ecocruise.control.ke_corrected_fuel_kg`) and ``avg_speed_mps``, and behind a lead ``following`` (the
:class:`~ecocruise.control.FollowingMetrics` as a dict).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from ..control import (
    Controller,
    LeadTracker,
    MPCConfig,
    Observation,
    PlantGuard,
    SafetyFilter,
    SpacingPolicy,
    SpeedLimitPolicy,
    builtin_lead,
    ke_corrected_fuel_kg,
    plant_ceiling,
)
from ..model import (
    DriveMode,
    LeadScenario,
    Road,
    SyntheticRoadSpec,
    VehicleParams,
    builtin_vehicle,
    load_road,
    marginal_fuel_kg_per_j,
    max_tractive_torque_6th_nm,
    neutral_available,
    synthetic_road,
)
from ..plant import STALL_SPEED_MPS, Plant, PlantParams, PlantStalled

__all__ = ["ENV_ID", "EcoCruiseEnv", "RewardConfig", "PolicyRun", "run_policy", "OBSERVATION_NAMES",
           "LEAD_OBSERVATION_NAMES", "DEFAULT_SYNTHETIC_SPEC", "KE_CORRECTION_MODES"]

#: The registered id.
ENV_ID = "ecocruise/EcoCruise-v0"
#: Names of the leading observation entries; the grade preview follows.
OBSERVATION_NAMES = ("v_mps", "v_avg_mps", "v_ref_mps", "gear")
#: With a lead, these two follow ``gear`` (the gap [m] and ``V_lead - V`` [m/s]).
LEAD_OBSERVATION_NAMES = ("gap_m", "lead_relative_speed_mps")
#: The gap reported while the lane ahead is empty, and the bound of the gap entry [m].
GAP_MAX_M = 500.0
#: Bound of the relative-speed entry [m/s].
REL_SPEED_MAX_MPS = 50.0
#: ``_observation``'s default: look the lead up (the caller has not).
_LOOK = object()
#: How the reward books the kinetic-energy correction (see :class:`RewardConfig`).
KE_CORRECTION_MODES = ("step", "terminal", "none")
#: Template of the ``"synthetic"`` road entry: a 20 km hilly road, seed redrawn at every reset.
DEFAULT_SYNTHETIC_SPEC = SyntheticRoadSpec(length_m=20_000.0, seed=0)

_MPC = MPCConfig()
#: The paper vehicle's default torque bounds [Nm]: the MPCs' (``MPCConfig.torque_min_nm``,
#: ``MPCConfig.torque_max_nm``); other vehicles get theirs from :meth:`~ecocruise.control.MPCConfig.for_vehicle`.
DEFAULT_TORQUE_MIN_NM = float(_MPC.torque_min_nm)
DEFAULT_TORQUE_MAX_NM = float(_MPC.torque_max_nm)
#: Observation bound of every speed entry [m/s].
OBS_SPEED_MAX_MPS = 100.0
#: Speed range [m/s] over which the upper action bound with ``torque_max_nm=None`` is taken.
_T_MAX_SPEED_RANGE_MPS = 80.0
#: Largest number of loaded roads the environment keeps (synthetic draws are not cached).
_ROAD_CACHE_SIZE = 16

RoadLike = str | Path | Road | SyntheticRoadSpec


def _check_finite(name: str, value: object, *, positive: bool = False, nonneg: bool = False) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if positive and x <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    if nonneg and x < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return x


def _check_v_ref(name: str, value: object) -> float:
    v = _check_finite(name, value, positive=True)
    if v > OBS_SPEED_MAX_MPS:
        raise ValueError(f"{name} must be at most {OBS_SPEED_MAX_MPS:g} m/s (the observation bound), got {value!r}")
    return v


@dataclass(frozen=True)
class RewardConfig:
    """How a segment's outcome turns into the reward (see the module notes).

    ``reward = -reward_per_kg * (fuel + ke + time + band + stall)``, every term in kg of fuel.

    Parameters
    ----------
    reward_per_kg : scale of the reward [1/kg], > 0; the default 1000 gives the reward in grams
        (about -1.3 per segment in steady cruise at 30 m/s)
    ke_correction : "step" (default: ``-k dE_kin`` every segment), "terminal" (``-k (E_kin(V_end) -
        E_kin(V_0))`` at the last segment) or "none"; ``k`` = :func:`~ecocruise.model.marginal_fuel_kg_per_j`
        at the set point [kg/J]. With "step" or "terminal" the undiscounted episode sum of the fuel and
        correction terms is the kinetic-energy-corrected fuel ``fuel_ke_kg`` of :func:`~ecocruise.control.simulate`
    time_price_kg_s : price of time lambda [kg/s], >= 0; None (default): the eco MPC's nominal lambda0(V_ref)
        (:func:`~ecocruise.control.nominal_lambda_kg_s`), 0: fuel only
    band_half_width_mps : half-width of the speed band around the set point [m/s], > 0 (``simulate``'s
        ``v_band_mps``, 3 m/s by default)
    band_penalty_kg_per_m : price of the excursion outside the band [kg per (m/s * s)], >= 0; the default
        2e-3 charges 2 g per second and m/s outside, above the 1.25 g/s that cruise at 30 m/s burns
    stall_penalty_kg : charged once when the vehicle stalls [kg], >= 0
    gap_penalty_kg_per_s2 : behind a lead, the price of a second of time gap below ``t_gap``, per second
        [kg/s per s], >= 0; the default 5e-3 charges 2.5 g/s at half a second short, twice cruise's fuel rate

    Raises
    ------
    ValueError
        On a value outside its range, with the field's name in the message.
    """

    reward_per_kg: float = 1000.0
    ke_correction: str = "step"
    time_price_kg_s: float | None = None
    band_half_width_mps: float = 3.0
    band_penalty_kg_per_m: float = 2e-3
    stall_penalty_kg: float = 1.0
    gap_penalty_kg_per_s2: float = 5e-3

    def __post_init__(self) -> None:
        _check_finite("RewardConfig.reward_per_kg", self.reward_per_kg, positive=True)
        if self.ke_correction not in KE_CORRECTION_MODES:
            raise ValueError(f"RewardConfig.ke_correction must be one of {', '.join(KE_CORRECTION_MODES)}, "
                             f"got {self.ke_correction!r}")
        if self.time_price_kg_s is not None:
            _check_finite("RewardConfig.time_price_kg_s [kg/s]", self.time_price_kg_s, nonneg=True)
        _check_finite("RewardConfig.band_half_width_mps [m/s]", self.band_half_width_mps, positive=True)
        _check_finite("RewardConfig.band_penalty_kg_per_m", self.band_penalty_kg_per_m, nonneg=True)
        _check_finite("RewardConfig.stall_penalty_kg [kg]", self.stall_penalty_kg, nonneg=True)
        _check_finite("RewardConfig.gap_penalty_kg_per_s2", self.gap_penalty_kg_per_s2, nonneg=True)


@functools.lru_cache(maxsize=8)
def _t_max_ceiling_nm(params: VehicleParams) -> float:
    """An upper bound [Nm] of ``T6_max(V)`` over 0-80 m/s, rounded up to a whole Nm (the box's high end)."""
    v = np.linspace(0.0, _T_MAX_SPEED_RANGE_MPS, 8001)
    return float(math.ceil(float(np.max(max_tractive_torque_6th_nm(v, params))) + 1.0))


@functools.lru_cache(maxsize=64)
def _nominal_lambda_kg_s(v_ref_mps: float, params: VehicleParams, ds_m: float) -> float:
    from ..control import nominal_lambda_kg_s

    return float(nominal_lambda_kg_s(v_ref_mps, params, ds_m=ds_m))


class EcoCruiseEnv(gymnasium.Env):
    """Eco-driving on the nonlinear plant: one step per road segment, a torque request as the action.

    Parameters
    ----------
    roads : the road set of :meth:`reset`: one entry or a sequence of built-in names (``rp1``, ``rp2``, ``arp``,
        ``trp``, ``flat``), file paths (``.csv``, ``.gpx``, :func:`~ecocruise.model.load_road`),
        :class:`~ecocruise.model.Road` objects, :class:`~ecocruise.model.SyntheticRoadSpec` templates (built
        with a seed drawn at each reset) or ``"synthetic"`` (:data:`DEFAULT_SYNTHETIC_SPEC`); default ``rp1``
    v_ref_mps : set point [m/s], or a sequence to draw from uniformly; default 30 m/s (unless
        ``v_ref_range_mps`` is given)
    v_ref_range_mps : ``(low, high)`` [m/s]: draw the set point uniformly in it instead
    v0_mps : initial speed [m/s]; None (default): the set point (``simulate``'s default)
    n_preview : grade preview length in segments, >= 1 (default 100 = 3 km)
    end_margin_m : the episode stops this far before the road end [m] (truncation); None (default): the
        preview length ``n_preview * ds``
    torque_min_nm, torque_max_nm : action bounds [Nm]; by default the MPCs' for the vehicle
        (:meth:`ecocruise.control.MPCConfig.for_vehicle`: -250 and 249.5 for the paper's, ``torque_min_nm=None`` and
        ``torque_max_nm="peak"``, its engine's peak torque); ``torque_max_nm=None``: ``T6_max(V)`` at the segment
        start
    normalize_action : actions in ``[-1, 1]`` mapped linearly onto the torque bounds
    reward : the reward's terms (:class:`RewardConfig`)
    plant_params : the plant (default :class:`~ecocruise.plant.PlantParams` of the built-in registry's paper
        vehicle, ``builtin_vehicle("paper-escape")``)
    render_mode : must be None (no rendering)
    lead : a lead vehicle ahead: a built-in name (:data:`~ecocruise.control.BUILTIN_LEADS`, built on each
        episode's road and set point) or a :class:`~ecocruise.model.LeadScenario`; None: an empty road
    spacing : the spacing policy of the lead (default :class:`~ecocruise.control.SpacingPolicy`)
    limits : how a road's speed limits and curves are kept on the plant (default
        :class:`~ecocruise.control.SpeedLimitPolicy`)

    Attributes
    ----------
    road : the road of the current episode (None before the first reset)
    v_ref_mps : the set point of the current episode [m/s]
    plant : the :class:`~ecocruise.plant.Plant` of the current episode
    n_steps : segments in the current episode
    """

    metadata = {"render_modes": []}

    def __init__(self, roads: RoadLike | Sequence[RoadLike] = "rp1", v_ref_mps: float | Sequence[float] | None = None,
                 v_ref_range_mps: tuple[float, float] | None = None, v0_mps: float | None = None,
                 n_preview: int = 100, end_margin_m: float | None = None,
                 torque_min_nm: float | None = None, torque_max_nm: float | str | None = "peak",
                 normalize_action: bool = False, reward: RewardConfig | None = None,
                 plant_params: PlantParams | None = None, render_mode: str | None = None,
                 driveline_modes: bool = False, lead: str | LeadScenario | None = None,
                 spacing: SpacingPolicy | None = None, limits: SpeedLimitPolicy | None = None) -> None:
        super().__init__()
        if render_mode is not None:
            raise ValueError(f"EcoCruiseEnv does not render; render_mode must be None, got {render_mode!r}")
        self.render_mode = None
        if isinstance(n_preview, bool) or not isinstance(n_preview, (int, np.integer)) or n_preview < 1:
            raise ValueError(f"n_preview must be an integer >= 1 [segments], got {n_preview!r}")
        self.n_preview = int(n_preview)
        self.end_margin_m = None if end_margin_m is None else _check_finite("end_margin_m", end_margin_m,
                                                                               nonneg=True)
        self.plant_params = (plant_params if plant_params is not None
                             else PlantParams(vehicle=builtin_vehicle("paper-escape")))
        if not isinstance(self.plant_params, PlantParams):
            raise ValueError("plant_params must be a PlantParams")
        self.reward_config = reward if reward is not None else RewardConfig()
        if not isinstance(self.reward_config, RewardConfig):
            raise ValueError("reward must be a RewardConfig")
        self._vehicle = self.plant_params.vehicle
        if lead is not None and not isinstance(lead, (str, LeadScenario)):
            raise ValueError(f"lead must be a built-in lead name or a LeadScenario, got {lead!r}")
        self.lead = lead
        self.spacing = SpacingPolicy() if spacing is None else spacing
        self.limits = SpeedLimitPolicy() if limits is None else limits
        self._tracker: LeadTracker | None = None
        self._guard: PlantGuard | None = None

        # Set points.
        if v_ref_range_mps is not None:
            if v_ref_mps is not None:
                raise ValueError("give either v_ref_mps (a value or a set) or v_ref_range_mps, not both")
            try:
                lo, hi = (float(x) for x in v_ref_range_mps)
            except (TypeError, ValueError):
                raise ValueError(f"v_ref_range_mps must be (low, high) [m/s], got {v_ref_range_mps!r}") from None
            _check_v_ref("v_ref_range_mps low [m/s]", lo)
            _check_v_ref("v_ref_range_mps high [m/s]", hi)
            if lo > hi:
                raise ValueError(f"v_ref_range_mps must have low <= high, got {v_ref_range_mps!r}")
            self._v_ref_range: tuple[float, float] | None = (lo, hi)
            self._v_ref_set: tuple[float, ...] = ()
        else:
            vals = [30.0] if v_ref_mps is None else (
                [v_ref_mps] if np.ndim(v_ref_mps) == 0 else list(v_ref_mps))  # type: ignore[arg-type]
            if not vals:
                raise ValueError("v_ref_mps must not be an empty set")
            self._v_ref_set = tuple(_check_v_ref("v_ref_mps [m/s]", v) for v in vals)
            self._v_ref_range = None
        self._v0 = None if v0_mps is None else _check_finite("v0_mps [m/s]", v0_mps)
        if self._v0 is not None and self._v0 <= STALL_SPEED_MPS:
            raise ValueError(f"v0_mps must exceed the stall speed {STALL_SPEED_MPS} m/s, got {v0_mps!r}")
        if self._v0 is None:
            low_vref = self._v_ref_range[0] if self._v_ref_range else min(self._v_ref_set)
            if low_vref <= STALL_SPEED_MPS:
                raise ValueError(f"the set point starts the vehicle and must exceed {STALL_SPEED_MPS} m/s")

        # Roads: fixed ones are loaded now, so that a bad name fails here.
        entries = [roads] if isinstance(roads, (str, Path, Road, SyntheticRoadSpec)) else list(roads)
        if not entries:
            raise ValueError("roads must not be empty")
        self._road_cache: dict[str, Road] = {}
        self._roads: list[Road | SyntheticRoadSpec] = []
        for entry in entries:
            item = self._resolve(entry)
            if isinstance(item, Road):
                self._check_road_length(item.name, item.n_segments, item.ds_m)
            else:
                self._check_road_length("synthetic template", int(round(item.length_m / item.ds_m)), item.ds_m)
            self._roads.append(item)

        # Spaces.
        own = MPCConfig.for_vehicle(self._vehicle)
        if torque_min_nm is None:
            torque_min_nm = own.torque_min_nm
        if isinstance(torque_max_nm, str):
            if torque_max_nm != "peak":
                raise ValueError(f"torque_max_nm must be a torque [Nm], None or 'peak', got {torque_max_nm!r}")
            torque_max_nm = own.torque_max_nm
        self.torque_min_nm = _check_finite("torque_min_nm [Nm]", torque_min_nm)
        if torque_max_nm is None:
            self.torque_max_nm: float | None = None
            high = _t_max_ceiling_nm(self._vehicle)
        else:
            self.torque_max_nm = _check_finite("torque_max_nm [Nm]", torque_max_nm)
            high = self.torque_max_nm
        if not self.torque_min_nm < high:
            raise ValueError(f"torque_min_nm ({torque_min_nm}) must be below torque_max_nm ({torque_max_nm})")
        self._box_high_nm = float(high)
        self.normalize_action = bool(normalize_action)
        if self.normalize_action:
            box = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64)
        else:
            box = spaces.Box(self.torque_min_nm, self._box_high_nm, shape=(1,), dtype=np.float64)
        self.driveline_modes = bool(driveline_modes)
        self._modes = (DriveMode.DRIVE, DriveMode.CUT) + (
            (DriveMode.NEUTRAL,) if neutral_available(self._vehicle) else ())
        self.action_space = spaces.Tuple((box, spaces.Discrete(len(self._modes)))) if self.driveline_modes else box
        n_gears = self._vehicle.powertrain.n_gears
        lead_low, lead_high = (([0.0, -REL_SPEED_MAX_MPS], [GAP_MAX_M, REL_SPEED_MAX_MPS]) if lead is not None
                               else ([], []))
        low = np.concatenate([[0.0, 0.0, 0.0, 1.0], lead_low, np.full(self.n_preview, -1.0)])
        high_obs = np.concatenate([[OBS_SPEED_MAX_MPS] * 3 + [float(n_gears)], lead_high, np.full(self.n_preview, 1.0)])
        self.observation_space = spaces.Box(low, high_obs, dtype=np.float64)
        self._obs_low, self._obs_high = low, high_obs

        # Episode state.
        self.road: Road | None = None
        self.v_ref_mps = math.nan
        self.plant: Plant | None = None
        self.n_steps = 0
        self._k = 0
        self._done = True
        self._stalled = False
        self._v_start = math.nan
        self._ke_k = math.nan
        self._lambda = 0.0
        self._half_m = 0.5 * self._vehicle.powertrain.mass_kg

    # -- roads ----------------------------------------------------------------------------------------
    def _resolve(self, entry: object) -> Road | SyntheticRoadSpec:
        if isinstance(entry, (Road, SyntheticRoadSpec)):
            return entry
        if isinstance(entry, str) and entry == "synthetic":
            return DEFAULT_SYNTHETIC_SPEC
        if isinstance(entry, (str, Path)):
            key = str(entry)
            if key not in self._road_cache:
                if len(self._road_cache) >= _ROAD_CACHE_SIZE:
                    self._road_cache.pop(next(iter(self._road_cache)))
                self._road_cache[key] = load_road(entry)
            return self._road_cache[key]
        raise ValueError(f"a road must be a built-in name, a file path, a Road or a SyntheticRoadSpec, got {entry!r}")

    def _margin_segments(self, ds_m: float) -> int:
        """Segments before the road end where the episode stops (as simulate's ``eval_margin_m``)."""
        margin = self.n_preview * ds_m if self.end_margin_m is None else self.end_margin_m
        return int(round(margin / ds_m))

    def _check_road_length(self, name: str, n_segments: int, ds_m: float) -> None:
        margin = self._margin_segments(ds_m)
        if n_segments - margin < 1:
            raise ValueError(f"road {name!r} is {n_segments * ds_m:.0f} m long: it leaves no segment before the "
                             f"end margin of {margin * ds_m:.0f} m (default: the preview)")

    # -- actions --------------------------------------------------------------------------------------
    def _upper_nm(self, v_mps: float) -> float:
        if self.torque_max_nm is not None:
            return self.torque_max_nm
        return float(max_tractive_torque_6th_nm(v_mps, self._vehicle))

    def action_to_torque_nm(self, action: object) -> float:
        """The torque request [Nm] that ``action`` makes at the current state (clipped to the bounds).

        Parameters
        ----------
        action : an element of :attr:`action_space` (or a number); values outside are clipped

        Raises
        ------
        ValueError
            On a non-finite action.
        """
        a = float(np.asarray(action, dtype=float).reshape(-1)[0])
        if not math.isfinite(a):
            raise ValueError(f"the action must be finite, got {action!r}")
        upper = self._upper_nm(self.plant.state.v_mps)
        if self.normalize_action:
            a = min(max(a, -1.0), 1.0)
            return self.torque_min_nm + 0.5 * (a + 1.0) * (upper - self.torque_min_nm)
        return min(max(a, self.torque_min_nm), upper)

    # -- observation ----------------------------------------------------------------------------------
    def _seen(self) -> tuple[float, float, float] | None:
        """The lead as the radar sees it now (gap [m], speed [m/s], acceleration [m/s^2]), None without one."""
        if self._tracker is None:
            return None
        st = self.plant.state
        return self._tracker.observe(st.time_s, st.position_m, st.v_mps)

    def _controller_obs(self, seen: tuple[float, float, float] | None = None) -> Observation:
        """The controllers' view of the plant state, built as simulate builds it."""
        st = self.plant.state
        v0 = self._v_start
        return Observation(index=self._k, position_m=st.position_m, time_s=st.time_s, v_mps=st.v_mps,
                           v_avg_mps=st.position_m / st.time_s if st.time_s > 0 else v0, gear=st.gear,
                           gap_m=None if seen is None else seen[0], lead_speed_mps=None if seen is None else seen[1],
                           lead_accel_mps2=None if seen is None else seen[2])

    def _observation(self, seen: object = _LOOK) -> np.ndarray:
        """The observation of the present state; ``seen``: the lead as the radar sees it now, if the caller has
        it already (default: looked up)."""
        st = self.plant.state
        v_avg = st.position_m / st.time_s if st.time_s > 0 else self._v_start
        grade = self.road.grade
        k = min(self._k, grade.size - 1)
        window = grade[k:k + self.n_preview]
        if window.size < self.n_preview:  # past the road end: the last grade, as Road.preview pads
            window = np.concatenate([window, np.full(self.n_preview - window.size, grade[-1])])
        head = [st.v_mps, v_avg, self.v_ref_mps, float(st.gear)]
        if self.lead is not None:
            seen = self._seen() if seen is _LOOK else seen
            head += [GAP_MAX_M, 0.0] if seen is None else [seen[0], seen[1] - st.v_mps]
        obs = np.concatenate([head, window]).astype(np.float64)
        return np.clip(obs, self._obs_low, self._obs_high)

    def _distance_m(self) -> float:
        """Distance driven [m]: the grid point ``segments * ds`` (simulate's ``position_m``), the plant's
        position after a stall."""
        return float(self.plant.state.position_m) if self._stalled else float(self._k * self.road.ds_m)

    def _info(self) -> dict[str, Any]:
        st = self.plant.state
        return {"road": self.road.name, "v_ref_mps": float(self.v_ref_mps), "segment": int(self._k),
                "distance_m": self._distance_m(), "position_m": float(st.position_m), "time_s": float(st.time_s),
                "fuel_kg": float(st.fuel_kg),
                "v_mps": float(st.v_mps),
                "v_avg_mps": float(st.position_m / st.time_s if st.time_s > 0 else self._v_start),
                "gear": int(st.gear)}

    # -- Gymnasium API --------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: draw a road and a set point, put the vehicle in steady state at ``v0``.

        Parameters
        ----------
        seed : seeds the environment's generator (the draws of road, synthetic seed and set point)
        options : overrides for this episode: ``"road"`` (a name, path, Road or SyntheticRoadSpec, the latter
            built with its own seed), ``"road_index"`` (an entry of ``roads``), ``"v_ref_mps"`` [m/s],
            ``"v0_mps"`` [m/s]. The draws happen either way, so the generator's stream does not depend on them.

        Returns
        -------
        (observation, info)
        """
        super().reset(seed=seed)
        opts = dict(options or {})
        unknown = set(opts) - {"road", "road_index", "v_ref_mps", "v0_mps"}
        if unknown:
            raise ValueError(f"unknown reset options: {', '.join(sorted(unknown))}")
        rng = self.np_random
        idx = int(rng.integers(len(self._roads)))
        syn_seed = int(rng.integers(2 ** 31 - 1))
        if self._v_ref_range is not None:
            v_ref = float(rng.uniform(*self._v_ref_range))
        else:
            v_ref = float(self._v_ref_set[int(rng.integers(len(self._v_ref_set)))])

        if "road_index" in opts:
            idx = int(opts["road_index"])
            if not 0 <= idx < len(self._roads):
                raise ValueError(f"road_index {idx} outside 0..{len(self._roads) - 1}")
        if "road" in opts:
            item = self._resolve(opts["road"])
            road = synthetic_road(f"synthetic-{item.seed}", item) if isinstance(item, SyntheticRoadSpec) else item
        else:
            item = self._roads[idx]
            if isinstance(item, SyntheticRoadSpec):
                road = synthetic_road(f"synthetic-{syn_seed}", dataclasses.replace(item, seed=syn_seed))
            else:
                road = item
        self._check_road_length(road.name, road.n_segments, road.ds_m)
        if "v_ref_mps" in opts:
            v_ref = _check_v_ref("v_ref_mps [m/s]", opts["v_ref_mps"])
        v0 = self._v0 if self._v0 is not None else v_ref
        if "v0_mps" in opts:
            v0 = _check_finite("v0_mps [m/s]", opts["v0_mps"])
        if v0 <= STALL_SPEED_MPS:
            raise ValueError(f"v0_mps must exceed the stall speed {STALL_SPEED_MPS} m/s, got {v0}")

        self.road = road
        self.v_ref_mps = v_ref
        self.plant = Plant(road, self.plant_params, v0_mps=float(v0))
        self._tracker = None
        if self.lead is not None:
            scenario = (self.lead if isinstance(self.lead, LeadScenario)
                        else builtin_lead(self.lead, road, v_ref, self._vehicle, self.spacing))
            self._tracker = LeadTracker(scenario)
        ceiling = plant_ceiling(road, self.limits, self._vehicle)
        self._guard = None if self._tracker is None and ceiling is None else PlantGuard(
            self.plant, road, self._tracker,
            None if self._tracker is None else SafetyFilter(self.spacing, self._vehicle), ceiling, self.limits)
        self.n_steps = road.n_segments - self._margin_segments(road.ds_m)
        self._k = 0
        self._done = False
        self._stalled = False
        self._v_start = self.plant.state.v_mps
        self._ke_k = float(marginal_fuel_kg_per_j(v_ref, self._vehicle))
        lam = self.reward_config.time_price_kg_s
        self._lambda = _nominal_lambda_kg_s(v_ref, self._vehicle, float(road.ds_m)) if lam is None else float(lam)
        info = self._info()
        info.update(v0_mps=float(self._v_start), n_steps=int(self.n_steps), time_price_kg_s=self._lambda,
                    ke_factor_kg_per_j=self._ke_k)
        return self._observation(), info

    def step(self, action: object) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the torque request of ``action`` over the next segment (one ``Plant.advance(T6, ds)``).

        Returns
        -------
        (observation, reward, terminated, truncated, info) ; see the module notes
        """
        self._require_running()
        mode = DriveMode.DRIVE
        if self.driveline_modes:
            try:
                action, index = action  # type: ignore[misc]
                mode = self._modes[int(index)]
            except (TypeError, ValueError, IndexError):
                raise ValueError(f"the action must be (torque, mode index in 0..{len(self._modes) - 1}), "
                                 f"got {action!r}") from None
        t6 = self.action_to_torque_nm(action)
        return self._segment(lambda _obs: (t6, int(mode)), 1)

    def step_controller(self, controller: Controller) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Drive the next segment with ``controller``, exactly as :func:`~ecocruise.control.simulate` does.

        ``controller.act`` is called ``controller.substeps`` times (at least once) on the
        :class:`~ecocruise.control.Observation` of the plant state (``v_avg_mps`` = position/time, the
        initial speed at ``t = 0``), and the plant advances ``ds / substeps`` after each call. The requests go
        to the plant as the controller gives them: they are *not* clipped to the action bounds (the controller
        has its own limits; PI's reach ``T6_max(V)``). The controller must have been reset on :attr:`road` and
        :attr:`v_ref_mps` after :meth:`reset` (:func:`run_policy` does that).

        Returns
        -------
        (observation, reward, terminated, truncated, info), as :meth:`step`
        """
        self._require_running()
        sub = max(int(getattr(controller, "substeps", 1)), 1)

        def request(obs: Observation) -> tuple[float, int]:
            out = controller.act(obs)
            return out.torque_nm, out.mode  # the controller's driveline mode too (the eco MPC's coasts)

        return self._segment(request, sub)

    def close(self) -> None:
        """Nothing to release (safe to call more than once)."""
        self.plant = None
        self._done = True

    # -- the segment ----------------------------------------------------------------------------------
    def _require_running(self) -> None:
        if self.plant is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError("the episode is over (terminated or truncated): call reset()")

    def _segment(self, request: Callable[[Observation], tuple[float, int]], substeps: int
                 ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        plant = self.plant
        st0 = plant.state
        ds_sub = self.road.ds_m / substeps  # as simulate: ds / substeps
        treq = 0.0
        stalled = False
        guard = self._guard
        for _ in range(substeps):
            t_before = plant.state.time_s
            seen = self._seen()
            t6, mode = request(self._controller_obs(seen))
            t6 = float(t6)
            try:
                if guard is None:
                    plant.advance(t6, ds_sub, mode)
                else:
                    guard.advance(t6, ds_sub, mode, None, True, seen)
            except PlantStalled:
                stalled = True
            treq += t6 * (plant.state.time_s - t_before)
            if stalled:
                break
        st1 = plant.state
        self._stalled = stalled
        if not stalled:
            self._k += 1
        cfg = self.reward_config
        dt = st1.time_s - st0.time_s
        fuel = st1.fuel_kg - st0.fuel_kg
        last = stalled or self._k >= self.n_steps
        if cfg.ke_correction == "step":
            ke = self._ke_k * self._half_m * (st0.v_mps * st0.v_mps - st1.v_mps * st1.v_mps)
        elif cfg.ke_correction == "terminal" and last:
            ke = self._ke_k * self._half_m * (self._v_start * self._v_start - st1.v_mps * st1.v_mps)
        else:
            ke = 0.0
        v_mid = 0.5 * (st0.v_mps + st1.v_mps)
        band = cfg.band_half_width_mps
        excursion = max(0.0, (self.v_ref_mps - band) - v_mid, v_mid - (self.v_ref_mps + band))
        c_time = self._lambda * dt
        c_band = cfg.band_penalty_kg_per_m * excursion * dt
        c_stall = cfg.stall_penalty_kg if stalled else 0.0
        c_gap = 0.0
        lead_info: dict[str, float | None] = {}
        seen: object = _LOOK
        if self._tracker is not None:
            seen = self._seen()
            lead_info = {"gap_m": None, "lead_speed_mps": None, "time_gap_s": None}  # the lane ahead is empty
            if seen is not None:
                time_gap = seen[0] / max(st1.v_mps, 1e-9)
                c_gap = cfg.gap_penalty_kg_per_s2 * max(0.0, self.spacing.t_gap_s - time_gap) * dt
                lead_info = {"gap_m": float(seen[0]), "lead_speed_mps": float(seen[1]), "time_gap_s": float(time_gap)}
        reward = -cfg.reward_per_kg * (fuel + ke + c_time + c_band + c_gap + c_stall)

        info = self._info()
        info.update(segment_fuel_kg=float(fuel), segment_time_s=float(dt),
                    torque_request_nm=float(t6 if substeps == 1 else treq / dt) if dt > 0 else float("nan"),
                    cost_fuel_kg=float(fuel), cost_ke_kg=float(ke), cost_time_kg=float(c_time),
                    cost_band_kg=float(c_band), cost_gap_kg=float(c_gap), cost_stall_kg=float(c_stall),
                    stalled=bool(stalled), **lead_info)
        if last:
            self._done = True
            fuel_ke, corr, k = ke_corrected_fuel_kg(st1.fuel_kg, self._v_start, st1.v_mps, self.v_ref_mps,
                                                    self._vehicle)
            info.update(fuel_ke_kg=float(fuel_ke), ke_correction_kg=float(corr), ke_factor_kg_per_j=float(k),
                        avg_speed_mps=self._distance_m() / st1.time_s if st1.time_s > 0 else float("nan"))
            if self._tracker is not None:
                info["following"] = dataclasses.asdict(self._guard.metrics(self._tracker.scenario.name))
        return self._observation(seen), float(reward), bool(stalled), bool(last and not stalled), info


# ---------------------------------------------------------------------------------------------------
# Any controller (or a function of the observation) as the policy
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class PolicyRun:
    """One episode driven by :func:`run_policy`.

    Attributes
    ----------
    road_name, policy : the road and the policy's name
    v_ref_mps : set point [m/s]
    n_steps : segments driven
    distance_m, time_s, fuel_kg : at the episode end [m], [s], [kg] (``simulate``'s ``distance_m``, ``time_s``,
        ``fuel_kg`` when the episode covers its evaluated stretch)
    fuel_ke_kg, ke_correction_kg : kinetic-energy-corrected fuel and its correction [kg]
        (:func:`~ecocruise.control.ke_corrected_fuel_kg`)
    avg_speed_mps : distance / time [m/s]
    total_reward : undiscounted sum of the rewards [-]
    terminated, truncated : how the episode ended (truncated: the road end minus the margin; terminated: a stall)
    position_m, elapsed_s, v_mps, gear : at the grid points, ``n_steps + 1`` each [m], [s], [m/s], [-]
    reward : per segment, ``n_steps`` values [-]
    """

    road_name: str
    policy: str
    v_ref_mps: float
    n_steps: int
    distance_m: float
    time_s: float
    fuel_kg: float
    fuel_ke_kg: float
    ke_correction_kg: float
    avg_speed_mps: float
    total_reward: float
    terminated: bool
    truncated: bool
    position_m: np.ndarray
    elapsed_s: np.ndarray
    v_mps: np.ndarray
    gear: np.ndarray
    reward: np.ndarray


def run_policy(env: gymnasium.Env, policy: Controller | Callable[[np.ndarray], object], *, seed: int | None = None,
               options: dict[str, Any] | None = None, max_steps: int | None = None) -> PolicyRun:
    """Drive one episode of ``env`` with an ecocruise controller (or a function of the observation).

    Parameters
    ----------
    env : an :class:`EcoCruiseEnv` or a wrapper of one; the episode runs on ``env.unwrapped`` (wrappers are
        bypassed)
    policy : an :class:`~ecocruise.control.Controller` (reset on the episode's road and set point, then
        stepped with :meth:`EcoCruiseEnv.step_controller`, ``substeps`` updates per segment, which gives the
        numbers of :func:`~ecocruise.control.simulate` for that controller on the same road, set point and
        initial speed), or a callable ``observation -> action`` stepped with :meth:`EcoCruiseEnv.step`
    seed, options : passed to :meth:`EcoCruiseEnv.reset`
    max_steps : stop after this many segments (default: the whole episode)

    Returns
    -------
    PolicyRun
    """
    base = env.unwrapped
    if not isinstance(base, EcoCruiseEnv):
        raise ValueError(f"run_policy needs an EcoCruiseEnv, got {type(base).__name__}")
    obs, info = base.reset(seed=seed, options=options)
    is_controller = callable(getattr(policy, "act", None)) and callable(getattr(policy, "reset", None))
    if is_controller:
        policy.reset(base.road, base.v_ref_mps)  # type: ignore[union-attr]
        name = str(getattr(policy, "name", type(policy).__name__))
    else:
        name = str(getattr(policy, "__name__", type(policy).__name__))
    pos, t, v, gear, rewards = [info["distance_m"]], [info["time_s"]], [info["v_mps"]], [info["gear"]], []
    terminated = truncated = False
    limit = base.n_steps if max_steps is None else min(int(max_steps), base.n_steps)
    while len(rewards) < limit:
        if is_controller:
            obs, r, terminated, truncated, info = base.step_controller(policy)  # type: ignore[arg-type]
        else:
            obs, r, terminated, truncated, info = base.step(policy(obs))  # type: ignore[operator]
        rewards.append(r)
        pos.append(info["distance_m"])
        t.append(info["time_s"])
        v.append(info["v_mps"])
        gear.append(info["gear"])
        if terminated or truncated:
            break
    fuel_ke, corr, _ = ke_corrected_fuel_kg(info["fuel_kg"], v[0], v[-1], base.v_ref_mps, base._vehicle)
    return PolicyRun(road_name=base.road.name, policy=name, v_ref_mps=float(base.v_ref_mps), n_steps=len(rewards),
                     distance_m=float(pos[-1]), time_s=float(t[-1]), fuel_kg=float(info["fuel_kg"]),
                     fuel_ke_kg=float(fuel_ke), ke_correction_kg=float(corr),
                     avg_speed_mps=float(pos[-1] / t[-1]) if t[-1] > 0 else math.nan,
                     total_reward=float(np.sum(rewards)), terminated=bool(terminated), truncated=bool(truncated),
                     position_m=np.asarray(pos), elapsed_s=np.asarray(t), v_mps=np.asarray(v),
                     gear=np.asarray(gear, dtype=int), reward=np.asarray(rewards))


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="ecocruise.interop.gym:EcoCruiseEnv")
