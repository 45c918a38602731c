"""What the image does not say: the blur score test (another pixel filter) and identifiability warnings."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .scene import _max_blur_px
from .uncertainty import _cluster_sums, _pair_halves, covariance_of_pair


def laplacian(img: np.ndarray) -> np.ndarray:
    """5-point Laplacian of (H, W, C) per channel, edges replicated."""
    p = np.pad(img, ((1, 1), (1, 1), (0, 0)), mode="edge")
    return p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:] - 4.0 * img


def spectral_laplacian(img: np.ndarray) -> np.ndarray:
    """Laplacian of (H, W, C) per channel by the FFT of its mirror extension: -(kx^2 + ky^2) per frequency.

    Exact for an image band-limited below the pixel grid's Nyquist frequency;
    the 5-point stencil's symbol, 2 cos k - 2 per axis, falls short of -k^2 as k
    grows (-4 against -pi^2 at Nyquist). A Blackman-Harris render's derivative in
    s, by finite differences of renders at two filter widths, was 1.40x the
    5-point Laplacian's projection and 1.07x this one's (Cycles' test scene;
    1.21x and 0.96x on the box-before-wall scene).
    """
    h, w = img.shape[:2]
    m = np.concatenate([img, img[::-1]], axis=0)
    m = np.concatenate([m, m[:, ::-1]], axis=1)
    ky, kx = (2 * np.pi * np.fft.rfftfreq(2 * w), 2 * np.pi * np.fft.fftfreq(2 * h))[::-1]
    sym = -(ky[:, None] ** 2 + kx[None, :] ** 2)
    out = np.fft.irfft2(np.fft.rfft2(m, axes=(0, 1)) * sym[..., None], s=m.shape[:2], axes=(0, 1))
    return out[:h, :w]


def _blur_directions(Ia, Ib, weight, spectral=False):
    """The renders' derivatives in a Gaussian blur's variance s (px^2) added to their pixel filter: Laplacian(I) / 2
    (the 5-point stencil, or with ``spectral`` :func:`spectral_laplacian`)."""
    lap = spectral_laplacian if spectral else laplacian
    return 0.5 * lap(Ia) * weight, 0.5 * lap(Ib) * weight


def blur_misfit(Ja, Jb, ra, rb, Ia, Ib, weight):
    """Score test for a blur the lens does not explain (another pixel filter, a soft photo): (z, sigma2_px).

    The arrays of a pair evaluation (:func:`_pair_arrays`: masked, exposure
    applied; ``Ia``, ``Ib`` the renders with the exposure applied). A Gaussian
    blur of variance s (pixels^2) added to the render changes it by
    ``D = Laplacian(I) / 2`` per unit of s (the heat equation). The score is
    the pair's ``sum r_a D_b + r_b D_a`` (each residual meets the other
    render's Laplacian: no noise correlation), with D first regressed on the
    lens Jacobians (the lens is refitted to first order, and the residual's
    systematic part at an evaluated lens off the estimate cancels); its
    standard error from the 8x8-pixel cluster sums. Returns the z-score and
    the one-step estimate of s: negative z, positive s: the target is blurrier
    than the renders by a blur the same at every depth; positive z: sharper.
    """
    return _score_test(Ja, Jb, ra, rb, *_blur_directions(Ia, Ib, weight))


def _score_test(Ja, Jb, ra, rb, Da, Db):
    """Score test of the direction D (one image per render of the pair) beside the fitted parameters' Jacobians
    J (..., K): D regressed on J first; the z-score from the 8x8-pixel cluster sums, and the one-step estimate."""
    K = Ja.shape[-1]
    ja, jb = Ja.reshape(-1, K), Jb.reshape(-1, K)  # matrix products: BLAS, not einsum's generic loop
    A = ja.T @ jb
    A = A + A.T
    b = ja.T @ Db.ravel() + jb.T @ Da.ravel()
    with np.errstate(all="ignore"):
        beta = np.linalg.lstsq(A, b, rcond=1e-10)[0]
    Da = Da - Ja @ beta
    Db = Db - Jb @ beta
    terms = _cluster_sums((ra * Db + rb * Da).sum(axis=-1))
    score, var = float(terms.sum()), float(np.sum(terms ** 2))
    info = 2.0 * float(np.vdot(Da, Db))
    z = score / math.sqrt(var) if var > 0 else 0.0
    return z, (-score / info if info > 0 else math.nan)


def fourth_difference(img: np.ndarray) -> np.ndarray:
    """d^4/dx^4 + d^4/dy^4 of (H, W, C) per channel (the 5-point stencil 1 -4 6 -4 1 each way), edges replicated."""
    p = np.pad(img, ((2, 2), (2, 2), (0, 0)), mode="edge")
    c = (1.0, -4.0, 6.0, -4.0, 1.0)
    h, w = img.shape[:2]
    return (sum(k * p[i:i + h, 2:-2] for i, k in enumerate(c)) + sum(k * p[2:-2, i:i + w] for i, k in enumerate(c)))


def shape_misfit(J3a, J3b, ra, rb, Ia, Ib, weight) -> float:
    """Score test (z) of a filter shape the blurred box does not have, beside the lens and its blur s.

    A filter's 4th cumulant k4 changes a filtered image by (k4 / 24)(d^4/dx^4 +
    d^4/dy^4) I per axis (to first order). The blurred box's k4 is -1/120
    whatever s; Mitchell's is -0.137 (its negative lobes), Blackman-Harris
    1.5 px's -0.007. The arrays are :func:`blur_columns`'s; positive z: the
    target's kernel has the lower 4th cumulant (a sharpening lobe: Mitchell's
    target on the box-before-wall scene gave +11, Blackman-Harris's +0.1).
    """
    Fa, Fb = (fourth_difference(I) * (weight / 24.0) for I in (Ia, Ib))
    return _score_test(J3a, J3b, ra, rb, Fa, Fb)[0]


@dataclass(frozen=True)
class BlurStep:
    """The target's extra blur as a third parameter beside the lens, from one pair evaluation.

    ``step`` (3,): the joint Newton step in (focus_dist, defocus_angle, s)
    from the estimate, s (px^2) the variance of a Gaussian blur added to the
    rendered pixel filter; ``stderr``: the standard error of s;
    ``covariance``: 3x3 of the three at the joint estimate (the estimate
    plus ``step``), so that its 2x2 block carries the lens' uncertainty with
    s not known (profiled out); ``gram``: 3x3 sym(J_a^T J_b);
    ``separable``: the part of the blur direction's information left once the
    lens directions are regressed out (1: unrelated, 0: a single
    fronto-parallel depth, where a filter blur and defocus are the same image
    change).
    """

    step: np.ndarray
    stderr: float
    covariance: np.ndarray
    gram: np.ndarray
    separable: float


def blur_columns(Ja, Jb, Ia, Ib, weight):
    """The lens Jacobians of a pair (:func:`_pair_arrays`) with the column D = Laplacian(I) / 2 each (the spectral
    Laplacian), (H, W, C, 3).

    The paired estimating equation over them gets a third row, sum r_a D_b + r_b D_a:
    each residual still meets the other render's derivatives, so the root in (lens, s) stays unbiased.
    """
    Da, Db = _blur_directions(Ia, Ib, weight, spectral=True)  # the step's size needs the accurate derivative
    return np.concatenate([Ja, Da[..., None]], axis=-1), np.concatenate([Jb, Db[..., None]], axis=-1)


def blur_step(J3a, J3b, ra, rb, step=None, jackknife=True) -> BlurStep:
    """:class:`BlurStep` from the arrays of :func:`blur_columns` and the residuals; ``step`` (2,): the lens
    estimate minus the evaluated lens, as for :func:`covariance_of_pair`.

    The step is Newton's, -A^-1 g with A = J_a^T J_b + J_b^T J_a over the three
    columns and g the estimating function carried to the estimate to first
    order; the covariance is the same cluster jackknife as the lens-only one.
    """
    gram, ba, ab = _pair_halves(J3a, J3b, ra, rb)
    g, A = (ba + ab).sum(axis=(0, 1)), 2.0 * gram
    at = np.zeros(3) if step is None else np.append(np.asarray(step, dtype=np.float64), 0.0)
    with np.errstate(all="ignore"):
        d = -np.linalg.lstsq(A, g + A @ at, rcond=1e-12)[0]
        # the lens block's pseudo-inverse without its non-positive and tiny eigenvalues: the pair's noise
        # makes the weak one of a single depth negative, which would give a part that is not there
        lam, vec = np.linalg.eigh(A[:2, :2])
        keep = lam > 1e-6 * max(float(lam.max()), 1e-300)
        pinv = (vec * np.where(keep, 1.0 / np.where(keep, lam, 1.0), 0.0)) @ vec.T
        schur = A[2, 2] - A[2, :2] @ pinv @ A[:2, 2]
    # at the joint estimate: the cluster terms carried by the whole step (off the root they carry its misfit)
    cov, gram = covariance_of_pair(J3a, J3b, ra, rb, step=at + d, jackknife=jackknife)
    separable = float(schur / A[2, 2]) if A[2, 2] > 0 else 0.0
    se = math.sqrt(cov[2, 2]) if np.isfinite(cov[2, 2]) and cov[2, 2] >= 0 else math.inf
    return BlurStep(step=d, stderr=se, covariance=cov, gram=gram, separable=max(0.0, separable))


def _blur_warning(run, level, warnings, limit):
    """:func:`blur_misfit` of the last pair evaluation, with a warning beyond ``limit`` standard errors. Returns z."""
    imgs = run.pair_images(level)
    z, s2 = blur_misfit(*run._pair(level), imgs[0], imgs[1], level.weight)
    if abs(z) <= limit:
        return z
    size = f"; about a Gaussian of {math.sqrt(s2):.2g} px" if z < 0 and s2 > 0 else ""
    which = (f"blurrier than renders of the scene by a blur that is the same at every depth{size}: another "
             "renderer's pixel filter, or a soft photo?" if z < 0 else
             "sharper than renders of the scene where defocus cannot explain it: is the scene's pixel filter wider "
             "than the target's?")
    warnings.append(f"blur: the target is {which} (score test {abs(z):.0f} standard errors); focus_dist and "
                    "defocus_angle take it for defocus and are biased: give the scene's film the target's rfilter")
    return z


def _identifiability(scene, lens, se, cov, gram, depths, warnings):
    """Warnings for what the image does not determine; ``gram`` = J^T J (two independent Jacobians)."""
    f, a = lens
    blur = _max_blur_px(scene, lens, depths)
    if blur < 0.5:
        warnings.append(f"focus_dist: not identifiable: the estimated blur is at most {blur:.2g} px over the "
                        "visible depths (a near-pinhole image); defocus_angle is only bounded above")
    names = (("focus_dist", f, se[0]), ("defocus_angle", a, se[1]))
    weak = [n for n, v, e in names if not (e < 0.1 * abs(v))]
    for n, v, e in names:
        if n in weak:
            warnings.append(f"{n}: poorly determined by this image (stderr {e:.3g} is "
                            f"{'inf' if not math.isfinite(e) else f'{100 * e / abs(v):.0f}%'} of the estimate)")
    if not weak:
        return
    # How parallel the two derivative images are: |cos| near 1 means the image only fixes one combination
    # (from the covariance when it is finite, else from J^T J itself).
    if np.all(np.isfinite(cov)) and se[0] > 0 and se[1] > 0:
        corr = -cov[0, 1] / (se[0] * se[1])
    else:
        d = math.sqrt(abs(gram[0, 0] * gram[1, 1]))
        corr = gram[0, 1] / d if d > 0 and math.isfinite(d) else 1.0
    if abs(corr) > 0.98 or not np.all(np.isfinite(cov)):
        warnings.append(f"focus_dist and defocus_angle: derivative images {abs(corr):.3f} parallel: only the "
                        "combination tan(defocus_angle/2)*|1 - focus_dist/z| (the blur at the visible depths) "
                        "is determined")
