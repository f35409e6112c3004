"""The direct-light pass: each pixel's nearest fragment resolved into the G-buffer and shaded by the
lights in one pass (so the G-buffer is written once and not read back), its shadows from the scene's
technique (shadows.py). Hybrid shadows: the map everywhere, a flag where it cannot decide, then the
flagged pixels listed and shaded again with shadow rays (so rays go only where they are needed, and
the threads that trace them work together)."""

from __future__ import annotations

import warp as wp

from simbench.render.bvh.accel import Geometry
from simbench.render.bvh.triangles import triangle_material
from simbench.render.frame.buffers import FrameBuffers, FrameInputs
from simbench.render.frame.pixel_list import list_flagged
from simbench.render.frame.types import PinholeView, RayWork
from simbench.render.passes.material import albedo_at
from simbench.render.passes.raster import (
    EMPTY_FRAGMENT,
    FrameFragments,
    GBuffer,
    resolve_fragment,
    stored_surface,
    surface_point,
    tile_of,
)
from simbench.render.passes.shading import DIRECT_SHADING, Lighting
from simbench.render.passes.shadows import SHADOW_HYBRID, SHADOW_MAP, SHADOW_RAYTRACE, per_shadow_mode, shadow_undecided

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


@wp.func
def _surface(view: PinholeView, pixel: int, geometry: Geometry, lighting: Lighting, fragments: FrameFragments,
             gbuffer: GBuffer):
    """The pixel's surface for shading (raster.resolve_fragment's tuple), its G-buffer written where it
    is resolved: from its fragment, reset for the next frame; over a kept layer, from its fragment in
    the tiles to resolve (which keep their keys) and elsewhere from the kept G-buffer."""
    if fragments.was_dirty.shape[0] > 0:  # over a kept layer
        tile = tile_of(pixel, view.width, fragments.tiles_x)
        if fragments.was_dirty[tile] == 0 and fragments.is_dirty[tile] == 0:
            return stored_surface(view, pixel, geometry.triangles, gbuffer)
        return resolve_fragment(view, pixel, fragments.keys[pixel], geometry.triangles, gbuffer, lighting.materials)
    key = fragments.keys[pixel]
    fragments.keys[pixel] = EMPTY_FRAGMENT
    return resolve_fragment(view, pixel, key, geometry.triangles, gbuffer, lighting.materials)


def _direct_kernel_for(shadow_mode: int) -> wp.Kernel:
    """Hybrid: the map's shading and a flag where the map is undecided (traced by
    _shadow_ray_kernel over the list of flagged pixels)."""
    direct_shading = DIRECT_SHADING[SHADOW_MAP if shadow_mode == SHADOW_HYBRID else shadow_mode]

    @wp.kernel
    def _direct_kernel(
        # Model:
        view: PinholeView,
        # Data in:
        lighting: Lighting,
        geometry: Geometry,
        # Data out:
        fragments: FrameFragments,  # read, and reset unless over a kept layer
        gbuffer: GBuffer,
        direct: wp.array(dtype=wp.vec3),
        shadow_work: wp.array(dtype=RayWork),
        undecided: wp.array(dtype=wp.int32),
    ):
        pixel = wp.tid()
        drawn, p, n, ns, obj, material = _surface(view, pixel, geometry, lighting, fragments, gbuffer)
        if not drawn:
            direct[pixel] = lighting.background
            if wp.static(shadow_mode != SHADOW_MAP):
                shadow_work[pixel] = RayWork()
            if wp.static(shadow_mode == SHADOW_HYBRID):
                undecided[pixel] = 0
            return
        color, work = direct_shading(p, n, ns, obj, albedo_at(lighting.materials, material, p),
                                     lighting.materials.reflectivity[material], lighting, geometry)
        direct[pixel] = color
        if wp.static(shadow_mode != SHADOW_MAP):  # the maps alone trace no ray: nothing to count (counters.py)
            shadow_work[pixel] = work
        if wp.static(shadow_mode == SHADOW_HYBRID):
            undecided[pixel] = shadow_undecided(lighting.lights, lighting.maps, p, n, ns, obj)

    return _direct_kernel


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


def shade_direct(inputs: FrameInputs, fragments: FrameFragments, frame: FrameBuffers) -> None:
    """Every pixel's G-buffer resolved from its fragment (over a kept layer: in the tiles to resolve) and
    shaded directly (background where nothing was drawn), and the work of the shadow rays each pixel
    traced. Hybrid shadows: the map everywhere, then shadow rays for the pixels where it was undecided
    (trace_undecided_shadows)."""
    # blocks of 128: chosen by benchmarks/kernel_tuning.py for the light alone, before the pass resolved too
    mode = inputs.lighting.shadow_mode
    wp.launch(_DIRECT_KERNELS[mode], frame.direct.shape[0], block_dim=128,
              inputs=[inputs.view, inputs.lighting, inputs.geometry],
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
    """Every pixel's G-buffer from its fragment, and its direct light, shadows included."""

    name = "direct"

    def __init__(self, inputs: FrameInputs, fragments: FrameFragments, frame: FrameBuffers):
        self.inputs, self.fragments, self.frame = inputs, fragments, frame

    def run(self, mode: str) -> None:
        shade_direct(self.inputs, self.fragments, self.frame)
