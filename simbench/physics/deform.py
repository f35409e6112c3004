"""Deformable dynamic objects: a Warp FEM (fixed co-rotated tetrahedra, XPBD) with the render
surface embedded in a coarse lattice.

The teapot is an open surface in three pieces, so it is not meshed itself: the lattice cells of
spacing `physics.deformable.cell_size` that the surface passes through, dilated by one layer, are
split into 6 tetrahedra each (Kuhn's subdivision, conforming across cells). Each surface vertex lies
in one tetrahedron of its cell and keeps its 4 barycentric weights; each frame one kernel maps the
surface from the lattice nodes straight into the dynamic vertex buffer.

Material: fixed co-rotated elasticity (Stomakhin et al. 2012), energy V (mu |F - R|^2 + lambda/2 (J - 1)^2)
with R the rotation of F's polar decomposition (tracked per tetrahedron from pass to pass: _track_rotation),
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
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp
from scipy import ndimage

from simbench.errors import InputError
from simbench.meshes import Mesh
from simbench.scenario import Scenario
from simbench.scene import Scene, quat_to_matrix
from simbench.shapes import MeshShape, Panels, Plane, Sphere, template_mesh

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

_KUHN = [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]  # axis orders, one per tet
DEFAULT_ITERATIONS = {"jacobi": 6, "gauss_seidel": 2}  # passes per substep when the scenario says 0
# A Jacobi pass's over-relaxation: what stayed stable (benchmarks/fem_solvers.py) for a stiff material
# and for one whose compliance dominates (tet_splits blends them).
OMEGA_STIFF = 1.0
OMEGA_SOFT = 3.0
MAX_INDEX = 2**31 - 1  # lattice nodes, tetrahedra and their corners are indexed by int32
# tets, Dm^-1, volume, multipliers, rotation, corrections and their slots, colour
BYTES_PER_TET = 4 * 16 + 36 + 4 + 8 + 16 + 4 * (12 + 4) + 4


@dataclass(frozen=True)
class Lattice:
    """A template's embedding lattice (host arrays, template frame)."""

    nodes: np.ndarray  # (n, 3) rest positions
    tets: np.ndarray  # (t, 4) node indices
    surface_tet: np.ndarray  # (v,) tet of each surface vertex
    surface_weights: np.ndarray  # (v, 4) barycentric weights in that tet's nodes


def build_lattice(template: Mesh, cell: float) -> Lattice:
    """Cells the surface passes through, dilated by one layer, as Kuhn tetrahedra; surface embedded."""
    v, f = template.vertices, template.faces
    origin = v.min(axis=0) - cell * 1.5
    dims = np.ceil((v.max(axis=0) - origin) / cell).astype(int) + 2
    marked = np.zeros(dims, bool)
    # Sample every triangle finely enough to touch each cell it crosses.
    tri = v[f]
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max()
    n = max(2, math.ceil(longest / (cell / 4)))
    a, b = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = a + b <= n
    a, b = a[keep] / n, b[keep] / n
    samples = (tri[:, None, 0] + a[None, :, None] * (tri[:, None, 1] - tri[:, None, 0])
               + b[None, :, None] * (tri[:, None, 2] - tri[:, None, 0])).reshape(-1, 3)
    cells = np.floor((np.concatenate([samples, v]) - origin) / cell).astype(int)
    marked[tuple(cells.T)] = True
    marked = ndimage.binary_dilation(marked, structure=np.ones((3, 3, 3), bool))
    corner = np.stack(np.nonzero(marked), axis=1)
    node_dims = dims + 1

    def node_id(ijk):
        return np.ravel_multi_index(tuple(ijk.T), node_dims)

    tets = []
    for order in _KUHN:
        path = [corner.copy()]
        step = corner.copy()
        for axis in order:
            step = step.copy()
            step[:, axis] += 1
            path.append(step)
        tets.append(np.stack([node_id(p) for p in path], axis=1))
    tets = np.concatenate(tets)  # tet k of cell c is at k * ncells + c
    used, compact = np.unique(tets, return_inverse=True)
    tets = compact.reshape(-1, 4)
    nodes = np.stack(np.unravel_index(used, node_dims), axis=1) * cell + origin
    # Embedding: the Kuhn tet of a point is given by the order of its fractional coordinates.
    rel = (v - origin) / cell
    base = np.floor(rel).astype(int)
    frac = rel - base
    cell_index = {tuple(c): i for i, c in enumerate(corner)}
    ncells = len(corner)
    surface_tet = np.empty(len(v), np.int64)
    weights = np.empty((len(v), 4))
    for i in range(len(v)):
        order = tuple(int(x) for x in np.argsort(-frac[i], kind="stable"))
        k = _KUHN.index(order)
        surface_tet[i] = k * ncells + cell_index[tuple(base[i])]
        fs = frac[i][list(order)]
        weights[i] = [1 - fs[0], fs[0] - fs[1], fs[1] - fs[2], fs[2]]
    return Lattice(nodes, tets, surface_tet, weights)


