"""The FEM's lattice, on the host: the cells a template's surface passes through, as Kuhn
tetrahedra, with the surface embedded in them, and the tables the solvers read per tetrahedron (its
colour, its corners' slots, its Jacobi split)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from simbench.meshes import Mesh

_KUHN = [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]  # axis orders, one per tet
# A Jacobi pass's over-relaxation: what stayed stable (benchmarks/fem_solvers.py) for a stiff material
# and for one whose compliance dominates (tet_splits blends them).
OMEGA_STIFF = 1.0
OMEGA_SOFT = 3.0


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
