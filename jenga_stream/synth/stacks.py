"""Brick stacks: regular layer patterns and the irregularities of a real pallet.

Layouts (each stack is aligned with the world axes, z up):
    - ``pallet2`` / ``pallet3``: a near-square footprint of 2 (3) bricks along
      the length; every layer is turned 90 degrees from the one below, as on a
      brick pallet.
    - ``tower``: two bricks per layer, alternating (a Jenga tower of bricks).
    - ``columns``: an n x m grid with every layer laid the same way.
    - ``units``: a grid of 3 x 3 brick units (``StackConfig.units_range`` units along
      each side), every layer laid the same way: the paper's pallets.
Irregularities: a partial top layer, bricks missing from the layer under it
(only ones with nothing on top), position/yaw jitter, a brick lying across the
top, several stacks side by side, an optional pallet underneath.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jenga_stream.geometry import make_transform, rot_z
from jenga_stream.synth.config import StackConfig

PALLET_HEIGHT_M = 0.144
PALLET_MARGIN_M = 0.03
LAYOUTS = ("pallet2", "pallet3", "columns", "tower", "units")
UNIT = 3  # bricks along each side of a unit


@dataclass(frozen=True)
class PlacedBrick:
    x: float
    y: float
    z: float
    yaw: float
    stack: int
    layer: int
    role: str = "grid"

    def world_from_obj(self) -> np.ndarray:
        return make_transform(rot_z(self.yaw), [self.x, self.y, self.z])


@dataclass(frozen=True)
class Stack:
    bricks: tuple[PlacedBrick, ...]
    footprint: tuple[float, float]  # x, y extent in metres
    centre_xy: tuple[float, float]
    on_pallet: bool


def _layer(
    n_len: int, n_wid: int, along_x: bool, pitch_len: float, pitch_wid: float
) -> list[tuple[float, float, float]]:
    """(x, y, yaw) of one layer, centred on the origin."""
    out = []
    for i in range(n_len):
        for j in range(n_wid):
            a = (i - (n_len - 1) / 2.0) * pitch_len
            b = (j - (n_wid - 1) / 2.0) * pitch_wid
            out.append((a, b, 0.0) if along_x else (b, a, np.pi / 2.0))
    return out


def _layout_layers(
    layout: str,
    n_layers: int,
    size: np.ndarray,
    gap: float,
    rng: np.random.Generator,
    units_range: tuple[int, int] = (1, 1),
) -> tuple[list[list[tuple[float, float, float]]], tuple[float, float]]:
    length, width = float(size[0]), float(size[1])
    layers = []
    if layout in ("pallet2", "pallet3", "tower"):
        n_len = {"pallet2": 2, "pallet3": 3, "tower": 1}[layout]
        # pitch >= brick + gap in both directions: the joints are never narrower than `gap`
        side = n_len * (length + gap)
        n_wid = max(2, int(np.floor(side / (width + gap))))
        side = max(side, n_wid * (width + gap))
        first = bool(rng.integers(2))
        for k in range(n_layers):
            along_x = first ^ (k % 2 == 1)
            layers.append(_layer(n_len, n_wid, along_x, side / n_len, side / n_wid))
        return layers, (side, side)
    if layout in ("columns", "units"):
        if layout == "columns":
            n_len, n_wid = int(rng.integers(2, 4)), int(rng.integers(2, 5))
        else:
            lo, hi = units_range
            n_len, n_wid = (UNIT * int(rng.integers(lo, hi + 1)) for _ in range(2))
        along_x = bool(rng.integers(2))
        for _ in range(n_layers):
            layers.append(_layer(n_len, n_wid, along_x, length + gap, width + gap))
        fx, fy = n_len * length + (n_len - 1) * gap, n_wid * width + (n_wid - 1) * gap
        return layers, ((fx, fy) if along_x else (fy, fx))
    raise ValueError(f"unknown stack layout {layout!r}")


def _irregular(
    layers: list[list[tuple[float, float, float]]],
    cfg: StackConfig,
    size: np.ndarray,
    rng: np.random.Generator,
) -> list[list[tuple[float, float, float]]]:
    """Partial top layer and missing exposed bricks in the layer below."""
    top = layers[-1]
    if rng.random() < cfg.p_partial_top and len(top) > 1:
        keep = int(rng.integers(1, len(top)))
        idx = np.sort(rng.choice(len(top), size=keep, replace=False))
        layers[-1] = [top[i] for i in idx]
    if len(layers) >= 2 and rng.random() < cfg.p_missing:
        above = layers[-1]
        below = layers[-2]
        exposed = [
            i for i, b in enumerate(below) if not any(_xy_overlap(b, a, size) for a in above)
        ]
        if exposed:
            n_remove = int(rng.integers(1, min(3, len(exposed)) + 1))
            gone = set(rng.choice(exposed, size=n_remove, replace=False).tolist())
            layers[-2] = [b for i, b in enumerate(below) if i not in gone]
    return layers


def _xy_overlap(
    a: tuple[float, float, float], b: tuple[float, float, float], size: np.ndarray
) -> bool:
    def half(p: tuple[float, float, float]) -> np.ndarray:
        c, s = abs(np.cos(p[2])), abs(np.sin(p[2]))
        return np.array([c * size[0] + s * size[1], s * size[0] + c * size[1]]) / 2.0

    d = np.abs(np.array(a[:2]) - np.array(b[:2]))
    return bool(np.all(d < half(a) + half(b) - 1e-4))


def sample_stack(
    rng: np.random.Generator,
    cfg: StackConfig,
    size: np.ndarray,
    *,
    stack_index: int,
    n_layers: int,
    layout: str,
) -> Stack:
    """One stack centred at the origin (xy); place it with :func:`shift_stack`."""
    sloppy = rng.random() < cfg.p_sloppy
    gap = float(rng.uniform(*cfg.gap_range_m)) * (2.0 if sloppy else 1.0)
    layers, footprint = _layout_layers(layout, n_layers, size, gap, rng, cfg.units_range)
    layers = _irregular(layers, cfg, size, rng)
    on_pallet = rng.random() < cfg.p_pallet
    base_z = PALLET_HEIGHT_M if on_pallet else 0.0
    height = float(size[2])
    # jitter small enough that neighbours never interpenetrate: a corner moves at most
    # gap/5 by translation plus gap/5 by yaw, so two neighbours close at most 0.8 gap
    scale = 3.0 if sloppy else 1.0
    max_xy = min(cfg.jitter_xy_m * scale, gap / 5.0)
    max_yaw = min(cfg.jitter_yaw_rad * scale, (gap / 5.0) / (float(size[0]) / 2.0))
    bricks = []
    for k, layer in enumerate(layers):
        for x, y, yaw in layer:
            jx, jy = rng.uniform(-max_xy, max_xy, size=2)
            jyaw = rng.uniform(-max_yaw, max_yaw)
            z = base_z + height / 2.0 + k * height
            bricks.append(
                PlacedBrick(float(x + jx), float(y + jy), z, float(yaw + jyaw), stack_index, k)
            )
    if rng.random() < cfg.p_across and layers[-1]:
        support = layers[-1][int(rng.integers(len(layers[-1])))]
        yaw = support[2] + float(rng.choice([-1.0, 1.0])) * rng.uniform(0.35, 1.2)
        off = rng.uniform(-0.3, 0.3, size=2) * float(size[1])
        z = base_z + height / 2.0 + len(layers) * height
        bricks.append(
            PlacedBrick(
                float(support[0] + off[0]),
                float(support[1] + off[1]),
                z,
                float(yaw),
                stack_index,
                -1,
                "across",
            )
        )
    return Stack(tuple(bricks), footprint, (0.0, 0.0), on_pallet)


def shift_stack(stack: Stack, dx: float, dy: float) -> Stack:
    moved = tuple(
        PlacedBrick(b.x + dx, b.y + dy, b.z, b.yaw, b.stack, b.layer, b.role) for b in stack.bricks
    )
    cx, cy = stack.centre_xy
    return Stack(moved, stack.footprint, (cx + dx, cy + dy), stack.on_pallet)


def _bricks_per_layer(layout: str, size: np.ndarray, units_range: tuple[int, int]) -> int:
    """About how many bricks a layer holds (its grid is sampled later): budgets layers."""
    length, width = float(size[0]), float(size[1])
    if layout == "columns":
        return 6  # expected 2.5 x 3
    if layout == "units":
        return int(UNIT**2 * ((units_range[0] + units_range[1]) / 2) ** 2)
    n_len = {"pallet2": 2, "pallet3": 3, "tower": 1}[layout]
    return n_len * max(1, int(np.floor(n_len * length / width)))


def sample_stacks(rng: np.random.Generator, cfg: StackConfig, size: np.ndarray) -> list[Stack]:
    """Stacks side by side along x, centred on the origin, within ``bricks_range``."""
    lo, hi = cfg.bricks_range
    weights = np.asarray(cfg.layout_weights, dtype=np.float64)
    weights = weights / weights.sum()
    for _attempt in range(50):
        stacks: list[Stack] = []
        total = 0
        while len(stacks) < cfg.max_stacks:
            layout = str(rng.choice(cfg.layouts, p=weights))
            per_layer = _bricks_per_layer(layout, size, cfg.units_range)
            max_layers = max(1, min(cfg.layers_range[1], (hi - total) // per_layer))
            # fewer layers than asked when the brick budget holds no more
            n_layers = int(rng.integers(min(cfg.layers_range[0], max_layers), max_layers + 1))
            stack = sample_stack(
                rng, cfg, size, stack_index=len(stacks), n_layers=n_layers, layout=layout
            )
            if total + len(stack.bricks) > hi:
                break
            stacks.append(stack)
            total += len(stack.bricks)
            if total >= lo and rng.random() >= cfg.p_extra_stack:
                break
        if lo <= total <= hi:
            return _arrange(stacks, cfg, rng)
    raise RuntimeError(f"could not sample stacks with {lo}..{hi} bricks; check StackConfig")


def _arrange(stacks: list[Stack], cfg: StackConfig, rng: np.random.Generator) -> list[Stack]:
    margin = PALLET_MARGIN_M
    widths = [s.footprint[0] + (2 * margin if s.on_pallet else 0.0) for s in stacks]
    gaps = [float(rng.uniform(*cfg.stack_gap_range_m)) for _ in stacks[1:]]
    total = sum(widths) + sum(gaps)
    x = -total / 2.0
    out = []
    for i, (stack, w) in enumerate(zip(stacks, widths, strict=True)):
        dy = float(rng.uniform(-0.1, 0.1)) if i else 0.0
        out.append(shift_stack(stack, x + w / 2.0, dy))
        x += w + (gaps[i] if i < len(gaps) else 0.0)
    return out
