"""`simbench table`: the paper's scalability tables (and past them), for several implementations.

For each object count the scenario runs `warmup` frames, then `frames` measured frames: the physics
once, every implementation rendering each frame. A row (one per count and implementation) holds the
paper's columns — objects, triangles (x10^3), dynamic triangles (x10^3), frame time mean +- std, min
and max (the frame's rendering including the refit, as the paper's time column) — plus physics time,
SSIM/RMSE against the ray-traced reference on sampled frames, the paper's CUDA and OptiX rows and our
speed-up over each. Every finished count's rows are saved at once (table.json, .csv, .md, plot.png,
written atomically); `resume` skips rows already in table.json.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import statistics
from pathlib import Path

import warp as wp

from simbench import metrics, paper
from simbench.errors import InputError
from simbench.files import stop_if_signalled, uninterrupted, write_atomic
from simbench.provenance import provenance
from simbench.render.bvh.accel import IMPLEMENTATIONS, check_implementation
from simbench.render.renderer import HybridRenderer
from simbench.scenario import Overrides, Scenario, load_scenario
from simbench.scene import Scene, build_scene
from simbench.simulation import Simulation, check_limits, sequential_frame_ms

CACHED = "simbench"  # the implementation whose rows also time the frame over kept static layers
CSV_COLUMNS = ["objects", "triangles_k", "dynamic_k", "implementation", "physics", "overlap", "mean_ms", "std_ms",
               "min_ms", "max_ms", "physics_ms", "vertices_ms", "frame_ms", "frame_std_ms", "ssim_mean", "ssim_min",
               "rmse_mean", "rmse_max", "paper_cuda_ms", "paper_optix_ms", "speedup_vs_cuda", "speedup_vs_optix",
               "frame_speedup_vs_cuda", "frame_speedup_vs_optix", "bvh_cost_max", "bvh_rebuilds_per_100_frames",
               "cached_mean_ms", "cached_std_ms", "cached_ssim_mean", "cached_speedup_vs_cuda"]


@dataclasses.dataclass(frozen=True)
class TableSpec:
    """What a table measures: for each count, `warmup` then `frames` frames of one simulation, every
    implementation rendering each frame; SSIM/RMSE every `reference_every` measured frames (0: never)."""

    scenario: str  # a name or a path
    overrides: Overrides
    counts: list[int]
    implementations: list[str]
    frames: int = 300
    warmup: int = 10
    reference_every: int = 0
    render_graph: bool = True  # each render replayed as a captured graph (else timed pass by pass)


def measure_count(scenario: Scenario, device: wp.Device, spec: TableSpec, implementations: list[str],
                  progress=None) -> list[dict]:
    """One row per implementation, all drawing the same simulated frames: the physics runs once per frame
    and each implementation's renderer (its own acceleration structure over the same vertex buffers) then
    renders it, in an order that rotates every frame so that none always goes first."""
    check_limits(scenario, device)
    scene = build_scene(scenario, device)
    sim = Simulation(scene, implementations[0], render_graph=spec.render_graph)
    renderers = [sim.renderer] + [HybridRenderer(scene.render, implementation=i) for i in implementations[1:]]
    cached = CACHED in implementations and not scenario.render.reuse_static
    if cached:  # beside our full frame, the frame over the kept static layers and answers (render.reuse_static)
        kept = dataclasses.replace(scene.render, config=dataclasses.replace(scenario.render, reuse_static=True))
        renderers.append(HybridRenderer(kept, implementation=CACHED))
    samples = [{"render": [], "frame": [], "ssim": [], "rmse": [], "bvh_cost": [], "bvh_rebuilds": 0}
               for _ in renderers]
    rebuilds_before = [0] * len(renderers)
    physics, vertices = [], []
    for f in range(spec.warmup + spec.frames):
        stop_if_signalled()
        sim.begin_frame()
        measured = f >= spec.warmup
        # the implementations take turns to draw first; the cached frame comes after them
        order = [(j + f) % len(implementations) for j in range(len(implementations))] + ([len(renderers) - 1] if cached
                                                                                        else [])
        # the frame's first renderer draws while the physics (with overlap) steps the next frame;
        # its frame is timed whole, the others are timed as renders only
        sim.enqueue_render(renderers[order[0]])
        sim.physics_ahead()
        for j, k in enumerate(order):
            stats = sim.finish_render(renderers[k]) if j == 0 else sim.render(renderers[k])
            if measured:
                samples[k]["render"].append(stats.ms["frame"])
                if stats.bvh_cost is not None:
                    samples[k]["bvh_cost"].append(stats.bvh_cost)
                samples[k]["bvh_rebuilds"] += stats.bvh_rebuilds - rebuilds_before[k]
            rebuilds_before[k] = stats.bvh_rebuilds
        if measured and spec.reference_every and (f - spec.warmup) % spec.reference_every == 0:
            # one reference for the frame: every implementation's image is compared with the same one
            reference = sim.renderer.to_numpy(sim.renderer.render_reference())
            for k, r in enumerate(renderers):
                image = r.to_numpy(r.image)
                samples[k]["ssim"].append(metrics.ssim(image, reference))
                samples[k]["rmse"].append(metrics.rmse(image, reference))
        ms = sim.end_frame()
        if measured:
            physics.append(ms["physics"])
            vertices.append(ms["vertices"])
            if sim.overlap:
                samples[order[0]]["frame"].append(ms["frame"])
        if progress:
            progress.update(1)
    sim.close()
    rows = [_row(scene, impl, sim.backend.name, sim.overlap, {**samples[k], "physics": physics, "vertices": vertices})
            for k, impl in enumerate(implementations)]
    if cached:
        row = rows[implementations.index(CACHED)]
        render, ssim = samples[-1]["render"], samples[-1]["ssim"]
        row.update(cached_mean_ms=statistics.fmean(render), cached_std_ms=statistics.pstdev(render),
                   cached_ssim_mean=statistics.fmean(ssim) if ssim else None,
                   cached_speedup_vs_cuda=row["paper_cuda_ms"] / statistics.fmean(render) if row["paper_cuda_ms"]
                   else None)
    return rows


def _row(scene: Scene, implementation: str, backend: str, overlap: bool, samples: dict[str, list[float]]) -> dict:
    """A row from one implementation's per-frame samples: render, physics, vertices (ms), ssim, rmse,
    (simbench) the refit tree's SAH cost over its cost when built and, with overlap, the wall time of
    the frames this implementation drew first (else a frame is physics + vertices + render)."""
    render, physics, vertices = samples["render"], samples["physics"], samples["vertices"]
    ssim, rmse = samples["ssim"], samples["rmse"]
    count = scene.physics.count
    cuda = paper.paper_row(scene.scenario.paper, "CUDA", count)
    optix = paper.paper_row(scene.scenario.paper, "OptiX", count)
    mean = statistics.fmean(render)
    stages = zip(physics, vertices, render)
    frames = samples["frame"] if overlap else [sequential_frame_ms(*frame) for frame in stages]
    frame = statistics.fmean(frames) if frames else None  # with overlap, fewer frames than implementations
    return {
        "objects": count,
        "triangles_k": scene.num_triangles / 1e3,
        "dynamic_k": scene.render.dynamic.num_triangles / 1e3,
        "implementation": implementation,
        "physics": backend,
        "overlap": overlap,
        "mean_ms": mean,
        "std_ms": statistics.pstdev(render),
        "min_ms": min(render),
        "max_ms": max(render),
        "physics_ms": statistics.fmean(physics),
        "vertices_ms": statistics.fmean(vertices),
        "frame_ms": frame,
        "frame_std_ms": statistics.pstdev(frames) if frames else None,
        "ssim_mean": statistics.fmean(ssim) if ssim else None,
        "ssim_min": min(ssim) if ssim else None,
        "rmse_mean": statistics.fmean(rmse) if rmse else None,
        "rmse_max": max(rmse) if rmse else None,
        "paper_cuda_ms": cuda["mean_ms"] if cuda else None,
        "paper_optix_ms": optix["mean_ms"] if optix else None,
        "speedup_vs_cuda": cuda["mean_ms"] / mean if cuda else None,
        "speedup_vs_optix": optix["mean_ms"] / mean if optix else None,
        "frame_speedup_vs_cuda": cuda["mean_ms"] / frame if cuda and frame else None,
        "frame_speedup_vs_optix": optix["mean_ms"] / frame if optix and frame else None,
        "bvh_cost_max": max(samples["bvh_cost"]) if samples["bvh_cost"] else None,
        "bvh_rebuilds_per_100_frames": 100 * samples["bvh_rebuilds"] / len(render),
    }


def _fmt(x, spec: str = ".2f") -> str:
    return "–" if x is None else format(x, spec)


def _speedup(x: float | None) -> str:
    return "–" if x is None else f"{x:.1f}x"


def _cached(row: dict) -> str:
    if row.get("cached_mean_ms") is None:
        return "–"
    return f"{row['cached_mean_ms']:.3f} +- {row['cached_std_ms']:.3f} ({_speedup(row['cached_speedup_vs_cuda'])})"


def markdown(table: dict) -> str:
    meta = table["meta"]
    published = meta.get("paper_table", "none")
    title = f"{paper.TITLES[published]}, reproduced" if published in paper.TITLES else "scalability"
    lines = [
        f"# {meta['scenario']}: {title}",
        "",
        f"{meta['device']}, Warp {meta['warp']}, {meta['resolution'][0]}x{meta['resolution'][1]}, "
        f"{meta['frames']} frames after {meta['warmup']} warm-up, {meta['date']}, {_versions(meta)}.",
        "",
        "Columns: *render* is the frame's rendering including the refit (the paper's time column; timed by "
        f"{meta.get('render_timing', 'per-pass events')}); *physics* the backend's frame (MuJoCo C: host time; "
        "MJWarp and the FEM: device time) and *vertices* the kernel that writes the dynamic vertex buffer, "
        "each timed where it runs; *frame* = physics + vertices + render (the stages run one after another), "
        "except where *physics* says *overlapped*: the physics steps the next frame (MuJoCo C on the host, "
        "MJWarp and the FEM on a second stream) while the device renders this one, and *frame* is the wall time "
        "from the frame's start until its image and the physics stepped ahead are done, "
        "over the frames this implementation drew first. "
        "The speed-ups divide the paper's time by our render, then by our whole frame. *Cached render* (our "
        "rows) is the same frame drawn over the static list's kept layers and answers (render.reuse_static: "
        "the dynamic list alone rasterized and traced, every static reflection ray traced), beside the "
        "full per-frame render that the headline columns time. Paper: " + paper.CITATION + ".",
        "",
        "| # objects | triangles (x10^3) | dynamic triangles (x10^3) | render mean +- std (ms) | render min, max (ms) "
        "| implementation | physics | physics (ms) | vertices (ms) | frame (ms) | SSIM mean / min "
        "| render speed-up vs paper CUDA / OptiX | frame speed-up vs paper CUDA / OptiX | cached render (ms) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table["rows"]:
        lines.append(
            f"| {r['objects']} | {r['triangles_k']:.1f} | {r['dynamic_k']:.1f} | {r['mean_ms']:.3f} +- "
            f"{r['std_ms']:.3f} | {r['min_ms']:.3f}, {r['max_ms']:.3f} | {r['implementation']} | {r['physics']}"
            f"{', overlapped' if r.get('overlap') else ''} | "
            f"{r['physics_ms']:.3f} | {r['vertices_ms']:.3f} | {_fmt(r['frame_ms'], '.3f')} | "
            f"{_fmt(r['ssim_mean'], '.4f')} / {_fmt(r['ssim_min'], '.4f')} | "
            f"{_speedup(r['speedup_vs_cuda'])} / {_speedup(r['speedup_vs_optix'])} | "
            f"{_speedup(r['frame_speedup_vs_cuda'])} / {_speedup(r['frame_speedup_vs_optix'])} | "
            f"{_cached(r)} |")
    for impl, rows in paper.paper_table(published).items():
        for p in rows:
            lines.append(f"| {p['objects']} | {p['triangles_k']} | {p['dynamic_k']} | {p['mean_ms']} +- {p['std_ms']} "
                         f"| {p['min_ms']}, {p['max_ms']} | paper {impl} | – | – | – | – | – | – | – | – |")
    return "\n".join(lines) + "\n" + _verdict(table["rows"])


def _verdict(rows: list[dict]) -> str:
    """Per count: our render against the fastest peer's (every other implementation of the row)."""
    lines = []
    for count in dict.fromkeys(r["objects"] for r in rows):
        ours = [r for r in rows if r["objects"] == count and r["implementation"] == "simbench"]
        peers = [r for r in rows if r["objects"] == count and r["implementation"] != "simbench"]
        if ours and peers:
            best = min(peers, key=lambda r: r["mean_ms"])
            ratio = best["mean_ms"] / ours[0]["mean_ms"]
            verdict = "faster than" if ratio > 1 else "slower than"
            lines.append(f"- {count} objects: simbench {ours[0]['mean_ms']:.3f} ms, {verdict} the fastest peer "
                         f"({best['implementation']}, {best['mean_ms']:.3f} ms) by {max(ratio, 1 / ratio):.2f}x")
    if not lines:
        return ""
    return "\nVerdict (render, against the fastest other implementation of each count):\n\n" + "\n".join(lines) + "\n"


