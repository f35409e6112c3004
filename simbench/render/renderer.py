"""The hybrid renderer of Macedo & Rodrigues, pass by pass, plus the full ray-traced reference.

Frame (`render`): refit the dynamic LBVH (or what the chosen implementation does) -> rasterize the
G-buffer -> shadow maps (shadow = "map" or "hybrid") -> direct shading (hybrid: then shadow rays for the
pixels the maps left undecided) -> SSR with failure status -> compact the
failures -> ray-traced fallback for just those pixels -> composition with the seam blur. No pass
allocates or reads back; counters and pass times stay on the device until `stats()` asks for them.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from simbench.render.accel import SceneAccel
from simbench.render.compose import compose, fill_ssr_failures, shade_direct
from simbench.render.counters import FrameCounters
from simbench.render.frame import FrameBuffers, FrameInputs
from simbench.render.material import material_table
from simbench.render.raster import Rasterizer
from simbench.render.raytrace import trace_fallback, trace_reference
from simbench.render.shading import (
    SHADOW_HYBRID,
    SHADOW_MODE_OF,
    SHADOW_RAYTRACE,
    ShadowMaps,
    make_lighting,
    make_lights,
)
from simbench.render.shadows import ShadowMapPass
from simbench.render.ssr import (
    PYRAMID_LEVELS,
    DepthPyramidBuffers,
    SSRParams,
    list_failures,
    screen_space_reflections,
    shade_ssr_hits,
)
from simbench.render.types import PinholeView, pinhole_view
from simbench.scene import Scene, TriangleList, triangle_list

HYBRID = "hybrid"
SSR_ONLY = "ssr_only"
FORCED_FALLBACK = "forced_fallback"


class PassTimer:
    """Per-pass times: CUDA events on a GPU (read after the frame), synchronised wall time on the CPU."""

    trace = False  # class-wide: when set, every lap synchronises and prints (to find a pass that hangs)

    def __init__(self, device: wp.Device):
        self.device = device
        self.marks: list[tuple[str, object]] = []
        self._events: list[wp.Event] = []  # reused frame after frame: no allocation in the frame loop

    def _now(self):
        if self.device.is_cuda:
            k = len(self.marks)
            if k == len(self._events):
                self._events.append(wp.Event(self.device, enable_timing=True))
            wp.record_event(self._events[k])
            return self._events[k]
        wp.synchronize_device(self.device)
        return time.perf_counter()

    def start(self) -> None:
        self.marks = [("start", self._now())]

    def lap(self, name: str) -> None:
        self.marks.append((name, self._now()))
        if PassTimer.trace:
            wp.synchronize_device(self.device)
            print(f"  pass {name} done", file=sys.stderr, flush=True)

    def milliseconds(self) -> dict[str, float]:
        wp.synchronize_device(self.device)
        out = {}
        for (_, a), (name, b) in zip(self.marks, self.marks[1:]):
            out[name] = wp.get_event_elapsed_time(a, b) if self.device.is_cuda else (b - a) * 1e3
        first, last = self.marks[0][1], self.marks[-1][1]
        out["frame"] = wp.get_event_elapsed_time(first, last) if self.device.is_cuda else (last - first) * 1e3
        return out


@dataclass
class FrameStats:
    mode: str
    ms: dict[str, float]
    ssr_pixels: int  # resolved by SSR: hits, and rays that left the scene (see ssr_sky_pixels)
    ssr_sky_pixels: int  # resolved by SSR as the background (ssr.SSR_SKY)
    raytraced_pixels: int
    rays_per_bounce: list[int]
    shadow_rays: int
    shadow_undecided_pixels: int = 0  # shadow = "hybrid": pixels the map left to shadow rays
    failures: dict[str, int] = field(default_factory=dict)
    ssr_march_passes: int = 0  # loop passes of every SSR march (samples, cell skips, descents): SSR's work
    bvh_cost: float | None = None  # the refit dynamic tree's SAH cost over its cost when built (simbench only)
    bvh_rebuilds: int = 0  # rebuilds of the dynamic tree so far (render.bvh.rebuild_when_cost_grows)

    def as_dict(self) -> dict:
        return {"mode": self.mode, "ms": self.ms, "ssr_pixels": self.ssr_pixels, "ssr_sky_pixels": self.ssr_sky_pixels,
                "raytraced_pixels": self.raytraced_pixels, "rays_per_bounce": self.rays_per_bounce,
                "shadow_rays": self.shadow_rays, "shadow_undecided_pixels": self.shadow_undecided_pixels,
                "ssr_failures": self.failures, "bvh_cost": self.bvh_cost, "bvh_rebuilds": self.bvh_rebuilds,
                "ssr_march_passes": self.ssr_march_passes}


def _no_lap(name: str) -> None:
    pass


def static_casters(scene: Scene) -> TriangleList:
    """The static list without its floors: what the shadow maps draw. A floor shadows nothing above
    it, and left out it neither fills the maps' fragment work nor shadows itself (no acne)."""
    static = scene.static
    objects = static.triangle_object.numpy()
    keep = np.array([shape.casts_shadow for shape in scene.shapes], bool)[objects]
    faces = static.indices.numpy().reshape(-1, 3)[keep]
    return triangle_list(static.points.numpy(), faces, static.triangle_material.numpy()[keep], objects[keep],
                         static.points.device, crease_deg=0.0)  # depth only: no shading


