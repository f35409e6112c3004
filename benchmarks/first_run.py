"""Benchmark: the README's commands as a new user meets them, timed by the wall clock on this machine.

The main job (`simbench run` on the default scenario, the README's first command without its install)
twice: cold, with an empty Warp kernel cache (every kernel compiled), then warm (every kernel loaded
from that cache); with `--tests`, the README's test command too, first and in Warp's usual cache, so
that the main job's starts empty. Also when the run's first line appeared, which says what it is
doing while the kernels compile.

    python3 benchmarks/first_run.py [--tests] --out benchmarks/results/first_run_cpu2_....json
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from simbench.cli import OneLineParser, run_reporting
from simbench.files import make_folders, write_json
from simbench.provenance import provenance

ROOT = Path(__file__).resolve().parent.parent

MAIN_JOB = "simbench run bunnies --resolution 320x180 --reference-every 30 --out {out}"
TESTS = "python3 -m pytest -q"


def timed(command: str, env: dict[str, str]) -> dict:
    """Wall time of `command`, and when its first line of output (either stream) came."""
    start = time.perf_counter()
    proc = subprocess.Popen(shlex.split(command), cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    first_line, first_at, tail = None, None, []
    for line in proc.stdout:
        if first_at is None:
            first_line, first_at = line.strip(), time.perf_counter() - start
        tail = [*tail[-4:], line.rstrip()]
    code = proc.wait()
    return {"command": command, "exit": code, "seconds": time.perf_counter() - start,
            "first_line": first_line, "first_line_s": first_at, "last_lines": tail}


def main() -> int:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tests", action="store_true", help="also time the README's test command")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    make_folders(args.out.parent)  # before minutes of runs
    result = {"benchmark": "first_run", **provenance(), "device": "cpu", "cores": os.cpu_count(), "runs": {}}
    if args.tests:  # first: the tests check benchmarks/results against its index, which --out may join
        result["runs"]["tests"] = timed(TESTS, {**os.environ})
        print(f"tests: {result['runs']['tests']['seconds']:.0f} s", flush=True)
    with tempfile.TemporaryDirectory() as scratch:
        env = {**os.environ, "WARP_CACHE_PATH": str(Path(scratch) / "kernels"), "CUDA_VISIBLE_DEVICES": ""}
        for kind in ("cold", "warm"):
            result["runs"][kind] = timed(MAIN_JOB.format(out=Path(scratch) / kind), env)
            print(f"{kind}: {result['runs'][kind]['seconds']:.0f} s", flush=True)
            write_json(args.out, result)  # each run kept as it finishes
    return 0 if all(run["exit"] == 0 for run in result["runs"].values()) else 1


if __name__ == "__main__":
    sys.exit(run_reporting(main, "first_run.py"))
