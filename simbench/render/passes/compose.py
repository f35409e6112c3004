"""Composition: the SSR/ray-traced reflection merge, an edge-aware Gaussian blur over the seams between
the two, and final = direct + reflectivity x reflection, added in place to the direct light, so a pixel
that reflects nothing is neither read nor written.

The blur touches only seam pixels (a reflective pixel next to a pixel of the same object whose
reflection came from the other technique). Tiles of 8 x 8 pixels are classified first by which
reflections they hold, so a pixel whose neighbourhood lies in tiles holding only its own kind reads
one or a few tile flags, not its nine neighbours: most of a reflective floor is SSR's alone.

The blur is a bilateral Gaussian: it averages only pixels of the same object, weighted down by colour
difference, so nothing bleeds across object edges and the reflected picture's own edges stay sharp
while the small steps between SSR and ray tracing fade.
"""

from __future__ import annotations

import warp as wp

from simbench.render.frame.buffers import SEAM_TILE, SEAM_WORK, FrameBuffers, FrameInputs, every_reflection_kept
from simbench.render.frame.types import NOT_REFLECTIVE, RENDER_KERNEL_OPTIONS, SSR_HIT
from simbench.render.passes.raster import GBuffer

wp.set_module_options(RENDER_KERNEL_OPTIONS)


@wp.func
def _from_ssr(status: wp.array(dtype=wp.int32), pixel: int) -> int:
    """1 where the reflection is SSR's approximation. SSR_SKY is not: its background is exactly what
    the ray tracer returns, so there is no seam to hide between it and traced pixels."""
    return wp.where(status[pixel] == SSR_HIT, 1, 0)


SEAM_COLOR_SIGMA = 0.1  # RGB distance at which a neighbour's weight falls to exp(-1/2)
FROM_SSR, FROM_ELSEWHERE = 1, 2  # a tile's flags: it holds reflections of that kind (_from_ssr 1, 0)


@wp.kernel
def _seam_tile_kernel(
    # Data in:
    status: wp.array(dtype=wp.int32),
    # In:
    width: int,
    height: int,
    # Data out:
    tiles: wp.array(dtype=wp.int32),
):
    """One tile: which kinds of reflection its reflective pixels hold."""
    tile = wp.tid()
    tiles_x = (width + SEAM_TILE - 1) // SEAM_TILE
    x0 = (tile % tiles_x) * SEAM_TILE
    y0 = (tile // tiles_x) * SEAM_TILE
    flags = int(0)
    for y in range(y0, wp.min(y0 + SEAM_TILE, height)):
        for x in range(x0, wp.min(x0 + SEAM_TILE, width)):
            q = y * width + x
            if status[q] != NOT_REFLECTIVE:
                flags = flags | wp.where(_from_ssr(status, q) != 0, FROM_SSR, FROM_ELSEWHERE)
    tiles[tile] = flags


@wp.func
def _may_have_seam(tiles: wp.array(dtype=wp.int32), width: int, height: int, x: int, y: int, mine: int):
    """Does a tile under the 3 x 3 neighbourhood of (x, y) hold reflections of the other kind? Returns
    (that, the tile flags read: the pixel's own tile first)."""
    other = wp.where(mine != 0, FROM_ELSEWHERE, FROM_SSR)
    tiles_x = (width + SEAM_TILE - 1) // SEAM_TILE
    own_x = x // SEAM_TILE
    own_y = y // SEAM_TILE
    if (tiles[own_y * tiles_x + own_x] & other) != 0:
        return True, 1
    read = int(1)
    for ty in range(wp.max(y - 1, 0) // SEAM_TILE, wp.min(y + 1, height - 1) // SEAM_TILE + 1):
        for tx in range(wp.max(x - 1, 0) // SEAM_TILE, wp.min(x + 1, width - 1) // SEAM_TILE + 1):
            if tx != own_x or ty != own_y:
                read += 1
                if (tiles[ty * tiles_x + tx] & other) != 0:
                    return True, read
    return False, read


@wp.struct
class SeamBlur:
    radius: int  # pixels; 0: no blur
    sigma: float  # of the Gaussian's distance weight, in pixels


def seam_blur(radius: int, sigma: float) -> SeamBlur:
    blur = SeamBlur()
    blur.radius, blur.sigma = radius, sigma
    return blur


@wp.kernel
def _compose_kernel(
    # Data in:
    gbuffer: GBuffer,
    status: wp.array(dtype=wp.int32),
    reflection: wp.array(dtype=wp.vec3),
    tiles: wp.array(dtype=wp.int32),
    # In:
    width: int,
    height: int,
    blur: SeamBlur,
    # Data out:
    image: wp.array(dtype=wp.vec3),  # the direct light in, the final image out
    seams: wp.array(dtype=wp.int32),  # per reflective pixel, its work (counted): SEAM_WORK
):
    pixel = wp.tid()
    if status[pixel] == NOT_REFLECTIVE:
        return
    r = gbuffer.reflectivity[pixel]
    x = pixel % width
    y = pixel // width
    obj = gbuffer.object[pixel]
    mine = _from_ssr(status, pixel)
    refl = reflection[pixel]
    may, flags_read = _may_have_seam(tiles, width, height, x, y, mine)
    if not may:
        seams[pixel] = SEAM_WORK * flags_read
        image[pixel] = image[pixel] + r * refl
        return
    seam = int(0)
    for dy in range(-1, 2):
        for dx in range(-1, 2):
            qx = x + dx
            qy = y + dy
            if qx >= 0 and qy >= 0 and qx < width and qy < height:
                q = qy * width + qx
                if gbuffer.object[q] == obj and status[q] != NOT_REFLECTIVE and _from_ssr(status, q) != mine:
                    seam = 1
    seams[pixel] = SEAM_WORK * flags_read + 1 + 2 * seam
    radius = blur.radius
    sigma = blur.sigma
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
    image[pixel] = image[pixel] + r * refl


def classify_seam_tiles(frame: FrameBuffers) -> None:
    """Which kinds of reflection (SSR's, or the fallback's and the rest) each 8 x 8 tile holds."""
    wp.launch(_seam_tile_kernel, frame.seam_tiles.shape[0], inputs=[frame.status, frame.width, frame.height],
              outputs=[frame.seam_tiles], device=frame.status.device)


def compose(inputs: FrameInputs, blur: SeamBlur, frame: FrameBuffers) -> None:
    """final = direct + reflectivity x reflection, reflection blurred across SSR/ray-tracing seams, into
    `frame.image`, which holds the direct light until then."""
    classify_seam_tiles(frame)
    wp.launch(_compose_kernel, frame.image.shape[0],
              inputs=[inputs.gbuffer, frame.status, frame.reflection, frame.seam_tiles, frame.width, frame.height,
                      blur],
              outputs=[frame.image, frame.seams], device=frame.image.device)


class ComposePass:
    """The final image: direct light plus the merged, seam-blurred reflections."""

    name = "compose"

    def __init__(self, blur_radius: int, blur_sigma: float, inputs: FrameInputs, frame: FrameBuffers):
        self.blur = seam_blur(blur_radius, blur_sigma)  # made once: the frame loop only launches
        self.inputs, self.frame = inputs, frame

    def run(self, mode: str) -> None:
        if every_reflection_kept(self.inputs, mode):  # the fallback composed the kept reflections
            return
        compose(self.inputs, self.blur, self.frame)
