"""Independent references for tests: brute-force ray casting in float64 numpy (Möller–Trumbore)."""

from __future__ import annotations

import numpy as np


def brute_force_closest(vertices: np.ndarray, faces: np.ndarray, origins: np.ndarray, directions: np.ndarray,
                        max_t: float = np.inf, chunk: int = 512):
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
    for start in range(0, n, chunk):
        o = origins[start:start + chunk, None, :].astype(np.float64)
        d = directions[start:start + chunk, None, :].astype(np.float64)
        p = np.cross(d, e2[None])
        det = np.einsum("rtk,tk->rt", p, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = o - v0[None]
            u = np.einsum("rtk,rtk->rt", s, p) * inv
            q = np.cross(s, e1[None])
            v = np.einsum("rtk,rtk->rt", d, q) * inv
            t_plane = np.einsum("tk,rtk->rt", e2, q) * inv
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
