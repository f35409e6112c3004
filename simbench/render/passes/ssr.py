"""Screen Space Reflection: march each reflective pixel's reflected ray over the depth buffer.

After McGuire & Mara 2014: the 3D segment from the surface point P to Q = P + max_distance R (cut at
the near plane) is projected to the screen and walked with a DDA along its major axis, `stride`
pixels a step, at most `max_steps` steps; the ray's view depth at each step comes from interpolating
1/z linearly in screen space (perspective-correct). A step whose depth range [z_prev, z] reaches the
depth buffer's z at that pixel, without passing more than `thickness` behind it, is a candidate hit,
then validated.

Speed without changing the answer: a pyramid of cells of 4, 16, 64, 256, 1024 pixels a side lets the
march jump over every sample of a cell at once when the ray's depth over that stretch (monotonic along
the segment, so known from its two ends) is nearer than everything in the cell (no sample can hit), or
farther than everything by more than the thickness (no sample can hit; every one passes behind). A cell
keeps its nearest and farthest depth, and the most its pixels' 1/z exceeds that of a reference plane,
the static list's largest (the floor): over a plane seen at a slant, a large cell's nearest depth is
far nearer than where the ray crosses it, so the depth range alone would descend to small cells all
along the floor, while the ray's 1/z less the plane's is affine along the segment and bounds the cell
exactly from the stretch's two ends (`_in_front_over_plane`). Most tests end on the nearest depth
alone, so it is kept apart and the rest of a cell is read only when they do not. The samples taken, the
step count and so every status and colour are those of the plain DDA (`pyramid_levels = 0`); most rays,
which leave the screen or run into the sky, just cost a few cell jumps instead of hundreds of steps. A
cell is tried at most once per level until the march leaves it, and the cells holding the origin's
pixel never unless the ray starts on the reference plane (they hold the origin's own depth): a second
try of a failed cell almost never passes. A cell that fails still lets the march skip the samples
before the ray's depth reaches the cell's nearest, and the march stops at the first sample that passes
behind a surface, whose answer is BEHIND whatever follows. Counted per frame (`march_work`: loop
passes, depth samples, cell tests and those the nearest depth decided; `benchmarks/render.py`).

Rays that see the sky (beyond the paper, `resolve_sky`): past the box round every vertex of the frame
there is nothing to hit, so the segment ends where the ray leaves that box. A ray that reaches that
end on screen, in front of every depth sample (and of the plane of the surface seen at the end
pixel), crossed nothing the depth buffer shows and nothing hidden behind it, so it sees the
background: SSR_SKY, resolved without the ray tracer. On a reflective floor most rays are such rays.

Each reflective pixel ends with a status: SSR_HIT, SSR_SKY, or why SSR failed — the ray left the screen
(OFFSCREEN), passed behind geometry (BEHIND: what it passed behind may hide what it would hit first,
so a later candidate is not trusted), hit a back face (BACKFACE),
ran out of steps (STEPS) or distance (DISTANCE), or the candidate failed validation (INVALID: the
ray misses the triangle seen at that pixel, so the colour there is not what it hits). A valid hit
takes the colour of the pixel where the exact hit point projects, when that pixel shows the same
triangle; with `render.ssr.shade_hits` (the default) it is shaded at the hit point instead, as the
fallback shades its hits (`shade_ssr_hits`), so a reflection does not take on the pixel grid's steps.
The ray starts where the fallback would start it (`offset_ray_origin`), so both techniques trace the
same ray. A hit on a reflective surface while bounces
remain is REFLECTIVE: its own reflection is not in screen space, so the ray tracer continues it.
Every status but SSR_HIT and SSR_SKY sends the pixel to the ray-traced fallback.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from simbench.render.bvh.accel import Geometry, scene_triangle
from simbench.render.bvh.lbvh import intersect_triangle
from simbench.render.frame.buffers import (
    FrameBuffers,
    FrameInputs,
    KeptReflections,
    SSRBuffers,
    every_reflection_kept,
    is_kept,
)
from simbench.render.frame.pixel_list import lane_pixel, list_flagged, warp_tile_lanes
from simbench.render.frame.types import (
    BACKFACE,
    BEHIND,
    DISTANCE,
    FORCED,
    FORCED_FALLBACK,
    INVALID,
    NOT_REFLECTIVE,
    OFFSCREEN,
    REFLECTIVE,
    RENDER_KERNEL_OPTIONS,
    SSR_HIT,
    SSR_SKY,
    STATIC_KEPT,
    STEPS,
    PinholeView,
    RayWork,
    make_ray,
    mirror_direction,
    offset_ray_origin,
    pixel_direction,
    pixel_ray_direction,
    screen_point,
    ssr_failed,
)
from simbench.render.passes.raster import NEAR, GBuffer, surface_point
from simbench.render.passes.shading import SHADE_HIT, Lighting
from simbench.render.passes.shadows import SHADOW_MAP, per_shadow_mode

wp.set_module_options(RENDER_KERNEL_OPTIONS)

PYRAMID_LEVELS = 5  # cells of 4, 16, 64, 256 and 1024 pixels: a ray across a 1080p screen tests a handful


@wp.struct
class SSRParams:
    max_steps: int
    stride: float
    thickness: float
    max_distance: float
    bounces: int  # max_bounces of the scene
    pyramid_levels: int  # depth-pyramid levels the march may skip with (0: the plain DDA; at most PYRAMID_LEVELS)
    resolve_sky: int  # 1: a ray that leaves the scene's box unobstructed on screen is SSR_SKY (0: the paper's SSR)
    reference_plane: wp.vec4  # (n, d), n.x = d: the static list's largest plane (reference_plane); 0: none


@wp.struct
class DepthPyramid:
    """Per square cell of 4^l pixels, l = 1..PYRAMID_LEVELS (level 0: the depth buffer), clipped to the
    screen: the nearest and farthest view depth, and the most any pixel's 1/z exceeds the reference
    plane's there (plane_inverse_depth, at the pixel's centre). Two arrays, each level after level, each
    row-major: the nearest depth apart, since most cell tests end on it, and the rest is read only when
    they do not. A cell's index is arithmetic on the level: a small vector indexed by a run-time level
    would live in local memory (the GPU's slow, per-thread memory), and the march looks cells up on
    every pass."""

    nearest: wp.array(dtype=wp.float32)
    over_farthest: wp.array(dtype=wp.vec2)  # (inverse depth over the plane's at most, farthest depth)
    width: int  # of the depth buffer
    offset_2: int  # where level 2 starts (level 1 at 0)
    offset_3: int
    offset_4: int
    offset_5: int



@wp.func
def plane_inverse_depth(view: PinholeView, plane: wp.vec4) -> wp.vec3:
    """1/z of the plane n.x = d seen through screen point (x, y), as (c, a, b): c + a x + b y (a point is
    eye + z w with w = d0 + x dx + y dy, so n.(eye + z w) = d gives 1/z = n.w / (d - n.eye)). Each
    coefficient is computed directly, so the pyramid and the march evaluate one affine function to
    rounding. Zero for a plane through the eye or none (n = 0)."""
    n = wp.vec3(plane[0], plane[1], plane[2])
    height = plane[3] - wp.dot(n, view.eye)
    if wp.abs(height) < 1.0e-6:
        return wp.vec3(0.0)
    return wp.vec3(wp.dot(n, view.d0), wp.dot(n, view.dx), wp.dot(n, view.dy)) / height


@wp.func
def _affine_at(f: wp.vec3, x: float, y: float) -> float:
    return f[0] + f[1] * x + f[2] * y


@wp.func
def pyramid_cell(pyramid: DepthPyramid, level: int, px: int, py: int) -> int:
    """Index in `cells` of the level-`level` cell (1..PYRAMID_LEVELS) holding pixel (px, py)."""
    shift = 2 * level
    cells_x = (pyramid.width + (1 << shift) - 1) >> shift
    offset = wp.where(level == 1, 0, wp.where(level == 2, pyramid.offset_2, wp.where(
        level == 3, pyramid.offset_3, wp.where(level == 4, pyramid.offset_4, pyramid.offset_5))))
    return offset + (py >> shift) * cells_x + (px >> shift)


@wp.struct
class _Segment:
    """A reflected ray's screen segment s0 -> s0 + delta, with what every march pass needs of it
    precomputed: the passes' estimates multiply by these reciprocals instead of dividing (an exact
    float division is a long chain of dependent instructions on the GPU), and each estimate is then
    checked with the march's own arithmetic, so they only choose how far to skip, never a sample."""

    s0: wp.vec2
    delta: wp.vec2
    inv_delta: wp.vec2  # 0 on an axis the segment does not move along
    k0: float  # 1/z at the ends: 1/z is linear in screen space
    k1: float
    step: float  # parameter increment per sample
    inv_step: float
    inv_k_per_sample: float  # 1 / ((k0 - k1) step), 0 unless the depth grows along the segment
    # the ray's 1/z over the reference plane's at the same screen point: affine in t too, over_0 + over_1 t;
    # a sample is in front of a pixel if this (less what 1/z falls by one step: the step's other end)
    # exceeds that pixel's own excess plus the plane's change within a pixel (`over_slack`)
    over_0: float
    over_1: float
    over_lag: float
    over_slack: float


