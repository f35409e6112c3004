"""Rigid dynamic objects stepped by MuJoCo C on the host (backend "mujoco").

Model: the MuJoCo model of the scene (mujoco_model.py) and each object's body id. State: MuJoCo's
MjData. Each frame is `substeps` mj_step calls, on MuJoCo's thread pool when `physics.rigid.threads`
allows; then the body poses (N x 7 floats, `xpos`/`xquat`) go to the device once, and one kernel
writes every object's world vertices, x = R(q) v + p, into the vertex buffer. The body frame is the
template's frame, so MuJoCo's own re-centring of the mesh on its inertial frame never reaches the
renderer.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import mujoco
import numpy as np
import warp as wp

from simbench.physics.mujoco_model import build_model, check_model_limits
from simbench.physics.types import Problem
from simbench.policy import AUTO_POOL_BODIES
from simbench.scenario import Scenario
from simbench.scene import PhysicsScene, VertexLayout

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


@wp.kernel
def _pose_vertices_kernel(
    # Model:
    template_points: wp.array(dtype=wp.vec3),
    vertex_instance: wp.array(dtype=wp.int32),
    vertex_local: wp.array(dtype=wp.int32),
    # Data in:
    poses: wp.array2d(dtype=wp.float32),  # [object]: x y z, qw qx qy qz
    # Data out:
    points: wp.array(dtype=wp.vec3),
):
    v = wp.tid()
    i = vertex_instance[v]
    q = wp.quat(poses[i, 4], poses[i, 5], poses[i, 6], poses[i, 3])  # Warp stores x y z w
    p = wp.vec3(poses[i, 0], poses[i, 1], poses[i, 2])
    points[v] = wp.quat_rotate(q, template_points[vertex_local[v]]) + p


def pose_vertices(layout: VertexLayout, poses: wp.array, points: wp.array) -> None:
    """World vertices of every dynamic object from its pose (x y z, qw qx qy qz), into `points`."""
    if layout.num_vertices == 0:
        return
    wp.launch(_pose_vertices_kernel, layout.num_vertices,
              inputs=[layout.template_points, layout.vertex_instance, layout.vertex_local, poses], outputs=[points],
              device=poses.device)


def check_limits(scenario: Scenario, device: wp.Device) -> None:
    check_model_limits(scenario, "mujoco")


def thread_count(threads: int, bodies: int) -> int:
    """Threads of MuJoCo's pool for `physics.rigid.threads` (0: the machine's cores - 1 from
    AUTO_POOL_BODIES bodies up, none below, where the pool's hand-offs cost more than they save)."""
    if threads:
        return threads
    return max(1, (os.cpu_count() or 1) - 1) if bodies >= AUTO_POOL_BODIES else 1


@dataclass
class MujocoState:
    data: mujoco.MjData


_BAD_STATE = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC)


class MujocoSolver:
    """Steps MuJoCo C and streams the poses to the device (the frame loop's one host round-trip)."""

    def __init__(self, scene: PhysicsScene):
        self.world = build_model(scene, "mujoco")
        self.model = self.world.model
        self.layout = scene.layout
        self.substeps = scene.config.substeps
        self.threads = thread_count(scene.config.rigid.threads, scene.count)
        n = scene.count
        # staging buffer (pinned on a GPU machine) and its device copy: the frame loop allocates nothing
        self._staging = wp.zeros((max(n, 1), 7), dtype=wp.float32, device="cpu", pinned=scene.device.is_cuda)
        self._staging_view = self._staging.numpy()
        self.poses = wp.zeros((max(n, 1), 7), dtype=wp.float32, device=scene.device)

    def make_state(self) -> MujocoState:
        """MuJoCo's data at the spawn poses, on its own thread pool when the scenario asks for one."""
        data = mujoco.MjData(self.model)
        mujoco.mj_copyData(data, self.model, self.world.data)
        if self.threads > 1:
            mujoco.mju_threadpool(data, self.threads)
        return MujocoState(data)

    def body_poses(self, state: MujocoState) -> np.ndarray:
        """(N, 7) float64: position and quaternion (w x y z) of every dynamic object, from MuJoCo."""
        d = state.data
        return np.concatenate([d.xpos[self.world.body_ids], d.xquat[self.world.body_ids]], axis=1)

    def step(self, state_in: MujocoState, state_out: MujocoState) -> Problem:
        """Advance one rendered frame: `substeps` MuJoCo steps. Returns None, or (object, what) when
        MuJoCo met a bad state: it then resets the data itself, so this must not go unnoticed."""
        if state_out is not state_in:
            mujoco.mj_copyData(state_out.data, self.model, state_in.data)
        data = state_out.data
        before = [int(data.warning[w].number) for w in _BAD_STATE]
        for _ in range(self.substeps):
            mujoco.mj_step(self.model, data)
            for w, count in zip(_BAD_STATE, before):
                if data.warning[w].number > count:
                    dof = int(data.warning[w].lastinfo)
                    body = int(self.model.dof_bodyid[min(dof, self.model.nv - 1)])
                    hits = np.nonzero(self.world.body_ids == body)[0]
                    return (int(hits[0]) if len(hits) else -1,
                            f"MuJoCo found a NaN, inf or huge value in {w.name[len('mjWARN_BAD'):].lower()} "
                            f"(DOF {dof}) and reset the simulation")
        return None

    def write_vertices(self, state: MujocoState, points: wp.array) -> None:
        """Poses to the device, then every object's world vertices into `points`."""
        poses = self.body_poses(state)
        if len(poses):
            # The copy is asynchronous; the frame loop reads back once per frame (counters, state check),
            # so the staging buffer is free again before the next frame writes it.
            self._staging_view[: len(poses)] = poses
            wp.copy(self.poses, self._staging)
            pose_vertices(self.layout, self.poses, points)

    def check(self, state: MujocoState, far: float) -> Problem:
        """(object, what) if a pose is NaN/inf or farther than `far` from the origin, else None."""
        poses = self.body_poses(state)
        bad = ~np.isfinite(poses).all(axis=1)
        if bad.any():
            return int(np.argmax(bad)), "its pose is not finite (NaN or inf)"
        away = np.linalg.norm(poses[:, :3], axis=1) > far
        if away.any():
            return int(np.argmax(away)), f"it flew more than {far:g} m away"
        return None

    def energy(self, state: MujocoState) -> float:
        """Potential + kinetic energy (MuJoCo's own accounting)."""
        mujoco.mj_energyPos(self.model, state.data)
        mujoco.mj_energyVel(self.model, state.data)
        return float(state.data.energy.sum())

    def close(self) -> None:
        """Nothing to release: MuJoCo's data (and its thread pool) go with their states."""
