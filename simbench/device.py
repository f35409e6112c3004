"""Warp start-up and device choice, shared by the CLI, benchmarks and tests."""

from __future__ import annotations

import os
import sys
import tempfile

import warp as wp

from simbench.errors import InputError

NO_DRIVER = "Could not find or load the NVIDIA CUDA driver"  # Warp's native library says it on every CPU run
_warp_started = False


def _init_warp() -> None:
    """wp.init() with the native library's stderr caught: its no-driver warning is dropped (a CPU run is
    a supported mode, announced in our own words), anything else it says is passed on."""
    global _warp_started
    if _warp_started:
        return
    sys.stderr.flush()
    with tempfile.TemporaryFile() as caught:
        saved = os.dup(2)
        os.dup2(caught.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        caught.seek(0)
        for line in caught.read().decode(errors="replace").splitlines(keepends=True):
            if NO_DRIVER not in line:
                sys.stderr.write(line)
    _warp_started = True


def init_device(name: str | None = None) -> wp.Device:
    """Initialise Warp without its banner and return `name`'s device (default: CUDA if present, else the
    CPU, said once on stderr)."""
    wp.config.log_level = wp.LOG_ERROR
    wp.config.enable_backward = False  # nothing is differentiated: adjoint code would only slow compiles
    _init_warp()
    if name is None:
        if wp.is_cuda_available():
            return wp.get_device("cuda")
        print("simbench: no CUDA device found: running on the CPU",
              file=sys.stderr)
        return wp.get_device("cpu")
    if name.startswith("cuda") and not wp.is_cuda_available():  # asked first: Warp prints its own errors
        known = ", ".join(d.alias for d in wp.get_devices())
        raise InputError("--device", "", f"expected one of: {known} (no CUDA device is available here), got {name!r}")
    try:
        return wp.get_device(name)
    except (RuntimeError, ValueError) as exc:
        known = ", ".join(d.alias for d in wp.get_devices())
        raise InputError("--device", "", f"unknown device {name!r} (expected one of: {known}; {exc})") from None