@wp.func
def _reciprocal_or_zero(x: float) -> float:
    return wp.where(wp.abs(x) > 1.0e-20, 1.0 / x, 0.0)


@wp.func
def _segment(view: PinholeView, plane: wp.vec4, s0: wp.vec2, delta: wp.vec2, z0: float, z1: float,
             stride: float) -> _Segment:
    seg = _Segment()
    seg.s0 = s0
    seg.delta = delta
    seg.inv_delta = wp.vec2(_reciprocal_or_zero(delta[0]), _reciprocal_or_zero(delta[1]))
    seg.k0 = 1.0 / z0
    seg.k1 = 1.0 / z1
    seg.step = stride / wp.max(wp.abs(delta[0]), wp.abs(delta[1]))
    seg.inv_step = 1.0 / seg.step
    seg.inv_k_per_sample = wp.where(seg.k1 < seg.k0, _reciprocal_or_zero((seg.k0 - seg.k1) * seg.step), 0.0)
    f = plane_inverse_depth(view, plane)
    c = f[0]
    a = f[1]
    b = f[2]
    seg.over_0 = seg.k0 - _affine_at(f, s0[0], s0[1])
    seg.over_1 = (seg.k1 - seg.k0) - (a * delta[0] + b * delta[1])
    seg.over_lag = wp.max(0.0, (seg.k1 - seg.k0) * seg.step)
    # a sample and its pixel's centre are at most half a pixel apart on each axis; and float rounding,
    # far below this margin relative to the terms summed, must not let the march skip a sample
    scale = wp.abs(seg.k0) + wp.abs(seg.k1) + wp.abs(c) + (wp.abs(a) + wp.abs(b)) * float(view.width + view.height)
    seg.over_slack = 0.501 * (wp.abs(a) + wp.abs(b)) + 2.0e-5 * scale
    return seg


