"""Rigid dynamic objects stepped by MJWarp (the MuJoCo team's Warp port) on the render's device.

The model is the one MuJoCo C steps (rigid.build_model), put on the device once (`put_model`,
`put_data`). A frame is `substeps` MJWarp steps and one report kernel, captured once as a CUDA graph
and replayed (on Warp's CPU device they are launched). The vertex kernel reads MJWarp's body poses
where they are, so nothing crosses to the host inside the frame; after it, `check` reads one small
report: the first object whose pose is not finite or ran away, and MJWarp's buffer overflows.

MJWarp's contact and constraint buffers have a fixed size (`physics.rigid.nconmax`, `njmax`; by
default sized from the scene). A step that overflows them would drop contacts, so the frame stops
with a SimulationError naming the buffer, the key and a value to set.
"""

from __future__ import annotations

import mujoco_warp as mjw
import numpy as np
import warp as wp

from simbench.errors import InputError
from simbench.physics.rigid import build_model
from simbench.scene import Scene

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

NO_OBJECT = 2**31 - 1
# Overflows of a buffer (contacts, constraint rows, islands); solver iteration caps are not one.
BUFFER_OVERFLOWS = (mjw.OverflowType.NEFC | mjw.OverflowType.NJMAX_NNZ | mjw.OverflowType.BROADPHASE
                    | mjw.OverflowType.NARROWPHASE | mjw.OverflowType.CCD | mjw.OverflowType.NVMAX)
CONTACTS_PER_BODY = 12  # a piled bunny touches the floor or several others, up to 4 points each
ROWS_PER_CONTACT = 4  # a pyramidal friction cone of condim 3: 2 (condim - 1) rows


def buffer_sizes(count: int, nconmax: int, njmax: int) -> tuple[int, int]:
    """MJWarp's contact and constraint-row capacities for `count` free bodies (0: sized from the scene)."""
    contacts = nconmax or 64 + CONTACTS_PER_BODY * count
    return contacts, njmax or ROWS_PER_CONTACT * contacts


@wp.kernel
def _body_vertices_kernel(
    # Model:
    template_points: wp.array(dtype=wp.vec3),
    vertex_instance: wp.array(dtype=wp.int32),
    vertex_local: wp.array(dtype=wp.int32),
    body_ids: wp.array(dtype=wp.int32),
    # Data in:
    xpos: wp.array2d(dtype=wp.vec3),
    xquat: wp.array2d(dtype=wp.quat),  # w x y z in MJWarp's storage, as MuJoCo's
    # Data out:
    points: wp.array(dtype=wp.vec3),
):
    v = wp.tid()
    b = body_ids[vertex_instance[v]]
    q = xquat[0, b]
    rotation = wp.quat(q[1], q[2], q[3], q[0])  # Warp's order: x y z w
    points[v] = wp.quat_rotate(rotation, template_points[vertex_local[v]]) + xpos[0, b]


@wp.kernel
def _frame_report_kernel(
    # Model:
    body_ids: wp.array(dtype=wp.int32),
    far: float,
    # Data in:
    xpos: wp.array2d(dtype=wp.vec3),
    xquat: wp.array2d(dtype=wp.quat),
    overflow: wp.array(dtype=int),
    nacon: wp.array(dtype=int),
    ncollision: wp.array(dtype=int),
    nefc: wp.array(dtype=int),
    # Data out:
    report: wp.array(dtype=wp.int32),  # first bad object, overflow bits, contacts, pairs, rows
):
    i = wp.tid()
    b = body_ids[i]
    p = xpos[0, b]
    q = xquat[0, b]
    finite = wp.isfinite(p[0]) and wp.isfinite(p[1]) and wp.isfinite(p[2]) and wp.isfinite(q[0])
    finite = finite and wp.isfinite(q[1]) and wp.isfinite(q[2]) and wp.isfinite(q[3])
    if not finite or wp.length(p) > far:
        wp.atomic_min(report, 0, i)
    if i == 0:
        report[1] = wp.int32(overflow[0])
        report[2] = wp.int32(nacon[0])
        report[3] = wp.int32(ncollision[0])
        report[4] = wp.int32(nefc[0])


