"""Forward shapes, ranges, seeding and the fused model's equivalence."""

import warnings

import pytest

pytestmark = pytest.mark.torch
torch = pytest.importorskip("torch")

from cgtrack_deploy.config import get_variant
from cgtrack_deploy.models import RandomWeightsWarning, build_cgtrack, fuse_model
from cgtrack_deploy.models.calibrate import calibration_inputs
from helpers.model_helpers import random_inputs, randomize_norms_and_biases


def test_outputs_have_spec_shapes_and_ranges():
    model = build_cgtrack("t", quiet=True)
    with torch.no_grad():
        score, offset, size = model(*random_inputs())
    shapes = get_variant("t").tracking.output_shapes()
    assert list(score.shape) == shapes["score"] and list(offset.shape) == shapes["offset"]
    assert list(size.shape) == shapes["size"]
    for sigmoid_output in (score, size):
        assert sigmoid_output.min() >= 1e-4 and sigmoid_output.max() <= 1 - 1e-4


def test_random_init_warns_and_is_reproducible():
    with pytest.warns(RandomWeightsWarning, match="RANDOM weights"):
        a = build_cgtrack("t", seed=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        b = build_cgtrack("t", seed=3)
        c = build_cgtrack("t", seed=4)
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)
    assert a.weights_info["source"] == "random-init" and a.weights_info["seed"] == 3


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(variant="t"),
        dict(variant="s"),
        dict(variant="t", head="cbr"),
        dict(variant="t", eg_ratio=3),
        dict(variant="t", fusion="add"),
        dict(variant="t", fusion="concat"),
    ],
    ids=str,
)
def test_fused_model_matches_unfused(kwargs):
    model = randomize_norms_and_biases(build_cgtrack(quiet=True, **kwargs))
    fused = fuse_model(model)
    assert not any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in fused.modules())
    assert any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in model.modules()), "unfused kept"
    inputs = calibration_inputs(2, seed=7)
    with torch.no_grad():
        ref, out = model(*inputs), fused(*inputs)
    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    assert all((m.running_var - 1).abs().max() > 1e-3 and m.bias.abs().max() > 0 for m in norms)
    # The bound (1e-5) for the paper's configurations; ablations get float32 slack for their deeper heads.
    tol = 1e-5 if set(kwargs) == {"variant"} else 1e-4
    for r, o in zip(ref, out):
        assert (r - o).abs().max().item() <= tol
    # The check can fail: the outputs are not trivially constant.
    assert ref[1].std() > 1e-3


def test_fused_eg_head_shares_grouped_convs_and_keeps_gate_and_context_apart():
    from cgtrack_deploy.models.head import EGBlock, SharedEGBlock, SharedEGHead

    model = build_cgtrack("t", quiet=True)
    fused = fuse_model(model)
    assert isinstance(fused.head, SharedEGHead)
    assert not any(isinstance(m, EGBlock) for m in fused.modules())
    levels = [m for m in fused.modules() if isinstance(m, SharedEGBlock)]
    branch_blocks = [b for b in model.head.branches["score"] if isinstance(b, EGBlock)]
    assert len(levels) == len(branch_blocks) == 4
    for level, eg in zip(levels, branch_blocks):
        assert level.gate.groups == level.context.groups == level.pw.groups == 3
        assert level.gate.out_channels == level.context.out_channels == 3 * eg.gate.out_channels
        assert level.dw_in.groups == 3 * eg.dw_in.in_channels and level.dw_out.groups == 3 * eg.dw_out.out_channels
    # group i of the shared gate conv is branch i's gate
    role = 1
    eg = model.head.branches["offset"][2]
    hidden = eg.gate.out_channels
    assert torch.equal(levels[2].gate.weight[role * hidden : (role + 1) * hidden], eg.gate.weight)


def test_fused_model_has_constant_attention_bias():
    fused = fuse_model(build_cgtrack("t", quiet=True))
    assert not any("attention_biases" in n for n, _ in fused.named_parameters())
    assert sum(1 for n, _ in fused.named_buffers() if n.endswith("position_bias")) == 11


def test_subsample_picks_the_same_tokens_from_the_token_image():
    from cgtrack_deploy.models.attention import Subsample

    sub = Subsample(2, 16, 8)
    tokens = torch.randn(2, 16 * 16 + 8 * 8, 5)  # (B, N, C)
    image = tokens.transpose(1, 2).unsqueeze(2)  # (B, C, 1, N)
    picked = sub.on_token_image(image)
    assert list(picked.shape) == [2, 5, 1, 8 * 8 + 4 * 4]
    assert torch.equal(picked.squeeze(2).transpose(1, 2), sub(tokens))


def test_fused_backbone_returns_the_unfused_maps():
    model = randomize_norms_and_biases(build_cgtrack("t", quiet=True))
    fused = fuse_model(model)
    inputs = calibration_inputs(2, seed=3)
    with torch.no_grad():
        ref, out = model.backbone(*inputs), fused.backbone(*inputs)
    assert (
        [list(m.shape) for m in out]
        == [list(m.shape) for m in ref]
        == [[2, 128, 16, 16], [2, 256, 8, 8], [2, 384, 4, 4]]
    )
    for r, o in zip(ref, out):
        assert (r - o).abs().max().item() <= 1e-5 * max(1.0, r.abs().max().item())


def test_random_model_outputs_are_sane_and_depend_on_the_input():
    model = build_cgtrack("t", quiet=True)
    template, search = calibration_inputs(4, seed=5)  # other crops than the calibration's
    with torch.no_grad():
        score, offset, size = model(template, search)
    pinned = ((score <= 1.01e-4) | (score >= 1 - 1.01e-4)).float().mean()
    assert pinned < 0.5, f"{pinned:.0%} of score cells pinned at the sigmoid clamps"
    assert offset.abs().max() < 10, "offsets of many cells"
    assert (score[0] - score[1]).abs().max() > 1e-2, "outputs do not depend on the input"
    fused = fuse_model(model)
    with torch.no_grad():
        for r, o in zip((score, offset, size), fused(template, search)):
            assert (r - o).abs().max() < 1e-5


def test_random_weights_do_not_depend_on_the_thread_count():
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        a = build_cgtrack("t", seed=2, quiet=True).state_dict()
        torch.set_num_threads(1)
        b = build_cgtrack("t", seed=2, quiet=True).state_dict()
    finally:
        torch.set_num_threads(threads)
    assert all(torch.equal(a[k], b[k]) for k in a)
