"""pyrender meshes for the object, the room and the clutter of a scene."""

from __future__ import annotations

import numpy as np
import pyrender
import trimesh

from jenga_stream.objects import ObjectModel
from jenga_stream.scene import BrickMaterial, ClutterInstance, RoomSpec
from jenga_stream.textures import clay_texture, floor_texture, wall_texture


def box_uv(vertices: np.ndarray, normals: np.ndarray, scale: float) -> np.ndarray:
    """Box-projection texture coordinates: each face uses its two minor normal axes."""
    axis = np.abs(normals).argmax(axis=1)
    uv = np.empty((len(vertices), 2), dtype=np.float32)
    for a in range(3):
        sel = axis == a
        others = [i for i in range(3) if i != a]
        uv[sel] = vertices[sel][:, others] / scale + 0.5 + 0.17 * a
    return uv


def textured_object_mesh(model: ObjectModel, material: BrickMaterial) -> pyrender.Mesh:
    """The object with flat-shaded faces and a procedural clay texture."""
    mesh = model.mesh
    tri = mesh.vertices[mesh.faces].reshape(-1, 3)
    normals = np.repeat(mesh.face_normals, 3, axis=0)
    uv = box_uv(tri, normals, scale=float(model.extents.max()))
    image = clay_texture(material.texture_seed, tint=material.tint)
    mat = pyrender.MetallicRoughnessMaterial(
        baseColorTexture=pyrender.Texture(source=image, source_channels="RGB"),
        metallicFactor=0.0,
        roughnessFactor=material.roughness,
    )
    prim = pyrender.Primitive(
        positions=tri.astype(np.float32),
        normals=normals.astype(np.float32),
        texcoord_0=uv,
        indices=np.arange(len(tri), dtype=np.uint32).reshape(-1, 3),
        material=mat,
    )
    return pyrender.Mesh([prim])


def _quad(
    corners: np.ndarray, normal: np.ndarray, uv_scale: tuple[float, float], image: np.ndarray
) -> pyrender.Primitive:
    uv = np.array(
        [[0, 0], [uv_scale[0], 0], [uv_scale[0], uv_scale[1]], [0, uv_scale[1]]], np.float32
    )
    mat = pyrender.MetallicRoughnessMaterial(
        baseColorTexture=pyrender.Texture(source=image, source_channels="RGB"),
        metallicFactor=0.0,
        roughnessFactor=0.9,
    )
    indices = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
    if np.cross(corners[1] - corners[0], corners[2] - corners[0]) @ normal < 0:
        indices = indices[:, ::-1].copy()  # front face (counter-clockwise) towards normal
    return pyrender.Primitive(
        positions=corners.astype(np.float32),
        normals=np.repeat(normal[None].astype(np.float32), 4, axis=0),
        texcoord_0=uv,
        indices=indices,
        material=mat,
    )


def room_meshes(room: RoomSpec) -> list[pyrender.Mesh]:
    """Floor (z = 0) and four walls facing inwards, textures tiled once per metre."""
    h, z = room.half_size, room.height
    floor = floor_texture(room.floor_seed, room.floor_kind)
    wall = wall_texture(room.wall_seed, room.wall_kind)
    meshes = [
        pyrender.Mesh(
            [
                _quad(
                    np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]]),
                    np.array([0, 0, 1.0]),
                    (2 * h, 2 * h),
                    floor,
                )
            ]
        )
    ]
    for k in range(4):
        c, s = np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        base = np.array([[-h, -h, 0], [h, -h, 0], [h, -h, z], [-h, -h, z]])
        corners = base @ rot.T
        normal = rot @ np.array([0, 1.0, 0])
        meshes.append(pyrender.Mesh([_quad(corners, normal, (2 * h / 2, z / 2), wall)]))
    return meshes


def clutter_trimesh(item: ClutterInstance) -> trimesh.Trimesh:
    """Shape parameters: box/pallet (x, y, z); sphere (r,); cylinder/cone/capsule (r, h)."""
    s = item.size
    if item.shape in ("box", "pallet"):
        return trimesh.creation.box(extents=s)
    if item.shape == "sphere":
        return trimesh.creation.icosphere(subdivisions=2, radius=s[0])
    if item.shape == "cylinder":
        return trimesh.creation.cylinder(radius=s[0], height=s[1], sections=24)
    if item.shape == "cone":
        cone = trimesh.creation.cone(radius=s[0], height=s[1], sections=24)
        cone.apply_translation([0, 0, -s[1] / 2])
        return cone
    if item.shape == "capsule":
        return trimesh.creation.capsule(radius=s[0], height=s[1], count=[12, 12])
    raise ValueError(f"unknown clutter shape {item.shape!r}")


def clutter_mesh(item: ClutterInstance) -> pyrender.Mesh:
    mat = pyrender.MetallicRoughnessMaterial(
        baseColorFactor=[*item.color, 1.0], metallicFactor=0.1, roughnessFactor=0.6
    )
    return pyrender.Mesh.from_trimesh(
        clutter_trimesh(item), material=mat, smooth=item.shape != "box"
    )
