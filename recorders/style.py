"""How results are drawn, shared by the Rerun and MCAP sinks: a candidate's fate (RGB 0-255)
and label, a pick's label, the diagnostics' levels, the false colours of code images and
the mosaic that tiles them."""

from __future__ import annotations

import math
from functools import cache
from typing import TypeVar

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
    "weak_pose": (160, 110, 80),  # too few PnP inliers to trust: brown
    "contradicted_pose": (220, 120, 200),  # would hide a brick that is seen: pink
    "misfit_pose": (150, 150, 60),  # its own mask lies outside its silhouette: olive
    "isolated_pose": (0, 200, 200),  # touches no other pose, others survived: teal
    "duplicate_pose": (100, 100, 220),  # the same brick as a better survivor: indigo
}
FATE_LABELS = {
    "": "PICK",
    "not_top_k": "not top-k",
    "occluded": "occluded",
    "low_layer": "low layer",
    "blocked": "blocked",
    "uncertain_pose": "uncertain pose",
    "no_pose": "no pose",
    "weak_pose": "weak pose",
    "contradicted_pose": "contradicted pose",
    "misfit_pose": "misfit pose",
    "isolated_pose": "isolated pose",
    "duplicate_pose": "duplicate pose",
}


def fate_colour(reason: str) -> tuple[int, int, int]:
    return FATE_COLOURS.get(reason, (255, 255, 255))


#: Code images are drawn by their leading bits: the ones the network gets right (bits
#: 8+ are near chance, docs/pose.md), and few enough colours for a palette PNG.
CODE_COLOUR_BITS = 7
_N_CODE_COLOURS = 2**CODE_COLOUR_BITS


def code_colours(codes: np.ndarray, bits: int) -> np.ndarray:
    """Code image (n, n) int (-1 = background) -> RGB uint8: the 7 leading bits as
    R (3 bits), G (2) and B (2) levels, so neighbouring surface regions get distinct
    colours. The reference for the lookup tables below."""
    c = np.asarray(codes, dtype=np.int64)
    out = np.zeros((*c.shape, 3), np.uint8)
    fg = c >= 0
    top = (c[fg] >> max(bits - CODE_COLOUR_BITS, 0)) & (_N_CODE_COLOURS - 1)
    out[..., 0][fg] = (40 + (top >> 4) * 30).astype(np.uint8)
    out[..., 1][fg] = (40 + ((top >> 2) & 3) * 70).astype(np.uint8)
    out[..., 2][fg] = (40 + (top & 3) * 70).astype(np.uint8)
    return out


MOSAIC_COLUMNS = 8
MOSAIC_GAP_PX = 2
MOSAIC_GAP = -2  # code value of the gap between tiles (-1 is a tile's background)


