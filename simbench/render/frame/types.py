"""The renderer's shared vocabulary: the camera's rays and screen, rays and hits, reflection, and the
status codes SSR gives each pixel. Every pass imports these from here."""

from __future__ import annotations

import numpy as np
import warp as wp

from simbench.scene import Camera

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

# The options of every module whose kernels compute what another kernel must reproduce bit for bit (a
# kept answer and the frame's own, a frame and the forced fallback's): nothing is differentiated, and a
# multiply and an add are never fused, since a GPU compiler fuses them differently in different kernels
# (Warp's CPU build does not fuse them).
RENDER_KERNEL_OPTIONS = {"enable_backward": False, "fuse_fp": False}

RAY_OFFSET = 1e-4  # secondary rays start this far (times max(1, |p|)) off their surface

# What a frame renders: the hybrid (SSR, then rays where it failed), SSR alone (its failures show the
# background), or every reflective pixel by the ray tracer (SSR's march skipped).
HYBRID = "hybrid"
SSR_ONLY = "ssr_only"
FORCED_FALLBACK = "forced_fallback"

# --- the camera --------------------------------------------------------------------------------------


@wp.struct
class PinholeView:
    """Camera rays for pixel centres (x, y) = (i + 0.5, j + 0.5): d = d0 + x dx + y dy."""

    eye: wp.vec3
    forward: wp.vec3
    right: wp.vec3  # scaled: tan(fov/2) * aspect
    up: wp.vec3  # scaled: tan(fov/2)
    d0: wp.vec3
    dx: wp.vec3
    dy: wp.vec3
    width: int
    height: int


def pinhole_view(camera: Camera, width: int, height: int) -> PinholeView:
    right, up, forward = camera.basis()
    tan_half = np.tan(np.radians(camera.fov_deg) / 2)
    r = right * tan_half * width / height
    u = up * tan_half
    view = PinholeView()
    view.eye = wp.vec3(*camera.position)
    view.forward = wp.vec3(*forward)
    view.right = wp.vec3(*r)
    view.up = wp.vec3(*u)
    view.d0 = wp.vec3(*(forward - r + u))
    view.dx = wp.vec3(*(2 * r / width))
    view.dy = wp.vec3(*(-2 * u / height))
    view.width = width
    view.height = height
    return view


@wp.func
def pixel_ray_direction(view: PinholeView, x: float, y: float) -> wp.vec3:
    """Unnormalised direction through (x, y), with unit component along the view axis."""
    return view.d0 + x * view.dx + y * view.dy


