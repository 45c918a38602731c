"""Recovering focus_dist and defocus_angle from a target image.

The data's way through :func:`fit`:

1. **Checks.** The target must match the film (H, W); NaN/Inf pixels are
   masked with a warning; a constant target is refused.
2. **What the scene needs.** :func:`choose_integrator` renders with the
   scene's own integrator unless a cheaper one gives the same image for this
   scene (checked by rendering). Only the two lens parameters carry
   derivatives.
3. **Parameterisation.** The solvers work on ``s = z_ref / focus_dist``
   (scaled inverse focus: blur is affine in it at a fixed depth) and
   ``v = log tan(defocus_angle / 2)``; every (s > 0, v) is a valid lens, so
   the bounds focus_dist > 0 and 0 < defocus_angle < 180 hold by
   construction. Results are reported in world units and degrees.
4. **Global stage** (no ``init``; :mod:`thinlens.search`): a grid of lenses
   scored on full-resolution windows of the target where it has structure,
   by the noise-corrected loss of two independent renders (whose
   expectation has no variance term: the render's noise cannot prefer the
   smallest blur); lenses within noise of the best beyond its neighbours are
   raced at more samples; a local zoom around each start.
5. **Unbiased refinement** at full resolution: Newton's method
   (``optimistix.Newton``) on the estimating equation of two independent
   renders (below), first at spp/4 for every start (one whose Newton model
   cannot reach the best loss so far is dropped at its first evaluation; of
   the rest the better by the noise-corrected loss is kept, with a warning
   when the runner-up is within noise), ending at its first step shorter
   than ``FitConfig.refine_step`` Monte Carlo standard errors
   (:func:`monte_carlo_covariance`).
6. **Final stage** at the fit's spp with fresh seeds, ending at its first
   Newton step shorter than ``FitConfig.one_step`` standard errors (the
   point that step reaches is the result: the root, to a fraction of its
   standard error); then at
   more spp while the stderrs miss ``precision`` (their Monte Carlo part
   falls as 1/spp, the target's own does not), up to ``max_spp``; those
   rounds weighted by 1/sigma while that pays (``FitConfig.noise_weights``
   "auto"; :mod:`.weights`: sigma^2 each pixel's local variance from the
   first round's pair; generalised least squares, so that the noisiest
   pixels of a path-traced image no longer set the stderr). The
   estimate must fit better than the no-blur image by ``corner_z`` standard
   errors, or the status is ``undetermined``: the no-blur corner is a
   stationary point where Newton "converges" whatever the data say.
7. **Exposure.** With ``exposure="fit"`` (the default) every comparison of
   render and target first scales the render by one gain per channel
   (:func:`gains`: the ratio of sums for one render, least squares with a
   cross product for a pair), so that a target of another exposure than
   Mitsuba's (another renderer, a photo) is not read as a different blur.
   The lens directions are nearly orthogonal to the gain (defocus moves
   light, it does not add or remove it), so this costs little precision.
   With ``target_filter="estimate"`` the target's pixel filter, a Gaussian
   blur of the box pixel, is fitted too (:mod:`.target_blur`).
8. **Uncertainty.** The cluster jackknife (8x8-pixel clusters, for pixel
   filters that correlate neighbours; see :func:`covariance_pair`) of the
   last evaluation's estimating equation, from its two Jacobians and
   residuals; it includes the target's and the render's noise. Directions
   that the image does not determine get warnings naming the parameter and a
   large (possibly infinite) stderr.

Every solver step is compiled once per image shape (what is rendered, the
seeds and spp are array arguments, see ``thinlens.bridge``): the stages of a
fit and later fits in the same process reuse the compiled steps.

Monte Carlo noise and bias. A render with few samples has variance that
grows with the aperture, so the plain L2 loss ``E|I - T|^2 = |E I - T|^2 +
Var I`` prefers less blur. The fix here:

- least squares (Levenberg–Marquardt, Gauss–Newton): the refinement solves
  g(z) = J_b^T r_a + J_a^T r_b = 0 with r_a = I_a - T, r_b = I_b - T two
  independent renders (spp/8 each in the refinement, spp each in the final
  stage) and J_a, J_b their Jacobians: each residual
  meets only the other's Jacobian, so E g = 2 J̄^T (E I - T), zero at the
  noise-free optimum. Newton's step uses A = J_a^T J_b + J_b^T J_a, an
  unbiased estimate of 2 J̄^T J̄ (J_a^T J_a would add the Jacobian's noise
  variance and shorten every step);
- scalar minimisers (BFGS, Nelder–Mead): the loss mean((I_a - T)(I_b - T))
  with two independent half-spp renders, whose expectation is |E I - T|^2
  with no variance term.

``scripts/experiments/noise_bias.py`` measures both, before and after.

The modules, in the data's order: ``checks`` (input) -> ``scene`` (depths,
integrator) -> ``coords`` -> ``level`` (target, mask, exposure) -> ``search``
(global stage) -> ``objectives`` and ``solve`` (optimistix, compiled once per
shape; ``stopping``: when a stage has settled) -> ``ranking`` ->
``weights`` (the final stage's noise weights) -> ``uncertainty`` -> ``diagnostics`` -> ``result``; ``stages`` holds the
steps and ``pipeline`` the function :func:`fit` that runs them; ``run`` the
book-keeping they share, ``config`` the settings; ``target_blur`` the loop
of fits with ``target_filter="estimate"`` (the target's unknown filter as a
third parameter).
"""
from .config import EXPOSURES, SOLVERS, FitConfig
from .coords import Coords
from .diagnostics import blur_misfit
from .level import Level, gains
from .pipeline import fit
from .result import PARAMS, STATUSES, FitResult
from .scene import choose_integrator, scene_depths
from .search import SearchConfig
from .uncertainty import covariance, covariance_pair

__all__ = ["EXPOSURES", "PARAMS", "SOLVERS", "STATUSES", "Coords", "FitConfig", "FitResult", "Level", "SearchConfig",
           "blur_misfit", "choose_integrator", "covariance", "covariance_pair", "fit", "gains", "scene_depths"]
