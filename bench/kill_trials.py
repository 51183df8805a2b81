"""SIGKILL at random moments: does ``jenga-stream recover`` always get the output back?

    python bench/kill_trials.py [--trials 20] [--seed 0] [--rrd-every 5] [--real-pipeline]

Each trial runs ``jenga-stream replay IN --mcap OUT.mcap [--rrd OUT.rrd]`` — the CLI's own
``main()``, in a process forked from a server that imported everything once (a fresh
interpreter costs seconds here) — with the stand-in pipeline (:class:`FakePipeline`,
20 ms a frame) unless ``--real-pipeline`` and the shipped weights exist. The child notes
the wall time at which each frame's MCAP write returned (and each .rrd flush). The parent
kills it with SIGKILL at a random moment (two during start-up, the others 0-2.5 s into
the frames, 0-2 s after the first .rrd flush for the .rrd trials), runs
``jenga-stream recover OUT.mcap FIXED.mcap`` and checks that FIXED is a valid MCAP
(summary, indexes) holding every frame written more than ``BOUND_S`` before the kill.
Every ``--rrd-every``-th trial also writes an .rrd and checks that
``jenga-stream recover OUT.rrd FIXED.rrd`` gives a file with every frame written before
the .rrd's last flush (every 100 frames or 30 s; the MCAP is the output with the
one-second bound). A trial passes when nothing is missing and the child printed
no traceback.

``--parallel N`` runs N trials at a time (the trials sleep most of their time; each has
its own child, files and random stream, so the outcome of a trial does not depend on N).
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import io
import json
import multiprocessing as mp
import os
import random
import signal
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

BOUND_S = 1.0  # the "about one second" (the MCAP sink flushes every 0.5 s)
PRELOAD = [
    "jenga_stream.cli",
    "jenga_stream.cli.stream",
    "jenga_stream.recover",
    "jenga_stream.streaming.fake_pipeline",
    "jenga_stream.streaming.mcap.source",
    "jenga_stream.streaming.runner",
    "recorders.mcap_sink",
    "recorders.rerun_sink",
]


@dataclass
class Trial:
    index: int
    kill_after_s: float  # from the child's start
    phase: str  # "start-up" or "running"
    written: int = 0  # frames whose MCAP write had returned
    old: int = 0  # of which written more than BOUND_S before the kill
    recovered: int = 0  # frames in the recovered MCAP
    missing: list[int] = field(default_factory=list)  # old frames not recovered
    rrd_checked: bool = False
    rrd_old: int = 0  # frames written before the .rrd's last flush
    rrd_missing: list[int] = field(default_factory=list)
    newest_lost_age_s: float = 0.0  # how long before the kill the oldest lost frame was written
    traceback: bool = False
    note: str = ""

    @property
    def ok(self) -> bool:
        return not self.missing and not self.rrd_missing and not self.traceback

    def line(self) -> str:
        parts = [
            f"trial {self.index:2d}: SIGKILL at {self.kill_after_s:4.2f} s ({self.phase}): "
            f"{self.written} frames written, {self.old} older than {BOUND_S:g} s, "
            f"{self.recovered} recovered, {len(self.missing)} missing"
        ]
        if self.rrd_checked:
            state = "ok" if not self.rrd_missing else f"MISSING {len(self.rrd_missing)}"
            parts.append(f"rrd {state} ({self.rrd_old} frames flushed before the kill)")
        if self.written > self.recovered:
            parts.append(f"the frames lost were written <= {self.newest_lost_age_s:.2f} s before")
        if self.traceback:
            parts.append("TRACEBACK")
        if self.note:
            parts.append(self.note)
        return ", ".join(parts)


def make_input(path: Path, frames: int = 900) -> Path:
    """A small synthetic recording (ROS 2, JPEG, IMU at rest) longer than any trial."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from soak import make_recording

    with contextlib.redirect_stdout(io.StringIO()):
        return make_recording(path, frames, fps=30.0, size=(160, 120))


