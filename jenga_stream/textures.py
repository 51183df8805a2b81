"""Procedural textures (uint8 RGB images) for bricks, floors and walls.

Every texture is a pure function of a seed and a few parameters, so a scene
description only has to store those to be re-rendered byte for byte.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

U8 = NDArray[np.uint8]
F32 = NDArray[np.float32]

FLOOR_KINDS = ("concrete", "planks", "tiles", "asphalt")
WALL_KINDS = ("plaster", "concrete", "panels", "blocks")


def fractal_noise(
    rng: np.random.Generator, size: int, *, octaves: int = 5, base: int = 4, decay: float = 0.55
) -> F32:
    """Periodic (seamlessly tiling) fractal noise in [0, 1], by spectral synthesis.

    Frequencies from ``base`` cycles per tile up ``octaves`` octaves, each
    octave's amplitude ``decay`` times the previous one; random phases.
    """
    fy = np.fft.fftfreq(size)[:, None] * size
    fx = np.fft.rfftfreq(size)[None, :] * size
    freq = np.sqrt(fx**2 + fy**2)
    octave = np.log2(np.maximum(freq, 1e-9) / base)
    amp = np.where(
        (octave >= -0.5) & (octave <= octaves - 0.5), decay ** np.clip(octave, 0, None), 0.0
    )
    amp = amp / np.maximum(freq, 1.0)
    phase = rng.uniform(0.0, 2.0 * np.pi, size=amp.shape)
    out = np.fft.irfft2(amp * np.exp(1j * phase), s=(size, size)).astype(np.float32)
    lo, hi = float(out.min()), float(out.max())
    return (out - lo) / max(hi - lo, 1e-6)


def _colourise(
    value: F32, dark: Sequence[float] | np.ndarray, light: Sequence[float] | np.ndarray
) -> U8:
    d = np.asarray(dark, np.float32)
    lgt = np.asarray(light, np.float32)
    img = d + value[..., None] * (lgt - d)
    return np.clip(img, 0, 255).astype(np.uint8)


def clay_texture(seed: int, *, size: int = 256, tint: Sequence[float] = (1.0, 1.0, 1.0)) -> U8:
    """Fired-clay brick surface: red-orange base, blotches, pores and grain."""
    rng = np.random.default_rng(seed)
    base = np.array([150.0, 70.0, 45.0]) * rng.uniform(0.75, 1.25) * np.asarray(tint)
    blotch = fractal_noise(rng, size, octaves=4, base=3)
    grain = fractal_noise(rng, size, octaves=3, base=48)
    pores = (rng.random((size, size)) < 0.004).astype(np.float32)
    pores = cv2.GaussianBlur(pores, (3, 3), 0.8) * 4.0
    shade = 0.75 + 0.35 * blotch + 0.15 * (grain - 0.5) - 0.35 * np.clip(pores, 0, 1)
    img = base[None, None, :] * shade[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def floor_texture(seed: int, kind: str, *, size: int = 512) -> U8:
    rng = np.random.default_rng(seed)
    noise = fractal_noise(rng, size, octaves=6, base=4)
    if kind == "concrete":
        grey = rng.uniform(90, 170)
        return _colourise(noise, (grey * 0.7,) * 3, (grey * 1.2,) * 3)
    if kind == "asphalt":
        fine = fractal_noise(rng, size, octaves=2, base=128)
        return _colourise(0.4 * noise + 0.6 * fine, (30, 30, 32), (95, 95, 100))
    if kind == "planks":
        wood = np.array([120.0, 85.0, 55.0]) * rng.uniform(0.7, 1.3)
        rows = np.arange(size)[:, None] // (size // 8)
        stripes = fractal_noise(rng, size, octaves=3, base=2)
        grain = np.sin(np.linspace(0, 40 * np.pi, size))[None, :] * 0.08
        shade = 0.7 + 0.3 * stripes + grain + 0.1 * ((rows % 2) - 0.5)
        shade[(np.arange(size) % (size // 8)) < 3, :] *= 0.5
        return np.clip(wood * shade[..., None], 0, 255).astype(np.uint8)
    if kind == "tiles":
        colour = rng.uniform(60, 220, size=3)
        img = _colourise(noise, colour * 0.85, colour * 1.1).astype(np.float32)
        grout = (np.arange(size) % (size // 4)) < 4
        img[grout, :] = 70
        img[:, grout] = 70
        return img.astype(np.uint8)
    raise ValueError(f"unknown floor texture kind {kind!r}; choose from {FLOOR_KINDS}")


def wall_texture(seed: int, kind: str, *, size: int = 512) -> U8:
    rng = np.random.default_rng(seed)
    noise = fractal_noise(rng, size, octaves=5, base=3)
    colour = rng.uniform(80, 235, size=3)
    if kind == "plaster":
        return _colourise(noise, colour * 0.9, colour)
    if kind == "concrete":
        g = float(colour.mean())
        return _colourise(noise, (g * 0.7,) * 3, (g,) * 3)
    if kind == "panels":
        img = _colourise(noise, colour * 0.85, colour).astype(np.float32)
        img[:, (np.arange(size) % (size // 3)) < 5] *= 0.6
        return img.astype(np.uint8)
    if kind == "blocks":
        img = _colourise(noise, colour * 0.8, colour).astype(np.float32)
        rows = np.arange(size) // (size // 6)
        joints_h = (np.arange(size) % (size // 6)) < 4
        img[joints_h, :] *= 0.6
        for r in range(6):
            off = 0 if r % 2 == 0 else size // 6
            cols = ((np.arange(size) + off) % (size // 3)) < 4
            img[np.ix_(rows == r, cols)] *= 0.6
        return img.astype(np.uint8)
    raise ValueError(f"unknown wall texture kind {kind!r}; choose from {WALL_KINDS}")