@wp.struct
class TetModel:
    """Static data of all instances' lattices, concatenated (instance i: nodes [i*N, (i+1)*N))."""

    tets: wp.array(dtype=wp.vec4i)
    rest_inverse: wp.array(dtype=wp.mat33)  # Dm^-1
    rest_volume: wp.array(dtype=wp.float32)
    inverse_mass: wp.array(dtype=wp.float32)
    node_object: wp.array(dtype=wp.int32)
    mu: float
    lam: float


@wp.func
def _deformation(model: TetModel, x: wp.array(dtype=wp.vec3), t: int):
    tet = model.tets[t]
    x0 = x[tet[0]]
    ds = wp.matrix_from_cols(x[tet[1]] - x0, x[tet[2]] - x0, x[tet[3]] - x0)
    return tet, ds * model.rest_inverse[t]


@wp.func
def _node_gradients(grad_f: wp.mat33, rest_inverse: wp.mat33):
    """dC/dx of a tetrahedron's 4 nodes from dC/dF (F = Ds Dm^-1)."""
    g = grad_f * wp.transpose(rest_inverse)
    g1 = wp.vec3(g[0, 0], g[1, 0], g[2, 0])
    g2 = wp.vec3(g[0, 1], g[1, 1], g[2, 1])
    g3 = wp.vec3(g[0, 2], g[1, 2], g[2, 2])
    return -(g1 + g2 + g3), g1, g2, g3


@wp.func
def _weighted_norm(w: wp.vec4, g0: wp.vec3, g1: wp.vec3, g2: wp.vec3, g3: wp.vec3) -> float:
    """sum_k w_k |dC/dx_k|^2: the constraint's stiffness against its nodes' inverse masses."""
    return w[0] * wp.dot(g0, g0) + w[1] * wp.dot(g1, g1) + w[2] * wp.dot(g2, g2) + w[3] * wp.dot(g3, g3)


@wp.func
def _cofactor(f: wp.mat33) -> wp.mat33:
    """d det(F) / dF."""
    f0 = wp.vec3(f[0, 0], f[1, 0], f[2, 0])
    f1 = wp.vec3(f[0, 1], f[1, 1], f[2, 1])
    f2 = wp.vec3(f[0, 2], f[1, 2], f[2, 2])
    return wp.matrix_from_cols(wp.cross(f1, f2), wp.cross(f2, f0), wp.cross(f0, f1))


@wp.func
def _inverse_masses(model: TetModel, tet: wp.vec4i) -> wp.vec4:
    return wp.vec4(model.inverse_mass[tet[0]], model.inverse_mass[tet[1]], model.inverse_mass[tet[2]],
                   model.inverse_mass[tet[3]])


@wp.func
def _project(model: TetModel, tet: wp.vec4i, t: int, c: float, grad_f: wp.mat33, compliance: float,
             lam: float, x: wp.array(dtype=wp.vec3)) -> float:
    """One XPBD update of constraint value c with dC/dF = grad_f; returns the multiplier increment."""
    g0, g1, g2, g3 = _node_gradients(grad_f, model.rest_inverse[t])
    w = _inverse_masses(model, tet)
    denom = _weighted_norm(w, g0, g1, g2, g3) + compliance
    if denom < 1.0e-20:
        return 0.0
    d_lam = (-c - compliance * lam) / denom
    x[tet[0]] = x[tet[0]] + w[0] * d_lam * g0  # no other thread of this colour touches these nodes
    x[tet[1]] = x[tet[1]] + w[1] * d_lam * g1
    x[tet[2]] = x[tet[2]] + w[2] * d_lam * g2
    x[tet[3]] = x[tet[3]] + w[3] * d_lam * g3
    return d_lam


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