@wp.func
def pixel_direction(view: PinholeView, pixel: int) -> wp.vec3:
    """Unnormalised direction through the centre of row-major pixel index `pixel`."""
    return pixel_ray_direction(view, float(pixel % view.width) + 0.5, float(pixel // view.width) + 0.5)


@wp.func
def screen_point(view: PinholeView, a: wp.vec3, z: float) -> wp.vec2:
    """Screen position (pixels) of the eye-relative point a at view depth z > 0."""
    return wp.vec2((wp.dot(a, view.right) / (z * wp.length_sq(view.right)) + 1.0) * 0.5 * float(view.width),
                   (1.0 - wp.dot(a, view.up) / (z * wp.length_sq(view.up))) * 0.5 * float(view.height))


# --- threads' shares of a range -------------------------------------------------------------------------


def threads_take_blocks(device: wp.Device) -> bool:
    """Whether a fixed grid of threads should each take a block of consecutive elements (the CPU, whose
    threads run one after another: a strided share would read every cache line once per thread) rather
    than stride over them (a GPU, where neighbouring threads then read neighbouring elements)."""
    return not device.is_cuda


@wp.func
def thread_share(t: int, n: int, threads: int, blocks: int) -> wp.vec3i:
    """Thread t's share of range(n) as (start, stop, step): t, t + threads, ... or, where `blocks`
    (threads_take_blocks), a block of consecutive elements."""
    if blocks != 0:
        size = (n + threads - 1) // threads
        return wp.vec3i(wp.min(t * size, n), wp.min(t * size + size, n), 1)
    return wp.vec3i(t, n, threads)


# --- rays and hits ------------------------------------------------------------------------------------


@wp.struct
class Hit:
    t: float
    triangle: int  # -1: no hit
    u: float  # hit point = (1 - u - v) v0 + u v1 + v v2
    v: float
    nodes: int  # the work of finding it: tree nodes visited (our trees; 0 for wp.Mesh's)...
    triangles: int  # ...and ray-triangle tests


# A traced ray's work, summed over rays: (rays, tree nodes visited, ray-triangle tests)
RayWork = wp.types.vector(length=3, dtype=wp.int32)
# A reflection path's: its closest-hit rays' RayWork, then its shadow rays', then its hits whose direct
# light was kept (buffers.kept_hit_light_holds) rather than shaded
PathWork = wp.types.vector(length=7, dtype=wp.int32)


@wp.struct
class Ray:
    """A ray with what the watertight test (Woop, Benthin, Wald 2013) precomputes per ray."""

    origin: wp.vec3
    direction: wp.vec3
    inv_direction: wp.vec3
    kx: int
    ky: int
    kz: int
    sx: float
    sy: float
    sz: float


@wp.func
def _safe_inverse(d: float):
    if wp.abs(d) < 1.0e-30:
        return wp.where(d < 0.0, -1.0e30, 1.0e30)
    return 1.0 / d


@wp.func
def make_ray(origin: wp.vec3, direction: wp.vec3) -> Ray:
    r = Ray()
    r.origin = origin
    r.direction = direction
    r.inv_direction = wp.vec3(_safe_inverse(direction[0]), _safe_inverse(direction[1]), _safe_inverse(direction[2]))
    ax, ay, az = wp.abs(direction[0]), wp.abs(direction[1]), wp.abs(direction[2])
    kz = 0
    if ay > ax and ay >= az:
        kz = 1
    elif az > ax and az > ay:
        kz = 2
    kx = (kz + 1) % 3
    ky = (kx + 1) % 3
    if direction[kz] < 0.0:  # keep the winding of the projected triangle
        swap = kx
        kx = ky
        ky = swap
    r.kx = kx
    r.ky = ky
    r.kz = kz
    r.sx = direction[kx] / direction[kz]
    r.sy = direction[ky] / direction[kz]
    r.sz = 1.0 / direction[kz]
    return r


@wp.func
def offset_ray_origin(p: wp.vec3, geometric_normal: wp.vec3, direction: wp.vec3) -> wp.vec3:
    """Move a surface point off its surface, to the side `direction` leaves towards (module policy)."""
    scale = RAY_OFFSET * wp.max(1.0, wp.max(wp.abs(p[0]), wp.max(wp.abs(p[1]), wp.abs(p[2]))))
    n = wp.normalize(geometric_normal)
    if wp.dot(n, direction) < 0.0:
        n = -n
    return p + n * scale


@wp.func
def reflect(d: wp.vec3, n: wp.vec3) -> wp.vec3:
    return d - 2.0 * wp.dot(d, n) * n


@wp.func
def mirror_direction(d: wp.vec3, shading: wp.vec3, geometric: wp.vec3) -> wp.vec3:
    """d reflected about the shading normal; about the geometric one where that would go into the
    surface (near a smooth silhouette the two differ most)."""
    r = reflect(d, shading)
    if wp.dot(r, geometric) <= 0.0:
        return reflect(d, geometric)
    return r


# --- SSR's status of a pixel ---------------------------------------------------------------------------

NOT_REFLECTIVE = 0
SSR_HIT = 1
OFFSCREEN = 2
BEHIND = 3
BACKFACE = 4
STEPS = 5
DISTANCE = 6
INVALID = 7
REFLECTIVE = 8
FORCED = 9
SSR_SKY = 10  # resolved: the ray left the scene's box in front of the depth buffer, so it sees the background
STATIC_KEPT = 11  # not marched: a static surface whose reflected ray's first static hit is kept (reuse_static)
NUM_STATUSES = 12
STATUS_NAMES = {OFFSCREEN: "offscreen", BEHIND: "behind", BACKFACE: "backface", STEPS: "steps",
                DISTANCE: "distance", INVALID: "invalid", REFLECTIVE: "reflective", FORCED: "forced",
                STATIC_KEPT: "static_kept"}


@wp.func
def ssr_failed(status: int) -> bool:
    """A reflective pixel whose reflection SSR did not resolve (neither a hit nor the background): the
    fallback traces it."""
    return status != NOT_REFLECTIVE and status != SSR_HIT and status != SSR_SKY
