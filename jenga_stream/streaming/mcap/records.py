"""A tolerant MCAP record reader: every complete, intact record, whatever else the file holds.

mcap's own readers stop at the first problem (a torn chunk, a CRC mismatch, a length that
points past the end of the file) or need the summary a killed writer never wrote. This
reader walks the records itself, one at a time (memory: one chunk), and instead of stopping:

==============================  ==========================================================
a record cut by the end of the  the file was truncated (a killed writer): the chunk's
file, or a chunk whose length   complete compressed blocks still give their records
is still the writer's           ("partial_chunks", "salvaged_messages"); reading ends there
placeholder (u64 max)           and :attr:`ScanReport.truncated` says how much was read
a chunk whose CRC mismatches    skipped ("crc_mismatch"), reading goes on after it
an absurd record length         (beyond the caps, or past the end when more records follow)
                                skipped: the next plausible record is searched for
                                ("absurd_record_length", "resync_bytes")
bytes that are no record        the same search ("bad_record:<kind>", "resync_bytes")
a message over the size cap     skipped before it is decoded ("oversize_message:<topic>")
a message on an undeclared      skipped ("unknown_channel")
channel
==============================  ==========================================================

Counts go to the ``stats`` Counter the caller passes. Reading stops at the DataEnd record
(the summary after it repeats what the data section said).
"""

from __future__ import annotations

import re
import struct
import zlib
from collections import Counter
from collections.abc import Generator, Iterator
from dataclasses import dataclass, field
from typing import IO

import lz4.frame  # type: ignore[import-untyped]
import zstandard
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 7, 9, 12, 15
KNOWN_OPS = frozenset(range(1, 16))
PLACEHOLDER = (1 << 64) - 1  # what a streaming writer puts in a chunk's lengths until it ends
COMPRESSIONS = ("", "zstd", "lz4")
MESSAGE_HEADER = 22  # channel u16, sequence u32, log_time u64, publish_time u64
# a record start for the resync search: opcode, then a length below 4 GiB
_CANDIDATE = re.compile(rb"[\x02-\x07\x09\x0c\x0f][\x00-\xff]{4}\x00\x00\x00\x00", re.DOTALL)
_WINDOW = 1 << 20
_STRONG = frozenset({OP_FOOTER, OP_CHUNK, OP_MESSAGE_INDEX, OP_DATA_END})

Record = Header | Schema | Channel | Message | Metadata | Attachment


@dataclass(frozen=True)
class Limits:
    """Caps checked before anything is read into memory or decoded."""

    max_record_bytes: int = 256 << 20  # one record (a chunk) in the file
    max_chunk_bytes: int = 256 << 20  # a chunk's records, decompressed
    max_message_bytes: int = 64 << 20  # one message's payload

    def __post_init__(self) -> None:
        if min(self.max_record_bytes, self.max_chunk_bytes, self.max_message_bytes) <= 0:
            raise ValueError("MCAP size limits must be positive")


@dataclass
class ScanReport:
    """What one pass over a file found (the counts of problems go to ``stats``)."""

    file_bytes: int = 0
    read_bytes: int = 0  # offset where reading ended
    complete: bool = False  # reached DataEnd / Footer: the writer finished the file
    truncated: bool = False  # the file ends inside a record, or without DataEnd
    unfinished_chunk: bool = False  # the last chunk still has the writer's placeholders
    chunks: int = 0
    messages: int = 0  # messages yielded (on known channels, within the caps)
    salvaged: int = 0  # of which from chunks cut short by the end of the file
    first_log_ns: int | None = None
    last_log_ns: int | None = None
    problems: list[str] = field(default_factory=list)  # the first few, for the message

    def note(self, text: str) -> None:
        if len(self.problems) < 5:
            self.problems.append(text)

    def describe(self) -> str:
        """One line: how much was read, and why reading ended early (if it did)."""
        span = ""
        if self.first_log_ns is not None and self.last_log_ns is not None:
            span = f" ({(self.last_log_ns - self.first_log_ns) / 1e9:.1f} s of log time)"
        got = f"{self.messages} messages in {self.chunks} chunks{span}"
        if self.salvaged:
            got += f", {self.salvaged} of them salvaged from a chunk cut short"
        if not self.truncated:
            return f"read {got}"
        lost = self.file_bytes - self.read_bytes
        why = "in a chunk it never finished" if self.unfinished_chunk else "inside a record"
        if lost == 0:
            why = "after its last complete record, without a summary"
        return (
            f"truncated: the file ends {why} (writer killed or disk full?); recovered {got} "
            f"up to the last complete record, byte {self.read_bytes} of {self.file_bytes} "
            f"({lost} bytes at the end unusable)"
        )


