"""The MuJoCo model of a scene whose dynamic objects are rigid, for either MuJoCo backend to step.

Generated from the scenario with MjSpec: each dynamic object a free body whose geom is the template
mesh (MuJoCo collides its convex hull), mass from the scenario's density; the static shapes as static
geoms matching what is rendered (a floor is a plane; a wall panel a thin box; a static mesh its hull).
MuJoCo's own settings (solver, iterations, tolerance, hull cap, sleeping islands) come from
`physics.rigid`, their `auto` values from simbench.policy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from simbench.errors import InputError
from simbench.policy import AUTO_NEWTON_BODIES, AUTO_SLEEP_BODIES
from simbench.scenario import Scenario
from simbench.scene import PhysicsScene
from simbench.shapes import Panels, Plane, Shape, Sphere

# MuJoCo's warnings (a NaN in the state, say) reach simbench through each MjData's warning counters,
# which the backends report as one line; left to itself MuJoCo would also print them and append them
# to MUJOCO_LOG.TXT in whatever folder the user is in.
mujoco.set_mju_user_warning(lambda message: None)

MAX_BODIES = 65532  # MuJoCo: bodies (the world's included) plus flexes must stay under 65534
PANEL_HALF_THICKNESS = 0.01  # metres: a wall's box reaches this far behind and in front of its face
SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG,
           "pgs": mujoco.mjtSolver.mjSOL_PGS}


def sleeping(choice: bool | str, backend: str, bodies: int) -> bool:
    """Whether MuJoCo's sleeping islands are on for `physics.rigid.sleep` (auto: for MuJoCo C up to
    AUTO_SLEEP_BODIES bodies; never for MJWarp)."""
    if choice != "auto":
        return bool(choice)
    return backend == "mujoco" and bodies <= AUTO_SLEEP_BODIES


def _mjwarp_sleeps(choice: bool | str, backend: str, bodies: int) -> bool:
    """MJWarp with its sleeping islands on: they refuse every solver but Newton."""
    return backend == "mujoco_warp" and sleeping(choice, backend, bodies)


def constraint_solver(choice: str, bodies: int, newton_required: bool = False, newton_fails: bool = False) -> str:
    """The MuJoCo solver a scenario's `physics.rigid.solver` means for `bodies` free bodies
    (`newton_required`: MJWarp's sleeping islands, which refuse the others; `newton_fails`: MJWarp's
    Newton cannot launch there, see rigid_warp.newton_fails)."""
    if choice != "auto":
        return choice
    if newton_fails:
        return "cg"
    return "newton" if bodies <= AUTO_NEWTON_BODIES or newton_required else "cg"


def check_model_limits(scenario: Scenario, backend: str) -> None:
    """MuJoCo's own limits for `backend` (mujoco, mujoco_warp), checked before anything is built
    (InputError: one line, exit 2)."""
    count, rigid = scenario.dynamic.count, scenario.physics.rigid
    if _mjwarp_sleeps(rigid.sleep, backend, count) and rigid.solver not in ("auto", "newton"):
        raise InputError(scenario.where("physics.rigid.solver"), "physics.rigid.solver",
                         "expected 'auto' or 'newton' with MJWarp's sleeping islands on (physics.rigid.sleep), "
                         f"which need Newton, got {rigid.solver!r}")
    if count > MAX_BODIES:
        raise InputError(scenario.where("dynamic.count"), "dynamic.count",
                         f"expected at most {MAX_BODIES} rigid bodies (MuJoCo's limit), got {count}")


@dataclass
class RigidWorld:
    model: mujoco.MjModel
    data: mujoco.MjData  # at the spawn poses, forward kinematics done
    body_ids: np.ndarray  # MuJoCo body id of each dynamic object, in scene order


def build_model(scene: PhysicsScene, backend: str, newton_fails: bool = False) -> RigidWorld:
    """The MuJoCo model of a scene whose dynamic objects are rigid, for `backend` to step
    (`newton_fails`: auto picks CG, see constraint_solver)."""
    phys = scene.config
    count = scene.count
    spec = mujoco.MjSpec()
    spec.option.timestep = phys.timestep
    spec.option.gravity = list(phys.gravity)
    spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    spec.option.solver = SOLVERS[constraint_solver(phys.rigid.solver, count,
                                                   newton_required=_mjwarp_sleeps(phys.rigid.sleep, backend, count),
                                                   newton_fails=newton_fails)]
    spec.option.iterations = phys.rigid.iterations
    spec.option.tolerance = phys.rigid.tolerance
    if sleeping(phys.rigid.sleep, backend, count):
        spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_SLEEP
    maxhullvert = phys.rigid.maxhullvert or -1  # MuJoCo's -1: no cap
    friction = [phys.rigid.friction, 0.005, 0.0001]
    world = spec.worldbody
    for i, shape in enumerate(scene.shapes):
        _add_static_geom(spec, f"static{i}", shape, friction, maxhullvert)
    if count:
        spec.add_mesh(name="template", uservert=scene.template.vertices.reshape(-1).tolist(),
                      userface=scene.template.faces.reshape(-1).tolist(), maxhullvert=maxhullvert)
    for i in range(count):
        body = world.add_body(name=f"object{i}", pos=scene.spawn_positions[i].tolist(),
                              quat=scene.spawn_quaternions[i].tolist())
        body.add_freejoint()
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="template", density=phys.rigid.density,
                      friction=friction)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ids = np.array([model.body(f"object{i}").id for i in range(count)], dtype=np.int64)
    return RigidWorld(model, data, ids)


def _yaw_quat(radians: float) -> list[float]:
    return [math.cos(radians / 2), 0.0, 0.0, math.sin(radians / 2)]


def _add_static_geom(spec: mujoco.MjSpec, name: str, shape: Shape, friction: list[float], maxhullvert: int) -> None:
    """A static shape as MuJoCo geoms matching what is rendered: a floor is a plane; each wall panel
    a thin box; a static mesh its convex hull."""
    world = spec.worldbody
    if isinstance(shape, Plane):
        world.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_PLANE, pos=shape.centre.tolist(),
                       size=[*shape.half_size, 0.1], friction=friction)
    elif isinstance(shape, Sphere):
        world.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=shape.centre.tolist(),
                       size=[shape.radius, 0, 0], friction=friction)
    elif isinstance(shape, Panels):
        for k, (origin, right, half) in enumerate(zip(shape.origin, shape.right, shape.half_width)):
            centre = origin + np.array([0.0, 0.0, shape.height / 2])
            world.add_geom(name=f"{name}_{k}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=centre.tolist(),
                           quat=_yaw_quat(math.atan2(right[1], right[0])),
                           size=[float(half), PANEL_HALF_THICKNESS, shape.height / 2], friction=friction)
    else:
        spec.add_mesh(name=f"{name}_mesh", uservert=shape.mesh.vertices.reshape(-1).tolist(),
                      userface=shape.mesh.faces.reshape(-1).tolist(), maxhullvert=maxhullvert)
        world.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"{name}_mesh", friction=friction)
