"""ONNX export of the AT-MPC weight network (:class:`~ecocruise.tuning.GammaTuner`).

:func:`export_onnx` writes one self-contained ONNX graph that computes exactly ``GammaTuner.predict(X)``
(``clip=True``): the Min-Max input scaling, the ReLU hidden layers, the linear output, the output unscaling
and the clip at zero are all nodes of the graph, so a consumer feeds raw features and reads the deployed
weight with no ecocruise code.

Input (name ``"features"``, float64, shape ``(batch, n_features)``), one row per road position ``k``, for
the default :data:`~ecocruise.tuning.DEFAULT_FEATURE_SPEC` (101 features):

====== ============================================== =========
column content                                        unit
====== ============================================== =========
0..99  grade of the segments ``k .. k+99`` of 30 m    rise/run
100    speed set point ``Vref``                       m/s
====== ============================================== =========

i.e. the row :func:`~ecocruise.tuning.feature_vector` builds (grades past the end of the road padded with
the road's last grade, as :meth:`~ecocruise.model.Road.preview`). A tuner with another
:class:`~ecocruise.tuning.FeatureSpec` has ``spec.n_preview`` grade columns of ``spec.ds_m`` metres and
the set point last only if ``spec.includes_v_ref``; the model's ``feature_layout`` metadata says which.

Output (named after the tuner's target: ``"gamma"`` for the paper formulation, ``"lambda_ratio"`` for the
eco formulation; float64, shape ``(batch,)``): the MPC weight, dimensionless and ``>= 0`` -- the paper's
``gamma`` of eq. 7, or the eco MPC's relative price of time ``lambda / lambda0(Vref)``.

The graph is float64 throughout (inputs, weights, every node), so it reproduces the numpy forward pass up
to the summation order of the matrix products (relative differences of order 1e-15). onnxruntime's CPU
execution provider has float64 kernels for every op used (MatMul, Add, Mul, Sub, Div, Relu, Max,
Reshape); a float32 input is refused by the runtime, cast it to float64 first.

The graph does not warn on a set point outside the training range as :meth:`GammaTuner.predict` does;
the range is in the metadata (``v_ref_range_mps``) for the consumer to check.

Metadata (``metadata_props``, all strings): ``ecocruise_version`` (the exporting package),
``trained_with_ecocruise_version``, ``target``, ``formulation``, ``feature_layout``, ``feature_spec``
(JSON), ``n_features``, ``v_ref_range_mps`` (JSON ``[lo, hi]`` in m/s, or ``null``), ``layer_sizes``
(JSON), ``input_name``, ``output_name``, ``output``. Needs the ``onnx`` extra
(``pip install -e ".[onnx]"``); onnxruntime is only needed to run the exported file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .._atomic import atomic_path
from ..tuning import FeatureSpec, GammaTuner

__all__ = ["DEFAULT_OPSET", "MIN_OPSET", "INPUT_NAME", "export_onnx", "feature_layout"]

#: ONNX operator-set version written by default (supported by onnxruntime >= 1.14).
DEFAULT_OPSET = 17
#: Oldest operator set accepted (float64 MatMul/Relu/Max with multidirectional broadcasting).
MIN_OPSET = 9
#: Name of the graph's input tensor; the output is named after ``tuner.target``.
INPUT_NAME = "features"

_MISSING_ONNX = ("ONNX export needs the 'onnx' package: install the extra with  pip install -e \".[onnx]\"  "
                 "(or  pip install \"onnx>=1.15\")")


def feature_layout(spec: FeatureSpec) -> str:
    """Human-readable input layout of a tuner, e.g. for the default spec
    ``"101 features: grades [rise/run] of segments k..k+99 at 30 m, then Vref [m/s]"``.

    Parameters
    ----------
    spec : feature definition of the tuner

    Returns
    -------
    str
        The layout stored as the ``feature_layout`` metadata of the exported model.
    """
    text = (f"{spec.n_features} features: grades [rise/run] of segments k..k+{spec.n_preview - 1} "
            f"at {spec.ds_m:g} m")
    return text + (", then Vref [m/s]" if spec.includes_v_ref else "")


def _check_exportable(tuner: GammaTuner) -> None:
    if not isinstance(tuner, GammaTuner):
        raise TypeError(f"export_onnx needs a GammaTuner, got {type(tuner).__name__}")
    if not tuner.is_fitted or tuner.x_min is None or tuner.x_scale is None:
        raise ValueError("cannot export an unfitted GammaTuner: fit() or load() it first")
    n = tuner.spec.n_features
    if tuner.layer_sizes[0] != n or tuner.layer_sizes[-1] != 1:
        raise ValueError(f"tuner layer sizes {tuner.layer_sizes} do not map {n} features to one output")
    if np.shape(tuner.x_min) != (n,) or np.shape(tuner.x_scale) != (n,):
        raise ValueError(f"tuner input scaler has shapes {np.shape(tuner.x_min)} and {np.shape(tuner.x_scale)}, "
                         f"expected ({n},)")
    arrays = [tuner.x_min, tuner.x_scale, *tuner.coefs, *tuner.intercepts]
    if not all(np.all(np.isfinite(a)) for a in arrays) or not (np.isfinite(tuner.y_min)
                                                               and np.isfinite(tuner.y_scale)
                                                               and tuner.y_scale > 0):
        raise ValueError("tuner holds non-finite weights or an invalid output scaler")


def export_onnx(tuner: GammaTuner, path: str | os.PathLike, opset: int = DEFAULT_OPSET) -> Path:
    """Write the tuner's clipped prediction ``tuner.predict(X)`` as an ONNX model.

    Parameters
    ----------
    tuner : fitted (or loaded) tuner, of either target ("gamma" or "lambda_ratio")
    path : file to write (conventionally ``*.onnx``); its folder is created if needed. The file is written
        to a temporary file in the same folder and moved into place with ``os.replace``, so an interrupted
        export never leaves a partial model under ``path``.
    opset : ONNX operator-set version of the default domain, ``MIN_OPSET`` up to the installed onnx
        package's newest

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        If the tuner is not fitted, holds inconsistent or non-finite weights, or ``opset`` is unsupported.
    TypeError
        If ``tuner`` is not a :class:`GammaTuner`.
    ImportError
        If the ``onnx`` package is not installed (the ``onnx`` extra).

    Notes
    -----
    The graph, for ``x`` of shape ``(batch, n_features)`` in the units of the module docstring::

        x_s = x * x_scale + x_min                        (Min-Max scaling)
        h_i = Relu(h_{i-1} @ W_i + b_i),  h_0 = x_s      (hidden layers)
        y_s = h_L @ W_out + b_out                        (linear output, shape (batch, 1))
        y   = Max((y_s - y_min) / y_scale, 0)            (unscaling [-] and clip at 0), reshaped to (batch,)

    the same operations in the same order as :meth:`GammaTuner.predict`, in float64.
    """
    _check_exportable(tuner)
    try:
        import onnx
        from onnx import TensorProto, helper, numpy_helper
    except ImportError as exc:
        raise ImportError(_MISSING_ONNX) from exc
    from .._version import __version__

    newest = onnx.defs.onnx_opset_version()
    if isinstance(opset, bool) or not isinstance(opset, int | np.integer) or not MIN_OPSET <= opset <= newest:
        raise ValueError(f"opset must be an integer in {MIN_OPSET}..{newest} (the installed onnx "
                         f"{onnx.__version__}), got {opset!r}")
    opset = int(opset)

    spec = tuner.spec
    out_name = tuner.target
    inits: list = []
    nodes: list = []

    def const(name: str, value: np.ndarray) -> str:
        inits.append(numpy_helper.from_array(np.ascontiguousarray(value, dtype=np.float64), name=name))
        return name

    x_scale = const("x_scale", np.asarray(tuner.x_scale))
    x_min = const("x_min", np.asarray(tuner.x_min))
    nodes.append(helper.make_node("Mul", [INPUT_NAME, x_scale], ["x_mul"], name="scale_mul"))
    nodes.append(helper.make_node("Add", ["x_mul", x_min], ["h0"], name="scale_add"))
    h = "h0"
    n_layers = len(tuner.coefs)
    for i, (w, b) in enumerate(zip(tuner.coefs, tuner.intercepts, strict=True)):
        wi, bi = const(f"W{i}", np.asarray(w)), const(f"b{i}", np.asarray(b))
        nodes.append(helper.make_node("MatMul", [h, wi], [f"mm{i}"], name=f"layer{i}_matmul"))
        z = f"z{i}" if i < n_layers - 1 else "y_scaled"
        nodes.append(helper.make_node("Add", [f"mm{i}", bi], [z], name=f"layer{i}_add"))
        if i < n_layers - 1:
            h = f"h{i + 1}"
            nodes.append(helper.make_node("Relu", [z], [h], name=f"layer{i}_relu"))
    y_min = const("y_min", np.array(tuner.y_min))
    y_scale = const("y_scale", np.array(tuner.y_scale))
    zero = const("zero", np.array(0.0))
    inits.append(numpy_helper.from_array(np.array([-1], dtype=np.int64), name="flat_shape"))
    nodes.append(helper.make_node("Sub", ["y_scaled", y_min], ["y_shift"], name="unscale_sub"))
    nodes.append(helper.make_node("Div", ["y_shift", y_scale], ["y_raw"], name="unscale_div"))
    nodes.append(helper.make_node("Max", ["y_raw", zero], ["y_clip"], name="clip_at_zero"))
    nodes.append(helper.make_node("Reshape", ["y_clip", "flat_shape"], [out_name], name="flatten"))

    graph = helper.make_graph(
        nodes, f"ecocruise_{tuner.target}_tuner",
        inputs=[helper.make_tensor_value_info(INPUT_NAME, TensorProto.DOUBLE, ["batch", spec.n_features])],
        outputs=[helper.make_tensor_value_info(out_name, TensorProto.DOUBLE, ["batch"])],
        initializer=inits,
        doc_string=f"{tuner.target} >= 0 from {feature_layout(spec)}")
    opset_ids = [helper.make_opsetid("", opset)]
    model = helper.make_model(graph, opset_imports=opset_ids, producer_name="ecocruise",
                              producer_version=__version__,
                              doc_string=f"AT-MPC weight network ({tuner.formulation} formulation): "
                                         f"{tuner.target} [-] from {feature_layout(spec)}")
    # The oldest IR version that carries this opset, so that older runtimes read the file too.
    model.ir_version = helper.find_min_ir_version_for(opset_ids)
    rng = tuner.v_ref_range_mps
    meta = {
        "ecocruise_version": __version__,
        "trained_with_ecocruise_version": tuner.package_version,
        "target": tuner.target,
        "formulation": tuner.formulation,
        "feature_layout": feature_layout(spec),
        "feature_spec": json.dumps(spec.to_json()),
        "n_features": str(spec.n_features),
        "v_ref_range_mps": json.dumps(None if rng is None else [float(rng[0]), float(rng[1])]),
        "layer_sizes": json.dumps(list(tuner.layer_sizes)),
        "input_name": INPUT_NAME,
        "output_name": out_name,
        "output": f"{tuner.target} [-], identity output unscaled, clipped at {tuner.target} >= 0",
    }
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model, full_check=True)

    target = Path(path)
    with atomic_path(target) as tmp:
        tmp.write_bytes(model.SerializeToString())
    return target
