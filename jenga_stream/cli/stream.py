"""The streaming commands of the CLI: ``replay``, ``live``, ``record`` (SPEC section 8)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from jenga_stream.cli.runtime import add_runtime_options, runtime_from
from jenga_stream.cli.selection import add_selection_option, selection_from_args


class StreamError(Exception):
    """A problem with the user's input: one line on stderr, exit status 2."""


#: streaming.sink_process.PRIORITIES, written out: importing that module here would
#: cost every command ~0.9 s (a test keeps the two equal)
SINK_PRIORITIES = ("idle", "nice", "normal")


def _outputs(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rrd", type=Path, default=None, help="Rerun recording to write")
    p.add_argument("--mcap", type=Path, default=None, help="annotated output MCAP to write")
    p.add_argument("--serve", action="store_true", help="serve a live Rerun viewer (gRPC)")
    p.add_argument("--bind", default="127.0.0.1", help="address the viewer binds (default local)")
    p.add_argument("--port", type=int, default=None, help="viewer port (default 9876)")
    p.add_argument("--force", action="store_true", help="replace existing output files")
    p.add_argument("--summary", type=Path, default=None, help="also write the run summary JSON")
    p.add_argument("--detector-weights", type=Path, default=None)
    p.add_argument("--pose-weights", type=Path, default=None)
    p.add_argument(
        "--no-track",
        action="store_true",
        help="no pick tracking: each frame's picks as the selection ranks them, no identities",
    )
    how = p.add_mutually_exclusive_group()
    how.add_argument(
        "--sync-sinks",
        action="store_true",
        help="write the sinks in the frame loop, not from a worker thread (slower)",
    )
    how.add_argument(
        "--sink-process",
        action="store_true",
        help="write the sinks from a child process, off the pipeline's GIL and, at the "
        "default --sink-priority, off its CPU (docs/streaming.md)",
    )
    p.add_argument(
        "--sink-priority",
        choices=SINK_PRIORITIES,
        default="idle",
        help="with --sink-process: idle (SCHED_IDLE: only CPU time nothing else wants; the "
        "default), nice (+10), or normal. On a machine that other work keeps busy, idle sinks "
        "fall behind and the pipeline waits for them",
    )
    p.add_argument("--no-progress", action="store_true")
    add_selection_option(p)
    add_runtime_options(p)


def add_stream_commands(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("replay", help="run the pipeline over an MCAP log (ROS 2 / Foxglove)")
    r.add_argument("input", type=Path, help="input MCAP (rosbag2, Foxglove, or `record` output)")
    r.add_argument(
        "--topics",
        nargs="+",
        default=None,
        metavar="ROLE=TOPIC",
        help="override detected topics: image=, camera_info=, imu=, accel=, gyro= (none to drop)",
    )
    r.add_argument("--start", type=float, default=None, help="seconds from the first message")
    r.add_argument("--end", type=float, default=None, help="seconds from the first message")
    r.add_argument("--max-frames", type=int, default=None)
    _outputs(r)
    r.set_defaults(func=cmd_replay)

    live = sub.add_parser("live", help="the live-like rendered camera + IMU through the pipeline")
    live.add_argument(
        "--frames", type=int, default=None, help="stop after N frames (default: Ctrl-C)"
    )
    live.add_argument("--fps", type=float, default=15.0)
    live.add_argument("--seed", type=int, default=0, help="which generated stack")
    live.add_argument(
        "--fast", action="store_true", help="render every frame as fast as possible (no drops)"
    )
    _outputs(live)
    live.set_defaults(func=cmd_live)

    rec = sub.add_parser("record", help="record the live-like source's input side to MCAP")
    rec.add_argument("--frames", type=int, required=True)
    rec.add_argument("--out", type=Path, required=True, help="MCAP file to write")
    rec.add_argument("--format", choices=("ros2", "foxglove"), default="ros2")
    rec.add_argument("--fps", type=float, default=15.0)
    rec.add_argument("--seed", type=int, default=0)
    rec.add_argument("--raw-images", action="store_true", help="sensor_msgs/Image rgb8, not JPEG")
    rec.add_argument("--separate-imu", action="store_true", help="accel/ and gyro/ topics")
    rec.add_argument("--force", action="store_true", help="replace an existing output file")
    rec.set_defaults(func=cmd_record)


def _check_outputs(args: argparse.Namespace, inputs: list[Path]) -> list[Path]:
    outs = [p for p in (args.rrd, args.mcap, args.summary) if p is not None]
    resolved_in = {p.resolve() for p in inputs}
    # every check before anything is deleted: a refused command leaves the files alone
    if len({p.resolve() for p in outs}) != len(outs):
        raise StreamError("two outputs have the same path")
    for p in outs:
        if p.resolve() in resolved_in:
            raise StreamError(f"output {p} is the input file; choose another path")
        if p.exists() and not args.force:
            raise StreamError(f"{p} exists; use --force to replace it")
    for p in outs:
        if p.exists():
            p.unlink()
    return outs


def _pipeline(args: argparse.Namespace, selection: Any) -> Any:
    from jenga_stream.detector.infer import Detector
    from jenga_stream.pipeline import Pipeline
    from jenga_stream.pose.infer import PoseEstimator

    rt = runtime_from(args, StreamError)
    try:
        return Pipeline(
            Detector(args.detector_weights, runtime=rt),
            PoseEstimator(args.pose_weights, runtime=rt),
            selection=selection,
        )
    except (ValueError, FileNotFoundError) as exc:
        raise StreamError(f"cannot load the networks: {exc}") from None


def _sink_specs(args: argparse.Namespace, pipeline: Any, meta: dict[str, str]) -> list[Any]:
    """What the outputs asked for, as sinks to build (here or in the sink process)."""
    from jenga_stream.streaming.sink_process import SinkSpec

    ex = pipeline.box.extents
    extents = (float(ex[0]), float(ex[1]), float(ex[2]))
    common = {"object_extents": extents, "code_bits": pipeline.pose.config.model.bits}
    specs = []
    if args.mcap is not None:
        from recorders.mcap_sink import McapSink

        specs.append(SinkSpec(McapSink, (args.mcap,), {"metadata": meta, **common}))
    if args.rrd is not None or args.serve:
        from recorders.rerun_sink import RerunSink

        kw = {"serve": args.serve, "bind": args.bind, "port": args.port, "metadata": meta}
        kw.update(common)
        specs.append(SinkSpec(RerunSink, (args.rrd,), kw))
    return specs


def _sinks(args: argparse.Namespace, pipeline: Any, meta: dict[str, str]) -> list[Any]:
    """The sinks, built here, or one sink process that builds them
    (``--sink-process``, streaming/sink_process.py)."""
    from jenga_stream.streaming.sink_process import SinkFailure, SinkProcess

    specs = _sink_specs(args, pipeline, meta)
    if not specs:
        print("note: no --rrd, --mcap or --serve: results are only summarised", file=sys.stderr)
        return []
    sinks: list[Any] = []
    if getattr(args, "sink_process", False):
        try:
            sinks.append(SinkProcess(specs, priority=args.sink_priority))
        except SinkFailure as exc:
            raise StreamError(f"the sink process did not start: {exc}") from None
    else:
        for spec in specs:
            try:
                sinks.append(spec.factory(*spec.args, **spec.kwargs))
            except ValueError as exc:  # e.g. a bind address that is not an IP literal
                for s in sinks:
                    s.close()
                raise StreamError(str(exc)) from None
    if args.serve:
        from recorders.rerun_viewer import viewer_url

        print(f"Rerun viewer: rerun {viewer_url(args.bind, args.port)}", file=sys.stderr)
    return sinks


def _run(args: argparse.Namespace, source: Any, pipeline: Any, sinks: list[Any]) -> int:
    from jenga_stream.streaming.runner import Runner

    runner = Runner(
        source,
        pipeline,
        sinks,
        progress=not args.no_progress,
        track=not args.no_track,
        sink_thread=not args.sync_sinks and not getattr(args, "sink_process", False),
    )
    from jenga_stream.streaming.sink_process import SinkFailure

    if pipeline.runtime is not None:
        runner.summary.runtime = pipeline.runtime.to_dict()
    try:
        summary = runner.run(
            max_frames=getattr(args, "max_frames", None) or getattr(args, "frames", None)
        )
    except SinkFailure as exc:  # the outputs are closed with the frames written before it
        raise StreamError(f"a sink failed: {exc}; the outputs keep the frames before") from None
    finally:
        pipeline.close()  # the pose stage's decoding threads
    print(summary.text())
    for p in (args.rrd, args.mcap):
        if p is not None:
            print(f"wrote {p}")
    if args.summary is not None:
        args.summary.write_text(json.dumps(summary.as_dict(), indent=1) + "\n")
    return 130 if summary.interrupted == "SIGINT" else 0


def _meta(pipeline: Any, source: str) -> dict[str, str]:
    from dataclasses import asdict

    meta = {
        "source": source,
        "weights": json.dumps(pipeline.versions),
        "selection": json.dumps(asdict(pipeline.selection)),
        "detector_config": json.dumps(pipeline.detector.config.to_dict()),
        "pose_config": json.dumps(pipeline.pose.config.to_dict()),
    }
    if pipeline.runtime is not None:  # the backend, precision and CPU the networks ran on
        meta["runtime"] = json.dumps(pipeline.runtime.to_dict())
    depth = getattr(pipeline.pose, "area_depth", None)  # the pose stage's depth correction
    if depth is not None:
        meta["depth_correction"] = json.dumps(asdict(depth))
    soft = getattr(pipeline.pose, "soft_refine", None)  # and its soft refinement
    if soft is not None:
        meta["soft_refine"] = json.dumps(asdict(soft))
    return meta


def cmd_replay(args: argparse.Namespace) -> int:
    from jenga_stream.streaming.mcap import McapSource, time_range

    selection = selection_from_args(args, StreamError)  # refused before any file is touched
    _check_outputs(args, [args.input])
    try:
        source = McapSource(args.input, topic_overrides=args.topics)
    except ValueError as exc:
        raise StreamError(str(exc)) from None
    if args.start is not None or args.end is not None:
        source.start_ns, source.end_ns = time_range(source, args.start, args.end)
    print(f"replaying {args.input}: {source.topics}", file=sys.stderr)
    pipeline = _pipeline(args, selection)
    sinks = _sinks(args, pipeline, _meta(pipeline, str(args.input)))
    code = _run(args, source, pipeline, sinks)
    if source.stats:
        print("input: " + ", ".join(f"{k} {v}" for k, v in sorted(source.stats.items())))
    if source.read_error:
        print(f"warning: {source.read_error}", file=sys.stderr)
    if code == 0 and not source.stats["frames"]:
        faults = [(v, k) for k, v in source.stats.items() if k not in ("imu_samples",)]
        why = ", ".join(f"{k} {v}" for v, k in sorted(faults, reverse=True)[:4]) or "no images"
        raise StreamError(f"no usable frame in {args.input} ({why})")
    return code


def cmd_live(args: argparse.Namespace) -> int:
    from jenga_stream.streaming.synthetic import LiveConfig, LiveLikeSource

    selection = selection_from_args(args, StreamError)  # refused before any file is touched
    _check_outputs(args, [])
    try:
        cfg = LiveConfig(fps=args.fps, frames=args.frames, realtime=not args.fast, seed=args.seed)
    except ValueError as exc:
        raise StreamError(str(exc)) from None
    pipeline = _pipeline(args, selection)
    source = LiveLikeSource(cfg)
    sinks = _sinks(args, pipeline, _meta(pipeline, f"live seed={args.seed} fps={args.fps}"))
    return _run(args, source, pipeline, sinks)


def cmd_record(args: argparse.Namespace) -> int:
    from jenga_stream.streaming.synthetic import LiveConfig, LiveLikeSource
    from recorders.input_recorder import InputRecorder

    if args.out.exists() and not args.force:
        raise StreamError(f"{args.out} exists; use --force to replace it")
    try:
        cfg = LiveConfig(fps=args.fps, frames=args.frames, realtime=False, seed=args.seed)
    except ValueError as exc:
        raise StreamError(str(exc)) from None
    source = LiveLikeSource(cfg)
    n = 0
    try:
        with InputRecorder(
            args.out,
            args.format,
            compressed=not args.raw_images,
            united_imu=not args.separate_imu,
            overwrite=args.force,
            object_source=source.model.source,
        ) as rec:
            for frame in source:
                rec.write(frame)
                n += 1
                if n % 10 == 0:
                    print(f"  {n}/{args.frames} frames", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        print(f"interrupted: {n} frames kept in {args.out}", file=sys.stderr)
    finally:
        source.close()
    size = args.out.stat().st_size / 1e6
    print(f"wrote {n} frames ({n / args.fps:.1f} s) to {args.out} ({size:.1f} MB, {args.format})")
    return 0
