"""H-PLOC: a PLOC-quality hierarchy in one launch (after the Morton sort), for rebuilds inside the
frame (Benthin, Meister, Barczak, Mehalwal, Tsakok and Kensler, "H-PLOC: Hierarchical Parallel
Locally-Ordered Clustering for Bounding Volume Hierarchy Construction", HPG 2024).

One thread per leaf climbs the implicit Karras tree of the sorted Morton codes bottom-up (Apetrei
2014: a node's parent is on the side of its range whose neighbouring key shares the longer prefix;
the first of two children to arrive stops, the second goes on). Each node of that tree holds the
clusters its subtree has not merged yet, at most KEEP, in the positions its range of leaves owns;
the second child's thread puts both children's clusters side by side and, past KEEP (or at the root,
down to one), merges them as PLOC does: every cluster picks the one whose union box has the least
surface area, and mutual pairs merge. So clustering sees up to 2 KEEP neighbours in space at every
level, where the paper uses a warp's 32 lanes; here one thread does a node's merging.

The output is lbvh.py's layout, as karras_hierarchy and ploc.py write it: children of internal node i
in `child[2i]`, `child[2i + 1]`, and the slot of each node in `internal_slot` / `leaf_slot`; the
root's merge is node 0, other merges take indices from a counter (the topology does not depend on
the order they are taken in). Boxes are not written here: the LBVH's refit computes them. Only
launches, no read-back: it can be captured into a graph.
"""

from __future__ import annotations

import warp as wp

from simbench.render.bvh.build import Hierarchy, half_area, link_children, prefix_length, threadfence
from simbench.render.bvh.triangles import indexed_triangle

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

KEEP = 16  # clusters a node passes up (the paper's half warp); its merging sees twice as many
_LIST = 2 * KEEP
_ids_type = wp.types.vector(length=_LIST, dtype=wp.int32)
_corners_type = wp.types.matrix(shape=(_LIST, 3), dtype=wp.float32)  # a vec3 per row


@wp.func_native("""
#if defined(__CUDA_ARCH__)
return __ldcg(a.data + i);
#else
return a.data[i];
#endif
""")
def _load_l2_int(a: wp.array(dtype=wp.int32), i: int) -> int: ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
const float* f = (const float*)(a.data + i);
return wp::vec3(__ldcg(f), __ldcg(f + 1), __ldcg(f + 2));
#else
return a.data[i];
#endif
""")
def _load_l2_vec3(a: wp.array(dtype=wp.vec3), i: int) -> wp.vec3: ...


@wp.struct
class HPLOCScratch:
    """The build's scratch, per leaf position, allocated once per topology (hploc_scratch)."""

    boundary: wp.array(dtype=wp.int32)  # per Karras node: its first child's far end, -1 until one arrives
    cluster_count: wp.array(dtype=wp.int32)  # clusters kept by the subtree whose range starts here
    cluster: wp.array(dtype=wp.int32)  # those clusters (internal index, or ~leaf)...
    cluster_lower: wp.array(dtype=wp.vec3)  # ...and their boxes
    cluster_upper: wp.array(dtype=wp.vec3)
    next_node: wp.array(dtype=wp.int32)  # [0]: the next internal index to take (node 0 is the root's)


def hploc_scratch(n: int, device: wp.Device) -> HPLOCScratch:
    size = max(n, 1)
    scratch = HPLOCScratch()
    scratch.boundary = wp.full(size, -1, dtype=wp.int32, device=device)
    scratch.cluster_count = wp.zeros(size, dtype=wp.int32, device=device)
    scratch.cluster = wp.zeros(size, dtype=wp.int32, device=device)
    scratch.cluster_lower = wp.zeros(size, dtype=wp.vec3, device=device)
    scratch.cluster_upper = wp.zeros(size, dtype=wp.vec3, device=device)
    scratch.next_node = wp.ones(1, dtype=wp.int32, device=device)
    return scratch


