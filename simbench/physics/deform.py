"""Deformable dynamic objects: a Warp FEM (fixed co-rotated tetrahedra, XPBD) with the render
surface embedded in a coarse lattice.

The teapot is an open surface in three pieces, so it is not meshed itself: the lattice cells of
spacing `physics.deformable.cell_size` that the surface passes through, dilated by one layer, are
split into 6 tetrahedra each (Kuhn's subdivision, conforming across cells). Each surface vertex lies
in one tetrahedron of its cell and keeps its 4 barycentric weights; each frame one kernel maps the
surface from the lattice nodes straight into the dynamic vertex buffer.

Material: fixed co-rotated elasticity (Stomakhin et al. 2012), energy V (mu |F - R|^2 + lambda/2 (J - 1)^2)
with R the rotation of F's polar decomposition (tracked per tetrahedron from pass to pass: track_rotation),
as two XPBD constraints per tetrahedron:
C_dev = |F - R|_F with compliance 1/(2 mu V) and C_vol = det F - 1 with compliance 1/(lambda V). Both
vanish at rest, so an object at rest stays exactly at rest whatever the iteration count.

Two solvers of the same constraints (`physics.deformable.solver`):
- jacobi (the default): each pass, one launch projects every tetrahedron against the same positions,
  its nodes' masses split among the tetrahedra that share them (tet_splits: so that the moves summed
  at a node do not overshoot), and writes its 4 node moves; a second launch gathers them per node (no
  atomics: the same sums in the same order on every run). Two launches a pass, whatever the mesh.
  With `physics.deformable.threads_per_object`, each object's substep (its end, prediction and
  passes) is one thread block instead, with barriers between the steps: objects share no node, so a
  substep is one launch, then its contacts.
- gauss_seidel: the tetrahedra are greedily coloured so that no two of a colour share a node, and
  each colour is one launch that moves its nodes directly: converges in fewer passes, but a pass is
  one launch per colour (33 for the teapot's lattice), which bounds a frame on a GPU.
Each substep: predict under gravity with velocity damping, solve, resolve contacts (floors, spheres,
walls and static meshes of the static list; nodes of other objects through a wp.HashGrid), and derive
velocities from positions; a substep's contacts are one launch, and its end shares a launch with the
next substep's prediction. A frame's substeps are captured once as a graph and replayed.

One module per stage: fem_lattice (the lattice and its tables, on the host), fem_elastic (the
constraints and both solvers' passes), fem_contacts, fem_surface (the embedding); this module holds the
substeps' prediction and end, and the solver that runs them.
"""
from __future__ import annotations

import numpy as np
import warp as wp

from simbench.errors import InputError
from simbench.physics.fem_contacts import contact_corrections, obstacles_of
from simbench.physics.fem_elastic import (
    TetModel,
    gather_node,
    jacobi_pass,
    jacobi_tet,
    project_colour,
    tet_strain,
)
from simbench.physics.fem_lattice import build_lattice, colour_tets, corner_slots, tet_splits
from simbench.physics.fem_surface import Embedding, embed_surface
from simbench.scenario import Scenario
from simbench.scene import Scene, quat_to_matrix
from simbench.shapes import template_mesh

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

DEFAULT_ITERATIONS = {"jacobi": 6, "gauss_seidel": 2}  # passes per substep when the scenario says 0
MAX_INDEX = 2**31 - 1  # lattice nodes, tetrahedra and their corners are indexed by int32
# tets, Dm^-1, volume, multipliers, rotation, corrections and their slots, colour
BYTES_PER_TET = 4 * 16 + 36 + 4 + 8 + 16 + 4 * (12 + 4) + 4