def objects_in_maps(scene: Scene) -> np.ndarray:
    """Per object id (static shapes, then dynamic instances): 1 if the shadow maps draw it."""
    static = [shape.casts_shadow for shape in scene.shapes]
    return np.array(static + [True] * scene.dynamic.count, np.int32)


def shadow_caster_bounds(scene: Scene, casters: TriangleList) -> tuple[np.ndarray, np.ndarray]:
    """Where shadow casters can be: the static `casters` (see static_casters) and the dynamic
    objects' spawn box grown by their size, down to the lowest static point. A shadow map need cover
    no more: every shadowed point lies on a light ray through a caster."""
    points = scene.static.points.numpy()
    used = points[casters.indices.numpy()]
    lowest = points[:, 2].min() if len(points) else 0.0
    dyn = scene.scenario.dynamic
    template = scene.dynamic.template.vertices
    size = float(np.linalg.norm(template.max(0) - template.min(0))) if scene.dynamic.count else 0.0
    boxes = [used] if len(used) else []
    if scene.dynamic.count:
        lo = np.array(dyn.spawn_min) - size
        hi = np.array(dyn.spawn_max) + size
        lo[2] = min(lo[2], lowest)
        boxes.append(np.array([lo, hi]))
    if not boxes:
        return points.min(0), points.max(0)
    stacked = np.concatenate(boxes)
    return stacked.min(0), stacked.max(0)


