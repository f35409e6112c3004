"""Benchmark: G-buffer rasterization time of a scenario's first frame (both lists).

    python3 benchmarks/raster.py --device cuda --scenario bunnies --counts 5,30,150 --resolution 1920x1080
"""

from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from measure import device_samples, summary

from simbench.cli import OneLineParser, run_reporting
from simbench.device import init_device
from simbench.files import write_json
from simbench.render.frame.types import pinhole_view
from simbench.render.passes.raster import Rasterizer
from simbench.scenario import Overrides, load_scenario
from simbench.scene import build_scene


def time_rasterize(scene, width: int, height: int, repeats: int) -> dict:
    raster = Rasterizer((width, height), scene.render.static, scene.render.dynamic, scene.render.materials)
    view = pinhole_view(scene.render.camera, width, height)

    def draw():
        raster.rasterize(view)

    t = summary(device_samples(draw, scene.device, repeats))
    covered = float((raster.gbuffer.triangle.numpy() >= 0).mean())
    return {"triangles": scene.num_triangles, "median_ms": t["median"], "min_ms": t["min"], "max_ms": t["max"],
            "covered_fraction": covered}


def main() -> int:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda")
    p.add_argument("--scenario", default="bunnies")
    p.add_argument("--counts", default="5,30")
    p.add_argument("--resolution", default="1920x1080")
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--out", type=Path)
    args = p.parse_args()
    device = init_device(args.device)
    if not device.is_cuda:
        raise SystemExit("benchmarks/raster.py times with CUDA events: run it with --device cuda")
    width, height = (int(x) for x in args.resolution.split("x"))
    rows = []
    for count in (int(c) for c in args.counts.split(",")):
        scene = build_scene(load_scenario(args.scenario, Overrides(count=count, resolution=(width, height))), device)
        row = {"count": count, **time_rasterize(scene, width, height, args.repeats)}
        rows.append(row)
        print(f"{args.scenario} x{count}: {row['triangles']:,} triangles, rasterize {row['median_ms']:.3f} ms "
              f"(min {row['min_ms']:.3f}, max {row['max_ms']:.3f})", flush=True)
    result = {"benchmark": "raster", "device": device.name, "warp": wp.config.version, "scenario": args.scenario,
              "resolution": [width, height], "date": datetime.date.today().isoformat(), "rows": rows}
    if args.out:
        write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(run_reporting(main, "raster.py"))