@wp.func
def _predict_node(
    i: int,
    node_object: wp.array(dtype=wp.int32),
    gravity: wp.vec3,
    damping: float,
    dt: float,
    box_set: int,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    x_prev: wp.array(dtype=wp.vec3),
    bounds_lower: wp.array2d(dtype=wp.vec3),
    bounds_upper: wp.array2d(dtype=wp.vec3),
):
    """Node i's velocity under gravity with damping, and its predicted position, which extends its
    object's box in set box_set."""
    vel = (v[i] + gravity * dt) * (1.0 - damping)
    v[i] = vel
    x_prev[i] = x[i]
    p = x[i] + vel * dt
    x[i] = p
    obj = node_object[i]
    wp.atomic_min(bounds_lower, box_set, obj, p)  # a compare-and-swap only where this node extends the box
    wp.atomic_max(bounds_upper, box_set, obj, p)


@wp.kernel
def _predict_kernel(
    # Model:
    node_object: wp.array(dtype=wp.int32),
    gravity: wp.vec3,
    damping: float,
    dt: float,
    box_set: int,
    # Data out:
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    x_prev: wp.array(dtype=wp.vec3),
    bounds_lower: wp.array2d(dtype=wp.vec3),  # (2, objects): two sets of boxes of predicted positions, one
    bounds_upper: wp.array2d(dtype=wp.vec3),  # per substep in turn (the other is being cleared)
):
    """A frame's first prediction; later substeps' are made by _finish_substep_kernel."""
    _predict_node(wp.tid(), node_object, gravity, damping, dt, box_set, x, v, x_prev, bounds_lower, bounds_upper)


@wp.func
def _finish_node(i: int, dt: float, x_prev: wp.array(dtype=wp.vec3), x: wp.array(dtype=wp.vec3),
                 delta: wp.array(dtype=wp.vec3), count: wp.array(dtype=wp.int32), v: wp.array(dtype=wp.vec3)):
    """Node i's substep end: the average of its contact corrections, then its velocity from its move
    (XPBD's v = (x - x_prev) / dt); clears its contact sums."""
    c = count[i]
    p = x[i]
    if c > 0:
        p = p + delta[i] / float(c)
        x[i] = p
    v[i] = (p - x_prev[i]) / dt
    delta[i] = wp.vec3(0.0)
    count[i] = 0


@wp.kernel
def _finish_substep_kernel(
    # Model:
    node_object: wp.array(dtype=wp.int32),
    gravity: wp.vec3,
    damping: float,
    dt: float,
    box_set: int,
    predict_next: int,
    # Data out:
    x_prev: wp.array(dtype=wp.vec3),
    x: wp.array(dtype=wp.vec3),
    delta: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
    v: wp.array(dtype=wp.vec3),
    bounds_lower: wp.array2d(dtype=wp.vec3),
    bounds_upper: wp.array2d(dtype=wp.vec3),
):
    """The substep's end (_finish_node); clears this substep's boxes. With predict_next, also the next
    substep's prediction, into the other set of boxes (one launch, not two)."""
    i = wp.tid()
    if i < bounds_lower.shape[1]:
        bounds_lower[box_set, i] = wp.vec3(wp.inf)
        bounds_upper[box_set, i] = wp.vec3(-wp.inf)
    _finish_node(i, dt, x_prev, x, delta, count, v)
    if predict_next != 0:
        _predict_node(i, node_object, gravity, damping, dt, 1 - box_set, x, v, x_prev, bounds_lower, bounds_upper)


@wp.func_native("""
#if defined(__CUDA_ARCH__)
__syncthreads();
#endif
""")
def _block_barrier(): ...  # the block's earlier writes are visible to all its threads (one thread on the CPU)


