"""Where the studies write: benchmarks/results/ of the source checkout they run from (an editable install)."""

from pathlib import Path

CHECKOUT = Path(__file__).resolve().parents[4]
RESULTS_DIR = CHECKOUT / "benchmarks" / "results"
