"""A frame's work, pass by pass, from its counts (counters.py) and its shape: what each pass touched
(pixels, triangles, fragments, samples, tree nodes, rays) and an estimate of the bytes it read and
wrote. On Warp's CPU device a kernel's threads run one after another, so these figures are what its
time is made of; they are the same on a GPU, so a change in work shows in CI as a change in pixels
does (`simbench bench` keeps them as figures).

The bytes are a model, not a measurement: every array element a pass reads or writes, at its size,
as if none of it came from a cache (the record sizes below), the counters' own writes left out. It
says where the traffic goes and moves when the work does; the GPU's real traffic is lower where
caches serve repeated reads (the trees' upper nodes, neighbouring pixels' G-buffer).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from simbench.render.frame.counters import FrameCounts
from simbench.render.passes.raster import TILE

# Bytes of what the passes read and write (float32 vec3: 12; a BVH node's two child slots: 64).
GBUFFER_READ = 36  # a resolved pixel's surface (raster.stored_surface): triangle, depth (the point), both normals,
# object
GBUFFER_WRITE = 40  # depth, both normals, reflectivity, object, triangle (the background: 16 of them)
MATERIAL = 20  # a triangle's material, its albedo and reflectivity
SURFACE = 28  # a pixel's depth and both normals: where a reflected ray starts
TRIANGLE = 48  # three indices and three vertices
TRIANGLE_SHADING = 124  # a triangle, its corner normals, material and object: shading a hit
SETUP = 112  # a triangle's setup: its vertices in; edges, tile box, tile count and the scan out
TRIANGLE_TILE = 116  # a (triangle, tile) item: the owner search, tile box, edges and vertices of its triangle
NODE = 64  # a traversal step: two child records
KEPT_HIT = 24  # a kept static hit (types.Hit)
KEPT_TURN = 28  # how a kept hit turns its path (buffers.KeptTurn)
PATH_WORK = 28  # a list entry's rays' work (types.PathWork)
BEAM = 52  # a kept tile's bound on a bounce's rays (lbvh.Beam)
LEAF_TEST = 40  # a leaf's vertices and triangle id
MAP_TAP = 4  # a shadow-map texel
PYRAMID_CELL = 12  # an SSR pyramid cell: nearest and farthest depth, 1/z over the reference plane's
NEAREST = 4  # a cell test the nearest depth alone decides
TILE_PIXELS = TILE * TILE  # a rasterizer tile's


@dataclass(frozen=True)
class FrameShape:
    """What a frame's work is proportional to besides its counts."""

    pixels: int
    static_triangles: int
    dynamic_triangles: int
    dynamic_vertices: int
    lights: int
    map_texels: int  # per light; 0 without maps
    caster_triangles: int  # the static triangles the maps draw
    blur_radius: int
    taps_per_light: int  # shadow-map texels a shaded pixel reads per light (shadows.MAP_TEXELS_READ)
    pyramid_levels: int  # SSR's depth pyramid: levels of cells 4^l pixels a side
    seam_tiles: int  # the tiles compose classifies (buffers.SEAM_TILE)
    tiles: int  # the rasterizer's (raster.TILE pixels a side): what kept_tiles.py classifies
    refits: bool  # the dynamic tree is our LBVH, refit each frame
    tile_tests: int = 0  # kept_tiles.py's tests of a tile (a light's rectangle each, a ray's beam each)


def _raster(tiles_tested_written: tuple[int, int, int], triangles: int, fragment_bytes: int) -> dict:
    tiles, tested, written = tiles_tested_written
    return {"triangles": triangles, "triangle_tiles": tiles, "fragments_tested": tested,
            "fragments_written": written, "bytes": triangles * SETUP + tiles * TRIANGLE_TILE + written * fragment_bytes}


