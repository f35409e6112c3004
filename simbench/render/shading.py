"""Direct lighting of a surface point, shared by every pass that shades (G-buffer, ray-traced hits,
reference): Lambert diffuse from point lights (1/r^2) and directional lights, plus ambient, with each
light's visibility from a shadow map or a shadow ray.

Energy split: a surface of reflectivity r shows (1 - r) x its diffuse shading plus r x what it
reflects, so `direct_shading` already carries the (1 - r) factor and the composite is
final = direct + r x reflection.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import numpy as np
import warp as wp

from simbench.render.accel import Geometry, scene_any_hit, scene_triangle
from simbench.render.material import MaterialTable, albedo_at
from simbench.render.raster import float_from_bits
from simbench.render.triangles import shading_normal, triangle_object
from simbench.render.types import PinholeView, make_ray, offset_ray_origin, screen_point
from simbench.scene import Light

T = TypeVar("T")

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

LIGHT_POINT = 0
LIGHT_DIRECTIONAL = 1
SHADOW_MAP = 0
SHADOW_RAYTRACE = 1
SHADOW_HYBRID = 2  # the map where it decides, a shadow ray where it cannot (shadow_map_undecided)
CONSTANT_BIAS_TEXELS = 0.6
SLOPE_BIAS_TEXELS = 1.0
MAX_BIAS_TEXELS = 4.0


@wp.struct
class Lights:
    kind: wp.array(dtype=wp.int32)
    position: wp.array(dtype=wp.vec3)
    direction: wp.array(dtype=wp.vec3)  # unit, where the light travels
    radiance: wp.array(dtype=wp.vec3)
    count: int
    ambient: float


@wp.struct
class ShadowMaps:
    """One square depth map per light, rendered from the light (see shadows.py)."""

    depth_bits: wp.array2d(dtype=wp.uint32)  # [light, pixel]: view-space z from the light as float32 bits, inf: empty
    views: wp.array(dtype=PinholeView)
    texel: wp.array(dtype=wp.float32)  # world size of one texel at unit depth
    resolution: int
    in_map: wp.array(dtype=wp.int32)  # per object id: 1 if the maps hold its surface (floors are left out)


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


@wp.func
def _map_projection(maps: ShadowMaps, light: int, p: wp.vec3, n: wp.vec3):
    """p seen from light i's map: its depth z (<= 0: behind the map's eye), the depth bias there and
    its position in texels (a map's view is resolution x resolution). Bias policy, slope-scaled:
    (CONSTANT + SLOPE x tan(angle to the light)) texels, at most MAX_BIAS_TEXELS, a texel measured at
    p's depth from the light."""
    view = maps.views[light]
    a = p - view.eye
    z = wp.dot(a, view.forward)
    if z <= 0.0:
        return z, 0.0, wp.vec2(0.0)
    texel = maps.texel[light] * z
    cos = wp.clamp(wp.abs(wp.dot(n, wp.normalize(-a))), 0.05, 1.0)
    tan = wp.sqrt(1.0 - cos * cos) / cos
    depth_bias = texel * wp.min(CONSTANT_BIAS_TEXELS + SLOPE_BIAS_TEXELS * tan, MAX_BIAS_TEXELS)
    return z, depth_bias, screen_point(view, a, z)


@wp.func
def shadow_map_visibility(maps: ShadowMaps, light: int, p: wp.vec3, n: wp.vec3) -> float:
    """Bilinear PCF: the four texels around p's projection, each lit or not, weighted by distance
    (sub-texel edges, a one-texel penumbra); a tap counts as lit within the bias (_map_projection)."""
    z, depth_bias, s = _map_projection(maps, light, p, n)
    if z <= 0.0:
        return 1.0
    fu = s[0] - 0.5
    fv = s[1] - 0.5
    x0 = int(wp.floor(fu))
    y0 = int(wp.floor(fv))
    wx = fu - float(x0)
    wy = fv - float(y0)
    lit = float(0.0)
    for dy in range(2):
        for dx in range(2):
            x = x0 + dx
            y = y0 + dy
            w = wp.where(dx == 1, wx, 1.0 - wx) * wp.where(dy == 1, wy, 1.0 - wy)
            if x < 0 or y < 0 or x >= maps.resolution or y >= maps.resolution:
                lit += w  # outside the map: nothing there casts a shadow
            elif z - depth_bias <= float_from_bits(maps.depth_bits[light, y * maps.resolution + x]):
                lit += w
    return lit


# Where the map cannot decide (shadow = "hybrid"): taps of the TAPS x TAPS texels around p's projection
# disagree (a shadow edge within a texel or so of p: the map's resolution there), or a tap shadows p
# by less than BAND_BIASES x the bias (acne the bias did not cover, or an occluder nearly touching p).
# A tap within the bias in front of p is p's own surface where the map holds p's object (lit, decided);
# where it does not (a floor), it is an occluder touching p that the bias lets light through.
UNDECIDED_TAPS = 4
BAND_BIASES = 3.0


@wp.func
def shadow_map_undecided(maps: ShadowMaps, light: int, p: wp.vec3, n: wp.vec3, obj: int) -> bool:
    """Whether the map's answer at p (on object `obj`) may be wrong: see UNDECIDED_TAPS and
    BAND_BIASES (bias as in shadow_map_visibility)."""
    own_surface_stored = maps.in_map[obj] != 0
    z, depth_bias, s = _map_projection(maps, light, p, n)
    if z <= 0.0:
        return False
    x0 = int(wp.floor(s[0] - 0.5)) - (UNDECIDED_TAPS // 2 - 1)
    y0 = int(wp.floor(s[1] - 0.5)) - (UNDECIDED_TAPS // 2 - 1)
    lit = int(0)
    dark = int(0)
    for dy in range(UNDECIDED_TAPS):
        for dx in range(UNDECIDED_TAPS):
            x = x0 + dx
            y = y0 + dy
            if x < 0 or y < 0 or x >= maps.resolution or y >= maps.resolution:
                lit += 1
            else:
                stored = float_from_bits(maps.depth_bits[light, y * maps.resolution + x])
                if z - depth_bias <= stored:
                    if stored < z and not own_surface_stored:
                        return True
                    lit += 1
                elif z - BAND_BIASES * depth_bias <= stored:
                    return True
                else:
                    dark += 1
    return lit > 0 and dark > 0


@wp.struct
class Lighting:
    """How surfaces are lit and what a ray that escapes sees."""

    materials: MaterialTable
    lights: Lights
    shadow_mode: int  # SHADOW_MAP, SHADOW_HYBRID (both with maps) or SHADOW_RAYTRACE
    maps: ShadowMaps
    background: wp.vec3


def make_lighting(materials: MaterialTable, lights: Lights, shadow_mode: int, maps: ShadowMaps,
                  background: wp.vec3) -> Lighting:
    out = Lighting()
    out.materials, out.lights, out.shadow_mode, out.maps, out.background = (materials, lights, shadow_mode, maps,
                                                                           background)
    return out


def _direct_shading_for(shadow_mode: int):
    """`direct_shading` with its shadow technique fixed when the kernel is compiled: code that could
    trace a shadow ray holds the BVH traversal's registers even where it reads a shadow map
    (`benchmarks/kernel_registers.py` counts them)."""

    @wp.func
    def direct_shading(
        p: wp.vec3,
        n: wp.vec3,
        shading: wp.vec3,
        obj: int,
        albedo: wp.vec3,
        reflectivity: float,
        lighting: Lighting,
        geometry: Geometry,
    ):
        """(1 - reflectivity) x Lambert shading at p (geometric normal n facing the viewer: shadow
        bias and ray offsets; `shading` normal: the cosine; p on object `obj`), shadows included;
        and the number of shadow rays traced for it. Hybrid: a shadow ray only where the map is
        undecided (as every ray-traced hit shades; the G-buffer's pixels go through a list instead,
        see compose.shade_direct)."""
        lights = lighting.lights
        irradiance = wp.vec3(lights.ambient)
        shadow_rays = int(0)
        for i in range(lights.count):
            to_light, dist, scale = light_direction(lights, i, p)
            cos = wp.dot(shading, to_light)
            # a light behind the geometric surface is blocked by the surface itself, whatever the
            # smooth normal says (so no shadow map or ray is asked where its answer is a coin toss)
            if cos > 0.0 and wp.dot(n, to_light) > 0.0:
                visibility = float(1.0)
                if wp.static(shadow_mode == SHADOW_MAP):
                    visibility = shadow_map_visibility(lighting.maps, i, p, n)
                else:
                    trace = True
                    if wp.static(shadow_mode == SHADOW_HYBRID):
                        trace = shadow_map_undecided(lighting.maps, i, p, n, obj)
                    if trace:
                        origin = offset_ray_origin(p, n, to_light)
                        shadow_rays += 1
                        if scene_any_hit(geometry, make_ray(origin, to_light), dist - wp.length(origin - p)):
                            visibility = 0.0
                    else:
                        visibility = shadow_map_visibility(lighting.maps, i, p, n)
                irradiance += lights.radiance[i] * (cos * scale * visibility)
        return (1.0 - reflectivity) * wp.cw_mul(albedo, irradiance), shadow_rays

    return direct_shading


@wp.func
def shadow_undecided(lighting: Lighting, p: wp.vec3, n: wp.vec3, shading: wp.vec3, obj: int) -> int:
    """1 if the map is undecided at p (on object `obj`) for a light that lights it (direct_shading's
    test), else 0."""
    lights = lighting.lights
    for i in range(lights.count):
        to_light, _dist, _scale = light_direction(lights, i, p)
        lit_side = wp.dot(shading, to_light) > 0.0 and wp.dot(n, to_light) > 0.0
        if lit_side and shadow_map_undecided(lighting.maps, i, p, n, obj):
            return 1
    return 0


SHADOW_MODES = (SHADOW_MAP, SHADOW_RAYTRACE, SHADOW_HYBRID)
SHADOW_MODE_OF = {"map": SHADOW_MAP, "raytrace": SHADOW_RAYTRACE, "hybrid": SHADOW_HYBRID}  # render.shadow


def per_shadow_mode(make: Callable[[int], T]) -> dict[int, T]:
    """`make(mode)` for every shadow technique (Lighting.shadow_mode): funcs and kernels whose shadow code
    is fixed when they are compiled, looked up by the mode at launch."""
    return {mode: make(mode) for mode in SHADOW_MODES}


DIRECT_SHADING = per_shadow_mode(_direct_shading_for)  # the shading function kernels of each mode call


def _hit_shading_for(shadow_mode: int):
    direct_shading = DIRECT_SHADING[shadow_mode]

    @wp.func
    def shade_hit(geometry: Geometry, lighting: Lighting, tri: int, p: wp.vec3, d: wp.vec3):
        """Direct shading at point p of global triangle `tri`, reached along direction d, as every ray
        hit is shaded (the fallback's, the reference's, an SSR hit's): (colour, shadow rays, the
        geometric normal facing where d came from, the shading normal, the reflectivity)."""
        v0, v1, v2, material = scene_triangle(geometry, tri)
        ng = wp.normalize(wp.cross(v1 - v0, v2 - v0))
        if wp.dot(ng, d) > 0.0:
            ng = -ng
        ns = shading_normal(geometry.triangles, tri, v0, v1, v2, p, ng)
        r = lighting.materials.reflectivity[material]
        shade, shadow_rays = direct_shading(p, ng, ns, triangle_object(geometry.triangles, tri),
                                            albedo_at(lighting.materials, material, p), r, lighting, geometry)
        return shade, shadow_rays, ng, ns, r

    return shade_hit


SHADE_HIT = per_shadow_mode(_hit_shading_for)  # a ray hit's shading, per shadow mode
