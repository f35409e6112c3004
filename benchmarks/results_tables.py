"""The Markdown that is generated: results tables from benchmarks/results/, the `auto` rules of
simbench/policy.py, and docs/scenarios.md.

In README.md, benchmarks/README.md and docs/physics.md a block is `<!-- results:NAME -->` ... `<!-- /results -->`;
this script rewrites each known block from the result files it names (so every number in it comes
from a file), and docs/scenarios.md from the scenario schema (simbench.scenario.keys_markdown).
`--check` exits 1, naming what is stale, when a committed file differs from what this would write.

    python3 benchmarks/results_tables.py            # rewrite the blocks
    python3 benchmarks/results_tables.py --check    # CI: are they up to date?
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
SCENARIO_KEYS = ROOT / "docs" / "scenarios.md"
RESULTS = ROOT / "benchmarks" / "results"
DOCUMENTS = [ROOT / "README.md", ROOT / "benchmarks" / "README.md", ROOT / "docs" / "physics.md"]
H200 = "h200_warp1.20.1_mujoco4.1.0"
H100_NOW = "h100_warp1.20.1_mujoco4.1.0_1920x1080_2026-12-24"  # the paper's tables on the renderer of today
AB_H100 = "render_ab_h100_warp1.20.1_1920x1080_2026-12-24"
H100 = "h100_warp1.19.0_1920x1080_2026-12-12"


def _load(name: str) -> dict:
    return json.loads((RESULTS / name).read_text())


def _header(*columns: str) -> list[str]:
    """A Markdown table's first two lines."""
    return ["| " + " | ".join(columns) + " |", "|---" * len(columns) + "|"]


def _x(value: float | None) -> str:
    return "–" if value is None else f"{value:.1f}x"


def _footer(meta: dict, details: str, *sources: str) -> list[str]:
    """The line under a table: where and how it was measured, and the files it comes from (each of
    which records its commit and command; prose names neither)."""
    return ["", f"{meta['device']}, Warp {meta['warp']}, {details}, {meta['date']}. " + _source(*sources)]


def _source(*names: str) -> str:
    return "Source: " + ", ".join(f"`benchmarks/results/{n}`" for n in names) + "."


def whole_frame(*tables: str) -> str:
    """One row per table row of our implementation: render, physics, vertices, frame and speed-ups."""
    loaded = [_load(f"{name}/table.json") for name in tables]
    ours = [r for table in loaded for r in table["rows"] if r["implementation"] == "simbench"]
    kept = any("cached_mean_ms" in r for r in ours)  # the frame over kept static layers and answers beside it
    lines = _header(
        "objects",
        "physics",
        "render (ms)",
        *(["render over kept static (ms)"] if kept else []),
        "physics (ms)",
        "vertices (ms)",
        "frame (ms)",
        "frame vs paper CUDA / OptiX",
        "render vs paper CUDA / OptiX",
    )
    metas = [table["meta"] for table in loaded]
    for r in ours:
        cached = [f"{r['cached_mean_ms']:.2f}" if "cached_mean_ms" in r else "–"] if kept else []
        lines.append(
            f"| {r['objects']} | {r['physics']}{', overlapped' if r.get('overlap') else ''} | "
            f"{r['mean_ms']:.2f} | " + "".join(f"{c} | " for c in cached) + f"{r['physics_ms']:.2f} | "
            f"{r['vertices_ms']:.3f} | {r['frame_ms']:.2f} | {_x(r['frame_speedup_vs_cuda'])} / "
            f"{_x(r['frame_speedup_vs_optix'])} | {_x(r['speedup_vs_cuda'])} / "
            f"{_x(r['speedup_vs_optix'])} |"
        )
    m = metas[0]
    lines += _footer(
        m,
        f"MuJoCo {m['mujoco']}, MJWarp {m['mujoco_warp']}, {m['resolution'][0]}x{m['resolution'][1]}, "
        f"{m['frames']} frames",
        *(f"{t}/table.json" for t in tables),
    )
    return "\n".join(lines)


def fem_solvers(name: str) -> str:
    data = _load(name)
    lines = _header(
        "teapots",
        "solver, passes per substep",
        "launches per frame",
        "physics ms per frame",
        "peak / final median strain",
    )
    for r in data["fem"]:
        lines.append(
            f"| {r['count']} | {r['case']} | {r['launches_per_frame']} | {r['median_ms']:.2f} | "
            f"{r['peak_median_strain']:.3f} / {r['final_median_strain']:.3f} |"
        )
    lines += _footer(data, "FEM physics and its vertex kernel only", name)
    return "\n".join(lines)


