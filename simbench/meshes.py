"""The meshes of the paper (Stanford bunny, Utah teapot) and the static primitives, as host arrays.

Both templates follow one placement rule: Z up, bounding box centred on the Z axis, lowest point at
z = 0, height `TEMPLATE_HEIGHT` metres; a scenario's `scale` multiplies that.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simbench.errors import InputError
from simbench.files import write_atomic

ASSET_DIR = Path(__file__).resolve().parent / "assets"
BUNNY_FILE = ASSET_DIR / "bunny_500.obj"
TEAPOT_FILE = ASSET_DIR / "teapot.bpt"
BUNNY_TRIANGLES = 500
TEMPLATE_HEIGHT = 0.25  # metres


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh on the host: float64 vertices (V, 3) and int32 faces (F, 3)."""

    vertices: np.ndarray
    faces: np.ndarray

    @property
    def num_triangles(self) -> int:
        return len(self.faces)

    def transformed(self, rotation: np.ndarray, translation: np.ndarray, scale: float = 1.0) -> Mesh:
        """x -> R (scale x) + t."""
        return Mesh(self.vertices * scale @ np.asarray(rotation).T + translation, self.faces)


def _normalized(vertices: np.ndarray) -> np.ndarray:
    """The template placement rule: centred on Z, base at z = 0, height TEMPLATE_HEIGHT."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    return (vertices - centre) * (TEMPLATE_HEIGHT / (hi[2] - lo[2]))


# --- Stanford bunny -------------------------------------------------------------------------------


def pymeshlab_bunny_path() -> Path:
    import pymeshlab

    return Path(os.path.dirname(pymeshlab.__file__)) / "tests" / "sample_meshes" / "bunny.obj"


def decimate_bunny(target_triangles: int = BUNNY_TRIANGLES) -> Mesh:
    """Regenerate the bunny template from the full-resolution bunny that pymeshlab's wheel ships.

    Quadric edge collapse with topology preserved keeps it watertight. The source is Y up; it is
    turned to Z up by +90 degrees about X, then placed by the template rule.
    """
    import pymeshlab

    source = pymeshlab_bunny_path()
    if not source.is_file():
        raise InputError(str(source), "", "pymeshlab's sample bunny is missing from its installation")
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(source))
    ms.meshing_decimation_quadric_edge_collapse(
        targetfacenum=target_triangles, preservetopology=True, preservenormal=True, qualitythr=0.5
    )
    m = ms.current_mesh()
    y_up = m.vertex_matrix()
    z_up = np.stack([y_up[:, 0], -y_up[:, 2], y_up[:, 1]], axis=1)
    import trimesh  # imported where a mesh is read or written: it takes a second to import

    mesh = trimesh.Trimesh(_normalized(z_up), m.face_matrix(), process=False)
    if not mesh.is_watertight:
        raise RuntimeError("decimated bunny is not watertight")
    if mesh.volume < 0:  # keep normals pointing out
        mesh.invert()
    return Mesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32))


def write_bunny(path: Path = BUNNY_FILE) -> Mesh:
    """Regenerate and write the committed bunny (atomically)."""
    import trimesh

    mesh = decimate_bunny()
    write_atomic(path, lambda tmp: trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(tmp, digits=7))
    return mesh


def load_bunny() -> Mesh:
    """The committed 500-triangle bunny template."""
    if not BUNNY_FILE.is_file():
        raise InputError(str(BUNNY_FILE), "", "bunny asset missing (regenerate with `simbench assets --rebuild`)")
    import trimesh

    mesh = trimesh.load_mesh(BUNNY_FILE, process=False)
    return Mesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32))


# --- Utah teapot ----------------------------------------------------------------------------------


def read_bezier_patches(path: Path = TEAPOT_FILE) -> np.ndarray:
    """Newell's patches as (P, 4, 4, 3): first line the patch count; per patch `3 3`, 16 points."""
    try:
        tokens = path.read_text().split()
        count = int(tokens[0])
        patches = []
        pos = 1
        for p in range(count):
            du, dv = int(tokens[pos]), int(tokens[pos + 1])
            if (du, dv) != (3, 3):
                raise InputError(str(path), f"patch {p}", f"expected bicubic degrees '3 3', got '{du} {dv}'")
            pos += 2
            points = np.array(tokens[pos : pos + 48], dtype=np.float64)
            if points.size != 48:
                raise ValueError("truncated patch")
            patches.append(points.reshape(4, 4, 3))
            pos += 48
    except (OSError, ValueError, IndexError) as exc:
        raise InputError(str(path), "", f"expected a Bezier patch file ({exc})") from None
    return np.stack(patches)


def _bernstein3(t: np.ndarray) -> np.ndarray:
    s = 1.0 - t
    return np.stack([s**3, 3 * s * s * t, 3 * s * t * t, t**3], axis=-1)


