import numpy as np
import pytest
import warp as wp

from simbench.device import init_device


@pytest.fixture(scope="session")
def device() -> wp.Device:
    """Tests run on Warp's CPU device: CI has no GPU, and results must not depend on one."""
    return init_device("cpu")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
