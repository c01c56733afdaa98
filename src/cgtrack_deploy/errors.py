"""Exception types of the toolkit. Every message names the offending file, field or value."""


class CGTrackError(Exception):
    """Base class of every error this toolkit raises on purpose."""


class InputError(CGTrackError, ValueError):
    """An argument or setting is out of range or not one of its choices (a count below 1, an unknown name)."""


class ModelFileError(CGTrackError):
    """A model file is missing, unreadable, truncated or not the expected format."""


class MetadataError(ModelFileError):
    """A model file lacks the tracking contract, or its contract contradicts its graph."""


class SelfTestError(ModelFileError):
    """A model file's self-test (two tracking steps stored at export) gives other boxes than it says it should."""


class RuntimeUnavailableError(ModelFileError):
    """The runtime asked for is unknown, not installed, or cannot read this kind of model file."""


class FrameError(CGTrackError, ValueError):
    """A frame has the wrong type, dtype, shape or channel count, or changed size mid-sequence."""


class BoxError(CGTrackError, ValueError):
    """An initial box is non-finite, empty, negative or entirely outside the frame."""


class NetworkOutputError(CGTrackError, RuntimeError):
    """The network returned NaN or infinite scores or boxes; the message names the frame."""


class TrackerStateError(CGTrackError, RuntimeError):
    """The tracker was used out of order (track before initialize)."""


class CheckpointError(CGTrackError):
    """A checkpoint is unreadable, unsafe, of another variant, or its shapes do not match the model."""


class OutputPathError(CGTrackError):
    """An output file exists (and replacing it was not asked for), or its directory is missing or not writable."""


class ValidationError(CGTrackError):
    """An exported model disagrees with its PyTorch reference; lists every failed check with its numbers."""

    def __init__(self, failures, report=None):
        self.failures = list(failures)
        self.report = report
        super().__init__("; ".join(self.failures))


class DatasetError(CGTrackError, ValueError):
    """A dataset file is missing or malformed; names the sequence, file and line."""


class BenchmarkError(CGTrackError):
    """A benchmark worker process failed, timed out, or was given inconsistent inputs."""


class SourceError(CGTrackError, ValueError):
    """A video file or frame folder is missing, unreadable or empty, or one of its frames cannot be decoded."""


class TimeLimitError(CGTrackError):
    """A training run reached its wall-time limit before its last step; its checkpoint continues it."""


class PreviewError(CGTrackError, ValueError):
    """A preview address is malformed, or the preview server cannot listen there (port in use, foreign host)."""


class LinkError(CGTrackError, ValueError):
    """A MAVLink endpoint, control-channel address or signing key file is malformed, missing or cannot be opened."""
