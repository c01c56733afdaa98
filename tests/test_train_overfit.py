"""Overfit check: on one fixed batch the training loss falls by at least half within a few dozen steps."""

import pytest

pytestmark = pytest.mark.torch
torch = pytest.importorskip("torch")

from cgtrack_deploy.config import Variant
from cgtrack_deploy.models.cgtrack import CGTrack
from cgtrack_deploy.training.losses import tracking_loss
from cgtrack_deploy.training.sampler import PairSampler, Source
from cgtrack_deploy.training.synthetic_source import synthetic_sequences

# A reduced backbone (the head is the real one): keeps the test to seconds on one core.
MINI = Variant("mini", "test", (32, 64, 96), 16, (2, 2, 2), (1, 1, 1), 0.0)


@pytest.fixture(autouse=True)
def one_thread():
    # Several threads on the shared 2-core machine run this 10x slower than one.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.mark.slow
def test_loss_halves_on_a_fixed_batch():
    torch.manual_seed(0)
    sampler = PairSampler([Source("synthetic", synthetic_sequences(2, 20, seed=5))], samples_per_epoch=4)
    pairs = [sampler.sample(0, i) for i in range(4)]
    template = torch.stack([torch.from_numpy(p["template"]) for p in pairs])
    search = torch.stack([torch.from_numpy(p["search"]) for p in pairs])
    boxes = torch.stack([torch.from_numpy(p["box"]) for p in pairs])
    model = CGTrack(MINI).train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)
    losses = []
    for _ in range(30):
        loss, parts = tracking_loss(*model(template, search), boxes)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(parts["loss"])
    assert all(torch.isfinite(torch.tensor(losses)))
    assert min(losses[-5:]) <= 0.5 * losses[0], losses
