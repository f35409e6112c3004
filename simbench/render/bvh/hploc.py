"""H-PLOC: a PLOC-quality hierarchy in one launch (after the Morton sort), for rebuilds inside the
frame (Benthin, Meister, Barczak, Mehalwal, Tsakok and Kensler, "H-PLOC: Hierarchical Parallel
Locally-Ordered Clustering for Bounding Volume Hierarchy Construction", HPG 2024).

Each leaf climbs the implicit Karras tree of the sorted Morton codes bottom-up (Apetrei 2014: a
node's parent is on the side of its range whose neighbouring key shares the longer prefix; the first
of two children to arrive stops, the second goes on). Each node of that tree holds the clusters its
subtree has not merged yet, at most KEEP, in the positions its range of leaves owns; the second
child's climb puts both children's clusters side by side and, past KEEP (or at the root, down to
one), merges them as PLOC does: every cluster picks the one whose union box has the least surface
area, and mutual pairs merge. So clustering sees up to 2 KEEP neighbours in space at every level.
As in the paper, the threads of a block share that merging: a block takes GROUP leaves, whose climbs
it makes one after another, and at every node its LANES threads each find some clusters' nearest
partners, so the nodes near the root, where few climbs are left, are not one thread's serial work.
On the CPU a block is one thread (or, under wp.config.enable_cpu_blocks, fibers that switch at its
barriers: the same tree, a test).

The output is lbvh.py's layout, as karras_hierarchy and ploc.py write it: children of internal node i
in `child[2i]`, `child[2i + 1]`, and the slot of each node in `internal_slot` / `leaf_slot`; the
root's merge is node 0, other merges take indices from a counter (the topology does not depend on
the order they are taken in). Boxes are not written here: the LBVH's refit computes them. Only
launches, no read-back: it can be captured into a graph.
"""

from __future__ import annotations

import warp as wp

from simbench.render.bvh.build import Hierarchy, half_area, link_children, prefix_length
from simbench.render.bvh.triangles import indexed_triangle
from simbench.sync import block_barrier, threadfence

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

KEEP = 16  # clusters a node passes up (the paper's half warp); its merging sees twice as many
_LIST = 2 * KEEP
GROUP = 32  # leaves a block climbs from, one after another
LANES = 32  # a block's threads on a GPU, which share a node's merging (one on the CPU)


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


# A group's state (HPLOCScratch.group_state), which its lane 0 writes and every lane reads after a barrier
_GO, _FIRST, _LAST, _SPLIT, _COUNT, _LEFT = 0, 1, 2, 3, 4, 5
_STATE = 6


@wp.struct
class HPLOCScratch:
    """The build's scratch, per leaf position and per group of leaves, allocated once per topology
    (hploc_scratch)."""

    boundary: wp.array(dtype=wp.int32)  # per Karras node: its first child's far end, -1 until one arrives
    cluster_count: wp.array(dtype=wp.int32)  # clusters kept by the subtree whose range starts here
    cluster: wp.array(dtype=wp.int32)  # those clusters (internal index, or ~leaf)...
    cluster_lower: wp.array(dtype=wp.vec3)  # ...and their boxes
    cluster_upper: wp.array(dtype=wp.vec3)
    next_node: wp.array(dtype=wp.int32)  # [0]: the next internal index to take (node 0 is the root's)
    # per group: the clusters of the node its block merges, each one's nearest partner, and its state
    group_ids: wp.array2d(dtype=wp.int32)
    group_lower: wp.array2d(dtype=wp.vec3)
    group_upper: wp.array2d(dtype=wp.vec3)
    group_nearest: wp.array2d(dtype=wp.int32)
    group_state: wp.array2d(dtype=wp.int32)


