"""Direct lighting of a surface point, shared by every pass that shades (G-buffer, ray-traced hits,
reference): Lambert diffuse from point lights (1/r^2) and directional lights, plus ambient, with each
light's visibility from a shadow map or a shadow ray.

Energy split: a surface of reflectivity r shows (1 - r) x its diffuse shading plus r x what it
reflects, so `direct_shading` already carries the (1 - r) factor and the composite is
final = direct + r x reflection.
"""

from __future__ import annotations

import warp as wp

from simbench.render.bvh.accel import Geometry, scene_triangle
from simbench.render.bvh.triangles import shading_normal, triangle_object
from simbench.render.frame.types import RayWork
from simbench.render.passes.lights import Lights, light_direction
from simbench.render.passes.material import MaterialTable, albedo_at
from simbench.render.passes.shadows import VISIBILITY, ShadowMaps, per_shadow_mode

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


@wp.struct
class Lighting:
    """How surfaces are lit and what a ray that escapes sees."""

    materials: MaterialTable
    lights: Lights
    shadow_mode: int  # shadows.SHADOW_MAP, SHADOW_HYBRID (both with maps) or SHADOW_RAYTRACE
    maps: ShadowMaps
    background: wp.vec3


def make_lighting(materials: MaterialTable, lights: Lights, shadow_mode: int, maps: ShadowMaps,
                  background: wp.vec3) -> Lighting:
    out = Lighting()
    out.materials, out.lights, out.shadow_mode, out.maps, out.background = (materials, lights, shadow_mode, maps,
                                                                           background)
    return out


def _direct_shading_for(shadow_mode: int):
    """`direct_shading` with its shadow technique fixed when the kernel is compiled (shadows.VISIBILITY)."""
    visibility = VISIBILITY[shadow_mode]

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
        and the work of the shadow rays traced for it (types.RayWork). Hybrid: a shadow ray only
        where the map is undecided (as every ray-traced hit shades; the G-buffer's pixels go through a
        list instead, see direct.shade_direct)."""
        lights = lighting.lights
        irradiance = wp.vec3(lights.ambient)
        shadow_work = RayWork()
        for i in range(lights.count):
            to_light, dist, scale = light_direction(lights, i, p)
            cos = wp.dot(shading, to_light)
            # a light behind the geometric surface is blocked by the surface itself, whatever the
            # smooth normal says (so no shadow map or ray is asked where its answer is a coin toss)
            if cos > 0.0 and wp.dot(n, to_light) > 0.0:
                seen, work = visibility(lighting.maps, geometry, i, p, n, obj, to_light, dist)
                shadow_work += work
                irradiance += lights.radiance[i] * (cos * scale * seen)
        return (1.0 - reflectivity) * wp.cw_mul(albedo, irradiance), shadow_work

    return direct_shading


DIRECT_SHADING = per_shadow_mode(_direct_shading_for)  # the shading function kernels of each mode call


@wp.func
def hit_surface(geometry: Geometry, materials: MaterialTable, tri: int, p: wp.vec3, d: wp.vec3):
    """The surface at point p of global triangle `tri`, reached along direction d: (the geometric normal
    facing where d came from, the shading normal, the material, the reflectivity), as every ray hit
    sees it: what a reflection turns on and shade_hit shades."""
    v0, v1, v2, material = scene_triangle(geometry, tri)
    ng = wp.normalize(wp.cross(v1 - v0, v2 - v0))
    if wp.dot(ng, d) > 0.0:
        ng = -ng
    ns = shading_normal(geometry.triangles, tri, v0, v1, v2, p, ng)
    return ng, ns, material, materials.reflectivity[material]


def _hit_shading_for(shadow_mode: int):
    direct_shading = DIRECT_SHADING[shadow_mode]

    @wp.func
    def shade_hit(geometry: Geometry, lighting: Lighting, tri: int, p: wp.vec3, d: wp.vec3):
        """Direct shading at point p of global triangle `tri`, reached along direction d, as every ray
        hit is shaded (the fallback's, the reference's, an SSR hit's): (colour, shadow rays, and the
        hit_surface: normals and reflectivity); the shadow rays' work is a types.RayWork."""
        ng, ns, material, r = hit_surface(geometry, lighting.materials, tri, p, d)
        shade, shadow_work = direct_shading(p, ng, ns, triangle_object(geometry.triangles, tri),
                                            albedo_at(lighting.materials, material, p), r, lighting, geometry)
        return shade, shadow_work, ng, ns, r

    return shade_hit


SHADE_HIT = per_shadow_mode(_hit_shading_for)  # a ray hit's shading, per shadow mode
