import copy

import numpy as np
import pytest
from reference import brute_force_closest

from simbench import metrics
from simbench.render.frame.types import (
    FORCED_FALLBACK,
    HYBRID,
    NOT_REFLECTIVE,
    OFFSCREEN,
    SSR_HIT,
    SSR_ONLY,
    SSR_SKY,
    STATUS_NAMES,
)
from simbench.render.passes.raster import surface_points
from simbench.render.renderer import HybridRenderer
from simbench.scenario import Overrides, load_scenario, scenario_from_dict
from simbench.scene import build_scene
from simbench.simulation import Simulation

W, H = 160, 90

BASE = {
    "name": "test",
    "camera": {"position": [0.0, -3.0, 1.5], "target": [0.0, 0.0, 0.3], "fov": 50.0},
    "lights": [{"kind": "directional", "direction": [0.3, 0.4, -1.0], "intensity": 1.0}],
    "materials": {
        "mirror": {"albedo": [1.0, 1.0, 1.0], "reflectivity": 1.0},
        "matte": {"albedo": [0.6, 0.6, 0.6]},
        "red": {"albedo": [0.9, 0.1, 0.1]},
    },
    "static": [],
    "dynamic": {"kind": "bunny", "count": 0, "material": "matte"},
    "render": {"resolution": [W, H], "max_bounces": 1, "shadow": "raytrace", "ambient": 0.2,
               "background": [0.2, 0.4, 0.9]},
}


def _scene(device, static, camera=None, **render):
    raw = copy.deepcopy(BASE)
    raw["static"] = static
    if camera:
        raw["camera"] = camera
    raw["render"].update(render)
    return build_scene(scenario_from_dict(raw, "test.toml"), device)


def _primary_rays(renderer):
    right, up, forward = renderer.scene.camera.basis()
    cam = renderer.scene.camera
    tan_half = np.tan(np.radians(cam.fov_deg) / 2)
    xs = (np.arange(renderer.width) + 0.5) / renderer.width * 2 - 1
    ys = 1 - (np.arange(renderer.height) + 0.5) / renderer.height * 2
    xx, yy = np.meshgrid(xs, ys)
    d = forward + xx[..., None] * right * tan_half * renderer.width / renderer.height + yy[..., None] * up * tan_half
    d = d.reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _reflected_hits(renderer, pixels):
    """Brute force: which static object each pixel's mirror ray hits (G-buffer point and normal)."""
    g = renderer.gbuffer
    d = _primary_rays(renderer)[pixels]
    n = g.normal.numpy()[pixels]
    p = surface_points(renderer.view, g)[pixels]
    r = d - 2 * np.einsum("ij,ij->i", d, n)[:, None] * n
    static = renderer.scene.static
    v = static.points.numpy().astype(np.float64)
    f = static.indices.numpy().reshape(-1, 3)
    _, tri, _, _, margin = brute_force_closest(v, f, p + 1e-3 * n, r)
    obj = np.where(tri >= 0, static.triangle_object.numpy()[np.maximum(tri, 0)], -1)
    return obj, margin


def _is_red(rgb):
    return (rgb[:, 0] > 0.1) & (rgb[:, 0] > 2 * rgb[:, 1]) & (rgb[:, 0] > 2 * rgb[:, 2])  # lit or in shadow


def test_floor_mirror_places_the_reflection_where_geometry_says(device):
    scene = _scene(device, [
        {"kind": "floor", "material": "mirror", "size": [8.0, 8.0]},
        {"kind": "sphere", "material": "red", "position": [0.0, 0.3, 0.6], "radius": 0.35},
    ])
    renderer = HybridRenderer(scene.render)
    renderer.render(HYBRID)
    floor = np.nonzero(renderer.gbuffer.object.numpy() == 0)[0]
    expected, margin = _reflected_hits(renderer, floor)
    clear = margin > 1e-3
    red = _is_red(renderer.frame.reflection.numpy()[floor])
    assert (expected == 1).sum() > 200  # the sphere's mirror image covers a good patch of floor
    assert np.mean((red == (expected == 1))[clear]) > 0.99


