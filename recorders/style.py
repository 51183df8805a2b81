"""How results are drawn, shared by the Rerun and MCAP sinks: a candidate's fate (RGB 0-255),
the false colours of code images and the mosaic that tiles them."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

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


MOSAIC_COLUMNS = 8
MOSAIC_GAP_PX = 2
MOSAIC_GAP = -2  # code value of the gap between tiles (-1 is a tile's background)


def code_mosaic(
    tiles: NDArray[np.int32], fill: int
) -> tuple[NDArray[np.int32], NDArray[np.float32]]:
    """(N, n, n) tiles -> (mosaic with ``fill`` between tiles, top-left corner of each tile
    (N, 2) in x, y). ``MOSAIC_COLUMNS`` per row: a tile's place depends on its index only."""
    count, n = tiles.shape[0], tiles.shape[1]
    cols = min(MOSAIC_COLUMNS, count)
    rows = -(-count // MOSAIC_COLUMNS)
    step = n + MOSAIC_GAP_PX
    mosaic = np.full((rows * step - MOSAIC_GAP_PX, cols * step - MOSAIC_GAP_PX), fill, tiles.dtype)
    origins = np.zeros((count, 2), np.float32)
    for i in range(count):
        y, x = (i // MOSAIC_COLUMNS) * step, (i % MOSAIC_COLUMNS) * step
        mosaic[y : y + n, x : x + n] = tiles[i]
        origins[i] = (x, y)
    return mosaic, origins


def code_palette(bits: int) -> NDArray[np.uint32]:
    """(514,) lookup table of RGBA pixels packed in uint32: entries 0..511 colour each
    value of a code's 9 top bits (built with :func:`code_colours`, so the
    colours are the same), 512 the background (-1), 513 the gap between mosaic tiles."""
    top = np.arange(512, dtype=np.int64) << max(bits - 9, 0)
    rgba = np.full((514, 4), 255, np.uint8)
    rgba[:512, :3] = code_colours(top, bits)
    rgba[512, :3] = 0
    rgba[513, :3] = 60
    return rgba.view(np.uint32).reshape(514)


def colour_codes(codes: NDArray[np.int32], lut: NDArray[np.uint32], bits: int) -> NDArray[np.uint8]:
    """Code image(s) (-1 background, ``MOSAIC_GAP``) -> RGBA (..., 4) via
    :func:`code_palette`: one 4-byte gather, ~10x faster than ``code_colours`` on a
    mosaic of 40 tiles of 64 x 64."""
    c = np.asarray(codes, dtype=np.int32)
    idx = np.where(c >= 0, (c >> max(bits - 9, 0)) & 0x1FF, 511 - c)  # -1 -> 512, -2 -> 513
    return np.take(lut, idx).view(np.uint8).reshape(*c.shape, 4)


def code_class_ids(codes: NDArray[np.int32], bits: int) -> NDArray[np.uint16]:
    """Code image(s) -> class ids for a segmentation image coloured by
    :func:`code_classes`: 1 + a code's 9 top bits, 0 the background (-1), 513 the gap."""
    c = np.asarray(codes, dtype=np.int32)
    ids = np.where(c >= 0, ((c >> max(bits - 9, 0)) & 0x1FF) + 1, 0)
    return np.where(c == MOSAIC_GAP, 513, ids).astype(np.uint16)


def code_classes(bits: int) -> list[tuple[int, str, tuple[int, int, int]]]:
    """(class id, label, RGB) for every :func:`code_class_ids` value, the colours of
    :func:`code_palette` (so both sinks draw codes alike)."""
    rgb = code_palette(bits).view(np.uint8).reshape(-1, 4)[:, :3].astype(int)

    def colour(i: int) -> tuple[int, int, int]:
        return (int(rgb[i, 0]), int(rgb[i, 1]), int(rgb[i, 2]))

    out = [(0, "background", colour(512))]
    out += [(k + 1, f"code {k:03x}..", colour(k)) for k in range(512)]
    out.append((513, "gap", colour(513)))
    return out
