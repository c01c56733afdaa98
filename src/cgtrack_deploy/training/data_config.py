"""Which datasets a run trains on, as plain data (stored in the checkpoint so --resume rebuilds the same stream)."""

from __future__ import annotations

from typing import Any, Dict, List

from cgtrack_deploy.errors import DatasetError

from . import datasets
from .sampler import Source
from .synthetic_source import synthetic_sequences

KINDS = ("got10k", "lasot", "trackingnet", "coco", "synthetic")


def build_sources(specs: List[Dict[str, Any]]) -> List[Source]:
    """specs: [{"kind": "got10k", "root": ..., "weight": 1.0}, {"kind": "coco", "images": ..., "annotations": ...},
    {"kind": "synthetic", "clips": 200, "frames": 60, "seed": 0}, ...]."""
    sources = []
    for spec in specs:
        kind = spec.get("kind")
        weight = float(spec.get("weight", 1.0))
        if kind == "got10k":
            sequences = datasets.got10k(str(spec["root"]), str(spec.get("split", "train")))
        elif kind == "lasot":
            sequences = datasets.lasot(str(spec["root"]), spec.get("classes"))
        elif kind == "trackingnet":
            sequences = datasets.trackingnet(str(spec["root"]), spec.get("chunks"))
        elif kind == "coco":
            sequences = datasets.coco(str(spec["images"]), str(spec["annotations"]))
        elif kind == "synthetic":
            sequences = synthetic_sequences(
                int(spec.get("clips", 100)), int(spec.get("frames", 60)), int(spec.get("seed", 0))
            )
        else:
            raise DatasetError(f"dataset kind {kind!r}: choose one of {', '.join(KINDS)}")
        sources.append(Source(str(kind), sequences, weight))
    return sources
