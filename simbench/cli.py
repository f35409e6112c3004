"""`simbench` command line: one subcommand per capability that exists."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence

from simbench.errors import InputError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, like every other bad input
        self.exit(2, f"{self.prog}: error: {message}\n")


def _resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 1280x720, got {text!r}") from None
    if not (1 <= w <= 16384 and 1 <= h <= 16384):
        raise argparse.ArgumentTypeError(f"expected sizes in [1, 16384], got {text!r}")
    return w, h


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario name (scenarios/NAME.toml) or path to a .toml file")
    p.add_argument("--count", type=int, help="number of dynamic objects (overrides dynamic.count)")
    p.add_argument("--resolution", type=_resolution, help="WIDTHxHEIGHT (overrides render.resolution)")
    p.add_argument("--frames", type=int, help="frames to simulate (overrides frames)")
    p.add_argument("--seed", type=int, help="spawn seed (overrides dynamic.seed)")
    p.add_argument("--device", help="Warp device: cpu, cuda, cuda:N (default: CUDA if present, else CPU)")


def _load(args: argparse.Namespace):
    from simbench.scenario import Overrides, load_scenario

    return load_scenario(
        args.scenario,
        Overrides(count=args.count, resolution=args.resolution, frames=args.frames, seed=args.seed),
    )


def _cmd_scene(args: argparse.Namespace) -> int:
    from simbench.device import init_device
    from simbench.scene import build_scene

    scenario = _load(args)
    scene = build_scene(scenario, init_device(args.device))
    info = scene.summary()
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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="simbench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("scene", help="build a scenario's scene and print its summary")
    _add_scenario_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_scene)

    p = sub.add_parser("assets", help="show the mesh assets; --rebuild regenerates the bunny")
    p.add_argument("--rebuild", action="store_true", help="re-decimate the bunny from pymeshlab's sample")
    p.add_argument("--segments", type=int, default=3, choices=range(1, 65), metavar="S",
                   help="teapot segments per patch side (default 3)")
    p.set_defaults(run=_cmd_assets)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    run: Callable[[argparse.Namespace], int] = args.run
    try:
        return run(args)
    except InputError as exc:
        print(f"simbench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("simbench: interrupted", file=sys.stderr)
        return 130
