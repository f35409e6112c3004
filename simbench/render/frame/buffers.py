"""What the passes of a frame read and write, handed to them whole (as mujoco_warp hands Model and
Data): `FrameInputs`, this frame's G-buffer and what it is lit and traced against, and
`FrameBuffers`, the per-pixel outputs, allocated once and rewritten every frame."""

from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from simbench.render.bvh.accel import Geometry
from simbench.render.bvh.lbvh import Beam
from simbench.render.frame.pixel_list import PixelList
from simbench.render.frame.types import HYBRID, Hit, PathWork, PinholeView, RayWork
from simbench.render.passes.raster import TILE, GBuffer, tile_of
from simbench.render.passes.shading import Lighting
from simbench.render.passes.shadows import TAPS_OFF_MAP, map_taps_tiles_drawn


@wp.struct
class SSRBuffers:
    """What SSR writes per pixel (FrameBuffers' arrays, handed to its kernel as one)."""

    status: wp.array(dtype=wp.int32)
    reflection: wp.array(dtype=wp.vec3)
    march_work: wp.array(dtype=wp.vec4i)
    hit_point: wp.array(dtype=wp.vec3)
    hit_triangle: wp.array(dtype=wp.int32)
    failed: wp.array(dtype=wp.int32)  # 1 where the fallback takes the pixel (its list's flags, by lane)


@wp.struct
class KeptTurn:
    """How a kept static hit turns a path (as trace_path turns it): the reflectivity of the surface hit
    and the reflection ray it starts there (meaningful where the reflectivity is above 0)."""

    reflectivity: float
    origin: wp.vec3
    direction: wp.vec3


@wp.struct
class KeptReflections:
    """render.reuse_static: per pixel, the static triangle it showed when the static layers were drawn
    (-1: none, or not reflective) and the static path of its reflection: the first hit among the static
    triangles of its reflected ray and, while those hits are reflective, of each reflection ray after it
    (t = 1e30 where a ray hits none), and how each hit turns the path, kept while the camera stays put."""

    surface: wp.array(dtype=wp.int32)
    hit: wp.array2d(dtype=Hit)  # [ray of the path, pixel]: a row per bounce (render.max_bounces)
    turn: wp.array2d(dtype=KeptTurn)  # [ray of the path, pixel]: where its hit sends the next ray


@wp.struct
class KeptFrameBuffers:
    """What a frame of kept reflections alone writes (FrameBuffers' arrays, handed to its kernel as one)."""

    status: wp.array(dtype=wp.int32)
    image: wp.array(dtype=wp.vec3)  # the direct light in, the final image out
    path_work: wp.array(dtype=PathWork)  # per entry of the kept pixels' list


def kept_reflections(pixels: int, bounces: int, device: wp.Device) -> KeptReflections:
    """Buffers for `pixels` pixels' paths of `bounces` rays (1 pixel: none is kept, and kernels look only
    where the buffers reach); none of them kept until they are filled."""
    kept = KeptReflections()
    kept.surface = wp.full(pixels, -1, dtype=wp.int32, device=device)
    kept.hit = wp.zeros((max(bounces, 1), pixels), dtype=Hit, device=device)
    kept.turn = wp.zeros((max(bounces, 1), pixels), dtype=KeptTurn, device=device)
    return kept


@wp.func
def is_kept(kept: KeptReflections, gbuffer: GBuffer, pixel: int) -> bool:
    """Whether the pixel's reflection is kept (reuse_static): it still shows the static surface it
    showed when its reflected ray's first static hit was kept."""
    if pixel >= kept.surface.shape[0]:
        return False
    surface = kept.surface[pixel]
    return surface >= 0 and surface == gbuffer.triangle[pixel]


@wp.struct
class KeptLight:
    """render.reuse_static with shadow maps alone: per pixel of the static list's layer, its direct light
    shaded from the maps' static layers, and per light the map tile its shadow lookup reads
    (shadows.map_taps_tile); a pixel the dynamic list did not reach keeps that light while no such tile
    has the dynamic list drawn into it (kept_light_holds). The same for each kept static hit of its
    reflection's path (kept_hit_light_holds)."""

    color: wp.array(dtype=wp.vec3)  # one element: nothing kept
    map_tile: wp.array2d(dtype=wp.int32)  # [light, pixel]: shadows.map_taps_tile
    hit_color: wp.array2d(dtype=wp.vec3)  # [ray of the path, pixel]: its kept hit's direct shading
    hit_map_tile: wp.array3d(dtype=wp.int32)  # [ray of the path, light, pixel]: where that shading's lookup reads
    map_dirty: wp.array3d(dtype=wp.int32)  # the maps' rasterizer's [light, frame, tile] (Rasterizer.dirty)
    map_tiles_x: int  # of the maps' rasterizer


