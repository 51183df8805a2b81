"""Draw a complete :class:`~jenga_stream.scene.SceneSpec` from a seed.

Seeding: a scene is drawn from ``SeedSequence([seed, split_code, scene_index])``
so every split has its own seed range (splits never share a scene) and a
scene's content does not depend on sharding or worker count.
"""

from __future__ import annotations

import numpy as np

from jenga_stream.geometry import look_at, make_transform, rot_z, transform_points
from jenga_stream.imu import d435i_cam_from_imu, static_specific_force
from jenga_stream.objects import ObjectModel
from jenga_stream.scene import (
    BrickInstance,
    BrickMaterial,
    ClutterInstance,
    ImuReading,
    LightSpec,
    RoomSpec,
    SceneSpec,
    ViewSpec,
    to_tuple,
)
from jenga_stream.synth.cameras import intrinsics, sample_camera
from jenga_stream.synth.config import GeneratorConfig, ImuConfig
from jenga_stream.synth.stacks import PALLET_HEIGHT_M, PALLET_MARGIN_M, Stack, sample_stacks
from jenga_stream.textures import FLOOR_KINDS, WALL_KINDS

SPLIT_CODES = {"train": 1, "val": 2, "test": 3, "live": 4}  # live: the streaming source
CLUTTER_SHAPES = ("box", "cylinder", "sphere", "capsule", "cone")


def scene_seed(seed: int, split: str, scene_index: int) -> tuple[int, int, int]:
    if split not in SPLIT_CODES:
        raise ValueError(f"unknown split {split!r}; choose from {sorted(SPLIT_CODES)}")
    return (int(seed), SPLIT_CODES[split], int(scene_index))


def _clutter(
    rng: np.random.Generator, stacks: list[Stack], cfg: GeneratorConfig
) -> list[ClutterInstance]:
    out = []
    for s in stacks:
        if s.on_pallet:
            fx, fy = s.footprint
            extent = (fx + 2 * PALLET_MARGIN_M, fy + 2 * PALLET_MARGIN_M, PALLET_HEIGHT_M)
            pose = make_transform(np.eye(3), [s.centre_xy[0], s.centre_xy[1], PALLET_HEIGHT_M / 2])
            out.append(ClutterInstance("pallet", extent, to_tuple(pose), (0.55, 0.42, 0.28)))
    if rng.random() >= cfg.scene.p_clutter:
        return out
    xs = [s.centre_xy[0] for s in stacks]
    reach = max(s.footprint[0] for s in stacks) / 2 + (max(xs) - min(xs)) / 2
    n = int(rng.integers(cfg.scene.clutter_range[0], cfg.scene.clutter_range[1] + 1))
    for _ in range(n):
        shape = str(rng.choice(CLUTTER_SHAPES))
        r = float(rng.uniform(0.03, 0.15))
        h = float(rng.uniform(0.05, 0.4))
        if shape == "box":
            size: tuple[float, ...] = (
                float(rng.uniform(0.05, 0.4)),
                float(rng.uniform(0.05, 0.4)),
                h,
            )
            z = h / 2
        elif shape == "sphere":
            size, z = (r,), r
        elif shape == "capsule":
            size, z = (r, h), r  # lies on the floor along its x axis
        else:
            size, z = (r, h), h / 2
        ang = rng.uniform(0, 2 * np.pi)
        dist = reach + float(rng.uniform(0.15, 0.8))
        rot = rot_z(float(rng.uniform(0, 2 * np.pi)))
        if shape == "capsule":
            rot = rot @ np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])
        pose = make_transform(rot, [dist * np.cos(ang), dist * np.sin(ang), z])
        color = tuple(float(c) for c in rng.uniform(0.05, 0.95, size=3))
        out.append(ClutterInstance(shape, size, to_tuple(pose), color))  # type: ignore[arg-type]
    return out


