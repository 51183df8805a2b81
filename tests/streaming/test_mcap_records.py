"""The tolerant MCAP record reader at the byte level: torn chunks give their complete
blocks, a decompression bomb is capped, an unfinished streaming chunk is salvaged,
garbage is skipped to the next record, the report says how much was read."""

from __future__ import annotations

import io
import os
from collections import Counter

import pytest
from mcap.records import Message
from mcap.writer import CompressionType, Writer

from jenga_stream.streaming.mcap.records import Limits, Scanner


def _file(
    n: int = 400, *, compression: CompressionType = CompressionType.ZSTD, chunk: int = 1 << 20
) -> bytes:
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=chunk, compression=compression)
    w.start("x", "test")
    cid = w.register_channel("/t", "bytes", 0)
    for i in range(n):  # incompressible: a chunk is several zstd/lz4 blocks
        w.add_message(cid, log_time=i, data=os.urandom(1000), publish_time=i)
    w.finish()
    return buf.getvalue()


def _scan(data: bytes, limits: Limits | None = None) -> tuple[list[int], Counter[str], Scanner]:
    stats: Counter[str] = Counter()
    sc = Scanner(io.BytesIO(data), stats, limits=limits)
    times = [r.log_time for r in sc if isinstance(r, Message)]
    return times, stats, sc


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4])
def test_a_chunk_cut_in_half_gives_its_complete_blocks(compression: CompressionType) -> None:
    data = _file(compression=compression)  # one ~400 kB chunk
    times, stats, sc = _scan(data[: len(data) // 2])
    assert 0 < len(times) < 400 and times == list(range(len(times)))  # a prefix, in order
    assert stats["partial_chunks"] == 1 and stats["salvaged_messages"] == len(times)
    assert sc.report.truncated and not sc.report.complete
    text = sc.report.describe()
    assert "truncated" in text and f"recovered {len(times)} messages" in text


@pytest.mark.parametrize(
    "compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE]
)
def test_a_complete_file_reads_whole(compression: CompressionType) -> None:
    times, stats, sc = _scan(_file(50, chunk=4096, compression=compression))
    assert times == list(range(50)) and sc.report.complete and not sc.report.truncated
    assert not stats


def test_a_decompression_bomb_is_capped() -> None:
    data = _file(200)
    times, stats, _ = _scan(data, Limits(max_chunk_bytes=50_000))
    assert times == [] and stats["oversize_chunk"] == 1


def test_garbage_and_absurd_lengths_are_skipped() -> None:
    data = bytearray(_file(60, chunk=4096, compression=CompressionType.NONE))
    good_times, _, _ = _scan(bytes(data))
    # records: header, then chunk / message index pairs. A length of 2^62 on the second
    # chunk, 500 bytes of junk before the fifth
    starts = []
    pos = 8
    while pos < len(data) and len(starts) < 12:
        starts.append(pos)
        pos += 9 + int.from_bytes(data[pos + 1 : pos + 9], "little")
    assert data[starts[3]] == 6 and data[starts[9]] == 6  # chunks
    data[starts[3] + 1 : starts[3] + 9] = (1 << 62).to_bytes(8, "little")
    data[starts[9] : starts[9]] = b"\x00" + os.urandom(499)
    times, stats, _ = _scan(bytes(data))
    assert stats["absurd_record_length"] == 1 and stats["bad_record:opcode"] == 1
    assert stats["resync_bytes"] >= 500
    assert set(times) < set(good_times) and len(times) > len(good_times) // 2
    assert max(times) == max(good_times)  # everything after the damage came back
