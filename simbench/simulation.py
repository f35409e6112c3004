"""One simulation: physics -> vertex buffers -> refit -> render, each stage timed.

Owns the scene, the physics backend of its dynamic objects (physics/registry.py: chosen by the
scenario's `physics.dynamics` and `physics.rigid.backend`), its state, and the hybrid renderer; the
physics writes the dynamic list's vertex buffer, the one thing it hands the renderer. Inside a frame nothing
crosses to the host except MuJoCo C's body poses (when that backend runs); after the frame, the
counters and the backend's state check (NaN, runaway, full buffers) are read back for the metrics.
The physics steps the next frame while the device renders this one (`physics.overlap`).
"""

from __future__ import annotations

import os
import time

import warp as wp

from simbench.errors import InputError, SimulationError
from simbench.physics.registry import Backend, backend_for
from simbench.physics.types import PhysicsBackend, Problem
from simbench.render.frame.timer import PassTimer
from simbench.render.frame.types import HYBRID
from simbench.render.frame.work import FrameStats
from simbench.render.renderer import HybridRenderer, frame_memory
from simbench.scenario import Scenario
from simbench.scene import Scene

RUNAWAY_DISTANCE = 1.0e3  # metres from the origin: a body this far away has exploded


def sequential_frame_ms(physics: float, vertices: float, render: float) -> float:
    """A frame's time when its stages run one after another (`physics.overlap = false`): their sum."""
    return physics + vertices + render


def check_limits(scenario: Scenario, device: wp.Device) -> None:
    """The limits of the backend the scenario runs on `device`, and whether its frame fits the device's
    memory, from the scenario alone, before anything is built (InputError: exit 2)."""
    backend_for(scenario, device).check_limits(scenario, device)
    need = frame_memory(scenario.render, len(scenario.lights))
    have = device_memory(device)
    if need > have:
        w, h = scenario.render.resolution
        scale = (have / need) ** 0.5
        raise InputError(scenario.where("render.resolution"), "render.resolution",
                         f"expected a frame whose buffers fit {device.alias}'s {have / 2**30:.0f} GiB, got {w}x{h} "
                         f"(about {need / 2**30:.0f} GiB with {scenario.render.shadow_map_resolution}-texel shadow "
                         f"maps): at this aspect, up to about {int(w * scale)}x{int(h * scale)} fits")


