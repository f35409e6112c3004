"""The direct-light pass: each pixel's nearest fragment resolved into the G-buffer and shaded by the
lights in one pass (so the G-buffer is written once and not read back), its shadows from the scene's
technique (shadows.py). Hybrid shadows: the map everywhere, a flag where it cannot decide, then the
flagged pixels listed and shaded again with shadow rays (so rays go only where they are needed, and
the threads that trace them work together)."""

from __future__ import annotations

import warp as wp

from simbench.render.bvh.accel import Geometry
from simbench.render.bvh.triangles import SceneTriangles, triangle_material
from simbench.render.frame.buffers import (
    FrameBuffers,
    FrameInputs,
    KeptLight,
    KeptTiles,
    every_reflection_kept,
    kept_light_holds,
    tile_holds,
)
from simbench.render.frame.pixel_list import list_flagged, pixel_lane
from simbench.render.frame.types import RENDER_KERNEL_OPTIONS, PinholeView, RayWork
from simbench.render.passes.kept_tiles import classify_kept_tiles
from simbench.render.passes.material import MaterialTable, albedo_at, on_albedo_square
from simbench.render.passes.raster import (
    EMPTY_FRAGMENT,
    TILE,
    FrameFragments,
    GBuffer,
    HeldTriangle,
    fragment_triangle,
    hold_triangle,
    resolve_held,
    resolves_pixel,
    stored_surface,
    surface_point,
    tile_of,
    write_background,
)
from simbench.render.passes.shading import DIRECT_SHADING, Lighting
from simbench.render.passes.shadows import (
    NO_MAP_READ,
    SHADOW_HYBRID,
    SHADOW_MAP,
    SHADOW_RAYTRACE,
    lookup_tile,
    per_shadow_mode,
    shadow_undecided,
)

wp.set_module_options(RENDER_KERNEL_OPTIONS)


@wp.func
def _held_for(view: PinholeView, tris: SceneTriangles, materials: MaterialTable, tri: int,
              held: HeldTriangle) -> HeldTriangle:
    """The triangle `tri` to resolve with: `held` if it is that one, else read."""
    if tri == held.triangle:
        return held
    return hold_triangle(view, tris, materials, tri)


