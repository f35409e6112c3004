"""`simbench bench`: regression benchmarks on fixed small scenarios and seeds.

Deterministic figures (triangle counts, SSR and ray-traced pixel counts, rays per bounce, SSIM to 3
decimals, the frame's work: fragments tested, SSR samples, tree nodes, shadow rays, bytes, device
operations) must equal the baseline's: a change in work fails as a change in pixels does. Times are
ratios to a calibration kernel timed right after each measurement, so a slower machine is no
regression. Each case is measured `repeats` times, each time simulated afresh from the same spawn
(the fastest of its frames); its fastest repeat's ratio is compared with the baseline's, against a
band that the spread of the baseline's repeats sets (`band`), not a fixed margin. The fastest, not the
median: a busy machine only ever slows a repeat, so the fastest moves least when nothing changed and
as much as any when the code did. A case that lands outside the band is measured again (`CONFIRM`
times at most): a change stands only if every measurement shows it, since a busy machine slows a run
for seconds at a time, not a whole run. Every case ends as one of: unchanged, slower, faster (beyond
the band: the baseline is stale, re-record it), changed (a figure), missing (in the baseline, not run)
or new (run, not in the baseline); slower, changed and missing fail. Faster does not: on a shared
machine a baseline recorded in a slow hour reads as faster for hours after, and a faster run stops
no one.
"""

from __future__ import annotations

import json
import statistics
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
    sets: tuple[str, ...] = ()  # scenario keys (--set)


SUITES = {
    "ci": [Case("bunnies-5", "bunnies", 5, (128, 72), 8), Case("teapots-2", "teapots", 2, (128, 72), 6),
           Case("mirrors", "mirrors", 4, (128, 72), 8),  # the fastest of several frames: a 2-core VM is noisy
           # over kept static layers and answers: the kept tiles, their beams and the kept rays' walks
           Case("bunnies-5-kept", "bunnies", 5, (128, 72), 8, ("render.reuse_static=true",))],
    # every stage on the device (MJWarp, the FEM, the render), so the calibration ratio holds on another host
    "gpu": [Case("bunnies-30-1080p", "bunnies", 30, (1920, 1080), 30, ("physics.rigid.backend=mujoco_warp",)),
            Case("teapots-30-1080p", "teapots", 30, (1920, 1080), 30),
            Case("bunnies-2000-1080p", "bunnies", 2000, (1920, 1080), 10, ("physics.rigid.backend=mujoco_warp",))],
}


@wp.kernel
def _calibration_kernel(
    # Data out:
    x: wp.array(dtype=wp.float32),
    # In:
    rounds: int,
):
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


REPEATS = 5  # measurements of each case; the baseline's spread sets the band
# The band: this many times the baseline's spread (how far its median repeat lies above its fastest)...
NOISE_FACTOR = 1.5
# ...and never narrower than this: most separate runs of unchanged code agree to a few percent on the
# 2-core CI machine, a few are far off (benchmarks/results/bench_ci_unchanged_runs*).
MIN_BAND = 0.08
CONFIRM = 4  # further measurements of a case outside the band, before it is called changed


def _figures(sim: Simulation) -> dict:
    """The deterministic figures of the frame just rendered."""
    stats = sim.stats
    image = sim.renderer.to_numpy(sim.renderer.image)
    reference = sim.renderer.to_numpy(sim.renderer.render_reference())
    figures = stats.figures()
    return {"triangles": sim.scene.num_triangles, "ssr_pixels": stats.ssr_pixels,
            "ssr_sky_pixels": stats.ssr_sky_pixels, "raytraced_pixels": stats.raytraced_pixels,
            "rays_per_bounce": stats.rays_per_bounce, "ssim": round(metrics.ssim(image, reference), 3),
            **{f"work_{k}": v for k, v in figures["work_total"].items()},
            # what the warps pay for SSR's marches and the fallback's traversals (counters.py): moves with
            # the order threads take pixels in, where the work itself does not
            "warp_loop_passes": figures["work"]["ssr"]["warp_loop_passes"],
            "warp_nodes": figures["work"]["raytrace"]["warp_nodes"],
            "device_operations": sim.renderer.device_operations()}


def run_case(case: Case, device: wp.Device, repeats: int = REPEATS) -> dict:
    """Each repeat simulates the case afresh from the same spawn, so every repeat times the same frames
    (a scene that settles gets cheaper: timing later frames would read as noise)."""
    scenario = load_scenario(case.scenario, Overrides(count=case.count, resolution=case.resolution, seed=1,
                                                      sets=case.sets))
    fastest, ratios = [], []
    for k in range(repeats + 1):  # the first, untimed, loads every kernel and warms the caches
        sim = Simulation(build_scene(scenario, device))
        sim.step()  # captures the graphs
        frame = min((sim.step() for _ in range(case.frames)), key=lambda ms: ms["frame"])
        if k == 0:  # deterministic: the same frame in every run
            figures = _figures(sim)
        else:
            fastest.append({stage: frame[stage] for stage in ("physics", "vertices", "render", "frame")})
            # calibrated right after each measurement: a machine whose speed drifts drifts in both
            ratios.append(frame["frame"] / calibration_ms(device))
        sim.close()
    return {"figures": figures, "frame_ms": min(f["frame"] for f in fastest), "fastest_frames": fastest,
            "ratios": ratios, "time_ratio": min(ratios), "noise": spread(ratios)}


def spread(ratios: list[float]) -> float:
    """How far the repeats' median lies above their fastest, relatively."""
    return statistics.median(ratios) / min(ratios) - 1.0


