"""A training run's settings. The defaults are the paper's recipe (OSTrack/HiT-style fine-tuning), stated here
once: `cgtrack-train` takes its option defaults from this class, and a checkpoint stores the settings it ran with.

The run's length is a number of optimisation steps, `total_steps` = epochs x (samples_per_epoch // batch_size);
`max_minutes` is a safety net on wall time that makes an unfinished run fail, never a way to end it shorter.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional

from .errors import TrainingConfigError
from .processing import AugmentConfig


@dataclass
class TrainConfig:
    variant: str = "t"
    output: str = ""  # run folder; empty: runs/cgtrack_<variant>
    data: List[Dict[str, object]] = field(default_factory=list)
    epochs: int = 300
    samples_per_epoch: int = 60000
    batch_size: int = 128  # global batch (split over the processes of a torchrun job)
    lr: float = 4e-5
    weight_decay: float = 1e-4
    lr_drop_at: float = 0.8  # lr x0.1 from this fraction of the epochs on
    grad_clip: float = 0.1  # OSTrack's GRAD_CLIP_NORM; 0 disables
    max_gap: int = 200
    seed: int = 0
    workers: int = 0
    threads: int = 0  # torch CPU threads; 0 leaves torch's default
    max_minutes: float = 0.0  # wall time after which an unfinished run fails (with its checkpoint); 0: no limit
    init: Optional[str] = None  # HiT or LeViT checkpoint for the backbone
    init_kind: str = "auto"
    fusion: str = "concat_se"
    head: str = "eg"
    eg_ratio: int = 2
    log_every: int = 10
    device: str = "auto"  # auto: CUDA when available, else CPU
    center_jitter: float = AugmentConfig.center_jitter  # search-region jitter (processing.AugmentConfig)
    scale_jitter: float = AugmentConfig.scale_jitter
    score_prior: float = 0.0  # >0: start the score head at this probability (CenterNet's bias init); 0: off

    def __post_init__(self):
        if self.batch_size < 1 or self.epochs < 1 or self.samples_per_epoch < self.batch_size:
            raise TrainingConfigError(
                f"need epochs >= 1 and samples_per_epoch ({self.samples_per_epoch}) >= batch_size "
                f"({self.batch_size}) >= 1"
            )
        if not self.max_minutes >= 0:
            raise TrainingConfigError(f"max_minutes={self.max_minutes}: must be >= 0 (0: no limit)")
        self.output = self.output or f"runs/cgtrack_{self.variant}"

    @property
    def steps_per_epoch(self) -> int:
        return self.samples_per_epoch // self.batch_size

    @property
    def total_steps(self) -> int:
        return self.epochs * self.steps_per_epoch

    @property
    def lr_drop_epoch(self) -> int:
        return max(1, int(round(self.epochs * self.lr_drop_at)))
