import numpy as np
import pytest
import warp as wp
from reference import brute_force_closest

from simbench import meshes
from simbench.render.bvh.lbvh import (
    BUILDERS,
    LBVH,
    SHORT_STACK_SIZE,
    STACK_SIZE,
    Beam,
    BVHView,
    any_hit,
    beam_reaches_leaf,
    closest_hit,
)
from simbench.render.bvh.query import TwoListBVH, intersect, occluded
from simbench.render.frame.types import RAY_OFFSET, make_ray


def _bvh(vertices, faces, device, builder="karras"):
    pts = wp.array(np.asarray(vertices, np.float32), dtype=wp.vec3, device=device)
    idx = wp.array(np.asarray(faces, np.int32).reshape(-1), dtype=wp.int32, device=device)
    return LBVH(pts, idx, builder=builder)


def _soup(rng, n):
    """Random triangles with slivers, exact degenerates (collinear, repeated points) and duplicates."""
    centres = rng.uniform(-1, 1, (n, 1, 3))
    tris = centres + rng.normal(scale=0.08, size=(n, 3, 3))
    sliver = rng.random(n) < 0.2
    tris[sliver, 2] = tris[sliver, 0] + 1e-4 * rng.normal(size=(sliver.sum(), 3))
    collinear = rng.random(n) < 0.05
    tris[collinear, 2] = 0.3 * tris[collinear, 0] + 0.7 * tris[collinear, 1]
    point = rng.random(n) < 0.03
    tris[point, 1] = tris[point, 0]
    tris[-20:] = tris[:20]  # exact duplicates
    return tris.reshape(-1, 3), np.arange(3 * n).reshape(-1, 3)


def _aimed_rays(rng, vertices, n):
    """Rays from a sphere around the mesh towards random points of its bounding box."""
    lo, hi = vertices.min(0), vertices.max(0)
    centre, radius = (lo + hi) / 2, np.linalg.norm(hi - lo)
    o = rng.normal(size=(n, 3))
    o = centre + radius * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(lo, hi, (n, 3)) - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def _axis_rays(rng, vertices, n):
    lo, hi = vertices.min(0), vertices.max(0)
    axis = rng.integers(0, 3, n)
    sign = rng.choice([-1.0, 1.0], n)
    d = np.zeros((n, 3))
    d[np.arange(n), axis] = sign
    o = rng.uniform(lo, hi, (n, 3))
    o[np.arange(n), axis] = np.where(sign > 0, lo[axis] - 0.5, hi[axis] + 0.5)
    return o, d


def _assert_matches_brute_force(vertices, faces, bvh, o, d, max_t=np.inf):
    # The reference sees exactly the float32 inputs the BVH sees.
    vertices, o, d = (np.asarray(a, np.float32).astype(np.float64) for a in (vertices, o, d))
    t, tri, _, _ = intersect(bvh, o, d, max_t)
    bt, btri, _bu, _bv, margin = brute_force_closest(vertices, faces, o, d, max_t)
    clear = margin > 1e-5  # rays grazing an edge may go either way in float32
    assert clear.mean() > 0.99
    both_miss = (tri < 0) & (btri < 0)
    same = (tri == btri) | np.isclose(t, bt, rtol=1e-5)  # same triangle, or an equal-t tie
    assert np.all((both_miss | same)[clear])
    hit = clear & (btri >= 0)
    # 1e-5 relative; very short hits also get the absolute error of float32 inputs (a few ulps of |o|);
    # both grow as 1 / cos of the angle between ray and triangle (t of a grazing ray is ill-conditioned)
    floor = 8 * np.finfo(np.float32).eps * np.abs(o[hit]).max(axis=1)
    tv = vertices[np.asarray(faces)[btri[hit]]]
    normal = np.cross(tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0])
    cos = np.abs(np.einsum("ij,ij->i", normal, d[hit])) / np.maximum(
        np.linalg.norm(normal, axis=1) * np.linalg.norm(d[hit], axis=1), 1e-300)
    tolerance = np.maximum(1e-5 * bt[hit], floor) / np.maximum(cos, 1e-2)
    assert np.all(np.abs(t[hit] - bt[hit]) <= tolerance)
    return t, tri


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(12345)


