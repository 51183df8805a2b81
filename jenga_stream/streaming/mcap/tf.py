"""The TF tree of a log (``/tf_static``): edges from TFMessages, lookups through the tree."""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from jenga_stream.geometry import invert
from jenga_stream.streaming.frames import F64


def tf_edges(msgs: Sequence[Any]) -> dict[tuple[str, str], F64]:
    """TFMessages -> {(parent, child): parent_from_child}; rotations are xyzw."""
    edges: dict[tuple[str, str], F64] = {}
    for msg in msgs:
        for t in msg.transforms:
            q = t.transform.rotation
            quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
            if not np.isfinite(quat).all() or np.linalg.norm(quat) < 1e-9:
                continue
            m = np.eye(4)
            m[:3, :3] = Rotation.from_quat(quat).as_matrix()  # scipy: scalar last
            tr = t.transform.translation
            m[:3, 3] = [tr.x, tr.y, tr.z]
            edges[(str(t.header.frame_id), str(t.child_frame_id))] = m
    return edges


def tf_lookup(edges: Mapping[tuple[str, str], F64], target: str, source: str) -> F64 | None:
    """``target_from_source`` through a TF tree (breadth first over both directions)."""
    neighbours: dict[str, list[tuple[str, F64]]] = {}
    for (parent, child), m in edges.items():
        neighbours.setdefault(parent, []).append((child, m))
        neighbours.setdefault(child, []).append((parent, invert(m)))
    found: dict[str, F64] = {target: np.eye(4)}  # frame -> target_from_frame
    queue = deque([target])
    while queue:
        frame = queue.popleft()
        if frame == source:
            return found[frame]
        for nxt, frame_from_nxt in neighbours.get(frame, []):
            if nxt not in found:
                found[nxt] = found[frame] @ frame_from_nxt
                queue.append(nxt)
    return None
