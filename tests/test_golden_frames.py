"""A fixed frame of each scene, hybrid and reference, equals the one recorded in tests/data bit for bit:
restructuring the code must not change an image. After a change meant to change images, re-record
with `python3 tests/test_golden_frames.py` and say why in the commit."""

from pathlib import Path

import numpy as np
import pytest
from golden import frames

RECORDED = Path(__file__).parent / "data" / "golden_frames.npz"


def record(device) -> None:
    np.savez_compressed(RECORDED, **frames(device))


@pytest.fixture(scope="module")
def current(device):
    return frames(device)


def test_fixed_frames_are_bit_identical_to_the_recorded_ones(current):
    recorded = np.load(RECORDED)
    assert sorted(recorded.files) == sorted(current)
    for name, image in current.items():
        assert image.std() > 0.01, name  # a real picture, not a blank
        np.testing.assert_array_equal(image, recorded[name], err_msg=name)


if __name__ == "__main__":
    from simbench.device import init_device

    record(init_device("cpu"))
