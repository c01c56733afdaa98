"""The tracking loop (docs/design.md, Tracking) around any Network (cgtrack_deploy.runtimes).

A Tracker owns no network code: it takes a Network (callable ``(template, search) -> {role: array}`` carrying
its ModelContract) and does everything else with processing.py, configured from that contract alone. Two
trackers over the same frames therefore differ only in their networks.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Dict, Optional, Sequence, Tuple, Union

import numpy as np

from . import processing, selftest
from .config import OUTPUT_ROLES
from .errors import BoxError, FrameError, MetadataError, NetworkOutputError, TrackerStateError
from .reacquire import LOST, TRACKING, ReacquirePolicy, Reacquirer, resolve_policy
from .runtimes.base import Network
from .runtimes.registry import DEFAULT_RUNTIME, open_network

log = logging.getLogger("cgtrack_deploy")

# Template scale adaptation of a loose start (initialize(..., adapt=True)): during the first ADAPT_FRAMES frames,
# a confident box whose side (sqrt of its area) differs from the template's by more than ADAPT_TOLERANCE becomes
# the template, its side kept within ADAPT_BOUND of the starting box's.
ADAPT_FRAMES = 5
ADAPT_TOLERANCE = 1.15
ADAPT_BOUND = (0.4, 1.6)


@dataclass
class Timings:
    """Seconds spent in ``track`` calls, split into network and pre/post-processing (crop+normalise / decode)."""

    frames: int = 0
    network_s: float = 0.0
    preprocess_s: float = 0.0
    postprocess_s: float = 0.0
    initialize_s: float = 0.0
    network_calls: int = 0

    @property
    def prepost_s(self) -> float:
        return self.preprocess_s + self.postprocess_s

    @property
    def total_s(self) -> float:
        return self.network_s + self.prepost_s

    def per_frame_ms(self) -> Dict[str, float]:
        n = max(self.frames, 1)
        return {
            "network": 1e3 * self.network_s / n,
            "preprocess": 1e3 * self.preprocess_s / n,
            "postprocess": 1e3 * self.postprocess_s / n,
            "total": 1e3 * self.total_s / n,
        }


def check_frame(frame, expected_hw: Optional[Tuple[int, int]] = None, min_side: float = 1) -> np.ndarray:
    """Return the frame as a C-contiguous HxWx3 uint8 array or raise FrameError naming what is wrong."""
    if not isinstance(frame, np.ndarray):
        raise FrameError(f"frame is a {type(frame).__name__}, expected a numpy array HxWx3 uint8")
    if frame.dtype != np.uint8:
        raise FrameError(f"frame has dtype {frame.dtype}, expected uint8 (HxWx3)")
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise FrameError(f"frame has shape {frame.shape}, expected HxWx3 (3 colour channels)")
    if frame.shape[0] < min_side or frame.shape[1] < min_side:
        raise FrameError(
            f"frame is {frame.shape[1]}x{frame.shape[0]} (WxH), smaller than the smallest box the "
            f"tracker keeps ({min_side:g} px a side)"
        )
    if expected_hw is not None and frame.shape[:2] != expected_hw:
        raise FrameError(
            f"frame size changed mid-sequence: {frame.shape[1]}x{frame.shape[0]} (WxH), "
            f"the sequence started at {expected_hw[1]}x{expected_hw[0]}"
        )
    if not frame.flags.c_contiguous:
        frame = np.ascontiguousarray(frame)
    return frame


def check_init_box(box_xywh: Sequence[float], height: int, width: int) -> Tuple[float, float, float, float]:
    box = processing.check_box(box_xywh, "initial box")
    x, y, w, h = box
    if x + w <= 0 or y + h <= 0 or x >= width or y >= height:
        raise BoxError(f"initial box {box!r} lies entirely outside the {width}x{height} frame")
    return box


class Tracker:
    """Single-object tracker: ``initialize(frame, box)`` once, then ``box, score = track(frame)`` per frame.

    Frames are HxWx3 uint8 in ``channel_order`` ("BGR" by default, as OpenCV reads them); the crops are converted
    to the channel order the network declares in its contract. Boxes are (x, y, w, h) floats in image pixels.
    ``score`` is the network's peak score at the chosen cell; ``state`` is "lost" when it is below the contract's
    lost threshold (the box is still updated, as in OSTrack/HiT), else "tracking"; ``lost`` is state == "lost".

    ``reacquire`` (a ReacquirePolicy, True for reacquire.DEFAULT_POLICY; default None: the paper's tracker) adds
    the lost / re-acquired behaviour of docs/reacquire.md: "lost" after the policy's lost_after low frames in a
    row (a score under the lost threshold, or a box unlike the initial one: the identity check), then a search
    over the frame with at most crops_per_frame network calls per frame until a re-acquisition is confirmed.
    While lost, track() returns the last confidently tracked box, which is not to be published.
    """

    def __init__(
        self,
        network: Network,
        channel_order: str = "BGR",
        reacquire: Union[None, bool, ReacquirePolicy] = None,
    ):
        self.network = network
        self.contract = c = network.contract
        self.source = network.source
        self.channel_order = processing.check_channel_order(channel_order)
        self._window = processing.hann_window(c.feat_size) if c.decode["window"] == "hann" else None
        self.lost_threshold = c.lost_threshold
        self._expected = {role: tuple(c.outputs[role]["shape"]) for role in OUTPUT_ROLES}
        self._template = np.empty((1, 3, c.template_size, c.template_size), dtype=np.float32)
        self._search_crop = np.empty((c.search_size, c.search_size, 3), dtype=np.uint8)
        self._search = np.empty((1, 3, c.search_size, c.search_size), dtype=np.float32)
        self._state: Optional[Tuple[float, float, float, float]] = None
        self._frame_hw: Optional[Tuple[int, int]] = None
        self.frame_index = 0  # frames seen since initialize (0 = the init frame)
        self._adapt_left = 0  # frames of template scale adaptation still to come (initialize(adapt=True))
        self._start_side = 0.0
        self.template_side = 0.0  # side (sqrt of the area) of the box the template was cut from
        self.adaptations = 0  # times the template was re-cropped at an adapted scale since initialize
        self.score: Optional[float] = None
        self.reacquire = resolve_policy(reacquire)
        self._reacquirer: Optional[Reacquirer] = None
        self.timings = Timings()

    @classmethod
    def from_file(
        cls,
        path,
        runtime: Optional[str] = None,
        threads: int = 2,
        channel_order: str = "BGR",
        self_test: bool = True,
        reacquire: Union[None, bool, ReacquirePolicy] = None,
        **options,
    ) -> "Tracker":
        """Tracker over an exported model file; everything it needs is read from the file's contract.

        `runtime` picks the backend (default: onnxruntime for .onnx files; see runtimes.RUNTIMES), `options` go
        to it (e.g. spinning=True). The file's self-test runs first (two network calls) and a file that fails it
        is refused (SelfTestError); self_test=False skips it, which is logged. `reacquire`: as for Tracker.
        """
        network = open_network(path, runtime=runtime, threads=threads, **options)
        if self_test:
            run_self_test(network)
        else:
            log.warning("%s: self-test skipped (self_test=False): the file's contract is not proven", network.source)
        return cls(network, channel_order=channel_order, reacquire=reacquire)

    # --- state -------------------------------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        return self._state is not None

    @property
    def box(self) -> Optional[Tuple[float, float, float, float]]:
        return self._state

    @property
    def state(self) -> str:
        """ "tracking" or "lost" (then the box track() returned is not a sighting of the target: do not publish it)."""
        if self._reacquirer is not None:
            return self._reacquirer.state
        return LOST if self.score is not None and self.score < self.lost_threshold else TRACKING

    @property
    def lost(self) -> bool:
        return self.state == LOST

    def reset_timings(self) -> None:
        self.timings = Timings()

    # --- tracking ----------------------------------------------------------------------------------------
    def _normalize(self, crop: np.ndarray, out: np.ndarray) -> np.ndarray:
        c = self.contract
        return processing.normalize(crop, c.mean, c.std, self.channel_order, c.channel_order, out=out)

    def initialize(self, frame: np.ndarray, box_xywh: Sequence[float], adapt: bool = False) -> None:
        """Crop and normalise the template from the first frame and the target's box there. adapt=True: the box
        may be loose (a tap, a hand-drawn rectangle); the template's scale follows the network's boxes during the
        first ADAPT_FRAMES frames, within ADAPT_BOUND of this box's side."""
        self._set_template(frame, box_xywh)
        assert self._state is not None
        self._adapt_left = ADAPT_FRAMES if adapt else 0
        self._start_side = math.sqrt(self._state[2] * self._state[3])
        self.template_side = self._start_side
        self.adaptations = 0

    def _set_template(self, frame: np.ndarray, box_xywh: Sequence[float]) -> None:
        t0 = time.perf_counter()
        frame = check_frame(frame, min_side=self.contract.min_box_size)
        height, width = frame.shape[:2]
        box = check_init_box(box_xywh, height, width)
        c = self.contract
        crop, _ = processing.sample_target(frame, box, c.template_factor, c.template_size)
        self._normalize(crop, self._template)
        self._frame_hw = (height, width)
        self._state = box
        self.frame_index = 0
        self.score = None
        if self.reacquire is not None:
            self._reacquirer = Reacquirer(self.reacquire, self.lost_threshold, c.search_factor, frame, box)
        self.timings.initialize_s += time.perf_counter() - t0

    def look(self, frame: np.ndarray, box_xywh: Sequence[float]) -> Tuple[Tuple[float, float, float, float], float]:
        """Template from `box_xywh` of `frame`, then one network call on that same frame around the box: the
        network's own box of what the template holds, and its score (point_box.py). Leaves the tracker
        initialised on `box_xywh`."""
        self.initialize(frame, box_xywh)
        assert self._state is not None
        return self._locate(check_frame(frame), self._state, True)

    def _adapt(self, frame: np.ndarray, box: Tuple[float, float, float, float], score: float) -> None:
        self._adapt_left -= 1
        if score < self.lost_threshold:
            return
        low, high = ADAPT_BOUND
        side = min(max(math.sqrt(box[2] * box[3]), low * self._start_side), high * self._start_side)
        if max(side, self.template_side) / min(side, self.template_side) < ADAPT_TOLERANCE:
            return
        scale = side / math.sqrt(box[2] * box[3])
        cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
        w, h = box[2] * scale, box[3] * scale
        adapted = (cx - w / 2, cy - h / 2, w, h)
        left = self._adapt_left
        self._set_template(frame, adapted)  # a fresh re-acquire state: its identity reference is the new box
        self._adapt_left, self.template_side = left, side
        self.frame_index = ADAPT_FRAMES - left
        self.adaptations += 1

    def track(self, frame: np.ndarray) -> Tuple[Tuple[float, float, float, float], float]:
        """Locate the target in the next frame: returns ((x, y, w, h), score).

        With a re-acquire policy, while ``state == "lost"`` the box is the last confidently tracked one and the
        score the best of this frame's search crops. Raises NetworkOutputError (naming the frame) if the network
        returns NaN or infinite values.
        """
        if self._state is None:
            raise TrackerStateError("track() called before initialize(frame, box)")
        t0 = time.perf_counter()
        frame = check_frame(frame, expected_hw=self._frame_hw)
        self.timings.preprocess_s += time.perf_counter() - t0
        self.frame_index += 1
        if self._reacquirer is None:
            box, score = self._locate(frame, self._state, True)
        else:
            box, score = self._reacquirer.step(
                frame, lambda around, windowed: self._locate(frame, around, windowed), self._state
            )
        self._state = box
        self.score = score
        self.timings.frames += 1
        if self._adapt_left > 0:
            self._adapt(frame, box, score)
        return box, score

    def skip_undecodable(self) -> None:
        """After track() raised NetworkOutputError: count that frame as one on which the target was not seen (the
        box stays the last one; with re-acquisition, a low frame). A live loop goes on from here; a file run
        stops at the error instead."""
        self.score = None
        if self._reacquirer is not None:
            self._reacquirer.undecodable()

    def _locate(
        self, frame: np.ndarray, around: Tuple[float, float, float, float], windowed: bool
    ) -> Tuple[Tuple[float, float, float, float], float]:
        """One network call on the search crop centred on `around`: (box in the image, clipped; peak score).

        windowed=False decodes the raw score map (a search tile, where the target may be anywhere in the crop).
        """
        t0 = time.perf_counter()
        c = self.contract
        _, resize_factor = processing.sample_target(
            frame, around, c.search_factor, c.search_size, out=self._search_crop
        )
        self._normalize(self._search_crop, self._search)
        t1 = time.perf_counter()
        outputs = self.network(self._template, self._search)
        t2 = time.perf_counter()
        self._check_outputs(outputs)
        window = self._window if windowed else None
        box_in_crop, score = processing.decode(outputs["score"], outputs["offset"], outputs["size"], window)
        box = processing.map_box_back(box_in_crop, around, c.search_size, resize_factor)
        assert self._frame_hw is not None, "initialize() sets the frame size before track()"
        height, width = self._frame_hw
        box = processing.clip_box(box, height, width, c.min_box_size)
        t3 = time.perf_counter()
        tm = self.timings
        tm.network_calls += 1
        tm.preprocess_s += t1 - t0
        tm.network_s += t2 - t1
        tm.postprocess_s += t3 - t2
        return box, score

    def _check_outputs(self, outputs: Dict[str, np.ndarray]) -> None:
        for role, shape in self._expected.items():
            array = outputs.get(role)
            if array is None or tuple(array.shape) != shape:
                got = None if array is None else tuple(array.shape)
                raise MetadataError(
                    f"{self.source}: network output {role!r} has shape {got}, the contract says {shape}"
                )
            if not np.isfinite(array).all():
                bad = int(np.size(array) - np.count_nonzero(np.isfinite(array)))
                raise NetworkOutputError(
                    f"{self.source}: frame {self.frame_index}: the network returned {bad} "
                    f"NaN or infinite value(s) in {role!r}; no box can be decoded"
                )


def run_self_test(network: Network) -> Dict[str, float]:
    """The file's stored self-test (selftest.run) through a fresh Tracker over `network`."""
    # export records a file's self-test under its kind's default runtime
    return selftest.run(Tracker(network, channel_order="BGR"), recorded_with=DEFAULT_RUNTIME.values())
