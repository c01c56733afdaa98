"""The tracking contract a model file carries about itself: the one metadata schema (docs/design.md, Contract).

The exporter writes it (ONNX `metadata_props`, TorchScript `_extra_files`); the runtime reads it back and
configures itself from it alone. Each field is stored under its own key, `cgtrack.<field>`, with a JSON value,
so that generic viewers (Netron, onnx.load) show it readably.

Reading is strict: every field is required, typed and range-checked, an unknown field is refused, and any
problem is one MetadataError naming the field and its value. A file whose contract was edited therefore fails
to load instead of tracking off target.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Callable, Dict, List, Optional

from . import __version__
from .config import INPUT_NAMES, OUTPUT_ACTIVATIONS, OUTPUT_CHANNELS, OUTPUT_NAMES, OUTPUT_ROLES, VARIANTS, Variant
from .errors import MetadataError
from .selftest import check_spec

SCHEMA_VERSION = 2
KEY_PREFIX = "cgtrack."
TORCHSCRIPT_EXTRA_FILE = "cgtrack_contract.json"
FORMATS = ("onnx", "torchscript", "ncnn", "pytorch")
LAYOUTS = tuple(OUTPUT_NAMES)
PRECISIONS = ("fp32", "fp16", "int8")
WINDOWS = ("hann", "none")


def file_sha256(path: str) -> str:
    """The fingerprint a contract's `weights.sha256` records for the checkpoint a model was exported from."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass
class ModelContract:
    variant: str
    format: str
    layout: str  # "default" or "opencv" (cv2.TrackerVit names and BGR input)
    opset: Optional[int]  # ONNX opset of the graph; None for TorchScript, ncnn and the PyTorch reference
    precision: str  # "fp32", "fp16" or "int8": the arithmetic inside the graph (its I/O is always float32)
    # inputs / outputs: role -> {"name": graph name, "shape": [...]}; outputs add "activation" and "index"
    inputs: Dict[str, dict]
    outputs: Dict[str, dict]
    channel_order: str  # channel order the network expects its input crops in
    mean: List[float]
    std: List[float]
    template_size: int
    search_size: int
    template_factor: float
    search_factor: float
    feature_stride: int
    decode: Dict[str, Any]  # window, lost_threshold, min_box_size
    weights: Dict[str, Any] = field(default_factory=dict)  # {"source": path | "random-init", "sha256"|"seed"}
    parity: Dict[str, Any] = field(default_factory=dict)  # figures measured at export
    preprocessing_folded: Dict[str, Any] = field(default_factory=dict)  # e.g. {"bgr_to_rgb": true} for opencv
    # calibration, fp32 layers, gate figures; for any precision, the gates of runtimes' reduced arithmetic
    # (cgtrack_deploy.arithmetic)
    precision_details: Dict[str, Any] = field(default_factory=dict)
    self_test: Optional[Dict[str, Any]] = None  # expected first tracking steps (cgtrack_deploy.selftest)
    toolkit_version: str = __version__
    schema_version: int = SCHEMA_VERSION

    @classmethod
    def for_variant(
        cls,
        variant: Variant,
        fmt: str = "onnx",
        layout: str = "default",
        opset: Optional[int] = None,
        precision: str = "fp32",
        **extra,
    ) -> "ModelContract":
        """The contract of a network built for `variant`: names, shapes and constants from its tracking."""
        t = variant.tracking
        names = OUTPUT_NAMES[layout]
        # the opencv layout orders graph outputs by name (output1, output2, output3), as cv2.TrackerVit reads them
        order = sorted(OUTPUT_ROLES, key=lambda r: names[r]) if layout == "opencv" else list(OUTPUT_ROLES)
        out_shapes = t.output_shapes()
        ins = {role: {"name": role, "shape": shape} for role, shape in t.input_shapes().items()}
        outs = {
            role: {
                "name": names[role],
                "shape": out_shapes[role],
                "activation": OUTPUT_ACTIVATIONS[role],
                "index": order.index(role),
            }
            for role in order
        }
        return cls(
            variant=variant.name,
            format=fmt,
            layout=layout,
            opset=opset,
            precision=precision,
            inputs=ins,
            outputs=outs,
            channel_order="BGR" if layout == "opencv" else "RGB",
            mean=list(t.mean),
            std=list(t.std),
            template_size=t.template_size,
            search_size=t.search_size,
            template_factor=t.template_factor,
            search_factor=t.search_factor,
            feature_stride=t.feature_stride,
            decode={"window": t.window, "lost_threshold": t.lost_threshold, "min_box_size": t.min_box_size},
            **extra,
        )

    # --- serialisation -------------------------------------------------------------------------------------
    def to_dict(self) -> Dict[str, Any]:
        return asdict(self)

    def to_props(self) -> Dict[str, str]:
        return {KEY_PREFIX + k: json.dumps(v, sort_keys=True) for k, v in asdict(self).items()}

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, sort_keys=True)

    @classmethod
    def from_props(cls, props: Dict[str, str], source: str = "model") -> "ModelContract":
        ours = {k[len(KEY_PREFIX) :]: v for k, v in props.items() if k.startswith(KEY_PREFIX)}
        if not ours:
            raise MetadataError(
                f"{source}: no cgtrack metadata (keys '{KEY_PREFIX}*'); export it with cgtrack-export, which "
                f"embeds the tracking contract"
            )
        values = {}
        for k, raw in ours.items():
            try:
                values[k] = json.loads(raw, parse_constant=_refuse_constant)
            except (TypeError, ValueError) as e:
                raise MetadataError(
                    f"{source}: metadata field {KEY_PREFIX}{k}={raw!r:.80} is not valid JSON ({e})"
                ) from None
        return cls.from_dict(values, source)

    @classmethod
    def from_json(cls, text: str, source: str = "model") -> "ModelContract":
        try:
            values = json.loads(text, parse_constant=_refuse_constant)
        except ValueError as e:
            raise MetadataError(f"{source}: contract is not valid JSON ({e})") from None
        if not isinstance(values, dict):
            raise MetadataError(f"{source}: contract is not a JSON object")
        return cls.from_dict(values, source)

    @classmethod
    def from_dict(cls, values: Dict[str, Any], source: str = "model") -> "ModelContract":
        """A checked contract: every field present, typed and in range, shapes consistent with the sizes."""
        if "schema_version" in values and values["schema_version"] != SCHEMA_VERSION:
            raise MetadataError(
                f"{source}: metadata {KEY_PREFIX}schema_version={values['schema_version']!r}, this toolkit reads "
                f"version {SCHEMA_VERSION}; export the model again with this toolkit"
            )
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise MetadataError(f"{source}: metadata has unknown field(s) {', '.join(KEY_PREFIX + u for u in unknown)}")
        missing = [name for name in known if name not in values]
        if missing:
            raise MetadataError(f"{source}: metadata lacks field(s) {', '.join(KEY_PREFIX + m for m in missing)}")
        for name in known:
            _FIELD_CHECKS[name](values[name], _Reporter(source, name))
        contract = cls(**values)
        contract.check_consistent(source)
        return contract

    # --- checks ------------------------------------------------------------------------------------------
    def check_consistent(self, source: str = "model") -> None:
        """Check the contract against itself: shapes agree with sizes and stride, names with the layout."""
        bad = _Reporter(source, "")
        if self.search_size % self.feature_stride or self.template_size % self.feature_stride:
            bad.at("feature_stride", self.feature_stride, "must divide template_size and search_size")
        expect_in = {
            "template": [1, 3, self.template_size, self.template_size],
            "search": [1, 3, self.search_size, self.search_size],
        }
        for role, shape in expect_in.items():
            if list(self.inputs[role]["shape"]) != shape:
                bad.at(f"inputs.{role}.shape", self.inputs[role]["shape"], f"expected {shape} from the sizes")
        feat = self.search_size // self.feature_stride
        for role in OUTPUT_ROLES:
            shape = [1, OUTPUT_CHANNELS[role], feat, feat]
            if list(self.outputs[role]["shape"]) != shape:
                bad.at(f"outputs.{role}.shape", self.outputs[role]["shape"], f"expected {shape} from size/stride")
        names = [spec["name"] for spec in list(self.inputs.values()) + list(self.outputs.values())]
        if len(set(names)) != len(names):
            bad.at("outputs", self.output_names, "graph names must be distinct")
        if self.layout == "opencv":
            if self.output_names != OUTPUT_NAMES["opencv"]:
                bad.at("outputs", self.output_names, f"the opencv layout names them {OUTPUT_NAMES['opencv']}")
            if self.channel_order != "BGR":
                bad.at("channel_order", self.channel_order, "the opencv layout takes BGR crops")
        indices = sorted(spec["index"] for spec in self.outputs.values())
        if indices != list(range(len(OUTPUT_ROLES))):
            bad.at("outputs", {r: s["index"] for r, s in self.outputs.items()}, "indices must be 0, 1, 2")
        if (self.format == "onnx") != (self.opset is not None):
            bad.at(
                "opset",
                self.opset,
                "an ONNX file needs one" if self.opset is None else f"a {self.format} file has no opset",
            )

    def check_graph(self, graph_inputs: Dict[str, List], graph_outputs: Dict[str, List], source: str = "model") -> None:
        """Check the contract against the graph's own input/output names and shapes."""
        problems = []
        for kind, declared, actual in (("input", self.inputs, graph_inputs), ("output", self.outputs, graph_outputs)):
            for role, spec in declared.items():
                name = spec["name"]
                if name not in actual:
                    problems.append(
                        f"{kind} {role!r} is named {name!r} in the metadata but the graph has {sorted(actual)}"
                    )
                elif [int(d) if isinstance(d, int) else d for d in actual[name]] != list(spec["shape"]):
                    problems.append(
                        f"{kind} {name!r} has shape {list(actual[name])} in the graph but {list(spec['shape'])} "
                        f"in the metadata"
                    )
            extra = sorted(set(actual) - {spec["name"] for spec in declared.values()})
            if extra:
                problems.append(f"graph has {kind}(s) {extra} that the metadata does not describe")
        if problems:
            raise MetadataError(f"{source}: metadata contradicts the graph: " + "; ".join(problems))

    @property
    def input_names(self) -> Dict[str, str]:
        return {role: spec["name"] for role, spec in self.inputs.items()}

    @property
    def output_names(self) -> Dict[str, str]:
        return {role: spec["name"] for role, spec in self.outputs.items()}

    @property
    def output_order(self) -> List[str]:
        """Roles in the order of the graph's outputs."""
        return sorted(self.outputs, key=lambda role: self.outputs[role]["index"])

    def outputs_by_role(self, outputs) -> Dict[str, Any]:
        """The graph's outputs (a sequence in graph order) as {role: output}: the one place that maps them."""
        outputs = list(outputs)
        if len(outputs) != len(OUTPUT_ROLES):
            raise MetadataError(f"network returned {len(outputs)} outputs, the contract has {len(OUTPUT_ROLES)}")
        return dict(zip(self.output_order, outputs))

    @property
    def feat_size(self) -> int:
        return self.search_size // self.feature_stride

    @property
    def min_box_size(self) -> float:
        return float(self.decode["min_box_size"])

    @property
    def lost_threshold(self) -> float:
        return float(self.decode["lost_threshold"])


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not a finite number")


