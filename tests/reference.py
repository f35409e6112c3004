"""Independent references for tests: brute-force ray casting in float64 numpy (Möller–Trumbore)."""

from __future__ import annotations

import numpy as np

from simbench.render.frame.pixel_list import WARP_TILE_HEIGHT, WARP_TILE_WIDTH


def brute_force_closest(vertices: np.ndarray, faces: np.ndarray, origins: np.ndarray, directions: np.ndarray,
                        max_t: float = np.inf, chunk: int = 128):
    """Nearest hit of every ray against every triangle, both faces, t in (0, max_t).

    Returns (t, triangle, u, v, edge_margin): edge_margin is the hit's smallest barycentric
    coordinate relative to the triangle, to tell hits that graze an edge (where float32 tests may
    legitimately disagree) from clear ones.
    """
    v0 = vertices[faces[:, 0]].astype(np.float64)
    e1 = vertices[faces[:, 1]].astype(np.float64) - v0
    e2 = vertices[faces[:, 2]].astype(np.float64) - v0
    n = len(origins)
    best_t = np.full(n, np.inf)
    best_tri = np.full(n, -1, np.int64)
    best_u = np.zeros(n)
    best_v = np.zeros(n)
    margin = np.full(n, np.inf)
    # Component arrays (rays x triangles) rather than (rays, triangles, 3) cross products: the same
    # float64 Moller-Trumbore, several times faster in numpy.
    (ax, ay, az), (bx, by, bz), (cx, cy, cz) = (x.T[:, None, :] for x in (v0, e1, e2))
    for start in range(0, n, chunk):
        ox, oy, oz = origins[start:start + chunk].astype(np.float64).T[:, :, None]
        dx, dy, dz = directions[start:start + chunk].astype(np.float64).T[:, :, None]
        px, py, pz = dy * cz - dz * cy, dz * cx - dx * cz, dx * cy - dy * cx  # d x e2
        det = px * bx + py * by + pz * bz
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            sx, sy, sz = ox - ax, oy - ay, oz - az
            u = (sx * px + sy * py + sz * pz) * inv
            qx, qy, qz = sy * bz - sz * by, sz * bx - sx * bz, sx * by - sy * bx  # s x e1
            v = (dx * qx + dy * qy + dz * qz) * inv
            t_plane = (cx * qx + cy * qy + cz * qz) * inv
            w = 1 - u - v
        ok = (det != 0) & (u >= 0) & (v >= 0) & (w >= 0) & (t_plane > 0) & (t_plane < max_t)
        t = np.where(ok, t_plane, np.inf)
        k = np.argmin(t, axis=1)
        rows = np.arange(len(k))
        sl = slice(start, start + chunk)
        best_t[sl] = t[rows, k]
        hit = np.isfinite(best_t[sl])
        best_tri[sl] = np.where(hit, k, -1)
        uu, vv = u[rows, k], v[rows, k]
        best_u[sl] = np.where(hit, uu, 0)
        best_v[sl] = np.where(hit, vv, 0)
        with np.errstate(invalid="ignore"):
            margin[sl] = np.where(hit, np.fmin(np.fmin(uu, vv), 1 - uu - vv), np.inf)
        # A ray that passes within a hair of another triangle's edge nearer than its hit is ambiguous too.
        near_edge = (det != 0) & (t_plane > 0) & (t_plane < max_t) & ~ok
        near_edge &= np.fmin(np.fmin(u, v), w) > -1e-5
        closer = np.where(near_edge, t_plane, np.inf)
        ambiguous = (closer < best_t[sl][:, None]).any(axis=1)
        margin[sl] = np.where(ambiguous, 0.0, margin[sl])
    return best_t, best_tri, best_u, best_v, margin


def brute_force_coverage(vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray, directions: np.ndarray):
    """Every (ray, triangle) pair of rays from one origin, in float64: the distance along the ray to the
    triangle's plane (inf where the plane is not ahead or is edge-on) and the pair's smallest
    barycentric coordinate (>= 0: the ray passes inside the triangle; near 0: it grazes an edge)."""
    v0 = vertices[faces[:, 0]].astype(np.float64)
    e1 = vertices[faces[:, 1]].astype(np.float64) - v0
    e2 = vertices[faces[:, 2]].astype(np.float64) - v0
    d = directions.astype(np.float64)[:, None, :]
    p = np.cross(d, e2[None])
    det = np.einsum("rtk,tk->rt", p, e1)
    s = origin.astype(np.float64)[None] - v0
    q = np.cross(s, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.einsum("rtk,tk->rt", p, s) / det
        v = np.einsum("rk,tk->rt", directions.astype(np.float64), q) / det
        t = np.einsum("tk,tk->t", e2, q)[None] / det
    t = np.where((det != 0) & (t > 0), t, np.inf)
    return t, np.fmin(np.fmin(u, v), 1 - u - v)


def warp_tile_lanes(width: int, height: int, tile_width: int = WARP_TILE_WIDTH,
                    tile_height: int = WARP_TILE_HEIGHT) -> np.ndarray:
    """Per pixel (row-major) its lane when the screen is walked tile by tile (tiles row by row, each
    tile's pixels row by row, lanes past the screen's edge skipped but counted)."""
    lane_of = np.full(width * height, -1)
    lane = 0
    for ty in range(0, height, tile_height):
        for tx in range(0, width, tile_width):
            for y in range(ty, ty + tile_height):
                for x in range(tx, tx + tile_width):
                    if x < width and y < height:
                        lane_of[y * width + x] = lane
                    lane += 1
    return lane_of
