"""The solvers' coordinates: (focus_dist, defocus_angle) <-> (s, v) = (z_ref / focus_dist, log tan(angle / 2))."""
from __future__ import annotations

import math
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class Coords:
    """(focus_dist, defocus_angle) <-> (s, v) = (z_ref / focus_dist, log tan(angle / 2))."""

    z_ref: float

    def to_internal(self, focus_dist, defocus_angle):
        return np.array([self.z_ref / focus_dist, math.log(math.tan(math.radians(defocus_angle) / 2))])

    #: Box kept by clamping: focus_dist within 1e-6..1e6 z_ref, defocus_angle within ~1e-7..179.8 deg.
    S_MIN, S_MAX = 1e-6, 1e6
    V_MIN, V_MAX = -22.0, 6.0

    def dlens_dz(self, z) -> np.ndarray:
        """d(focus_dist, defocus_angle) / d(s, v) at z (inside the box), 2x2."""
        s, v = float(z[0]), float(z[1])
        return np.array([[-self.z_ref / s ** 2, 0.0],
                         [0.0, math.degrees(2 * math.exp(v) / (1 + math.exp(2 * v)))]])

    def to_lens_np(self, z):
        s = min(max(float(z[0]), self.S_MIN), self.S_MAX)
        v = min(max(float(z[1]), self.V_MIN), self.V_MAX)
        return float(self.z_ref / s), math.degrees(2 * math.atan(math.exp(v)))


#
# args = (ctl, z_ref, target, weight, k, fit_gain): ctl the bridge's control array (renderer
# handle, seeds, spp), k the normalisation (1 / sqrt(pixels) / scale for residuals,
# 1 / (pixels * scale^2) for losses), fit_gain whether the exposure is profiled out (gains). Being module-level functions of array
# arguments, each is traced and compiled once per image shape and solver: the
# stages of a fit, and successive fits, reuse the compiled solver step.

def _to_lens(z, z_ref):
    """JAX: internal (s, v) -> [focus_dist, defocus_angle], clamped into the valid box (see Coords)."""
    s = jnp.clip(z[0], Coords.S_MIN, Coords.S_MAX)
    v = jnp.clip(z[1], Coords.V_MIN, Coords.V_MAX)
    return jnp.stack([z_ref / s, jnp.degrees(2.0 * jnp.arctan(jnp.exp(v)))])
