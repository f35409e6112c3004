"""The hybrid renderer of Macedo & Rodrigues: its passes in order, plus the full ray-traced reference.

A frame runs `self.passes` in order, each timed as a lap: refit the dynamic LBVH (or what the chosen
implementation does) -> shadow maps (shadow = "map" or "hybrid") -> rasterize each pixel's nearest
fragment -> resolve the G-buffer and shade its direct light, in one pass (hybrid: then shadow rays for
the pixels the maps left undecided) -> SSR with failure status and the list of its failures ->
ray-traced fallback for just those pixels -> composition with the seam blur. A pass is a module's class
with a `name` and `run(mode)`; no pass allocates or reads back, and the counters and pass times stay
on the device until `stats()` asks for them.
"""

from __future__ import annotations

import sys

import numpy as np
import warp as wp

from simbench.errors import InputError
from simbench.render.bvh.accel import RefitPass, TwoTreesRefit, make_accel
from simbench.render.frame.buffers import (
    FrameBuffers,
    FrameInputs,
    every_reflection_kept,
    kept_light,
    kept_reflections,
    kept_tiles,
)
from simbench.render.frame.counters import FAILURES, KEPT_LIST, NO_LIST, FrameCounters, counted_buffers
from simbench.render.frame.launches import device_operations
from simbench.render.frame.timer import PassTimer
from simbench.render.frame.types import HYBRID, SSR_ONLY, pinhole_view
from simbench.render.frame.work import FrameFacts, FrameShape, FrameStats, frame_stats
from simbench.render.passes.compose import ComposePass
from simbench.render.passes.direct import DirectPass, keep_static_light
from simbench.render.passes.kept_tiles import keep_static_tiles
from simbench.render.passes.lights import make_lights
from simbench.render.passes.material import material_table
from simbench.render.passes.raster import Rasterizer, RasterPass
from simbench.render.passes.raytrace import (
    FallbackPass,
    keep_static_hit_light,
    keep_static_reflections,
    trace_reference,
)
from simbench.render.passes.shading import make_lighting
from simbench.render.passes.shadows import (
    MAP_TEXELS_READ,
    SHADOW_HYBRID,
    SHADOW_MAP,
    SHADOW_RAYTRACE,
    ShadowMapPass,
    Shadows,
)
from simbench.render.passes.ssr import PYRAMID_LEVELS, SSRParams, SSRPass, reference_plane
from simbench.scenario import RenderConfig
from simbench.scene import Camera, RenderScene


def _no_lap(name: str) -> None:
    pass


# Device bytes a frame keeps per pixel: the frame buffers (FrameBuffers), the G-buffer, the fragment
# keys, the reference image and the depth pyramid; with kept static layers their keys, the kept surface
# and list, and a kept hit and turn per ray of a reflection's path.
BYTES_PER_PIXEL = 185
KEPT_BYTES_PER_PIXEL = 24
KEPT_HIT_BYTES = 24 + 28  # types.Hit, buffers.KeptTurn
KEPT_LIGHT_BYTES = 12  # with shadow maps alone: a pixel's kept light and each kept hit's, and 4 per light each
KEPT_IMAGE_BYTES = 12  # and a pixel's kept image
# per kept tile (buffers.KeptTiles), per ray of a path: its beam, its node and a test's work; per light: its
# rectangle and a test's work; its flags
KEPT_TILE_RAY_BYTES, KEPT_TILE_LIGHT_BYTES, KEPT_TILE_BYTES = 52 + 4 + 16, 16 + 16, 12
HOST_BYTES_PER_PIXEL = 48  # the images a run reads back and writes (RGB float32, PNG bytes)


