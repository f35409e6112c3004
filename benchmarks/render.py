"""Benchmark: the hybrid renderer's quality against the ray-traced reference, and its frame time.

Quality (SSIM, RMSE of the hybrid and of SSR alone against the reference) at --quality-resolution;
frame time (refit + every pass, CUDA events; and the whole frame replayed as a CUDA graph) at
--timing-resolution, median of --frames frames after warm-up.

    python3 benchmarks/render.py --device cuda --out benchmarks/results/render_h100.json --images DIR
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import sys
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from measure import cases_arg, graph_samples, summary, wall_samples

from simbench import metrics
from simbench.cli import OneLineParser, int_at_least, resolution_arg, run_reporting
from simbench.device import init_device
from simbench.files import write_json
from simbench.provenance import provenance
from simbench.render import images
from simbench.render.frame.timer import PassTimer
from simbench.render.frame.types import HYBRID, SSR_ONLY
from simbench.render.renderer import HybridRenderer
from simbench.scenario import Overrides, load_scenario
from simbench.scene import build_scene

CASES = [("bunnies", 5), ("bunnies", 30), ("teapots", 5), ("teapots", 30), ("reflective_bunnies", 12),
         ("mirrors", 4)]


def load(name: str, count: int, resolution: tuple[int, int], shadow_map_resolution: int | None,
         sets: tuple[str, ...] = ()):
    """The scenario with the run's overrides (and, if given, its shadow-map resolution and --set keys)."""
    if shadow_map_resolution:
        sets = (f"render.shadow_map_resolution={shadow_map_resolution}", *sets)
    return load_scenario(name, Overrides(count=count, resolution=resolution, sets=sets))


def quality(name: str, count: int, resolution: tuple[int, int], device, image_dir: Path | None,
            shadow_map_resolution: int | None = None, shadow: str | None = None, sets: tuple[str, ...] = ()) -> dict:
    scene = build_scene(load(name, count, resolution, shadow_map_resolution, sets), device)
    r = HybridRenderer(scene.render, shadow=shadow)
    r.render(HYBRID)
    hybrid = r.to_numpy(r.render(HYBRID))
    stats = r.stats()
    status = r.ssr_mask()
    ssr = r.to_numpy(r.render(SSR_ONLY))
    ref = r.to_numpy(r.render_reference())
    if image_dir is not None and (name, count) in (("bunnies", 30), ("mirrors", 4)):
        tag = f"{name}{count}_{shadow or scene.scenario.render.shadow}"
        images.write_png(image_dir / f"{tag}_hybrid.png", hybrid)
        images.write_png(image_dir / f"{tag}_raydist.png", images.ray_distribution(hybrid, status))
        images.write_png(image_dir / f"{tag}_error.png", images.error_map(hybrid, ref))
    return {"scenario": name, "count": count, "resolution": list(resolution), "triangles": scene.num_triangles,
            "shadow": shadow or scene.scenario.render.shadow, "shadow_rays": stats.shadow_rays,
            "shadow_undecided_pixels": stats.shadow_undecided_pixels,
            "shadow_map_resolution": scene.scenario.render.shadow_map_resolution,
            "ssim": {"hybrid": metrics.ssim(hybrid, ref), "ssr_only": metrics.ssim(ssr, ref)},
            "rmse": {"hybrid": metrics.rmse(hybrid, ref), "ssr_only": metrics.rmse(ssr, ref)},
            "ssr_pixels": stats.ssr_pixels, "ssr_sky_pixels": stats.ssr_sky_pixels,
            "raytraced_pixels": stats.raytraced_pixels, "ssr_march_passes_per_reflective_pixel": march_passes(stats),
            "rays_per_bounce": stats.rays_per_bounce, "ssr_failures": stats.failures}


def march_passes(stats) -> float:
    """SSR's work: loop passes of its march per reflective pixel."""
    return stats.ssr_march_passes / max(stats.ssr_pixels + stats.raytraced_pixels, 1)


def kernel_profile(render, frames: int) -> dict[str, dict[str, float]]:
    """Per kernel: device ms per frame and launches per frame, from Warp's activity timing."""
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
    for _ in range(frames):
        render()
    results = wp.timing_end()
    kernels: dict[str, dict[str, float]] = {}
    for r in results:
        k = kernels.setdefault(r.name, {"ms_per_frame": 0.0, "launches_per_frame": 0.0})
        k["ms_per_frame"] += r.elapsed / frames
        k["launches_per_frame"] += 1 / frames
    return dict(sorted(kernels.items(), key=lambda kv: -kv[1]["ms_per_frame"]))


