"""Warp's kernel cache for a CUDA architecture, built ahead of time without a GPU, so that a fresh GPU
machine (which would otherwise compile every module on its first frame) starts measuring at once.
Warp's NVRTC compiles each simbench module that holds kernels (`wp.compile_aot_module`) into
DIR/<warp version>/, the layout Warp reads when WARP_CACHE_PATH=DIR; and the three modules that
benchmarks/kernel_tuning.py adds its variants to, as it loads them.

    python3 benchmarks/kernel_cache.py build DIR [--arch 90]    # compile what is missing
    python3 benchmarks/kernel_cache.py check DIR                # exit 1 naming each module out of date

On the GPU machine: copy DIR somewhere writable and `export WARP_CACHE_PATH=that/copy` before Python
starts (benchmarks/README.md, "How to measure").
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def compiles_kernels(module) -> bool:
    """Whether a Warp module has kernels to compile (a generic kernel only through its overloads)."""
    return any(not k.is_generic or k.overloads for k in module.kernels.values())


def kernel_modules() -> list:
    """The Warp modules of every simbench module that defines kernels, as imported."""
    import warp as wp

    import simbench

    modules = []
    for info in pkgutil.walk_packages(simbench.__path__, "simbench."):
        if info.name.endswith("__main__"):
            continue
        python_module = importlib.import_module(info.name)
        module = wp.get_module(python_module.__name__)
        if compiles_kernels(module):
            modules.append(module)
    return modules


def _compile_missing(modules: dict, have: set[str], arch: int, check: bool, label: str) -> list[str]:
    """The modules (by identifier) not in `have`: compiled, or with `check` named, one line each."""
    import warp as wp

    missing = sorted(set(modules) - have)
    for name in missing:
        if check:
            print(f"kernel_cache.py: {label}: no {name} (the module changed since the cache was built)")
        else:
            wp.compile_aot_module(modules[name], arch=arch, use_ptx=False)
            print(f"compiled {name}")
    return missing


def build_or_check(args: argparse.Namespace) -> int:
    import warp as wp

    from simbench.errors import InputError

    try:  # Warp makes its cache folder when it starts
        args.dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError("kernel_cache.py DIR", str(args.dir), f"a folder that can be made ({exc.strerror})") from None
    wp.config.quiet = True
    wp.init()
    root = args.dir.resolve() / wp.config.version
    suffix = f".sm{args.arch}.cubin"
    have = {d.name for d in root.iterdir() if (d / f"{d.name}{suffix}").is_file()} if root.is_dir() else set()
    check = args.action == "check"
    # the modules as every run loads them, then as benchmarks/kernel_tuning.py loads them (its register-capped
    # variants added to three of them): each version compiled before the next is made
    shipped = {m.get_module_identifier(): m for m in kernel_modules()}
    missing = _compile_missing(shipped, have, args.arch, check, str(root))
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import kernel_tuning

    kernel_tuning.tuned_kernels()
    tuned = {m.get_module_identifier(): m for m in kernel_modules()}
    missing += _compile_missing(tuned, have | set(shipped), args.arch, check, str(root))
    if check:
        return 1 if missing else 0
    for stale in sorted(have - set(shipped) - set(tuned)):
        shutil.rmtree(root / stale)
    print(f"{len(set(shipped) | set(tuned))} modules for sm_{args.arch} in {root} ({len(missing)} compiled now)")
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("action", choices=["build", "check"])
    p.add_argument("dir", type=Path, help="the cache folder (WARP_CACHE_PATH on the GPU machine)")
    p.add_argument("--arch", type=int, default=90, help="CUDA compute capability (90: H100, H200)")
    args = p.parse_args()
    # Warp reads WARP_CACHE_PATH when it initialises, so it is set before warp (or simbench) is imported.
    os.environ["WARP_CACHE_PATH"] = str(args.dir.resolve())
    from simbench.cli import run_reporting

    return run_reporting(lambda: build_or_check(args), "kernel_cache.py")


if __name__ == "__main__":
    sys.exit(main())
