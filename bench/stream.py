"""Replay throughput on a recording, with and without the sinks, side by side in one run.

    python bench/stream.py [--recording recordings/sample.mcap] [--repeat 2]

Each variant replays the whole recording through McapSource -> Runner (gravity,
pipeline with the shipped weights) -> sinks: none, the annotated MCAP, Rerun
(.rrd), and both. Prints frames/s, pipeline ms per frame (p50), the sinks' own ms
per frame (p50, timed by the runner around their ``write``) over the pipeline's, and
figures that also count the sinks' background threads or process (compression, file
writes) and their effect on the pipeline: the frame loop's wall time per frame (until
the last frame is handed to the sinks), the whole run's (with the sinks' close, which
waits for what they still have queued), and CPU time per frame (the process's, plus a
sink process's after its start), each relative to the 'none' run before it. The closing
summary gives, per variant, the median over its runs against the mean of the 'none'
runs just before and just after each (the VM's speed drifts; alternate the variants,
``--rounds`` repeats the list). Outputs go to a temporary directory.

    python bench/stream.py --repeat 1 --rounds 5 --variants none,both-thread,none,both-process
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from statistics import median

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


from jenga_stream.pipeline import Pipeline
from jenga_stream.streaming.mcap import McapSource
from jenga_stream.streaming.runner import Runner
from jenga_stream.streaming.sink import Sink
from jenga_stream.streaming.sink_process import SinkProcess, SinkSpec
from recorders.mcap_sink import McapSink
from recorders.rerun_sink import RerunSink

SINKS: dict[str, tuple[type, str]] = {"mcap": (McapSink, ".mcap"), "rerun": (RerunSink, ".rrd")}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--recording", type=Path, default=Path("recordings/sample.mcap"))
    p.add_argument("--repeat", type=int, default=2, help="runs per variant (the last is kept)")
    p.add_argument(
        "--rounds", type=int, default=1, help="run the whole --variants list this many times"
    )
    p.add_argument(
        "--variants",
        default="none,mcap,rerun,both",
        help="comma-separated, in run order (the figures relative to 'none' need it first); "
        "a '-thread' suffix writes those sinks from a worker thread (both-thread), a "
        "'-process' suffix from a child process at idle priority (both-process; "
        "both-process-nice and both-process-normal: at niceness +10 or as this one)",
    )
    args = p.parse_args()
    pipe = Pipeline()
    ex = pipe.box.extents
    extents = (float(ex[0]), float(ex[1]), float(ex[2]))
    bits = pipe.pose.config.model.bits
    with tempfile.TemporaryDirectory() as tmp:
        print(f"# {args.recording}, shipped weights {pipe.versions}")
        print(
            "sinks        frames/s  pipeline ms  sinks ms  sinks/pipeline  "
            "loop ms/frame (+vs none)  wall ms/frame (+vs none)  CPU ms/frame (+vs none)"
        )
        base: tuple[float, float, float] | None = None
        runs: list[tuple[str, float, float]] = []
        for v_index, variant in enumerate(args.variants.split(",") * args.rounds):
            for run in range(args.repeat):
                base_name, _, priority = variant.removesuffix("-thread").partition("-process")
                in_process = "-process" in variant
                specs = [
                    SinkSpec(
                        make,
                        (Path(tmp) / f"{v_index}{variant}{run}{ext}",),
                        {"object_extents": extents, "code_bits": bits},
                    )
                    for name, (make, ext) in SINKS.items()
                    if base_name in (name, "both")
                ]
                if in_process:
                    level = priority.lstrip("-") or "idle"
                    sinks: list[Sink] = [SinkProcess(specs, priority=level)] if specs else []
                else:
                    sinks = [sp.factory(*sp.args, **sp.kwargs) for sp in specs]
                runner = Runner(
                    McapSource(args.recording),
                    pipe,
                    sinks,
                    progress=False,
                    sink_thread=variant.endswith("-thread"),
                )
                t, c = time.perf_counter(), time.process_time()
                s = runner.run()
                wall, cpu = time.perf_counter() - t, time.process_time() - c
                # a sink process's CPU after its start (its imports are not the sinks')
                cpu += sum(getattr(sk, "cpu_s", 0.0) for sk in sinks)
            total = s.stage_p50("total")
            sink_ms = s.stage_p50("sinks")
            fps = s.frames / wall
            loop_ms = 1000 * s.wall_s / s.frames
            wall_ms, cpu_ms = 1000 * wall / s.frames, 1000 * cpu / s.frames
            runs.append((variant, loop_ms, wall_ms))
            if variant == "none":
                base = (loop_ms, wall_ms, cpu_ms)
            base = base or (loop_ms, wall_ms, cpu_ms)
            print(
                f"{variant:<12} {fps:9.2f} {total:12.1f} {sink_ms:9.1f} {sink_ms / total:14.0%}  "
                f"{loop_ms:13.1f} ({loop_ms / base[0] - 1:+4.0%})  "
                f"{wall_ms:13.1f} ({wall_ms / base[1] - 1:+4.0%})  "
                f"{cpu_ms:12.1f} ({cpu_ms / base[2] - 1:+4.0%})",
                flush=True,
            )
        summarise(runs)


def summarise(runs: list[tuple[str, float, float]]) -> None:
    """Per variant, the median over its runs of (loop, whole-run) ms per frame against
    the mean of the nearest 'none' runs on either side: the VM's speed drifts by 10-30%
    over minutes, and a bracketing reference cancels a linear drift."""
    nones = [i for i, (v, _, _) in enumerate(runs) if v == "none"]
    ratios: dict[str, list[tuple[float, float]]] = {}
    for i, (variant, loop_ms, wall_ms) in enumerate(runs):
        before = [j for j in nones if j < i][-1:]
        after = [j for j in nones if j > i][:1]
        if variant == "none" or not before + after:
            continue
        ref = [runs[j] for j in before + after]
        ref_loop = sum(r[1] for r in ref) / len(ref)
        ref_wall = sum(r[2] for r in ref) / len(ref)
        ratios.setdefault(variant, []).append((loop_ms / ref_loop - 1, wall_ms / ref_wall - 1))
    if not any(len(v) > 1 for v in ratios.values()):
        return
    print("# median over the runs of each variant, each against the mean of the 'none' runs")
    print("# just before and just after it")
    for variant, rs in ratios.items():
        loop = sorted(r[0] for r in rs)
        whole = sorted(r[1] for r in rs)
        print(
            f"{variant:<12} runs {len(rs)}  loop {median(loop):+.1%} "
            f"(range {loop[0]:+.0%}..{loop[-1]:+.0%})  whole run {median(whole):+.1%} "
            f"(range {whole[0]:+.0%}..{whole[-1]:+.0%})"
        )


if __name__ == "__main__":
    main()
