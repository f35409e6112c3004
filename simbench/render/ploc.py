"""PLOC: a higher-quality hierarchy for the LBVH layout (Meister & Bittner 2018, parallel locally
ordered clustering).

Start from the leaves in Morton order, one cluster each. Every round, each cluster looks at the
`radius` clusters on either side of it in that order and picks the one whose union box has the least
surface area; two clusters that pick each other merge into a new internal node; the survivors are
compacted in order, and rounds go on until one cluster is left. Ties are broken by the pair's
indices, so the globally best pair in reach is always mutual and every round merges at least once.

The output is the layout `bvh.py` traverses and refits: internal node i's children in `child[2i]`
and `child[2i + 1]` (an internal index, or ~leaf), each internal node's slot in its parent in
`internal_slot`, each leaf's in `leaf_slot`. Rounds take node indices from the top down, so the last
merge, the root, is node 0. Boxes are not written here: the LBVH's refit computes them.

Each round reads one count back to the host (the build is not for the frame loop; Karras' build is).
"""

from __future__ import annotations

import warp as wp

from simbench.render.bvh_build import Hierarchy, half_area, link_children
from simbench.render.triangles import indexed_triangle

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

RADIUS = 16  # clusters searched on each side: the paper's quality/speed sweet spot


@wp.kernel
def _leaf_clusters_kernel(
    points: wp.array(dtype=wp.vec3),
    indices: wp.array(dtype=wp.int32),
    leaf_triangle: wp.array(dtype=wp.int32),
    cluster: wp.array(dtype=wp.int32),
    lower: wp.array(dtype=wp.vec3),
    upper: wp.array(dtype=wp.vec3),
):
    leaf = wp.tid()
    tri = leaf_triangle[leaf]
    v0, v1, v2 = indexed_triangle(points, indices, tri)
    cluster[leaf] = ~leaf
    lower[leaf] = wp.min(wp.min(v0, v1), v2)
    upper[leaf] = wp.max(wp.max(v0, v1), v2)


@wp.func
def _pair_before(j: int, other: int, k: int) -> bool:
    """Whether pair {j, k} comes before pair {other, k} in the order of (smaller, larger) index."""
    return wp.min(j, k) < wp.min(other, k) or (wp.min(j, k) == wp.min(other, k) and wp.max(j, k) < wp.max(other, k))


@wp.kernel
def _nearest_kernel(
    count: int,
    radius: int,
    lower: wp.array(dtype=wp.vec3),
    upper: wp.array(dtype=wp.vec3),
    nearest: wp.array(dtype=wp.int32),
):
    """Each cluster's best partner within `radius`: least union area, then the smaller pair (i, j)."""
    k = wp.tid()
    best = int(-1)
    best_area = float(wp.inf)
    for j in range(wp.max(k - radius, 0), wp.min(k + radius + 1, count)):
        if j != k:
            a = half_area(wp.min(lower[k], lower[j]), wp.max(upper[k], upper[j]))
            if a < best_area or (a == best_area and _pair_before(j, best, k)):
                best_area = a
                best = j
    nearest[k] = best


@wp.kernel
def _merge_flags_kernel(
    nearest: wp.array(dtype=wp.int32),
    merges: wp.array(dtype=wp.int32),
    survives: wp.array(dtype=wp.int32),
):
    """A mutual pair merges into its smaller index, which survives; the larger one goes."""
    k = wp.tid()
    j = nearest[k]
    mutual = nearest[j] == k
    merges[k] = wp.where(mutual and k < j, 1, 0)
    survives[k] = wp.where(mutual and k > j, 0, 1)


