"""One training process among the several of a torchrun job: its rank, its device, and what the processes agree on.

Without torchrun (WORLD_SIZE unset or 1) there is one process and every function here is a no-op or the identity.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
from torch import nn


@dataclass
class Distributed:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def setup_distributed() -> Distributed:
    """torchrun sets WORLD_SIZE/RANK/LOCAL_RANK; then join the process group (NCCL on GPUs, Gloo on CPU)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Distributed()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return Distributed(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def pick_device(name: str, ddp: Distributed) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        return torch.device("cuda", ddp.local_rank)
    return torch.device(name)


def wrap_for_processes(model: nn.Module, device: torch.device, ddp: Distributed) -> nn.Module:
    """The module to run forward passes through: `model` itself, or its DDP wrapper that all-reduces gradients."""
    if ddp.world > 1:
        return nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    return model


def largest_over_processes(value: int, device: torch.device, ddp: Distributed) -> int:
    """The largest of every process's `value`: the same answer in each process."""
    if ddp.world > 1:
        flag = torch.tensor([value], device=device)
        torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
        value = int(flag.item())
    return value


def wait_for_all(ddp: Distributed) -> None:
    if ddp.world > 1:
        torch.distributed.barrier()
