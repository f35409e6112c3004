"""Scenario files (TOML) -> validated, immutable `Scenario` configuration.

The schema is the dataclasses below. `load_scenario` checks every key against them and reports the
first problem as an `InputError` naming the file, the key path (e.g. ``render.resolution``) and what
was expected. Command-line overrides (`--count`, `--resolution`, ...) go through the same checks.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import sys
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from simbench import meshes, paper, policy
from simbench.errors import InputError
from simbench.physics.registry import RIGID

Vec3 = tuple[float, float, float]


def _bounded(lo: float | None = None, hi: float | None = None, **kw: Any) -> Any:
    """A dataclass field whose number (or every number of a tuple) must lie in [lo, hi]."""
    return field(metadata={"range": (lo, hi)}, **kw)


@dataclass(frozen=True)
class CameraConfig:
    position: Vec3  # the eye, metres
    target: Vec3  # the point looked at
    fov: float = _bounded(1.0, 179.0, default=45.0)  # vertical field of view, degrees
    up: Vec3 = (0.0, 0.0, 1.0)  # the view's up direction
    orbit: float = 0.0  # degrees per frame the eye turns about the vertical axis through the target


@dataclass(frozen=True)
class LightConfig:
    kind: Literal["point", "directional"]  # a point light or a directional one (the sun)
    position: Vec3 = (0.0, 0.0, 5.0)  # point lights
    direction: Vec3 = (0.0, 0.0, -1.0)  # directional lights: the direction the light travels
    color: Vec3 = _bounded(0.0, None, default=(1.0, 1.0, 1.0))  # linear RGB
    intensity: float = _bounded(0.0, None, default=1.0)  # multiplies color


@dataclass(frozen=True)
class MaterialConfig:
    albedo: Vec3 = _bounded(0.0, 1.0, default=(0.8, 0.8, 0.8))  # diffuse colour
    checker_albedo: Vec3 | None = _bounded(0.0, 1.0, default=None)  # second checker colour, if any
    checker_size: float = _bounded(1e-6, None, default=0.5)  # metres per checker square
    reflectivity: float = _bounded(0.0, 1.0, default=0.0)  # 1 = perfect mirror


StaticKind = Literal[("floor", "sphere", "wall", "curved_wall", *meshes.TEMPLATES)]


@dataclass(frozen=True)
class StaticConfig:
    kind: StaticKind  # what the static object is
    material: str  # a key of [materials]
    position: Vec3 = (0.0, 0.0, 0.0)  # floor: centre; sphere: centre; wall: bottom centre
    size: tuple[float, float] = _bounded(1e-6, None, default=(10.0, 10.0))  # floor x*y, wall width*height
    radius: float = _bounded(1e-6, None, default=0.5)  # sphere radius; curved wall's radius of curvature
    yaw: float = 0.0  # degrees about +Z; a wall at yaw 0 faces -Y
    slices: int = _bounded(3, 4096, default=32)  # sphere/curved wall segments around Z
    stacks: int = _bounded(2, 4096, default=12)  # sphere segments from pole to pole
    arc: float = _bounded(1.0, 359.0, default=90.0)  # curved wall's opening angle, degrees
    scale: float = _bounded(1e-6, None, default=1.0)  # bunny / teapot
    segments: int = _bounded(1, 64, default=3)  # teapot: segments per Bezier patch side


@dataclass(frozen=True)
class DynamicConfig:
    kind: Literal[tuple(meshes.TEMPLATES)]  # the template every dynamic object is an instance of
    count: int = _bounded(0, 1_000_000)  # how many (--count)
    material: str  # a key of [materials]
    spawn_min: Vec3 = (-1.0, -1.0, 0.5)  # spawn region, an axis-aligned box
    spawn_max: Vec3 = (1.0, 1.0, 1.5)  # (grows upward when more objects than fit)
    seed: int = _bounded(0, 2**31 - 1, default=0)  # of the spawn positions and turns (--seed)
    scale: float = _bounded(1e-6, None, default=1.0)  # of the 0.25 m tall template
    segments: int = _bounded(1, 64, default=3)  # teapot: segments per Bezier patch side


@dataclass(frozen=True)
class SSRConfig:
    max_steps: int = _bounded(1, 100_000, default=2048)  # enough for a ray to cross a 1080p screen at stride 1
    stride: float = _bounded(1.0, 1024.0, default=1.0)  # pixels per march step
    thickness: float = _bounded(0.0, None, default=0.02)  # metres of assumed depth behind each pixel
    max_distance: float = _bounded(1e-6, None, default=20.0)  # metres along the reflected ray
    resolve_sky: bool = True  # a ray leaving the scene's box unobstructed on screen shows the background
    # a hit is shaded at the point the ray hits (false: the colour of the pixel it lands in, as the paper's SSR)
    shade_hits: bool = True


@dataclass(frozen=True)
class BlurConfig:
    radius: int = _bounded(0, 32, default=2)  # pixels; 0 disables the blur
    sigma: float = _bounded(1e-3, None, default=1.0)  # pixels


@dataclass(frozen=True)
class BVHConfig:
    # how our two lists' trees are built (simbench.render.bvh.lbvh): both are built once, so by default with
    # the best SAH cost whatever the build's time (PLOC); karras and hploc build in one launch
    builder: Literal["ploc", "hploc", "karras"] = "ploc"
    # rebuild the refit dynamic tree (in the frame: PLOC's by H-PLOC) when its SAH cost passes this many
    # times its cost when built; 0: never (refit only, the paper's method)
    rebuild_when_cost_grows: float = _bounded(0.0, None, default=0.0)


@dataclass(frozen=True)
class RenderConfig:
    resolution: tuple[int, int] = _bounded(1, 16384, default=(1280, 720))  # width, height (--resolution)
    max_bounces: int = _bounded(0, 16, default=2)  # reflections followed from a pixel
    # shadow maps; shadow rays through both lists; or maps with shadow rays where they are undecided
    shadow: Literal["map", "raytrace", "hybrid"] = "map"
    shadow_map_resolution: int = _bounded(16, 16384, default=2048)  # texels per side
    smooth_normals: bool = True  # shade curved meshes with interpolated normals (normals.py); false: flat
    # keep the static list's layers (G-buffer, shadow maps) and its reflected rays' first hits while the camera
    # and lights stay put: a frame draws and traces only the dynamic list (reflections of static surfaces ray traced)
    reuse_static: bool = False
    background: Vec3 = _bounded(0.0, 1.0, default=(0.55, 0.65, 0.8))  # the sky's colour
    ambient: float = _bounded(0.0, 1.0, default=0.1)  # light reaching shadowed surfaces
    ssr: SSRConfig = field(default_factory=SSRConfig)
    blur: BlurConfig = field(default_factory=BlurConfig)
    bvh: BVHConfig = field(default_factory=BVHConfig)


@dataclass(frozen=True)
class RigidConfig:
    density: float = _bounded(1e-6, None, default=1000.0)  # kg/m^3
    friction: float = _bounded(0.0, None, default=0.8)  # sliding friction, rigid and deformable contacts
    # who steps the bodies: MuJoCo C on the host, MJWarp on the render's device, or auto: MJWarp on a CUDA
    # device from {AUTO_WARP_BODIES} bodies, MuJoCo C below and on the CPU (physics.registry)
    backend: Literal[("auto", *RIGID)] = "auto"
    # MuJoCo's constraint solver; auto: Newton up to {AUTO_NEWTON_BODIES} free bodies, CG past them and for
    # MJWarp on a GPU above 5 (where its Newton cannot launch)
    solver: Literal["auto", "newton", "cg", "pgs"] = "auto"
    # MuJoCo's opt.iterations: 20, not MuJoCo's 100, which Newton stays under and CG's piles need not reach
    iterations: int = _bounded(1, 10_000, default=20)
    tolerance: float = _bounded(0.0, 1.0, default=1e-8)  # MuJoCo's opt.tolerance: the solver stops below it
    maxhullvert: int = _bounded(0, 10_000, default=0)  # vertices of each collision hull; 0: the whole hull
    # MuJoCo's sleeping islands (mjENBL_SLEEP): bodies at rest stop being stepped; auto: on for MuJoCo C to
    # {AUTO_SLEEP_BODIES} bodies
    sleep: bool | Literal["auto"] = "auto"
    threads: int = _bounded(0, 1024, default=0)  # MuJoCo C's pool; 0: cores - 1 from {AUTO_POOL_BODIES} bodies
    nconmax: int = _bounded(0, 100_000_000, default=0)  # MJWarp's contact buffer; 0: sized from the scene
    njmax: int = _bounded(0, 400_000_000, default=0)  # MJWarp's constraint rows; 0: sized from the scene


@dataclass(frozen=True)
class DeformableConfig:
    youngs_modulus: float = _bounded(1e-3, None, default=2.0e5)  # Pa
    poisson_ratio: float = _bounded(0.0, 0.49, default=0.3)  # of the elastic material
    density: float = _bounded(1e-6, None, default=500.0)  # kg/m^3
    damping: float = _bounded(0.0, None, default=0.01)  # velocity lost per substep (fraction)
    cell_size: float = _bounded(1e-4, None, default=0.04)  # embedding lattice spacing, metres
    # jacobi: every tetrahedron at once (two launches a pass); gauss_seidel: one launch per colour a pass
    solver: Literal["jacobi", "gauss_seidel"] = "jacobi"
    iterations: int = _bounded(0, 1000, default=0)  # solver passes per substep; 0: the solver's own default
    # jacobi: 0, a launch a step over all objects; N, each object's substep in one block of N threads
    # (CUDA; at most 512, which the kernel's registers allow)
    threads_per_object: int = _bounded(0, 512, default=0)


@dataclass(frozen=True)
class PhysicsConfig:
    timestep: float = _bounded(1e-6, 1.0, default=1.0 / 600.0)  # seconds
    substeps: int = _bounded(1, 10_000, default=10)  # physics steps per rendered frame
    gravity: Vec3 = (0.0, 0.0, -9.81)  # m/s^2, Z up
    dynamics: Literal["rigid", "deformable"] = "rigid"  # how the dynamic objects move (physics.*)
    overlap: bool = True  # step the next frame while this one renders: on the host or a 2nd stream (simulation.py)
    rigid: RigidConfig = field(default_factory=RigidConfig)
    deformable: DeformableConfig = field(default_factory=DeformableConfig)


@dataclass(frozen=True)
class Scenario:
    name: str  # the scenario's name in results
    camera: CameraConfig
    lights: list[LightConfig]
    materials: dict[str, MaterialConfig]
    static: list[StaticConfig]
    dynamic: DynamicConfig
    description: str = ""  # one line for people
    # the published table `simbench table` compares with: table1 (rigid bunnies), table2 (deformable teapots), none
    paper: Literal[paper.NAMES] = "none"
    frames: int = _bounded(1, 10_000_000, default=300)  # frames simulated by `simbench run` (--frames)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    source: str = field(default="", metadata={"internal": True})  # the file it came from; not a key
    # key path -> the command-line option that set it (--set KEY=VALUE, --count, ...); not a key
    origins: dict[str, str] = field(default_factory=dict, metadata={"internal": True})

    def where(self, key: str) -> str:
        """What to blame for `key`'s value in an error: the option that set it, else the file."""
        return _origin(self.origins, key) or self.source