def mosaic_origins(count: int, n: int) -> NDArray[np.float32]:
    """Top-left corner (x, y) of each of ``count`` tiles of ``n`` px in :func:`code_mosaic`:
    ``MOSAIC_COLUMNS`` per row, a tile's place depends on its index only."""
    step = n + MOSAIC_GAP_PX
    i = np.arange(count)
    return np.stack([(i % MOSAIC_COLUMNS) * step, (i // MOSAIC_COLUMNS) * step], axis=1).astype(
        np.float32
    )


_Tile = TypeVar("_Tile", bound=np.generic)


def code_mosaic(tiles: NDArray[_Tile], fill: int) -> tuple[NDArray[_Tile], NDArray[np.float32]]:
    """(N, n, n) tiles -> (mosaic of their dtype with ``fill`` between tiles,
    :func:`mosaic_origins`)."""
    count, n = tiles.shape[0], tiles.shape[1]
    cols = min(MOSAIC_COLUMNS, count)
    rows = -(-count // MOSAIC_COLUMNS)
    step = n + MOSAIC_GAP_PX
    mosaic = np.full((rows * step - MOSAIC_GAP_PX, cols * step - MOSAIC_GAP_PX), fill, tiles.dtype)
    origins = mosaic_origins(count, n)
    for tile, (x, y) in zip(tiles, origins.astype(int), strict=True):
        mosaic[y : y + n, x : x + n] = tile
    return mosaic, origins


def code_colour_index(codes: NDArray[np.int32], bits: int) -> NDArray[np.uint8]:
    """Code image(s) -> palette index: a code's 7 leading bits (0..127), then
    ``CODE_BACKGROUND`` for -1 and ``CODE_GAP`` for the mosaic gap. Codes lie in
    [-2, 2**bits): one gather from a table of every code (a sink pays this per frame)."""
    c = np.asarray(codes)
    if bits > _LUT_MAX_BITS:
        return _colour_index(c, bits)
    # -1 and -2 index the table's last two entries; "wrap": a code from a model with more
    # bits than ``bits`` gets some colour, not an IndexError in a sink
    return np.take(_code_lut(bits), c, mode="wrap")


_LUT_MAX_BITS = 20  # a 1 MB table


@cache
def _code_lut(bits: int) -> NDArray[np.uint8]:
    lut = _colour_index(np.arange(-2, 2**bits, dtype=np.int64), bits)
    lut = np.roll(lut, -2)  # code k at k, then -2 and -1 last: negative indices need no shift
    lut.flags.writeable = False
    return lut


def _colour_index(codes: NDArray[np.integer], bits: int) -> NDArray[np.uint8]:
    c = np.asarray(codes, dtype=np.int64)
    top = (c >> max(bits - CODE_COLOUR_BITS, 0)) & (_N_CODE_COLOURS - 1)
    idx = np.where(c >= 0, top, np.where(c == MOSAIC_GAP, CODE_GAP, CODE_BACKGROUND))
    return idx.astype(np.uint8)


CODE_BACKGROUND = _N_CODE_COLOURS  # palette index of a tile's background (black)
CODE_GAP = _N_CODE_COLOURS + 1  # palette index of the gap between tiles (grey)


def code_palette(bits: int) -> NDArray[np.uint8]:
    """(130, 3) RGB for every :func:`code_colour_index` value (built with
    :func:`code_colours`, so the colours are the same): 128 codes, background, gap."""
    top = np.arange(_N_CODE_COLOURS, dtype=np.int64) << max(bits - CODE_COLOUR_BITS, 0)
    rgb = np.zeros((_N_CODE_COLOURS + 2, 3), np.uint8)
    rgb[:_N_CODE_COLOURS] = code_colours(top, bits)
    rgb[CODE_GAP] = 60
    return rgb


def colour_codes(codes: NDArray[np.int32], bits: int) -> NDArray[np.uint8]:
    """Code image(s) -> RGB (..., 3) through the palette: one gather, ~10x faster than
    :func:`code_colours` on a mosaic of 40 tiles of 64 x 64."""
    return code_palette(bits)[code_colour_index(codes, bits)]


def fmt_m(value: float) -> str:
    return f"{value:.2f}m" if math.isfinite(value) else "n/a"


def candidate_label(index: int, reason: str, rank: int | None, ratio: float, height: float) -> str:
    """A candidate's label in both sinks: "#3 occluded r=0.62 h=0.41m"; a pick reads
    "#3 PICK rank 0 r=... h=..."."""
    fate = f"PICK rank {rank}" if rank is not None else FATE_LABELS.get(reason, reason)
    r = f"{ratio:.2f}" if math.isfinite(ratio) else "n/a"
    return f"#{index} {fate} r={r} h={fmt_m(height)}"


def pick_label(
    rank: int, index: int, height: float, track_id: int = -1, relaxed_to: float | None = None
) -> str:
    """A pick's label in the 3D views: "pick 0 #3 h=0.41m", with ", id 7" when tracked and
    ", vis>=0.8" when it passed a fallback visibility threshold only."""
    label = f"pick {rank} #{index} h={fmt_m(height)}"
    label += f", id {track_id}" if track_id >= 0 else ""
    return label + (f", vis>={relaxed_to:g}" if relaxed_to is not None else "")


#: The levels of a diagnostic, as both sinks log them; other spellings map onto them
LEVELS = ("DEBUG", "INFO", "WARN", "ERROR", "CRITICAL")
_LEVEL_ALIASES = {"WARNING": "WARN", "FATAL": "CRITICAL", "ERR": "ERROR"}


def log_level(level: str) -> str:
    """A diagnostic's level as one of :data:`LEVELS` ("warning" -> "WARN"; unknown: INFO)."""
    name = level.strip().upper()
    name = _LEVEL_ALIASES.get(name, name)
    return name if name in LEVELS else "INFO"
