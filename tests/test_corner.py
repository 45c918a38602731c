"""The no-blur corner test with common random numbers (thinlens.fitting.verdict.corner_common).

A stand-in renderer, no rendering: per seed one noise image, shared by every
lens (as common random numbers share the sample stream); the no-blur image
differs from the estimate's by a small fixed pattern (a subtle blur).
"""
import math

import numpy as np

from thinlens.fitting.level import Level
from thinlens.fitting.verdict import corner_common
from thinlens.fitting.uncertainty import pair_variance

H, W, C = 48, 48, 3


class _Run:
    renders = 0
    stage, iteration = "", 0

    def log(self, *a):
        pass


class _Renderer:
    def __init__(self, target, delta, sd=0.2):
        self.target, self.delta, self.sd = target, delta, sd

    def render(self, f, a, seed, spp):
        noise = np.random.default_rng(int(seed)).normal(0.0, self.sd, self.target.shape) / math.sqrt(spp)
        return self.target + noise + (self.delta if a == 0.0 else 0.0)


def _level(rng):
    return Level(scene=None, target=rng.uniform(0.2, 0.8, (H, W, C)), weight=np.ones((H, W, 1)), factor=1,
                 fit_gain=False)


def _independent_z(level, renderer, seed, spp):
    """The same loss difference from two independent pairs (their variances add)."""
    def pair(a, s0):
        return level.residual(np.stack([renderer.render(1.0, a, s0 + i, spp) for i in (0, 1)]))
    r, q = pair(1.0, 1000 + 4 * seed), pair(0.0, 1002 + 4 * seed)
    n = level.n_used
    diff = float(np.sum(q[0] * q[1]) - np.sum(r[0] * r[1])) / n
    return diff / (math.sqrt(pair_variance(*q) + pair_variance(*r)) / n)


def test_common_seeds_decide_a_subtle_blur_that_independent_pairs_cannot():
    rng = np.random.default_rng(3)
    level = _level(rng)
    delta = 0.01 * rng.standard_normal((H, W, C))  # the no-blur image 1% off: a loss difference of 1e-4
    renderer = _Renderer(level.target, delta)
    common = [corner_common(level, (1.0, 1.0), 4, seed, _Run(), renderer) for seed in range(6)]
    independent = [_independent_z(level, renderer, seed, 4) for seed in range(6)]
    assert min(common) > 3.0, common  # measured 4.8-7.7 over the six seeds
    assert max(independent) < 3.0, independent  # the test the fit runs first, inconclusive here: -0.1-1.4


def test_common_seeds_find_no_preference_where_the_images_agree():
    # No difference: z is 0 (the two pairs are the same images), never a preference for the estimate.
    level = _level(np.random.default_rng(4))
    renderer = _Renderer(level.target, 0.0)
    assert corner_common(level, (1.0, 1.0), 4, 0, _Run(), renderer) == 0.0
