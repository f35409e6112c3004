"""Ray tracing through the static and dynamic LBVHs: the SSR fallback (only the pixels SSR could not
resolve, recursively up to max_bounces) and the full ray-traced reference image.

Bounce policy (shared with SSR): a reflection ray that hits a surface shows that surface's direct
shading; if the surface is reflective and bounces remain, its reflection is traced on and added with
weight r. So with B bounces the reference and the hybrid see the same light paths.
"""

from __future__ import annotations

import warp as wp

from simbench.render.bvh.accel import Geometry, scene_closest_hit
from simbench.render.bvh.lbvh import closest_hit, closest_hit_below
from simbench.render.frame.buffers import (
    NO_DYNAMIC_HIT,
    FrameBuffers,
    FrameInputs,
    KeptFrameBuffers,
    KeptLight,
    KeptReflections,
    KeptTiles,
    KeptTurn,
    every_reflection_kept,
    is_kept,
    kept_hit_light_holds,
    kept_ray_below,
    tile_holds,
)
from simbench.render.frame.pixel_list import ListedPixels, list_flagged, pixel_lane
from simbench.render.frame.types import (
    NOT_REFLECTIVE,
    RENDER_KERNEL_OPTIONS,
    SSR_ONLY,
    STATIC_KEPT,
    Hit,
    PathWork,
    PinholeView,
    Ray,
    RayWork,
    make_ray,
    mirror_direction,
    offset_ray_origin,
    pixel_direction,
    ssr_failed,
)
from simbench.render.passes.material import MaterialTable
from simbench.render.passes.raster import GBuffer, surface_point, tile_of
from simbench.render.passes.shading import SHADE_HIT, Lighting, hit_surface
from simbench.render.passes.shadows import NO_MAP_READ, SHADOW_MAP, SHADOW_RAYTRACE, lookup_tile, per_shadow_mode

wp.set_module_options(RENDER_KERNEL_OPTIONS)


@wp.func
def reflected_ray(view: PinholeView, gbuffer: GBuffer, pixel: int):
    """The mirror ray of a G-buffer pixel, (origin, direction), as every pass that traces it starts it."""
    d = wp.normalize(pixel_direction(view, pixel))
    n = gbuffer.normal[pixel]
    r = mirror_direction(d, gbuffer.shading_normal[pixel], n)
    return offset_ray_origin(surface_point(view, gbuffer.depth[pixel], pixel), n, r), r


@wp.func
def kept_first_hit(geometry: Geometry, kept: Hit, ray: Ray, below: int) -> Hit:
    """A ray's first hit over both lists from its first hit among the static triangles (`kept`), found
    before: the dynamic list traced up to it, as closest_hit_two_lists does after its static walk, from
    the dynamic tree's node `below` (every dynamic triangle the ray can hit lies under it; NO_DYNAMIC_HIT:
    none, so the kept hit stands, unwalked). The work is the dynamic walk's. A dynamic hit's triangle is
    past the static ones (num_static on)."""
    hit = kept
    hit.nodes = 0
    hit.triangles = 0
    if below == NO_DYNAMIC_HIT:
        return hit
    dyn = closest_hit_below(geometry.dynamic_bvh, ray, kept.t, below)
    if dyn.triangle >= 0:
        dyn.triangle = dyn.triangle + geometry.triangles.num_static
        return dyn
    hit.nodes = dyn.nodes
    hit.triangles = dyn.triangles
    return hit


