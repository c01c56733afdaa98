"""Shared fixtures, and the `torch` marker. Keep each fixture small and documented; expensive ones are
session-scoped.

A test needs torch when its module, its own body or one of its fixtures imports an export-side package
(tests/helpers/blocked_imports.py, EXPORT_SIDE), directly or through the project's modules; that is read from
the source (tests/helpers/torch_imports.py), so no test file states it. Such a test gets the `torch` marker
(`-m "not torch"` runs the rest), and where a package it needs cannot be imported it is skipped: a whole module
at collection, before its imports run, or a single test whose fixtures or body need one.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from helpers import torch_imports


def _missing(needed) -> list:
    return [name for name in needed if not torch_imports.importable(name)]


def _reason(missing) -> str:
    return f"needs {', '.join(missing)}, which cannot be imported here"


@pytest.hookimpl(tryfirst=True)
def pytest_make_collect_report(collector):
    """A test module that imports a package this machine lacks is reported skipped instead of failing."""
    if not isinstance(collector, pytest.Module):
        return None
    needed, line = torch_imports.module_needs(Path(collector.path))
    missing = _missing(needed)
    if not missing:
        return None
    return pytest.CollectReport(collector.nodeid, "skipped", (str(collector.path), line, _reason(missing)), [])


def _item_needs(item) -> dict:
    """Export-side packages a test needs: its module's, its own body's and those of every fixture it requests,
    directly or through other fixtures."""
    functions = [getattr(item, "function", None)]
    info = getattr(item, "_fixtureinfo", None)  # the only place pytest keeps an item's resolved fixtures
    if info is not None:
        functions += [d.func for name in item.fixturenames for d in info.name2fixturedefs.get(name, ())]
    needed = dict.fromkeys(torch_imports.module_needs(Path(item.path))[0])
    for function in functions:
        if function is not None:
            needed.update(dict.fromkeys(torch_imports.function_needs(function)))
    return needed


def pytest_collection_modifyitems(config, items):
    for item in items:
        needed = _item_needs(item)
        if needed:
            item.add_marker(pytest.mark.torch)
            missing = _missing(needed)
            if missing:
                item.add_marker(pytest.mark.skip(reason=_reason(missing)))


@pytest.fixture(scope="session")
def red_onnx(tmp_path_factory):
    """Path of the hand-built red-blob detector ONNX (tests/helpers/red_model.py), default layout, RGB input."""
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
    from cgtrack_deploy.models import build_cgtrack
    from cgtrack_deploy.models.calibrate import calibrate_head_for_tracking

    return calibrate_head_for_tracking(build_cgtrack("t", seed=0, quiet=True))


@pytest.fixture(scope="session")
def exported_t_onnx(tmp_path_factory, random_t_model):
    """(onnx path, PyTorch reference model): `random_t_model` exported once per session with the project's
    exporter (default layout, opset 17). The exporter's own tensor validation is off: its 1e-4 atol on raw
    offsets is tighter than fused-vs-unfused float32 rounding on this model (1.7e-4 seen); tests using this
    fixture measure parity themselves."""
    from cgtrack_deploy.export import export_model

    path = tmp_path_factory.mktemp("exported_t") / "cgtrack_t.onnx"
    export_model(random_t_model, path, fmt="onnx", opset=17, layout="default", validate=False)
    return path, random_t_model


@pytest.fixture(scope="session")
def sane_t_model():
    """CGTrack-T with build_cgtrack's seeded random weights (seed 0; variance-preserving init, open EG gates,
    BatchNorm statistics calibrated on synthetic crops and white noise): outputs depend on the input and stay
    O(1). Unfused, eval."""
    from cgtrack_deploy.models import build_cgtrack

    return build_cgtrack("t", seed=0, quiet=True)


@pytest.fixture(scope="session")
def exported_sane_t(tmp_path_factory, sane_t_model):
    """(onnx path, export report) of sane_t_model: default layout, opset 17, simplified, validated."""
    from cgtrack_deploy.export import export_model

    path = tmp_path_factory.mktemp("exported_sane_t") / "cgtrack_t.onnx"
    report = export_model(sane_t_model, path, fmt="onnx", opset=17, layout="default")
    return path, report