@wp.kernel
def _object_substep_kernel(
    # Model:
    model: TetModel,
    tet_split: wp.array(dtype=wp.float32),
    corner_slot: wp.array(dtype=wp.int32),
    node_first: wp.array(dtype=wp.int32),
    gravity: wp.vec3,
    damping: float,
    dt: float,
    nodes_per_object: int,
    tets_per_object: int,
    lanes: int,  # threads per object: the launch's block size (1 on the CPU, whose threads run in turn)
    passes: int,
    box_set: int,
    finish_previous: int,
    # Data out:
    x_prev: wp.array(dtype=wp.vec3),
    x: wp.array(dtype=wp.vec3),
    delta: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
    v: wp.array(dtype=wp.vec3),
    bounds_lower: wp.array2d(dtype=wp.vec3),
    bounds_upper: wp.array2d(dtype=wp.vec3),
    multipliers: wp.array(dtype=wp.vec2),
    rotations: wp.array(dtype=wp.quat),
    corrections: wp.array(dtype=wp.vec3),
):
    """One object's substep in one thread block: the last substep's end (finish_previous), this
    substep's prediction, then `passes` Jacobi passes, the same arithmetic in the same order as the
    launches per pass. Objects share no node or tetrahedron, so a barrier of the block is all that
    orders one step after another: a substep is one launch, not two a pass."""
    obj, lane = wp.tid()
    first_node = obj * nodes_per_object
    first_tet = obj * tets_per_object
    # only this object's nodes extend its boxes; both sets are cleared, as the launches per pass leave them
    if lane == 0:
        for b in range(2):
            bounds_lower[b, obj] = wp.vec3(wp.inf)
            bounds_upper[b, obj] = wp.vec3(-wp.inf)
    _block_barrier()
    for i in range(first_node + lane, first_node + nodes_per_object, lanes):
        if finish_previous != 0:
            _finish_node(i, dt, x_prev, x, delta, count, v)
        _predict_node(i, model.node_object, gravity, damping, dt, box_set, x, v, x_prev, bounds_lower, bounds_upper)
    _block_barrier()
    for k in range(passes):
        for t in range(first_tet + lane, first_tet + tets_per_object, lanes):
            jacobi_tet(t, model, tet_split, corner_slot, dt, int(k == 0), x, multipliers, rotations, corrections)
        _block_barrier()
        for i in range(first_node + lane, first_node + nodes_per_object, lanes):
            gather_node(i, node_first, corrections, x)
        _block_barrier()


@wp.kernel
def _check_state_kernel(
    # Model:
    node_object: wp.array(dtype=wp.int32),
    far: float,
    # Data in:
    x: wp.array(dtype=wp.vec3),
    # Data out:
    bad: wp.array(dtype=wp.int32),
):
    """bad[0]: the lowest object with a node that is not finite or farther than `far` (else big)."""
    i = wp.tid()
    p = x[i]
    finite = wp.isfinite(p[0]) and wp.isfinite(p[1]) and wp.isfinite(p[2])
    if not finite or wp.length(p) > far:
        wp.atomic_min(bad, 0, node_object[i])


def check_limits(scenario: Scenario, device: wp.Device) -> None:
    """The FEM's sizes, from the scenario alone, before anything is built (InputError: exit 2)."""
    dyn, cfg = scenario.dynamic, scenario.physics.deformable
    if cfg.threads_per_object and cfg.solver != "jacobi":
        raise InputError(scenario.source, "physics.deformable.threads_per_object",
                         f"expected 0 with the {cfg.solver} solver (a block per object runs Jacobi passes), got "
                         f"{cfg.threads_per_object}")
    template = template_mesh(dyn.kind, dyn.scale, dyn.segments)
    extent = template.vertices.max(axis=0) - template.vertices.min(axis=0)
    cells = float(np.prod(np.ceil(extent / cfg.cell_size) + 4))  # the lattice's box: an upper bound
    tets = 6 * cells * dyn.count
    if 4 * tets > MAX_INDEX:
        raise InputError(scenario.source, "physics.deformable.cell_size",
                         f"expected a lattice of under {MAX_INDEX // 4} tetrahedra in all, got up to {tets:.3g} "
                         f"({dyn.count} objects at cell size {cfg.cell_size:g} m): raise the cell size or lower "
                         "dynamic.count")
    if device.is_cuda and tets * BYTES_PER_TET > device.total_memory:
        raise InputError(scenario.source, "physics.deformable.cell_size",
                         f"expected a lattice that fits {device.name}'s {device.total_memory / 2**30:.0f} GiB, got "
                         f"up to {tets * BYTES_PER_TET / 2**30:.0f} GiB of tetrahedra: raise the cell size or "
                         "lower dynamic.count")


