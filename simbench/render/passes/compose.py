"""Composition: the SSR/ray-traced reflection merge, an edge-aware Gaussian blur over the seams between
the two, and final = direct + reflectivity x reflection.

The blur touches only seam pixels (a reflective pixel next to a pixel of the same object whose
reflection came from the other technique). It is a bilateral Gaussian: it averages only pixels of
the same object, weighted down by colour difference, so nothing bleeds across object edges and the
reflected picture's own edges stay sharp while the small steps between SSR and ray tracing fade.
"""

from __future__ import annotations

import warp as wp

from simbench.render.frame.buffers import FrameBuffers, FrameInputs
from simbench.render.frame.types import NOT_REFLECTIVE, SSR_HIT
from simbench.render.passes.raster import GBuffer

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


@wp.func
def _from_ssr(status: wp.array(dtype=wp.int32), pixel: int) -> int:
    """1 where the reflection is SSR's approximation. SSR_SKY is not: its background is exactly what
    the ray tracer returns, so there is no seam to hide between it and traced pixels."""
    return wp.where(status[pixel] == SSR_HIT, 1, 0)


SEAM_COLOR_SIGMA = 0.1  # RGB distance at which a neighbour's weight falls to exp(-1/2)


@wp.kernel
def _compose_kernel(
    # Data in:
    gbuffer: GBuffer,
    status: wp.array(dtype=wp.int32),
    reflection: wp.array(dtype=wp.vec3),
    direct: wp.array(dtype=wp.vec3),
    # In:
    width: int,
    height: int,
    radius: int,
    sigma: float,
    # Data out:
    image: wp.array(dtype=wp.vec3),
    seams: wp.array(dtype=wp.int32),  # per reflective pixel: 1 where it was blurred (its work, counted)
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
    seams[pixel] = seam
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


def compose(inputs: FrameInputs, blur_radius: int, blur_sigma: float, frame: FrameBuffers) -> None:
    """final = direct + reflectivity x reflection, reflection blurred across SSR/ray-tracing seams."""
    wp.launch(_compose_kernel, frame.image.shape[0],
              inputs=[inputs.gbuffer, frame.status, frame.reflection, frame.direct, frame.width, frame.height,
                      blur_radius, blur_sigma],
              outputs=[frame.image, frame.seams], device=frame.image.device)


class ComposePass:
    """The final image: direct light plus the merged, seam-blurred reflections."""

    name = "compose"

    def __init__(self, blur_radius: int, blur_sigma: float, inputs: FrameInputs, frame: FrameBuffers):
        self.blur_radius, self.blur_sigma = blur_radius, blur_sigma
        self.inputs, self.frame = inputs, frame

    def run(self, mode: str) -> None:
        compose(self.inputs, self.blur_radius, self.blur_sigma, self.frame)