@dataclass(frozen=True)
class Overrides:
    """Command-line values that replace the file's (None: keep the file's)."""

    count: int | None = None
    resolution: tuple[int, int] | None = None
    frames: int | None = None
    seed: int | None = None
    sets: tuple[str, ...] = ()  # "KEY.PATH=VALUE" (--set), VALUE a TOML value or a bare string


def parse_resolution(text: str) -> tuple[int, int]:
    """"1920x1080" -> (1920, 1080); ValueError (what was expected) for anything else."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"expected WIDTHxHEIGHT such as 1280x720, got {text!r}") from None
    if not (1 <= w <= 16384 and 1 <= h <= 16384):
        raise ValueError(f"expected sizes in [1, 16384], got {text!r}")
    return w, h


def parse_set(text: str) -> tuple[list[str], Any]:
    """`physics.rigid.backend=mujoco_warp` -> (["physics", "rigid", "backend"], "mujoco_warp"); the value is
    read as TOML (numbers, booleans, arrays, quoted strings), else taken as a bare string."""
    key, sep, value = text.partition("=")
    path = key.strip().split(".")
    if not sep or not all(re.fullmatch(r"[A-Za-z0-9_-]+", p) for p in path):
        raise InputError("--set", text, "expected KEY.PATH=VALUE, such as physics.rigid.iterations=20")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return path, parsed


SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"


def resolve_scenario_path(name_or_path: str) -> Path:
    """A path to a TOML file, or a bare name looked up in ./scenarios and the project's scenarios/."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise InputError(str(path), "", "no such scenario file")
        return path
    for folder in (Path.cwd() / "scenarios", SCENARIO_DIR):
        candidate = folder / f"{name_or_path}.toml"
        if candidate.is_file():
            return candidate
    known = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
    raise InputError(name_or_path, "", f"no such scenario (expected a .toml path or one of: {', '.join(known)})")


