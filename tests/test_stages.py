"""Stage tests of the passes that had none: direct shading, compose (the seam blur), the frame's
counters and the image views. Each output is filled with NaN first (as mujoco_warp's stage tests fill
theirs with inf), so a pixel a stage forgets to write fails, and compared with a numpy reference."""

import numpy as np
import pytest
import warp as wp
from reference import brute_force_closest, warp_tile_lanes

from simbench.render import images
from simbench.render.frame.buffers import SEAM_WORK, FrameBuffers, FrameInputs, kept_light, kept_tiles
from simbench.render.frame.counters import FAILURES, KEPT_LIST, NO_LIST, FrameCounters, counted_buffers
from simbench.render.frame.pixel_list import WARP_TILE_HEIGHT, WARP_TILE_WIDTH
from simbench.render.frame.types import (
    BEHIND,
    NOT_REFLECTIVE,
    NUM_STATUSES,
    OFFSCREEN,
    SSR_HIT,
    SSR_SKY,
    STATIC_KEPT,
    STATUS_NAMES,
    PathWork,
    thread_share,
)
from simbench.render.passes.compose import compose, seam_blur
from simbench.render.passes.direct import shade_direct
from simbench.render.passes.raster import FrameFragments, GBuffer, surface_points
from simbench.render.renderer import HybridRenderer
from simbench.scenario import Overrides, load_scenario
from simbench.scene import build_scene

GBUFFER_FIELDS = ("depth", "normal", "shading_normal", "reflectivity", "object", "triangle")


def _nan(shape, device, dtype=wp.vec3):
    return wp.array(np.full((*shape, 3) if dtype == wp.vec3 else shape, np.nan, np.float32), dtype=dtype,
                    device=device)


def test_direct_shading_is_lambert_with_brute_force_shadow_rays(device):
    """Every drawn pixel: (1 - r) albedo (ambient + sum over lights of radiance cos / d^2, where a
    brute-force ray to the light is unblocked); the background elsewhere. The pass resolves the
    G-buffer as it shades: what it writes equals the rasterizer's own resolve."""
    scenario = load_scenario("bunnies", Overrides(count=3, resolution=(40, 24), seed=2,
                                                  sets=("render.shadow=raytrace",)))
    scene = build_scene(scenario, device)
    renderer = HybridRenderer(scene.render)
    g = renderer.raster.rasterize(renderer.view)
    resolved = {name: getattr(g, name).numpy().copy() for name in GBUFFER_FIELDS}
    n = renderer.width * renderer.height
    for name in GBUFFER_FIELDS:  # every field the pass must write: NaN (ids: -2) first
        getattr(g, name).assign(np.full_like(resolved[name], -2 if name in ("object", "triangle") else np.nan))
    frame = FrameBuffers(renderer.width, renderer.height, device)
    frame.direct = _nan((n,), device)
    frame.direct_work.fill_(wp.vec3i(-1))
    renderer.raster.draw(renderer.view)
    inputs = FrameInputs(g, renderer.view, renderer.geometry, renderer.lighting, light=renderer.inputs.light,
                         tiles=renderer.inputs.tiles)
    shade_direct(inputs, renderer.raster.fragments(), frame)
    drawn = resolved["triangle"] >= 0
    for name in GBUFFER_FIELDS:  # the background's normals mean nothing: neither resolve writes them
        where = drawn if name.endswith("normal") else slice(None)
        np.testing.assert_array_equal(getattr(g, name).numpy()[where], resolved[name][where], err_msg=name)
    got, rays = frame.direct.numpy(), frame.direct_work.numpy()[:, 0]
    drawn = g.triangle.numpy() >= 0
    p = np.where(drawn[:, None], surface_points(renderer.view, g), 0.0).astype(np.float64)  # background: inf
    normal = g.normal.numpy().astype(np.float64)
    shading = g.shading_normal.numpy().astype(np.float64)  # the cosine's; offsets take the geometric one
    albedo = renderer.raster.albedo(renderer.view).astype(np.float64)  # test_raster checks it against the materials
    refl = g.reflectivity.numpy().astype(np.float64)
    points = np.concatenate([t.points.numpy() for t in (scene.render.static, scene.render.dynamic)]).astype(np.float64)
    faces = np.concatenate([scene.render.static.indices.numpy().reshape(-1, 3),
                            scene.render.dynamic.indices.numpy().reshape(-1, 3) + scene.render.static.num_vertices])
    irradiance = np.full((n, 3), scenario.render.ambient)
    for light in scene.render.lights:
        to_light = light.position - p
        dist = np.linalg.norm(to_light, axis=1)
        d = to_light / dist[:, None]
        cos = (shading * d).sum(axis=1)
        lit = drawn & (cos > 0) & ((normal * d).sum(axis=1) > 0)  # and in front of the surface itself
        origin = p + normal * (1e-4 * np.maximum(1.0, np.abs(p).max(axis=1)))[:, None]
        t, *_ = brute_force_closest(points, faces, origin[lit], d[lit], np.inf)
        unblocked = np.zeros(n, bool)
        unblocked[np.nonzero(lit)[0]] = t >= dist[lit] - 1e-3
        assert (lit & ~unblocked).any() and unblocked.any()  # both lit and shadowed pixels are checked
        irradiance += np.where(unblocked[:, None], light.radiance * (cos / dist**2)[:, None], 0.0)
    expected = np.where(drawn[:, None], (1 - refl)[:, None] * albedo * irradiance, scenario.render.background)
    assert not np.isnan(got).any()
    close = np.isclose(got, expected, rtol=1e-4, atol=1e-5).all(axis=1)
    assert close.mean() > 0.99  # the rest: shadow rays grazing a silhouette, decided by rounding
    assert (rays[drawn] >= 0).all() and (rays[drawn] <= len(scene.render.lights)).all()
    assert rays[~drawn].sum() == 0


