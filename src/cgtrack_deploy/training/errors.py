"""Exception types of training; both are CGTrackErrors, so cgtrack-train reports them as one line and exits 1."""

from __future__ import annotations

from cgtrack_deploy.errors import CGTrackError


class TrainingConfigError(CGTrackError, ValueError):
    """A training setting is out of range or does not fit the job (a batch that does not split over the processes)."""


class TrainingDivergedError(CGTrackError, FloatingPointError):
    """The loss became NaN or infinite; the message names the epoch and step."""
