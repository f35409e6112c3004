import os

import numpy as np
import pytest
import warp as wp

from simbench.device import init_device


@pytest.fixture(scope="session")
def device() -> wp.Device:
    """Tests run on Warp's CPU device: CI has no GPU, and results must not depend on one.

    SIMBENCH_TEST_DEVICE=cuda runs the same assertions on a GPU, where threads really run at once.
    """
    return init_device(os.environ.get("SIMBENCH_TEST_DEVICE", "cpu"))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
