"""Benchmark: the heaviest per-frame kernels (SSR, direct shading, the ray-traced fallback) as they
are, against copies compiled with a register cap or launched in the other block size (128 or 256), on
the buffers of a real frame. Each variant's launch is captured 20 times in a CUDA graph; best of 5 replays.

How the register caps and block sizes in `ssr.py`, `direct.py` and `raytrace.py` were chosen (the
fastest variant summed over the scenes, where it beat the kernel as it was by 3% or more):

    python3 benchmarks/kernel_tuning.py --device cuda --out benchmarks/results/kernel_tuning_h100.json
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))



from simbench.cli import OneLineParser, resolution_arg, run_reporting
from simbench.device import init_device
from simbench.files import write_json
from simbench.provenance import provenance
from simbench.render.frame.pixel_list import warp_tile_lanes
from simbench.render.frame.types import HYBRID
from simbench.render.passes import direct, raytrace, ssr
from simbench.render.passes.raster import EMPTY_FRAGMENT
from simbench.render.passes.shadows import SHADOW_MAP
from simbench.render.renderer import HybridRenderer
from simbench.scenario import Overrides, load_scenario
from simbench.scene import build_scene

CASES = [("bunnies", 5), ("bunnies", 30), ("teapots", 5)]
SHIPPED_BLOCK = {"ssr": ssr.SSR_BLOCK, "direct": direct.DIRECT_BLOCK, "fallback": raytrace.FALLBACK_BLOCK}


def capped(kernel: wp.Kernel, registers: int) -> wp.Kernel:
    """The same kernel compiled with at most `registers` registers a thread."""
    return wp.Kernel(func=kernel.func, key=f"{kernel.key}_regs{registers}", module=kernel.module,
                     options={"cuda_max_registers": registers})


def variants(kernel: wp.Kernel, caps: tuple[int, ...], block: int) -> list[tuple[str, wp.Kernel, int]]:
    other = 384 - block  # 128 <-> 256
    return ([("as is", kernel, block)] + [(f"regs<={c}", capped(kernel, c), block) for c in caps]
            + [(f"block{other}", kernel, other)])


def graph_ms(device: wp.Device, launch, reps: int = 20) -> float:
    """Best of 5 replays of a graph of `reps` launches, per launch (on the CPU, of one launch: a
    check that the variants run, not a figure)."""
    launch()  # compiles and loads the module before capture
    if not device.is_cuda:
        start = time.perf_counter()
        launch()
        wp.synchronize_device(device)
        return (time.perf_counter() - start) * 1e3
    with wp.ScopedCapture(device) as capture:
        for _ in range(reps):
            launch()
    start, end = wp.Event(device, enable_timing=True), wp.Event(device, enable_timing=True)
    best = float("inf")
    for _ in range(5):
        wp.record_event(start)
        wp.capture_launch(capture.graph)
        wp.record_event(end)
        wp.synchronize_device(device)
        best = min(best, wp.get_event_elapsed_time(start, end) / reps)
    return best


def launches(r: HybridRenderer):
    """Per kernel, a launch of a given kernel object and block size on the renderer's buffers (after a
    frame). Direct light resolves as it shades: it is launched over a copy of the frame's fragment keys
    with every tile marked to resolve, so it keeps the keys and each launch resolves every pixel."""
    g, dev, f, inputs = r.gbuffer, r.device, r.frame, r.inputs
    pyramid = r.pass_named("ssr").pyramid.pyramid
    r.raster.draw(r.view)
    fragments = r.raster.fragments()
    drawn = fragments.keys
    fragments.keys = wp.clone(drawn)
    drawn.fill_(EMPTY_FRAGMENT)  # the renderer's own keys left as its resolve leaves them
    fragments.was_dirty = wp.ones(r.raster.tiles_x * r.raster.tiles_y, dtype=wp.int32, device=dev)
    fragments.is_dirty = fragments.was_dirty
    return {
        "ssr": lambda k, b: wp.launch(
            k, warp_tile_lanes(f.width, f.height),
            inputs=[r.view, r.ssr, g, pyramid, r.geometry, f.direct, r.lighting.background, 0, inputs.kept],
            outputs=[f.ssr], device=dev, block_dim=b),
        "direct": lambda k, b: wp.launch(k, direct.tile_columns(f.width, f.height),
                                         inputs=[r.view, r.lighting, r.geometry, inputs.light, inputs.tiles],
                                         outputs=[fragments, g, f.direct, f.direct_work, f.shadow_undecided.flags],
                                         device=dev, block_dim=b),
        "fallback": lambda k, b: wp.launch(
            k, f.failures.pixels.shape[0],
            inputs=[r.view, g, r.geometry, r.lighting, inputs.kept, inputs.light, f.failures.listed, r.bounces],
            outputs=[f.reflection, f.fallback_work], device=dev, block_dim=b),
    }


def tuned_kernels() -> dict[str, list[tuple[str, wp.Kernel, int]]]:
    """Per kernel its variants (label, kernel, block size), the capped ones added to the kernel's module
    (so call this once: benchmarks/kernel_cache.py compiles the modules with them too)."""
    return {"ssr": variants(ssr._ssr_kernel, (64, 48, 40), SHIPPED_BLOCK["ssr"]),  # shadow maps: the scenarios'
            "direct": variants(direct._DIRECT_KERNELS[SHADOW_MAP], (64, 48), SHIPPED_BLOCK["direct"]),
            "fallback": variants(raytrace._FALLBACK_KERNELS[SHADOW_MAP], (160, 128, 96, 80),
                                 SHIPPED_BLOCK["fallback"])}


def main() -> int:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda")
    p.add_argument("--resolution", type=resolution_arg, default="1920x1080")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    device = init_device(args.device)
    resolution = args.resolution
    kernels = tuned_kernels()
    out = {"benchmark": "kernel_tuning", **provenance(), "device": device.name, "resolution": list(resolution),
           "results": []}
    for name, count in CASES:
        scene = build_scene(load_scenario(name, Overrides(resolution=resolution, count=count)), device)
        r = HybridRenderer(scene.render)
        for _ in range(3 if device.is_cuda else 1):
            r.render(HYBRID, timed=False)
        launch = launches(r)
        for kernel, options in kernels.items():
            for label, k, block in options:
                ms = graph_ms(device, functools.partial(launch[kernel], k, block))
                out["results"].append({"scenario": name, "count": count, "kernel": kernel, "variant": label, "ms": ms})
                print(f"{name} x{count:<3} {kernel:9s} {label:9s} {ms:.4f} ms", flush=True)
        write_json(args.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(run_reporting(main, "kernel_tuning.py"))