def load_scenario(name_or_path: str, overrides: Overrides | None = None) -> Scenario:
    """Read, override and validate a scenario; raises InputError on any bad input."""
    path = resolve_scenario_path(name_or_path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(path), "", f"malformed TOML ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(str(path), "", f"cannot be read ({exc})") from None
    return scenario_from_dict(raw, str(path), overrides)


def scenario_from_dict(raw: dict[str, Any], source: str, overrides: Overrides | None = None) -> Scenario:
    """Validate a parsed TOML document (plus overrides) into a Scenario. An error in a value an
    override set names the option, not the file."""
    overrides = overrides or Overrides()
    origins = _override_origins(overrides)
    raw = _apply_overrides(raw, overrides)
    try:
        scenario = dataclasses.replace(_convert(Scenario, raw, "", source), source=source, origins=origins)
        _check_references(scenario, source)
    except InputError as exc:
        origin = _origin(origins, exc.key)
        if origin:
            raise InputError(origin, exc.key, exc.expected) from None
        raise
    return scenario


def _override_origins(ov: Overrides) -> dict[str, str]:
    """Key path -> the option that sets it."""
    origins = {".".join(parse_set(text)[0]): f"--set {text}" for text in ov.sets}
    for key, option, value in (("frames", "--frames", ov.frames), ("render.resolution", "--resolution", ov.resolution),
                               ("dynamic.count", "--count", ov.count), ("dynamic.seed", "--seed", ov.seed)):
        if value is not None:
            origins[key] = option
    return origins


def _origin(origins: dict[str, str], key: str) -> str | None:
    """The option that set `key` or a table holding it (`--set render.ssr={...}` holds render.ssr.stride)."""
    for path, option in origins.items():
        if key == path or key.startswith((path + ".", path + "[")):
            return option
    return None


def _apply_overrides(raw: dict[str, Any], ov: Overrides) -> dict[str, Any]:
    raw = dict(raw)
    for text in ov.sets:
        path, value = parse_set(text)
        table = raw
        for i, key in enumerate(path[:-1]):
            if not isinstance(table.get(key, {}), dict):
                raise InputError("--set", ".".join(path[: i + 1]), "expected a table to set a key in")
            table[key] = dict(table.get(key, {}))
            table = table[key]
        table[path[-1]] = value
    if ov.frames is not None:
        raw["frames"] = ov.frames
    if ov.resolution is not None:
        raw["render"] = {**_table(raw.get("render")), "resolution": list(ov.resolution)}
    if ov.count is not None or ov.seed is not None:
        dynamic = _table(raw.get("dynamic"))
        if ov.count is not None:
            dynamic["count"] = ov.count
        if ov.seed is not None:
            dynamic["seed"] = ov.seed
        raw["dynamic"] = dynamic
    return raw


def _table(value: Any) -> dict[str, Any]:
    return dict(value) if isinstance(value, dict) else {}


def _check_references(scenario: Scenario, source: str) -> None:
    for i, obj in enumerate(scenario.static):
        if obj.material not in scenario.materials:
            raise InputError(source, f"static[{i}].material", _unknown_material(obj.material, scenario))
    if scenario.dynamic.material not in scenario.materials:
        raise InputError(source, "dynamic.material", _unknown_material(scenario.dynamic.material, scenario))
    lo, hi = scenario.dynamic.spawn_min, scenario.dynamic.spawn_max
    if any(a > b for a, b in zip(lo, hi)):
        raise InputError(source, "dynamic.spawn_max", f"expected every component >= spawn_min {list(lo)}")
    if not scenario.lights:
        raise InputError(source, "lights", "expected at least one light")
    for i, light in enumerate(scenario.lights):
        if light.kind == "directional" and math.hypot(*light.direction) < 1e-9:
            raise InputError(source, f"lights[{i}].direction", "expected a non-zero vector")
    cam = scenario.camera
    if math.dist(cam.position, cam.target) < 1e-9:
        raise InputError(source, "camera.target", "expected a point different from camera.position")


def _unknown_material(name: str, scenario: Scenario) -> str:
    return f"unknown material {name!r} (expected one of: {', '.join(sorted(scenario.materials))})"


def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):  # TOML has no null: an Optional is its type alone
        return " or ".join(_describe(a) for a in typing.get_args(tp) if a is not type(None))
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if origin is Literal:
        choices = typing.get_args(tp)
        return repr(choices[0]) if len(choices) == 1 else "one of " + ", ".join(repr(a) for a in choices)
    if origin is tuple:
        args = typing.get_args(tp)
        return f"an array of {len(args)} {'integers' if args[0] is int else 'numbers'}"
    if origin is list:
        return "an array of tables"
    if origin is dict or dataclasses.is_dataclass(tp):
        return "a table"
    return str(tp)


