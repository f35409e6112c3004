"""Hybrid shadows (render.shadow = "hybrid"): the shadow map where it decides, shadow rays for the
pixels it leaves undecided, compared with the map's and the ray-traced shadows' direct passes."""

import copy

import numpy as np
import pytest
import warp as wp
from reference import warp_tile_lanes
from test_render import BASE

from simbench.render.frame.types import HYBRID
from simbench.render.passes.direct import trace_undecided_shadows
from simbench.render.passes.raster import surface_points
from simbench.render.passes.shadows import NO_MAP_READ, TAPS_OFF_MAP, ShadowMaps, _map_projection, map_taps_tile
from simbench.render.renderer import HybridRenderer
from simbench.scenario import scenario_from_dict
from simbench.scene import build_scene

STATIC = [
    {"kind": "floor", "material": "matte", "size": [6.0, 6.0]},
    {"kind": "sphere", "material": "matte", "position": [0.0, 0.0, 0.6], "radius": 0.4},
    {"kind": "bunny", "material": "matte", "position": [0.8, -0.6, 0.0], "scale": 2.0},
]
LIGHTS = [{"kind": "point", "position": [1.5, -1.5, 3.0], "intensity": 12.0}]


DIRECTIONAL = [{"kind": "directional", "direction": [0.4, -0.3, -1.0], "intensity": 1.5}]


def _renderers(device, shadow_map_resolution=256, lights=LIGHTS):
    """One renderer per shadow mode over the same scene (maps coarse enough to leave edges undecided)."""
    out = {}
    for mode in ("map", "raytrace", "hybrid"):
        raw = copy.deepcopy(BASE)
        raw["static"], raw["lights"] = STATIC, lights
        raw["render"].update(shadow=mode, max_bounces=0, shadow_map_resolution=shadow_map_resolution)
        renderer = HybridRenderer(build_scene(scenario_from_dict(raw, "test.toml"), device).render)
        renderer.render(HYBRID)
        out[mode] = renderer
    return out


def test_hybrid_shadows_are_ray_traced_where_the_map_is_undecided_and_the_map_elsewhere(device):
    r = _renderers(device)
    direct = {mode: r[mode].frame.direct.numpy() for mode in r}
    undecided = r["hybrid"].frame.shadow_undecided.flagged_pixels().reshape(-1)
    drawn = r["hybrid"].gbuffer.triangle.numpy() >= 0
    assert 0 < undecided.sum() < 0.5 * drawn.sum()  # the map decides most pixels, not all
    np.testing.assert_array_equal(direct["hybrid"][undecided], direct["raytrace"][undecided])
    np.testing.assert_array_equal(direct["hybrid"][~undecided], direct["map"][~undecided])
    # the list holds exactly the flagged pixels, in warp-tile order, and each traced a ray per light
    selection = r["hybrid"].frame.shadow_undecided
    count = int(selection.count.numpy()[0])
    in_lane_order = np.argsort(warp_tile_lanes(selection.width, selection.height))
    np.testing.assert_array_equal(selection.pixels.numpy()[:count], in_lane_order[undecided[in_lane_order]])
    stats = r["hybrid"].stats()
    assert stats.shadow_undecided_pixels == count
    assert stats.shadow_rays == r["hybrid"].frame.direct_work.numpy()[undecided, 0].sum() > 0


@pytest.mark.parametrize("lights", [LIGHTS, DIRECTIONAL], ids=["point", "directional"])
def test_the_map_errs_only_where_it_is_undecided(device, lights):
    """Where the map and the shadow rays disagree on a pixel, the mask had selected it, so hybrid
    equals ray-traced shadows there; but for an occluder thinner than a texel, which leaves no trace
    in the map (these maps are coarse: 256 texels a side)."""
    r = _renderers(device, lights=lights)
    wrong = np.abs(r["map"].frame.direct.numpy() - r["raytrace"].frame.direct.numpy()).max(axis=1) > 1e-4
    undecided = r["hybrid"].frame.shadow_undecided.flagged_pixels().reshape(-1)
    assert wrong.sum() > 20  # a map this coarse errs somewhere
    assert undecided[wrong].mean() >= 0.97
    # elsewhere: the same shading, up to the last bit of two kernels' arithmetic
    caught = ~wrong | undecided
    np.testing.assert_allclose(r["hybrid"].frame.direct.numpy()[caught], r["raytrace"].frame.direct.numpy()[caught],
                               atol=1e-6)


def test_with_every_pixel_in_the_mask_hybrid_is_the_ray_traced_direct_pass(device):
    r = _renderers(device)
    hybrid = r["hybrid"]
    selection = hybrid.frame.shadow_undecided
    every_pixel = np.zeros(selection.flags.shape[0], dtype=np.int32)
    every_pixel[warp_tile_lanes(selection.width, selection.height)] = 1
    selection.flags.assign(every_pixel)
    trace_undecided_shadows(hybrid.inputs, hybrid.frame)
    drawn = hybrid.gbuffer.triangle.numpy() >= 0
    np.testing.assert_array_equal(hybrid.frame.direct.numpy()[drawn], r["raytrace"].frame.direct.numpy()[drawn])


