"""Benchmark of the benchmark: does `simbench bench` pass an unchanged tree and fail a slower one?

Runs the suite `--runs` times against its committed baseline, then `--planted-runs` times with a
planted slowdown: each frame spins, before its read-back, for `--slowdown` of the time it has taken so
far, inside the frame's wall time, so every case's frame really takes about that much longer. Each run
appends one JSON line to OUT (`bench.history_line`, plus the slowdown planted), so an interrupted
campaign keeps its runs.

    python3 benchmarks/bench_noise.py --runs 20 --planted-runs 10 --slowdown 0.15 --out FILE.jsonl
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from simbench import bench
from simbench.cli import OneLineParser, run_reporting
from simbench.device import init_device
from simbench.simulation import Simulation


def plant_slowdown(fraction: float) -> None:
    """Every frame from now on spins for `fraction` of its time before its first read-back."""
    read_back = Simulation.finish_render

    def slower(sim: Simulation, renderer=None):
        if sim._wall_ms is None:  # the first in a frame ends its wall time
            now = time.perf_counter()
            deadline = now + fraction * (now - sim._frame_start)
            while time.perf_counter() < deadline:
                pass
        return read_back(sim, renderer)

    Simulation.finish_render = slower


def main() -> int:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suite", default="ci", choices=sorted(bench.SUITES))
    p.add_argument("--runs", type=int, default=20, help="runs of the unchanged code")
    p.add_argument("--planted-runs", type=int, default=10, help="runs with the slowdown planted, after those")
    p.add_argument("--slowdown", type=float, default=0.15, help="the planted slowdown, a fraction of each frame")
    p.add_argument("--out", type=Path, required=True, help="JSON lines, appended")
    args = p.parse_args()
    device = init_device("cpu" if args.suite == "ci" else "cuda")
    baseline = bench.load_baseline(bench.baseline_path(args.suite))
    for k in range(args.runs + args.planted_runs):
        planted = 0.0 if k < args.runs else args.slowdown
        if k == args.runs:
            plant_slowdown(args.slowdown)
        result = bench.run_suite(args.suite, device, baseline=baseline)
        _, status = bench.compare(result, baseline)
        line = {**bench.history_line(result, status), "planted_slowdown": planted}
        with open(args.out, "a", encoding="utf-8") as out:
            out.write(json.dumps(line) + "\n")
        print(f"run {k + 1}: planted {planted:.0%}: " + ", ".join(f"{n} {s}" for n, s in status.items()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(run_reporting(main, "bench_noise.py"))
