"""What the passes of a frame read and write, handed to them whole (as mujoco_warp hands Model and
Data): `FrameInputs`, this frame's G-buffer and what it is lit and traced against, and
`FrameBuffers`, the per-pixel outputs, allocated once and rewritten every frame."""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from simbench.render.accel import Geometry
from simbench.render.pixel_list import PixelList
from simbench.render.raster import GBuffer
from simbench.render.shading import Lighting
from simbench.render.types import PinholeView


@dataclass
class FrameInputs:
    gbuffer: GBuffer
    view: PinholeView
    geometry: Geometry  # both lists' triangles and BVHs
    lighting: Lighting  # materials, lights, shadows, the background


class FrameBuffers:
    """Per pixel (row-major, height x width) unless said otherwise."""

    def __init__(self, width: int, height: int, device: wp.Device):
        pixels = width * height
        self.width, self.height = width, height
        self.direct = wp.zeros(pixels, dtype=wp.vec3, device=device)  # direct shading, shadows included
        self.direct_shadow_rays = wp.zeros(pixels, dtype=wp.int32, device=device)
        self.status = wp.zeros(pixels, dtype=wp.int32, device=device)  # SSR's (types.py)
        self.reflection = wp.zeros(pixels, dtype=wp.vec3, device=device)
        self.march_passes = wp.zeros(pixels, dtype=wp.int32, device=device)  # SSR's loop passes: its work
        self.ssr_hit_point = wp.zeros(pixels, dtype=wp.vec3, device=device)  # where an SSR_HIT's ray hits
        self.ssr_hit_triangle = wp.zeros(pixels, dtype=wp.int32, device=device)
        self.failures = PixelList(pixels, device)  # SSR's failures: the reflection fallback's work
        self.shadow_undecided = PixelList(pixels, device)  # shadow = "hybrid": the shadow rays' work
        self.fallback_rays = wp.zeros(pixels, dtype=wp.vec2i, device=device)  # per failure: (reflection, shadow) rays
        self.image = wp.zeros(pixels, dtype=wp.vec3, device=device)
