"""Image quality against the ray-traced reference, by scikit-image."""

from __future__ import annotations

import numpy as np
from skimage.metrics import mean_squared_error, structural_similarity


def ssim(image: np.ndarray, reference: np.ndarray) -> float:
    """Structural similarity of two (H, W, 3) RGB images in [0, 1]."""
    return float(structural_similarity(image, reference, channel_axis=2, data_range=1.0))


def rmse(image: np.ndarray, reference: np.ndarray) -> float:
    """Root mean squared error over all pixels and channels, RGB in [0, 1]."""
    return float(np.sqrt(mean_squared_error(image, reference)))