class MujocoWarpSolver:
    """The scene's rigid bodies in one MJWarp world on the scene's device."""

    def __init__(self, scene: Scene, far: float, use_graph: bool = True):
        self.scene = scene
        self.world = build_model(scene, "mujoco_warp")  # MuJoCo C's model and data: the source MJWarp copies
        self.substeps = scene.scenario.physics.substeps
        self.far = far
        self.use_graph = use_graph and scene.device.is_cuda
        rigid = scene.scenario.physics.rigid
        self.nconmax, self.njmax = buffer_sizes(scene.dynamic.count, rigid.nconmax, rigid.njmax)
        with wp.ScopedDevice(scene.device):
            self.model = mjw.put_model(self.world.model)
            self.model.opt.warn_overflow = 0  # overflows are read from d.overflow and reported as errors
            try:
                self.data = mjw.put_data(self.world.model, self.world.data, nconmax=self.nconmax, njmax=self.njmax)
            except (RuntimeError, MemoryError) as exc:  # Warp's allocation failure
                raise InputError(scene.scenario.source, "physics.rigid.njmax",
                                 f"MJWarp's buffers for {self.nconmax} contacts and {self.njmax} constraint rows "
                                 f"do not fit {scene.device} ({exc}); lower physics.rigid.nconmax / njmax or "
                                 "dynamic.count") from None
        self.body_ids = wp.array(self.world.body_ids.astype(np.int32), dtype=wp.int32, device=scene.device)
        # first bad object, overflow bits, contacts, pairs, rows: a clean state before the first frame
        self._report = wp.array([NO_OBJECT, 0, 0, 0, 0], dtype=wp.int32, device=scene.device)
        self._graph = None

    def _substeps(self) -> None:
        for _ in range(self.substeps):
            mjw.step(self.model, self.data)
        self._report[0:1].fill_(NO_OBJECT)  # the kernel's thread 0 rewrites the rest
        n = self.scene.dynamic.count
        if n:
            d = self.data
            wp.launch(_frame_report_kernel, n, inputs=[self.body_ids, self.far, d.xpos, d.xquat, d.overflow, d.nacon,
                                                       d.ncollision, d.nefc], outputs=[self._report])

    def step(self) -> tuple[int, str] | None:
        """One rendered frame on the device; what went wrong shows in `check` after it."""
        with wp.ScopedDevice(self.scene.device):
            if not self.use_graph:
                self._substeps()
            else:
                if self._graph is None:
                    with wp.ScopedCapture() as capture:
                        self._substeps()
                    self._graph = capture.graph
                wp.capture_launch(self._graph)
        return None

    def write_vertices(self) -> None:
        """Every object's world vertices from MJWarp's body poses, on the device."""
        dyn = self.scene.dynamic
        if dyn.num_vertices == 0:
            return
        wp.launch(_body_vertices_kernel, dyn.num_vertices,
                  inputs=[dyn.template_points, dyn.vertex_instance, dyn.vertex_local, self.body_ids, self.data.xpos,
                          self.data.xquat], outputs=[dyn.points], device=self.scene.device)

    def check(self, far: float) -> tuple[int, str] | None:
        """(object, what) for a pose that is not finite or farther than `far`, or a buffer that overflowed
        (object -1); else None. One read-back of the frame's report."""
        bad, overflow, contacts, pairs, rows = (int(x) for x in self._report.numpy())
        if overflow & BUFFER_OVERFLOWS:
            return -1, self._overflow_message(overflow, max(contacts, pairs), rows)
        if bad != NO_OBJECT:
            return bad, f"its pose is not finite (NaN or inf) or it flew more than {self.far:g} m away"
        return None

    def _overflow_message(self, overflow: int, contacts: int, rows: int) -> str:
        scenario = self.scene.scenario.source or self.scene.scenario.name
        if overflow & (mjw.OverflowType.BROADPHASE | mjw.OverflowType.NARROWPHASE | mjw.OverflowType.CCD):
            need = max(contacts, 2 * self.nconmax)
            return (f"{scenario}: MJWarp's contact buffer overflowed ({contacts} contacts or pairs for "
                    f"physics.rigid.nconmax = {self.nconmax}); set physics.rigid.nconmax to {need} or more")
        if overflow & mjw.OverflowType.NEFC:
            need = max(rows, 2 * self.njmax)
            return (f"{scenario}: MJWarp's constraint buffer overflowed ({rows} rows for physics.rigid.njmax = "
                    f"{self.njmax}); set physics.rigid.njmax to {need} or more")
        return (f"{scenario}: MJWarp's buffers overflowed (flags {overflow:#x}); raise physics.rigid.nconmax "
                f"({self.nconmax}) and physics.rigid.njmax ({self.njmax})")

    def body_poses(self) -> np.ndarray:
        """(N, 7) float64: position and quaternion (w x y z) of every dynamic object (a read-back)."""
        ids = self.world.body_ids
        return np.concatenate([self.data.xpos.numpy()[0, ids], self.data.xquat.numpy()[0, ids]], axis=1).astype(
            np.float64)

    def energy(self) -> float:
        """Potential + kinetic energy as MJWarp computes it (mjENBL_ENERGY), a read-back."""
        return float(self.data.energy.numpy()[0].sum())

    def close(self) -> None:
        """Drop the graph and device buffers now, not when the garbage collector gets to them."""
        self._graph = None
        self.model = self.data = None