def _child(src: str, mcap: str, rrd: str | None, log: str, err: str, real: bool) -> None:
    """In the forked child: stdio to files, the write hook, then the CLI itself."""
    fd_err = os.open(err, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(fd_err, 2)
    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
    faulthandler.register(signal.SIGUSR1)  # a stack dump on demand, should one ever hang
    # as if started from a terminal: a harness run in the background (nohup ... &) hands
    # its children SIGINT ignored, and the CLI rightly keeps an ignored SIGINT ignored
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from jenga_stream import cli
    from jenga_stream.cli import stream as cli_stream
    from jenga_stream.streaming.fake_pipeline import FakePipeline
    from recorders.mcap_sink import McapSink
    from recorders.rerun_sink import RerunSink

    if not real:
        cli_stream._pipeline = lambda args, selection: FakePipeline(  # type: ignore[assignment]
            delay_s=0.02, selection=selection
        )
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    write = McapSink.write

    def logged(self: McapSink, frame, *a, **kw):  # type: ignore[no-untyped-def]
        write(self, frame, *a, **kw)
        os.write(fd, f"{frame.t_ns} {time.time():.6f}\n".encode())

    McapSink.write = logged  # type: ignore[method-assign]
    maybe_flush = RerunSink._maybe_flush

    def flushed(self: RerunSink) -> None:
        maybe_flush(self)
        if self._unflushed == 0:  # it flushed: what was logged so far is in the file
            os.write(fd, f"R {time.time():.6f}\n".encode())

    RerunSink._maybe_flush = flushed  # type: ignore[method-assign]
    args = ["replay", src, "--mcap", mcap, "--no-progress"]
    if rrd:
        args += ["--rrd", rrd]
    sys.exit(cli.main(args))


def _recover(broken: Path, fixed: Path) -> tuple[int, str]:
    from jenga_stream.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["recover", str(broken), str(fixed)])
    return rc, out.getvalue() + err.getvalue()


def _mcap_stamps(path: Path) -> set[int]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        if reader.get_summary() is None:
            raise AssertionError(f"{path}: no summary")
        return {
            int(json.loads(m.data)["t_ns"])
            for _, _, m in reader.iter_messages(topics=["/pipeline/result"])
        }


def _rrd_stamps(path: Path) -> set[int]:
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out: set[int] = set()
    for ch in RrdReader(path).stream():
        rb = ch.to_record_batch()
        if ch.entity_path == "/camera/image" and "sensor_time" in rb.schema.names:
            out.update(rb.column("sensor_time").cast(pa.int64()).to_pylist())
    return out


def _flushed(log: Path) -> bool:
    """The child has logged an .rrd flush ("R" line)."""
    try:
        return any(line.startswith("R ") for line in log.read_text().splitlines())
    except OSError:
        return False


def run_trial(
    ctx: mp.context.BaseContext,
    src: Path,
    work: Path,
    index: int,
    rng: random.Random,
    *,
    rrd: bool,
    startup: bool,
    real: bool = False,
) -> Trial:
    d = work / f"trial{index:02d}"
    d.mkdir(parents=True)
    mcap, rrd_path, log, err = d / "out.mcap", d / "out.rrd", d / "written.txt", d / "stderr.txt"
    proc = ctx.Process(  # type: ignore[attr-defined]
        target=_child,
        args=(str(src), str(mcap), str(rrd_path) if rrd else None, str(log), str(err), real),
    )
    t_start = time.time()
    proc.start()
    if startup:
        time.sleep(rng.uniform(0.0, 0.3))
        phase = "start-up"
    else:
        while not (log.exists() and log.stat().st_size) and proc.is_alive():
            if time.time() - t_start > 60:
                break
            time.sleep(0.005)
        if rrd:  # .rrd trials run past the first flush (100 frames: 4 s here, more when slow)
            while proc.is_alive() and time.time() - t_start < 120 and not _flushed(log):
                time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 2.0) if rrd else rng.uniform(0.0, 2.5))
        phase = "running"
    t_kill = time.time()
    if proc.is_alive():
        os.kill(proc.pid, signal.SIGKILL)
    else:
        phase += ", exited before the kill"
    proc.join()
    trial = Trial(index, t_kill - t_start, phase)
    written, rrd_flushes = [], []
    if log.exists():
        for line in log.read_text().splitlines():
            t_ns, wall = line.split()
            if t_ns == "R":
                rrd_flushes.append(float(wall))
            else:
                written.append((int(t_ns), float(wall)))
    trial.written = len(written)
    old = {t for t, w in written if w < t_kill - BOUND_S}
    trial.old = len(old)
    trial.traceback = "Traceback" in (err.read_text() if err.exists() else "")
    recovered: set[int] = set()
    if mcap.exists():
        rc, text = _recover(mcap, d / "fixed.mcap")
        if rc == 0:
            recovered = _mcap_stamps(d / "fixed.mcap")
        else:
            trial.note = text.strip().splitlines()[-1][:90] if text.strip() else f"rc {rc}"
    trial.recovered = len(recovered)
    trial.missing = sorted(old - recovered)
    lost = [w for t, w in written if t not in recovered]
    trial.newest_lost_age_s = max((t_kill - w for w in lost), default=0.0)
    if rrd and rrd_path.exists():
        trial.rrd_checked = True
        rc, text = _recover(rrd_path, d / "fixed.rrd")
        got = _rrd_stamps(d / "fixed.rrd") if rc == 0 else set()
        # the .rrd is flushed every 100 frames or 30 s: what it must hold is what was
        # written before its last flush (and nothing it holds was never written)
        last = max(rrd_flushes, default=0.0)
        flushed = {t for t, w in written if w <= last}
        trial.rrd_old = len(flushed)
        trial.rrd_missing = sorted(flushed - got) + sorted(got - {t for t, _ in written})
    return trial