# Steps of the rotation tracker per pass: each shrinks a small rotation error to about a third
# (Mueller et al. 2016), and the warm start leaves only what a pass rotated the tetrahedron.
ROTATION_STEPS = 2


@wp.func
def _track_rotation(f: wp.mat33, q: wp.quat) -> wp.quat:
    """F's polar rotation, by ROTATION_STEPS of Mueller et al.'s extraction ("A Robust Method to
    Extract the Rotational Part of Deformations", 2016) from q, the tetrahedron's rotation at its
    last pass: a short chain of arithmetic where an SVD is a long one, and robust to inversion."""
    a0 = wp.vec3(f[0, 0], f[1, 0], f[2, 0])
    a1 = wp.vec3(f[0, 1], f[1, 1], f[2, 1])
    a2 = wp.vec3(f[0, 2], f[1, 2], f[2, 2])
    for _ in range(ROTATION_STEPS):
        r = wp.quat_to_matrix(q)
        r0 = wp.vec3(r[0, 0], r[1, 0], r[2, 0])
        r1 = wp.vec3(r[0, 1], r[1, 1], r[2, 1])
        r2 = wp.vec3(r[0, 2], r[1, 2], r[2, 2])
        omega = (wp.cross(r0, a0) + wp.cross(r1, a1) + wp.cross(r2, a2)) / (
            wp.abs(wp.dot(r0, a0) + wp.dot(r1, a1) + wp.dot(r2, a2)) + 1.0e-9)
        angle = wp.length(omega)
        if angle > 1.0e-9:
            q = wp.normalize(wp.quat_from_axis_angle(omega / angle, angle) * q)
    return q


@wp.kernel
def _corotated_kernel(
    model: TetModel,
    colour_tets: wp.array(dtype=wp.int32),
    first: int,
    dt: float,
    multipliers: wp.array(dtype=wp.vec2),
    rotations: wp.array(dtype=wp.quat),
    x: wp.array(dtype=wp.vec3),
):
    t = colour_tets[first + wp.tid()]
    tet, f = _deformation(model, x, t)
    volume = model.rest_volume[t]
    lam = multipliers[t]
    # deviatoric: C = |F - R|_F, dC/dF = (F - R) / C (R held fixed, as fixed co-rotated does)
    q = _track_rotation(f, rotations[t])
    rotations[t] = q
    diff = f - wp.quat_to_matrix(q)
    norm = wp.sqrt(wp.ddot(diff, diff))
    d_h = float(0.0)
    if norm > 1.0e-9:
        d_h = _project(model, tet, t, norm, diff / norm, 1.0 / (2.0 * model.mu * volume * dt * dt), lam[0], x)
    tet, f = _deformation(model, x, t)  # Gauss-Seidel: the volume constraint sees the update
    # volumetric: C = det F - 1, dC/dF = cofactor(F)
    c_d = wp.determinant(f) - 1.0
    d_d = _project(model, tet, t, c_d, _cofactor(f), 1.0 / (model.lam * volume * dt * dt), lam[1], x)
    multipliers[t] = wp.vec2(lam[0] + d_h, lam[1] + d_d)


@wp.func
def _corotated_projection(model: TetModel, tet: wp.vec4i, t: int, dt: float, lam: wp.vec2, q: wp.quat,
                          split: float, x0: wp.vec3, x1: wp.vec3, x2: wp.vec3, x3: wp.vec3):
    """Both constraints of tetrahedron t, one after the other, on local copies of its nodes: the
    moves of its 4 nodes, the multipliers' increments and its tracked rotation. The XPBD update of _project, with the
    nodes' inverse masses divided by `split` (their mass shared among the tetrahedra that move them
    in the same pass): a constraint softer than that moves as in Gauss-Seidel, a stiffer one by a
    1/split share of its full projection."""
    rest_inverse = model.rest_inverse[t]
    volume = model.rest_volume[t]
    w = _inverse_masses(model, tet)
    f = wp.matrix_from_cols(x1 - x0, x2 - x0, x3 - x0) * rest_inverse
    q = _track_rotation(f, q)
    diff = f - wp.quat_to_matrix(q)
    norm = wp.sqrt(wp.ddot(diff, diff))
    d0 = wp.vec3(0.0)
    d1 = wp.vec3(0.0)
    d2 = wp.vec3(0.0)
    d3 = wp.vec3(0.0)
    d_h = float(0.0)
    if norm > 1.0e-9:
        g0, g1, g2, g3 = _node_gradients(diff / norm, rest_inverse)
        compliance = 1.0 / (2.0 * model.mu * volume * dt * dt)
        denom = _weighted_norm(w, g0, g1, g2, g3)
        if denom + compliance > 1.0e-20:
            d_h = (-norm - compliance * lam[0]) / (split * denom + compliance)
            d0 = w[0] * d_h * g0
            d1 = w[1] * d_h * g1
            d2 = w[2] * d_h * g2
            d3 = w[3] * d_h * g3
    y0 = x0 + d0
    f = wp.matrix_from_cols(x1 + d1 - y0, x2 + d2 - y0, x3 + d3 - y0) * rest_inverse
    g0, g1, g2, g3 = _node_gradients(_cofactor(f), rest_inverse)
    compliance = 1.0 / (model.lam * volume * dt * dt)
    denom = _weighted_norm(w, g0, g1, g2, g3)
    d_d = float(0.0)
    if denom + compliance > 1.0e-20:
        d_d = (-(wp.determinant(f) - 1.0) - compliance * lam[1]) / (split * denom + compliance)
        d0 += w[0] * d_d * g0
        d1 += w[1] * d_d * g1
        d2 += w[2] * d_d * g2
        d3 += w[3] * d_d * g3
    return d0, d1, d2, d3, wp.vec2(d_h, d_d), q


