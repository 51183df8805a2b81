"""Output safety: SIGINT/SIGTERM finalise both sinks; SIGKILL at random moments always
leaves an output MCAP that ``jenga-stream recover`` turns into a valid file with every
frame older than about a second before the kill (bench/kill_trials.py does the trials).

The children run ``jenga-stream replay`` through the CLI's ``main()`` with the stand-in
pipeline (the shipped weights may not exist), forked from a server that imported
everything once: a fresh interpreter costs seconds on these machines.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import pytest
from fault_kit import (
    FaultRecorder,
    fault_log_fixture,  # noqa: F401 (the fault_log fixture)
)
from mcap.reader import make_reader
from rerun.chunk import RrdReader

BENCH = Path(__file__).resolve().parents[2] / "bench"
sys.path.insert(0, str(BENCH))
import kill_trials  # noqa: E402

pytestmark = pytest.mark.faults

TRIALS = 20


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object, Path]:
    d = tmp_path_factory.mktemp("kill")
    return d, kill_trials.forkserver(), kill_trials.make_input(d / "input.mcap")


def test_sigkill_at_random_moments_always_recovers(
    work: tuple[Path, object, Path], fault_log: FaultRecorder
) -> None:
    d, ctx, src = work
    # two at a time: a trial sleeps most of its time (its child paces 20 ms frames)
    results = kill_trials.trials_on(
        ctx,  # type: ignore[arg-type]
        src,
        d,
        TRIALS,
        seed=7,
        rrd_every=4,
        parallel=2,
    )
    report = "\n".join(t.line() for t in results)
    print(report)
    fault_log.tried_only(TRIALS)
    assert all(t.ok for t in results), report
    running = [t for t in results if t.phase == "running"]
    assert sum(t.old > 0 for t in running) >= TRIALS // 2, report  # the bound was exercised
    rrd = [t for t in results if t.rrd_checked]
    assert len(rrd) >= 4 and sum(t.rrd_old > 0 for t in rrd) >= len(rrd) - 1, report
    # what is lost is only the last flush interval or so
    assert max(t.newest_lost_age_s for t in results) < kill_trials.BOUND_S, report


def _run_until_frames(ctx: object, src: Path, d: Path, n: int) -> tuple[object, Path]:
    d.mkdir()
    log = d / "written.txt"
    proc = ctx.Process(  # type: ignore[attr-defined]
        target=kill_trials._child,
        args=(str(src), str(d / "out.mcap"), str(d / "out.rrd"), str(log), str(d / "err"), False),
    )
    proc.start()
    t0 = time.time()
    while time.time() - t0 < 60 and proc.is_alive():
        if log.exists() and len(log.read_text().splitlines()) >= n:
            break
        time.sleep(0.01)
    return proc, log


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 0)])
def test_sigint_and_sigterm_finalise_both_outputs(
    work: tuple[Path, object, Path], fault_log: FaultRecorder, sig: int, code: int
) -> None:
    d, ctx, src = work
    out = d / f"signal_{signal.Signals(sig).name}"
    proc, log = _run_until_frames(ctx, src, out, 10)
    os.kill(proc.pid, sig)  # type: ignore[attr-defined]
    proc.join(30)  # type: ignore[attr-defined]
    assert proc.exitcode == code  # type: ignore[attr-defined]
    err = (out / "err").read_text()
    assert "Traceback" not in err, err
    written = [int(line.split()[0]) for line in log.read_text().splitlines()]
    with open(out / "out.mcap", "rb") as f:  # valid as it is: summary, no recovery needed
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        results = [m for _, _, m in reader.iter_messages(topics=["/pipeline/result"])]
    assert len(results) == len(written) >= 10
    reader_rrd = RrdReader(out / "out.rrd")
    assert len(reader_rrd.store()) > 0  # the footer (manifest) is there
    fault_log.tried_only()
