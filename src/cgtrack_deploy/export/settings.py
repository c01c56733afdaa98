"""ExportSettings: what an export is asked to make (format, layout, precision, tolerances, int8 calibration and
gate), checked once, before any slow work.

`cgtrack-export` builds one from its options and `export_model` takes one (or builds it from its keyword
arguments), so both refuse the same bad values with the same one-line errors. The messages name the command-line
flags, as the int8 settings' own checks do.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Tuple

from cgtrack_deploy.errors import InputError
from cgtrack_deploy.gate.tracking import GateThresholds

from . import reduced_precision
from .calibration import CalibrationSource, parse_source
from .formats import ExportFormat, check_export_args, default_output_name
from .int8_fallback import DEFAULT_FALLBACK_BLOCKS, Int8Settings
from .quantize import QuantOptions


@dataclass(frozen=True)
class ExportSettings:
    """The choices of one export; the int8 ones (calibration_*, gate_*, fallback_blocks) count for int8 only.

    atol and box_tol_px default to the precision's tolerances (reduced_precision.TOLERANCES). calibration_source
    and gate_on are calibration sources (calibration.parse_source); gate_on is footage the gate tracks instead of
    a held-out part of the calibration source. validate=False skips the PyTorch validation and the int8 gate.
    """

    fmt: str = "onnx"
    opset: int = 17
    simplify: bool = True
    layout: str = "default"
    validate: bool = True
    atol: Optional[float] = None
    box_tol_px: Optional[float] = None
    keep_failed: bool = False
    force: bool = False
    precision: str = "fp32"
    calibration_source: str = "synthetic"
    calibration_frames: int = 100
    calibration_method: str = "minmax"
    gate_clips: int = 12
    gate_frames: int = 40
    gate_thresholds: GateThresholds = GateThresholds()
    gate_on: Optional[str] = None
    gate_user_frames: int = 150
    fallback_blocks: int = DEFAULT_FALLBACK_BLOCKS
    # what the checks derive, kept so that nothing is parsed twice
    export_format: ExportFormat = field(init=False, repr=False, compare=False)
    int8: Optional[Int8Settings] = field(init=False, repr=False, compare=False)
    calibration: Optional[CalibrationSource] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.layout == "opencv" and str(self.fmt).lower() != "onnx":
            raise InputError(
                f"--opencv needs --format onnx: layout 'opencv' is only available for ONNX (cv2.TrackerVit reads "
                f"ONNX), not {self.fmt}"
            )
        export_format = check_export_args(self.fmt, self.layout, self.opset, self.precision)
        for flag, value in (("--atol", self.atol), ("--box-tol", self.box_tol_px)):
            if value is not None and not value > 0:
                raise InputError(f"{flag} {value} must be positive")
        int8, calibration = self._check_int8() if self.precision == "int8" else (None, None)
        object.__setattr__(self, "export_format", export_format)
        object.__setattr__(self, "int8", int8)
        object.__setattr__(self, "calibration", calibration)

    def _check_int8(self) -> Tuple[Int8Settings, CalibrationSource]:
        calibration = parse_source(self.calibration_source)  # SourceError naming what is wrong with it
        if self.gate_on is not None:
            parse_source(self.gate_on)
        p5 = self.gate_thresholds.min_p5_iou
        if not 0 <= p5 <= 1:
            raise InputError(f"--gate-p5 {p5}: must be in [0, 1]")
        int8 = Int8Settings(
            calibration=self.calibration_source,
            calibration_frames=self.calibration_frames,
            options=QuantOptions(method=self.calibration_method),
            gate_clips=self.gate_clips,
            gate_frames=self.gate_frames,
            thresholds=self.gate_thresholds,
            gate_on=self.gate_on,
            gate_user_frames=self.gate_user_frames,
            blocks=self.fallback_blocks,
        )
        return int8, calibration

    @property
    def tolerances(self) -> Tuple[float, float]:
        """(atol, box_tol_px) of the validation against PyTorch: as given, else the precision's."""
        default_atol, default_box_tol = reduced_precision.TOLERANCES[self.precision]
        return (
            default_atol if self.atol is None else self.atol,
            default_box_tol if self.box_tol_px is None else self.box_tol_px,
        )

    @property
    def contract_opset(self) -> Optional[int]:
        """The opset the file's contract records: none for a format without one (TorchScript)."""
        return self.opset if self.export_format.has_opset else None

    def output_name(self, variant: str) -> str:
        """The file name an export of `variant` gets when no output path is given (formats.default_output_name)."""
        return default_output_name(variant, self.export_format, self.layout, self.precision)