@pytest.mark.parametrize("builder", BUILDERS)
@pytest.mark.parametrize("mesh_name", ["bunny", "teapot", "soup"])
def test_closest_hit_equals_brute_force(device, rng, mesh_name, builder):
    if mesh_name == "bunny":
        m = meshes.load_bunny()
        v, f = m.vertices, m.faces
    elif mesh_name == "teapot":
        m = meshes.teapot(3)
        v, f = m.vertices, m.faces
    else:
        v, f = _soup(rng, 800)
    bvh = _bvh(v, f, device, builder)
    o, d = _aimed_rays(rng, v, 25_000)
    t, _ = _assert_matches_brute_force(v, f, bvh, o, d)
    assert np.isfinite(t).mean() > 0.2  # the rays do reach the geometry
    o, d = _axis_rays(rng, v, 10_000)
    _assert_matches_brute_force(v, f, bvh, o, d)


def test_rays_leaving_a_surface_with_the_offset_policy(device, rng):
    m = meshes.teapot(4)
    v, f = m.vertices, m.faces
    bvh = _bvh(v, f, device)
    n = 10_000
    tri = rng.integers(0, len(f), n)
    a, b = rng.random((2, n))
    flip = a + b > 1
    a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
    p0, p1, p2 = v[f[tri, 0]], v[f[tri, 1]], v[f[tri, 2]]
    p = p0 + a[:, None] * (p1 - p0) + b[:, None] * (p2 - p0)
    normal = np.cross(p1 - p0, p2 - p0)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    side = np.sign(np.einsum("ij,ij->i", d, normal))[:, None]
    scale = RAY_OFFSET * np.maximum(1.0, np.abs(p).max(axis=1))[:, None]
    o = p + side * normal * scale
    _t, hit_tri = _assert_matches_brute_force(v, f, bvh, o, d)
    assert not np.any(hit_tri == tri)  # never the surface the ray leaves


def test_any_hit_agrees_with_closest_hit(device, rng):
    v, f = _soup(rng, 600)
    bvh = _bvh(v, f, device)
    o, d = _aimed_rays(rng, v, 20_000)
    max_t = rng.uniform(0.0, 4.0, len(o))
    t, _, _, _ = intersect(bvh, o, d)
    assert np.array_equal(occluded(bvh, o, d, max_t), t < max_t)


@pytest.mark.parametrize("builder", BUILDERS)
def test_refit_answers_like_a_fresh_build(device, rng, builder):
    m = meshes.load_bunny()
    f = m.faces
    v0 = m.vertices
    bvh = _bvh(v0, f, device, builder)
    sah_built = bvh.sah_cost()
    # Move every vertex: a twist plus noise, so boxes change shape and order.
    angle = 2.0 * v0[:, 2]
    c, s = np.cos(angle), np.sin(angle)
    v1 = np.stack([c * v0[:, 0] - s * v0[:, 1], s * v0[:, 0] + c * v0[:, 1], v0[:, 2]], 1)
    v1 += rng.normal(scale=0.01, size=v1.shape)
    moved = wp.array(v1.astype(np.float32), dtype=wp.vec3, device=device)
    bvh.refit(moved)
    fresh = _bvh(v1, f, device, builder)
    o, d = _aimed_rays(rng, v1, 20_000)
    t_refit, tri_refit = _assert_matches_brute_force(v1, f, bvh, o, d)
    t_fresh, tri_fresh, _, _ = intersect(fresh, o, d)
    assert np.array_equal(tri_refit, tri_fresh)
    assert np.array_equal(t_refit, t_fresh)
    _check_invariants(bvh, v1, f)
    assert bvh.sah_cost() > fresh.sah_cost()  # refit keeps the old order: a worse tree
    bvh.rebuild()
    assert bvh.sah_cost() == pytest.approx(fresh.sah_cost(), rel=1e-5)
    assert bvh.sah_cost() == pytest.approx(sah_built, rel=0.5)  # a twist, not a new shape: a similar tree


