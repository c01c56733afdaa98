"""Shared fixtures. Keep each fixture small and documented; expensive ones are session-scoped.

Tests state what they need. A module that needs torch or the export extra's ONNX tools (onnx, onnxsim, onnxscript)
sets `pytestmark = pytest.mark.torch` and calls `pytest.importorskip` before the imports that need them; a single
test does the same with a decorator and an importorskip in its body; a fixture below that needs them calls
importorskip and is listed in TORCH_FIXTURES, which marks every test using it. `-m "not torch"` runs the rest, and
where a package is missing the tests needing it are skipped. tests/test_collection.py checks that nothing needs
them without saying so.
"""

from __future__ import annotations

import pytest

TORCH_FIXTURES = frozenset({"red_onnx", "random_t_model", "exported_t_onnx", "sane_t_model", "exported_sane_t"})


def pytest_collection_modifyitems(config, items):
    for item in items:
        if TORCH_FIXTURES.intersection(item.fixturenames):  # the fixtures it requests, directly or through others
            item.add_marker(pytest.mark.torch)


@pytest.fixture(scope="session")
def red_onnx(tmp_path_factory):
    """Path of the hand-built red-blob detector ONNX (tests/helpers/red_model.py), default layout, RGB input."""
    pytest.importorskip("onnx")
    from helpers.red_model import build_red_detector

    path = tmp_path_factory.mktemp("red_model") / "red_detector.onnx"
    build_red_detector(path)
    return path


@pytest.fixture(scope="session")
def red_clip():
    """A 100-frame 240x320 synthetic clip with a pure-red target: (frames BGR, gt Nx4 xywh)."""
    from cgtrack_deploy.synthetic import make_clip

    return make_clip(100, seed=7, size=(240, 320), target="red", scale_range=(0.7, 1.5))


@pytest.fixture(scope="session")
def random_t_model():
    """CGTrack-T (PyTorch, eval) with seeded random weights (seed 0) whose head is rescaled
    (cgtrack_deploy.models.calibrate, calibrate_head_for_tracking) so that its boxes move and resize like a trained
    tracker's over real-looking crops."""
    pytest.importorskip("torch")
    from cgtrack_deploy.models import build_cgtrack
    from cgtrack_deploy.models.calibrate import calibrate_head_for_tracking

    return calibrate_head_for_tracking(build_cgtrack("t", seed=0, quiet=True))


@pytest.fixture(scope="session")
def exported_t_onnx(tmp_path_factory, random_t_model):
    """(onnx path, PyTorch reference model): `random_t_model` exported once per session with the project's
    exporter (default layout, opset 17). The exporter's own tensor validation is off: its 1e-4 atol on raw
    offsets is tighter than fused-vs-unfused float32 rounding on this model (1.7e-4 seen); tests using this
    fixture measure parity themselves."""
    pytest.importorskip("onnx")
    from cgtrack_deploy.export import export_model

    path = tmp_path_factory.mktemp("exported_t") / "cgtrack_t.onnx"
    export_model(random_t_model, path, fmt="onnx", opset=17, layout="default", validate=False)
    return path, random_t_model


@pytest.fixture(scope="session")
def sane_t_model():
    """CGTrack-T with build_cgtrack's seeded random weights (seed 0; variance-preserving init, open EG gates,
    BatchNorm statistics calibrated on synthetic crops and white noise): outputs depend on the input and stay
    O(1). Unfused, eval."""
    pytest.importorskip("torch")
    from cgtrack_deploy.models import build_cgtrack

    return build_cgtrack("t", seed=0, quiet=True)


@pytest.fixture(scope="session")
def exported_sane_t(tmp_path_factory, sane_t_model):
    """(onnx path, export report) of sane_t_model: default layout, opset 17, simplified, validated."""
    pytest.importorskip("onnx")
    from cgtrack_deploy.export import export_model

    path = tmp_path_factory.mktemp("exported_sane_t") / "cgtrack_t.onnx"
    report = export_model(sane_t_model, path, fmt="onnx", opset=17, layout="default")
    return path, report
