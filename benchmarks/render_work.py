"""Benchmark: the work of a steady-state frame, pass by pass (simbench.render.frame.work), on the CPU.

Each case simulates `--frames` frames (physics, vertices, render) and records the last one's work:
fragments tested, SSR samples, tree nodes visited, shadow rays, bytes (a model), and the device
operations a frame issues. The counts are the same on a GPU; on Warp's CPU device, whose threads run
one after another, they are what a frame's time is made of. `--set` takes scenario keys for every case
(render.reuse_static=true: the static list's layers and answers kept). Beside what SSR's and the
fallback's warps pay for their work in warp tiles (counters.py), what they would pay with the threads
taking the same pixels row by row (`warp_cost_in_rows`).

    python3 benchmarks/render_work.py --out benchmarks/results/render_work_cpu_1920x1080.json
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from measure import cases_arg

from simbench.cli import OneLineParser, resolution_arg, run_reporting
from simbench.device import init_device
from simbench.files import write_json
from simbench.provenance import provenance
from simbench.render.frame.buffers import every_reflection_kept
from simbench.render.frame.types import HYBRID, NOT_REFLECTIVE, STATIC_KEPT
from simbench.render.renderer import HybridRenderer
from simbench.scenario import Overrides, load_scenario
from simbench.scene import build_scene
from simbench.simulation import Simulation

CASES = "bunnies:5,bunnies:30,teapots:5,teapots:30,mirrors:4"
WARP = 32


def _warp_cost(per_thread: np.ndarray) -> int:
    """32 x the largest value of each run of 32 threads."""
    padded = np.zeros(-(-len(per_thread) // WARP) * WARP, dtype=np.int64)
    padded[: len(per_thread)] = per_thread
    return WARP * int(padded.reshape(-1, WARP).max(axis=1).sum())


def warp_cost_in_rows(renderer: HybridRenderer) -> dict[str, int]:
    """The last frame's SSR loop passes and fallback nodes as warps would pay them if threads took the
    pixels in row-major order (SSR a pixel a thread, the fallback's list sorted by pixel)."""
    frame = renderer.frame
    status = frame.status.numpy()
    passes = np.where((status != NOT_REFLECTIVE) & (status != STATIC_KEPT), frame.march_work.numpy()[:, 0], 0)
    traced = frame.kept_pixels if every_reflection_kept(renderer.inputs, HYBRID) else frame.failures
    count = int(traced.count.numpy()[0])
    listed = traced.pixels.numpy()[:count]
    nodes = frame.fallback_work.numpy()[:count, 1]
    return {"ssr": _warp_cost(passes), "raytrace": _warp_cost(nodes[np.argsort(listed)])}


def measure(name: str, count: int, resolution: tuple[int, int], frames: int, sets: tuple[str, ...], device) -> dict:
    scenario = load_scenario(name, Overrides(count=count, resolution=resolution, seed=1, sets=sets))
    sim = Simulation(build_scene(scenario, device))
    ms = []
    for _ in range(frames):
        start = time.perf_counter()
        sim.step()
        ms.append((time.perf_counter() - start) * 1e3)
    stats = sim.stats.as_dict()
    operations = sim.renderer.device_operations()
    in_rows = warp_cost_in_rows(sim.renderer)
    sim.close()
    return {"scenario": name, "count": count, "settings": list(sets), "frames": frames,
            "work": stats["work"], "work_total": stats["work_total"], "device_operations": operations,
            "warp_cost_in_rows": in_rows,
            "static_refreshed": stats["static_refreshed"], "render_ms_last": stats["ms"]["frame"],
            "frame_ms_median": statistics.median(ms)}


def main() -> int:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", type=cases_arg, default=CASES, help="SCENARIO:COUNT, comma-separated")
    p.add_argument("--resolution", type=resolution_arg, default="1920x1080")
    p.add_argument("--frames", type=int, default=4, help="frames simulated; the last one's work is recorded")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a scenario key for every case")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    device = init_device("cpu")
    resolution = args.resolution
    out = {"benchmark": "render_work", **provenance(), "device": "cpu", "resolution": list(resolution),
           "frames": args.frames, "settings": args.set, "cases": []}
    for name, count in args.cases:
        row = measure(name, count, resolution, args.frames, tuple(args.set), device)
        out["cases"].append(row)
        write_json(args.out, out)  # after every case: an interrupted run keeps what it measured
        t = row["work_total"]
        print(f"{name} x{count}: fragments {t['fragments']:,}, SSR samples {t['ssr_samples']:,}, nodes "
              f"{t['nodes']:,}, shadow rays {t['shadow_rays']:,}, bytes {t['bytes']:,}, "
              f"{row['device_operations']} device operations; render {row['render_ms_last']:.0f} ms", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(run_reporting(main, "render_work.py"))
