"""Reference numbers from the CGTrack paper's tables that a faithful model reproduces (docs/design.md, Counts).

Keyed by model configuration: (variant, fusion, head, eg_ratio). Used by the counts command and the tests.
"""

from __future__ import annotations

# paper_m: parameters printed in the paper (millions); visible: weights and biases of every Conv, Linear and
# BatchNorm that runs, attention-bias tables excluded; module: sum of model.parameters();
# paper_gmacs: the paper's thop figure; flop_counter_gmacs: torch FlopCounterMode FLOPs / 2.
MODEL_COUNTS = {
    ("t", "concat_se", "eg", 2): dict(
        paper_m=9.987, visible=9_986_645, module=10_001_205, paper_gmacs=1.165, flop_counter_gmacs=1.2195
    ),
    ("s", "concat_se", "eg", 2): dict(
        paper_m=11.421, visible=11_421_013, module=11_442_469, paper_gmacs=1.300, flop_counter_gmacs=1.3971
    ),
    ("b", "concat_se", "eg", 2): dict(
        paper_m=41.219, visible=41_219_189, module=41_247_901, paper_gmacs=4.324, flop_counter_gmacs=4.6166
    ),
    ("b", "add", "eg", 2): dict(paper_m=40.931, visible=40_931_317, paper_gmacs=4.315),
    ("b", "concat", "eg", 2): dict(paper_m=40.668, visible=40_668_277, paper_gmacs=4.323),
}

# Head-only rows (the paper's head ablation table): visible parameters of the LGCH head alone.
HEAD_COUNTS = {
    ("eg", 1): dict(paper_m=1.425, visible=1_425_477),
    ("eg", 2): dict(paper_m=2.665, visible=2_664_645, paper_gmacs=0.680),
    ("eg", 3): dict(paper_m=3.904, visible=3_903_813),
    ("eg", 4): dict(paper_m=5.143, visible=5_142_981),
    ("cbr", 2): dict(paper_m=2.935, visible=2_935_173, paper_gmacs=0.751),
}

# Visible-parameter split of whole models into backbone / HFC + reduce conv / head.
SPLITS = {
    "t": dict(backbone=7_000_208, fusion=321_792, head=2_664_645),
    "b": dict(backbone=37_577_392, fusion=977_152, head=2_664_645),
}
