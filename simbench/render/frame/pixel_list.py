"""A list of the pixels a pass selected (SSR's failures, the shadow map's undecided pixels), built
without atomics: flags, an exclusive scan, a scatter.

The flags and the list are in warp-tile order: the screen cut into tiles of 4 x 8 pixels (4 wide, 8
high), the tiles row by row and each tile's pixels row by row, so the 32 threads of a GPU warp take one
compact tile rather than 32 pixels of a row. Reflected rays that start close together take close paths, so a warp's
marches and traversals diverge less and read what its neighbours read (benchmarks/README.md, "Render
work"). The screen is padded to whole tiles; the lanes past its edge are never flagged."""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})  # nothing here is differentiated

WARP_LANES = 32  # a GPU warp's threads: a tile's pixels
WARP_TILE_WIDTH = 4
WARP_TILE_HEIGHT = WARP_LANES // WARP_TILE_WIDTH


def warp_tile_lanes(width: int, height: int) -> int:
    """The lanes of a screen in warp-tile order: its pixels padded to whole tiles."""
    return -(-width // WARP_TILE_WIDTH) * -(-height // WARP_TILE_HEIGHT) * WARP_LANES


@wp.func
def lane_pixel(lane: int, width: int, height: int) -> int:
    """The pixel (row-major) at `lane` of the warp-tile order; -1 past the screen's edge."""
    tiles_x = (width + WARP_TILE_WIDTH - 1) // WARP_TILE_WIDTH
    tile = lane // WARP_LANES
    k = lane % WARP_LANES
    x = (tile % tiles_x) * WARP_TILE_WIDTH + k % WARP_TILE_WIDTH
    y = (tile // tiles_x) * WARP_TILE_HEIGHT + k // WARP_TILE_WIDTH
    if x >= width or y >= height:
        return -1
    return y * width + x


@wp.func
def pixel_lane(pixel: int, width: int) -> int:
    """The lane of the warp-tile order that holds `pixel` (row-major)."""
    tiles_x = (width + WARP_TILE_WIDTH - 1) // WARP_TILE_WIDTH
    x = pixel % width
    y = pixel // width
    tile = (y // WARP_TILE_HEIGHT) * tiles_x + x // WARP_TILE_WIDTH
    return tile * WARP_LANES + (y % WARP_TILE_HEIGHT) * WARP_TILE_WIDTH + x % WARP_TILE_WIDTH


@wp.struct
class ListedPixels:
    """A PixelList's list as a kernel reads it: the selected pixels, and their number (count[0])."""

    pixels: wp.array(dtype=wp.int32)
    count: wp.array(dtype=wp.int32)


class PixelList:
    """Per lane of the warp-tile order a flag (1: its pixel selected); after `list_flagged`, the selected
    pixels in that order and their number, on the device."""

    def __init__(self, width: int, height: int, device: wp.Device):
        self.width, self.height = width, height
        lanes = warp_tile_lanes(width, height)
        self.flags = wp.zeros(lanes, dtype=wp.int32, device=device)
        self.offsets = wp.zeros(lanes, dtype=wp.int32, device=device)
        self.pixels = wp.zeros(width * height, dtype=wp.int32, device=device)
        self.count = wp.zeros(1, dtype=wp.int32, device=device)

    @property
    def listed(self) -> ListedPixels:
        out = ListedPixels()
        out.pixels, out.count = self.pixels, self.count
        return out

    def flagged_pixels(self) -> np.ndarray:
        """(height, width) bool on the host: which pixels are flagged (for pictures and tests)."""
        by_pixel = wp.empty(self.width * self.height, dtype=wp.int32, device=self.flags.device)
        wp.launch(_flags_by_pixel_kernel, by_pixel.shape[0], inputs=[self.width, self.flags], outputs=[by_pixel],
                  device=self.flags.device)
        return by_pixel.numpy().reshape(self.height, self.width) != 0


@wp.kernel
def _flags_by_pixel_kernel(
    # Model:
    width: int,
    # Data in:
    flags: wp.array(dtype=wp.int32),
    # Data out:
    by_pixel: wp.array(dtype=wp.int32),
):
    pixel = wp.tid()
    by_pixel[pixel] = flags[pixel_lane(pixel, width)]


@wp.kernel
def _scatter_flagged_kernel(
    # Model:
    width: int,
    height: int,
    # Data in:
    flags: wp.array(dtype=wp.int32),
    offsets: wp.array(dtype=wp.int32),
    # Data out:
    pixels: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
):
    lane = wp.tid()
    if flags[lane] != 0:
        pixels[offsets[lane]] = lane_pixel(lane, width, height)
    if lane == flags.shape[0] - 1:
        count[0] = offsets[lane] + flags[lane]


def list_flagged(selection: PixelList) -> None:
    """`selection.pixels[:count]` = the flagged pixels, in warp-tile order."""
    dev = selection.flags.device
    wp.utils.array_scan(selection.flags, selection.offsets, inclusive=False)
    wp.launch(_scatter_flagged_kernel, selection.flags.shape[0],
              inputs=[selection.width, selection.height, selection.flags, selection.offsets],
              outputs=[selection.pixels, selection.count], device=dev)
