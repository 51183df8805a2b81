"""Sinks and recorders: where frames and pipeline results go.

- :mod:`recorders.rerun_sink` — every stage to Rerun (.rrd and/or a viewer on 127.0.0.1).
- :mod:`recorders.mcap_sink` — the annotated output MCAP in Foxglove schemas.
- :mod:`recorders.ros2_msgs` — ROS 2 message definitions (realsense-ros layout) for cdr.
- :mod:`recorders.input_recorder` — a source's input side to MCAP (ROS 2 or Foxglove form).
"""
