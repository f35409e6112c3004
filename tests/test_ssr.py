"""SSR's acceleration and bookkeeping against plain references: the depth pyramid against numpy
min-pooling, the pyramid-accelerated march against the plain DDA, the failure list against numpy."""

import numpy as np
import pytest
import warp as wp
from reference import warp_tile_lanes

from simbench.render.frame.types import FORCED_FALLBACK, HYBRID, NOT_REFLECTIVE, SSR_HIT, SSR_SKY, pinhole_view
from simbench.render.passes.ssr import PYRAMID_LEVELS, DepthPyramidBuffers, build_depth_pyramid, reference_plane
from simbench.render.renderer import HybridRenderer
from simbench.scenario import Overrides, load_scenario
from simbench.scene import Camera, build_scene

W, H = 160, 90


def _renderer(device, name, count=None):
    return HybridRenderer(build_scene(load_scenario(name, Overrides(resolution=(W, H), count=count)), device).render)


def test_depth_pyramid_is_the_depth_range_of_each_cell(device):
    """Each cell's nearest and farthest depth, and how far its pixels' 1/z rise above the reference
    plane's (through each pixel's centre), against numpy's pooling."""
    rng = np.random.default_rng(3)
    width, height = 150, 70  # not multiples of the cell sizes: edge cells are clipped
    depth = rng.uniform(0.5, 9.0, (height, width)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = np.inf  # background
    depth[:20, :70] = np.inf  # a cell of every level that sees only background
    camera = Camera(np.array([0.0, 2.0, 6.0]), np.array([0.0, 0.5, 0.0]), np.array([0.0, 1.0, 0.0]), 50.0)
    view = pinhole_view(camera, width, height)
    floor = np.array([0.0, 1.0, 0.0, 0.0])  # y = 0
    buffers = DepthPyramidBuffers(width, height, device)
    p = build_depth_pyramid(wp.array(depth.reshape(-1), dtype=wp.float32, device=device), view, wp.vec4(*floor),
                            buffers)
    over_farthest = p.over_farthest.numpy()
    flat = np.stack([p.nearest.numpy(), over_farthest[:, 1], over_farthest[:, 0]], axis=1)  # near, far, over
    x, y = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    w = np.array(view.d0) + x[..., None] * np.array(view.dx) + y[..., None] * np.array(view.dy)
    plane_k = (w @ floor[:3]) / (floor[3] - floor[:3] @ camera.position)
    over = (1.0 / depth - plane_k).astype(np.float32)
    for level in range(1, PYRAMID_LEVELS + 1):
        size = 4**level
        cx, cy = buffers.cells_x[level], buffers.cells_y[level]
        got = flat[buffers.offset[level]: buffers.offset[level] + cx * cy].reshape(cy, cx, 3)
        for k, (values, pool) in enumerate([(depth, np.nanmin), (depth, np.nanmax), (over, np.nanmax)]):
            padded = np.full((cy * size, cx * size), np.nan, np.float32)  # outside the screen: ignored
            padded[:height, :width] = values
            expected = pool(padded.reshape(cy, size, cx, size), axis=(1, 3))
            if k < 2:
                np.testing.assert_array_equal(got[..., k], expected)
            else:  # the plane's 1/z through a pixel, in float32 on the device: to rounding
                np.testing.assert_allclose(got[..., k], expected, rtol=0, atol=1e-5)


def test_reference_plane_is_the_floor(device):
    scene = build_scene(load_scenario("bunnies", Overrides(resolution=(W, H), count=3)), device).render
    n_d = np.array(reference_plane(scene.static.points.numpy(), scene.static.indices.numpy()))
    floor = scene.static.points.numpy()[:, 2].min()  # z is up
    np.testing.assert_allclose(n_d, [0.0, 0.0, 1.0, floor], atol=1e-6)


@pytest.mark.parametrize(("name", "count", "sets"), [
    ("bunnies", 30, ()), ("teapots", 10, ()), ("mirrors", None, ()),
    ("bunnies", 30, ("camera.position=[0.3, -4.0, 0.25]",)),  # grazing the floor: its plane bound at its tightest
])
def test_pyramid_march_equals_the_plain_dda(device, name, count, sets):
    renderer = HybridRenderer(build_scene(load_scenario(name, Overrides(resolution=(W, H), count=count, sets=sets)),
                                          device).render)
    results = []
    for levels in (0, PYRAMID_LEVELS):
        renderer.ssr.pyramid_levels = levels
        renderer.frame.reflection.zero_()
        renderer.render(HYBRID)
        status = renderer.ssr_mask().copy()
        reflection = renderer.frame.reflection.numpy()[status.reshape(-1) == SSR_HIT]
        reflective = status.reshape(-1) != NOT_REFLECTIVE  # the only pixels whose march work is written
        work = renderer.frame.march_work.numpy()[reflective]
        passes = work[:, 0]
        assert np.all(work[:, 3] <= work[:, 2])  # of the cells tested, those the nearest depth decided
        assert (work[:, 3].sum() > 0) == (levels > 0)
        assert renderer.stats().ssr_march_passes == passes.sum()  # the device reduction counts them all
        results.append((status, reflection, passes.sum()))
    (plain_status, plain_colour, plain_passes), (fast_status, fast_colour, fast_passes) = results
    assert (plain_status == SSR_HIT).sum() > 15  # SSR does resolve pixels here
    np.testing.assert_array_equal(fast_status, plain_status)
    np.testing.assert_array_equal(fast_colour, plain_colour)
    assert fast_passes < 0.5 * plain_passes  # the same samples for less work


def test_failure_list_holds_exactly_the_failed_pixels_in_warp_tile_order(device):
    """The fallback's list: every pixel SSR failed on, once, tile by tile (4 x 8 pixels: a GPU warp's
    threads take one tile); the screen's height is not a whole number of tiles."""
    renderer = _renderer(device, "bunnies", 10)
    renderer.render(HYBRID)
    status = renderer.ssr_mask().reshape(-1)
    resolved = (status == SSR_HIT) | (status == SSR_SKY)
    is_failed = (status != NOT_REFLECTIVE) & ~resolved
    assert is_failed.sum() > 100 and H % 4 != 0
    np.testing.assert_array_equal(renderer.frame.failures.flagged_pixels().reshape(-1), is_failed)
    in_lane_order = np.argsort(warp_tile_lanes(W, H))
    failed = in_lane_order[is_failed[in_lane_order]]
    assert renderer.frame.failures.count.numpy()[0] == len(failed)
    np.testing.assert_array_equal(renderer.frame.failures.pixels.numpy()[: len(failed)], failed)
    stats = renderer.stats()
    assert stats.raytraced_pixels == len(failed) and stats.ssr_pixels == resolved.sum()
    assert stats.ssr_sky_pixels == (status == SSR_SKY).sum() > 100


def test_no_kernel_module_generates_adjoints():
    """Adjoint code would only slow compiles (a renderer module took 90 s instead of 6 s for sm_90):
    each module sets it off itself, since Warp fixes a module's options when it is imported."""
    import importlib
    import pkgutil

    import simbench

    modules = [m.name for m in pkgutil.walk_packages(simbench.__path__, "simbench.") if m.name != "simbench.__main__"]
    with_kernels = 0
    for name in modules:
        module = importlib.import_module(name)
        if any(isinstance(v, wp.Kernel) for v in vars(module).values()):
            with_kernels += 1
            assert wp.get_module(name).options["enable_backward"] is False, name
    assert with_kernels >= 8


def _ssr_and_traced(device, *sets):
    """Where SSR resolved a pixel: its reflection, and the ray tracer's for the same pixel (every
    reflective pixel forced through it)."""
    scenario = load_scenario("teapots", Overrides(resolution=(W, H), count=30, sets=sets))
    renderer = HybridRenderer(build_scene(scenario, device).render)
    renderer.render(HYBRID)
    resolved = renderer.ssr_mask().reshape(-1) == SSR_HIT
    ssr = renderer.frame.reflection.numpy()[resolved].copy()
    renderer.render(FORCED_FALLBACK)
    assert resolved.sum() > 50
    return ssr, renderer.frame.reflection.numpy()[resolved]


def test_ssr_hits_shaded_where_they_hit_are_what_the_fallback_traces(device):
    """render.ssr.shade_hits (the default): an SSR hit is shaded at its point, as the fallback shades
    its hit, so the two agree to rounding where SSR found the hit the ray tracer finds (on all but a
    few pixels, where a nearer surface hides from screen space)."""
    ssr, traced = _ssr_and_traced(device)
    assert (np.abs(ssr - traced).max(axis=1) < 1e-3).mean() >= 0.95


def test_ssr_colours_are_what_the_fallback_traces_for_the_same_pixels(device):
    """The paper's SSR (shade_hits off): validation keeps only hits the ray really makes, so the colour
    of the pixel the hit lands in is what the ray tracer sees there, within 0.05, on most. Flat shading:
    smooth shading varies within a pixel (by more than 0.05 at this resolution) where flat does not."""
    ssr, traced = _ssr_and_traced(device, "render.smooth_normals=false", "render.ssr.shade_hits=false")
    assert (np.abs(ssr - traced).max(axis=1) < 0.05).mean() >= 0.85


def test_scene_bounds_hold_every_vertex_as_the_dynamic_list_moves(device):
    renderer = _renderer(device, "bunnies", 10)
    accel, dynamic = renderer.accel, renderer.scene.dynamic
    rng = np.random.default_rng(5)
    moved = dynamic.points.numpy() + rng.normal(0.0, 2.0, (dynamic.num_vertices, 3)).astype(np.float32)
    dynamic.points.assign(wp.array(moved, dtype=wp.vec3, device=device))
    accel.update()
    every = np.concatenate([renderer.scene.static.points.numpy(), moved])
    lo, hi = renderer.geometry.bounds.numpy()
    margin = 1e-3 * max(1.0, np.abs(every).max())  # the rounding margin round the exact box
    np.testing.assert_allclose(lo, every.min(0) - margin, rtol=0, atol=1e-5)
    np.testing.assert_allclose(hi, every.max(0) + margin, rtol=0, atol=1e-5)


@pytest.mark.parametrize(("name", "count", "found"),
                         [("bunnies", 10, 0.5), ("teapots", 10, 0.5), ("mirrors", None, 0.05)])
def test_sky_pixels_are_those_whose_traced_reflection_misses_everything(device, name, count, found):
    """SSR_SKY claims the reflected ray leaves the scene without hitting anything; the ray tracer,
    tracing the same ray through every triangle, is the reference. (In `mirrors` most rays that miss
    come back towards the camera and leave the screen first: SSR cannot vouch for those.)"""
    renderer = _renderer(device, name, count)
    renderer.render(HYBRID)
    status = renderer.ssr_mask().reshape(-1).copy()
    sky_colour = renderer.frame.reflection.numpy()[status == SSR_SKY]
    renderer.render(FORCED_FALLBACK)
    traced = renderer.frame.reflection.numpy()
    background = np.array(renderer.scene.config.background, np.float32)
    traced_misses = np.all(np.abs(traced - background) < 1e-6, axis=1)
    sky = status == SSR_SKY
    assert sky.sum() > 50
    np.testing.assert_array_equal(sky_colour, np.broadcast_to(background, sky_colour.shape))
    assert traced_misses[sky].mean() > 0.99  # sub-pixel grazes, which SSR's depth samples cannot see, aside
    assert sky.sum() > found * traced_misses[status != NOT_REFLECTIVE].sum()

    renderer.ssr.resolve_sky = 0  # the paper's SSR: those pixels go to the ray tracer
    renderer.render(HYBRID)
    assert not np.any(renderer.ssr_mask() == SSR_SKY)


def _warp_cost(per_thread: np.ndarray) -> int:
    """32 x the largest value of each run of 32 threads: what a GPU warp stepping together pays."""
    padded = np.zeros(-(-len(per_thread) // 32) * 32, dtype=np.int64)
    padded[: len(per_thread)] = per_thread
    return 32 * int(padded.reshape(-1, 32).max(axis=1).sum())


def test_warp_tiles_leave_warps_less_idle_than_rows(device):
    """The same marches and traversals, their warps' cost (counters.py: 32 x each warp's longest thread)
    in warp tiles against the threads taking the pixels row by row, computed here from the per-pixel work."""
    renderer = _renderer(device, "bunnies", 10)
    renderer.render(HYBRID)
    work = renderer.stats().work
    status = renderer.ssr_mask().reshape(-1)
    passes = np.where(status != NOT_REFLECTIVE, renderer.frame.march_work.numpy()[:, 0], 0)
    lanes = np.zeros(renderer.frame.failures.flags.shape[0], dtype=np.int64)
    lanes[warp_tile_lanes(W, H)] = passes
    assert work["ssr"]["warp_loop_passes"] == _warp_cost(lanes) < 0.9 * _warp_cost(passes)
    count = int(renderer.frame.failures.count.numpy()[0])
    listed = renderer.frame.failures.pixels.numpy()[:count]
    nodes = renderer.frame.fallback_work.numpy()[:count, 1]
    in_rows = nodes[np.argsort(listed)]
    assert work["raytrace"]["warp_nodes"] == _warp_cost(nodes) < 0.9 * _warp_cost(in_rows)
    assert nodes.sum() == work["raytrace"]["nodes"]  # the same traversals either way
