"""The one table of CGTrack variants, each with the tracking constants it was built for (docs/design.md).

Everything (model, exporter, runtime, CLIs, benchmarks, training, tests) reads these; nothing restates them.
A variant owns its crop sizes, normalisation and decode settings, so a variant at another resolution is one
row of VARIANTS. An exported file carries its variant's constants in its contract; the runtime reads them from
there, never from this table. Torch-free: the runtime imports it on devices without PyTorch.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Tuple

from .errors import InputError


@dataclass(frozen=True)
class Tracking:
    """Crop, normalisation and decode settings of the OSTrack/HiT tracking loop."""

    template_size: int = 128
    search_size: int = 256
    template_factor: float = 2.0
    search_factor: float = 4.0
    feature_stride: int = 16
    mean: Tuple[float, float, float] = (0.485, 0.456, 0.406)  # RGB, applied to pixel / 255
    std: Tuple[float, float, float] = (0.229, 0.224, 0.225)
    window: str = "hann"
    lost_threshold: float = 0.20
    min_box_size: float = 10.0  # smallest box side and clip margin in the image, pixels

    @property
    def feat_size(self) -> int:
        """Side of the search feature map (and of every output map)."""
        return self.search_size // self.feature_stride

    @property
    def template_feat_size(self) -> int:
        return self.template_size // self.feature_stride

    def input_shapes(self) -> Dict[str, List[int]]:
        return {
            "template": [1, 3, self.template_size, self.template_size],
            "search": [1, 3, self.search_size, self.search_size],
        }

    def output_shapes(self) -> Dict[str, List[int]]:
        n = self.feat_size
        return {role: [1, OUTPUT_CHANNELS[role], n, n] for role in OUTPUT_ROLES}


@dataclass(frozen=True)
class Variant:
    """Architecture settings of one CGTrack variant (LeViT backbone as adapted by HiT) and its tracking."""

    name: str
    levit: str
    embed_dim: Tuple[int, int, int]
    key_dim: int
    num_heads: Tuple[int, int, int]
    depth: Tuple[int, int, int]
    drop_path: float
    mlp_ratio: int = 2
    attn_ratio: int = 2
    hit_name: str = ""
    tracking: Tracking = field(default_factory=Tracking)


VARIANTS = {
    "t": Variant("t", "LeViT-128S", (128, 256, 384), 16, (4, 6, 8), (2, 3, 4), 0.0, hit_name="tiny"),
    "s": Variant("s", "LeViT-128", (128, 256, 384), 16, (4, 8, 12), (4, 4, 4), 0.0, hit_name="small"),
    "b": Variant("b", "LeViT-384", (384, 512, 768), 32, (6, 9, 12), (4, 4, 4), 0.1, hit_name="base"),
}


def get_variant(name: str) -> Variant:
    """Look a variant up by name (t, s, b; case-insensitive; 'cgtrack-t' also accepted)."""
    key = str(name).lower().removeprefix("cgtrack-").removeprefix("cgtrack_")
    if key not in VARIANTS:
        raise InputError(f"unknown variant {name!r}: choose one of {', '.join(VARIANTS)}")
    return VARIANTS[key]


# Input and output names of the exported graph. The OpenCV layout is what cv2.TrackerVit expects.
INPUT_NAMES = ("template", "search")
OUTPUT_ROLES = ("score", "offset", "size")
OUTPUT_NAMES = {
    "default": {"score": "score", "offset": "offset", "size": "size"},
    "opencv": {"score": "output1", "size": "output2", "offset": "output3"},
}
OUTPUT_CHANNELS = {"score": 1, "offset": 2, "size": 2}
OUTPUT_ACTIVATIONS = {"score": "sigmoid", "offset": "raw", "size": "sigmoid"}
