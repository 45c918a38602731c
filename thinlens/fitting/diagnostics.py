"""What the image does not say: the blur score test (another pixel filter) and identifiability warnings."""
from __future__ import annotations

import math

import numpy as np

from .scene import _max_blur_px
from .uncertainty import _cluster_sums


def laplacian(img: np.ndarray) -> np.ndarray:
    """5-point Laplacian of (H, W, C) per channel, edges replicated."""
    p = np.pad(img, ((1, 1), (1, 1), (0, 0)), mode="edge")
    return p[:-2, 1:-1] + p[2:, 1:-1] + p[1:-1, :-2] + p[1:-1, 2:] - 4.0 * img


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
    Da, Db = 0.5 * laplacian(Ia) * weight, 0.5 * laplacian(Ib) * weight
    ja, jb = Ja.reshape(-1, 2), Jb.reshape(-1, 2)  # matrix products: BLAS, not einsum's generic loop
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


def _blur_warning(run, level, gain, warnings, limit):
    """:func:`blur_misfit` of the last pair evaluation, with a warning beyond ``limit`` standard errors. Returns z."""
    imgs = np.asarray(run.last[2], dtype=np.float64) * gain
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
