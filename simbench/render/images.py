"""Images for people: the ray-distribution view of the paper's Figure 2, G-buffer views, PNG files."""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np

from simbench.files import write_atomic
from simbench.render.frame.types import NOT_REFLECTIVE, SSR_HIT, SSR_SKY

RAYTRACED_PINK = np.array([1.0, 0.35, 0.7])
SSR_BLUE = np.array([0.25, 0.5, 1.0])
SHADOW_RAY_YELLOW = np.array([1.0, 0.85, 0.1])
ERROR_SCALE = 0.25  # error.png: this difference (or more) is the colour map's top


def ray_distribution(image: np.ndarray, status: np.ndarray, raytraced: bool = True,
                     shadow_rays: np.ndarray | None = None) -> np.ndarray:
    """The frame in grey, reflective pixels tinted by who made their reflection (pink: ray tracing,
    blue: SSR), and yellow where hybrid shadows traced shadow rays (`shadow_rays`, a mask). With
    raytraced=False (SSR alone) failed pixels stay grey."""
    grey = image @ np.array([0.299, 0.587, 0.114])
    out = np.repeat(grey[..., None], 3, axis=2)
    ssr = (status == SSR_HIT) | (status == SSR_SKY)
    rt = (status != NOT_REFLECTIVE) & ~ssr
    out[ssr] = 0.35 * out[ssr] + 0.65 * SSR_BLUE
    if raytraced:
        out[rt] = 0.35 * out[rt] + 0.65 * RAYTRACED_PINK
    if shadow_rays is not None:
        out[shadow_rays] = 0.35 * out[shadow_rays] + 0.65 * SHADOW_RAY_YELLOW
    return out


def error_map(image: np.ndarray, reference: np.ndarray, scale: float = ERROR_SCALE) -> np.ndarray:
    """|image - reference| as a heat map: per pixel the largest channel difference d, coloured by
    matplotlib's inferno at min(d / scale, 1); under the image, its scale: a strip from 0 (left) to
    `scale` (right) in the same colours."""
    import matplotlib

    height, width = image.shape[:2]
    cmap = matplotlib.colormaps["inferno"]
    d = np.abs(image - reference).max(axis=2)
    heat = cmap(np.clip(d / scale, 0.0, 1.0))[..., :3]
    strip = np.repeat(cmap(np.linspace(0.0, 1.0, width))[None, :, :3], max(4, height // 20), axis=0)
    return np.concatenate([heat, strip], axis=0)


def depth_view(depth: np.ndarray) -> np.ndarray:
    finite = np.isfinite(depth)
    out = np.zeros(depth.shape)
    if finite.any():
        lo, hi = depth[finite].min(), depth[finite].max()
        out[finite] = 1.0 - (depth[finite] - lo) / max(hi - lo, 1e-9)
    return np.repeat(out[..., None], 3, axis=2)


def normal_view(normal: np.ndarray, drawn: np.ndarray) -> np.ndarray:
    return np.where(drawn[..., None], normal * 0.5 + 0.5, 0.0)


def id_view(ids: np.ndarray) -> np.ndarray:
    """A distinct, stable colour per id; black for -1."""
    rng = np.random.default_rng(7)
    palette = rng.uniform(0.15, 1.0, (int(ids.max(initial=0)) + 1, 3))
    return np.where((ids >= 0)[..., None], palette[np.maximum(ids, 0)], 0.0)


def write_png(path: Path, rgb: np.ndarray) -> None:
    """RGB floats in [0, 1] -> 8-bit PNG, written atomically. Encoded in memory first: imageio writing
    to a file that fails (a full disk) raises again as it is collected, with a traceback."""
    png = iio.imwrite("<bytes>", (np.clip(rgb, 0.0, 1.0) * 255 + 0.5).astype(np.uint8), extension=".png")
    write_atomic(Path(path), png)