def pass_work(counts: FrameCounts, shape: FrameShape, refreshed: bool, static_layers: bool,
              reflections_kept: bool = False) -> dict[str, dict]:
    """Each pass's work in the frame just counted; `static_layers`: the static list's fragments were
    kept from an earlier frame (render.reuse_static), so the frame drew only the dynamic list over them;
    `reflections_kept`: every reflection was a kept one, traced and composed from the kept list
    (buffers.every_reflection_kept), so SSR and compose did nothing."""
    c, s = counts, shape
    n = s.dynamic_triangles if s.refits else 0
    drawn = s.dynamic_triangles if static_layers else s.static_triangles + s.dynamic_triangles
    drawn_casters = (s.dynamic_triangles if static_layers else s.caster_triangles + s.dynamic_triangles) \
        if s.map_texels else 0
    work = {
        "refit": {"leaves": n, "nodes": max(2 * n - 1, 0),
                  "bytes": n * 124 + max(n - 1, 0) * (108 + 2 * 40) + s.dynamic_vertices * 12},
        "raster": {"pixels": s.pixels, **_raster(c.raster, drawn, 16)},
        "shadow_map": {"texels": s.map_texels * s.lights, **_raster(c.maps, drawn_casters * s.lights, 8)},
        "direct": {"pixels": s.pixels, "shaded": c.shaded_pixels, "triangles_read": c.triangle_reads,
                   "shadow_rays": c.any[0]},
        "ssr": {"pixels": s.pixels, "reflective": c.reflective_pixels, "loop_passes": c.march[0],
                "samples": c.march[1], "cell_tests": c.march[2], "cells_passed_by_nearest": c.march[3],
                "warp_loop_passes": c.warp_march_passes},
        "raytrace": {"pixels": c.failed, "rays": c.closest[0], "nodes": c.closest[1], "triangles": c.closest[2],
                     "warp_nodes": c.warp_fallback_nodes},
        "compose": {"pixels": s.pixels, "reflective": c.reflective_pixels, "seam_tile_reads": c.seam_tile_reads,
                    "seam_tested": c.seam_tested, "seam_pixels": c.seam_pixels},
    }
    # direct resolves the G-buffer as it shades: every pixel's colour out, and its shadow-map taps; the
    # shadow rays' traversal is counted where they are traced (direct, SSR hits, the fallback)
    direct = (s.pixels * 12 + c.shaded_pixels * s.lights * s.taps_per_light * MAP_TAP + c.any[1] * NODE
              + c.any[2] * LEAF_TEST)
    # a resolve reads a pixel's triangle only where it differs from that of the last pixel drawn above it
    # in its tile's column (counters._reads_triangle)
    direct += c.triangle_reads * TRIANGLE_SHADING
    if static_layers:  # over kept layers: the tiles the dynamic list reached get the static layer back (each
        # tile row reads its tile's flag: raster._restore_keys_kernel) and are resolved (each tile column, a
        # thread of the direct pass, reads its tile's two flags, and where every reflection is kept whether
        # the tile holds); elsewhere the kept G-buffer is read
        touched, texels = c.dirty_tiles[0] * TILE_PIXELS, c.dirty_tiles[1] * TILE_PIXELS
        work["raster"].update(dirty_tiles=c.dirty_tiles[0])
        work["shadow_map"].update(dirty_tiles=c.dirty_tiles[1])
        work["raster"]["bytes"] += s.pixels // TILE * 4 + touched * 16
        work["shadow_map"]["bytes"] += s.map_texels * s.lights // TILE * 4 + texels * 8
        # a pixel whose light is kept reads it, and per light where its lookup reads and those tiles' flags
        # (up to four: a bound), instead of its surface, its material and its map taps (buffers.kept_light_holds)
        lit = c.kept_light
        untouched = max(c.shaded_pixels - touched - lit, 0)
        columns = s.pixels // TILE
        direct += (columns * (8 + (4 if reflections_kept else 0)) + touched * (8 + GBUFFER_WRITE)
                   + untouched * (GBUFFER_READ + MATERIAL)
                   + lit * (12 + s.lights * (4 + 4 * 4)) - lit * s.lights * s.taps_per_light * MAP_TAP)
        work["direct"].update(kept_light=lit)
        if reflections_kept:  # the tiles classified (kept_tiles.py): each its flags in and its candidacy and
            # answer out, then each test its candidacy in, what it read and its work out; a pixel of a tile
            # that held its kept image in
            nodes, flags, beams, rects = c.tile_work
            direct += (s.tiles * (4 + 8 + 8 + s.tile_tests * (4 + 16)) + nodes * NODE + flags * 4 + beams * BEAM
                       + rects * 16 + c.held[0] * 12)
            work["direct"].update(held_pixels=c.held[0], tile_nodes=nodes)
    else:  # the fragments read and reset; the background's G-buffer written in part
        work["shadow_map"]["bytes"] += s.map_texels * s.lights * 4
        direct += s.pixels * (16 + 16) + c.shaded_pixels * (GBUFFER_WRITE - 16)
    work["direct"]["bytes"] = direct
    levels = sum(s.pixels // 16**k for k in range(1, s.pyramid_levels + 1))
    kept = c.failures.get("static_kept", 0)  # not marched: their surface and status alone
    # per pixel: its depth into the pyramid; reflectivity; status and the fallback's flag out (a
    # reflective pixel's march work too); the flags scanned (read, offsets out) and scattered (read); over
    # kept answers a reflective pixel's kept surface and triangle (buffers.is_kept)
    work["ssr"]["bytes"] = (s.pixels * (4 + 4 + 8 + 12) + levels * PYRAMID_CELL + c.reflective_pixels * 12
                            + (c.reflective_pixels * 8 if static_layers else 0)
                            + (c.reflective_pixels - kept) * (SURFACE + 24 + 28) + kept * 4 + c.march[1] * 4
                            + c.march[3] * NEAREST + (c.march[2] - c.march[3]) * PYRAMID_CELL
                            + (c.ssr_pixels - c.sky_pixels) * (TRIANGLE_SHADING + 32))
    # a hit whose direct light was kept reads that light, its turn and per light where its lookup reads and
    # those tiles' flags (up to four: a bound), instead of its triangle's shading (buffers.kept_hit_light_holds)
    hits_shaded = (c.closest[0] - c.kept_hit_light) * TRIANGLE_SHADING + c.kept_hit_light * (
        12 + KEPT_TURN + s.lights * (4 + 4 * 4))
    work["raytrace"]["bytes"] = (c.failed * (4 + SURFACE + 12 + PATH_WORK) + kept * 28 + c.closest[1] * NODE
                                 + c.closest[2] * LEAF_TEST + hits_shaded)
    work["raytrace"].update(kept_hit_light=c.kept_hit_light)
    blur = (2 * s.blur_radius + 1) ** 2
    # every pixel: its status (twice: the tiles' classification reads them all); a reflective pixel its
    # direct light in and image out (in place), its reflectivity, reflection and object, its tiles' flags,
    # and only where they hold both kinds its 3 x 3 neighbours' object and status
    work["compose"]["bytes"] = (s.pixels * 8 + s.seam_tiles * 4 + c.reflective_pixels * (24 + 32)
                                + c.seam_tile_reads * 4 + c.seam_tested * 9 * 8 + c.seam_pixels * blur * 20)
    if reflections_kept:
        for name in ("ssr", "compose"):
            work[name] = dict.fromkeys(work[name], 0) | {"bytes": 0}
        # per list entry: its pixel, its kept surface and G-buffer triangle (buffers.is_kept), its status and
        # its rays' work out (one of a tile that held: its pixel, its tile's flag, its status out); per pixel
        # traced: its ray (SURFACE), reflectivity, the image in and out; per ray its kept hit (a bound: a
        # path that met a dynamic triangle reads no more of them)
        held, traced = c.held[1], c.entries - c.held[1]
        work["raytrace"]["pixels"] = c.failed - held
        work["raytrace"]["bytes"] = (traced * (4 + 8 + 4 + PATH_WORK) + held * 12
                                     + (c.failed - held) * (SURFACE + 4 + 24) + c.closest[0] * KEPT_HIT + hits_shaded
                                     + c.closest[1] * NODE + c.closest[2] * LEAF_TEST)
    if refreshed:
        tiles, tested, written = c.refresh
        work["static_layers"] = {"triangle_tiles": tiles, "fragments_tested": tested, "fragments_written": written,
                                 "bytes": (s.static_triangles + s.caster_triangles * s.lights) * SETUP
                                 + tiles * TRIANGLE_TILE + written * 16}
    return work


def work_totals(work: dict[str, dict]) -> dict[str, int]:
    """The frame's work in the figures its goals are stated in: fragments tested, SSR samples (depth
    samples and cell tests), tree nodes visited (traced rays, refit, the kept tiles' beams), shadow rays and
    bytes."""
    return {
        "fragments": sum(w.get("fragments_tested", 0) for w in work.values()),
        "ssr_samples": work["ssr"]["samples"] + work["ssr"]["cell_tests"],
        "nodes": work["raytrace"]["nodes"] + work["refit"]["nodes"] + work["direct"].get("tile_nodes", 0),
        "shadow_rays": work["direct"]["shadow_rays"],
        "bytes": sum(w["bytes"] for w in work.values()),
    }


@dataclass
class FrameStats:
    """A rendered frame's figures, derived once from its counters (frame_stats): what `run`, `render`,
    `table`, `bench` and `report` record."""

    mode: str
    ms: dict[str, float]
    ssr_pixels: int  # resolved by SSR: hits, and rays that left the scene (see ssr_sky_pixels)
    ssr_sky_pixels: int  # resolved by SSR as the background (types.SSR_SKY)
    raytraced_pixels: int
    rays_per_bounce: list[int]
    shadow_rays: int
    shadow_undecided_pixels: int = 0  # shadow = "hybrid": pixels the map left to shadow rays
    failures: dict[str, int] = field(default_factory=dict)
    ssr_march_passes: int = 0  # loop passes of every SSR march (samples, cell tests, descents): SSR's work
    bvh_cost: float | None = None  # the refit dynamic tree's SAH cost over its cost when built (simbench only)
    bvh_rebuilds: int = 0  # rebuilds of the dynamic tree so far (render.bvh.rebuild_when_cost_grows)
    work: dict[str, dict] = field(default_factory=dict)  # per pass (pass_work)
    static_refreshed: bool = False  # the static layers were drawn in this frame (render.reuse_static)

    def figures(self) -> dict:
        """The counted figures, as result files name them."""
        return {"ssr_pixels": self.ssr_pixels, "ssr_sky_pixels": self.ssr_sky_pixels,
                "raytraced_pixels": self.raytraced_pixels, "rays_per_bounce": self.rays_per_bounce,
                "shadow_rays": self.shadow_rays, "shadow_undecided_pixels": self.shadow_undecided_pixels,
                "ssr_failures": self.failures, "bvh_cost": self.bvh_cost, "bvh_rebuilds": self.bvh_rebuilds,
                "ssr_march_passes": self.ssr_march_passes, "work": self.work, "work_total": work_totals(self.work),
                "static_refreshed": self.static_refreshed}

    def as_dict(self) -> dict:
        return {"mode": self.mode, "ms": self.ms, **self.figures()}


@dataclass(frozen=True)
class FrameFacts:
    """How the frame that was counted ran."""

    mode: str
    traced: bool  # the fallback ran (not SSR alone)
    hybrid_shadows: bool  # shadow rays went to the pixels the maps left undecided
    measures_cost: bool  # the dynamic tree's cost is its own
    refreshed: bool  # the static layers were drawn in it
    static_layers: bool  # it drew only the dynamic list over kept static layers
    reflections_kept: bool = False  # it traced and composed the kept reflections' list (SSR and compose idle)


def frame_stats(ms: dict[str, float], counts: FrameCounts, shape: FrameShape, facts: FrameFacts) -> FrameStats:
    """The figures of a frame from its counts (`counts.also`: the listed shadow pixels, the dynamic
    tree's cost [now, when built], its rebuilds) and pass times."""
    shadow_undecided, (cost_now, cost_built), rebuilds = counts.also
    return FrameStats(
        mode=facts.mode, ms=ms, ssr_pixels=counts.ssr_pixels, ssr_sky_pixels=counts.sky_pixels,
        raytraced_pixels=counts.failed if facts.traced else 0, rays_per_bounce=counts.rays_per_bounce,
        shadow_rays=counts.any[0], failures=counts.failures, ssr_march_passes=counts.march[0],
        shadow_undecided_pixels=int(shadow_undecided[0]) if facts.hybrid_shadows else 0,
        bvh_cost=float(cost_now / cost_built) if facts.measures_cost else None, bvh_rebuilds=int(rebuilds[0]),
        work=pass_work(counts, shape, facts.refreshed, facts.static_layers, facts.reflections_kept),
        static_refreshed=facts.refreshed,
    )
