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
import time
from dataclasses import asdict, dataclass
from typing import Callable, Dict, Optional, Tuple, cast

import torch
from torch import nn
from tqdm import tqdm

from cgtrack_deploy.config import get_variant
from cgtrack_deploy.errors import TimeLimitError
from cgtrack_deploy.models.cgtrack import CGTrack
from cgtrack_deploy.models.checkpoint import save_torch_atomic

from .data_config import build_sources
from .distributed import (
    Distributed,
    largest_over_processes,
    pick_device,
    setup_distributed,
    wait_for_all,
    wrap_for_processes,
)
from .errors import TrainingConfigError, TrainingDivergedError
from .losses import tracking_loss
from .processing import AugmentConfig
from .run_state import CHECKPOINT_NAME, WEIGHTS_NAME, TrainingRun
from .sampler import PairSampler
from .train_config import TrainConfig

ModelFactory = Callable[[TrainConfig], CGTrack]
STOP_REASONS = (None, "stop_after_steps", "time")  # by precedence: the time limit wins


class PairDataset(torch.utils.data.Dataset):
    """Sample index -> tensors, for the epoch set by the loop (a pure function of seed, epoch, index)."""

    def __init__(self, sampler: PairSampler):
        self.sampler, self.epoch = sampler, 0

    def __len__(self):
        return len(self.sampler)

    def __getitem__(self, index):
        pair = self.sampler.sample(self.epoch, index)
        return {k: torch.from_numpy(v) for k, v in pair.items()}


def build_model(cfg: TrainConfig) -> CGTrack:
    """The model to train: PyTorch's default initialisation, seeded. (build_cgtrack's random init is calibrated
    to give trained-looking outputs for export checks; training from it starts with a ~40x larger loss.)"""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        model = CGTrack(cfg.variant, fusion=cfg.fusion, head=cfg.head, eg_ratio=cfg.eg_ratio)
    model.weights_info = {"source": "random-init", "seed": int(cfg.seed), "init": "pytorch-default"}
    return model


def set_score_prior(model: CGTrack, probability: float) -> None:
    """Bias of the score branch's last conv so every cell starts at `probability` (CenterNet: 0.1). Without it a
    fresh head starts at 0.5 everywhere and the first many steps only push the background down."""
    if not 0 < probability < 1:
        raise TrainingConfigError(f"score_prior={probability}: must be in (0, 1)")
    last = cast(nn.Conv2d, cast(nn.Sequential, model.head.branches["score"])[-1])
    with torch.no_grad():
        cast(torch.Tensor, last.bias).fill_(-math.log((1 - probability) / probability))


@dataclass(frozen=True)
class RunPaths:
    checkpoint: str
    weights: str
    log: str

    @classmethod
    def in_folder(cls, output: str) -> RunPaths:
        join = os.path.join
        return cls(join(output, CHECKPOINT_NAME), join(output, WEIGHTS_NAME), join(output, "log.jsonl"))


class StopRule:
    """When this invocation stops before the run's end: the wall-time limit (counted from start()), or after
    `stop_after_steps` steps (tests). Every process of a job stops at the same step, or the next all-reduce hangs."""

    def __init__(self, max_minutes: float, stop_after_steps: Optional[int]):
        self.limit_s = max_minutes * 60 if max_minutes else math.inf
        self.stop_after_steps = stop_after_steps
        self.steps_run = 0
        self.started = time.monotonic()

    def start(self) -> None:
        self.started = time.monotonic()

    def elapsed_s(self) -> float:
        return time.monotonic() - self.started

    def reason(self, device: torch.device, ddp: Distributed) -> Optional[str]:
        """Why this invocation stops after the step just taken: "time", "stop_after_steps" or None."""
        code = 2 if self.elapsed_s() >= self.limit_s else 1 if self.steps_run == self.stop_after_steps else 0
        return STOP_REASONS[largest_over_processes(code, device, ddp)]


@dataclass
class Session:
    """One call of train(): the settings, this process's place in the job, where the run is written, when to stop."""

    cfg: TrainConfig
    ddp: Distributed
    device: torch.device
    local_batch: int  # this process's share of the global batch
    paths: RunPaths
    stop_rule: StopRule
    progress: bool


