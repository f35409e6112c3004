"""The FEM's elastic constraints: fixed co-rotated elasticity as two XPBD constraints per
tetrahedron (deform.py's docstring), solved by Gauss-Seidel over colours or by Jacobi passes."""
from __future__ import annotations

import warp as wp

from simbench.physics.fem_types import FemScratch, FemState, JacobiTables, SubstepParams, TetModel

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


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


# Steps of the rotation tracker per pass: each shrinks a small rotation error to about a third
# (Mueller et al. 2016), and the warm start leaves only what a pass rotated the tetrahedron.
ROTATION_STEPS = 2


@wp.func
def track_rotation(f: wp.mat33, q: wp.quat) -> wp.quat:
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
    # Model:
    model: TetModel,
    colour_tets: wp.array(dtype=wp.int32),
    # In:
    params: SubstepParams,
    first: int,
    # Data out:
    state: FemState,
    scratch: FemScratch,
):
    t = colour_tets[first + wp.tid()]
    x = state.x
    dt = params.dt
    tet, f = _deformation(model, x, t)
    volume = model.rest_volume[t]
    lam = scratch.multipliers[t]
    # deviatoric: C = |F - R|_F, dC/dF = (F - R) / C (R held fixed, as fixed co-rotated does)
    q = track_rotation(f, state.rotations[t])
    state.rotations[t] = q
    diff = f - wp.quat_to_matrix(q)
    norm = wp.sqrt(wp.ddot(diff, diff))
    d_h = float(0.0)
    if norm > 1.0e-9:
        d_h = _project(model, tet, t, norm, diff / norm, 1.0 / (2.0 * model.mu * volume * dt * dt), lam[0], x)
    tet, f = _deformation(model, x, t)  # Gauss-Seidel: the volume constraint sees the update
    # volumetric: C = det F - 1, dC/dF = cofactor(F)
    c_d = wp.determinant(f) - 1.0
    d_d = _project(model, tet, t, c_d, _cofactor(f), 1.0 / (model.lam * volume * dt * dt), lam[1], x)
    scratch.multipliers[t] = wp.vec2(lam[0] + d_h, lam[1] + d_d)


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
    q = track_rotation(f, q)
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
def jacobi_tet(t: int, model: TetModel, jacobi: JacobiTables, dt: float, first_pass: int, state: FemState,
               scratch: FemScratch):
    """Tetrahedron t against the current positions: its 4 node moves into their slots, and its
    multipliers (reset on a substep's first pass, so no separate clearing launch is needed)."""
    tet = model.tets[t]
    x = state.x
    lam = wp.vec2(0.0)
    if first_pass == 0:
        lam = scratch.multipliers[t]
    d0, d1, d2, d3, d_lam, q = _corotated_projection(model, tet, t, dt, lam, state.rotations[t],
                                                     jacobi.tet_split[t], x[tet[0]], x[tet[1]], x[tet[2]], x[tet[3]])
    scratch.multipliers[t] = lam + d_lam
    state.rotations[t] = q
    corrections = scratch.corrections
    corrections[jacobi.corner_slot[4 * t + 0]] = d0
    corrections[jacobi.corner_slot[4 * t + 1]] = d1
    corrections[jacobi.corner_slot[4 * t + 2]] = d2
    corrections[jacobi.corner_slot[4 * t + 3]] = d3


@wp.func
def gather_node(i: int, jacobi: JacobiTables, scratch: FemScratch, state: FemState):
    """Node i's moves, summed in corner order: contiguous and independent loads, so a node's thread
    has them all in flight at once rather than one index lookup after another."""
    total = wp.vec3(0.0)
    for k in range(jacobi.node_first[i], jacobi.node_first[i + 1]):
        total += scratch.corrections[k]
    state.x[i] = state.x[i] + total


@wp.kernel
def _corotated_jacobi_kernel(
    # Model:
    model: TetModel,
    jacobi: JacobiTables,
    # In:
    params: SubstepParams,
    first_pass: int,
    # Data out:
    state: FemState,
    scratch: FemScratch,
):
    """Every tetrahedron against the same positions."""
    jacobi_tet(wp.tid(), model, jacobi, params.dt, first_pass, state, scratch)


@wp.kernel
def _gather_corrections_kernel(
    # Model:
    jacobi: JacobiTables,
    # Data in:
    scratch: FemScratch,
    # Data out:
    state: FemState,
):
    gather_node(wp.tid(), jacobi, scratch, state)


@wp.kernel
def _strain_kernel(
    # Model:
    model: TetModel,
    # Data in:
    x: wp.array(dtype=wp.vec3),
    # Data out:
    strain: wp.array(dtype=wp.float32),
):
    """Green strain magnitude |F^T F - I|_F of each tetrahedron."""
    t = wp.tid()
    _tet, f = _deformation(model, x, t)
    e = wp.transpose(f) * f - wp.identity(3, dtype=float)
    strain[t] = wp.sqrt(wp.ddot(e, e))


def project_colour(model: TetModel, colour_tets: wp.array, colour: tuple[int, int], params: SubstepParams,
                   state: FemState, scratch: FemScratch) -> None:
    """Gauss-Seidel: the tetrahedra of one colour (colour_tets[first:first + size], colour = (first,
    size)) projected in place; no two of them share a node."""
    first, size = colour
    wp.launch(_corotated_kernel, size, inputs=[model, colour_tets, params, first], outputs=[state, scratch],
              device=state.x.device)


def jacobi_pass(model: TetModel, jacobi: JacobiTables, params: SubstepParams, first_pass: bool, state: FemState,
                scratch: FemScratch) -> None:
    """One Jacobi pass: every tetrahedron's moves against the same positions, then each node moved by
    the sum of its moves (first_pass: the substep's first, which resets the multipliers)."""
    device = state.x.device
    wp.launch(_corotated_jacobi_kernel, model.tets.shape[0], inputs=[model, jacobi, params, int(first_pass)],
              outputs=[state, scratch], device=device)
    wp.launch(_gather_corrections_kernel, state.x.shape[0], inputs=[jacobi, scratch], outputs=[state], device=device)


def tet_strain(model: TetModel, x: wp.array, strain: wp.array) -> None:
    """Each tetrahedron's Green strain magnitude into `strain`."""
    wp.launch(_strain_kernel, model.tets.shape[0], inputs=[model, x], outputs=[strain], device=x.device)
