"""Pair sampler: which frames of which sequence make a (template, search) training pair.

Every sample is a pure function of (seed, epoch, index): its own random generator is seeded from those three
numbers, so a run resumed from a checkpoint, a run with several data-loader workers and a multi-GPU run see the
same pairs, and the sampler's whole state is the position (epoch, next step) stored in the checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Iterable, List, Optional, Tuple, cast
from typing import Sequence as Seq

import numpy as np

from cgtrack_deploy.errors import DatasetError
from cgtrack_deploy.sequence import Sequence

from .processing import AugmentConfig, make_pair


@dataclass
class Source:
    """A dataset (list of sequences) and its share of the samples."""

    name: str
    sequences: List[Sequence]
    weight: float = 1.0


class PairSampler:
    def __init__(
        self,
        sources: Seq[Source],
        samples_per_epoch: int,
        max_gap: int = 200,
        seed: int = 0,
        augment: AugmentConfig = AugmentConfig(),
        max_tries: int = 100,
    ):
        sources = [s for s in sources if s.weight > 0]
        if not sources:
            raise DatasetError("no training data: give at least one dataset with a positive weight")
        for s in sources:
            if not s.sequences:
                raise DatasetError(f"dataset {s.name}: no sequences")
        self.sources = sources
        weights = np.asarray([s.weight for s in sources], dtype=np.float64)
        self.probabilities = weights / weights.sum()
        self.samples_per_epoch = int(samples_per_epoch)
        self.max_gap = int(max_gap)
        self.seed = int(seed)
        self.augment = augment
        self.max_tries = int(max_tries)

    def __len__(self) -> int:
        return self.samples_per_epoch

    def rng(self, epoch: int, index: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, int(epoch), int(index)])

    def choose_frames(self, sequence: Sequence, rng: np.random.Generator) -> Optional[Tuple[int, int]]:
        """Template frame among the visible ones; search frame visible and at most max_gap frames away."""
        visible = np.flatnonzero(sequence.visible)
        if len(visible) == 0:
            return None
        template = int(rng.choice(visible))
        near = visible[np.abs(visible - template) <= self.max_gap]
        return template, int(rng.choice(near))

    def sample(self, epoch: int, index: int) -> Dict[str, np.ndarray]:
        rng = self.rng(epoch, index)
        for _ in range(self.max_tries):
            source = self.sources[int(rng.choice(len(self.sources), p=self.probabilities))]
            sequence = source.sequences[int(rng.integers(len(source.sequences)))]
            frames = self.choose_frames(sequence, rng)
            if frames is None:
                continue
            t, s = frames
            template_image = sequence.load(t)
            search_image = template_image if s == t else sequence.load(s)
            pair = make_pair(template_image, sequence.gt[t], search_image, sequence.gt[s], rng, self.augment)
            if pair is not None:
                return pair
        raise DatasetError(
            f"no valid training pair after {self.max_tries} tries (epoch {epoch}, sample {index}); "
            f"are the boxes visible and inside the frames?"
        )

    def state_dict(self) -> Dict[str, object]:
        """What fixes the sample stream; the position in it (epoch, step) is stored next to it by the engine."""
        return {
            "seed": self.seed,
            "samples_per_epoch": self.samples_per_epoch,
            "max_gap": self.max_gap,
            "sources": [[s.name, len(s.sequences), float(s.weight)] for s in self.sources],
        }

    def check_state(self, state: Dict[str, object], where: str) -> None:
        """Refuse to resume onto a different sample stream (it would silently break reproducibility)."""
        mine = self.state_dict()
        for key, value in mine.items():
            theirs = state.get(key)
            if isinstance(value, list):
                # a list entry of the checkpoint's state holds rows (lists, or tuples to compare as lists)
                theirs = [list(v) for v in cast("Iterable[Iterable[object]]", theirs)] if theirs is not None else None
            if theirs != value:
                raise DatasetError(
                    f"{where}: sampler {key} was {theirs!r} in the checkpoint, now {value!r}; "
                    f"resume with the same data options"
                )