def timing(name: str, count: int, resolution: tuple[int, int], device, frames: int,
           shadow_map_resolution: int | None = None, kernels: bool = False, resolve_sky: bool = True,
           shadow: str | None = None, sets: tuple[str, ...] = ()) -> dict:
    scene = build_scene(load(name, count, resolution, shadow_map_resolution, sets), device)
    r = HybridRenderer(scene.render, shadow=shadow)
    r.ssr.resolve_sky = int(resolve_sky)
    for _ in range(3):
        r.render(HYBRID)
    per_pass: dict[str, list[float]] = {}
    for _ in range(frames):
        r.render(HYBRID)
        for k, v in r.stats().ms.items():
            per_pass.setdefault(k, []).append(v)
    stats = r.stats()
    out = {"scenario": name, "count": count, "resolution": list(resolution), "triangles": scene.num_triangles,
           "resolve_sky": resolve_sky, "shadow": shadow or scene.scenario.render.shadow,
           "shadow_undecided_pixels": stats.shadow_undecided_pixels, "ssr_pixels": stats.ssr_pixels,
           "raytraced_pixels": stats.raytraced_pixels,
           "ssr_march_passes_per_reflective_pixel": march_passes(stats),
           "ms_median": {k: statistics.median(v) for k, v in per_pass.items()},
           "frame_ms_min": min(per_pass["frame"]), "frame_ms_max": max(per_pass["frame"])}
    graph = graph_samples(lambda: r.render(HYBRID, timed=False), device, frames)
    if graph is not None:
        out["graph_frame_ms"] = summary(graph)
    # what reading a frame's counters costs (the reduction, one read-back, FrameStats): outside the render's
    # times, inside every frame of `run` and `table`
    out["stats_ms"] = summary(wall_samples(r.stats, device, min(frames, 20)))
    if kernels and device.is_cuda:
        out["kernels"] = kernel_profile(lambda: r.render(HYBRID, timed=False), frames)
    return out


def main() -> int:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default=None)
    p.add_argument("--quality-resolution", type=resolution_arg, default="1280x720")
    p.add_argument("--timing-resolution", type=resolution_arg, default="1920x1080")
    p.add_argument("--frames", type=int_at_least(1), default=50)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--images", type=Path, default=None, help="folder for a few example PNGs")
    p.add_argument("--cases", type=cases_arg, default=",".join(f"{n}:{c}" for n, c in CASES),
                   help="SCENARIO:COUNT,... whose quality is measured")
    p.add_argument("--timing-cases", type=cases_arg, default=",".join(f"{n}:{c}" for n, c in CASES[:4]))
    p.add_argument("--shadows", default="",
                   help="shadow modes to measure each case with, e.g. map,hybrid,raytrace (default: the scenario's)")
    p.add_argument("--shadow-map-resolution", type=int, default=None,
                   help="override the scenarios' render.shadow_map_resolution")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a scenario key for every case (repeatable), e.g. render.smooth_normals=false")
    p.add_argument("--warp-log", action="store_true", help="print Warp's log (module compile and load times)")
    p.add_argument("--kernels", action="store_true", help="also time every kernel (Warp's activity timing)")
    p.add_argument("--compare-resolve-sky", action="store_true",
                   help="time every timing case also with render.ssr.resolve_sky off (the paper's SSR)")
    p.add_argument("--trace", action="store_true", help="synchronise after every pass and name it on stderr")
    args = p.parse_args()
    sets = tuple(args.set)
    device = init_device(args.device)
    if args.warp_log:
        wp.config.log_level = wp.LOG_INFO
    PassTimer.trace = args.trace
    qres, tres = args.quality_resolution, args.timing_resolution
    result = {"benchmark": "render", **provenance(), "device": device.name if device.is_cuda else "cpu",
              "settings": list(sets), "quality": [], "timing": []}
    shadows = [m for m in args.shadows.split(",") if m] or [None]

    def save():
        write_json(args.out, result)

    if args.images:
        args.images.mkdir(parents=True, exist_ok=True)
    cases, timing_cases = args.cases, args.timing_cases
    for (name, count), shadow in itertools.product(cases, shadows):
        q = quality(name, count, qres, device, args.images, args.shadow_map_resolution, shadow, sets)
        result["quality"].append(q)
        save()
        print(f"{name} x{count} {qres[0]}x{qres[1]}, {q['shadow']} shadows: "
              f"SSIM hybrid {q['ssim']['hybrid']:.4f} (SSR alone "
              f"{q['ssim']['ssr_only']:.4f}), RMSE hybrid {q['rmse']['hybrid']:.4f} (SSR alone "
              f"{q['rmse']['ssr_only']:.4f}); SSR {q['ssr_pixels']} px, RT {q['raytraced_pixels']} px, "
              f"{q['ssr_march_passes_per_reflective_pixel']:.2f} SSR march passes per reflective pixel", flush=True)
    variants = (True, False) if args.compare_resolve_sky else (True,)
    for (name, count), resolve_sky, shadow in itertools.product(timing_cases, variants, shadows):
        t = timing(name, count, tres, device, args.frames, args.shadow_map_resolution, args.kernels, resolve_sky,
                   shadow, sets)
        result["timing"].append(t)
        save()
        ms = t["ms_median"]
        graph = t.get("graph_frame_ms", {}).get("median")
        print(f"{name} x{count} {tres[0]}x{tres[1]}{'' if resolve_sky else ' (resolve_sky off)'}, "
              f"{t['shadow']} shadows: "
              f"SSR {t['ssr_pixels']} px, RT {t['raytraced_pixels']} px, frame {ms['frame']:.3f} ms median"
              + (f", as a CUDA graph {graph:.3f} ms" if graph else "") + " | "
              + ", ".join(f"{k} {v:.3f}" for k, v in ms.items() if k != "frame"), flush=True)
        for kernel, k in list(t.get("kernels", {}).items())[:25]:
            print(f"  {k['ms_per_frame']:8.4f} ms  {k['launches_per_frame']:5.1f}x  {kernel}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(run_reporting(main, "render.py"))
