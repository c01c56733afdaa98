"""Export-time validation: the exported file against the unfused PyTorch model (optimum-style).

Checks, in order: output names, output shapes, then values on several inputs (seeded random tensors and
image-like crops): per output max abs and max relative error, whether the (Hann-windowed) argmax cell agrees,
and the decoded-box difference. Every failed check is collected, with its numbers, into one ValidationError.

Near ties. Random-weight score maps are flat (top-2 gap ~1e-4), so an in-tolerance error can legitimately move
the argmax to another cell; that says nothing about the export. Policy:
- the box check decodes both sides at the *reference's* argmax cell (same cell, so it measures offset/size
  errors, in search-crop pixels);
- an argmax disagreement is reported always, but fails only if the reference's top-2 gap (windowed) exceeds
  2 * atol: a flip between cells i and j needs gap <= e_j - e_i, so a flip with a gap beyond 2 * atol cannot
  come from errors within tolerance.
"""

from __future__ import annotations

import copy
import functools
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np
import torch

from cgtrack_deploy import processing, synthetic
from cgtrack_deploy.config import Tracking
from cgtrack_deploy.metadata import ModelContract
from cgtrack_deploy.runtimes.base import Network

from .opencv import opencv_input_from_rgb
from .torch_network import PyTorchNetwork


@dataclass
class Sample:
    name: str
    template: np.ndarray  # 1x3xHxW float32, RGB ImageNet-normalised (what the PyTorch model takes)
    search: np.ndarray  # 1x3xHxW


# --- inputs ---------------------------------------------------------------------------------------------------
def random_samples(n: int, seed: int, tracking: Tracking = Tracking()) -> List[Sample]:
    rng = np.random.default_rng(seed)
    t, s = tracking.template_size, tracking.search_size
    return [
        Sample(
            f"randn#{i}",
            rng.standard_normal((1, 3, t, t), dtype=np.float32),
            rng.standard_normal((1, 3, s, s), dtype=np.float32),
        )
        for i in range(n)
    ]


def image_samples(n: int, seed: int, tracking: Tracking = Tracking()) -> List[Sample]:
    """Template and (shifted) search crops cut from synthetic frames as the tracker would cut them."""
    rng = np.random.default_rng(seed)
    frames, boxes = synthetic.make_clip(max(n, 2), seed=seed)
    boxes = np.asarray(boxes, dtype=np.float64)

    def normalise(crop_bgr):
        return processing.normalize(crop_bgr, tracking.mean, tracking.std, "BGR", "RGB")

    template, _ = processing.sample_target(frames[0], boxes[0], tracking.template_factor, tracking.template_size)
    samples = []
    for i in range(n):
        frame, box = frames[i % len(frames)], boxes[i % len(boxes)]
        jitter = box.copy()
        jitter[:2] += rng.uniform(-0.3, 0.3, 2) * box[2:]
        search, _ = processing.sample_target(frame, jitter, tracking.search_factor, tracking.search_size)
        samples.append(Sample(f"synthetic-crop#{i}", normalise(template), normalise(search)))
    return samples


def default_samples(
    tracking: Tracking = Tracking(), seed: int = 0, n_random: int = 3, n_images: int = 2
) -> List[Sample]:
    return random_samples(n_random, seed, tracking) + image_samples(n_images, seed, tracking)


def layout_inputs(sample: Sample, contract: ModelContract):
    """The network's (template, search) for a sample: RGB as is, or what cv2.TrackerVit feeds for the same
    pixels."""
    if contract.channel_order == "BGR":
        return (
            opencv_input_from_rgb(sample.template, contract.mean, contract.std),
            opencv_input_from_rgb(sample.search, contract.mean, contract.std),
        )
    return sample.template, sample.search


# --- reference ---------------------------------------------------------------------------------------------------
def reference_outputs(model: torch.nn.Module, sample: Sample, dtype=torch.float32) -> Dict[str, np.ndarray]:
    """The PyTorch model's outputs by role; `dtype` float64 needs a float64 model (float64_copy)."""
    cast = np.float64 if dtype == torch.float64 else np.float32
    return PyTorchNetwork.from_model(model)(sample.template.astype(cast), sample.search.astype(cast))


