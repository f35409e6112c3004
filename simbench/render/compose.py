"""Composition: direct shading of every pixel, the SSR/ray-traced reflection merge, an edge-aware
Gaussian blur over the seams between the two, and final = direct + reflectivity x reflection.

The blur touches only seam pixels (a reflective pixel next to a pixel of the same object whose
reflection came from the other technique). It is a bilateral Gaussian: it averages only pixels of
the same object, weighted down by colour difference, so nothing bleeds across object edges and the
reflected picture's own edges stay sharp while the small steps between SSR and ray tracing fade.
"""

from __future__ import annotations

import warp as wp

from simbench.render.accel import Geometry
from simbench.render.frame import FrameBuffers, FrameInputs
from simbench.render.pixel_list import list_flagged
from simbench.render.raster import GBuffer
from simbench.render.shading import (
    DIRECT_SHADING,
    SHADOW_HYBRID,
    SHADOW_MAP,
    SHADOW_RAYTRACE,
    Lighting,
    per_shadow_mode,
    shadow_undecided,
)
from simbench.render.types import NOT_REFLECTIVE, SSR_HIT, ssr_failed

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


def _direct_kernel_for(shadow_mode: int) -> wp.Kernel:
    """Hybrid: the map's shading and a flag where the map is undecided (traced by
    _shadow_ray_kernel over the list of flagged pixels)."""
    direct_shading = DIRECT_SHADING[SHADOW_MAP if shadow_mode == SHADOW_HYBRID else shadow_mode]

    @wp.kernel
    def _direct_kernel(
        gbuffer: GBuffer,
        lighting: Lighting,
        geometry: Geometry,
        direct: wp.array(dtype=wp.vec3),
        shadow_rays: wp.array(dtype=wp.int32),
        undecided: wp.array(dtype=wp.int32),
    ):
        pixel = wp.tid()
        if gbuffer.triangle[pixel] < 0:
            direct[pixel] = lighting.background
            shadow_rays[pixel] = 0
            if wp.static(shadow_mode == SHADOW_HYBRID):
                undecided[pixel] = 0
            return
        p = gbuffer.position[pixel]
        n = gbuffer.normal[pixel]
        ns = gbuffer.shading_normal[pixel]
        obj = gbuffer.object[pixel]
        color, rays = direct_shading(p, n, ns, obj, gbuffer.albedo[pixel], gbuffer.reflectivity[pixel], lighting,
                                     geometry)
        direct[pixel] = color
        shadow_rays[pixel] = rays
        if wp.static(shadow_mode == SHADOW_HYBRID):
            undecided[pixel] = shadow_undecided(lighting, p, n, ns, obj)

    return _direct_kernel


_traced_shading = DIRECT_SHADING[SHADOW_RAYTRACE]


@wp.kernel
def _shadow_ray_kernel(
    # Data in:
    gbuffer: GBuffer,
    lighting: Lighting,
    geometry: Geometry,
    pixels: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
    # Data out:
    direct: wp.array(dtype=wp.vec3),
    shadow_rays: wp.array(dtype=wp.int32),
):
    """A listed pixel shaded again with shadow rays to every light (as shadow = "raytrace" shades it)."""
    i = wp.tid()
    if i >= count[0]:
        return
    pixel = pixels[i]
    color, rays = _traced_shading(gbuffer.position[pixel], gbuffer.normal[pixel], gbuffer.shading_normal[pixel],
                                  gbuffer.object[pixel], gbuffer.albedo[pixel], gbuffer.reflectivity[pixel], lighting,
                                  geometry)
    direct[pixel] = color
    shadow_rays[pixel] = rays


_DIRECT_KERNELS = per_shadow_mode(_direct_kernel_for)


@wp.kernel
def _fill_failures_kernel(status: wp.array(dtype=wp.int32), background: wp.vec3, reflection: wp.array(dtype=wp.vec3)):
    """SSR alone: a pixel SSR failed on reflects the background (what an SSR-only renderer shows)."""
    pixel = wp.tid()
    if ssr_failed(status[pixel]):
        reflection[pixel] = background


@wp.func
def _from_ssr(status: wp.array(dtype=wp.int32), pixel: int) -> int:
    """1 where the reflection is SSR's approximation. SSR_SKY is not: its background is exactly what
    the ray tracer returns, so there is no seam to hide between it and traced pixels."""
    return wp.where(status[pixel] == SSR_HIT, 1, 0)