class _Bad(Exception):
    """A record body that does not parse."""


class _Cursor:
    __slots__ = ("buf", "end", "pos")

    def __init__(self, buf: bytes | memoryview, pos: int = 0, end: int | None = None) -> None:
        self.buf, self.pos = buf, pos
        self.end = len(buf) if end is None else end

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > self.end:
            raise _Bad(f"field of {n} bytes runs past the record")
        out = bytes(self.buf[self.pos : self.pos + n])
        self.pos += n
        return out

    def u16(self) -> int:
        return int.from_bytes(self.take(2), "little")

    def u32(self) -> int:
        return int.from_bytes(self.take(4), "little")

    def u64(self) -> int:
        return int.from_bytes(self.take(8), "little")

    def text(self) -> str:
        try:
            return self.take(self.u32()).decode("utf-8")
        except UnicodeDecodeError as e:
            raise _Bad("a string is not UTF-8") from e

    def mapping(self) -> dict[str, str]:
        size = self.u32()
        end = self.pos + size
        if end > self.end:
            raise _Bad("map runs past the record")
        out: dict[str, str] = {}
        while self.pos < end:
            key = self.text()
            out[key] = self.text()
        if self.pos != end:
            raise _Bad("map length does not match its entries")
        return out


def _schema(body: bytes | memoryview) -> Schema:
    c = _Cursor(body)
    sid, name, encoding = c.u16(), c.text(), c.text()
    data = c.take(c.u32())
    if sid == 0:
        raise _Bad("schema id 0 is reserved")
    return Schema(id=sid, name=name, encoding=encoding, data=data)


def _channel(body: bytes | memoryview) -> Channel:
    c = _Cursor(body)
    cid, sid, topic, encoding = c.u16(), c.u16(), c.text(), c.text()
    meta = c.mapping()
    return Channel(id=cid, schema_id=sid, topic=topic, message_encoding=encoding, metadata=meta)


def _metadata(body: bytes | memoryview) -> Metadata:
    c = _Cursor(body)
    name = c.text()
    return Metadata(name=name, metadata=c.mapping())


def _header(body: bytes | memoryview) -> Header:
    c = _Cursor(body)
    profile = c.text()
    return Header(profile=profile, library=c.text())


def _attachment(body: bytes | memoryview) -> Attachment:
    c = _Cursor(body)
    log_time, create_time, name, media = c.u64(), c.u64(), c.text(), c.text()
    data = c.take(c.u64())
    end = c.pos
    crc = c.u32()
    if crc and zlib.crc32(bytes(body[:end])) != crc:
        raise _Bad("attachment CRC mismatch")
    return Attachment(
        create_time=create_time, log_time=log_time, name=name, media_type=media, data=data
    )


@dataclass(frozen=True)
class _ChunkHead:
    usize: int
    crc: int
    compression: str
    records_at: int  # offset of the records inside the chunk body
    records_len: int


def _chunk_head(body: bytes | memoryview) -> _ChunkHead:
    c = _Cursor(body)
    start, end, usize, crc = c.u64(), c.u64(), c.u64(), c.u32()
    compression = c.text()
    records_len = c.u64()
    if compression not in COMPRESSIONS:
        raise _Bad(f"unknown chunk compression {compression[:16]!r}")
    if usize != PLACEHOLDER and start > end:
        raise _Bad("chunk message times are reversed")
    return _ChunkHead(usize, crc, compression, c.pos, records_len)


def _decompress(head: _ChunkHead, data: bytes, cap: int) -> tuple[bytes, bool, int]:
    """(records, whether the compressed stream is complete, bytes of it consumed). At most
    ``cap`` bytes come out, however much the stream would give (a decompression bomb)."""
    if head.compression == "":
        return data[:cap], True, min(len(data), cap)
    if head.compression == "zstd":
        z = zstandard.ZstdDecompressor().decompressobj()
        out, used = bytearray(), 0
        for i in range(0, len(data), 1 << 16):  # fed in pieces: the output stays bounded
            piece = data[i : i + (1 << 16)]
            out += z.decompress(piece)
            if len(out) > cap:
                raise _Bad(f"chunk decompresses to more than {cap} bytes")
            if z.eof:
                used = i + len(piece) - len(z.unused_data)
                break
        return bytes(out), bool(z.eof), used or len(data)
    d = lz4.frame.LZ4FrameDecompressor()
    out_b = d.decompress(data, max_length=cap + 1)
    if len(out_b) > cap:
        raise _Bad(f"chunk decompresses to more than {cap} bytes")
    # python-lz4 leaves unused_data None when the frame ends exactly at the data's end
    used = len(data) - len(d.unused_data or b"") if d.eof else len(data)
    return out_b, bool(d.eof), used


