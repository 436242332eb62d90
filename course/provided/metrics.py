"""Image metrics of the NeRF modules: PSNR, and SSIM from scikit-image."""

from __future__ import annotations

import numpy as np


def psnr(mse) -> float:
    """Peak signal-to-noise ratio (dB) of a mean squared error of colours in [0, 1].

    ``mse`` is a number or a one-element tensor; an MSE of 0 gives 120 dB (it is
    clamped at 1e-12) rather than infinity.
    """
    value = float(mse.detach()) if hasattr(mse, "detach") else float(mse)
    return float(-10.0 * np.log10(max(value, 1e-12)))


def image_psnr(prediction, target) -> float:
    """PSNR (dB) between two images (H, W, 3) with values in [0, 1]."""
    prediction, target = _as_image(prediction), _as_image(target)
    return psnr(np.mean((prediction - target) ** 2))


def ssim(prediction, target) -> float:
    """Structural similarity of two RGB images (H, W, 3) in [0, 1].

    ``skimage.metrics.structural_similarity`` with the settings of Wang et al. (2004) that
    NeRF papers report: a Gaussian window of sigma 1.5, no sample-covariance correction,
    the colour channels averaged.
    """
    from skimage.metrics import structural_similarity

    prediction, target = _as_image(prediction), _as_image(target)
    return float(
        structural_similarity(
            prediction,
            target,
            channel_axis=-1,
            data_range=1.0,
            gaussian_weights=True,
            sigma=1.5,
            use_sample_covariance=False,
        )
    )


def _as_image(image) -> np.ndarray:
    if hasattr(image, "detach"):
        image = image.detach().cpu().numpy()
    image = np.asarray(image, dtype=np.float64)
    if image.ndim != 3 or image.shape[-1] != 3:
        raise ValueError(f"an image must have shape (H, W, 3), got {image.shape}")
    return image
