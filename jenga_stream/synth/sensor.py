"""What a real camera does to the rendered image: exposure and white balance shifts,
defocus, motion blur, sensor noise and JPEG artefacts (all off by default).

Each image draws its own settings from the ranges of :class:`SensorConfig`, seeded by
its scene and view (the same split, bit for bit). Applied in this order, as in a camera:
light (exposure, white balance), optics (defocus), motion during the exposure, the
sensor's noise, then the encoder. Both trainings can apply the same effects to their
samples (``camera`` and ``p_camera`` of the detector's and the pose network's train
configs; ``train ... --camera-effects FILE``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import NDArray

U8 = NDArray[np.uint8]


@dataclass(frozen=True)
class SensorConfig:
    exposure_range: tuple[float, float] = (1.0, 1.0)  # gain on linear intensity
    white_balance_range: tuple[float, float] = (0.0, 0.0)  # |log| gain, red against blue
    defocus_px_range: tuple[float, float] = (0.0, 0.0)  # Gaussian sigma
    motion_blur_px_range: tuple[float, float] = (0.0, 0.0)  # length, in a random direction
    noise_std_range: tuple[float, float] = (0.0, 0.0)  # levels of 255, plus shot noise
    jpeg_quality_range: tuple[int, int] = (100, 100)  # 100: no extra JPEG round trip

    @property
    def active(self) -> bool:
        return self != SensorConfig()


def at_zoom(cfg: SensorConfig, zoom: float) -> SensorConfig:
    """``cfg`` for an image resampled by ``zoom`` (a training crop): the blurs' pixel
    sizes scale with it, so a crop shows what the full frame would."""
    d, m = cfg.defocus_px_range, cfg.motion_blur_px_range
    return replace(
        cfg,
        defocus_px_range=(d[0] * zoom, d[1] * zoom),
        motion_blur_px_range=(m[0] * zoom, m[1] * zoom),
    )


def degrade(rgb: U8, cfg: SensorConfig, rng: np.random.Generator) -> U8:
    """``rgb`` as a camera with ``cfg`` would have taken it (a copy; ``rgb`` unchanged)."""
    if not cfg.active:
        return rgb
    img = rgb.astype(np.float32) / 255.0
    # exposure and white balance act on linear light: undo and redo the sRGB-like gamma
    lin = img**2.2
    lin *= float(rng.uniform(*cfg.exposure_range))
    # a white-balance error is a colour temperature off: red and blue the opposite ways
    wb = float(rng.uniform(*cfg.white_balance_range)) * float(rng.choice([-1.0, 1.0]))
    lin *= np.array([np.exp(wb), 1.0, np.exp(-wb)], np.float32)
    img = np.clip(lin, 0.0, 1.0) ** (1 / 2.2)
    sigma = float(rng.uniform(*cfg.defocus_px_range))
    if sigma > 0.05:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    length = float(rng.uniform(*cfg.motion_blur_px_range))
    if length >= 1.0:
        img = cv2.filter2D(img, -1, _line_kernel(length, float(rng.uniform(0, np.pi))))
    std = float(rng.uniform(*cfg.noise_std_range)) / 255.0
    if std > 0:  # read noise plus shot noise (variance grows with the signal)
        img = img + rng.normal(0.0, 1.0, img.shape).astype(np.float32) * std * np.sqrt(0.5 + img)
    out = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    quality = int(rng.integers(cfg.jpeg_quality_range[0], cfg.jpeg_quality_range[1] + 1))
    if quality < 100:
        ok, buf = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
        back = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else None
        if back is not None:
            out = np.ascontiguousarray(back[..., ::-1])
    return out


def _line_kernel(length: float, angle: float) -> NDArray[np.float32]:
    """A normalised line of ``length`` px at ``angle``: a linear motion during exposure."""
    size = int(np.ceil(length)) | 1
    k = np.zeros((size, size), np.float32)
    c = size // 2
    dx, dy = np.cos(angle) * (length - 1) / 2, np.sin(angle) * (length - 1) / 2
    cv2.line(k, (round(c - dx), round(c - dy)), (round(c + dx), round(c + dy)), 1.0, 1)
    return k / max(float(k.sum()), 1e-6)
