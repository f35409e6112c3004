import numpy as np
import pytest
import warp as wp
from reference import brute_force_closest, brute_force_coverage

from simbench.render.frame.types import pinhole_view, threads_take_blocks
from simbench.render.passes import raster
from simbench.render.passes.raster import NEAR, TILE, Rasterizer, surface_points
from simbench.render.passes.shadows import caster_bounds, light_camera, static_casters
from simbench.scenario import Overrides, load_scenario
from simbench.scene import Camera, Light, build_scene

W, H = 160, 90


def _pixel_rays(camera: Camera, width: int, height: int):
    right, up, forward = camera.basis()
    tan_half = np.tan(np.radians(camera.fov_deg) / 2)
    xs = (np.arange(width) + 0.5) / width * 2 - 1
    ys = 1 - (np.arange(height) + 0.5) / height * 2
    xx, yy = np.meshgrid(xs, ys)
    d = forward + xx[..., None] * right * tan_half * width / height + yy[..., None] * up * tan_half
    return np.broadcast_to(camera.position, (width * height, 3)), d.reshape(-1, 3)


def _brute_force_pixels(scene, camera: Camera | None = None, width: int = W, height: int = H):
    """Each pixel's ray (origin, direction) from `camera` (the scene's), its nearest hit over every
    triangle of both lists (distance, triangle, -1: none), and whether it is clear of ties and edges
    (margin over 1e-4)."""
    lists = (scene.render.static, scene.render.dynamic)
    vertices = np.concatenate([t.points.numpy() for t in lists]).astype(np.float64)
    faces = np.concatenate([scene.render.static.indices.numpy().reshape(-1, 3),
                            scene.render.dynamic.indices.numpy().reshape(-1, 3) + scene.render.static.num_vertices])
    o, d = _pixel_rays(camera or scene.render.camera, width, height)
    t, tri, _, _, margin = brute_force_closest(vertices, faces, o.astype(np.float32).astype(np.float64),
                                               d.astype(np.float32).astype(np.float64))
    return o, d, t, tri, margin > 1e-4


_TRUTH: dict = {}


def _scene_and_truth(name: str, device):
    """The scenario's scene at W x H and its camera's brute-force pixels, cast once for every test."""
    key = (name, device.alias)
    if key not in _TRUTH:
        scene = build_scene(load_scenario(name, Overrides(resolution=(W, H))), device)
        _TRUTH[key] = scene, _brute_force_pixels(scene)
    return _TRUTH[key]


def _render(scene, width=W, height=H):
    r = Rasterizer((width, height), scene.render.static, scene.render.dynamic, scene.render.materials)
    return r, r.rasterize(pinhole_view(scene.render.camera, width, height))


@pytest.mark.parametrize("name", ["bunnies", "teapots", "mirrors"])
def test_visibility_equals_brute_force_ray_casting(device, name):
    scene, (o, d, t, tri, clear) = _scene_and_truth(name, device)
    r, g = _render(scene)
    assert clear.mean() > 0.97
    got = g.triangle.numpy()
    same = (got == tri) | np.isclose(g.depth.numpy(), t, rtol=1e-5)  # equal-depth ties may go either way
    assert np.all(same[clear])
    hit = clear & (tri >= 0)
    assert np.allclose(g.depth.numpy()[hit], t[hit], rtol=2e-5)
    assert np.all(np.isinf(g.depth.numpy()[clear & (tri < 0)]))
    # every drawn pixel: normal faces the camera; position lies on the pixel's ray at its depth
    drawn = got >= 0
    n = g.normal.numpy()[drawn]
    assert np.all(np.einsum("ij,ij->i", n, d[drawn]) < 0)
    assert np.allclose(np.linalg.norm(n, axis=1), 1, atol=1e-5)
    p = surface_points(pinhole_view(scene.render.camera, W, H), g)[drawn]
    assert np.allclose(p, o[drawn] + g.depth.numpy()[drawn, None] * d[drawn], atol=1e-4)
    # ids agree with the triangle's lists
    lists = (scene.render.static, scene.render.dynamic)
    tri_obj = np.concatenate([t.triangle_object.numpy() for t in lists])
    tri_mat = np.concatenate([t.triangle_material.numpy() for t in lists])
    assert np.array_equal(g.object.numpy()[drawn], tri_obj[got[drawn]])
    materials, mat = scene.render.materials, tri_mat[got[drawn]]
    plain = materials.checker_size.numpy()[mat] <= 0  # a checker's albedo varies (the next test)
    albedo = r.albedo(pinhole_view(scene.render.camera, W, H))
    assert np.array_equal(albedo[drawn][plain], materials.albedo.numpy()[mat][plain])
    assert not albedo[~drawn].any()
    assert np.array_equal(g.reflectivity.numpy()[drawn], materials.reflectivity.numpy()[mat])


