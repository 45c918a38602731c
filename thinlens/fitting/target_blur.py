"""The target's unknown pixel filter as a nuisance: a Gaussian blur of the box pixel, fitted beside the lens.

Another renderer's image (Blender Cycles' Blackman-Harris, pbrt's Gaussian,
a photo) is its scene seen through a pixel filter wider than the box
pixel the scene's film renders. Taken for defocus, that blur biases the lens
by many standard errors. With ``fit(..., target_filter="estimate")`` the
target's filter is modelled as the box pixel blurred by a Gaussian of
variance s (px^2; the ``blurred-box:sqrt(s)`` filter of
:mod:`thinlens.filters`, whose variance is 1/12 + s), s >= 0, and s is a
third parameter:

- the renders' derivative in s is D = Laplacian(I) / 2 (the heat equation),
  so the paired estimating equation gets a third row and the final pair
  gives a joint Newton step in (lens, s) (:func:`blur_step`);
- the lens is refitted with the scene rendering ``blurred-box:sqrt(s)``
  (from the previous estimate: a local start), s moved by the step, until
  the step is within ``FitConfig.blur_settle`` of its standard error, or
  moves the lens by less than that many of the lens' stderrs; first with no
  precision goal, then once more (or more) with it;
- s leaves 0 only where the box fit's step is beyond ``blur_evidence``
  standard errors, so that a box target keeps the box fit;
- pixels within :data:`BORDER_PX` of the image's border are left out, and
  every pixel weighs alike (no noise weights: the target is another
  renderer's, and weights amplify its departures from the renders);
- the lens covariance is the 2x2 block of the 3x3 one: it carries the
  uncertainty of s. Defocus blur varies with depth and a filter's does not,
  so they separate where the scene has depth; on a single fronto-parallel
  plane they cannot be told apart, the lens covariance says so, and a
  warning names it.

The Gaussian family matches a filter's second moment; kernels of another
shape (Mitchell's negative lobes, Blackman-Harris' flat top) leave a
higher-order residue, measured in ``docs/results.md``.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..camera import with_target_filter
from ..filters import parse
from .config import FitConfig
from .result import FitResult
from .verdict import is_precision_warning, precision_met, precision_warning

#: ``target_filter`` value of :func:`thinlens.fit` for an unknown filter, estimated as a nuisance.
ESTIMATE = "estimate"

#: Pixels this close to the image's border are left out: there renderers differ in how a filter wider than
#: the pixel meets the border (Mitsuba's splatting film renormalises the kernel's part inside the image;
#: importance sampling, Cycles' and dr_thinlens's, sees past it). On the tilted plane (128x96), Mitsuba's
#: Gaussian target with the border kept put s at 0.30 +- 0.014 px^2 (truth 0.165) and focus_dist +9.1%
#: (8.8 stderr); without it, 0.169 +- 0.005 and +0.18%. 3 px: the radius of Lanczos-3.
BORDER_PX = 3

#: Under this part of the blur direction's information left by the lens directions, the filter's blur
#: and defocus are (nearly) the same image change: a single depth.
SEPARABLE_MIN = 0.02


def check_target_filter(spec):
    """``spec`` as :func:`thinlens.fit`'s ``target_filter`` takes it -- None, :data:`ESTIMATE` or a
    :mod:`thinlens.filters` spec -- or ValueError naming it (for callers that check before any work)."""
    if spec is not None and spec != ESTIMATE:
        parse(spec)
    return spec


def blurred_box(s: float) -> str:
    """The filter spec of the box pixel blurred by a Gaussian of variance ``s`` px^2 ("box" for s = 0)."""
    return "box" if s <= 0 else f"blurred-box:{math.sqrt(s):.6g}"


def estimate_target_filter(fit_one, scene, target, init, config: FitConfig, kw: dict) -> FitResult:
    """Fit the lens and the target's extra blur s (see the module); ``fit_one`` is the pipeline's one-filter fit."""
    with_target_filter(scene, "box")  # the scene's film must be a box: refused here, before any rendering
    kw = dict(kw, mask=_inner(target, kw.get("mask")))
    # every pixel alike: the target is another renderer's, whose departures from the renders noise weights
    # amplify (Cycles' image fitted with its filter given, weighted: +0.12% / -0.30%, z 2.0 / -1.8; flat +0.07% / -0.11%)
    config = dataclasses.replace(config, noise_weights=False)
    coarse = dataclasses.replace(config, precision=None)
    s, lens, fine, fits, settled, prev = 0.0, init, False, [], False, None
    for _ in range(config.blur_fits):
        spec = blurred_box(s)
        one = scene if s == 0 else with_target_filter(scene, spec)
        result, step = fit_one(one, target, lens, config if fine else coarse, blur=True, **kw)
        fits.append((s, spec, result, step))
        if result.status == "failed" or step is None:
            break
        lens = (result.focus_dist, result.defocus_angle)
        new = _next_blur(s, step, prev, config)
        if _settled(s, new, step, result, config):
            if fine:
                settled = True
                break
            fine, prev = True, None  # once more at the precision goal: other spp, other noise
        else:
            prev = (s, float(step.step[2]))
        s = new
    return _combine(fits, settled, config)


def _inner(target, mask):
    """``mask`` (None: all pixels) without the pixels within :data:`BORDER_PX` of the image's border."""
    h, w = np.shape(target)[:2]
    if h <= 4 * BORDER_PX or w <= 4 * BORDER_PX:
        raise ValueError(f"target_filter='estimate': the image ({w}x{h}) is too small to leave out a "
                         f"{BORDER_PX}-px border")
    inner = np.zeros((h, w), dtype=bool)
    inner[BORDER_PX:h - BORDER_PX, BORDER_PX:w - BORDER_PX] = True
    if mask is None:
        return inner
    return mask if np.shape(mask) != (h, w) else inner & np.asarray(mask, dtype=bool)  # a bad mask: the checks say so