@wp.func
def _jacobi_tet(
    t: int,
    model: TetModel,
    tet_split: wp.array(dtype=wp.float32),
    corner_slot: wp.array(dtype=wp.int32),
    dt: float,
    first_pass: int,
    x: wp.array(dtype=wp.vec3),
    multipliers: wp.array(dtype=wp.vec2),
    rotations: wp.array(dtype=wp.quat),
    corrections: wp.array(dtype=wp.vec3),
):
    """Tetrahedron t against the current positions: its 4 node moves into their slots, and its
    multipliers (reset on a substep's first pass, so no separate clearing launch is needed)."""
    tet = model.tets[t]
    lam = wp.vec2(0.0)
    if first_pass == 0:
        lam = multipliers[t]
    d0, d1, d2, d3, d_lam, q = _corotated_projection(model, tet, t, dt, lam, rotations[t], tet_split[t],
                                                     x[tet[0]], x[tet[1]], x[tet[2]], x[tet[3]])
    multipliers[t] = lam + d_lam
    rotations[t] = q
    corrections[corner_slot[4 * t + 0]] = d0
    corrections[corner_slot[4 * t + 1]] = d1
    corrections[corner_slot[4 * t + 2]] = d2
    corrections[corner_slot[4 * t + 3]] = d3


@wp.func
def _gather_node(i: int, node_first: wp.array(dtype=wp.int32), corrections: wp.array(dtype=wp.vec3),
                 x: wp.array(dtype=wp.vec3)):
    """Node i's moves, summed in corner order: contiguous and independent loads, so a node's thread
    has them all in flight at once rather than one index lookup after another."""
    total = wp.vec3(0.0)
    for k in range(node_first[i], node_first[i + 1]):
        total += corrections[k]
    x[i] = x[i] + total


@wp.kernel
def _corotated_jacobi_kernel(
    # Model:
    model: TetModel,
    tet_split: wp.array(dtype=wp.float32),
    corner_slot: wp.array(dtype=wp.int32),  # where corner 4 * t + k's move goes: its node's run of moves
    dt: float,
    first_pass: int,
    # Data in:
    x: wp.array(dtype=wp.vec3),
    # Data out:
    multipliers: wp.array(dtype=wp.vec2),
    rotations: wp.array(dtype=wp.quat),
    corrections: wp.array(dtype=wp.vec3),  # 4 per tetrahedron, grouped by node (corner_slot)
):
    """Every tetrahedron against the same positions."""
    _jacobi_tet(wp.tid(), model, tet_split, corner_slot, dt, first_pass, x, multipliers, rotations, corrections)


@wp.kernel
def _gather_corrections_kernel(
    # Model:
    node_first: wp.array(dtype=wp.int32),  # node i's moves are corrections[node_first[i]:node_first[i+1]]
    # Data in:
    corrections: wp.array(dtype=wp.vec3),
    # Data out:
    x: wp.array(dtype=wp.vec3),
):
    _gather_node(wp.tid(), node_first, corrections, x)