def test_object_behind_the_camera_shows_only_through_the_fallback(device):
    camera = {"position": [0.0, 0.0, 1.0], "target": [0.0, 2.0, 1.0], "fov": 60.0}
    scene = _scene(device, [
        {"kind": "floor", "material": "matte", "size": [10.0, 10.0]},
        {"kind": "wall", "material": "mirror", "position": [0.0, 2.0, 0.0], "size": [6.0, 3.0]},
        {"kind": "sphere", "material": "red", "position": [0.0, -1.5, 1.0], "radius": 0.5},
    ], camera=camera)
    renderer = HybridRenderer(scene.render)
    renderer.render(HYBRID)
    mirror = np.nonzero(renderer.gbuffer.object.numpy() == 1)[0]
    expected, margin = _reflected_hits(renderer, mirror)
    sees_sphere = mirror[(expected == 2) & (margin > 1e-3)]
    assert len(sees_sphere) > 100
    status = renderer.status.numpy()
    assert np.all(status[sees_sphere] != SSR_HIT)  # SSR cannot know what is off screen
    assert np.mean(status[sees_sphere] == OFFSCREEN) > 0.9  # and says why
    assert np.all(_is_red(renderer.frame.reflection.numpy()[sees_sphere]))  # the fallback finds it
    renderer.render(SSR_ONLY)
    assert not np.any(_is_red(renderer.frame.reflection.numpy()[sees_sphere]))


def test_occluded_object_shows_only_through_the_fallback(device):
    """A red sphere under an opaque roof, invisible to the camera, seen in a floor mirror."""
    camera = {"position": [0.0, -2.5, 3.0], "target": [0.0, 0.0, 0.0], "fov": 60.0}
    scene = _scene(device, [
        {"kind": "floor", "material": "mirror", "size": [10.0, 10.0]},
        {"kind": "floor", "material": "matte", "position": [0.0, 0.0, 1.2], "size": [1.6, 1.6]},
        {"kind": "sphere", "material": "red", "position": [0.0, 0.0, 0.8], "radius": 0.25},
    ], camera=camera)
    renderer = HybridRenderer(scene.render)
    renderer.render(HYBRID)
    objects = renderer.gbuffer.object.numpy()
    assert not np.any(objects == 2)  # the camera does not see the sphere itself
    mirror = np.nonzero(objects == 0)[0]
    expected, margin = _reflected_hits(renderer, mirror)
    sees_sphere = mirror[(expected == 2) & (margin > 1e-3)]
    assert len(sees_sphere) > 50
    status = renderer.status.numpy()
    assert np.all((status[sees_sphere] != SSR_HIT) & (status[sees_sphere] != NOT_REFLECTIVE))
    assert np.all(_is_red(renderer.frame.reflection.numpy()[sees_sphere]))


@pytest.mark.parametrize("name", ["bunnies", "mirrors", "reflective_bunnies"])
def test_all_pixels_through_the_fallback_equal_the_reference(device, name):
    scene = build_scene(load_scenario(name, Overrides(resolution=(W, H), sets=("render.shadow=raytrace",))), device)
    renderer = HybridRenderer(scene.render)
    forced = renderer.to_numpy(renderer.render(FORCED_FALLBACK))
    stats = renderer.stats()
    assert stats.ssr_pixels == 0 and stats.raytraced_pixels > 0
    reference = renderer.to_numpy(renderer.render_reference())
    # Equal but where rasterization and the primary ray split an edge tie between two triangles
    # (the same point, a different facet normal: it shows after a few mirror bounces).
    differs = np.abs(forced - reference).max(axis=2) > 2e-3
    assert differs.mean() < 0.002


@pytest.mark.parametrize("name", ["bunnies", "teapots", "mirrors"])
def test_hybrid_is_close_to_the_reference_and_better_than_ssr_alone(device, name):
    scene = build_scene(load_scenario(name, Overrides(resolution=(W, H))), device)
    renderer = HybridRenderer(scene.render)
    hybrid = renderer.to_numpy(renderer.render(HYBRID))
    stats = renderer.stats()
    ssr_only = renderer.to_numpy(renderer.render(SSR_ONLY))
    reference = renderer.to_numpy(renderer.render_reference())
    assert metrics.ssim(hybrid, reference) >= 0.98
    assert metrics.ssim(ssr_only, reference) < metrics.ssim(hybrid, reference)
    assert metrics.rmse(ssr_only, reference) > metrics.rmse(hybrid, reference)
    # every reflective pixel got its reflection from one of the two
    reflective = renderer.gbuffer.reflectivity.numpy() > 0
    assert stats.ssr_pixels + stats.raytraced_pixels == reflective.sum()
    assert stats.rays_per_bounce[0] == stats.raytraced_pixels
    assert sum(stats.failures.values()) == stats.raytraced_pixels


