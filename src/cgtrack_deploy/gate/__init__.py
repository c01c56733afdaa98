"""The accuracy gate, below the exporter and the bench and torch-free: the held-out clips and their quality
(held_out), a tracker beside the fp32 tracker on them, from the same state each frame and free-running, and the
verdict (tracking), and the gate of a runtime's reduced arithmetic with its record in the model file
(arithmetic). The exporter gates its int8 files with it, `cgtrack-bench --gate` a runtime's arithmetic on a board
(docs/precision.md, The gate).
"""
