"""Registers and stack frame per kernel for a CUDA architecture, without a GPU: Warp's NVRTC compiles
the renderer's modules ahead of time (`wp.compile_aot_module`) and the counts are read from the cubins'
`.nv.info` records (the figures `cuobjdump --dump-resource-usage` prints). A stack frame means local
memory: spills, or an array indexed at run time.

    python3 benchmarks/kernel_registers.py [--arch 90] [--modules passes.ssr,passes.raytrace,physics.fem_elastic]
"""

from __future__ import annotations

import argparse
import importlib
import struct
import sys
import tempfile
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from kernel_cache import compiles_kernels

from simbench.cli import OneLineParser, run_reporting
from simbench.device import init_device
from simbench.errors import InputError

_REGCOUNT, _FRAME_SIZE = 0x2F, 0x11  # EIATTR codes of the register count and the stack frame size
_EIFMT_SVAL = 0x04  # a record with a (symbol, value) payload


def _sections(data: bytes) -> list[tuple[str, int, int, int]]:
    """(name, offset, size, link) of every section of a 64-bit little-endian ELF file."""
    shoff = struct.unpack_from("<Q", data, 0x28)[0]
    entsize, count, names = struct.unpack_from("<HHH", data, 0x3A)
    headers = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * entsize) for i in range(count)]
    strtab = headers[names][4]

    def name(offset: int) -> str:
        return data[strtab + offset: data.index(b"\0", strtab + offset)].decode()

    return [(name(h[0]), h[4], h[5], h[6]) for h in headers]


def kernel_resources(cubin: Path) -> dict[str, dict[str, int]]:
    """{kernel symbol: {"registers": n, "stack_bytes": n}} of the forward kernels in a cubin."""
    data = cubin.read_bytes()
    sections = _sections(data)
    _, symtab, symtab_size, link = next(s for s in sections if s[0] == ".symtab")
    strtab = sections[link][1]
    symbols = []
    for k in range(symtab_size // 24):
        offset = struct.unpack_from("<I", data, symtab + 24 * k)[0]
        symbols.append(data[strtab + offset: data.index(b"\0", strtab + offset)].decode())
    out: dict[str, dict[str, int]] = {}
    for name, offset, size, _ in sections:
        if not name.startswith(".nv.info"):
            continue
        p = offset
        while p < offset + size:
            fmt, attr, length = struct.unpack_from("<BBH", data, p)
            if fmt != _EIFMT_SVAL:
                p += 4 if fmt != 0x01 else 2  # records without a payload
                continue
            if attr in (_REGCOUNT, _FRAME_SIZE) and length == 8:
                symbol, value = struct.unpack_from("<II", data, p + 4)
                key = "registers" if attr == _REGCOUNT else "stack_bytes"
                out.setdefault(symbols[symbol], {})[key] = value
            p += 4 + length
    return {k: v for k, v in out.items() if k.endswith("_cuda_kernel_forward")}


def simbench_module(name: str):
    """The simbench module `name` names (--modules), if it holds kernels to compile."""
    package = "simbench" if name.startswith("physics.") else "simbench.render"
    try:
        module = importlib.import_module(f"{package}.{name}")
    except ModuleNotFoundError:
        raise InputError("--modules", name, f"expected a module of {package}, e.g. passes.ssr") from None
    if not compiles_kernels(wp.get_module(module.__name__)):
        raise InputError("--modules", name, "expected a module that defines kernels")
    return module


def main() -> int:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arch", type=int, default=90, help="CUDA compute capability, e.g. 90 (H100, H200)")
    p.add_argument("--modules", default="passes.ssr,passes.compose,passes.raytrace,passes.raster,bvh.accel,bvh.lbvh,"
                                        "frame.counters",
                   help="modules to compile, by their path in simbench.render (passes.ssr), or in simbench if it "
                        "starts with physics. (physics.fem_elastic)")
    args = p.parse_args()
    init_device("cpu")
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.modules.split(","):
            module = simbench_module(name)
            for cubin in wp.compile_aot_module(module, arch=args.arch, module_dir=tmp, use_ptx=False):
                for kernel, res in sorted(kernel_resources(Path(cubin)).items()):
                    short = kernel.removesuffix("_cuda_kernel_forward")
                    print(f"{name:9s} {short:60s} {res.get('registers', 0):4d} registers "
                          f"{res.get('stack_bytes', 0):5d} B stack")
    return 0


if __name__ == "__main__":
    sys.exit(run_reporting(main, "kernel_registers.py"))
