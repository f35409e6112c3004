"""Static objects as shape records: what the renderer draws and what the physics collides with.

A scenario's `[[static]]` entries are read once, here (the one place that dispatches on their
`kind`), into records that the scene's static list (each record's `mesh`), the MuJoCo model, the
FEM's obstacles and the shadow maps all use:

- `Plane`: a floor, a horizontal rectangle facing +Z;
- `Sphere`: a sphere, drawn as a UV sphere;
- `Panels`: vertical rectangles — a wall is one, a curved wall one per facet of its cylinder section;
- `MeshShape`: a static bunny or teapot, a closed or open triangle mesh.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from simbench import meshes
from simbench.meshes import Mesh
from simbench.scenario import StaticConfig


@dataclass(frozen=True)
class Plane:
    mesh: Mesh
    centre: np.ndarray
    half_size: tuple[float, float]
    casts_shadow = False  # it shadows nothing above it (and would fill the shadow maps)


@dataclass(frozen=True)
class Sphere:
    mesh: Mesh
    centre: np.ndarray
    radius: float
    casts_shadow = True


@dataclass(frozen=True)
class Panels:
    """Rectangle k: bottom centre `origin[k]`, unit `right[k]` along its width, unit front `normal[k]`
    (horizontal), `half_width[k]`, `height` (the same for all)."""

    mesh: Mesh
    origin: np.ndarray  # (k, 3)
    right: np.ndarray  # (k, 3)
    normal: np.ndarray  # (k, 3)
    half_width: np.ndarray  # (k,)
    height: float
    casts_shadow = True


@dataclass(frozen=True)
class MeshShape:
    mesh: Mesh  # world space
    casts_shadow = True


Shape = Plane | Sphere | Panels | MeshShape


def template_mesh(kind: str, scale: float, segments: int) -> Mesh:
    """The template `kind` (meshes.TEMPLATES), scaled; `segments`: a patch mesh's tessellation."""
    base = meshes.TEMPLATES[kind](segments)
    return Mesh(base.vertices * scale, base.faces)


def shape_of(obj: StaticConfig) -> Shape:
    position = np.asarray(obj.position, float)
    rot = meshes.yaw_matrix(obj.yaw)
    if obj.kind == "floor":
        return Plane(meshes.floor(obj.size, obj.position), position, (obj.size[0] / 2, obj.size[1] / 2))
    if obj.kind == "sphere":
        return Sphere(meshes.uv_sphere(obj.position, obj.radius, obj.slices, obj.stacks), position, obj.radius)
    if obj.kind == "wall":
        return Panels(meshes.wall(obj.size, obj.position, obj.yaw), position[None], rot[:, 0][None],
                      -rot[:, 1][None], np.array([obj.size[0] / 2]), obj.size[1])
    if obj.kind == "curved_wall":
        mesh = meshes.curved_wall(obj.radius, obj.size[1], obj.arc, obj.slices, obj.position, obj.yaw)
        ring = meshes.curved_wall_ring(obj.radius, obj.arc, obj.slices)
        facets = []
        for a, b in itertools.pairwise(ring):  # the mesh's facets, in its order
            right = (b - a) / np.linalg.norm(b - a)
            normal = np.array([right[1], -right[0], 0.0])  # towards the concave side (-Y at the middle)
            facets.append((rot @ ((a + b) / 2) + position, rot @ right, rot @ normal, np.linalg.norm(b - a) / 2))
        origin, right, normal, half = (np.array(column) for column in zip(*facets))
        return Panels(mesh, origin, right, normal, half, obj.size[1])
    template = template_mesh(obj.kind, obj.scale, obj.segments)
    return MeshShape(template.transformed(rot, position))


def static_shapes(static: list[StaticConfig]) -> list[Shape]:
    return [shape_of(obj) for obj in static]
