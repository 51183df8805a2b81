"""Make a killed recording whole again: ``jenga-stream recover BROKEN FIXED``.

MCAP (the annotated output, an input recording, any MCAP): every complete message, with
its schemas, channels, metadata and attachments, is read with the tolerant record reader
(:mod:`jenga_stream.streaming.mcap.records`: a torn tail, corrupt chunks and garbage are
skipped) and written again as a valid file — chunked, zstd, with message and chunk
indexes, statistics and a summary — through a temporary file renamed into place, then
read back to check it. Messages keep their log time, publish time and sequence; channels
and schemas may get new ids. A channel whose schema record was lost cannot be decoded by
anyone: its messages are left out and counted.

.rrd (Rerun): a recording whose writer was killed has no footer; ``rerun rrd optimize``
(the ``rerun`` CLI that comes with rerun-sdk) reads what is there and writes a complete
file.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from jenga_stream.streaming.mcap.records import MAGIC, Limits, Scanner, ScanReport

RRD_MAGIC = b"RRF"  # "RRF2" and later revisions
LIBRARY = "jenga-stream recover"


class RecoverError(Exception):
    """Nothing usable to recover, or a refused path: one line for the user."""


@dataclass
class Recovery:
    src: Path
    dst: Path
    kind: str  # "mcap" or "rrd"
    messages: int = 0
    per_topic: Counter[str] = field(default_factory=Counter)
    first_log_ns: int | None = None
    last_log_ns: int | None = None
    metadata: int = 0
    attachments: int = 0
    dropped_no_schema: int = 0
    report: ScanReport | None = None
    faults: Counter[str] = field(default_factory=Counter)
    detail: str = ""

    def text(self) -> str:
        if self.kind == "rrd":
            return f"recovered {self.src} -> {self.dst} (rerun rrd optimize){self.detail}"
        span = ""
        if self.first_log_ns is not None and self.last_log_ns is not None:
            span = f", {(self.last_log_ns - self.first_log_ns) / 1e9:.2f} s of log time"
        lines = [
            f"recovered {self.messages} messages on {len(self.per_topic)} topics{span} "
            f"from {self.src} -> {self.dst} (indexed, with summary; verified)"
        ]
        if self.report is not None:
            state = "complete (it was closed properly)" if self.report.complete else "unfinished"
            lines.append(f"  input {state}: {self.report.describe()}")
        damage = {k: v for k, v in self.faults.items() if k not in ("resync_bytes",)}
        if damage:
            lines.append("  skipped: " + ", ".join(f"{k} {v}" for k, v in sorted(damage.items())))
        if self.dropped_no_schema:
            lines.append(f"  left out {self.dropped_no_schema} messages whose schema was lost")
        for topic, n in sorted(self.per_topic.items()):
            lines.append(f"  {topic}: {n}")
        return "\n".join(lines)


def _check_paths(src: Path, dst: Path, force: bool) -> None:
    if not src.is_file():
        raise RecoverError(f"{src}: no such file")
    if dst.exists():
        if src.resolve() == dst.resolve() or os.path.samefile(src, dst):
            raise RecoverError(f"{dst} is the input file; write the recovered copy elsewhere")
        if not force:
            raise RecoverError(f"{dst} exists; use --force to replace it")
    elif src.resolve() == dst.resolve():
        raise RecoverError(f"{dst} is the input file; write the recovered copy elsewhere")


def recover(src: Path, dst: Path, *, force: bool = False, limits: Limits | None = None) -> Recovery:
    """Recover ``src`` (MCAP or .rrd, by its first bytes) into ``dst``."""
    src, dst = Path(src), Path(dst)
    _check_paths(src, dst, force)
    with open(src, "rb") as f:
        head = f.read(8)
    if head == MAGIC:
        return recover_mcap(src, dst, limits=limits)
    if head.startswith(RRD_MAGIC):
        return recover_rrd(src, dst)
    raise RecoverError(f"{src} is neither an MCAP nor a Rerun .rrd file (bad magic)")


def _tmp(dst: Path) -> Path:
    return dst.with_name(f".{dst.name}.{os.getpid()}.partial")


def recover_mcap(src: Path, dst: Path, *, limits: Limits | None = None) -> Recovery:
    out = Recovery(Path(src), Path(dst), "mcap")
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp(dst)
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    try:
        with open(src, "rb") as f, open(tmp, "wb") as g:
            scanner = Scanner(f, out.faults, limits=limits)
            writer = Writer(g, compression=CompressionType.ZSTD)
            started = False

            def start(profile: str = "", library: str = "") -> None:
                nonlocal started
                if not started:
                    lib = f"{library} + {LIBRARY}" if library else LIBRARY
                    writer.start(profile=profile, library=lib)
                    started = True

            for rec in scanner:
                if isinstance(rec, Header):
                    start(rec.profile, rec.library)
                    continue
                start()
                if isinstance(rec, Schema) and rec.id not in schema_ids:
                    schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel) and rec.id not in channel_ids:
                    _channel(writer, rec, scanner, schema_ids, channel_ids)
                elif isinstance(rec, Message):
                    if rec.channel_id not in channel_ids:
                        ch = scanner.channels[rec.channel_id]
                        if not _channel(writer, ch, scanner, schema_ids, channel_ids):
                            out.dropped_no_schema += 1
                            continue
                    writer.add_message(
                        channel_ids[rec.channel_id],
                        log_time=rec.log_time,
                        data=rec.data,
                        publish_time=rec.publish_time,
                        sequence=rec.sequence,
                    )
                    out.messages += 1
                    out.per_topic[scanner.channels[rec.channel_id].topic] += 1
                    t = rec.log_time
                    out.first_log_ns = t if out.first_log_ns is None else min(out.first_log_ns, t)
                    out.last_log_ns = t if out.last_log_ns is None else max(out.last_log_ns, t)
                elif isinstance(rec, Metadata):
                    writer.add_metadata(rec.name, rec.metadata)
                    out.metadata += 1
                elif isinstance(rec, Attachment):
                    writer.add_attachment(
                        rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data
                    )
                    out.attachments += 1
            start()
            writer.finish()
        out.report = scanner.report
        if out.messages == 0:
            why = scanner.report.describe()
            raise RecoverError(f"{src}: no complete message to recover ({why})")
        _verify_mcap(tmp, out.messages)
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)
    return out


def _channel(
    writer: Writer,
    ch: Channel,
    scanner: Scanner,
    schema_ids: dict[int, int],
    channel_ids: dict[int, int],
) -> bool:
    """Register ``ch`` (and its schema) with the writer; False when its schema is lost."""
    sid = 0
    if ch.schema_id != 0:
        if ch.schema_id not in schema_ids:
            schema = scanner.schemas.get(ch.schema_id)
            if schema is None:
                return False
            schema_ids[schema.id] = writer.register_schema(
                schema.name, schema.encoding, schema.data
            )
        sid = schema_ids[ch.schema_id]
    channel_ids[ch.id] = writer.register_channel(
        ch.topic, ch.message_encoding, sid, metadata=dict(ch.metadata)
    )
    return True


def _verify_mcap(path: Path, messages: int) -> None:
    """The written file opens with the standard reader, summary and all."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            raise RecoverError(f"{path}: the rewritten file has no summary (writer failure)")
        if summary.statistics.message_count != messages:
            raise RecoverError(
                f"{path}: {summary.statistics.message_count} messages read back, {messages} written"
            )


