"""Neural-network tuner of the MPC weight gamma (paper section 5-6, Table 2).

The network maps a 3-km grade preview (100 segments of 30 m) and the speed set point to the MPC cost weight
``gamma`` of eq. 7, fitted to the ``gamma`` found by inverse optimization of the DP solution (eq. 12).
The same network serves the eco formulation (:mod:`ecocruise.control`), where its target is the relative price
of time ``lambda / lambda0(Vref)`` recovered from the DP by :mod:`ecocruise.tuning`: the tuner's
:attr:`GammaTuner.target` ("gamma" or "lambda_ratio", :data:`TARGETS`) says which, is saved in the manifest,
and the AT-MPC controllers refuse a tuner of the other formulation.
Training uses scikit-learn's :class:`~sklearn.neural_network.MLPRegressor` (250-80-16 ReLU, SGD, L2
``1e-5``, MSE loss, Min-Max scaled inputs and target, 80/20 train/test split, 5 % validation part); the
controller evaluates the fitted network with a plain numpy forward pass, and the model is stored without
pickle as ``model.npz`` plus ``manifest.json``.

The feature definition lives in one place, :func:`feature_vector` / :func:`road_features`, used both to
build the training set and by the controller online, and it is recorded as a :class:`FeatureSpec` in the
manifest so that a model trained on other features is refused at load time.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import math
import os
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from .._atomic import atomic_path
from .._blas import single_threaded_blas
from ..model import Road

__all__ = [
    "N_PREVIEW",
    "FEATURE_DS_M",
    "MODEL_FORMAT",
    "MODEL_FORMAT_VERSION",
    "FeatureSpec",
    "DEFAULT_FEATURE_SPEC",
    "feature_vector",
    "road_features",
    "TunerConfig",
    "TunerMetrics",
    "TrainingReport",
    "GammaTuner",
    "SetPointExtrapolationWarning",
    "tuner_metrics",
    "TARGETS",
    "target_of_formulation",
]

#: Preview length of the tuner [segments]: 3 km at 30 m (paper section 5).
N_PREVIEW = 100
#: Position step of the preview [m].
FEATURE_DS_M = 30.0
#: Name and version of the on-disk model format (``model.npz`` + ``manifest.json``).
MODEL_FORMAT = "ecocruise-gamma-tuner"
MODEL_FORMAT_VERSION = 1
#: What a tuner can predict: the paper's gamma [-] (eq. 7) or the eco formulation's relative price of time
#: ``lambda / lambda0(Vref)`` [-]; and the formulation each belongs to.
TARGETS = {"gamma": "paper", "lambda_ratio": "eco"}


def target_of_formulation(formulation: str) -> str:
    """The tuner target of an MPC formulation name ("paper" -> "gamma", "eco" -> "lambda_ratio")."""
    for target, form in TARGETS.items():
        if form == formulation:
            return target
    raise ValueError(f"no tuner target for the formulation {formulation!r}; choose one of "
                     f"{sorted(set(TARGETS.values()))}")


#: Feature-definition versions this code can compute.
_SUPPORTED_FEATURE_VERSIONS = (1,)

_NPZ_NAME = "model.npz"
_MANIFEST_NAME = "manifest.json"


class SetPointExtrapolationWarning(UserWarning):
    """A set point outside the range seen in training was passed to the tuner."""


# ---------------------------------------------------------------------------------------------------
# Features
# ---------------------------------------------------------------------------------------------------


def _partial_fit_interruptible(est, X: np.ndarray, y: np.ndarray) -> None:  # noqa: ANN001 - an MLPRegressor
    """One ``partial_fit`` pass that lets Ctrl-C through.

    scikit-learn's MLP catches ``KeyboardInterrupt`` inside its SGD loop, warns "Training interrupted by
    user." and returns as if the epoch had finished, so a Ctrl-C would only end one epoch and the training
    (and the command) would go on. The warning is turned back into the interrupt.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        est.partial_fit(X, y)
    for w in caught:
        if "interrupted by user" in str(w.message):
            raise KeyboardInterrupt
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)

