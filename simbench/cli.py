"""`simbench` command line: one subcommand per capability that exists."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections.abc import Callable, Sequence

from simbench.errors import InputError, SimulationError
from simbench.files import STOPPING_SIGNALS, forget_signals, stop_on_signal


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (exit 2), as every other bad input is."""

    def error(self, message: str) -> None:
        self.exit(2, f"{self.prog}: error: {message}\n")


def int_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse type: an integer >= `minimum`."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}")
        return value

    return parse


def resolution_arg(text: str) -> tuple[int, int]:
    """An argparse type: WIDTHxHEIGHT (scenario.parse_resolution)."""
    from simbench.scenario import parse_resolution

    try:
        return parse_resolution(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario name (scenarios/NAME.toml) or path to a .toml file")
    p.add_argument("--count", type=int, help="number of dynamic objects (overrides dynamic.count)")
    p.add_argument("--resolution", type=resolution_arg, help="WIDTHxHEIGHT (overrides render.resolution)")
    p.add_argument("--frames", type=int, help="frames to simulate (overrides frames)")
    p.add_argument("--seed", type=int, help="spawn seed (overrides dynamic.seed)")
    p.add_argument("--device", help="Warp device: cpu, cuda, cuda:N (default: CUDA if present, else CPU)")
    _add_set_arg(p)


def _add_set_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                   help="override any scenario key, checked like the file (repeatable), e.g. "
                        "physics.rigid.backend=mujoco_warp")


def _load(args: argparse.Namespace):
    from simbench.scenario import Overrides, load_scenario

    return load_scenario(
        args.scenario,
        Overrides(count=args.count, resolution=args.resolution, frames=args.frames, seed=args.seed,
                  sets=tuple(args.set)),
    )


def _cmd_scene(args: argparse.Namespace) -> int:
    from simbench.device import init_device
    from simbench.physics.registry import backend_for
    from simbench.scene import build_scene
    from simbench.simulation import check_limits

    scenario = _load(args)
    device = init_device(args.device)
    check_limits(scenario, device)
    scene = build_scene(scenario, device)
    info = scene.summary()
    info["physics"] = backend_for(scenario, device).name
    if args.json:
        print(json.dumps(info))
        return 0
    t = info["triangles"]
    print(f"scenario   {info['scenario']}  ({scenario.description})")
    print(f"dynamic    {info['count']} x {info['kind']}  ({t['per_instance']} triangles each)")
    print(f"triangles  total {t['total']}  static {t['static']}  dynamic {t['dynamic']}")
    print(f"vertices   static {info['vertices']['static']}  dynamic {info['vertices']['dynamic']}")
    print(f"static     {', '.join(info['static_objects'])}")
    print(f"materials  {', '.join(info['materials'])}")
    print(f"lights     {', '.join(info['lights'])}")
    r = info["resolution"]
    print(f"render     {r[0]}x{r[1]}, {scenario.render.max_bounces} bounces, shadows {scenario.render.shadow}")
    print(f"physics    {info['physics']}")
    print(f"device     {info['device']}")
    return 0


def _cmd_assets(args: argparse.Namespace) -> int:
    from simbench import meshes

    if args.rebuild:
        mesh = meshes.write_bunny()
        print(f"wrote {meshes.BUNNY_FILE} ({mesh.num_triangles} triangles, {len(mesh.vertices)} vertices)")
    bunny = meshes.load_bunny()
    teapot = meshes.teapot(args.segments)
    print(f"bunny   {bunny.num_triangles} triangles, {len(bunny.vertices)} vertices  ({meshes.BUNNY_FILE})")
    print(f"teapot  {teapot.num_triangles} triangles, {len(teapot.vertices)} vertices "
          f"at {args.segments} segments per patch  ({meshes.TEAPOT_FILE})")
    return 0


def _shadow_modes(text: str) -> list[str]:
    modes = [m.strip() for m in text.split(",") if m.strip()]
    known = ("map", "hybrid", "raytrace")
    bad = [m for m in modes if m not in known]
    if bad or not modes or len(set(modes)) != len(modes):
        raise argparse.ArgumentTypeError(f"expected distinct modes among {', '.join(known)}, got {text!r}")
    return modes


