"""A variant is one row of the table: a CGTrack at OSTrack's 384 px search resolution needs nothing but a new
row (model, export, contract, validation and tracker all read the row's tracking constants)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

pytestmark = pytest.mark.torch
pytest.importorskip("torch")

from cgtrack_deploy.config import VARIANTS, Tracking

WIDE = Tracking(template_size=192, search_size=384)


@pytest.fixture
def wide_row(monkeypatch):
    row = replace(VARIANTS["t"], name="t384", tracking=WIDE)
    monkeypatch.setitem(VARIANTS, "t384", row)
    return row


@pytest.mark.slow
def test_a_384_px_variant_exports_validates_and_tracks(wide_row, tmp_path):
    from cgtrack_deploy.export import export_model
    from cgtrack_deploy.models import build_cgtrack
    from cgtrack_deploy.synthetic import make_clip
    from cgtrack_deploy.tracker import Tracker

    model = build_cgtrack("t384", quiet=True)
    assert model.backbone.body.search_res == [24, 12, 6]
    path = tmp_path / "t384.onnx"
    report = export_model(model, path)  # validated against the unfused model at 384 px
    contract = report["contract"]
    assert contract.variant == "t384" and contract.search_size == 384 and contract.template_size == 192
    assert contract.outputs["score"]["shape"] == [1, 1, 24, 24] and contract.parity["passed"]

    tracker = Tracker.from_file(path, threads=1)  # the self-test runs at 384 px too
    frames, gt = make_clip(4, seed=2)
    tracker.initialize(frames[0], gt[0])
    box, score = tracker.track(frames[1])
    assert tracker._search.shape == (1, 3, 384, 384) and np.isfinite(box).all() and 0 < score < 1
