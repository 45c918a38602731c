"""Reference derivatives for validation: central finite differences of Mitsuba's built-in ``thinlens``, and
weight-map projections and block sums to compare Jacobians by (``scripts/bench/validate_jacobian.py``,
``scripts/bench/validate_edges.py``, ``tests/test_flow.py``, ``tests/test_edges.py``)."""
from __future__ import annotations

import mitsuba as mi
import numpy as np

from .camera import is_dr_thinlens, set_builtin_lens, set_lens


#: Central-difference steps (focus_dist in world units, defocus_angle in degrees) of the reference.
FD_STEPS = (0.1, 0.2)


def fd_jacobian(twin, focus_dist, defocus_angle, spp, seed=0, steps=FD_STEPS) -> np.ndarray:
    """Central finite differences of the built-in thinlens with common random numbers: (H, W, C, 2).

    ``twin``: a scene whose first sensor is Mitsuba's ``thinlens`` (:func:`thinlens.camera.builtin_twin`),
    or a dr_thinlens scene itself (for what the built-in cannot host: instances, a ``pixel_filter``). Both sides of a difference use the same seed, so the same film and lens samples:
    silhouettes that cross samples between the two renders carry the boundary term,
    the rest differences out to the interior term. Bias is O(step^2).
    """
    put = ((lambda f, a: set_lens(twin, focus_dist=f, defocus_angle=a)) if is_dr_thinlens(twin.sensors()[0])
           else (lambda f, a: set_builtin_lens(twin, f, a)))
    cols = []
    for j, hstep in enumerate(steps):
        df, da = (hstep, 0.0) if j == 0 else (0.0, hstep)
        put(focus_dist + df, defocus_angle + da)
        plus = np.array(mi.render(twin, seed=int(seed), spp=int(spp)), dtype=np.float64)
        put(focus_dist - df, defocus_angle - da)
        minus = np.array(mi.render(twin, seed=int(seed), spp=int(spp)), dtype=np.float64)
        cols.append((plus - minus) / (2 * hstep))
    put(focus_dist, defocus_angle)
    return np.stack(cols, axis=-1)


def smooth_weight_maps(H, W, n, seed=0, FMAX=3) -> list:
    """A flat weight map and n smooth random ones (sums of low-frequency cosines), each (H, W)."""
    yy, xx = np.mgrid[0:H, 0:W] / np.array([H, W], float)[:, None, None]
    maps = [np.ones((H, W))]
    for k in range(n):
        r = np.random.default_rng([int(seed), k])
        w = np.zeros((H, W))
        for _ in range(6):
            fx, fy = r.integers(1, FMAX + 1, 2)
            ph = r.random(2) * 2 * np.pi
            w += r.normal() * np.cos(2 * np.pi * fx * xx + ph[0]) * np.cos(2 * np.pi * fy * yy + ph[1])
        maps.append(w)
    return maps


def projections(jac: np.ndarray, maps) -> np.ndarray:
    """Σ_pixels,channels w · ∂image/∂θ for each weight map: (len(maps), 2)."""
    j = np.asarray(jac, np.float64).sum(axis=2)
    return np.array([[float(np.sum(j[..., p] * w)) for p in range(2)] for w in maps])


def block_sums(jac: np.ndarray, block: int = 8) -> np.ndarray:
    """(H, W, C, 2) -> (n_blocks, 2): sums over block x block pixels and the channels (partial blocks dropped)."""
    H, W = jac.shape[:2]
    hb, wb = H // block, W // block
    x = np.asarray(jac, np.float64)[:hb * block, :wb * block].sum(axis=2)
    return x.reshape(hb, block, wb, block, 2).sum(axis=(1, 3)).reshape(-1, 2)


def scale_error(j, fd, fd_se, se):
    """The Jacobian's scale error against a noisy reference, per parameter: (scale, its standard error).

    The regression of J - FD on FD over blocks (rows of (n, 2) arrays), corrected for the reference's own
    noise (fd_se, per block): without it the noise in FD's square would bias the scale towards -1 where
    FD is noisy (regression dilution). ``se``: the combined standard error of J - FD per block. NaN where
    FD's square is no larger than its noise.
    """
    noise = (fd_se ** 2).sum(0)
    ff = (fd ** 2).sum(0) - noise
    ff = np.where(ff > 0, ff, np.nan)  # the reference is all noise: no scale to estimate
    scale = (((j - fd) * fd).sum(0) + noise) / ff
    return scale, np.sqrt((se ** 2 * fd ** 2).sum(0)) / ff


def seed_spread(js) -> np.ndarray:
    """The seed-to-seed spread of Jacobians (seeds, H, W, C, 2), per parameter: the root of the per-element
    variances (unbiased, over the seeds) summed over pixels and channels."""
    js = np.asarray(js, np.float64)
    return np.sqrt(js.var(axis=0, ddof=1).sum(axis=(0, 1, 2)))
