"""The Markdown tables of README.md that come from benchmarks/results/, written between markers.

A block is `<!-- results:NAME -->` ... `<!-- /results -->`; this script rewrites each known block from
the result files it names (so every number in it comes from a file) and `--check` exits 1, naming
the blocks, when a committed block differs from what the files give.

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
RESULTS = ROOT / "benchmarks" / "results"
DOCUMENTS = [ROOT / "README.md"]
H200 = "h200_warp1.20.1_mujoco4.1.0"


def _load(name: str) -> dict:
    return json.loads((RESULTS / name).read_text())


def _x(value: float | None) -> str:
    return "–" if value is None else f"{value:.1f}x"


def _source(*names: str) -> str:
    return "Source: " + ", ".join(f"`benchmarks/results/{n}`" for n in names) + "."


def whole_frame(*tables: str) -> str:
    """One row per table row of our implementation: render, physics, vertices, frame and speed-ups."""
    lines = ["| objects | physics | render (ms) | physics (ms) | vertices (ms) | frame (ms) "
             "| frame vs paper CUDA / OptiX | render vs paper CUDA / OptiX |", "|---|---|---|---|---|---|---|---|"]
    metas = []
    for name in tables:
        table = _load(f"{name}/table.json")
        metas.append(table["meta"])
        for r in table["rows"]:
            if r["implementation"] != "simbench":
                continue
            lines.append(f"| {r['objects']} | {r['physics']} | {r['mean_ms']:.2f} | {r['physics_ms']:.2f} | "
                         f"{r['vertices_ms']:.3f} | {r['frame_ms']:.2f} | {_x(r['frame_speedup_vs_cuda'])} / "
                         f"{_x(r['frame_speedup_vs_optix'])} | {_x(r['speedup_vs_cuda'])} / "
                         f"{_x(r['speedup_vs_optix'])} |")
    m = metas[0]
    lines += ["", f"{m['device']}, Warp {m['warp']}, MuJoCo {m['mujoco']}, MJWarp {m['mujoco_warp']}, "
              f"{m['resolution'][0]}x{m['resolution'][1]}, {m['frames']} frames, {m['date']}, code at "
              + " / ".join(sorted({x['commit'] for x in metas})) + ". " + _source(*(f"{t}/table.json" for t in tables))]
    return "\n".join(lines)


def fem_solvers(name: str) -> str:
    data = _load(name)
    lines = ["| teapots | solver, passes per substep | launches per frame | physics ms per frame "
             "| peak / final median strain |", "|---|---|---|---|---|"]
    for r in data["fem"]:
        lines.append(f"| {r['count']} | {r['case']} | {r['launches_per_frame']} | {r['median_ms']:.2f} | "
                     f"{r['peak_median_strain']:.3f} / {r['final_median_strain']:.3f} |")
    lines += ["", f"{data['device']}, Warp {data['warp']}, {data['date']}, code at {data['commit']}. " + _source(name)]
    return "\n".join(lines)


def rigid_backends(name: str) -> str:
    data = _load(name)
    lines = ["| bunnies | settings (`--set`) | frames | median ms per frame | last 10 frames ms "
             "| floor penetration (bunny heights) | energy (J) |", "|---|---|---|---|---|---|---|"]
    for r in data["rigid"]:
        settings = ", ".join(s.removeprefix("physics.rigid.") for s in r["settings"])
        lines.append(f"| {r['count']} | {settings} | {r['frames']} | {r['median_ms']:.1f} | {r['last10_ms']:.1f} | "
                     f"{r['penetration_heights']:.4f} | {r['energy_j']:.0f} |")
    lines += ["", f"{data['device']} (and its host's CPU for MuJoCo C), MuJoCo {data['mujoco']}, MJWarp "
              f"{data['mujoco_warp']}, {data['date']}, code at {data['commit']}. " + _source(name)]
    return "\n".join(lines)


BLOCKS: dict[str, Callable[[], str]] = {
    "frame_table1": lambda: whole_frame(f"table1_bunnies_mujoco_{H200}_1920x1080_2026-12-16",
                                        f"table1_bunnies_mujoco_warp_{H200}_1920x1080_2026-12-16"),
    "frame_table2": lambda: whole_frame(f"table2_teapots_{H200}_1920x1080_2026-12-16"),
    "fem_solvers": lambda: fem_solvers(f"physics_backends_{H200}_2026-12-16_run1.json"),
    "rigid_backends": lambda: rigid_backends(f"physics_backends_{H200}_2026-12-16_run2.json"),
}
BLOCK = re.compile(r"(<!-- results:(\w+) -->\n)(.*?)(<!-- /results -->)", re.S)


def render(text: str) -> str:
    def fill(match: re.Match) -> str:
        name = match.group(2)
        if name not in BLOCKS:
            raise SystemExit(f"results_tables.py: unknown block {name!r} (expected one of: {', '.join(BLOCKS)})")
        return match.group(1) + BLOCKS[name]() + "\n" + match.group(4)

    return BLOCK.sub(fill, text)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a committed block is out of date")
    args = parser.parse_args()
    stale = []
    for path in DOCUMENTS:
        text = path.read_text()
        new = render(text)
        if new != text:
            stale += [f"{path.name}: {m.group(2)}" for m, n in zip(BLOCK.finditer(text), BLOCK.finditer(new))
                      if m.group(3) != n.group(3)]
            if not args.check:
                tmp = path.with_name(path.name + ".tmp")
                tmp.write_text(new)
                tmp.replace(path)
    if args.check and stale:
        print("results_tables.py: out of date: " + ", ".join(stale) + " (run python3 benchmarks/results_tables.py)",
              file=sys.stderr)
        return 1
    print(("rewrote " if stale else "up to date: ") + (", ".join(stale) or ", ".join(p.name for p in DOCUMENTS)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