def run_suite(suite: str, device: wp.Device, repeats: int = REPEATS, baseline: dict | None = None) -> dict:
    """Every case of the suite; against a baseline, each case outside its band is measured again."""
    calibration = calibration_ms(device)
    cases = {case.name: run_case(case, device, repeats) for case in SUITES[suite]}
    result = {"suite": suite, "device": device.name if device.is_cuda else "cpu", **provenance(),
              "calibration_ms": calibration, "repeats": repeats, "cases": cases}
    if baseline is not None:
        confirm(result, baseline, device)
    return result


def confirm(result: dict, baseline: dict, device: wp.Device) -> None:
    """Measure each case whose time left the band again, up to CONFIRM times or until one measurement
    lands inside; every measurement's time ratio is kept in the case's `attempts`."""
    for case in SUITES[result["suite"]]:
        now, then = result["cases"][case.name], baseline["cases"].get(case.name)
        now["attempts"] = attempts(now)
        while then is not None and timing(now, then) != "unchanged" and len(now["attempts"]) <= CONFIRM:
            now["attempts"].append(run_case(case, device, result["repeats"])["time_ratio"])


FAILING = ("slower", "changed", "missing")


def band(then: dict) -> float:
    """How far a time ratio may move before it is a change: NOISE_FACTOR x the baseline's spread."""
    return max(MIN_BAND, NOISE_FACTOR * then.get("noise", 0.0))


def attempts(case: dict) -> list[float]:
    """Every time ratio measured for a case: the first, then any measured again."""
    return case["attempts"] if "attempts" in case else [case["time_ratio"]]


def timing(now: dict, then: dict) -> str:
    """slower or faster only if every measurement of the case (`attempts`) lies beyond the band on that
    side, else unchanged."""
    allowed = band(then)
    ratios = [ratio / then["time_ratio"] for ratio in attempts(now)]
    return "slower" if min(ratios) > 1 + allowed else "faster" if max(ratios) < 1 - allowed else "unchanged"


def compare(current: dict, baseline: dict) -> tuple[list[str], dict[str, str]]:
    """Report lines, and each case's status (unchanged, slower, faster, changed, missing, new)."""
    lines, status = [], {}
    for name in [*current["cases"], *(n for n in baseline["cases"] if n not in current["cases"])]:
        now, then = current["cases"].get(name), baseline["cases"].get(name)
        if then is None or now is None:
            status[name] = "new" if then is None else "missing"
            lines.append(f"{name:<20} {status[name].upper()}: "
                         + ("not in the baseline" if then is None else "in the baseline, not in this run"))
            continue
        changed = [key for key, value in now["figures"].items() if value != then["figures"].get(key)]
        for key, value in now["figures"].items():
            lines.append(f"{name:<20} {key:<17} {value!s:>22} baseline {then['figures'].get(key)!s:>22}"
                         f"  {'CHANGED' if key in changed else 'ok'}")
        verdict_of_time = timing(now, then)
        status[name] = "changed" if changed else verdict_of_time
        ratios = ", ".join(f"{ratio / then['time_ratio']:.2f}x" for ratio in attempts(now))
        lines.append(f"{name:<20} {'time / calibration':<17} {now['time_ratio']:>22.3f} baseline "
                     f"{then['time_ratio']:>22.3f}  {ratios} (band ±{band(then):.0%}) "
                     f"{verdict_of_time.upper() if verdict_of_time != 'unchanged' else 'ok'}")
    return lines, status


def verdict(status: dict[str, str]) -> str:
    """One line: every failing case by name, or that nothing changed."""
    named = {s: [n for n, v in status.items() if v == s] for s in (*FAILING, "faster")}
    parts = [f"{s}: {', '.join(names)}" for s, names in named.items() if names]
    if not parts:
        return "no change"
    hint = " (faster: re-record with --update-baseline)" if named["faster"] else ""
    return ("REGRESSION: " if any(named[s] for s in FAILING) else "STALE BASELINE: ") + "; ".join(parts) + hint


def history_line(result: dict, status: dict[str, str]) -> dict:
    """What `--history FILE` appends, one JSON line per run."""
    keep = ("date", "commit", "device", "warp", "mujoco", "mujoco_warp", "suite", "repeats")
    return {**{k: result.get(k) for k in keep},
            "cases": {name: {"status": status.get(name), "time_ratio": case["time_ratio"], "noise": case["noise"],
                             "ratios": case["ratios"], "attempts": attempts(case)}
                      for name, case in result["cases"].items()}}


def baseline_path(suite: str) -> Path:
    return BASELINE_DIR / f"baseline_{suite}.json"


def load_baseline(path: Path) -> dict:
    if not path.is_file():
        raise InputError(str(path), "", "no baseline (record one with --update-baseline)")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(str(path), "", f"expected a baseline written by `simbench bench` ({exc})") from None
    number = (int, float)
    for key, kind in (("device", str), ("calibration_ms", number), ("cases", dict)):
        if not isinstance(data, dict) or not isinstance(data.get(key), kind):
            raise InputError(str(path), key, "expected a baseline written by `simbench bench`")
    for name, case in data["cases"].items():  # checked before the suite runs, not after
        for key, kind in (("figures", dict), ("time_ratio", number), ("noise", number)):
            if not isinstance(case, dict) or not isinstance(case.get(key), kind) or isinstance(case.get(key), bool):
                raise InputError(str(path), f"cases.{name}.{key}",
                                 f"expected {'a table' if kind is dict else 'a number'} (re-record with "
                                 "--update-baseline)")
    return data


def write_baseline(path: Path, result: dict) -> None:
    write_json(path, result)
