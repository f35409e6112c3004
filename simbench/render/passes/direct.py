"""The direct-light pass: every G-buffer pixel shaded by the lights, its shadows from the scene's
technique (shadows.py). Hybrid shadows: the map everywhere, a flag where it cannot decide, then the
flagged pixels listed and shaded again with shadow rays (so rays go only where they are needed, and
the threads that trace them work together)."""

from __future__ import annotations

import warp as wp

from simbench.render.bvh.accel import Geometry
from simbench.render.frame.buffers import FrameBuffers, FrameInputs
from simbench.render.frame.pixel_list import list_flagged
from simbench.render.frame.types import PinholeView, RayWork
from simbench.render.passes.raster import GBuffer, surface_point
from simbench.render.passes.shading import DIRECT_SHADING, Lighting
from simbench.render.passes.shadows import SHADOW_HYBRID, SHADOW_MAP, SHADOW_RAYTRACE, per_shadow_mode, shadow_undecided

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


def _direct_kernel_for(shadow_mode: int) -> wp.Kernel:
    """Hybrid: the map's shading and a flag where the map is undecided (traced by
    _shadow_ray_kernel over the list of flagged pixels)."""
    direct_shading = DIRECT_SHADING[SHADOW_MAP if shadow_mode == SHADOW_HYBRID else shadow_mode]

    @wp.kernel
    def _direct_kernel(
        # Model:
        view: PinholeView,
        # Data in:
        gbuffer: GBuffer,
        lighting: Lighting,
        geometry: Geometry,
        # Data out:
        direct: wp.array(dtype=wp.vec3),
        shadow_work: wp.array(dtype=RayWork),
        undecided: wp.array(dtype=wp.int32),
    ):
        pixel = wp.tid()
        if gbuffer.triangle[pixel] < 0:
            direct[pixel] = lighting.background
            shadow_work[pixel] = RayWork()
            if wp.static(shadow_mode == SHADOW_HYBRID):
                undecided[pixel] = 0
            return
        p = surface_point(view, gbuffer.depth[pixel], pixel)
        n = gbuffer.normal[pixel]
        ns = gbuffer.shading_normal[pixel]
        obj = gbuffer.object[pixel]
        color, work = direct_shading(p, n, ns, obj, gbuffer.albedo[pixel], gbuffer.reflectivity[pixel], lighting,
                                     geometry)
        direct[pixel] = color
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
    color, work = _traced_shading(surface_point(view, gbuffer.depth[pixel], pixel), gbuffer.normal[pixel],
                                  gbuffer.shading_normal[pixel],
                                  gbuffer.object[pixel], gbuffer.albedo[pixel], gbuffer.reflectivity[pixel], lighting,
                                  geometry)
    direct[pixel] = color
    shadow_work[pixel] = work


_DIRECT_KERNELS = per_shadow_mode(_direct_kernel_for)


def shade_direct(inputs: FrameInputs, frame: FrameBuffers) -> None:
    """Direct shading of every G-buffer pixel (background where nothing was drawn), and the work of
    the shadow rays each pixel traced. Hybrid shadows: the map everywhere, then shadow rays for the pixels where
    it was undecided (trace_undecided_shadows)."""
    # blocks of 128: chosen by benchmarks/kernel_tuning.py (a register cap slowed it instead)
    mode = inputs.lighting.shadow_mode
    wp.launch(_DIRECT_KERNELS[mode], frame.direct.shape[0], block_dim=128,
              inputs=[inputs.view, inputs.gbuffer, inputs.lighting, inputs.geometry],
              outputs=[frame.direct, frame.direct_work, frame.shadow_undecided.flags],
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
    """Every pixel's direct light, shadows included."""

    name = "direct"

    def __init__(self, inputs: FrameInputs, frame: FrameBuffers):
        self.inputs, self.frame = inputs, frame

    def run(self, mode: str) -> None:
        shade_direct(self.inputs, self.frame)