def _settled(s, new, step, result, config) -> bool:
    """Whether s need not move: its change is within ``blur_settle`` of its stderr, or the joint step moves
    the lens by less than that many of the lens' (profiled) stderrs -- then s's remaining uncertainty is
    in the lens covariance already, and the result carries the step to first order."""
    if abs(new - s) <= config.blur_settle * step.stderr:
        return True
    se = (result.focus_dist_stderr, result.defocus_angle_stderr)
    return all(abs(float(d)) <= config.blur_settle * e for d, e in zip(step.step[:2], se))


def _next_blur(s, step, prev, config) -> float:
    """The next s: Newton's step, or the secant through the previous fit's (s, step) at the same spp.

    Newton's step in s falls short where the blur smooths the image (the
    derivative Laplacian(I) / 2 shrinks as s grows): successive steps
    shrink by a near-constant ratio, and the secant takes the limit at once.
    Under common random numbers (each fit of a round draws the same samples)
    the step is a smooth function of s, which the secant needs.
    """
    ds = float(step.step[2])
    if s == 0 and not ds > config.blur_evidence * step.stderr:
        return 0.0  # no evidence of a filter wider than the box
    new = s + ds
    if prev is not None and s != prev[0]:
        slope = (ds - prev[1]) / (s - prev[0])  # d step / d s: -1 for an exact Newton step
        if -10.0 < slope < -0.1:
            new = s - ds / slope
    return max(new, 0.0)


def _combine(fits, settled, config) -> FitResult:
    """The last fit's result carried by its joint step in (lens, s), the estimated filter, the book-keeping of
    all fits and the warnings."""
    s, spec, result, step = fits[-1]
    out = dataclasses.replace(result, warnings=list(result.warnings), stages=[], history=[])
    renders, seconds = 0, 0.0
    for k, (_, spec_k, r, _) in enumerate(fits):
        out.stages += [dict(st, fit=k, target_filter=spec_k) for st in r.stages]
        out.history += [dict(e, fit=k, target_filter=spec_k, renders=e["renders"] + renders,
                             wall_time=e["wall_time"] + seconds) for e in r.history]
        renders, seconds = renders + r.renders, seconds + r.wall_time_s
    out.renders, out.wall_time_s, out.target_filter = renders, seconds, spec
    if step is None:
        out.warnings.append("target_filter: not estimated (the final stage gave no pair of renders)")
        return out
    d = step.step
    if s > 0 and s + d[2] < 0:  # s >= 0: the step stops at the box
        d = d * (s / -d[2])
    f, a = result.focus_dist + float(d[0]), result.defocus_angle + float(d[1])
    # at the box with a positive step under the evidence the box fit stands; a step off the lens' range is not taken
    if (s > 0 or d[2] <= 0) and f > 0 and 0 < a < 180:
        out.focus_dist, out.defocus_angle = f, a
        # the goal holds for the stderrs relative to the lens reported: the step can tip a fit that met it narrowly
        lens, se = (f, a), (out.focus_dist_stderr, out.defocus_angle_stderr)
        out.precision_met = precision_met(lens, se, config.precision)
        if out.precision_met != result.precision_met:  # the last fit's precision warning, if any, no longer holds
            out.warnings = [w for w in out.warnings if not is_precision_warning(w)]
            if not out.precision_met and out.status == "converged":
                out.warnings.append(precision_warning(lens, se, config.precision, out.spp))
    est = s + float(d[2])
    out.target_blur, out.target_blur_stderr = est, float(step.stderr)
    out.message += (f"; the target's pixel filter estimated over {len(fits)} fits: the box blurred by a "
                    f"Gaussian of variance {est:.3g} ± {step.stderr:.2g} px^2 (rendered: {spec})")
    z = result.filter_shape_z
    if z is not None and abs(z) > config.blur_z:
        lobes = "; negative lobes, as Mitchell's?" if z > 0 else ""
        out.warnings.append(f"target_filter: the target's kernel is not a blurred box (score test of its 4th "
                            f"cumulant: {z:+.0f} standard errors{lobes}); the lens is biased by the difference: "
                            "give target_filter")
    if step.separable < SEPARABLE_MIN or not math.isfinite(step.stderr):
        out.warnings.append(f"target_filter: the target's filter blur and defocus are the same image change here "
                            f"({100 * step.separable:.1f}% of the blur direction is not a lens direction: a single "
                            "depth?); the lens is not determined without the filter: give target_filter")
    elif not settled and result.status != "failed":
        out.warnings.append(f"target_filter: the filter's blur did not settle within {len(fits)} fits (last step "
                            f"{d[2]:.3g} px^2, stderr {step.stderr:.2g})")
    return out