def _noop() -> None:
    pass


def forkserver(real: bool = False) -> mp.context.BaseContext:
    """The fork server, started and warm (its imports take seconds, not the trials')."""
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload([*PRELOAD, "jenga_stream.pipeline"] if real else PRELOAD)
    warm = ctx.Process(target=_noop)  # type: ignore[attr-defined]
    warm.start()
    warm.join()
    return ctx


def trials_on(
    ctx: mp.context.BaseContext,
    src: Path,
    work: Path,
    trials: int,
    *,
    seed: int,
    rrd_every: int,
    parallel: int = 1,
    real: bool = False,
) -> list[Trial]:
    """``trials`` kills of replays of ``src`` (the first two during start-up), ``parallel``
    at a time; each trial draws its moments from its own stream (``seed``, index), so a
    trial's outcome does not depend on ``parallel``. Returns them in index order."""

    def one(i: int) -> Trial:
        rrd = rrd_every > 0 and i % rrd_every == rrd_every - 1
        rng = random.Random(f"{seed}-{i}")
        return run_trial(ctx, src, work, i, rng, rrd=rrd, startup=i < 2, real=real)

    if parallel <= 1:
        return [one(i) for i in range(trials)]
    with ThreadPoolExecutor(parallel, "kill-trial") as pool:  # the trials mostly sleep
        return list(pool.map(one, range(trials)))


def run_trials(
    work: Path,
    trials: int = 20,
    *,
    seed: int = 0,
    rrd_every: int = 5,
    parallel: int = 1,
    real: bool = False,
) -> list[Trial]:
    """``trials`` kills on a fresh input and fork server; returns each trial's outcome."""
    src = make_input(work / "input.mcap")
    return trials_on(
        forkserver(real),
        src,
        work,
        trials,
        seed=seed,
        rrd_every=rrd_every,
        parallel=parallel,
        real=real,
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rrd-every", type=int, default=5, help="also check the .rrd every Nth trial")
    p.add_argument("--parallel", type=int, default=1, help="trials at a time")
    p.add_argument("--real-pipeline", action="store_true", help="the shipped networks")
    args = p.parse_args(argv)
    if args.real_pipeline:
        from jenga_stream.pose.infer import WEIGHTS

        if not WEIGHTS.is_file():
            print(f"no {WEIGHTS}: run without --real-pipeline", file=sys.stderr)
            return 2
    with tempfile.TemporaryDirectory(prefix="kill-") as tmp:
        t0 = time.time()
        results = run_trials(
            Path(tmp),
            args.trials,
            seed=args.seed,
            rrd_every=args.rrd_every,
            parallel=args.parallel,
            real=args.real_pipeline,
        )
        for t in results:
            print(t.line())
        bad = [t for t in results if not t.ok]
        worst = max((t.newest_lost_age_s for t in results), default=0.0)
        print(
            f"{len(results)} SIGKILL trials in {time.time() - t0:.0f} s: {len(results) - len(bad)} "
            f"recovered every frame older than {BOUND_S:g} s; frames lost were written at most "
            f"{worst:.2f} s before the kill"
        )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
