"""Per-pass times: CUDA events on a GPU (read after the frame), synchronised wall time on the CPU."""

from __future__ import annotations

import sys
import time

import warp as wp


class PassTimer:
    """Per-pass times: CUDA events on a GPU (read after the frame), synchronised wall time on the CPU."""

    trace = False  # class-wide: when set, every lap synchronises and prints (to find a pass that hangs)

    def __init__(self, device: wp.Device):
        self.device = device
        self.marks: list[tuple[str, object]] = []
        self._events: list[wp.Event] = []  # reused frame after frame: no allocation in the frame loop

    def _now(self):
        if self.device.is_cuda:
            k = len(self.marks)
            if k == len(self._events):
                self._events.append(wp.Event(self.device, enable_timing=True))
            wp.record_event(self._events[k])
            return self._events[k]
        wp.synchronize_device(self.device)
        return time.perf_counter()

    def start(self) -> None:
        self.marks = [("start", self._now())]

    def lap(self, name: str) -> None:
        self.marks.append((name, self._now()))
        if PassTimer.trace:
            wp.synchronize_device(self.device)
            print(f"  pass {name} done", file=sys.stderr, flush=True)

    def milliseconds(self) -> dict[str, float]:
        wp.synchronize_device(self.device)
        out = {}
        for (_, a), (name, b) in zip(self.marks, self.marks[1:]):
            out[name] = wp.get_event_elapsed_time(a, b) if self.device.is_cuda else (b - a) * 1e3
        first, last = self.marks[0][1], self.marks[-1][1]
        out["frame"] = wp.get_event_elapsed_time(first, last) if self.device.is_cuda else (last - first) * 1e3
        return out
