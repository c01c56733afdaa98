"""Make a fused CGTrack exact on the input OpenCV's cv2.TrackerVit feeds it (docs/design.md, OpenCV).

TrackerVit crops BGR frames and normalises them without swapping channels, applying the RGB-ordered ImageNet
mean/std position-wise: input channel j (B, G, R) holds x_j = (p_j/255 - mean[j]) / std[j] with p_0 = blue. The
network wants y_c = (q_c/255 - mean[c]) / std[c] with q_0 = red = p_2, so with j = 2 - c:

    y_c = (std[j] / std[c]) * (x_j + (mean[j] - mean[c]) / std[j])

- the permutation j = 2 - c and the scale std[j]/std[c] go into the first conv's weights (free);
- the offset cannot go into that conv's bias: the conv zero-pads, and at border taps the padded zeros would
  wrongly receive the offset too. So one constant Add on each input does it before the conv, which then pads
  the corrected values exactly as the RGB network pads its own.
"""

from __future__ import annotations

import copy
from typing import Sequence, Tuple

import numpy as np
import torch
from torch import nn


def bgr_fold_constants(mean: Sequence[float], std: Sequence[float]) -> Tuple[np.ndarray, np.ndarray]:
    """(per-input-channel offset added to OpenCV's x_j, per-input-channel weight scale std[j]/std[2-j])."""
    means = np.asarray(mean, dtype=np.float64)
    stds = np.asarray(std, dtype=np.float64)
    j = np.arange(3)
    c = 2 - j
    offset = (means[j] - means[c]) / stds[j]
    scale = stds[j] / stds[c]
    return offset, scale


def opencv_input_from_rgb(rgb_normalised: np.ndarray, mean: Sequence[float], std: Sequence[float]) -> np.ndarray:
    """The tensor TrackerVit would feed for the same pixels as an RGB ImageNet-normalised 1x3xHxW tensor.

    Used by validation to build matching inputs independently of the weight fold.
    """
    means = np.asarray(mean, dtype=np.float64).reshape(1, 3, 1, 1)
    stds = np.asarray(std, dtype=np.float64).reshape(1, 3, 1, 1)
    pixels_rgb = rgb_normalised.astype(np.float64) * stds + means  # pixel / 255, RGB
    pixels_bgr = pixels_rgb[:, ::-1]
    return ((pixels_bgr - means) / stds).astype(np.float32)


def find_input_conv(model: nn.Module) -> Tuple[str, nn.Conv2d]:
    """The single Conv2d that reads the 3-channel images (the first patch-embedding conv)."""
    found = [(name, m) for name, m in model.named_modules() if isinstance(m, nn.Conv2d) and m.in_channels == 3]
    if len(found) != 1:
        raise RuntimeError(
            f"expected exactly one 3-channel input conv to fold the BGR swap into, found {[n for n, _ in found]}"
        )
    return found[0]


class OpenCVInput(nn.Module):
    """Wraps a fused model so it takes TrackerVit's BGR-normalised crops; adds one constant per channel."""

    def __init__(self, fused: nn.Module, mean: Sequence[float], std: Sequence[float]):
        super().__init__()
        self.net = copy.deepcopy(fused)
        offset, scale = bgr_fold_constants(mean, std)
        _, conv = find_input_conv(self.net)
        with torch.no_grad():
            w = conv.weight.detach().clone()  # [out, in=RGB, k, k]
            perm = [2, 1, 0]  # new input channel j reads old channel 2 - j
            scaled = w[:, perm] * torch.tensor(scale, dtype=w.dtype).reshape(1, 3, 1, 1)
            conv.weight.copy_(scaled)
        self.register_buffer("input_offset", torch.tensor(offset, dtype=torch.float32).reshape(1, 3, 1, 1))

    def forward(self, template, search):
        return self.net(template + self.input_offset, search + self.input_offset)
