"""`simbench render`: one frame of a scenario at its spawn poses, every way it can be drawn.

Outputs in DIR: hybrid.png (the first shadow mode's frame), reference.png (fully ray traced),
ssr_only.png, raydist.png (who made each reflection), error.png (hybrid against the reference), the
G-buffer views (depth, normal, albedo, object ids), hybrid_MODE.png / raydist_MODE.png /
error_MODE.png for each further shadow mode, and render.json with the frame's figures.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import warp as wp

from simbench import metrics
from simbench.files import make_folders, write_json
from simbench.provenance import provenance
from simbench.render import images
from simbench.render.frame.types import HYBRID, SSR_ONLY
from simbench.render.renderer import HybridRenderer
from simbench.scenario import Scenario
from simbench.scene import build_scene
from simbench.simulation import check_limits


def _gbuffer_views(renderer: HybridRenderer) -> dict[str, np.ndarray]:
    g = renderer.gbuffer
    shape = (renderer.height, renderer.width)
    drawn = g.triangle.numpy().reshape(shape) >= 0
    return {
        "depth.png": images.depth_view(g.depth.numpy().reshape(shape)),
        "normal.png": images.normal_view(g.normal.numpy().reshape(*shape, 3), drawn),
        "albedo.png": renderer.raster.albedo(renderer.view).reshape(*shape, 3),
        "object.png": images.id_view(g.object.numpy().reshape(shape)),
    }


def render_snapshot(scenario: Scenario, device: wp.Device, out: Path, shadow_modes: list[str] | None = None) -> dict:
    """Render the first frame into `out` in each shadow mode (default: the scenario's), the first mode's
    frame also as SSR alone, its G-buffer and the reference; returns what render.json holds."""
    make_folders(out)
    check_limits(scenario, device)
    scene = build_scene(scenario, device)
    modes = shadow_modes or [scenario.render.shadow]
    per_mode, written = {}, {}
    for k, mode in enumerate(modes):
        renderer = HybridRenderer(scene.render, shadow=mode)
        renderer.render(HYBRID)  # warm-up: the first launch of each kernel compiles or loads it
        renderer.render(HYBRID)
        stats = renderer.stats()
        hybrid = renderer.to_numpy(renderer.image)
        undecided = renderer.frame.shadow_undecided.flagged_pixels()
        raydist = images.ray_distribution(hybrid, renderer.ssr_mask(),
                                          shadow_rays=undecided if mode == "hybrid" else None)
        if k == 0:  # the first mode's frame: G-buffer views, SSR alone and the reference
            written.update(_gbuffer_views(renderer))
            renderer.render(SSR_ONLY)
            ssr_stats = renderer.stats()
            ssr_only = renderer.to_numpy(renderer.image)
            reference = renderer.to_numpy(renderer.render_reference())
            main_mode, main_stats, main_image, main_renderer = mode, stats, hybrid, renderer
        suffix = "" if k == 0 else f"_{mode}"
        written[f"hybrid{suffix}.png"] = hybrid
        written[f"raydist{suffix}.png"] = raydist
        written[f"error{suffix}.png"] = images.error_map(hybrid, reference)
        per_mode[mode] = {"ssim": metrics.ssim(hybrid, reference), "rmse": metrics.rmse(hybrid, reference),
                          "frame_ms": stats.ms["frame"], "shadow_rays": stats.shadow_rays,
                          "shadow_undecided_pixels": stats.shadow_undecided_pixels}
    written["ssr_only.png"] = ssr_only
    written["reference.png"] = reference
    for name, rgb in written.items():
        images.write_png(out / name, rgb)
    info = scene.summary()
    report = {
        "scenario": scenario.name,
        "count": scene.physics.count,
        "device": info["device"],
        "resolution": [main_renderer.width, main_renderer.height],
        "triangles": {k: info["triangles"][k] for k in ("total", "static", "dynamic")},
        "shadow": main_mode,
        "max_bounces": scenario.render.max_bounces,
        **provenance(),
        "hybrid": main_stats.as_dict(),
        "device_operations": main_renderer.device_operations(),  # a frame's launches, scans, fills and copies
        "ssr_only": ssr_stats.as_dict(),
        "ssim": {"hybrid": metrics.ssim(main_image, reference), "ssr_only": metrics.ssim(ssr_only, reference)},
        "rmse": {"hybrid": metrics.rmse(main_image, reference), "ssr_only": metrics.rmse(ssr_only, reference)},
        "shadow_modes": per_mode,
        "error_scale": images.ERROR_SCALE,
    }
    write_json(out / "render.json", report)
    return report