class _Reporter:
    """Raises the one-line MetadataError for a field (or a part of it)."""

    def __init__(self, source: str, name: str):
        self.source, self.name = source, name

    def at(self, name: str, value, why: str):
        raise MetadataError(f"{self.source}: metadata {KEY_PREFIX}{name}={_short(value)}: {why}")

    def __call__(self, value, why: str):
        self.at(self.name, value, why)


def _short(value) -> str:
    text = json.dumps(value, sort_keys=True) if not isinstance(value, str) else repr(value)
    return text if len(text) <= 120 else text[:117] + "..."


# --- field checks: one per field, each raising through the reporter -------------------------------------------
def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _one_of(options) -> Callable:
    def check(v, bad):
        if v not in options:
            bad(v, f"must be one of {', '.join(map(repr, options))}")

    return check


def _positive_int(v, bad):
    if not _is_int(v) or v <= 0:
        bad(v, "must be a positive integer")


def _positive_number(v, bad):
    if not _is_number(v) or v <= 0:
        bad(v, "must be a positive finite number")


def _three_numbers(positive: bool) -> Callable:
    def check(v, bad):
        if not (isinstance(v, list) and len(v) == 3 and all(_is_number(x) for x in v)):
            bad(v, "must be three finite numbers")
        if positive and any(x <= 0 for x in v):
            bad(v, "must be positive")

    return check