@wp.kernel
def _keep_reflections_kernel(
    # Model:
    view: PinholeView,
    # Data in:
    gbuffer: GBuffer,  # of the static list alone
    geometry: Geometry,
    materials: MaterialTable,
    # In:
    bounces: int,
    # Data out:
    kept: KeptReflections,
    kept_flags: wp.array(dtype=wp.int32),  # by lane (pixel_list.py): 1 where the pixel's reflection is kept
):
    """Per reflective static pixel: its surface and the static path of its reflection, each ray's first
    hit among the static triangles (the walk closest_hit_two_lists starts with) while the hits reflect,
    for up to `bounces` rays, turned as trace_path turns them (and how each hit turned it)."""
    pixel = wp.tid()
    tri = gbuffer.triangle[pixel]
    kept.surface[pixel] = -1
    kept_flags[pixel_lane(pixel, view.width)] = 0
    if tri < 0 or gbuffer.reflectivity[pixel] <= 0.0 or bounces < 1:
        return
    o, d = reflected_ray(view, gbuffer, pixel)
    for k in range(bounces):
        hit = closest_hit(geometry.static_bvh, make_ray(o, d), 1.0e30)
        kept.hit[k, pixel] = hit
        if hit.triangle < 0:
            break
        hp = o + hit.t * d
        ng, ns, _material, r = hit_surface(geometry, materials, hit.triangle, hp, d)
        turn = KeptTurn()
        turn.reflectivity = r
        if r > 0.0:
            d = mirror_direction(d, ns, ng)
            o = offset_ray_origin(hp, ng, d)
            turn.origin = o
            turn.direction = d
        kept.turn[k, pixel] = turn
        if r <= 0.0:
            break
    kept.surface[pixel] = tri
    kept_flags[pixel_lane(pixel, view.width)] = 1


def keep_static_reflections(inputs: FrameInputs, bounces: int, frame: FrameBuffers) -> None:
    """inputs.kept from the G-buffer of the static list alone: each reflective pixel's static path, and
    `frame.kept_pixels`, their list; every pixel's status cleared, since a frame that traces that
    list (buffers.every_reflection_kept) writes only its pixels'."""
    wp.launch(_keep_reflections_kernel, inputs.kept.surface.shape[0],
              inputs=[inputs.view, inputs.gbuffer, inputs.geometry, inputs.lighting.materials, bounces],
              outputs=[inputs.kept, frame.kept_pixels.flags], device=inputs.kept.surface.device)
    list_flagged(frame.kept_pixels)
    frame.status.fill_(NOT_REFLECTIVE)


_map_hit_shading = SHADE_HIT[SHADOW_MAP]


@wp.kernel
def _keep_hit_light_kernel(
    # Model:
    view: PinholeView,
    # Data in:
    gbuffer: GBuffer,  # of the static list alone
    geometry: Geometry,
    lighting: Lighting,  # its maps holding their static layers alone
    kept: KeptReflections,
    # Data out:
    light: KeptLight,
):
    """Each kept static hit of a pixel's kept path: its direct light as trace_path shades it from the
    maps' static layers, and per light the map tile its lookup reads (as the direct light's keep does)."""
    pixel = wp.tid()
    if kept.surface[pixel] < 0:
        return
    lights = lighting.lights
    o, d = reflected_ray(view, gbuffer, pixel)
    for k in range(kept.hit.shape[0]):
        hit = kept.hit[k, pixel]
        if hit.triangle < 0:
            return
        hp = o + hit.t * d
        shade, _work, ng, ns, _r = _map_hit_shading(geometry, lighting, hit.triangle, hp, d)
        light.hit_color[k, pixel] = shade
        for i in range(light.hit_map_tile.shape[1]):
            light.hit_map_tile[k, i, pixel] = NO_MAP_READ
        for i in range(lights.count):
            light.hit_map_tile[k, i, pixel] = lookup_tile(lights, lighting.maps, i, hp, ng, ns)
        turn = kept.turn[k, pixel]
        if turn.reflectivity <= 0.0:
            return
        o = turn.origin
        d = turn.direction


def keep_static_hit_light(inputs: FrameInputs) -> None:
    """inputs.light's kept hits (shadow maps alone): the direct light of every kept static hit of
    inputs.kept, from the maps' static layers (keep_static_reflections first)."""
    wp.launch(_keep_hit_light_kernel, inputs.kept.surface.shape[0],
              inputs=[inputs.view, inputs.gbuffer, inputs.geometry, inputs.lighting, inputs.kept],
              outputs=[inputs.light], device=inputs.kept.surface.device)


