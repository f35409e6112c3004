"""The scene's lights as kernels see them: point lights (1/r^2) and directional ones, plus ambient."""

from __future__ import annotations

import numpy as np
import warp as wp

from simbench.scene import Light

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

LIGHT_POINT = 0
LIGHT_DIRECTIONAL = 1


@wp.struct
class Lights:
    kind: wp.array(dtype=wp.int32)
    position: wp.array(dtype=wp.vec3)
    direction: wp.array(dtype=wp.vec3)  # unit, where the light travels
    radiance: wp.array(dtype=wp.vec3)
    count: int
    ambient: float


def make_lights(lights: list[Light], ambient: float, device: wp.Device) -> Lights:
    out = Lights()
    out.kind = wp.array([LIGHT_POINT if li.kind == "point" else LIGHT_DIRECTIONAL for li in lights],
                        dtype=wp.int32, device=device)
    out.position = wp.array(np.array([li.position for li in lights], np.float32), dtype=wp.vec3, device=device)
    out.direction = wp.array(np.array([li.direction for li in lights], np.float32), dtype=wp.vec3, device=device)
    out.radiance = wp.array(np.array([li.radiance for li in lights], np.float32), dtype=wp.vec3, device=device)
    out.count = len(lights)
    out.ambient = ambient
    return out


@wp.func
def light_direction(lights: Lights, i: int, p: wp.vec3):
    """Unit direction from p to light i, its distance (inf for directional) and irradiance scale."""
    if lights.kind[i] == LIGHT_POINT:
        to_light = lights.position[i] - p
        dist = wp.length(to_light)
        return to_light / dist, dist, 1.0 / (dist * dist)
    return -lights.direction[i], 1.0e30, 1.0
