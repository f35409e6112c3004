"""Linear BVH over triangles, in Warp: the tree, its in-place refit and ray traversal (the Karras
2012 build is in build.py, PLOC in ploc.py, H-PLOC in hploc.py, host ray queries in query.py).

Layout. A tree over n triangles has n leaves (one triangle each) and n - 1 internal nodes; internal
node 0 is the root. Each internal node i keeps its two children in slots 2i (left) and 2i + 1
(right): `child[slot]` is an internal node index, or ~leaf for a leaf (what the builders write), and
`child_box[slot]` is that child's record for traversal: its box and, again, its index (refit writes
both), 32 bytes, so one visit reads a node's two children from one aligned 64-byte block. Leaf k
holds the triangle `leaf_triangle[k]` (k is its Morton order) and a copy of its three vertices,
together, for the ray test (`leaf_vertices[k]`). On a large tree each read is a cache miss, so what a
visit reads is stored together.

Keys are 63-bit Morton codes of triangle centroids (21 bits per axis) within the centroid bounds;
equal codes are made unique by appending the leaf's sorted position (Karras' augmented keys). The
common-prefix length of a node's key range therefore lies in [1, 96] and grows strictly from parent
to child, so no root-to-leaf path has more than 96 internal nodes: a traversal stack of
STACK_SIZE = 96 entries can never overflow, whatever the input. The build also records the tree's
depth on the device; trees no deeper than SHORT_STACK_SIZE (the usual case) are traversed with a
short stack, which is cheaper to set up per ray; the choice is made per ray from that device value,
with no host synchronisation.

Refit recomputes every box from a vertex buffer of the same topology bottom-up (one thread per
leaf; the second child to arrive at a node computes its box and resets the node's arrival counter),
in place: one launch, no allocation, no host synchronisation, so it can be captured into a CUDA graph.

Secondary-ray offset policy (`offset_ray_origin`): a ray leaving a surface starts at the hit point
moved along the geometric normal, towards the side the ray goes to, by
RAY_OFFSET * max(1, |p|_inf); callers then trace with t_min = 0.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from simbench.render.bvh.build import half_area, hierarchy, karras_hierarchy, morton_order
from simbench.render.bvh.hploc import build_hploc_hierarchy, hploc_scratch
from simbench.render.bvh.ploc import PLOCBuffers, build_ploc_hierarchy
from simbench.render.bvh.triangles import indexed_triangle
from simbench.render.frame.types import RENDER_KERNEL_OPTIONS, Hit, Ray
from simbench.sync import threadfence

wp.set_module_options(RENDER_KERNEL_OPTIONS)

STACK_SIZE = 96
SHORT_STACK_SIZE = 32
_BOX_SLACK = 1.0 + 4.0 * 1.1920929e-07  # robust slab test: grow t_far by a few ulps (Ize 2013)


@wp.struct
class ChildSlot:
    lower: wp.vec3
    child: wp.int32  # as LBVH.child: an internal index, or ~leaf
    upper: wp.vec3
    unused: wp.int32  # pads the record to 32 bytes: a node's two slots fill an aligned 64-byte block


@wp.struct
class LeafVertices:
    v0: wp.vec3
    v1: wp.vec3
    v2: wp.vec3


@wp.struct
class BVHView:
    """What a kernel needs to traverse one LBVH."""

    child_box: wp.array(dtype=ChildSlot)  # 2 per internal node: slots 2i and 2i + 1
    leaf_triangle: wp.array(dtype=wp.int32)
    leaf_vertices: wp.array(dtype=LeafVertices)
    depth: wp.array(dtype=wp.int32)  # [0]: internal nodes on the longest root-to-leaf path
    num_leaves: int


# --- device functions -----------------------------------------------------------------------------


@wp.func
def intersect_triangle(ray: Ray, v0: wp.vec3, v1: wp.vec3, v2: wp.vec3, t_max: float):
    """Watertight ray-triangle test, both faces. Returns (hit, t, u, v) with t in (0, t_max)."""
    a = v0 - ray.origin
    b = v1 - ray.origin
    c = v2 - ray.origin
    ax = a[ray.kx] - ray.sx * a[ray.kz]
    ay = a[ray.ky] - ray.sy * a[ray.kz]
    bx = b[ray.kx] - ray.sx * b[ray.kz]
    by = b[ray.ky] - ray.sy * b[ray.kz]
    cx = c[ray.kx] - ray.sx * c[ray.kz]
    cy = c[ray.ky] - ray.sy * c[ray.kz]
    e0 = cx * by - cy * bx  # weight of v0
    e1 = ax * cy - ay * cx  # weight of v1
    e2 = bx * ay - by * ax  # weight of v2
    if (e0 < 0.0 or e1 < 0.0 or e2 < 0.0) and (e0 > 0.0 or e1 > 0.0 or e2 > 0.0):
        return False, 0.0, 0.0, 0.0
    det = e0 + e1 + e2
    if det == 0.0:
        return False, 0.0, 0.0, 0.0
    t_scaled = ray.sz * (e0 * a[ray.kz] + e1 * b[ray.kz] + e2 * c[ray.kz])
    inv_det = 1.0 / det
    t = t_scaled * inv_det
    if t <= 0.0 or t >= t_max:
        return False, 0.0, 0.0, 0.0
    return True, t, e1 * inv_det, e2 * inv_det


@wp.func
def _box_entry(ray: Ray, lower: wp.vec3, upper: wp.vec3, t_max: float) -> float:
    """Entry distance of the ray into the box, or t_max when it misses within [0, t_max)."""
    t0 = wp.cw_mul(lower - ray.origin, ray.inv_direction)
    t1 = wp.cw_mul(upper - ray.origin, ray.inv_direction)
    tn = wp.max(wp.max(wp.min(t0[0], t1[0]), wp.min(t0[1], t1[1])), wp.max(wp.min(t0[2], t1[2]), 0.0))
    tf = wp.min(wp.min(wp.max(t0[0], t1[0]), wp.max(t0[1], t1[1])), wp.min(wp.max(t0[2], t1[2]), t_max))
    if tn <= tf * _BOX_SLACK:
        return tn
    return t_max


@wp.func
def _hits_leaf(bvh: BVHView, ray: Ray, leaf: int, t_max: float) -> bool:
    tri = bvh.leaf_vertices[leaf]
    found, _t, _u, _v = intersect_triangle(ray, tri.v0, tri.v1, tri.v2, t_max)
    return found


@wp.func
def _test_leaf(bvh: BVHView, ray: Ray, leaf: int, hit: Hit) -> Hit:
    tri = bvh.leaf_vertices[leaf]
    hit.triangles += 1
    found, t, u, v = intersect_triangle(ray, tri.v0, tri.v1, tri.v2, hit.t)
    if found:
        hit.t = t
        hit.triangle = bvh.leaf_triangle[leaf]
        hit.u = u
        hit.v = v
    return hit


def _closest_hit_with_stack(stack_size: int):
    stack_type = wp.types.vector(length=stack_size, dtype=wp.int32)

    @wp.func
    def traverse(bvh: BVHView, ray: Ray, t_max: float, below: int) -> Hit:
        hit = Hit()
        hit.t = t_max
        hit.triangle = -1
        if bvh.num_leaves == 1:
            return _test_leaf(bvh, ray, 0, hit)
        if bvh.num_leaves == 0:
            return hit
        stack = stack_type()
        depth = int(0)
        node = below
        while node >= 0:
            hit.nodes += 1
            box_left = bvh.child_box[2 * node]
            box_right = bvh.child_box[2 * node + 1]
            left = box_left.child
            right = box_right.child
            tl = _box_entry(ray, box_left.lower, box_left.upper, hit.t)
            tr = _box_entry(ray, box_right.lower, box_right.upper, hit.t)
            if left < 0 and tl < hit.t:
                hit = _test_leaf(bvh, ray, ~left, hit)
                tl = hit.t
            if right < 0 and tr < hit.t:
                hit = _test_leaf(bvh, ray, ~right, hit)
                tr = hit.t
            go_left = tl < hit.t
            go_right = tr < hit.t
            if go_left and go_right:
                if tl <= tr:
                    stack[depth] = right
                    node = left
                else:
                    stack[depth] = left
                    node = right
                depth += 1
            elif go_left:
                node = left
            elif go_right:
                node = right
            elif depth > 0:
                depth -= 1
                node = stack[depth]
            else:
                node = -1
        return hit

    return traverse


_closest_hit_short = _closest_hit_with_stack(SHORT_STACK_SIZE)
_closest_hit_full = _closest_hit_with_stack(STACK_SIZE)


@wp.func
def closest_hit_below(bvh: BVHView, ray: Ray, t_max: float, node: int) -> Hit:
    """Nearest hit with t in (0, t_max) among the triangles under internal node `node` (0: the root):
    nearer child first, leaves tested as soon as they are met. Where no triangle outside that subtree can
    be hit, the same hit as from the root, found in the same order."""
    if bvh.depth[0] <= SHORT_STACK_SIZE:
        return _closest_hit_short(bvh, ray, t_max, node)
    return _closest_hit_full(bvh, ray, t_max, node)


@wp.func
def closest_hit(bvh: BVHView, ray: Ray, t_max: float) -> Hit:
    """Nearest hit with t in (0, t_max): nearer child first, leaves tested as soon as they are met."""
    return closest_hit_below(bvh, ray, t_max, 0)


def _any_hit_with_stack(stack_size: int):
    stack_type = wp.types.vector(length=stack_size, dtype=wp.int32)

    @wp.func
    def traverse(bvh: BVHView, ray: Ray, t_max: float):
        """(whether anything is hit, tree nodes visited, triangles tested)."""
        if bvh.num_leaves == 0:
            return False, 0, 0
        if bvh.num_leaves == 1:
            return _hits_leaf(bvh, ray, 0, t_max), 0, 1
        stack = stack_type()
        depth = int(0)
        node = int(0)
        nodes = int(0)
        tests = int(0)
        while node >= 0:
            nodes += 1
            box_left = bvh.child_box[2 * node]
            box_right = bvh.child_box[2 * node + 1]
            left = box_left.child
            right = box_right.child
            go_left = _box_entry(ray, box_left.lower, box_left.upper, t_max) < t_max
            go_right = _box_entry(ray, box_right.lower, box_right.upper, t_max) < t_max
            if left < 0 and go_left:
                tests += 1
                if _hits_leaf(bvh, ray, ~left, t_max):
                    return True, nodes, tests
                go_left = False
            if right < 0 and go_right:
                tests += 1
                if _hits_leaf(bvh, ray, ~right, t_max):
                    return True, nodes, tests
                go_right = False
            if go_left and go_right:
                stack[depth] = right
                depth += 1
                node = left
            elif go_left:
                node = left
            elif go_right:
                node = right
            elif depth > 0:
                depth -= 1
                node = stack[depth]
            else:
                node = -1
        return False, nodes, tests

    return traverse


_any_hit_short = _any_hit_with_stack(SHORT_STACK_SIZE)
_any_hit_full = _any_hit_with_stack(STACK_SIZE)


@wp.func
def any_hit(bvh: BVHView, ray: Ray, t_max: float):
    """Whether anything is hit with t in (0, t_max) (shadow rays): stops at the first hit. Returns
    (hit, tree nodes visited, triangles tested)."""
    if bvh.depth[0] <= SHORT_STACK_SIZE:
        return _any_hit_short(bvh, ray, t_max)
    return _any_hit_full(bvh, ray, t_max)


@wp.func
def closest_hit_two_lists(static_bvh: BVHView, dynamic_bvh: BVHView, ray: Ray, t_max: float):
    """Static and dynamic lists traversed separately, nearest hit wins. Returns (hit, list) with
    list 0 (static) or 1 (dynamic); hit.triangle indexes that list."""
    hit = closest_hit(static_bvh, ray, t_max)
    dyn = closest_hit(dynamic_bvh, ray, hit.t)
    dyn.nodes += hit.nodes
    dyn.triangles += hit.triangles
    if dyn.triangle >= 0:
        return dyn, 1
    hit.nodes = dyn.nodes
    hit.triangles = dyn.triangles
    return hit, 0


@wp.func
def any_hit_two_lists(static_bvh: BVHView, dynamic_bvh: BVHView, ray: Ray, t_max: float):
    """(hit, nodes, triangles) over both lists, the dynamic one first."""
    found, nodes, tests = any_hit(dynamic_bvh, ray, t_max)
    if found:
        return True, nodes, tests
    found, more_nodes, more_tests = any_hit(static_bvh, ray, t_max)
    return found, nodes + more_nodes, tests + more_tests


@wp.struct
class Beam:
    """Rays whose origins lie in one box and directions in another, each up to t_max (t_max < 0: no
    ray): a bound on where a bundle of rays (a tile's, one bounce) can go."""

    origin_lower: wp.vec3
    origin_upper: wp.vec3
    direction_lower: wp.vec3
    direction_upper: wp.vec3
    t_max: float


BEAM_MARGIN = 1.0e-4  # boxes grown by this x max(1, |coordinate|): a beam's test errs on the side of meeting


@wp.func
def empty_beam() -> Beam:
    beam = Beam()
    beam.origin_lower = wp.vec3(1.0e30)
    beam.origin_upper = wp.vec3(-1.0e30)
    beam.direction_lower = wp.vec3(1.0e30)
    beam.direction_upper = wp.vec3(-1.0e30)
    beam.t_max = -1.0
    return beam


@wp.func
def beam_with(beam: Beam, origin: wp.vec3, direction: wp.vec3, t_max: float) -> Beam:
    """`beam` grown to hold the ray (origin, direction) up to t_max."""
    beam.origin_lower = wp.min(beam.origin_lower, origin)
    beam.origin_upper = wp.max(beam.origin_upper, origin)
    beam.direction_lower = wp.min(beam.direction_lower, direction)
    beam.direction_upper = wp.max(beam.direction_upper, direction)
    beam.t_max = wp.max(beam.t_max, t_max)
    return beam


@wp.func
def _beam_reaches(beam: Beam, lower: wp.vec3, upper: wp.vec3) -> bool:
    """Whether a point o + t d of the beam (o and d in their boxes, 0 <= t <= t_max) may lie in the box:
    per axis the span [o_lo + t d_lo, o_hi + t d_hi] overlaps the box's for t in an interval, and the
    intervals meet (a bound: the three axes' points may come from different rays). The box is grown by
    BEAM_MARGIN."""
    t0 = float(0.0)
    t1 = beam.t_max
    for a in range(3):
        margin = BEAM_MARGIN * wp.max(1.0, wp.max(wp.abs(lower[a]), wp.abs(upper[a])))
        above = upper[a] + margin - beam.origin_lower[a]  # t d_lo <= above
        d = beam.direction_lower[a]
        if d > 0.0:
            t1 = wp.min(t1, above / d)
        elif d < 0.0:
            t0 = wp.max(t0, above / d)
        elif above < 0.0:
            return False
        below = lower[a] - margin - beam.origin_upper[a]  # t d_hi >= below
        d = beam.direction_upper[a]
        if d > 0.0:
            t0 = wp.max(t0, below / d)
        elif d < 0.0:
            t1 = wp.min(t1, below / d)
        elif below > 0.0:
            return False
    return t0 <= t1 * _BOX_SLACK


@wp.func
def _leaf_box_reached(bvh: BVHView, beam: Beam, leaf: int) -> bool:
    tri = bvh.leaf_vertices[leaf]
    return _beam_reaches(beam, wp.min(wp.min(tri.v0, tri.v1), tri.v2), wp.max(wp.max(tri.v0, tri.v1), tri.v2))


def _beam_walk_with_stack(stack_size: int):
    stack_type = wp.types.vector(length=stack_size, dtype=wp.int32)

    @wp.func
    def walk(bvh: BVHView, beam: Beam, max_nodes: int):
        stack = stack_type()
        depth = int(0)
        node = int(0)
        nodes = int(0)
        below = int(0)  # the deepest node reached before the walk branched: what the beam can hit lies under it
        branched = bool(False)
        while node >= 0:
            if nodes == max_nodes:
                return True, nodes, below
            nodes += 1
            if not branched:
                below = node
            box_left = bvh.child_box[2 * node]
            box_right = bvh.child_box[2 * node + 1]
            go_left = _beam_reaches(beam, box_left.lower, box_left.upper)
            go_right = _beam_reaches(beam, box_right.lower, box_right.upper)
            if (go_left and box_left.child < 0) or (go_right and box_right.child < 0):
                return True, nodes, below
            if go_left and go_right:
                branched = True
                stack[depth] = box_right.child
                depth += 1
                node = box_left.child
            elif go_left:
                node = box_left.child
            elif go_right:
                node = box_right.child
            elif depth > 0:
                depth -= 1
                node = stack[depth]
            else:
                node = -1
        return False, nodes, below

    return walk


_beam_walk_short = _beam_walk_with_stack(SHORT_STACK_SIZE)
_beam_walk_full = _beam_walk_with_stack(STACK_SIZE)


@wp.func
def beam_reaches_leaf(bvh: BVHView, beam: Beam, max_nodes: int):
    """Whether the beam may reach a triangle of the tree (its box, as _beam_reaches bounds it): a walk
    that stops at the first leaf reached, or says so after `max_nodes` nodes; the tree nodes it visited;
    and an internal node every triangle the beam's rays can hit lies under (closest_hit_below). False
    means no ray of the beam meets the tree's triangles. The stack is short where the tree is shallow,
    as for closest_hit."""
    if bvh.num_leaves == 0 or beam.t_max < 0.0:
        return False, 0, 0
    if bvh.num_leaves == 1:
        return _leaf_box_reached(bvh, beam, 0), 0, 0
    if bvh.depth[0] <= SHORT_STACK_SIZE:
        return _beam_walk_short(bvh, beam, max_nodes)
    return _beam_walk_full(bvh, beam, max_nodes)


# --- build and refit kernels ----------------------------------------------------------------------


@wp.kernel
def _refit_kernel(
    # Data in:
    points: wp.array(dtype=wp.vec3),
    indices: wp.array(dtype=wp.int32),
    # Model:
    leaf_triangle: wp.array(dtype=wp.int32),
    leaf_slot: wp.array(dtype=wp.int32),
    internal_slot: wp.array(dtype=wp.int32),
    # Data out:
    arrivals: wp.array(dtype=wp.int32),
    child_box: wp.array(dtype=ChildSlot),
    leaf_vertices: wp.array(dtype=LeafVertices),
    root_bounds: wp.array(dtype=wp.vec3),
):
    leaf = wp.tid()
    tri = leaf_triangle[leaf]
    v0, v1, v2 = indexed_triangle(points, indices, tri)
    corners = LeafVertices()
    corners.v0 = v0
    corners.v1 = v1
    corners.v2 = v2
    leaf_vertices[leaf] = corners
    box = ChildSlot()
    box.lower = wp.min(wp.min(v0, v1), v2)
    box.child = ~leaf
    box.upper = wp.max(wp.max(v0, v1), v2)
    slot = leaf_slot[leaf]
    if slot < 0:  # a single-triangle tree: its leaf is the root
        root_bounds[0] = box.lower
        root_bounds[1] = box.upper
        return
    child_box[slot] = box
    while slot >= 0:
        node = slot // 2
        threadfence()  # our box is visible before the sibling's thread can see our arrival
        if wp.atomic_add(arrivals, node, 1) == 0:
            return  # first child here: the sibling's thread finishes this node
        arrivals[node] = 0  # second and last arrival: reset for the next refit, no memset needed
        threadfence()
        left = child_box[2 * node]
        right = child_box[2 * node + 1]
        box.lower = wp.min(left.lower, right.lower)
        box.child = node
        box.upper = wp.max(left.upper, right.upper)
        slot = internal_slot[node]
        if slot >= 0:
            child_box[slot] = box
    root_bounds[0] = box.lower
    root_bounds[1] = box.upper


@wp.kernel
def _depth_kernel(
    # Model:
    leaf_slot: wp.array(dtype=wp.int32),
    internal_slot: wp.array(dtype=wp.int32),
    # Data out:
    depth: wp.array(dtype=wp.int32),
):
    slot = leaf_slot[wp.tid()]
    d = int(0)
    while slot >= 0:
        d += 1
        slot = internal_slot[slot // 2]
    wp.atomic_max(depth, 0, d)


_SAH_THREADS = 1024  # partial sums of the SAH cost's terms, reduced by one block
_SAH_BLOCK = 256


@wp.kernel
def _partial_areas_kernel(
    # Data in:
    child_box: wp.array(dtype=ChildSlot),
    # In:
    traversal_cost: float,
    intersection_cost: float,
    # Data out:
    partial: wp.array(dtype=wp.float32),
):
    """Thread t's sum over child boxes t, t + T, t + 2T, ... (T = _SAH_THREADS) of each one's half-area
    times its cost: C_i for a leaf, C_t for an internal node."""
    t = wp.tid()
    total = float(0.0)
    for slot in range(t, child_box.shape[0], _SAH_THREADS):
        box = child_box[slot]
        total += half_area(box.lower, box.upper) * wp.where(box.child < 0, intersection_cost, traversal_cost)
    partial[t] = total


@wp.kernel
def _sah_cost_kernel(
    # Data in:
    root_bounds: wp.array(dtype=wp.vec3),
    partial: wp.array(dtype=wp.float32),
    # In:
    traversal_cost: float,
    # Data out:
    cost: wp.array(dtype=wp.float32),
):
    """The partial sums reduced by one block (Warp's array_sum allocates scratch, which a conditional
    branch of a captured frame may not), and the root's term."""
    total = wp.tile_reduce(wp.add, wp.tile_load(partial, shape=_SAH_THREADS))[0]
    root = wp.max(half_area(root_bounds[0], root_bounds[1]), 1.0e-30)
    cost[0] = (traversal_cost * root + total) / root  # every thread of the block writes the same cost


BUILDERS = ("karras", "ploc", "hploc")
IN_FRAME_BUILDERS = ("karras", "hploc")  # launches only: a rebuild inside a captured frame


@wp.kernel
def _too_deep_kernel(
    # Data in:
    depth: wp.array(dtype=wp.int32),
    # In:
    stack_size: int,
    # Data out:
    too_deep: wp.array(dtype=wp.int32),
):
    too_deep[0] = wp.where(depth[0] > stack_size, 1, 0)


class LBVH:
    """A Linear BVH over the triangles of a vertex buffer (vec3) and a flat int32 index buffer.

    `builder` makes the hierarchy over the Morton-ordered leaves: "karras" (one launch), "hploc"
    (one launch, PLOC's clustering within the Karras tree: a lower SAH cost; hploc.py) or "ploc"
    (clustering rounds, each reading a count back; ploc.py). Karras and H-PLOC rebuilds are launches
    only, so they can run inside a captured frame. Buffers are allocated once per topology; `refit`
    and `rebuild` reuse them.
    """

    def __init__(self, points: wp.array, indices: wp.array, builder: str = "karras"):
        if indices.dtype != wp.int32 or indices.ndim != 1 or indices.shape[0] % 3:
            raise ValueError("indices must be a flat int32 array, 3 per triangle")
        if builder not in BUILDERS:
            raise ValueError(f"builder must be one of {BUILDERS}, not {builder!r}")
        self.builder = builder
        self.device = points.device
        self.points = points
        self.indices = indices
        n = indices.shape[0] // 3
        self.num_triangles = n
        dev = self.device
        slots = max(2 * (n - 1), 1)
        self._keys = wp.empty(2 * max(n, 1), dtype=wp.uint64, device=dev)
        self._values = wp.empty(2 * max(n, 1), dtype=wp.int32, device=dev)
        self._bounds = wp.empty(6, dtype=wp.float32, device=dev)
        self.child = wp.empty(slots, dtype=wp.int32, device=dev)
        self.child_box = wp.zeros(slots, dtype=ChildSlot, device=dev)
        self.internal_slot = wp.empty(max(n - 1, 1), dtype=wp.int32, device=dev)
        self.leaf_slot = wp.full(max(n, 1), -1, dtype=wp.int32, device=dev)
        self._arrivals = wp.zeros(max(n - 1, 1), dtype=wp.int32, device=dev)
        self.leaf_vertices = wp.empty(max(n, 1), dtype=LeafVertices, device=dev)
        self.root_bounds = wp.zeros(2, dtype=wp.vec3, device=dev)
        self._depth = wp.zeros(1, dtype=wp.int32, device=dev)
        self._partial_areas = wp.zeros(_SAH_THREADS, dtype=wp.float32, device=dev)  # sah_cost_into's
        self.leaf_triangle = self._values[: max(n, 1)]
        self.tree = hierarchy(self.child, self.internal_slot, self.leaf_slot)
        self.view = BVHView()
        self.view.child_box = self.child_box
        self.view.leaf_triangle = self.leaf_triangle
        self.view.leaf_vertices = self.leaf_vertices
        self.view.depth = self._depth
        self.view.num_leaves = n
        self._ploc = PLOCBuffers(n, dev) if builder == "ploc" else None
        self._hploc = hploc_scratch(n, dev) if builder in ("ploc", "hploc") else None
        self._too_deep = wp.zeros(1, dtype=wp.int32, device=dev)
        self.rebuild()

    def rebuild(self) -> None:
        """Full rebuild from the current vertex buffer, in place (new Morton order and hierarchy)."""
        self._rebuild(self.builder)

    def rebuild_in_frame(self) -> None:
        """Full rebuild by launches only (no read-back), so that it can run inside a captured frame,
        even in a conditional branch: PLOC's trees are rebuilt by H-PLOC, the others by their builder."""
        self._rebuild("hploc" if self.builder == "ploc" else self.builder)

    def _rebuild(self, builder: str) -> None:
        n = self.num_triangles
        if n == 0:
            return
        morton_order(self.points, self.indices, n, self._bounds, self._keys, self._values)
        if n == 1:
            self._measure_depth()
        elif builder == "ploc":
            build_ploc_hierarchy(self.points, self.indices, self.leaf_triangle, self._ploc, self.tree)
            self._keep_within_the_stack()
        elif builder == "hploc":
            build_hploc_hierarchy(self.points, self.indices, self._keys, self.leaf_triangle, self._hploc, self.tree)
            self._keep_within_the_stack()
        else:
            self._karras_hierarchy()
        self.refit()

    def _keep_within_the_stack(self) -> None:
        """Clustering has no depth bound: a tree deeper than the traversal stack is replaced by the
        Karras tree (which Karras' bound keeps within it), decided on the device (a conditional
        branch when captured; launched, capture_if reads the flag back)."""
        self._measure_depth()
        wp.launch(_too_deep_kernel, 1, inputs=[self._depth, STACK_SIZE], outputs=[self._too_deep], device=self.device)
        wp.capture_if(self._too_deep, on_true=self._karras_hierarchy)

    def _karras_hierarchy(self) -> None:
        karras_hierarchy(self._keys, self.num_triangles, self.tree)
        self._measure_depth()

    def _measure_depth(self) -> None:
        self._depth.zero_()
        wp.launch(_depth_kernel, self.num_triangles, inputs=[self.leaf_slot, self.internal_slot],
                  outputs=[self._depth], device=self.device)

    def refit(self, points: wp.array | None = None) -> None:
        """Recompute every box from `points` (same topology; default: the current buffer), in place."""
        if points is not None:
            if points.shape != self.points.shape or points.device != self.device:
                raise ValueError("refit needs a vertex buffer of the same size on the same device")
            self.points = points
        n = self.num_triangles
        if n == 0:
            return
        wp.launch(
            _refit_kernel, n,
            inputs=[self.points, self.indices, self.leaf_triangle, self.leaf_slot, self.internal_slot, self._arrivals],
            outputs=[self.child_box, self.leaf_vertices, self.root_bounds],
            device=self.device,
        )

    def sah_cost_into(self, cost: wp.array, traversal_cost: float = 1.0, intersection_cost: float = 1.0) -> None:
        """cost[0] = sah_cost(), on the device: per-box terms, a reduction, the root's term (launches
        only, no read-back: inside the frame loop, even in a conditional branch of a captured frame)."""
        if self.num_triangles <= 1:
            cost.fill_(intersection_cost * self.num_triangles)
            return
        wp.launch(_partial_areas_kernel, _SAH_THREADS, inputs=[self.child_box, traversal_cost, intersection_cost],
                  outputs=[self._partial_areas], device=self.device)
        wp.launch_tiled(_sah_cost_kernel, dim=[1], inputs=[self.root_bounds, self._partial_areas, traversal_cost],
                        outputs=[cost], block_dim=_SAH_BLOCK, device=self.device)

    # --- host-side tools (tests, tables, diagnostics); not for the frame loop ---------------------

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.root_bounds.numpy()
        return lo, hi

    def sah_cost(self, traversal_cost: float = 1.0, intersection_cost: float = 1.0) -> float:
        """Surface-area-heuristic cost of the tree: (C_t * sum of internal node areas + C_i * sum of
        leaf areas) / root area. Grows as refit stretches boxes; compare with a fresh rebuild()."""
        n = self.num_triangles
        if n <= 1:
            return intersection_cost * float(n)
        lo, hi = self.child_lower_upper()
        ext = np.maximum(hi - lo, 0.0)
        area = ext[:, 0] * ext[:, 1] + ext[:, 1] * ext[:, 2] + ext[:, 2] * ext[:, 0]
        is_leaf = self.child.numpy() < 0
        root_lo, root_hi = self.bounds()
        e = np.maximum(root_hi - root_lo, 0.0)
        root_area = max(float(e[0] * e[1] + e[1] * e[2] + e[2] * e[0]), 1e-30)
        internal_area = root_area + area[~is_leaf].sum()
        return float((traversal_cost * internal_area + intersection_cost * area[is_leaf].sum()) / root_area)

    def child_lower_upper(self) -> tuple[np.ndarray, np.ndarray]:
        """Every slot's box, as (lower, upper) arrays of shape (slots, 3)."""
        boxes = self.child_box.numpy()
        return np.asarray(boxes["lower"]), np.asarray(boxes["upper"])

    def depth(self) -> int:
        """Internal nodes on the longest root-to-leaf path (at most STACK_SIZE by construction)."""
        return int(self._depth.numpy()[0])
