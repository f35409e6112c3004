"""Rasterizer: the triangles of both lists -> each pixel's nearest fragment -> a G-buffer (depth, normals,
reflectivity, ids).

Method: homogeneous (2D-homogeneous, Olano & Greer 1997) edge functions. For the pinhole ray through
pixel centre (x, y), d(x, y) = D0 + x Dx + y Dy, each edge (a_i, a_j) of a triangle (vertices relative
to the eye) gives E = d . (a_i x a_j), affine in (x, y); a pixel is covered when all three agree in
sign. Coverage needs no near-plane clipping: the edge functions decide. Only the screen box of a
triangle reaching behind the near plane comes from its part in front (its corners there and where
its edges cross the plane), so it spans the tiles that part can cover, not the whole screen: a
triangle crossing the plane beside the view gets no tiles at all. Depth is exact and
perspective-correct: the ray-plane distance along d, whose component along the view axis is 1, so
`depth` is view-space z.

Work is spread over (triangle, 8x8 tile) items, each the pixels of one tile inside the triangle's
pixel box (its corners' projection, a pixel wider each side): a per-triangle count of its items, an
exclusive scan, then a fixed grid of threads strides over all items (the total is read on the device:
no host round-trip, no capacity to overflow). An item finds its triangle and reads it once for the
tile's up to 8 rows. A screen-sized triangle is thus many threads' work, never one thread's, and a
triangle of a few pixels tests a few pixels: a row tests only the span its edge functions allow
(_row_span). Fragments resolve by an atomic minimum on (depth
bits, triangle id): deterministic whatever the order, nearer wins, ties go to the lower triangle id.

Fill rule: top-left on edge functions oriented so that inside is positive; a pixel centre exactly on
an edge shared by two triangles belongs to exactly one of them.

Normal policy (double-sided surfaces, e.g. the open teapot): the G-buffer normal is the triangle's
geometric normal flipped to face the camera; the shading normal is interpolated from the triangle's
corner normals (normals.py) and put on the same side.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from simbench.normals import blend_corner_normals
from simbench.render.bvh.triangles import (
    SceneTriangles,
    corner_normals,
    scene_triangles,
    triangle_material,
    triangle_object,
    triangle_vertices,
)
from simbench.render.frame.types import (
    RENDER_KERNEL_OPTIONS,
    PinholeView,
    pixel_direction,
    pixel_ray_direction,
    screen_point,
    thread_share,
    threads_take_blocks,
)
from simbench.render.passes.material import MaterialTable, albedo_at, material_table
from simbench.scene import Materials, TriangleList

wp.set_module_options(RENDER_KERNEL_OPTIONS)

TILE = 8
# A triangle of this many tiles or more is drawn a row of a tile per unit of work, a smaller one a tile
# per unit: on a GPU the floor's few triangles still fill the threads, and a small triangle's tile is
# found and set up once, not once a row
SPLIT_TILES = 16
NEAR = 1e-3  # metres: fragments nearer than this along the view axis are dropped
# The threads that stride over work items: about one full wave of an H100; on the CPU, where threads run
# one after another, few, since each thread's start and its row of `work` cost as much as a few items.
_ITEM_THREADS = {True: 1 << 18, False: 1 << 6}
EMPTY_FRAGMENT = wp.uint64(0xFFFFFFFFFFFFFFFF)  # a pixel no fragment reached
_INF_BITS = wp.uint32(0x7F800000)  # +inf as float32 bits: an empty depth-map texel


@wp.func
def _edge(view: PinholeView, a: wp.vec3, along: wp.vec3, sign: float) -> wp.vec3:
    """Coefficients (A, B, C) of E(x, y) = A x + B y + C for the edge from eye-relative a along `along`
    (b - a). a x b is taken as a x (b - a): the same plane, without the cancellation of two long,
    nearly parallel vectors, which far from the eye (a directional light's map) tilts the edge's
    plane enough to move it by many texels."""
    m = wp.cross(a, along) * sign
    return wp.vec3(wp.dot(view.dx, m), wp.dot(view.dy, m), wp.dot(view.d0, m))


@wp.func
def _inside(e: wp.vec3, x: float, y: float) -> bool:
    value = e[0] * x + e[1] * y + e[2]
    if value > 0.0:
        return True
    if value < 0.0:
        return False
    return e[0] > 0.0 or (e[0] == 0.0 and e[1] > 0.0)  # top-left rule


@wp.func
def _row_span(e: wp.vec3, y: float, lo: int, hi: int) -> wp.vec2i:
    """The pixels [lo, hi) of row y (centres at px + 0.5) narrowed to where edge e's function can be
    positive, from where it crosses zero, a pixel wider on each side. Narrowed only where the function
    changes along the row by far more than its rounding, so that no pixel the exact test (_inside)
    passes is left out; the pixels kept are tested exactly."""
    c = e[1] * y + e[2]
    if wp.abs(e[0]) <= 1.0e-4 * (wp.abs(e[1] * y) + wp.abs(e[2])):
        return wp.vec2i(lo, hi)
    x = wp.clamp(-c / e[0], float(lo) - 4.0, float(hi) + 4.0)  # where the function is 0
    if e[0] > 0.0:  # inside to the right of x
        return wp.vec2i(wp.max(lo, int(wp.floor(x - 0.5)) - 1), hi)
    return wp.vec2i(lo, wp.min(hi, int(wp.floor(x - 0.5)) + 2))


@wp.func
def _grow_to_point(view: PinholeView, box: wp.vec4, a: wp.vec3, z: float) -> wp.vec4:
    """`box` (x0, y0, x1, y1, pixels) grown to hold the projection of eye-relative a at view depth z > 0."""
    s = screen_point(view, a, z)
    return wp.vec4(wp.min(box[0], s[0]), wp.min(box[1], s[1]), wp.max(box[2], s[0]), wp.max(box[3], s[1]))


@wp.func
def _grow_by_corner(view: PinholeView, box: wp.vec4, a: wp.vec3, z: float) -> wp.vec4:
    if z < NEAR:
        return box
    return _grow_to_point(view, box, a, z)


@wp.func
def _grow_by_near_crossing(view: PinholeView, box: wp.vec4, a: wp.vec3, za: float, b: wp.vec3, zb: float) -> wp.vec4:
    """Grow by the point where edge a-b crosses the near plane, if it does."""
    if (za < NEAR) == (zb < NEAR):
        return box
    return _grow_to_point(view, box, a + (b - a) * ((NEAR - za) / (zb - za)), NEAR)


@wp.struct
class TriangleSetup:
    """Per triangle of a draw (its index in the draw's range): its edge functions, the tiles of its
    screen box, and its units of work: a unit each tile, or a unit each row of each tile for a triangle
    of SPLIT_TILES tiles or more (_units_per_tile); their count and, after a scan, where its units
    start. A tile row tests only the pixels of the triangle's own box, a pixel wider on each side than
    where its corners project (rounding), so a small triangle tests a few pixels, not its tiles' 64."""

    edges: wp.array2d(dtype=wp.vec3)
    pixel_box: wp.array(dtype=wp.vec4i)  # the pixels (first x, first y, last x, last y) its centres can cover
    tile_box: wp.array(dtype=wp.vec4i)
    unit_count: wp.array(dtype=wp.int32)
    unit_offset: wp.array(dtype=wp.int32)


@wp.func
def _tiles_of(tile_box: wp.vec4i, pixel_box: wp.vec4i) -> int:
    """A triangle's (triangle, tile) items: the tiles its pixel box reaches, whose rows may start a row
    above its tile box."""
    return (tile_box[2] - tile_box[0]) * (pixel_box[3] // TILE - pixel_box[1] // TILE + 1)


@wp.func
def _units_per_tile(tiles: int) -> int:
    """A triangle's units of work per tile: a unit a row where it has SPLIT_TILES tiles or more, else a
    unit a tile."""
    return wp.where(tiles >= SPLIT_TILES, TILE, 1)


@wp.kernel
def _setup_kernel(
    # Model:
    view: PinholeView,
    # Data in:
    tris: SceneTriangles,
    # In:
    first: int,  # the draw's first global triangle
    tiles_x: int,
    tiles_y: int,
    # Data out:
    setup: TriangleSetup,
    dirty: wp.array(dtype=wp.int32),  # per tile, set to 1 where a triangle's box reaches (empty: not kept)
):
    """Per triangle: oriented edge functions and the tiles its screen box overlaps."""
    tri = wp.tid()
    edges = setup.edges
    unit_count = setup.unit_count
    v0, v1, v2 = triangle_vertices(tris, first + tri)
    a0 = v0 - view.eye
    a1 = v1 - view.eye
    a2 = v2 - view.eye
    det = wp.dot(a0, wp.cross(v1 - v0, v2 - v0))  # a0 . (a1 x a2), without cancellation (see _edge)
    z0 = wp.dot(a0, view.forward)
    z1 = wp.dot(a1, view.forward)
    z2 = wp.dot(a2, view.forward)
    unit_count[tri] = 0
    if det == 0.0 or (z0 < NEAR and z1 < NEAR and z2 < NEAR):
        return  # edge-on, or wholly behind the near plane: nothing to draw
    sign = wp.where(det > 0.0, 1.0, -1.0)
    edges[tri, 0] = _edge(view, a1, v2 - v1, sign)  # zero on edge v1-v2: weight of v0
    edges[tri, 1] = _edge(view, a2, v0 - v2, sign)
    edges[tri, 2] = _edge(view, a0, v1 - v0, sign)
    # screen box of the part in front of the near plane: its corners, and where edges cross the plane
    box = wp.vec4(wp.inf, wp.inf, -wp.inf, -wp.inf)
    box = _grow_by_corner(view, box, a0, z0)
    box = _grow_by_corner(view, box, a1, z1)
    box = _grow_by_corner(view, box, a2, z2)
    box = _grow_by_near_crossing(view, box, a0, z0, a1, z1)
    box = _grow_by_near_crossing(view, box, a1, z1, a2, z2)
    box = _grow_by_near_crossing(view, box, a2, z2, a0, z0)
    x0 = wp.max(box[0], 0.0)
    y0 = wp.max(box[1], 0.0)
    x1 = wp.min(box[2], float(view.width))
    y1 = wp.min(box[3], float(view.height))
    if x0 >= x1 or y0 >= y1:
        return
    tx0 = int(x0) // TILE
    ty0 = int(y0) // TILE
    tx1 = wp.min((int(x1) + TILE) // TILE, tiles_x)  # exclusive
    ty1 = wp.min((int(y1) + TILE) // TILE, tiles_y)
    pixels = wp.vec4i(wp.max(int(x0) - 1, 0), wp.max(int(y0) - 1, 0), wp.min(int(x1) + 1, view.width - 1),
                      wp.min(int(y1) + 1, view.height - 1))
    setup.pixel_box[tri] = pixels
    tile_box = wp.vec4i(tx0, ty0, tx1, ty1)
    setup.tile_box[tri] = tile_box
    if dirty.shape[0] > 0:
        for ty in range(ty0, ty1):
            for tx in range(tx0, tx1):
                dirty[ty * tiles_x + tx] = 1
    tiles = _tiles_of(tile_box, pixels)
    unit_count[tri] = tiles * _units_per_tile(tiles)


@wp.func_native("""
union { wp::float32 f; wp::uint32 u; } bits;
bits.f = x;
return bits.u;
""")
def _float_bits(x: wp.float32) -> wp.uint32: ...


@wp.func_native("""
union { wp::uint32 u; wp::float32 f; } bits;
bits.u = x;
return bits.f;
""")
def float_from_bits(x: wp.uint32) -> wp.float32:
    """The float32 whose bits are x (depth maps keep depths as bits: for positive floats the unsigned
    order is the float order, so an atomic minimum of the bits is the nearest depth)."""
    ...


@wp.func
def _owner_of_unit(unit_offset: wp.array(dtype=wp.int32), n: int, unit: int) -> int:
    """The triangle whose range of units holds `unit` (last offset <= unit), by binary search."""
    lo = int(0)
    hi = n - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if unit_offset[mid] <= unit:
            lo = mid
        else:
            hi = mid - 1
    return lo


def _fragment_kernel_for(in_blocks: bool) -> wp.Kernel:
    """The fragment kernel. Its threads stride over the draw's units of work (TriangleSetup): a tile of
    a small triangle, a row of a tile of a large one, since a GPU's threads each waiting on a whole tile
    of the floor's pixels in turn would keep too few in flight, and a small triangle's row is too little
    work for the search that finds its triangle. A draw of so few units that a row of each would not
    fill the threads (the dynamic list of a few objects over kept layers) spreads a tile unit's rows
    over threads of their own, a row each. Or, `in_blocks`, each thread takes a block of consecutive
    units (types.threads_take_blocks): then a unit's triangle is the last unit's or a later one, found
    by stepping on rather than by a search."""

    @wp.kernel
    def _fragment_kernel(
        # Model:
        view: PinholeView,
        # Data in:
        tris: SceneTriangles,
        setup: TriangleSetup,
        # In:
        first: int,  # the draw's first global triangle...
        count: int,  # ...and its number of triangles
        depth_only: int,
        slot: int,  # the draw's row of `work`
        # Data out:
        fragments: wp.array(dtype=wp.uint64),
        depth_bits: wp.array(dtype=wp.uint32),
        work: wp.array2d(dtype=wp.vec3i),  # [slot, thread]: tiles, pixels tested, fragments written
    ):
        """Each thread takes its share of the units and tests the pixels of their rows that lie in the
        triangle's pixel box; a fragment goes into `fragments` as a (depth, global triangle) key or,
        `depth_only`, into `depth_bits` as its depth. A (triangle, tile) item counts as a tile where its
        first row is tested."""
        unit_offset = setup.unit_offset
        total = unit_offset[count - 1] + setup.unit_count[count - 1]
        threads = work.shape[1]  # a thread a column of work
        spread = int(1)  # threads a unit's rows are shared among
        if wp.static(not in_blocks) and total * TILE <= threads:
            spread = TILE
        share = thread_share(wp.tid(), total * spread, threads, wp.static(int(in_blocks)))
        tiles = int(0)
        tested = int(0)
        written = int(0)
        tri = int(-1)
        held = int(-1)  # the triangle whose setup is held below
        box = wp.vec4i()
        pixels = wp.vec4i()
        per_tile = int(1)
        e0 = wp.vec3()
        e1 = wp.vec3()
        e2 = wp.vec3()
        n = wp.vec3()
        plane = float(0.0)
        for shared in range(share[0], share[1], share[2]):
            unit = shared // spread
            if wp.static(in_blocks) and tri >= 0:
                while tri + 1 < count and unit_offset[tri + 1] <= unit:
                    tri += 1
            else:
                tri = _owner_of_unit(unit_offset, count, unit)
            if tri != held:  # in blocks, consecutive units mostly share their triangle
                held = tri
                box = setup.tile_box[tri]
                pixels = setup.pixel_box[tri]
                per_tile = _units_per_tile(_tiles_of(box, pixels))
                e0 = setup.edges[tri, 0]
                e1 = setup.edges[tri, 1]
                e2 = setup.edges[tri, 2]
                v0, v1, v2 = triangle_vertices(tris, first + tri)
                n = wp.cross(v1 - v0, v2 - v0)
                plane = wp.dot(n, v0 - view.eye)
            sharers = wp.where(per_tile == 1, spread, 1)  # a row unit is not split further
            part = shared % spread
            if part >= sharers:
                continue
            k = (unit - unit_offset[tri]) // per_tile  # the item: the triangle's k-th tile
            rows = TILE // (per_tile * sharers)
            first_row = ((unit - unit_offset[tri]) % per_tile) * (TILE // per_tile) + part * rows
            if first_row == 0:
                tiles += 1
            w = box[2] - box[0]
            tx = box[0] + k % w
            ty = pixels[1] // TILE + k // w
            columns = wp.vec2i(wp.max(tx * TILE, pixels[0]), wp.min(tx * TILE + TILE, pixels[2] + 1))
            row = ty * TILE + first_row
            for py in range(wp.max(row, pixels[1]), wp.min(row + rows, pixels[3] + 1)):
                y = float(py) + 0.5
                span = _row_span(e0, y, columns[0], columns[1])
                span = _row_span(e1, y, span[0], span[1])
                span = _row_span(e2, y, span[0], span[1])
                for px in range(span[0], span[1]):
                    x = float(px) + 0.5
                    tested += 1
                    if _inside(e0, x, y) and _inside(e1, x, y) and _inside(e2, x, y):
                        depth = plane / wp.dot(n, pixel_ray_direction(view, x, y))
                        if depth > NEAR:
                            written += 1
                            if depth_only != 0:
                                wp.atomic_min(depth_bits, py * view.width + px, _float_bits(depth))
                            else:
                                key = (wp.uint64(_float_bits(depth)) << wp.uint64(32)) | wp.uint64(first + tri)
                                wp.atomic_min(fragments, py * view.width + px, key)
        work[slot, wp.tid()] = wp.vec3i(tiles, tested, written)

    return _fragment_kernel


_FRAGMENT_KERNELS = {in_blocks: _fragment_kernel_for(in_blocks) for in_blocks in (False, True)}


@wp.kernel
def _clear_depth_kernel(
    # Data out:
    depth_bits: wp.array(dtype=wp.uint32),
):
    depth_bits[wp.tid()] = _INF_BITS


@wp.struct
class GBuffer:
    """Per pixel (row-major, H x W). `triangle` is global: static ids first, then num_static + dynamic."""

    depth: wp.array(dtype=wp.float32)  # view-space z; inf where nothing was drawn (the point: surface_point)
    normal: wp.array(dtype=wp.vec3)  # geometric, facing the camera: ray offsets, back faces
    shading_normal: wp.array(dtype=wp.vec3)  # interpolated (normals.py), on the geometric one's side
    reflectivity: wp.array(dtype=wp.float32)  # 0 where nothing was drawn: only a drawn pixel reflects
    object: wp.array(dtype=wp.int32)  # -1: background
    triangle: wp.array(dtype=wp.int32)  # -1: background


@wp.func
def surface_point(view: PinholeView, depth: float, pixel: int) -> wp.vec3:
    """The point a pixel shows at view depth `depth`: the G-buffer keeps the depth alone, and every pass
    recomputes the point with this one formula, so all see the same floats."""
    return view.eye + depth * pixel_direction(view, pixel)


@wp.kernel
def _surface_points_kernel(
    # Model:
    view: PinholeView,
    # Data in:
    depth: wp.array(dtype=wp.float32),
    # Data out:
    points: wp.array(dtype=wp.vec3),
):
    pixel = wp.tid()
    points[pixel] = surface_point(view, depth[pixel], pixel)


def surface_points(view: PinholeView, gbuffer: GBuffer) -> np.ndarray:
    """Every pixel's point as the passes compute it (inf where nothing was drawn), for tools and tests."""
    depth = gbuffer.depth
    points = wp.empty(depth.shape[0], dtype=wp.vec3, device=depth.device)
    wp.launch(_surface_points_kernel, depth.shape[0], inputs=[view, depth], outputs=[points], device=depth.device)
    return points.numpy()


@wp.struct
class HeldTriangle:
    """What resolving a fragment reads and derives of its triangle, the same for every pixel it covers: a
    thread that resolves several pixels (direct.py: a tile's column) reads it again only where the
    triangle changes."""

    triangle: int  # global; -1: none held
    v0: wp.vec3
    v1: wp.vec3
    v2: wp.vec3
    plane: wp.vec3  # (v1 - v0) x (v2 - v0)
    plane_offset: float  # plane . (v0 - eye): over plane . d, the depth of the pixel of direction d
    normal: wp.vec3  # the plane's unit normal (each pixel turns it to face the camera)
    n0: wp.vec3  # the corner normals (normals.py)
    n1: wp.vec3
    n2: wp.vec3
    object: int
    reflectivity: float
    albedo: wp.vec3  # the material's (material.albedo_at)
    checker_albedo: wp.vec3
    checker_size: float


@wp.func
def hold_triangle(view: PinholeView, tris: SceneTriangles, materials: MaterialTable, tri: int) -> HeldTriangle:
    """Global triangle `tri` as resolving its fragments seen through `view` needs it."""
    held = HeldTriangle()
    held.triangle = tri
    v0, v1, v2 = triangle_vertices(tris, tri)
    held.v0 = v0
    held.v1 = v1
    held.v2 = v2
    plane = wp.cross(v1 - v0, v2 - v0)
    held.plane = plane
    held.plane_offset = wp.dot(plane, v0 - view.eye)
    held.normal = wp.normalize(plane)
    n0, n1, n2 = corner_normals(tris, tri)
    held.n0 = n0
    held.n1 = n1
    held.n2 = n2
    mat = triangle_material(tris, tri)
    held.object = triangle_object(tris, tri)
    held.reflectivity = materials.reflectivity[mat]
    held.albedo = materials.albedo[mat]
    held.checker_albedo = materials.checker_albedo[mat]
    held.checker_size = materials.checker_size[mat]
    return held


@wp.func
def write_background(pixel: int, gbuffer: GBuffer):
    """The G-buffer of a pixel no fragment reached."""
    gbuffer.depth[pixel] = wp.inf
    gbuffer.object[pixel] = -1
    gbuffer.triangle[pixel] = -1
    gbuffer.reflectivity[pixel] = 0.0


@wp.func
def resolve_held(view: PinholeView, pixel: int, held: HeldTriangle, gbuffer: GBuffer):
    """The G-buffer of a pixel whose nearest fragment is of the held triangle, written; returns (point,
    geometric normal facing the camera, shading normal)."""
    d = pixel_direction(view, pixel)
    depth = held.plane_offset / wp.dot(held.plane, d)
    n = held.normal
    if wp.dot(n, d) > 0.0:
        n = -n
    p = surface_point(view, depth, pixel)
    ns = blend_corner_normals(held.n0, held.n1, held.n2, held.v0, held.v1, held.v2, p, n)
    gbuffer.depth[pixel] = depth
    gbuffer.normal[pixel] = n
    gbuffer.shading_normal[pixel] = ns
    gbuffer.reflectivity[pixel] = held.reflectivity
    gbuffer.object[pixel] = held.object
    gbuffer.triangle[pixel] = held.triangle
    return p, n, ns


@wp.func
def fragment_triangle(key: wp.uint64) -> int:
    """The global triangle of a fragment's key; -1 for EMPTY_FRAGMENT."""
    if key == EMPTY_FRAGMENT:
        return -1
    return int(key & wp.uint64(0xFFFFFFFF))


@wp.func
def stored_surface(view: PinholeView, pixel: int, tris: SceneTriangles, gbuffer: GBuffer):
    """(drawn, point, geometric normal, shading normal, object, material) of a pixel, read from a G-buffer
    already resolved."""
    tri = gbuffer.triangle[pixel]
    if tri < 0:
        return False, wp.vec3(0.0), wp.vec3(0.0), wp.vec3(0.0), -1, -1
    return (True, surface_point(view, gbuffer.depth[pixel], pixel), gbuffer.normal[pixel],
            gbuffer.shading_normal[pixel], gbuffer.object[pixel], triangle_material(tris, tri))


@wp.kernel
def _resolve_kernel(
    # Model:
    view: PinholeView,
    # Data in:
    tris: SceneTriangles,
    materials: MaterialTable,
    # Data out:
    fragments: wp.array(dtype=wp.uint64),  # read, then reset: ready for the next frame
    gbuffer: GBuffer,
):
    pixel = wp.tid()
    tri = fragment_triangle(fragments[pixel])
    fragments[pixel] = EMPTY_FRAGMENT
    if tri < 0:
        write_background(pixel, gbuffer)
    else:
        resolve_held(view, pixel, hold_triangle(view, tris, materials, tri), gbuffer)


@wp.kernel
def _albedo_kernel(
    # Model:
    view: PinholeView,
    # Data in:
    tris: SceneTriangles,
    materials: MaterialTable,
    gbuffer: GBuffer,
    # Data out:
    albedo: wp.array(dtype=wp.vec3),
):
    pixel = wp.tid()
    drawn, p, _n, _ns, _obj, mat = stored_surface(view, pixel, tris, gbuffer)
    albedo[pixel] = wp.vec3(0.0)
    if drawn:
        albedo[pixel] = albedo_at(materials, mat, p)


@wp.func
def tile_of(pixel: int, width: int, tiles_x: int) -> int:
    return (pixel // width) // TILE * tiles_x + (pixel % width) // TILE


@wp.func
def _tile_row(t: int, width: int, height: int, tiles_x: int) -> wp.vec3i:
    """Thread t's part of a restore: one row of one tile, as (its tile, first pixel, last pixel + 1);
    threads side by side take a row's tiles side by side."""
    y = t // tiles_x
    x0 = (t % tiles_x) * TILE
    return wp.vec3i((y // TILE) * tiles_x + t % tiles_x, y * width + x0, y * width + wp.min(x0 + TILE, width))


@wp.kernel
def _restore_keys_kernel(
    # Data in:
    layer: wp.array(dtype=wp.uint64),  # the kept static layer's fragment keys
    was_dirty: wp.array(dtype=wp.int32),
    # In:
    width: int,
    tiles_x: int,
    # Data out:
    target: wp.array(dtype=wp.uint64),
):
    """The kept static layer back into the tiles the dynamic list reached last frame, a tile's row a
    thread (so a tile the list left alone costs a thread one read of its flag)."""
    row = _tile_row(wp.tid(), width, target.shape[0] // width, tiles_x)
    if was_dirty[row[0]] != 0:
        for pixel in range(row[1], row[2]):
            target[pixel] = layer[pixel]


@wp.kernel
def _restore_depth_kernel(
    # Data in:
    layer: wp.array(dtype=wp.uint32),  # the kept static layer's depth bits
    was_dirty: wp.array(dtype=wp.int32),
    # In:
    width: int,
    tiles_x: int,
    # Data out:
    target: wp.array(dtype=wp.uint32),
):
    """As _restore_keys_kernel, for a depth map. Two kernels, not two overloads of one generic kernel: with
    overloads, frames replayed from a graph captured on Warp's CPU device (1.20) restored wrong keys."""
    row = _tile_row(wp.tid(), width, target.shape[0] // width, tiles_x)
    if was_dirty[row[0]] != 0:
        for pixel in range(row[1], row[2]):
            target[pixel] = layer[pixel]


@wp.struct
class FrameFragments:
    """A frame's fragments for its resolve: each pixel's nearest key (reset by the resolve, unless drawn
    over a kept layer, whose keys stay) and, over a kept layer, the tiles to resolve (those the dynamic
    list reached last frame or in this one; empty arrays otherwise); the other tiles' G-buffer is the
    kept layer's."""

    keys: wp.array(dtype=wp.uint64)  # per pixel: (depth bits, triangle), EMPTY_FRAGMENT where none
    was_dirty: wp.array(dtype=wp.int32)
    is_dirty: wp.array(dtype=wp.int32)
    tiles_x: int


@wp.func
def resolves_pixel(fragments: FrameFragments, pixel: int, width: int) -> bool:
    """Whether the frame resolves the pixel from its fragment: always, but over a kept layer only in the
    tiles the dynamic list reached in this frame or the last (elsewhere the kept G-buffer stands)."""
    if fragments.was_dirty.shape[0] == 0:
        return True
    tile = tile_of(pixel, width, fragments.tiles_x)
    return fragments.was_dirty[tile] != 0 or fragments.is_dirty[tile] != 0


class _Draw:
    """A range of the global triangle list, drawn with its own setup (views of the shared scratch)."""

    def __init__(self, first: int, count: int, scratch: TriangleSetup, slot: int):
        self.first, self.count, self.slot = first, count, slot
        self.setup = TriangleSetup()
        self.setup.edges = scratch.edges[:max(count, 1)]
        self.setup.pixel_box = scratch.pixel_box[:max(count, 1)]
        self.setup.tile_box = scratch.tile_box[:max(count, 1)]
        self.setup.unit_count = scratch.unit_count[:max(count, 1)]
        self.setup.unit_offset = scratch.unit_offset[:max(count, 1)]


class Rasterizer:
    """Draws two triangle lists (fixed topology; their vertex buffers may change between frames) into
    each pixel's nearest fragment and its G-buffer at one resolution, or into `targets` depth maps
    (`depth_only`: shadow maps); owns the per-triangle scratch and, unless depth_only, the fragments and
    the G-buffer.

    A draw takes the whole scene (`draw`, `rasterize_depth`) or only the dynamic list over a layer of the
    static list's fragments drawn before (`draw_static_layer`, `draw_over`, and their depth-only twins):
    the nearest fragment is the same either way, so the result is too. The frame's resolve of the
    fragments into the G-buffer is the direct-light pass's (direct.py: it shades each pixel as it
    resolves it); `rasterize` draws and resolves alone, for tools and tests. Over a kept layer, only the
    8x8 tiles the dynamic list reached in this frame or the last are touched: the last frame's get the
    static layer back, the dynamic list is drawn, and only those tiles are resolved (`FrameFragments`);
    every other tile's G-buffer still holds the static layer's. `dirty[target, 0, tile]` says which
    tiles the last frame reached, `dirty[target, 1, tile]` which this one does (moved along on the
    device, so a captured graph replays it right).
    `work[slot, thread]` holds each draw's counts (tiles, pixels tested, fragments written): slot
    `target` for a frame's draw, `targets + target` for its static layer's."""

    def __init__(self, size: tuple[int, int], static: TriangleList, dynamic: TriangleList, materials: Materials,
                 depth_only: bool = False, targets: int = 1):
        self.width, self.height = size
        self.device = dev = static.points.device
        self.num_static, self.num_dynamic = static.num_triangles, dynamic.num_triangles
        self._triangles = scene_triangles(static, dynamic)  # built once: the frame loop passes them as they are
        self._materials = material_table(materials)
        n = max(self.num_static + self.num_dynamic, 1)
        pixels = self.width * self.height
        self.tiles_x = (self.width + TILE - 1) // TILE
        self.tiles_y = (self.height + TILE - 1) // TILE
        scratch = TriangleSetup()
        scratch.edges = wp.zeros((n, 3), dtype=wp.vec3, device=dev)
        scratch.pixel_box = wp.zeros(n, dtype=wp.vec4i, device=dev)
        scratch.tile_box = wp.zeros(n, dtype=wp.vec4i, device=dev)
        scratch.unit_count = wp.zeros(n, dtype=wp.int32, device=dev)
        scratch.unit_offset = wp.zeros(n, dtype=wp.int32, device=dev)
        self._scratch = scratch
        self._draws: dict[tuple[int, int, int], _Draw] = {}
        self.targets = targets
        self.work = wp.zeros((2 * targets, _ITEM_THREADS[dev.is_cuda]), dtype=wp.vec3i, device=dev)
        self.dirty = wp.zeros((targets, 2, self.tiles_x * self.tiles_y), dtype=wp.int32, device=dev)
        self._kept: list[wp.array | None] = [None] * targets  # each target's static layer, once drawn
        # (depth, triangle) keys, reset by the G-buffer resolve; a depth-only rasterizer writes its target
        self._fragments = wp.full(0 if depth_only else pixels, EMPTY_FRAGMENT, dtype=wp.uint64, device=dev)
        self._no_depth = wp.zeros(0, dtype=wp.uint32, device=dev)
        self._no_tiles = wp.zeros(0, dtype=wp.int32, device=dev)
        self.gbuffer = None
        if not depth_only:
            self.gbuffer = GBuffer()
            self.gbuffer.depth = wp.zeros(pixels, dtype=wp.float32, device=dev)
            self.gbuffer.normal = wp.zeros(pixels, dtype=wp.vec3, device=dev)
            self.gbuffer.shading_normal = wp.zeros(pixels, dtype=wp.vec3, device=dev)
            self.gbuffer.reflectivity = wp.zeros(pixels, dtype=wp.float32, device=dev)
            self.gbuffer.object = wp.zeros(pixels, dtype=wp.int32, device=dev)
            self.gbuffer.triangle = wp.zeros(pixels, dtype=wp.int32, device=dev)

    def _draw_of(self, first: int, count: int, slot: int) -> _Draw:
        """The draw of global triangles [first, first + count), counted in work row `slot` (made once)."""
        key = (first, count, slot)
        if key not in self._draws:
            self._draws[key] = _Draw(first, count, self._scratch, slot)
        return self._draws[key]

    def _whole(self, target: int) -> _Draw:
        return self._draw_of(0, self.num_static + self.num_dynamic, target)

    def _static(self, target: int) -> _Draw:
        return self._draw_of(0, self.num_static, self.targets + target)

    def _dynamic(self, target: int) -> _Draw:
        return self._draw_of(self.num_static, self.num_dynamic, target)

    def _draw(self, view: PinholeView, draw: _Draw, depth_bits: wp.array | None = None,
              dirty: wp.array | None = None) -> None:
        """The nearest fragment of every pixel over the draw's triangles, as keys into the fragments
        (or as depth bits into `depth_bits`): two launches and a scan; `dirty` gets a 1 for every tile
        a triangle's box reaches."""
        if draw.count == 0:
            self.work[draw.slot].zero_()
            return
        tris = self._triangles
        wp.launch(_setup_kernel, draw.count, inputs=[view, tris, draw.first, self.tiles_x, self.tiles_y],
                  outputs=[draw.setup, self._no_tiles if dirty is None else dirty], device=self.device)
        wp.utils.array_scan(draw.setup.unit_count, draw.setup.unit_offset, inclusive=False)
        depth_only = depth_bits is not None
        wp.launch(_FRAGMENT_KERNELS[threads_take_blocks(self.device)], self.work.shape[1],
                  inputs=[view, tris, draw.setup, draw.first, draw.count, int(depth_only), draw.slot],
                  outputs=[self._fragments, depth_bits if depth_only else self._no_depth, self.work],
                  device=self.device)

    def _resolve(self, view: PinholeView) -> GBuffer:
        if self.gbuffer is None:
            raise ValueError("this rasterizer was made depth_only: use rasterize_depth")
        wp.launch(_resolve_kernel, self.width * self.height, inputs=[view, self._triangles, self._materials],
                  outputs=[self._fragments, self.gbuffer], device=self.device)
        return self.gbuffer

    def _advance(self, target: int) -> tuple[wp.array, wp.array]:
        """(the tiles the dynamic list reached last frame, this frame's: cleared, to be marked)."""
        was, now = self.dirty[target, 0], self.dirty[target, 1]
        wp.copy(was, now)
        now.zero_()
        return was, now

    def _restore(self, target: int, was: wp.array, image: wp.array) -> None:
        """The static layer back into the tiles of `image` the dynamic list reached last frame."""
        kernel = _restore_keys_kernel if image.dtype == wp.uint64 else _restore_depth_kernel
        wp.launch(kernel, self.tiles_x * self.height, inputs=[self._kept[target], was, self.width, self.tiles_x],
                  outputs=[image], device=self.device)

    def draw(self, view: PinholeView) -> None:
        """Both lists' nearest fragment in every pixel (the frame's resolve is direct.py's): no
        allocation, no host synchronisation."""
        self._draw(view, self._whole(0))

    def rasterize(self, view: PinholeView) -> GBuffer:
        """Both lists drawn and resolved into the G-buffer (tools and tests; a frame resolves as it shades)."""
        self.draw(view)
        return self._resolve(view)

    def fragments(self, over_static: bool = False) -> FrameFragments:
        """What the frame's resolve reads after `draw` (or, `over_static`, after `draw_over`)."""
        if self.gbuffer is None:
            raise ValueError("this rasterizer was made depth_only: it has no fragments")
        out = FrameFragments()
        out.keys, out.tiles_x = self._fragments, self.tiles_x
        out.was_dirty, out.is_dirty = (self.dirty[0, 0], self.dirty[0, 1]) if over_static else (self._no_tiles,) * 2
        return out

    def albedo(self, view: PinholeView) -> np.ndarray:
        """Every pixel's albedo as the passes shade it (0 where nothing was drawn), for tools and tests."""
        out = wp.empty(self.width * self.height, dtype=wp.vec3, device=self.device)
        wp.launch(_albedo_kernel, out.shape[0], inputs=[view, self._triangles, self._materials, self.gbuffer],
                  outputs=[out], device=self.device)
        return out.numpy()

    def draw_static_layer(self, view: PinholeView) -> GBuffer:
        """The static list's fragments from `view`, kept for `draw_over`; returns the G-buffer of the
        static list alone, which the tiles no dynamic triangle reaches keep."""
        if self._kept[0] is None:
            self._kept[0] = wp.empty_like(self._fragments)
        self._fragments.fill_(EMPTY_FRAGMENT)  # over a kept layer the frames leave their keys in
        self._draw(view, self._static(0))
        wp.copy(self._kept[0], self._fragments)
        self._resolve(view)
        wp.copy(self._fragments, self._kept[0])  # the resolve emptied them
        self.dirty[0].zero_()
        return self.gbuffer

    def draw_over(self, view: PinholeView) -> None:
        """The dynamic list's fragments over the kept static layer (`draw_static_layer`, from the same
        view), in the tiles it reached in this frame or the last; those tiles are then resolved."""
        was, now = self._advance(0)
        self._restore(0, was, self._fragments)
        self._draw(view, self._dynamic(0), dirty=now)

    def rasterize_depth(self, view: PinholeView, depth_bits: wp.array, target: int = 0) -> None:
        """Draw both lists' view depth into `depth_bits` (H*W uint32: float32 bits, +inf where nothing was
        drawn; read with `float_from_bits`). The atomic minimum writes the map itself: no resolve pass."""
        wp.launch(_clear_depth_kernel, self.width * self.height, outputs=[depth_bits], device=self.device)
        self._draw(view, self._whole(target), depth_bits)

    def draw_static_depth(self, view: PinholeView, depth_bits: wp.array, target: int = 0) -> None:
        """The static list's view depth, kept for `rasterize_depth_over` into `depth_bits` (which gets it)."""
        if self._kept[target] is None:
            self._kept[target] = wp.empty_like(depth_bits)
        kept = self._kept[target]
        wp.launch(_clear_depth_kernel, self.width * self.height, outputs=[kept], device=self.device)
        self._draw(view, self._static(target), kept)
        wp.copy(depth_bits, kept)
        self.dirty[target].zero_()

    def restore_static_depth(self, depth_bits: wp.array, target: int = 0) -> None:
        """`depth_bits` = the kept static depth (`draw_static_depth`), every texel."""
        wp.copy(depth_bits, self._kept[target])

    def rasterize_depth_over(self, view: PinholeView, depth_bits: wp.array, target: int = 0) -> None:
        """The kept static depth (`draw_static_depth`, same view) with the dynamic list drawn over it,
        in the tiles it reached in this frame or the last."""
        was, now = self._advance(target)
        self._restore(target, was, depth_bits)
        self._draw(view, self._dynamic(target), depth_bits, dirty=now)


class RasterPass:
    """Each pixel's nearest fragment of both lists, seen from the camera (`over_static`: the dynamic
    list drawn over the kept static layer); the direct-light pass resolves them."""

    name = "raster"

    def __init__(self, raster: Rasterizer, view: PinholeView, over_static: bool = False):
        self.raster, self.view, self.over_static = raster, view, over_static

    def run(self, mode: str) -> None:
        if self.over_static:
            self.raster.draw_over(self.view)
        else:
            self.raster.draw(self.view)
