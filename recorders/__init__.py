"""Sinks and recorders: where frames and pipeline results go.

- :mod:`recorders.rerun_sink` — every stage to Rerun (.rrd and/or a viewer on 127.0.0.1);
  :mod:`recorders.rerun_viewer` — where the recording goes and the viewer's layout.
- :mod:`recorders.mcap_sink` — the annotated output MCAP in Foxglove schemas.
- :mod:`recorders.renderings` — fate masks and code mosaic as palette PNGs.
- :mod:`recorders.style` — fate colours and labels, log levels, code colours, the mosaic.
- :mod:`recorders.world` — the 3D world frame both sinks draw in.
- :mod:`recorders.ros2_msgs` — ROS 2 message definitions (realsense-ros layout) for cdr.
- :mod:`recorders.input_recorder` — a source's input side to MCAP (ROS 2 or Foxglove form).
"""

import os

# The Rerun SDK allocates with mimalloc, which by default keeps freed pages for a while
# before returning them: a long .rrd run then held ~60-100 MB more RSS than it used
# (bench/soak.py). Returning them at once keeps memory flat. Read when rerun_bindings
# loads, so it is set before any sink imports rerun; an explicit setting wins.
os.environ.setdefault("MIMALLOC_PURGE_DELAY", "0")
