"""A hand-built ONNX "red blob detector" with CGTrack's interface and metadata (onnx.helper only, no torch).

It undoes the contract's normalisation, marks pure-red pixels of the search crop, and answers like a centre
head: score = fraction of red pixels per 16x16 cell; offset = (centroid of all red pixels) - (cell index), so
every cell points at the blob's centre; size = sqrt(12 * variance) of the red pixels per axis, the extent of a
uniform rectangle, normalised to the crop. A tracker that crops, decodes and maps back correctly follows a red
target with it; one with any geometry error drifts.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from cgtrack_deploy.config import OUTPUT_ROLES, get_variant
from cgtrack_deploy.metadata import ModelContract


def _const(name, array):
    return numpy_helper.from_array(np.asarray(array, dtype=np.float32), name)


def build_red_detector(
    path=None, layout: str = "default", contract: ModelContract = None, metadata: bool = True
) -> onnx.ModelProto:
    """Build (and optionally save to ``path``) the red detector. layout "opencv" gives output1/2/3 names and a
    BGR network input, as the contract of that layout says."""
    contract = contract or ModelContract.for_variant(
        get_variant("t"), opset=17, layout=layout, weights={"source": "hand-built red-blob detector (tests)"}
    )
    n = contract.search_size
    stride = contract.feature_stride
    feat = n // stride
    red_channel = 0 if contract.channel_order == "RGB" else 2
    others = [c for c in range(3) if c != red_channel]
    mean = np.array(contract.mean, np.float32).reshape(1, 3, 1, 1)
    std = np.array(contract.std, np.float32).reshape(1, 3, 1, 1)
    centres = np.arange(n, dtype=np.float32) + 0.5  # continuous crop coordinate of each pixel centre
    xgrid = np.broadcast_to(centres.reshape(1, 1, 1, n), (1, 1, n, n))
    ygrid = np.broadcast_to(centres.reshape(1, 1, n, 1), (1, 1, n, n))
    cells = np.arange(feat, dtype=np.float32)
    ix = np.broadcast_to(cells.reshape(1, 1, 1, feat), (1, 1, feat, feat))
    iy = np.broadcast_to(cells.reshape(1, 1, feat, 1), (1, 1, feat, feat))
    inits = [
        _const("mean", mean),
        _const("std", std),
        _const("xgrid", xgrid),
        _const("ygrid", ygrid),
        _const("ix", ix),
        _const("iy", iy),
        _const("half", 0.5),
        _const("sharp", 20.0),
        _const("eps", 1e-6),
        _const("twelve", 12.0),
        _const("zero", 0.0),
        _const("stride", float(stride)),
        _const("crop", float(n)),
        numpy_helper.from_array(np.array([1, 1, 1], np.int64), "split3"),
        numpy_helper.from_array(np.array([1, 1, feat, feat], np.int64), "mapshape"),
    ]
    N = helper.make_node
    nodes = [
        N("Mul", ["search", "std"], ["scaled"]),
        N("Add", ["scaled", "mean"], ["pixels"]),
        N("Split", ["pixels", "split3"], ["c0", "c1", "c2"], axis=1),
        N("Max", [f"c{others[0]}", f"c{others[1]}"], ["rest"]),
        N("Sub", [f"c{red_channel}", "rest"], ["redness"]),
        N("Sub", ["redness", "half"], ["shifted"]),
        N("Mul", ["shifted", "sharp"], ["logit"]),
        N("Sigmoid", ["logit"], ["mask"]),
        # score: share of red per cell, plus 0 x template so the template input is really consumed
        N("AveragePool", ["mask"], ["cellred"], kernel_shape=[stride, stride], strides=[stride, stride]),
        N("ReduceMean", ["template"], ["tmean"], keepdims=1),
        N("Mul", ["tmean", "zero"], ["tzero"]),
        N("Add", ["cellred", "tzero"], ["score_raw"]),
        # centroid and second moments of the mask, in crop pixels
        N("ReduceSum", ["mask"], ["mass0"], keepdims=1),
        N("Add", ["mass0", "eps"], ["mass"]),
        N("Mul", ["mask", "xgrid"], ["mx"]),
        N("ReduceSum", ["mx"], ["sx"], keepdims=1),
        N("Div", ["sx", "mass"], ["cx"]),
        N("Mul", ["mask", "ygrid"], ["my"]),
        N("ReduceSum", ["my"], ["sy"], keepdims=1),
        N("Div", ["sy", "mass"], ["cy"]),
        N("Mul", ["mx", "xgrid"], ["mxx"]),
        N("ReduceSum", ["mxx"], ["sxx"], keepdims=1),
        N("Div", ["sxx", "mass"], ["exx"]),
        N("Mul", ["cx", "cx"], ["cx2"]),
        N("Sub", ["exx", "cx2"], ["vx"]),
        N("Mul", ["my", "ygrid"], ["myy"]),
        N("ReduceSum", ["myy"], ["syy"], keepdims=1),
        N("Div", ["syy", "mass"], ["eyy"]),
        N("Mul", ["cy", "cy"], ["cy2"]),
        N("Sub", ["eyy", "cy2"], ["vy"]),
        # offset map: centroid in cells minus each cell's index
        N("Div", ["cx", "stride"], ["cxc"]),
        N("Sub", ["cxc", "ix"], ["offx"]),
        N("Div", ["cy", "stride"], ["cyc"]),
        N("Sub", ["cyc", "iy"], ["offy"]),
        N("Concat", ["offx", "offy"], ["offset_raw"], axis=1),
        # size map: extent of a uniform rectangle with that variance, normalised to the crop
        N("Relu", ["vx"], ["vxp"]),
        N("Mul", ["vxp", "twelve"], ["vx12"]),
        N("Sqrt", ["vx12"], ["wpx"]),
        N("Div", ["wpx", "crop"], ["wn"]),
        N("Expand", ["wn", "mapshape"], ["wmap"]),
        N("Relu", ["vy"], ["vyp"]),
        N("Mul", ["vyp", "twelve"], ["vy12"]),
        N("Sqrt", ["vy12"], ["hpx"]),
        N("Div", ["hpx", "crop"], ["hn"]),
        N("Expand", ["hn", "mapshape"], ["hmap"]),
        N("Concat", ["wmap", "hmap"], ["size_raw"], axis=1),
    ]
    names = contract.output_names
    raw = {"score": "score_raw", "offset": "offset_raw", "size": "size_raw"}
    nodes += [N("Identity", [raw[role]], [names[role]]) for role in OUTPUT_ROLES]
    inputs = [
        helper.make_tensor_value_info(contract.inputs[r]["name"], TensorProto.FLOAT, contract.inputs[r]["shape"])
        for r in ("template", "search")
    ]
    outputs = [
        helper.make_tensor_value_info(names[r], TensorProto.FLOAT, contract.outputs[r]["shape"]) for r in OUTPUT_ROLES
    ]
    graph = helper.make_graph(nodes, "red_blob_detector", inputs, outputs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="cgtrack-tests")
    model.ir_version = 8
    if metadata:
        for key, value in contract.to_props().items():
            model.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(model, full_check=True)
    if path is not None:
        onnx.save(model, str(path))
        if metadata and contract.self_test is None:
            model = add_self_test(path, model, contract)
    return model


def add_self_test(path, model: onnx.ModelProto, contract: ModelContract) -> onnx.ModelProto:
    """Store the file's self-test (measured through the runtime, as the exporter does) in the saved model."""
    from cgtrack_deploy.runtimes.ort_network import OrtNetwork
    from cgtrack_deploy.selftest import make_spec
    from cgtrack_deploy.tracker import Tracker

    contract.self_test = make_spec(Tracker(OrtNetwork(path, threads=1)), contract.precision)
    del model.metadata_props[:]
    for key, value in contract.to_props().items():
        model.metadata_props.add(key=key, value=value)
    onnx.save(model, str(path))
    return model