def _convert(tp: Any, value: Any, path: str, source: str, bounds: tuple | None = None) -> Any:
    """Check `value` against type `tp`, recursively; `path` is the key path used in errors."""

    def fail(expected: str) -> typing.NoReturn:
        raise InputError(source, path or "(top level)", f"expected {expected}, got {_show(value)}")

    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):  # TOML has no null: an Optional is its type alone
        choices = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(choices) == 1:
            return _convert(choices[0], value, path, source, bounds)
        for choice in choices:  # a key of several types (true, false or "auto"): the first that takes the value
            try:
                return _convert(choice, value, path, source, bounds)
            except InputError:
                continue
        fail(_describe(tp))

    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            fail("a table")
        hints = typing.get_type_hints(tp)
        fields = {f.name: f for f in dataclasses.fields(tp) if not f.metadata.get("internal")}
        for key in value:
            if key not in fields:
                raise InputError(
                    source, _join(path, key), f"unknown key (expected one of: {', '.join(fields)})"
                )
        kwargs = {}
        for name, f in fields.items():
            if name in value:
                kwargs[name] = _convert(hints[name], value[name], _join(path, name), source,
                                        f.metadata.get("range"))
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise InputError(source, _join(path, name), f"missing (expected {_describe(hints[name])})")
        return tp(**kwargs)
    if origin is list:
        (item_tp,) = typing.get_args(tp)
        if not isinstance(value, list):
            fail(_describe(tp))
        return [_convert(item_tp, v, f"{path}[{i}]", source, bounds) for i, v in enumerate(value)]
    if origin is dict:
        _, item_tp = typing.get_args(tp)
        if not isinstance(value, dict):
            fail("a table")
        return {k: _convert(item_tp, v, _join(path, k), source, bounds) for k, v in value.items()}
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list) or len(value) != len(args):
            fail(_describe(tp) + _range_text(bounds))
        return tuple(_convert(a, v, path, source, bounds) for a, v in zip(args, value))
    if origin is Literal:
        if value not in typing.get_args(tp) or isinstance(value, bool):
            fail(_describe(tp))
        return value
    if tp is bool:
        if not isinstance(value, bool):
            fail("true or false")
        return value
    if tp is str:
        if not isinstance(value, str):
            fail("a string")
        return value
    if tp is int:
        if not isinstance(value, int) or isinstance(value, bool):
            fail("an integer" + _range_text(bounds))
        _check_range(value, bounds, fail, "an integer")
        return value
    if tp is float:
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            fail("a finite number" + _range_text(bounds))
        _check_range(value, bounds, fail, "a number")
        return float(value)
    raise TypeError(f"unsupported schema type {tp!r}")  # a bug in the schema, not bad input


