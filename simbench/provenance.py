"""How a result was made, recorded in every result file: command, commit, versions, date."""

from __future__ import annotations

import datetime
import importlib.metadata as md
import os
import shlex
import subprocess
import sys
from pathlib import Path

import warp as wp


def versions() -> dict[str, str | None]:
    out = {"warp": wp.config.version}
    for key, dist in (("mujoco", "mujoco"), ("mujoco_warp", "mujoco-warp")):
        try:
            out[key] = md.version(dist)
        except md.PackageNotFoundError:
            out[key] = None
    return out


def commit() -> str | None:
    """The checkout's commit (with '+dirty' for uncommitted changes), or None outside git."""
    if os.environ.get("SIMBENCH_COMMIT"):  # set where the tree travels without its .git (the GPU machine)
        return os.environ["SIMBENCH_COMMIT"]
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                              timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if head.returncode:
        return None
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def command() -> str:
    """The command line that is running, as a user would type it."""
    program = "simbench" if sys.argv[0].endswith(("simbench", "__main__.py")) else f"python3 {sys.argv[0]}"
    return " ".join([program, *map(shlex.quote, sys.argv[1:])])


def provenance() -> dict:
    return {"command": command(), "commit": commit(), **versions(), "date": datetime.date.today().isoformat()}
