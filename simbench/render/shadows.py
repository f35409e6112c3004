"""Shadow maps: the scene rasterized from each light, a depth map per light (PCF lookup in shading.py).

A point light looks from its position at the centre of the scene's bounding sphere with the field of
view that encloses the sphere (at most 150 degrees); a directional light is a distant perspective
camera three radii back along its direction (a 39-degree view, nearly parallel rays).
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from simbench.render.raster import PinholeView, Rasterizer, pinhole_view
from simbench.render.shading import ShadowMaps
from simbench.scene import Camera, Light, Materials, TriangleList


def light_camera(light: Light, centre: np.ndarray, radius: float) -> Camera:
    if light.kind == "point":
        dist = float(np.linalg.norm(centre - light.position))
        fov = 150.0 if dist <= radius * 1.05 else min(150.0, 2 * math.degrees(math.asin(radius / dist)) * 1.05)
        return Camera(light.position, centre, np.array([0.0, 0.0, 1.0]), fov)
    eye = centre - light.direction * 3 * radius
    return Camera(eye, centre, np.array([0.0, 0.0, 1.0]), 2 * math.degrees(math.asin(1 / 3)) * 1.05)


class ShadowMapPass:
    """Renders one depth map per light into `maps`; the buffers are allocated once."""

    def __init__(self, lights: list[Light], bounds: tuple[np.ndarray, np.ndarray], resolution: int,
                 static: TriangleList, dynamic: TriangleList, materials: Materials):
        device = static.points.device
        lo, hi = bounds
        centre = (lo + hi) / 2
        radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
        self.cameras = [light_camera(li, centre, radius) for li in lights]
        self.views = [pinhole_view(c, resolution, resolution) for c in self.cameras]
        self.raster = Rasterizer(resolution, resolution, static, dynamic, materials, depth_only=True)
        self.maps = ShadowMaps()
        self.maps.depth = wp.zeros((len(lights), resolution * resolution), dtype=wp.float32, device=device)
        self.maps.views = wp.array(self.views, dtype=PinholeView, device=device)
        self.maps.texel = wp.array([2 * math.tan(math.radians(c.fov_deg) / 2) / resolution for c in self.cameras],
                                   dtype=wp.float32, device=device)
        self.maps.resolution = resolution

    def render(self) -> ShadowMaps:
        """Re-render every light's map from the lists' current vertices."""
        for i, view in enumerate(self.views):
            self.raster.rasterize_depth(view, self.maps.depth[i])
        return self.maps