@dataclass(frozen=True)
class FeatureSpec:
    """Definition of the tuner's input vector.

    Version 1: ``[grade(k), grade(k+1), ..., grade(k+n_preview-1), v_ref]`` -- the grades [rise/run] of the
    ``n_preview`` segments of ``ds_m`` starting at the current segment ``k`` (padded with the road's last
    grade past its end, as :meth:`Road.preview`), followed by the set point [m/s] if ``includes_v_ref``.

    Parameters
    ----------
    n_preview : preview length [segments]
    ds_m : segment length of the preview [m]
    includes_v_ref : whether the set point [m/s] is appended as the last feature
    version : version of the feature definition
    """

    n_preview: int = N_PREVIEW
    ds_m: float = FEATURE_DS_M
    includes_v_ref: bool = True
    version: int = 1

    def __post_init__(self) -> None:
        if isinstance(self.n_preview, bool) or not isinstance(self.n_preview, int | np.integer) \
                or self.n_preview < 1:
            raise ValueError(f"n_preview must be a positive integer, got {self.n_preview!r}")
        if not np.isfinite(self.ds_m) or self.ds_m <= 0:
            raise ValueError(f"ds_m must be a finite positive step [m], got {self.ds_m!r}")
        if not isinstance(self.includes_v_ref, bool):
            raise ValueError(f"includes_v_ref must be a bool, got {self.includes_v_ref!r}")
        if self.version not in _SUPPORTED_FEATURE_VERSIONS:
            raise ValueError(f"feature version {self.version!r} is not supported; this code computes "
                             f"versions {_SUPPORTED_FEATURE_VERSIONS}")
        object.__setattr__(self, "n_preview", int(self.n_preview))
        object.__setattr__(self, "ds_m", float(self.ds_m))

    @property
    def n_features(self) -> int:
        """Length of the feature vector."""
        return self.n_preview + int(self.includes_v_ref)

    @property
    def preview_length_m(self) -> float:
        """Preview distance [m]."""
        return self.n_preview * self.ds_m

    def to_json(self) -> dict:
        """JSON-ready representation (the manifest's ``feature_spec``)."""
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> FeatureSpec:
        """Inverse of :meth:`to_json`; raises ``ValueError`` on unknown or invalid fields."""
        if not isinstance(data, dict):
            raise ValueError(f"feature spec must be a JSON object, got {type(data).__name__}")
        known = {"n_preview", "ds_m", "includes_v_ref", "version"}
        if set(data) != known:
            raise ValueError(f"feature spec fields {sorted(data)} differ from the expected {sorted(known)}")
        try:
            return cls(**data)
        except TypeError as exc:
            raise ValueError(f"invalid feature spec {data}: {exc}") from exc


#: The feature definition used by the paper's tuner and by the controller.
DEFAULT_FEATURE_SPEC = FeatureSpec()


def _check_v_ref(v_ref_mps: float) -> float:
    v = float(v_ref_mps)
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"set point v_ref_mps must be a finite positive speed [m/s], got {v_ref_mps!r}")
    return v


def feature_vector(grade_preview: ArrayLike, v_ref_mps: float,
                   spec: FeatureSpec = DEFAULT_FEATURE_SPEC) -> np.ndarray:
    """Tuner input for one position: the grade preview followed by the set point.

    Parameters
    ----------
    grade_preview : grades [rise/run] of the next ``spec.n_preview`` segments, e.g.
        ``road.preview(k, 100).grade``
    v_ref_mps : speed set point [m/s]
    spec : feature definition

    Returns
    -------
    np.ndarray
        Shape ``(spec.n_features,)``.
    """
    g = np.asarray(grade_preview, dtype=float)
    if g.shape != (spec.n_preview,):
        raise ValueError(f"grade_preview must have shape ({spec.n_preview},), got {g.shape}")
    if not np.logical_and.reduce(np.isfinite(g)):  # ndarray.all() without its Python-level wrapper (every step)
        raise ValueError("grade_preview contains NaN or infinite values")
    if not spec.includes_v_ref:
        return g.copy()
    out = np.empty(spec.n_features)
    out[:-1] = g
    out[-1] = _check_v_ref(v_ref_mps)
    return out


def road_features(road: Road, v_ref_mps: float, n_preview: int = N_PREVIEW) -> np.ndarray:
    """Tuner inputs for every segment of a road (vectorized :func:`feature_vector`).

    Row ``k`` is ``feature_vector(road.preview(k, n_preview).grade, v_ref_mps)``: the grades of segments
    ``k .. k+n_preview-1``, padded with the last grade past the end of the road, then the set point.

    Parameters
    ----------
    road : road on a uniform grid (its ``ds_m`` should be the spec's, 30 m; see
        :meth:`GammaTuner.predict_road`, which checks it)
    v_ref_mps : speed set point [m/s]
    n_preview : preview length [segments]

    Returns
    -------
    np.ndarray
        Shape ``(road.n_segments, n_preview + 1)``.

    Raises
    ------
    ValueError
        If the road is shorter than the preview (as :meth:`Road.preview`).
    """
    if n_preview < 1:
        raise ValueError(f"n_preview must be >= 1, got {n_preview}")
    road.require_preview(n_preview)
    v = _check_v_ref(v_ref_mps)
    n = road.n_segments
    padded = np.concatenate([road.grade, np.full(n_preview - 1, road.grade[-1])])
    out = np.empty((n, n_preview + 1))
    out[:, :-1] = np.lib.stride_tricks.sliding_window_view(padded, n_preview)
    out[:, -1] = v
    return out