def _check_range(value: float, bounds: tuple | None, fail: Any, what: str) -> None:
    if bounds is None:
        return
    lo, hi = bounds
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        fail(what + _range_text(bounds))


def _range_text(bounds: tuple | None) -> str:
    if bounds is None:
        return ""
    lo, hi = (_number(b) for b in bounds)
    if hi is None:
        return f" >= {lo}"
    if lo is None:
        return f" <= {hi}"
    return f" in [{lo}, {hi}]"


def _number(x: float | None) -> str | None:
    if x is None:
        return None
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


def _join(path: str, key: str) -> str:
    """Key path as TOML writes it: bare keys as they are, others quoted (so a message stays one line)."""
    if not re.fullmatch(r"[A-Za-z0-9_-]+", key):
        key = json.dumps(key)
    return f"{path}.{key}" if path else key


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _field_comments(cls: type) -> dict[str, str]:
    """The comment of each field in `cls`'s source, the schema's own documentation: the one after the
    field's line, or else the comment lines above it."""
    import inspect

    comments, above = {}, ""
    for line in inspect.getsource(cls).splitlines():
        alone = re.match(r"\s+#\s*(.+)$", line)
        if alone:
            above = f"{above} {alone.group(1).strip()}".strip()
            continue
        match = re.match(r"\s+(\w+): [^#]*(?:#\s*(.+))?$", line)
        if match:
            comments[match.group(1)] = (match.group(2) or above).strip()
        above = ""
    return comments


