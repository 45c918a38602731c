"""Ranking refined candidates by the noise-corrected loss, with the standard error of their gap."""
from __future__ import annotations

import math

import numpy as np

from .run import _seeds
from .uncertainty import _cluster_sums, pair_variance


def _corrected_loss(level, spp, seeds, lens, renderer):
    """mean((I_a - T)(I_b - T)) at half spp each, its per-pixel terms (for a standard error) and its Monte Carlo
    variance (:func:`pair_variance`)."""
    f, a = lens
    ra, rb = level.residual([renderer.render(f, a, sd, max(1, spp // 2)) for sd in seeds])
    terms = (ra * rb).sum(axis=-1)
    return float(terms.sum() / level.n_used), terms, pair_variance(ra, rb) / level.n_used ** 2


def _rank(level, zs, spp, seed, k, coords, renderer, run):
    """Candidates sorted by the noise-corrected loss (common seeds): [(loss, z, per-pixel terms, its variance)]."""
    seeds = (_seeds(seed, 2 * k), _seeds(seed, 2 * k + 1))
    out = []
    for z in zs:
        loss, terms, var = _corrected_loss(level, spp, seeds, coords.to_lens_np(z), renderer)
        run.renders += 2
        out.append((loss, z, terms, var))
    out.sort(key=lambda r: r[0])
    return out


def _rank_gap(ranked, level) -> float:
    """(loss of the runner-up - loss of the best) / its Monte Carlo standard error (pixel clusters), for :func:`_rank`'s output."""
    (l0, t0), (l1, t1) = ((r[0], r[2]) for r in ranked[:2])
    se = math.sqrt(float(np.sum(_cluster_sums((t1 - t0)[..., None]) ** 2))) / level.n_used
    return (l1 - l0) / se if se > 0 else math.inf


#: Rescorings of the refined candidates at most (:func:`decide`): twice the refinement's spp, then 4x each time.
RESCORES = 3


def decide(level, zs, scored, spp_b, ambiguous, seed, coords, renderer, run, noisier=10.0, max_spp=None):
    """The refined candidates ``zs`` ranked by the noise-corrected loss, best first, the runner-up's gap in
    standard errors, and the candidates set aside as swamped by their own noise: (ranked, gap, swamped).

    The refinements' last evaluations share their seeds (``scored``: their
    per-pixel terms and loss variances, None where a stage failed):
    common-random-number losses already paid for. Where they do not separate
    the two best by ``ambiguous`` standard errors, two fresh renders at each
    end at twice the refinement's ``spp_b`` decide, and while those do not, again at 4x the spp (fresh
    seeds), up to RESCORES rounds within ``max_spp`` (None: one round): a subtle blur's candidates can
    differ by a fraction of the loss's noise at the refinement's spp. Where those do not
    either, and the lower loss is ``noisier`` times less precise than the
    other (its Monte Carlo standard error), it is set aside and the next
    compared: a lens that throws most rays past the scene renders a dark
    image that the exposure gain scales up, noise and all, and its loss,
    swamped by that noise, comes out below what any lens reaches at a fair
    share of draws. Twins, and a blur against less blur, differ in that
    noise by small factors.
    """
    gap = -math.inf
    if all(t is not None for t in scored):
        ranked = sorted(((float(t.sum()) / level.n_used, zr, t, v) for zr, (t, v) in zip(zs, scored)),
                        key=lambda r: r[0])
        gap = _rank_gap(ranked, level)
    spp, k = spp_b * 2, 32  # seeds 64-69 (run._seeds)
    while gap < ambiguous and k < 32 + RESCORES and (k == 32 or max_spp is not None and spp <= max_spp):
        ranked = _rank(level, zs, spp, seed, k, coords, renderer, run)
        gap = _rank_gap(ranked, level)
        spp, k = spp * 4, k + 1
    swamped = []
    while len(ranked) > 1 and gap < ambiguous and ranked[0][3] > noisier ** 2 * ranked[1][3]:
        swamped.append(ranked.pop(0))
        gap = _rank_gap(ranked, level) if len(ranked) > 1 else math.inf
    return ranked + swamped, gap, swamped
