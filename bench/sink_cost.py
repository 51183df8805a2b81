"""What the sinks cost per frame, on the recorded frames, apart from the pipeline.

    python bench/sink_cost.py [--recording recordings/sample.mcap] [--frames 45]

The pipeline runs once over the recording; then, per frame, p50 / p90 of:
- the hand-off to the sink process: pickling the message that crosses to the child
  (what the pipeline's process pays), and its size;
- the child's side: unpickling it back into the record the sinks read;
- each sink's own ``write`` (Rerun to an .rrd, the annotated MCAP), in this process, and
  both for one record, one after the other, as the sink process runs them.
"""

from __future__ import annotations

import argparse
import os
import pickle
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

from jenga_stream.gravity import GravityFilter
from jenga_stream.pipeline import Pipeline
from jenga_stream.runtime.cpu import probe
from jenga_stream.streaming.mcap import McapSource
from jenga_stream.streaming.record import FrameRecord
from recorders.mcap_sink import McapSink
from recorders.rerun_sink import RerunSink


def p50_p90(values: list[float]) -> str:
    a, b = np.percentile(values, [50, 90])
    return f"{a:8.2f} {b:8.2f}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--recording", type=Path, default=Path("recordings/sample.mcap"))
    p.add_argument("--frames", type=int, default=45)
    args = p.parse_args()
    cpu = probe()
    print(f"# CPU {cpu.model} ({cpu.cores} cores; {' '.join(cpu.flags) or 'no listed flags'})")
    with Pipeline() as pipe:
        grav = GravityFilter()
        items = []
        for frame in McapSource(args.recording):
            grav.update(frame.imu.t_ns, frame.imu.acc, frame.imu.gyro)
            g = grav.estimate(frame.t_ns, frame.cam_from_imu)
            result = pipe(frame.rgb, frame.camera_matrix, g)
            items.append(FrameRecord(frame, g, result, {"gravity": 0.2, **result.timings_ms}))
            if len(items) >= args.frames:
                break
        ex = pipe.box.extents
        extents = (float(ex[0]), float(ex[1]), float(ex[2]))
        bits = pipe.pose.config.model.bits
    n_bricks = np.mean([len(r.result) for r in items if r.result is not None])
    print(f"# {args.recording}: {len(items)} frames, {n_bricks:.1f} detections a frame")
    send, size, receive = [], [], []
    for record in items:
        t0 = time.perf_counter()
        blob = pickle.dumps(("write", (record,)), protocol=5)  # what SinkProcess.write queues
        t1 = time.perf_counter()
        pickle.loads(blob)
        t3 = time.perf_counter()
        send.append(1000 * (t1 - t0))
        receive.append(1000 * (t3 - t1))
        size.append(len(blob) / 1024)
    print("figure                                   p50      p90")
    print(f"hand-off to the sink process, ms     {p50_p90(send)}")
    print(f"message to the sink process, KiB     {p50_p90(size)}")
    print(f"unpickling in the sink process, ms    {p50_p90(receive)}")
    with tempfile.TemporaryDirectory() as tmp:
        rerun = RerunSink(Path(tmp) / "a.rrd", object_extents=extents, code_bits=bits)
        mcap = McapSink(Path(tmp) / "a.mcap", object_extents=extents, code_bits=bits)
        each: dict[str, list[float]] = {"Rerun sink write, ms": [], "MCAP sink write, ms": []}
        both = []
        for record in items:  # as the sink process writes: each record to one sink, then the other
            t0 = time.perf_counter()
            rerun.write(record)
            t1 = time.perf_counter()
            mcap.write(record)
            t2 = time.perf_counter()
            each["Rerun sink write, ms"].append(1000 * (t1 - t0))
            each["MCAP sink write, ms"].append(1000 * (t2 - t1))
            both.append(1000 * (t2 - t0))
        rerun.close()
        mcap.close()
        for name, ms in each.items():
            print(f"{name:<36} {p50_p90(ms[1:])}")  # the first frame sets up the channels
        print(f"{'both sinks, one record, ms':<36} {p50_p90(both[1:])}")


if __name__ == "__main__":
    main()