class DeformableSolver:
    """All deformable objects of a scene, on the device; `step()` advances one rendered frame."""

    def __init__(self, scene: Scene, use_graph: bool = True):
        self.scene = scene
        self.use_graph = use_graph
        self._graph = None
        cfg = scene.scenario.physics
        dev = scene.device
        dyn = scene.dynamic
        self.lattice = build_lattice(dyn.template, cfg.deformable.cell_size)
        lat = self.lattice
        n_obj = dyn.count
        nn, nt = len(lat.nodes), len(lat.tets)
        rot = quat_to_matrix(dyn.spawn_quaternions)
        x0 = (np.einsum("nij,vj->nvi", rot, lat.nodes) + dyn.spawn_positions[:, None]).reshape(-1, 3)
        tets = (lat.tets[None] + (np.arange(n_obj) * nn)[:, None, None]).reshape(-1, 4)
        rest = lat.nodes[lat.tets]
        dm = np.stack([rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0], rest[:, 3] - rest[:, 0]], axis=2)
        volume = np.abs(np.linalg.det(dm)) / 6
        mass = np.zeros(nn)
        np.add.at(mass, lat.tets.reshape(-1), np.repeat(volume * cfg.deformable.density / 4, 4))
        e, nu = cfg.deformable.youngs_modulus, cfg.deformable.poisson_ratio
        # every instance's tetrahedra and nodes, host side (the device model and the Jacobi splits read them)
        rest_inverse = np.tile(np.linalg.inv(dm), (n_obj, 1, 1))
        volumes, inverse_mass = np.tile(volume, n_obj), np.tile(1.0 / mass, n_obj)
        self.model = TetModel()
        self.model.tets = wp.array(tets.astype(np.int32), dtype=wp.vec4i, device=dev)
        self.model.rest_inverse = wp.array(rest_inverse.astype(np.float32), dtype=wp.mat33, device=dev)
        self.model.rest_volume = wp.array(volumes.astype(np.float32), dtype=wp.float32, device=dev)
        self.model.inverse_mass = wp.array(inverse_mass.astype(np.float32), dtype=wp.float32, device=dev)
        self.model.node_object = wp.array(np.repeat(np.arange(n_obj, dtype=np.int32), nn), dtype=wp.int32,
                                          device=dev)
        self.model.mu = e / (2 * (1 + nu))
        self.model.lam = e * nu / ((1 + nu) * (1 - 2 * nu))
        self.x = wp.array(x0.astype(np.float32), dtype=wp.vec3, device=dev)
        self.v = wp.zeros_like(self.x)
        self.x_prev = wp.zeros_like(self.x)
        self._delta = wp.zeros_like(self.x)
        self._count = wp.zeros(len(x0), dtype=wp.int32, device=dev)
        self._bounds_lower = wp.full((2, n_obj), wp.vec3(np.inf), dtype=wp.vec3, device=dev)
        self._bounds_upper = wp.full((2, n_obj), wp.vec3(-np.inf), dtype=wp.vec3, device=dev)
        self._multipliers = wp.zeros(len(tets), dtype=wp.vec2, device=dev)
        # each tetrahedron's rotation, tracked from pass to pass; at the spawn pose, its object's (x y z w)
        self._rotations = wp.array(np.repeat(dyn.spawn_quaternions[:, [1, 2, 3, 0]], nt, axis=0).astype(np.float32),
                                   dtype=wp.quat, device=dev)
        self.solver = cfg.deformable.solver
        self.iterations = cfg.deformable.iterations or DEFAULT_ITERATIONS[self.solver]
        self.threads_per_object = cfg.deformable.threads_per_object
        if self.solver == "jacobi":
            first, slot = corner_slots(tets, len(x0))
            self._node_first = wp.array(first.astype(np.int32), dtype=wp.int32, device=dev)
            self._corner_slot = wp.array(slot.astype(np.int32), dtype=wp.int32, device=dev)
            stiffer = max(2 * self.model.mu, self.model.lam)
            compliance = 1.0 / (stiffer * volumes * cfg.timestep**2)
            splits = tet_splits(tets, rest_inverse, inverse_mass, compliance)
            self._tet_split = wp.array(splits.astype(np.float32), dtype=wp.float32, device=dev)
            self._corrections = wp.zeros(4 * len(tets), dtype=wp.vec3, device=dev)
        else:
            # Colour one template's tets and repeat for every instance (instances share no nodes).
            ranges, order = [], []
            for colour in colour_tets(lat.tets):
                members = (colour[None] + (np.arange(n_obj) * nt)[:, None]).reshape(-1)
                ranges.append((sum(len(o) for o in order), len(members)))
                order.append(members)
            self._colour_tets = wp.array(np.concatenate(order).astype(np.int32) if order else np.zeros(0, np.int32),
                                         dtype=wp.int32, device=dev)
            self._colour_ranges = ranges
        self._strain = wp.zeros(len(tets), dtype=wp.float32, device=dev)
        self._bad = wp.zeros(1, dtype=wp.int32, device=dev)
        self.embedding = Embedding()
        self.embedding.tets = self.model.tets
        self.embedding.surface_tet = wp.array(lat.surface_tet.astype(np.int32), dtype=wp.int32, device=dev)
        self.embedding.surface_weights = wp.array(lat.surface_weights.astype(np.float32), dtype=wp.vec4, device=dev)
        self.embedding.vertex_instance = dyn.vertex_instance
        self.embedding.vertex_local = dyn.vertex_local
        self.embedding.tets_per_object = nt
        self.obstacles, self._obstacle_meshes = obstacles_of(scene)
        self.contact_radius = cfg.deformable.cell_size
        self.grid = wp.HashGrid(64, 64, 64, device=dev)
        self.dt = cfg.timestep
        self.substeps = cfg.substeps
        self.gravity = wp.vec3(*cfg.gravity)
        self.damping = cfg.deformable.damping
        self.friction = cfg.rigid.friction

    def step(self) -> tuple[int, str] | None:
        """One rendered frame: `substeps` XPBD substeps, all on the device (problems show in check()).

        With `use_graph` the substeps' launches are captured once (a CUDA graph, or Warp's CPU
        capture) and replayed: the same kernels on the same buffers, without the host's per-launch
        cost."""
        if self.x.shape[0] == 0:
            return None
        self.grid.build(self.x, self.contact_radius)  # outside the graph: it may grow its buffers
        if not self.use_graph:
            self._substeps()
            return None
        if self._graph is None:
            with wp.ScopedCapture(self.scene.device) as capture:
                self._substeps()
            self._graph = capture.graph
        wp.capture_launch(self._graph)
        return None

    def _solve(self) -> None:
        """The elastic constraints: `iterations` passes of the scenario's solver."""
        if self.solver == "jacobi":
            for k in range(self.iterations):
                jacobi_pass(self.model, self._tet_split, self._corner_slot, self._node_first, self.dt, k == 0,
                            self.x, self._multipliers, self._rotations, self._corrections)
            return
        self._multipliers.zero_()
        for _ in range(self.iterations):
            for first, size in self._colour_ranges:
                project_colour(self.model, self._colour_tets, first, size, self.dt, self._multipliers,
                               self._rotations, self.x)

    def _substeps(self) -> None:
        """A frame's substeps: launches per pass, or with `threads_per_object` a block per object."""
        if self.threads_per_object:
            self._substeps_by_object()
        else:
            self._substeps_by_pass()

    def _node_state(self) -> list[wp.array]:
        """The per-node state and object boxes that a substep's end and prediction write."""
        return [self.x_prev, self.x, self._delta, self._count, self.v, self._bounds_lower, self._bounds_upper]

    def _substeps_by_pass(self) -> None:
        """Substep k predicts into box set k % 2 and its end clears that set while the next prediction
        fills the other, so the end and the next prediction share a launch."""
        self._predict(0)
        for k in range(self.substeps):
            self._solve()
            self._contacts(k % 2)
            self._finish_substep(k % 2, predict_next=k + 1 < self.substeps)

    def _substeps_by_object(self) -> None:
        """Jacobi with `threads_per_object`: each substep's end (of the one before), prediction and passes
        in one launch of a thread block per object, then its contacts; the frame's last end at the end."""
        dev = self.scene.device
        lanes = self.threads_per_object if dev.is_cuda else 1
        lat = self.lattice
        for k in range(self.substeps):
            wp.launch(_object_substep_kernel, (self.scene.dynamic.count, lanes),
                      inputs=[self.model, self._tet_split, self._corner_slot, self._node_first, self.gravity,
                              self.damping, self.dt, len(lat.nodes), len(lat.tets), lanes, self.iterations, k % 2,
                              int(k > 0)],
                      outputs=[*self._node_state(), self._multipliers, self._rotations, self._corrections],
                      block_dim=lanes, device=dev)
            self._contacts(k % 2)
        self._finish_substep((self.substeps - 1) % 2, predict_next=False)

    def _predict(self, box_set: int) -> None:
        """A frame's first prediction, into box set `box_set`."""
        wp.launch(_predict_kernel, self.x.shape[0],
                  inputs=[self.model.node_object, self.gravity, self.damping, self.dt, box_set],
                  outputs=[self.x, self.v, self.x_prev, self._bounds_lower, self._bounds_upper],
                  device=self.scene.device)

    def _finish_substep(self, box_set: int, predict_next: bool) -> None:
        """A substep's end, which clears box set `box_set`; with predict_next, the next prediction too."""
        wp.launch(_finish_substep_kernel, self.x.shape[0],
                  inputs=[self.model.node_object, self.gravity, self.damping, self.dt, box_set, int(predict_next)],
                  outputs=self._node_state(), device=self.scene.device)

    def _contacts(self, box_set: int) -> None:
        """Every contact of a substep (surface against the static list, nodes against other objects)."""
        contact_corrections(self.embedding, self.obstacles, self.friction, self.grid, self.model.node_object,
                            self.contact_radius, box_set, self.x_prev, self.x, self._bounds_lower,
                            self._bounds_upper, self._delta, self._count)

    def check(self, far: float) -> tuple[int, str] | None:
        """(object, what) if a node is NaN/inf or farther than `far` from the origin, else None."""
        n = self.x.shape[0]
        if n == 0:
            return None
        self._bad.fill_(2**31 - 1)
        wp.launch(_check_state_kernel, n, inputs=[self.model.node_object, far, self.x], outputs=[self._bad],
                  device=self.scene.device)
        obj = int(self._bad.numpy()[0])
        if obj == 2**31 - 1:
            return None
        return obj, f"a lattice node is NaN, inf or more than {far:g} m away"

    def write_vertices(self) -> None:
        """The render surface of every object, from its lattice, into the dynamic vertex buffer."""
        dyn = self.scene.dynamic
        if dyn.num_vertices == 0:
            return
        embed_surface(self.embedding, self.x, dyn.points)

    def strain(self) -> np.ndarray:
        """Green strain magnitude per tetrahedron (host; for tests and diagnostics)."""
        tet_strain(self.model, self.x, self._strain)
        return self._strain.numpy()

    def close(self) -> None:
        """Drop the captured graph (it holds the buffers' addresses) before the buffers go."""
        self._graph = None
