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


def profile_gain(jac, image, weight, pair=True, xp=np):
    """The lens derivatives ``jac`` (H, W, C, K) of the residual with the exposure profiled out: each
    channel's gain moves with the lens, so the residual g(θ) I(θ) - T changes by g J + I dg/dθ.

    ``jac``: the weighted derivatives w g ∂I/∂θ; ``image`` (H, W, C): the render with its gain applied
    (a pair's mean); ``weight`` (H, W, 1); ``pair``: the gain is a pair's (:func:`gains`' least squares,
    sum(w I (g I - T)) = 0) or one render's (its ratio of sums, sum(w (g I - T)) = 0). To first order
    dg/dθ · I = -c w I, with c = sum(a jac) / sum(a w I) per channel and column (a = I, or 1): the
    returned ``jac - c w I`` is what the lens changes that the gain cannot. Where defocus only moves
    light about inside the mask, c ~ 0; where it changes how much light the mask sees (a gap, an occluder
    at the frame's edge, light leaving the frame), the unprojected J credits the lens with the change in
    level that the gain absorbs, and the lens looks better determined than it is. A channel without
    signal is left as it is. ``xp``: numpy, or jax.numpy inside the objectives.
    """
    I = xp.asarray(image, dtype=xp.float64)
    a = I if pair else xp.ones_like(I)
    den = xp.sum(weight * a * I, axis=(0, 1))  # (C,)
    num = xp.einsum("hwc,hwck->ck", a, jac)
    c = xp.where(den[:, None] > 0, num / xp.where(den > 0, den, 1.0)[:, None], 0.0)
    return jac - (weight * I)[..., None] * c[None, None]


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