def _dict(v, bad):
    if not isinstance(v, dict):
        bad(v, "must be a JSON object")


def _string(v, bad):
    if not isinstance(v, str):
        bad(v, "must be a string")


def _opset(v, bad):
    if v is not None and (not _is_int(v) or not 7 <= v <= 30):
        bad(v, "must be an ONNX opset number (or null for a file without one)")


def _tensor_specs(roles, output: bool) -> Callable:
    def check(v, bad):
        if not isinstance(v, dict) or sorted(v) != sorted(roles):
            bad(v, f"must map exactly the roles {', '.join(roles)}")
        for role in roles:
            spec = v[role]
            where = f"{bad.name}.{role}"
            if not isinstance(spec, dict):
                bad.at(where, spec, "must be a JSON object with 'name' and 'shape'")
            keys = {"name", "shape", "activation", "index"} if output else {"name", "shape"}
            if set(spec) != keys:
                bad.at(where, spec, f"must have exactly the keys {', '.join(sorted(keys))}")
            if not isinstance(spec["name"], str) or not spec["name"]:
                bad.at(f"{where}.name", spec["name"], "must be a non-empty string")
            shape = spec["shape"]
            if not (isinstance(shape, list) and len(shape) == 4 and all(_is_int(d) and d > 0 for d in shape)):
                bad.at(f"{where}.shape", shape, "must be four positive integers")
            if output:
                if spec["activation"] != OUTPUT_ACTIVATIONS[role]:
                    bad.at(
                        f"{where}.activation",
                        spec["activation"],
                        f"the decode expects {OUTPUT_ACTIVATIONS[role]!r} for {role}",
                    )
                if not _is_int(spec["index"]):
                    bad.at(f"{where}.index", spec["index"], "must be an integer")

    return check


def _decode(v, bad):
    if not isinstance(v, dict) or set(v) != {"window", "lost_threshold", "min_box_size"}:
        bad(v, "must be an object with exactly window, lost_threshold, min_box_size")
    if v["window"] not in WINDOWS:
        bad.at("decode.window", v["window"], f"must be one of {', '.join(map(repr, WINDOWS))}")
    if not _is_number(v["lost_threshold"]) or not 0 <= v["lost_threshold"] <= 1:
        bad.at("decode.lost_threshold", v["lost_threshold"], "must be a number in [0, 1]")
    if not _is_number(v["min_box_size"]) or v["min_box_size"] < 1:
        bad.at("decode.min_box_size", v["min_box_size"], "must be a number >= 1 (pixels)")


def _variant(v, bad):
    if v not in VARIANTS:
        bad(v, f"unknown variant; this toolkit knows {', '.join(VARIANTS)}")


def _self_test(v, bad):
    if v is None:
        return
    problem = check_spec(v)
    if problem:
        bad(v, problem)


def _schema_version(v, bad):
    if v != SCHEMA_VERSION:
        bad(v, f"this toolkit reads version {SCHEMA_VERSION}")


_FIELD_CHECKS: Dict[str, Callable] = {
    "variant": _variant,
    "format": _one_of(FORMATS),
    "layout": _one_of(LAYOUTS),
    "opset": _opset,
    "precision": _one_of(PRECISIONS),
    "inputs": _tensor_specs(INPUT_NAMES, output=False),
    "outputs": _tensor_specs(OUTPUT_ROLES, output=True),
    "channel_order": _one_of(("RGB", "BGR")),
    "mean": _three_numbers(positive=False),
    "std": _three_numbers(positive=True),
    "template_size": _positive_int,
    "search_size": _positive_int,
    "template_factor": _positive_number,
    "search_factor": _positive_number,
    "feature_stride": _positive_int,
    "decode": _decode,
    "weights": _dict,
    "parity": _dict,
    "preprocessing_folded": _dict,
    "precision_details": _dict,
    "self_test": _self_test,
    "toolkit_version": _string,
    "schema_version": _schema_version,
}
assert set(_FIELD_CHECKS) == {f.name for f in fields(ModelContract)}, "every contract field needs its check"