class Scanner:
    """Iterate the records of an open MCAP file (see the module docstring).

    ``messages=False`` skips message bodies (a quick pass for schemas and channels)."""

    def __init__(
        self,
        f: IO[bytes],
        stats: Counter[str] | None = None,
        *,
        limits: Limits | None = None,
        messages: bool = True,
    ) -> None:
        self.f = f
        self.stats: Counter[str] = Counter() if stats is None else stats
        self.limits = limits or Limits()
        self.want_messages = messages
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.report = ScanReport()
        self.faults = 0  # how many times a count went up (cheap "anything new?" test)
        f.seek(0, 2)
        self.size = f.tell()
        self.report.file_bytes = self.size

    def _fault(self, key: str, n: int = 1) -> None:
        self.stats[key] += n
        self.faults += 1

    # -- file access ---------------------------------------------------------------------

    def _read(self, pos: int, n: int) -> bytes:
        self.f.seek(pos)
        return self.f.read(n)

    def __iter__(self) -> Iterator[Record]:
        rep = self.report
        if self._read(0, len(MAGIC)) != MAGIC:
            raise ValueError("not an MCAP file (bad magic)")
        pos = len(MAGIC)
        while True:
            rep.read_bytes = pos
            head = self._read(pos, 9)
            if len(head) < 9:
                if head[:1] != b"" or not rep.complete:
                    rep.truncated = True  # ends between records, or inside a header
                return
            op, length = struct.unpack("<BQ", head)
            room = self.size - pos - 9
            if op == OP_CHUNK and length != PLACEHOLDER and length > room:
                after = self._find_next(pos + 1, strong=True)
                if after is not None:  # chunks follow: this length is corrupt, not cut
                    self._fault("absurd_record_length")
                    rep.note(f"chunk at byte {pos} claims {length} bytes, past the end")
                    self._fault("resync_bytes", after - pos)
                    pos = after
                    continue
            if op == OP_CHUNK and (length == PLACEHOLDER or length > room):
                # a chunk cut by the end of the file (or still open): salvage, then the
                # next record if its compressed stream did end (else the file ends here)
                nxt = yield from self._torn_chunk(pos, min(room, self.limits.max_record_bytes))
                if nxt is None:
                    return
                pos = nxt
                continue
            if op == 0 or length > self.limits.max_record_bytes:
                pos = self._resync(pos, "absurd_record_length" if op else "bad_record:opcode")
                if pos < 0:
                    return
                continue
            if length > room:
                after = self._find_next(pos + 1)
                if after is None:  # nothing after it: the file was cut inside this record
                    rep.truncated = True
                    return
                self._fault("absurd_record_length")
                rep.note(f"record at byte {pos} claims {length} bytes, past the end of file")
                self._fault("resync_bytes", after - pos)
                pos = after
                continue
            if op == OP_MESSAGE and length > self.limits.max_message_bytes + MESSAGE_HEADER:
                cid = int.from_bytes(self._read(pos + 9, 2), "little")
                ch = self.channels.get(cid)
                self._fault(f"oversize_message:{ch.topic if ch else cid}")
                pos += 9 + length
                continue
            if op == OP_MESSAGE and not self.want_messages:
                pos += 9 + length
                continue
            body = self._read(pos + 9, length)
            try:
                if op == OP_CHUNK:
                    yield from self._chunk(pos, body)
                else:
                    rec = self._record(op, body, top_level=True)
                    if rec is not None:
                        yield rec
            except _Bad as e:
                rep.note(f"record at byte {pos}: {e}")
                pos = self._resync(pos, f"bad_record:{_NAMES.get(op, op)}")
                if pos < 0:
                    return
                continue
            if op in (OP_DATA_END, OP_FOOTER):
                rep.complete = True
                rep.read_bytes = pos + 9 + length
                return
            pos += 9 + length

    # -- records ------------------------------------------------------------------------

    def _record(self, op: int, body: bytes | memoryview, *, top_level: bool) -> Record | None:
        if op == OP_SCHEMA:
            s = _schema(body)
            self.schemas.setdefault(s.id, s)
            return s
        if op == OP_CHANNEL:
            ch = _channel(body)
            self.channels.setdefault(ch.id, ch)
            return ch
        if op == OP_MESSAGE:
            return self._message(body) if self.want_messages else None
        if op == OP_HEADER and top_level:
            return _header(body)
        if op == OP_METADATA and top_level:
            return _metadata(body)
        if op == OP_ATTACHMENT and top_level:
            try:
                return _attachment(body)
            except _Bad:
                self._fault("crc_mismatch:attachment")
                return None
        if op not in KNOWN_OPS:
            self._fault("unknown_record")
        return None  # indexes, statistics, footer: nothing to read

    def _message(self, body: bytes | memoryview) -> Message | None:
        if len(body) < MESSAGE_HEADER:
            raise _Bad("message record shorter than its header")
        cid, seq, log_time, publish_time = struct.unpack_from("<HIQQ", body)
        ch = self.channels.get(cid)
        if ch is None:
            self._fault("unknown_channel")
            return None
        if len(body) - MESSAGE_HEADER > self.limits.max_message_bytes:
            self._fault(f"oversize_message:{ch.topic}")
            return None
        rep = self.report
        rep.messages += 1
        if rep.first_log_ns is None:
            rep.first_log_ns = log_time
        rep.last_log_ns = log_time
        return Message(
            channel_id=cid,
            log_time=log_time,
            data=bytes(body[MESSAGE_HEADER:]),
            publish_time=publish_time,
            sequence=seq,
        )

    def _chunk(self, pos: int, body: bytes) -> Iterator[Record]:
        head = _chunk_head(body)
        if head.records_at + head.records_len != len(body):
            raise _Bad("chunk records length does not match the record")
        if head.usize > self.limits.max_chunk_bytes:
            self._fault("oversize_chunk")
            self.report.note(f"chunk at byte {pos} would decompress to {head.usize} bytes")
            return
        data = body[head.records_at :]
        try:
            records, _, _ = _decompress(head, data, head.usize)
        except (_Bad, zstandard.ZstdError, RuntimeError) as e:
            self._fault("undecompressable_chunk")
            self.report.note(f"chunk at byte {pos}: {e}")
            return
        if len(records) != head.usize:
            self._fault("undecompressable_chunk")
            self.report.note(f"chunk at byte {pos}: {len(records)} bytes, not {head.usize}")
            return
        if head.crc and zlib.crc32(records) != head.crc:
            self._fault("crc_mismatch")
            self.report.note(f"chunk at byte {pos}: CRC mismatch, its messages skipped")
            # its schema and channel records still parse strictly or not at all: keep
            # those, or every later message on these channels would be lost too
            yield from self._inner(records, complete=True, definitions_only=True)
            return
        self.report.chunks += 1
        yield from self._inner(records, complete=True)

    def _torn_chunk(self, pos: int, room: int) -> Generator[Record, None, int | None]:
        """A chunk the file ends inside of (or whose writer never wrote its lengths):
        yields what its complete compressed blocks hold; returns where the next record
        starts when the compressed stream did end, else None (the file ends here)."""
        rep = self.report
        body = self._read(pos + 9, room)
        try:
            head = _chunk_head(body)
        except _Bad:
            rep.truncated = True
            return None
        unfinished = head.usize == PLACEHOLDER
        data = body[head.records_at :]
        if not unfinished:
            data = data[: head.records_len]
        cap = self.limits.max_chunk_bytes
        if not unfinished:
            cap = min(head.usize, cap)
        try:
            records, ended, used = _decompress(head, data, cap)
        except (_Bad, zstandard.ZstdError, RuntimeError):
            records, ended, used = b"", False, 0
        before = rep.messages
        yield from self._inner(records, complete=False)
        got = rep.messages - before
        rep.salvaged += got
        if got:
            self._fault("partial_chunks")
            self._fault("salvaged_messages", got)
        if unfinished and ended and head.compression:
            # the stream ended but the lengths were never written back: go on after it
            nxt = pos + 9 + head.records_at + used
            if self._plausible(nxt):
                rep.chunks += 1
                return nxt
        rep.truncated = True
        rep.unfinished_chunk = unfinished
        rep.read_bytes = pos
        return None

    def _inner(
        self, buf: bytes, *, complete: bool, definitions_only: bool = False
    ) -> Iterator[Record]:
        """The records inside a chunk; a broken one ends the chunk (its length is all
        that says where the next one starts)."""
        pos, n = 0, len(buf)
        while pos + 9 <= n:
            op, length = struct.unpack_from("<BQ", buf, pos)
            if definitions_only and op not in (OP_SCHEMA, OP_CHANNEL):
                if pos + 9 + length > n:
                    return
                pos += 9 + length
                continue
            if pos + 9 + length > n:
                if complete:
                    self._fault("absurd_record_length")
                    self.report.note(f"record in a chunk claims {length} bytes, past its end")
                return  # in a torn chunk: the last, incomplete record
            if op == OP_MESSAGE and length - MESSAGE_HEADER > self.limits.max_message_bytes:
                cid = struct.unpack_from("<H", buf, pos + 9)[0]
                ch = self.channels.get(cid)
                self._fault(f"oversize_message:{ch.topic if ch else cid}")
                pos += 9 + length
                continue
            if op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                body = memoryview(buf)[pos + 9 : pos + 9 + length]
                try:
                    rec = self._record(op, body, top_level=False)
                except _Bad as e:
                    self._fault(f"bad_record:{_NAMES[op]}")
                    self.report.note(f"record in a chunk: {e}")
                    return
                if rec is not None:
                    yield rec
            elif op not in KNOWN_OPS:
                self._fault("unknown_record")
            pos += 9 + length
        if complete and pos != n:
            self._fault("bad_record:chunk_tail")

    # -- finding the next record after garbage ------------------------------------------

    def _resync(self, pos: int, why: str) -> int:
        """Count ``why``, then the offset of the next plausible record after ``pos``; -1
        when there is none (the rest of the file is lost)."""
        self._fault(why)
        self.report.note(f"{why} at byte {pos}")
        nxt = self._find_next(pos + 1)
        if nxt is None:
            self._fault("resync_bytes", self.size - pos)
            self.report.truncated = not self.report.complete
            self.report.read_bytes = pos
            return -1
        self._fault("resync_bytes", nxt - pos)
        return nxt

    def _find_next(self, start: int, *, strong: bool = False) -> int | None:
        """The next offset where :meth:`_plausible` holds; ``strong``: only records that
        cannot hide inside a chunk's records (chunk, message index, data end, footer)."""
        pos = start
        while pos < self.size:
            window = self._read(pos, _WINDOW + 64)
            for m in _CANDIDATE.finditer(window):
                if m.start() >= _WINDOW and pos + _WINDOW < self.size:
                    break  # the overlap: the next window sees it
                if strong and window[m.start()] not in _STRONG:
                    continue
                if self._plausible(pos + m.start()):
                    return pos + m.start()
            pos += _WINDOW
        return None

    def _plausible(self, pos: int) -> bool:
        """Whether a record that parses cleanly starts at ``pos`` (strict checks: random
        bytes almost never pass)."""
        head = self._read(pos, 9)
        if len(head) < 9:
            return False
        op, length = struct.unpack("<BQ", head)
        room = self.size - pos - 9
        if op == OP_FOOTER:
            return length == 20 and pos + 9 + 20 + len(MAGIC) == self.size
        if op == OP_DATA_END:
            return length == 4 and room >= 4
        if length > min(room, self.limits.max_record_bytes):
            return op == OP_CHUNK and length == PLACEHOLDER  # an open chunk at the end
        body = self._read(pos + 9, min(length, 1 << 16) if op == OP_CHUNK else length)
        try:
            if op == OP_CHUNK:
                h = _chunk_head(body)
                return h.records_at + h.records_len == length
            if op == OP_MESSAGE_INDEX:
                c = _Cursor(body)
                c.u16()
                n = c.u32()
                return n % 16 == 0 and 6 + n == length
            if op == OP_MESSAGE:
                cid = struct.unpack_from("<H", body)[0] if length >= MESSAGE_HEADER else -1
                return cid in self.channels
            parse = _PARSERS.get(op)
            if parse is None:
                return False
            parse(body)
            return True
        except _Bad:
            return False


_PARSERS = {
    OP_SCHEMA: _schema,
    OP_CHANNEL: _channel,
    OP_METADATA: _metadata,
    OP_ATTACHMENT: _attachment,
}
_NAMES = {
    OP_HEADER: "header",
    OP_SCHEMA: "schema",
    OP_CHANNEL: "channel",
    OP_MESSAGE: "message",
    OP_CHUNK: "chunk",
    OP_ATTACHMENT: "attachment",
    OP_METADATA: "metadata",
    OP_DATA_END: "data_end",
    OP_FOOTER: "footer",
}
