"""Runtime backends behind one Network interface (base.py) and one registry (registry.py)."""

from .base import Network
from .registry import RUNTIMES, file_kind, get_runtime, open_network, runtime_names

__all__ = ["Network", "RUNTIMES", "file_kind", "get_runtime", "open_network", "runtime_names"]
