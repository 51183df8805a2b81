"""Streaming (SPEC section 8): sources of frames, the gravity filter's feed, the runner.

- :mod:`.frames` — the typed frames every source yields (image, K, IMU samples, truth).
- :mod:`.topics` — ROS 2 (realsense-ros) / Foxglove topic layouts and their detection.
- :mod:`.mcap_source` — frames from MCAP logs (ROS 2 cdr, Foxglove protobuf, our recordings).
- :mod:`.trajectory` — a flange camera's motion and the IMU it would feel.
- :mod:`.synthetic` — the live-like rendered source.
- :mod:`.runner` — frame by frame: gravity, pipeline, sinks; drops, timings, shutdown.

Sinks and recorders live in the top-level ``recorders`` package.
"""