def _path_tracer_for(shadow_mode: int):
    """`trace_path` for one shadow mode, fixed when compiled (see shading.DIRECT_SHADING: with shadow
    maps, no shadow-ray traversal holds registers)."""
    shade_hit = SHADE_HIT[shadow_mode]

    @wp.func
    def trace_path(
        geometry: Geometry,
        lighting: Lighting,
        origin: wp.vec3,
        direction: wp.vec3,
        max_rays: int,
        kept: KeptReflections,
        light: KeptLight,
        tiles: KeptTiles,
        pixel: int,
    ):
        """What is seen along a ray, following mirror reflections for up to `max_rays` rays in all: each
        hit adds its direct shading, and a reflective one (r > 0) adds r x what its reflection ray sees.
        `pixel` >= 0: the ray is that pixel's reflection, whose static path is kept: while the path meets
        no dynamic triangle each ray traces the dynamic list alone, up to its kept static hit, from
        where `tiles` says its tile's rays can hit (buffers.kept_ray_below), and its hit's direct light
        and turn are read where `light` holds it (buffers.kept_hit_light_holds). Also
        returns the work (types.RayWork) of the rays traced and of the shadow rays they needed, and the
        hits whose light was kept (counted here, not by atomics)."""
        color = wp.vec3(0.0)
        work = RayWork()
        shadow_work = RayWork()
        kept_shades = int(0)
        weight = float(1.0)
        o = origin
        d = direction
        on_kept_path = pixel >= 0
        for k in range(max_rays):
            hit = Hit()
            if on_kept_path:
                hit = kept_first_hit(geometry, kept.hit[k, pixel], make_ray(o, d), kept_ray_below(tiles, k, pixel))
                on_kept_path = hit.triangle < geometry.triangles.num_static
            else:
                hit = scene_closest_hit(geometry, make_ray(o, d), 1.0e30)
            work += RayWork(1, hit.nodes, hit.triangles)
            if hit.triangle < 0:
                color += weight * lighting.background
                break
            if on_kept_path and kept_hit_light_holds(light, k, pixel):
                color += weight * light.hit_color[k, pixel]
                kept_shades += 1
                turn = kept.turn[k, pixel]
                if turn.reflectivity <= 0.0:
                    break
                weight *= turn.reflectivity
                o = turn.origin
                d = turn.direction
                continue
            hp = o + hit.t * d
            shade, shadows, ng, ns, r = shade_hit(geometry, lighting, hit.triangle, hp, d)
            color += weight * shade
            shadow_work += shadows
            if r <= 0.0:
                break
            weight *= r
            d = mirror_direction(d, ns, ng)
            o = offset_ray_origin(hp, ng, d)
        return color, work, shadow_work, kept_shades

    return trace_path


_TRACE_PATH = per_shadow_mode(_path_tracer_for)


def _reflection_tracer_for(shadow_mode: int):
    trace_path = _TRACE_PATH[shadow_mode]

    @wp.func
    def trace_reflection(view: PinholeView, gbuffer: GBuffer, geometry: Geometry, lighting: Lighting,
                         kept: KeptReflections, light: KeptLight, tiles: KeptTiles, pixel: int, path_kept: int,
                         bounces: int):
        """A G-buffer pixel's reflection, as both list kernels trace it (`path_kept`: the pixel whose kept
        static path it follows, or -1), and the work of its rays and their shadow rays (types.PathWork)."""
        origin, r = reflected_ray(view, gbuffer, pixel)
        color, work, shadow_work, kept_shades = trace_path(geometry, lighting, origin, r, bounces, kept, light,
                                                          tiles, path_kept)
        return color, PathWork(work[0], work[1], work[2], shadow_work[0], shadow_work[1], shadow_work[2],
                               kept_shades)

    return trace_reflection


_TRACE_REFLECTION = per_shadow_mode(_reflection_tracer_for)


FALLBACK_BLOCK = 128  # blocks of 128 and the registers capped: what benchmarks/kernel_tuning.py measured fastest