@wp.kernel
def _hploc_kernel(
    # Data in:
    points: wp.array(dtype=wp.vec3),
    indices: wp.array(dtype=wp.int32),
    keys: wp.array(dtype=wp.uint64),  # sorted Morton codes
    leaf_triangle: wp.array(dtype=wp.int32),  # the triangle of each leaf, in key order
    n: int,
    # Data out:
    scratch: HPLOCScratch,
    tree: Hierarchy,
):
    boundary = scratch.boundary
    cluster_count = scratch.cluster_count
    cluster = scratch.cluster
    cluster_lower = scratch.cluster_lower
    cluster_upper = scratch.cluster_upper
    leaf = wp.tid()
    v0, v1, v2 = indexed_triangle(points, indices, leaf_triangle[leaf])
    cluster[leaf] = ~leaf
    cluster_lower[leaf] = wp.min(wp.min(v0, v1), v2)
    cluster_upper[leaf] = wp.max(wp.max(v0, v1), v2)
    cluster_count[leaf] = 1
    first = leaf
    last = leaf
    ids = _ids_type()
    lower = _corners_type()
    upper = _corners_type()
    nearest = _ids_type()
    while True:
        # the parent is on the side whose neighbouring key shares the longer prefix (Apetrei 2014)
        from_left = first == 0 or (last != n - 1 and prefix_length(keys, n, last, last + 1)
                                   > prefix_length(keys, n, first - 1, first))
        split = wp.where(from_left, last, first - 1)
        threadfence()  # this subtree's clusters are visible before the sibling can see our arrival
        other = wp.atomic_exch(boundary, split, wp.where(from_left, first, last))  # our far end
        if other < 0:
            return  # first child here: the sibling's thread carries on
        boundary[split] = -1  # reset for the next build, no memset needed
        threadfence()
        if from_left:
            last = other
        else:
            first = other
        # both children's clusters, read from L2: the sibling's thread wrote half of them
        left_count = _load_l2_int(cluster_count, first)
        m = left_count + _load_l2_int(cluster_count, split + 1)
        for k in range(m):
            src = wp.where(k < left_count, first + k, split + 1 + k - left_count)
            ids[k] = _load_l2_int(cluster, src)
            lower[k] = _load_l2_vec3(cluster_lower, src)
            upper[k] = _load_l2_vec3(cluster_upper, src)
        root = first == 0 and last == n - 1
        target = wp.where(root, 1, KEEP)
        while m > target:
            # every cluster's best partner: least union area, ties to the smaller pair of positions
            for a in range(m):
                best = int(-1)
                best_area = float(wp.inf)
                for b in range(m):
                    if b != a:
                        area = half_area(wp.min(lower[a], lower[b]), wp.max(upper[a], upper[b]))
                        if area < best_area:  # b rises, so the first of equal areas is the smaller pair
                            best_area = area
                            best = b
                nearest[a] = best
            # mutual pairs merge into the smaller position, in order, until the target is reached
            kept = int(0)
            left = m
            for a in range(m):
                b = nearest[a]
                if b >= 0 and nearest[b] == a and a > b:
                    continue  # merged into b, which came first
                if b >= 0 and nearest[b] == a and a < b and left > target:
                    node = int(0)
                    if not (root and left == 2):
                        node = wp.atomic_add(scratch.next_node, 0, 1)
                    link_children(node, ids[a], ids[b], tree)
                    ids[kept] = node
                    lower[kept] = wp.min(lower[a], lower[b])
                    upper[kept] = wp.max(upper[a], upper[b])
                    left -= 1
                else:
                    if b >= 0 and nearest[b] == a and a < b:
                        nearest[b] = -1  # the target was reached: b stays a cluster of its own
                    ids[kept] = ids[a]
                    lower[kept] = lower[a]
                    upper[kept] = upper[a]
                kept += 1
            m = kept
        if root:
            tree.internal_slot[0] = -1
            return
        for k in range(m):
            cluster[first + k] = ids[k]
            cluster_lower[first + k] = lower[k]
            cluster_upper[first + k] = upper[k]
        cluster_count[first] = m


def build_hploc_hierarchy(points: wp.array, indices: wp.array, keys: wp.array, leaf_triangle: wp.array,
                          scratch: HPLOCScratch, tree: Hierarchy) -> None:
    """The n - 1 internal nodes over the n Morton-ordered leaves (`keys[:n]` sorted, `leaf_triangle`
    their triangles), in one launch. n >= 2."""
    n = leaf_triangle.shape[0]
    scratch.next_node.fill_(1)
    wp.launch(_hploc_kernel, n, inputs=[points, indices, keys, leaf_triangle, n], outputs=[scratch, tree],
              device=points.device)