def test_sah_cost_of_two_triangles_is_the_analytic_one(device):
    """Two unit right triangles 10 m apart: a root over two leaves. SAH = (C_t A_root + C_i (A_1 + A_2))
    / A_root with box half-areas A = xy + yz + zx (each leaf box 1 x 1 x 0: A = 1)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [10, 0, 0], [11, 0, 0], [10, 1, 0]], float)
    bvh = _bvh(v, np.array([[0, 1, 2], [3, 4, 5]]), device)
    root = 11 * 1 + 0 + 0  # the root box 11 x 1 x 0
    assert bvh.sah_cost(traversal_cost=1.0, intersection_cost=2.0) == pytest.approx((root + 2 * (1 + 1)) / root,
                                                                                     rel=1e-5)


def _check_invariants(bvh, vertices, faces):
    n = len(faces)
    child = bvh.child.numpy()[: 2 * (n - 1)]
    lower, upper = (a[: 2 * (n - 1)] for a in bvh.child_lower_upper())
    leaf_tri = bvh.leaf_triangle.numpy()[:n]
    leaf_slot = bvh.leaf_slot.numpy()[:n]
    internal_slot = bvh.internal_slot.numpy()[: n - 1]
    # every triangle in exactly one leaf, every leaf referenced by exactly one slot
    assert np.array_equal(np.sort(leaf_tri), np.arange(n))
    leaves = ~child[child < 0]
    assert np.array_equal(np.sort(leaves), np.arange(n))
    internals = child[child >= 0]
    assert np.array_equal(np.sort(internals), np.arange(1, n - 1))  # each but the root has one parent
    # parent links consistent with child lists
    for slot, c in enumerate(child):
        if c < 0:
            assert leaf_slot[~c] == slot
        else:
            assert internal_slot[c] == slot
    assert internal_slot[0] == -1
    # a leaf's box is its triangle's; an internal child's box contains both of its children
    tri_v = vertices[faces[leaf_tri]].astype(np.float32)
    for slot, c in enumerate(child):
        if c < 0:
            assert np.allclose(lower[slot], tri_v[~c].min(0)) and np.allclose(upper[slot], tri_v[~c].max(0))
        else:
            for s in (2 * c, 2 * c + 1):
                assert np.all(lower[slot] <= lower[s]) and np.all(upper[slot] >= upper[s])
    root_lo, root_hi = bvh.bounds()
    assert np.allclose(root_lo, vertices.min(0), atol=1e-6) and np.allclose(root_hi, vertices.max(0), atol=1e-6)


@pytest.mark.parametrize("builder", BUILDERS)
@pytest.mark.parametrize("mesh_name", ["bunny", "soup"])
def test_structure_invariants(device, rng, mesh_name, builder):
    if mesh_name == "bunny":
        m = meshes.load_bunny()
        v, f = m.vertices, m.faces
    else:
        v, f = _soup(rng, 500)
    bvh = _bvh(v, f, device, builder)
    _check_invariants(bvh, v, f)
    assert bvh.depth() <= STACK_SIZE


@pytest.mark.parametrize("builder", BUILDERS)
def test_coincident_centroids_stay_within_the_stack(device, rng, builder):
    """Every triangle with the same centroid: all Morton codes equal, order comes from the index bits."""
    n = 3000
    base = rng.normal(size=(n, 3, 3)) * 0.1
    base -= base.mean(axis=1, keepdims=True)
    v, f = base.reshape(-1, 3), np.arange(3 * n).reshape(-1, 3)
    bvh = _bvh(v, f, device, builder)
    _check_invariants(bvh, v, f)
    assert bvh.depth() <= STACK_SIZE
    o, d = _aimed_rays(rng, v, 3000)
    _assert_matches_brute_force(v, f, bvh, o, d)


def test_deepest_trees_use_the_full_stack(device, rng):
    """One centroid per Morton-code bit (keys 1, 2, 4, ... 2^62) plus coincident ones at key 0: a chain
    deeper than the short stack, which the traversal must handle with the full one."""
    d = 2.0**-10
    centres = [np.zeros(3), np.ones(3)] + [np.zeros(3)] * 200
    for bit in range(63):
        c = np.zeros(3)
        c[2 - bit % 3] = (2.0 ** (bit // 3) + 0.5) * 2.0**-21
        centres.append(c)
    centres = np.array(centres)
    offsets = np.array([[d, 0, 0], [-d, d, 0], [0, -d, 0]])
    v = (centres[:, None, :] + offsets[None]).reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    bvh = _bvh(v, f, device)
    assert SHORT_STACK_SIZE < bvh.depth() <= STACK_SIZE
    _check_invariants(bvh, v, f)
    o, dirs = _aimed_rays(rng, v, 5000)
    o2, d2 = _axis_rays(rng, v, 5000)
    _assert_matches_brute_force(v, f, bvh, np.concatenate([o, o2]), np.concatenate([dirs, d2]))


@pytest.mark.parametrize("builder", BUILDERS)
@pytest.mark.parametrize("n", [0, 1, 2, 3])
def test_tiny_trees(device, rng, n, builder):
    v, f = _soup(rng, 40)
    v, f = v[: 3 * n], f[:n]
    bvh = _bvh(v.reshape(-1, 3) if n else np.zeros((0, 3)), f if n else np.zeros((0, 3), np.int32), device, builder)
    o, d = _aimed_rays(rng, v if n else np.array([[0.0, 0, 0], [1, 1, 1]]), 2000)
    t, tri, _, _ = intersect(bvh, o, d)
    if n == 0:
        assert np.all(tri == -1) and np.all(np.isinf(t))
    else:
        _bt, btri, *_ = brute_force_closest(v, f, o, d)
        assert np.array_equal(tri, btri)


def test_two_list_query_equals_one_bvh_over_the_union(device, rng):
    sv, sf = _soup(rng, 400)
    bunny = meshes.load_bunny()
    dv, df = bunny.vertices * 4.0, bunny.faces
    scene = TwoListBVH(_bvh(sv, sf, device), _bvh(dv, df, device))
    union_v = np.concatenate([sv, dv])
    union_f = np.concatenate([sf, df + len(sv)])
    union = _bvh(union_v, union_f, device)
    o, d = _aimed_rays(rng, union_v, 20_000)
    t2, tri2, u2, v2 = scene.intersect(o, d)
    t1, tri1, u1, v1 = intersect(union, o, d)
    assert np.array_equal(tri1 >= 0, tri2 >= 0)
    assert np.all((tri1 == tri2) | (t1 == t2))
    assert np.array_equal(t1, t2)
    same = tri1 == tri2
    assert np.allclose(u1[same], u2[same], atol=1e-6) and np.allclose(v1[same], v2[same], atol=1e-6)
    max_t = rng.uniform(0, 6, len(o))
    assert np.array_equal(scene.occluded(o, d, max_t), occluded(union, o, d, max_t))
    assert np.isfinite(t2).mean() > 0.2 and (tri2 >= len(sf)).any() and ((tri2 >= 0) & (tri2 < len(sf))).any()


def test_barycentrics_reconstruct_the_hit_point(device, rng):
    m = meshes.teapot(3)
    bvh = _bvh(m.vertices, m.faces, device)
    o, d = _aimed_rays(rng, m.vertices, 5000)
    t, tri, u, v = intersect(bvh, o, d)
    hit = tri >= 0
    p = o[hit] + t[hit, None] * d[hit]
    f = m.faces[tri[hit]]
    q = (1 - u[hit] - v[hit])[:, None] * m.vertices[f[:, 0]] + u[hit, None] * m.vertices[f[:, 1]]
    q += v[hit, None] * m.vertices[f[:, 2]]
    assert np.allclose(p, q, atol=1e-5)


def test_clustered_trees_cost_less_than_karras_trees_on_the_scenes(device):
    """The reason to have PLOC: a lower SAH cost for the lists of the paper's scenes; H-PLOC's, in one
    launch, within a few percent of PLOC's."""
    from simbench.scenario import Overrides, load_scenario
    from simbench.scene import build_scene

    for name in ("bunnies", "teapots"):
        scene = build_scene(load_scenario(name, Overrides(count=30)), device)
        for triangles in (scene.render.static, scene.render.dynamic):
            karras = LBVH(triangles.points, triangles.indices, builder="karras").sah_cost()
            ploc = LBVH(triangles.points, triangles.indices, builder="ploc").sah_cost()
            hploc = LBVH(triangles.points, triangles.indices, builder="hploc").sah_cost()
            assert ploc < 0.9 * karras, (name, karras, ploc)
            assert hploc < 1.05 * ploc, (name, ploc, hploc)