def _gbuffer(objects: np.ndarray, reflectivity: np.ndarray, device) -> GBuffer:
    g = GBuffer()
    n = objects.size
    g.object = wp.array(objects.reshape(-1).astype(np.int32), dtype=wp.int32, device=device)
    g.reflectivity = wp.array(reflectivity.reshape(-1).astype(np.float32), dtype=wp.float32, device=device)
    g.triangle = wp.array(np.where(objects.reshape(-1) >= 0, 0, -1).astype(np.int32), dtype=wp.int32, device=device)
    for name in ("depth",):
        setattr(g, name, wp.zeros(n, dtype=wp.float32, device=device))
    for name in ("normal", "shading_normal"):
        setattr(g, name, wp.zeros(n, dtype=wp.vec3, device=device))
    return g


def _compose_reference(objects, status, reflection, direct, reflectivity, radius, sigma, color_sigma):
    """final = direct + r x reflection; where an SSR hit and a traced pixel of one object touch (8
    neighbours), the reflection is a bilateral Gaussian over that object's reflective pixels."""
    h, w = objects.shape
    out = np.empty((h, w, 3))
    from_ssr = status == SSR_HIT
    reflective = status != NOT_REFLECTIVE
    for y in range(h):
        for x in range(w):
            if not reflective[y, x]:
                out[y, x] = direct[y, x]
                continue
            same = (objects == objects[y, x]) & reflective
            ys, xs = slice(max(y - 1, 0), y + 2), slice(max(x - 1, 0), x + 2)
            seam = (same[ys, xs] & (from_ssr[ys, xs] != from_ssr[y, x])).any()
            refl = reflection[y, x]
            if seam and radius > 0:
                total, weights = np.zeros(3), 0.0
                for qy in range(max(y - radius, 0), min(y + radius + 1, h)):
                    for qx in range(max(x - radius, 0), min(x + radius + 1, w)):
                        if same[qy, qx]:
                            c = reflection[qy, qx]
                            wgt = np.exp(-((qx - x) ** 2 + (qy - y) ** 2) / (2 * sigma**2)
                                         - ((c - refl) ** 2).sum() / (2 * color_sigma**2))
                            total, weights = total + wgt * c, weights + wgt
                refl = total / weights
            out[y, x] = direct[y, x] + reflectivity[y, x] * refl
    return out


