"""Shading normals (normals.py): unit length, the face normal on flat meshes, continuous across the
shared edges of curved meshes, radial on a sphere; the renderer's reference shades with them."""

import numpy as np
import pytest
import warp as wp

from simbench import meshes
from simbench.normals import CREASE_DEG, compute_corner_normals, interpolated_normal, make_corner_faces


def _corner_normals(mesh, device, crease=None):
    indices = mesh.faces.reshape(-1)
    kwargs = {} if crease is None else {"crease_deg": crease}
    adjacency = make_corner_faces(mesh.vertices, indices, device, **kwargs)
    idx = wp.array(indices.astype(np.int32), dtype=wp.int32, device=device)
    points = wp.array(mesh.vertices.astype(np.float32), dtype=wp.vec3, device=device)
    normals = wp.zeros(len(indices), dtype=wp.vec3, device=device)
    compute_corner_normals(adjacency, idx, points, normals)
    return normals


@wp.kernel
def _interpolate_kernel(normals: wp.array(dtype=wp.vec3), points: wp.array(dtype=wp.vec3),
                        indices: wp.array(dtype=wp.int32), tri: wp.array(dtype=wp.int32),
                        at: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    t = tri[i]
    v0 = points[indices[3 * t]]
    v1 = points[indices[3 * t + 1]]
    v2 = points[indices[3 * t + 2]]
    geometric = wp.normalize(wp.cross(v1 - v0, v2 - v0))
    out[i] = interpolated_normal(normals, t, v0, v1, v2, at[i], geometric)


def _interpolate(mesh, normals, tri, at, device):
    out = wp.zeros(len(tri), dtype=wp.vec3, device=device)
    wp.launch(_interpolate_kernel, len(tri),
              inputs=[normals, wp.array(mesh.vertices.astype(np.float32), dtype=wp.vec3, device=device),
                      wp.array(mesh.faces.reshape(-1).astype(np.int32), dtype=wp.int32, device=device),
                      wp.array(tri.astype(np.int32), dtype=wp.int32, device=device),
                      wp.array(at.astype(np.float32), dtype=wp.vec3, device=device)],
              outputs=[out], device=device)
    return out.numpy()


def _face_normals(mesh):
    v = mesh.vertices[mesh.faces]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


CURVED = {"bunny": lambda: meshes.load_bunny(), "teapot": lambda: meshes.teapot(3),
          "sphere": lambda: meshes.uv_sphere((0.0, 0.0, 0.5), 0.5, 16, 7)}


@pytest.mark.parametrize("name", sorted(CURVED))
def test_interpolated_normals_are_unit_and_face_the_geometric_side(device, rng, name):
    mesh = CURVED[name]()
    normals = _corner_normals(mesh, device)
    tri = rng.integers(0, mesh.num_triangles, 2000)
    w = rng.dirichlet(np.ones(3), 2000)
    at = np.einsum("nk,nkd->nd", w, mesh.vertices[mesh.faces[tri]])
    n = _interpolate(mesh, normals, tri, at, device)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert ((n * _face_normals(mesh)[tri]).sum(axis=1) >= 0).all()


@pytest.mark.parametrize("mesh", [meshes.floor((4.0, 3.0), (0.0, 0.0, 0.0)),
                                  meshes.wall((2.0, 1.0), (0.0, 1.0, 0.0), 30.0)], ids=["floor", "wall"])
def test_flat_meshes_shade_with_their_face_normal(device, mesh):
    normals = _corner_normals(mesh, device).numpy().reshape(-1, 3, 3)
    np.testing.assert_allclose(normals, np.repeat(_face_normals(mesh)[:, None], 3, axis=1), atol=1e-6)


def test_a_box_keeps_its_creases(device):
    """Faces at 90 degrees do not blend: every corner normal is its own face's."""
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 2.0, 0.5))
    mesh = meshes.Mesh(np.asarray(box.vertices, float), np.asarray(box.faces, np.int64))
    normals = _corner_normals(mesh, device).numpy().reshape(-1, 3, 3)
    np.testing.assert_allclose(normals, np.repeat(_face_normals(mesh)[:, None], 3, axis=1), atol=1e-6)


@pytest.mark.parametrize("name", sorted(CURVED))
def test_normals_are_continuous_across_shared_edges(device, name):
    """A point on an edge shared by two faces that meet at less than the crease angle gets the same
    normal from either face; and most of a curved mesh's edges are such smooth edges."""
    mesh = CURVED[name]()
    normals = _corner_normals(mesh, device)
    faces = mesh.faces
    _, weld = np.unique(np.round(mesh.vertices / 1e-6).astype(np.int64), axis=0, return_inverse=True)
    weld = weld.reshape(-1)
    edges = {}
    for t, f in enumerate(faces):
        for k in range(3):
            a, b = weld[f[k]], weld[f[(k + 1) % 3]]
            edges.setdefault((min(a, b), max(a, b)), []).append((t, f[k], f[(k + 1) % 3]))
    pairs = [v for v in edges.values() if len(v) == 2]
    s = np.linspace(0.1, 0.9, 5)
    tri_a, tri_b, at = [], [], []
    for (ta, a0, a1), (tb, _, _) in pairs:
        for x in s:
            tri_a.append(ta)
            tri_b.append(tb)
            at.append((1 - x) * mesh.vertices[a0] + x * mesh.vertices[a1])
    at = np.array(at)
    na = _interpolate(mesh, normals, np.array(tri_a), at, device)
    nb = _interpolate(mesh, normals, np.array(tri_b), at, device)
    fa, fb = _face_normals(mesh)[tri_a], _face_normals(mesh)[tri_b]
    nb = nb * np.sign((nb * fa).sum(axis=1) * (fb * fa).sum(axis=1) + 1e-12)[:, None]  # one side
    continuous = (np.abs(na - nb).max(axis=1) < 1e-4).reshape(-1, len(s)).all(axis=1)
    unit = _face_normals(mesh)
    smooth = np.array([unit[a] @ unit[b] >= np.cos(np.radians(CREASE_DEG)) for (a, _, _), (b, _, _) in pairs])
    assert continuous[smooth].all()
    assert smooth.mean() > (0.999 if name == "sphere" else 0.9), smooth.mean()


def test_sphere_normals_are_nearly_radial(device):
    centre = np.array([0.0, 0.0, 0.5])
    mesh = meshes.uv_sphere(tuple(centre), 0.5, 16, 7)
    normals = _corner_normals(mesh, device).numpy()
    radial = mesh.vertices[mesh.faces.reshape(-1)] - centre
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip((normals * radial).sum(axis=1), -1, 1))).max() < 5.0


def test_without_smoothing_every_corner_has_its_face_normal(device):
    mesh = meshes.load_bunny()
    normals = _corner_normals(mesh, device, crease=0.0).numpy().reshape(-1, 3, 3)
    np.testing.assert_allclose(normals, np.repeat(_face_normals(mesh)[:, None], 3, axis=1), atol=1e-5)
