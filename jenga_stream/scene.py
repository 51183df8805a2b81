"""The scene description: a plain dataclass tree, saved with every dataset scene.

A :class:`SceneSpec` holds everything needed to re-render a scene (poses,
texture seeds, lights, cameras, the IMU readings); rendering it is a pure
function of the spec and the object model. World frame: z up, floor z = 0,
metres.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

Matrix4 = tuple[tuple[float, ...], ...]


def as_matrix(value: Matrix4) -> np.ndarray:
    return np.asarray(value, dtype=np.float64)


def to_tuple(matrix: np.ndarray) -> Matrix4:
    return tuple(tuple(float(x) for x in row) for row in np.asarray(matrix))


@dataclass(frozen=True)
class BrickInstance:
    world_from_obj: Matrix4
    material: int  # index into SceneSpec.brick_materials
    stack: int
    layer: int  # 0 = bottom layer; -1 for a brick lying across the top
    role: str  # "grid" or "across"


@dataclass(frozen=True)
class BrickMaterial:
    texture_seed: int
    tint: tuple[float, float, float]
    roughness: float


@dataclass(frozen=True)
class ClutterInstance:
    shape: str  # "box", "cylinder", "sphere", "capsule", "cone", "pallet"
    size: tuple[float, ...]  # shape parameters in metres (see render.scene_meshes)
    world_from_obj: Matrix4
    color: tuple[float, float, float]


@dataclass(frozen=True)
class RoomSpec:
    half_size: float  # floor is [-half, half]^2, walls at +-half
    height: float
    floor_kind: str
    floor_seed: int
    wall_kind: str
    wall_seed: int


@dataclass(frozen=True)
class LightSpec:
    kind: str  # "point" or "directional"
    world_from_light: Matrix4
    color: tuple[float, float, float]
    intensity: float


@dataclass(frozen=True)
class ImuReading:
    """One accelerometer + gyro sample in the IMU frame (specific force, m/s^2; rad/s)."""

    acc: tuple[float, float, float]
    gyro: tuple[float, float, float]


@dataclass(frozen=True)
class ViewSpec:
    im_id: int
    world_from_cam: Matrix4  # OpenCV optical camera frame
    imu: ImuReading


@dataclass(frozen=True)
class CameraIntrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class SceneSpec:
    scene_id: int
    seed: tuple[int, ...]  # the SeedSequence entropy the scene was drawn from
    intrinsics: CameraIntrinsics
    cam_from_imu: Matrix4
    bricks: tuple[BrickInstance, ...]
    brick_materials: tuple[BrickMaterial, ...]
    clutter: tuple[ClutterInstance, ...]
    room: RoomSpec
    lights: tuple[LightSpec, ...]
    ambient: tuple[float, float, float]
    views: tuple[ViewSpec, ...]


T = TypeVar("T")


def _build(cls: type[T], data: Any) -> T:
    """Inverse of ``dataclasses.asdict`` for the types in this module."""
    kwargs = {}
    hints = {f.name: f.type for f in fields(cls)}  # type: ignore[arg-type]
    for name, hint in hints.items():
        value = data[name]
        kwargs[name] = _convert(str(hint), value)
    return cls(**kwargs)


_DATACLASSES: dict[str, type] = {}


def _convert(hint: str, value: Any) -> Any:
    for name, cls in _DATACLASSES.items():
        if hint == name:
            return _build(cls, value)
        if hint == f"tuple[{name}, ...]":
            return tuple(_build(cls, v) for v in value)
    if hint == "Matrix4":
        return tuple(tuple(float(x) for x in row) for row in value)
    if hint.startswith("tuple[int"):
        return tuple(int(v) for v in value)
    if hint.startswith("tuple[float"):
        return tuple(float(v) for v in value)
    return value


for _cls in (
    BrickInstance,
    BrickMaterial,
    ClutterInstance,
    RoomSpec,
    LightSpec,
    ImuReading,
    ViewSpec,
    CameraIntrinsics,
):
    _DATACLASSES[_cls.__name__] = _cls


def spec_to_json(spec: SceneSpec) -> str:
    assert is_dataclass(spec)
    return json.dumps(asdict(spec), indent=1)


def spec_from_json(text: str) -> SceneSpec:
    return _build(SceneSpec, json.loads(text))


def load_spec(path: str | Path) -> SceneSpec:
    return spec_from_json(Path(path).read_text())