def open_session(cfg: TrainConfig, stop_after_steps: Optional[int], progress: bool) -> Session:
    """Join the job, take the device and threads, and clear the run folder of a model.pth (it never stands beside
    an unfinished run)."""
    ddp = setup_distributed()
    device = pick_device(cfg.device, ddp)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    os.makedirs(cfg.output, exist_ok=True)
    paths = RunPaths.in_folder(cfg.output)
    if ddp.main and os.path.exists(paths.weights):
        os.remove(paths.weights)
    if cfg.batch_size % ddp.world:
        raise TrainingConfigError(f"batch_size {cfg.batch_size} is not divisible by the {ddp.world} processes")
    stop_rule = StopRule(cfg.max_minutes, stop_after_steps)
    return Session(cfg, ddp, device, cfg.batch_size // ddp.world, paths, stop_rule, progress)


def start_weights(model: CGTrack, cfg: TrainConfig) -> Optional[str]:
    """A new run's changes to the seeded init: the pretrained backbone (returns its summary) and the score prior."""
    init_summary = None
    if cfg.init:
        from .pretrained import init_backbone

        init_summary = init_backbone(model, cfg.init, cfg.init_kind).summary()
    if cfg.score_prior > 0:
        set_score_prior(model, cfg.score_prior)
    return init_summary


def build_run(
    cfg: TrainConfig, device: torch.device, model_factory: ModelFactory, resume: Optional[str]
) -> Tuple[TrainingRun, Optional[str]]:
    """Model, optimiser, schedule and sample stream at the run's start, or where the checkpoint `resume` left them;
    with the backbone init's summary (a new run with cfg.init only)."""
    model = model_factory(cfg)
    init_summary = start_weights(model, cfg) if resume is None else None
    model.to(device).train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, [cfg.lr_drop_epoch], gamma=0.1)
    augment = AugmentConfig(
        center_jitter=cfg.center_jitter, scale_jitter=cfg.scale_jitter, tracking=get_variant(cfg.variant).tracking
    )
    sampler = PairSampler(build_sources(cfg.data), cfg.samples_per_epoch, cfg.max_gap, cfg.seed, augment)
    torch.manual_seed(cfg.seed)
    run = TrainingRun(model, optimizer, scheduler, sampler)
    if resume is not None:
        run.restore(resume)
    return run, init_summary


def epoch_loader(session: Session, dataset: PairDataset, steps: range) -> torch.utils.data.DataLoader:
    """The batches of `steps`; each process loads its own slice of every global batch."""
    cfg, rank, local = session.cfg, session.ddp.rank, session.local_batch
    batches = [list(range(s * cfg.batch_size + rank * local, s * cfg.batch_size + (rank + 1) * local)) for s in steps]
    return torch.utils.data.DataLoader(
        dataset,
        batch_sampler=batches,
        num_workers=cfg.workers,
        generator=torch.Generator().manual_seed(cfg.seed),
        persistent_workers=False,
    )


def optimisation_step(
    session: Session, run: TrainingRun, net: nn.Module, batch: Dict[str, torch.Tensor]
) -> Dict[str, float]:
    """Forward, loss, backward, gradient clip, AdamW step; returns the loss and its parts."""
    template = batch["template"].to(session.device, non_blocking=True)
    search = batch["search"].to(session.device, non_blocking=True)
    boxes = batch["box"].to(session.device, non_blocking=True)
    score, offset, size = net(template, search)
    loss, parts = tracking_loss(score, offset, size, boxes)
    run.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if session.cfg.grad_clip > 0:
        nn.utils.clip_grad_norm_(run.model.parameters(), session.cfg.grad_clip)
    run.optimizer.step()
    return parts


def is_log_step(cfg: TrainConfig, step: int) -> bool:
    return (step + 1) % cfg.log_every == 0 or step + 1 == cfg.steps_per_epoch


def log_step(session: Session, run: TrainingRun, step: int, parts: Dict[str, float], rate: float) -> None:
    """One record in the run's history, in log.jsonl and on the terminal."""
    record = {
        "epoch": run.epoch + 1,
        "step": step + 1,
        "lr": run.optimizer.param_groups[0]["lr"],
        "samples_per_s": round(rate, 2),
        "elapsed_s": round(session.stop_rule.elapsed_s(), 1),
        **{k: round(v, 5) for k, v in parts.items()},
    }
    run.history.append(record)
    with open(session.paths.log, "a", encoding="utf-8") as handle:
        handle.write(json.dumps(record) + "\n")
    tqdm.write(json.dumps(record))