@wp.func
def _in_front_over_plane(seg: _Segment, t_first: float, t_last: float, most_over: float) -> bool:
    """Is every sample from t_first to t_last (and the step before each) nearer than every pixel of a
    cell whose 1/z exceeds the reference plane's by at most `most_over`? Both ends suffice: the margin
    is affine along the segment."""
    over = wp.min(seg.over_0 + seg.over_1 * t_first, seg.over_0 + seg.over_1 * t_last) - seg.over_lag
    return over > most_over + seg.over_slack


@wp.func
def _axis_exit(s0: float, inv_d: float, lo: float, hi: float) -> float:
    """Parameter, about, where s0 + t / inv_d leaves [lo, hi) (the ray is inside at the current t)."""
    if inv_d > 0.0:
        return (hi - s0) * inv_d
    if inv_d < 0.0:
        return (lo - s0) * inv_d
    return 1.0e30


@wp.func
def _in_cell(seg: _Segment, t: float, x0: int, y0: int, x1: int, y1: int) -> bool:
    sp = seg.s0 + seg.delta * t
    px = int(wp.floor(sp[0]))
    py = int(wp.floor(sp[1]))
    return px >= x0 and px < x1 and py >= y0 and py < y1


@wp.func
def _depth_along(seg: _Segment, t: float) -> float:
    """View depth at parameter t of the segment: the march's one formula for it."""
    return 1.0 / (seg.k0 + (seg.k1 - seg.k0) * t)


@wp.func
def _sample_index(x: float, last: int) -> int:
    """floor(x) - 1, at most `last` (x >= 0; clamped first, so a huge x cannot overflow the int)."""
    return wp.min(int(wp.floor(wp.min(x, float(last + 1)))) - 1, last)


@wp.func
def _last_sample_in_front(seg: _Segment, i: int, last: int, z_prev: float, nearest: float) -> int:
    """Where the ray's depth grows along the segment: the last sample from i on (at most `last`) still
    nearer than `nearest`, computed as the march computes it, so every sample before it is nearer too;
    -1 if there is none."""
    if seg.inv_k_per_sample == 0.0 or z_prev >= nearest:
        return -1
    k = _sample_index((seg.k0 - 1.0 / nearest) * seg.inv_k_per_sample, last)
    for _ in range(3):  # the estimate's rounding: step back to a sample the march's own arithmetic puts in front
        if k < i:
            return -1
        if _depth_along(seg, float(k + 1) * seg.step) < nearest:
            return k
        k -= 1
    return -1