def test_metrics_are_scikit_images():
    from skimage.metrics import structural_similarity

    rng = np.random.default_rng(0)
    a = rng.random((20, 30, 3))
    b = np.clip(a + rng.normal(scale=0.05, size=a.shape), 0, 1)
    assert metrics.ssim(a, b) == pytest.approx(structural_similarity(a, b, channel_axis=2, data_range=1.0))
    assert metrics.rmse(a, b) == pytest.approx(np.sqrt(np.mean((a - b) ** 2)))
    assert metrics.ssim(a, a) == pytest.approx(1.0) and metrics.rmse(a, a) == 0.0


def test_shadow_maps_agree_with_ray_traced_shadows(device):
    static = [
        {"kind": "floor", "material": "matte", "size": [6.0, 6.0]},
        {"kind": "sphere", "material": "matte", "position": [0.0, 0.0, 0.6], "radius": 0.4},
        {"kind": "bunny", "material": "matte", "position": [0.8, -0.6, 0.0], "scale": 2.0},
    ]
    lights = [{"kind": "point", "position": [1.5, -1.5, 3.0], "intensity": 12.0}]
    images = {}
    for mode in ("map", "raytrace"):
        raw = copy.deepcopy(BASE)
        raw["static"], raw["lights"] = static, lights
        raw["render"].update(shadow=mode, max_bounces=0)
        renderer = HybridRenderer(build_scene(scenario_from_dict(raw, "test.toml"), device).render)
        renderer.render(HYBRID)
        images[mode] = renderer.frame.direct.numpy()
    agree = np.abs(images["map"] - images["raytrace"]).max(axis=1) < 0.02
    assert agree.mean() >= 0.97
    # and there is a shadow to agree on
    lit = renderer.gbuffer.object.numpy() == 0
    assert (images["raytrace"][lit].max(axis=1) < 0.25).sum() > 100


def test_every_implementation_renders_the_same_images(device):
    """Ours, the rebuild and wp.Mesh with each builder the CPU has (lbvh and cuBQL are CUDA's)."""
    from simbench.render.bvh.accel import CUDA_ONLY_BUILDERS, IMPLEMENTATIONS, WP_MESH_BUILDERS

    scene = build_scene(load_scenario("reflective_bunnies", Overrides(resolution=(96, 54), count=6)), device)
    images = {}
    available = [i for i in IMPLEMENTATIONS if WP_MESH_BUILDERS.get(i) not in CUDA_ONLY_BUILDERS]
    assert "wp.Mesh:sah" in available
    for implementation in available:
        renderer = HybridRenderer(scene.render, implementation=implementation)
        images[implementation] = (renderer.to_numpy(renderer.render(HYBRID)),
                                  renderer.to_numpy(renderer.render_reference()))
    ours = images["simbench"]
    for implementation in available[1:]:
        for a, b in zip(ours, images[implementation]):
            # equal but where two structures break a hit tie between triangles differently
            assert (np.abs(a - b).max(axis=2) > 2e-3).mean() < 0.003, implementation


@pytest.mark.parametrize("kind", ["point", "directional"])
def test_light_frustum_holds_the_caster_box_and_no_wider_than_needed(kind):
    from simbench.render.passes.shadows import light_camera
    from simbench.scene import Light

    lo, hi = np.array([-2.0, -1.5, 0.0]), np.array([1.5, 2.0, 1.2])
    light = Light(kind=kind, position=np.array([2.0, -2.5, 4.0]), direction=np.array([-0.3, 0.4, -1.0]) / np.sqrt(1.25),
                  radiance=np.ones(3))
    camera = light_camera(light, lo, hi)
    right, up, forward = camera.basis()
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    rel = corners - camera.position
    depth = rel @ forward
    assert np.all(depth > 0)
    extent = np.maximum(np.abs(rel @ right), np.abs(rel @ up)) / depth / np.tan(np.radians(camera.fov_deg) / 2)
    assert extent.max() <= 1.0  # every corner inside the square frustum
    assert extent.max() > 0.95  # and the frustum no wider than its 2% margin


