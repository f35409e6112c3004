"""Timing and result-file helpers shared by the benchmark scripts."""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import warp as wp


def wall_samples(fn: Callable[[], object], device: wp.Device, repeats: int, warmup: int = 3) -> list[float]:
    """Wall time of each call of fn in ms, the device synchronised around it (includes host work)."""
    for _ in range(warmup):
        fn()
    wp.synchronize_device(device)
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        wp.synchronize_device(device)
        samples.append((time.perf_counter() - t0) * 1e3)
    return samples


def device_samples(fn: Callable[[], object], device: wp.Device, repeats: int, warmup: int = 3) -> list[float]:
    """Device time of each call of fn in ms: CUDA events on a GPU, synchronised wall time on the CPU."""
    if not device.is_cuda:
        return wall_samples(fn, device, repeats, warmup)
    for _ in range(warmup):
        fn()
    start, end = wp.Event(device, enable_timing=True), wp.Event(device, enable_timing=True)
    samples = []
    for _ in range(repeats):
        wp.record_event(start)
        fn()
        wp.record_event(end)
        wp.synchronize_event(end)
        samples.append(wp.get_event_elapsed_time(start, end))
    return samples


def graph_samples(fn: Callable[[], object], device: wp.Device, repeats: int) -> list[float] | None:
    """Device time of fn captured once as a CUDA graph and replayed; None on the CPU."""
    if not device.is_cuda:
        return None
    with wp.ScopedCapture(device) as capture:
        fn()
    return device_samples(lambda: wp.capture_launch(capture.graph), device, repeats)


def summary(samples: list[float]) -> dict[str, float]:
    return {"median": statistics.median(samples), "min": min(samples), "max": max(samples)}


def cases_arg(text: str) -> list[tuple[str, int]]:
    """An argparse type: SCENARIO:COUNT, comma-separated ("": none)."""
    cases = []
    for case in filter(None, text.split(",")):
        name, _, count = case.partition(":")
        if not name or not count.isdigit() or int(count) < 1:
            raise argparse.ArgumentTypeError(f"expected SCENARIO:COUNT (COUNT >= 1), comma-separated, got {case!r}")
        cases.append((name, int(count)))
    return cases