def frame_memory(config: RenderConfig, lights: int) -> int:
    """The bytes one renderer of `config` allocates, and what reading its images back takes on the host."""
    w, h = config.resolution
    kept = KEPT_BYTES_PER_PIXEL + KEPT_HIT_BYTES * max(config.max_bounces, 1) if config.reuse_static else 0
    if config.reuse_static and config.shadow == "map":
        kept += (KEPT_LIGHT_BYTES + 4 * lights) * (1 + max(config.max_bounces, 1)) + KEPT_IMAGE_BYTES
        tile = (KEPT_TILE_RAY_BYTES * max(config.max_bounces, 1) + KEPT_TILE_LIGHT_BYTES * max(lights, 1)
                + KEPT_TILE_BYTES)
        kept += -(-tile // 64)  # a tile's, per pixel
    per_pixel = BYTES_PER_PIXEL + kept + HOST_BYTES_PER_PIXEL
    maps = lights * config.shadow_map_resolution**2 * (8 if config.reuse_static else 4)
    return w * h * per_pixel + maps


def dynamic_reflects(scene: RenderScene) -> bool:
    """Whether any dynamic triangle's material is reflective."""
    used = np.unique(scene.dynamic.triangle_material.numpy())
    return bool(np.any(scene.materials.reflectivity.numpy()[used] > 0.0))


def ssr_params(scene: RenderScene) -> SSRParams:
    cfg = scene.config
    params = SSRParams()
    params.max_steps = cfg.ssr.max_steps
    params.stride = cfg.ssr.stride
    params.thickness = cfg.ssr.thickness
    params.max_distance = cfg.ssr.max_distance
    params.bounces = cfg.max_bounces
    params.pyramid_levels = PYRAMID_LEVELS
    params.resolve_sky = int(cfg.ssr.resolve_sky)
    params.reference_plane = reference_plane(scene.static.points.numpy(), scene.static.indices.numpy())
    return params


class HybridRenderer:
    """Owns the ray tracer's structures and every frame buffer of one scene at one resolution.

    `implementation` picks the acceleration structure (accel.IMPLEMENTATIONS); the passes are the same.
    `shadow` replaces the scenario's render.shadow."""

    def __init__(self, scene: RenderScene, resolution: tuple[int, int] | None = None,
                 implementation: str = "simbench", shadow: str | None = None):
        self.scene = scene
        cfg = scene.config
        self.width, self.height = resolution or cfg.resolution
        dev = self.device = scene.device
        self.reuse = cfg.reuse_static
        if self.reuse and implementation != TwoTreesRefit.implementation:
            raise InputError("render.reuse_static", implementation, "expected implementation 'simbench' (it keeps "
                             "the static tree's first hits and traces the dynamic tree alone), or reuse_static false")
        self.accel = make_accel(scene, implementation)
        self.camera = scene.camera
        self.view = pinhole_view(self.camera, self.width, self.height)
        self.raster = Rasterizer((self.width, self.height), scene.static, scene.dynamic, scene.materials)
        self.shadows = Shadows(scene, shadow or cfg.shadow, over_static=self.reuse)
        materials, lights = material_table(scene.materials), make_lights(scene.lights, cfg.ambient, dev)
        background = wp.vec3(*cfg.background)
        lighting = make_lighting(materials, lights, self.shadows.mode, self.shadows.maps, background)
        self.inputs = FrameInputs(self.raster.gbuffer, self.view, self.accel.geometry, lighting,
                                  kept_reflections(self.width * self.height if self.reuse else 1, cfg.max_bounces, dev))
        self.reference_lighting = make_lighting(materials, lights, SHADOW_RAYTRACE, self.shadows.maps, background)
        self.inputs.reflections_all_kept = self.reuse and not dynamic_reflects(scene)
        self.keeps_light = self.reuse and self.shadows.mode == SHADOW_MAP
        self.inputs.light = kept_light(self.width * self.height if self.keeps_light else 1, len(scene.lights),
                                       self.shadows.dirty, self.shadows.tiles_x, dev,
                                       bounces=cfg.max_bounces if self.keeps_light else 0)
        self.keeps_tiles = self.keeps_light and self.inputs.reflections_all_kept
        self.inputs.tiles = kept_tiles(self.width, self.height, cfg.max_bounces, len(scene.lights), dev,
                                       keeps=self.keeps_tiles)
        self.frame = FrameBuffers(self.width, self.height, dev, keeps_reflections=self.reuse)
        self.ssr = ssr_params(scene)
        self.bounces = cfg.max_bounces
        fragments = self.raster.fragments(over_static=self.reuse)
        self.passes = [
            RefitPass(self.accel),
            *([ShadowMapPass(self.shadows)] if self.shadows.has_maps else []),  # before the direct light reads them
            RasterPass(self.raster, self.view, over_static=self.reuse),
            DirectPass(self.inputs, fragments, self.frame),
            SSRPass(self.ssr, cfg.ssr.shade_hits, self.inputs, self.frame),
            FallbackPass(self.bounces, self.inputs, self.frame),
            ComposePass(cfg.blur.radius, cfg.blur.sigma, self.inputs, self.frame),
        ]
        # read back with the counts: the hybrid shadows' pixels, the dynamic tree's cost and its rebuilds
        draws = (self.raster.work, self.raster.dirty), (self.shadows.work, self.shadows.dirty)
        counted = counted_buffers(self.frame, self.gbuffer.triangle, fragments, draws,
                                  (self.inputs.light, self.inputs.tiles), shadow_rays=self.shadows.mode != SHADOW_MAP)
        self.counters = FrameCounters(dev, counted, len(scene.lights) if self.shadows.has_maps else 0,
                                      also_read=[self.frame.shadow_undecided.count, self.accel.dynamic_cost,
                                                 self.accel.rebuilds])
        self.shape = FrameShape(
            pixels=self.width * self.height, static_triangles=scene.static.num_triangles,
            dynamic_triangles=scene.dynamic.num_triangles, dynamic_vertices=scene.dynamic.num_vertices,
            lights=len(scene.lights), map_texels=cfg.shadow_map_resolution**2 if self.shadows.has_maps else 0,
            caster_triangles=self.shadows.caster_triangles, blur_radius=cfg.blur.radius,
            taps_per_light=MAP_TEXELS_READ[self.shadows.mode], pyramid_levels=PYRAMID_LEVELS,
            seam_tiles=self.frame.seam_tiles.shape[0], tiles=self.raster.tiles_x * self.raster.tiles_y,
            tile_tests=self.inputs.tiles.work.shape[0] if self.keeps_tiles else 0,
            refits=isinstance(self.accel, TwoTreesRefit))
        self.reference_image = wp.zeros(self.width * self.height, dtype=wp.vec3, device=dev)
        self.timer = PassTimer(dev)
        self._graph = None  # render_graph's capture
        self._last_mode = HYBRID
        self._layers_camera = None  # reuse_static: the camera the static layers were drawn from
        self._refreshed = (False, False)  # the last frame drew the camera's, the maps' static layers

    def pass_named(self, name: str):
        """The pass whose lap is `name` (benchmarks reach into one pass's buffers)."""
        return next(p for p in self.passes if p.name == name)

    @property
    def gbuffer(self):
        return self.inputs.gbuffer

    @property
    def geometry(self):
        return self.inputs.geometry

    @property
    def lighting(self):
        return self.inputs.lighting

    @property
    def image(self) -> wp.array:
        return self.frame.image

    @property
    def status(self) -> wp.array:
        return self.frame.status

    def set_camera(self, camera: Camera) -> None:
        """Look from `camera` from the next frame on (the static layers are drawn again from it)."""
        if camera is self.camera:
            return
        self.camera = camera
        moved = pinhole_view(camera, self.width, self.height)
        for name in ("eye", "forward", "right", "up", "d0", "dx", "dy"):  # in place: the passes hold this struct
            setattr(self.view, name, getattr(moved, name))
        self._graph = None  # it holds the old view's values

    def _draw_static_layers(self) -> tuple[bool, bool]:
        """reuse_static, when the camera is not the one the layers were drawn from: the static list's
        G-buffer layer and each reflective pixel's first static hit, and (once) the shadow maps' static
        layers; which of the two were drawn."""
        if not self.reuse or self._layers_camera is self.camera:
            return False, False
        self.raster.draw_static_layer(self.view)
        keep_static_reflections(self.inputs, self.bounces, self.frame)
        self._layers_camera = self.camera
        maps_drawn = self.shadows.draw_static_layers()
        if self.keeps_light:
            if not maps_drawn:  # the kept light is shaded from the maps' static layers alone
                self.shadows.restore_static_layers()
            keep_static_light(self.inputs)
            keep_static_hit_light(self.inputs)
            if self.keeps_tiles:
                keep_static_tiles(self.inputs)
        return True, maps_drawn

    def render(self, mode: str = HYBRID, timed: bool = True) -> wp.array:
        """One frame from the scene's current vertex buffers (`mode`: types.HYBRID, SSR_ONLY or
        FORCED_FALLBACK); returns the image (H*W vec3). With reuse_static, the static layers are drawn
        first where the camera moved (timed as "static_layers").

        With timed=False no timing events are recorded, so the frame can be captured in a CUDA graph."""
        lap = self.timer.lap if timed else _no_lap
        if timed:
            self.timer.start()
        self._refreshed = self._draw_static_layers()
        if any(self._refreshed):
            lap("static_layers")
        for render_pass in self.passes:
            render_pass.run(mode)
            lap(render_pass.name)
        self._last_mode = mode
        return self.image

    def render_graph(self, timed: bool = True) -> wp.array:
        """A hybrid frame replayed from a graph captured on first use (a CUDA graph, or Warp's CPU
        capture): the same passes on the same buffers, without the host's per-launch cost. Timed as
        a whole: `stats().ms` holds "graph" and "frame" only."""
        refreshed = self._draw_static_layers()  # launched: a graph replays the frames after them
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
        self._refreshed = refreshed
        return self.image

    def stats(self) -> FrameStats:
        """Counters and pass times of the last `render` (one read-back: call between frames)."""
        kept_list = every_reflection_kept(self.inputs, self._last_mode)
        traced = NO_LIST if self._last_mode == SSR_ONLY else KEPT_LIST if kept_list else FAILURES
        self.accel.measure_cost()  # read back with the counts
        counts = self.counters.read(traced, refreshed=self._refreshed, bounces=self.bounces)
        facts = FrameFacts(self._last_mode, traced != NO_LIST, self.shadows.mode == SHADOW_HYBRID,
                           self.accel.measures_cost, refreshed=any(self._refreshed), static_layers=self.reuse,
                           reflections_kept=kept_list)
        return frame_stats(self.timer.milliseconds(), counts, self.shape, facts)

    def device_operations(self, mode: str = HYBRID) -> int:
        """The launches, scans, fills and copies of one frame (a frame rendered pass by pass to count them)."""
        return device_operations(lambda: self.render(mode, timed=False))

    def render_reference(self) -> wp.array:
        """The full ray-traced image: primary, shadow and reflection rays all traced."""
        self.accel.update()
        trace_reference(self.view, self.geometry, self.reference_lighting, self.bounces, self.reference_image)
        if PassTimer.trace:
            wp.synchronize_device(self.device)
            print("  reference done", file=sys.stderr, flush=True)
        return self.reference_image

    def ssr_mask(self) -> np.ndarray:
        """(H, W) status of the last frame: types.SSR_HIT, NOT_REFLECTIVE or a failure code."""
        return self.status.numpy().reshape(self.height, self.width)

    def to_numpy(self, image: wp.array) -> np.ndarray:
        """(H, W, 3) float RGB clipped to [0, 1]."""
        return np.clip(image.numpy().reshape(self.height, self.width, 3), 0.0, 1.0)
