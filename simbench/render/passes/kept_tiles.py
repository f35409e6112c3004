"""Kept tiles: where every reflection and the direct light are kept (render.reuse_static with shadow maps
alone, no dynamic surface reflecting), a tile of pixels nothing dynamic reaches shows, frame after
frame, the image its static surfaces were kept with, and no pass looks at its pixels one by one.

When the static layers are kept, each pixel's kept image is summed from its kept light and its kept
path (as trace_path sums them where every hit's light holds), and each tile records what could change
it: a Beam per ray of its pixels' paths (origins and directions boxed, up to the farthest kept hit) and
per light the rectangle of map tiles its lookups read. Each frame, before the direct light, a tile holds
where the dynamic list drew none of its pixels (in this frame or the last), no beam reaches a box of the
dynamic tree's leaves and no map tile of a rectangle is drawn into; exact, since each beam bounds its
rays and each rectangle its lookups. Where a tile does not hold, its beams' walks still say under which
node of the dynamic tree its rays can hit anything, and those rays' own walks start there, or that they
can hit nothing, and those rays walk no node (NO_DYNAMIC_HIT).
"""

from __future__ import annotations

import warp as wp

from simbench.render.bvh.accel import Geometry
from simbench.render.bvh.lbvh import beam_reaches_leaf, beam_with, empty_beam
from simbench.render.frame.buffers import NO_DYNAMIC_HIT, FrameInputs, KeptLight, KeptReflections, KeptTiles
from simbench.render.frame.types import RENDER_KERNEL_OPTIONS, PinholeView
from simbench.render.passes.raster import TILE, FrameFragments, GBuffer, resolves_pixel
from simbench.render.passes.raytrace import reflected_ray
from simbench.render.passes.shadows import TAPS_OFF_MAP

wp.set_module_options(RENDER_KERNEL_OPTIONS)

# A tile's tests run one thread each in one wave, so the frame waits for the longest: a rectangle of more
# map tiles than this never holds, and a beam's walk that visits more tree nodes counts as reaching a leaf
MAX_RECT_TILES = 16
MAX_BEAM_NODES = 16


@wp.func
def _path_rays(kept: KeptReflections, pixel: int) -> int:
    """The rays of a pixel's kept path (0: not kept): up to its first hit that is none or does not reflect."""
    if kept.surface[pixel] < 0:
        return 0
    rays = int(0)
    for k in range(kept.hit.shape[0]):
        rays += 1
        if kept.hit[k, pixel].triangle < 0 or kept.turn[k, pixel].reflectivity <= 0.0:
            break
    return rays


