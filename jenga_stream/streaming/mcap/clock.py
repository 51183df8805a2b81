"""Time in an MCAP log: the header stamp, released in stamp order (:class:`ReorderBuffer`)
and guarded against a clock that jumps or resets (:class:`StampGuard`)."""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

REORDER_WINDOW_NS = 500_000_000
JUMP_NS = 1_000_000_000  # a stamp this far ahead of its log time (vs its topic) is suspect
RESET_NS = 5_000_000_000  # ... or this far behind it
CONFIRM = 3  # messages of a topic that must agree before a clock jump is believed
T = TypeVar("T")


class ReorderBuffer(Generic[T]):
    """Items in, stamp order out: an item is held until a stamp ``window_ns`` after it has
    been pushed (or :meth:`drain`). Equal stamps go out by ``priority``, then arrival."""

    def __init__(self, window_ns: int) -> None:
        self.window_ns = int(window_ns)
        self._heap: list[tuple[int, int, int, T]] = []
        self._seq = itertools.count()
        self._newest: int | None = None
        self.released: int | None = None  # stamp of the last item out

    def push(self, stamp: int, priority: int, item: T) -> bool:
        """False (item dropped) when it is older than what already went out."""
        if self.released is not None and stamp < self.released:
            return False
        heapq.heappush(self._heap, (stamp, priority, next(self._seq), item))
        self._newest = stamp if self._newest is None else max(self._newest, stamp)
        return True

    def ready(self) -> Iterator[tuple[int, T]]:
        while self._heap and self._newest is not None:
            if self._heap[0][0] > self._newest - self.window_ns:
                return
            yield self._pop()

    def drain(self) -> Iterator[tuple[int, T]]:
        while self._heap:
            yield self._pop()

    def restart(self) -> Iterator[tuple[int, T]]:
        """Everything held, then a fresh start: the clock went back, older stamps are
        welcome again."""
        yield from self.drain()
        self._newest = self.released = None

    def _pop(self) -> tuple[int, T]:
        stamp, _, _, item = heapq.heappop(self._heap)
        self.released = stamp
        return stamp, item


@dataclass
class _Clock:
    ref: int | None = None  # stamp - log_time of the accepted messages (their max)
    held: list[tuple[int, Any]] = field(default_factory=list)  # (stamp, item) in doubt
    held_offset: int = 0
    held_kind: str = ""


class StampGuard(Generic[T]):
    """Per topic: a stamp whose offset to its log time leaps more than ``jump_ns`` ahead
    (or ``reset_ns`` behind) the topic's usual offset is held; ``confirm`` messages in a
    row with the new offset make it a clock jump ("jump") or reset ("reset"), accepted;
    a message back at the usual offset makes the held ones outliers, dropped. Delivery
    delays (a later log time) lower the offset and are left to the reorder buffer."""

    def __init__(
        self, jump_ns: int = JUMP_NS, reset_ns: int = RESET_NS, confirm: int = CONFIRM
    ) -> None:
        self.jump_ns, self.reset_ns, self.confirm = int(jump_ns), int(reset_ns), int(confirm)
        self._clocks: dict[str, _Clock] = {}

    def push(
        self, topic: str, stamp: int, log_time: int, item: T
    ) -> tuple[list[tuple[int, T]], list[tuple[int, T]], str]:
        """(accepted, dropped as outliers, "" / "jump" / "reset")."""
        c = self._clocks.setdefault(topic, _Clock())
        offset = stamp - log_time
        if c.ref is None:
            c.ref = offset
            return [(stamp, item)], [], ""
        dev = offset - c.ref
        kind = "jump" if dev > self.jump_ns else "reset" if dev < -self.reset_ns else ""
        if not kind:
            dropped, c.held = c.held, []
            c.ref = max(c.ref, offset)
            return [(stamp, item)], dropped, ""
        dropped = []
        if not c.held or c.held_kind != kind or abs(offset - c.held_offset) > self.jump_ns:
            dropped, c.held = c.held, []
            c.held_offset, c.held_kind = offset, kind
        c.held.append((stamp, item))
        if len(c.held) < self.confirm:
            return [], dropped, ""
        accepted, c.held = c.held, []
        c.ref = offset
        return accepted, dropped, kind

    def flush(self) -> Iterator[tuple[str, int, T]]:
        """What is still held at the end of the stream (nothing came to contradict it)."""
        for topic, c in self._clocks.items():
            for stamp, item in c.held:
                yield topic, stamp, item
            c.held = []