@pytest.mark.parametrize("radius", [0, 2])
def test_compose_blurs_only_across_seams_of_one_object(device, rng, radius):
    from simbench.render.passes.compose import SEAM_COLOR_SIGMA

    h, w = 19, 28  # tiles of 8: whole and clipped
    objects = np.where(np.arange(w)[None, :] < 6, 0, 1).repeat(h, axis=0)
    objects[0, :] = -1
    status = rng.choice([NOT_REFLECTIVE, SSR_HIT, SSR_SKY, OFFSCREEN, BEHIND], size=(h, w))
    status[:, 12:] = SSR_HIT  # tiles of one kind, the seams along their edges included
    status[rng.random((h, w)) < 0.01] = OFFSCREEN
    status[0, :] = NOT_REFLECTIVE
    reflectivity = np.where(status != NOT_REFLECTIVE, rng.uniform(0.2, 0.9, (h, w)), 0.0)
    reflection, direct = rng.uniform(0, 1, (h, w, 3)), rng.uniform(0, 1, (h, w, 3))
    frame = FrameBuffers(w, h, device)
    frame.status = wp.array(status.reshape(-1).astype(np.int32), dtype=wp.int32, device=device)
    frame.reflection = wp.array(reflection.reshape(-1, 3).astype(np.float32), dtype=wp.vec3, device=device)
    frame.direct = frame.image = wp.array(direct.reshape(-1, 3).astype(np.float32), dtype=wp.vec3, device=device)
    compose(FrameInputs(_gbuffer(objects, reflectivity, device), None, None, None), seam_blur(radius, 1.0), frame)
    image = frame.image
    expected = _compose_reference(objects, status, reflection, direct, reflectivity, radius, 1.0, SEAM_COLOR_SIGMA)
    np.testing.assert_allclose(image.numpy().reshape(h, w, 3), expected, rtol=1e-5, atol=1e-6)
    looked = frame.seams.numpy().reshape(h, w)[status != NOT_REFLECTIVE] % SEAM_WORK
    assert (looked == 0).sum() > 100 and (looked == 3).sum() > 10  # tiles of one kind skipped; seams found
    if radius:  # the blur did act somewhere (else this case would test nothing)
        plain = direct + reflectivity[..., None] * reflection
        assert not np.allclose(expected, plain)