def _fallback_kernel_for(shadow_mode: int) -> wp.Kernel:
    trace_reflection = _TRACE_REFLECTION[shadow_mode]

    # Registers capped: a traversal waits on memory, so more resident warps hide more of it (the cap
    # benchmarks/kernel_tuning.py measured fastest, in blocks of FALLBACK_BLOCK)
    @wp.kernel(cuda_max_registers=128)
    def _fallback_kernel(
        # Model:
        view: PinholeView,
        # Data in:
        gbuffer: GBuffer,
        geometry: Geometry,
        lighting: Lighting,
        kept: KeptReflections,
        light: KeptLight,
        listed: ListedPixels,
        # In:
        bounces: int,
        # Data out:
        reflection: wp.array(dtype=wp.vec3),
        path_work: wp.array(dtype=PathWork),
    ):
        """Reflection rays for the listed pixels SSR failed on (and those whose reflection is kept:
        the rays of their kept static path trace the dynamic list alone); path_work[i]: the work of list
        entry i's reflection rays and of their shadow rays."""
        i = wp.tid()
        if i >= listed.count[0]:
            return
        pixel = listed.pixels[i]
        path_kept = wp.where(is_kept(kept, gbuffer, pixel), pixel, -1)
        no_tiles = KeptTiles()  # its walks start at the root: the tiles are only tested for the kept list's frames
        color, work = trace_reflection(view, gbuffer, geometry, lighting, kept, light, no_tiles, pixel, path_kept,
                                       bounces)
        reflection[pixel] = color
        path_work[i] = work

    return _fallback_kernel


_FALLBACK_KERNELS = per_shadow_mode(_fallback_kernel_for)


def _kept_reflections_kernel_for(shadow_mode: int) -> wp.Kernel:
    trace_reflection = _TRACE_REFLECTION[shadow_mode]

    @wp.kernel(cuda_max_registers=128)  # as the fallback's
    def _kept_reflections_kernel(
        # Model:
        view: PinholeView,
        # Data in:
        gbuffer: GBuffer,
        geometry: Geometry,
        lighting: Lighting,
        kept: KeptReflections,
        light: KeptLight,
        tiles: KeptTiles,
        listed: ListedPixels,
        # In:
        bounces: int,
        # Data out:
        out: KeptFrameBuffers,
    ):
        """A listed pixel that still shows its kept static surface: its reflection, the rays of its kept
        static path traced through the dynamic list alone (trace_path), added to the image as compose
        adds one no seam touches (there are no SSR reflections to make seams with); one a dynamic
        surface covers now reflects nothing. Each pixel's status, and entry i's rays' work as the
        fallback's; a pixel of a tile that shows its kept image (kept_tiles.py) has its reflection in it
        already, and no work written."""
        i = wp.tid()
        if i >= listed.count[0]:
            return
        pixel = listed.pixels[i]
        if tile_holds(tiles, tile_of(pixel, view.width, tiles.tiles_x)):
            out.status[pixel] = STATIC_KEPT
            return
        if not is_kept(kept, gbuffer, pixel):
            out.status[pixel] = NOT_REFLECTIVE
            out.path_work[i] = PathWork()
            return
        out.status[pixel] = STATIC_KEPT
        color, work = trace_reflection(view, gbuffer, geometry, lighting, kept, light, tiles, pixel, pixel, bounces)
        out.image[pixel] = out.image[pixel] + gbuffer.reflectivity[pixel] * color
        out.path_work[i] = work

    return _kept_reflections_kernel


_KEPT_REFLECTIONS_KERNELS = per_shadow_mode(_kept_reflections_kernel_for)
_trace_path_traced_shadows = _TRACE_PATH[SHADOW_RAYTRACE]  # the reference traces every shadow ray