@wp.struct
class Embedding:
    """Where each render vertex lives: a tetrahedron of its object's lattice and 4 weights."""

    tets: wp.array(dtype=wp.vec4i)
    surface_tet: wp.array(dtype=wp.int32)  # per template vertex
    surface_weights: wp.array(dtype=wp.vec4)
    vertex_instance: wp.array(dtype=wp.int32)  # per render vertex (the dynamic list's)
    vertex_local: wp.array(dtype=wp.int32)
    tets_per_object: int


@wp.func
def _embedding_of(embedding: Embedding, v: int):
    local = embedding.vertex_local[v]
    tet = embedding.tets[embedding.vertex_instance[v] * embedding.tets_per_object + embedding.surface_tet[local]]
    return tet, embedding.surface_weights[local]


@wp.func
def _embedded(tet: wp.vec4i, w: wp.vec4, x: wp.array(dtype=wp.vec3)) -> wp.vec3:
    return w[0] * x[tet[0]] + w[1] * x[tet[1]] + w[2] * x[tet[2]] + w[3] * x[tet[3]]


@wp.struct
class Obstacles:
    """The static list as the FEM's contacts see it: a floor height, spheres, and wall panels (walls,
    and each facet of a curved wall) as rectangles: bottom centre, in-plane right and front normal."""

    floor_height: float
    sphere_centre: wp.array(dtype=wp.vec3)
    sphere_radius: wp.array(dtype=wp.float32)
    panel_origin: wp.array(dtype=wp.vec3)
    panel_right: wp.array(dtype=wp.vec3)
    panel_normal: wp.array(dtype=wp.vec3)
    panel_size: wp.array(dtype=wp.vec2)  # half width, height
    meshes: wp.array(dtype=wp.uint64)  # wp.Mesh ids of static bunnies and teapots (thin shells)


WALL_SLAB = 0.03  # metres behind a panel's front face that still count as inside it
MESH_MARGIN = 0.005  # metres a surface vertex keeps from a static mesh, on the side it came from


@wp.func
def _mesh_correction(mesh: wp.uint64, p: wp.vec3, p_prev: wp.vec3) -> wp.vec3:
    """A static mesh as a thin shell: a point closer than MESH_MARGIN to it, or past it, goes back to
    MESH_MARGIN on the side of the nearest face where it was at the start of the substep."""
    reach = MESH_MARGIN + wp.length(p - p_prev)
    q = wp.mesh_query_point_no_sign(mesh, p, reach)
    if not q.result:
        return wp.vec3(0.0)
    c = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
    n = wp.mesh_eval_face_normal(mesh, q.face)
    side = wp.where(wp.dot(p_prev - c, n) >= 0.0, 1.0, -1.0)
    gap = side * wp.dot(p - c, n)
    if gap >= MESH_MARGIN:
        return wp.vec3(0.0)
    return n * (side * (MESH_MARGIN - gap))


@wp.func
def _obstacle_correction(obstacles: Obstacles, p: wp.vec3, p_prev: wp.vec3) -> wp.vec3:
    correction = wp.vec3(0.0)
    for m in range(obstacles.meshes.shape[0]):
        correction += _mesh_correction(obstacles.meshes[m], p, p_prev)
    for s in range(obstacles.sphere_centre.shape[0]):
        d = p - obstacles.sphere_centre[s]
        dist = wp.length(d)
        gap = obstacles.sphere_radius[s] - dist
        if gap > 0.0 and dist > 1.0e-9:
            correction += d * (gap / dist)
    for k in range(obstacles.panel_origin.shape[0]):
        r = p - obstacles.panel_origin[k]
        size = obstacles.panel_size[k]
        depth = -wp.dot(r, obstacles.panel_normal[k])
        inside = wp.abs(wp.dot(r, obstacles.panel_right[k])) <= size[0] and r[2] >= 0.0 and r[2] <= size[1]
        if inside and depth > 0.0 and depth < WALL_SLAB:
            correction += obstacles.panel_normal[k] * depth
    return correction


