"""Parity of a backend against PyTorch eager over the same K inputs: max abs and relative error per output,
agreement of the score argmax (raw and Hann-windowed, the cell the tracker picks), and the largest decoded-box
difference in search-crop pixels."""

from __future__ import annotations

import numpy as np

from cgtrack_deploy import processing
from cgtrack_deploy.config import OUTPUT_ROLES
from cgtrack_deploy.errors import InputError


def compare_outputs(reference: dict, candidate: dict, search_size: int) -> dict:
    """Both dicts: role -> K x C x N x N arrays from the same K inputs, in the same order; `search_size` is the
    contract's search crop side (decoded boxes are fractions of it)."""
    k = reference["score"].shape[0]
    for role in OUTPUT_ROLES:
        if candidate[role].shape != reference[role].shape:
            raise InputError(
                f"parity: output {role!r} has shape {candidate[role].shape}, the reference has {reference[role].shape}"
            )
    window = processing.hann_window(reference["score"].shape[-1])
    max_abs = {
        role: float(np.max(np.abs(candidate[role].astype(np.float64) - reference[role]))) for role in OUTPUT_ROLES
    }
    # random-init weights can blow activations up on some crops; errors then scale with the outputs
    ref_max = {role: float(np.max(np.abs(reference[role]))) for role in OUTPUT_ROLES}
    raw_agree = windowed_agree = 0
    box_diff, min_gap = 0.0, float("inf")
    for i in range(k):
        ref, cand = ({r: d[r][i : i + 1] for r in OUTPUT_ROLES} for d in (reference, candidate))
        raw_agree += int(np.argmax(ref["score"]) == np.argmax(cand["score"]))
        ref_windowed = (ref["score"] * window).ravel()
        windowed_agree += int(np.argmax(ref_windowed) == np.argmax((cand["score"] * window).ravel()))
        top2 = np.partition(ref_windowed, -2)[-2:]
        min_gap = min(min_gap, float(top2[1] - top2[0]))
        ref_box, _ = processing.decode(ref["score"], ref["offset"], ref["size"], window)
        cand_box, _ = processing.decode(cand["score"], cand["offset"], cand["size"], window)
        box_diff = max(box_diff, float(np.max(np.abs(np.subtract(ref_box, cand_box)))))
    return {
        "inputs": k,
        "max_abs": max_abs,
        "reference_max_abs": ref_max,
        "max_rel": {role: max_abs[role] / ref_max[role] if ref_max[role] else 0.0 for role in OUTPUT_ROLES},
        "argmax_agreement": raw_agree / k,
        "windowed_argmax_agreement": windowed_agree / k,
        "max_box_diff_px": box_diff * search_size,
        # how close the reference's best two cells are: a tiny gap makes argmax flips harmless noise
        "reference_min_top2_gap": min_gap,
    }
