"""Checkpoint loading: this project's format, HiT checkpoints, plain state dicts; refusals and mismatches."""

from pathlib import Path

import pytest

pytestmark = pytest.mark.torch
torch = pytest.importorskip("torch")

from cgtrack_deploy.errors import CheckpointError
from cgtrack_deploy.models import build_cgtrack, fuse_model, load_checkpoint, save_checkpoint
from cgtrack_deploy.models.calibrate import calibration_inputs
from cgtrack_deploy.models.checkpoint import CheckpointKeysWarning
from helpers.model_helpers import random_inputs

REFERENCE = Path(__file__).resolve().parent / "data"  # HiT's key lists, copied from shared/reference


def hit_keys(name):
    """HiT's key names and shapes from the shared reference list (the backbone and everything else)."""
    path = REFERENCE / f"hit_keys_{name}.txt"
    keys = {}
    for line in path.read_text().splitlines():
        key, shape = line.split()
        keys[key] = () if shape == "scalar" else tuple(int(s) for s in shape.split("x"))
    return keys


def write_hit_checkpoint(path, name, seed=5):
    """A checkpoint with HiT's names and shapes and non-trivial values, as HiT's trainer saves it."""
    g = torch.Generator().manual_seed(seed)
    net = {}
    for key, shape in hit_keys(name).items():
        if key.endswith("attention_bias_idxs"):
            continue  # filled below from the model's own map: HiT stores the same index buffer
        if key.endswith("num_batches_tracked"):
            net[key] = torch.tensor(100)
        elif key.endswith("running_var"):
            net[key] = torch.rand(shape, generator=g) + 0.5
        else:
            net[key] = torch.randn(shape, generator=g) * 0.2
    model = build_cgtrack({"tiny": "t", "small": "s", "base": "b"}[name], quiet=True)
    for key, value in model.state_dict().items():
        if key.endswith("attention_bias_idxs"):
            net[key] = value.clone()
    torch.save({"net": net, "epoch": 300, "net_type": "HiT"}, path)
    return net


@pytest.mark.parametrize("name,variant", [("tiny", "t"), ("small", "s")])
def test_hit_checkpoint_loads_backbone_and_changes_outputs(tmp_path, name, variant):
    path = tmp_path / "HiT_ep0300.pth.tar"
    net = write_hit_checkpoint(path, name)
    random_model = build_cgtrack(variant, quiet=True)
    with pytest.warns(CheckpointKeysWarning) as record:
        model = build_cgtrack(variant, checkpoint=str(path))
    with pytest.warns(CheckpointKeysWarning):  # the second load reports the same missing and unused keys
        report = load_checkpoint(build_cgtrack(variant, quiet=True), str(path))
    assert report.kind == "hit"
    assert not [k for k in report.missing if k.startswith("backbone.")]
    assert {k for k in report.unexpected} == {k for k in net if not k.startswith("backbone.")}
    assert any(k.startswith("head.") for k in report.missing) and any(k.startswith("fusion.") for k in report.missing)
    message = str(record[0].message)
    assert "not initialised" in message and "unused" in message
    state = model.state_dict()
    assert torch.equal(state["backbone.body.blocks.0.m.qkv.c.weight"], net["backbone.body.blocks.0.m.qkv.c.weight"])
    inputs = random_inputs()
    with torch.no_grad():
        before, after = random_model(*inputs), model(*inputs)
    assert (before[1] - after[1]).abs().max() > 1e-3
    assert model.weights_info["sha256"] == report.sha256 and model.weights_info["kind"] == "hit"


def test_loaded_attention_biases_reach_the_output_and_the_fused_model(tmp_path):
    source = build_cgtrack("t", seed=11, quiet=True)
    with torch.no_grad():
        source.backbone.body.blocks[4].attention_biases.normal_(0, 1.0)  # shrink attention, not zero-init
    path = save_checkpoint(source, str(tmp_path / "biases.pth"))
    model = build_cgtrack("t", seed=11, quiet=True)
    inputs = calibration_inputs(1, seed=3, clips=1)  # real-looking crops, as the model was calibrated on
    with torch.no_grad():
        ref = model(*inputs)
        load_checkpoint(model, path)
        changed = model(*inputs)
        fused = fuse_model(model)(*inputs)
    assert (ref[1] - changed[1]).abs().max() > 1e-4
    assert (changed[1] - fused[1]).abs().max() < 1e-5 * max(1.0, changed[1].abs().max().item())


