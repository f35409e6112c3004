"""Source trees of other revisions, each with its kernel cache, for `gpu_runs.sh ab` to time beside the
working tree on one GPU machine (which has no git, and should not wait for kernels to compile).

    python3 benchmarks/ab_trees.py REV [REV ...]     # fills the git-ignored .dev/ab/NAME/, a tree per REV

NAME is the revision with every character other than letters, digits, '-' and '_' made '_'. Each tree
holds what the GPU machine runs (benchmarks but their results, scenarios, simbench, pyproject.toml),
its commit in `COMMIT` and Warp's sm_90 cache in `kc/` (benchmarks/kernel_cache.py). Carry `.dev/ab`
with the run.
"""

from __future__ import annotations

import argparse
import io
import re
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from simbench.cli import OneLineParser, run_reporting
from simbench.errors import InputError
from simbench.files import write_atomic

ROOT = Path(__file__).resolve().parent.parent
PATHS = ("benchmarks", "pyproject.toml", "scenarios", "simbench", ":(exclude)benchmarks/results")


def tree_name(rev: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "_", rev)


def short_commit(rev: str) -> str:
    found = subprocess.run(["git", "rev-parse", "--short", "--verify", f"{rev}^{{commit}}"], cwd=ROOT,
                           capture_output=True, text=True)
    if found.returncode:
        raise InputError("REV", rev, "expected a git revision of this checkout")
    return found.stdout.strip()


def export_tree(commit: str, out: Path) -> None:
    """`commit`'s files into `out` (replaced)."""
    shutil.rmtree(out, ignore_errors=True)
    archive = subprocess.run(["git", "archive", commit, *PATHS], cwd=ROOT, capture_output=True, check=True).stdout
    try:
        out.mkdir(parents=True)
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(out, filter="data")
    except OSError as exc:
        raise InputError(str(out), "", f"expected room to write the tree ({exc.strerror})") from None


def main() -> int:
    p = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("revs", nargs="+", metavar="REV", help="git revisions (branches, commits)")
    p.add_argument("--arch", default="90", help="CUDA architecture of the kernel caches")
    args = p.parse_args()
    commits = [short_commit(rev) for rev in args.revs]  # every one checked before any is built
    for rev, commit in zip(args.revs, commits):
        out = ROOT / ".dev" / "ab" / tree_name(rev)
        export_tree(commit, out)
        build = subprocess.run([sys.executable, "benchmarks/kernel_cache.py", "build", "kc", "--arch", args.arch],
                               cwd=out, stdout=subprocess.DEVNULL)
        if build.returncode:
            raise InputError(str(out / "kc"), "", "kernel_cache.py build failed (its message above)")
        write_atomic(out / "COMMIT", commit + "\n")  # last: gpu_runs.sh ab times only whole trees
        print(f"{rev} ({commit}) -> {out.relative_to(ROOT)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(run_reporting(main, "ab_trees.py"))
