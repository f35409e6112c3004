"""The Karras (2012) build of an LBVH's hierarchy over Morton-ordered triangle centroids (lbvh.py has
the layout): centroid bounds, 63-bit Morton codes, a radix sort, then every internal node at once."""

from __future__ import annotations

import warp as wp

from simbench.render.bvh.triangles import indexed_triangle

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

_BOUNDS_CHUNK = 256  # triangles per thread in the bounds reduction: few atomics on one address


@wp.struct
class Hierarchy:
    """A tree's links in lbvh.py's layout, what a builder writes: `child[2i], child[2i + 1]` of internal
    node i (an internal index, or ~leaf), and the slot each internal node and each leaf sits in."""

    child: wp.array(dtype=wp.int32)
    internal_slot: wp.array(dtype=wp.int32)
    leaf_slot: wp.array(dtype=wp.int32)


def hierarchy(child: wp.array, internal_slot: wp.array, leaf_slot: wp.array) -> Hierarchy:
    tree = Hierarchy()
    tree.child, tree.internal_slot, tree.leaf_slot = child, internal_slot, leaf_slot
    return tree


@wp.func_native("""
#if defined(__CUDA_ARCH__)
return __clzll((long long)x);
#else
return x == 0ull ? 64 : __builtin_clzll(x);
#endif
""")
def _clz64(x: wp.uint64) -> int: ...


@wp.func
def half_area(lo: wp.vec3, hi: wp.vec3) -> float:
    """Half a box's surface area (xy + yz + zx), the SAH's measure; 0 for an empty box."""
    e = wp.max(hi - lo, wp.vec3(0.0))
    return e[0] * e[1] + e[1] * e[2] + e[2] * e[0]


@wp.func
def link_children(node: int, left: int, right: int, tree: Hierarchy):
    """Make `left` and `right` (internal indices, or ~leaf) node's children in the Hierarchy layout."""
    for side in range(2):
        c = wp.where(side == 0, left, right)
        tree.child[2 * node + side] = c
        if c >= 0:
            tree.internal_slot[c] = 2 * node + side
        else:
            tree.leaf_slot[~c] = 2 * node + side


@wp.kernel
def _reset_bounds_kernel(
    # Data out:
    bounds: wp.array(dtype=wp.float32),
):
    for a in range(3):
        bounds[a] = 1.0e30
        bounds[3 + a] = -1.0e30


@wp.kernel
def _centroid_bounds_kernel(
    # Data in:
    points: wp.array(dtype=wp.vec3),
    indices: wp.array(dtype=wp.int32),
    num_triangles: int,
    # Data out:
    bounds: wp.array(dtype=wp.float32),
):
    chunk = wp.tid()
    lo = wp.vec3(1.0e30)
    hi = wp.vec3(-1.0e30)
    for tri in range(chunk * _BOUNDS_CHUNK, wp.min((chunk + 1) * _BOUNDS_CHUNK, num_triangles)):
        v0, v1, v2 = indexed_triangle(points, indices, tri)
        c = (v0 + v1 + v2) / 3.0
        lo = wp.min(lo, c)
        hi = wp.max(hi, c)
    for a in range(3):
        wp.atomic_min(bounds, a, lo[a])
        wp.atomic_max(bounds, 3 + a, hi[a])


@wp.func
def _spread_bits(x: wp.uint64) -> wp.uint64:
    """Insert two zero bits between each of the low 21 bits of x."""
    x = x & wp.uint64(0x1FFFFF)
    x = (x | (x << wp.uint64(32))) & wp.uint64(0x1F00000000FFFF)
    x = (x | (x << wp.uint64(16))) & wp.uint64(0x1F0000FF0000FF)
    x = (x | (x << wp.uint64(8))) & wp.uint64(0x100F00F00F00F00F)
    x = (x | (x << wp.uint64(4))) & wp.uint64(0x10C30C30C30C30C3)
    x = (x | (x << wp.uint64(2))) & wp.uint64(0x1249249249249249)
    return x


@wp.func
def _quantize(c: float, lo: float, hi: float) -> wp.uint64:
    extent = hi - lo
    q = float(0.0)
    if extent > 0.0:
        q = (c - lo) / extent * 2097152.0
    return wp.uint64(wp.clamp(int(q), 0, 2097151))


