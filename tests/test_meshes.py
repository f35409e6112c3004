import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from simbench import meshes


def _boundary_loops(mesh: trimesh.Trimesh) -> int:
    edges, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    boundary = edges[counts == 1]
    return len(trimesh.graph.connected_components(boundary))


def test_teapot_default_matches_newell_data_facts():
    tp = meshes.teapot(3)
    # 32 patches * 2 * 3 * 3 = 576 triangles, 24 of zero area (lid knob and bottom poles) dropped.
    assert tp.num_triangles == 552
    assert len(tp.vertices) == 301
    mesh = trimesh.Trimesh(tp.vertices, tp.faces, process=False)
    pieces = trimesh.graph.connected_components(mesh.edges, nodes=np.arange(len(tp.vertices)))
    assert len(pieces) == 3  # body with handle, lid, spout: an open surface
    assert _boundary_loops(mesh) == 6
    assert not mesh.is_watertight


@pytest.mark.parametrize("segments", [2, 4, 8])
def test_teapot_segments_scale_triangle_count(segments):
    tp = meshes.teapot(segments)
    # Only the pole strips lose triangles: 4 patches at the knob and 4 at the bottom each collapse
    # one triangle per segment.
    assert tp.num_triangles == 32 * 2 * segments * segments - 8 * segments
    v = tp.vertices[tp.faces]
    assert np.all(np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1) > 0)


def test_templates_follow_placement_rule():
    for mesh in (meshes.teapot(3), meshes.load_bunny()):
        lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
        assert lo[2] == pytest.approx(0.0, abs=1e-7)
        assert hi[2] - lo[2] == pytest.approx(meshes.TEMPLATE_HEIGHT, rel=1e-5)
        assert (lo[:2] + hi[:2]) == pytest.approx([0.0, 0.0], abs=1e-6)


def test_committed_bunny_is_500_triangles_and_watertight():
    bunny = meshes.load_bunny()
    assert bunny.num_triangles == meshes.BUNNY_TRIANGLES
    mesh = trimesh.Trimesh(bunny.vertices, bunny.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0


def test_bunny_regeneration_matches_committed_shape():
    committed = trimesh.Trimesh(*(lambda m: (m.vertices, m.faces))(meshes.load_bunny()), process=False)
    fresh_mesh = meshes.decimate_bunny()
    assert fresh_mesh.num_triangles == 500
    fresh = trimesh.Trimesh(fresh_mesh.vertices, fresh_mesh.faces, process=False)
    a, _ = trimesh.sample.sample_surface_even(committed, 4000, seed=0)
    b, _ = trimesh.sample.sample_surface_even(fresh, 4000, seed=0)
    hausdorff = max(cKDTree(b).query(a)[0].max(), cKDTree(a).query(b)[0].max())
    assert hausdorff < 0.02 * meshes.TEMPLATE_HEIGHT


def test_bunny_is_close_to_its_full_resolution_source():
    """The decimated bunny stays within 2% of its height from the 56K-triangle original."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(meshes.pymeshlab_bunny_path()))
    v = ms.current_mesh().vertex_matrix()
    z_up = np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)
    lo, hi = z_up.min(axis=0), z_up.max(axis=0)
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    source = (z_up - centre) * (meshes.TEMPLATE_HEIGHT / (hi[2] - lo[2]))
    bunny = meshes.load_bunny()
    d, _ = cKDTree(source).query(bunny.vertices)
    assert d.max() < 0.02 * meshes.TEMPLATE_HEIGHT


@pytest.mark.parametrize(("slices", "stacks"), [(32, 12), (16, 7), (64, 32)])
def test_uv_sphere_is_closed_and_converges_to_the_ball(slices, stacks):
    s = meshes.uv_sphere((1.0, 2.0, 3.0), 0.5, slices, stacks)
    assert s.num_triangles == 2 * slices * (stacks - 1)
    mesh = trimesh.Trimesh(s.vertices, s.faces, process=False)
    assert mesh.is_watertight and mesh.volume > 0  # outward winding
    assert np.linalg.norm(s.vertices - [1, 2, 3], axis=1) == pytest.approx(0.5)
    # An inscribed polyhedron: volume below the ball's, approaching it as it is refined.
    ball = 4 / 3 * np.pi * 0.5**3
    assert 0.75 * ball < mesh.volume < ball


def test_flat_primitives_face_their_documented_side():
    def normal(m):
        v = m.vertices[m.faces[0]]
        n = np.cross(v[1] - v[0], v[2] - v[0])
        return n / np.linalg.norm(n)

    assert normal(meshes.floor((2, 3), (0, 0, 0))) == pytest.approx([0, 0, 1])
    assert normal(meshes.wall((2, 1), (0, 0, 0), 0.0)) == pytest.approx([0, -1, 0])
    assert normal(meshes.wall((2, 1), (0, 0, 0), 90.0)) == pytest.approx([1, 0, 0], abs=1e-12)
    # A curved wall is concave towards -Y: every face looks at the cylinder's axis, at y = -radius.
    curved = meshes.curved_wall(1.0, 1.0, 60.0, 12, (0, 0, 0), 0.0)
    for face in curved.faces:
        v = curved.vertices[face]
        n = normal(meshes.Mesh(curved.vertices, face[None]))
        to_axis = np.array([0.0, -1.0, v[:, 2].mean()]) - v.mean(axis=0)
        assert n @ to_axis > 0
    assert np.linalg.norm(curved.vertices[:, :2] - [0.0, -1.0], axis=1) == pytest.approx(1.0)