def fem_versions(versions: list[tuple[str, str]]) -> str:
    """The same FEM cases measured, in one call on one card, at successive versions of the FEM:
    (label, result file) from the oldest; each row a case, each version its ms and launches per frame."""
    data = [(label, _load(name)) for label, name in versions]
    lines = _header("teapots", "solver, passes per substep", *(f"{label}: ms (launches)" for label, _ in data),
                    "speed-up")
    for r in data[-1][1]["fem"]:
        runs = [next(x for x in d["fem"] if (x["count"], x["case"]) == (r["count"], r["case"])) for _, d in data]
        lines.append(f"| {r['count']} | {r['case']} | "
                     + " | ".join(f"{x['median_ms']:.1f} ({x['launches_per_frame']})" for x in runs)
                     + f" | {runs[0]['median_ms'] / runs[-1]['median_ms']:.1f}x |")
    lines += _footer(data[-1][1], "FEM physics and its vertex kernel per frame, median of the frames",
                     *(n for _, n in versions))
    return "\n".join(lines)


def rigid_backends(name: str, host: str = "on the GPU machine's host CPU") -> str:
    """The rigid backends and their settings: time per frame and what they do to the pile."""
    data = _load(name)
    lines = _header(
        "bunnies",
        "settings (`--set`)",
        "frames",
        "median ms per frame",
        "last 10 frames ms",
        "floor penetration (bunny heights)",
        "deepest contact, last 10 frames (bunny heights)",
        "energy (J)",
    )
    for r in data["rigid"]:
        settings = ", ".join(s.removeprefix("physics.rigid.").removeprefix("physics.") for s in r["settings"])
        deepest = r.get("deepest_contact_last10_heights")
        lines.append(
            f"| {r['count']} | {settings} | {r['frames']} | {r['median_ms']:.1f} | {r['last10_ms']:.1f} | "
            f"{r['penetration_heights']:.4f} | {'–' if deepest is None else f'{deepest:.4f}'} | {r['energy_j']:.0f} |"
        )
    lines += _footer(data, f"MuJoCo {data['mujoco']} ({host}), MJWarp {data['mujoco_warp']}", name)
    return "\n".join(lines)


def _commit(meta: dict) -> str:
    return meta.get("commit") or "not recorded in the file"


def render_tables(name: str) -> str:
    """A paper table's render columns for every implementation (the paper's time column)."""
    table = _load(f"{name}/table.json")
    rows = table["rows"]
    impls = list(dict.fromkeys(r["implementation"] for r in rows))
    lines = [
        "| objects | dynamic triangles (x10^3) | "
        + " | ".join(f"{i} (ms)" for i in impls)
        + " | paper CUDA / OptiX (ms) | simbench vs paper CUDA / OptiX | SSIM |",
        "|---" * (len(impls) + 5) + "|",
    ]
    for count in dict.fromkeys(r["objects"] for r in rows):
        by = {r["implementation"]: r for r in rows if r["objects"] == count}
        ours = by.get("simbench") or next(iter(by.values()))
        paper = f"{ours['paper_cuda_ms']} / {ours['paper_optix_ms']}" if ours["paper_cuda_ms"] is not None else "–"
        ssim = "–" if ours["ssim_mean"] is None else f"{ours['ssim_mean']:.4f}"
        lines.append(
            f"| {count} | {ours['dynamic_k']:.1f} | "
            + " | ".join(f"{by[i]['mean_ms']:.2f} ± {by[i]['std_ms']:.2f}" if i in by else "–" for i in impls)
            + f" | {paper} | {_x(ours['speedup_vs_cuda'])} / {_x(ours['speedup_vs_optix'])} | {ssim} |"
        )
    m = table["meta"]
    lines += _footer(
        m,
        f"{m['resolution'][0]}x{m['resolution'][1]}, {m['frames']} frames after {m['warmup']}, "
        f"{m.get('render_timing', 'per-pass events')}",
        f"{name}/table.json",
    )
    return "\n".join(lines)


