"""Lost and re-acquired: the policy a Tracker follows when its target leaves the view (docs/reacquire.md).

Without a policy the tracker is the paper's: it follows the best cell of a crop around its last box, whatever
the score. With one, after ``lost_after`` frames in a row under the contract's lost threshold it declares the
target LOST and stops following the background: each frame it runs the network on at most ``crops_per_frame`` search
crops tiled over the frame at the target's last confident scale, starting around its last confident position
and reaching one ring of tiles further each sweep, with the ORIGINAL template. A crop whose raw score peak
reaches ``threshold`` and whose box looks like the initial target (``min_similarity``, below) is a candidate; it
is tracked locally and re-acquired once ``confirm_frames`` frames in a row (the first included) pass both tests,
so one bright frame on a distractor does not steal the track. While TRACKING, a box whose similarity() to the
initial box is under ``identity_floor`` counts as a low frame too, so a track that has jumped to a look-alike
scoring as high as the target becomes LOST after ``lost_after`` frames. Torch-free; the network calls go through
the tracker's own crop / decode / map-back path.

Where to look first: each LOST frame, before any network call, the initial box's appearance is correlated with the
whole frame at the target's scale (``appearance_map``, the same measure as similarity(), a few resizes and one
template match). Up to ``probes_per_frame`` of the frame's calls go to crops centred on the best such spots whose
correlation reaches ``min_similarity`` (a spot under it could not pass the appearance test anyway), the rest to the
tile sweep; a probed spot that yields no candidate is skipped for PROBE_MEMORY frames. A returning target is then
found in the frames it takes to come into view, not in the frames a sweep takes to reach it, and a look-alike,
unlike the target in appearance, is not probed at all.

Why an appearance test: CGTrack's score says "a target-like object is here", not "this target": a second object
of the same kind scores as high as the target (measured in docs/reacquire.md). The test is the normalised
cross-correlation of the candidate box and the initial box, both resampled to APPEARANCE_SIZE pixels a side, best
of the candidate shifted by up to SHIFT of its size (decoded boxes are a few pixels off): cheap (no network call)
and blind to scale, but not to pose or lighting changes, which the synthetic clips lack.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Callable, Deque, List, Optional, Tuple, Union

import cv2
import numpy as np

from .errors import InputError
from .processing import crop_side

Box = Tuple[float, float, float, float]
# locate(around, windowed) -> (box in the image, score): one network call on the search crop centred on `around`
Locate = Callable[[Box, bool], Tuple[Box, float]]

TRACKING, LOST = "tracking", "lost"
APPEARANCE_SIZE = 8
SHIFT = 0.125
SIZE_MEMORY = 15  # confident frames whose box sizes give the scale searched at
PROBE_MEMORY = 15  # searching frames a probed spot that gave no candidate is skipped (half a second at 30 fps)
# sizes, relative to the target's last scale, at which the appearance is looked for (its scale drifts while away)
PROBE_SCALES = tuple(1.12**k for k in (-2, -1, 0, 1, 2))


@dataclass(frozen=True)
class ReacquirePolicy:
    """What the tracker does after losing its target. The defaults are DEFAULT_POLICY: lost_after, threshold,
    min_similarity and identity_floor calibrated on held-out clips with the trained CGTrack-T
    (benchmarks/results/reacquire.md), confirm_frames, crops_per_frame and overlap chosen (docs/reacquire.md)."""

    lost_after: int = 2  # consecutive low frames (under the lost threshold or the identity floor) that make it LOST
    threshold: float = 0.3  # raw score peak a search crop needs to propose a candidate
    confirm_frames: int = 2  # consecutive frames passing (the proposing one included) to re-acquire
    crops_per_frame: int = 2  # network calls per frame while LOST (the bound; tracking costs 1)
    overlap: float = 0.5  # share of a crop's side two neighbouring tiles share
    min_similarity: float = 0.3  # similarity() to the initial box a candidate needs (-1: no appearance test)
    # similarity() to the initial box under which a TRACKING frame counts as low, like a low score (-1: off)
    identity_floor: float = 0.15
    # of the crops_per_frame calls of a LOST frame, how many go to the spots that look most like the initial box
    # (0: the tile sweep alone)
    probes_per_frame: int = 1

    def __post_init__(self):
        for name in ("lost_after", "confirm_frames", "crops_per_frame"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"ReacquirePolicy {name}={value!r}: must be an integer >= 1")
        probes = self.probes_per_frame
        if isinstance(probes, bool) or not isinstance(probes, int) or not 0 <= probes <= self.crops_per_frame:
            raise InputError(f"ReacquirePolicy probes_per_frame={probes!r}: must be an integer in [0, crops_per_frame]")
        if not (isinstance(self.threshold, (int, float)) and 0 < self.threshold <= 1):
            raise InputError(f"ReacquirePolicy threshold={self.threshold!r}: must be a number in (0, 1]")
        if not (isinstance(self.overlap, (int, float)) and 0 <= self.overlap < 1):
            raise InputError(f"ReacquirePolicy overlap={self.overlap!r}: must be a number in [0, 1)")
        for name in ("min_similarity", "identity_floor"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not -1 <= value <= 1:
                raise InputError(f"ReacquirePolicy {name}={value!r}: must be a number in [-1, 1]")


DEFAULT_POLICY = ReacquirePolicy()


def resolve_policy(reacquire: Union[None, bool, ReacquirePolicy]) -> Optional[ReacquirePolicy]:
    """None or False: no policy; True: DEFAULT_POLICY; a ReacquirePolicy: itself."""
    if reacquire is None or reacquire is False:
        return None
    if reacquire is True:
        return DEFAULT_POLICY
    if isinstance(reacquire, ReacquirePolicy):
        return reacquire
    raise TypeError(f"reacquire={reacquire!r}: expected None, True, False or a ReacquirePolicy")


def appearance(frame: np.ndarray, box: Box) -> Optional[np.ndarray]:
    """The part of the box inside the frame, resampled to APPEARANCE_SIZE x APPEARANCE_SIZE, as a zero-mean
    unit vector (None when less than 2 x 2 pixels of it are inside the frame, or it is uniform)."""
    x, y, w, h = box
    x1, y1 = max(0, int(round(x))), max(0, int(round(y)))
    x2, y2 = min(frame.shape[1], int(round(x + w))), min(frame.shape[0], int(round(y + h)))
    if x2 - x1 < 2 or y2 - y1 < 2:
        return None
    patch = cv2.resize(frame[y1:y2, x1:x2], (APPEARANCE_SIZE, APPEARANCE_SIZE), interpolation=cv2.INTER_AREA)
    vector = patch.astype(np.float32).ravel()
    vector -= vector.mean()
    norm = float(np.linalg.norm(vector))
    return vector / norm if norm > 0 else None


def similarity(reference: Optional[np.ndarray], frame: np.ndarray, box: Box) -> float:
    """Best correlation in [-1, 1] of appearance() at the box shifted by -SHIFT, 0, +SHIFT of its size on each axis
    with a reference appearance; -1 when none is defined."""
    if reference is None:
        return -1.0
    x, y, w, h = box
    best = -1.0
    for dy in (-SHIFT, 0.0, SHIFT):
        for dx in (-SHIFT, 0.0, SHIFT):
            found = appearance(frame, (x + dx * w, y + dy * h, w, h))
            if found is not None:
                best = max(best, float(np.dot(reference, found)))
    return best


def appearance_map(
    reference: Optional[np.ndarray], frame: np.ndarray, size: Tuple[float, float]
) -> Optional[Tuple[np.ndarray, float, float]]:
    """similarity()'s correlation (without its shifts) of the reference appearance with every box of `size` in the
    frame, on a grid of 1/APPEARANCE_SIZE of the box: (map, step_x, step_y), the box of map cell (i, j) being
    (j * step_x, i * step_y, *size). None without a reference or when the frame is under APPEARANCE_SIZE boxes.

    The frame is resampled once so that a box becomes APPEARANCE_SIZE pixels a side; the correlation with the
    zero-mean unit-norm reference is then one template match, normalised by each window's own spread.
    """
    if reference is None:
        return None
    w, h = size
    step_x, step_y = w / APPEARANCE_SIZE, h / APPEARANCE_SIZE
    cols, rows = int(frame.shape[1] / step_x), int(frame.shape[0] / step_y)
    if cols < APPEARANCE_SIZE or rows < APPEARANCE_SIZE:
        return None
    small = cv2.resize(frame, (cols, rows), interpolation=cv2.INTER_AREA).astype(np.float32)
    if small.ndim == 2:
        small = small[:, :, None]
    channels = small.shape[2]
    if reference.size != APPEARANCE_SIZE * APPEARANCE_SIZE * channels:
        return None
    template = reference.reshape(APPEARANCE_SIZE, APPEARANCE_SIZE, channels).astype(np.float32)
    # sum over a window of (pixel - window mean) x reference = sum of pixel x reference (the reference has zero mean)
    dot = cv2.matchTemplate(small, template, cv2.TM_CCORR)
    ones = np.ones((APPEARANCE_SIZE, APPEARANCE_SIZE, channels), np.float32)
    total = cv2.matchTemplate(small, ones, cv2.TM_CCORR)
    squares = cv2.matchTemplate(small * small, ones, cv2.TM_CCORR)
    spread = squares - total * total / ones.size
    scores = np.where(spread > 1e-3, dot / np.sqrt(np.maximum(spread, 1e-3)), -1.0)
    return scores, step_x, step_y


class ProbeSpots:
    """Where the appearance says to look: the best appearance_map() spots over PROBE_SCALES x the target's scale,
    a spot probed without a candidate skipped for PROBE_MEMORY searching frames."""

    def __init__(self, reference: Optional[np.ndarray], min_similarity: float):
        self.reference = reference
        self.min_similarity = min_similarity
        self._skipped: List[Tuple[Box, int]] = []  # (box, searching frame up to which it is skipped)
        self.frame = 0

    def best(self, frame: np.ndarray, size: Tuple[float, float], n: int) -> List[Box]:
        """Up to n boxes, best correlation first, each reaching min_similarity, none centred within one box size
        of another or of a skipped spot."""
        self.frame += 1
        self._skipped = [spot for spot in self._skipped if spot[1] >= self.frame]
        if n < 1 or self.reference is None:
            return []
        spots: List[Tuple[float, Box]] = []
        for scale in PROBE_SCALES:
            scaled = (scale * size[0], scale * size[1])
            found = appearance_map(self.reference, frame, scaled)
            if found is not None:
                scores, step_x, step_y = found
                spots += _peaks(scores, step_x, step_y, scaled, n, self.min_similarity)
        spots.sort(key=lambda spot: -spot[0])
        chosen: List[Box] = []
        for _, box in spots:
            if len(chosen) == n:
                break
            if not any(_near(box, other) for other in chosen + [b for b, _ in self._skipped]):
                chosen.append(box)
        return chosen

    def failed(self, box: Box) -> None:
        self._skipped.append((box, self.frame + PROBE_MEMORY))


def _peaks(scores: np.ndarray, step_x: float, step_y: float, size, n: int, floor: float) -> List[Tuple[float, Box]]:
    """The n best cells of one appearance map reaching `floor`, none within one box size of another (n + a few, so
    that skipped spots still leave n)."""
    scores = scores.copy()
    out: List[Tuple[float, Box]] = []
    reach = APPEARANCE_SIZE  # one box size, in map cells
    while len(out) < n + 4:
        i, j = np.unravel_index(int(np.argmax(scores)), scores.shape)
        value = float(scores[i, j])
        if value < floor:
            break
        out.append((value, (float(j * step_x), float(i * step_y), float(size[0]), float(size[1]))))
        scores[max(0, i - reach + 1) : i + reach, max(0, j - reach + 1) : j + reach] = -1.0
    return out


def _near(a: Box, b: Box) -> bool:
    """Centres within one box size (the larger of the two) on both axes."""
    return abs((a[0] + 0.5 * a[2]) - (b[0] + 0.5 * b[2])) < max(a[2], b[2]) and abs(
        (a[1] + 0.5 * a[3]) - (b[1] + 0.5 * b[3])
    ) < max(a[3], b[3])


def search_tiles(anchor: Box, factor: float, height: int, width: int, overlap: float) -> List[Tuple[int, Box]]:
    """(ring, box) of every search tile: boxes of the anchor's size, centred on a grid through the anchor's centre.

    The grid step is (1 - overlap) x the search crop's side; a tile is kept when its centre lies within half a
    step of the frame, so the kept tiles' central parts cover the whole frame. Ring = Chebyshev distance from
    the anchor in steps; order: ring, then distance, then row-major.
    """
    x, y, w, h = anchor
    step = max(1.0, crop_side(anchor, factor) * (1.0 - overlap))
    cx, cy = x + 0.5 * w, y + 0.5 * h

    def steps(centre: float, size: int) -> range:
        return range(math.ceil((-0.5 * step - centre) / step), math.floor((size + 0.5 * step - centre) / step) + 1)

    cells = [(max(abs(i), abs(j)), i * i + j * j, j, i) for j in steps(cy, height) for i in steps(cx, width)]
    cells.sort()
    return [(ring, (cx + i * step - 0.5 * w, cy + j * step - 0.5 * h, w, h)) for ring, _, j, i in cells]


class TileSchedule:
    """The tiles to search, a few per frame: sweep s covers rings 0..s+1 (the search grows with time lost), and
    once a sweep covers the frame the next ones repeat it."""

    def __init__(self, tiles: List[Tuple[int, Box]]):
        self._tiles = tiles
        self._rings = max(ring for ring, _ in tiles)
        self._sweep = 0
        self._queue: List[Box] = []

    @property
    def size(self) -> int:
        return len(self._tiles)

    def take(self, n: int) -> List[Box]:
        taken: List[Box] = []
        while len(taken) < min(n, self.size):
            if not self._queue:
                reach = min(self._sweep + 1, self._rings)
                self._queue = [box for ring, box in self._tiles if ring <= reach]
                self._sweep += 1
            taken.append(self._queue.pop(0))
        return taken


class Reacquirer:
    """The per-sequence state of a ReacquirePolicy, started on the initial frame and box; ``step`` once per frame
    (Tracker.track)."""

    def __init__(
        self, policy: ReacquirePolicy, lost_threshold: float, search_factor: float, frame: np.ndarray, box: Box
    ):
        self.policy = policy
        self.lost_threshold = lost_threshold
        self.search_factor = search_factor
        self.frame_hw = frame.shape[:2]
        self.reference = appearance(frame, box)
        self.state = TRACKING
        self.last_confident = box  # the last box that was not a low frame (the init box at first)
        # The target's scale: the median size of the last SIZE_MEMORY such boxes clear of the frame's border.
        self._sizes: Deque[Tuple[float, float]] = deque([(box[2], box[3])], maxlen=SIZE_MEMORY)
        self.calls = 0  # network calls of the last step
        self.last_similarity: Optional[float] = None  # identity check of the last TRACKING frame passing the score
        self._low = 0  # consecutive low frames
        self._schedule: Optional[TileSchedule] = None
        self._probes: Optional[ProbeSpots] = None
        self._candidate: Optional[Box] = None
        self._confirmed = 0

    def step(self, frame: np.ndarray, locate: Locate, box: Box) -> Tuple[Box, float]:
        """One frame: (box to report, score). While LOST the box is last_confident, which is not to be published."""
        self.calls = 0
        if self.state == TRACKING:
            return self._track(frame, locate, box)
        return self._search(frame, locate)

    def _passes(self, frame: np.ndarray, box: Box, score: float) -> bool:
        policy = self.policy
        if score < policy.threshold:
            return False
        # a uniform initial box has no appearance to compare with: the score decides alone
        return self.reference is None or similarity(self.reference, frame, box) >= policy.min_similarity

    def _call(self, locate: Locate, around: Box, windowed: bool) -> Tuple[Box, float]:
        self.calls += 1
        return locate(around, windowed)

    def _same_target(self, frame: np.ndarray, box: Box) -> bool:
        """The identity check while tracking: a high score on a look-alike is no sighting of the target."""
        floor = self.policy.identity_floor
        if self.reference is None or floor <= -1:
            return True
        self.last_similarity = similarity(self.reference, frame, box)
        return self.last_similarity >= floor

    def undecodable(self) -> None:
        """A frame whose network output could not be decoded (NaN): a low frame while tracking, so that enough of
        them in a row start the search; nothing changes while lost."""
        if self.state == TRACKING:
            self._low_frame()

    def _track(self, frame: np.ndarray, locate: Locate, box: Box) -> Tuple[Box, float]:
        found, score = self._call(locate, box, True)
        if score >= self.lost_threshold and self._same_target(frame, found):
            self._low = 0
            self._confident(found)
            return found, score
        if self._low_frame():
            return self.last_confident, score
        return found, score  # still following locally, as the paper's tracker does

    def _low_frame(self) -> bool:
        """Count a low frame; after policy.lost_after of them in a row, go LOST and plan the search (True)."""
        self._low += 1
        if self._low < self.policy.lost_after:
            return False
        self.state = LOST
        height, width = self.frame_hw
        x, y, w, h = self.last_confident
        sw, sh = self.last_size
        anchor = (x + 0.5 * (w - sw), y + 0.5 * (h - sh), sw, sh)
        tiles = search_tiles(anchor, self.search_factor, height, width, self.policy.overlap)
        self._schedule = TileSchedule(tiles)
        self._probes = ProbeSpots(
            self.reference if self.policy.min_similarity > -1 else None, self.policy.min_similarity
        )
        self._candidate, self._confirmed = None, 0
        return True

    def _search(self, frame: np.ndarray, locate: Locate) -> Tuple[Box, float]:
        assert self._schedule is not None and self._probes is not None, "LOST always has a schedule and probes"
        policy, best = self.policy, -math.inf
        if self._candidate is not None:
            found, score = self._call(locate, self._candidate, True)
            best = score
            if self._passes(frame, found, score):
                self._candidate, self._confirmed = found, self._confirmed + 1
                if self._confirmed >= policy.confirm_frames:
                    return self._reacquired(found, score)
                return self.last_confident, score
            self._candidate, self._confirmed = None, 0
        proposals = []
        # a probe is centred on where the target may be: decoded with the window, as a tracked crop, so that a
        # look-alike elsewhere in the crop does not take the peak
        spots = self._probes.best(
            frame, self.last_size, min(policy.probes_per_frame, policy.crops_per_frame - self.calls)
        )
        for spot in spots:
            found, score = self._call(locate, spot, True)
            best = max(best, score)
            if self._passes(frame, found, score):
                proposals.append((score, found))
            else:
                self._probes.failed(spot)
        for tile in self._schedule.take(policy.crops_per_frame - self.calls):
            found, score = self._call(locate, tile, False)
            best = max(best, score)
            if self._passes(frame, found, score):
                proposals.append((score, found))
        top = max(proposals, key=lambda p: p[0], default=None)
        if top is not None:
            self._candidate, self._confirmed = top[1], 1
            if policy.confirm_frames == 1:
                return self._reacquired(top[1], top[0])
        return self.last_confident, best

    def _confident(self, box: Box) -> None:
        self.last_confident = box
        x, y, w, h = box
        height, width = self.frame_hw
        if x >= 1 and y >= 1 and x + w <= width - 1 and y + h <= height - 1:  # a box clipped by the border is not
            self._sizes.append((w, h))  # the target's size, only the part of it still in view

    @property
    def last_size(self) -> Tuple[float, float]:
        """The target's scale as the search uses it: the median size of the recent confident boxes."""
        widths, heights = zip(*self._sizes)
        return float(np.median(widths)), float(np.median(heights))

    def _reacquired(self, box: Box, score: float) -> Tuple[Box, float]:
        self.state = TRACKING
        self._low = 0
        self._confident(box)
        self._schedule, self._probes, self._candidate, self._confirmed = None, None, None, 0
        return box, score