def _direct_kernel_for(shadow_mode: int) -> wp.Kernel:
    """Hybrid: the map's shading and a flag where the map is undecided (traced by
    _shadow_ray_kernel over the list of flagged pixels)."""
    direct_shading = DIRECT_SHADING[SHADOW_MAP if shadow_mode == SHADOW_HYBRID else shadow_mode]

    @wp.func
    def shade(pixel: int, lane: int, p: wp.vec3, n: wp.vec3, ns: wp.vec3, obj: int, albedo: wp.vec3,
              reflectivity: float, lighting: Lighting, geometry: Geometry, direct: wp.array(dtype=wp.vec3),
              shadow_work: wp.array(dtype=RayWork), undecided: wp.array(dtype=wp.int32)):
        """A drawn pixel's direct light, its shadow rays' work and (hybrid) whether the map was undecided
        (flagged at its lane of the shadow rays' list: pixel_list.py)."""
        color, work = direct_shading(p, n, ns, obj, albedo, reflectivity, lighting, geometry)
        direct[pixel] = color
        if wp.static(shadow_mode != SHADOW_MAP):  # the maps alone trace no ray: nothing to count (counters.py)
            shadow_work[pixel] = work
        if wp.static(shadow_mode == SHADOW_HYBRID):
            undecided[lane] = shadow_undecided(lighting.lights, lighting.maps, p, n, ns, obj)

    @wp.func
    def shade_background(pixel: int, lane: int, lighting: Lighting, direct: wp.array(dtype=wp.vec3),
                         shadow_work: wp.array(dtype=RayWork), undecided: wp.array(dtype=wp.int32)):
        """A pixel nothing was drawn in: the background, no shadow rays."""
        direct[pixel] = lighting.background
        if wp.static(shadow_mode != SHADOW_MAP):
            shadow_work[pixel] = RayWork()
        if wp.static(shadow_mode == SHADOW_HYBRID):
            undecided[lane] = 0

    @wp.kernel
    def _direct_kernel(
        # Model:
        view: PinholeView,
        # Data in:
        lighting: Lighting,
        geometry: Geometry,
        kept_light: KeptLight,  # over a kept layer with shadow maps alone
        kept_tiles: KeptTiles,  # and every reflection kept: the tiles that show their kept image
        # Data out:
        fragments: FrameFragments,  # read, and reset unless over a kept layer
        gbuffer: GBuffer,
        direct: wp.array(dtype=wp.vec3),
        shadow_work: wp.array(dtype=RayWork),
        undecided: wp.array(dtype=wp.int32),
    ):
        """One column of an 8 x 8 tile, its pixels top to bottom: resolved, keeping the triangle of the last
        drawn pixel (over a kept layer: only in the tiles to resolve, elsewhere read from the kept G-buffer,
        or their kept light taken where it holds; the kept image where the tile holds), and shaded."""
        t = wp.tid()
        x = t % view.width
        y0 = (t // view.width) * TILE
        over_kept = fragments.was_dirty.shape[0] > 0
        kept = not resolves_pixel(fragments, y0 * view.width + x, view.width)  # the column lies in one tile
        if kept and tile_holds(kept_tiles, tile_of(y0 * view.width + x, view.width, kept_tiles.tiles_x)):
            for y in range(y0, wp.min(y0 + TILE, view.height)):
                direct[y * view.width + x] = kept_tiles.color[y * view.width + x]
            return
        tris = geometry.triangles
        materials = lighting.materials
        held = HeldTriangle()
        held.triangle = -1
        for y in range(y0, wp.min(y0 + TILE, view.height)):
            pixel = y * view.width + x
            lane = pixel_lane(pixel, view.width)
            if kept:
                if kept_light_holds(kept_light, pixel):
                    direct[pixel] = kept_light.color[pixel]
                    continue
                drawn, p, n, ns, obj, material = stored_surface(view, pixel, tris, gbuffer)
                if drawn:
                    shade(pixel, lane, p, n, ns, obj, albedo_at(materials, material, p),
                          materials.reflectivity[material], lighting, geometry, direct, shadow_work, undecided)
                else:
                    shade_background(pixel, lane, lighting, direct, shadow_work, undecided)
                continue
            tri = fragment_triangle(fragments.keys[pixel])
            if not over_kept:
                fragments.keys[pixel] = EMPTY_FRAGMENT  # ready for the next frame's draw
            if tri < 0:
                write_background(pixel, gbuffer)
                shade_background(pixel, lane, lighting, direct, shadow_work, undecided)
                continue
            held = _held_for(view, tris, materials, tri, held)  # read only where the column's triangle changes
            p, n, ns = resolve_held(view, pixel, held, gbuffer)
            albedo = wp.where(on_albedo_square(held.checker_size, p), held.albedo, held.checker_albedo)
            shade(pixel, lane, p, n, ns, held.object, albedo, held.reflectivity, lighting, geometry, direct,
                  shadow_work, undecided)

    return _direct_kernel


_map_shading = DIRECT_SHADING[SHADOW_MAP]


@wp.kernel
def _keep_light_kernel(
    # Model:
    view: PinholeView,
    # Data in:
    gbuffer: GBuffer,  # of the static list alone
    lighting: Lighting,  # its maps holding their static layers alone
    geometry: Geometry,
    # Data out:
    kept: KeptLight,
):
    """A pixel's direct light as the direct pass shades it from the kept G-buffer, and per light the map
    tile its shadow lookup reads (none where the light cannot reach it, as direct_shading skips it)."""
    pixel = wp.tid()
    drawn, p, n, ns, obj, material = stored_surface(view, pixel, geometry.triangles, gbuffer)
    lights = lighting.lights
    for light in range(kept.map_tile.shape[0]):
        kept.map_tile[light, pixel] = NO_MAP_READ
    if not drawn:
        kept.color[pixel] = lighting.background
        return
    materials = lighting.materials
    color, _work = _map_shading(p, n, ns, obj, albedo_at(materials, material, p), materials.reflectivity[material],
                                lighting, geometry)
    kept.color[pixel] = color
    for light in range(lights.count):
        kept.map_tile[light, pixel] = lookup_tile(lights, lighting.maps, light, p, n, ns)


def keep_static_light(inputs: FrameInputs) -> None:
    """inputs.light from the G-buffer of the static list alone and the maps' static layers (shadow maps
    alone)."""
    kept = inputs.light
    wp.launch(_keep_light_kernel, kept.color.shape[0], inputs=[inputs.view, inputs.gbuffer, inputs.lighting,
                                                              inputs.geometry], outputs=[kept],
              device=kept.color.device)


_traced_shading = DIRECT_SHADING[SHADOW_RAYTRACE]


@wp.kernel
def _shadow_ray_kernel(
    # Model:
    view: PinholeView,
    # Data in:
    gbuffer: GBuffer,
    lighting: Lighting,
    geometry: Geometry,
    pixels: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
    # Data out:
    direct: wp.array(dtype=wp.vec3),
    shadow_work: wp.array(dtype=RayWork),
):
    """A listed pixel shaded again with shadow rays to every light (as shadow = "raytrace" shades it)."""
    i = wp.tid()
    if i >= count[0]:
        return
    pixel = pixels[i]
    p = surface_point(view, gbuffer.depth[pixel], pixel)
    material = triangle_material(geometry.triangles, gbuffer.triangle[pixel])
    color, work = _traced_shading(p, gbuffer.normal[pixel], gbuffer.shading_normal[pixel], gbuffer.object[pixel],
                                  albedo_at(lighting.materials, material, p), gbuffer.reflectivity[pixel], lighting,
                                  geometry)
    direct[pixel] = color
    shadow_work[pixel] = work


_DIRECT_KERNELS = per_shadow_mode(_direct_kernel_for)


# blocks of 128: chosen by benchmarks/kernel_tuning.py (for the light alone, before the pass resolved too)
DIRECT_BLOCK = 128


def tile_columns(width: int, height: int) -> int:
    """The direct pass's threads: one per column of an 8 x 8 tile (clipped by the screen's edge)."""
    return width * ((height + TILE - 1) // TILE)


def shade_direct(inputs: FrameInputs, fragments: FrameFragments, frame: FrameBuffers) -> None:
    """Every pixel's G-buffer resolved from its fragment (over a kept layer: in the tiles to resolve) and
    shaded directly (background where nothing was drawn), and the work of the shadow rays each pixel
    traced; a tile that holds (kept_tiles.classify_kept_tiles) shows its kept image, reflections
    included. Hybrid shadows: the map everywhere, then shadow rays for the pixels where it was undecided
    (trace_undecided_shadows)."""
    mode = inputs.lighting.shadow_mode
    wp.launch(_DIRECT_KERNELS[mode], tile_columns(frame.width, frame.height), block_dim=DIRECT_BLOCK,
              inputs=[inputs.view, inputs.lighting, inputs.geometry, inputs.light, inputs.tiles],
              outputs=[fragments, inputs.gbuffer, frame.direct, frame.direct_work, frame.shadow_undecided.flags],
              device=frame.direct.device)
    if mode == SHADOW_HYBRID:
        trace_undecided_shadows(inputs, frame)


def trace_undecided_shadows(inputs: FrameInputs, frame: FrameBuffers) -> None:
    """The pixels flagged in `frame.shadow_undecided` listed, and shaded again with shadow rays."""
    selection = frame.shadow_undecided
    list_flagged(selection)
    wp.launch(_shadow_ray_kernel, selection.pixels.shape[0], block_dim=128,
              inputs=[inputs.view, inputs.gbuffer, inputs.lighting, inputs.geometry, selection.pixels, selection.count],
              outputs=[frame.direct, frame.direct_work], device=frame.direct.device)


class DirectPass:
    """Every pixel's G-buffer from its fragment, and its direct light, shadows included (in a frame of kept
    reflections alone, first which tiles show their kept image)."""

    name = "direct"

    def __init__(self, inputs: FrameInputs, fragments: FrameFragments, frame: FrameBuffers):
        self.inputs, self.fragments, self.frame = inputs, fragments, frame

    def run(self, mode: str) -> None:
        if self.inputs.tiles.color.shape[0] > 1:
            classify_kept_tiles(self.inputs, self.fragments, self.frame.width,
                                shown=every_reflection_kept(self.inputs, mode))
        shade_direct(self.inputs, self.fragments, self.frame)
