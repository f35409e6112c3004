"""The one interface every physics backend implements, whatever moves the dynamic objects.

A backend owns the state of the scene's dynamic objects. Each frame the simulation calls `step`
(the frame's substeps), then `write_vertices` (the dynamic list's vertex buffer, on the device), and
after the frame's render `check` (a read-back: NaN, runaway, overflowed buffers). With
`physics.overlap`, `step` runs while the device renders the frame before (a device backend on a
second stream), so it must not write the vertex buffer: only `write_vertices` does. Backends:
`rigid.MujocoSolver` (MuJoCo C on the host), `rigid_warp.MujocoWarpSolver` (MJWarp on the device),
`deform.DeformableSolver` (our Warp FEM).
"""

from __future__ import annotations

from typing import Protocol

Problem = tuple[int, str] | None  # (dynamic object, or -1 for the whole backend; what went wrong)


class PhysicsBackend(Protocol):
    substeps: int

    def step(self) -> Problem:
        """Advance one rendered frame (`substeps` steps). May return a problem found on the host."""
        ...

    def write_vertices(self) -> None:
        """The dynamic objects' world vertices into scene.dynamic.points, on the scene's device."""
        ...

    def check(self, far: float) -> Problem:
        """After the frame: a state that is not finite, farther than `far` metres, or a full buffer."""
        ...

    def close(self) -> None:
        """Release what the backend holds on the device."""
        ...
