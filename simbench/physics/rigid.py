"""Rigid dynamic objects: the MuJoCo model of a scene, and MuJoCo C stepping it on the host.

The MuJoCo model is generated from the scenario with MjSpec: each dynamic object a free body whose
geom is the template mesh (MuJoCo collides its convex hull), mass from the scenario's density; the
static list's floors, spheres, walls, curved walls and meshes as static geoms matching what is
rendered (a floor is a plane; a curved wall is a row of thin boxes, one per rendered facet).

`MujocoSolver` (backend "mujoco"): each frame `substeps` mj_step calls, on MuJoCo's thread pool
when `physics.rigid.threads` allows, then the body poses (N x 7 floats, `xpos`/`xquat`) go to the
device once, and one kernel writes every object's world vertices, x = R(q) v + p, into the dynamic
vertex buffer. The body frame is the template's frame, so MuJoCo's own re-centring of the mesh on its
inertial frame never reaches the renderer. The MJWarp backend (rigid_warp.py) steps the same model.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import mujoco
import numpy as np
import warp as wp

from simbench.errors import InputError
from simbench.scenario import Scenario
from simbench.scene import Scene
from simbench.shapes import Panels, Plane, Shape, Sphere

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


@wp.kernel
def _pose_vertices_kernel(
    template_points: wp.array(dtype=wp.vec3),
    vertex_instance: wp.array(dtype=wp.int32),
    vertex_local: wp.array(dtype=wp.int32),
    poses: wp.array2d(dtype=wp.float32),  # [object]: x y z, qw qx qy qz
    points: wp.array(dtype=wp.vec3),
):
    v = wp.tid()
    i = vertex_instance[v]
    q = wp.quat(poses[i, 4], poses[i, 5], poses[i, 6], poses[i, 3])  # Warp stores x y z w
    p = wp.vec3(poses[i, 0], poses[i, 1], poses[i, 2])
    points[v] = wp.quat_rotate(q, template_points[vertex_local[v]]) + p


def pose_vertices(scene: Scene, poses: wp.array) -> None:
    """World vertices of every dynamic object from its pose, into scene.dynamic.points."""
    dyn = scene.dynamic
    if dyn.num_vertices == 0:
        return
    wp.launch(_pose_vertices_kernel, dyn.num_vertices,
              inputs=[dyn.template_points, dyn.vertex_instance, dyn.vertex_local, poses], outputs=[dyn.points],
              device=poses.device)


# Newton factorizes the constraint Hessian of each island, which fills in once hundreds of bodies pile up
# (benchmarks/rigid_solvers.py).
AUTO_NEWTON_BODIES = 100
AUTO_POOL_BODIES = 100  # benchmarks/physics_backends.py: the pool loses at 30 bunnies, wins at 300
# benchmarks/physics_backends.py: sleeping islands save MuJoCo C's frame up to here, and not at 300 bunnies
AUTO_SLEEP_BODIES = 100
MAX_BODIES = 65532  # MuJoCo: bodies (the world's included) plus flexes must stay under 65534
PANEL_HALF_THICKNESS = 0.01  # metres: a wall's box reaches this far behind and in front of its face
SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG,
            "pgs": mujoco.mjtSolver.mjSOL_PGS}


def sleeping(choice: bool | str, backend: str, bodies: int) -> bool:
    """Whether MuJoCo's sleeping islands are on for `physics.rigid.sleep` (auto: for MuJoCo C up to
    AUTO_SLEEP_BODIES bodies; never for MJWarp, whose sleeping cost more than it saved where measured)."""
    if choice != "auto":
        return bool(choice)
    return backend == "mujoco" and bodies <= AUTO_SLEEP_BODIES


def _mjwarp_sleeps(choice: bool | str, backend: str, bodies: int) -> bool:
    """MJWarp with its sleeping islands on: they refuse every solver but Newton."""
    return backend == "mujoco_warp" and sleeping(choice, backend, bodies)


def constraint_solver(choice: str, bodies: int, newton_required: bool = False) -> str:
    """The MuJoCo solver a scenario's `physics.rigid.solver` means for `bodies` free bodies
    (`newton_required`: MJWarp's sleeping islands, which refuse the others)."""
    if choice != "auto":
        return choice
    return "newton" if bodies <= AUTO_NEWTON_BODIES or newton_required else "cg"


def check_limits(scenario: Scenario, backend: str) -> None:
    """MuJoCo's own limits for `backend` (mujoco, mujoco_warp), checked before anything is built
    (InputError: one line, exit 2)."""
    count, rigid = scenario.dynamic.count, scenario.physics.rigid
    if _mjwarp_sleeps(rigid.sleep, backend, count) and rigid.solver not in ("auto", "newton"):
        raise InputError(scenario.source, "physics.rigid.solver", "expected 'auto' or 'newton' with MJWarp's sleeping "
                         f"islands on (physics.rigid.sleep), which need Newton, got {rigid.solver!r}")
    if count > MAX_BODIES:
        raise InputError(scenario.source, "dynamic.count",
                         f"expected at most {MAX_BODIES} rigid bodies (MuJoCo's limit), got {count}")


def thread_count(threads: int, bodies: int) -> int:
    """Threads of MuJoCo's pool for `physics.rigid.threads` (0: the machine's cores - 1 from
    AUTO_POOL_BODIES bodies up, none below, where the pool's hand-offs cost more than they save)."""
    if threads:
        return threads
    return max(1, (os.cpu_count() or 1) - 1) if bodies >= AUTO_POOL_BODIES else 1


@dataclass
class RigidWorld:
    model: mujoco.MjModel
    data: mujoco.MjData
    body_ids: np.ndarray  # MuJoCo body id of each dynamic object, in scene order


def build_model(scene: Scene, backend: str) -> RigidWorld:
    """The MuJoCo model of a scene whose dynamic objects are rigid, for `backend` to step."""
    scenario = scene.scenario
    phys = scenario.physics
    count = scene.dynamic.count
    spec = mujoco.MjSpec()
    spec.option.timestep = phys.timestep
    spec.option.gravity = list(phys.gravity)
    spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    spec.option.solver = SOLVERS[constraint_solver(phys.rigid.solver, count,
                                                   newton_required=_mjwarp_sleeps(phys.rigid.sleep, backend, count))]
    spec.option.iterations = phys.rigid.iterations
    spec.option.tolerance = phys.rigid.tolerance
    if sleeping(phys.rigid.sleep, backend, count):
        spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_SLEEP
    maxhullvert = phys.rigid.maxhullvert or -1  # MuJoCo's -1: no cap
    friction = [phys.rigid.friction, 0.005, 0.0001]
    world = spec.worldbody
    for i, shape in enumerate(scene.shapes):
        _add_static_geom(spec, f"static{i}", shape, friction, maxhullvert)
    dyn = scene.dynamic
    if dyn.count:
        spec.add_mesh(name="template", uservert=dyn.template.vertices.reshape(-1).tolist(),
                      userface=dyn.template.faces.reshape(-1).tolist(), maxhullvert=maxhullvert)
    for i in range(dyn.count):
        body = world.add_body(name=f"object{i}", pos=dyn.spawn_positions[i].tolist(),
                              quat=dyn.spawn_quaternions[i].tolist())
        body.add_freejoint()
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="template", density=phys.rigid.density,
                      friction=friction)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ids = np.array([model.body(f"object{i}").id for i in range(dyn.count)], dtype=np.int64)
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