@pytest.mark.parametrize("name", ["bunnies", "mirrors"])
def test_depth_only_map_equals_brute_force_ray_casting_frame_after_frame(device, name):
    scene, (_, _, t, tri, clear) = _scene_and_truth(name, device)
    r = Rasterizer((W, H), scene.render.static, scene.render.dynamic, scene.render.materials, depth_only=True)
    depth_bits = wp.zeros(W * H, dtype=wp.uint32, device=device)
    for _ in range(2):  # the second draw must not keep the first one's depths: the map is cleared first
        r.rasterize_depth(pinhole_view(scene.render.camera, W, H), depth_bits)
        depth = depth_bits.numpy().view(np.float32)
        hit = clear & (tri >= 0)
        assert hit.mean() > 0.2
        assert np.allclose(depth[hit], t[hit], rtol=2e-5)
        assert np.all(np.isinf(depth[clear & (tri < 0)]))
        depth_bits.fill_(0)  # a stale map nearer than everything


def test_a_directional_lights_map_from_far_away_equals_brute_force_ray_casting(device):
    """A directional light's map looks from far back (shadows.DIRECTIONAL_EYE_RADII scene radii)
    through a narrow frustum: the edge functions must keep the triangles' shape at that distance."""
    scene, _ = _scene_and_truth("bunnies", device)
    direction = np.array([-0.3, 0.5, -1.0]) / np.linalg.norm([-0.3, 0.5, -1.0])
    light = Light("directional", np.zeros(3), direction, np.ones(3))
    camera = light_camera(light, *caster_bounds(scene.render, static_casters(scene.render)))
    assert np.linalg.norm(camera.position) > 100  # the map's eye is hundreds of metres away
    size = 128
    _, _, t, tri, clear = _brute_force_pixels(scene, camera, size, size)
    r = Rasterizer((size, size), scene.render.static, scene.render.dynamic, scene.render.materials, depth_only=True)
    depth_bits = wp.zeros(size * size, dtype=wp.uint32, device=device)
    r.rasterize_depth(pinhole_view(camera, size, size), depth_bits)
    depth = depth_bits.numpy().view(np.float32)
    hit = clear & (tri >= 0)
    assert hit.mean() > 0.5
    np.testing.assert_allclose(depth[hit], t[hit], rtol=0, atol=1e-3)  # a millimetre, hundreds of metres away


def test_checker_albedo_follows_world_position(device):
    scene = build_scene(load_scenario("bunnies", Overrides(resolution=(W, H), count=0)), device)
    r, g = _render(scene)
    tri_mat = np.concatenate([t.triangle_material.numpy() for t in (scene.render.static, scene.render.dynamic)])
    tri = g.triangle.numpy()
    floor = np.nonzero((tri >= 0) & (tri_mat[tri] == scene.render.materials.names.index("floor")))[0]
    cfg = scene.scenario.materials["floor"]
    p = surface_points(pinhole_view(scene.render.camera, W, H), g)[floor]
    even = (np.floor(p[:, 0] / cfg.checker_size) + np.floor(p[:, 1] / cfg.checker_size)) % 2 == 0
    expected = np.where(even[:, None], cfg.albedo, cfg.checker_albedo)
    # pixels a hair from a checker line may round either way
    frac = np.abs(np.stack([p[:, 0], p[:, 1]], 1) / cfg.checker_size - np.round(np.stack([p[:, 0], p[:, 1]], 1)
                                                                              / cfg.checker_size))
    away = frac.min(axis=1) > 1e-3
    assert away.mean() > 0.95
    albedo = r.albedo(pinhole_view(scene.render.camera, W, H))[floor]
    assert np.allclose(albedo[away], expected[away], atol=1e-6)
    assert len(set(map(tuple, np.round(albedo, 4)))) == 2


def test_shared_edges_leave_no_holes_and_frames_repeat(device):
    """A floor seen from straight above fills the screen; its diagonal passes through pixel centres."""
    from simbench.scene import triangle_list

    def as_list(v, f):
        return triangle_list(v, f, np.zeros(len(f)), np.zeros(len(f)), device)

    # A fan of 16 triangles around the screen centre, which is a pixel corner (shared vertex).
    ang = np.linspace(0, 2 * np.pi, 17)[:-1]
    rim = np.stack([4 * np.cos(ang), 4 * np.sin(ang), np.zeros(16)], 1)
    v = np.concatenate([[[0.0, 0.0, 0.0]], rim])
    f = np.array([[0, 1 + i, 1 + (i + 1) % 16] for i in range(16)])
    static = as_list(v, f)
    empty = as_list(np.zeros((0, 3)), np.zeros((0, 3), np.int32))
    scene = build_scene(load_scenario("bunnies", Overrides(count=0)), device)
    camera = Camera(np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), 60.0)
    r = Rasterizer((64, 64), static, empty, scene.render.materials)
    g = r.rasterize(pinhole_view(camera, 64, 64))
    first = g.triangle.numpy().copy()
    assert np.all(first >= 0)  # the fan covers the whole view: no pixel falls between two triangles
    assert len(np.unique(first)) == 16
    again = r.rasterize(pinhole_view(camera, 64, 64)).triangle.numpy()
    assert np.array_equal(first, again)