@wp.kernel
def _reference_kernel(
    # Model:
    view: PinholeView,
    # Data in:
    geometry: Geometry,
    lighting: Lighting,
    # In:
    bounces: int,
    # Data out:
    image: wp.array(dtype=wp.vec3),
):
    """Every pixel fully ray traced: the primary ray and `bounces` reflection rays, with shadow rays."""
    pixel = wp.tid()
    d = wp.normalize(pixel_direction(view, pixel))
    nothing_kept = KeptReflections()  # pixel -1: every ray traced through both lists
    color, _work, _shadow_work, _kept = _trace_path_traced_shadows(geometry, lighting, view.eye, d, bounces + 1,
                                                                   nothing_kept, KeptLight(), KeptTiles(), -1)
    image[pixel] = color


def trace_fallback(inputs: FrameInputs, bounces: int, frame: FrameBuffers) -> None:
    """Ray-traced reflections of the pixels listed in `frame.failures`, into `frame.reflection`; each
    list entry's rays' work into `frame.fallback_work`."""
    failures = frame.failures
    wp.launch(_FALLBACK_KERNELS[inputs.lighting.shadow_mode], failures.pixels.shape[0], block_dim=FALLBACK_BLOCK,
              inputs=[inputs.view, inputs.gbuffer, inputs.geometry, inputs.lighting, inputs.kept, inputs.light,
                      failures.listed, bounces],
              outputs=[frame.reflection, frame.fallback_work], device=failures.pixels.device)


def trace_kept_reflections(inputs: FrameInputs, bounces: int, frame: FrameBuffers) -> None:
    """Every kept reflection (buffers.every_reflection_kept): the pixels of `frame.kept_pixels` traced and
    added to `frame.image`, their statuses into `frame.status`, each entry's rays' work into
    `frame.fallback_work`."""
    kept_pixels = frame.kept_pixels
    wp.launch(_KEPT_REFLECTIONS_KERNELS[inputs.lighting.shadow_mode], kept_pixels.pixels.shape[0],
              block_dim=FALLBACK_BLOCK,
              inputs=[inputs.view, inputs.gbuffer, inputs.geometry, inputs.lighting, inputs.kept, inputs.light,
                      inputs.tiles, kept_pixels.listed, bounces],
              outputs=[frame.kept_frame], device=kept_pixels.pixels.device)


def trace_reference(view: PinholeView, geometry: Geometry, lighting: Lighting, bounces: int, image: wp.array) -> None:
    """The full ray-traced image, one primary ray per pixel centre; its shadows are always traced,
    whatever `lighting.shadow_mode` says."""
    wp.launch(_reference_kernel, image.shape[0], inputs=[view, geometry, lighting, bounces], outputs=[image],
              device=image.device)


@wp.kernel
def _fill_failures_kernel(
    # Data in:
    status: wp.array(dtype=wp.int32),
    # In:
    background: wp.vec3,
    # Data out:
    reflection: wp.array(dtype=wp.vec3),
):
    """SSR alone: a pixel SSR failed on reflects the background (what an SSR-only renderer shows)."""
    pixel = wp.tid()
    if ssr_failed(status[pixel]):
        reflection[pixel] = background


def fill_ssr_failures(inputs: FrameInputs, frame: FrameBuffers) -> None:
    """SSR alone: the pixels it failed on reflect the background."""
    wp.launch(_fill_failures_kernel, frame.status.shape[0], inputs=[frame.status, inputs.lighting.background],
              outputs=[frame.reflection], device=frame.status.device)


class FallbackPass:
    """The reflections SSR failed on, ray traced (SSR alone: the background instead); where every
    reflection is kept, those, composed as they are traced."""

    name = "raytrace"

    def __init__(self, bounces: int, inputs: FrameInputs, frame: FrameBuffers):
        self.bounces, self.inputs, self.frame = bounces, inputs, frame

    def run(self, mode: str) -> None:
        if mode == SSR_ONLY:
            fill_ssr_failures(self.inputs, self.frame)
        elif every_reflection_kept(self.inputs, mode):
            trace_kept_reflections(self.inputs, self.bounces, self.frame)
        else:
            trace_fallback(self.inputs, self.bounces, self.frame)
