"""A frame's counters, reduced on the device so that `stats()` reads back a few integers, not the
per-pixel buffers: pixels per SSR status, SSR's march (loop passes, depth samples, pyramid cells), the
rays traced (closest and any hit: rays, tree nodes visited, triangles tested, fallback rays reaching
each bounce), the pixels shaded and blurred, and the rasterizers' (triangle, tile) items, pixels tested
and fragments written.

Two counts are of warps rather than threads: a GPU warp's 32 threads step together, so a warp of
SSR's march takes as many loop passes as its longest march, and a warp of the fallback visits as many
nodes a thread as its deepest traversal. The counted work over the totals of 32 x those maxima
(`warp_*`) says how much of the warps' time does counted work; a change of the order in which
threads take pixels (pixel_list.py) moves these totals where the work itself does not move.

The passes write counts per pixel, per fallback list entry or per rasterizer thread without atomics;
here a fixed grid of threads sums its share of each range locally (types.thread_share: strided on a
GPU, in blocks on the CPU) and adds its totals once, so few atomics meet on one address. The totals
and any other small arrays the frame reports come back together: each is copied into its own pinned
host buffer, then one wait for the device, so a frame pays one synchronisation.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import warp as wp

from simbench.render.frame.buffers import SEAM_WORK, FrameBuffers, KeptLight, KeptTiles, kept_light_holds, tile_holds
from simbench.render.frame.pixel_list import WARP_LANES, lane_pixel, warp_tile_lanes
from simbench.render.frame.types import (
    NOT_REFLECTIVE,
    NUM_STATUSES,
    SSR_HIT,
    SSR_SKY,
    STATIC_KEPT,
    STATUS_NAMES,
    PathWork,
    RayWork,
    thread_share,
    threads_take_blocks,
)
from simbench.render.passes.raster import TILE, FrameFragments, resolves_pixel, tile_of

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

MAX_BOUNCES = 16  # the scenario's bound on render.max_bounces
# The counts' layout: each name's first index (a name of several counts takes that many).
_FIELDS = (("status", NUM_STATUSES), ("bounce_rays", MAX_BOUNCES), ("closest", 3), ("any", 3), ("march", 4),
           ("shaded", 1), ("triangle_reads", 1), ("seams", 3), ("raster", 3), ("maps", 3), ("refresh", 3), ("dirty", 2),
           ("warps", 2), ("entries", 1), ("kept_light", 1), ("kept_hit_light", 1), ("held", 2), ("tile_work", 4))
_AT = {name: sum(size for _, size in _FIELDS[:k]) for k, (name, _) in enumerate(_FIELDS)}
_NUM_COUNTS = sum(size for _, size in _FIELDS)
_STATUS, _BOUNCE, _CLOSEST, _ANY, _MARCH = _AT["status"], _AT["bounce_rays"], _AT["closest"], _AT["any"], _AT["march"]
_SHADED, _SEAMS, _RASTER, _MAPS, _REFRESH = _AT["shaded"], _AT["seams"], _AT["raster"], _AT["maps"], _AT["refresh"]
_DIRTY, _TRIANGLE_READS, _WARPS, _ENTRIES = _AT["dirty"], _AT["triangle_reads"], _AT["warps"], _AT["entries"]
_KEPT_LIGHT, _KEPT_HIT_LIGHT = _AT["kept_light"], _AT["kept_hit_light"]
_HELD, _TILE_WORK = _AT["held"], _AT["tile_work"]
# Which list the frame's reflection rays were traced for (FrameCounters.read's `traced`)
NO_LIST, FAILURES, KEPT_LIST = 0, 1, 2
# The reduction's threads. On a GPU each thread's pixels are a chain of dependent reads, so it takes
# many threads (about one per SSR warp at 1080p) to hide their latency: with a warp per SM it took
# longer than the frame (stats_ms in benchmarks/results/render_h200_*_2026-12-24.json). On the CPU,
# where threads run one after another, few, since each pays for its own totals.
_THREADS = {True: 65536, False: 16}
_Counts = wp.types.vector(length=_NUM_COUNTS, dtype=wp.int64)


@wp.struct
class CountedBuffers:
    """Where the passes leave their counts (the frame's buffers and the rasterizers' work rows)."""

    status: wp.array(dtype=wp.int32)
    triangle: wp.array(dtype=wp.int32)  # the G-buffer's: a shaded pixel has one
    march_work: wp.array(dtype=wp.vec4i)
    direct_work: wp.array(dtype=RayWork)
    seams: wp.array(dtype=wp.int32)
    fallback_work: wp.array(dtype=PathWork)
    fallback_count: wp.array(dtype=wp.int32)  # SSR's failures' list's
    kept_count: wp.array(dtype=wp.int32)  # the kept reflections' list's (reuse_static)
    raster_work: wp.array2d(dtype=wp.vec3i)  # [slot, thread]: slot 0 the frame's draw, 1 the static layer's
    map_work: wp.array2d(dtype=wp.vec3i)  # [slot, thread]: a slot per light, then per light's static layer
    raster_dirty: wp.array3d(dtype=wp.int32)  # [target, frame, tile]: tiles the dynamic list reached over a kept
    map_dirty: wp.array3d(dtype=wp.int32)  # layer, in this frame and the last (Rasterizer.dirty)
    fragments: FrameFragments  # what the direct pass resolved from: over a kept layer, the tiles it resolved
    light: KeptLight  # over a kept layer with shadow maps alone: the direct light kept
    tiles: KeptTiles  # and every reflection kept: the tiles that showed their kept image (kept_tiles.py)
    kept_pixels: wp.array(dtype=wp.int32)  # the kept reflections' list's
    width: int  # of the frame
    ssr_lanes: int  # SSR's threads (pixel_list.warp_tile_lanes)


@wp.func
def _add_rays(local: _Counts, at: int, rays: int, nodes: int, triangles: int) -> _Counts:
    local[at] += wp.int64(rays)
    local[at + 1] += wp.int64(nodes)
    local[at + 2] += wp.int64(triangles)
    return local


@wp.func
def _add_draws(local: _Counts, at: int, work: wp.array2d(dtype=wp.vec3i), first: int, last: int, t: int,
               threads: int, blocks: int) -> _Counts:
    """Rows [first, last) of a rasterizer's work, thread t's share of the thread columns."""
    share = thread_share(t, work.shape[1], threads, blocks)
    for slot in range(first, last):
        for column in range(share[0], share[1], share[2]):
            w = work[slot, column]
            local = _add_rays(local, at, w[0], w[1], w[2])
    return local


@wp.func
def _reads_triangle(b: CountedBuffers, pixel: int, tri: int) -> bool:
    """Whether the direct pass read the triangle of a shaded pixel to resolve it: a thread resolves a tile's
    column top to bottom and keeps the triangle of the last pixel drawn (direct.py), over a kept layer only
    in the tiles the dynamic list reached in this frame or the last."""
    if not resolves_pixel(b.fragments, pixel, b.width):
        return False
    x = pixel % b.width
    y = pixel // b.width
    above = y - 1
    while above >= (y // TILE) * TILE:
        last = b.triangle[above * b.width + x]
        if last >= 0:
            return last != tri
        above -= 1
    return True


@wp.func
def _touched_tiles(dirty: wp.array3d(dtype=wp.int32), t: int, threads: int, blocks: int) -> wp.int64:
    """Tiles, thread t's share of every target's, that either frame's dynamic list reached."""
    count = wp.int64(0)
    share = thread_share(t, dirty.shape[2], threads, blocks)
    for target in range(dirty.shape[0]):
        for tile in range(share[0], share[1], share[2]):
            if dirty[target, 0, tile] != 0 or dirty[target, 1, tile] != 0:
                count += wp.int64(1)
    return count


