"""The estimate's covariance: cluster sandwich and jackknife of the paired estimating equation, and its Monte Carlo part."""
from __future__ import annotations

import numpy as np

from .level import profile_gain

#: Pixel blocks for the cluster-robust covariance (pixel filters correlate neighbours).
CLUSTER = 8


def _cluster_sums(x: np.ndarray, k: int = CLUSTER) -> np.ndarray:
    """Sum an (H, W, ...) array over k x k pixel blocks (edge blocks partial)."""
    h, w = x.shape[:2]
    hp, wp = -(-h // k) * k, -(-w // k) * k
    pad = np.zeros((hp, wp) + x.shape[2:])
    pad[:h, :w] = x
    return pad.reshape(hp // k, k, wp // k, k, *x.shape[2:]).sum(axis=(1, 3)).reshape(-1, *x.shape[2:])


def covariance(jac: np.ndarray, resid: np.ndarray, weight: np.ndarray, jac2: np.ndarray | None = None) -> np.ndarray:
    """Cluster-robust sandwich covariance of (focus_dist, defocus_angle) from J (H,W,C,2) and r (H,W,C).

    The estimating equation is J_b^T r_a = 0 with a Monte Carlo Jacobian J_b:
    the "meat" sum_c (J_c^T r_c)(J_c^T r_c)^T with that noisy J carries the
    Jacobian's own noise times the residual's; the "bread" must be the
    expected J^T J, which ``jac2`` (an independent Jacobian) gives without the
    upward bias of J^T J (E[J^T J] = J̄^T J̄ + Var J, which would shrink the
    covariance).
    """
    J = jac * weight[..., None]
    r = resid * weight
    if jac2 is None:
        A = np.einsum("hwck,hwcl->kl", J, J)
    else:
        J2 = jac2 * weight[..., None]
        A = np.einsum("hwck,hwcl->kl", J, J2)
        A = 0.5 * (A + A.T)
    g = _cluster_sums(np.einsum("hwck,hwc->hwk", J, r))
    return _sandwich(A, g.T @ g)


#: Jacobian entries beyond CAP times their CAP_QUANTILE quantile (per parameter, over pixels) are clipped
#: in the estimating equation: the edge term's rare heavy samples (a few pixels at 1e3 times the
#: typical derivative) would otherwise rule Newton's matrix and the covariance. The root stays
#: unbiased: any Jacobian independent of the residual it meets gives E g = 0 at the optimum.
CAP, CAP_QUANTILE = 10.0, 0.99


#: The quantile is taken over every CAP_STRIDE-th entry (a sort of all of them costs a noticeable
#: part of a Newton step; a loose threshold needs no more).
CAP_STRIDE = 7


def _cap(jacs) -> np.ndarray:
    """The clipping threshold per parameter of Jacobians ``jacs`` (..., 2): CAP times the CAP_QUANTILE quantile of |jacs|
    (over every CAP_STRIDE-th entry). Also called from the JAX estimating equation, as a host callback."""
    return CAP * np.quantile(np.abs(np.asarray(jacs).reshape(-1, 2)[::CAP_STRIDE]), CAP_QUANTILE, axis=0).astype(np.float64)


def _pair_arrays(jacs, imgs, target, weight, gain=None):
    """(J_a, J_b, r_a, r_b) of a pair evaluation, float64, masked; the Jacobians clipped (see CAP).

    ``gain`` (C,): the fitted exposure (:func:`gains`), applied to renders and Jacobians, whose
    columns are then the profiled residual's (:func:`profile_gain`, about the pair's mean render);
    None: the exposure fixed.
    """
    w = weight[None, ..., None] if gain is None else (weight[..., None] * np.asarray(gain)[:, None])[None]
    J = np.multiply(np.asarray(jacs)[:2], w, dtype=np.float64)
    cap = _cap(J)
    np.clip(J, -cap, cap, out=J)
    r = np.multiply(np.asarray(imgs)[:2], 1.0 if gain is None else np.asarray(gain), dtype=np.float64)
    if gain is not None:
        mean = 0.5 * (r[0] + r[1])
        J = np.stack([profile_gain(j, mean, weight) for j in J])
    r -= target[None]
    r *= weight[None]
    return J[0], J[1], r[0], r[1]


def _pixel_outer(Ja: np.ndarray, Jb: np.ndarray) -> np.ndarray:
    """sum_c Ja[h, w, c, k] Jb[h, w, c, l], (H, W, K, K): K^2 products, faster than np.einsum's generic loop."""
    K = Ja.shape[-1]
    out = np.empty(Ja.shape[:2] + (K, K))
    for k in range(K):
        for m in range(K):
            out[..., k, m] = np.sum(Ja[..., k] * Jb[..., m], axis=-1)
    return out


def covariance_pair(jacs: np.ndarray, imgs: np.ndarray, target: np.ndarray, weight: np.ndarray, step=None,
                    gain=None, jackknife=True):
    """Sandwich covariance for the paired estimating equation J_b^T r_a + J_a^T r_b = 0.

    ``jacs`` (2, H, W, C, 2) and ``imgs`` (2, H, W, C) from two independent
    renders a, b at one lens. The bread J_a^T J_b + J_b^T J_a is the derivative
    of the estimating function and, the two Jacobians being independent, an
    unbiased estimate of 2 J̄^T J̄; the meat sums the estimating function over
    pixel clusters. Jacobian entries are clipped as in the estimating equation
    (see CAP). Returns (cov, gram) with gram = sym(J_a^T J_b), an unbiased J̄^T J̄.
    ``step`` (lens units): the covariance at the evaluated lens plus ``step``;
    each cluster's term g_c is carried there to first order, g_c + A_c step
    (after an accepted Newton step their sum is then ~0). Evaluated off the
    root, the terms also carry the systematic residual J (lens - root), whose
    spread over clusters would inflate the covariance (noticeably at 64x48,
    48 clusters, for a step of a few standard errors).

    The covariance is the cluster jackknife (leave one cluster out, one Newton
    step each: d_c = (A - A_c)^-1 g_c; cov = (G-1)/G sum (d_c - mean)(...)^T).
    The plain sandwich A^-1 (sum g_c g_c^T) A^-1 runs low when a few clusters
    carry much of A (at 64x48 there are 48 clusters, and a tilted plane's near
    end holds most of the blur): the jackknife weighs each cluster's
    contribution by what the others leave, and tends to the sandwich as the
    clusters grow many.
    """
    return covariance_of_pair(*_pair_arrays(jacs, imgs, target, weight, gain=gain), step=step, jackknife=jackknife)


def _pair_halves(Ja, Jb, ra, rb):
    """The paired estimate's pieces: symmetrised J_a^T J_b (2 x 2), and per pixel (H, W, 2) J_b^T r_a and J_a^T r_b."""
    gram = np.einsum("hwck,hwcl->kl", Ja, Jb)
    return 0.5 * (gram + gram.T), np.einsum("hwck,hwc->hwk", Jb, ra), np.einsum("hwck,hwc->hwk", Ja, rb)


def _cluster_terms(Ja, Jb, ra, rb, step=None):
    """Per-cluster terms of the paired estimating function, (g_c, A_c, gram): g_c carried to the evaluated
    lens plus ``step`` (lens units; None: at it) to first order, A_c the cluster's part of
    J_a^T J_b + J_b^T J_a, gram the symmetrised J_a^T J_b over all pixels."""
    gram, ba, ab = _pair_halves(Ja, Jb, ra, rb)
    g = _cluster_sums(ba + ab)
    Ac = _cluster_sums(_pixel_outer(Ja, Jb))
    Ac = Ac + np.swapaxes(Ac, 1, 2)
    if step is not None:
        g = g + Ac @ np.asarray(step, dtype=np.float64)
    return g, Ac, gram


def covariance_of_pair(Ja, Jb, ra, rb, step=None, jackknife=True):
    """:func:`covariance_pair` from the arrays of :func:`_pair_arrays`."""
    g, Ac, gram = _cluster_terms(Ja, Jb, ra, rb, step)
    cov = _sandwich(2.0 * gram, g.T @ g)
    if not jackknife or not np.all(np.isfinite(cov)) or len(g) < 8:
        return cov, gram
    rest = Ac.sum(axis=0)[None] - Ac
    with np.errstate(all="ignore"):
        if np.any(np.linalg.cond(rest) > 1e14):
            return cov, gram
        d = np.linalg.solve(rest, g[..., None])[..., 0]
    d = d - d.mean(axis=0)
    return (len(d) - 1) / len(d) * (d.T @ d), gram


def weighting_gap(flat, weighted, step):
    """The one-step estimate of a pair under one weighting of its pixels minus under another, and its covariance.

    ``flat``, ``weighted``: :func:`_pair_arrays` of the same pair under the
    two weightings; ``step`` (lens units): the reported estimate minus the
    evaluated lens. From the estimate, each weighting's Newton step is
    -A^-1 sum_c g_c; the gap is their difference, whose variance the clusters
    give directly (each cluster's own difference A_f^-1 g_f,c - A_w^-1 g_w,c:
    the two estimates share the noise, and only their gap's spread counts).
    Both weightings are unbiased where the scene's renders match the target,
    so a gap beyond noise is a misfit (a Hausman test): the estimate then
    depends on which pixels it trusts. Returns (gap (2,), its covariance
    (2, 2)); infinite where either matrix is singular.
    """
    (gf, _, gram_f), (gw, _, gram_w) = _cluster_terms(*flat, step), _cluster_terms(*weighted, step)
    Af, Aw = 2.0 * gram_f, 2.0 * gram_w
    with np.errstate(all="ignore"):
        if np.linalg.cond(Af) > 1e14 or np.linalg.cond(Aw) > 1e14:
            return np.full(2, np.inf), np.full((2, 2), np.inf)
        d = -np.linalg.solve(Af, gf.T).T + np.linalg.solve(Aw, gw.T).T
    gap = d.sum(axis=0)
    d = d - d.mean(axis=0)
    return gap, len(d) / max(len(d) - 1, 1) * (d.T @ d)


def cluster_count(shape) -> int:
    """How many CLUSTER x CLUSTER pixel blocks (edge blocks partial) an image of ``shape`` (H, W, ...) has."""
    return -(-shape[0] // CLUSTER) * -(-shape[1] // CLUSTER)


def t_threshold(z: float, dof: float) -> float:
    """The Student-t quantile with ``dof`` degrees of freedom at the tail probability a normal has beyond ``z``.

    A statistic over its cluster-estimated standard error has about G - 1 degrees of freedom for G clusters
    (12 at 32x24): against ``z`` itself its false alarms grow (4.4x at 3 standard errors and 12 clusters).
    The Cornish-Fisher expansion to 1/dof^4: 4.528 against the exact 4.530 at 7 degrees of freedom and
    z = 3, 3.8497 against 3.8499 at 11, equal to 4 digits from 20 on.
    """
    v = float(dof)
    return float(z + (z ** 3 + z) / (4 * v) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * v ** 2)
                 + (3 * z ** 7 + 19 * z ** 5 + 17 * z ** 3 - 15 * z) / (384 * v ** 3)
                 + (79 * z ** 9 + 776 * z ** 7 + 1482 * z ** 5 - 1920 * z ** 3 - 945 * z) / (92160 * v ** 4))


def monte_carlo_covariance(Ja, Jb, ra, rb):
    """The Monte Carlo part of the paired estimate's covariance (for stopping tests), from :func:`_pair_arrays`.

    Per pixel cluster, h_c = sum (J_b^T r_a - J_a^T r_b): the systematic term J̄^T r̄,
    common to both halves of the estimating function, cancels in the difference, while
    its noise (the renders', and the Jacobians' times the residual) has about the
    variance of the sum's. Returns A^-1 (sum_c h_c h_c^T) A^-1, A = J_a^T J_b + J_b^T J_a.
    Far from the root the sandwich's cluster terms g_c carry the misfit, whose spread
    over clusters made a long Newton step look shorter than half a standard error: a
    path-traced scene's refinement stopped after one evaluation, 65% off on the angle.
    """
    gram, ba, ab = _pair_halves(Ja, Jb, ra, rb)
    h = _cluster_sums(ba - ab)
    return _sandwich(2.0 * gram, h.T @ h)


def _sandwich(A, B):
    with np.errstate(all="ignore"):
        try:
            Ai = np.linalg.inv(A)
            if not np.all(np.isfinite(Ai)) or np.linalg.cond(A) > 1e14:
                raise np.linalg.LinAlgError
        except np.linalg.LinAlgError:
            return np.full(A.shape, np.inf)
    return Ai @ B @ Ai


def pair_variance(ra, rb, qa=None, qb=None) -> float:
    """Monte Carlo variance of sum(r_a r_b) over pixels (or of sum(r_a r_b - q_a q_b): two lenses, one pair of seeds).

    Per pixel e = (r_a^2 - r_b^2) / 2 (minus the same of q), summed over the
    last axis (channels): with r = m + noise, E e^2 = m^2 (s_a^2 + s_b^2) +
    s_a^2 s_b^2 (for Gaussian noise), the variance of r_a r_b: its linear
    and its product terms at once. Pixels are independent (a box pixel filter,
    or the importance-sampled filters).
    """
    e = 0.5 * (ra * ra - rb * rb)
    if qa is not None:
        e = e - 0.5 * (qa * qa - qb * qb)
    e = e.sum(axis=-1)
    return float(np.sum(e * e))
