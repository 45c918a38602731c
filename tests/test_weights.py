"""Noise weights (thinlens.fitting.weights): 1/sigma from a pilot pair, floored, normalised, zero off the mask."""
import numpy as np
import pytest

from thinlens.fitting.weights import noise_weights


def _pair(sigma, seed=0, channels=3):
    rng = np.random.default_rng(seed)
    h, w = sigma.shape
    return 0.5 + sigma[None, ..., None] * rng.standard_normal((2, h, w, channels))


def test_weights_follow_the_local_noise():
    # left half 10x the noise of the right: weights 1/sigma, a ratio of 10 within the window's noise
    # (5x5 px x 3 channels = 75 squared differences a pixel: about 16% relative sd of the variance, 8% of sigma)
    sigma = np.ones((48, 64))
    sigma[:, :32] = 10.0
    w = noise_weights(_pair(sigma), np.ones((48, 64, 1)), radius=2, floor=1e-6)[..., 0]
    ratio = np.median(w[:, 40:]) / np.median(w[:, :24])
    assert ratio == pytest.approx(10.0, rel=0.05)
    assert np.mean(w ** 2) == pytest.approx(1.0)


def test_uniform_noise_gives_uniform_weights():
    w = noise_weights(_pair(np.full((48, 64), 0.3), seed=1), np.ones((48, 64, 1)))[..., 0]
    assert np.mean(w ** 2) == pytest.approx(1.0)
    assert np.std(w) < 0.15  # the window's noise only: 8% relative sd expected


def test_a_noiseless_region_is_floored_and_the_mask_kept():
    sigma = np.ones((48, 64))
    sigma[:, :32] = 0.0  # a flat sky: no noise at all
    mask = np.ones((48, 64, 1))
    mask[:8] = 0
    w = noise_weights(_pair(sigma, seed=2), mask, radius=1, floor=0.1)[..., 0]
    assert np.all(w[:8] == 0)
    used = mask[..., 0] > 0
    assert np.mean(w[used] ** 2) == pytest.approx(1.0)
    # the floor: variance at least 0.1 x the mean (0.5 over the used pixels): sigma^-1 at most sqrt(20) x ...
    noisy, quiet = np.median(w[8:, 40:]), np.max(w[8:, :28])
    assert quiet / noisy == pytest.approx(np.sqrt(1.0 / 0.05), rel=0.1)


def test_noiseless_renders_weigh_every_used_pixel_alike():
    pair = np.full((2, 16, 16, 3), 0.25)
    mask = np.ones((16, 16, 1))
    mask[0] = 0
    assert np.array_equal(noise_weights(pair, mask), mask)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="floor"):
        noise_weights(np.zeros((2, 8, 8, 3)), np.ones((8, 8)), floor=0.0)


def _linear_pair(rng, sigma, misfit=None):
    """Arrays of _pair_arrays for a linear model at its root: Jacobians J̄ + noise, residuals sigma x noise (+ misfit)."""
    h, w = sigma.shape
    jbar = rng.standard_normal((h, w, 1, 2))
    Ja, Jb = (jbar + 0.3 * rng.standard_normal(jbar.shape) for _ in range(2))
    ra, rb = (sigma[..., None] * rng.standard_normal((h, w, 1)) for _ in range(2))
    if misfit is not None:
        ra, rb = ra + misfit(jbar), rb + misfit(jbar)
    return Ja, Jb, ra, rb


def _weigh(arrays, wgt):
    Ja, Jb, ra, rb = arrays
    return Ja * wgt[..., None, None], Jb * wgt[..., None, None], ra * wgt[..., None], rb * wgt[..., None]


def test_the_weighting_gap_is_noise_where_the_model_holds_and_large_where_it_does_not():
    from thinlens.fitting.uncertainty import weighting_gap
    rng = np.random.default_rng(5)
    sigma = np.ones((64, 64))
    sigma[:, :32] = 8.0
    wgt = 1.0 / sigma
    z = []
    for _ in range(200):
        flat = _linear_pair(rng, sigma)
        gap, cov = weighting_gap(flat, _weigh(flat, wgt), np.zeros(2))
        z.append(gap / np.sqrt(np.diag(cov)))
    z = np.array(z)
    # a standard normal: measured sd 0.99, 1.00, 1.03 over 200 draws at generator seeds 5, 6, 7 (400 values:
    # the sample sd moves by about 0.035); |z| > 3 in 0.25% of values at each
    assert 0.9 < z.std() < 1.2
    assert np.mean(np.abs(z) > 3) < 0.02
    # a misfit in the quiet half, along J̄'s first column: the weighted estimate takes it, the flat one less
    quiet = np.zeros((64, 64, 1))
    quiet[:, 32:] = 1.0
    flat = _linear_pair(rng, sigma, misfit=lambda jbar: jbar[..., 0] * quiet)
    gap, cov = weighting_gap(flat, _weigh(flat, wgt), np.zeros(2))
    assert abs(gap[0]) / np.sqrt(cov[0, 0]) > 5



