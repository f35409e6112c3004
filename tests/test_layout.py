"""The code's conventions, checked on its source: kernels take their parameters in groups and few of
them, host functions few, and physics and rendering meet only through the scene's vertex buffer."""

import ast
import importlib
import pkgutil
from pathlib import Path

import warp as wp

import simbench

ROOT = Path(simbench.__file__).resolve().parent
MAX_KERNEL_PARAMETERS = 10  # a struct counts as one
MAX_FUNCTION_PARAMETERS = 6  # self and cls aside
GROUPS = ("# Model:", "# Data in:", "# In:", "# Data out:", "# Out:")


def _sources() -> dict[str, ast.Module]:
    return {str(p.relative_to(ROOT.parent)): ast.parse(p.read_text()) for p in sorted(ROOT.rglob("*.py"))}


def _is_kernel(node: ast.FunctionDef) -> bool:
    return any("wp.kernel" in ast.unparse(d) for d in node.decorator_list)


def _is_warp(node: ast.FunctionDef) -> bool:
    return any(ast.unparse(d).startswith("wp.") for d in node.decorator_list)


def test_every_kernel_takes_at_most_ten_parameters_in_named_groups():
    sources = {p: p.read_text().splitlines() for p in ROOT.rglob("*.py")}
    wide, ungrouped = [], []
    for path, lines in sources.items():
        for node in ast.walk(ast.parse("\n".join(lines))):
            if isinstance(node, ast.FunctionDef) and _is_kernel(node):
                where = f"{path.relative_to(ROOT.parent)}:{node.lineno} {node.name}"
                if len(node.args.args) > MAX_KERNEL_PARAMETERS:
                    wide.append(f"{where} ({len(node.args.args)})")
                signature = "\n".join(lines[node.lineno - 1: node.body[0].lineno - 1])
                first = lines[node.args.args[0].lineno - 2].strip() if node.args.args else ""
                if not any(g in signature for g in ("# Data out:", "# Out:")) or first not in GROUPS:
                    ungrouped.append(where)
    assert not wide, f"kernels with more than {MAX_KERNEL_PARAMETERS} parameters: {wide}"
    assert not ungrouped, f"kernels whose parameters are not grouped from the first ({GROUPS}): {ungrouped}"


def test_no_host_function_takes_more_than_six_parameters():
    wide = []
    for path, tree in _sources().items():
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef) and not _is_warp(node):
                names = [a.arg for a in node.args.args + node.args.kwonlyargs if a.arg not in ("self", "cls")]
                if len(names) > MAX_FUNCTION_PARAMETERS:
                    wide.append(f"{path}:{node.lineno} {node.name} ({len(names)})")
    assert not wide, f"host functions with more than {MAX_FUNCTION_PARAMETERS} parameters: {wide}"


def test_physics_and_rendering_import_nothing_of_each_other():
    """They meet in the scene's vertex buffer, which simulation.py hands from one to the other."""
    crossing = []
    for path, tree in _sources().items():
        side = "physics" if "/physics/" in path else "render" if "/render/" in path else None
        other = {"physics": "simbench.render", "render": "simbench.physics"}.get(side)
        for node in ast.walk(tree):
            if other and isinstance(node, ast.ImportFrom) and (node.module or "").startswith(other):
                crossing.append(f"{path}:{node.lineno} {node.module}")
    assert not crossing, crossing


def test_every_kernel_module_is_loaded_by_importing_the_package():
    """Every module that defines kernels imports cleanly (what benchmarks/kernel_cache.py compiles)."""
    found = []
    for info in pkgutil.walk_packages(simbench.__path__, "simbench."):
        if info.name.endswith("__main__"):
            continue
        module = importlib.import_module(info.name)
        if any(isinstance(v, wp.Kernel) for v in vars(module).values()):
            found.append(info.name)
    assert {"simbench.render.passes.ssr", "simbench.physics.deform", "simbench.render.bvh.lbvh"} <= set(found)