def test_wrong_variant_names_first_mismatching_keys_with_both_shapes(tmp_path):
    path = tmp_path / "hit_base.pth"
    write_hit_checkpoint(path, "base")
    with pytest.raises(CheckpointError) as err:
        build_cgtrack("t", checkpoint=str(path))
    msg = str(err.value)
    assert "backbone.body.patch_embed.0.c.weight is 48x3x3x3 in the checkpoint, 16x3x3x3 in the model" in msg
    assert "another variant" in msg


def test_own_format_round_trip_and_config_mismatch(tmp_path):
    model = build_cgtrack("t", seed=7, quiet=True)
    path = save_checkpoint(model, str(tmp_path / "own.pth"))
    loaded = build_cgtrack("t", checkpoint=path, seed=0)
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), loaded.state_dict().values()))
    with pytest.raises(CheckpointError, match="head='eg' in the checkpoint but the model has head='cbr'"):
        build_cgtrack("t", checkpoint=path, head="cbr")
    assert not list(tmp_path.glob(".*"))


def test_plain_state_dicts_pth_and_safetensors(tmp_path):
    from safetensors.torch import save_file

    model = build_cgtrack("t", seed=9, quiet=True)
    state = {k: v.contiguous() for k, v in model.state_dict().items()}
    torch.save({"state_dict": {"module." + k: v for k, v in state.items()}}, tmp_path / "ddp.pth")
    save_file(state, str(tmp_path / "plain.safetensors"))
    for name in ("ddp.pth", "plain.safetensors"):
        loaded = build_cgtrack("t", checkpoint=str(tmp_path / name))
        assert torch.equal(loaded.state_dict()["head.branches.score.4.weight"], state["head.branches.score.4.weight"])


def test_code_pickle_is_refused_without_running(tmp_path):
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    path = tmp_path / "evil.pth"
    torch.save({"net": {"backbone.body.x": Payload()}}, path)
    with pytest.raises(CheckpointError, match="refused"):
        build_cgtrack("t", checkpoint=str(path))
    assert not marker.exists()


@pytest.mark.parametrize(
    "content,match", [(None, "no such file"), (b"\x80\x02garbage", "not a readable"), (b"", "not a readable")]
)
def test_unreadable_checkpoints(tmp_path, content, match):
    path = tmp_path / "bad.pth"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(CheckpointError, match=match):
        build_cgtrack("t", checkpoint=str(path))


@pytest.mark.parametrize(
    "payload,match",
    [
        ({"config": 5, "model": {}}, "entry 'config' is a int"),
        ({"config": {}, "model": [1]}, "entry 'model' is a list"),
    ],
)
def test_malformed_own_format_is_a_checkpoint_error(tmp_path, payload, match):
    path = tmp_path / "malformed.pth"
    torch.save({"format": "cgtrack-deploy", "format_version": 1, **payload}, path)
    with pytest.raises(CheckpointError, match=match):
        build_cgtrack("t", checkpoint=str(path))


def test_truncated_checkpoint(tmp_path):
    good = tmp_path / "good.pth"
    save_checkpoint(build_cgtrack("t", quiet=True), str(good))
    bad = tmp_path / "truncated.pth"
    bad.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CheckpointError, match=str(bad)):
        build_cgtrack("t", checkpoint=str(bad))


def test_unrelated_state_dict_is_an_error(tmp_path):
    path = tmp_path / "other.pth"
    torch.save({"encoder.weight": torch.zeros(3)}, path)
    with pytest.raises(CheckpointError, match="none of its 1 tensors match"):
        build_cgtrack("t", checkpoint=str(path))
