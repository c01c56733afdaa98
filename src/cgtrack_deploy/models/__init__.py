"""PyTorch CGTrack (needs torch): the reference every exported model is checked against."""

from .build import RandomWeightsWarning, build_cgtrack
from .cgtrack import CGTrack
from .checkpoint import load_checkpoint, save_checkpoint
from .fuse import fuse_model

__all__ = ["CGTrack", "build_cgtrack", "fuse_model", "load_checkpoint", "save_checkpoint", "RandomWeightsWarning"]
