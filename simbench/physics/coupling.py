"""One simulation: physics -> vertex buffers -> refit -> render, each stage timed.

Owns the scene, the physics backend of its dynamic objects and the hybrid renderer. The only host
round-trip of a frame is MuJoCo's: its body poses go to the device once.
"""

from __future__ import annotations

import time

import numpy as np

from simbench.errors import InputError, SimulationError
from simbench.physics.rigid import RigidSolver
from simbench.render.renderer import HYBRID, HybridRenderer, PassTimer
from simbench.scene import Scene

RUNAWAY_DISTANCE = 1.0e3  # metres from the origin: a body this far away has exploded


class Simulation:
    def __init__(self, scene: Scene):
        if scene.dynamic.kind != "bunny":
            raise InputError(scene.scenario.source, "dynamic.kind",
                             f"expected a rigid kind ('bunny') for `simbench run`: deformable "
                             f"{scene.dynamic.kind}s need the Warp FEM backend, which simbench does not have yet")
        self.scene = scene
        self.physics = RigidSolver(scene)
        self.renderer = HybridRenderer(scene)
        self.timer = PassTimer(scene.device)
        self.frame = 0

    def step(self) -> dict[str, float]:
        """Simulate and render one frame; returns the time of each stage in ms."""
        t0 = time.perf_counter()
        unstable = self.physics.step()
        physics_ms = (time.perf_counter() - t0) * 1e3
        if unstable:
            raise SimulationError(self.frame, f"object {unstable[0]} ({self.scene.dynamic.kind})", unstable[1])
        self.timer.start()
        poses = self.physics.write_vertices()
        self.timer.lap("vertices")
        self._check(poses)
        self.renderer.render(HYBRID)
        ms = {"physics": physics_ms, **self.timer.milliseconds()}
        del ms["frame"]
        self.stats = self.renderer.stats()  # counters and pass times (read back after the frame)
        render = self.stats.ms
        ms.update({k: v for k, v in render.items() if k != "frame"})
        ms["render"] = render["frame"]
        ms["frame"] = ms["physics"] + ms["vertices"] + ms["render"]
        self.frame += 1
        return ms

    def _check(self, poses: np.ndarray) -> None:
        bad = ~np.isfinite(poses).all(axis=1)
        if bad.any():
            raise SimulationError(self.frame, f"object {int(np.argmax(bad))} ({self.scene.dynamic.kind})",
                                  "its pose is not finite (NaN or inf)")
        far = np.linalg.norm(poses[:, :3], axis=1) > RUNAWAY_DISTANCE
        if far.any():
            raise SimulationError(self.frame, f"object {int(np.argmax(far))} ({self.scene.dynamic.kind})",
                                  f"it flew more than {RUNAWAY_DISTANCE:g} m away")