def device_memory(device: wp.Device) -> int:
    """Bytes a run may take: 90% of a GPU's, or of the machine's memory on the CPU."""
    if device.is_cuda:
        return int(0.9 * device.total_memory)
    return int(0.9 * os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


class Simulation:
    """`render_graph`: render each frame by replaying a captured graph (`HybridRenderer.render_graph`):
    no host launch cost, but the render is timed as a whole, without per-pass times.

    A frame is `begin_frame` (its vertex buffers), `enqueue_render` for each renderer, `physics_ahead`,
    `finish_render` for each, `end_frame`; `step` is that for one renderer. With `physics.overlap` the
    physics of the next frame runs in `physics_ahead`, while the device renders this frame (MuJoCo C
    on the host; MJWarp and the FEM on a second stream of a CUDA device, ordered against the vertex
    writes by events), and the frame is timed by the wall clock from its start until its first renderer's
    image and the physics stepped ahead are done (the counters' read-back after it serves the figures,
    not the frame). Without, the physics runs in `begin_frame` and the frame is the sum of its stages
    (physics + vertices + render). Each stage is timed where it runs."""

    def __init__(self, scene: Scene, implementation: str = "simbench", render_graph: bool = False):
        self.scene = scene
        self.render_graph = render_graph
        self.backend: Backend = backend_for(scene.scenario, scene.device)
        self.overlap = scene.scenario.physics.overlap
        self.physics: PhysicsBackend = self.backend.build(scene.physics)
        self.state = self.physics.make_state()
        self.points = scene.render.dynamic.points  # the one buffer the physics hands the renderer
        self.renderer = HybridRenderer(scene.render, implementation=implementation)
        self.timer = PassTimer(scene.device)
        on_host = self.backend.on_host
        self.physics_timer = PassTimer(wp.get_device("cpu") if on_host else scene.device)
        # on a CUDA device, recorded after each render: the host waits for it, not for the counters
        self._rendered = wp.Event(scene.device) if scene.device.is_cuda else None
        self._stream = None  # overlap on a CUDA device: the device physics' own stream and its two events
        if self.overlap and not on_host and scene.device.is_cuda:
            self._stream = wp.Stream(scene.device)
            self._vertices_written = wp.Event(scene.device)  # the physics may overwrite the poses they read
            self._physics_done = wp.Event(scene.device)  # the vertices may read the next frame's state
        self.frame = 0
        self._stepped_ahead = False  # overlap: the physics of the frame to render has already run
        self._pending: Problem = None  # overlap: what the physics stepped ahead found, raised in its frame
        self._frame_start = 0.0
        self._wall_ms: float | None = None

    def warm_up(self) -> None:
        """Every kernel of a frame compiled (or loaded) and its graphs captured before the first frame,
        without touching the simulation: a spare state is stepped and the frame rendered from it, then
        the vertex buffer goes back to this simulation's state."""
        spare = self.physics.make_state()
        self.physics.step(spare, spare)
        self.physics.write_vertices(spare, self.points)
        self.scene.render.dynamic.update_normals()
        self.enqueue_render()
        self.renderer.stats()  # the counters' reduction and read-back: a kernel of its own
        self.physics.check(spare, RUNAWAY_DISTANCE)
        self.physics.write_vertices(self.state, self.points)
        self.scene.render.dynamic.update_normals()
        wp.synchronize_device(self.scene.device)

    def step(self) -> dict[str, float]:
        """Simulate and render one frame; returns the time of each stage in ms and the whole `frame`."""
        self.begin_frame()
        self.enqueue_render()
        self.physics_ahead()
        self.stats = self.finish_render()
        ms = self.end_frame()
        ms.update({k: v for k, v in self.stats.ms.items() if k != "frame"})
        ms["render"] = self.stats.ms["frame"]
        if not self.overlap:
            ms["frame"] = sequential_frame_ms(ms["physics"], ms["vertices"], ms["render"])
        return ms

    def begin_frame(self) -> None:
        """This frame's physics (unless it ran ahead) and vertex buffers, before any render (timed, read
        at `end_frame`: no synchronisation here)."""
        self._frame_start = time.perf_counter()
        self._wall_ms = None
        if self.overlap:
            if not self._stepped_ahead:  # the first frame
                self._step_physics()
                self._pending = self._pending or self.physics.check(self.state, RUNAWAY_DISTANCE)
            self._stepped_ahead = False
            self._raise(self._pending)
            if self._stream:
                wp.wait_event(self._physics_done)
            self.timer.start()
        else:
            self.timer.start()
            self._raise(self.physics.step(self.state, self.state))
            self.timer.lap("physics")  # MuJoCo C's host time, or MJWarp's or the FEM's device time
        self.physics.write_vertices(self.state, self.points)
        self.scene.render.dynamic.update_normals()
        self.timer.lap("vertices")  # the vertex buffer and its shading normals
        if self._stream:
            wp.record_event(self._vertices_written)

    def enqueue_render(self, renderer: HybridRenderer | None = None) -> None:
        """Queue the render of the current state with `renderer` (this simulation's own by default:
        several renderers may draw the same frame); read it with `finish_render`."""
        renderer = renderer or self.renderer
        if self.scene.render.orbit:  # camera.orbit: this frame's camera
            renderer.set_camera(self.scene.render.camera_at(self.frame))
        if self.render_graph:
            renderer.render_graph()
        else:
            renderer.render(HYBRID)
        if self._rendered:
            wp.record_event(self._rendered)

    def physics_ahead(self) -> None:
        """With overlap, the next frame's physics while the device renders this frame; what it finds is
        raised when that frame begins. Otherwise nothing."""
        if not self.overlap:
            return
        if self._stream:
            # by default the stream would wait for the render queued before it; it waits for the vertices
            with wp.ScopedStream(self._stream, sync_enter=False):
                wp.wait_event(self._vertices_written)
                self._step_physics()
                wp.record_event(self._physics_done)
        else:
            self._step_physics()
        self._stepped_ahead = True

    def finish_render(self, renderer: HybridRenderer | None = None) -> FrameStats:
        """The counters and pass times of `renderer`'s render (a read-back). The first in a frame ends
        the frame's wall time before it, once the image and the physics stepped ahead are done."""
        if self._wall_ms is None:
            if self._rendered:
                wp.synchronize_event(self._rendered)
            if self._stream:
                wp.synchronize_event(self._physics_done)
            self._wall_ms = (time.perf_counter() - self._frame_start) * 1e3
        return (renderer or self.renderer).stats()

    def render(self, renderer: HybridRenderer | None = None) -> FrameStats:
        """Render the current state with `renderer` and read its counters and pass times."""
        self.enqueue_render(renderer)
        return self.finish_render(renderer)

    def end_frame(self) -> dict[str, float]:
        """After the frame's renders: the physics and vertex times in ms (with overlap also the frame's
        wall time, `frame`), the state check (a read-back; with overlap of the next frame's state), then
        the frame counter."""
        ms = self.timer.milliseconds()
        del ms["frame"]
        problem = self.physics.check(self.state, RUNAWAY_DISTANCE)
        if self.overlap:
            ms = {"physics": self.physics_timer.milliseconds()["physics"], **ms, "frame": self._wall_ms}
            self._pending = self._pending or problem
        else:
            self._raise(problem)
        self.frame += 1
        return ms

    def close(self) -> None:
        self.physics.close()

    def _step_physics(self) -> None:
        self.physics_timer.start()
        self._pending = self._pending or self.physics.step(self.state, self.state)
        self.physics_timer.lap("physics")

    def _raise(self, problem: Problem) -> None:
        if problem:
            self._pending = None
            obj = "physics" if problem[0] < 0 else f"object {problem[0]} ({self.scene.physics.kind})"
            raise SimulationError(self.frame, obj, problem[1])
