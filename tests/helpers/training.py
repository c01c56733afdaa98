"""What the cgtrack-train tests share: the command run in-process, and torch's thread count put back after each
test (`cgtrack-train --threads` sets it for the whole process)."""

from __future__ import annotations

import pytest
import torch

from cgtrack_deploy.training.cli import main
from helpers.cli import run_cli


@pytest.fixture(autouse=True)
def restore_torch_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def run_train(args):
    return run_cli(main, args)