def float64_copy(model: torch.nn.Module) -> Optional[torch.nn.Module]:
    """The reference in float64, to measure PyTorch's own float32 rounding (None if the model cannot)."""
    try:
        return copy.deepcopy(model).double().eval()
    except Exception:  # a model holding non-buffer tensors may refuse; the noise floor is then not reported
        return None


def noise_floor(
    ref: Dict[str, np.ndarray], get_model64: Callable[[], Optional[torch.nn.Module]], sample: Sample
) -> Optional[float]:
    """Max abs difference of the float32 reference from the float64 one, over all outputs."""
    model64 = get_model64()
    if model64 is None:
        return None
    try:
        exact = reference_outputs(model64, sample, torch.float64)
    except Exception:
        return None
    return max(float(np.abs(ref[r].astype(np.float64) - exact[r]).max()) for r in ref)


# --- comparison -------------------------------------------------------------------------------------------------
@dataclass
class Parity:
    rows: List[dict] = field(default_factory=list)  # one per sample
    failures: List[str] = field(default_factory=list)
    atol: float = 1e-4
    box_tol_px: float = 0.01

    def summary(self) -> dict:
        """The figures stored in the model's metadata."""
        if not self.rows:
            return {"checked": False}
        out = {
            "checked": True,
            "n_inputs": len(self.rows),
            "atol": self.atol,
            "box_tol_px": self.box_tol_px,
            "reference": "unfused PyTorch model, float32, CPU",
            "inputs": [r["sample"] for r in self.rows],
            "passed": not self.failures,
        }
        for role in ("score", "offset", "size"):
            out[f"{role}_max_abs"] = max(r[role]["max_abs"] for r in self.rows)
            out[f"{role}_max_rel"] = max(r[role]["max_rel"] for r in self.rows)
        out["argmax_agree"] = sum(r["argmax_agree"] for r in self.rows)
        out["box_px_max"] = max(r["box_px"] for r in self.rows)
        out["min_top2_gap"] = min(r["top2_gap"] for r in self.rows)
        noise = [r.get("torch_fp32_noise") for r in self.rows]
        measured = [n for n in noise if n is not None]
        out["torch_fp32_noise_max"] = max(measured) if len(measured) == len(noise) else None
        out["input_sensitivity"] = self.input_sensitivity()
        return out

    def input_sensitivity(self) -> float:
        """How much the reference's score map differs between inputs (0: the model ignores its input)."""
        maps = [r["_ref_score"] for r in self.rows if "_ref_score" in r]
        return max((float(np.abs(m - maps[0]).max()) for m in maps[1:]), default=0.0)


def _errors(got: np.ndarray, ref: np.ndarray) -> dict:
    diff = np.abs(got.astype(np.float64) - ref.astype(np.float64))
    scale = float(np.abs(ref).max())
    return {"max_abs": float(diff.max()), "max_rel": float(diff.max() / scale) if scale > 0 else float(diff.max())}


def compare_sample(
    name: str, ref: Dict[str, np.ndarray], got: Dict[str, np.ndarray], atol: float, box_tol_px: float, search_size: int
) -> Tuple[dict, List[str]]:
    failures: List[str] = []
    row: Dict[str, Any] = {"sample": name, "_ref_score": ref["score"]}
    for role in ("score", "offset", "size"):
        row[role] = _errors(got[role], ref[role])
        if not row[role]["max_abs"] <= atol:  # written so that NaN fails too
            failures.append(f"{name}: {role} max abs error {row[role]['max_abs']:.3g} > atol {atol:g}")
    n = ref["score"].shape[-1]
    window = processing.hann_window(n)
    ref_w = (ref["score"].reshape(n, n) * window).ravel()
    got_w = (got["score"].reshape(n, n) * window).ravel()
    top = np.sort(ref_w)[::-1]
    row["top2_gap"] = float(top[0] - top[1])
    row["argmax_agree"] = bool(np.argmax(ref_w) == np.argmax(got_w))
    if not row["argmax_agree"] and row["top2_gap"] > 2 * atol:
        failures.append(
            f"{name}: argmax cell {int(np.argmax(got_w))} != reference {int(np.argmax(ref_w))} with a "
            f"top-2 gap of {row['top2_gap']:.3g} > 2*atol (not a near-tie)"
        )
    # decode both at the reference's cell: same score map -> same cell; differences come from offset/size
    box_ref, _ = processing.decode(ref["score"], ref["offset"], ref["size"], window)
    box_got, _ = processing.decode(ref["score"], got["offset"], got["size"], window)
    own_got, _ = processing.decode(got["score"], got["offset"], got["size"], window)
    crop_px = float(search_size)
    row["box_px"] = float(np.max(np.abs(np.subtract(box_got, box_ref)))) * crop_px
    row["box_px_own_cell"] = float(np.max(np.abs(np.subtract(own_got, box_ref)))) * crop_px
    if not row["box_px"] <= box_tol_px:
        failures.append(f"{name}: decoded box differs by {row['box_px']:.3g} px (search crop) > {box_tol_px:g} px")
    return row, failures