@pytest.mark.parametrize("lanes", [8, 32])
def test_h_plocs_blocks_of_lanes_build_the_tree_one_thread_builds(device, monkeypatch, lanes):
    """On a GPU a block of threads shares each node's merging (hploc.py); on the CPU its lanes run as
    fibers that switch at its barriers (wp.config.enable_cpu_blocks), and the tree is the one a lone
    thread per block builds, node for node."""
    from simbench.render.bvh import hploc
    from simbench.scenario import Overrides, load_scenario
    from simbench.scene import build_scene

    if device.is_cuda:
        pytest.skip("the lanes' barrier runs fibers on the CPU; a GPU runs its blocks of LANES anyway")
    dynamic = build_scene(load_scenario("bunnies", Overrides(count=5)), device).render.dynamic
    alone = LBVH(dynamic.points, dynamic.indices, builder="hploc")
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    monkeypatch.setattr(hploc, "LANES", lanes)
    shared = LBVH(dynamic.points, dynamic.indices, builder="hploc")
    for name in ("child_box", "internal_slot", "leaf_slot"):
        a, b = getattr(alone, name).numpy(), getattr(shared, name).numpy()
        assert np.array_equal(a["child"] if name == "child_box" else a, b["child"] if name == "child_box" else b), name


@pytest.mark.parametrize("builder", ["ploc", "hploc"])
def test_a_clustered_tree_too_deep_for_the_stack_falls_back_to_karras(device, rng, monkeypatch, builder):
    from simbench.render.bvh import lbvh as bvh_module

    v, f = _soup(rng, 300)
    karras = _bvh(v, f, device, "karras")
    monkeypatch.setattr(bvh_module, "STACK_SIZE", 4)  # no tree over 300 leaves is that shallow
    fallback = _bvh(v, f, device, builder)
    assert np.array_equal(fallback.child.numpy(), karras.child.numpy())


