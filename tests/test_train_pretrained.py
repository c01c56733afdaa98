"""Backbone init from a LeViT ImageNet checkpoint: HiT-style key mapping, what is skipped and why."""

import warnings

import pytest

pytestmark = pytest.mark.torch
torch = pytest.importorskip("torch")

from cgtrack_deploy.errors import CheckpointError
from cgtrack_deploy.models import build_cgtrack
from cgtrack_deploy.training.pretrained import HIT_PREFIX, init_backbone, map_levit_keys


@pytest.fixture(scope="module")
def models():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return build_cgtrack("t", seed=1, quiet=True), build_cgtrack("t", seed=2, quiet=True)


def fake_levit(source):
    """A LeViT-128S-like state dict: HiT backbone names without the prefix, single-image bias tables, classifier."""
    state = {}
    for key, value in source.state_dict().items():
        if not key.startswith(HIT_PREFIX):
            continue
        key = key[len(HIT_PREFIX) :]
        if key.endswith("attention_biases"):
            value = torch.randn(value.shape[0], 196)
        elif key.endswith("attention_bias_idxs"):
            value = torch.zeros(196, 196, dtype=torch.long)
        state[key] = value.clone()
    state["head.l.weight"] = torch.randn(1000, 384)
    state["head_dist.l.bias"] = torch.randn(1000)
    return state


def test_levit_keys_map_to_hit_names(models, tmp_path):
    source, target = models
    path = tmp_path / "levit.pth"
    torch.save({"model": fake_levit(source)}, path)
    report = init_backbone(target, str(path), kind="auto")
    assert report.kind == "levit"
    own_source, own_target = source.state_dict(), target.state_dict()
    assert report.loaded and all(k.startswith(HIT_PREFIX) for k in report.loaded)
    assert all(torch.equal(own_target[k], own_source[k]) for k in report.loaded)
    # bias tables re-initialised, not loaded: target keeps its own values
    biases = [k for k in own_target if k.endswith("attention_biases")]
    assert biases and not set(biases) & set(report.loaded)
    reasons = dict(report.skipped)
    assert "head.l.weight" in reasons and "classifier" in reasons["head.l.weight"]
    assert any("position-bias" in r for r in reasons.values())
    # every real backbone weight came from the checkpoint
    assert report.not_initialised == []
    # the head is untouched
    head = [k for k in own_target if k.startswith("head.")]
    assert head and not any(k in report.loaded for k in head)


def test_wrong_variant_levit_is_refused(models, tmp_path):
    _, target = models
    state = {k: torch.zeros(3) for k in ("patch_embed.0.c.weight", "blocks.0.m.qkv.c.weight")}
    mapped, skipped = map_levit_keys(state, target.state_dict())
    assert mapped == {} and all("shape" in why for _, why in skipped)
    path = tmp_path / "bad.pth"
    torch.save(state, path)
    with pytest.raises(CheckpointError, match="no LeViT tensor fits CGTrack-T"):
        init_backbone(target, str(path), kind="levit")


def test_new_timm_names_are_named_in_the_error(models, tmp_path):
    _, target = models
    path = tmp_path / "timm.pth"
    torch.save({"stem.conv1.linear.weight": torch.zeros(16, 3, 3, 3)}, path)
    with pytest.raises(CheckpointError, match="timm >= 0.6"):
        init_backbone(target, str(path), kind="levit")
