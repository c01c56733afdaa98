"""The training loop: AdamW, step schedule, atomic checkpoints, bit-identical resume, DDP via torchrun.

A run is cfg.total_steps optimisation steps on any machine; the wall-time limit (cfg.max_minutes) makes an
unfinished run fail with a resumable checkpoint rather than end it shorter.

Reproducibility: every training pair is a function of (seed, epoch, sample index) (see sampler.py); the torch RNG
(drop path) is saved and restored; the data loader gets its own generator so it never draws from the global one.
On CPU with the same thread count a run, interrupted and resumed or not, ends with bit-identical parameters.
"""

from __future__ import annotations

import json
import math
import os
import random
import time
from dataclasses import asdict, dataclass
from typing import Callable, Optional

import torch
from torch import nn
from tqdm import tqdm

from cgtrack_deploy.config import get_variant
from cgtrack_deploy.errors import CheckpointError, TimeLimitError
from cgtrack_deploy.models.checkpoint import save_torch_atomic

from .data_config import build_sources
from .losses import tracking_loss
from .processing import AugmentConfig
from .sampler import PairSampler
from .train_config import TrainConfig

CHECKPOINT_NAME = "checkpoint.pth"  # latest full training state (for --resume)
WEIGHTS_NAME = "model.pth"  # final weights only, loadable by build_cgtrack(checkpoint=...)


class PairDataset(torch.utils.data.Dataset):
    """Sample index -> tensors, for the epoch set by the loop (a pure function of seed, epoch, index)."""

    def __init__(self, sampler: PairSampler):
        self.sampler, self.epoch = sampler, 0

    def __len__(self):
        return len(self.sampler)

    def __getitem__(self, index):
        pair = self.sampler.sample(self.epoch, index)
        return {k: torch.from_numpy(v) for k, v in pair.items()}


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


def build_model(cfg: TrainConfig) -> nn.Module:
    """The model to train: PyTorch's default initialisation, seeded. (build_cgtrack's random init is calibrated
    to give trained-looking outputs for export checks; training from it starts with a ~40x larger loss.)"""
    from cgtrack_deploy.models.cgtrack import CGTrack

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        model = CGTrack(cfg.variant, fusion=cfg.fusion, head=cfg.head, eg_ratio=cfg.eg_ratio)
    model.weights_info = {"source": "random-init", "seed": int(cfg.seed), "init": "pytorch-default"}
    return model


def set_score_prior(model: nn.Module, probability: float) -> None:
    """Bias of the score branch's last conv so every cell starts at `probability` (CenterNet: 0.1). Without it a
    fresh head starts at 0.5 everywhere and the first many steps only push the background down."""
    if not 0 < probability < 1:
        raise ValueError(f"score_prior={probability}: must be in (0, 1)")
    last = model.head.branches["score"][-1]
    with torch.no_grad():
        last.bias.fill_(-math.log((1 - probability) / probability))


def rng_state() -> dict:
    state = {"torch": torch.get_rng_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def load_training_state(path: str) -> dict:
    if not os.path.isfile(path):
        raise CheckpointError(f"resume checkpoint {path}: no such file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is reported the same way
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"resume checkpoint {path}: not readable with weights_only=True ({first})") from None
    for key in ("model", "optimizer", "scheduler", "sampler", "position", "rng", "train_config"):
        if key not in state:
            raise CheckpointError(
                f"resume checkpoint {path}: field '{key}' missing; is it a training checkpoint "
                f"written by cgtrack-train?"
            )
    return state


def training_payload(model, optimizer, scheduler, sampler, epoch, step, cfg, history) -> dict:
    from cgtrack_deploy.models.checkpoint import FORMAT, FORMAT_VERSION

    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": dict(model.config),
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "sampler": sampler.state_dict(),
        "position": {"epoch": epoch, "step": step},
        "rng": rng_state(),
        "train_config": asdict(cfg),
        "weights_info": dict(getattr(model, "weights_info", {})),
        "history": history,
    }


