"""Shading normals: one per triangle corner, the area-weighted mean of the normals of the faces in the
corner's smoothing group: the faces around its vertex that its own face reaches across edges whose
faces meet at less than CREASE_DEG (at rest). Curved meshes (bunny, teapot, sphere) come out smooth; a
crease (a box's edge, a wall's corner) stays sharp, and a flat mesh keeps its face normal.

The faces around each corner are found once, on the host, from one template's rest positions
(vertices that coincide are one vertex, so a seam between the teapot's patches is smooth). The normals
themselves are recomputed on the device from the current vertices: every frame for the dynamic list
(after its vertices are written), once for the static one.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

CREASE_DEG = 70.0  # faces meeting at a sharper angle than this keep their own normals (a box: 90)
WELD = 1e-6  # metres: vertices this close are one vertex


@wp.struct
class CornerFaces:
    """CSR: corner c of instance i (corner c_local = c mod 3T, T triangles an instance) averages the
    faces faces[first[c_local]:first[c_local + 1]] + i T."""

    first: wp.array(dtype=wp.int32)
    faces: wp.array(dtype=wp.int32)
    triangles_per_instance: int


def corner_faces(points: np.ndarray, indices: np.ndarray, crease_deg: float = CREASE_DEG) -> tuple[np.ndarray,
                                                                                                   np.ndarray]:
    """(first, faces) of one instance: for each corner, the faces of its smoothing group. Corners are
    joined across every edge whose two faces meet at less than `crease_deg` (the corners at the same
    end of it, after welding coincident vertices); a group is a connected set of corners, all at one
    vertex, so two faces joined by a smooth edge give its points the same normal."""
    tris = indices.reshape(-1, 3)
    if len(tris) == 0:
        return np.zeros(1, np.int64), np.zeros(0, np.int64)
    _, weld = np.unique(np.round(points / WELD).astype(np.int64), axis=0, return_inverse=True)
    welded = weld.reshape(-1)[tris]  # (T, 3) welded vertex ids
    v = points[tris]
    normal = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    unit = normal / np.maximum(np.linalg.norm(normal, axis=1), 1e-30)[:, None]
    # every face's edges as (low vertex, high vertex) with the corners at each end
    k0, k1 = np.array([0, 1, 2]), np.array([1, 2, 0])
    a, b = welded[:, k0].reshape(-1), welded[:, k1].reshape(-1)
    corner_a = (3 * np.arange(len(tris))[:, None] + k0).reshape(-1)
    corner_b = (3 * np.arange(len(tris))[:, None] + k1).reshape(-1)
    low, high = np.minimum(a, b), np.maximum(a, b)
    at_low = np.where(a <= b, corner_a, corner_b)
    at_high = np.where(a <= b, corner_b, corner_a)
    order = np.lexsort((high, low))
    same = (low[order][1:] == low[order][:-1]) & (high[order][1:] == high[order][:-1])
    i, j = order[:-1][same], order[1:][same]  # consecutive faces on one edge
    smooth = (unit[i // 3] * unit[j // 3]).sum(axis=1) >= math.cos(math.radians(crease_deg))
    i, j = i[smooth], j[smooth]
    rows = np.concatenate([at_low[i], at_high[i]])
    cols = np.concatenate([at_low[j], at_high[j]])
    n = 3 * len(tris)
    from scipy.sparse import coo_matrix  # scipy is imported where it is used: it takes a while to import
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, group = connected_components(graph, directed=False)
    by_group = np.argsort(group, kind="stable")
    starts = np.searchsorted(group[by_group], np.arange(group.max() + 2))
    first, out = [0], []
    for c in range(n):
        members = by_group[starts[group[c]]:starts[group[c] + 1]] // 3
        out.extend(np.unique(members).tolist())
        first.append(len(out))
    return np.array(first, np.int64), np.array(out, np.int64)


def make_corner_faces(points: np.ndarray, indices: np.ndarray, device: wp.Device,
                      crease_deg: float = CREASE_DEG) -> CornerFaces:
    """One instance's corner faces on the device (crease_deg 0: every corner its own face, flat)."""
    first, faces = corner_faces(points, indices, crease_deg)
    out = CornerFaces()
    out.first = wp.array(first.astype(np.int32), dtype=wp.int32, device=device)
    out.faces = wp.array(faces.astype(np.int32) if len(faces) else np.zeros(1, np.int32), dtype=wp.int32,
                         device=device)
    out.triangles_per_instance = max(len(indices) // 3, 1)
    return out


@wp.kernel
def _corner_normals_kernel(
    # Model:
    adjacency: CornerFaces,
    indices: wp.array(dtype=wp.int32),
    # Data in:
    points: wp.array(dtype=wp.vec3),
    # Data out:
    normals: wp.array(dtype=wp.vec3),
):
    corner = wp.tid()
    per_instance = 3 * adjacency.triangles_per_instance
    offset = (corner // per_instance) * adjacency.triangles_per_instance
    local = corner % per_instance
    total = wp.vec3(0.0)
    for k in range(adjacency.first[local], adjacency.first[local + 1]):
        f = 3 * (adjacency.faces[k] + offset)
        a = points[indices[f]]
        total += wp.cross(points[indices[f + 1]] - a, points[indices[f + 2]] - a)  # |n| = 2 x area
    if wp.length_sq(total) > 0.0:
        total = wp.normalize(total)
    normals[corner] = total


def compute_corner_normals(adjacency: CornerFaces, indices: wp.array, points: wp.array, normals: wp.array) -> None:
    """`normals[c]`: the shading normal of corner c from the current `points` (one launch)."""
    if indices.shape[0] == 0:
        return
    wp.launch(_corner_normals_kernel, indices.shape[0], inputs=[adjacency, indices, points], outputs=[normals],
              device=points.device)


@wp.func
def blend_corner_normals(n0: wp.vec3, n1: wp.vec3, n2: wp.vec3, v0: wp.vec3, v1: wp.vec3, v2: wp.vec3, p: wp.vec3,
                         geometric: wp.vec3) -> wp.vec3:
    """Corner normals n0 n1 n2 of the triangle v0 v1 v2 blended at p by its barycentric coordinates, unit,
    on the side of `geometric` (a double-sided surface seen from behind shades with the flipped normal).
    Barycentrics from p itself: every ray tracer's hit and the rasterizer's agree."""
    e1 = v1 - v0
    e2 = v2 - v0
    area = wp.cross(e1, e2)
    inv = 1.0 / wp.max(wp.length_sq(area), 1.0e-30)
    w1 = wp.dot(wp.cross(p - v0, e2), area) * inv
    w2 = wp.dot(wp.cross(e1, p - v0), area) * inv
    n = (1.0 - w1 - w2) * n0 + w1 * n1 + w2 * n2
    if wp.length_sq(n) == 0.0:
        return geometric
    n = wp.normalize(n)
    if wp.dot(n, geometric) < 0.0:
        return -n
    return n


@wp.func
def interpolated_normal(normals: wp.array(dtype=wp.vec3), tri: int, v0: wp.vec3, v1: wp.vec3, v2: wp.vec3,
                        p: wp.vec3, geometric: wp.vec3) -> wp.vec3:
    """The shading normal at p of triangle `tri` (list-local, vertices v0 v1 v2): its corner normals
    (`normals`, 3 per triangle) blended (blend_corner_normals)."""
    i = 3 * tri
    return blend_corner_normals(normals[i], normals[i + 1], normals[i + 2], v0, v1, v2, p, geometric)
