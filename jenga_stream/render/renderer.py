"""Render a :class:`~jenga_stream.scene.SceneSpec` with pyrender (headless EGL).

Two passes per view:
    - colour (4x MSAA, lit, textured) -> ``rgb``;
    - label pass (``RenderFlags.SEG``: pyrender disables multisampling there,
      so every pixel is sampled at its centre) -> the label map and the depth
      image, both exact at pixel centres.
Labels: 0 = nothing, 1..N = brick index + 1, :data:`OTHER` = room / clutter.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pyrender
from numpy.typing import NDArray

from jenga_stream.geometry import CV_FROM_GL, gl_principal_point
from jenga_stream.objects import ObjectModel
from jenga_stream.render.meshes import clutter_mesh, room_meshes, textured_object_mesh
from jenga_stream.scene import SceneSpec, as_matrix

OTHER = 0xFFFF


@dataclass(frozen=True)
class RenderedView:
    rgb: NDArray[np.uint8]  # (H, W, 3)
    depth_m: NDArray[np.float32]  # (H, W), z along the optical axis, 0 = nothing
    labels: NDArray[np.int32]  # (H, W), see module docstring


def _label_colour(label: int) -> np.ndarray:
    return np.array([label & 0xFF, (label >> 8) & 0xFF, 0], dtype=np.float64)


class _Node(pyrender.Node):
    """A node hashed by its place in the scene. pyrender keeps a scene's nodes in sets, and
    with the default identity hash their order, hence the order in which the lights'
    contributions are summed (and coplanar faces drawn), changes from one process to the
    next: the same scene rendered with a last-bit difference in a few pixels."""

    def __init__(self, index: int, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._index = index

    def __hash__(self) -> int:
        return self._index


class SceneRenderer:
    """Owns one offscreen EGL context; load a scene, then render its views (the same
    pixels, bit for bit, in every process)."""

    def __init__(self, width: int, height: int) -> None:
        self.width, self.height = width, height
        self._renderer = pyrender.OffscreenRenderer(width, height)
        self._scene: pyrender.Scene | None = None
        self._seg: dict[pyrender.Node, np.ndarray] = {}
        self._camera_node: pyrender.Node | None = None

    def load(self, spec: SceneSpec, model: ObjectModel) -> None:
        scene = pyrender.Scene(bg_color=[0.1, 0.1, 0.1, 1.0], ambient_light=list(spec.ambient))
        seg: dict[pyrender.Node, np.ndarray] = {}
        count = iter(range(1 << 30))

        def add(pose: np.ndarray | None = None, **what: Any) -> pyrender.Node:
            node = _Node(next(count), matrix=np.eye(4) if pose is None else pose, **what)
            scene.add_node(node)
            return node

        meshes = [textured_object_mesh(model, m) for m in spec.brick_materials]
        for i, brick in enumerate(spec.bricks):
            node = add(as_matrix(brick.world_from_obj), mesh=meshes[brick.material])
            seg[node] = _label_colour(i + 1)
        other = _label_colour(OTHER)
        for mesh in room_meshes(spec.room):
            seg[add(mesh=mesh)] = other
        for item in spec.clutter:
            seg[add(as_matrix(item.world_from_obj), mesh=clutter_mesh(item))] = other
        for light in spec.lights:
            cls = pyrender.PointLight if light.kind == "point" else pyrender.DirectionalLight
            add(
                as_matrix(light.world_from_light),
                light=cls(color=list(light.color), intensity=light.intensity),
            )
        k = spec.intrinsics
        cx, cy = gl_principal_point(k.matrix)
        camera = pyrender.IntrinsicsCamera(k.fx, k.fy, cx, cy, znear=0.05, zfar=50.0)
        self._camera_node = add(camera=camera)
        self._scene, self._seg = scene, seg

    def render(self, world_from_cam: np.ndarray) -> RenderedView:
        """Render the loaded scene from an OpenCV ``world_from_cam``."""
        if self._scene is None or self._camera_node is None:
            raise RuntimeError("SceneRenderer.render called before load()")
        self._scene.set_pose(self._camera_node, np.asarray(world_from_cam) @ CV_FROM_GL)
        rgb, _ = self._renderer.render(self._scene, flags=pyrender.RenderFlags.NONE)
        seg_rgb, depth = self._renderer.render(
            self._scene, flags=pyrender.RenderFlags.SEG, seg_node_map=self._seg
        )
        labels = seg_rgb[..., 0].astype(np.int32) | (seg_rgb[..., 1].astype(np.int32) << 8)
        return RenderedView(np.ascontiguousarray(rgb[..., :3]), depth.astype(np.float32), labels)

    def close(self) -> None:
        self._renderer.delete()
        self._scene = None