def test_frame_counters_are_the_sums_of_the_per_pixel_buffers(device):
    """stats() reduces on the device; numpy over the same per-pixel buffers is the reference."""

    sets = ("render.shadow=raytrace",)  # so that shadow rays are counted too
    scene = build_scene(load_scenario("mirrors", Overrides(resolution=(W, H), sets=sets)), device)
    renderer = HybridRenderer(scene.render)
    renderer.render(HYBRID)
    stats = renderer.stats()
    status = renderer.status.numpy()
    traced = renderer.frame.failures.count.numpy()[0]
    rays = renderer.frame.fallback_work.numpy()[:traced]
    assert stats.ssr_pixels == ((status == SSR_HIT) | (status == SSR_SKY)).sum()
    assert stats.ssr_sky_pixels == (status == SSR_SKY).sum()
    assert stats.failures == {name: int((status == code).sum()) for code, name in STATUS_NAMES.items()}
    assert stats.raytraced_pixels == traced
    assert stats.rays_per_bounce == [int((rays[:, 0] > k).sum()) for k in range(renderer.bounces)]
    assert stats.rays_per_bounce[1] > 0  # mirrors see mirrors: second bounces happen
    direct = renderer.frame.direct_work.numpy()
    assert stats.shadow_rays == direct[:, 0].sum() + rays[:, 3].sum() > 0
    work = stats.work
    assert (work["raytrace"]["rays"], work["raytrace"]["nodes"], work["raytrace"]["triangles"]) == tuple(
        rays[:, :3].sum(0))
    assert work["direct"]["shadow_rays"] == stats.shadow_rays and work["raytrace"]["nodes"] > 0


@pytest.mark.parametrize(("name", "sets"), [("bunnies", ()), ("teapots", ()), ("mirrors", ()),
                                            ("bunnies", ("camera.orbit=4.0",)),
                                            ("teapots", ("render.shadow=hybrid",))])