def test_triangles_crossing_the_eye_plane_get_only_the_tiles_of_their_front_part(device):
    """A triangle reaching behind the camera is boxed by its part in front of the near plane: beside
    the view it gets no tiles; below the view (a floor under the camera) it gets fewer than the
    screen's, and still covers exactly what brute-force ray casting sees."""
    from simbench.scene import triangle_list

    v = np.array([[5.0, -1.0, 0.0], [5.0, 1.0, 0.2], [6.0, 1.0, -0.2],  # beside the view, across the eye plane
                  [-3.0, -1.0, -0.5], [3.0, -1.0, -0.5], [0.0, 4.0, -0.5]])  # a floor under the camera
    f = np.array([[0, 1, 2], [3, 4, 5]])
    static = triangle_list(v, f, np.zeros(2), np.zeros(2), device)
    empty = triangle_list(np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros(0), np.zeros(0), device)
    scene = build_scene(load_scenario("bunnies", Overrides(count=0)), device)
    camera = Camera(np.zeros(3), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]), 60.0)
    r = Rasterizer((W, H), static, empty, scene.render.materials)
    g = r.rasterize(pinhole_view(camera, W, H))
    boxes, items = r._scratch.tile_box.numpy(), r._scratch.unit_count.numpy()
    tiles = np.where(items > 0, (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]), 0)
    assert tiles[0] == 0
    assert 0 < tiles[1] < 0.75 * r.tiles_x * r.tiles_y
    o, d = _pixel_rays(camera, W, H)
    _t, tri, _, _, margin = brute_force_closest(v, f, o.astype(np.float32).astype(np.float64),
                                               d.astype(np.float32).astype(np.float64))
    clear = margin > 1e-4
    assert (tri[clear] == 1).sum() > 0.2 * W * H
    np.testing.assert_array_equal(g.triangle.numpy()[clear], tri[clear])


