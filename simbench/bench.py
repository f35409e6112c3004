"""`simbench bench`: regression benchmarks on fixed small scenarios and seeds.

Deterministic figures (triangle counts, SSR and ray-traced pixel counts, rays per bounce, SSIM to 3
decimals) must equal the baseline's. Times are compared as ratios to a calibration kernel timed right
after each case, so a slower machine is no regression; a ratio more than `threshold` above the baseline's is.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import warp as wp

from simbench import metrics
from simbench.errors import InputError
from simbench.files import write_json
from simbench.provenance import provenance
from simbench.scenario import Overrides, load_scenario
from simbench.scene import build_scene
from simbench.simulation import Simulation

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

BASELINE_DIR = Path(__file__).resolve().parent.parent / "benchmarks"


@dataclass(frozen=True)
class Case:
    name: str
    scenario: str
    count: int
    resolution: tuple[int, int]
    frames: int


SUITES = {
    "ci": [Case("bunnies-5", "bunnies", 5, (128, 72), 8), Case("teapots-2", "teapots", 2, (128, 72), 6),
           Case("mirrors", "mirrors", 4, (128, 72), 8)],  # the fastest of several frames: a 2-core VM is noisy
    "gpu": [Case("bunnies-30-1080p", "bunnies", 30, (1920, 1080), 30),
            Case("teapots-30-1080p", "teapots", 30, (1920, 1080), 30),
            Case("bunnies-2000-1080p", "bunnies", 2000, (1920, 1080), 10)],
}


@wp.kernel
def _calibration_kernel(x: wp.array(dtype=wp.float32), rounds: int):
    i = wp.tid()
    v = x[i]
    for _ in range(rounds):
        v = wp.sin(v) * 0.5 + wp.cos(v) * 0.5
    x[i] = v


def calibration_ms(device: wp.Device, repeats: int = 5) -> float:
    """Fastest of `repeats` runs of a fixed arithmetic kernel: the machine's speed unit."""
    n = 1 << 20 if device.is_cuda else 1 << 14
    x = wp.array(np.linspace(0, 1, n, dtype=np.float32), device=device)
    wp.launch(_calibration_kernel, n, inputs=[x, 200], device=device)
    best = float("inf")
    for _ in range(repeats):
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        wp.launch(_calibration_kernel, n, inputs=[x, 200], device=device)
        wp.synchronize_device(device)
        best = min(best, (time.perf_counter() - t0) * 1e3)
    return best


def run_case(case: Case, device: wp.Device) -> dict:
    scenario = load_scenario(case.scenario, Overrides(count=case.count, resolution=case.resolution, seed=1))
    scene = build_scene(scenario, device)
    sim = Simulation(scene)
    sim.step()  # warm-up: compiles and loads kernels
    frame_ms = []
    for _ in range(case.frames):
        frame_ms.append(sim.step()["frame"])
    stats = sim.stats
    image = sim.renderer.to_numpy(sim.renderer.image)
    reference = sim.renderer.to_numpy(sim.renderer.render_reference())
    return {
        "figures": {
            "triangles": scene.num_triangles,
            "ssr_pixels": stats.ssr_pixels,
            "ssr_sky_pixels": stats.ssr_sky_pixels,
            "raytraced_pixels": stats.raytraced_pixels,
            "rays_per_bounce": stats.rays_per_bounce,
            "ssim": round(metrics.ssim(image, reference), 3),
        },
        "frame_ms": min(frame_ms),
    }


def run_suite(suite: str, device: wp.Device) -> dict:
    calibration = calibration_ms(device)
    cases = {}
    for case in SUITES[suite]:
        result = run_case(case, device)
        # calibrated again right after each case: a machine whose speed drifts (load, clocks) drifts in both
        result["calibration_ms"] = calibration_ms(device)
        result["time_ratio"] = result["frame_ms"] / result["calibration_ms"]
        cases[case.name] = result
    return {"suite": suite, "device": device.name if device.is_cuda else "cpu", **provenance(),
            "calibration_ms": calibration, "cases": cases}


def compare(current: dict, baseline: dict, threshold: float) -> tuple[list[str], bool]:
    """Report lines and whether anything regressed."""
    lines, regressed = [], False
    for name, now in current["cases"].items():
        then = baseline["cases"].get(name)
        if then is None:
            lines.append(f"{name}: not in the baseline")
            regressed = True
            continue
        for key, value in now["figures"].items():
            ok = value == then["figures"].get(key)
            regressed |= not ok
            lines.append(f"{name:<20} {key:<17} {value!s:>22} baseline {then['figures'].get(key)!s:>22}"
                         f"  {'ok' if ok else 'CHANGED'}")
        ratio = now["time_ratio"] / then["time_ratio"]
        slow = ratio > 1.0 + threshold
        regressed |= slow
        lines.append(f"{name:<20} {'time / calibration':<17} {now['time_ratio']:>22.3f} baseline "
                     f"{then['time_ratio']:>22.3f}  {ratio:.2f}x {'SLOWER' if slow else 'ok'}")
    return lines, regressed


def baseline_path(suite: str) -> Path:
    return BASELINE_DIR / f"baseline_{suite}.json"


def load_baseline(path: Path) -> dict:
    if not path.is_file():
        raise InputError(str(path), "", "no baseline (record one with --update-baseline)")
    try:
        data = json.loads(path.read_text())
        data["cases"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise InputError(str(path), "", f"expected a baseline written by `simbench bench` ({exc})") from None
    return data


def write_baseline(path: Path, result: dict) -> None:
    write_json(path, result)