@wp.func
def _surface_contact(
    vertex: int,
    embedding: Embedding,
    obstacles: Obstacles,
    friction: float,
    x_prev: wp.array(dtype=wp.vec3),
    x: wp.array(dtype=wp.vec3),
    delta: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
):
    """A surface vertex against floors, spheres, walls and static meshes; its correction goes to its
    tet's nodes weighted so that the embedded point itself moves by it (w_k / sum w^2)."""
    tet, w = _embedding_of(embedding, vertex)
    p = _embedded(tet, w, x)
    q = _embedded(tet, w, x_prev)
    correction = wp.vec3(0.0)
    depth = obstacles.floor_height - p[2]
    if depth > 0.0:
        correction += wp.vec3(0.0, 0.0, depth)
        slide = wp.vec3(p[0] - q[0], p[1] - q[1], 0.0)
        slip = wp.length(slide)
        if slip > 0.0:  # Coulomb: friction removes up to friction x depth of the slide
            correction -= slide * (wp.min(friction * depth, slip) / slip)
    correction += _obstacle_correction(obstacles, p, q)
    if wp.length_sq(correction) > 0.0:
        scale = 1.0 / wp.dot(w, w)
        for k in range(4):
            wp.atomic_add(delta, tet[k], correction * (w[k] * scale))
            wp.atomic_add(count, tet[k], 1)


@wp.func
def _near_another_object(p: wp.vec3, mine: int, reach: float, box_set: int, bounds_lower: wp.array2d(dtype=wp.vec3),
                         bounds_upper: wp.array2d(dtype=wp.vec3)) -> bool:
    grow = wp.vec3(reach)
    for k in range(bounds_lower.shape[1]):
        if k != mine:
            lo = bounds_lower[box_set, k] - grow
            hi = bounds_upper[box_set, k] + grow
            inside = p[0] >= lo[0] and p[1] >= lo[1] and p[2] >= lo[2]
            if inside and p[0] <= hi[0] and p[1] <= hi[1] and p[2] <= hi[2]:
                return True
    return False


# How far past another object's box of predicted positions a node still queries the grid, in contact
# radii: one radius of contact, one for the solver's moves since the prediction.
BOUNDS_REACH = 2.0


@wp.func
def _object_contact(
    i: int,
    grid: wp.uint64,
    node_object: wp.array(dtype=wp.int32),
    contact_radius: float,
    box_set: int,
    x: wp.array(dtype=wp.vec3),
    bounds_lower: wp.array2d(dtype=wp.vec3),
    bounds_upper: wp.array2d(dtype=wp.vec3),
    delta: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
):
    """Lattice node i against nodes of other objects closer than contact_radius: they push each other
    apart. A node outside every other object's box skips the grid query, which is what contacts cost."""
    p = x[i]
    mine = node_object[i]
    if not _near_another_object(p, mine, BOUNDS_REACH * contact_radius, box_set, bounds_lower, bounds_upper):
        return
    correction = wp.vec3(0.0)
    query = wp.hash_grid_query(grid, p, contact_radius)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if node_object[j] != mine:
            d = p - x[j]
            dist = wp.length(d)
            if dist < contact_radius and dist > 1.0e-9:
                correction += d * (0.5 * (contact_radius - dist) / dist)
    if wp.length_sq(correction) > 0.0:
        wp.atomic_add(delta, i, correction)
        wp.atomic_add(count, i, 1)


@wp.kernel
def _contacts_kernel(
    # Model:
    embedding: Embedding,
    obstacles: Obstacles,
    friction: float,
    grid: wp.uint64,
    node_object: wp.array(dtype=wp.int32),
    contact_radius: float,
    box_set: int,
    # Data in:
    x_prev: wp.array(dtype=wp.vec3),
    x: wp.array(dtype=wp.vec3),
    bounds_lower: wp.array2d(dtype=wp.vec3),
    bounds_upper: wp.array2d(dtype=wp.vec3),
    # Data out:
    delta: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
):
    """Every contact of a substep in one launch: threads [0, surface vertices) take the surface
    against the static list, the rest a lattice node each against other objects."""
    t = wp.tid()
    vertices = embedding.vertex_local.shape[0]
    if t < vertices:
        _surface_contact(t, embedding, obstacles, friction, x_prev, x, delta, count)
    else:
        _object_contact(t - vertices, grid, node_object, contact_radius, box_set, x, bounds_lower, bounds_upper,
                        delta, count)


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
            _jacobi_tet(t, model, tet_split, corner_slot, dt, int(k == 0), x, multipliers, rotations, corrections)
        _block_barrier()
        for i in range(first_node + lane, first_node + nodes_per_object, lanes):
            _gather_node(i, node_first, corrections, x)
        _block_barrier()