_BAD_STATE = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC)


class MujocoSolver:
    """Steps MuJoCo C and streams the poses to the device (the frame loop's one host round-trip)."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.world = build_model(scene, "mujoco")
        self.substeps = scene.scenario.physics.substeps
        self.threads = thread_count(scene.scenario.physics.rigid.threads, scene.dynamic.count)
        if self.threads > 1:
            mujoco.mju_threadpool(self.world.data, self.threads)
        n = scene.dynamic.count
        # staging buffer (pinned on a GPU machine) and its device copy: the frame loop allocates nothing
        self._staging = wp.zeros((max(n, 1), 7), dtype=wp.float32, device="cpu", pinned=scene.device.is_cuda)
        self._staging_view = self._staging.numpy()
        self.poses = wp.zeros((max(n, 1), 7), dtype=wp.float32, device=scene.device)

    def body_poses(self) -> np.ndarray:
        """(N, 7) float64: position and quaternion (w x y z) of every dynamic object, from MuJoCo."""
        d = self.world.data
        return np.concatenate([d.xpos[self.world.body_ids], d.xquat[self.world.body_ids]], axis=1)

    def step(self) -> tuple[int, str] | None:
        """Advance one rendered frame: `substeps` MuJoCo steps. Returns None, or (object, what) when
        MuJoCo met a bad state: it then resets the data itself, so this must not go unnoticed."""
        data = self.world.data
        before = [int(data.warning[w].number) for w in _BAD_STATE]
        for _ in range(self.substeps):
            mujoco.mj_step(self.world.model, data)
            for w, count in zip(_BAD_STATE, before):
                if data.warning[w].number > count:
                    dof = int(data.warning[w].lastinfo)
                    body = int(self.world.model.dof_bodyid[min(dof, self.world.model.nv - 1)])
                    hits = np.nonzero(self.world.body_ids == body)[0]
                    return (int(hits[0]) if len(hits) else -1,
                            f"MuJoCo found a NaN, inf or huge value in {w.name[len('mjWARN_BAD'):].lower()} "
                            f"(DOF {dof}) and reset the simulation")
        return None

    def write_vertices(self) -> None:
        """Poses to the device, then every object's world vertices into the dynamic buffer."""
        poses = self.body_poses()
        if len(poses):
            # The copy is asynchronous; the frame loop reads back once per frame (counters, state check),
            # so the staging buffer is free again before the next frame writes it.
            self._staging_view[: len(poses)] = poses
            wp.copy(self.poses, self._staging)
            pose_vertices(self.scene, self.poses)

    def check(self, far: float) -> tuple[int, str] | None:
        """(object, what) if a pose is NaN/inf or farther than `far` from the origin, else None."""
        poses = self.body_poses()
        bad = ~np.isfinite(poses).all(axis=1)
        if bad.any():
            return int(np.argmax(bad)), "its pose is not finite (NaN or inf)"
        away = np.linalg.norm(poses[:, :3], axis=1) > far
        if away.any():
            return int(np.argmax(away)), f"it flew more than {far:g} m away"
        return None

    def energy(self) -> float:
        """Potential + kinetic energy (MuJoCo's own accounting)."""
        mujoco.mj_energyPos(self.world.model, self.world.data)
        mujoco.mj_energyVel(self.world.model, self.world.data)
        return float(self.world.data.energy.sum())

    def close(self) -> None:
        """Nothing to release: MuJoCo's data (and its thread pool) go with this object."""
