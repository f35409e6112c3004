"""Benchmark: the physics backends and their settings — time per frame and what they do to the pile.

Physics and the vertex kernel only (no render), `physics.substeps` steps per frame, each case from the
same spawn. Rigid cases (bunnies): a backend (MuJoCo C on 1 thread or its pool, MJWarp) and scenario
keys (`--set` syntax); recorded per case: frame time (median of the frames after `--warmup`, and of the
last 10, once the pile has formed), floor penetration (lowest vertex under the floor, in bunny
heights), the deepest contact (bunny on bunny or on the floor, in bunny heights: the worst frame after
`--warmup`, and the worst of the last 10), mean body height and energy at the end. FEM cases
(teapots): the solver and its passes; recorded: frame time, kernel launches per frame (counted at
wp.launch) and the drop test's figures (peak and final median strain, rest-shape error).

    python3 benchmarks/physics_backends.py --device cuda --rigid-counts 30,300,2000 --out FILE
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


from simbench.cli import OneLineParser, run_reporting
from simbench.device import init_device
from simbench.files import write_json
from simbench.physics.registry import backend_for
from simbench.provenance import provenance
from simbench.scenario import Overrides, load_scenario
from simbench.scene import build_scene

_C_1THREAD = ["physics.rigid.backend=mujoco", "physics.rigid.threads=1"]
_C_POOL = ["physics.rigid.backend=mujoco", f"physics.rigid.threads={max(2, (os.cpu_count() or 1) - 1)}"]
_MJWARP = ["physics.rigid.backend=mujoco_warp"]
_MJWARP_IT20 = [*_MJWARP, "physics.rigid.iterations=20"]
RIGID_CASES = {  # name: --set keys
    "mujoco-1thread": _C_1THREAD,
    "mujoco-pool": _C_POOL,
    "mujoco_warp": _MJWARP,
    "mujoco_warp-it20": _MJWARP_IT20,
    "mujoco_warp-it20-hull32": [*_MJWARP_IT20, "physics.rigid.maxhullvert=32"],
    "mujoco_warp-it20-hull32-sleep": [*_MJWARP_IT20, "physics.rigid.maxhullvert=32", "physics.rigid.sleep=true"],
    "mujoco_warp-it5-hull32": [*_MJWARP, "physics.rigid.iterations=5", "physics.rigid.maxhullvert=32"],
    "mujoco-1thread-it20": [*_C_1THREAD, "physics.rigid.iterations=20"],
    "mujoco-1thread-it100": [*_C_1THREAD, "physics.rigid.iterations=100"],  # MuJoCo's own default
    "mujoco_warp-it100": [*_MJWARP, "physics.rigid.iterations=100"],
    "mujoco-1thread-tol1e-6": [*_C_1THREAD, "physics.rigid.tolerance=1e-6"],
    "mujoco-1thread-hull32": [*_C_1THREAD, "physics.rigid.maxhullvert=32"],
    "mujoco-1thread-awake": [*_C_1THREAD, "physics.rigid.sleep=false"],
    "mujoco-1thread-sleep": [*_C_1THREAD, "physics.rigid.sleep=true"],
    # the same 16 ms a frame in fewer, longer steps
    **{f"{name}-sub{n}": [*keys, f"physics.substeps={n}", f"physics.timestep={0.016 / n:g}"]
       for n in (4, 2)
       for name, keys in (("mujoco-1thread", _C_1THREAD), ("mujoco-pool", _C_POOL),
                          ("mujoco_warp-it20", _MJWARP_IT20))},
}
FEM_CASES = {
    "gauss_seidel-2": ["physics.deformable.solver=gauss_seidel", "physics.deformable.iterations=2"],
    "jacobi-4": ["physics.deformable.solver=jacobi", "physics.deformable.iterations=4"],
    "jacobi-6": ["physics.deformable.solver=jacobi", "physics.deformable.iterations=6"],
    "jacobi-8": ["physics.deformable.solver=jacobi", "physics.deformable.iterations=8"],
    **{f"jacobi-{n}-block{t}": ["physics.deformable.solver=jacobi", f"physics.deformable.iterations={n}",
                                f"physics.deformable.threads_per_object={t}"] for n in (4, 6) for t in (128, 256, 512)},
}


def _build(scene):
    """The scene's physics backend and a state at the spawn poses."""
    physics = backend_for(scene.scenario, scene.device).build(scene.physics)
    return physics, physics.make_state()


def _frame_ms(physics, state, points: wp.array, device: wp.Device) -> float:
    wp.synchronize_device(device)
    t0 = time.perf_counter()
    physics.step(state, state)
    physics.write_vertices(state, points)
    wp.synchronize_device(device)
    return (time.perf_counter() - t0) * 1e3


def count_launches(physics, state) -> int:
    """Kernel launches of one frame (ungraphed), counted at wp.launch."""
    calls = [0]
    launch = wp.launch

    def counted(*args, **kwargs):
        calls[0] += 1
        return launch(*args, **kwargs)

    use_graph = physics.use_graph
    physics.use_graph = False
    wp.launch = counted
    try:
        physics.step(state, state)
    finally:
        wp.launch = launch
        physics.use_graph = use_graph
    return calls[0]


def kernel_ms(physics, state, device: wp.Device) -> dict[str, float]:
    """GPU time of one frame's launches (ungraphed), summed per kernel: where a frame's time goes."""
    if not device.is_cuda:
        return {}
    use_graph = physics.use_graph
    physics.use_graph = False
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
    try:
        physics.step(state, state)
    finally:
        results = wp.timing_end()
        physics.use_graph = use_graph
    out: dict[str, float] = {}
    for r in results:
        out[r.name] = out.get(r.name, 0.0) + r.elapsed
    return out