@wp.kernel
def _morton_kernel(
    # Data in:
    points: wp.array(dtype=wp.vec3),
    indices: wp.array(dtype=wp.int32),
    bounds: wp.array(dtype=wp.float32),
    # Data out:
    keys: wp.array(dtype=wp.uint64),
    values: wp.array(dtype=wp.int32),
):
    tri = wp.tid()
    v0, v1, v2 = indexed_triangle(points, indices, tri)
    c = (v0 + v1 + v2) / 3.0
    x = _spread_bits(_quantize(c[0], bounds[0], bounds[3]))
    y = _spread_bits(_quantize(c[1], bounds[1], bounds[4]))
    z = _spread_bits(_quantize(c[2], bounds[2], bounds[5]))
    keys[tri] = (x << wp.uint64(2)) | (y << wp.uint64(1)) | z
    values[tri] = tri


@wp.func
def prefix_length(keys: wp.array(dtype=wp.uint64), n: int, i: int, j: int) -> int:
    """Karras' delta: common prefix length of augmented keys i and j; -1 outside [0, n)."""
    if j < 0 or j >= n:
        return -1
    ki = keys[i]
    kj = keys[j]
    if ki == kj:
        return 64 + _clz64(wp.uint64(i ^ j)) - 32
    return _clz64(ki ^ kj)


@wp.kernel
def _hierarchy_kernel(
    # Data in:
    keys: wp.array(dtype=wp.uint64),
    n: int,
    # Data out:
    tree: Hierarchy,
):
    """Karras 2012: internal node i finds its key range and split; it writes its children and, for
    each child, the slot (2 * i + side) where that child's box lives."""
    i = wp.tid()
    d = int(1)
    if prefix_length(keys, n, i, i + 1) < prefix_length(keys, n, i, i - 1):
        d = -1
    delta_min = prefix_length(keys, n, i, i - d)
    length_max = int(2)
    while prefix_length(keys, n, i, i + length_max * d) > delta_min:
        length_max *= 2
    length = int(0)
    step = length_max // 2
    while step >= 1:
        if prefix_length(keys, n, i, i + (length + step) * d) > delta_min:
            length += step
        step //= 2
    j = i + length * d
    delta_node = prefix_length(keys, n, i, j)
    split = int(0)
    step = length
    while step > 1:
        step = (step + 1) // 2
        if prefix_length(keys, n, i, i + (split + step) * d) > delta_node:
            split += step
    gamma = i + split * d + wp.min(d, 0)
    first = wp.min(i, j)
    last = wp.max(i, j)
    if first == gamma:
        tree.child[2 * i] = ~gamma
        tree.leaf_slot[gamma] = 2 * i
    else:
        tree.child[2 * i] = gamma
        tree.internal_slot[gamma] = 2 * i
    if last == gamma + 1:
        tree.child[2 * i + 1] = ~(gamma + 1)
        tree.leaf_slot[gamma + 1] = 2 * i + 1
    else:
        tree.child[2 * i + 1] = gamma + 1
        tree.internal_slot[gamma + 1] = 2 * i + 1
    if i == 0:
        tree.internal_slot[0] = -1


def morton_order(points: wp.array, indices: wp.array, n: int, bounds: wp.array, keys: wp.array,
                 values: wp.array) -> None:
    """keys[:n], values[:n]: the triangles' Morton codes, sorted, and their triangle ids (the leaves'
    order); `bounds` (6 floats) gets the centroids' box. Room for 2n in keys and values (the sort's)."""
    dev = points.device
    wp.launch(_reset_bounds_kernel, 1, outputs=[bounds], device=dev)
    chunks = (n + _BOUNDS_CHUNK - 1) // _BOUNDS_CHUNK
    wp.launch(_centroid_bounds_kernel, chunks, inputs=[points, indices, n], outputs=[bounds], device=dev)
    wp.launch(_morton_kernel, n, inputs=[points, indices, bounds], outputs=[keys, values], device=dev)
    wp.utils.radix_sort_pairs(keys, values, n, 0, 63)


def karras_hierarchy(keys: wp.array, n: int, tree: Hierarchy) -> None:
    """The n - 1 internal nodes over n sorted keys, in one launch."""
    wp.launch(_hierarchy_kernel, n - 1, inputs=[keys, n], outputs=[tree], device=keys.device)