def hploc_scratch(n: int, device: wp.Device) -> HPLOCScratch:
    size = max(n, 1)
    groups = (size + GROUP - 1) // GROUP
    scratch = HPLOCScratch()
    scratch.boundary = wp.full(size, -1, dtype=wp.int32, device=device)
    scratch.cluster_count = wp.zeros(size, dtype=wp.int32, device=device)
    scratch.cluster = wp.zeros(size, dtype=wp.int32, device=device)
    scratch.cluster_lower = wp.zeros(size, dtype=wp.vec3, device=device)
    scratch.cluster_upper = wp.zeros(size, dtype=wp.vec3, device=device)
    scratch.next_node = wp.ones(1, dtype=wp.int32, device=device)
    scratch.group_ids = wp.zeros((groups, _LIST), dtype=wp.int32, device=device)
    scratch.group_lower = wp.zeros((groups, _LIST), dtype=wp.vec3, device=device)
    scratch.group_upper = wp.zeros((groups, _LIST), dtype=wp.vec3, device=device)
    scratch.group_nearest = wp.zeros((groups, _LIST), dtype=wp.int32, device=device)
    scratch.group_state = wp.zeros((groups, _STATE), dtype=wp.int32, device=device)
    return scratch


@wp.func
def _arrive(group: int, keys: wp.array(dtype=wp.uint64), n: int, scratch: HPLOCScratch):
    """Lane 0: the climb from the group's node [first, last] to its parent. The first child to arrive
    stops there (GO = 0); the second takes the parent's range and counts both children's clusters."""
    state = scratch.group_state
    first = state[group, _FIRST]
    last = state[group, _LAST]
    # the parent is on the side whose neighbouring key shares the longer prefix (Apetrei 2014)
    from_left = first == 0 or (last != n - 1 and prefix_length(keys, n, last, last + 1)
                               > prefix_length(keys, n, first - 1, first))
    split = wp.where(from_left, last, first - 1)
    threadfence()  # this subtree's clusters are visible before the sibling can see our arrival
    other = wp.atomic_exch(scratch.boundary, split, wp.where(from_left, first, last))  # our far end
    go = int(0)
    if other >= 0:
        go = 1
        scratch.boundary[split] = -1  # reset for the next build, no memset needed
        threadfence()
        if from_left:
            last = other
        else:
            first = other
        # both children's clusters, read from L2: the sibling's block wrote half of them
        left_count = _load_l2_int(scratch.cluster_count, first)
        state[group, _LEFT] = left_count
        state[group, _COUNT] = left_count + _load_l2_int(scratch.cluster_count, split + 1)
    state[group, _GO] = go
    state[group, _FIRST] = first
    state[group, _LAST] = last
    state[group, _SPLIT] = split


@wp.func
def _nearest(group: int, a: int, m: int, scratch: HPLOCScratch) -> int:
    """Cluster a's best partner among the group's m: least union area, ties to the smaller position."""
    lower = scratch.group_lower
    upper = scratch.group_upper
    best = int(-1)
    best_area = float(wp.inf)
    for b in range(m):
        if b != a:
            area = half_area(wp.min(lower[group, a], lower[group, b]), wp.max(upper[group, a], upper[group, b]))
            if area < best_area:  # b rises, so the first of equal areas is the smaller pair
                best_area = area
                best = b
    return best


@wp.func
def _merge_mutual_pairs(group: int, m: int, target: int, root: bool, scratch: HPLOCScratch, tree: Hierarchy) -> int:
    """Lane 0: mutual pairs merge into the smaller position, in order, until `target` are left; returns
    the clusters left, compacted in place."""
    ids = scratch.group_ids
    lower = scratch.group_lower
    upper = scratch.group_upper
    nearest = scratch.group_nearest
    kept = int(0)
    left = m
    for a in range(m):
        b = nearest[group, a]
        if b >= 0 and nearest[group, b] == a and a > b:
            continue  # merged into b, which came first
        if b >= 0 and nearest[group, b] == a and a < b and left > target:
            node = int(0)
            if not (root and left == 2):
                node = wp.atomic_add(scratch.next_node, 0, 1)
            link_children(node, ids[group, a], ids[group, b], tree)
            ids[group, kept] = node
            lower[group, kept] = wp.min(lower[group, a], lower[group, b])
            upper[group, kept] = wp.max(upper[group, a], upper[group, b])
            left -= 1
        else:
            if b >= 0 and nearest[group, b] == a and a < b:
                nearest[group, b] = -1  # the target was reached: b stays a cluster of its own
            ids[group, kept] = ids[group, a]
            lower[group, kept] = lower[group, a]
            upper[group, kept] = upper[group, a]
        kept += 1
    return kept