def rerun_cli() -> str | None:
    """The ``rerun`` executable: beside this Python (the venv's), else on PATH."""
    here = Path(sys.executable).parent / "rerun"
    if here.is_file() and os.access(here, os.X_OK):
        return str(here)
    return shutil.which("rerun")


def recover_rrd(src: Path, dst: Path, *, timeout_s: float = 600.0) -> Recovery:
    exe = rerun_cli()
    if exe is None:
        raise RecoverError(
            "the rerun CLI is not installed (pip install rerun-sdk); "
            f"then: rerun rrd optimize {src} -o {dst}"
        )
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp(dst).with_suffix(".rrd")
    try:
        proc = subprocess.run(
            [exe, "rrd", "optimize", str(src), "-o", str(tmp)],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
        if proc.returncode != 0 or not tmp.is_file():
            last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            raise RecoverError(f"rerun rrd optimize failed on {src}: {last[-300:]}")
        os.replace(tmp, dst)
    except subprocess.TimeoutExpired:
        raise RecoverError(f"rerun rrd optimize took over {timeout_s:.0f} s on {src}") from None
    finally:
        tmp.unlink(missing_ok=True)
    size = dst.stat().st_size / 1e6
    return Recovery(Path(src), Path(dst), "rrd", detail=f", {size:.1f} MB")