def validate(
    reference: torch.nn.Module, network: Network, samples: List[Sample], atol: float = 1e-4, box_tol_px: float = 0.01
) -> Parity:
    """Values of `network` (an exported file, loaded) against the unfused PyTorch `reference` on `samples`.

    Names, shapes and types were checked when the file was loaded (the runtime refuses a graph that
    contradicts its contract); this compares values, collecting every failure with its numbers.
    """
    parity = Parity(atol=atol, box_tol_px=box_tol_px)
    contract = network.contract
    model64 = functools.cache(lambda: float64_copy(reference))  # built only if a check fails
    for sample in samples:
        ref = reference_outputs(reference, sample)
        got = network(*layout_inputs(sample, contract))
        shape_bad = [
            f"{role} {list(got[role].shape)} != {list(ref[role].shape)}"
            for role in ref
            if got[role].shape != ref[role].shape
        ]
        if shape_bad:
            parity.failures.append(f"{sample.name}: output shapes differ from PyTorch: {'; '.join(shape_bad)}")
            break
        row, failures = compare_sample(sample.name, ref, got, atol, box_tol_px, contract.search_size)
        # float64 forwards can be slow on CPU (no oneDNN kernels): measured only for the first input that failed
        explain = failures and all(r.get("torch_fp32_noise") is None for r in parity.rows)
        row["torch_fp32_noise"] = noise = noise_floor(ref, model64, sample) if explain else None
        if noise is not None:  # say how much of an error PyTorch's own float32 rounding already explains
            failures = [f"{f} (PyTorch float32 vs float64 here: {noise:.2g})" for f in failures]
        parity.rows.append(row)
        parity.failures += failures
    return parity


def format_table(parity: Parity) -> str:
    head = (
        f"{'input':<18} {'score abs':>10} {'offset abs':>10} {'size abs':>10} {'max rel':>9} "
        f"{'argmax':>8} {'top2 gap':>9} {'box px':>9} {'torch fp32':>10}"
    )
    lines = [head, "-" * len(head)]
    for r in parity.rows:
        rel = max(r[k]["max_rel"] for k in ("score", "offset", "size"))
        arg = "agree" if r["argmax_agree"] else ("tie-flip" if r["top2_gap"] <= 2 * parity.atol else "FLIP")
        lines.append(
            f"{r['sample']:<18} {r['score']['max_abs']:>10.2e} {r['offset']['max_abs']:>10.2e} "
            f"{r['size']['max_abs']:>10.2e} {rel:>9.2e} {arg:>8} {r['top2_gap']:>9.2e} {r['box_px']:>9.2e} "
            f"{_maybe(r.get('torch_fp32_noise')):>10}"
        )
    lines.append(
        f"tolerances: atol {parity.atol:g} per output; box {parity.box_tol_px:g} px in the 256 px search "
        f"crop, decoded at the reference's argmax cell; max rel = max abs / max |reference|; torch fp32 = "
        f"the float32 reference's own max abs error vs float64, measured only for the first failing input"
    )
    sensitivity = parity.input_sensitivity()
    if len(parity.rows) > 1 and sensitivity < 10 * parity.atol:
        lines.append(
            f"WARNING: the reference's score map changes by only {sensitivity:.2g} between inputs: the "
            f"outputs hardly depend on the input, so this check sees little of the input path"
        )
    return "\n".join(lines)


def _maybe(value) -> str:
    return "-" if value is None else f"{value:.2e}"