def large_table(name: str) -> str:
    table = _load(f"{name}/table.json")
    lines = _header(
        "bunnies",
        "dynamic triangles (x10^3)",
        "simbench render (ms)",
        "max (ms)",
        "rebuild (ms)",
        "wp.Mesh (ms)",
        "physics (ms)",
    )
    for count in dict.fromkeys(r["objects"] for r in sorted(table["rows"], key=lambda r: r["objects"])):
        by = {r["implementation"]: r for r in table["rows"] if r["objects"] == count}
        ours = by["simbench"]
        lines.append(
            f"| {count:,} | {ours['dynamic_k']:.0f} | {ours['mean_ms']:.2f} ± {ours['std_ms']:.2f} | "
            f"{ours['max_ms']:.2f} | "
            + " | ".join(f"{by[i]['mean_ms']:.2f}" if i in by else "–" for i in ("rebuild", "wp.Mesh"))
            + f" | {ours['physics_ms']:.0f} |"
        )
    m = table["meta"]
    lines += _footer(
        m,
        f"{m['resolution'][0]}x{m['resolution'][1]}, {m['frames']} frames, physics by MuJoCo C "
        "(before the MJWarp backend)",
        f"{name}/table.json",
    )
    return "\n".join(lines)


def quality(name: str) -> str:
    data = _load(name)
    lines = _header(
        "scenario",
        "objects",
        "SSIM hybrid / SSR alone",
        "RMSE hybrid / SSR alone",
        "pixels by SSR (sky)",
        "pixels ray-traced",
    )
    for q in data["quality"]:
        lines.append(
            f"| {q['scenario']} | {q['count']} | {q['ssim']['hybrid']:.4f} / {q['ssim']['ssr_only']:.4f} | "
            f"{q['rmse']['hybrid']:.4f} / {q['rmse']['ssr_only']:.4f} | {q['ssr_pixels']:,} "
            f"({q['ssr_sky_pixels']:,}) | {q['raytraced_pixels']:,} |"
        )
    q0 = data["quality"][0]
    lines += _footer(
        data,
        f"{q0['resolution'][0]}x{q0['resolution'][1]}, shadow maps {q0['shadow_map_resolution']}², "
        "first frame against the ray-traced reference",
        name,
    )
    return "\n".join(lines)


def quality_by_shadow(name: str) -> str:
    """SSIM / RMSE of the hybrid against the reference per scene and shadow mode, and the shadow rays
    each mode traced (the reference traces one per light from every lit pixel)."""
    data = _load(name)
    modes = list(dict.fromkeys(q["shadow"] for q in data["quality"]))
    lines = _header("scenario", "objects", *(f"{m}: SSIM / RMSE" for m in modes), "hybrid: pixels with shadow rays")
    cases = list(dict.fromkeys((q["scenario"], q["count"]) for q in data["quality"]))
    for scenario, count in cases:
        rows = {q["shadow"]: q for q in data["quality"] if (q["scenario"], q["count"]) == (scenario, count)}
        cells = [f"{rows[m]['ssim']['hybrid']:.4f} / {rows[m]['rmse']['hybrid']:.4f}" for m in modes]
        pixels = rows["hybrid"]["resolution"][0] * rows["hybrid"]["resolution"][1] if "hybrid" in rows else 0
        undecided = (f"{rows['hybrid']['shadow_undecided_pixels']:,} "
                     f"({rows['hybrid']['shadow_undecided_pixels'] / pixels:.0%})") if pixels else "–"
        lines.append(f"| {scenario} | {count} | " + " | ".join(cells) + f" | {undecided} |")
    q0 = data["quality"][0]
    lines += _footer(data, f"{q0['resolution'][0]}x{q0['resolution'][1]}, shadow maps {q0['shadow_map_resolution']}², "
                     "smooth shading, first frame against the ray-traced reference", name)
    return "\n".join(lines)


def sweep_scaling(name: str) -> str:
    """`benchmarks/sweep_scaling.py`: one sweep serially and as Ray tasks."""
    data = _load(name)
    grid = data["grid"]
    lines = _header("mode", "wall time (s)", "rows", "speed-up", "rows agree")
    serial = data["modes"]["serial"]["wall_s"]
    for mode, label in (("serial", "serial"), ("ray_local", f"`--cluster local`, {data['cpus']} CPUs")):
        wall = data["modes"][mode]["wall_s"]
        lines.append(f"| {label} | {wall:.0f} | {data['rows']} | {serial / wall:.2f}x | "
                     f"{'yes' if data['rows_agree'] else 'no'} |")
    details = (f"scenarios {', '.join(grid['scenarios'])}, counts {grid['counts'][0]}-{grid['counts'][-1]}, "
               f"{grid['resolutions'][0]}, {grid['frames']} frames after {grid['warmup']}")
    lines += ["", f"{data['device']}, Warp {data['warp']}, {details}, {data['date']}. " + _source(name)]
    return "\n".join(lines)


