"""Parameters of the synthetic scene generator (one frozen tree, saved with each split)."""

from __future__ import annotations

from dataclasses import dataclass, field

from jenga_stream.synth.sensor import SensorConfig


@dataclass(frozen=True)
class StackConfig:
    bricks_range: tuple[int, int] = (20, 60)  # bricks per scene, all stacks together
    max_stacks: int = 3
    p_extra_stack: float = 0.35  # chance of one more stack beside the previous
    layers_range: tuple[int, int] = (1, 5)
    layouts: tuple[str, ...] = ("pallet2", "pallet3", "columns", "tower")  # synth/stacks.py
    layout_weights: tuple[float, ...] = (0.35, 0.3, 0.2, 0.15)
    units_range: tuple[int, int] = (1, 1)  # "units" layout: 3 x 3 units along each side
    p_partial_top: float = 0.6  # top layer only partly filled
    p_missing: float = 0.35  # exposed bricks removed from the layer under the top
    p_across: float = 0.25  # a brick lying across the top layer
    p_pallet: float = 0.4  # the stack stands on a wooden pallet
    jitter_xy_m: float = 0.004
    jitter_yaw_rad: float = 0.02
    p_sloppy: float = 0.25  # stacks laid with 3x the jitter
    gap_range_m: tuple[float, float] = (0.003, 0.012)  # joint between bricks
    stack_gap_range_m: tuple[float, float] = (0.08, 0.45)


@dataclass(frozen=True)
class CameraConfig:
    width: int = 640
    height: int = 480
    fx: float = 615.0  # D435i colour stream at 640x480
    fy: float = 615.0
    cx: float = 320.0
    cy: float = 240.0
    distance_range_m: tuple[float, float] = (0.8, 2.2)
    elevation_range_deg: tuple[float, float] = (30.0, 88.0)
    roll_range_deg: tuple[float, float] = (-30.0, 30.0)
    target_jitter_m: float = 0.08
    min_depth_m: float = 0.2  # every brick vertex at least this far in front
    views_per_scene: int = 10


@dataclass(frozen=True)
class ImuConfig:
    """Accelerometer/gyro model. Extrinsic: D435i-like, IMU -> colour optical."""

    gravity: float = 9.80665
    acc_noise_std: float = 0.02  # m/s^2, white, per axis and reading
    acc_bias_std: float = 0.03  # m/s^2, per axis, constant within a scene
    acc_scale_std: float = 0.01  # relative scale error, per scene
    gyro_noise_std: float = 0.002  # rad/s
    gyro_bias_std: float = 0.003  # rad/s
    cam_rpy_imu_deg: tuple[float, float, float] = (0.3, -0.4, 0.25)
    cam_t_imu_m: tuple[float, float, float] = (-0.0205, -0.0051, -0.0117)


@dataclass(frozen=True)
class SceneConfig:
    p_clutter: float = 0.5
    clutter_range: tuple[int, int] = (1, 4)
    room_half_size_range_m: tuple[float, float] = (2.5, 4.0)
    room_height_m: float = 3.0
    n_lights_range: tuple[int, int] = (1, 3)
    p_directional: float = 0.5
    ambient_range: tuple[float, float] = (0.15, 0.5)
    point_intensity_range: tuple[float, float] = (6.0, 30.0)  # each point light
    directional_intensity_range: tuple[float, float] = (1.0, 4.0)  # the sun-like light
    brick_materials: int = 4  # clay textures of a scene (each brick takes one)
    brick_tint_range: tuple[float, float] = (0.85, 1.15)  # per channel, on the clay colour
    brick_roughness_range: tuple[float, float] = (0.6, 0.95)


@dataclass(frozen=True)
class GeneratorConfig:
    stack: StackConfig = field(default_factory=StackConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)  # off: synth/sensor.py