def tessellate_patches(patches: np.ndarray, segments: int) -> Mesh:
    """Each bicubic patch on a (segments+1)^2 grid; vertices welded, zero-area triangles dropped."""
    t = np.linspace(0.0, 1.0, segments + 1)
    basis = _bernstein3(t)  # (S+1, 4)
    grid = np.einsum("ui,vj,pijk->puvk", basis, basis, patches)  # (P, S+1, S+1, 3)
    n = segments + 1
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    quads = np.stack([a, b, c, d], axis=-1).reshape(-1, 4)
    local = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    offsets = (np.arange(len(patches)) * n * n)[:, None, None]
    faces = (local[None] + offsets).reshape(-1, 3)
    points = grid.reshape(-1, 3)
    # Patches share their boundary control points, so seams evaluate to (nearly) equal points.
    keys = np.round(points / 1e-9).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    vertices = points[first]
    faces = inverse.reshape(-1)[faces]
    area2 = np.linalg.norm(
        np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]]),
        axis=1,
    )
    faces = faces[area2 > 1e-12 * max(1.0, float(np.abs(vertices).max()) ** 2)]
    used, faces = np.unique(faces, return_inverse=True)
    return Mesh(vertices[used], faces.reshape(-1, 3).astype(np.int32))


def teapot(segments: int = 3) -> Mesh:
    """The Utah teapot, an open surface in three pieces (body with handle, lid, spout), placed by rule."""
    mesh = tessellate_patches(read_bezier_patches(), segments)
    return Mesh(_normalized(mesh.vertices), mesh.faces)


# --- static primitives ----------------------------------------------------------------------------


def yaw_matrix(degrees: float) -> np.ndarray:
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def floor(size: tuple[float, float], centre: tuple[float, float, float]) -> Mesh:
    """A horizontal rectangle facing +Z: two triangles."""
    hx, hy = size[0] / 2, size[1] / 2
    v = np.array([[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]]) + centre
    return Mesh(v, np.array([[0, 1, 2], [0, 2, 3]], np.int32))


def wall(size: tuple[float, float], bottom_centre: tuple[float, float, float], yaw: float) -> Mesh:
    """A vertical rectangle, width x height, facing -Y at yaw 0: two triangles."""
    hw, h = size[0] / 2, size[1]
    v = np.array([[-hw, 0.0, 0.0], [-hw, 0.0, h], [hw, 0.0, h], [hw, 0.0, 0.0]])
    return Mesh(v @ yaw_matrix(yaw).T + bottom_centre, np.array([[0, 2, 1], [0, 3, 2]], np.int32))


def curved_wall_ring(radius: float, arc: float, slices: int) -> np.ndarray:
    """(slices + 1, 3): the bottom edge's points of a curved wall at the origin, yaw 0 (its facets' ends)."""
    angles = np.radians(np.linspace(-arc / 2, arc / 2, slices + 1))
    x = radius * np.sin(angles)
    return np.stack([x, radius * np.cos(angles) - radius, np.zeros_like(x)], axis=1)


def curved_wall(
    radius: float, height: float, arc: float, slices: int, bottom_centre: tuple[float, float, float], yaw: float
) -> Mesh:
    """A vertical section of a cylinder of `radius`, concave towards -Y at yaw 0 (a curved mirror).

    `bottom_centre` is the middle of the section's bottom edge; the cylinder's axis lies `radius`
    towards -Y from it.
    """
    ring = curved_wall_ring(radius, arc, slices)
    v = np.concatenate([ring, ring + np.array([0.0, 0.0, height])])
    i = np.arange(slices)
    n = slices + 1
    faces = np.concatenate([np.stack([i, i + n + 1, i + n], 1), np.stack([i, i + 1, i + n + 1], 1)])
    return Mesh(v @ yaw_matrix(yaw).T + bottom_centre, faces.astype(np.int32))


def uv_sphere(centre: tuple[float, float, float], radius: float, slices: int, stacks: int) -> Mesh:
    """A latitude-longitude sphere: 2 * slices * (stacks - 1) triangles, outward winding."""
    rings = []
    for k in range(1, stacks):
        theta = math.pi * k / stacks
        phi = 2 * math.pi * np.arange(slices) / slices
        rings.append(np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                               np.full(slices, np.cos(theta))], axis=1))
    v = np.concatenate([[[0.0, 0.0, 1.0]], *rings, [[0.0, 0.0, -1.0]]])
    top, bottom = 0, len(v) - 1
    j = np.arange(slices)
    jn = (j + 1) % slices
    faces = [np.stack([np.full(slices, top), 1 + j, 1 + jn], 1)]
    for k in range(stacks - 2):
        a, b = 1 + k * slices, 1 + (k + 1) * slices
        faces.append(np.stack([a + j, b + j, b + jn], 1))
        faces.append(np.stack([a + j, b + jn, a + jn], 1))
    last = 1 + (stacks - 2) * slices
    faces.append(np.stack([last + j, np.full(slices, bottom), last + jn], 1))
    return Mesh(v * radius + centre, np.concatenate(faces).astype(np.int32))


# The meshes a scenario can instance (`dynamic.kind`) or place as a static mesh (`static[].kind`), by
# name, each made for a tessellation (`segments`, for patch meshes): a new mesh kind is one entry here.
TEMPLATES = {"bunny": lambda segments: load_bunny(), "teapot": teapot}