def render_passes(name: str) -> str:
    data = _load(name)
    passes = ["refit", "raster", "shadow_map", "direct", "ssr", "raytrace", "compose"]
    lines = [
        "| scene | sky resolved | frame as a graph (ms) | frame by events | "
        + " | ".join(passes)
        + " | pixels by SSR / ray-traced |",
        "|---" * (len(passes) + 5) + "|",
    ]
    for t in data["timing"]:
        ms = t["ms_median"]
        lines.append(
            f"| {t['scenario']} x{t['count']} | {'yes' if t['resolve_sky'] else 'no'} | "
            f"{t['graph_frame_ms']['median']:.2f} | {ms['frame']:.2f} | "
            + " | ".join(f"{ms.get(p, 0.0):.2f}" for p in passes)
            + f" | {t['ssr_pixels']:,} / {t['raytraced_pixels']:,} |"
        )
    lines += _footer(data, "1920x1080, median of the frames, per pass by CUDA events", name)
    return "\n".join(lines)


def bvh_table(name: str) -> str:
    data = _load(name)
    builders = [
        ("ours", "Karras"),
        ("ours_ploc", "PLOC"),
        ("ours_hploc", "H-PLOC"),
        ("wp_mesh_lbvh", "wp.Mesh LBVH"),
        ("wp_mesh_sah", "wp.Mesh SAH"),
        ("wp_mesh_cubql", "wp.Mesh cuBQL"),
    ]
    lines = _header(
        "triangles",
        "builder",
        "build (ms)",
        "build as a graph (ms)",
        "refit as a graph (ms)",
        "SAH cost",
        "coherent Mrays/s",
        "incoherent Mrays/s",
    )
    for size in data["sizes"]:
        for key, label in builders:
            b = size.get(key)
            if b is None:
                continue
            sah = f"{b['sah_cost']:.1f}" if "sah_cost" in b else "–"
            graph = "–" if b.get("build_graph_ms") is None else f"{b['build_graph_ms']:.3f}"
            lines.append(
                f"| {size['triangles']:,} | {label} | {b['build_ms']:.2f} | {graph} | {b['refit_graph_ms']:.3f} | "
                f"{sah} | {b['coherent_mrays_per_s']:.0f} | {b['incoherent_mrays_per_s']:.0f} |"
            )
    lines += _footer(
        data,
        f"coherent: a camera ray per pixel at 1920x1080, incoherent: {data['random_rays']:,} random "
        f"rays; {data['timing']}",
        name,
    )
    return "\n".join(lines)


def bench_noise(name: str) -> str:
    """benchmarks/bench_noise.py: the bench's verdicts on unchanged code and on a planted slowdown."""
    runs = [json.loads(line) for line in (RESULTS / name).read_text().splitlines() if line.strip()]
    unchanged = [r for r in runs if not r["planted_slowdown"]]
    planted = [r for r in runs if r["planted_slowdown"]]
    slowdown = planted[0]["planted_slowdown"] if planted else 0.0
    lines = _header("case", "unchanged code: runs", "passed", "called faster (passes)", "measured again",
                    f"{slowdown:.0%} slower: runs", "called slower")
    def count(rows: list[dict], case: str, *states: str) -> int:
        return sum(r["cases"][case]["status"] in states for r in rows)

    for case in runs[0]["cases"]:
        again = sum(len(r["cases"][case]["attempts"]) > 1 for r in unchanged)
        lines.append(f"| {case} | {len(unchanged)} | {count(unchanged, case, 'unchanged', 'faster')} | "
                     f"{count(unchanged, case, 'faster')} | {again} | {len(planted)} | "
                     f"{count(planted, case, 'slower')} |")
    lines += _footer(runs[0], f"{runs[0]['repeats']} repeats a case, against the committed baseline", name)
    return "\n".join(lines)