def test_kept_static_layers_and_answers_draw_the_frames_that_trace_every_static_reflection(device, name, sets):
    """render.reuse_static keeps the static list's G-buffer and shadow-map layers and each reflective static
    pixel's first static hit, and each frame draws and traces the dynamic list alone: its frames equal,
    bit for bit, the full renderer's with every reflection ray traced (FORCED_FALLBACK; the dynamic
    objects here reflect nothing), frame after frame as the objects move, and with the camera orbiting
    (the layers drawn again each frame). A frame over kept layers makes only the dynamic list's fragments,
    marches no SSR sample and, with shadow maps alone, keeps most pixels' direct light and shows many
    tiles' kept image."""
    sims = {reuse: Simulation(build_scene(load_scenario(name, Overrides(  # maps small enough for tiles to hold
        count=3, resolution=(W, H), seed=1, sets=(f"render.reuse_static={str(reuse).lower()}",
                                                  "render.shadow_map_resolution=512", *sets))), device))
        for reuse in (False, True)}
    orbiting = bool(sets) and sets[0].startswith("camera")
    for frame in range(4):
        for sim in sims.values():
            sim.step()
        kept = sims[True].stats
        traced = sims[False].renderer.render(FORCED_FALLBACK)
        np.testing.assert_array_equal(sims[True].renderer.image.numpy(), traced.numpy())
        assert kept.static_refreshed == (frame == 0 or orbiting)
        assert kept.work["ssr"]["samples"] == 0 and kept.failures["static_kept"] > 0
        # with shadow maps alone most pixels keep their direct light (hybrid shadows keep none)
        maps_alone = "render.shadow=hybrid" not in sets
        assert (kept.work["direct"]["kept_light"] > kept.work["direct"]["shaded"] // 2) == maps_alone
        # and where every reflection is kept too, many tiles show their kept image (kept_tiles.py)
        assert (kept.work["direct"].get("held_pixels", 0) > W * H // 4) == maps_alone
        assert kept.work["raster"]["triangles"] == sims[True].scene.render.dynamic.num_triangles
    full = sims[False].stats
    assert full.work["raster"]["triangles"] == sims[False].scene.num_triangles and full.failures["static_kept"] == 0


def test_a_frame_of_kept_reflections_alone_traces_its_list_and_composes_as_the_passes_do(device):
    """Where no dynamic surface reflects, a hybrid frame over kept answers traces the kept pixels' list
    and adds each reflection to the image itself, SSR and compose idle: its image, statuses and rays
    equal, bit for bit, those of the same frame through SSR, the fallback and compose, as the objects
    move over the kept pixels; its rays are those of the pixels outside the tiles that showed their kept
    image (kept_tiles.py), their walks of the dynamic tree shorter, started where their tile's beam
    says, and none where it reaches no leaf. A scene whose dynamic objects reflect never takes that path."""
    # maps of 512 texels: at this size a tile's lookups read few enough of their tiles to be checked
    sim = Simulation(build_scene(load_scenario("bunnies", Overrides(
        count=4, resolution=(W, H), seed=1, sets=("render.reuse_static=true", "render.shadow_map_resolution=512"))),
        device))
    renderer = sim.renderer
    assert renderer.inputs.reflections_all_kept
    covered, held, walked, skipped = [], [], [], []
    for _ in range(3):
        sim.step()
        listed = sim.stats
        image, status = renderer.image.numpy().copy(), renderer.status.numpy().copy()
        tiles = renderer.inputs.tiles
        holds = tiles.holds.numpy().copy()
        # a kept ray whose tile's beam reaches no leaf of the dynamic tree walks none of its nodes
        kept_list = renderer.frame.kept_pixels
        entries = kept_list.count.numpy()[0]
        ys, xs = np.divmod(kept_list.pixels.numpy()[:entries], W)
        rays, nodes = renderer.frame.fallback_work.numpy()[:entries, :2].T
        skipped.append(((holds[(ys // 8) * tiles.tiles_x + xs // 8] == 0) & (rays > 0) & (nodes == 0)).sum())
        renderer.inputs.reflections_all_kept = False  # the same frame through every pass
        renderer.render(HYBRID)
        passes = renderer.stats()
        renderer.inputs.reflections_all_kept = True
        np.testing.assert_array_equal(image, renderer.image.numpy())
        np.testing.assert_array_equal(status, renderer.status.numpy())
        covered.append(listed.failures["static_kept"] < renderer.frame.kept_pixels.count.numpy()[0])
        assert listed.failures == passes.failures
        # the list traced all but the pixels of tiles that showed their kept image (kept_tiles.py)
        failed = renderer.frame.failures
        traced = failed.pixels.numpy()[:failed.count.numpy()[0]]
        ys, xs = np.divmod(traced, W)
        in_held_tile = holds[(ys // 8) * tiles.tiles_x + xs // 8] != 0
        held.append(in_held_tile.mean())
        work = renderer.frame.fallback_work.numpy()[:len(traced)][~in_held_tile]
        assert listed.work["raytrace"]["rays"] == work[:, 0].sum()  # and their walks start below the root:
        walked.append((listed.work["raytrace"]["nodes"], work[:, 1].sum()))  # fewer nodes
        assert listed.work["raytrace"]["triangles"] <= work[:, 2].sum()
        ys, xs = np.divmod(np.arange(W * H), W)
        assert listed.work["direct"]["held_pixels"] == (holds[(ys // 8) * tiles.tiles_x + xs // 8] != 0).sum()
        assert not tiles.holds.numpy().any()  # a frame through every pass shows no kept tile
        assert listed.work["ssr"]["bytes"] == listed.work["compose"]["bytes"] == 0 < passes.work["ssr"]["bytes"]
    assert any(covered)  # some kept pixel shows a bunny now, and reflects nothing
    assert min(held) > 0.1 and max(held) < 0.9  # some tiles showed their kept image, others did not
    assert all(listed <= passes for listed, passes in walked) and any(listed < passes for listed, passes in walked)
    assert max(skipped) > 0
    reflecting = build_scene(load_scenario("reflective_bunnies", Overrides(
        count=2, resolution=(W, H), sets=("render.reuse_static=true",))), device)
    assert not HybridRenderer(reflecting.render).inputs.reflections_all_kept


def test_kept_static_answers_need_our_two_trees(device):
    from simbench.errors import InputError

    scene = build_scene(load_scenario("bunnies", Overrides(count=2, resolution=(W, H),
                                                          sets=("render.reuse_static=true",))), device)
    with pytest.raises(InputError, match="reuse_static"):
        HybridRenderer(scene.render, implementation="rebuild")