def _versions(meta: dict) -> str:
    return ", ".join(f"{k} {meta[k]}" for k in ("mujoco", "mujoco_warp") if meta.get(k))


def csv_text(table: dict) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_COLUMNS)
    writer.writeheader()
    for r in table["rows"]:
        writer.writerow({k: r.get(k) for k in CSV_COLUMNS})
    return buf.getvalue()


def plot_png(table: dict) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    rows = table["rows"]
    for impl in dict.fromkeys(r["implementation"] for r in rows):
        pts = sorted((r["dynamic_k"] * 1e3, r["mean_ms"]) for r in rows if r["implementation"] == impl)
        ax.plot(*zip(*pts), marker="o", label=f"simbench: {impl}")
    for impl, prows in paper.paper_table(table["meta"].get("paper_table", "none")).items():
        ax.plot([p["dynamic_k"] * 1e3 for p in prows], [p["mean_ms"] for p in prows], linestyle="--", marker="s",
                label=f"paper {impl}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("dynamic triangles")
    ax.set_ylabel("frame rendering incl. refit (ms)")
    meta = table["meta"]
    ax.set_title(f"{meta['scenario']} on {meta['device']}, {meta['resolution'][0]}x{meta['resolution'][1]}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def write_outputs(table: dict, out: Path) -> None:
    """table.json, .csv, .md and the plot, all four from the same rows (a stopping signal waits)."""
    with uninterrupted():
        write_atomic(out / "table.json", json.dumps(table, indent=2))
        write_atomic(out / "table.csv", csv_text(table))
        write_atomic(out / "table.md", markdown(table))
        if table["rows"]:
            write_atomic(out / "plot.png", plot_png(table))


def start_table(spec: TableSpec, device_name: str, out: Path, resume: bool = False) -> tuple[dict, list]:
    """The table as far as OUT/table.json has it (with `resume`; checked to be the same measurement) and
    the rows still to measure: [(count, implementations)]."""
    for impl in spec.implementations:
        if impl not in IMPLEMENTATIONS:
            raise InputError("--implementations", "",
                             f"unknown {impl!r} (expected some of: {', '.join(IMPLEMENTATIONS)})")
    base = load_scenario(spec.scenario, spec.overrides)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(str(out), "--out", f"expected a folder that can be written ({exc.strerror})") from None
    meta = {"scenario": base.name, "kind": base.dynamic.kind, "paper_table": base.paper, "device": device_name,
            **provenance(),
            "resolution": list(base.render.resolution), "frames": spec.frames, "warmup": spec.warmup,
            "paper": paper.CITATION, "render_timing": "graph replay" if spec.render_graph else "per-pass events",
            "settings": list(spec.overrides.sets)}
    table = {"meta": meta, "rows": []}
    path = out / "table.json"
    if resume and path.exists():
        try:
            old = json.loads(path.read_text())
        except (json.JSONDecodeError, OSError) as exc:
            raise InputError(str(path), "", f"cannot resume from it ({exc})") from None
        for key in ("scenario", "device", "resolution", "frames", "warmup", "render_timing", "settings"):
            if old.get("meta", {}).get(key) != meta[key]:
                raise InputError(str(path), f"meta.{key}",
                                 f"expected {meta[key]!r} to resume, got {old.get('meta', {}).get(key)!r}")
        table["rows"] = old["rows"]
    done = {(r["objects"], r["implementation"]) for r in table["rows"]}
    todo = [(c, [i for i in spec.implementations if (c, i) not in done]) for c in spec.counts]
    return table, [(c, impls) for c, impls in todo if impls]


def add_rows(table: dict, rows: list[dict], out: Path) -> None:
    """Merge one count's rows into the table, in the order of a serial run, and save every file."""
    table["rows"] += rows
    table["rows"].sort(key=lambda r: (r["objects"], IMPLEMENTATIONS.index(r["implementation"])))
    write_outputs(table, out)


def measure_row(spec: TableSpec, count: int, implementations: list[str], device: wp.Device,
                progress=None) -> list[dict]:
    """The rows of one count (one per implementation)."""
    scenario = load_scenario(spec.scenario, dataclasses.replace(spec.overrides, count=count))
    return measure_count(scenario, device, spec, implementations, progress)


def run_table(spec: TableSpec, device: wp.Device, out: Path, resume: bool = False, progress: bool = True) -> dict:
    """Measure every (count, implementation) row not already in OUT/table.json (with `resume`), saving
    the files after each count."""
    for impl in spec.implementations:
        check_implementation(impl, device)
    table, todo = start_table(spec, device.name if device.is_cuda else "cpu", out, resume)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(todo) * (spec.frames + spec.warmup), unit="frame", disable=None,
                   desc=f"table {table['meta']['scenario']}")
    table["meta"]["status"] = "running"
    try:
        for count, impls in todo:
            add_rows(table, measure_row(spec, count, impls, device, bar), out)
        table["meta"]["status"] = "complete"
    except KeyboardInterrupt:
        table["meta"]["status"] = "interrupted"  # the rows of every finished count are kept
        raise
    finally:
        if bar:
            bar.close()
        write_outputs(table, out)
    return table