def train_epoch(session: Session, run: TrainingRun, net: nn.Module, dataset: PairDataset) -> Optional[str]:
    """The steps of run.epoch from run.step on, until the epoch ends or the stop rule says stop (returns its
    reason, None when the epoch ended); run then points at the next step to take."""
    cfg = session.cfg
    dataset.epoch = run.epoch
    steps = range(run.step, cfg.steps_per_epoch)
    loader = epoch_loader(session, dataset, steps)
    bar = tqdm(
        total=cfg.steps_per_epoch,
        initial=run.step,
        desc=f"epoch {run.epoch + 1}/{cfg.epochs}",
        disable=not (session.progress and session.ddp.main),
        dynamic_ncols=True,
        mininterval=2.0,
    )
    tick, tick_samples = time.monotonic(), 0
    step, stop = run.step, None
    for step, batch in zip(steps, loader):
        parts = optimisation_step(session, run, net, batch)
        if not math.isfinite(parts["loss"]):
            raise TrainingDivergedError(f"loss became {parts['loss']} at epoch {run.epoch + 1}, step {step + 1}")
        tick_samples += cfg.batch_size
        session.stop_rule.steps_run += 1
        rate = tick_samples / max(time.monotonic() - tick, 1e-9)
        bar.set_postfix({k: f"{v:.3f}" for k, v in parts.items()} | {"samples/s": f"{rate:.1f}"}, refresh=False)
        bar.update(1)
        if session.ddp.main and is_log_step(cfg, step):
            log_step(session, run, step, parts, rate)
        stop = session.stop_rule.reason(session.device, session.ddp)
        if stop is not None:
            break
    bar.close()
    run.move_past(step, cfg)
    return stop


def finish(session: Session, run: TrainingRun, stop: Optional[str]) -> dict:
    """model.pth when the last step is done; the time limit's error when it stopped the run short; the summary."""
    cfg, paths = session.cfg, session.paths
    steps_done = run.steps_done(cfg)
    finished = steps_done == cfg.total_steps
    if session.ddp.main and finished:
        from cgtrack_deploy.models.checkpoint import save_checkpoint

        training = {"epochs_done": run.epoch, "steps_done": steps_done, "finished": True, "train_config": asdict(cfg)}
        save_checkpoint(run.model, paths.weights, training=training)
    wait_for_all(session.ddp)  # the checkpoint (and model.pth) are on disk before any process returns or fails
    if not finished and stop == "time":
        raise TimeLimitError(
            f"time limit --max-minutes {cfg.max_minutes:g} reached after {steps_done} of "
            f"{cfg.total_steps} steps ({run.epoch} of {cfg.epochs} epochs complete): the run is not "
            f"finished and {WEIGHTS_NAME} was not written; continue it with cgtrack-train "
            f"--resume {paths.checkpoint}"
        )
    return {
        "output": cfg.output,
        "steps_done": steps_done,
        "steps_total": cfg.total_steps,
        "epochs_done": run.epoch,
        "finished": finished,
        "weights": paths.weights if finished else None,
        "checkpoint": paths.checkpoint,
        "elapsed_s": session.stop_rule.elapsed_s(),
        "last": run.history[-1] if run.history else None,
    }


def train(
    cfg: TrainConfig,
    resume: Optional[str] = None,
    model_factory: Optional[ModelFactory] = None,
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
    session = open_session(cfg, stop_after_steps, progress)
    run, init_summary = build_run(cfg, session.device, model_factory or build_model, resume)
    dataset = PairDataset(run.sampler)
    net = wrap_for_processes(run.model, session.device, session.ddp)
    session.stop_rule.start()  # the time limit counts training, not the setup above
    if session.ddp.main and init_summary:
        tqdm.write(f"backbone init: {init_summary}")
    stop = None
    while run.epoch < cfg.epochs and stop is None:
        stop = train_epoch(session, run, net, dataset)
        if session.ddp.main:
            save_torch_atomic(run.payload(cfg), session.paths.checkpoint)
    return finish(session, run, stop)