def first_run(name: str) -> str:
    """benchmarks/first_run.py: the README's commands on a fresh machine, cold and warm."""
    data = _load(name)
    runs = data["runs"]
    text = (f"On {data['cores']} cores without a GPU the main job took {runs['cold']['seconds']:.0f} s the first "
            f"time (every kernel compiled; its first line came after {runs['cold']['first_line_s']:.1f} s) and "
            f"{runs['warm']['seconds']:.0f} s once the kernels were in Warp's cache.")
    if "tests" in runs:
        summary = runs["tests"]["last_lines"][-1].strip("= ").split(" in ")[0]  # e.g. "246 passed"
        text += f" The tests took {runs['tests']['seconds'] / 60:.1f} min ({summary})."
    return "\n".join([text, *_footer(data, "wall clock", name)])


def index() -> str:
    """Every result file or folder: what it measured, on what, when, at which commit (from its contents)."""
    lines = _header("result", "benchmark", "device", "Warp", "date", "commit")
    for path in sorted(RESULTS.iterdir()):
        file = path / "table.json" if path.is_dir() else path
        if file.suffix not in (".json", ".jsonl") or not file.exists():
            continue
        text = file.read_text()
        data = json.loads(text.splitlines()[0] if file.suffix == ".jsonl" else text)
        meta = data.get("meta", data)
        what = (f"bench {meta['suite']}" if "suite" in meta else meta.get("benchmark")) or (
            f"table {meta['scenario']}" if "scenario" in meta else path.name.split("_")[0]
        )
        lines.append(
            f"| `{path.name}` | {what} | "
            f"{meta.get('device', '–')} | {meta.get('warp', '–')} | {meta.get('date', '–')} | "
            f"{_commit(meta)} |"
        )
    return "\n".join(lines)