@wp.kernel
def _embed_surface_kernel(
    embedding: Embedding,
    x: wp.array(dtype=wp.vec3),
    points: wp.array(dtype=wp.vec3),
):
    v = wp.tid()
    tet, w = _embedding_of(embedding, v)
    points[v] = _embedded(tet, w, x)


@wp.kernel
def _check_state_kernel(x: wp.array(dtype=wp.vec3), node_object: wp.array(dtype=wp.int32), far: float,
                        bad: wp.array(dtype=wp.int32)):
    """bad[0]: the lowest object with a node that is not finite or farther than `far` (else big)."""
    i = wp.tid()
    p = x[i]
    finite = wp.isfinite(p[0]) and wp.isfinite(p[1]) and wp.isfinite(p[2])
    if not finite or wp.length(p) > far:
        wp.atomic_min(bad, 0, node_object[i])


@wp.kernel
def _strain_kernel(model: TetModel, x: wp.array(dtype=wp.vec3), strain: wp.array(dtype=wp.float32)):
    """Green strain magnitude |F^T F - I|_F of each tetrahedron."""
    t = wp.tid()
    _tet, f = _deformation(model, x, t)
    e = wp.transpose(f) * f - wp.identity(3, dtype=float)
    strain[t] = wp.sqrt(wp.ddot(e, e))


def colour_tets(tets: np.ndarray) -> list[np.ndarray]:
    """Greedy colouring: within a colour no two tetrahedra share a node."""
    node_colours: dict[int, set[int]] = {}
    colours: list[list[int]] = []
    for t, nodes in enumerate(tets.tolist()):
        taken = set().union(*(node_colours.get(n, set()) for n in nodes))
        c = next(k for k in range(len(colours) + 1) if k not in taken)
        if c == len(colours):
            colours.append([])
        colours[c].append(t)
        for n in nodes:
            node_colours.setdefault(n, set()).add(c)
    return [np.array(c, np.int64) for c in colours]


def obstacles_of(scene: Scene) -> tuple[Obstacles, list[wp.Mesh]]:
    """Floors, spheres and wall panels of the scene's shapes, and a wp.Mesh per static mesh (for its
    closest-point queries; the caller keeps the meshes alive)."""
    dev = scene.device
    floors = [s.centre[2] for s in scene.shapes if isinstance(s, Plane)]
    spheres = [s for s in scene.shapes if isinstance(s, Sphere)]
    panels = [s for s in scene.shapes if isinstance(s, Panels)]
    out = Obstacles()
    out.floor_height = min(floors) if floors else -1.0e30
    out.sphere_centre = wp.array(np.array([s.centre for s in spheres], np.float32).reshape(-1, 3), dtype=wp.vec3,
                                 device=dev)
    out.sphere_radius = wp.array([s.radius for s in spheres], dtype=wp.float32, device=dev)

    def column(values: list[np.ndarray], dtype, width: int) -> wp.array:
        stacked = np.concatenate(values) if values else np.zeros((0, width))
        return wp.array(stacked.astype(np.float32).reshape(-1, width), dtype=dtype, device=dev)

    out.panel_origin = column([p.origin for p in panels], wp.vec3, 3)
    out.panel_right = column([p.right for p in panels], wp.vec3, 3)
    out.panel_normal = column([p.normal for p in panels], wp.vec3, 3)
    out.panel_size = column([np.stack([p.half_width, np.full(len(p.half_width), p.height)], axis=1) for p in panels],
                            wp.vec2, 2)
    meshes = [wp.Mesh(points=wp.array(s.mesh.vertices.astype(np.float32), dtype=wp.vec3, device=dev),
                      indices=wp.array(s.mesh.faces.reshape(-1).astype(np.int32), dtype=wp.int32, device=dev))
              for s in scene.shapes if isinstance(s, MeshShape)]
    out.meshes = wp.array(np.array([m.id for m in meshes], np.uint64), dtype=wp.uint64, device=dev)
    return out, meshes


