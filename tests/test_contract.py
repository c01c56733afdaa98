"""The model-file contract: every field required, typed and range-checked; the ONNX header read without onnx;
the contract derived from the variant's tracking constants."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cgtrack_deploy.config import VARIANTS, get_variant
from cgtrack_deploy.errors import MetadataError, ModelFileError
from cgtrack_deploy.metadata import KEY_PREFIX, ModelContract
from cgtrack_deploy.onnx_file import read_header


def good() -> dict:
    return ModelContract.for_variant(get_variant("t"), opset=17).to_dict()


def test_a_fresh_contract_round_trips_through_props_and_json():
    contract = ModelContract.for_variant(get_variant("s"), opset=18, layout="opencv", precision="int8")
    assert ModelContract.from_props(contract.to_props()).to_dict() == contract.to_dict()
    assert ModelContract.from_json(contract.to_json()).to_dict() == contract.to_dict()
    assert contract.output_order == ["score", "size", "offset"]  # output1, output2, output3
    assert contract.outputs_by_role(["a", "b", "c"]) == {"score": "a", "size": "b", "offset": "c"}


@pytest.mark.parametrize("field", sorted(good()))
def test_every_field_is_required(field):
    values = good()
    del values[field]
    with pytest.raises(MetadataError, match=f"lacks field\\(s\\) {KEY_PREFIX}{field}$"):
        ModelContract.from_dict(values, source="m.onnx")


@pytest.mark.parametrize(
    "field, value, why",
    [
        ("variant", "x", "unknown variant"),
        ("format", "tflite", "must be one of"),
        ("layout", "tensorrt", "must be one of"),
        ("opset", "17", "must be an ONNX opset number"),
        ("precision", "int4", "must be one of"),
        ("inputs", "template,search", "must map exactly the roles template, search"),
        ("outputs", [], "must map exactly the roles score, offset, size"),
        ("channel_order", "BRG", "must be one of"),
        ("mean", [0.5, 0.5], "must be three finite numbers"),
        ("mean", [0.5, 0.5, True], "must be three finite numbers"),
        ("std", [0.2, 0.0, 0.2], "must be positive"),
        ("template_size", 128.5, "must be a positive integer"),
        ("search_size", -256, "must be a positive integer"),
        ("template_factor", "2", "must be a positive finite number"),
        ("search_factor", 0, "must be a positive finite number"),
        ("feature_stride", 0, "must be a positive integer"),
        ("decode", ["hann", 0.2, 10], "must be an object with exactly window, lost_threshold, min_box_size"),
        ("weights", "random", "must be a JSON object"),
        ("self_test", {"version": 1}, "frame_size must be"),
        ("schema_version", 1, "this toolkit reads version 2"),
    ],
)
def test_bad_values_name_the_field_and_the_value(field, value, why):
    values = good()
    values[field] = value
    with pytest.raises(MetadataError) as err:
        ModelContract.from_dict(values, source="m.onnx")
    message = str(err.value)
    assert message.startswith("m.onnx: metadata cgtrack.") and why in message and "\n" not in message
    assert field in message or field == "schema_version"


@pytest.mark.parametrize(
    "key, value, why",
    [
        ("lost_threshold", "abc", "decode.lost_threshold='abc': must be a number in [0, 1]"),
        ("lost_threshold", 1.5, "must be a number in [0, 1]"),
        ("window", "cosine", "decode.window='cosine'"),
        ("min_box_size", 0.5, "decode.min_box_size=0.5: must be a number >= 1"),
    ],
)
def test_decode_settings_are_range_checked(key, value, why):
    values = good()
    values["decode"][key] = value
    with pytest.raises(MetadataError, match=".*" + why.replace("[", r"\[").replace("]", r"\]")):
        ModelContract.from_dict(values, source="m.onnx")


def test_unknown_fields_and_non_finite_numbers_are_refused():
    values = good()
    values["extra"] = 1
    with pytest.raises(MetadataError, match="unknown field\\(s\\) cgtrack.extra"):
        ModelContract.from_dict(values)
    props = ModelContract.from_dict(good()).to_props()
    props[KEY_PREFIX + "search_factor"] = "NaN"
    with pytest.raises(MetadataError, match="cgtrack.search_factor='NaN' is not valid JSON \\(NaN is not a finite"):
        ModelContract.from_props(props)
    props[KEY_PREFIX + "search_factor"] = "Infinity"
    with pytest.raises(MetadataError, match="Infinity is not a finite number"):
        ModelContract.from_props(props)


@pytest.mark.parametrize(
    "edit, why",
    [
        (lambda v: v["inputs"]["search"].update(shape=[1, 3, 128, 128]), "expected [1, 3, 256, 256] from the sizes"),
        (lambda v: v["outputs"]["size"].update(shape=[1, 2, 8, 8]), "expected [1, 2, 16, 16] from size/stride"),
        (lambda v: v["outputs"]["size"].update(name="score"), "graph names must be distinct"),
        (lambda v: v["outputs"]["size"].update(index=0), "indices must be 0, 1, 2"),
        (lambda v: v["outputs"]["offset"].update(activation="sigmoid"), "the decode expects 'raw' for offset"),
        (lambda v: v.update(opset=None), "opset=null: an ONNX file needs one"),
        (lambda v: v.update(feature_stride=24), "must divide template_size and search_size"),
    ],
)
def test_inconsistent_contracts_are_refused(edit, why):
    values = good()
    edit(values)
    with pytest.raises(MetadataError, match=".*" + why.replace("[", r"\[").replace("]", r"\]")):
        ModelContract.from_dict(values)


def test_opencv_layout_keeps_its_names_and_channel_order():
    values = ModelContract.for_variant(get_variant("t"), opset=17, layout="opencv").to_dict()
    values["channel_order"] = "RGB"
    with pytest.raises(MetadataError, match="channel_order='RGB': the opencv layout takes BGR crops"):
        ModelContract.from_dict(values)


def test_the_contract_is_derived_from_the_variant_tracking():
    from dataclasses import replace

    from cgtrack_deploy.config import Tracking

    wide = replace(VARIANTS["t"], tracking=Tracking(template_size=192, search_size=384, min_box_size=4.0))
    contract = ModelContract.for_variant(wide, opset=17)
    assert contract.inputs["search"]["shape"] == [1, 3, 384, 384]
    assert contract.outputs["offset"]["shape"] == [1, 2, 24, 24] and contract.feat_size == 24
    assert contract.min_box_size == 4.0 and contract.decode["min_box_size"] == 4.0


def test_onnx_header_matches_the_onnx_package(red_onnx, tmp_path):
    import onnx

    model = onnx.load(str(red_onnx))
    header = read_header(red_onnx)
    assert header.opsets == {op.domain: op.version for op in model.opset_import}
    assert header.metadata == {p.key: p.value for p in model.metadata_props}
    assert json.loads(header.metadata[KEY_PREFIX + "variant"]) == "t"
    data = red_onnx.read_bytes()
    for cut in (len(data) // 2, len(data) - 3):
        truncated = tmp_path / f"cut{cut}.onnx"
        truncated.write_bytes(data[:cut])
        with pytest.raises(ModelFileError, match="truncated ONNX file"):
            read_header(truncated)
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(ModelFileError, match="garbage.onnx: (not an ONNX model|truncated ONNX file)"):
        read_header(garbage)


def test_opset_in_the_contract_must_be_the_graphs(red_onnx, tmp_path):
    import onnx

    from cgtrack_deploy.runtimes.ort_network import read_onnx_contract

    model = onnx.load(str(red_onnx))
    model.opset_import[0].version = 18
    path = tmp_path / "opset18.onnx"
    onnx.save(model, str(path))
    with pytest.raises(MetadataError, match="cgtrack.opset=17, but the graph is opset 18"):
        read_onnx_contract(path)
