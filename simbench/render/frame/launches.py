"""How many device operations a piece of host code issues: kernel launches, the device scans, sums
and sorts, fills and copies. A frame's launches are what a GPU pays per frame whatever its size (a
captured graph pays them too, if less), so they are a figure of the frame's work like its pixels.

They are counted where Warp is called, while `run` executes: a frame must be launched pass by pass,
not replayed from a graph. An operation that Warp issues inside another (a fill a zero makes) counts
once.
"""

from __future__ import annotations

from collections.abc import Callable

import warp as wp

_COUNTED = ((wp, "launch"), (wp, "launch_tiled"), (wp, "copy"), (wp.utils, "array_scan"), (wp.utils, "array_sum"),
            (wp.utils, "radix_sort_pairs"), (wp.array, "fill_"), (wp.array, "zero_"))


def device_operations(run: Callable[[], object]) -> int:
    """The device operations `run()` issues (Warp's own calls inside one of them not counted again)."""
    count, depth = [0], [0]
    saved = [(owner, name, getattr(owner, name)) for owner, name in _COUNTED]

    def counted(original: Callable) -> Callable:
        def call(*args, **kwargs):
            count[0] += depth[0] == 0
            depth[0] += 1
            try:
                return original(*args, **kwargs)
            finally:
                depth[0] -= 1

        return call

    for owner, name, original in saved:
        setattr(owner, name, counted(original))
    try:
        run()
    finally:
        for owner, name, original in saved:
            setattr(owner, name, original)
    return count[0]