@wp.func
def _rect_with(rect: wp.vec4i, code: int, tiles_x: int) -> wp.vec4i:
    """`rect` grown to hold the map tiles a lookup reads (shadows.map_taps_tile's code, >= 0)."""
    tile = code // 4
    x = tile % tiles_x
    y = tile // tiles_x
    return wp.vec4i(wp.min(rect[0], x), wp.min(rect[1], y), wp.max(rect[2], x + code % 2),
                    wp.max(rect[3], y + (code // 2) % 2))


@wp.kernel
def _keep_tiles_kernel(
    # Model:
    view: PinholeView,
    # Data in:
    gbuffer: GBuffer,  # of the static list alone
    kept: KeptReflections,
    light: KeptLight,
    background: wp.vec3,
    # Data out:
    tiles: KeptTiles,
):
    """One tile: its pixels' kept image, the beams of their paths' rays and the map rectangles of their
    lookups, and whether its frames can check them."""
    tile = wp.tid()
    x0 = (tile % tiles.tiles_x) * TILE
    y0 = (tile // tiles.tiles_x) * TILE
    x1 = wp.min(x0 + TILE, view.width)
    y1 = wp.min(y0 + TILE, view.height)
    may_hold = int(1)
    for y in range(y0, y1):
        for x in range(x0, x1):
            pixel = y * view.width + x
            color = light.color[pixel]
            rays = _path_rays(kept, pixel)
            if rays > 0:
                path = wp.vec3(0.0)
                weight = float(1.0)
                for k in range(rays):  # as trace_path sums a kept path whose every hit's light holds
                    hit = kept.hit[k, pixel]
                    if hit.triangle < 0:
                        path += weight * background
                    else:
                        path += weight * light.hit_color[k, pixel]
                        weight *= kept.turn[k, pixel].reflectivity
                color = color + gbuffer.reflectivity[pixel] * path
            tiles.color[pixel] = color
    for k in range(tiles.beam.shape[0]):
        beam = empty_beam()
        for y in range(y0, y1):
            for x in range(x0, x1):
                pixel = y * view.width + x
                if k < _path_rays(kept, pixel):
                    o, d = reflected_ray(view, gbuffer, pixel)
                    if k > 0:
                        turn = kept.turn[k - 1, pixel]
                        o = turn.origin
                        d = turn.direction
                    beam = beam_with(beam, o, d, kept.hit[k, pixel].t)
        tiles.beam[k, tile] = beam
    for i in range(tiles.map_rect.shape[0]):
        rect = wp.vec4i(1 << 30, 1 << 30, -1, -1)
        for y in range(y0, y1):
            for x in range(x0, x1):
                pixel = y * view.width + x
                code = light.map_tile[i, pixel]
                if code == TAPS_OFF_MAP:
                    may_hold = 0
                elif code >= 0:
                    rect = _rect_with(rect, code, light.map_tiles_x)
                for k in range(_path_rays(kept, pixel)):
                    if kept.hit[k, pixel].triangle >= 0:
                        code = light.hit_map_tile[k, i, pixel]
                        if code == TAPS_OFF_MAP:
                            may_hold = 0
                        elif code >= 0:
                            rect = _rect_with(rect, code, light.map_tiles_x)
        if rect[0] <= rect[2] and (rect[2] - rect[0] + 1) * (rect[3] - rect[1] + 1) > MAX_RECT_TILES:
            may_hold = 0
        tiles.map_rect[i, tile] = rect
    tiles.may_hold[tile] = may_hold


def keep_static_tiles(inputs: FrameInputs) -> None:
    """inputs.tiles from the kept G-buffer, paths and light (keep_static_reflections, keep_static_light
    and keep_static_hit_light first)."""
    tiles = inputs.tiles
    wp.launch(_keep_tiles_kernel, tiles.may_hold.shape[0],
              inputs=[inputs.view, inputs.gbuffer, inputs.kept, inputs.light, inputs.lighting.background],
              outputs=[tiles], device=tiles.color.device)


@wp.kernel
def _tile_candidates_kernel(
    # Model:
    width: int,
    # In:
    shown: int,  # 0: no tile holds (a frame that does not trace the kept reflections' list alone)
    # Data in:
    fragments: FrameFragments,
    # Data out:
    tiles: KeptTiles,
):
    """Whether a tile may show its kept image in this frame: its frames can check it, and the dynamic list
    drew none of its pixels in this frame or the last; the tests then only clear `holds`."""
    tile = wp.tid()
    first = (tile // tiles.tiles_x) * TILE * width + (tile % tiles.tiles_x) * TILE
    candidate = shown != 0 and tiles.may_hold[tile] != 0 and not resolves_pixel(fragments, first, width)
    tiles.candidate[tile] = wp.where(candidate, 1, 0)
    tiles.holds[tile] = wp.where(candidate, 1, 0)


@wp.kernel
def _tile_tests_kernel(
    # Data in:
    geometry: Geometry,
    light: KeptLight,
    # Data out:
    tiles: KeptTiles,
):
    """One test of a tile, a thread each (test i < lights: light i's rectangle has no map tile drawn into,
    checked for a candidate; then ray k = i - lights of its pixels' paths: its beam reaches no leaf of
    the dynamic tree, walked for every tile, since the walk also finds where those rays' walks may start);
    a failed test clears a candidate's `holds`. Every test runs whatever the others found, so that its
    work does not depend on the threads' order."""
    i, tile = wp.tid()
    work = wp.vec4i(0)
    lights = tiles.map_rect.shape[0]
    candidate = tiles.candidate[tile] != 0
    passed = bool(True)
    if i < lights:
        if candidate:
            rect = tiles.map_rect[i, tile]
            work[3] = 1
            for y in range(rect[1], rect[3] + 1):
                for x in range(rect[0], rect[2] + 1):
                    work[1] += 1
                    if light.map_dirty[i, 1, y * light.map_tiles_x + x] != 0:
                        passed = False
    else:
        beam = tiles.beam[i - lights, tile]
        work[2] = 1
        reached, nodes, below = beam_reaches_leaf(geometry.dynamic_bvh, beam, MAX_BEAM_NODES)
        work[0] = nodes
        tiles.below[i - lights, tile] = wp.where(reached, below, NO_DYNAMIC_HIT)
        passed = not reached
    if candidate and not passed:
        tiles.holds[tile] = 0
    tiles.work[i, tile] = work


def classify_kept_tiles(inputs: FrameInputs, fragments: FrameFragments, width: int, shown: bool) -> None:
    """Which tiles show their kept image in this frame (after the maps and the camera's draw, before the
    direct light): inputs.tiles.holds; none unless `shown` (a frame of kept reflections alone:
    buffers.every_reflection_kept)."""
    tiles = inputs.tiles
    device = tiles.color.device
    wp.launch(_tile_candidates_kernel, tiles.may_hold.shape[0], inputs=[width, int(shown), fragments],
              outputs=[tiles], device=device)
    if shown:  # else no tile holds, and no kept ray starts from a tile's node (the fallback's start at the root)
        wp.launch(_tile_tests_kernel, tiles.work.shape, inputs=[inputs.geometry, inputs.light], outputs=[tiles],
                  device=device)