@wp.func
def _last_sample_in_cell(seg: _Segment, level: int, px: int, py: int, max_steps: int, width: int,
                         height: int) -> int:
    """Index of the last march sample (t = (k + 1) step <= 1, k < max_steps) still inside the level cell
    of pixel (px, py), clipped to the screen; -1 if float rounding leaves that unsure. Samples are
    computed exactly as the march computes them, and rounding is monotonic along the segment, so
    every sample from the current one to the returned one lies in the cell."""
    size = 1 << (2 * level)
    x0 = (px >> (2 * level)) * size
    y0 = (py >> (2 * level)) * size
    x1 = wp.min(x0 + size, width)
    y1 = wp.min(y0 + size, height)
    t_exit = wp.min(_axis_exit(seg.s0[0], seg.inv_delta[0], float(x0), float(x1)),
                    _axis_exit(seg.s0[1], seg.inv_delta[1], float(y0), float(y1)))
    k = _sample_index(wp.min(t_exit, 1.0) * seg.inv_step, max_steps - 1)
    for _ in range(3):  # the estimate's rounding: step back to a sample the march's own arithmetic puts inside
        t = float(k + 1) * seg.step
        if k >= 0 and t <= 1.0 and _in_cell(seg, t, x0, y0, x1, y1):
            return k
        k -= 1
    return -1


@wp.func
def _store_cell(pyramid: DepthPyramid, cell: int, nearest: float, farthest: float, most_over: float):
    pyramid.nearest[cell] = nearest
    pyramid.over_farthest[cell] = wp.vec2(most_over, farthest)


