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

Model and State (fem_types.py): the lattice and its tables are built once; a State carries node
positions, velocities and tracked rotations from frame to frame, and the solver's scratch arrays are
rewritten every substep. One module per stage: fem_lattice (the lattice and its tables, on the host),
fem_elastic (the constraints and both solvers' passes), fem_contacts, fem_surface (the embedding);
this module holds the substeps' prediction and end, and the solver that runs them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from simbench.errors import InputError
from simbench.physics.fem_contacts import Contacts, contact_corrections, obstacles_of
from simbench.physics.fem_elastic import gather_node, jacobi_pass, jacobi_tet, project_colour, tet_strain
from simbench.physics.fem_lattice import Lattice, build_lattice, colour_tets, corner_slots, tet_splits
from simbench.physics.fem_surface import Embedding, embed_surface
from simbench.physics.fem_types import FemScratch, FemState, JacobiTables, SubstepParams, TetModel
from simbench.physics.types import Problem
from simbench.scenario import Scenario
from simbench.scene import PhysicsScene, quat_to_matrix
from simbench.shapes import template_mesh
from simbench.sync import block_barrier

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

DEFAULT_ITERATIONS = {"jacobi": 6, "gauss_seidel": 2}  # passes per substep when the scenario says 0
MAX_INDEX = 2**31 - 1  # lattice nodes, tetrahedra and their corners are indexed by int32
# tets, Dm^-1, volume, multipliers, rotation, corrections and their slots, colour
BYTES_PER_TET = 4 * 16 + 36 + 4 + 8 + 16 + 4 * (12 + 4) + 4


@wp.func
def _predict_node(i: int, model: TetModel, params: SubstepParams, box_set: int, state: FemState,
                  scratch: FemScratch):
    """Node i's velocity under gravity with damping, and its predicted position, which extends its
    object's box in set box_set."""
    vel = (state.v[i] + params.gravity * params.dt) * (1.0 - params.damping)
    state.v[i] = vel
    scratch.x_prev[i] = state.x[i]
    p = state.x[i] + vel * params.dt
    state.x[i] = p
    obj = model.node_object[i]
    # a compare-and-swap only where this node extends the box
    wp.atomic_min(scratch.bounds_lower, box_set, obj, p)
    wp.atomic_max(scratch.bounds_upper, box_set, obj, p)


@wp.kernel
def _predict_kernel(
    # Model:
    model: TetModel,
    # In:
    params: SubstepParams,
    box_set: int,
    # Data out:
    state: FemState,
    scratch: FemScratch,
):
    """A frame's first prediction; later substeps' are made by _finish_substep_kernel."""
    _predict_node(wp.tid(), model, params, box_set, state, scratch)


@wp.func
def _finish_node(i: int, dt: float, state: FemState, scratch: FemScratch):
    """Node i's substep end: the average of its contact corrections, then its velocity from its move
    (XPBD's v = (x - x_prev) / dt); clears its contact sums."""
    c = scratch.count[i]
    p = state.x[i]
    if c > 0:
        p = p + scratch.delta[i] / float(c)
        state.x[i] = p
    state.v[i] = (p - scratch.x_prev[i]) / dt
    scratch.delta[i] = wp.vec3(0.0)
    scratch.count[i] = 0


@wp.kernel
def _finish_substep_kernel(
    # Model:
    model: TetModel,
    # In:
    params: SubstepParams,
    box_set: int,
    predict_next: int,
    # Data out:
    state: FemState,
    scratch: FemScratch,
):
    """The substep's end (_finish_node); clears this substep's boxes. With predict_next, also the next
    substep's prediction, into the other set of boxes (one launch, not two)."""
    i = wp.tid()
    if i < scratch.bounds_lower.shape[1]:
        scratch.bounds_lower[box_set, i] = wp.vec3(wp.inf)
        scratch.bounds_upper[box_set, i] = wp.vec3(-wp.inf)
    _finish_node(i, params.dt, state, scratch)
    if predict_next != 0:
        _predict_node(i, model, params, 1 - box_set, state, scratch)


@wp.kernel
def _object_substep_kernel(
    # Model:
    model: TetModel,
    jacobi: JacobiTables,
    # In:
    params: SubstepParams,
    lanes: int,  # threads per object: the launch's block size (1 on the CPU, whose threads run in turn)
    passes: int,
    box_set: int,
    finish_previous: int,
    # Data out:
    state: FemState,
    scratch: FemScratch,
):
    """One object's substep in one thread block: the last substep's end (finish_previous), this
    substep's prediction, then `passes` Jacobi passes, the same arithmetic in the same order as the
    launches per pass. Objects share no node or tetrahedron, so a barrier of the block is all that
    orders one step after another: a substep is one launch, not two a pass."""
    obj, lane = wp.tid()
    first_node = obj * model.nodes_per_object
    first_tet = obj * model.tets_per_object
    # only this object's nodes extend its boxes; both sets are cleared, as the launches per pass leave them
    if lane == 0:
        for b in range(2):
            scratch.bounds_lower[b, obj] = wp.vec3(wp.inf)
            scratch.bounds_upper[b, obj] = wp.vec3(-wp.inf)
    block_barrier()
    for i in range(first_node + lane, first_node + model.nodes_per_object, lanes):
        if finish_previous != 0:
            _finish_node(i, params.dt, state, scratch)
        _predict_node(i, model, params, box_set, state, scratch)
    block_barrier()
    for k in range(passes):
        for t in range(first_tet + lane, first_tet + model.tets_per_object, lanes):
            jacobi_tet(t, model, jacobi, params.dt, int(k == 0), state, scratch)
        block_barrier()
        for i in range(first_node + lane, first_node + model.nodes_per_object, lanes):
            gather_node(i, jacobi, scratch, state)
        block_barrier()


@wp.kernel
def _check_state_kernel(
    # Model:
    node_object: wp.array(dtype=wp.int32),
    # In:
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
        key = "physics.deformable.threads_per_object"
        raise InputError(scenario.where(key), key,
                         f"expected 0 with the {cfg.solver} solver (a block per object runs Jacobi passes), got "
                         f"{cfg.threads_per_object}")
    template = template_mesh(dyn.kind, dyn.scale, dyn.segments)
    extent = template.vertices.max(axis=0) - template.vertices.min(axis=0)
    cells = float(np.prod(np.ceil(extent / cfg.cell_size) + 4))  # the lattice's box: an upper bound
    tets = 6 * cells * dyn.count
    if 4 * tets > MAX_INDEX:
        raise InputError(scenario.where("physics.deformable.cell_size"), "physics.deformable.cell_size",
                         f"expected a lattice of under {MAX_INDEX // 4} tetrahedra in all, got up to {tets:.3g} "
                         f"({dyn.count} objects at cell size {cfg.cell_size:g} m): raise the cell size or lower "
                         "dynamic.count")
    if device.is_cuda and tets * BYTES_PER_TET > device.total_memory:
        raise InputError(scenario.where("physics.deformable.cell_size"), "physics.deformable.cell_size",
                         f"expected a lattice that fits {device.name}'s {device.total_memory / 2**30:.0f} GiB, got "
                         f"up to {tets * BYTES_PER_TET / 2**30:.0f} GiB of tetrahedra: raise the cell size or "
                         "lower dynamic.count")


@dataclass
class FemModel:
    """Everything the FEM builds once: the lattice and its device tables, the solver's tables, the
    embedded surface and the contacts' obstacles, and the spawn state."""

    lattice: Lattice
    tet: TetModel
    params: SubstepParams
    solver: str  # jacobi | gauss_seidel
    iterations: int  # passes per substep
    jacobi: JacobiTables | None  # solver jacobi
    colour_tets: wp.array | None  # solver gauss_seidel: the tetrahedra colour by colour
    colours: list[tuple[int, int]]  # (first, size) of each colour in colour_tets
    embedding: Embedding
    contacts: Contacts
    obstacle_meshes: list[wp.Mesh]  # kept alive: the contacts query them by id
    x0: np.ndarray  # (nodes, 3): the lattice at the spawn poses
    rotation0: np.ndarray  # (tets, 4) x y z w: each tetrahedron's object's spawn rotation


def build_fem_model(scene: PhysicsScene) -> FemModel:
    """The lattices of every object at its spawn pose, and every table the substeps read."""
    cfg = scene.config
    dev = scene.device
    n_obj = scene.count
    lat = build_lattice(scene.template, cfg.deformable.cell_size)
    nn, nt = len(lat.nodes), len(lat.tets)
    rot = quat_to_matrix(scene.spawn_quaternions)
    x0 = (np.einsum("nij,vj->nvi", rot, lat.nodes) + scene.spawn_positions[:, None]).reshape(-1, 3)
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
    tet = TetModel()
    tet.tets = wp.array(tets.astype(np.int32), dtype=wp.vec4i, device=dev)
    tet.rest_inverse = wp.array(rest_inverse.astype(np.float32), dtype=wp.mat33, device=dev)
    tet.rest_volume = wp.array(volumes.astype(np.float32), dtype=wp.float32, device=dev)
    tet.inverse_mass = wp.array(inverse_mass.astype(np.float32), dtype=wp.float32, device=dev)
    tet.node_object = wp.array(np.repeat(np.arange(n_obj, dtype=np.int32), nn), dtype=wp.int32, device=dev)
    tet.mu = e / (2 * (1 + nu))
    tet.lam = e * nu / ((1 + nu) * (1 - 2 * nu))
    tet.nodes_per_object = nn
    tet.tets_per_object = nt
    params = SubstepParams()
    params.dt = cfg.timestep
    params.gravity = wp.vec3(*cfg.gravity)
    params.damping = cfg.deformable.damping
    solver = cfg.deformable.solver
    jacobi, colour_order, colours = None, None, []
    if solver == "jacobi":
        first, slot = corner_slots(tets, len(x0))
        stiffer = max(2 * tet.mu, tet.lam)
        compliance = 1.0 / (stiffer * volumes * cfg.timestep**2)
        jacobi = JacobiTables()
        jacobi.tet_split = wp.array(tet_splits(tets, rest_inverse, inverse_mass, compliance).astype(np.float32),
                                    dtype=wp.float32, device=dev)
        jacobi.corner_slot = wp.array(slot.astype(np.int32), dtype=wp.int32, device=dev)
        jacobi.node_first = wp.array(first.astype(np.int32), dtype=wp.int32, device=dev)
    else:
        # Colour one template's tets and repeat for every instance (instances share no nodes).
        order = []
        for colour in colour_tets(lat.tets):
            members = (colour[None] + (np.arange(n_obj) * nt)[:, None]).reshape(-1)
            colours.append((sum(len(o) for o in order), len(members)))
            order.append(members)
        colour_order = wp.array(np.concatenate(order).astype(np.int32) if order else np.zeros(0, np.int32),
                                dtype=wp.int32, device=dev)
    embedding = Embedding()
    embedding.tets = tet.tets
    embedding.surface_tet = wp.array(lat.surface_tet.astype(np.int32), dtype=wp.int32, device=dev)
    embedding.surface_weights = wp.array(lat.surface_weights.astype(np.float32), dtype=wp.vec4, device=dev)
    embedding.vertex_instance = scene.layout.vertex_instance
    embedding.vertex_local = scene.layout.vertex_local
    embedding.tets_per_object = nt
    obstacles, meshes = obstacles_of(scene)
    contacts = Contacts(tet, embedding, obstacles, wp.HashGrid(64, 64, 64, device=dev), cfg.rigid.friction,
                        cfg.deformable.cell_size)
    return FemModel(lat, tet, params, solver, cfg.deformable.iterations or DEFAULT_ITERATIONS[solver], jacobi,
                    colour_order, colours, embedding, contacts, meshes, x0,
                    np.repeat(scene.spawn_quaternions[:, [1, 2, 3, 0]], nt, axis=0))


def _copy_state(dst: FemState, src: FemState) -> None:
    wp.copy(dst.x, src.x)
    wp.copy(dst.v, src.v)
    wp.copy(dst.rotations, src.rotations)


class DeformableSolver:
    """All deformable objects of a scene, on the device; `step` advances one rendered frame."""

    def __init__(self, scene: PhysicsScene, use_graph: bool = True):
        self.device = dev = scene.device
        self.use_graph = use_graph
        # per state stepped into, its graph (which holds the state's buffers) and the state (so its id stays its own)
        self._graphs: dict[int, tuple[object, wp.Graph]] = {}
        self.model = m = build_fem_model(scene)
        self.layout = scene.layout
        self.count = scene.count
        self.substeps = scene.config.substeps
        self.threads_per_object = scene.config.deformable.threads_per_object
        nodes, tets = len(m.x0), m.tet.tets.shape[0]
        s = self.scratch = FemScratch()
        s.x_prev = wp.zeros(nodes, dtype=wp.vec3, device=dev)
        s.delta = wp.zeros(nodes, dtype=wp.vec3, device=dev)
        s.count = wp.zeros(nodes, dtype=wp.int32, device=dev)
        s.bounds_lower = wp.full((2, scene.count), wp.vec3(np.inf), dtype=wp.vec3, device=dev)
        s.bounds_upper = wp.full((2, scene.count), wp.vec3(-np.inf), dtype=wp.vec3, device=dev)
        s.multipliers = wp.zeros(tets, dtype=wp.vec2, device=dev)
        s.corrections = wp.zeros(4 * tets if m.solver == "jacobi" else 0, dtype=wp.vec3, device=dev)
        self._strain = wp.zeros(tets, dtype=wp.float32, device=dev)
        self._bad = wp.zeros(1, dtype=wp.int32, device=dev)

    def make_state(self) -> FemState:
        """Every object's lattice at its spawn pose, at rest, each tetrahedron at its object's rotation."""
        state = FemState()
        state.x = wp.array(self.model.x0.astype(np.float32), dtype=wp.vec3, device=self.device)
        state.v = wp.zeros_like(state.x)
        state.rotations = wp.array(self.model.rotation0.astype(np.float32), dtype=wp.quat, device=self.device)
        return state

    def step(self, state_in: FemState, state_out: FemState) -> Problem:
        """One rendered frame: `substeps` XPBD substeps, all on the device (problems show in check()).

        With `use_graph` the substeps' launches are captured once per state (a CUDA graph, or Warp's
        CPU capture) and replayed: the same kernels on the same buffers, without the host's per-launch
        cost."""
        if state_out is not state_in:
            _copy_state(state_out, state_in)
        if state_out.x.shape[0] == 0:
            return None
        self.model.contacts.grid.build(state_out.x, self.model.contacts.radius)  # outside the graph: it may grow
        if not self.use_graph:
            self._substeps(state_out)
            return None
        _, graph = self._graphs.get(id(state_out), (None, None))
        if graph is None:
            with wp.ScopedCapture(self.device) as capture:
                self._substeps(state_out)
            graph = capture.graph
            self._graphs[id(state_out)] = (state_out, graph)
        wp.capture_launch(graph)
        return None

    def _solve(self, state: FemState) -> None:
        """The elastic constraints: `iterations` passes of the scenario's solver."""
        m = self.model
        if m.solver == "jacobi":
            for k in range(m.iterations):
                jacobi_pass(m.tet, m.jacobi, m.params, k == 0, state, self.scratch)
            return
        self.scratch.multipliers.zero_()
        for _ in range(m.iterations):
            for colour in m.colours:
                project_colour(m.tet, m.colour_tets, colour, m.params, state, self.scratch)

    def _substeps(self, state: FemState) -> None:
        """A frame's substeps: launches per pass, or with `threads_per_object` a block per object."""
        if self.threads_per_object:
            self._substeps_by_object(state)
        else:
            self._substeps_by_pass(state)

    def _substeps_by_pass(self, state: FemState) -> None:
        """Substep k predicts into box set k % 2 and its end clears that set while the next prediction
        fills the other, so the end and the next prediction share a launch."""
        self._predict(0, state)
        for k in range(self.substeps):
            self._solve(state)
            contact_corrections(self.model.contacts, k % 2, state, self.scratch)
            self._finish_substep(k % 2, k + 1 < self.substeps, state)

    def _substeps_by_object(self, state: FemState) -> None:
        """Jacobi with `threads_per_object`: each substep's end (of the one before), prediction and passes
        in one launch of a thread block per object, then its contacts; the frame's last end at the end."""
        m = self.model
        lanes = self.threads_per_object if self.device.is_cuda else 1
        for k in range(self.substeps):
            wp.launch(_object_substep_kernel, (self.count, lanes),
                      inputs=[m.tet, m.jacobi, m.params, lanes, m.iterations, k % 2, int(k > 0)],
                      outputs=[state, self.scratch], block_dim=lanes, device=self.device)
            contact_corrections(m.contacts, k % 2, state, self.scratch)
        self._finish_substep((self.substeps - 1) % 2, False, state)

    def _predict(self, box_set: int, state: FemState) -> None:
        """A frame's first prediction, into box set `box_set`."""
        wp.launch(_predict_kernel, state.x.shape[0], inputs=[self.model.tet, self.model.params, box_set],
                  outputs=[state, self.scratch], device=self.device)

    def _finish_substep(self, box_set: int, predict_next: bool, state: FemState) -> None:
        """A substep's end, which clears box set `box_set`; with predict_next, the next prediction too."""
        wp.launch(_finish_substep_kernel, state.x.shape[0],
                  inputs=[self.model.tet, self.model.params, box_set, int(predict_next)],
                  outputs=[state, self.scratch], device=self.device)

    def check(self, state: FemState, far: float) -> Problem:
        """(object, what) if a node is NaN/inf or farther than `far` from the origin, else None."""
        n = state.x.shape[0]
        if n == 0:
            return None
        self._bad.fill_(2**31 - 1)
        wp.launch(_check_state_kernel, n, inputs=[self.model.tet.node_object, far, state.x], outputs=[self._bad],
                  device=self.device)
        obj = int(self._bad.numpy()[0])
        if obj == 2**31 - 1:
            return None
        return obj, f"a lattice node is NaN, inf or more than {far:g} m away"

    def write_vertices(self, state: FemState, points: wp.array) -> None:
        """The render surface of every object, from its lattice, into `points`."""
        if self.layout.num_vertices == 0:
            return
        embed_surface(self.model.embedding, state.x, points)

    def strain(self, state: FemState) -> np.ndarray:
        """Green strain magnitude per tetrahedron (host; for tests and diagnostics)."""
        tet_strain(self.model.tet, state.x, self._strain)
        return self._strain.numpy()

    def close(self) -> None:
        """Drop the captured graphs (they hold the buffers' addresses) before the buffers go."""
        self._graphs.clear()
