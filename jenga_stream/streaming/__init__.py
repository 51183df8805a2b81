"""Streaming (SPEC section 8): sources of frames, the gravity filter's feed, the runner.

- :mod:`.frames` — the typed frames every source yields (image, K, IMU samples, truth).
- :mod:`.topics` — ROS 2 (realsense-ros) / Foxglove topic layouts and their detection.
- :mod:`.mcap` — frames from MCAP logs (ROS 2 cdr, Foxglove protobuf, our recordings): the
  source, its tolerant record reader, stamp order, schema adapters, TF, the IMU merge.
- :mod:`.images` — image messages to RGB, size caps checked before decoding.
- :mod:`.trajectory` — a flange camera's motion and the IMU it would feel.
- :mod:`.synthetic` — the live-like rendered source.
- :mod:`.runner` — frame by frame: gravity, pipeline, sinks; drops, timings, shutdown.
- :mod:`.record` — the one frozen record per frame that every sink reads.
- :mod:`.sink` — the protocols of a sink, a source and the pipeline, as the runner uses them.
- :mod:`.sink_thread`, :mod:`.sink_process` — the sinks off the frame loop.
- :mod:`.tracker`, :mod:`.selection_score` — pick identities across frames; scores against truth.
- :mod:`.run_summary` — what a run did (counts, stage-time quantiles), bounded in memory.
- :mod:`.fake_pipeline` — a stand-in pipeline (no weights) for tests, soaks, kill trials.

Sinks and recorders live in the top-level ``recorders`` package.
"""