def test_the_draws_counts_bound_brute_force_coverage(device):
    """The rasterizer's counts against every (triangle, pixel) pair: the fragments written are the pairs
    whose pixel ray passes inside the triangle in front of the near plane (those grazing an edge may go
    either way), every pixel tested is a pixel of an item, and the items are (triangle, tile) pairs: all
    those holding a written fragment, and only tiles the triangle's projected box reaches, a pixel
    wider each side."""
    w, h = 64, 36
    scene = build_scene(load_scenario("bunnies", Overrides(count=2, resolution=(w, h))), device)
    lists = (scene.render.static, scene.render.dynamic)
    vertices = np.concatenate([t.points.numpy() for t in lists]).astype(np.float64)
    faces = np.concatenate([scene.render.static.indices.numpy().reshape(-1, 3),
                            scene.render.dynamic.indices.numpy().reshape(-1, 3) + scene.render.static.num_vertices])
    camera = scene.render.camera
    r = Rasterizer((w, h), *lists, scene.render.materials)
    r.rasterize(pinhole_view(camera, w, h))
    tiles, tested, written = r.work.numpy()[0].sum(0)
    o, d = _pixel_rays(camera, w, h)
    t, margin = brute_force_coverage(vertices, faces, o[0], d.astype(np.float32))
    ahead = t > NEAR  # d's component along the view axis is 1: t is the view depth
    inside, grazing = ahead & (margin > 1e-6), ahead & (np.abs(margin) <= 1e-6)
    assert inside.sum() <= written <= inside.sum() + grazing.sum() and written <= tested
    assert written > inside.any(axis=1).sum()  # some pixels see several layers: bunnies over the floor
    pixel_tile = (np.arange(h)[:, None] // TILE * r.tiles_x + np.arange(w)[None] // TILE).reshape(-1)
    pixel, triangle = np.nonzero(inside)
    assert tiles >= len(np.unique(pixel_tile[pixel] * len(faces) + triangle))
    right, up, forward = camera.basis()
    rel = vertices[faces] - camera.position  # triangles x corners x 3
    z = rel @ forward
    tan_half = np.tan(np.radians(camera.fov_deg) / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = ((rel @ right) / z / (tan_half * w / h) + 1) / 2 * w
        y = (1 - (rel @ up) / z / tan_half) / 2 * h
    in_front = (z > NEAR).all(axis=1)
    x0, x1 = np.floor(x.min(1)) - 1, np.floor(x.max(1)) + 1
    y0, y1 = np.floor(y.min(1)) - 1, np.floor(y.max(1)) + 1
    columns = np.clip(x1 // TILE, -1, r.tiles_x - 1) - np.clip(x0 // TILE, 0, r.tiles_x) + 1
    rows = np.clip(y1 // TILE, -1, r.tiles_y - 1) - np.clip(y0 // TILE, 0, r.tiles_y) + 1
    boxed = np.where(in_front, np.maximum(columns, 0) * np.maximum(rows, 0), 0)
    crossing = (z > NEAR).any(axis=1) & ~in_front  # boxed by their part in front: at most the screen
    assert tiles <= boxed.sum() + crossing.sum() * r.tiles_x * r.tiles_y


def test_threads_in_blocks_draw_what_strided_threads_draw(device, monkeypatch):
    """The CPU's rasterizer threads take blocks of consecutive units of work, a GPU's stride over them:
    the same fragments and the same counts either way (the strided kernel run here on this device), with
    both small triangles (a unit a tile) and large ones (a unit a tile row) drawn."""
    w, h = 64, 36
    scene = build_scene(load_scenario("bunnies", Overrides(count=3, resolution=(w, h))), device)
    view = pinhole_view(scene.render.camera, w, h)
    drawn, kernels = {}, dict(raster._FRAGMENT_KERNELS)
    for in_blocks in (True, False):
        monkeypatch.setitem(raster._FRAGMENT_KERNELS, threads_take_blocks(device), kernels[in_blocks])
        r = Rasterizer((w, h), scene.render.static, scene.render.dynamic, scene.render.materials)
        r.draw(view)
        drawn[in_blocks] = r.fragments().keys.numpy(), r.work.numpy()[0].sum(0)
        units = r._scratch.unit_count.numpy()
        assert (units >= raster.SPLIT_TILES * raster.TILE).any() and ((units > 0) & (units < raster.SPLIT_TILES)).any()
    np.testing.assert_array_equal(drawn[True][0], drawn[False][0])
    np.testing.assert_array_equal(drawn[True][1], drawn[False][1])
    assert (drawn[True][0] != raster.EMPTY_FRAGMENT).sum() > 0.5 * w * h


def test_a_draw_of_few_units_spreads_their_rows_and_draws_the_same(device, monkeypatch):
    """A draw whose units are so few that a row of each would not fill the strided kernel's threads
    shares each tile's rows among threads of their own: the same fragments and counts as whole tiles
    in blocks, and as brute-force ray casting sees."""
    from simbench.scene import triangle_list

    v = np.array([[-0.3, 4.0, -0.2], [0.3, 4.0, -0.2], [0.0, 4.0, 0.3],  # two small triangles facing the camera
                  [0.5, 5.0, 0.1], [0.9, 5.0, 0.1], [0.7, 5.0, 0.5]])
    f = np.array([[0, 1, 2], [3, 4, 5]])
    static = triangle_list(v, f, np.zeros(2), np.zeros(2), device)
    empty = triangle_list(np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros(0), np.zeros(0), device)
    materials = build_scene(load_scenario("bunnies", Overrides(count=0)), device).render.materials
    camera = Camera(np.zeros(3), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]), 60.0)
    w, h = 64, 36
    view = pinhole_view(camera, w, h)
    drawn, kernels = {}, dict(raster._FRAGMENT_KERNELS)
    for in_blocks in (True, False):
        monkeypatch.setitem(raster._FRAGMENT_KERNELS, threads_take_blocks(device), kernels[in_blocks])
        r = Rasterizer((w, h), static, empty, materials)
        r.draw(view)
        drawn[in_blocks] = r.fragments().keys.numpy(), r.work.numpy()[0].sum(0)
        units = r._scratch.unit_count.numpy()[:2]
        threads_testing = (r.work.numpy()[0][:, 1] > 0).sum()
    assert units.sum() > 1 and units.sum() * TILE <= r.work.shape[1]  # few: the strided threads spread them,
    assert threads_testing > units.sum()  # more threads testing pixels than there are units
    np.testing.assert_array_equal(drawn[True][0], drawn[False][0])
    np.testing.assert_array_equal(drawn[True][1], drawn[False][1])
    o, d = _pixel_rays(camera, w, h)
    _t, tri, _, _, margin = brute_force_closest(v, f, o.astype(np.float32).astype(np.float64),
                                               d.astype(np.float32).astype(np.float64))
    keys = drawn[False][0]
    drawn_tri = np.where(keys != raster.EMPTY_FRAGMENT, (keys & 0xFFFFFFFF).astype(np.int64), -1)
    clear = margin > 1e-4
    assert (tri[clear] >= 0).sum() > 10
    np.testing.assert_array_equal(drawn_tri[clear], tri[clear])