RENDER_H100 = "render_h100_warp1.20.1_1920x1080_2026-12-22"  # the render goals' runs
BLOCKS: dict[str, Callable[[], str]] = {
    "render_table1": lambda: render_tables(f"table1_bunnies_{H100}"),
    "render_table2": lambda: render_tables(f"table2_teapots_{H100}"),
    "large": lambda: large_table(f"table_bunnies_large_{H100}"),
    "quality": lambda: quality("render_quality_cpu_warp1.19.0_1280x720_2026-12-12.json"),
    "render_passes": lambda: render_passes(f"{RENDER_H100}_bounded_tile_tests.json"),
    "render_passes_kept": lambda: render_passes(f"{RENDER_H100}_bounded_tile_tests_reuse_static.json"),
    "render_goals": lambda: render_goals([
        ("counted and cut", f"{RENDER_H100}.json",
         f"{RENDER_H100}_reuse_static.json"),
        ("+ warp tiles 8 x 4, launch tuning, kept reflections alone",
         f"{RENDER_H100}_kept_reflections.json",
         f"{RENDER_H100}_kept_reflections_reuse_static.json"),
        ("+ kept static paths, warp tiles 4 x 8", f"{RENDER_H100}_kept_paths.json",
         f"{RENDER_H100}_kept_paths_reuse_static.json"),
        ("+ kept direct light, launches re-tuned", f"{RENDER_H100}_kept_light.json",
         f"{RENDER_H100}_kept_light_reuse_static.json"),
        ("+ kept hits' light, kept tiles", f"{RENDER_H100}_kept_tiles.json",
         f"{RENDER_H100}_kept_tiles_reuse_static.json"),
        ("+ no fused multiply-add", f"{RENDER_H100}_unfused.json", f"{RENDER_H100}_unfused_reuse_static.json"),
        ("+ a beam's short stack", f"{RENDER_H100}_unfused_short_stack.json",
         f"{RENDER_H100}_unfused_short_stack_reuse_static.json"),
        ("+ a kept tile's tests bounded", f"{RENDER_H100}_bounded_tile_tests.json",
         f"{RENDER_H100}_bounded_tile_tests_reuse_static.json")], (0.5, 0.25)),
    "render_ab": lambda: render_ab(
        [(label, f"render_ab_h100_warp1.20.1_1920x1080_2026-12-22_run1_{name}.json") for label, name in (
            ("before the work was counted", "before_render_work"), ("counted and cut", "main"),
            ("+ 32-byte tree nodes", "quantized_nodes"))],
        [(label, f"render_ab_h100_warp1.20.1_1920x1080_2026-12-22_run2_{name}.json") for label, name in (
            ("counted and cut", "main"), ("+ warp tiles", "warp_tiles"), ("+ warp tiles and launch tuning",
                                                                        "warp_tiles_tuned"))],
        *([(label, f"render_ab_h100_warp1.20.1_1920x1080_2026-12-22_run{run}_{name}.json") for label, name in (
            ("warp tiles 8 x 4, tuned", "main"), ("+ direct light a thread per row", "direct_1_rows"),
            ("+ direct light a thread per 2 rows", "direct_2_rows"), ("warp tiles 4 x 8", "tiles_4x8"),
            ("warp tiles 8 x 4, tuned, again", "main_again"))] for run in (3, 4))),
    "bvh": lambda: bvh_table("bvh_h100_warp1.19.0_1920x1080_2026-12-12_ploc.json"),
    "bench_noise": lambda: bench_noise("bench_ci_noise_cpu2_warp1.20.1_2026-12-17.jsonl"),
    "bench_noise_now": lambda: bench_noise("bench_ci_noise_cpu2_warp1.20.1_2026-12-24.jsonl"),
    "first_run": lambda: first_run("first_run_cpu2_warp1.20.1_2026-12-24b.json"),
    "quality_shadows": lambda: quality_by_shadow("render_quality_shadows_cpu_warp1.20.1_1280x720_2026-12-24.json"),
    "sweep_scaling": lambda: sweep_scaling("sweep_scaling_cpu2_warp1.20.1_2026-12-16.json"),
    "index": index,
    "frame_table1": lambda: whole_frame(f"table1_bunnies_mujoco_{H100_NOW}", f"table1_bunnies_mujoco_warp_{H100_NOW}"),
    "frame_table2": lambda: whole_frame(f"table2_teapots_{H100_NOW}"),
    "frame_in_turn": lambda: whole_frame(f"table1_bunnies_mujoco_sequential_{H100_NOW}",
                                         f"table1_bunnies_mujoco_warp_sequential_{H100_NOW}",
                                         f"table2_teapots_sequential_{H100_NOW}"),
    "frame_overlapped_h200": lambda: whole_frame(f"table1_bunnies_mujoco_{H200}_1920x1080_2026-12-24",
                                                 f"table1_bunnies_mujoco_warp_{H200}_1920x1080_2026-12-24",
                                                 f"table2_teapots_{H200}_1920x1080_2026-12-24"),
    "render_goals_h100": lambda: render_goals([
        ("kept rays whose beam reaches nothing walk nothing; a raster unit a tile row",
         "render_h100_warp1.20.1_1920x1080_2026-12-24.json",
         "render_h100_warp1.20.1_1920x1080_2026-12-24_reuse_static.json")], (0.5, 0.25)),
    "render_ab_units": lambda: render_ab([(label, f"{AB_H100}_run1_{name}.json") for label, name in (
        ("a unit a tile (small triangles) or a tile row (large)", "split"),
        ("a unit a tile row for every triangle", "rows"),
        ("a unit a tile or a tile row, again", "split_again"))]),
    "render_ab_units_kept": lambda: render_ab([(label, f"{AB_H100}_run2_{name}_reuse_static.json") for label, name in (
        ("a unit a tile (small triangles) or a tile row (large)", "split"),
        ("a unit a tile row for every triangle", "rows"),
        ("a unit a tile or a tile row, again", "split_again"))]),
    "render_goals_h200": lambda: render_goals([
        ("kept tiles' tests bounded, kept rays walking from their tile's node",
         "render_h200_warp1.20.1_1920x1080_2026-12-24.json",
         "render_h200_warp1.20.1_1920x1080_2026-12-24_reuse_static.json")], (0.5, 0.25)),
    "fem_solvers": lambda: fem_solvers(f"physics_backends_{H200}_2026-12-16_run1.json"),
    "fem_versions_cpu": lambda: fem_versions([
        ("an SVD a pass", "physics_fem_cpu2_warp1.20.1_2026-12-16_svd_nocull.json"),
        ("+ contact boxes", "physics_fem_cpu2_warp1.20.1_2026-12-16_svd.json"),
        ("+ tracked rotations, contiguous gather, fused launches", "physics_fem_cpu2_warp1.20.1_2026-12-16.json"),
    ]),
    "rigid_backends": lambda: rigid_backends(f"physics_backends_{H200}_2026-12-16_run2.json"),
    "rigid_settings_cpu": lambda: rigid_backends("physics_rigid_settings_cpu2_mujoco4.1.0_2026-12-16.json",
                                                 host="2 cores"),
    "rigid_sleep_cpu": lambda: rigid_backends("physics_rigid_sleep_cpu2_mujoco4.1.0_2026-12-17.json", host="2 cores"),
}
def render_work(before: str, full: str, kept: str) -> str:
    """A steady-state frame's work per case: before, the full per-frame render now, and over the kept
    static layers and answers, each total as a ratio to before."""
    runs = [_load(name) for name in (before, full, kept)]
    keys = ("fragments", "ssr_samples", "nodes", "shadow_rays", "bytes")

    def cell(now: dict, then: dict, key: str) -> str:
        ratio = f" ({now[key] / then[key]:.2f})" if then[key] else ""
        return f"{now[key] / 1e6:.2f}{ratio}"

    def warp_use(row: dict) -> str:
        """SSR's and the fallback's counted work over what their warps pay for it, in warp tiles (and
        with the threads taking rows)."""
        if "warp_cost_in_rows" not in row:
            return "–"
        ssr, traced, rows = row["work"]["ssr"], row["work"]["raytrace"], row["warp_cost_in_rows"]

        def use(work: int, paid: int) -> str:
            return f"{work / paid:.2f}" if paid else "–"

        return (f"{use(ssr['loop_passes'], ssr['warp_loop_passes'])} / {use(traced['nodes'], traced['warp_nodes'])} "
                f"({use(ssr['loop_passes'], rows['ssr'])} / {use(traced['nodes'], rows['raytrace'])})")

    lines = _header("case", "frame", "fragments tested (M)", "SSR samples + cells (M)", "nodes visited (M)",
                    "shadow rays (M)", "bytes (M, model)", "operations (ratio)", "device operations",
                    "warp use: SSR / fallback (in rows)")
    for case in runs[0]["cases"]:
        key = (case["scenario"], case["count"])
        rows = [next(c for c in run["cases"] if (c["scenario"], c["count"]) == key) for run in runs]
        then = rows[0]["work_total"]
        ops_then = sum(then[k] for k in keys[:4])
        for label, row in zip(("before", "full per frame", "kept static"), rows):
            now = row["work_total"]
            ops = sum(now[k] for k in keys[:4])
            lines.append(f"| {key[0]} x{key[1]} | {label} | " + " | ".join(cell(now, then, k) for k in keys)
                         + f" | {ops / ops_then:.2f} | {row['device_operations']} | {warp_use(row)} |")
    meta = runs[1]
    return "\n".join(lines + _footer(
        meta, f"{meta['resolution'][0]}x{meta['resolution'][1]}, the last of {meta['frames']} frames, "
        "ratios to before; operations: fragments + SSR samples and cells + nodes + shadow rays",
        before, full, kept))