def kept_light(pixels: int, lights: int, map_dirty: wp.array, map_tiles_x: int, device: wp.Device,
               bounces: int = 0) -> KeptLight:
    """Buffers for `pixels` pixels (1: none is kept) lit by `lights` lights, and for their reflections'
    paths of `bounces` rays, whose maps' tiles (rows of `map_tiles_x`) the dynamic list reached are
    flagged in `map_dirty`."""
    kept = KeptLight()
    kept.color = wp.zeros(pixels, dtype=wp.vec3, device=device)
    kept.map_tile = wp.zeros((max(lights, 1), pixels), dtype=wp.int32, device=device)
    kept.hit_color = wp.zeros((max(bounces, 1), pixels), dtype=wp.vec3, device=device)
    kept.hit_map_tile = wp.zeros((max(bounces, 1), max(lights, 1), pixels), dtype=wp.int32, device=device)
    kept.map_dirty = map_dirty
    kept.map_tiles_x = map_tiles_x
    return kept


@wp.func
def _lookup_holds(kept: KeptLight, light: int, code: int) -> bool:
    """Whether a shadow lookup of light `light` that reads where `code` says (shadows.map_taps_tile)
    reads the map's static layer alone in this frame: no tile it reads has the dynamic list drawn into
    it now (the map's other tiles hold the static layer)."""
    if code == TAPS_OFF_MAP:
        return False
    return code < 0 or not map_taps_tiles_drawn(code, kept.map_tiles_x, kept.map_dirty[light, 1])


@wp.func
def kept_light_holds(kept: KeptLight, pixel: int) -> bool:
    """Whether a pixel showing its kept static surface keeps its direct light in this frame (every
    lookup of it reads the static layers alone)."""
    if kept.color.shape[0] <= 1:
        return False
    for light in range(kept.map_tile.shape[0]):  # noqa: SIM110  (a Warp function: no generators)
        if not _lookup_holds(kept, light, kept.map_tile[light, pixel]):
            return False
    return True


@wp.func
def kept_hit_light_holds(kept: KeptLight, ray: int, pixel: int) -> bool:
    """Whether the kept static hit of ray `ray` of a pixel's kept path keeps its direct light in this
    frame, as kept_light_holds says of the pixel."""
    if kept.color.shape[0] <= 1:
        return False
    for light in range(kept.hit_map_tile.shape[1]):
        if not _lookup_holds(kept, light, kept.hit_map_tile[ray, light, pixel]):
            return False
    return True


@wp.struct
class KeptTiles:
    """render.reuse_static where every reflection and the direct light are kept: per pixel its kept image
    (its static surface's direct light plus its reflection, as a frame shows them where nothing dynamic
    reaches), and per rasterizer tile (raster.TILE pixels a side) what could change it: per ray of its
    pixels' kept paths a Beam holding those rays, and per light the rectangle of map tiles their lookups
    read. A frame shows a tile's kept image where its pixels show their kept surfaces, no beam reaches a
    dynamic triangle and no tile of a rectangle is drawn into (kept_tiles.classify_kept_tiles)."""

    color: wp.array(dtype=wp.vec3)  # [pixel]; one element: nothing kept
    beam: wp.array2d(dtype=Beam)  # [ray of the path, tile]
    map_rect: wp.array2d(dtype=wp.vec4i)  # [light, tile]: map tiles x0, y0, x1, y1 (x0 > x1: none read)
    may_hold: wp.array(dtype=wp.int32)  # [tile]: 0 where a lookup reads off the map, or the rectangles are too large
    candidate: wp.array(dtype=wp.int32)  # [tile]: 1 where this frame may show it (kept_tiles._tile_candidates_kernel)
    holds: wp.array(dtype=wp.int32)  # [tile]: 1 where this frame shows the kept image
    # [test, tile]: this frame's tests, a light's rectangle each and then a ray's beam each: tree nodes
    # visited, map tile flags read, beams and rectangles read
    work: wp.array2d(dtype=wp.vec4i)
    # [ray of the path, tile]: this frame's internal node of the dynamic tree that every dynamic triangle
    # the tile's rays can hit lies under (lbvh.beam_reaches_leaf), where their walks start; NO_DYNAMIC_HIT
    # where they can hit none
    below: wp.array2d(dtype=wp.int32)
    tiles_x: int
    width: int  # of the frame, in pixels