@pytest.mark.parametrize("builder", BUILDERS)
def test_sah_cost_on_the_device_is_the_host_ones(device, builder):
    mesh = meshes.load_bunny()
    bvh = _bvh(mesh.vertices, mesh.faces, device, builder)
    cost = wp.zeros(1, dtype=wp.float32, device=device)
    bvh.sah_cost_into(cost, traversal_cost=1.0, intersection_cost=2.0)
    assert float(cost.numpy()[0]) == pytest.approx(bvh.sah_cost(traversal_cost=1.0, intersection_cost=2.0), rel=1e-5)


def test_the_refit_trees_cost_is_watched_every_frame(device):
    """stats().bvh_cost: 1 for the tree as built; more once the dynamic list has moved apart and the
    tree was refit, as much as the host's cost of that tree says."""
    from simbench.render.frame.types import HYBRID
    from simbench.render.renderer import HybridRenderer
    from simbench.scenario import Overrides, load_scenario
    from simbench.scene import build_scene

    scene = build_scene(load_scenario("bunnies", Overrides(count=20, resolution=(16, 9))), device)
    renderer = HybridRenderer(scene.render)
    built = renderer.accel.dynamic_bvh.sah_cost()
    renderer.render(HYBRID)
    assert renderer.stats().bvh_cost == pytest.approx(1.0, rel=1e-5)
    moved = scene.render.dynamic.points.numpy() * np.float32(3.0)  # the bodies spread three times as far apart
    moved[: len(moved) // 2] *= -1
    scene.render.dynamic.points.assign(moved)
    renderer.render(HYBRID)
    ratio = renderer.stats().bvh_cost
    assert ratio > 1.2
    assert ratio == pytest.approx(renderer.accel.dynamic_bvh.sah_cost() / built, rel=1e-4)


@pytest.mark.parametrize("graph", [False, True], ids=["launched", "captured"])
def test_the_dynamic_tree_is_rebuilt_in_the_frame_when_its_cost_grows(device, graph):
    """render.bvh.rebuild_when_cost_grows = 1.2: no rebuild while the tree is as built; once the bodies
    have spread apart, a rebuild in the frame (a conditional branch when the frame is captured), after
    which the tree costs what a fresh tree of those vertices costs (H-PLOC's: PLOC reads counts back)."""
    from simbench.render.renderer import HybridRenderer
    from simbench.scenario import Overrides, load_scenario
    from simbench.scene import build_scene

    scenario = load_scenario("bunnies", Overrides(count=20, resolution=(16, 9),
                                                  sets=("render.bvh.rebuild_when_cost_grows=1.2",)))
    scene = build_scene(scenario, device)
    renderer = HybridRenderer(scene.render)

    def frame():
        if graph:
            renderer.render_graph()
        else:
            renderer.render()
        return renderer.stats()

    assert frame().bvh_rebuilds == 0
    moved = scene.render.dynamic.points.numpy() * np.float32(3.0)
    moved[: len(moved) // 2] *= -1
    scene.render.dynamic.points.assign(moved)
    stats = frame()
    assert stats.bvh_rebuilds == 1 and stats.bvh_cost == pytest.approx(1.0, rel=1e-5)
    fresh = LBVH(scene.render.dynamic.points, scene.render.dynamic.indices, builder="hploc").sah_cost()
    assert renderer.accel.dynamic_bvh.sah_cost() == pytest.approx(fresh, rel=1e-5)
    assert frame().bvh_rebuilds == 1  # nothing moved since: no second rebuild


@wp.kernel
def _traversal_work_kernel(bvh: BVHView, origins: wp.array(dtype=wp.vec3), directions: wp.array(dtype=wp.vec3),
                           out: wp.array(dtype=wp.vec4i)):
    i = wp.tid()
    ray = make_ray(origins[i], directions[i])
    hit = closest_hit(bvh, ray, 1.0e30)
    _found, nodes, tests = any_hit(bvh, ray, 1.0e30)
    out[i] = wp.vec4i(hit.nodes, hit.triangles, nodes, tests)


def test_traversal_counts_the_nodes_it_visits_and_the_triangles_it_tests(device, rng):
    """A ray that misses the root's box visits the root alone and tests nothing; a ray that hits visits
    at least the nodes on the path to the leaf it hits (from the tree's own links) and tests at least
    that triangle; no walk visits more nodes or tests more triangles than the tree has, and an any-hit
    walk that finds something has tested a triangle."""
    v, f = _soup(rng, 400)
    bvh = _bvh(v, f, device, "ploc")
    n = len(f)
    origins = rng.uniform(-1.5, 1.5, (600, 3))
    directions = v[f[rng.integers(0, len(f), 600)]].mean(axis=1) - origins  # each towards a triangle
    origins[:100] = [0.0, 0.0, 20.0]  # straight up from far above: the root's box is never entered
    directions[:100] = [0.0, 0.0, 1.0]
    out = wp.zeros(600, dtype=wp.vec4i, device=device)
    wp.launch(_traversal_work_kernel, 600, inputs=[bvh.view, wp.array(origins.astype(np.float32), dtype=wp.vec3,
                                                                       device=device),
                                                   wp.array(directions.astype(np.float32), dtype=wp.vec3,
                                                            device=device)],
              outputs=[out], device=device)
    work = out.numpy()
    np.testing.assert_array_equal(work[:100], np.tile([1, 0, 1, 0], (100, 1)))
    _, tri, _, _ = intersect(bvh, origins, directions)
    leaf_of = {int(triangle): leaf for leaf, triangle in enumerate(bvh.leaf_triangle.numpy())}
    leaf_slot, internal_slot = bvh.leaf_slot.numpy(), bvh.internal_slot.numpy()
    hits = np.flatnonzero(tri >= 0)
    assert len(hits) > 100
    for i in hits:
        depth, slot = 0, leaf_slot[leaf_of[int(tri[i])]]
        while slot >= 0:  # the hit leaf's ancestors, up to the root
            depth += 1
            slot = internal_slot[slot // 2]
        assert work[i, 0] >= depth and work[i, 1] >= 1
    assert work[:, 0].max() <= n - 1 and work[:, 1].max() <= n and work[:, 2].max() <= n - 1
    assert work[:, 3].max() <= n and np.all(work[hits, 3] >= 1)
    assert work[100:, 0].mean() > 2  # the others do walk the tree


@wp.kernel
def _beam_kernel(bvh: BVHView, beams: wp.array(dtype=Beam), max_nodes: int, out: wp.array(dtype=wp.vec3i)):
    i = wp.tid()
    reached, nodes, below = beam_reaches_leaf(bvh, beams[i], max_nodes)
    out[i] = wp.vec3i(wp.where(reached, 1, 0), nodes, below)


def test_a_beam_reaches_the_tree_wherever_one_of_its_rays_hits_a_triangle(device, rng):
    """lbvh.beam_reaches_leaf, the kept tiles' test, against brute force: a beam (origins in one box,
    directions in another, up to t_max) any of whose sampled rays hits a triangle before t_max reaches a
    leaf, and the node it names holds every such triangle (from the tree's own links); beams far from
    every triangle reach none after the root alone; a walk cut short says it reached, and its node still
    holds what its rays hit."""
    v, f = _soup(rng, 300)
    bvh = _bvh(v, f, device, "ploc")
    n, samples = 300, 48
    centre = rng.uniform(-1.5, 1.5, (n, 3))
    towards = v[f[rng.integers(0, len(f), n)]].mean(axis=1) - centre
    towards /= np.linalg.norm(towards, axis=1, keepdims=True)
    half_o, half_d = rng.uniform(0.0, 0.03, (n, 1)), rng.uniform(0.0, 0.05, (n, 1))
    t_max = np.where(rng.random(n) < 0.3, 1.0e30, rng.uniform(0.2, 3.0, n))
    centre[:40] = [0.0, 0.0, 20.0]  # straight up from far above
    towards[:40] = [0.0, 0.0, 1.0]
    beams = np.zeros(n, dtype=Beam.numpy_dtype())
    for name, mid, half in (("origin", centre, half_o), ("direction", towards, half_d)):
        beams[f"{name}_lower"], beams[f"{name}_upper"] = mid - half, mid + half
    beams["t_max"] = t_max
    out = wp.zeros(n, dtype=wp.vec3i, device=device)
    gpu_beams = wp.array(beams, dtype=Beam, device=device)
    wp.launch(_beam_kernel, n, inputs=[bvh.view, gpu_beams, 1000], outputs=[out], device=device)
    reached, nodes, below = out.numpy().T
    u = rng.random((n, samples, 2, 3))
    origins = (centre - half_o)[:, None] + 2 * half_o[:, None] * u[:, :, 0]
    directions = (towards - half_d)[:, None] + 2 * half_d[:, None] * u[:, :, 1]
    t, tri, _u, _v, _margin = brute_force_closest(v, f, origins.reshape(-1, 3), directions.reshape(-1, 3))
    ray_hits = t.reshape(n, samples) < t_max[:, None]
    hit = np.any(ray_hits, axis=1)
    assert hit.sum() > 50 and reached[hit].all()
    assert not reached[:40].any() and (nodes[:40] == 1).all()
    leaf_of = {int(triangle): leaf for leaf, triangle in enumerate(bvh.leaf_triangle.numpy())}
    leaf_slot, internal_slot = bvh.leaf_slot.numpy(), bvh.internal_slot.numpy()

    def ancestors(triangle: int) -> set[int]:
        found, slot = set(), leaf_slot[leaf_of[triangle]]
        while slot >= 0:
            found.add(int(slot // 2))
            slot = internal_slot[slot // 2]
        return found

    def holds_hits(names: np.ndarray) -> bool:
        hit_triangles = tri.reshape(n, samples)
        return all(int(names[b]) in ancestors(int(hit_triangles[b, s])) for b, s in zip(*np.nonzero(ray_hits)))

    assert holds_hits(below) and (below[hit] > 0).any()  # and it is below the root for some
    wp.launch(_beam_kernel, n, inputs=[bvh.view, gpu_beams, 1], outputs=[out], device=device)
    cut = out.numpy()
    assert cut[nodes > 1, 0].all() and (cut[:, 1] <= 1).all() and holds_hits(cut[:, 2])
