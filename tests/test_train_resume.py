"""Resume equality: an interrupted-and-resumed run ends with bit-identical parameters (CPU)."""

import os

import pytest

pytestmark = pytest.mark.torch
torch = pytest.importorskip("torch")

from cgtrack_deploy.config import Variant
from cgtrack_deploy.errors import CheckpointError, DatasetError
from cgtrack_deploy.models.cgtrack import CGTrack
from cgtrack_deploy.training.engine import train
from cgtrack_deploy.training.run_state import CHECKPOINT_NAME, load_training_state
from cgtrack_deploy.training.train_config import TrainConfig
from helpers.training import restore_torch_threads  # noqa: F401 (an autouse fixture)

MINI = Variant("mini", "test", (32, 64, 96), 16, (2, 2, 2), (1, 1, 1), 0.1)  # drop path on: RNG must resume too


def mini_model(cfg):
    torch.manual_seed(cfg.seed)
    return CGTrack(MINI)


def config(output, **over):
    base = dict(
        variant="t",
        output=str(output),
        data=[{"kind": "synthetic", "clips": 2, "frames": 12, "seed": 3}],
        epochs=2,
        samples_per_epoch=4,
        batch_size=2,
        lr=1e-3,
        lr_drop_at=0.5,
        threads=1,
        log_every=1,
    )
    base.update(over)
    return TrainConfig(**base)


def weights(path):
    return torch.load(path, map_location="cpu", weights_only=True)["model"]


def test_resume_mid_epoch_is_bit_identical(tmp_path):
    full = train(config(tmp_path / "full"), model_factory=mini_model, progress=False)
    assert full["finished"] and full["epochs_done"] == 2
    part = train(config(tmp_path / "part"), model_factory=mini_model, stop_after_steps=3, progress=False)
    assert not part["finished"]
    state = load_training_state(part["checkpoint"])
    assert state["position"] == {"epoch": 1, "step": 1}
    assert state["scheduler"]["last_epoch"] == 1  # the lr drop after epoch 1 is part of the saved state
    resumed = train(config(tmp_path / "part"), resume=part["checkpoint"], model_factory=mini_model, progress=False)
    assert resumed["finished"]
    a, b = weights(full["weights"]), weights(resumed["weights"])
    assert a.keys() == b.keys()
    differing = [k for k in a if not torch.equal(a[k], b[k])]
    assert not differing, differing[:5]
    # and training did change the weights (the comparison is not trivially true)
    fresh = mini_model(config(tmp_path)).state_dict()
    assert any(not torch.equal(fresh[k], a[k]) for k in a if a[k].is_floating_point())


def test_resume_refuses_another_sample_stream(tmp_path):
    part = train(config(tmp_path / "p"), model_factory=mini_model, stop_after_steps=1, progress=False)
    with pytest.raises(DatasetError, match="sampler seed"):
        train(config(tmp_path / "p", seed=7), resume=part["checkpoint"], model_factory=mini_model, progress=False)


def test_resume_from_non_training_file_is_a_clear_error(tmp_path):
    path = tmp_path / "plain.pth"
    torch.save({"model": {}}, path)
    with pytest.raises(CheckpointError, match="field 'optimizer' missing"):
        load_training_state(str(path))
    with pytest.raises(CheckpointError, match="no such file"):
        load_training_state(str(tmp_path / "none.pth"))


def test_checkpoint_written_atomically_each_epoch(tmp_path):
    out = tmp_path / "run"
    train(config(out, epochs=1), model_factory=mini_model, progress=False)
    assert sorted(f for f in os.listdir(out) if not f.startswith(".")) == sorted(
        [CHECKPOINT_NAME, "model.pth", "log.jsonl"]
    )
    assert not [f for f in os.listdir(out) if f.startswith(".tmp")]
