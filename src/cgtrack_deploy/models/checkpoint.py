"""Checkpoint loading and saving: this project's format, HiT checkpoints, plain state dicts (.pth/.safetensors).

Loading never runs code: pickles go through `torch.load(weights_only=True)`, which refuses anything but tensors
and plain containers.
"""

from __future__ import annotations

import os
import pickle
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Dict, List, Tuple

import torch

from cgtrack_deploy.atomic import atomic_output, write_failed
from cgtrack_deploy.errors import CheckpointError
from cgtrack_deploy.metadata import file_sha256

if TYPE_CHECKING:
    from .cgtrack import CGTrack

FORMAT = "cgtrack-deploy"
FORMAT_VERSION = 1
BACKBONE_PREFIX = "backbone."
SHOW = 5  # how many keys an error or warning names before "... and N more"


class CheckpointKeysWarning(UserWarning):
    """A checkpoint left some model weights uninitialised or carried weights the model does not use."""


@dataclass
class LoadReport:
    path: str
    kind: str  # "cgtrack-deploy", "hit" or "state-dict"
    sha256: str
    loaded: List[str] = field(default_factory=list)
    missing: List[str] = field(default_factory=list)  # model weights the checkpoint did not provide
    unexpected: List[str] = field(default_factory=list)  # checkpoint weights the model does not have

    def summary(self) -> str:
        return (
            f"{self.path} ({self.kind}): loaded {len(self.loaded)} tensors, {len(self.missing)} not "
            f"initialised, {len(self.unexpected)} unused"
        )


def _names(keys, what: str) -> str:
    keys = list(keys)
    more = f" ... and {len(keys) - SHOW} more" if len(keys) > SHOW else ""
    return f"{what}: {', '.join(keys[:SHOW])}{more}"


def unpickling_refusal(path, error: Exception) -> str:
    """What torch.load(weights_only=True) refused, in one line.

    torch words it differently by case: "Unsupported global: GLOBAL io.open was not an allowed global" for an
    object it does not allowlist, "unsupported GLOBAL posix.system whose module posix is blocked" for a
    blocked module, "Unsupported operand 149" for a pickle instruction its loader does not take (damaged data,
    or a pickle not written by torch.save). Nothing in the file has been run in any of them.
    """
    text = str(error)
    named = re.search(r"GLOBAL\s+([\w.]+)", text)
    if named:
        return (
            f"checkpoint {path}: refused: it references the Python object {named.group(1)}, which the safe "
            f"loader does not allow because loading it could run code (nothing in it was run); only tensors "
            f"and plain containers are loaded"
        )
    operand = re.search(r"[Uu]nsupported operand (\d+)", text)
    said = re.search(r"WeightsUnpickler error:\s*([^\n]+)", text)
    detail = (
        f"pickle instruction {operand.group(1)}"
        if operand
        else f"'{said.group(1).strip()[:120]}'"
        if said
        else "a part it cannot read"
    )
    return (
        f"checkpoint {path}: not a readable PyTorch checkpoint: the safe loader stops at {detail} (a damaged "
        f"file, or a pickle not written by torch.save); nothing in it was run"
    )