# ---------------------------------------------------------------------------------------------------
# Configuration, metrics and report
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TunerConfig:
    """Training settings of the gamma network (paper Table 2 plus the optimizer details it leaves open).

    Parameters
    ----------
    hidden_layers : hidden layer widths (Table 2: 250-80-16, all ReLU)
    l2 : L2 penalty, scikit-learn's ``alpha`` (Table 2: 1e-5)
    learning_rate_init : constant SGD step size, on Min-Max scaled data
    momentum : SGD momentum (Nesterov)
    batch_size : mini-batch size [samples]
    max_epochs : most passes over the training part
    patience : stop after this many epochs without a validation improvement of ``min_rel_improvement``
    min_rel_improvement : relative drop of the validation MSE that counts as progress for ``patience``
    test_fraction : share of the data held out for the test metrics (paper: 20 %)
    validation_fraction : share of the training part held out for the validation curve and early stopping
        (Table 2 "split portion": 5 %)
    seed : seed of the split, the weight initialization and the epoch shuffling

    Notes
    -----
    The optimizer settings (Table 2 gives only "SGD") were chosen on 54k x 101 samples (the 270-km ``trp``
    road at six set points, a smooth synthetic gamma in 3e-4..5e-3), inputs and target Min-Max scaled to
    [0, 1]. Test MSE (scaled) after 40 epochs: step 0.03 with Nesterov momentum 0.9 and batches of 64:
    4.0e-5; step 0.01: 7.1e-5; step 0.01 with batches of 200: 1.4e-4; without momentum, step 0.01 reaches
    only 4.8e-4 after 20 epochs. Step 0.1 with momentum 0.9 does not diverge there but its validation curve
    oscillates by a factor of two from epoch to epoch; keeping the best-validation weights absorbs the
    remaining noise of 0.03. The full default run (100 epochs, still improving slowly) reached a test MSE of
    2.3e-5 scaled. One epoch took 1.2 s on two otherwise idle cores (100 epochs in about 2 minutes) and
    4 s on two cores shared with other jobs.
    """

    hidden_layers: tuple[int, ...] = (250, 80, 16)
    l2: float = 1e-5
    learning_rate_init: float = 0.03
    momentum: float = 0.9
    batch_size: int = 64
    max_epochs: int = 100
    patience: int = 15
    min_rel_improvement: float = 1e-3
    test_fraction: float = 0.2
    validation_fraction: float = 0.05
    seed: int = 0

    def __post_init__(self) -> None:
        layers = tuple(self.hidden_layers)
        if not layers or any(isinstance(h, bool) or not isinstance(h, int | np.integer) or h < 1
                             for h in layers):
            raise ValueError(f"hidden_layers must be a non-empty tuple of positive ints, got {self.hidden_layers!r}")
        object.__setattr__(self, "hidden_layers", tuple(int(h) for h in layers))
        if not np.isfinite(self.l2) or self.l2 < 0:
            raise ValueError(f"l2 must be >= 0, got {self.l2!r}")
        if not np.isfinite(self.learning_rate_init) or self.learning_rate_init <= 0:
            raise ValueError(f"learning_rate_init must be positive, got {self.learning_rate_init!r}")
        if not 0 <= self.momentum < 1:
            raise ValueError(f"momentum must be in [0, 1), got {self.momentum!r}")
        for name in ("batch_size", "max_epochs", "patience"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not 0 <= self.min_rel_improvement < 1:
            raise ValueError(f"min_rel_improvement must be in [0, 1), got {self.min_rel_improvement!r}")
        if not 0 < self.test_fraction < 1:
            raise ValueError(f"test_fraction must be in (0, 1), got {self.test_fraction!r}")
        if not 0 < self.validation_fraction < 1:
            raise ValueError(f"validation_fraction must be in (0, 1), got {self.validation_fraction!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")

    def to_json(self) -> dict:
        """JSON-ready representation (the manifest's ``config``)."""
        d = asdict(self)
        d["hidden_layers"] = list(self.hidden_layers)
        return d

    @classmethod
    def from_json(cls, data: dict) -> TunerConfig:
        """Inverse of :meth:`to_json`."""
        d = dict(data)
        d["hidden_layers"] = tuple(d["hidden_layers"])
        return cls(**d)


@dataclass(frozen=True)
class TunerMetrics:
    """Prediction errors of the tuner (the paper's figures are on its 20 % test set).

    Attributes
    ----------
    mse_scaled, mae_scaled : mean squared and absolute error on the Min-Max scaled target [-]
    mse, mae : the same on the original target, ``gamma`` [-] (``gamma`` is dimensionless in eq. 7 up to
        the units of the fuel rate; here the units of the training targets)
    n_samples : number of samples they were computed on
    """

    mse_scaled: float
    mae_scaled: float
    mse: float
    mae: float
    n_samples: int


def tuner_metrics(y_true: ArrayLike, y_pred: ArrayLike, y_min: float, y_scale: float) -> TunerMetrics:
    """MSE and MAE on original and Min-Max scaled data.

    Parameters
    ----------
    y_true, y_pred : target and prediction in original units
    y_min, y_scale : the target scaler, ``y_scaled = y*y_scale + y_min`` (scikit-learn's ``MinMaxScaler``
        ``min_`` and ``scale_``)

    Notes
    -----
    The scaler is affine, so ``mse_scaled = mse*y_scale**2`` and ``mae_scaled = mae*y_scale``; both are
    computed from the scaled arrays all the same so that the figures match the paper's definition.
    """
    t = np.asarray(y_true, dtype=float).ravel()
    p = np.asarray(y_pred, dtype=float).ravel()
    if t.shape != p.shape or t.size == 0:
        raise ValueError(f"y_true and y_pred must be non-empty and of equal length, got {t.shape} and {p.shape}")
    if not np.isfinite(y_scale) or y_scale <= 0 or not np.isfinite(y_min):
        raise ValueError(f"invalid target scaler (min={y_min!r}, scale={y_scale!r})")
    e = p - t
    es = (p * y_scale + y_min) - (t * y_scale + y_min)
    return TunerMetrics(mse_scaled=float(np.mean(es ** 2)), mae_scaled=float(np.mean(np.abs(es))),
                        mse=float(np.mean(e ** 2)), mae=float(np.mean(np.abs(e))), n_samples=int(t.size))


@dataclass(frozen=True, eq=False)
class TrainingReport:
    """Outcome of :meth:`GammaTuner.fit`.

    Attributes
    ----------
    train_loss : MSE on the scaled training part after each epoch [-]
    val_loss : MSE on the scaled validation part after each epoch [-]
    objective : scikit-learn's per-epoch objective (half MSE + L2 penalty, averaged over the epoch's
        mini-batches while the weights move) [-]
    epochs_run : number of epochs trained
    best_epoch : the epoch (1-based) whose weights were kept: lowest validation MSE
    stopped_early : whether training stopped on ``patience`` before ``max_epochs``
    runtime_s : wall time of the fit [s]
    n_train, n_validation, n_test : sizes of the three parts
    test_index : rows of the ``X`` passed to ``fit`` that form the test set (for actual-vs-predicted plots)
    validation_index : rows of ``X`` that form the validation part (the rest trains the network)
    metrics : errors on the test set (:class:`TunerMetrics`)
    """

    train_loss: np.ndarray
    val_loss: np.ndarray
    objective: np.ndarray
    epochs_run: int
    best_epoch: int
    stopped_early: bool
    runtime_s: float
    n_train: int
    n_validation: int
    n_test: int
    test_index: np.ndarray
    validation_index: np.ndarray
    metrics: TunerMetrics

    def summary_json(self) -> dict:
        """The report without the index arrays (they go into ``model.npz``), JSON-ready."""
        return {"train_loss": self.train_loss.tolist(), "val_loss": self.val_loss.tolist(),
                "objective": self.objective.tolist(), "epochs_run": self.epochs_run,
                "best_epoch": self.best_epoch, "stopped_early": self.stopped_early,
                "runtime_s": self.runtime_s, "n_train": self.n_train, "n_validation": self.n_validation,
                "n_test": self.n_test}


# ---------------------------------------------------------------------------------------------------
# Tuner
# ---------------------------------------------------------------------------------------------------

@dataclass(eq=False)
class GammaTuner:
    """Network that predicts the MPC weight ``gamma`` from a grade preview and the set point.

    Create it empty and :meth:`fit` it, or :meth:`load` a saved one. Prediction is a numpy forward pass
    through the stored weights and Min-Max scalers, identical for a fitted and a loaded tuner.

    Parameters
    ----------
    spec : feature definition of the inputs
    target : what the network predicts (:data:`TARGETS`): "gamma", the paper LMPC's weight (default), or
        "lambda_ratio", the eco MPC's ``lambda / lambda0(Vref)``; both are dimensionless and >= 0

    Notes
    -----
    Forward pass (Table 2: ReLU hidden layers, linear output as in scikit-learn's ``MLPRegressor``)::

        x_s   = x * x_scale + x_min                     (Min-Max scaling of the features)
        h_0   = x_s,  h_i = max(0, h_{i-1} W_i + b_i)   (hidden layers)
        y_s   = h_L W_out + b_out
        gamma = max(0, (y_s - y_min) / y_scale)

    The paper puts a ReLU on the output so that ``gamma >= 0`` (eq. 12b). scikit-learn's regressor has an
    identity output, so the clip is applied at prediction instead, in original units: a ReLU on the
    *scaled* output would clip at the smallest training target rather than at zero.
    """

    spec: FeatureSpec = DEFAULT_FEATURE_SPEC
    target: str = "gamma"
    coefs: list[np.ndarray] = field(default_factory=list, repr=False)
    intercepts: list[np.ndarray] = field(default_factory=list, repr=False)
    x_min: np.ndarray | None = field(default=None, repr=False)
    x_scale: np.ndarray | None = field(default=None, repr=False)
    y_min: float = 0.0
    y_scale: float = 1.0
    v_ref_range_mps: tuple[float, float] | None = None
    config: TunerConfig | None = None
    report: TrainingReport | None = None
    package_version: str = ""
    #: The fitted scikit-learn estimator (only after :meth:`fit` in this process; ``None`` after load).
    estimator: object | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.target not in TARGETS:
            raise ValueError(f"GammaTuner.target must be one of {sorted(TARGETS)}, got {self.target!r}")

    # -- state ----------------------------------------------------------------------------------
    @property
    def formulation(self) -> str:
        """The MPC formulation whose weight the tuner predicts ("paper" or "eco")."""
        return TARGETS[self.target]

    @property
    def is_fitted(self) -> bool:
        """Whether the tuner has weights."""
        return bool(self.coefs)

    @property
    def n_preview(self) -> int:
        """Preview length the tuner reads [segments] (the controller's ``GammaPredictor`` protocol)."""
        return self.spec.n_preview

    @property
    def metrics(self) -> TunerMetrics | None:
        """Test-set errors of the training run (``None`` before fit)."""
        return None if self.report is None else self.report.metrics

    @property
    def layer_sizes(self) -> tuple[int, ...]:
        """Units per layer, input to output."""
        if not self.is_fitted:
            return ()
        return (self.coefs[0].shape[0],) + tuple(w.shape[1] for w in self.coefs)

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise RuntimeError("GammaTuner has no weights: fit() or load() it first")

    # -- training -------------------------------------------------------------------------------
    def fit(self, X: ArrayLike, y: ArrayLike, config: TunerConfig | None = None) -> TrainingReport:
        """Train the network on features ``X`` and targets ``y`` (``gamma`` from inverse optimization).

        Parameters
        ----------
        X : features, shape ``(n_samples, spec.n_features)``, rows from :func:`road_features`
        y : targets ``gamma >= 0``, shape ``(n_samples,)``
        config : training settings (default :class:`TunerConfig`)

        Returns
        -------
        TrainingReport
            Loss curves, epochs, runtime and the test metrics; also kept as ``self.report``.

        Notes
        -----
        The data are split 80/20 into training and test parts (random, seeded, as the paper), and 5 % of the
        training part is held out for validation. The Min-Max scalers of inputs and target are fitted on the
        part the network is trained on. Each epoch is one ``partial_fit`` pass over the training part in a
        fresh seeded order; after it the training and validation MSE (scaled) are evaluated with the
        current weights. The weights with the lowest validation MSE are kept; training stops when the
        validation MSE has not dropped by ``min_rel_improvement`` (relative) for ``patience`` epochs.
        Random splits of consecutive road positions are strongly correlated, so the test figures measure
        interpolation on the training road; unseen roads are the real test (paper section 7).
        """
        # Mini-batch SGD on small matrices: one BLAS thread (see ecocruise._blas for the measured slow-down).
        with single_threaded_blas():
            return self._fit(X, y, config)

    def _fit(self, X: ArrayLike, y: ArrayLike, config: TunerConfig | None) -> TrainingReport:
        from sklearn.model_selection import train_test_split
        from sklearn.neural_network import MLPRegressor
        from sklearn.preprocessing import MinMaxScaler

        from .._version import __version__

        cfg = TunerConfig() if config is None else config
        X_arr, y_arr = self._check_xy(X, y)
        n = X_arr.shape[0]
        t0 = time.perf_counter()
        idx = np.arange(n)
        idx_trval, idx_test = train_test_split(idx, test_size=cfg.test_fraction, random_state=cfg.seed,
                                               shuffle=True)
        idx_train, idx_val = train_test_split(idx_trval, test_size=cfg.validation_fraction,
                                              random_state=cfg.seed + 1, shuffle=True)
        if idx_train.size < 2 or idx_val.size < 1 or idx_test.size < 1:
            raise ValueError(f"{n} samples are too few for a {cfg.test_fraction:g} test and "
                             f"{cfg.validation_fraction:g} validation split")

        x_scaler = MinMaxScaler().fit(X_arr[idx_train])
        y_scaler = MinMaxScaler().fit(y_arr[idx_train, None])
        if y_scaler.data_range_[0] <= 0:
            raise ValueError("the training targets are all equal: nothing to learn")
        Xs = x_scaler.transform(X_arr)
        ys = y_scaler.transform(y_arr[:, None])[:, 0]
        X_tr, y_tr = Xs[idx_train], ys[idx_train]
        X_val, y_val = Xs[idx_val], ys[idx_val]

        # Shuffling is done here: MLPRegressor.partial_fit re-seeds its own generator on every call, which
        # would replay the same batch order each epoch.
        est = MLPRegressor(hidden_layer_sizes=cfg.hidden_layers, activation="relu", solver="sgd",
                           alpha=cfg.l2, batch_size=cfg.batch_size, learning_rate="constant",
                           learning_rate_init=cfg.learning_rate_init, momentum=cfg.momentum,
                           nesterovs_momentum=True, shuffle=False, random_state=cfg.seed)
        rng = np.random.default_rng(cfg.seed + 2)
        train_loss: list[float] = []
        val_loss: list[float] = []
        objective: list[float] = []
        best_val = np.inf
        ref_val = np.inf
        best_epoch = 0
        best_params: tuple[list[np.ndarray], list[np.ndarray]] | None = None
        since_progress = 0
        stopped_early = False
        for epoch in range(1, cfg.max_epochs + 1):
            order = rng.permutation(idx_train.size)
            _partial_fit_interruptible(est, X_tr[order], y_tr[order])
            objective.append(float(est.loss_))
            tr = float(np.mean((est.predict(X_tr) - y_tr) ** 2))
            va = float(np.mean((est.predict(X_val) - y_val) ** 2))
            train_loss.append(tr)
            val_loss.append(va)
            if not np.isfinite(va):
                warnings.warn(f"training diverged at epoch {epoch} (validation MSE {va}); keeping the best "
                              f"weights of epoch {best_epoch}", RuntimeWarning, stacklevel=2)
                stopped_early = True
                break
            if va < best_val:
                best_val, best_epoch = va, epoch
                best_params = (copy.deepcopy(est.coefs_), copy.deepcopy(est.intercepts_))
            if va < ref_val * (1.0 - cfg.min_rel_improvement):
                ref_val = va
                since_progress = 0
            else:
                since_progress += 1
                if since_progress >= cfg.patience:
                    stopped_early = True
                    break
        if best_params is None:
            raise RuntimeError("training diverged in the first epoch; lower learning_rate_init")
        est.coefs_, est.intercepts_ = best_params

        self.coefs = [np.array(w, dtype=float) for w in est.coefs_]
        self.intercepts = [np.array(b, dtype=float) for b in est.intercepts_]
        self.x_min = np.array(x_scaler.min_, dtype=float)
        self.x_scale = np.array(x_scaler.scale_, dtype=float)
        self.y_min = float(y_scaler.min_[0])
        self.y_scale = float(y_scaler.scale_[0])
        if self.spec.includes_v_ref:
            v_fit = X_arr[idx_train, -1]
            self.v_ref_range_mps = (float(v_fit.min()), float(v_fit.max()))
        else:
            self.v_ref_range_mps = None
        self.config = cfg
        self.estimator = est
        self.package_version = __version__

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SetPointExtrapolationWarning)
            y_hat = self.predict(X_arr[idx_test])
        metrics = tuner_metrics(y_arr[idx_test], y_hat, self.y_min, self.y_scale)
        self.report = TrainingReport(
            train_loss=np.array(train_loss), val_loss=np.array(val_loss), objective=np.array(objective),
            epochs_run=len(val_loss), best_epoch=best_epoch, stopped_early=stopped_early,
            runtime_s=time.perf_counter() - t0, n_train=int(idx_train.size), n_validation=int(idx_val.size),
            n_test=int(idx_test.size), test_index=np.sort(idx_test), validation_index=np.sort(idx_val),
            metrics=metrics)
        return self.report

    def _check_xy(self, X: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        X_arr = np.asarray(X, dtype=float)
        y_arr = np.asarray(y, dtype=float)
        if X_arr.ndim != 2 or X_arr.shape[1] != self.spec.n_features:
            raise ValueError(f"X must have shape (n_samples, {self.spec.n_features}), got {X_arr.shape}")
        if y_arr.shape != (X_arr.shape[0],):
            raise ValueError(f"y must have shape ({X_arr.shape[0]},), got {y_arr.shape}")
        if not (np.all(np.isfinite(X_arr)) and np.all(np.isfinite(y_arr))):
            raise ValueError("X or y contains NaN or infinite values")
        if np.any(y_arr < 0):
            raise ValueError(f"{self.target} targets must be >= 0 (eq. 12b), got min {y_arr.min():.3g}")
        return X_arr, y_arr

    # -- prediction -----------------------------------------------------------------------------
    def _forward_scaled(self, X: np.ndarray) -> np.ndarray:
        """Scaled network output for features ``X`` of shape (n, n_features), or (n_features,) -> (1,)."""
        h = X * self.x_scale
        h += self.x_min
        for w, b in zip(self.coefs[:-1], self.intercepts[:-1], strict=True):
            h = h @ w
            h += b
            np.maximum(h, 0.0, out=h)
        return (h @ self.coefs[-1] + self.intercepts[-1])[..., 0]

    def _warn_set_point(self, v_lo: float, v_hi: float) -> None:
        rng = self.v_ref_range_mps
        if rng is None:
            return
        tol = 1e-9 * max(1.0, abs(rng[1]))
        if v_lo < rng[0] - tol or v_hi > rng[1] + tol:
            warnings.warn(f"set point {v_lo:g}..{v_hi:g} m/s outside the training range "
                          f"{rng[0]:g}..{rng[1]:g} m/s: gamma is extrapolated", SetPointExtrapolationWarning,
                          stacklevel=3)

    def predict(self, X: ArrayLike, clip: bool = True) -> np.ndarray:
        """Predicted ``gamma`` for feature rows ``X``.

        Parameters
        ----------
        X : features, shape ``(n, spec.n_features)`` (or one row of shape ``(spec.n_features,)``)
        clip : clip at 0 (the deployed output, eq. 12b); ``False`` gives the raw network output

        Returns
        -------
        np.ndarray
            ``gamma``, shape ``(n,)`` (``>= 0`` when ``clip``).

        Warns
        -----
        SetPointExtrapolationWarning
            If a set point lies outside the range seen in training.
        """
        self._require_fitted()
        X_arr = np.asarray(X, dtype=float)
        if X_arr.ndim == 1:
            X_arr = X_arr[None, :]
        if X_arr.ndim != 2 or X_arr.shape[1] != self.spec.n_features:
            raise ValueError(f"X must have shape (n, {self.spec.n_features}), got {np.shape(X)}")
        if not np.all(np.isfinite(X_arr)):
            raise ValueError("X contains NaN or infinite values")
        if self.spec.includes_v_ref and X_arr.shape[0]:
            self._warn_set_point(float(X_arr[:, -1].min()), float(X_arr[:, -1].max()))
        gamma = (self._forward_scaled(X_arr) - self.y_min) / self.y_scale
        return np.maximum(gamma, 0.0) if clip else gamma

    def predict_one(self, grade_preview: ArrayLike, v_ref_mps: float) -> float:
        """``gamma`` for one position: the controller's fast path.

        Parameters
        ----------
        grade_preview : grades [rise/run] of the next ``spec.n_preview`` segments (``road.preview(k, 100).grade``)
        v_ref_mps : speed set point [m/s]

        Returns
        -------
        float
            ``gamma >= 0``.
        """
        self._require_fitted()
        x = feature_vector(grade_preview, v_ref_mps, self.spec)
        if self.spec.includes_v_ref:
            self._warn_set_point(x[-1], x[-1])
        # A 1-D forward pass (matrix-vector products) costs about a third less than a one-row matrix.
        gamma = (float(self._forward_scaled(x)) - self.y_min) / self.y_scale
        return max(float(gamma), 0.0)

    def predict_road(self, road: Road, v_ref_mps: float) -> np.ndarray:
        """``gamma`` at every segment of ``road`` for a constant set point [m/s], shape ``(n_segments,)``."""
        self._require_fitted()
        if abs(road.ds_m - self.spec.ds_m) > 1e-9 * self.spec.ds_m:
            raise ValueError(f"road {road.name!r} has ds_m={road.ds_m:g} m but the tuner's features use "
                             f"{self.spec.ds_m:g} m segments")
        X = road_features(road, v_ref_mps, self.spec.n_preview)
        if not self.spec.includes_v_ref:
            X = X[:, :-1]
        return self.predict(X)

    # -- persistence ----------------------------------------------------------------------------
    def save(self, directory: str | os.PathLike) -> Path:
        """Write ``model.npz`` and ``manifest.json`` into ``directory`` (created if needed), atomically.

        Each file is written to a temporary file in the same directory and moved into place with
        ``os.replace``; the npz goes first, so an interrupted save leaves a manifest whose checksum does not
        match and :meth:`load` refuses it rather than mixing two models.
        """
        self._require_fitted()
        from .._version import __version__

        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {
            "x_min": self.x_min, "x_scale": self.x_scale,
            "y_min": np.array([self.y_min]), "y_scale": np.array([self.y_scale]),
        }
        for i, (w, b) in enumerate(zip(self.coefs, self.intercepts, strict=True)):
            arrays[f"coef_{i}"] = w
            arrays[f"intercept_{i}"] = b
        if self.report is not None:
            arrays["test_index"] = self.report.test_index
            arrays["validation_index"] = self.report.validation_index
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        payload = buf.getvalue()
        manifest = {
            "format": MODEL_FORMAT,
            "format_version": MODEL_FORMAT_VERSION,
            "package_version": __version__,
            "trained_with_package_version": self.package_version,
            "npz_sha256": hashlib.sha256(payload).hexdigest(),
            "feature_spec": self.spec.to_json(),
            "target": self.target,
            "formulation": self.formulation,
            "layer_sizes": list(self.layer_sizes),
            "activation": "relu",
            "output": f"identity, clipped at {self.target} >= 0",
            "v_ref_range_mps": None if self.v_ref_range_mps is None else list(self.v_ref_range_mps),
            "config": None if self.config is None else self.config.to_json(),
            "metrics": None if self.report is None else asdict(self.report.metrics),
            "training": None if self.report is None else self.report.summary_json(),
        }
        with atomic_path(d / _NPZ_NAME) as tmp:
            tmp.write_bytes(payload)
        with atomic_path(d / _MANIFEST_NAME) as tmp:
            tmp.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
        return d

    @classmethod
    def load(cls, directory: str | os.PathLike, expected_spec: FeatureSpec | None = DEFAULT_FEATURE_SPEC,
             expected_target: str | None = None) -> GammaTuner:
        """Read a tuner written by :meth:`save`.

        Parameters
        ----------
        directory : folder with ``model.npz`` and ``manifest.json``
        expected_spec : feature definition the caller computes; a model with another one is refused.
            ``None`` accepts any supported definition.
        expected_target : "gamma" or "lambda_ratio": refuse a model of the other formulation (None: any)

        Raises
        ------
        ValueError
            On a missing file, an unknown format, a checksum mismatch (tampered or truncated npz or
            manifest), a feature spec that differs from ``expected_spec`` or from the weights' input size,
            or inconsistent arrays.
        """
        d = Path(directory)
        npz_path, man_path = d / _NPZ_NAME, d / _MANIFEST_NAME
        for p in (npz_path, man_path):
            if not p.is_file():
                raise ValueError(f"tuner model {d}: missing {p.name}")
        try:
            manifest = json.loads(man_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"tuner model {d}: manifest.json is not valid JSON ({exc})") from exc
        if not isinstance(manifest, dict):
            raise ValueError(f"tuner model {d}: manifest.json is not a JSON object")
        if manifest.get("format") != MODEL_FORMAT or manifest.get("format_version") != MODEL_FORMAT_VERSION:
            raise ValueError(f"tuner model {d}: format {manifest.get('format')!r} version "
                             f"{manifest.get('format_version')!r}, expected {MODEL_FORMAT!r} version "
                             f"{MODEL_FORMAT_VERSION}")
        payload = npz_path.read_bytes()
        digest = hashlib.sha256(payload).hexdigest()
        if manifest.get("npz_sha256") != digest:
            raise ValueError(f"tuner model {d}: model.npz checksum {digest} does not match the manifest's "
                             f"{manifest.get('npz_sha256')!r} (file changed or manifest edited)")
        spec = FeatureSpec.from_json(manifest.get("feature_spec"))
        target = manifest.get("target", "gamma")  # models written before the eco formulation predict gamma
        if target not in TARGETS:
            raise ValueError(f"tuner model {d}: unknown target {target!r} (expected one of {sorted(TARGETS)})")
        if expected_target is not None and target != expected_target:
            raise ValueError(f"tuner model {d}: predicts {target!r} (the {TARGETS[target]} formulation), but "
                             f"{expected_target!r} (the {TARGETS[expected_target]} formulation) is needed")
        if expected_spec is not None and spec != expected_spec:
            raise ValueError(f"tuner model {d}: trained on features {spec}, but the caller computes "
                             f"{expected_spec}")
        with np.load(io.BytesIO(payload), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        n_layers = len(manifest.get("layer_sizes", [])) - 1
        try:
            coefs = [np.asarray(arrays[f"coef_{i}"], dtype=float) for i in range(n_layers)]
            intercepts = [np.asarray(arrays[f"intercept_{i}"], dtype=float) for i in range(n_layers)]
            x_min, x_scale = arrays["x_min"], arrays["x_scale"]
            y_min, y_scale = float(arrays["y_min"][0]), float(arrays["y_scale"][0])
        except KeyError as exc:
            raise ValueError(f"tuner model {d}: model.npz lacks array {exc}") from exc
        if any(w.ndim != 2 for w in coefs) or np.ndim(x_min) != 1 or np.ndim(x_scale) != 1:
            raise ValueError(f"tuner model {d}: model.npz holds arrays of the wrong rank")
        sizes = [spec.n_features] + [w.shape[1] for w in coefs] if coefs else []
        if (n_layers < 1 or sizes != manifest["layer_sizes"] or sizes[-1] != 1
                or any(w.shape != (a, b) for w, a, b in zip(coefs, sizes[:-1], sizes[1:], strict=True))
                or any(bb.shape != (w.shape[1],) for w, bb in zip(coefs, intercepts, strict=True))
                or x_min.shape != (spec.n_features,) or x_scale.shape != (spec.n_features,)):
            raise ValueError(f"tuner model {d}: weight shapes do not match the feature spec "
                             f"({spec.n_features} inputs) and layer sizes {manifest.get('layer_sizes')}")
        if not (np.all(np.isfinite(x_min)) and np.all(np.isfinite(x_scale)) and np.isfinite(y_min)
                and np.isfinite(y_scale) and y_scale > 0):
            raise ValueError(f"tuner model {d}: invalid Min-Max scaler parameters")
        try:
            rng = manifest.get("v_ref_range_mps")
            v_range = None if rng is None else (float(rng[0]), float(rng[1]))
            cfg = manifest.get("config")
            config = None if cfg is None else TunerConfig.from_json(cfg)
            report = None if manifest.get("training") is None or manifest.get("metrics") is None \
                else cls._report_from_manifest(manifest, arrays)
        except (KeyError, TypeError, IndexError, ValueError) as exc:
            raise ValueError(f"tuner model {d}: malformed manifest entry ({exc!r})") from exc
        return cls(spec=spec, target=target, coefs=coefs, intercepts=intercepts, x_min=np.asarray(x_min, dtype=float),
                   x_scale=np.asarray(x_scale, dtype=float), y_min=y_min, y_scale=y_scale,
                   v_ref_range_mps=v_range, config=config, report=report,
                   package_version=str(manifest.get("trained_with_package_version", "")))

    @staticmethod
    def _report_from_manifest(manifest: dict, arrays: dict[str, np.ndarray]) -> TrainingReport:
        t = manifest["training"]
        return TrainingReport(
            train_loss=np.array(t["train_loss"], dtype=float), val_loss=np.array(t["val_loss"], dtype=float),
            objective=np.array(t["objective"], dtype=float), epochs_run=int(t["epochs_run"]),
            best_epoch=int(t["best_epoch"]), stopped_early=bool(t["stopped_early"]),
            runtime_s=float(t["runtime_s"]), n_train=int(t["n_train"]),
            n_validation=int(t["n_validation"]), n_test=int(t["n_test"]),
            test_index=np.asarray(arrays.get("test_index", np.zeros(0, dtype=int))),
            validation_index=np.asarray(arrays.get("validation_index", np.zeros(0, dtype=int))),
            metrics=TunerMetrics(**manifest["metrics"]))