def _deepest_contact(state) -> float:
    """The deepest penetration (m) among the current contacts, bunny-bunny and bunny-floor alike."""
    data = state.data
    if hasattr(data, "nacon"):  # MJWarp
        dist = data.contact.dist.numpy()[: int(data.nacon.numpy()[0])]
    else:
        dist = data.contact.dist[: data.ncon]
    return float(max(0.0, -dist.min())) if len(dist) else 0.0


def rigid_case(count: int, sets: list[str], frames: int, warmup: int, device: wp.Device) -> dict:
    scenario = load_scenario("bunnies", Overrides(count=count, resolution=(16, 9), seed=1, sets=tuple(sets)))
    scene = build_scene(scenario, device)
    physics, state = _build(scene)
    height = float(np.ptp(scene.physics.template.vertices[:, 2]))
    ms, deepest = [], []
    for _ in range(frames):
        ms.append(_frame_ms(physics, state, scene.render.dynamic.points, device))
        deepest.append(_deepest_contact(state) / height)
    problem = physics.check(state, 1e3)
    points = scene.render.dynamic.points.numpy()
    poses = physics.body_poses(state)
    out = {"count": count, "settings": sets, "frames": frames, "median_ms": statistics.median(ms[warmup:]),
           "last10_ms": statistics.fmean(ms[-10:]), "max_ms": max(ms[warmup:]), "frame_ms": ms,
           "penetration_heights": float(max(0.0, -points[:, 2].min()) / height),
           "deepest_contact_heights": max(deepest[warmup:]), "deepest_contact_last10_heights": max(deepest[-10:]),
           "mean_body_height_m": float(poses[:, 2].mean()), "energy_j": physics.energy(state),
           "problem": problem[1] if problem else None}
    physics.close()
    return out


def fem_case(count: int, sets: list[str], frames: int, warmup: int, device: wp.Device) -> dict:
    scenario = load_scenario("teapots", Overrides(count=count, resolution=(16, 9), seed=1, sets=tuple(sets)))
    scene = build_scene(scenario, device)
    physics, state = _build(scene)
    launches = count_launches(physics, state)
    ms, strain = [], []
    for _ in range(frames):
        ms.append(_frame_ms(physics, state, scene.render.dynamic.points, device))
        strain.append(float(np.median(physics.strain(state))))
    kernels = kernel_ms(physics, state, device)  # at the end: the teapots on the floor and against each other
    out = {"count": count, "settings": sets, "frames": frames, "launches_per_frame": launches, "kernel_ms": kernels,
           "median_ms": statistics.median(ms[warmup:]), "max_ms": max(ms[warmup:]), "frame_ms": ms,
           "peak_median_strain": max(strain), "final_median_strain": strain[-1]}
    physics.close()
    return out


def main() -> int:
    parser = OneLineParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--rigid-counts", default="30,300,2000")
    parser.add_argument("--rigid-cases", default=",".join(RIGID_CASES))
    parser.add_argument("--rigid-frames", type=int, default=120)
    parser.add_argument("--fem-counts", default="30")
    parser.add_argument("--fem-cases", default=",".join(FEM_CASES))
    parser.add_argument("--fem-frames", type=int, default=60)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    device = init_device(args.device)
    result = {"benchmark": "physics_backends", **provenance(), "device": device.name if device.is_cuda else "cpu",
              "fem": [], "rigid": []}
    for count in (int(c) for c in args.fem_counts.split(",") if c):
        for name in (c for c in args.fem_cases.split(",") if c):
            try:
                r = {"case": name, **fem_case(count, FEM_CASES[name], args.fem_frames, args.warmup, device)}
            except Exception as exc:  # e.g. a block larger than the kernel's registers allow: the others still run
                result.setdefault("failed", []).append({"case": name, "count": count, "error": str(exc)})
                print(f"{count:>5} teapots {name:<16} FAILED: {exc}", flush=True)
                write_json(args.out, result)
                continue
            result["fem"].append(r)
            print(f"{count:>5} teapots {name:<16} {r['median_ms']:8.3f} ms/frame, {r['launches_per_frame']} launches, "
                  f"strain peak {r['peak_median_strain']:.3f} final {r['final_median_strain']:.3f}; kernels (ms): "
                  + ", ".join(f"{k} {v:.3f}" for k, v in sorted(r["kernel_ms"].items(), key=lambda kv: -kv[1])[:4]),
                  flush=True)
            write_json(args.out, result)
    for count in (int(c) for c in args.rigid_counts.split(",") if c):
        for name in (c for c in args.rigid_cases.split(",") if c):
            frames = args.rigid_frames
            if name.startswith("mujoco-") and count >= 1000:
                frames = min(frames, 12)  # MuJoCo C: most of a second a frame there (the brief's figures)
            t0 = time.perf_counter()
            r = {"case": name, **rigid_case(count, RIGID_CASES[name], frames, min(args.warmup, frames - 1), device)}
            r["wall_s"] = time.perf_counter() - t0
            result["rigid"].append(r)
            print(f"{count:>5} bunnies {name:<30} {r['median_ms']:9.2f} ms/frame (last 10 {r['last10_ms']:9.2f}), "
                  f"penetration {r['penetration_heights']:.4f} h, "
                  f"deepest contact {r['deepest_contact_heights']:.4f} h, mean z {r['mean_body_height_m']:.3f} m, "
                  f"E {r['energy_j']:.1f} J{'; ' + r['problem'] if r['problem'] else ''}", flush=True)
            write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(run_reporting(main, "physics_backends.py"))