@wp.kernel
def _merge_kernel(
    first_node: int,
    nearest: wp.array(dtype=wp.int32),
    cluster: wp.array(dtype=wp.int32),
    lower: wp.array(dtype=wp.vec3),
    upper: wp.array(dtype=wp.vec3),
    merges: wp.array(dtype=wp.int32),
    merges_so_far: wp.array(dtype=wp.int32),
    survives: wp.array(dtype=wp.int32),
    survivor_offset: wp.array(dtype=wp.int32),
    child: wp.array(dtype=wp.int32),
    internal_slot: wp.array(dtype=wp.int32),
    leaf_slot: wp.array(dtype=wp.int32),
    next_cluster: wp.array(dtype=wp.int32),
    next_lower: wp.array(dtype=wp.vec3),
    next_upper: wp.array(dtype=wp.vec3),
):
    """Write this round's new nodes (indices from first_node on) and the compacted survivors."""
    k = wp.tid()
    if survives[k] == 0:
        return
    out = survivor_offset[k]
    if merges[k] == 0:
        next_cluster[out] = cluster[k]
        next_lower[out] = lower[k]
        next_upper[out] = upper[k]
        return
    j = nearest[k]
    node = first_node + merges_so_far[k] - 1
    link_children(node, cluster[k], cluster[j], child, internal_slot, leaf_slot)
    next_cluster[out] = node
    next_lower[out] = wp.min(lower[k], lower[j])
    next_upper[out] = wp.max(upper[k], upper[j])


class PLOCBuffers:
    """Scratch for building over n leaves, allocated once per topology."""

    def __init__(self, n: int, device: wp.Device):
        size = max(n, 1)
        self.cluster = [wp.zeros(size, dtype=wp.int32, device=device) for _ in range(2)]
        self.lower = [wp.zeros(size, dtype=wp.vec3, device=device) for _ in range(2)]
        self.upper = [wp.zeros(size, dtype=wp.vec3, device=device) for _ in range(2)]
        self.nearest = wp.zeros(size, dtype=wp.int32, device=device)
        self.merges = wp.zeros(size, dtype=wp.int32, device=device)
        self.merges_so_far = wp.zeros(size, dtype=wp.int32, device=device)  # inclusive scan of merges
        self.survives = wp.zeros(size, dtype=wp.int32, device=device)
        self.survivor_offset = wp.zeros(size, dtype=wp.int32, device=device)


def build_ploc_hierarchy(points: wp.array, indices: wp.array, leaf_triangle: wp.array, buffers: PLOCBuffers,
                         tree: Hierarchy, radius: int = RADIUS) -> int:
    """Cluster the n leaves (in Morton order in `leaf_triangle`) into the LBVH layout; returns the
    number of rounds. n >= 2."""
    n = leaf_triangle.shape[0]
    dev = points.device
    b = buffers
    wp.launch(_leaf_clusters_kernel, n, inputs=[points, indices, leaf_triangle],
              outputs=[b.cluster[0], b.lower[0], b.upper[0]], device=dev)
    count, next_free, src, rounds = n, n - 1, 0, 0
    while count > 1:
        dst = 1 - src
        wp.launch(_nearest_kernel, count, inputs=[count, radius, b.lower[src], b.upper[src]], outputs=[b.nearest],
                  device=dev)
        wp.launch(_merge_flags_kernel, count, inputs=[b.nearest], outputs=[b.merges, b.survives], device=dev)
        wp.utils.array_scan(b.merges[:count], b.merges_so_far[:count], inclusive=True)
        wp.utils.array_scan(b.survives[:count], b.survivor_offset[:count], inclusive=False)
        merged = int(b.merges_so_far[count - 1: count].numpy()[0])
        wp.launch(_merge_kernel, count,
                  inputs=[next_free - merged, b.nearest, b.cluster[src], b.lower[src], b.upper[src], b.merges,
                          b.merges_so_far, b.survives, b.survivor_offset],
                  outputs=[tree.child, tree.internal_slot, tree.leaf_slot, b.cluster[dst], b.lower[dst], b.upper[dst]],
                  device=dev)
        if merged == 0:
            raise RuntimeError("PLOC round merged nothing (ties should make one pair mutual)")
        count, next_free, src, rounds = count - merged, next_free - merged, dst, rounds + 1
    tree.internal_slot[0:1].fill_(-1)  # the last node made is the root
    return rounds
