"""Every physics backend, by name, with what the rest of simbench needs to know about it: a new
backend is one module (a limits check and a solver class, physics/types.py's interface) plus one
entry here.

A scenario picks its backend by `physics.dynamics` (rigid | deformable) and, for rigid objects,
`physics.rigid.backend` (auto: simbench.policy.AUTO_WARP_BODIES). Modules are imported when a
backend is used: MJWarp's import loads its kernels.
"""

from __future__ import annotations

import importlib
import importlib.metadata as md
from dataclasses import dataclass
from typing import TYPE_CHECKING

from simbench.policy import AUTO_WARP_BODIES

if TYPE_CHECKING:  # the schema (scenario.py) reads the names below: this module imports nothing above it
    import warp as wp

    from simbench.physics.types import PhysicsBackend
    from simbench.scenario import Scenario
    from simbench.scene import PhysicsScene


@dataclass(frozen=True)
class Backend:
    name: str  # as results and `physics.rigid.backend` name it
    dynamics: str  # the `physics.dynamics` it moves: rigid | deformable
    on_host: bool  # steps on the host (timed by the host's clock; overlapped on the host's thread)
    module: str  # simbench.physics.MODULE: check_limits(scenario, device) and the solver class
    solver: str  # the solver class, built as Solver(physics_scene)
    distribution: str | None  # the package whose version results record (None: simbench's own code)

    def check_limits(self, scenario: Scenario, device: wp.Device) -> None:
        """The backend's own limits, from the scenario alone, before anything is built (InputError)."""
        self._module().check_limits(scenario, device)

    def build(self, scene: PhysicsScene) -> PhysicsBackend:
        return getattr(self._module(), self.solver)(scene)

    def version(self) -> str | None:
        return md.version(self.distribution) if self.distribution else None

    def _module(self):
        return importlib.import_module(f"simbench.physics.{self.module}")


BACKENDS = {b.name: b for b in (
    Backend("mujoco", "rigid", on_host=True, module="rigid", solver="MujocoSolver", distribution="mujoco"),
    Backend("mujoco_warp", "rigid", on_host=False, module="rigid_warp", solver="MujocoWarpSolver",
            distribution="mujoco-warp"),
    Backend("fem", "deformable", on_host=False, module="deform", solver="DeformableSolver", distribution=None),
)}


RIGID = tuple(name for name, b in BACKENDS.items() if b.dynamics == "rigid")  # physics.rigid.backend's choices


def backend_for(scenario: Scenario, device: wp.Device) -> Backend:
    """The backend a scenario runs on `device`: for rigid objects `physics.rigid.backend`, else the one
    backend of its `physics.dynamics`."""
    if scenario.physics.dynamics != "rigid":
        return next(b for b in BACKENDS.values() if b.dynamics == scenario.physics.dynamics)
    choice = scenario.physics.rigid.backend
    if choice == "auto":
        choice = "mujoco_warp" if device.is_cuda and scenario.dynamic.count >= AUTO_WARP_BODIES else "mujoco"
    return BACKENDS[choice]
