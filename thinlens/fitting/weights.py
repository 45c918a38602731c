"""Noise weights: the final stage's residuals weighted by the inverse of the renders' local noise.

A path-traced image's per-pixel variance spans orders of magnitude: pixels
lit through several bounces, near an area light or in a caustic are many
times noisier than a directly lit wall. The unweighted estimating equation
lets those pixels set the estimate's variance while they carry no more blur
signal than the rest. Weighting each pixel's residual (and Jacobian) by
1/sigma, sigma^2 its local variance, is generalised least squares: the
minimum-variance weighting when the target's noise and the renders' both
scale with the same per-sample variance (a target from the scene's own
renderer; another renderer's image departs from the renders where they are
quiet, and the weights lean on those pixels: off by default, docs/fit.md).

- sigma^2 comes from a pilot pair of independent renders at the refined
  lens: (I_a - I_b)^2 / 2 averaged over the channels and a
  (2 ``radius`` + 1)^2 window of used pixels (the map is a noisy estimate;
  the window trades its noise for its resolution);
- it is floored at ``floor`` times its mean over the used pixels, so that a
  noiseless region (a flat sky, an emitter seen directly) weighs at most
  1/sqrt(floor) times an average pixel and another renderer's noise there
  cannot rule the fit;
- the weights are normalised to a mean square of 1 over the used pixels,
  so losses and tolerances keep their scale.

Any weights independent of the renders they meet keep the paired estimating
equation's root unbiased; the pilot pair has seeds of its own, which no
other render of the fit uses. The covariance, the corner test and the score tests
are computed with the same weights and stay valid. Measured in
``docs/fit.md`` (section "Noise weights").
"""
from __future__ import annotations

import numpy as np


def _window_mean(x: np.ndarray, used: np.ndarray, radius: int) -> np.ndarray:
    """Mean of ``x`` (H, W) over the used pixels of each (2 radius + 1)^2 window (0 where none is used)."""
    def box(a):
        c = np.pad(a, ((radius + 1, radius), (radius + 1, radius))).cumsum(0).cumsum(1)
        k = 2 * radius + 1
        return c[k:, k:] - c[:-k, k:] - c[k:, :-k] + c[:-k, :-k]
    num, den = box(x * used), box(used.astype(np.float64))
    return np.where(den > 0, num / np.maximum(den, 1.0), 0.0)


def noise_weights(imgs: np.ndarray, mask: np.ndarray, *, radius: int = 2, floor: float = 0.3) -> np.ndarray:
    """Weights (H, W, 1) proportional to 1/sigma per used pixel (0 elsewhere), from two independent renders.

    ``imgs`` (2, H, W, C) at one lens; ``mask`` (H, W, 1) or (H, W), the used pixels (nonzero).
    """
    imgs = np.asarray(imgs, dtype=np.float64)
    used = np.asarray(mask).reshape(imgs.shape[1:3]) > 0
    if radius < 0 or not floor > 0:
        raise ValueError(f"noise weights: radius must be >= 0 and floor > 0, got {radius!r}, {floor!r}")
    var = np.mean((imgs[0] - imgs[1]) ** 2, axis=-1) / 2.0
    var = _window_mean(var, used, radius)
    mean = float(var[used].mean()) if used.any() else 0.0
    if not mean > 0 or not np.isfinite(mean):
        return used[..., None].astype(np.float64)  # noiseless renders: nothing to weigh by
    w = np.where(used, 1.0 / np.sqrt(np.maximum(var, floor * mean)), 0.0)
    return (w / np.sqrt(np.mean(w[used] ** 2)))[..., None]