@wp.kernel
def _pyramid_from_depth_kernel(
    # Model:
    view: PinholeView,
    plane: wp.vec4,
    # Data in:
    depth: wp.array(dtype=wp.float32),
    # Data out:
    pyramid: DepthPyramid,
):
    """A level-1 cell's bounds over its 4 x 4 pixels of the depth buffer (level 1 starts at 0)."""
    cy, cx = wp.tid()  # x fastest: neighbouring threads read neighbouring pixels of the same rows
    width = pyramid.width
    height = depth.shape[0] // width
    plane_k = plane_inverse_depth(view, plane)
    nearest = float(wp.inf)
    farthest = float(0.0)
    most_over = float(-wp.inf)
    for j in range(4):  # unrolled: the 16 reads go out together
        for i in range(4):
            x = 4 * cx + i
            y = 4 * cy + j
            if x < width and y < height:
                z = depth[y * width + x]  # inf where nothing was drawn: 1/z = 0
                nearest = wp.min(nearest, z)
                farthest = wp.max(farthest, z)
                most_over = wp.max(most_over, 1.0 / z - _affine_at(plane_k, float(x) + 0.5, float(y) + 0.5))
    _store_cell(pyramid, cy * ((width + 3) // 4) + cx, nearest, farthest, most_over)


@wp.kernel
def _pyramid_from_cells_kernel(
    # Model:
    child_offset: int,
    child_cells_x: int,
    child_cells_y: int,
    offset: int,
    cells_x: int,
    # Data out:
    pyramid: DepthPyramid,  # reads the level below, at child_offset; writes this level, at offset
):
    """A cell's bounds over its 4 x 4 cells of the level below."""
    cy, cx = wp.tid()
    nearest = float(wp.inf)
    farthest = float(0.0)
    most_over = float(-wp.inf)
    for j in range(4):  # unrolled: the 16 reads go out together
        for i in range(4):
            x = 4 * cx + i
            y = 4 * cy + j
            if x < child_cells_x and y < child_cells_y:
                child = child_offset + y * child_cells_x + x
                nearest = wp.min(nearest, pyramid.nearest[child])
                below = pyramid.over_farthest[child]
                farthest = wp.max(farthest, below[1])
                most_over = wp.max(most_over, below[0])
    _store_cell(pyramid, offset + cy * cells_x + cx, nearest, farthest, most_over)


def reference_plane(points: np.ndarray, indices: np.ndarray) -> wp.vec4:
    """The plane (n, d), n.x = d, holding the most area of a triangle list (the floor, in the
    scenarios): the plane the march's cell test measures depth against (_in_front_over_plane)."""
    v = points[indices.reshape(-1, 3)].astype(np.float64)
    cross = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    area = np.linalg.norm(cross, axis=1)
    keep = area > 0.0
    if not keep.any():
        return wp.vec4(0.0)
    n = cross[keep] / area[keep, None]
    # a plane's two facings as one: the normal's sign set by its largest component
    n *= np.where(n[np.arange(len(n)), np.argmax(np.abs(n), axis=1)] < 0.0, -1.0, 1.0)[:, None]
    d = np.einsum("ij,ij->i", n, v[keep, 0])
    key = np.round(np.column_stack([n, d]), 4)  # coplanar triangles share a key
    which = np.unique(key, axis=0, return_inverse=True)[1]
    best = np.argmax(np.bincount(which.reshape(-1), weights=area[keep]))
    first = np.flatnonzero(which.reshape(-1) == best)[0]
    return wp.vec4(*n[first], d[first])


class DepthPyramidBuffers:
    """The pyramid's storage for one resolution, allocated once; `cells_x[l]`, `cells_y[l]` and
    `offset[l]` (l = 1..PYRAMID_LEVELS) say where level l lies in it."""

    def __init__(self, width: int, height: int, device: wp.Device):
        self.width, self.height = width, height
        self.offset, self.cells_x, self.cells_y = ([0] * (PYRAMID_LEVELS + 1) for _ in range(3))
        total = 0
        for level in range(1, PYRAMID_LEVELS + 1):
            size = 4**level
            self.cells_x[level] = (width + size - 1) // size
            self.cells_y[level] = (height + size - 1) // size
            self.offset[level] = total
            total += self.cells_x[level] * self.cells_y[level]
        self.pyramid = DepthPyramid()
        self.pyramid.nearest = wp.zeros(total, dtype=wp.float32, device=device)
        self.pyramid.over_farthest = wp.zeros(total, dtype=wp.vec2, device=device)
        self.pyramid.width = width
        self.pyramid.offset_2 = self.offset[2]
        self.pyramid.offset_3 = self.offset[3]
        self.pyramid.offset_4 = self.offset[4]
        self.pyramid.offset_5 = self.offset[5]


def build_depth_pyramid(depth: wp.array, view: PinholeView, plane: wp.vec4,
                        buffers: DepthPyramidBuffers) -> DepthPyramid:
    """Every level's cell bounds, from this frame's depth buffer seen through `view`, against the
    reference plane `plane` ((n, d): n.x = d)."""
    b = buffers
    wp.launch(_pyramid_from_depth_kernel, (b.cells_y[1], b.cells_x[1]), inputs=[view, plane, depth],
              outputs=[b.pyramid], device=depth.device)
    for level in range(2, PYRAMID_LEVELS + 1):
        below = level - 1
        wp.launch(_pyramid_from_cells_kernel, (b.cells_y[level], b.cells_x[level]),
                  inputs=[b.offset[below], b.cells_x[below], b.cells_y[below], b.offset[level], b.cells_x[level]],
                  outputs=[b.pyramid], device=depth.device)
    return b.pyramid


@wp.func
def _seen_pixel(view: PinholeView, gbuffer: GBuffer, x: wp.vec3, triangle: int, fallback: int) -> int:
    """The pixel the point x (on `triangle`) projects to, if that pixel shows the same triangle;
    else `fallback`."""
    a = x - view.eye
    z = wp.dot(a, view.forward)
    if z < NEAR:
        return fallback
    s = screen_point(view, a, z)
    px = int(wp.floor(s[0]))
    py = int(wp.floor(s[1]))
    if px < 0 or py < 0 or px >= view.width or py >= view.height:
        return fallback
    q = py * view.width + px
    if gbuffer.triangle[q] != triangle:
        return fallback
    return q


@wp.func
def _behind_surface_plane(gbuffer: GBuffer, view: PinholeView, q: int, sp: wp.vec2, z: float) -> bool:
    """Is the point at screen position sp, view depth z, behind the plane of the surface seen at
    pixel q (its G-buffer position and normal)? Exact within the pixel where that surface is flat."""
    if gbuffer.triangle[q] < 0:
        return False
    w = pixel_ray_direction(view, sp[0], sp[1])  # unit view-axis component: the point is eye + z w
    n = gbuffer.normal[q]
    facing = wp.dot(n, w)
    if facing == 0.0:
        return False
    plane_z = wp.dot(n, surface_point(view, gbuffer.depth[q], q) - view.eye) / facing
    return plane_z > 0.0 and z > plane_z


@wp.func
def _march(gbuffer: GBuffer, view: PinholeView, params: SSRParams, pyramid: DepthPyramid, s0: wp.vec2,
           delta: wp.vec2, z0: float, z1: float, ends_outside_scene: int):
    """Walk the screen segment s0 -> s0 + delta (view depths z0 -> z1) over the depth buffer.
    Returns (status, candidate pixel, work); the pixel is -1 unless a sample reached the depth
    buffer; the work is (loop passes: each a sample, a cell test or a descent; depth samples; cell tests;
    cell tests the nearest depth alone decided).
    A walk that reaches the segment's end in front of every sample is DISTANCE, or SSR_SKY if that end
    lies on the scene's box (`ends_outside_scene`): then the end itself is sampled too, and must also
    lie in front of the plane of the surface seen there (the pixel's centre depth alone misses a ray
    that slips under a surface seen at a grazing angle within its last pixel)."""
    if wp.max(wp.abs(delta[0]), wp.abs(delta[1])) < 1.0:
        return DISTANCE, -1, wp.vec4i(0)
    seg = _segment(view, params.reference_plane, s0, delta, z0, z1, params.stride)
    end_under_surface = int(0)
    z_prev = z0
    result = int(STEPS)
    i = int(0)  # the next sample: t = (i + 1) step
    top = wp.min(params.pyramid_levels, PYRAMID_LEVELS)
    level = wp.min(3, top)
    ox = int(wp.floor(s0[0]))
    oy = int(wp.floor(s0[1]))
    # per level, the last cell whose test failed (as its index in the pyramid): at first the origin's,
    # unless the ray starts on the reference plane, over which the origin's cells can pass
    on_plane = wp.abs(seg.over_0) <= seg.over_slack
    failed_1 = wp.where(on_plane, -1, pyramid_cell(pyramid, 1, ox, oy))
    failed_2 = wp.where(on_plane, -1, pyramid_cell(pyramid, 2, ox, oy))
    failed_3 = wp.where(on_plane, -1, pyramid_cell(pyramid, 3, ox, oy))
    failed_4 = wp.where(on_plane, -1, pyramid_cell(pyramid, 4, ox, oy))
    failed_5 = wp.where(on_plane, -1, pyramid_cell(pyramid, 5, ox, oy))
    passes = int(0)
    samples = int(0)
    cells = int(0)
    by_nearest = int(0)
    for _ in range((top + 1) * (params.max_steps + 1) + top):  # each pass steps or descends
        passes += 1
        if i >= params.max_steps:
            result = STEPS
            break
        t = float(i + 1) * seg.step
        if t > 1.0:
            if ends_outside_scene != 0 and t - seg.step < 1.0:
                t = 1.0  # one more sample, at the end itself: what lies before the box's face must be seen
                level = 0  # no cell's samples (t = (k + 1) step <= 1) hold it: go straight to the sample
            else:
                result = wp.where(ends_outside_scene != 0 and end_under_surface == 0, SSR_SKY, DISTANCE)
                break
        sp = s0 + delta * t
        px = int(wp.floor(sp[0]))
        py = int(wp.floor(sp[1]))
        if px < 0 or py < 0 or px >= view.width or py >= view.height:
            result = OFFSCREEN
            break
        # not a cell that failed at this level already (or holds the origin); trying fewer cells keeps the samples
        cell_index = int(-1)
        while level > 0:
            cell_index = pyramid_cell(pyramid, level, px, py)
            failed = wp.where(level == 1, failed_1, wp.where(level == 2, failed_2, wp.where(
                level == 3, failed_3, wp.where(level == 4, failed_4, failed_5))))
            if cell_index != failed:
                break
            level -= 1
        if level > 0:
            last = _last_sample_in_cell(seg, level, px, py, params.max_steps, view.width, view.height)
            if last >= i:
                z_last = _depth_along(seg, float(last + 1) * seg.step)
                cells += 1
                nearest = pyramid.nearest[cell_index]
                # in front of everything in the cell: no sample can hit
                in_front = wp.max(z_prev, z_last) < nearest
                if in_front:
                    by_nearest += 1
                else:
                    over_farthest = pyramid.over_farthest[cell_index]
                    # beyond everything by more than the thickness: every sample passes behind, and
                    # whatever follows, the answer is BEHIND
                    if wp.min(z_prev, z_last) > over_farthest[1] + params.thickness:
                        return BEHIND, -1, wp.vec4i(passes, samples, cells, by_nearest)
                    # over a plane seen at a slant, as the floor is, the nearest depth of a large cell is
                    # far nearer than where the ray crosses it
                    in_front = _in_front_over_plane(seg, float(i + 1) * seg.step, float(last + 1) * seg.step,
                                                    over_farthest[0])
                if in_front:
                    i = last + 1
                    z_prev = z_last
                    level = wp.min(level + 1, top)
                    continue
                front = _last_sample_in_front(seg, i, last, z_prev, nearest)
                if front >= i:  # the samples before the ray reaches the cell's nearest depth cannot hit
                    z_prev = _depth_along(seg, float(front + 1) * seg.step)
                    i = front + 1
            if level == 1:
                failed_1 = cell_index
            elif level == 2:
                failed_2 = cell_index
            elif level == 3:
                failed_3 = cell_index
            elif level == 4:
                failed_4 = cell_index
            else:
                failed_5 = cell_index
            level -= 1
            continue
        z = _depth_along(seg, t)
        z_lo = wp.min(z_prev, z)
        z_hi = wp.max(z_prev, z)
        z_prev = z
        q = py * view.width + px
        samples += 1
        scene_z = gbuffer.depth[q]
        if z_hi >= scene_z and z_lo <= scene_z + params.thickness:
            return SSR_HIT, q, wp.vec4i(passes, samples, cells, by_nearest)
        if z_lo > scene_z + params.thickness:  # what the ray passes behind may hide what it hits first
            return BEHIND, -1, wp.vec4i(passes, samples, cells, by_nearest)
        if ends_outside_scene != 0 and t == 1.0 and _behind_surface_plane(gbuffer, view, q, sp, z):
            end_under_surface = 1
        i += 1
        level = wp.min(1, top)
    return result, -1, wp.vec4i(passes, samples, cells, by_nearest)


@wp.func
def _box_exit_distance(p: wp.vec3, d: wp.vec3, lo: wp.vec3, hi: wp.vec3) -> float:
    """Distance along the ray p + t d (p inside) to where it leaves the box [lo, hi]; 1e30 if never."""
    t = float(1.0e30)
    for k in range(3):
        if d[k] > 0.0:
            t = wp.min(t, (hi[k] - p[k]) / d[k])
        elif d[k] < 0.0:
            t = wp.min(t, (lo[k] - p[k]) / d[k])
    return wp.max(t, 0.0)


@wp.func
def _validate(gbuffer: GBuffer, view: PinholeView, geometry: Geometry, p: wp.vec3, rd: wp.vec3, candidate: int):
    """A candidate counts if it is a front face the ray really crosses. Returns (status, the pixel
    whose colour the reflection takes, the hit point)."""
    if wp.dot(gbuffer.normal[candidate], rd) >= 0.0:
        return BACKFACE, candidate, p
    triangle = gbuffer.triangle[candidate]
    v0, v1, v2, _material = scene_triangle(geometry, triangle)
    crosses, along, _u, _v = intersect_triangle(make_ray(p, rd), v0, v1, v2, 1.0e30)
    if not crosses:  # the ray misses the triangle seen there: that colour is not what it hits
        return INVALID, candidate, p
    hit = p + rd * along
    return SSR_HIT, _seen_pixel(view, gbuffer, hit, triangle, candidate), hit


@wp.func
def _finish(out: SSRBuffers, pixel: int, lane: int, status: int, work: wp.vec4i):
    """A pixel's status, its march's work (a reflective pixel's: the counters read no other), and its flag
    in the fallback's list (at its lane: pixel_list.py)."""
    out.status[pixel] = status
    if status != NOT_REFLECTIVE:
        out.march_work[pixel] = work
    out.failed[lane] = wp.where(ssr_failed(status), 1, 0)


# Registers capped and small blocks: a march waits on memory, so more resident warps hide more of it
# (what benchmarks/kernel_tuning.py measured fastest).
SSR_BLOCK = 128


@wp.kernel(cuda_max_registers=56)
def _ssr_kernel(
    # Model:
    view: PinholeView,
    params: SSRParams,
    # Data in:
    gbuffer: GBuffer,
    pyramid: DepthPyramid,
    geometry: Geometry,
    direct: wp.array(dtype=wp.vec3),
    # In:
    background: wp.vec3,
    force_fallback: int,
    kept: KeptReflections,  # reuse_static: a pixel whose reflection is kept is not marched
    # Data out:
    out: SSRBuffers,
):
    lane = wp.tid()  # a warp marches a 4 x 8 tile (pixel_list.py)
    pixel = lane_pixel(lane, view.width, view.height)
    if pixel < 0:
        return
    reflection = out.reflection
    r = gbuffer.reflectivity[pixel]
    if r <= 0.0 or params.bounces < 1:  # a pixel nothing was drawn in has none (GBuffer)
        _finish(out, pixel, lane, NOT_REFLECTIVE, wp.vec4i(0))
        return
    if force_fallback != 0:
        _finish(out, pixel, lane, FORCED, wp.vec4i(0))
        return
    if is_kept(kept, gbuffer, pixel):
        # the fallback traces the dynamic list only (kept_first_hit)
        _finish(out, pixel, lane, STATIC_KEPT, wp.vec4i(0))
        return
    d = wp.normalize(pixel_direction(view, pixel))
    n = gbuffer.normal[pixel]
    rd = mirror_direction(d, gbuffer.shading_normal[pixel], n)
    p = offset_ray_origin(surface_point(view, gbuffer.depth[pixel], pixel), n, rd)  # where the fallback starts it
    a0 = p - view.eye
    z0 = wp.dot(a0, view.forward)
    length = params.max_distance
    ends_outside_scene = int(0)
    if params.resolve_sky != 0:  # past the scene's box there is nothing to hit: stop the march there
        exit_distance = _box_exit_distance(p, rd, geometry.bounds[0], geometry.bounds[1])
        if exit_distance < length:
            length = exit_distance
            ends_outside_scene = 1
    rz = wp.dot(rd, view.forward)
    if z0 + rz * length < NEAR:  # cut the segment at the near plane
        length = (z0 - NEAR) / (-rz) * 0.999
        ends_outside_scene = 0
    a1 = a0 + rd * length
    z1 = wp.dot(a1, view.forward)
    s0 = screen_point(view, a0, z0)
    result, candidate, work = _march(gbuffer, view, params, pyramid, s0, screen_point(view, a1, z1) - s0, z0,
                                       z1, ends_outside_scene)
    hit = p
    if candidate >= 0:
        result, candidate, hit = _validate(gbuffer, view, geometry, p, rd, candidate)
    if result == SSR_HIT and gbuffer.reflectivity[candidate] > 0.0 and params.bounces > 1:
        result = REFLECTIVE  # its own reflection is off screen: the ray tracer continues it
    _finish(out, pixel, lane, result, work)
    if result == SSR_HIT:
        reflection[pixel] = direct[candidate]
        out.hit_point[pixel] = hit
        out.hit_triangle[pixel] = gbuffer.triangle[candidate]
    elif result == SSR_SKY:
        reflection[pixel] = background


def screen_space_reflections(inputs: FrameInputs, params: SSRParams, pyramid: DepthPyramidBuffers,
                             force_fallback: bool, frame: FrameBuffers) -> None:
    """SSR colour of every reflective pixel it resolves, every pixel's status and its march's work."""
    levels = build_depth_pyramid(inputs.gbuffer.depth, inputs.view, params.reference_plane, pyramid)
    wp.launch(_ssr_kernel, warp_tile_lanes(frame.width, frame.height), block_dim=SSR_BLOCK,
              inputs=[inputs.view, params, inputs.gbuffer, levels, inputs.geometry, frame.direct,
                      inputs.lighting.background, int(force_fallback), inputs.kept],
              outputs=[frame.ssr], device=frame.status.device)


def _hit_shading_kernel_for(shadow_mode: int) -> wp.Kernel:
    shade_hit = SHADE_HIT[shadow_mode]

    @wp.kernel
    def _hit_shading_kernel(
        # Data in:
        view: PinholeView,
        gbuffer: GBuffer,
        geometry: Geometry,
        lighting: Lighting,
        status: wp.array(dtype=wp.int32),
        hit_point: wp.array(dtype=wp.vec3),
        hit_triangle: wp.array(dtype=wp.int32),
        # Data out:
        reflection: wp.array(dtype=wp.vec3),
        shadow_work: wp.array(dtype=RayWork),
    ):
        """An SSR_HIT pixel's reflection: the direct shading where its ray hits (as the fallback shades a
        hit), not the colour of the pixel the hit lands in."""
        pixel = wp.tid()
        if status[pixel] != SSR_HIT:
            return
        hp = hit_point[pixel]
        seen_from = surface_point(view, gbuffer.depth[pixel], pixel)
        shade, work, _ng, _ns, _r = shade_hit(geometry, lighting, hit_triangle[pixel], hp, hp - seen_from)
        reflection[pixel] = shade
        if wp.static(shadow_mode != SHADOW_MAP):  # the maps alone trace no ray
            shadow_work[pixel] = shadow_work[pixel] + work

    return _hit_shading_kernel


_HIT_SHADING_KERNELS = per_shadow_mode(_hit_shading_kernel_for)


def shade_ssr_hits(inputs: FrameInputs, frame: FrameBuffers) -> None:
    """render.ssr.shade_hits: every SSR_HIT pixel's reflection shaded where its ray hits; the work of the
    shadow rays that needs is the pixel's."""
    wp.launch(_HIT_SHADING_KERNELS[inputs.lighting.shadow_mode], frame.status.shape[0],
              inputs=[inputs.view, inputs.gbuffer, inputs.geometry, inputs.lighting, frame.status, frame.ssr_hit_point,
                      frame.ssr_hit_triangle],
              outputs=[frame.reflection, frame.direct_work], device=frame.status.device)


def list_failures(frame: FrameBuffers) -> None:
    """Collect the pixels SSR flagged for the fallback (pixel_list.py: in warp-tile order, so a warp
    traces neighbours)."""
    list_flagged(frame.failures)


class SSRPass:
    """Screen-space reflections of every reflective pixel, each pixel's status, and the list of those it
    failed on (the fallback's work)."""

    name = "ssr"

    def __init__(self, params: SSRParams, shade_hits: bool, inputs: FrameInputs, frame: FrameBuffers):
        self.params, self.shade_hits = params, shade_hits
        self.inputs, self.frame = inputs, frame
        self.pyramid = DepthPyramidBuffers(frame.width, frame.height, frame.status.device)

    def run(self, mode: str) -> None:
        if every_reflection_kept(self.inputs, mode):  # nothing for SSR: the fallback traces the kept list
            return
        screen_space_reflections(self.inputs, self.params, self.pyramid, mode == FORCED_FALLBACK, self.frame)
        if self.shade_hits:
            shade_ssr_hits(self.inputs, self.frame)
        list_failures(self.frame)