def train(
    cfg: TrainConfig,
    resume: Optional[str] = None,
    model_factory: Optional[Callable] = None,
    stop_after_steps: Optional[int] = None,
    progress: bool = True,
) -> dict:
    """Run (or continue) training for cfg.total_steps steps; returns a summary.

    Raises TimeLimitError when cfg.max_minutes of this invocation pass before the last step; the checkpoint
    written at that step continues the run with `resume`. model.pth is written only when the run is finished
    (and removed when an invocation starts, so it never stands beside an unfinished run).
    model_factory(cfg) overrides the model and stop_after_steps ends this invocation early with a checkpoint
    (both for tests).
    """
    ddp = setup_distributed()
    device = pick_device(cfg.device, ddp)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    os.makedirs(cfg.output, exist_ok=True)
    checkpoint_path = os.path.join(cfg.output, CHECKPOINT_NAME)
    weights_path = os.path.join(cfg.output, WEIGHTS_NAME)
    if ddp.main and os.path.exists(weights_path):
        os.remove(weights_path)
    if cfg.batch_size % ddp.world:
        raise ValueError(f"batch_size {cfg.batch_size} is not divisible by the {ddp.world} processes")
    local_batch = cfg.batch_size // ddp.world

    model = (model_factory or build_model)(cfg)
    init_summary = None
    if cfg.init and resume is None:
        from .pretrained import init_backbone

        init_summary = init_backbone(model, cfg.init, cfg.init_kind).summary()
    if cfg.score_prior > 0 and resume is None:
        set_score_prior(model, cfg.score_prior)
    model.to(device).train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, [cfg.lr_drop_epoch], gamma=0.1)
    augment = AugmentConfig(
        center_jitter=cfg.center_jitter, scale_jitter=cfg.scale_jitter, tracking=get_variant(cfg.variant).tracking
    )
    sampler = PairSampler(build_sources(cfg.data), cfg.samples_per_epoch, cfg.max_gap, cfg.seed, augment)
    dataset = PairDataset(sampler)
    torch.manual_seed(cfg.seed)
    epoch, start_step, history = 0, 0, []
    if resume is not None:
        state = load_training_state(resume)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        sampler.check_state(state["sampler"], resume)
        epoch, start_step = int(state["position"]["epoch"]), int(state["position"]["step"])
        history = list(state.get("history", []))
        model.weights_info = dict(state.get("weights_info", {}))
        set_rng_state(state["rng"])
    net = model
    if ddp.world > 1:
        net = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)

    log_path = os.path.join(cfg.output, "log.jsonl")
    limit_s = cfg.max_minutes * 60 if cfg.max_minutes else math.inf
    started = time.monotonic()
    steps_run = 0

    def stop_reason() -> Optional[str]:
        """Why this invocation stops after the step just taken: "time", "stop_after_steps" or None."""
        code = 2 if time.monotonic() - started >= limit_s else 1 if steps_run == stop_after_steps else 0
        if ddp.world > 1:  # every process must stop at the same step, or the next all-reduce hangs
            flag = torch.tensor([code], device=device)
            torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
            code = int(flag.item())
        return (None, "stop_after_steps", "time")[code]

    if ddp.main and init_summary:
        tqdm.write(f"backbone init: {init_summary}")
    stop = None
    while epoch < cfg.epochs and stop is None:
        dataset.epoch = epoch
        steps = range(start_step, cfg.steps_per_epoch)
        batches = [
            list(range(s * cfg.batch_size + ddp.rank * local_batch, s * cfg.batch_size + (ddp.rank + 1) * local_batch))
            for s in steps
        ]
        loader = torch.utils.data.DataLoader(
            dataset,
            batch_sampler=batches,
            num_workers=cfg.workers,
            generator=torch.Generator().manual_seed(cfg.seed),
            persistent_workers=False,
        )
        bar = tqdm(
            total=cfg.steps_per_epoch,
            initial=start_step,
            desc=f"epoch {epoch + 1}/{cfg.epochs}",
            disable=not (progress and ddp.main),
            dynamic_ncols=True,
            mininterval=2.0,
        )
        tick, tick_samples = time.monotonic(), 0
        step = start_step
        for step, batch in zip(steps, loader):
            template = batch["template"].to(device, non_blocking=True)
            search = batch["search"].to(device, non_blocking=True)
            boxes = batch["box"].to(device, non_blocking=True)
            score, offset, size = net(template, search)
            loss, parts = tracking_loss(score, offset, size, boxes)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            optimizer.step()
            if not math.isfinite(parts["loss"]):
                raise FloatingPointError(f"loss became {parts['loss']} at epoch {epoch + 1}, step {step + 1}")
            tick_samples += cfg.batch_size
            steps_run += 1
            rate = tick_samples / max(time.monotonic() - tick, 1e-9)
            bar.set_postfix({k: f"{v:.3f}" for k, v in parts.items()} | {"samples/s": f"{rate:.1f}"}, refresh=False)
            bar.update(1)
            if ddp.main and ((step + 1) % cfg.log_every == 0 or step + 1 == cfg.steps_per_epoch):
                record = {
                    "epoch": epoch + 1,
                    "step": step + 1,
                    "lr": optimizer.param_groups[0]["lr"],
                    "samples_per_s": round(rate, 2),
                    "elapsed_s": round(time.monotonic() - started, 1),
                    **{k: round(v, 5) for k, v in parts.items()},
                }
                history.append(record)
                with open(log_path, "a", encoding="utf-8") as handle:
                    handle.write(json.dumps(record) + "\n")
                tqdm.write(json.dumps(record))
            stop = stop_reason()
            if stop is not None:
                break
        bar.close()
        if step + 1 == cfg.steps_per_epoch:
            scheduler.step()
            epoch, start_step = epoch + 1, 0
        else:
            start_step = step + 1
        if ddp.main:
            save_torch_atomic(
                training_payload(model, optimizer, scheduler, sampler, epoch, start_step, cfg, history), checkpoint_path
            )
    steps_done = epoch * cfg.steps_per_epoch + start_step
    finished = steps_done == cfg.total_steps
    if ddp.main and finished:
        from cgtrack_deploy.models.checkpoint import save_checkpoint

        save_checkpoint(
            model,
            weights_path,
            training={"epochs_done": epoch, "steps_done": steps_done, "finished": True, "train_config": asdict(cfg)},
        )
    if ddp.world > 1:  # the checkpoint (and model.pth) are on disk before any process returns or fails
        torch.distributed.barrier()
    if not finished and stop == "time":
        raise TimeLimitError(
            f"time limit --max-minutes {cfg.max_minutes:g} reached after {steps_done} of "
            f"{cfg.total_steps} steps ({epoch} of {cfg.epochs} epochs complete): the run is not "
            f"finished and {WEIGHTS_NAME} was not written; continue it with cgtrack-train "
            f"--resume {checkpoint_path}"
        )
    return {
        "output": cfg.output,
        "steps_done": steps_done,
        "steps_total": cfg.total_steps,
        "epochs_done": epoch,
        "finished": finished,
        "weights": weights_path if finished else None,
        "checkpoint": checkpoint_path,
        "elapsed_s": time.monotonic() - started,
        "last": history[-1] if history else None,
    }
