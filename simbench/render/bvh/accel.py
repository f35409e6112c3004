"""The ray tracer's acceleration structures, three ways, behind one device interface.

- `simbench` (the paper's method): our LBVH of the static list built once, our LBVH of the dynamic
  list refit every frame; traversed separately, nearest hit wins. Both are built once, so by default
  by PLOC clustering (ploc.py), whose trees cost about half as much (SAH) as Karras' on these scenes
  (`render.bvh.builder`).
- `rebuild`: our LBVH over one list of the whole scene, rebuilt every frame (what the paper avoids),
  by Karras' build (build.py): H-PLOC's trees cost less to trace, but its build costs a GPU more
  than the tracing it saves (docs/lbvh.md).
- `wp.Mesh`: NVIDIA Warp's own BVH for each list (the dynamic one refit every frame): the peer, with
  Warp's default builder; `wp.Mesh:lbvh`, `wp.Mesh:sah`, `wp.Mesh:cubql` name the builder
  (`bvh_constructor`). Warp builds lbvh and cuBQL trees on CUDA devices only.

Kernels call `scene_closest_hit` / `scene_any_hit` with the `Geometry` struct; triangle ids they
return are global: static ids first, then num_static + dynamic id.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import warp as wp

from simbench.errors import InputError
from simbench.render.bvh.lbvh import LBVH, BVHView, any_hit_two_lists, closest_hit_two_lists
from simbench.render.bvh.triangles import SceneTriangles, scene_triangles, triangle_material, triangle_vertices
from simbench.render.frame.types import RENDER_KERNEL_OPTIONS, Hit, Ray, RayWork
from simbench.scene import RenderScene

wp.set_module_options(RENDER_KERNEL_OPTIONS)

WP_MESH_BUILDERS = {"wp.Mesh": None, "wp.Mesh:lbvh": "lbvh", "wp.Mesh:sah": "sah", "wp.Mesh:cubql": "cubql"}
IMPLEMENTATIONS = ("simbench", "rebuild", *WP_MESH_BUILDERS)
CUDA_ONLY_BUILDERS = ("lbvh", "cubql")  # on the CPU Warp would build another tree under the same name


def check_implementation(implementation: str, device: wp.Device) -> None:
    """One line (InputError) for an implementation that does not exist or that `device` cannot build."""
    if implementation not in IMPLEMENTATIONS:
        raise InputError("--implementations", implementation,
                         f"unknown implementation (expected some of: {', '.join(IMPLEMENTATIONS)})")
    builder = WP_MESH_BUILDERS.get(implementation)
    if builder in CUDA_ONLY_BUILDERS and not device.is_cuda:
        raise InputError("--implementations", implementation,
                         f"Warp builds {builder} trees on CUDA devices only, not on {device.alias}")
_LBVH = 0
_WP_MESH = 1


@wp.struct
class Geometry:
    """The two lists as the ray tracer sees them, plus per-triangle material ids."""

    backend: int
    static_bvh: BVHView
    dynamic_bvh: BVHView
    static_mesh: wp.uint64  # wp.Mesh ids (backend wp.Mesh); 0: empty list
    dynamic_mesh: wp.uint64
    triangles: SceneTriangles
    bounds: wp.array(dtype=wp.vec3)  # [lo, hi]: a box round every vertex of this frame (SSR stops rays there)


@wp.func
def _mesh_hit(mesh: wp.uint64, ray: Ray, t_max: float, offset: int, hit: Hit) -> Hit:
    if mesh != wp.uint64(0):
        q = wp.mesh_query_ray(mesh, ray.origin, ray.direction, t_max)
        if q.result and q.t > 0.0 and q.t < hit.t:
            hit.t = q.t
            hit.triangle = q.face + offset
            hit.u = q.u
            hit.v = q.v
    return hit


@wp.func
def scene_closest_hit(geometry: Geometry, ray: Ray, t_max: float) -> Hit:
    """Nearest hit over both lists; hit.triangle is a global triangle id (-1: none)."""
    if geometry.backend == _WP_MESH:
        hit = Hit()
        hit.t = t_max
        hit.triangle = -1
        hit = _mesh_hit(geometry.static_mesh, ray, t_max, 0, hit)
        return _mesh_hit(geometry.dynamic_mesh, ray, hit.t, geometry.triangles.num_static, hit)
    hit, which = closest_hit_two_lists(geometry.static_bvh, geometry.dynamic_bvh, ray, t_max)
    if which == 1:
        hit.triangle = hit.triangle + geometry.triangles.num_static
    return hit


@wp.func
def scene_any_hit(geometry: Geometry, ray: Ray, t_max: float):
    """Whether the ray hits anything with t in (0, t_max), and its work (types.RayWork: one ray, the
    nodes and triangles our trees visited; wp.Mesh does not say)."""
    if geometry.backend == _WP_MESH:
        if geometry.dynamic_mesh != wp.uint64(0) and wp.mesh_query_ray_anyhit(
            geometry.dynamic_mesh, ray.origin, ray.direction, t_max
        ):
            return True, RayWork(1, 0, 0)
        if geometry.static_mesh != wp.uint64(0):
            found = wp.mesh_query_ray_anyhit(geometry.static_mesh, ray.origin, ray.direction, t_max)
            return found, RayWork(1, 0, 0)
        return False, RayWork(1, 0, 0)
    found, nodes, tests = any_hit_two_lists(geometry.static_bvh, geometry.dynamic_bvh, ray, t_max)
    return found, RayWork(1, nodes, tests)


@wp.func
def scene_triangle(geometry: Geometry, tri: int):
    """Vertices and material of global triangle `tri`."""
    v0, v1, v2 = triangle_vertices(geometry.triangles, tri)
    return v0, v1, v2, triangle_material(geometry.triangles, tri)


@wp.kernel
def _rebuild_flag_kernel(
    # Data in:
    cost: wp.array(dtype=wp.float32),
    # In:
    bound: float,
    # Data out:
    flag: wp.array(dtype=wp.int32),
    rebuilds: wp.array(dtype=wp.int32),
):
    """flag = the tree's cost (cost[0]) over its cost when built (cost[1]) passes `bound`; counted."""
    rebuild = wp.where(cost[0] > bound * cost[1], 1, 0)
    flag[0] = rebuild
    rebuilds[0] = rebuilds[0] + rebuild