def _fit_state(sigma, weight_sigma, seed=9):
    """A pair at a linear model's root as the fit's Run holds it, the flat level, and the level with weights
    1/``weight_sigma`` (normalised as :func:`noise_weights` does)."""
    import types
    from thinlens.fitting.config import FitConfig
    from thinlens.fitting.level import Level
    from thinlens.fitting.run import Run
    rng = np.random.default_rng(seed)
    h, w = sigma.shape
    flat = Level(scene=None, target=np.full((h, w, 3), 0.5), weight=np.ones((h, w, 1)), factor=1, fit_gain=False)
    jbar = rng.standard_normal((1, h, w, 3, 2))
    run = Run(progress=False)
    run.last = ("pair", (2.0, 3.0), _pair(sigma, seed=seed + 1), np.broadcast_to(jbar, (2, h, w, 3, 2)).copy())
    wgt = 1.0 / weight_sigma
    wgt = (wgt / np.sqrt(np.mean(wgt ** 2)))[..., None]
    weighted = Level(flat.scene, flat.target, flat.weight * wgt, 1, False)
    return types.SimpleNamespace(config=FitConfig(), weight=flat.weight), flat, weighted, run


def test_auto_weights_come_from_the_pair_and_follow_its_noise():
    from thinlens.fitting.stages import _auto_weighted
    sigma = np.full((48, 64), 0.1)
    sigma[:, :16] = 3.0  # a quarter of the image 30x noisier (an area light's surroundings)
    p, flat, _, run = _fit_state(sigma, sigma)
    out = _auto_weighted(flat, p, run)
    assert out is not flat and out.weight.shape == flat.weight.shape
    # the quiet pixels' variance 0.01 floored at 0.3 x the mean (2.26): weights 1/sqrt(0.677) against 1/3,
    # a ratio of 3.65 (the window's noise: 8% relative sd of sigma a pixel, less in the median)
    assert np.median(out.weight[:, 40:]) / np.median(out.weight[:, :12]) == pytest.approx(3.65, rel=0.05)


def test_flat_pays_where_the_weights_lean_on_the_wrong_pixels_and_not_where_they_fit_the_noise():
    from thinlens.fitting.stages import _flat_pays
    sigma = np.full((48, 64), 0.1)
    sigma[:, :16] = 3.0
    p, flat, weighted, run = _fit_state(sigma, sigma)  # weights that fit the noise: 1/sigma
    assert not _flat_pays(weighted, (2.0, 3.0), p, run)
    p, flat, wrong, run = _fit_state(sigma, 1.0 / sigma)  # weights that trust the noisy quarter most
    assert _flat_pays(wrong, (2.0, 3.0), p, run)


@pytest.mark.parametrize("kw, word", [(dict(noise_weights="yes"), "noise_weights"), (dict(noise_floor=0.0), "noise_floor"),
                                      (dict(noise_radius=-1), "noise_radius")])
def test_the_weights_settings_are_checked_when_made(kw, word):
    from thinlens.fitting.config import FitConfig
    with pytest.raises(ValueError, match=word):
        FitConfig(**kw)


def test_the_gap_threshold_is_students_t_of_the_clusters():
    """t_threshold: Student's t quantile at a normal's tail beyond z (scipy.stats.t.ppf(norm.cdf(3), dof): 4.52997
    at 7 degrees of freedom, 3.84994 at 11, 3.16768 at 47, 3.02528 at 299); it tends to z itself."""
    from thinlens.fitting.uncertainty import cluster_count, t_threshold
    for dof, exact in ((7, 4.52997), (11, 3.84994), (47, 3.16768), (299, 3.02528)):
        assert t_threshold(3.0, dof) == pytest.approx(exact, rel=1e-3)
    assert t_threshold(3.0, 1e9) == pytest.approx(3.0)
    assert cluster_count((24, 32, 3)) == 12 and cluster_count((48, 64)) == 48 and cluster_count((50, 65)) == 63