def render_ab(*runs: list[tuple[str, str]]) -> str:
    """Versions of the renderer timed one after another on one machine (each run), beside the run's
    first version: the whole frame as a CUDA graph per case, and the passes that moved."""
    first = _load(runs[0][0][1])
    cases = [(t["scenario"], t["count"]) for t in first["timing"]]
    big = [c for c in cases if c[1] == max(n for _, n in cases)]
    lines = _header("run", "version", *(f"{s} x{n}: frame (ms)" for s, n in cases),
                    *(f"{s} x{n}: ssr / raytrace" for s, n in big))
    for k, run in enumerate(runs, start=1):
        timings = [{(t["scenario"], t["count"]): t for t in _load(name)["timing"]} for _, name in run]
        for (label, _), timing in zip(run, timings):
            frames = [f"{timing[c]['graph_frame_ms']['median']:.2f} "
                      f"({timing[c]['graph_frame_ms']['median'] / timings[0][c]['graph_frame_ms']['median']:.2f})"
                      for c in cases]
            passes = [f"{timing[c]['ms_median']['ssr']:.2f} / {timing[c]['ms_median']['raytrace']:.2f}" for c in big]
            lines.append(f"| {k} | {label} | " + " | ".join(frames + passes) + " |")
    names = [name for run in runs for _, name in run]
    return "\n".join(lines + _footer(
        first, f"{first['timing'][0]['resolution'][0]}x{first['timing'][0]['resolution'][1]}, median of the frames "
        "(the frame as a CUDA graph, its ratio to the run's first row; passes by CUDA events)", *names))


