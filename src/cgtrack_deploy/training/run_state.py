"""A training run's state as its checkpoint holds it: model, optimiser, lr schedule, sample stream, position in the
run, RNG and settings. cgtrack-train writes it each epoch (and when it stops early); --resume reads it back."""

from __future__ import annotations

import os
import random
from dataclasses import asdict, dataclass, field
from typing import Any, Dict, List

import torch

from cgtrack_deploy.errors import CheckpointError
from cgtrack_deploy.models.cgtrack import CGTrack

from .sampler import PairSampler
from .train_config import TrainConfig

CHECKPOINT_NAME = "checkpoint.pth"  # latest full training state (for --resume)
WEIGHTS_NAME = "model.pth"  # final weights only, loadable by build_cgtrack(checkpoint=...)
STATE_FIELDS = ("model", "optimizer", "scheduler", "sampler", "position", "rng", "train_config")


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
    for key in STATE_FIELDS:
        if key not in state:
            raise CheckpointError(
                f"resume checkpoint {path}: field '{key}' missing; is it a training checkpoint "
                f"written by cgtrack-train?"
            )
    return state


@dataclass
class TrainingRun:
    """The model and what moves with it from step to step; `epoch` and `step` are the next step to take."""

    model: CGTrack
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    sampler: PairSampler
    epoch: int = 0
    step: int = 0
    history: List[Dict[str, Any]] = field(default_factory=list)  # the log records, as log.jsonl holds them

    def steps_done(self, cfg: TrainConfig) -> int:
        return self.epoch * cfg.steps_per_epoch + self.step

    def move_past(self, step: int, cfg: TrainConfig) -> None:
        """Point at the step after `step`; after an epoch's last step that is the next epoch, whose lr the
        schedule sets."""
        if step + 1 == cfg.steps_per_epoch:
            self.scheduler.step()
            self.epoch, self.step = self.epoch + 1, 0
        else:
            self.step = step + 1

    def payload(self, cfg: TrainConfig) -> dict:
        """The checkpoint: this project's weights format plus everything --resume needs to continue bit-identically."""
        from cgtrack_deploy.models.checkpoint import FORMAT, FORMAT_VERSION

        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "config": dict(self.model.config),
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "sampler": self.sampler.state_dict(),
            "position": {"epoch": self.epoch, "step": self.step},
            "rng": rng_state(),
            "train_config": asdict(cfg),
            "weights_info": dict(getattr(self.model, "weights_info", {})),
            "history": self.history,
        }

    def restore(self, path: str) -> None:
        """Continue from the checkpoint at `path`; its sample stream must be the one this run's sampler draws."""
        state = load_training_state(path)
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.sampler.check_state(state["sampler"], path)
        self.epoch, self.step = int(state["position"]["epoch"]), int(state["position"]["step"])
        self.history = list(state.get("history", []))
        self.model.weights_info = dict(state.get("weights_info", {}))
        set_rng_state(state["rng"])
