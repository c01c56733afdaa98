"""Parameter and MAC counts of every configuration in the paper's tables, exactly (docs/design.md, Counts)."""

import pytest

pytestmark = pytest.mark.torch
pytest.importorskip("torch")

from cgtrack_deploy.export.paper import HEAD_COUNTS, MODEL_COUNTS, SPLITS
from cgtrack_deploy.models import build_cgtrack
from cgtrack_deploy.models.counts import count_macs, count_params


@pytest.mark.parametrize("config", sorted(MODEL_COUNTS), ids=lambda c: "-".join(map(str, c)))
def test_model_params_exact(config):
    variant, fusion, head, ratio = config
    expected = MODEL_COUNTS[config]
    counts = count_params(build_cgtrack(variant, fusion=fusion, head=head, eg_ratio=ratio, quiet=True, calibrate=False))
    assert counts["visible"] == expected["visible"]
    if "module" in expected:
        assert counts["module"] == expected["module"]
    # The printed paper figure (millions, 3 decimals) agrees with the exact count.
    assert round(counts["visible"] / 1e6, 3) == expected["paper_m"]


@pytest.mark.parametrize("config", sorted(HEAD_COUNTS), ids=lambda c: "-".join(map(str, c)))
def test_head_params_exact(config):
    head, ratio = config
    model = build_cgtrack("t", head=head, eg_ratio=ratio, quiet=True, calibrate=False)
    assert count_params(model.head)["visible"] == HEAD_COUNTS[config]["visible"]


@pytest.mark.parametrize("variant", sorted(SPLITS))
def test_backbone_fusion_head_split(variant):
    model = build_cgtrack(variant, quiet=True, calibrate=False)
    got = {
        part: count_params(getattr(model, name))["visible"]
        for part, name in (("backbone", "backbone"), ("fusion", "fusion"), ("head", "head"))
    }
    assert got == SPLITS[variant]


@pytest.mark.parametrize("variant", ["t", "s", "b"])
def test_flop_counter_macs_within_one_percent(variant):
    expected = MODEL_COUNTS[(variant, "concat_se", "eg", 2)]["flop_counter_gmacs"] * 1e9
    macs = count_macs(build_cgtrack(variant, quiet=True, calibrate=False))
    assert abs(macs - expected) / expected < 0.01


def test_attention_bias_table_sizes_match_spec():
    model = build_cgtrack("t", quiet=True, calibrate=False)
    sizes = [m.attention_biases.shape[1] for m in model.modules() if hasattr(m, "attention_biases")]
    # stage 1 (2 blocks), shrink 1, stage 2 (3 blocks), shrink 2, stage 3 (4 blocks)
    assert sizes == [560] * 2 + [558] + [136] * 3 + [134] + [32] * 4
