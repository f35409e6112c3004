"""The pixel lists' warp-tile order (pixel_list.py) against a brute-force walk of the tiles, and a list
built from random flags against numpy."""

import numpy as np
import pytest
import warp as wp
from reference import warp_tile_lanes

from simbench.render.frame.pixel_list import (
    WARP_TILE_HEIGHT,
    WARP_TILE_WIDTH,
    PixelList,
    lane_pixel,
    list_flagged,
    pixel_lane,
)
from simbench.render.frame.pixel_list import warp_tile_lanes as lanes_of_screen


@wp.kernel
def _lane_pixels_kernel(width: int, height: int, pixels: wp.array(dtype=wp.int32)):
    lane = wp.tid()
    pixels[lane] = lane_pixel(lane, width, height)


@wp.kernel
def _pixel_lanes_kernel(width: int, lanes: wp.array(dtype=wp.int32)):
    pixel = wp.tid()
    lanes[pixel] = pixel_lane(pixel, width)


@pytest.mark.parametrize("width, height", [(16, 8), (13, 7), (1, 1), (9, 5)])
def test_lanes_walk_the_screen_tile_by_tile_and_back(device, width, height):
    expected = warp_tile_lanes(width, height)
    lanes = lanes_of_screen(width, height)
    assert lanes == -(-width // WARP_TILE_WIDTH) * WARP_TILE_WIDTH * -(-height // WARP_TILE_HEIGHT) * WARP_TILE_HEIGHT
    lane_pixels = wp.full(lanes, 7, dtype=wp.int32, device=device)
    wp.launch(_lane_pixels_kernel, lanes, inputs=[width, height], outputs=[lane_pixels], device=device)
    pixel_lanes = wp.full(width * height, -7, dtype=wp.int32, device=device)
    wp.launch(_pixel_lanes_kernel, width * height, inputs=[width], outputs=[pixel_lanes], device=device)
    np.testing.assert_array_equal(pixel_lanes.numpy(), expected)
    by_lane = np.full(lanes, -1)
    by_lane[expected] = np.arange(width * height)  # -1 past the screen's edge
    np.testing.assert_array_equal(lane_pixels.numpy(), by_lane)


def test_a_list_holds_the_flagged_pixels_in_lane_order(device, rng):
    width, height = 21, 10
    flagged = rng.random(width * height) < 0.3
    selection = PixelList(width, height, device)
    flags = np.zeros(selection.flags.shape[0], dtype=np.int32)
    flags[warp_tile_lanes(width, height)] = flagged
    selection.flags.assign(flags)
    list_flagged(selection)
    in_lane_order = np.argsort(warp_tile_lanes(width, height))
    count = int(selection.count.numpy()[0])
    assert count == flagged.sum() > 0
    np.testing.assert_array_equal(selection.pixels.numpy()[:count], in_lane_order[flagged[in_lane_order]])
    np.testing.assert_array_equal(selection.flagged_pixels(), flagged.reshape(height, width))