def kept_tiles(width: int, height: int, bounces: int, lights: int, device: wp.Device, keeps: bool) -> KeptTiles:
    """Buffers for a frame of width x height pixels in the rasterizer's tiles, whose pixels' paths have
    `bounces` rays, lit by `lights` lights (keeps=False: one element each, nothing kept)."""
    tiles_x = -(-width // TILE)
    tiles = tiles_x * -(-height // TILE) if keeps else 1
    kept = KeptTiles()
    kept.color = wp.zeros(width * height if keeps else 1, dtype=wp.vec3, device=device)
    kept.beam = wp.zeros((max(bounces, 1), tiles), dtype=Beam, device=device)
    kept.map_rect = wp.zeros((max(lights, 1), tiles), dtype=wp.vec4i, device=device)
    kept.may_hold = wp.zeros(tiles, dtype=wp.int32, device=device)
    kept.candidate = wp.zeros(tiles, dtype=wp.int32, device=device)
    kept.holds = wp.zeros(tiles, dtype=wp.int32, device=device)
    kept.work = wp.zeros((max(lights, 1) + max(bounces, 1), tiles), dtype=wp.vec4i, device=device)
    kept.below = wp.zeros((max(bounces, 1), tiles), dtype=wp.int32, device=device)
    kept.tiles_x = tiles_x
    kept.width = width
    return kept


@wp.func
def tile_holds(kept: KeptTiles, tile: int) -> bool:
    """Whether this frame shows tile `tile`'s kept image (classify_kept_tiles)."""
    return kept.color.shape[0] > 1 and kept.holds[tile] != 0


NO_DYNAMIC_HIT = -1  # KeptTiles.below where a tile's beam reaches no dynamic triangle: its rays trace nothing


@wp.func
def kept_ray_below(kept: KeptTiles, ray: int, pixel: int) -> int:
    """The dynamic tree's node under which ray `ray` of a pixel's kept path can hit anything in this frame
    (KeptTiles.below: NO_DYNAMIC_HIT where none; the root where the tiles are not kept)."""
    if kept.color.shape[0] <= 1:
        return 0
    return kept.below[ray, tile_of(pixel, kept.width, kept.tiles_x)]


@dataclass
class FrameInputs:
    gbuffer: GBuffer
    view: PinholeView
    geometry: Geometry  # both lists' triangles and BVHs
    lighting: Lighting  # materials, lights, shadows, the background
    kept: KeptReflections | None = None  # render.reuse_static (else one pixel's, never kept: no pixel uses it)
    light: KeptLight | None = None  # render.reuse_static with shadow maps alone (else one pixel's, never kept)
    tiles: KeptTiles | None = None  # reflections_all_kept with the light kept (else one element, never kept)
    # reuse_static where no dynamic surface reflects: every reflection a frame shows is kept, so a hybrid
    # frame traces the kept pixels' list and adds their reflections to the image itself (every_reflection_kept)
    reflections_all_kept: bool = False


def every_reflection_kept(inputs: FrameInputs, mode: str) -> bool:
    """Whether a frame of `mode` traces the kept reflections' list and composes them as it traces, so that
    SSR and compose have nothing to do: a hybrid frame where every reflective pixel is a kept static one."""
    return inputs.reflections_all_kept and mode == HYBRID


SEAM_TILE = 8  # pixels a side of the tiles compose classifies before it looks for seams
SEAM_WORK = 4  # compose's work per pixel, in `seams`: tile flags read x SEAM_WORK + 2 (a seam) + 1 (neighbours read)


class FrameBuffers:
    """Per pixel (row-major, height x width) unless said otherwise."""

    def __init__(self, width: int, height: int, device: wp.Device, keeps_reflections: bool = False):
        pixels = width * height
        self.width, self.height = width, height
        # direct shading, shadows included; compose adds the reflections in place: the final image
        self.direct = wp.zeros(pixels, dtype=wp.vec3, device=device)
        self.image = self.direct
        # its shadow rays' work (with shadow maps alone there are none, and nothing writes it)
        self.direct_work = wp.zeros(pixels, dtype=RayWork, device=device)
        self.status = wp.zeros(pixels, dtype=wp.int32, device=device)  # SSR's (frame/types.py)
        self.reflection = wp.zeros(pixels, dtype=wp.vec3, device=device)
        # SSR's march, its work: loop passes (samples, cell tests, descents), depth samples, cell tests,
        # those the cell's nearest depth alone decided
        self.march_work = wp.zeros(pixels, dtype=wp.vec4i, device=device)
        self.ssr_hit_point = wp.zeros(pixels, dtype=wp.vec3, device=device)  # where an SSR_HIT's ray hits
        self.ssr_hit_triangle = wp.zeros(pixels, dtype=wp.int32, device=device)
        self.failures = PixelList(width, height, device)  # SSR's failures: the reflection fallback's work
        self.shadow_undecided = PixelList(width, height, device)  # shadow = "hybrid": the shadow rays' work
        # reuse_static: the pixels whose reflection is kept, listed when the static layers are drawn
        self.kept_pixels = PixelList(*((width, height) if keeps_reflections else (1, 1)), device)
        self.fallback_work = wp.zeros(pixels, dtype=PathWork, device=device)  # per list entry: its rays' work
        self.seams = wp.zeros(pixels, dtype=wp.int32, device=device)  # per reflective pixel: compose's work
        tiles = -(-width // SEAM_TILE) * -(-height // SEAM_TILE)
        self.seam_tiles = wp.zeros(tiles, dtype=wp.int32, device=device)  # per tile: its reflections' kinds
        self.ssr = SSRBuffers()
        self.ssr.status, self.ssr.reflection, self.ssr.march_work = self.status, self.reflection, self.march_work
        self.ssr.hit_point, self.ssr.hit_triangle = self.ssr_hit_point, self.ssr_hit_triangle
        self.ssr.failed = self.failures.flags
        self.kept_frame = KeptFrameBuffers()
        self.kept_frame.status, self.kept_frame.image, self.kept_frame.path_work = (self.status, self.image,
                                                                                  self.fallback_work)
