"""The physics interface every backend implements, in the style of Newton: a solver built once from
the scene's physics part (its Model, static), and States (what changes from step to step) handed to
it explicitly.

Each frame the simulation calls `step(state, state)` (the frame's substeps, in place), then
`write_vertices(state, points)`: the one hand-off from physics to rendering, the dynamic list's
vertex buffer on the device, which no backend holds. After the frame's render, `check(state, far)`
reads back what went wrong (NaN, runaway, full buffers). With `physics.overlap`, `step` runs while
the device renders the frame before (a device backend on a second stream), which is safe because
only `write_vertices` writes `points`.

`step(state_in, state_out)` with two states leaves `state_in` as it was and writes the stepped state
to `state_out`, so a state can be kept and stepped again (a frame replayed, a what-if). A backend's
Model and State types live in its module: MuJoCo C (rigid.py), MJWarp (rigid_warp.py), our FEM
(deform.py); the registry (registry.py) says which to build.
"""

from __future__ import annotations

from typing import Any, Protocol

import warp as wp

Problem = tuple[int, str] | None  # (dynamic object, or -1 for the whole backend; what went wrong)


class PhysicsBackend(Protocol):
    substeps: int  # physics steps per rendered frame

    def make_state(self) -> Any:
        """A new State at the spawn poses (at rest)."""
        ...

    def step(self, state_in: Any, state_out: Any) -> Problem:
        """Advance one rendered frame (`substeps` steps) from `state_in` into `state_out` (the same
        object: in place). May return a problem found on the host."""
        ...

    def write_vertices(self, state: Any, points: wp.array) -> None:
        """The dynamic objects' world vertices of `state` into `points` (vec3, on the scene's device,
        laid out as the scene's VertexLayout says)."""
        ...

    def check(self, state: Any, far: float) -> Problem:
        """After the frame: a state that is not finite, farther than `far` metres, or a full buffer."""
        ...

    def close(self) -> None:
        """Release what the backend holds on the device."""
        ...