SEAM_COLOR_SIGMA = 0.1  # RGB distance at which a neighbour's weight falls to exp(-1/2)


@wp.kernel
def _compose_kernel(
    gbuffer: GBuffer,
    status: wp.array(dtype=wp.int32),
    reflection: wp.array(dtype=wp.vec3),
    direct: wp.array(dtype=wp.vec3),
    width: int,
    height: int,
    radius: int,
    sigma: float,
    image: wp.array(dtype=wp.vec3),
):
    pixel = wp.tid()
    r = gbuffer.reflectivity[pixel]
    if status[pixel] == NOT_REFLECTIVE:
        image[pixel] = direct[pixel]
        return
    x = pixel % width
    y = pixel // width
    obj = gbuffer.object[pixel]
    mine = _from_ssr(status, pixel)
    refl = reflection[pixel]
    seam = int(0)
    for dy in range(-1, 2):
        for dx in range(-1, 2):
            qx = x + dx
            qy = y + dy
            if qx >= 0 and qy >= 0 and qx < width and qy < height:
                q = qy * width + qx
                if gbuffer.object[q] == obj and status[q] != NOT_REFLECTIVE and _from_ssr(status, q) != mine:
                    seam = 1
    if seam != 0 and radius > 0:
        total = wp.vec3(0.0)
        weights = float(0.0)
        for dy in range(-radius, radius + 1):
            for dx in range(-radius, radius + 1):
                qx = x + dx
                qy = y + dy
                if qx >= 0 and qy >= 0 and qx < width and qy < height:
                    q = qy * width + qx
                    if gbuffer.object[q] == obj and status[q] != NOT_REFLECTIVE:
                        c = reflection[q]
                        diff = wp.length_sq(c - refl)
                        w = wp.exp(-float(dx * dx + dy * dy) / (2.0 * sigma * sigma)
                                   - diff / (2.0 * SEAM_COLOR_SIGMA * SEAM_COLOR_SIGMA))
                        total += w * c
                        weights += w
        refl = total / weights
    image[pixel] = direct[pixel] + r * refl


def shade_direct(inputs: FrameInputs, frame: FrameBuffers) -> None:
    """Direct shading of every G-buffer pixel (background where nothing was drawn), and the shadow
    rays each pixel traced. Hybrid shadows: the map everywhere, then shadow rays for the pixels where
    it was undecided (trace_undecided_shadows)."""
    # blocks of 128: chosen by benchmarks/kernel_tuning.py (a register cap slowed it instead)
    mode = inputs.lighting.shadow_mode
    wp.launch(_DIRECT_KERNELS[mode], frame.direct.shape[0], block_dim=128,
              inputs=[inputs.gbuffer, inputs.lighting, inputs.geometry],
              outputs=[frame.direct, frame.direct_shadow_rays, frame.shadow_undecided.flags],
              device=frame.direct.device)
    if mode == SHADOW_HYBRID:
        trace_undecided_shadows(inputs, frame)


def trace_undecided_shadows(inputs: FrameInputs, frame: FrameBuffers) -> None:
    """The pixels flagged in `frame.shadow_undecided` listed, and shaded again with shadow rays."""
    selection = frame.shadow_undecided
    list_flagged(selection)
    wp.launch(_shadow_ray_kernel, selection.pixels.shape[0], block_dim=128,
              inputs=[inputs.gbuffer, inputs.lighting, inputs.geometry, selection.pixels, selection.count],
              outputs=[frame.direct, frame.direct_shadow_rays], device=frame.direct.device)


def fill_ssr_failures(inputs: FrameInputs, frame: FrameBuffers) -> None:
    """SSR alone: the pixels it failed on reflect the background."""
    wp.launch(_fill_failures_kernel, frame.status.shape[0], inputs=[frame.status, inputs.lighting.background],
              outputs=[frame.reflection], device=frame.status.device)


def compose(inputs: FrameInputs, blur_radius: int, blur_sigma: float, frame: FrameBuffers) -> None:
    """final = direct + reflectivity x reflection, reflection blurred across SSR/ray-tracing seams."""
    wp.launch(_compose_kernel, frame.image.shape[0],
              inputs=[inputs.gbuffer, frame.status, frame.reflection, frame.direct, frame.width, frame.height,
                      blur_radius, blur_sigma],
              outputs=[frame.image], device=frame.image.device)
