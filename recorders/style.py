"""How a candidate's fate is drawn, shared by the Rerun and MCAP sinks (RGB 0-255)."""

from __future__ import annotations

import numpy as np

#: Reason code (jenga_stream.selection.select) -> colour. "" = picked.
FATE_COLOURS: dict[str, tuple[int, int, int]] = {
    "": (40, 220, 60),  # picked: green
    "not_top_k": (90, 160, 255),  # would pass, ranked below k: blue
    "occluded": (255, 170, 0),  # vision filter: orange
    "low_layer": (170, 90, 255),  # below the top layer: purple
    "blocked": (255, 60, 60),  # structural rule: red
    "uncertain_pose": (200, 200, 200),  # low PnP confidence: grey
    "no_pose": (120, 120, 120),  # PnP failed: dark grey
}
FATE_LABELS = {
    "": "PICK",
    "not_top_k": "not top-k",
    "occluded": "occluded",
    "low_layer": "low layer",
    "blocked": "blocked",
    "uncertain_pose": "uncertain pose",
    "no_pose": "no pose",
}


def fate_colour(reason: str) -> tuple[int, int, int]:
    return FATE_COLOURS.get(reason, (255, 255, 255))


def code_colours(codes: np.ndarray, bits: int) -> np.ndarray:
    """Code image (n, n) int (-1 = background) -> RGB uint8: the 3 x 3 most significant
    bits as R, G, B levels, so neighbouring surface regions get distinct colours."""
    c = np.asarray(codes, dtype=np.int64)
    out = np.zeros((*c.shape, 3), np.uint8)
    fg = c >= 0
    top = (c[fg] >> max(bits - 9, 0)) & 0x1FF
    for ch in range(3):
        level = (top >> (6 - 3 * ch)) & 0x7
        out[..., ch][fg] = (40 + level * 30).astype(np.uint8)
    return out
