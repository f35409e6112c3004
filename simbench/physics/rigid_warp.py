"""Rigid dynamic objects stepped by MJWarp (the MuJoCo team's Warp port) on the render's device
(backend "mujoco_warp").

Model: the model MuJoCo C steps (mujoco_model.py), put on the device once (`put_model`). State:
MJWarp's Data (`put_data`) and the frame's report. A frame is `substeps` MJWarp steps and one report
kernel, captured once per state as a CUDA graph and replayed (on Warp's CPU device they are
launched). The vertex kernel reads MJWarp's body poses where they are, so nothing crosses to the
host inside the frame; after it, `check` reads one small report: the first object whose pose is not
finite or ran away, and MJWarp's buffer overflows.

MJWarp's contact and constraint buffers have a fixed size (`physics.rigid.nconmax`, `njmax`; by
default sized from the scene). A step that overflows them would drop contacts, so the frame stops
with a SimulationError naming the buffer, the key and a value to set.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import mujoco_warp as mjw
import numpy as np
import warp as wp

from simbench.errors import InputError
from simbench.physics.mujoco_model import build_model, check_model_limits, sleeping
from simbench.physics.types import Problem
from simbench.scenario import Scenario
from simbench.scene import PhysicsScene

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

NO_OBJECT = 2**31 - 1
# Overflows of a buffer (contacts, constraint rows, islands); solver iteration caps are not one.
BUFFER_OVERFLOWS = (mjw.OverflowType.NEFC | mjw.OverflowType.NJMAX_NNZ | mjw.OverflowType.BROADPHASE
                    | mjw.OverflowType.NARROWPHASE | mjw.OverflowType.CCD | mjw.OverflowType.NVMAX)
CONTACTS_PER_BODY = 12  # a piled bunny touches the floor or several others, up to 4 points each
ROWS_PER_CONTACT = 4  # a pyramidal friction cone of condim 3: 2 (condim - 1) rows


SPARSE_DOFS = 32  # MJWarp's Jacobian is sparse above this many degrees of freedom (6 a free body)


def newton_fails(bodies: int, device: wp.Device) -> bool:
    """Whether MJWarp's Newton solver cannot step `bodies` free bodies in one world on `device`: with a
    sparse Jacobian it scatters constraint forces in blocks sized from another compile of the kernel than
    the one it launches, and on a GPU that block asks for more registers than one has (CUDA error 701,
    seen with mujoco-warp 4.1.0 and Warp 1.20.1 on an H100 at 30 bunnies)."""
    return device.is_cuda and 6 * bodies > SPARSE_DOFS


def check_limits(scenario: Scenario, device: wp.Device) -> None:
    check_model_limits(scenario, "mujoco_warp")
    rigid, count = scenario.physics.rigid, scenario.dynamic.count
    if newton_fails(count, device) and (rigid.solver == "newton" or sleeping(rigid.sleep, "mujoco_warp", count)):
        key = "physics.rigid.solver" if rigid.solver == "newton" else "physics.rigid.sleep"
        raise InputError(scenario.where(key), key,
                         f"expected no Newton solver (nor MJWarp's sleeping, which needs it) for MJWarp on a GPU "
                         f"above {SPARSE_DOFS // 6} bodies, where its Newton fails to launch: solver 'cg' or "
                         f"'auto', or backend 'mujoco'; got {count} bodies")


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


# The frame's report, read back in one copy: the first object whose pose is not finite (NO_OBJECT: none),
# MJWarp's overflow bits, its contacts, collision pairs and constraint rows, and the farthest finite
# object's distance from the origin in millimetres (capped: it stays an int32).
REPORT_FIELDS = ("first_not_finite", "overflow", "contacts", "pairs", "rows", "farthest_mm")
FARTHEST_CAP = 2.0e6  # metres


@wp.kernel
def _frame_report_kernel(
    # Model:
    body_ids: wp.array(dtype=wp.int32),
    # Data in:
    xpos: wp.array2d(dtype=wp.vec3),
    xquat: wp.array2d(dtype=wp.quat),
    overflow: wp.array(dtype=int),
    nacon: wp.array(dtype=int),
    ncollision: wp.array(dtype=int),
    nefc: wp.array(dtype=int),
    # Data out:
    report: wp.array(dtype=wp.int32),  # REPORT_FIELDS
):
    i = wp.tid()
    b = body_ids[i]
    p = xpos[0, b]
    q = xquat[0, b]
    finite = wp.isfinite(p[0]) and wp.isfinite(p[1]) and wp.isfinite(p[2]) and wp.isfinite(q[0])
    finite = finite and wp.isfinite(q[1]) and wp.isfinite(q[2]) and wp.isfinite(q[3])
    if finite:
        wp.atomic_max(report, 5, wp.int32(wp.min(wp.length(p), FARTHEST_CAP) * 1000.0))
    else:
        wp.atomic_min(report, 0, i)
    if i == 0:
        report[1] = wp.int32(overflow[0])
        report[2] = wp.int32(nacon[0])
        report[3] = wp.int32(ncollision[0])
        report[4] = wp.int32(nefc[0])


@dataclass
class MujocoWarpState:
    data: mjw.Data
    report: wp.array  # int32, REPORT_FIELDS


def _copy_into(dst: object, src: object) -> None:
    """Every array of an MJWarp Data (or of one of its parts) copied from `src` into `dst`, on the device."""
    for f in dataclasses.fields(src):
        value = getattr(src, f.name)
        if isinstance(value, wp.array):
            wp.copy(getattr(dst, f.name), value)
        elif dataclasses.is_dataclass(value):
            _copy_into(getattr(dst, f.name), value)
        else:
            setattr(dst, f.name, value)


class MujocoWarpSolver:
    """The scene's rigid bodies in one MJWarp world on the scene's device."""

    def __init__(self, scene: PhysicsScene, use_graph: bool = True):
        self.device = scene.device
        self.source = scene.source
        # MuJoCo C's model and data: the source MJWarp copies
        self.world = build_model(scene, "mujoco_warp", newton_fails=newton_fails(scene.count, scene.device))
        self.layout = scene.layout
        self.count = scene.count
        self.substeps = scene.config.substeps
        self.use_graph = use_graph and scene.device.is_cuda
        rigid = scene.config.rigid
        self.nconmax, self.njmax = buffer_sizes(scene.count, rigid.nconmax, rigid.njmax)
        with wp.ScopedDevice(scene.device):
            self.model = mjw.put_model(self.world.model)
            self.model.opt.warn_overflow = 0  # overflows are read from d.overflow and reported as errors
        self.body_ids = wp.array(self.world.body_ids.astype(np.int32), dtype=wp.int32, device=scene.device)
        # per state stepped into, its graph (which holds the state's buffers) and the state (so its id stays its own)
        self._graphs: dict[int, tuple[object, wp.Graph]] = {}

    def make_state(self) -> MujocoWarpState:
        """MJWarp's data at the spawn poses, and a clean report."""
        with wp.ScopedDevice(self.device):
            try:
                data = mjw.put_data(self.world.model, self.world.data, nconmax=self.nconmax, njmax=self.njmax)
            except (RuntimeError, MemoryError) as exc:  # Warp's allocation failure
                raise InputError(self.source, "physics.rigid.njmax",
                                 f"MJWarp's buffers for {self.nconmax} contacts and {self.njmax} constraint rows "
                                 f"do not fit {self.device} ({exc}); lower physics.rigid.nconmax / njmax or "
                                 "dynamic.count") from None
        # a clean report before the first frame
        return MujocoWarpState(data, wp.array([NO_OBJECT, 0, 0, 0, 0, 0], dtype=wp.int32, device=self.device))

    def _substeps(self, state: MujocoWarpState) -> None:
        for _ in range(self.substeps):
            mjw.step(self.model, state.data)
        state.report[0:1].fill_(NO_OBJECT)  # the kernel's thread 0 rewrites the overflow and the counts
        state.report[5:6].zero_()
        if self.count:
            d = state.data
            wp.launch(_frame_report_kernel, self.count,
                      inputs=[self.body_ids, d.xpos, d.xquat, d.overflow, d.nacon, d.ncollision, d.nefc],
                      outputs=[state.report])

    def step(self, state_in: MujocoWarpState, state_out: MujocoWarpState) -> Problem:
        """One rendered frame on the device; what went wrong shows in `check` after it."""
        with wp.ScopedDevice(self.device):
            if state_out is not state_in:
                _copy_into(state_out.data, state_in.data)
            if not self.use_graph:
                self._substeps(state_out)
                return None
            _, graph = self._graphs.get(id(state_out), (None, None))
            if graph is None:
                with wp.ScopedCapture() as capture:
                    self._substeps(state_out)
                graph = capture.graph
                self._graphs[id(state_out)] = (state_out, graph)
            wp.capture_launch(graph)
        return None

    def write_vertices(self, state: MujocoWarpState, points: wp.array) -> None:
        """Every object's world vertices from MJWarp's body poses, on the device."""
        layout = self.layout
        if layout.num_vertices == 0:
            return
        wp.launch(_body_vertices_kernel, layout.num_vertices,
                  inputs=[layout.template_points, layout.vertex_instance, layout.vertex_local, self.body_ids,
                          state.data.xpos, state.data.xquat], outputs=[points], device=self.device)

    def check(self, state: MujocoWarpState, far: float) -> Problem:
        """(object, what) for a pose that is not finite or farther than `far`, or a buffer that overflowed
        (object -1); else None. One read-back of the frame's report."""
        bad, overflow, contacts, pairs, rows, farthest_mm = (int(x) for x in state.report.numpy())
        if overflow & BUFFER_OVERFLOWS:
            return -1, self._overflow_message(overflow, max(contacts, pairs), rows)
        if bad != NO_OBJECT:
            return bad, "its pose is not finite (NaN or inf)"
        if farthest_mm > 1000.0 * far:  # rare: the poses are read back to name the object
            away = np.linalg.norm(self.body_poses(state)[:, :3], axis=1) > far
            return int(np.argmax(away)), f"it flew more than {far:g} m away"
        return None

    def _overflow_message(self, overflow: int, contacts: int, rows: int) -> str:
        scenario = self.source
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

    def body_poses(self, state: MujocoWarpState) -> np.ndarray:
        """(N, 7) float64: position and quaternion (w x y z) of every dynamic object (a read-back)."""
        ids = self.world.body_ids
        d = state.data
        return np.concatenate([d.xpos.numpy()[0, ids], d.xquat.numpy()[0, ids]], axis=1).astype(np.float64)

    def energy(self, state: MujocoWarpState) -> float:
        """Potential + kinetic energy as MJWarp computes it (mjENBL_ENERGY), a read-back."""
        return float(state.data.energy.numpy()[0].sum())

    def close(self) -> None:
        """Drop the graphs and device buffers now, not when the garbage collector gets to them."""
        self._graphs.clear()
        self.model = None
