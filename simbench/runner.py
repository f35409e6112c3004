"""`simbench run`: a scenario simulated and rendered frame by frame, with images and metrics.

Outputs in DIR: frames/frame_0000.png ..., raydist/frame_0000.png for every frame that got a
reference, metrics.json (rewritten atomically after every frame, so a run that stops early keeps
what it computed) and, with video, frames.mp4.
"""

from __future__ import annotations

import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

from simbench import metrics
from simbench.errors import InputError, SimulationError
from simbench.files import make_folders, stop_if_signalled, write_json
from simbench.provenance import provenance
from simbench.render import images
from simbench.simulation import Simulation


def summarize(values: list[float]) -> dict[str, float]:
    return {"mean": statistics.fmean(values), "std": statistics.pstdev(values), "min": min(values),
            "max": max(values)}


def _summary(records: list[dict]) -> dict:
    out = {}
    if records:
        for stage in ("frame", "physics", "vertices", "render"):
            out[f"{stage}_ms"] = summarize([r["ms"][stage] for r in records])
    ssim = [r["ssim"] for r in records if "ssim" in r]
    rmse = [r["rmse"] for r in records if "rmse" in r]
    if ssim:
        out["ssim"] = {"mean": statistics.fmean(ssim), "min": min(ssim)}
        out["rmse"] = {"mean": statistics.fmean(rmse), "max": max(rmse)}
    return out


def run(
    sim: Simulation,
    frames: int,
    out: Path,
    reference_every: int = 0,
    video: bool = False,
    before_frame: Callable[[Simulation], None] | None = None,
) -> dict:
    """Simulate and render `frames` frames into `out`; returns the metrics written to metrics.json.

    `before_frame` runs before each frame's physics (tests use it to inject faults)."""
    out = Path(out)
    make_folders(out, out / "frames", *([out / "raydist"] if reference_every else []))
    writer = _video_writer(out / "frames.mp4") if video else None
    scene, renderer = sim.scene, sim.renderer
    info = scene.summary()
    report = {
        "scenario": scene.scenario.name,
        "count": scene.physics.count,
        "device": info["device"],
        "resolution": [renderer.width, renderer.height],
        "triangles": {k: info["triangles"][k] for k in ("total", "static", "dynamic")},
        "physics": sim.backend.name,
        **provenance(),
        "status": "running",
        "frames": [],
        "summary": {},
    }
    start = time.perf_counter()
    sim.warm_up()  # compiles or loads every kernel: frame 0's time is the frame's, not the compiler's
    report["warm_up_s"] = time.perf_counter() - start
    report["device_operations"] = renderer.device_operations()  # a frame's launches, scans, fills, copies
    print(f"simbench: kernels compiled and loaded in {report['warm_up_s']:.1f} s", file=sys.stderr, flush=True)
    from tqdm import tqdm

    bar = tqdm(total=frames, unit="frame", desc=scene.scenario.name, disable=None)  # off unless a terminal
    rebuilds = 0
    try:
        for frame in range(frames):
            stop_if_signalled()
            if before_frame:
                before_frame(sim)
            ms = sim.step()
            stats = sim.stats
            record = {"frame": frame, "ms": ms, **stats.figures(), "bvh_rebuilt": stats.bvh_rebuilds > rebuilds}
            rebuilds = stats.bvh_rebuilds
            image = renderer.to_numpy(renderer.image)
            images.write_png(out / "frames" / f"frame_{frame:04d}.png", image)
            if writer is not None:
                writer.append_data((image * 255 + 0.5).astype("uint8"))
            if reference_every and frame % reference_every == 0:
                status = renderer.ssr_mask()
                reference = renderer.to_numpy(renderer.render_reference())
                record["ssim"] = metrics.ssim(image, reference)
                record["rmse"] = metrics.rmse(image, reference)
                images.write_png(out / "raydist" / f"frame_{frame:04d}.png", images.ray_distribution(image, status))
            report["frames"].append(record)
            report["summary"] = _summary(report["frames"])
            write_json(out / "metrics.json", report)
            bar.update(1)
        report["status"] = "complete"
    except SimulationError as exc:
        report["status"] = f"stopped: {exc}"
        raise
    except KeyboardInterrupt:
        report["status"] = "interrupted"
        raise
    finally:
        report["summary"] = _summary(report["frames"])
        write_json(out / "metrics.json", report)
        bar.close()
        if writer is not None:
            writer.close()
    return report


def _video_writer(path: Path):
    try:
        import imageio
        import imageio_ffmpeg  # noqa: F401  (the writer's backend)
    except ImportError:
        raise InputError("--video", "", "needs imageio-ffmpeg (pip install -e '.[video]')") from None
    return imageio.get_writer(path, fps=30, macro_block_size=1)