def _lights(
    rng: np.random.Generator, cfg: GeneratorConfig, half: float, height: float
) -> list[LightSpec]:
    lights = []
    n = int(rng.integers(cfg.scene.n_lights_range[0], cfg.scene.n_lights_range[1] + 1))
    for _ in range(n):
        pos = np.array(
            [
                rng.uniform(-half, half) * 0.8,
                rng.uniform(-half, half) * 0.8,
                rng.uniform(1.5, height - 0.1),
            ]
        )
        warm = rng.uniform(0.0, 1.0)
        color = (1.0, 1.0 - 0.25 * warm, 1.0 - 0.5 * warm)
        lights.append(
            LightSpec(
                "point",
                to_tuple(make_transform(np.eye(3), pos)),
                color,
                float(rng.uniform(*cfg.scene.point_intensity_range)),
            )
        )
    if rng.random() < cfg.scene.p_directional:
        sun = look_at(rng.normal(0, 1, 3) * [1, 1, 0] + [0, 0, 3], [0, 0, 0])
        pose = sun @ np.diag([1.0, -1.0, -1.0, 1.0])  # pyrender lights shine along -z
        lights.append(
            LightSpec(
                "directional",
                to_tuple(pose),
                (1.0, 1.0, 1.0),
                float(rng.uniform(*cfg.scene.directional_intensity_range)),
            )
        )
    return lights


def _imu(
    rng: np.random.Generator,
    cfg: ImuConfig,
    world_from_cam: np.ndarray,
    cam_from_imu: np.ndarray,
    bias: np.ndarray,
    gyro_bias: np.ndarray,
    scale: float,
) -> ImuReading:
    force = static_specific_force(world_from_cam, cam_from_imu, cfg.gravity)
    acc = (1.0 + scale) * force + bias + rng.normal(0.0, cfg.acc_noise_std, 3)
    gyro = gyro_bias + rng.normal(0.0, cfg.gyro_noise_std, 3)
    return ImuReading(tuple(float(v) for v in acc), tuple(float(v) for v in gyro))  # type: ignore[arg-type]


def sample_scene(
    model: ObjectModel,
    cfg: GeneratorConfig,
    *,
    seed: int,
    split: str,
    scene_index: int,
    n_views: int | None = None,
) -> SceneSpec:
    entropy = scene_seed(seed, split, scene_index)
    rng = np.random.default_rng(np.random.SeedSequence(list(entropy)))
    stacks = sample_stacks(rng, cfg.stack, model.extents)
    materials = tuple(
        BrickMaterial(
            int(rng.integers(2**31)),
            tuple(float(v) for v in rng.uniform(*cfg.scene.brick_tint_range, 3)),  # type: ignore[arg-type]
            float(rng.uniform(*cfg.scene.brick_roughness_range)),
        )
        for _ in range(cfg.scene.brick_materials)
    )
    bricks = tuple(
        BrickInstance(
            to_tuple(b.world_from_obj()),
            int(rng.integers(len(materials))),
            b.stack,
            b.layer,
            b.role,
        )
        for s in stacks
        for b in s.bricks
    )
    clutter = tuple(_clutter(rng, stacks, cfg))
    half = float(rng.uniform(*cfg.scene.room_half_size_range_m))
    room = RoomSpec(
        half,
        cfg.scene.room_height_m,
        str(rng.choice(FLOOR_KINDS)),
        int(rng.integers(2**31)),
        str(rng.choice(WALL_KINDS)),
        int(rng.integers(2**31)),
    )
    lights = tuple(_lights(rng, cfg, half, room.height))
    ambient = tuple(float(v) for v in np.full(3, rng.uniform(*cfg.scene.ambient_range)))

    verts = np.concatenate(
        [transform_points(np.asarray(b.world_from_obj), model.vertices) for b in bricks]
    )
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] * 0.6])
    cam_from_imu = d435i_cam_from_imu(cfg.imu.cam_rpy_imu_deg, cfg.imu.cam_t_imu_m)
    bias = rng.normal(0.0, cfg.imu.acc_bias_std, 3)
    gyro_bias = rng.normal(0.0, cfg.imu.gyro_bias_std, 3)
    scale = float(rng.normal(0.0, cfg.imu.acc_scale_std))
    views = []
    for im_id in range(cfg.camera.views_per_scene if n_views is None else n_views):
        world_from_cam = sample_camera(
            rng, cfg.camera, centre, verts, room_half_size=half, room_height=room.height
        )
        imu = _imu(rng, cfg.imu, world_from_cam, cam_from_imu, bias, gyro_bias, scale)
        views.append(ViewSpec(im_id, to_tuple(world_from_cam), imu))
    return SceneSpec(
        scene_id=scene_index,
        seed=entropy,
        intrinsics=intrinsics(cfg.camera),
        cam_from_imu=to_tuple(cam_from_imu),
        bricks=bricks,
        brick_materials=materials,
        clutter=clutter,
        room=room,
        lights=lights,
        ambient=ambient,  # type: ignore[arg-type]
        views=tuple(views),
    )
