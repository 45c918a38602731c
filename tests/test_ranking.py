"""Ranking refined candidates (thinlens.fitting.ranking.decide): the noise-swamped candidate is set aside, twins are not.

No rendering: a stand-in renderer returns, per lens, the target plus Gaussian
noise (a precise candidate) or a dark image whose noise the exposure gain
scales up (a lens throwing most rays past the scene), with the seed's draws.
"""
import math

import numpy as np

from thinlens.fitting.level import Level
from thinlens.fitting.ranking import decide

H, W, C = 32, 32, 3


class _Coords:
    @staticmethod
    def to_lens_np(z):
        return float(z[0]), float(z[1])


class _Run:
    renders = 0


class _Renderer:
    """Lens (f, a) -> the target with noise of sd ``sd[f]``, at ``scale[f]`` of its brightness."""

    def __init__(self, target, sd, scale):
        self.target, self.sd, self.scale = target, sd, scale

    def render(self, f, a, seed, spp):
        rng = np.random.default_rng([int(seed), int(1000 * f)])
        noisy = self.target + rng.normal(0.0, self.sd[f], self.target.shape) / math.sqrt(spp)
        return self.scale[f] * noisy


def _level(rng):
    target = rng.uniform(0.2, 0.8, (H, W, C))
    return Level(scene=None, target=target, weight=np.ones((H, W, 1)), factor=1, fit_gain=True)


def _decide(level, renderer, seed):
    zs = [np.array([1.0, 1.0]), np.array([2.0, 1.0])]
    return decide(level, zs, [None, None], 8, 3.0, seed, _Coords(), renderer, _Run())


def test_a_noise_swamped_candidate_is_set_aside():
    # f=1: the truth, noise sd 0.05 a sample; f=2: 1/200 of the light, noise 200x after the gain. Both losses
    # have expectation ~0 (the same image), so the noisy one is lower at about half the seeds.
    level = _level(np.random.default_rng(0))
    renderer = _Renderer(level.target, sd={1.0: 0.05, 2.0: 10.0}, scale={1.0: 1.0, 2.0: 0.005})
    lower = 0
    for seed in range(12):
        ranked, gap, swamped = _decide(level, renderer, seed)
        assert ranked[0][1][0] == 1.0, f"seed {seed}: the noisy candidate was taken"
        if swamped:
            lower += 1
            assert swamped[0][1][0] == 2.0 and gap == math.inf
    # measured: lower at 4 of the 12 seeds; 3..9 holds a fair coin's count in about 96% of seed sets
    assert 3 <= lower <= 9, f"the noisy candidate had the lower loss at {lower} of 12 seeds"


def test_twins_of_like_noise_are_ranked_by_their_loss():
    # Two candidates with the same image and like noise (twins): never set aside, the lower loss first.
    level = _level(np.random.default_rng(1))
    renderer = _Renderer(level.target, sd={1.0: 0.05, 2.0: 0.08}, scale={1.0: 1.0, 2.0: 1.0})
    firsts = set()
    for seed in range(8):
        ranked, gap, swamped = _decide(level, renderer, seed)
        assert not swamped and ranked[0][0] <= ranked[1][0] and gap >= 0
        firsts.add(ranked[0][1][0])
    assert firsts == {1.0, 2.0}, "one candidate always first: the test does not exercise a tie"  # 2.0 at 1 of 8


def test_a_noisier_truth_beats_a_precise_candidate_that_is_off():
    # The truth renders with 7.5x the noise of a candidate that is off (a 10% darker image, gain fixed):
    # within the factor of 10 nothing is set aside, and the loss picks the truth beyond noise.
    level = _level(np.random.default_rng(2))
    level.fit_gain = False
    renderer = _Renderer(level.target, sd={1.0: 0.02, 2.0: 0.15}, scale={1.0: 0.9, 2.0: 1.0})
    for seed in range(4):
        ranked, gap, swamped = _decide(level, renderer, seed)
        assert ranked[0][1][0] == 2.0 and not swamped and gap > 3.0  # measured gap 4.0 at each seed


def test_candidates_within_noise_are_scored_again_at_more_samples():
    # The truth against a candidate 1% too dark (gain fixed): at the first rescoring's 16 spp the loss
    # difference is a fraction of its noise, and one round took the wrong one at 3 of these 8 seeds (measured);
    # rescoring at 4x the spp while within noise (max_spp given: 16, 64, 256) took the truth at all 8
    # (gaps 1.8-3.5 standard errors).
    level = _level(np.random.default_rng(3))
    level.fit_gain = False
    renderer = _Renderer(level.target, sd={1.0: 0.15, 2.0: 0.15}, scale={1.0: 1.0, 2.0: 0.99})
    zs = [np.array([1.0, 1.0]), np.array([2.0, 1.0])]
    once = [decide(level, zs, [None, None], 8, 3.0, s, _Coords(), renderer, _Run())[0][0][1][0] for s in range(8)]
    raced = [decide(level, zs, [None, None], 8, 3.0, s, _Coords(), renderer, _Run(), max_spp=1024)[0][0][1][0]
             for s in range(8)]
    assert once.count(2.0) >= 1, "one round never wrong: the test does not exercise the rescoring"
    assert raced == [1.0] * 8
