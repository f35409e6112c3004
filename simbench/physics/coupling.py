"""One simulation: physics -> vertex buffers -> refit -> render, each stage timed.

Owns the scene, the physics backend of its dynamic objects (MuJoCo for rigid bunnies, the Warp FEM
for deformable teapots) and the hybrid renderer. Inside a frame the only host round-trip is MuJoCo's:
its body poses go to the device once. After the frame, the counters and a state check (NaN, runaway)
are read back for the metrics.
"""

from __future__ import annotations

from simbench.errors import SimulationError
from simbench.physics.deform import DeformableSolver
from simbench.physics.rigid import RigidSolver
from simbench.render.renderer import HYBRID, FrameStats, HybridRenderer, PassTimer
from simbench.scene import Scene

RUNAWAY_DISTANCE = 1.0e3  # metres from the origin: a body this far away has exploded


class Simulation:
    """`render_graph`: render each frame by replaying a captured graph (`HybridRenderer.render_graph`):
    no host launch cost, but the render is timed as a whole, without per-pass times."""

    def __init__(self, scene: Scene, implementation: str = "simbench", render_graph: bool = False):
        self.scene = scene
        self.render_graph = render_graph
        self.physics = RigidSolver(scene) if scene.dynamic.kind == "bunny" else DeformableSolver(scene)
        self.renderer = HybridRenderer(scene, implementation=implementation)
        self.timer = PassTimer(scene.device)
        self.frame = 0

    def step(self) -> dict[str, float]:
        """Simulate and render one frame; returns the time of each stage in ms."""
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
        self.timer.lap("physics")  # MuJoCo's host time, or the FEM's device time
        self.physics.write_vertices()
        self.timer.lap("vertices")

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

    def _raise(self, problem: tuple[int, str] | None) -> None:
        if problem:
            raise SimulationError(self.frame, f"object {problem[0]} ({self.scene.dynamic.kind})", problem[1])
