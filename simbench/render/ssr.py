"""Screen Space Reflection: march each reflective pixel's reflected ray over the depth buffer.

After McGuire & Mara 2014: the 3D segment from the surface point P to Q = P + max_distance R (cut at
the near plane) is projected to the screen and walked with a DDA along its major axis, `stride`
pixels a step, at most `max_steps` steps; the ray's view depth at each step comes from interpolating
1/z linearly in screen space (perspective-correct). A step whose depth range [z_prev, z] reaches the
depth buffer's z at that pixel, without passing more than `thickness` behind it, is a candidate hit,
then validated.

Each reflective pixel ends with a status: SSR_HIT, or why SSR failed — the ray left the screen
(OFFSCREEN), passed behind geometry and never found a valid hit (BEHIND), hit a back face (BACKFACE),
ran out of steps (STEPS) or distance (DISTANCE), or the candidate failed validation (INVALID: the
surface seen there is not within `thickness` of the ray). A hit on a reflective surface while bounces
remain is REFLECTIVE: its own reflection is not in screen space, so the ray tracer continues it.
Every status but SSR_HIT sends the pixel to the ray-traced fallback.
"""

from __future__ import annotations

import warp as wp

from simbench.render.raster import NEAR, GBuffer, PinholeView, pixel_direction
from simbench.render.raytrace import reflect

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
COUNTS_BY_STATUS = 2  # compact_failures' counts: [failures, SSR hits, then one per status code]
NUM_COUNTS = COUNTS_BY_STATUS + FORCED + 1
STATUS_NAMES = {OFFSCREEN: "offscreen", BEHIND: "behind", BACKFACE: "backface", STEPS: "steps",
                DISTANCE: "distance", INVALID: "invalid", REFLECTIVE: "reflective", FORCED: "forced"}


@wp.struct
class SSRParams:
    max_steps: int
    stride: float
    thickness: float
    max_distance: float
    bounces: int  # max_bounces of the scene


@wp.func
def _to_screen(view: PinholeView, a: wp.vec3, z: float) -> wp.vec2:
    """Screen position (pixels) of the eye-relative point a at view depth z > 0."""
    return wp.vec2((wp.dot(a, view.right) / (z * wp.length_sq(view.right)) + 1.0) * 0.5 * float(view.width),
                   (1.0 - wp.dot(a, view.up) / (z * wp.length_sq(view.up))) * 0.5 * float(view.height))


@wp.kernel
def _ssr_kernel(
    gbuffer: GBuffer,
    view: PinholeView,
    params: SSRParams,
    direct: wp.array(dtype=wp.vec3),
    force_fallback: int,
    status: wp.array(dtype=wp.int32),
    reflection: wp.array(dtype=wp.vec3),
):
    pixel = wp.tid()
    r = gbuffer.reflectivity[pixel]
    if gbuffer.triangle[pixel] < 0 or r <= 0.0 or params.bounces < 1:
        status[pixel] = NOT_REFLECTIVE
        return
    if force_fallback != 0:
        status[pixel] = FORCED
        return
    d = wp.normalize(pixel_direction(view, pixel))
    n = gbuffer.normal[pixel]
    rd = reflect(d, n)
    p = gbuffer.position[pixel] + n * (1.0e-3 * wp.max(1.0, gbuffer.depth[pixel]))
    a0 = p - view.eye
    z0 = wp.dot(a0, view.forward)
    length = params.max_distance
    rz = wp.dot(rd, view.forward)
    if z0 + rz * length < NEAR:  # cut the segment at the near plane
        length = (z0 - NEAR) / (-rz) * 0.999
    a1 = a0 + rd * length
    z1 = wp.dot(a1, view.forward)
    s0 = _to_screen(view, a0, z0)
    s1 = _to_screen(view, a1, z1)
    delta = s1 - s0
    span = wp.max(wp.abs(delta[0]), wp.abs(delta[1]))
    k0 = 1.0 / z0
    k1 = 1.0 / z1
    result = int(DISTANCE)
    if span < 1.0:
        status[pixel] = result
        return
    step = params.stride / span  # parameter increment per step, along the screen segment
    passed_behind = int(0)
    z_prev = z0
    hit_pixel = int(-1)
    t = float(0.0)
    for i in range(params.max_steps):
        t = float(i + 1) * step
        if t > 1.0:
            result = DISTANCE
            break
        sp = s0 + delta * t
        px = int(wp.floor(sp[0]))
        py = int(wp.floor(sp[1]))
        if px < 0 or py < 0 or px >= view.width or py >= view.height:
            result = OFFSCREEN
            break
        z = 1.0 / (k0 + (k1 - k0) * t)
        z_lo = wp.min(z_prev, z)
        z_hi = wp.max(z_prev, z)
        z_prev = z
        q = py * view.width + px
        scene_z = gbuffer.depth[q]
        if z_hi >= scene_z and z_lo <= scene_z + params.thickness:
            hit_pixel = q
            break
        if z_lo > scene_z + params.thickness:
            passed_behind = 1
        if i == params.max_steps - 1:
            result = STEPS
    if hit_pixel < 0:
        if passed_behind != 0:  # ended without a hit after going behind something
            result = BEHIND
        status[pixel] = result
        return
    # validate the candidate: a front face, lying on the ray
    hn = gbuffer.normal[hit_pixel]
    hp = gbuffer.position[hit_pixel]
    if wp.dot(hn, rd) >= 0.0:
        status[pixel] = BACKFACE
        return
    along = wp.dot(hp - p, rd)
    off_ray = wp.length(hp - (p + rd * along))
    footprint = gbuffer.depth[hit_pixel] * 2.0 * wp.length(view.dx)  # two pixels at that depth
    if along <= 0.0 or off_ray > params.thickness + footprint:
        status[pixel] = INVALID
        return
    if gbuffer.reflectivity[hit_pixel] > 0.0 and params.bounces > 1:
        status[pixel] = REFLECTIVE
        return
    status[pixel] = SSR_HIT
    reflection[pixel] = direct[hit_pixel]


@wp.kernel
def _compact_failures_kernel(
    status: wp.array(dtype=wp.int32),
    pixels: wp.array(dtype=wp.int32),
    counts: wp.array(dtype=wp.int32),
):
    """Append every pixel SSR failed on to `pixels`; counts[0]: failures, counts[1]: SSR hits,
    counts[COUNTS_BY_STATUS + s]: pixels of status s."""
    pixel = wp.tid()
    s = status[pixel]
    if s == SSR_HIT:
        wp.atomic_add(counts, 1, 1)
    elif s != NOT_REFLECTIVE:
        pixels[wp.atomic_add(counts, 0, 1)] = pixel
    if s != NOT_REFLECTIVE:
        wp.atomic_add(counts, COUNTS_BY_STATUS + s, 1)


def screen_space_reflections(gbuffer: GBuffer, view: PinholeView, params: SSRParams, direct: wp.array,
                             force_fallback: bool, status: wp.array, reflection: wp.array) -> None:
    """SSR colour of every reflective pixel it resolves, and every pixel's status."""
    wp.launch(_ssr_kernel, status.shape[0], inputs=[gbuffer, view, params, direct, int(force_fallback)],
              outputs=[status, reflection], device=status.device)


def compact_failures(status: wp.array, pixels: wp.array, counts: wp.array) -> None:
    """List the pixels that need the fallback (order varies; each pixel's result does not)."""
    counts.zero_()
    wp.launch(_compact_failures_kernel, status.shape[0], inputs=[status], outputs=[pixels, counts],
              device=status.device)
