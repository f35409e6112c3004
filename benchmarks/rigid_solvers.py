"""Benchmark: MuJoCo's constraint solvers on the bunnies scenario — host time per frame as the pile grows.

Why `physics.rigid.solver = "auto"` is Newton for a few bodies and CG for hundreds: Newton factorizes the
Hessian of each contact island, which fills in once many bodies pile up. Physics only (no rendering),
`physics.substeps` MuJoCo steps per frame; each (count, solver) pair starts from the same spawn poses.
A run stops at `--budget-s` seconds per pair and says so (the frame it reached is recorded).

    python3 benchmarks/rigid_solvers.py --counts 100,300 --frames 300 --out FILE
    python3 benchmarks/rigid_solvers.py --counts 2000 --frames 72 --out FILE
"""

from __future__ import annotations

import datetime
import os
import sys
import time
from pathlib import Path

import mujoco
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


from simbench.cli import OneLineParser, run_reporting
from simbench.device import init_device
from simbench.files import write_json
from simbench.physics.rigid import MujocoSolver
from simbench.scenario import Overrides, load_scenario
from simbench.scene import build_scene


def time_frames(count: int, solver: str, frames: int, budget_s: float, device: wp.Device) -> dict:
    scenario = load_scenario("bunnies", Overrides(count=count, resolution=(16, 9), seed=1,
                                                  sets=(f"physics.rigid.solver={solver}",)))
    physics = MujocoSolver(build_scene(scenario, device).physics)
    state = physics.make_state()
    frame_s, contacts = [], []
    start = time.perf_counter()
    for _ in range(frames):
        t0 = time.perf_counter()
        physics.step(state, state)
        frame_s.append(time.perf_counter() - t0)
        contacts.append(int(state.data.ncon))
        if time.perf_counter() - start > budget_s:
            break
    return {"count": count, "solver": solver, "frames_done": len(frame_s), "total_s": sum(frame_s),
            "worst_frame_s": max(frame_s), "last_frame_s": frame_s[-1], "last_contacts": contacts[-1],
            "frame_s": frame_s, "contacts": contacts}


def main() -> int:
    parser = OneLineParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", default="100,300")
    parser.add_argument("--solvers", default="newton,cg")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--budget-s", type=float, default=600.0, help="seconds per (count, solver) pair")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    device = init_device("cpu")  # MuJoCo runs on the host whatever the renderer's device
    runs = []
    for count in (int(c) for c in args.counts.split(",")):
        for solver in args.solvers.split(","):
            r = time_frames(count, solver, args.frames, args.budget_s, device)
            runs.append(r)
            stopped = "" if r["frames_done"] == args.frames else f" (budget: stopped after {r['frames_done']})"
            print(f"{count:>5} bunnies {solver:<6}: {r['total_s']:7.1f} s for {r['frames_done']} frames{stopped}, "
                  f"worst frame {r['worst_frame_s'] * 1e3:8.1f} ms, last {r['last_frame_s'] * 1e3:8.1f} ms "
                  f"at {r['last_contacts']} contacts", flush=True)
            write_json(args.out, {"benchmark": "rigid_solvers", "mujoco": mujoco.__version__,
                                  "date": datetime.date.today().isoformat(), "host_cpus": os.cpu_count(),
                                  "frames": args.frames, "runs": runs})
    return 0


if __name__ == "__main__":
    sys.exit(run_reporting(main, "rigid_solvers.py"))