def corner_slots(tets: np.ndarray, num_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """The corners (4 * tetrahedron + k) grouped by node, each node's in increasing order: (first,
    slot) with node i's corners at slots first[i]:first[i+1], and slot[c] the slot of corner c."""
    corners = np.argsort(tets.reshape(-1), kind="stable")
    first = np.zeros(num_nodes + 1, np.int64)
    np.cumsum(np.bincount(tets.reshape(-1), minlength=num_nodes), out=first[1:])
    slot = np.empty_like(corners)
    slot[corners] = np.arange(len(corners))
    return first, slot


def tet_splits(tets: np.ndarray, rest_inverse: np.ndarray, inverse_mass: np.ndarray, compliance: np.ndarray
               ) -> np.ndarray:
    """How many ways a Jacobi pass splits each tetrahedron's nodes' masses: the most tetrahedra at any
    of its nodes, over an over-relaxation that is OMEGA_STIFF for a constraint far stiffer than its
    nodes' masses and up to OMEGA_SOFT for one dominated by its compliance (whose own compliance
    already damps it). `compliance` is the stiffer constraint's, per tetrahedron, times 1/dt^2."""
    valence = np.bincount(tets.reshape(-1), minlength=len(inverse_mass))
    g = np.transpose(rest_inverse, (0, 2, 1))  # at rest dC/dF = I for the volume: dC/dx_k = Dm^-T's rows
    g = np.concatenate([-g.sum(axis=1, keepdims=True), g], axis=1)
    stiffness = (inverse_mass[tets] * (g**2).sum(axis=2)).sum(axis=1)
    soft = compliance / (stiffness + compliance)
    omega = OMEGA_STIFF + (OMEGA_SOFT - OMEGA_STIFF) * soft
    return valence[tets].max(axis=1) / omega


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
        dev = self.scene.device
        if self.solver == "jacobi":
            for k in range(self.iterations):
                wp.launch(_corotated_jacobi_kernel, self.model.tets.shape[0],
                          inputs=[self.model, self._tet_split, self._corner_slot, self.dt, int(k == 0), self.x],
                          outputs=[self._multipliers, self._rotations, self._corrections], device=dev)
                wp.launch(_gather_corrections_kernel, self.x.shape[0],
                          inputs=[self._node_first, self._corrections], outputs=[self.x], device=dev)
            return
        self._multipliers.zero_()
        for _ in range(self.iterations):
            for first, size in self._colour_ranges:
                wp.launch(_corotated_kernel, size, inputs=[self.model, self._colour_tets, first, self.dt],
                          outputs=[self._multipliers, self._rotations, self.x], device=dev)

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
        dev = self.scene.device
        n = self.x.shape[0]
        model = [self.model.node_object, self.gravity, self.damping, self.dt]
        wp.launch(_predict_kernel, n, inputs=[*model, 0],
                  outputs=[self.x, self.v, self.x_prev, self._bounds_lower, self._bounds_upper], device=dev)
        for k in range(self.substeps):
            self._solve()
            self._contacts(k % 2)
            wp.launch(_finish_substep_kernel, n, inputs=[*model, k % 2, int(k + 1 < self.substeps)],
                      outputs=self._node_state(), device=dev)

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
        wp.launch(_finish_substep_kernel, self.x.shape[0],
                  inputs=[self.model.node_object, self.gravity, self.damping, self.dt, (self.substeps - 1) % 2, 0],
                  outputs=self._node_state(), device=dev)

    def _contacts(self, box_set: int) -> None:
        """Every contact of a substep (surface against the static list, nodes against other objects)."""
        dyn = self.scene.dynamic
        wp.launch(_contacts_kernel, dyn.num_vertices + self.x.shape[0],
                  inputs=[self.embedding, self.obstacles, self.friction, self.grid.id, self.model.node_object,
                          self.contact_radius, box_set, self.x_prev, self.x, self._bounds_lower, self._bounds_upper],
                  outputs=[self._delta, self._count], device=self.scene.device)

    def check(self, far: float) -> tuple[int, str] | None:
        """(object, what) if a node is NaN/inf or farther than `far` from the origin, else None."""
        n = self.x.shape[0]
        if n == 0:
            return None
        self._bad.fill_(2**31 - 1)
        wp.launch(_check_state_kernel, n, inputs=[self.x, self.model.node_object, far], outputs=[self._bad],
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
        wp.launch(_embed_surface_kernel, dyn.num_vertices, inputs=[self.embedding, self.x],
                  outputs=[dyn.points], device=self.scene.device)

    def strain(self) -> np.ndarray:
        """Green strain magnitude per tetrahedron (host; for tests and diagnostics)."""
        wp.launch(_strain_kernel, self.model.tets.shape[0], inputs=[self.model, self.x], outputs=[self._strain],
                  device=self.scene.device)
        return self._strain.numpy()

    def close(self) -> None:
        """Drop the captured graph (it holds the buffers' addresses) before the buffers go."""
        self._graph = None
