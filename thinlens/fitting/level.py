"""The target as the stages compare it: masked, with the exposure (one gain per channel) profiled out."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def gains(imgs, target, weight, xp=np):
    """Per-channel gain between renders and the target (the exposure nuisance), shape (C,).

    ``imgs``: one render (H, W, C), or two independent ones (2, H, W, C), or
    pairs of them (..., 2, H, W, C), a gain each (..., C); ``weight`` (H, W, 1). One render: the ratio of masked sums
    sum(w T) / sum(w I), which the render's noise does not bias (least squares
    would: sum(I^2) carries the noise variance) and which barely depends on the
    lens (defocus moves light about, it does not add or remove it). Two
    renders: least squares, sum(w T (I_a + I_b) / 2) / sum(w I_a I_b), whose
    denominator's expectation |E I|^2 carries no noise variance. A channel
    without signal keeps gain 1. ``xp``: numpy, or jax.numpy inside the objectives.
    """
    if imgs.ndim >= 4:
        num = xp.sum(weight * target * (imgs[..., 0, :, :, :] + imgs[..., 1, :, :, :]), axis=(-3, -2)) * 0.5
        den = xp.sum(weight * imgs[..., 0, :, :, :] * imgs[..., 1, :, :, :], axis=(-3, -2))
    else:
        num = xp.sum(weight * target, axis=(0, 1))
        den = xp.sum(weight * imgs, axis=(0, 1))
    ok = den > 1e-30 * xp.maximum(xp.abs(num), 1e-300)
    return xp.where(ok & (num > 0), num / xp.where(ok, den, 1.0), 1.0)


@dataclass
class Level:
    scene: object
    target: np.ndarray      # (h, w, c) float64, masked pixels zero
    weight: np.ndarray      # (h, w, 1) float64, 0 for unused pixels; 1 for used ones, or their noise weights
    factor: int
    fit_gain: bool = True   # exposure="fit"

    @property
    def n_used(self) -> float:
        return float(np.count_nonzero(self.weight)) * self.target.shape[-1]

    def gain(self, imgs) -> np.ndarray:
        """:func:`gains` of one render or a pair (ones with exposure fixed)."""
        if not self.fit_gain:
            return np.ones(self.target.shape[-1])
        return gains(np.asarray(imgs, dtype=np.float64), self.target, self.weight)

    def residual(self, imgs) -> np.ndarray:
        """Masked residual(s) g I - T of one render (H, W, C) or a pair (2, H, W, C), g = :meth:`gain`."""
        imgs = np.asarray(imgs, dtype=np.float64)
        return (self.gain(imgs) * imgs - self.target) * self.weight
