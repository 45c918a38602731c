"""Ranking refined candidates by the noise-corrected loss, with the standard error of their gap."""
from __future__ import annotations

import math

import numpy as np

from .run import _seeds
from .uncertainty import _cluster_sums


def _corrected_loss(level, spp, seeds, lens, renderer):
    """mean((I_a - T)(I_b - T)) at half spp each, and its per-pixel terms (for a standard error)."""
    f, a = lens
    ra, rb = level.residual([renderer.render(f, a, sd, max(1, spp // 2)) for sd in seeds])
    terms = (ra * rb).sum(axis=-1)
    return float(terms.sum() / level.n_used), terms


def _rank(level, zs, spp, seed, k, coords, renderer, run):
    """Candidates sorted by the noise-corrected loss (common seeds): [(loss, z, per-pixel terms)]."""
    seeds = (_seeds(seed, 2 * k), _seeds(seed, 2 * k + 1))
    out = []
    for z in zs:
        loss, terms = _corrected_loss(level, spp, seeds, coords.to_lens_np(z), renderer)
        run.renders += 2
        out.append((loss, z, terms))
    out.sort(key=lambda r: r[0])
    return out


def _rank_gap(ranked, level) -> float:
    """(loss of the runner-up - loss of the best) / its Monte Carlo standard error (pixel clusters), for :func:`_rank`'s output."""
    (l0, _, t0), (l1, _, t1) = ranked[0], ranked[1]
    se = math.sqrt(float(np.sum(_cluster_sums((t1 - t0)[..., None]) ** 2))) / level.n_used
    return (l1 - l0) / se if se > 0 else math.inf
