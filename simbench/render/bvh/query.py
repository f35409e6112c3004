"""Ray queries of LBVHs from the host, for tools, tests and benchmarks: numpy rays in, numpy hits out
(`intersect`, `occluded`, `TwoListBVH` for a two-list scene), and `closest_hits` on device arrays."""

from __future__ import annotations

import numpy as np
import warp as wp

from simbench.render.bvh.lbvh import LBVH, BVHView, any_hit, any_hit_two_lists, closest_hit, closest_hit_two_lists
from simbench.render.frame.types import Hit, make_ray

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


def intersect(bvh: LBVH, origins: np.ndarray, directions: np.ndarray, max_t: float | np.ndarray = np.inf):
    """Closest hits of rays given as numpy (R, 3) arrays: numpy (t, triangle, u, v); t = inf and
    triangle = -1 on a miss."""
    return _intersect_host(_closest_kernel, [bvh.view], bvh.device, origins, directions, max_t)


def occluded(bvh: LBVH, origins: np.ndarray, directions: np.ndarray, max_t: float | np.ndarray) -> np.ndarray:
    """Whether each ray hits anything with t in (0, max_t)."""
    return _occluded_host(_any_kernel, [bvh.view], bvh.device, origins, directions, max_t)


def closest_hits(view: BVHView, origins: wp.array, directions: wp.array, max_t: wp.array, hits: wp.array) -> None:
    """hits[i]: the closest hit of ray i with t in (0, max_t[i]), on the device (no read-back)."""
    wp.launch(_closest_kernel, origins.shape[0], inputs=[view, origins, directions, max_t], outputs=[hits],
              device=origins.device)


class TwoListBVH:
    """The renderer's scene structure: a static LBVH built once and a dynamic LBVH refit per frame."""

    def __init__(self, static: LBVH, dynamic: LBVH):
        if static.device != dynamic.device:
            raise ValueError("both lists must live on one device")
        self.static = static
        self.dynamic = dynamic
        self.device = static.device

    def intersect(self, origins: np.ndarray, directions: np.ndarray, max_t: float | np.ndarray = np.inf):
        """Like `intersect`; a triangle index is the static list's, or num_static + the dynamic one's."""
        return _intersect_host(_closest_two_kernel, [self.static.view, self.dynamic.view, self.static.num_triangles],
                               self.device, origins, directions, max_t)

    def occluded(self, origins: np.ndarray, directions: np.ndarray, max_t: float | np.ndarray) -> np.ndarray:
        return _occluded_host(_any_two_kernel, [self.static.view, self.dynamic.view], self.device,
                              origins, directions, max_t)


@wp.kernel
def _closest_kernel(
    # Data in:
    bvh: BVHView,
    # In:
    origins: wp.array(dtype=wp.vec3),
    directions: wp.array(dtype=wp.vec3),
    max_t: wp.array(dtype=wp.float32),
    # Out:
    hits: wp.array(dtype=Hit),
):
    i = wp.tid()
    hits[i] = closest_hit(bvh, make_ray(origins[i], directions[i]), max_t[i])


@wp.kernel
def _closest_two_kernel(
    # Data in:
    static_bvh: BVHView,
    dynamic_bvh: BVHView,
    num_static: int,
    # In:
    origins: wp.array(dtype=wp.vec3),
    directions: wp.array(dtype=wp.vec3),
    max_t: wp.array(dtype=wp.float32),
    # Out:
    hits: wp.array(dtype=Hit),
):
    i = wp.tid()
    hit, which = closest_hit_two_lists(static_bvh, dynamic_bvh, make_ray(origins[i], directions[i]), max_t[i])
    if which == 1:
        hit.triangle = hit.triangle + num_static
    hits[i] = hit


@wp.kernel
def _any_kernel(
    # Data in:
    bvh: BVHView,
    # In:
    origins: wp.array(dtype=wp.vec3),
    directions: wp.array(dtype=wp.vec3),
    max_t: wp.array(dtype=wp.float32),
    # Out:
    occluded: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    found, _nodes, _tests = any_hit(bvh, make_ray(origins[i], directions[i]), max_t[i])
    occluded[i] = wp.where(found, 1, 0)


@wp.kernel
def _any_two_kernel(
    # Data in:
    static_bvh: BVHView,
    dynamic_bvh: BVHView,
    # In:
    origins: wp.array(dtype=wp.vec3),
    directions: wp.array(dtype=wp.vec3),
    max_t: wp.array(dtype=wp.float32),
    # Out:
    occluded: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    ray = make_ray(origins[i], directions[i])
    found, _nodes, _tests = any_hit_two_lists(static_bvh, dynamic_bvh, ray, max_t[i])
    occluded[i] = wp.where(found, 1, 0)


def _ray_arrays(device, origins, directions, max_t):
    origins = np.ascontiguousarray(origins, np.float32).reshape(-1, 3)
    directions = np.ascontiguousarray(directions, np.float32).reshape(-1, 3)
    t = np.broadcast_to(np.asarray(max_t, np.float32), (len(origins),))
    t = np.where(np.isinf(t), np.float32(3.0e38), t).astype(np.float32)
    return (wp.array(origins, dtype=wp.vec3, device=device), wp.array(directions, dtype=wp.vec3, device=device),
            wp.array(t, dtype=wp.float32, device=device))


def _intersect_host(kernel, leading, device, origins, directions, max_t):
    o, d, t = _ray_arrays(device, origins, directions, max_t)
    hits = wp.empty(len(o), dtype=Hit, device=device)
    wp.launch(kernel, len(o), inputs=[*leading, o, d, t], outputs=[hits], device=device)
    h = hits.numpy()
    tri = h["triangle"].astype(np.int64)
    return (np.where(tri >= 0, h["t"], np.inf), tri, np.where(tri >= 0, h["u"], 0.0), np.where(tri >= 0, h["v"], 0.0))


def _occluded_host(kernel, leading, device, origins, directions, max_t):
    o, d, t = _ray_arrays(device, origins, directions, max_t)
    out = wp.empty(len(o), dtype=wp.int32, device=device)
    wp.launch(kernel, len(o), inputs=[*leading, o, d, t], outputs=[out], device=device)
    return out.numpy().astype(bool)
