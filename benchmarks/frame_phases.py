"""Benchmark: where a frame's wall time goes, phase by phase on the host, as the tables run a frame.

Each case runs `simulation.Simulation`'s frame, rendered as a graph, with the physics overlapped and
in turn, and times on the host's clock what each call of the frame took: `begin` (the vertex
buffers; in turn also the physics), `enqueue` (the render's launch), `ahead` (overlapped: the next
frame's physics, on the host for MuJoCo C, else its launches), `wait` (until the image and the physics
stepped ahead are done: where the frame's wall time ends), `read_back` (the counters, which only the
figures need) and `end` (the state check). Beside them, the frame as the tables report it and its
stages' own times (physics, vertices, render). Medians over `--frames` frames after `--warmup`.

    python3 benchmarks/frame_phases.py --device cuda --out benchmarks/results/frame_phases_h100_....json
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from measure import cases_arg

from simbench.cli import OneLineParser, int_at_least, resolution_arg, run_reporting
from simbench.device import init_device
from simbench.files import write_json
from simbench.provenance import provenance
from simbench.scenario import Overrides, load_scenario
from simbench.scene import build_scene
from simbench.simulation import Simulation, check_limits, sequential_frame_ms

CASES = "bunnies:5,bunnies:30,teapots:5,teapots:30"
PHASES = ("begin", "enqueue", "ahead", "wait", "read_back", "end")


def frame_phases(sim: Simulation) -> tuple[dict[str, float], dict[str, float]]:
    """One frame of `sim`: the host's time in each of PHASES (ms) and the frame's figures (`step`'s)."""
    t0 = time.perf_counter()
    sim.begin_frame()
    t1 = time.perf_counter()
    sim.enqueue_render()
    t2 = time.perf_counter()
    sim.physics_ahead()
    t3 = time.perf_counter()
    stats = sim.finish_render()
    t5 = time.perf_counter()
    ms = sim.end_frame()
    t6 = time.perf_counter()
    t4 = sim._frame_start + sim._wall_ms / 1e3  # the wall time's end: the image and the physics ahead done
    host = {name: (b - a) * 1e3 for name, a, b in zip(PHASES, (t0, t1, t2, t3, t4, t5), (t1, t2, t3, t4, t5, t6))}
    figures = {"physics": ms["physics"], "vertices": ms["vertices"], "render": stats.ms["frame"]}
    figures["frame"] = ms["frame"] if sim.overlap else sequential_frame_ms(**figures)
    return host, figures


def measure(name: str, count: int, overlap: bool, spec: argparse.Namespace, device) -> dict:
    sets = (*spec.set, f"physics.overlap={str(overlap).lower()}")
    scenario = load_scenario(name, Overrides(count=count, resolution=spec.resolution, seed=1, sets=sets))
    check_limits(scenario, device)
    sim = Simulation(build_scene(scenario, device), render_graph=True)
    sim.warm_up()
    samples: dict[str, list[float]] = {}
    for f in range(spec.warmup + spec.frames):
        host, figures = frame_phases(sim)
        if f >= spec.warmup:
            for key, value in {**host, **figures}.items():
                samples.setdefault(key, []).append(value)
    backend = sim.backend.name
    sim.close()
    median = {key: statistics.median(values) for key, values in samples.items()}
    return {"scenario": name, "count": count, "physics": backend, "overlap": overlap,
            "host_ms": {k: median[k] for k in PHASES}, "figures_ms": {k: median[k] for k in
                                                                   ("physics", "vertices", "render", "frame")}}


def main() -> int:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default=None, help="Warp device (default: CUDA if present, else the CPU)")
    p.add_argument("--cases", type=cases_arg, default=CASES, help="SCENARIO:COUNT, comma-separated")
    p.add_argument("--resolution", type=resolution_arg, default="1920x1080")
    p.add_argument("--frames", type=int_at_least(1), default=100, help="frames measured per case and mode")
    p.add_argument("--warmup", type=int_at_least(0), default=5, help="frames before measuring")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a scenario key for every case")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    device = init_device(args.device)
    out = {"benchmark": "frame_phases", **provenance(), "device": device.name, "resolution": list(args.resolution),
           "frames": args.frames, "warmup": args.warmup, "settings": args.set, "cases": []}
    for name, count in args.cases:
        for overlap in (True, False):
            row = measure(name, count, overlap, args, device)
            out["cases"].append(row)
            write_json(args.out, out)  # after every case: an interrupted run keeps what it measured
            h, f = row["host_ms"], row["figures_ms"]
            print(f"{name} x{count} {row['physics']}{', overlapped' if overlap else ''}: frame {f['frame']:.2f} ms "
                  f"(render {f['render']:.2f}, physics {f['physics']:.2f}); host: "
                  + ", ".join(f"{k} {h[k]:.2f}" for k in PHASES), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(run_reporting(main, "frame_phases.py"))