def keys_markdown() -> str:
    """Every scenario key (path, type, default, allowed range, meaning), from the schema dataclasses."""
    rows = []

    def walk(cls: type, prefix: str) -> None:
        hints = typing.get_type_hints(cls)
        comments = _field_comments(cls)
        for f in dataclasses.fields(cls):
            if f.metadata.get("internal"):
                continue
            tp, path = hints[f.name], _join(prefix, f.name)
            inner = typing.get_args(tp)[0] if typing.get_origin(tp) is list else None
            if dataclasses.is_dataclass(tp):
                walk(tp, path)
                continue
            if typing.get_origin(tp) is dict:
                walk(typing.get_args(tp)[1], f"{path}.NAME")
                continue
            if inner is not None and dataclasses.is_dataclass(inner):
                walk(inner, f"{path}[]")
                continue
            if f.default is not dataclasses.MISSING:
                default = "(none)" if f.default is None else json.dumps(f.default)
            else:
                default = "required"
            rows.append(f"| `{path}` | {_describe(tp)}{_range_text(f.metadata.get('range'))} | {default} "
                        f"| {comments.get(f.name, '').format(**policy.VALUES)} |")

    walk(Scenario, "")
    return "\n".join(["| key | expected | default | meaning |", "|---|---|---|---|", *rows])
