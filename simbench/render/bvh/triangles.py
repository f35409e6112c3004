"""Both triangle lists as one indexable set for kernels: global triangle ids are the static list's
first, then num_static + the dynamic list's."""

from __future__ import annotations

import warp as wp

from simbench.normals import interpolated_normal
from simbench.scene import TriangleList

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


@wp.struct
class SceneTriangles:
    static_points: wp.array(dtype=wp.vec3)
    static_indices: wp.array(dtype=wp.int32)
    static_material: wp.array(dtype=wp.int32)
    static_object: wp.array(dtype=wp.int32)
    dynamic_points: wp.array(dtype=wp.vec3)
    dynamic_indices: wp.array(dtype=wp.int32)
    dynamic_material: wp.array(dtype=wp.int32)
    dynamic_object: wp.array(dtype=wp.int32)
    static_normals: wp.array(dtype=wp.vec3)  # 3 per triangle: shading normals (normals.py)
    dynamic_normals: wp.array(dtype=wp.vec3)
    num_static: int


def scene_triangles(static: TriangleList, dynamic: TriangleList) -> SceneTriangles:
    t = SceneTriangles()
    t.static_points, t.static_indices = static.points, static.indices
    t.static_material, t.static_object = static.triangle_material, static.triangle_object
    t.dynamic_points, t.dynamic_indices = dynamic.points, dynamic.indices
    t.dynamic_material, t.dynamic_object = dynamic.triangle_material, dynamic.triangle_object
    t.static_normals, t.dynamic_normals = static.normals, dynamic.normals
    t.num_static = static.num_triangles
    return t


@wp.func
def indexed_triangle(points: wp.array(dtype=wp.vec3), indices: wp.array(dtype=wp.int32), tri: int):
    """The three vertices of triangle `tri` of one vertex buffer and its flat index buffer."""
    i = 3 * tri
    return points[indices[i]], points[indices[i + 1]], points[indices[i + 2]]


@wp.func
def triangle_vertices(tris: SceneTriangles, tri: int):
    """The three vertices of global triangle `tri`."""
    if tri < tris.num_static:
        return indexed_triangle(tris.static_points, tris.static_indices, tri)
    return indexed_triangle(tris.dynamic_points, tris.dynamic_indices, tri - tris.num_static)


@wp.func
def triangle_material(tris: SceneTriangles, tri: int) -> int:
    if tri < tris.num_static:
        return tris.static_material[tri]
    return tris.dynamic_material[tri - tris.num_static]


@wp.func
def triangle_object(tris: SceneTriangles, tri: int) -> int:
    if tri < tris.num_static:
        return tris.static_object[tri]
    return tris.dynamic_object[tri - tris.num_static]


@wp.func
def corner_normals(tris: SceneTriangles, tri: int):
    """The three corner normals (normals.py) of global triangle `tri`."""
    if tri < tris.num_static:
        i = 3 * tri
        return tris.static_normals[i], tris.static_normals[i + 1], tris.static_normals[i + 2]
    i = 3 * (tri - tris.num_static)
    return tris.dynamic_normals[i], tris.dynamic_normals[i + 1], tris.dynamic_normals[i + 2]


@wp.func
def shading_normal(tris: SceneTriangles, tri: int, v0: wp.vec3, v1: wp.vec3, v2: wp.vec3, p: wp.vec3,
                   geometric: wp.vec3) -> wp.vec3:
    """The shading normal at p on global triangle `tri` (vertices v0 v1 v2), on `geometric`'s side."""
    if tri < tris.num_static:
        return interpolated_normal(tris.static_normals, tri, v0, v1, v2, p, geometric)
    return interpolated_normal(tris.dynamic_normals, tri - tris.num_static, v0, v1, v2, p, geometric)