@wp.kernel
def _hploc_kernel(
    # Data in:
    points: wp.array(dtype=wp.vec3),
    indices: wp.array(dtype=wp.int32),
    keys: wp.array(dtype=wp.uint64),  # sorted Morton codes
    leaf_triangle: wp.array(dtype=wp.int32),  # the triangle of each leaf, in key order
    n: int,
    # In:
    lanes: int,  # threads per group: the launch's block size (1 on the CPU, whose threads run in turn)
    # Data out:
    scratch: HPLOCScratch,
    tree: Hierarchy,
):
    """A block per GROUP leaves: each leaf in turn climbs until it is the first child to arrive, and at
    every node it goes on from, the block's lanes share the merging (each finds some clusters' nearest
    partners; lane 0 merges the mutual pairs). Every branch below is taken by the whole block, read from
    the group's state after a barrier, so the barriers stay in step."""
    group, lane = wp.tid()
    state = scratch.group_state
    ids = scratch.group_ids
    lower = scratch.group_lower
    upper = scratch.group_upper
    for leaf in range(group * GROUP, wp.min(group * GROUP + GROUP, n)):
        if lane == 0:
            v0, v1, v2 = indexed_triangle(points, indices, leaf_triangle[leaf])
            scratch.cluster[leaf] = ~leaf
            scratch.cluster_lower[leaf] = wp.min(wp.min(v0, v1), v2)
            scratch.cluster_upper[leaf] = wp.max(wp.max(v0, v1), v2)
            scratch.cluster_count[leaf] = 1
            state[group, _FIRST] = leaf
            state[group, _LAST] = leaf
        climbing = bool(True)
        while climbing:
            if lane == 0:
                _arrive(group, keys, n, scratch)
            block_barrier()
            go = state[group, _GO]
            first = state[group, _FIRST]
            last = state[group, _LAST]
            split = state[group, _SPLIT]
            left_count = state[group, _LEFT]
            m = state[group, _COUNT]
            block_barrier()  # every lane has read the state before lane 0 writes it again
            if go == 0:
                climbing = False  # first child here: the sibling's block carries on
            else:
                for k in range(lane, m, lanes):
                    src = wp.where(k < left_count, first + k, split + 1 + k - left_count)
                    ids[group, k] = _load_l2_int(scratch.cluster, src)
                    lower[group, k] = _load_l2_vec3(scratch.cluster_lower, src)
                    upper[group, k] = _load_l2_vec3(scratch.cluster_upper, src)
                block_barrier()
                root = first == 0 and last == n - 1
                target = wp.where(root, 1, KEEP)
                while m > target:
                    for a in range(lane, m, lanes):
                        scratch.group_nearest[group, a] = _nearest(group, a, m, scratch)
                    block_barrier()
                    if lane == 0:
                        state[group, _COUNT] = _merge_mutual_pairs(group, m, target, root, scratch, tree)
                    block_barrier()
                    m = state[group, _COUNT]
                if root:
                    if lane == 0:
                        tree.internal_slot[0] = -1
                    climbing = False
                else:
                    for k in range(lane, m, lanes):
                        scratch.cluster[first + k] = ids[group, k]
                        scratch.cluster_lower[first + k] = lower[group, k]
                        scratch.cluster_upper[first + k] = upper[group, k]
                    if lane == 0:
                        scratch.cluster_count[first] = m
                    threadfence()
                    block_barrier()  # every lane's writes are out before lane 0 arrives at the parent


def build_hploc_hierarchy(points: wp.array, indices: wp.array, keys: wp.array, leaf_triangle: wp.array,
                          scratch: HPLOCScratch, tree: Hierarchy) -> None:
    """The n - 1 internal nodes over the n Morton-ordered leaves (`keys[:n]` sorted, `leaf_triangle`
    their triangles), in one launch. n >= 2. A block has LANES threads on a GPU, and on the CPU one, or
    LANES fibers under wp.config.enable_cpu_blocks."""
    n = leaf_triangle.shape[0]
    device = points.device
    lanes = LANES if device.is_cuda or wp.config.enable_cpu_blocks else 1
    scratch.next_node.fill_(1)
    wp.launch(_hploc_kernel, (scratch.group_state.shape[0], lanes), inputs=[points, indices, keys, leaf_triangle, n,
                                                                          lanes],
              outputs=[scratch, tree], block_dim=lanes, device=device)
