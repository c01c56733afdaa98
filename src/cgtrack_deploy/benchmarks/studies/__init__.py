"""The studies: research scripts that produce benchmarks/results/*.md, one entry point each, run from a source
checkout (`python -m cgtrack_deploy.benchmarks.studies.NAME --help`):

- precision_report: accuracy and speed of each precision of a model, side by side (precision.md);
- calibration_study: which int8 calibration choices move the gate's p5 (precision.md);
- reacquire_report: the lost / re-acquire policy, calibrated and measured on exit clips (reacquire.md);
- live_bench: live sources end to end, capture to result, over loopback cameras and streams (live.md), with
  live_streams (the stand-ins: stamped clips, a UDP MPEG-TS sender, GStreamer's RTSP server, which rtsp_server
  runs under the system Python);
- cluster_bench: `cgtrack-eval run --cluster` on loopback Ray clusters against the local process pool
  (cluster.md);
- eval_speed: how long `cgtrack-eval score` takes on all of UAV123;
- point_init: a track started from a tap (point_box.py) against the exact box and the radius's box (drone.md).

A study may use any room of the package, the product of benchmarks/ (cgtrack-bench) included; no module of the
product imports a study (tests/test_layout.py).
"""
