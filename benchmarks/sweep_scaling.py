"""Benchmark: a sweep serially and as Ray tasks (`--cluster local`), wall time and rows compared.

The grid is benchmarks/sweep_paper.toml (both paper tables) with --frames, --resolution and
--implementations replaced so that it fits a CPU; each mode runs as the user would run it, a
`simbench sweep` process. Recorded: both wall times, their ratio, the CPUs Ray had, and whether the
two modes' rows agree on everything that does not depend on timing.

    python3 benchmarks/sweep_scaling.py --frames 10 --resolution 64x36 --device cpu --out FILE
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from simbench.cli import OneLineParser, run_reporting
from simbench.files import write_json
from simbench.provenance import provenance

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

SWEEP = Path(__file__).resolve().parent / "sweep_paper.toml"
SAME = ("objects", "triangles_k", "dynamic_k", "implementation", "physics", "ssim_mean", "rmse_mean")


def _toml(grid: dict) -> str:
    return "".join(f"{k} = {json.dumps(v)}\n" for k, v in grid.items())


def _rows(out: Path) -> list[tuple]:
    return [tuple(r[k] for k in SAME) for table in sorted(out.glob("*/table.json"))
            for r in json.loads(table.read_text())["rows"]]


def main() -> int:
    parser = OneLineParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--resolution", default="64x36")
    parser.add_argument("--implementations", default="simbench")
    parser.add_argument("--reference-every", type=int, default=10)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    grid = tomllib.loads(SWEEP.read_text())
    grid.update(frames=args.frames, warmup=args.warmup, resolutions=[args.resolution],
                reference_every=args.reference_every, implementations=args.implementations.split(","))
    result = {"benchmark": "sweep_scaling", **provenance(), "device": args.device, "cpus": os.cpu_count(),
              "grid": grid, "modes": {}}
    with tempfile.TemporaryDirectory() as tmp:
        sweep = Path(tmp) / "sweep.toml"
        sweep.write_text(_toml(grid))
        rows = {}
        for mode, extra in (("serial", []), ("ray_local", ["--cluster", "local"])):
            out = Path(tmp) / mode
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "simbench", "sweep", str(sweep), "--device", args.device,
                            "--out", str(out), *extra], check=True)
            result["modes"][mode] = {"wall_s": time.perf_counter() - t0}
            rows[mode] = _rows(out)
            print(f"{mode}: {result['modes'][mode]['wall_s']:.1f} s, {len(rows[mode])} rows", flush=True)
    result["rows"] = len(rows["serial"])
    result["rows_agree"] = rows["serial"] == rows["ray_local"]
    result["speedup"] = result["modes"]["serial"]["wall_s"] / result["modes"]["ray_local"]["wall_s"]
    write_json(args.out, result)
    print(f"speed-up {result['speedup']:.2f}x on {os.cpu_count()} CPUs; rows agree: {result['rows_agree']}")
    return 0


if __name__ == "__main__":
    sys.exit(run_reporting(main, "sweep_scaling.py"))
