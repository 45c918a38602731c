"""The fit's verdict: the no-blur corner test, the status, the precision goal met or not."""
from __future__ import annotations

import math

import numpy as np

from .checks import _Problem
from .config import FitConfig
from .run import _seeds
from .uncertainty import pair_variance


def corner_gap(full, lens, p: _Problem, spp, seed, run, renderer) -> float:
    """How many standard errors the no-blur image's corrected loss lies above the estimate's.

    The no-blur corner is a stationary point of every loss (the image's
    derivative in the angle vanishes there), where a solver "converges"
    whatever the data say: the estimate counts only if the data prefer it. The
    estimate's loss is the final pair's; the pinhole's, two renders at spp/4
    with fresh seeds (independent of the final pair: their variances add).
    Where that does not decide (a subtle blur: the noise products of two
    independent pairs swamp a small loss difference), :func:`corner_common`
    decides.
    """
    est = run.pair_loss(full)
    if est is None:
        return math.nan
    pair = np.stack([renderer.render(lens[0], 0.0, _seeds(seed, 60 + i), max(2, spp // 4)) for i in (0, 1)])
    run.renders += 2
    ra, rb = full.residual(pair)
    run.stage, run.iteration = "corner", 0
    loss = float(np.sum(ra * rb)) / full.n_used
    var = pair_variance(ra, rb) / full.n_used ** 2
    run.log("corrected", (lens[0], 0.0), loss)
    sd = math.sqrt(var + est[1])
    z = (loss - est[0]) / sd if sd > 0 else math.inf
    return z if z > p.config.corner_z else corner_common(full, lens, spp, seed, run, renderer)


def corner_common(full, lens, spp, seed, run, renderer) -> float:
    """The corner test with common random numbers: the estimate and the no-blur image, a pair each at the
    final spp with the same fresh seeds, their losses' difference over its standard error
    (:func:`pair_variance` of two lenses, one pair of seeds). The two images' noise is largely common,
    and cancels in the difference; fresh seeds, because the final pair's own renders fitted the estimate
    (its loss there is low by the fit)."""
    seeds = (_seeds(seed, 62), _seeds(seed, 63))
    r = full.residual(np.stack([renderer.render(lens[0], lens[1], sd, spp) for sd in seeds]))
    q = full.residual(np.stack([renderer.render(lens[0], 0.0, sd, spp) for sd in seeds]))
    run.renders += 4
    run.stage, run.iteration = "corner", 1
    diff = float(np.sum(q[0] * q[1]) - np.sum(r[0] * r[1])) / full.n_used
    run.log("corrected", (lens[0], 0.0), float(np.sum(q[0] * q[1])) / full.n_used)
    sd = math.sqrt(pair_variance(q[0], q[1], r[0], r[1])) / full.n_used
    return diff / sd if sd > 0 else (math.inf if diff > 0 else 0.0)


def status(ok, lens, se, blur_px, corner, config: FitConfig, warnings) -> str:
    """converged / undetermined / failed (see :func:`fit`), with a warning saying why where not converged."""
    if not ok:
        return "failed"
    if blur_px < 0.5:
        return "undetermined"  # _identifiability has said so: a near-pinhole image
    if not (corner > config.corner_z):
        warnings.append(f"undetermined: the data do not prefer this blur to none (the no-blur image's loss is "
                        f"{corner:.1f} standard errors above the estimate's, under {config.corner_z:g})")
        return "undetermined"
    if not all(math.isfinite(e) and e < abs(v) for e, v in zip(se, lens)):
        return "undetermined"  # _identifiability names the parameter
    return "converged"


def precision_met(lens, se, precision) -> bool:
    return bool(precision) and all(math.isfinite(e) and e <= precision * abs(v) for e, v in zip(se, lens))


#: How the warning of :func:`precision_warning` begins (:func:`is_precision_warning`).
PRECISION_WARNING = "precision: stderrs"


def precision_warning(lens, se, precision, spp, max_spp=None) -> str:
    """The warning of a converged fit whose stderrs ``se`` miss the goal at the reported ``lens``."""
    budget = "" if max_spp is None else f" (max_spp {max_spp})"
    return (f"{PRECISION_WARNING} {100 * se[0] / lens[0]:.2g}% and {100 * se[1] / lens[1]:.2g}% miss the goal of "
            f"{100 * precision:.2g}% at {spp} spp{budget}; raise max_spp or lower the goal")


def is_precision_warning(w: str) -> bool:
    """Whether the warning ``w`` is :func:`precision_warning`'s."""
    return w.startswith(PRECISION_WARNING)
