"""The FEM's Model and State as kernels see them (deform.py's docstring says what the FEM is).

- `TetModel`: the lattice of every object, built once: tetrahedra, rest shapes, masses, material.
- `SubstepParams`: the scenario's constants a substep applies (time step, gravity, damping).
- `JacobiTables`: the Jacobi solver's fixed tables (mass splits, where each corner's move goes).
- `FemState`: what a frame carries to the next: node positions and velocities, and each
  tetrahedron's tracked rotation (which warm-starts the next pass's).
- `FemScratch`: a substep's working arrays, rewritten before they are read in every substep.
"""
from __future__ import annotations

import warp as wp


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
    nodes_per_object: int
    tets_per_object: int


@wp.struct
class SubstepParams:
    dt: float  # seconds
    gravity: wp.vec3
    damping: float  # velocity lost per substep (fraction)


@wp.struct
class JacobiTables:
    tet_split: wp.array(dtype=wp.float32)  # per tetrahedron: how its nodes' mass is shared in a pass
    corner_slot: wp.array(dtype=wp.int32)  # where corner 4 * t + k's move goes: its node's run of moves
    node_first: wp.array(dtype=wp.int32)  # node i's moves are corrections[node_first[i]:node_first[i+1]]


@wp.struct
class FemState:
    x: wp.array(dtype=wp.vec3)  # lattice node positions
    v: wp.array(dtype=wp.vec3)
    rotations: wp.array(dtype=wp.quat)  # per tetrahedron, tracked from pass to pass (x y z w)


@wp.struct
class FemScratch:
    x_prev: wp.array(dtype=wp.vec3)  # the node positions at the substep's start
    delta: wp.array(dtype=wp.vec3)  # the substep's contact corrections, summed per node
    count: wp.array(dtype=wp.int32)  # and their number
    bounds_lower: wp.array2d(dtype=wp.vec3)  # (2, objects): two sets of boxes of predicted positions, one
    bounds_upper: wp.array2d(dtype=wp.vec3)  # per substep in turn (the other is being cleared)
    multipliers: wp.array(dtype=wp.vec2)  # per tetrahedron: XPBD's, reset each substep
    corrections: wp.array(dtype=wp.vec3)  # Jacobi: 4 moves per tetrahedron, grouped by node (corner_slot)