@wp.kernel
def _frame_counts_kernel(
    # Data in:
    buffers: CountedBuffers,
    # In:
    traced: int,  # the list the reflection rays were traced for: NO_LIST, FAILURES or KEPT_LIST (not composed)
    refreshed: int,  # the static layers drawn in this frame: 1 the camera's, 2 the maps', 3 both
    lights: int,
    threads: int,  # the launch's
    blocks: int,  # 1: a thread's share is a block of consecutive elements (types.thread_share)
    # Data out:
    counts: wp.array(dtype=wp.int64),
):
    t = wp.tid()
    b = buffers
    local = _Counts()
    height = b.status.shape[0] // b.width
    warps = thread_share(t, b.ssr_lanes // WARP_LANES, threads, blocks)
    for warp in range(warps[0], warps[1], warps[2]):  # the pixels as SSR's warps took them
        longest_march = int(0)
        for lane in range(warp * WARP_LANES, warp * WARP_LANES + WARP_LANES):
            pixel = lane_pixel(lane, b.width, height)
            if pixel < 0:  # past the screen's edge
                continue
            s = b.status[pixel]
            local[_STATUS + s] += wp.int64(1)
            tri = b.triangle[pixel]
            if traced == KEPT_LIST and tile_holds(b.tiles, tile_of(pixel, b.width, b.tiles.tiles_x)):
                local[_HELD] += wp.int64(1)  # its kept image shown: not shaded
            elif tri >= 0:
                local[_SHADED] += wp.int64(1)
                if _reads_triangle(b, pixel, tri):
                    local[_TRIANGLE_READS] += wp.int64(1)
                elif not resolves_pixel(b.fragments, pixel, b.width) and kept_light_holds(b.light, pixel):
                    local[_KEPT_LIGHT] += wp.int64(1)  # the direct pass took its kept light
            if s != NOT_REFLECTIVE and s != STATIC_KEPT:  # march_work is written for those SSR looked at
                m = b.march_work[pixel]
                local = _add_rays(local, _MARCH, m[0], m[1], m[2])
                local[_MARCH + 3] += wp.int64(m[3])
                longest_march = wp.max(longest_march, m[0])
            if s != NOT_REFLECTIVE and traced != KEPT_LIST:  # and seams by compose
                seam = b.seams[pixel]  # buffers.SEAM_WORK
                local[_SEAMS] += wp.int64((seam % SEAM_WORK) // 2)
                local[_SEAMS + 1] += wp.int64(seam % 2)
                local[_SEAMS + 2] += wp.int64(seam // SEAM_WORK)
            if b.direct_work.shape[0] > 0:  # the direct pass's shadow rays, and an SSR hit's shading's
                d = b.direct_work[pixel]
                local = _add_rays(local, _ANY, d[0], d[1], d[2])
        local[_WARPS] += wp.int64(WARP_LANES * longest_march)
    entries = int(0)
    if traced == FAILURES:
        entries = b.fallback_count[0]
    elif traced == KEPT_LIST:
        entries = b.kept_count[0]
    if t == 0:
        local[_ENTRIES] += wp.int64(entries)
    warps = thread_share(t, (entries + WARP_LANES - 1) // WARP_LANES, threads, blocks)
    for warp in range(warps[0], warps[1], warps[2]):  # the list's entries as the fallback's warps
        deepest_traversal = int(0)  # took them
        for i in range(warp * WARP_LANES, wp.min(warp * WARP_LANES + WARP_LANES, entries)):
            if traced == KEPT_LIST and tile_holds(b.tiles, tile_of(b.kept_pixels[i], b.width, b.tiles.tiles_x)):
                local[_HELD + 1] += wp.int64(1)  # in its tile's kept image: not traced, no work written
                continue
            path = b.fallback_work[i]
            for k in range(wp.min(path[0], MAX_BOUNCES)):
                local[_BOUNCE + k] += wp.int64(1)
            local = _add_rays(local, _CLOSEST, path[0], path[1], path[2])
            local = _add_rays(local, _ANY, path[3], path[4], path[5])
            local[_KEPT_HIT_LIGHT] += wp.int64(path[6])
            deepest_traversal = wp.max(deepest_traversal, path[1])
        local[_WARPS + 1] += wp.int64(WARP_LANES * deepest_traversal)
    local = _add_draws(local, _RASTER, b.raster_work, 0, 1, t, threads, blocks)
    local = _add_draws(local, _MAPS, b.map_work, 0, lights, t, threads, blocks)
    if traced == KEPT_LIST and b.tiles.color.shape[0] > 1:  # the tiles were classified
        tiles = b.tiles.work.shape[1]
        share = thread_share(t, b.tiles.work.shape[0] * tiles, threads, blocks)
        for slot in range(share[0], share[1], share[2]):
            w = b.tiles.work[slot // tiles, slot % tiles]
            for j in range(4):
                local[_TILE_WORK + j] += wp.int64(w[j])
    local[_DIRTY] += _touched_tiles(b.raster_dirty, t, threads, blocks)
    local[_DIRTY + 1] += _touched_tiles(b.map_dirty, t, threads, blocks)
    if refreshed % 2 == 1:
        local = _add_draws(local, _REFRESH, b.raster_work, 1, 2, t, threads, blocks)
    if refreshed >= 2:
        local = _add_draws(local, _REFRESH, b.map_work, lights, 2 * lights, t, threads, blocks)
    for j in range(_NUM_COUNTS):
        if local[j] != wp.int64(0):
            wp.atomic_add(counts, j, local[j])


class FrameCounts(NamedTuple):
    ssr_pixels: int  # resolved by SSR, those that see the background included
    sky_pixels: int  # resolved by SSR as the background
    failed: int  # SSR failures (the fallback's pixels)
    failures: dict[str, int]  # failures by reason
    reflective_pixels: int  # every pixel SSR looked at (status other than NOT_REFLECTIVE)
    rays_per_bounce: list[int]  # fallback rays reaching each bounce
    closest: tuple[int, int, int]  # the fallback's reflection rays: rays, tree nodes visited, triangles tested
    any: tuple[int, int, int]  # shadow rays, their nodes and triangles
    march: tuple[int, int, int, int]  # SSR's loop passes, depth samples, pyramid cell tests, those decided by
    # the cell's nearest depth alone
    shaded_pixels: int  # pixels the direct pass shaded (not the background)
    triangle_reads: int  # triangles the direct pass read to resolve them (a thread's pixels share most)
    seam_pixels: int  # pixels compose blurred
    seam_tested: int  # pixels whose neighbourhood compose read (their tiles held both kinds of reflection)
    seam_tile_reads: int  # tile flags compose read
    raster: tuple[int, int, int]  # the camera's draw: triangle tiles, pixels tested, fragments written
    maps: tuple[int, int, int]  # the shadow maps' draws, all lights
    refresh: tuple[int, int, int]  # the static layers' draws, when they were redrawn in this frame
    dirty_tiles: tuple[int, int]  # over kept static layers: the camera's, the maps' 8x8 tiles touched
    warp_march_passes: int  # 32 x the longest march of each of SSR's warps (module docstring)
    warp_fallback_nodes: int  # 32 x the deepest traversal of each of the fallback's warps
    entries: int  # of the list the reflection rays were traced for
    kept_light: int  # shaded pixels whose direct light was kept (KeptLight)
    kept_hit_light: int  # reflection rays' hits whose direct light was kept (buffers.kept_hit_light_holds)
    held: tuple[int, int]  # the pixels, and the kept list's entries, of tiles that showed their kept image
    tile_work: tuple[int, int, int, int]  # the tiles' test (KeptTiles.work): tree nodes, map tile flags, beams,
    # rectangles read
    also: list[np.ndarray]  # the arrays of `also_read`, in order (host copies, valid until the next read)


class FrameCounters:
    """The reduction's output buffer and the host buffers of the read-back, allocated once."""

    def __init__(self, device: wp.Device, buffers: CountedBuffers, lights: int, also_read: Sequence[wp.array] = ()):
        self._counts = wp.zeros(_NUM_COUNTS, dtype=wp.int64, device=device)
        self._device = device
        self.buffers = buffers
        self.lights = lights
        self._read = [(a, wp.empty(a.shape, dtype=a.dtype, device="cpu", pinned=device.is_cuda))
                      for a in (self._counts, *also_read)]

    def read(self, traced: int, refreshed: tuple[bool, bool], bounces: int) -> FrameCounts:
        """The last frame's counts, and the arrays of `also_read`: one read-back, which waits for every
        stream of the device. `traced`: the list its reflection rays were traced for (NO_LIST: SSR alone,
        FAILURES, or KEPT_LIST); `refreshed`: the frame drew the camera's and the maps' static layers."""
        self._counts.zero_()
        threads = _THREADS[self._device.is_cuda]
        wp.launch(_frame_counts_kernel, threads,
                  inputs=[self.buffers, traced, int(refreshed[0]) + 2 * int(refreshed[1]), self.lights,
                          threads, int(threads_take_blocks(self._device))],
                  outputs=[self._counts], device=self._device)
        for src, host in self._read:
            wp.copy(host, src)
        wp.synchronize_device(self._device)
        c, *also = (host.numpy() for _, host in self._read)
        c = [int(x) for x in c]
        failures = {name: c[_STATUS + code] for code, name in STATUS_NAMES.items()}

        def three(at: int) -> tuple[int, int, int]:
            return c[at], c[at + 1], c[at + 2]

        reflective = sum(c[_STATUS: _STATUS + NUM_STATUSES]) - c[_STATUS + NOT_REFLECTIVE]
        return FrameCounts(
            ssr_pixels=c[_STATUS + SSR_HIT] + c[_STATUS + SSR_SKY], sky_pixels=c[_STATUS + SSR_SKY],
            failed=sum(failures.values()), failures=failures, reflective_pixels=reflective,
            rays_per_bounce=c[_BOUNCE: _BOUNCE + bounces], closest=three(_CLOSEST), any=three(_ANY),
            march=(*three(_MARCH), c[_MARCH + 3]), shaded_pixels=c[_SHADED], triangle_reads=c[_TRIANGLE_READS],
            seam_pixels=c[_SEAMS],
            seam_tested=c[_SEAMS + 1], seam_tile_reads=c[_SEAMS + 2], raster=three(_RASTER),
            maps=three(_MAPS), refresh=three(_REFRESH), dirty_tiles=(c[_DIRTY], c[_DIRTY + 1]),
            warp_march_passes=c[_WARPS], warp_fallback_nodes=c[_WARPS + 1], entries=c[_ENTRIES],
            kept_light=c[_KEPT_LIGHT], kept_hit_light=c[_KEPT_HIT_LIGHT], held=(c[_HELD], c[_HELD + 1]),
            tile_work=(c[_TILE_WORK], c[_TILE_WORK + 1], c[_TILE_WORK + 2], c[_TILE_WORK + 3]), also=also)


def counted_buffers(frame: FrameBuffers, triangle: wp.array, fragments: FrameFragments,
                    draws: tuple[tuple[wp.array, wp.array], tuple[wp.array, wp.array]],
                    kept: tuple[KeptLight, KeptTiles], shadow_rays: bool = True) -> CountedBuffers:
    """`triangle`: the G-buffer's; `fragments`: what the direct pass resolves from; `draws`: the camera's
    and the maps' rasterizers' (work, dirty) arrays; `kept`: the direct light kept, and the kept tiles;
    `shadow_rays`: whether the passes trace any (not with shadow maps alone, where frame.direct_work is
    neither written nor read)."""
    raster_counts, map_counts = draws
    out = CountedBuffers()
    out.status, out.triangle, out.march_work = frame.status, triangle, frame.march_work
    out.direct_work = frame.direct_work if shadow_rays else frame.direct_work[:0]
    out.seams, out.fallback_work, out.fallback_count = frame.seams, frame.fallback_work, frame.failures.count
    out.kept_count = frame.kept_pixels.count
    (out.raster_work, out.raster_dirty), (out.map_work, out.map_dirty) = raster_counts, map_counts
    out.fragments, out.width, (out.light, out.tiles) = fragments, frame.width, kept
    out.kept_pixels = frame.kept_pixels.pixels
    out.ssr_lanes = warp_tile_lanes(frame.width, frame.height)
    return out
