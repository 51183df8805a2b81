"""Camera images from decoded MCAP messages to (H, W, 3) uint8 RGB, with size caps first.

Compressed images (sensor_msgs/CompressedImage, foxglove.CompressedImage): JPEG or PNG,
recognised by their magic bytes (the ``format`` field is often wrong), decoded with Pillow.
The size is read from the header and checked against ``max_pixels`` before any pixel is
decoded; a truncated or broken stream is an error, not a partial image (Pillow raises, and
unlike OpenCV it prints nothing on stderr). Raw images (sensor_msgs/Image,
foxglove.RawImage): the encodings in :data:`RAW_ENCODINGS`; ``height x width`` is checked
against the cap before the data is touched, and rows may be padded (``step``).

Every failure is ``(None, reason)`` with reason a counter name (see docs/streaming.md):
``skipped_oversize_image``, ``skipped_empty_image``, ``skipped_corrupt_image``,
``skipped_image_size_mismatch``, ``skipped_unsupported_format:<fmt>``,
``skipped_unsupported_encoding:<enc>``.
"""

from __future__ import annotations

import io
import warnings
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from PIL import Image, UnidentifiedImageError

#: 4096 x 4096: a 4K camera fits; a corrupt size field or a decompression bomb does not
MAX_PIXELS = 1 << 24
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8\xff"
U8 = NDArray[np.uint8]

#: encoding -> (bytes per pixel, converter from the (H, W*bpp) byte rows to RGB)
_BAYER = {
    "bayer_rggb8": cv2.COLOR_BayerBG2RGB,  # OpenCV names the pattern from the 2nd row
    "bayer_bggr8": cv2.COLOR_BayerRG2RGB,
    "bayer_gbrg8": cv2.COLOR_BayerGR2RGB,
    "bayer_grbg8": cv2.COLOR_BayerGB2RGB,
}
RAW_ENCODINGS = (
    "rgb8",
    "bgr8",
    "rgba8",
    "bgra8",
    "mono8",
    "8uc1",
    "mono16",
    "rgb16",
    "bgr16",
    "yuv422",
    "uyvy",
    "yuv422_yuy2",
    "yuyv",
    *_BAYER,
)


def _bytes(raw: Any) -> U8:
    if isinstance(raw, bytes | bytearray | memoryview):
        return np.frombuffer(raw, dtype=np.uint8)
    return np.asarray(raw, dtype=np.uint8).reshape(-1)


def compressed_size(data: bytes | memoryview) -> tuple[str, tuple[int, int] | None]:
    """(``"jpeg"``/``"png"``/``""``, (width, height) from the header or None)."""
    head = bytes(data[:32])
    if head.startswith(PNG_MAGIC):
        if len(head) >= 24 and head[12:16] == b"IHDR":
            return "png", (int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big"))
        return "png", None
    if head.startswith(JPEG_MAGIC):
        return "jpeg", _jpeg_size(data)
    return "", None


def _jpeg_size(data: bytes | memoryview) -> tuple[int, int] | None:
    """Width, height from the first SOFn marker (walks the marker segments only)."""
    pos, n = 2, len(data)
    while pos + 4 <= n:
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            pos += 2
            continue
        seg = int.from_bytes(bytes(data[pos + 2 : pos + 4]), "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if pos + 9 > n:
                return None
            h = int.from_bytes(bytes(data[pos + 5 : pos + 7]), "big")
            w = int.from_bytes(bytes(data[pos + 7 : pos + 9]), "big")
            return w, h
        pos += 2 + seg
    return None


def decode_compressed(
    data: bytes | memoryview, fmt: str = "", *, max_pixels: int = MAX_PIXELS
) -> tuple[U8 | None, str]:
    """JPEG/PNG bytes -> RGB, or (None, reason)."""
    if "compresseddepth" in fmt.lower():
        return None, f"skipped_unsupported_format:{fmt}"
    kind, size = compressed_size(data)
    if not kind:
        label = (fmt or "unknown").split(";")[0].strip() or "unknown"
        return None, f"skipped_unsupported_format:{label}"
    if size is None:
        return None, "skipped_corrupt_image"
    if size[0] * size[1] == 0:
        return None, "skipped_empty_image"
    if size[0] * size[1] > max_pixels:
        return None, "skipped_oversize_image"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            img = Image.open(io.BytesIO(bytes(data)), formats=[kind.upper()])
            if img.size != size:
                return None, "skipped_corrupt_image"
            if img.mode.startswith(("I", "F")):  # 16-bit / float: depth, not colour
                return None, f"skipped_unsupported_format:{kind}-{img.mode}"
            rgb = np.array(img.convert("RGB"), dtype=np.uint8)
    except (Image.DecompressionBombWarning, Image.DecompressionBombError):
        return None, "skipped_oversize_image"
    except (OSError, UnidentifiedImageError, ValueError, SyntaxError):
        return None, "skipped_corrupt_image"  # truncated, broken stream, bad header
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        return None, "skipped_corrupt_image"
    return rgb, ""


def decode_raw(
    data: Any,
    encoding: str,
    width: int,
    height: int,
    step: int,
    *,
    big_endian: bool = False,
    max_pixels: int = MAX_PIXELS,
) -> tuple[U8 | None, str]:
    """A raw image message's fields -> RGB, or (None, reason)."""
    enc = encoding.strip().lower()
    if enc not in RAW_ENCODINGS:
        return None, f"skipped_unsupported_encoding:{encoding}"
    w, h = int(width), int(height)
    if w <= 0 or h <= 0:
        return None, "skipped_empty_image"
    if w * h > max_pixels:
        return None, "skipped_oversize_image"
    bpp = {"rgba8": 4, "bgra8": 4, "mono16": 2, "rgb16": 6, "bgr16": 6}.get(enc, 3)
    if enc in ("mono8", "8uc1") or enc in _BAYER:
        bpp = 1
    if enc in ("yuv422", "uyvy", "yuv422_yuy2", "yuyv"):
        bpp = 2
        if w % 2:
            return None, "skipped_image_size_mismatch"
    step = int(step) or w * bpp
    buf = _bytes(data)
    if step < w * bpp or buf.size < step * h:
        return None, "skipped_image_size_mismatch"
    rows = buf[: step * h].reshape(h, step)[:, : w * bpp]  # rows may be padded
    if bpp in (2, 6) and enc not in ("yuv422", "uyvy", "yuv422_yuy2", "yuyv"):
        words = rows.reshape(h, -1, 2)
        hi = words[..., 0] if big_endian else words[..., 1]
        rows = np.ascontiguousarray(hi)  # 16 bit -> its top 8 bits
        bpp //= 2
    if enc in ("mono8", "8uc1", "mono16"):
        img = np.repeat(rows.reshape(h, w, 1), 3, axis=2)
    elif enc in _BAYER:
        img = cv2.cvtColor(np.ascontiguousarray(rows), _BAYER[enc])
    elif enc in ("yuv422", "uyvy"):
        img = cv2.cvtColor(np.ascontiguousarray(rows).reshape(h, w, 2), cv2.COLOR_YUV2RGB_UYVY)
    elif enc in ("yuv422_yuy2", "yuyv"):
        img = cv2.cvtColor(np.ascontiguousarray(rows).reshape(h, w, 2), cv2.COLOR_YUV2RGB_YUYV)
    else:
        px = rows.reshape(h, w, bpp)
        if enc.startswith("bgr"):
            px = px[..., [2, 1, 0]]
        img = px[..., :3]
    return np.array(img, dtype=np.uint8, order="C"), ""  # a copy: never a view of the message