def _cmd_render(args: argparse.Namespace) -> int:
    from pathlib import Path

    from simbench.device import init_device
    from simbench.snapshot import render_snapshot

    scenario = _load(args)
    report = render_snapshot(scenario, init_device(args.device), Path(args.out), args.shadow)
    hybrid, ms = report["hybrid"], report["hybrid"]["ms"]
    print(f"{scenario.name}: {report['count']} x {scenario.dynamic.kind}, {report['triangles']['total']} triangles, "
          f"{report['resolution'][0]}x{report['resolution'][1]} on {report['device']}")
    print(f"hybrid frame ({report['shadow']} shadows) {ms['frame']:.3f} ms ("
          + ", ".join(f"{k} {v:.3f}" for k, v in ms.items() if k != "frame") + ")")
    print(f"pixels: SSR {hybrid['ssr_pixels']} ({hybrid['ssr_sky_pixels']} of them the background), "
          f"ray traced {hybrid['raytraced_pixels']}; "
          f"rays per bounce {hybrid['rays_per_bounce']}; shadow rays {hybrid['shadow_rays']}")
    print(f"SSIM SSR alone {report['ssim']['ssr_only']:.4f}, RMSE {report['rmse']['ssr_only']:.4f}")
    for m, r in report["shadow_modes"].items():
        print(f"SSIM hybrid with {m} shadows {r['ssim']:.4f}, RMSE {r['rmse']:.4f}")
    modes = list(report["shadow_modes"])
    print(f"wrote {args.out}/hybrid.png, reference.png, ssr_only.png, raydist.png, error.png, G-buffer views, "
          "render.json" + "".join(f", hybrid_{m}.png, error_{m}.png" for m in modes[1:]))
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from simbench.device import init_device
    from simbench.simulation import check_limits

    if args.reference_every < 0:
        raise InputError("--reference-every", "", f"expected an integer >= 0, got {args.reference_every}")
    scenario = _load(args)
    device = init_device(args.device)
    check_limits(scenario, device)  # bad input is one line: said before anything else
    w, h = scenario.render.resolution
    print(f"simbench: {scenario.name}, {scenario.dynamic.count} objects, {scenario.frames} frames at {w}x{h} on "
          f"{device.alias}: building the scene and loading its kernels (a machine's first run compiles them, "
          "later runs load them from Warp's cache)", file=sys.stderr, flush=True)
    from simbench.runner import run  # imported after that line: the renderer and physics take a while
    from simbench.scene import build_scene
    from simbench.simulation import Simulation
    scene = build_scene(scenario, device)
    sim = Simulation(scene)
    try:
        report = run(sim, scenario.frames, Path(args.out), args.reference_every, args.video)
    finally:
        sim.close()
    s = report["summary"]
    print(f"{scenario.name}: {scene.physics.count} x {scene.physics.kind}, {len(report['frames'])} frames at "
          f"{sim.renderer.width}x{sim.renderer.height} on {report['device']}, physics {sim.backend.name}")
    print(f"frame {s['frame_ms']['mean']:.2f} ± {s['frame_ms']['std']:.2f} ms (physics {s['physics_ms']['mean']:.2f}, "
          f"vertices {s['vertices_ms']['mean']:.2f}, render {s['render_ms']['mean']:.2f} ms)"
          + (f"; SSIM mean {s['ssim']['mean']:.4f} min {s['ssim']['min']:.4f}, RMSE mean {s['rmse']['mean']:.4f}"
             if "ssim" in s else ""))
    print(f"wrote {args.out}/frames/, metrics.json" + (", raydist/" if args.reference_every else "")
          + (", frames.mp4" if args.video else ""))
    return 0