class HybridRenderer:
    """Owns the ray tracer's structures and every frame buffer of one scene at one resolution.

    `implementation` picks the acceleration structure (accel.IMPLEMENTATIONS); the passes are the same.
    `shadow` replaces the scenario's render.shadow."""

    def __init__(self, scene: Scene, resolution: tuple[int, int] | None = None, implementation: str = "simbench",
                 shadow: str | None = None):
        self.scene = scene
        cfg = scene.scenario.render
        self.width, self.height = resolution or cfg.resolution
        dev = self.device = scene.device
        pixels = self.width * self.height
        self.accel = SceneAccel(scene, implementation)
        self.view = pinhole_view(scene.camera, self.width, self.height)
        self.raster = Rasterizer(self.width, self.height, scene.static, scene.dynamic, scene.materials)
        self.materials = material_table(scene.materials)
        self.lights = make_lights(scene.lights, cfg.ambient, dev)
        self.shadow_mode = SHADOW_MODE_OF[shadow or cfg.shadow]
        self.shadow_pass = None
        if self.shadow_mode != SHADOW_RAYTRACE:
            casters = static_casters(scene)
            self.shadow_pass = ShadowMapPass(scene.lights, shadow_caster_bounds(scene, casters),
                                             cfg.shadow_map_resolution, casters, scene.dynamic, scene.materials,
                                             objects_in_maps(scene))
        self.no_maps = ShadowMaps()  # ray-traced shadows: a valid, empty struct
        self.no_maps.depth_bits = wp.zeros((1, 1), dtype=wp.uint32, device=dev)
        self.no_maps.views = wp.zeros(1, dtype=PinholeView, device=dev)
        self.no_maps.texel = wp.zeros(1, dtype=wp.float32, device=dev)
        self.no_maps.resolution = 1
        self.no_maps.in_map = wp.zeros(1, dtype=wp.int32, device=dev)
        self.geometry = self.accel.geometry
        self.ssr = SSRParams()
        self.ssr.max_steps = cfg.ssr.max_steps
        self.ssr.stride = cfg.ssr.stride
        self.ssr.thickness = cfg.ssr.thickness
        self.ssr.max_distance = cfg.ssr.max_distance
        self.ssr.bounces = cfg.max_bounces
        self.ssr.pyramid_levels = PYRAMID_LEVELS
        self.ssr.resolve_sky = int(cfg.ssr.resolve_sky)
        self.shade_ssr_hits = cfg.ssr.shade_hits
        self.bounces = cfg.max_bounces
        self.blur_radius, self.blur_sigma = cfg.blur.radius, cfg.blur.sigma
        self.background = wp.vec3(*cfg.background)
        self.frame = FrameBuffers(self.width, self.height, dev)
        self.pyramid = DepthPyramidBuffers(self.width, self.height, dev)
        # read back with the counts: the hybrid shadows' pixels, the dynamic tree's cost and its rebuilds
        self.counters = FrameCounters(dev, also_read=[self.frame.shadow_undecided.count, self.accel.dynamic_cost,
                                                      self.accel.rebuilds])
        self.reference_image = wp.zeros(pixels, dtype=wp.vec3, device=dev)
        self.timer = PassTimer(dev)
        self._graph = None  # render_graph's capture
        maps = self.shadow_pass.maps if self.shadow_pass else self.no_maps
        self.lighting = make_lighting(self.materials, self.lights, self.shadow_mode, maps, self.background)
        self.inputs = FrameInputs(self.raster.gbuffer, self.view, self.geometry, self.lighting)
        self.reference_lighting = make_lighting(self.materials, self.lights, SHADOW_RAYTRACE, self.no_maps,
                                                self.background)

    @property
    def gbuffer(self):
        return self.raster.gbuffer

    @property
    def image(self) -> wp.array:
        return self.frame.image

    @property
    def status(self) -> wp.array:
        return self.frame.status

    def render(self, mode: str = HYBRID, timed: bool = True) -> wp.array:
        """One hybrid frame from the scene's current vertex buffers; returns the image (H*W vec3).

        With timed=False no timing events are recorded, so the frame can be captured in a CUDA graph."""
        lap = self.timer.lap if timed else _no_lap
        if timed:
            self.timer.start()
        self.accel.update()  # refit (or rebuild) for this frame's dynamic vertices
        lap("refit")
        self.inputs.gbuffer = self.raster.rasterize(self.view)
        lap("raster")
        if self.shadow_pass:
            self.shadow_pass.render()
            lap("shadow_map")
        shade_direct(self.inputs, self.frame)
        lap("direct")
        screen_space_reflections(self.inputs, self.ssr, self.pyramid, mode == FORCED_FALLBACK, self.frame)
        if self.shade_ssr_hits:
            shade_ssr_hits(self.inputs, self.frame)
        list_failures(self.frame)
        lap("ssr")
        if mode == SSR_ONLY:
            fill_ssr_failures(self.inputs, self.frame)
        else:
            trace_fallback(self.inputs, self.bounces, self.frame)
        lap("raytrace")
        compose(self.inputs, self.blur_radius, self.blur_sigma, self.frame)
        lap("compose")
        self._last_mode = mode
        return self.image

    def render_graph(self, timed: bool = True) -> wp.array:
        """A hybrid frame replayed from a graph captured on first use (a CUDA graph, or Warp's CPU
        capture): the same passes on the same buffers, without the host's per-launch cost. Timed as
        a whole: `stats().ms` holds "graph" and "frame" only."""
        if self._graph is None:
            with wp.ScopedCapture(self.device) as capture:
                self.render(HYBRID, timed=False)
            self._graph = capture.graph
        if timed:
            self.timer.start()
        wp.capture_launch(self._graph)
        if timed:
            self.timer.lap("graph")
        self._last_mode = HYBRID
        return self.image

    def stats(self) -> FrameStats:
        """Counters and pass times of the last `render` (one read-back: call between frames)."""
        traced = self._last_mode != SSR_ONLY
        counts = self.counters.read(self.frame, traced, self.bounces)
        shadow_undecided, (cost_now, cost_built), rebuilds = counts.also
        has_cost = self.accel.implementation == "simbench" and self.scene.dynamic.num_triangles > 0
        return FrameStats(
            mode=self._last_mode, ms=self.timer.milliseconds(), ssr_pixels=counts.ssr_pixels,
            ssr_sky_pixels=counts.sky_pixels, raytraced_pixels=counts.failed if traced else 0,
            rays_per_bounce=counts.rays_per_bounce, shadow_rays=counts.shadow_rays, failures=counts.failures,
            ssr_march_passes=counts.march_passes,
            shadow_undecided_pixels=int(shadow_undecided[0]) if self.shadow_mode == SHADOW_HYBRID else 0,
            bvh_cost=float(cost_now / cost_built) if has_cost else None, bvh_rebuilds=int(rebuilds[0]),
        )

    def render_reference(self) -> wp.array:
        """The full ray-traced image: primary, shadow and reflection rays all traced."""
        self.accel.update()
        trace_reference(self.view, self.geometry, self.reference_lighting, self.bounces, self.reference_image)
        if PassTimer.trace:
            wp.synchronize_device(self.device)
            print("  reference done", file=sys.stderr, flush=True)
        return self.reference_image

    def ssr_mask(self) -> np.ndarray:
        """(H, W) status of the last frame: ssr.SSR_HIT, ssr.NOT_REFLECTIVE or a failure code."""
        return self.status.numpy().reshape(self.height, self.width)

    def to_numpy(self, image: wp.array) -> np.ndarray:
        """(H, W, 3) float RGB clipped to [0, 1]."""
        return np.clip(image.numpy().reshape(self.height, self.width, 3), 0.0, 1.0)

