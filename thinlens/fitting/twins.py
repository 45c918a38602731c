"""Twins: other lenses that blur every depth the camera sees (almost) alike.

A thin lens blurs a point at depth z into a disk of angular radius
``tan(angle/2) * |1 - focus_dist / z|``: over the scene's depths, a V in
inverse depth with its apex at 1 / focus_dist. One depth constrains only the
V's height there. Two depths (a box before a wall) admit two Vs through the
same two heights, one with the focus between the depths and one outside them;
their images differ only where one depth meets the other (occlusion edges) and
within each object's own depth range. The global stage, which scores windows
at a few samples, can rank the wrong one first; :func:`twins` names the other
so that the refinement can compare the two at full resolution.

The twin of a lens is found on the scene's blur profile alone (no rendering):
for each focus on a fine scan, the aperture whose profile is nearest in the
least-squares sense over the visible depths; its misfit is the RMS of the
difference over the RMS of the lens' own profile. A local minimum of that
misfit is a twin when it is within ``max_misfit`` and, between it and the lens,
the misfit rises by ``max_misfit`` or more (a basin of its own). On the
examples and the fit suite the one real twin (box_wall's, across the box) has
a misfit of 0.05, and every other local minimum 0.39 or more, but for a single
plane's (0 everywhere, no ridge) (docs/fit.md, "Twins").
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Twin:
    """A lens whose blur profile is within ``misfit`` (relative RMS) of another's."""

    focus_dist: float      # world units
    defocus_angle: float   # degrees
    misfit: float


def blur_profile(depths, focus_dist: float, defocus_angle: float) -> np.ndarray:
    """Angular blur radius tan(angle/2) |1 - focus_dist / z| at each depth."""
    z = np.asarray(depths, dtype=np.float64)
    return math.tan(math.radians(defocus_angle) / 2) * np.abs(1.0 - focus_dist / z)


def _depth_bins(z, bins: int = 512):
    """The depths as (depth, weight) of ``bins`` cells linear in inverse depth: each cell's mean inverse depth
    and its count (empty cells dropped). Two clusters of depths stay two points exactly."""
    u = 1.0 / z
    count, edges = np.histogram(u, bins=bins)
    total, _ = np.histogram(u, bins=edges, weights=u)
    keep = count > 0
    return count[keep] / total[keep], count[keep].astype(np.float64)


def misfit_scan(depths, focus_dist: float, defocus_angle: float, n: int = 4000):
    """(focus, aperture, misfit) along a scan of ``n`` foci: per focus the least-squares aperture (degrees)
    and its relative RMS profile misfit over the depths (binned in inverse depth, :func:`_depth_bins`).
    Focus from 0.3x the nearest to 30x the farthest depth (2nd and 98th percentiles), linear in inverse
    focus. None when the depths or the lens give no profile."""
    z = np.asarray(depths, dtype=np.float64)
    z = z[np.isfinite(z) & (z > 0)]
    if len(z) < 2 or not (focus_dist > 0 and 0 < defocus_angle < 180):
        return None
    zb, w = _depth_bins(z)
    beta = blur_profile(zb, focus_dist, defocus_angle)
    bb = float(np.sum(w * beta * beta))
    if bb <= 0:
        return None
    z_lo, z_hi = np.percentile(z, 2), np.percentile(z, 98)
    q = np.linspace(1 / (30 * z_hi), 1 / (0.3 * z_lo), n)           # inverse focus
    a = np.abs(1.0 - 1.0 / (q[:, None] * zb[None, :]))             # (n, bins): the V of unit aperture
    ab, aa = a @ (w * beta), np.maximum((a * a) @ w, 1e-300)
    tan = ab / aa                                                   # least-squares aperture per focus
    misfit = np.sqrt(np.clip(1.0 - ab * ab / (aa * bb), 0.0, None))  # min_t |t a - beta|_w / |beta|_w
    return 1 / q, np.degrees(2 * np.arctan(tan)), misfit


def local_minima(misfit) -> np.ndarray:
    """Indices of the scan's interior local minima."""
    i = np.arange(1, len(misfit) - 1)
    return i[(misfit[i] < misfit[i - 1]) & (misfit[i] <= misfit[i + 1])]


def twins(depths, focus_dist: float, defocus_angle: float, *, max_misfit: float = 0.2, most: int = 2,
          n: int = 4000) -> list[Twin]:
    """Lenses other than (focus_dist, defocus_angle) with a blur profile within ``max_misfit`` of its own.

    ``depths``: camera-axis depths of what the camera sees (e.g.
    :func:`thinlens.fitting.scene_depths`); the scan: :func:`misfit_scan`.
    Best first, at most ``most``.
    """
    scan = misfit_scan(depths, focus_dist, defocus_angle, n)
    if scan is None:
        return []
    foci, angles, misfit = scan
    i0 = int(np.argmin(np.abs(1 / foci - 1 / focus_dist)))
    # A twin is a basin of its own: between it and the lens the misfit rises by max_misfit or more. (With one
    # depth every focus fits exactly, and the rounding's minima are no twins.)
    ridge = lambda i: float(np.max(misfit[min(i, i0):max(i, i0) + 1]))  # noqa: E731
    found = [Twin(float(foci[i]), float(angles[i]), float(misfit[i])) for i in local_minima(misfit)
             if misfit[i] <= max_misfit and angles[i] > 0 and ridge(i) - misfit[i] >= max_misfit]
    return sorted(found, key=lambda t: t.misfit)[:most]
