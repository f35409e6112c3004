"""Shadow maps: the scene rasterized from each light, a depth map per light (PCF lookup in shading.py).

A point light looks from its position at the centre of the scene's bounding sphere with the field of
view that encloses the sphere (at most 150 degrees); a directional light is a perspective camera
DIRECTIONAL_EYE_RADII radii back along its direction, whose rays diverge by at most atan(1/that): a
shadow lands within a texel of where parallel rays put it.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from simbench.render.raster import Rasterizer
from simbench.render.shading import ShadowMaps
from simbench.render.types import PinholeView, pinhole_view
from simbench.scene import Camera, Light, Materials, TriangleList

DIRECTIONAL_EYE_RADII = 100.0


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


class ShadowMapPass:
    """Renders one depth map per light into `maps`; the buffers are allocated once."""

    def __init__(self, lights: list[Light], bounds: tuple[np.ndarray, np.ndarray], resolution: int,
                 static: TriangleList, dynamic: TriangleList, materials: Materials, in_map: np.ndarray):
        """`in_map`: per object id, whether its triangles are among `static` and `dynamic`."""
        device = static.points.device
        self.cameras = [light_camera(li, *bounds) for li in lights]
        self.views = [pinhole_view(c, resolution, resolution) for c in self.cameras]
        self.raster = Rasterizer(resolution, resolution, static, dynamic, materials, depth_only=True)
        self.maps = ShadowMaps()
        self.maps.depth_bits = wp.zeros((len(lights), resolution * resolution), dtype=wp.uint32, device=device)
        self.maps.views = wp.array(self.views, dtype=PinholeView, device=device)
        self.maps.texel = wp.array([2 * math.tan(math.radians(c.fov_deg) / 2) / resolution for c in self.cameras],
                                   dtype=wp.float32, device=device)
        self.maps.resolution = resolution
        self.maps.in_map = wp.array(np.asarray(in_map, np.int32), dtype=wp.int32, device=device)

    def render(self) -> ShadowMaps:
        """Re-render every light's map from the lists' current vertices."""
        for i, view in enumerate(self.views):
            self.raster.rasterize_depth(view, self.maps.depth_bits[i])
        return self.maps
