"""Replay throughput on a recording, with and without the sinks, side by side in one run.

    python bench/stream.py [--recording recordings/sample.mcap] [--repeat 2]

Each variant replays the whole recording through McapSource -> Runner (gravity,
pipeline with the shipped weights) -> sinks: none, the annotated MCAP, Rerun
(.rrd), and both. Prints frames/s, pipeline ms per frame (p50) and what the sinks
add (their ms per frame over the pipeline's). Outputs go to a temporary directory.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


from jenga_stream.pipeline import Pipeline
from jenga_stream.streaming.mcap_source import McapSource
from jenga_stream.streaming.runner import Runner
from recorders.mcap_sink import McapSink
from recorders.rerun_sink import RerunSink


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--recording", type=Path, default=Path("recordings/sample.mcap"))
    p.add_argument("--repeat", type=int, default=2, help="runs per variant (the last is kept)")
    args = p.parse_args()
    pipe = Pipeline()
    ex = pipe.box.extents
    extents = (float(ex[0]), float(ex[1]), float(ex[2]))
    bits = pipe.pose.config.model.bits
    with tempfile.TemporaryDirectory() as tmp:
        print(f"# {args.recording}, shipped weights {pipe.versions}")
        print("sinks       frames/s  pipeline ms  sinks ms  sinks/pipeline")
        for variant in ("none", "mcap", "rerun", "both"):
            for run in range(args.repeat):
                sinks: list = []
                if variant in ("mcap", "both"):
                    sinks.append(
                        McapSink(
                            Path(tmp) / f"{variant}{run}.mcap",
                            object_extents=extents,
                            code_bits=bits,
                        )
                    )
                if variant in ("rerun", "both"):
                    sinks.append(
                        RerunSink(
                            Path(tmp) / f"{variant}{run}.rrd",
                            object_extents=extents,
                            code_bits=bits,
                        )
                    )
                runner = Runner(McapSource(args.recording), pipe, sinks, progress=False)
                t = time.perf_counter()
                s = runner.run()
                wall = time.perf_counter() - t
            total = s.stage_p50("total")
            sink_ms = s.stage_p50("sinks")
            fps = s.frames / wall
            print(f"{variant:<10} {fps:9.2f} {total:12.1f} {sink_ms:9.1f} {sink_ms / total:14.0%}")


if __name__ == "__main__":
    main()