def test_render_each_shadow_mode_and_a_picture_of_the_error(tmp_path, device):
    """`simbench render --shadow map,hybrid,raytrace`: an image and an error picture per mode, SSIM/RMSE
    per mode in render.json; error.png's pixels are |hybrid - reference| (the largest channel
    difference) under its scale, read back through the colour map."""
    import json

    import imageio.v3 as iio
    import matplotlib

    from simbench.cli import main

    assert main(["render", "bunnies", "--count", "3", "--resolution", "48x27", "--device", device.alias,
                 "--shadow", "map,hybrid,raytrace", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "render.json").read_text())
    assert report["shadow"] == "map" and set(report["shadow_modes"]) == {"map", "hybrid", "raytrace"}
    assert report["shadow_modes"]["hybrid"]["shadow_undecided_pixels"] > 0
    assert report["shadow_modes"]["map"]["ssim"] == report["ssim"]["hybrid"]
    reference = iio.imread(tmp_path / "reference.png").astype(float) / 255
    lut = (matplotlib.colormaps["inferno"](np.linspace(0, 1, 256))[:, :3] * 255 + 0.5).astype(int)
    for mode, suffix in (("map", ""), ("hybrid", "_hybrid"), ("raytrace", "_raytrace")):
        image = iio.imread(tmp_path / f"hybrid{suffix}.png").astype(float) / 255
        error = iio.imread(tmp_path / f"error{suffix}.png").astype(int)
        assert error.shape[1] == 48 and error.shape[0] > 27  # the picture, then its scale
        nearest = np.argmin(((error[:27, :, None, :] - lut[None, None]) ** 2).sum(axis=3), axis=2) / 255
        expected = np.clip(np.abs(image - reference).max(axis=2) / report["error_scale"], 0, 1)
        assert np.abs(nearest - expected).max() < 0.05, mode
        np.testing.assert_array_equal(error[27:, 0], np.repeat(lut[:1], error.shape[0] - 27, axis=0))
        np.testing.assert_array_equal(error[27:, -1], np.repeat(lut[-1:], error.shape[0] - 27, axis=0))


@wp.kernel
def _lookup_kernel(maps: ShadowMaps, points: wp.array(dtype=wp.vec3), normals: wp.array(dtype=wp.vec3),
                   code: wp.array(dtype=wp.int32), first_texel: wp.array(dtype=wp.vec3i)):
    i = wp.tid()
    code[i] = map_taps_tile(maps, 0, points[i], normals[i])
    z, _bias, s = _map_projection(maps, 0, points[i], normals[i])
    first_texel[i] = wp.vec3i(int(wp.floor(s[0] - 0.5)), int(wp.floor(s[1] - 0.5)), wp.where(z > 0.0, 1, 0))


def test_the_kept_lights_tiles_are_those_of_every_texel_the_map_lookup_reads(device):
    """map_taps_tile against the texels shadow_map_visibility reads (its bilinear 2 x 2 from the first):
    the tiles it names are exactly theirs, it says where a texel is off the map or none is read."""
    renderer = _renderers(device, shadow_map_resolution=64)["map"]
    maps, tile = renderer.lighting.maps, 8
    drawn = renderer.gbuffer.triangle.numpy() >= 0
    points = wp.array(surface_points(renderer.view, renderer.gbuffer)[drawn], dtype=wp.vec3, device=device)
    normals = wp.array(renderer.gbuffer.normal.numpy()[drawn], dtype=wp.vec3, device=device)
    code = wp.empty(points.shape[0], dtype=wp.int32, device=device)
    first = wp.empty(points.shape[0], dtype=wp.vec3i, device=device)
    wp.launch(_lookup_kernel, points.shape[0], inputs=[maps, points, normals], outputs=[code, first], device=device)
    tiles_x = -(-maps.resolution // tile)
    spans = 0
    for c, (x0, y0, in_front) in zip(code.numpy(), first.numpy()):
        if not in_front:
            assert c == NO_MAP_READ
            continue
        texels = [(x0 + dx, y0 + dy) for dy in (0, 1) for dx in (0, 1)]
        if any(not (0 <= x < maps.resolution and 0 <= y < maps.resolution) for x, y in texels):
            assert c == TAPS_OFF_MAP
            continue
        first_tile, right, down = c // 4, c % 2, c // 2 % 2
        named = {first_tile + dy * tiles_x + dx for dy in range(down + 1) for dx in range(right + 1)}
        assert named == {(y // tile) * tiles_x + x // tile for x, y in texels}
        spans += right + down > 0
    assert spans > 10  # lookups across a tile's edge were checked