def read_checkpoint(path: str) -> Tuple[Dict[str, torch.Tensor], dict, str]:
    """(state dict, the rest of the file's top-level dict, kind). Never unpickles code."""
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    if p.suffix == ".safetensors":
        from safetensors.torch import load_file

        try:
            return load_file(str(p)), {}, "state-dict"
        except Exception as e:  # safetensors raises its own SafetensorError for any malformed file
            raise CheckpointError(f"checkpoint {path}: not a readable safetensors file ({e})") from None
    try:
        obj = torch.load(str(p), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise CheckpointError(unpickling_refusal(path, e)) from None
    except Exception as e:  # torch.load raises many types on corrupt files (RuntimeError, EOFError, IndexError...)
        raise CheckpointError(
            f"checkpoint {path}: not a readable PyTorch checkpoint "
            f"({str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__})"
        ) from None
    if not isinstance(obj, dict):
        raise CheckpointError(f"checkpoint {path}: holds a {type(obj).__name__}, expected a dict of tensors")
    if obj.get("format") == FORMAT:
        for key in ("model", "config"):
            if key in obj and not isinstance(obj[key], dict):
                raise CheckpointError(
                    f"checkpoint {path}: entry {key!r} is a {type(obj[key]).__name__}, expected a dict"
                )
        return obj.get("model", {}), obj, FORMAT
    if "net" in obj and isinstance(obj["net"], dict):
        return obj["net"], obj, "hit"
    for key in ("model", "state_dict"):
        if key in obj and isinstance(obj[key], dict):
            return obj[key], obj, "state-dict"
    return obj, {}, "state-dict"


def _clean(state: dict, path: str) -> Dict[str, torch.Tensor]:
    tensors = {}
    for k, v in state.items():
        if not isinstance(v, torch.Tensor):
            raise CheckpointError(f"checkpoint {path}: entry {k!r} is a {type(v).__name__}, not a tensor")
        tensors[k[len("module.") :] if k.startswith("module.") else k] = v
    return tensors


def load_checkpoint(model: CGTrack, path: str) -> LoadReport:
    """Load weights into `model` in place; raise CheckpointError on a variant or shape mismatch."""
    path = str(path)
    state, meta, kind = read_checkpoint(path)
    state = _clean(state, path)
    config = getattr(model, "config", {})
    if kind == FORMAT and meta.get("config") and config and meta["config"] != config:
        diff = {k: (meta["config"].get(k), v) for k, v in config.items() if meta["config"].get(k) != v}
        field_name, (theirs, ours) = next(iter(diff.items()))
        raise CheckpointError(
            f"checkpoint {path}: {field_name}={theirs!r} in the checkpoint but the model has {field_name}={ours!r}"
        )
    # The model's own buffers that are derived (bias index maps) are accepted but never required.
    own = model.state_dict()
    derived = {k for k in own if k.endswith("attention_bias_idxs") or k.endswith("num_batches_tracked")}
    mismatched = [
        (k, tuple(v.shape), tuple(own[k].shape))
        for k, v in state.items()
        if k in own and tuple(v.shape) != tuple(own[k].shape)
    ]
    if mismatched:
        shown = "; ".join(
            f"{k} is {'x'.join(map(str, a)) or 'scalar'} in the checkpoint, "
            f"{'x'.join(map(str, b)) or 'scalar'} in the model"
            for k, a, b in mismatched[:SHOW]
        )
        more = f" (and {len(mismatched) - SHOW} more)" if len(mismatched) > SHOW else ""
        variant = getattr(getattr(model, "variant", None), "name", "?").upper()
        raise CheckpointError(
            f"checkpoint {path} does not fit CGTrack-{variant}: {shown}{more}; is it a checkpoint of another variant?"
        )
    report = LoadReport(path=path, kind=kind, sha256=file_sha256(path))
    report.loaded = [k for k in state if k in own]
    report.unexpected = [k for k in state if k not in own]
    report.missing = [k for k in own if k not in state and k not in derived]
    if not report.loaded:
        raise CheckpointError(
            f"checkpoint {path}: none of its {len(state)} tensors match the model's names "
            f"(first: {', '.join(list(state)[:3]) or 'none'})"
        )
    non_finite = [k for k in report.loaded if state[k].is_floating_point() and not torch.isfinite(state[k]).all()]
    if non_finite:
        first = state[non_finite[0]]
        raise CheckpointError(
            f"checkpoint {path}: {len(non_finite)} tensor(s) hold NaN or infinite values, so the "
            f"model would output NaN ({non_finite[0]}: {int((~torch.isfinite(first)).sum())} of "
            f"{first.numel()}); " + _names(non_finite, "tensors")
        )
    if kind == "hit":
        lost = [k for k in report.missing if k.startswith(BACKBONE_PREFIX)]
        if lost:
            raise CheckpointError(
                f"checkpoint {path}: HiT checkpoint lacks backbone weights; " + _names(lost, "missing")
            )
    if kind == FORMAT and (report.missing or report.unexpected):
        raise CheckpointError(
            f"checkpoint {path}: does not match the model; "
            + "; ".join(
                _names(keys, what)
                for keys, what in ((report.missing, "missing"), (report.unexpected, "unexpected"))
                if keys
            )
        )
    model.load_state_dict({k: state[k] for k in report.loaded}, strict=False)
    if report.missing or report.unexpected:
        parts = [
            _names(keys, what)
            for keys, what in (
                (report.missing, "not initialised by the checkpoint (random)"),
                (report.unexpected, "unused checkpoint weights"),
            )
            if keys
        ]
        warnings.warn(f"checkpoint {path} ({kind}): " + "; ".join(parts), CheckpointKeysWarning, stacklevel=2)
    model.weights_info = {
        "source": os.path.abspath(path),
        "sha256": report.sha256,
        "kind": kind,
        "not_initialised": len(report.missing),
        "unused": len(report.unexpected),
    }
    return report


def save_checkpoint(model: CGTrack, path: str, **extra) -> str:
    """Write this project's checkpoint format atomically; `extra` entries (e.g. optimiser state) ride along."""
    path = str(path)
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": dict(model.config),
        "model": model.state_dict(),
        **extra,
    }
    save_torch_atomic(payload, path)
    return path


def save_torch_atomic(payload: dict, path: str) -> None:
    """torch.save `payload` to `path` atomically; a failed write (a full disk) is a one-line OutputPathError."""
    with atomic_output(path, suffix=".pth") as tmp:
        try:
            torch.save(payload, tmp)
        except RuntimeError as e:  # torch reports a failed write as a RuntimeError
            raise write_failed(path, OSError(str(e).strip().splitlines()[-1] if str(e).strip() else "")) from None
