"""A list of the pixels a pass selected (SSR's failures, the shadow map's undecided pixels), built
without atomics: flags, an exclusive scan, a scatter. The list keeps screen order, so neighbouring
pixels stay neighbours in the work that follows."""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated


class PixelList:
    """Per pixel a flag (1: selected); after `list_flagged`, the selected pixels in pixel order and
    their number, on the device."""

    def __init__(self, num_pixels: int, device: wp.Device):
        self.flags = wp.zeros(num_pixels, dtype=wp.int32, device=device)
        self.offsets = wp.zeros(num_pixels, dtype=wp.int32, device=device)
        self.pixels = wp.zeros(num_pixels, dtype=wp.int32, device=device)
        self.count = wp.zeros(1, dtype=wp.int32, device=device)


@wp.kernel
def _scatter_flagged_kernel(
    # Data in:
    flags: wp.array(dtype=wp.int32),
    offsets: wp.array(dtype=wp.int32),
    # Data out:
    pixels: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
):
    pixel = wp.tid()
    if flags[pixel] != 0:
        pixels[offsets[pixel]] = pixel
    if pixel == flags.shape[0] - 1:
        count[0] = offsets[pixel] + flags[pixel]


def list_flagged(selection: PixelList) -> None:
    """`selection.pixels[:count]` = the flagged pixels, in order."""
    dev = selection.flags.device
    wp.utils.array_scan(selection.flags, selection.offsets, inclusive=False)
    wp.launch(_scatter_flagged_kernel, selection.flags.shape[0], inputs=[selection.flags, selection.offsets],
              outputs=[selection.pixels, selection.count], device=dev)
