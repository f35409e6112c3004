"""Shadows, the whole unit: which objects cast them, the shadow maps (the scene rasterized from each
light), their lookup, the test of where a map cannot decide, and the shadow rays (`render.shadow`:
map, raytrace, or hybrid: the map where it decides, a shadow ray where it cannot).

A point light's map looks from its position; a directional light's is a perspective camera
DIRECTIONAL_EYE_RADII radii back along its direction, whose rays diverge by at most atan(1/that): a
shadow lands within a texel of where parallel rays put it. Either map covers only where shadow casters
can be (`caster_bounds`): every shadowed point lies on a light ray through a caster. Floors cast no
shadow: left out of the maps, they neither fill the maps' fragment work nor shadow themselves (no acne).

`visibility_for(mode)` is the one function every shading pass asks whether a light reaches a point.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import warp as wp

from simbench.render.bvh.accel import Geometry, scene_any_hit
from simbench.render.frame.types import (
    RENDER_KERNEL_OPTIONS,
    PinholeView,
    RayWork,
    make_ray,
    offset_ray_origin,
    pinhole_view,
    screen_point,
)
from simbench.render.passes.lights import Lights, light_direction
from simbench.render.passes.raster import TILE, Rasterizer, float_from_bits
from simbench.scene import Camera, Light, RenderScene, TriangleList, triangle_list

wp.set_module_options(RENDER_KERNEL_OPTIONS)

SHADOW_MAP = 0
SHADOW_RAYTRACE = 1
SHADOW_HYBRID = 2  # the map where it decides, a shadow ray where it cannot (shadow_map_undecided)
SHADOW_MODES = (SHADOW_MAP, SHADOW_RAYTRACE, SHADOW_HYBRID)
SHADOW_MODE_OF = {"map": SHADOW_MAP, "raytrace": SHADOW_RAYTRACE, "hybrid": SHADOW_HYBRID}  # render.shadow
DIRECTIONAL_EYE_RADII = 100.0
CONSTANT_BIAS_TEXELS = 0.6
SLOPE_BIAS_TEXELS = 1.0
MAX_BIAS_TEXELS = 4.0


@wp.struct
class ShadowMaps:
    """One square depth map per light, rendered from the light."""

    depth_bits: wp.array2d(dtype=wp.uint32)  # [light, pixel]: view-space z from the light as float32 bits, inf: empty
    views: wp.array(dtype=PinholeView)
    texel: wp.array(dtype=wp.float32)  # world size of one texel at unit depth
    resolution: int
    in_map: wp.array(dtype=wp.int32)  # per object id: 1 if the maps hold its surface (floors are left out)


# --- lookup -------------------------------------------------------------------------------------------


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


NO_MAP_READ = -2  # map_taps_tile: the lookup reads no texel
TAPS_OFF_MAP = -1  # map_taps_tile: some of its texels lie off the map


@wp.func
def map_taps_tile(maps: ShadowMaps, light: int, p: wp.vec3, n: wp.vec3) -> int:
    """Where in light `light`'s map shadow_map_visibility reads at p, in the rasterizer's tiles
    (raster.TILE texels a side): 4 x the tile of its first texel, plus 1 if its texels reach into the
    next tile to the right and 2 if into the next one down (map_taps_tiles_drawn reads it); NO_MAP_READ
    where it reads none, TAPS_OFF_MAP where some lie off the map."""
    z, _depth_bias, s = _map_projection(maps, light, p, n)
    if z <= 0.0:
        return NO_MAP_READ
    x0 = int(wp.floor(s[0] - 0.5))
    y0 = int(wp.floor(s[1] - 0.5))
    if x0 < 0 or y0 < 0 or x0 + 1 >= maps.resolution or y0 + 1 >= maps.resolution:
        return TAPS_OFF_MAP
    tile = (y0 // TILE) * map_tiles_x(maps) + x0 // TILE
    return 4 * tile + wp.where((x0 + 1) // TILE != x0 // TILE, 1, 0) + wp.where((y0 + 1) // TILE != y0 // TILE, 2, 0)


@wp.func
def lookup_tile(lights: Lights, maps: ShadowMaps, light: int, p: wp.vec3, n: wp.vec3, shading: wp.vec3) -> int:
    """Where the shading of p (geometric normal n, `shading` normal) reads light `light`'s map
    (map_taps_tile), or NO_MAP_READ where it asks no lookup (the light behind the surface: the
    shading's own test)."""
    to_light, _dist, _scale = light_direction(lights, light, p)
    if wp.dot(shading, to_light) > 0.0 and wp.dot(n, to_light) > 0.0:
        return map_taps_tile(maps, light, p, n)
    return NO_MAP_READ


@wp.func
def map_tiles_x(maps: ShadowMaps) -> int:
    return (maps.resolution + TILE - 1) // TILE


@wp.func
def map_taps_tiles_drawn(code: int, tiles_x: int, drawn: wp.array(dtype=wp.int32)) -> bool:
    """Whether any tile a lookup reads (`code`: map_taps_tile's, a tile or more) is flagged in `drawn`."""
    tile = code // 4
    right = code % 2
    down = (code // 2) % 2
    for dy in range(down + 1):
        for dx in range(right + 1):
            if drawn[tile + dy * tiles_x + dx] != 0:
                return True
    return False


# Where the map cannot decide (shadow = "hybrid"): taps of the TAPS x TAPS texels around p's projection
# disagree (a shadow edge within a texel or so of p: the map's resolution there), or a tap shadows p
# by less than BAND_BIASES x the bias (acne the bias did not cover, or an occluder nearly touching p).
# A tap within the bias in front of p is p's own surface where the map holds p's object (lit, decided);
# where it does not (a floor), it is an occluder touching p that the bias lets light through.
UNDECIDED_TAPS = 4
BAND_BIASES = 3.0
# Map texels a shaded pixel reads per light: the bilinear PCF's 2 x 2, and hybrid's test (the work model's)
MAP_TEXELS_READ = {SHADOW_MAP: 4, SHADOW_HYBRID: 4 + UNDECIDED_TAPS**2, SHADOW_RAYTRACE: 0}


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


@wp.func
def shadow_undecided(lights: Lights, maps: ShadowMaps, p: wp.vec3, n: wp.vec3, shading: wp.vec3, obj: int) -> int:
    """1 if the map is undecided at p (on object `obj`) for a light that lights it (the shading's
    test), else 0."""
    for i in range(lights.count):
        to_light, _dist, _scale = light_direction(lights, i, p)
        lit_side = wp.dot(shading, to_light) > 0.0 and wp.dot(n, to_light) > 0.0
        if lit_side and shadow_map_undecided(maps, i, p, n, obj):
            return 1
    return 0


# --- the shadow ray, and the choice between map and ray -------------------------------------------------


def _visibility_for(shadow_mode: int):
    """`visibility` with its shadow technique fixed when compiled: code that could trace a shadow ray
    holds the BVH traversal's registers even where it reads a shadow map
    (`benchmarks/kernel_registers.py` counts them)."""

    @wp.func
    def visibility(maps: ShadowMaps, geometry: Geometry, light: int, p: wp.vec3, n: wp.vec3, obj: int,
                   to_light: wp.vec3, dist: float):
        """How much of light `light` (direction to_light, at distance dist) reaches p (geometric normal
        n facing the viewer, on object obj), and the shadow ray's work (types.RayWork; none where the map
        answers): the map's answer, a shadow ray's, or (hybrid) a ray only where the map is undecided."""
        visibility = float(1.0)
        work = RayWork()
        if wp.static(shadow_mode == SHADOW_MAP):
            visibility = shadow_map_visibility(maps, light, p, n)
        else:
            trace = True
            if wp.static(shadow_mode == SHADOW_HYBRID):
                trace = shadow_map_undecided(maps, light, p, n, obj)
            if trace:
                origin = offset_ray_origin(p, n, to_light)
                blocked, work = scene_any_hit(geometry, make_ray(origin, to_light), dist - wp.length(origin - p))
                if blocked:
                    visibility = 0.0
            else:
                visibility = shadow_map_visibility(maps, light, p, n)
        return visibility, work

    return visibility


def per_shadow_mode(make: Callable[[int], object]) -> dict[int, object]:
    """`make(mode)` for every shadow technique: funcs and kernels whose shadow code is fixed when they
    are compiled, looked up by the mode at launch."""
    return {mode: make(mode) for mode in SHADOW_MODES}


VISIBILITY = per_shadow_mode(_visibility_for)


# --- the casters and the maps ----------------------------------------------------------------------------


def static_casters(scene: RenderScene) -> TriangleList:
    """The static list without what casts no shadow (floors): what the shadow maps draw."""
    static = scene.static
    objects = static.triangle_object.numpy()
    keep = scene.casts_shadow[objects] != 0
    faces = static.indices.numpy().reshape(-1, 3)[keep]
    return triangle_list(static.points.numpy(), faces, static.triangle_material.numpy()[keep], objects[keep],
                         static.points.device, crease_deg=0.0)  # depth only: no shading


def caster_bounds(scene: RenderScene, casters: TriangleList) -> tuple[np.ndarray, np.ndarray]:
    """Where shadow casters can be: the static `casters` and the box the dynamic objects can reach. A
    shadow map need cover no more."""
    points = scene.static.points.numpy()
    used = points[casters.indices.numpy()]
    boxes = [used] if len(used) else []
    if scene.dynamic_reach is not None:
        boxes.append(np.array(scene.dynamic_reach))
    if not boxes:
        return points.min(0), points.max(0)
    stacked = np.concatenate(boxes)
    return stacked.min(0), stacked.max(0)


def _square_frustum(eye: np.ndarray, target: np.ndarray, corners: np.ndarray) -> Camera | None:
    """The camera at `eye` aimed at `target` with the narrowest square frustum holding every corner
    (2% margin); None if a corner is not in front of it."""
    aim = Camera(eye, target, np.array([0.0, 0.0, 1.0]), 90.0)
    right, up, forward = aim.basis()
    rel = corners - eye
    depth = rel @ forward
    if np.any(depth <= 1e-6):
        return None
    tan_half = float(np.max(np.maximum(np.abs(rel @ right), np.abs(rel @ up)) / depth)) * 1.02
    return Camera(eye, target, aim.up, 2 * math.degrees(math.atan(tan_half)))


def light_camera(light: Light, lo: np.ndarray, hi: np.ndarray) -> Camera:
    """The light's view of the box [lo, hi]: the narrower of two square frusta holding all eight
    corners, aimed at the box centre or along the mean direction to the corners (at most 150 degrees,
    e.g. for a light inside the box)."""
    centre = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
    eye = light.position if light.kind == "point" else centre - light.direction * DIRECTIONAL_EYE_RADII * radius
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    to_corners = corners - eye
    mean_direction = (to_corners / np.linalg.norm(to_corners, axis=1, keepdims=True)).mean(0)
    candidates = [_square_frustum(eye, target, corners) for target in (centre, eye + mean_direction)]
    fitted = [c for c in candidates if c is not None and c.fov_deg < 150.0]
    if not fitted:
        return Camera(eye, centre, np.array([0.0, 0.0, 1.0]), 150.0)
    return min(fitted, key=lambda c: c.fov_deg)


def _no_maps(device: wp.Device) -> ShadowMaps:
    """Ray-traced shadows: a valid, empty struct."""
    maps = ShadowMaps()
    maps.depth_bits = wp.zeros((1, 1), dtype=wp.uint32, device=device)
    maps.views = wp.zeros(1, dtype=PinholeView, device=device)
    maps.texel = wp.zeros(1, dtype=wp.float32, device=device)
    maps.resolution = 1
    maps.in_map = wp.zeros(1, dtype=wp.int32, device=device)
    return maps


class Shadows:
    """A scene's shadows in one technique (`mode`, render.shadow's): with maps, one depth map per light,
    allocated once and redrawn by `render_maps` from the lists' current vertices."""

    def __init__(self, scene: RenderScene, mode: str, over_static: bool = False):
        self.mode = SHADOW_MODE_OF[mode]
        self.over_static = over_static  # each map: the dynamic list drawn over its kept static layer
        self._static_drawn = False
        self.has_maps = self.mode != SHADOW_RAYTRACE
        device = scene.device
        self.maps = _no_maps(device)
        self.raster = None
        self.caster_triangles = 0
        self.work = wp.zeros((0, 0), dtype=wp.vec3i, device=device)  # the maps' draws' counts (Rasterizer.work)
        self.dirty = wp.zeros((0, 2, 0), dtype=wp.int32, device=device)  # and their tiles (Rasterizer.dirty)
        if not self.has_maps:
            return
        casters = static_casters(scene)
        resolution = scene.config.shadow_map_resolution
        self.cameras = [light_camera(li, *caster_bounds(scene, casters)) for li in scene.lights]
        self.views = [pinhole_view(c, resolution, resolution) for c in self.cameras]
        self.caster_triangles = casters.num_triangles
        lights = len(scene.lights)
        self.raster = Rasterizer((resolution, resolution), casters, scene.dynamic, scene.materials, depth_only=True,
                                 targets=lights)
        self.work, self.dirty = self.raster.work, self.raster.dirty
        self.maps.depth_bits = wp.zeros((len(scene.lights), resolution * resolution), dtype=wp.uint32, device=device)
        self.maps.views = wp.array(self.views, dtype=PinholeView, device=device)
        self.maps.texel = wp.array([2 * math.tan(math.radians(c.fov_deg) / 2) / resolution for c in self.cameras],
                                   dtype=wp.float32, device=device)
        self.maps.resolution = resolution
        self.maps.in_map = wp.array(scene.casts_shadow, dtype=wp.int32, device=device)

    def draw_static_layers(self) -> bool:
        """The static casters' depth in every light's map, kept for `render_maps` (the lights do not
        move: drawn once); whether it was drawn now."""
        if not self.has_maps or not self.over_static or self._static_drawn:
            return False
        for i, view in enumerate(self.views):
            self.raster.draw_static_depth(view, self.maps.depth_bits[i], target=i)
        self._static_drawn = True
        return True

    @property
    def tiles_x(self) -> int:
        """Tiles a row of each map's rasterizer (1 without maps)."""
        return self.raster.tiles_x if self.raster is not None else 1

    def restore_static_layers(self) -> None:
        """Every light's map back to its static layer alone, whole (what the static list's kept light is
        shaded from); the next render_maps draws the dynamic list over it as over any frame's."""
        if self.has_maps and self.over_static:
            for i in range(len(self.views)):
                self.raster.restore_static_depth(self.maps.depth_bits[i], target=i)

    def render_maps(self) -> None:
        """Re-render every light's map from the lists' current vertices (over its static layer, kept)."""
        for i, view in enumerate(self.views):
            if self.over_static:
                self.raster.rasterize_depth_over(view, self.maps.depth_bits[i], target=i)
            else:
                self.raster.rasterize_depth(view, self.maps.depth_bits[i], target=i)


class ShadowMapPass:
    """Every light's shadow map, redrawn from the lists' current vertices (map and hybrid shadows)."""

    name = "shadow_map"

    def __init__(self, shadows: Shadows):
        self.shadows = shadows

    def run(self, mode: str) -> None:
        self.shadows.render_maps()