def test_frame_counters_equal_numpy_counts(device, rng):
    """The device reduction of every count the passes leave (per pixel, per fallback entry, per
    rasterizer thread and draw slot) against numpy's sums of the same buffers."""
    width, height, listed, threads, lights = 100, 50, 1200, 700, 2
    n, tiles_x = width * height, 13

    def arr(x, dtype=wp.int32):
        return wp.array(np.ascontiguousarray(x).astype(np.int32), dtype=dtype, device=device)

    status = rng.integers(0, NUM_STATUSES, n)
    triangle = rng.integers(-1, 3, (height, width))
    for y in range(1, height):  # runs down the columns, as surfaces give
        same = rng.random(width) < 0.6
        triangle[y, same] = triangle[y - 1, same]
    march = rng.integers(0, 40, (n, 4))
    direct = rng.integers(0, 9, (n, 3))
    seams = rng.integers(0, 5, n) * SEAM_WORK + rng.choice([0, 1, 3], n)
    path = rng.integers(0, 9, (n, 7))
    path[:, 0] = rng.integers(1, 5, n)
    raster = rng.integers(0, 50, (2, threads, 3))
    maps = rng.integers(0, 50, (2 * lights, threads, 3))
    frame = FrameBuffers(width, height, device)
    frame.status, frame.march_work, frame.direct_work = arr(status), arr(march, wp.vec4i), arr(direct, wp.vec3i)
    frame.seams, frame.fallback_work = arr(seams), arr(path, PathWork)
    frame.failures.count = arr(np.array([listed]))
    kept_listed = 900
    frame.kept_pixels.count = arr(np.array([kept_listed]))
    tiles = tiles_x * 7
    raster_dirty, map_dirty = rng.integers(0, 2, (1, 2, tiles)), rng.integers(0, 2, (lights, 2, tiles))
    triangles = arr(triangle.reshape(-1))
    draws = (arr(raster, wp.vec3i), arr(raster_dirty)), (arr(maps, wp.vec3i), arr(map_dirty))
    # the direct light kept per pixel, per light where its lookup reads (shadows.map_taps_tile: -2 none,
    # -1 off the map, else 4 x its first tile + 1 if it reaches right + 2 if down)
    first_tile = rng.integers(0, tiles - tiles_x - 1, (lights, n))
    map_tile = np.where(rng.random((lights, n)) < 0.1, rng.integers(-2, 0, (lights, n)),
                        4 * first_tile + rng.integers(0, 4, (lights, n)))
    light = kept_light(n, lights, arr(map_dirty), tiles_x, device)
    light.map_tile = arr(map_tile)
    none_held = kept_tiles(width, height, 3, lights, device, keeps=False)
    buffers = counted_buffers(frame, triangles, _fragments(None, tiles_x, device), draws, (light, none_held))
    also = wp.array([7, -3], dtype=wp.int32, device=device)
    counters = FrameCounters(device, buffers, lights, also_read=[also])
    reflective = status != NOT_REFLECTIVE
    marched = reflective & (status != STATIC_KEPT)
    for list_traced, refreshed in ((FAILURES, (False, False)), (NO_LIST, (True, True)), (FAILURES, (True, False)),
                                   (NO_LIST, (False, True)), (KEPT_LIST, (False, False))):
        c = counters.read(list_traced, refreshed, bounces=3)
        assert c.also[0].tolist() == [7, -3]  # read back with the counts
        counts = np.bincount(status, minlength=NUM_STATUSES)
        assert (c.ssr_pixels, c.sky_pixels) == (counts[SSR_HIT] + counts[SSR_SKY], counts[SSR_SKY])
        assert c.failures == {name: counts[code] for code, name in STATUS_NAMES.items()}
        assert c.failed == sum(c.failures.values()) and c.reflective_pixels == reflective.sum()
        traced = path[:{FAILURES: listed, KEPT_LIST: kept_listed, NO_LIST: 0}[list_traced]]
        assert c.entries == len(traced)
        assert c.rays_per_bounce == [int((traced[:, 0] > k).sum()) for k in range(3)]
        assert c.closest == tuple(traced[:, :3].sum(0))
        assert c.any == tuple(direct.sum(0) + traced[:, 3:6].sum(0))
        assert c.kept_hit_light == traced[:, 6].sum()
        assert c.march == tuple(march[marched].sum(0))
        composed = reflective & (list_traced != KEPT_LIST)  # the kept list's frame composes as it traces
        assert c.seam_pixels == (seams[composed] % SEAM_WORK == 3).sum()
        assert c.seam_tested == (seams[composed] % 2).sum()
        assert c.seam_tile_reads == (seams[composed] // SEAM_WORK).sum()
        assert c.shaded_pixels == (triangle >= 0).sum()
        assert c.triangle_reads == _triangle_reads(triangle, None, tiles_x)
        assert c.kept_light == 0  # not over a kept layer: every tile is resolved
        assert c.raster == tuple(raster[0].sum(0)) and c.maps == tuple(maps[:lights].sum((0, 1)))
        assert c.refresh == tuple(raster[1].sum(0) * refreshed[0] + maps[lights:].sum((0, 1)) * refreshed[1])
        assert c.dirty_tiles == (raster_dirty.any(axis=1).sum(), map_dirty.any(axis=1).sum())
        # per warp (32 lanes of SSR's tiles; 32 list entries of the fallback's), 32 x its longest thread's
        padded = -(-width // WARP_TILE_WIDTH) * WARP_TILE_WIDTH * -(-height // WARP_TILE_HEIGHT) * WARP_TILE_HEIGHT
        by_lane = np.zeros(padded, dtype=np.int64)
        by_lane[warp_tile_lanes(width, height)] = np.where(marched, march[:, 0], 0)
        assert c.warp_march_passes == 32 * by_lane.reshape(-1, 32).max(axis=1).sum()
        nodes = np.zeros(-(-len(traced) // 32) * 32, dtype=np.int64)
        nodes[:len(traced)] = traced[:, 1]
        assert c.warp_fallback_nodes == 32 * nodes.reshape(-1, 32).max(axis=1).sum()
    # a frame of kept reflections alone: the pixels of tiles that showed their kept image are not shaded, and
    # their list entries not traced (their work not read); the tiles' test is summed
    held_tiles = kept_tiles(width, height, 3, lights, device, keeps=True)
    assert held_tiles.tiles_x == tiles_x and held_tiles.holds.shape[0] == tiles
    tile_held = rng.random(tiles) < 0.4
    tile_work = rng.integers(0, 30, (lights + 3, tiles, 4))
    held_tiles.holds, held_tiles.work = arr(tile_held), arr(tile_work, wp.vec4i)
    frame.kept_pixels.pixels = arr(rng.permutation(n))
    held_frame = FrameCounters(device, counted_buffers(frame, triangles, _fragments(None, tiles_x, device), draws,
                                                       (light, held_tiles)), lights)
    ys, xs = np.divmod(np.arange(n), width)
    pixel_held = tile_held[(ys // 8) * tiles_x + xs // 8]
    entry_held = pixel_held[frame.kept_pixels.pixels.numpy()[:kept_listed]]
    assert 0 < entry_held.sum() < kept_listed
    c = held_frame.read(KEPT_LIST, (False, False), bounces=3)
    assert c.held == (pixel_held.sum(), entry_held.sum()) and c.tile_work == tuple(tile_work.sum((0, 1)))
    assert c.shaded_pixels == ((triangle.reshape(-1) >= 0) & ~pixel_held).sum()
    traced = np.where(entry_held[:, None], 0, path[:kept_listed])
    assert c.entries == kept_listed and c.closest == tuple(traced[:, :3].sum(0))
    assert c.kept_hit_light == traced[:, 6].sum()
    nodes = np.zeros(-(-kept_listed // 32) * 32, dtype=np.int64)
    nodes[:kept_listed] = traced[:, 1]
    assert c.warp_fallback_nodes == 32 * nodes.reshape(-1, 32).max(axis=1).sum()
    c = held_frame.read(FAILURES, (False, False), bounces=3)  # the tiles hold only in a kept-list frame
    assert c.held == (0, 0) and c.tile_work == (0, 0, 0, 0) and c.closest == tuple(path[:listed, :3].sum(0))
    # with shadow maps alone no pass traces a shadow ray, nor writes the direct work: it is not read
    maps_only = FrameCounters(device, counted_buffers(frame, triangles, _fragments(None, tiles_x, device), draws,
                                                      (light, none_held), shadow_rays=False),
                              lights)
    assert maps_only.read(FAILURES, (False, False), bounces=3).any == tuple(path[:listed, 3:6].sum(0))
    # over kept layers only the tiles either frame's dynamic list reached are resolved
    over_kept = FrameCounters(device, counted_buffers(frame, triangles, _fragments(raster_dirty[0], tiles_x, device),
                                                      draws, (light, none_held)), lights)
    resolved = raster_dirty[0].any(axis=0)
    assert 0 < resolved.sum() < tiles
    c = over_kept.read(FAILURES, (False, False), bounces=3)
    assert c.triangle_reads == _triangle_reads(triangle, resolved, tiles_x)
    # a shaded pixel of a tile not resolved keeps its light where no tile its lookups read is drawn into now
    ys, xs = np.divmod(np.arange(n), width)
    in_kept_tile = ~resolved[(ys // 8) * tiles_x + xs // 8]
    drawn_now = np.zeros((lights, n), dtype=bool)
    for light in range(lights):
        for pixel in range(n):
            code = map_tile[light, pixel]
            if code >= 0:
                tile, right, down = code // 4, code % 2, code // 2 % 2
                read = [tile + dy * tiles_x + dx for dy in range(down + 1) for dx in range(right + 1)]
                drawn_now[light, pixel] = any(map_dirty[light, 1, t] for t in read)
    holds = ~np.any((map_tile == -1) | drawn_now, axis=0)
    expected = int(((triangle.reshape(-1) >= 0) & in_kept_tile & holds).sum())
    assert c.kept_light == expected > 0


def _fragments(dirty: np.ndarray | None, tiles_x: int, device) -> FrameFragments:
    """A frame's fragments as the counters see them: over a kept layer (`dirty`: the tiles the dynamic list
    reached last frame and in this one) or not (None)."""
    out = FrameFragments()
    tiles = [np.zeros(0, np.int32)] * 2 if dirty is None else [d.astype(np.int32) for d in dirty]
    out.keys = wp.empty(0, dtype=wp.uint64, device=device)
    out.was_dirty, out.is_dirty = (wp.array(t, dtype=wp.int32, device=device) for t in tiles)
    out.tiles_x = tiles_x
    return out


def _triangle_reads(triangle: np.ndarray, resolved_tiles: np.ndarray | None, tiles_x: int) -> int:
    """Brute force: the shaded pixels of resolved tiles whose triangle is not that of the last shaded pixel
    above them in their 8 x 8 tile's column (the first one always reads)."""
    height, width = triangle.shape
    reads = 0
    for x in range(width):
        for y0 in range(0, height, 8):
            if resolved_tiles is not None and not resolved_tiles[(y0 // 8) * tiles_x + x // 8]:
                continue
            column = [tri for tri in triangle[y0:y0 + 8, x] if tri >= 0]
            reads += sum(1 for k, tri in enumerate(column) if k == 0 or column[k - 1] != tri)
    return reads


def test_ray_distribution_tints_who_made_each_reflection(rng):
    image = rng.uniform(0, 1, (4, 5, 3))
    status = rng.choice([NOT_REFLECTIVE, SSR_HIT, SSR_SKY, OFFSCREEN], size=(4, 5))
    grey = image @ np.array([0.299, 0.587, 0.114])
    out = images.ray_distribution(image, status)
    plain = status == NOT_REFLECTIVE
    np.testing.assert_allclose(out[plain], np.repeat(grey[plain][:, None], 3, axis=1))
    for mask, tint in (((status == SSR_HIT) | (status == SSR_SKY), images.SSR_BLUE),
                       (status == OFFSCREEN, images.RAYTRACED_PINK)):
        np.testing.assert_allclose(out[mask], 0.35 * grey[mask][:, None] + 0.65 * np.asarray(tint))
    ssr_alone = images.ray_distribution(image, status, raytraced=False)
    np.testing.assert_allclose(ssr_alone[status == OFFSCREEN], np.repeat(grey[status == OFFSCREEN][:, None], 3, 1))


def test_views_and_png(tmp_path, rng):
    import imageio.v3 as iio

    depth = np.array([[1.0, 2.0], [3.0, np.inf]])
    view = images.depth_view(depth)
    np.testing.assert_allclose(view[..., 0], [[1.0, 0.5], [0.0, 0.0]])  # near bright, far dark, nothing black
    ids = np.array([[0, 1], [1, -1]])
    colours = images.id_view(ids)
    assert np.array_equal(colours[0, 1], colours[1, 0]) and not np.array_equal(colours[0, 0], colours[0, 1])
    assert (colours[1, 1] == 0).all()
    rgb = rng.uniform(-0.2, 1.2, (3, 4, 3))
    images.write_png(tmp_path / "x.png", rgb)
    np.testing.assert_array_equal(iio.imread(tmp_path / "x.png"), (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8))
    assert not list(tmp_path.glob("*.tmp*"))


@wp.kernel
def _shares_kernel(n: int, threads: int, blocks: int, seen: wp.array(dtype=wp.int32)):
    t = wp.tid()
    share = thread_share(t, n, threads, blocks)
    for k in range(share[0], share[1], share[2]):
        wp.atomic_add(seen, k, 1)


@pytest.mark.parametrize("blocks", [0, 1])
@pytest.mark.parametrize("n, threads", [(0, 16), (5, 16), (100, 16), (4096, 700), (1000, 1)])
def test_threads_shares_cover_a_range_once(device, n, threads, blocks):
    """Strided (GPU) or in blocks (CPU), a grid's threads between them take each element once (the
    counters' reduction and the rasterizer share their work so)."""
    seen = wp.zeros(max(n, 1), dtype=wp.int32, device=device)
    wp.launch(_shares_kernel, threads, inputs=[n, threads, blocks], outputs=[seen], device=device)
    np.testing.assert_array_equal(seen.numpy()[:n], np.ones(n, dtype=np.int32))