@wp.kernel
def _rebuilt_cost_kernel(
    # Data out:
    cost: wp.array(dtype=wp.float32),
):
    cost[1] = cost[0]  # the fresh tree's cost is the new reference


@wp.kernel
def _union_indices_kernel(
    # Data in:
    src: wp.array(dtype=wp.int32),
    # In:
    vertex_offset: int,
    index_offset: int,
    # Data out:
    dst: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    dst[index_offset + i] = src[i] + vertex_offset


_MERGE_BLOCK = 256  # threads of the block that merges the partial boxes
_BOUNDS_THREADS = 1024


@wp.kernel
def _partial_bounds_kernel(
    # Data in:
    points: wp.array(dtype=wp.vec3),
    # Data out:
    partial: wp.array2d(dtype=wp.vec3),
):
    """Thread t's box over points t, t + T, t + 2T, ... (T = _BOUNDS_THREADS)."""
    t = wp.tid()
    lo = wp.vec3(wp.inf)
    hi = wp.vec3(-wp.inf)
    for i in range(t, points.shape[0], _BOUNDS_THREADS):
        lo = wp.min(lo, points[i])
        hi = wp.max(hi, points[i])
    partial[0, t] = lo
    partial[1, t] = hi


@wp.kernel
def _merge_bounds_kernel(
    # Data in:
    start: wp.array(dtype=wp.vec3),
    partial: wp.array2d(dtype=wp.vec3),
    # Data out:
    bounds: wp.array(dtype=wp.vec3),
):
    """`start`'s box grown by every partial box (one block reduces them together, not one thread
    reading them all), then by a margin that keeps surface points (and the rays offset from them)
    inside it despite rounding."""
    lo = wp.min(start[0], wp.tile_reduce(wp.min, wp.tile_load(partial[0], shape=_BOUNDS_THREADS))[0])
    hi = wp.max(start[1], wp.tile_reduce(wp.max, wp.tile_load(partial[1], shape=_BOUNDS_THREADS))[0])
    if lo[0] <= hi[0]:  # not empty
        extent = wp.max(wp.max(wp.abs(lo[0]), wp.abs(lo[1])), wp.abs(lo[2]))
        extent = wp.max(wp.max(extent, wp.abs(hi[0])), wp.max(wp.abs(hi[1]), wp.abs(hi[2])))
        margin = wp.vec3(1.0e-3 * wp.max(1.0, extent))
        lo -= margin
        hi += margin
    bounds[0] = lo  # every thread of the block writes the same box
    bounds[1] = hi


def grow_bounds(start: wp.array, points: wp.array, partial: wp.array, bounds: wp.array) -> None:
    """bounds = the box `start` ([lo, hi]) grown to hold every point (and a rounding margin); two
    launches, no atomics, no read-back."""
    wp.launch(_partial_bounds_kernel, _BOUNDS_THREADS, inputs=[points], outputs=[partial], device=points.device)
    wp.launch_tiled(_merge_bounds_kernel, dim=[1], inputs=[start, partial], outputs=[bounds], block_dim=_MERGE_BLOCK,
                    device=points.device)


class SceneBounds:
    """The box round every vertex of the frame (Geometry.bounds): the static list's, built once, grown
    by the dynamic list's vertices each frame."""

    def __init__(self, scene: RenderScene, bounds: wp.array):
        dev = scene.device
        self.points = scene.dynamic.points
        self.bounds = bounds
        self._partial = wp.zeros((2, _BOUNDS_THREADS), dtype=wp.vec3, device=dev)
        # once, like the static list's BVH; each frame's box grows from it (so its sides get the margin twice)
        empty_box = wp.array([[np.inf] * 3, [-np.inf] * 3], dtype=wp.vec3, device=dev)
        self._static = wp.zeros(2, dtype=wp.vec3, device=dev)
        grow_bounds(empty_box, scene.static.points, self._partial, self._static)
        self.update()

    def update(self) -> None:
        grow_bounds(self._static, self.points, self._partial, self.bounds)


class AccelerationStructure(Protocol):
    """What the passes trace against (`geometry`) and the per-frame update that keeps it true to the
    dynamic list's current vertices; `update` allocates nothing and never waits for the device, nor does
    `measure_cost`, which brings `dynamic_cost` up to date for the frame's figures."""

    implementation: str  # its name in IMPLEMENTATIONS
    geometry: Geometry
    measures_cost: bool  # whether dynamic_cost is the refit tree's (else [1, 1])
    dynamic_cost: wp.array  # float32 [now, when built]: how far refitting has stretched the dynamic tree
    rebuilds: wp.array  # int32 [rebuilds of the dynamic tree so far]

    def update(self) -> None: ...

    def measure_cost(self) -> None: ...


def _geometry(scene: RenderScene) -> Geometry:
    g = Geometry()
    g.triangles = scene_triangles(scene.static, scene.dynamic)
    g.static_mesh = wp.uint64(0)
    g.dynamic_mesh = wp.uint64(0)
    g.bounds = wp.zeros(2, dtype=wp.vec3, device=scene.device)
    return g


def _empty_tree(device: wp.Device) -> LBVH:
    return LBVH(wp.zeros(0, dtype=wp.vec3, device=device), wp.zeros(0, dtype=wp.int32, device=device))


class TwoTreesRefit:
    """`simbench`, the paper's method: our LBVH of each list, the static one built once, the dynamic one
    refit every frame (rebuilt when its SAH cost passes `render.bvh.rebuild_when_cost_grows` times its
    cost when built: the device decides, no host round-trip)."""

    implementation = "simbench"

    def __init__(self, scene: RenderScene):
        dev = self.device = scene.device
        s, d = scene.static, scene.dynamic
        self.dynamic = d
        g = self.geometry = _geometry(scene)
        self._bounds = SceneBounds(scene, g.bounds)
        self.dynamic_cost = wp.ones(2, dtype=wp.float32, device=dev)  # [now, when built]
        self.rebuilds = wp.zeros(1, dtype=wp.int32, device=dev)
        self.rebuild_bound = scene.config.bvh.rebuild_when_cost_grows
        self._rebuilds = self.rebuild_bound > 0.0 and d.num_triangles > 1  # in the frame, when its cost grows
        self._rebuild_flag = wp.zeros(1, dtype=wp.int32, device=dev)
        builder = scene.config.bvh.builder
        self.static_bvh = LBVH(s.points, s.indices, builder=builder)
        self.dynamic_bvh = LBVH(d.points, d.indices, builder=builder)  # then refit
        self.measures_cost = d.num_triangles > 0
        self._empty = _empty_tree(dev)
        g.backend, g.static_bvh, g.dynamic_bvh = _LBVH, self.static_bvh.view, self.dynamic_bvh.view
        self.dynamic_bvh.sah_cost_into(self.dynamic_cost[1:])
        wp.copy(self.dynamic_cost, self.dynamic_cost, dest_offset=0, src_offset=1, count=1)

    def _rebuild_dynamic(self) -> None:
        """In the frame, on the device's word (a conditional branch when captured): a fresh tree, whose
        cost becomes the reference."""
        self.dynamic_bvh.rebuild_in_frame()
        self.dynamic_bvh.sah_cost_into(self.dynamic_cost)
        wp.launch(_rebuilt_cost_kernel, 1, outputs=[self.dynamic_cost], device=self.device)

    def update(self) -> None:
        """The scene's box and the refit tree; where it may be rebuilt, also its SAH cost (`dynamic_cost`),
        which decides that."""
        self._bounds.update()
        self.dynamic_bvh.refit(self.dynamic.points)
        if self._rebuilds:
            self.dynamic_bvh.sah_cost_into(self.dynamic_cost)
            wp.launch(_rebuild_flag_kernel, 1, inputs=[self.dynamic_cost, self.rebuild_bound],
                      outputs=[self._rebuild_flag, self.rebuilds], device=self.device)
            # captured: a conditional node; launched as is, capture_if reads the flag (a sync per
            # frame, only with the key set)
            wp.capture_if(self._rebuild_flag, on_true=self._rebuild_dynamic)

    def measure_cost(self) -> None:
        """`dynamic_cost` brought up to the last frame's tree, for its figures (launches only, outside the
        frame: no pass needs it); a frame that may rebuild measured it itself."""
        if not self._rebuilds:
            self.dynamic_bvh.sah_cost_into(self.dynamic_cost)


class OneTreeRebuilt:
    """`rebuild`: our LBVH over one list of the whole scene, rebuilt every frame by Karras (what the
    paper avoids); its ids are already global, so it takes the static slot and the dynamic one is empty."""

    implementation = "rebuild"
    measures_cost = False

    def __init__(self, scene: RenderScene):
        dev = self.device = scene.device
        s, d = scene.static, scene.dynamic
        self.scene = scene
        g = self.geometry = _geometry(scene)
        self._bounds = SceneBounds(scene, g.bounds)
        self.dynamic_cost = wp.ones(2, dtype=wp.float32, device=dev)
        self.rebuilds = wp.zeros(1, dtype=wp.int32, device=dev)
        self.union_points = wp.zeros(s.num_vertices + d.num_vertices, dtype=wp.vec3, device=dev)
        union_indices = wp.zeros(s.indices.shape[0] + d.indices.shape[0], dtype=wp.int32, device=dev)
        wp.copy(self.union_points, s.points, count=s.num_vertices)
        wp.launch(_union_indices_kernel, s.indices.shape[0], inputs=[s.indices, 0, 0], outputs=[union_indices],
                  device=dev)
        wp.launch(_union_indices_kernel, d.indices.shape[0], inputs=[d.indices, s.num_vertices, s.indices.shape[0]],
                  outputs=[union_indices], device=dev)
        self._copy_dynamic()
        self.union_bvh = LBVH(self.union_points, union_indices, builder="karras")
        self._empty = _empty_tree(dev)
        g.backend, g.static_bvh, g.dynamic_bvh = _LBVH, self.union_bvh.view, self._empty.view

    def _copy_dynamic(self) -> None:
        d = self.scene.dynamic
        if d.num_vertices:
            wp.copy(self.union_points, d.points, dest_offset=self.scene.static.num_vertices, count=d.num_vertices)

    def update(self) -> None:
        self._bounds.update()
        self._copy_dynamic()
        self.union_bvh.rebuild_in_frame()

    def measure_cost(self) -> None:
        pass  # rebuilt every frame: nothing stretches


class WarpMeshes:
    """`wp.Mesh` and `wp.Mesh:BUILDER`: NVIDIA Warp's own BVH for each list, the dynamic one refit
    every frame: the peer, with Warp's default builder or the one named (`bvh_constructor`)."""

    measures_cost = False

    def __init__(self, scene: RenderScene, implementation: str):
        dev = scene.device
        s, d = scene.static, scene.dynamic
        self.implementation = implementation
        g = self.geometry = _geometry(scene)
        self._bounds = SceneBounds(scene, g.bounds)
        self.dynamic_cost = wp.ones(2, dtype=wp.float32, device=dev)
        self.rebuilds = wp.zeros(1, dtype=wp.int32, device=dev)
        self._empty = _empty_tree(dev)
        g.backend, g.static_bvh, g.dynamic_bvh = _WP_MESH, self._empty.view, self._empty.view
        builder = WP_MESH_BUILDERS[implementation]
        self.static_mesh = (wp.Mesh(points=s.points, indices=s.indices, bvh_constructor=builder)
                            if s.num_triangles else None)
        self.dynamic_mesh = (wp.Mesh(points=d.points, indices=d.indices, bvh_constructor=builder)
                             if d.num_triangles else None)
        g.static_mesh = wp.uint64(self.static_mesh.id if self.static_mesh else 0)
        g.dynamic_mesh = wp.uint64(self.dynamic_mesh.id if self.dynamic_mesh else 0)

    def update(self) -> None:
        self._bounds.update()
        if self.dynamic_mesh is not None:
            self.dynamic_mesh.refit()

    def measure_cost(self) -> None:
        pass  # wp.Mesh does not say


def make_accel(scene: RenderScene, implementation: str = "simbench") -> AccelerationStructure:
    """The acceleration structure `implementation` names (IMPLEMENTATIONS), built for the scene."""
    check_implementation(implementation, scene.device)
    if implementation == TwoTreesRefit.implementation:
        return TwoTreesRefit(scene)
    if implementation == OneTreeRebuilt.implementation:
        return OneTreeRebuilt(scene)
    return WarpMeshes(scene, implementation)


class RefitPass:
    """The frame's first pass: the structure brought up to this frame's dynamic vertices."""

    name = "refit"

    def __init__(self, accel: AccelerationStructure):
        self.accel = accel

    def run(self, mode: str) -> None:
        self.accel.update()
