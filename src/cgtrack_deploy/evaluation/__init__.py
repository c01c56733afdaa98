"""Benchmark evaluation, torch-free: `cgtrack-eval run` tracks a benchmark with an ONNX model,
`cgtrack-eval score` scores result folders (docs/evaluation.md).

Modules: datasets (readers of the UAV123, UAV123@10fps, UAVTrack112, OTB100 and LaSOT layouts), protocols (the
conventions of pytracking, pysot-toolkit and the got10k toolkit, each reproduced exactly), metrics (vectorised
measures and per-sequence curves), scoring (result folders under a protocol), runner (resumable, parallel
tracking), report (Markdown / JSON / PNG), cli. Box and label files are read by cgtrack_deploy.annotations,
sequences are cgtrack_deploy.sequence.Sequence objects.
"""
