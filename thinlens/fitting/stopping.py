"""When a paired Newton stage has settled: steps within the Monte Carlo noise, two-cycles, hopeless candidates."""
from __future__ import annotations

import math

import numpy as np

from .config import FitConfig
from .coords import Coords
from .level import Level
from .run import Run
from .solve import _dist


def within_noise(run: Run, level: Level, coords: Coords, frac: float, xtol=1e-5, window=4, band=1.0,
                  one_step=0.0, floor=None, ends=(), near=None, drop=None, max_rel=None):
    """A ``settled`` test for the paired Newton stages, from the Monte Carlo covariance of the last evaluation.

    The standard errors here are the noise's alone (:func:`monte_carlo_covariance`):
    far from the root the sandwich also carries the misfit's spread. Settled
    when the last step moved both parameters by less than ``frac`` of
    their standard errors; when the iterate comes back to within ``frac``
    standard errors of where it was two steps before; or when the last
    ``window`` iterates stay within ``band`` standard errors: with fixed seeds
    the render is piecewise constant in the lens (samples cross silhouettes),
    and Newton may circle its root within the noise instead of landing on it
    (a two-cycle, on spheres.xml at spp/4); the mean of the last two, or of
    the window's, iterates (internal units) is then left in ``settled.mean``
    as the stage's result.

    ``one_step`` > 0: the stage ends at its first step that moves both
    parameters by less than ``one_step`` standard errors and by less than
    the fraction ``max_rel`` of their values (``frac`` is then
    not used), and the point that step reaches is the result. This is the
    one-step estimator (Le Cam): from a point already within a few standard
    errors of the root, one Newton step of an unbiased estimating equation has
    the root's first-order error, and what it leaves is second order in the
    step (at a few standard errors of a fraction of a percent, far below one
    standard error). The evaluation that would only confirm it is saved; a
    longer step (the stage started further out) is taken and tested again
    from where it lands.

    ``near``, ``drop``: FitConfig's ``same_root`` and (``drop_ratio``, ``drop_se``)
    (None: its defaults). ``floor`` (:meth:`Run.pair_loss`) of the best candidate so far, at the
    same seeds: after its first evaluation a candidate that cannot reach it
    (:func:`hopeless`) ends its stage, and one whose iterate comes within
    ``near`` (internal units) of an earlier candidate's root in ``ends`` is
    that candidate (one basin at full resolution, two ends at the coarse
    level); ``settled.dropped`` then says why.
    """
    defaults = FitConfig()
    near = defaults.same_root if near is None else near
    max_rel = defaults.one_step_max_rel if max_rel is None else max_rel
    drop = (defaults.drop_ratio, defaults.drop_se) if drop is None else drop
    seen, seen_z = [], []

    def settled(y_prev, y):
        a, b = np.array(coords.to_lens_np(y_prev)), np.array(coords.to_lens_np(y))
        seen.append(b)
        seen_z.append(np.asarray(y, dtype=np.float64))
        if len(seen) == 1 and floor is not None and hopeless(run.pair_loss(level), floor, *drop):
            settled.dropped = "its Newton model cannot reach the best loss so far"
            return True
        if any(_dist(y, e) < near for e in ends):
            settled.dropped = "it went to the root of an earlier candidate"
            return True
        if _dist(y, y_prev) < xtol:
            return True
        cov = run.noise_covariance(level)
        if cov is None:
            return False
        se = np.sqrt(np.clip(np.diag(cov), 0, None)) if np.all(np.isfinite(cov)) else np.full(2, np.inf)
        short = np.abs(b - a) < (one_step if one_step > 0 else frac) * se
        if np.all(short) and (one_step == 0 or np.all(np.abs(b - a) < max_rel * np.abs(b))):
            return True
        if len(seen) >= 3 and np.all(np.abs(seen[-1] - seen[-3]) < frac * se):
            # back where it was two steps ago: a two-cycle around the root (fixed seeds make the
            # render piecewise constant); the root lies between its two points
            settled.mean = np.mean(seen_z[-2:], axis=0)
            return True
        recent = np.array(seen[-window:])
        if len(recent) == window and bool(np.all(np.ptp(recent, axis=0) < band * se)):
            settled.mean = np.mean(seen_z[-window:], axis=0)
            return True
        return False
    settled.mean = None
    settled.dropped = None
    return settled


def hopeless(this, floor, ratio, n_se) -> bool:
    """Whether a candidate's pair loss ``this`` (see Run.pair_loss) cannot come down to ``floor``."""
    if this is None or floor is None:
        return False
    loss, var, decrement = this
    best, best_var, _ = floor
    optimistic = loss - decrement
    return optimistic - best > n_se * math.sqrt(var + best_var) and optimistic > ratio * max(best, 0.0)
