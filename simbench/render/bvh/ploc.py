"""PLOC: a higher-quality hierarchy for the LBVH layout (Meister & Bittner 2018, parallel locally
ordered clustering).

Start from the leaves in Morton order, one cluster each. Every round, each cluster looks at the
`radius` clusters on either side of it in that order and picks the one whose union box has the least
surface area; two clusters that pick each other merge into a new internal node; the survivors are
compacted in order, and rounds go on until one cluster is left. Ties are broken by the pair's
indices, so the globally best pair in reach is always mutual and every round merges at least once.

The output is the layout `lbvh.py` traverses and refits: internal node i's children in `child[2i]`
and `child[2i + 1]` (an internal index, or ~leaf), each internal node's slot in its parent in
`internal_slot`, each leaf's in `leaf_slot`. Rounds take node indices from the top down, so the last
merge, the root, is node 0. Boxes are not written here: the LBVH's refit computes them.

Each round reads one count back to the host (the build is not for the frame loop; Karras' build is).
"""

from __future__ import annotations

import warp as wp

from simbench.render.bvh.build import Hierarchy, half_area, link_children
from simbench.render.bvh.triangles import indexed_triangle

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

RADIUS = 16  # clusters searched on each side: the paper's quality/speed sweet spot


@wp.struct
class Clusters:
    """A round's clusters, in order: each one's node (an internal index, or ~leaf) and box."""

    node: wp.array(dtype=wp.int32)
    lower: wp.array(dtype=wp.vec3)
    upper: wp.array(dtype=wp.vec3)


@wp.struct
class RoundFlags:
    """A round's choices, per cluster."""

    nearest: wp.array(dtype=wp.int32)  # the cluster it would merge with
    merges: wp.array(dtype=wp.int32)  # 1: it makes a new node
    merges_so_far: wp.array(dtype=wp.int32)  # inclusive scan of merges
    survives: wp.array(dtype=wp.int32)  # 1: it stays a cluster (merged or not)
    survivor_offset: wp.array(dtype=wp.int32)  # exclusive scan of survives


@wp.kernel
def _leaf_clusters_kernel(
    # Data in:
    points: wp.array(dtype=wp.vec3),
    indices: wp.array(dtype=wp.int32),
    leaf_triangle: wp.array(dtype=wp.int32),
    # Data out:
    clusters: Clusters,
):
    leaf = wp.tid()
    tri = leaf_triangle[leaf]
    v0, v1, v2 = indexed_triangle(points, indices, tri)
    clusters.node[leaf] = ~leaf
    clusters.lower[leaf] = wp.min(wp.min(v0, v1), v2)
    clusters.upper[leaf] = wp.max(wp.max(v0, v1), v2)


@wp.func
def _pair_before(j: int, other: int, k: int) -> bool:
    """Whether pair {j, k} comes before pair {other, k} in the order of (smaller, larger) index."""
    return wp.min(j, k) < wp.min(other, k) or (wp.min(j, k) == wp.min(other, k) and wp.max(j, k) < wp.max(other, k))


@wp.kernel
def _nearest_kernel(
    # In:
    count: int,
    radius: int,
    # Data in:
    clusters: Clusters,
    # Data out:
    nearest: wp.array(dtype=wp.int32),
):
    """Each cluster's best partner within `radius`: least union area, then the smaller pair (i, j)."""
    k = wp.tid()
    lower = clusters.lower
    upper = clusters.upper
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
    # Data out:
    flags: RoundFlags,  # reads nearest, writes merges and survives
):
    """A mutual pair merges into its smaller index, which survives; the larger one goes."""
    k = wp.tid()
    j = flags.nearest[k]
    mutual = flags.nearest[j] == k
    flags.merges[k] = wp.where(mutual and k < j, 1, 0)
    flags.survives[k] = wp.where(mutual and k > j, 0, 1)


@wp.kernel
def _merge_kernel(
    # In:
    first_node: int,
    # Data in:
    flags: RoundFlags,
    clusters: Clusters,
    # Data out:
    tree: Hierarchy,
    next_clusters: Clusters,
):
    """Write this round's new nodes (indices from first_node on) and the compacted survivors."""
    k = wp.tid()
    if flags.survives[k] == 0:
        return
    out = flags.survivor_offset[k]
    if flags.merges[k] == 0:
        next_clusters.node[out] = clusters.node[k]
        next_clusters.lower[out] = clusters.lower[k]
        next_clusters.upper[out] = clusters.upper[k]
        return
    j = flags.nearest[k]
    node = first_node + flags.merges_so_far[k] - 1
    link_children(node, clusters.node[k], clusters.node[j], tree)
    next_clusters.node[out] = node
    next_clusters.lower[out] = wp.min(clusters.lower[k], clusters.lower[j])
    next_clusters.upper[out] = wp.max(clusters.upper[k], clusters.upper[j])


def _clusters(size: int, device: wp.Device) -> Clusters:
    clusters = Clusters()
    clusters.node = wp.zeros(size, dtype=wp.int32, device=device)
    clusters.lower = wp.zeros(size, dtype=wp.vec3, device=device)
    clusters.upper = wp.zeros(size, dtype=wp.vec3, device=device)
    return clusters


class PLOCBuffers:
    """Scratch for building over n leaves, allocated once per topology: two sets of clusters (a round
    reads one and writes the other) and a round's flags."""

    def __init__(self, n: int, device: wp.Device):
        size = max(n, 1)
        self.clusters = [_clusters(size, device) for _ in range(2)]
        self.flags = RoundFlags()
        for name in ("nearest", "merges", "merges_so_far", "survives", "survivor_offset"):
            setattr(self.flags, name, wp.zeros(size, dtype=wp.int32, device=device))


def build_ploc_hierarchy(points: wp.array, indices: wp.array, leaf_triangle: wp.array, buffers: PLOCBuffers,
                         tree: Hierarchy, radius: int = RADIUS) -> int:
    """Cluster the n leaves (in Morton order in `leaf_triangle`) into the LBVH layout; returns the
    number of rounds. n >= 2."""
    n = leaf_triangle.shape[0]
    dev = points.device
    clusters, flags = buffers.clusters, buffers.flags
    wp.launch(_leaf_clusters_kernel, n, inputs=[points, indices, leaf_triangle], outputs=[clusters[0]], device=dev)
    count, next_free, src, rounds = n, n - 1, 0, 0
    while count > 1:
        dst = 1 - src
        wp.launch(_nearest_kernel, count, inputs=[count, radius, clusters[src]], outputs=[flags.nearest], device=dev)
        wp.launch(_merge_flags_kernel, count, outputs=[flags], device=dev)
        wp.utils.array_scan(flags.merges[:count], flags.merges_so_far[:count], inclusive=True)
        wp.utils.array_scan(flags.survives[:count], flags.survivor_offset[:count], inclusive=False)
        merged = int(flags.merges_so_far[count - 1: count].numpy()[0])
        wp.launch(_merge_kernel, count, inputs=[next_free - merged, flags, clusters[src]],
                  outputs=[tree, clusters[dst]], device=dev)
        if merged == 0:
            raise RuntimeError("PLOC round merged nothing (ties should make one pair mutual)")
        count, next_free, src, rounds = count - merged, next_free - merged, dst, rounds + 1
    tree.internal_slot[0:1].fill_(-1)  # the last node made is the root
    return rounds
