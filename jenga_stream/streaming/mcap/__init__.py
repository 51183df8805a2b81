"""Frames from MCAP logs: ROS 2 bags (cdr), Foxglove files (protobuf + JSON), our recordings.

- :mod:`.source` — :class:`McapSource`, the frame loop, and ``time_range``;
- :mod:`.records` — the tolerant record reader under it (truncated, damaged files);
- :mod:`.clock` — stamp order and clock jumps;
- :mod:`.messages` — schema adapters (stamps, vectors, images, K, truth);
- :mod:`.tf` — the TF tree (``cam_from_imu`` from ``/tf_static``);
- :mod:`.imu_merge` — IMU samples per frame, split accel/gyro topics merged.
"""

from jenga_stream.streaming.mcap.source import McapSource, time_range

__all__ = ["McapSource", "time_range"]
