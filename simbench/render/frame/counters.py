"""A frame's counters, reduced on the device so that `stats()` reads back a few integers, not the
per-pixel buffers: pixels per SSR status, SSR march passes, fallback rays reaching each bounce, shadow rays.

The passes write counts per pixel (or per fallback list entry) without atomics; here a fixed grid of
threads sums strided ranges locally and adds its totals once, so few atomics meet on one address.
The totals and any other small arrays the frame reports come back together: each is copied into its
own pinned host buffer, then one wait for the device, so a frame pays one synchronisation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import warp as wp

from simbench.render.frame.buffers import FrameBuffers
from simbench.render.frame.types import NUM_STATUSES, SSR_HIT, SSR_SKY, STATUS_NAMES

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

MAX_BOUNCES = 16  # the scenario's bound on render.max_bounces
# counts layout: [pixels of each status][rays at bounce 0 .. MAX_BOUNCES - 1][shadow rays][SSR march passes]
_RAYS = NUM_STATUSES
_SHADOW = _RAYS + MAX_BOUNCES
_MARCH = _SHADOW + 1
_NUM_COUNTS = _MARCH + 1
_THREADS = 4096
_Counts = wp.types.vector(length=_NUM_COUNTS, dtype=wp.int32)


@wp.kernel
def _frame_counts_kernel(
    # Data in:
    status: wp.array(dtype=wp.int32),
    march_passes: wp.array(dtype=wp.int32),
    direct_shadow_rays: wp.array(dtype=wp.int32),
    fallback_rays: wp.array(dtype=wp.vec2i),
    fallback_count: wp.array(dtype=wp.int32),
    # In:
    include_fallback: int,
    # Data out:
    counts: wp.array(dtype=wp.int32),
):
    t = wp.tid()
    local = _Counts()
    for pixel in range(t, status.shape[0], _THREADS):
        local[status[pixel]] += 1
        local[_MARCH] += march_passes[pixel]
        local[_SHADOW] += direct_shadow_rays[pixel]
    traced = wp.where(include_fallback != 0, fallback_count[0], 0)
    for i in range(t, traced, _THREADS):
        rays = fallback_rays[i]
        for k in range(wp.min(rays[0], MAX_BOUNCES)):
            local[_RAYS + k] += 1
        local[_SHADOW] += rays[1]
    for j in range(_NUM_COUNTS):
        if local[j] != 0:
            wp.atomic_add(counts, j, local[j])


class FrameCounts(NamedTuple):
    ssr_pixels: int  # resolved by SSR, those that see the background included
    sky_pixels: int  # resolved by SSR as the background
    failed: int  # SSR failures (the fallback's pixels)
    failures: dict[str, int]  # failures by reason
    rays_per_bounce: list[int]  # fallback rays reaching each bounce
    shadow_rays: int
    march_passes: int  # SSR march passes, all pixels
    also: list[np.ndarray]  # the arrays of `also_read`, in order (host copies, valid until the next read)


class FrameCounters:
    """The reduction's output buffer and the host buffers of the read-back, allocated once."""

    def __init__(self, device: wp.Device, also_read: Sequence[wp.array] = ()):
        self._counts = wp.zeros(_NUM_COUNTS, dtype=wp.int32, device=device)
        self._device = device
        self._read = [(a, wp.empty(a.shape, dtype=a.dtype, device="cpu", pinned=device.is_cuda))
                      for a in (self._counts, *also_read)]

    def read(self, frame: FrameBuffers, include_fallback: bool, bounces: int) -> FrameCounts:
        """The last frame's counts, and the arrays of `also_read`: one read-back, which waits for every
        stream of the device."""
        self._counts.zero_()
        wp.launch(_frame_counts_kernel, _THREADS,
                  inputs=[frame.status, frame.march_passes, frame.direct_shadow_rays, frame.fallback_rays,
                          frame.failures.count, int(include_fallback)],
                  outputs=[self._counts], device=self._device)
        for src, host in self._read:
            wp.copy(host, src)
        wp.synchronize_device(self._device)
        c, *also = (host.numpy() for _, host in self._read)
        c = c.astype(np.int64)
        failures = {name: int(c[code]) for code, name in STATUS_NAMES.items()}
        return FrameCounts(int(c[SSR_HIT] + c[SSR_SKY]), int(c[SSR_SKY]), sum(failures.values()), failures,
                           [int(x) for x in c[_RAYS: _RAYS + bounces]], int(c[_SHADOW]), int(c[_MARCH]), also)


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
    ssr_march_passes: int = 0  # loop passes of every SSR march (samples, cell skips, descents): SSR's work
    bvh_cost: float | None = None  # the refit dynamic tree's SAH cost over its cost when built (simbench only)
    bvh_rebuilds: int = 0  # rebuilds of the dynamic tree so far (render.bvh.rebuild_when_cost_grows)

    def figures(self) -> dict:
        """The counted figures, as result files name them."""
        return {"ssr_pixels": self.ssr_pixels, "ssr_sky_pixels": self.ssr_sky_pixels,
                "raytraced_pixels": self.raytraced_pixels, "rays_per_bounce": self.rays_per_bounce,
                "shadow_rays": self.shadow_rays, "shadow_undecided_pixels": self.shadow_undecided_pixels,
                "ssr_failures": self.failures, "bvh_cost": self.bvh_cost, "bvh_rebuilds": self.bvh_rebuilds,
                "ssr_march_passes": self.ssr_march_passes}

    def as_dict(self) -> dict:
        return {"mode": self.mode, "ms": self.ms, **self.figures()}


def frame_stats(mode: str, ms: dict[str, float], counts: FrameCounts, traced: bool, shadow_rays_listed: bool,
                measures_cost: bool) -> FrameStats:
    """The figures of a frame from its counts (`counts.also`: the listed shadow pixels, the dynamic tree's
    cost [now, when built], its rebuilds) and pass times; `traced`: the fallback ran; `shadow_rays_listed`:
    hybrid shadows; `measures_cost`: the tree's cost is its own."""
    shadow_undecided, (cost_now, cost_built), rebuilds = counts.also
    return FrameStats(
        mode=mode, ms=ms, ssr_pixels=counts.ssr_pixels, ssr_sky_pixels=counts.sky_pixels,
        raytraced_pixels=counts.failed if traced else 0, rays_per_bounce=counts.rays_per_bounce,
        shadow_rays=counts.shadow_rays, failures=counts.failures, ssr_march_passes=counts.march_passes,
        shadow_undecided_pixels=int(shadow_undecided[0]) if shadow_rays_listed else 0,
        bvh_cost=float(cost_now / cost_built) if measures_cost else None, bvh_rebuilds=int(rebuilds[0]),
    )