def _integer_in(low: int, high: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected an integer in [{low}, {high}], got {text!r}")
        return value

    return parse


def _counts(text: str) -> list[int]:
    try:
        counts = [int(c) for c in text.split(",") if c.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers such as 5,10,30, got {text!r}") from None
    if not counts or min(counts) < 0:
        raise argparse.ArgumentTypeError(f"expected non-negative object counts, got {text!r}")
    return counts


def _cmd_table(args: argparse.Namespace) -> int:
    from pathlib import Path

    from simbench.device import init_device
    from simbench.scenario import Overrides
    from simbench.table import TableSpec, run_table

    if args.frames is not None and args.frames < 1:
        raise InputError("--frames", "", f"expected an integer >= 1, got {args.frames}")
    if args.warmup < 0 or args.reference_every < 0:
        raise InputError("--warmup" if args.warmup < 0 else "--reference-every", "", "expected an integer >= 0")
    spec = TableSpec(args.scenario, Overrides(resolution=args.resolution, seed=args.seed, sets=tuple(args.set)),
                     args.counts, [s.strip() for s in args.implementations.split(",")], args.frames or 300,
                     args.warmup, args.reference_every, render_graph=not args.per_pass_events)
    if args.cluster:
        from simbench.sweep import Job, run_distributed

        return _report_failures(run_distributed([Job(spec, Path(args.out))], args.cluster, args.device, args.resume),
                                f"{args.out}/table.md")
    table = run_table(spec, init_device(args.device), Path(args.out), args.resume)
    print(f"wrote {args.out}/table.md, table.csv, table.json, plot.png ({len(table['rows'])} rows)")
    for r in table["rows"]:
        vs = "" if r["speedup_vs_cuda"] is None else (f"  {r['speedup_vs_cuda']:.1f}x paper CUDA, "
                                                       f"{r['speedup_vs_optix']:.1f}x paper OptiX")
        print(f"{r['objects']:>6} {r['implementation']:>9}: {r['mean_ms']:.3f} ± {r['std_ms']:.3f} ms{vs}")
    return 0


def _report_failures(failures: list[str], wrote: str) -> int:
    for line in failures:
        print(f"simbench: row {line}", file=sys.stderr)
    if failures:
        print(f"simbench: {len(failures)} row(s) failed twice; the others are saved (rerun with --resume for "
              "the missing ones)", file=sys.stderr)
        return 1
    print(f"wrote {wrote}")
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from pathlib import Path

    from simbench.sweep import load_sweep, run_distributed, run_serial

    out = Path(args.out)
    jobs = load_sweep(Path(args.sweep), out)
    if args.cluster:
        return _report_failures(run_distributed(jobs, args.cluster, args.device, args.resume),
                                ", ".join(f"{j.out}/table.md" for j in jobs))
    from simbench.device import init_device

    run_serial(jobs, init_device(args.device), args.resume)
    print("wrote " + ", ".join(f"{j.out}/table.md" for j in jobs))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from pathlib import Path

    from simbench import bench
    from simbench.device import init_device

    if not 1 <= args.repeats <= 1000:
        raise InputError("--repeats", "", f"expected an integer in [1, 1000], got {args.repeats}")
    path = Path(args.baseline) if args.baseline else bench.baseline_path(args.suite)
    baseline = None if args.update_baseline else bench.load_baseline(path)
    device = init_device(args.device or ("cpu" if args.suite == "ci" else "cuda"))
    result = bench.run_suite(args.suite, device, args.repeats, baseline)
    if args.update_baseline:
        bench.write_baseline(path, result)
        print(f"wrote {path} ({len(result['cases'])} cases, calibration {result['calibration_ms']:.3f} ms)")
        return 0
    lines, status = bench.compare(result, baseline)
    print(f"suite {args.suite} on {result['device']} (calibration {result['calibration_ms']:.3f} ms; baseline "
          f"{baseline['device']}, {baseline['calibration_ms']:.3f} ms)")
    print("\n".join(lines))
    print(bench.verdict(status))
    if args.history:
        try:
            with open(args.history, "a", encoding="utf-8") as history:  # appended: earlier lines are kept
                history.write(json.dumps(bench.history_line(result, status)) + "\n")
        except OSError as exc:
            raise InputError(args.history, "--history", f"could not be appended to ({exc.strerror})") from None
    return 1 if any(s in bench.FAILING for s in status.values()) else 0


def _cmd_report(args: argparse.Namespace) -> int:
    from pathlib import Path

    from simbench.report import write_report

    out = Path(args.out) if args.out else Path(args.folder) / "report.html"
    kind = write_report(Path(args.folder), out)
    print(f"wrote {out} (the {kind} in {args.folder}, one self-contained page)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="simbench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    p = sub.add_parser("scene", help="build a scenario's scene and print its summary")
    _add_scenario_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_scene)

    p = sub.add_parser("render", help="render the first frame: hybrid, SSR alone, reference; images and metrics")
    _add_scenario_args(p)
    p.add_argument("--shadow", type=_shadow_modes, metavar="MODES",
                   help="shadow modes to render, comma-separated among map, hybrid, raytrace (default: the "
                        "scenario's render.shadow); the first gives hybrid.png, each other hybrid_MODE.png")
    p.add_argument("--out", required=True, help="folder for the PNGs and render.json")
    p.set_defaults(run=_cmd_render)

    p = sub.add_parser("run", help="simulate and render a scenario frame by frame: frames, metrics, video")
    _add_scenario_args(p)
    p.add_argument("--reference-every", type=int, default=0, metavar="K",
                   help="render the ray-traced reference every K frames for SSIM/RMSE (0: never)")
    p.add_argument("--video", action="store_true", help="also write frames.mp4 (needs the video extra)")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(run=_cmd_run)

    p = sub.add_parser("table", help="the paper's scalability table for several implementations")
    p.add_argument("scenario", help="scenario name (scenarios/NAME.toml) or path to a .toml file")
    p.add_argument("--counts", type=_counts, default=[5, 10, 15, 20, 25, 30], help="object counts (default 5..30)")
    p.add_argument("--frames", type=int, help="measured frames per row (default 300)")
    p.add_argument("--warmup", type=int, default=10, help="frames before measuring (default 10)")
    p.add_argument("--resolution", type=resolution_arg, help="WIDTHxHEIGHT (overrides render.resolution)")
    p.add_argument("--seed", type=int, help="spawn seed (overrides dynamic.seed)")
    p.add_argument("--device", help="Warp device: cpu, cuda, cuda:N (default: CUDA if present, else CPU)")
    p.add_argument("--implementations", default="simbench,rebuild,wp.Mesh",
                   help="comma-separated: simbench (two LBVHs, refit), rebuild (one LBVH, rebuilt), wp.Mesh "
                        "(Warp's BVH, its default builder), wp.Mesh:lbvh, wp.Mesh:sah, wp.Mesh:cubql")
    p.add_argument("--reference-every", type=int, default=50, metavar="K",
                   help="SSIM/RMSE against the reference every K measured frames (0: never; default 50)")
    p.add_argument("--resume", action="store_true", help="keep the rows already in OUT/table.json")
    p.add_argument("--per-pass-events", action="store_true",
                   help="time each frame pass by pass (CUDA events between launches, host gaps included) "
                        "instead of replaying it as one captured graph")
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="one Ray task per row: 'local' starts a Ray runtime here, an address joins a cluster")
    p.add_argument("--out", required=True, help="output folder")
    _add_set_arg(p)
    p.set_defaults(run=_cmd_table)

    p = sub.add_parser("sweep", help="tables over scenarios x resolutions x counts x implementations (a TOML grid)")
    p.add_argument("sweep", help="the sweep file (see benchmarks/sweep_paper.toml)")
    p.add_argument("--out", required=True, help="folder; one table per scenario and resolution in OUT/SCENARIO_WxH")
    p.add_argument("--cluster", metavar="ADDRESS", help="as for `table`: rows as Ray tasks")
    p.add_argument("--device", help="Warp device (default: CUDA if present, else CPU)")
    p.add_argument("--resume", action="store_true", help="keep the rows already in each table.json")
    p.set_defaults(run=_cmd_sweep)

    p = sub.add_parser("bench", help="regression benchmarks against a recorded baseline")
    p.add_argument("--suite", choices=["ci", "gpu"], default="ci")
    p.add_argument("--baseline", help="baseline JSON (default benchmarks/baseline_SUITE.json)")
    p.add_argument("--update-baseline", action="store_true", help="record the baseline instead of comparing")
    p.add_argument("--repeats", type=int, default=5, help="measurements of each case; their spread sets the band")
    p.add_argument("--history", metavar="FILE", help="append this run (commit, device, per-case ratios) as a JSON line")
    p.add_argument("--device", help="Warp device (default: cpu for ci, cuda for gpu)")
    p.set_defaults(run=_cmd_bench)

    p = sub.add_parser("report", help="one self-contained HTML page for a run, render or table folder")
    p.add_argument("folder", help="the --out folder of `simbench run`, `render` or `table`")
    p.add_argument("--out", help="the HTML file (default FOLDER/report.html)")
    p.set_defaults(run=_cmd_report)

    p = sub.add_parser("assets", help="show the mesh assets; --rebuild regenerates the bunny")
    p.add_argument("--rebuild", action="store_true", help="re-decimate the bunny from pymeshlab's sample")
    p.add_argument("--segments", type=_integer_in(1, 64), default=3, metavar="S",
                   help="teapot segments per patch side (default 3)")
    p.set_defaults(run=_cmd_assets)
    return parser


def run_reporting(run: Callable[[], int], prog: str = "simbench") -> int:
    """`run()`, with what can go wrong said in one line and a non-zero exit, never a traceback: bad input
    (2), a simulation that blew up (3), a stopping signal (128 + its number); what was written is kept.
    `benchmarks/` scripts run under it too."""
    for sig in STOPPING_SIGNALS:  # each handled as Ctrl-C is (exit 128 + the signal's number)
        signal.signal(sig, stop_on_signal)
    try:
        return run()
    except InputError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except SimulationError as exc:
        print(f"{prog}: simulation stopped: {exc} (frames and metrics.json up to there are kept)",
              file=sys.stderr)
        return 3
    except KeyboardInterrupt as exc:
        forget_signals()
        signum = getattr(exc, "signum", signal.SIGINT)
        print(f"{prog}: interrupted ({signal.Signals(signum).name}; what was computed is kept)", file=sys.stderr)
        return 128 + signum


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    run: Callable[[argparse.Namespace], int] = args.run
    return run_reporting(lambda: run(args))
