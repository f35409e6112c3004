"""Warp start-up and device choice, shared by the CLI, benchmarks and tests."""

from __future__ import annotations

import warp as wp

from simbench.errors import InputError


def init_device(name: str | None = None) -> wp.Device:
    """Initialise Warp without its banner and return `name`'s device (default: CUDA if present, else CPU)."""
    wp.config.log_level = wp.LOG_ERROR
    wp.config.enable_backward = False  # nothing is differentiated: adjoint code would only slow compiles
    wp.init()
    if name is None:
        return wp.get_device("cuda" if wp.is_cuda_available() else "cpu")
    try:
        return wp.get_device(name)
    except (RuntimeError, ValueError) as exc:
        known = ", ".join(d.alias for d in wp.get_devices())
        raise InputError("--device", "", f"unknown device {name!r} (expected one of: {known}; {exc})") from None
