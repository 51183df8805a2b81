"""Images rendered from a frame's result, shared by the Rerun and MCAP sinks.

- the visible masks painted by fate (picks painted last, so a pick is never hidden where
  masks overlap), as class ids (:data:`FATE_CLASS`) and as a palette PNG whose
  background is transparent (it is drawn over the camera image);
- every candidate's code image in one mosaic (:func:`recorders.style.code_mosaic`), in the
  code colours, as a palette PNG.

Both PNGs are one byte a pixel (cheap to encode, a few kB each; :func:`pngs`): a frame's
raw masks and codes are ~0.5 MB, which the Rerun SDK would otherwise hold for a whole
batch.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from functools import cache

import numpy as np
from isal import isal_zlib
from numpy.typing import NDArray

from jenga_stream.results import FrameResult
from recorders.style import (
    CODE_BACKGROUND,
    CODE_GAP,
    FATE_COLOURS,
    code_colour_index,
    code_mosaic,
    code_palette,
)

#: Class id per reason code; 0 is background. Unknown reasons get OTHER_CLASS.
FATE_CLASS = {reason: i + 1 for i, reason in enumerate(FATE_COLOURS)}
OTHER_CLASS = len(FATE_COLOURS) + 1
#: Masks are painted in this order, so the picks end up on top where masks overlap.
DRAW_ORDER = (
    "no_pose",
    "weak_pose",
    "contradicted_pose",
    "misfit_pose",
    "isolated_pose",
    "duplicate_pose",
    "uncertain_pose",
    "low_layer",
    "blocked",
    "occluded",
    "not_top_k",
    "",
)

MASK_PALETTE = np.zeros((256, 3), np.uint8)  # class id -> RGB; 0 black (transparent in PNG)
for _reason, _cls in FATE_CLASS.items():
    MASK_PALETTE[_cls] = FATE_COLOURS[_reason]
MASK_PALETTE[OTHER_CLASS] = (255, 255, 255)
MASK_PALETTE.flags.writeable = False


def fate_classes(reasons: tuple[str, ...]) -> NDArray[np.uint8]:
    """(N,) class id of each reason; ``MASK_PALETTE[fate_classes(r)]`` is their colours
    as one (N, 3) array (cheaper for the SDKs than a list of tuples)."""
    return np.fromiter((FATE_CLASS.get(r, OTHER_CLASS) for r in reasons), np.uint8, len(reasons))


def fate_label_image(
    result: FrameResult, reasons: tuple[str, ...], width: int, height: int
) -> NDArray[np.uint8]:
    """(H, W) class ids of the visible masks (0 = background), picks painted last; each
    mask touches only its RoI window."""
    labels = np.zeros((height, width), np.uint8)
    masks = result.poses.masks
    rank = {r: k for k, r in enumerate(DRAW_ORDER)}
    for i in sorted(range(len(masks)), key=lambda i: rank.get(reasons[i], -1)):
        xa, ya, xb, yb = masks.windows[i]
        if masks.crops[i].size:
            labels[ya:yb, xa:xb][masks.crops[i]] = FATE_CLASS.get(reasons[i], OTHER_CLASS)
    return labels


def mask_labels(result: FrameResult) -> NDArray[np.uint8]:
    w, h = result.image_size
    return fate_label_image(result, result.selection.reasons, w, h)


def mask_image(result: FrameResult) -> NDArray[np.uint8]:
    """Visible masks painted in their fate colour on black (H, W, 3) RGB."""
    return MASK_PALETTE[mask_labels(result)]


def code_index_mosaic(result: FrameResult, bits: int) -> NDArray[np.uint8]:
    """All code images tiled row-major in detection order: palette indices
    (:func:`recorders.style.code_colour_index`), (1, 1) background when there are none."""
    if len(result) == 0:
        return np.full((1, 1), CODE_BACKGROUND, np.uint8)
    # index the tiles, then tile the bytes: the same image as indexing the int32 mosaic
    mosaic, _ = code_mosaic(code_colour_index(result.poses.codes, bits), CODE_GAP)
    return mosaic


def code_image(result: FrameResult, bits: int) -> NDArray[np.uint8]:
    """:func:`code_index_mosaic` in the code colours, (H, W, 3) RGB."""
    return code_palette(bits)[code_index_mosaic(result, bits)]


def palette_png(
    index: NDArray[np.uint8], palette: tuple[int, ...], transparent: int | None = None
) -> bytes:
    """A palette PNG of an index image (decodes to exactly the palette's colours);
    ``transparent``: the index drawn fully transparent. Every index must be below the
    palette's length.

    Written by hand (chunks + one zlib stream, filter "none", ISA-L level 1): these images
    are mostly flat; PIL's encoder costs ~2x zlib level 1, which costs ~4x ISA-L's
    (0.8 against 0.2 ms for a frame's code mosaic, and ~10% more bytes)."""
    h, w = index.shape
    n_colours = len(palette) // 3
    # 8 bits a pixel, whatever the palette: packing the fate masks to 4 bits cost 3x the
    # deflate it saved (0.55 against 0.16 ms, for 15% fewer bytes)
    rows = np.zeros((h, w + 1), np.uint8)  # filter byte 0, then the row
    rows[:, 1:] = index
    chunks = [
        (b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 3, 0, 0, 0)),
        (b"PLTE", bytes(palette)),
    ]
    if transparent is not None:
        alpha = np.full(n_colours, 255, np.uint8)
        alpha[transparent] = 0
        chunks.append((b"tRNS", alpha[: transparent + 1].tobytes()))
    chunks += [(b"IDAT", isal_zlib.compress(rows, 1)), (b"IEND", b"")]
    out = [b"\x89PNG\r\n\x1a\n"]
    for tag, body in chunks:
        crc = zlib.crc32(body, zlib.crc32(tag))
        out.append(struct.pack(">I", len(body)) + tag + body + struct.pack(">I", crc))
    return b"".join(out)


@cache
def _code_palette(bits: int) -> tuple[int, ...]:
    return tuple(code_palette(bits).ravel().tolist())


_MASK_PALETTE = tuple(MASK_PALETTE[: OTHER_CLASS + 1].ravel().tolist())


@dataclass(frozen=True)
class Pngs:
    masks: bytes  # fate-coloured visible masks, transparent background, image size
    codes: bytes  # the code mosaic, code colours


def pngs(result: FrameResult, bits: int) -> Pngs:
    """The masks and code PNGs of ``result`` (each sink renders its own: about 1 ms)."""
    return Pngs(
        palette_png(mask_labels(result), _MASK_PALETTE, transparent=0),
        palette_png(code_index_mosaic(result, bits), _code_palette(bits)),
    )
