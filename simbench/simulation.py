"""One simulation: physics -> vertex buffers -> refit -> render, each stage timed.

Owns the scene, the physics backend of its dynamic objects (chosen by the scenario's
`physics.dynamics` and `physics.rigid.backend`) and the hybrid renderer. Inside a frame nothing
crosses to the host except MuJoCo C's body poses (when that backend runs); after the frame, the
counters and the backend's state check (NaN, runaway, full buffers) are read back for the metrics.
"""

from __future__ import annotations

import warp as wp

from simbench.errors import SimulationError
from simbench.physics import deform, rigid
from simbench.physics.backend import PhysicsBackend, Problem
from simbench.render.renderer import HYBRID, FrameStats, HybridRenderer, PassTimer
from simbench.scenario import Scenario
from simbench.scene import Scene

RUNAWAY_DISTANCE = 1.0e3  # metres from the origin: a body this far away has exploded
# MJWarp steps one world of a few bodies slower than MuJoCo C does on the host (its launches dominate),
# and a pile of hundreds faster (benchmarks/physics_backends.py): auto picks it from this many bodies.
AUTO_WARP_BODIES = 200


def rigid_backend(scenario: Scenario, device: wp.Device) -> str:
    """What `physics.rigid.backend` means for this scenario on `device`."""
    choice = scenario.physics.rigid.backend
    if choice != "auto":
        return choice
    return "mujoco_warp" if device.is_cuda and scenario.dynamic.count >= AUTO_WARP_BODIES else "mujoco"


def backend_name(scenario: Scenario, device: wp.Device) -> str:
    """The physics backend a scenario runs on `device`: mujoco, mujoco_warp or fem."""
    return "fem" if scenario.physics.dynamics == "deformable" else rigid_backend(scenario, device)


def check_limits(scenario: Scenario, device: wp.Device) -> None:
    """Each backend's limits, from the scenario alone, before anything is built (InputError: exit 2)."""
    if scenario.physics.dynamics == "deformable":
        deform.check_limits(scenario, device)
    else:
        rigid.check_limits(scenario)


def make_physics(scene: Scene) -> PhysicsBackend:
    name = backend_name(scene.scenario, scene.device)
    if name == "fem":
        return deform.DeformableSolver(scene)
    if name == "mujoco_warp":
        from simbench.physics.rigid_warp import MujocoWarpSolver  # imported when used: it loads MJWarp

        return MujocoWarpSolver(scene, RUNAWAY_DISTANCE)
    return rigid.MujocoSolver(scene)


class Simulation:
    """`render_graph`: render each frame by replaying a captured graph (`HybridRenderer.render_graph`):
    no host launch cost, but the render is timed as a whole, without per-pass times."""

    def __init__(self, scene: Scene, implementation: str = "simbench", render_graph: bool = False):
        self.scene = scene
        self.render_graph = render_graph
        self.backend = backend_name(scene.scenario, scene.device)
        self.physics = make_physics(scene)
        self.renderer = HybridRenderer(scene, implementation=implementation)
        self.timer = PassTimer(scene.device)
        self.frame = 0

    def step(self) -> dict[str, float]:
        """Simulate and render one frame; returns the time of each stage in ms. `frame` is physics +
        vertices + render: the stages run one after another, each timed where it runs."""
        self.advance()
        self.stats = self.render()
        ms = self.end_frame()
        ms.update({k: v for k, v in self.stats.ms.items() if k != "frame"})
        ms["render"] = self.stats.ms["frame"]
        ms["frame"] = ms["physics"] + ms["vertices"] + ms["render"]
        return ms

    def advance(self) -> None:
        """The next frame's physics and vertex buffers, before any render (timed, read at `end_frame`:
        no synchronisation here)."""
        self.timer.start()
        self._raise(self.physics.step())
        self.timer.lap("physics")  # MuJoCo C's host time, or MJWarp's or the FEM's device time
        self.physics.write_vertices()
        self.scene.dynamic.update_normals()
        self.timer.lap("vertices")  # the vertex buffer and its shading normals

    def render(self, renderer: HybridRenderer | None = None) -> FrameStats:
        """Render the current state with `renderer` (this simulation's own by default: several renderers
        may draw the same frame); its counters and pass times, read back after the frame."""
        renderer = renderer or self.renderer
        if self.render_graph:
            renderer.render_graph()
        else:
            renderer.render(HYBRID)
        return renderer.stats()

    def end_frame(self) -> dict[str, float]:
        """After the frame's renders: the physics and vertex times in ms, the state check (a read-back),
        then the frame counter."""
        ms = self.timer.milliseconds()
        del ms["frame"]
        self._raise(self.physics.check(RUNAWAY_DISTANCE))
        self.frame += 1
        return ms

    def close(self) -> None:
        self.physics.close()

    def _raise(self, problem: Problem) -> None:
        if problem:
            obj = "physics" if problem[0] < 0 else f"object {problem[0]} ({self.scene.dynamic.kind})"
            raise SimulationError(self.frame, obj, problem[1])