def render_goals(versions: list[tuple[str, str, str]], goals: tuple[float, float]) -> str:
    """The render goals' cases per version: the frame as a CUDA graph, the full per-frame render and over
    kept static layers and answers (render.reuse_static), each version's pair of files from one run."""
    runs = [(label, _load(full), _load(kept)) for label, full, kept in versions]
    cases = [(t["scenario"], t["count"]) for t in runs[0][1]["timing"]]
    lines = _header("version", "frame", *(f"{s} x{n} (ms)" for s, n in cases))
    for label, *modes in runs:
        for mode, data in zip((f"full per frame (goal {goals[0]} ms)", f"kept static (goal {goals[1]} ms)"), modes):
            timing = {(t["scenario"], t["count"]): t for t in data["timing"]}
            lines.append(f"| {label} | {mode} | "
                         + " | ".join(f"{timing[c]['graph_frame_ms']['median']:.2f}" for c in cases) + " |")
    names = [name for _, *pair in versions for name in pair]
    return "\n".join(lines + _footer(runs[0][1], "1920x1080, median of 100 frames as a CUDA graph; each version's "
                                     "two rows from one machine, the versions from different starts of one kind",
                                     *names))


def policy_table() -> str:
    """The `auto` rules and their numbers, from simbench.policy (code, not a result file)."""
    from simbench.policy import RULES

    lines = _header("key", "bodies", "auto means", "why")
    lines += [f"| `{key}` | {n} | {rule} | {why} |" for key, (n, rule, why) in RULES.items()]
    return "\n".join([*lines, "", "From `simbench/policy.py`, which the code reads."])


BLOCKS["policy"] = policy_table
BLOCKS["render_work"] = lambda: render_work("render_work_cpu2_warp1.20.1_1920x1080_2026-12-17_before.json",
                                            "render_work_cpu2_warp1.20.1_1920x1080_2026-12-24.json",
                                            "render_work_cpu2_warp1.20.1_1920x1080_2026-12-24_reuse_static.json")
BLOCK = re.compile(r"(<!-- results:(\w+) -->\n)(.*?)(<!-- /results -->)", re.S)


def render(text: str) -> str:
    def fill(match: re.Match) -> str:
        name = match.group(2)
        if name not in BLOCKS:
            raise SystemExit(f"results_tables.py: unknown block {name!r} (expected one of: {', '.join(BLOCKS)})")
        return match.group(1) + BLOCKS[name]() + "\n" + match.group(4)

    return BLOCK.sub(fill, text)


def scenario_keys() -> str:
    from simbench.scenario import keys_markdown

    return (
        "# Scenario keys\n\n"
        "<!-- generated by benchmarks/results_tables.py from simbench/scenario.py: do not edit -->\n\n"
        "A scenario is a TOML file (`scenarios/*.toml`); every key below may also be given on the command line as\n"
        "`--set KEY=VALUE` (a TOML value, or a bare string). `[]` is an array of tables (`[[static]]`), `NAME` a\n"
        "table's own name (`[materials.floor]`). A bad key or value is one line naming the file, the key and what\n"
        "was expected, and exit code 2.\n\n" + keys_markdown() + "\n"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a committed block is out of date")
    args = parser.parse_args()
    stale = []
    for path in DOCUMENTS:
        if not path.exists():
            continue
        text = path.read_text()
        new = render(text)
        if new != text:
            stale += [
                f"{path.relative_to(ROOT)}: {m.group(2)}"
                for m, n in zip(BLOCK.finditer(text), BLOCK.finditer(new))
                if m.group(3) != n.group(3)
            ]
            if not args.check:
                tmp = path.with_name(path.name + ".tmp")
                tmp.write_text(new)
                tmp.replace(path)
    keys = scenario_keys()
    if not SCENARIO_KEYS.exists() or SCENARIO_KEYS.read_text() != keys:
        stale.append("docs/scenarios.md")
        if not args.check:
            SCENARIO_KEYS.parent.mkdir(exist_ok=True)
            SCENARIO_KEYS.write_text(keys)
    if args.check and stale:
        print(
            "results_tables.py: out of date: " + ", ".join(stale) + " (run python3 benchmarks/results_tables.py)",
            file=sys.stderr,
        )
        return 1
    names = ", ".join(stale) or ", ".join(str(p.relative_to(ROOT)) for p in DOCUMENTS)
    print(("rewrote " if stale else "up to date: ") + names)
    return 0


if __name__ == "__main__":
    sys.exit(main())
