"""fit(): accuracy on Mitsuba-rendered targets, identifiability warnings, bad input."""
import math

import mitsuba as mi
import numpy as np
import pytest

import thinlens as tl
from thinlens.camera import builtin_twin
from thinlens.scenes import example_path


def builtin_target(scene, focus_dist, defocus_angle, spp=2048, seed=4242):
    """A target from Mitsuba's built-in thinlens (a stand-in for a photo)."""
    tl.set_lens(scene, focus_dist=focus_dist, defocus_angle=defocus_angle)
    img = np.array(mi.render(builtin_twin(scene), spp=spp, seed=seed), dtype=np.float32)
    tl.set_lens(scene, focus_dist=10.0, defocus_angle=0.0)  # the fit must not see the truth
    return img


@pytest.mark.slow
@pytest.mark.parametrize("truth", [(3.5, 2.5), (6.0, 2.0), (2.8, 3.0)])
def test_blind_fit_recovers_lens_on_texture_only_example(truth):
    """Acceptance: blind fits of thinlens targets (2048 spp) within 0.5% on both parameters.

    At 128x96 and 512 spp the fit's own stderr was measured at 0.03-0.17% for
    these lenses (focus inside the plane's depth range 1.4-10.6, blur of a few
    pixels), so 0.5% is about 3 standard errors; the reported stderr must also
    be consistent with the error (a 4-sigma miss fails). Lenses focused at the
    near end of the range (e.g. 2.2, 4.0) have stderr ~0.35% at this size: they
    need a larger image for 0.5%, which the README's full-size figures use.
    """
    scene = tl.load_scene(example_path("tilted_plane"), width=128, height=96, spp=512)
    target = builtin_target(scene, *truth)
    r = tl.fit(scene, target, spp=512, progress=False)
    err = (r.focus_dist / truth[0] - 1, r.defocus_angle / truth[1] - 1)
    assert r.converged, r.message
    assert abs(err[0]) < 0.005 and abs(err[1]) < 0.005, (err, r.summary())
    assert abs(r.focus_dist - truth[0]) < 4 * r.focus_dist_stderr
    assert abs(r.defocus_angle - truth[1]) < 4 * r.defocus_angle_stderr


def test_near_pinhole_target_warns_and_reports_large_stderr(example):
    scene = example("tilted_plane", width=48, height=32, spp=32)
    target = builtin_target(scene, 4.0, 0.01, spp=256)  # blur << 1 px
    r = tl.fit(scene, target, init=(4.0, 0.5), spp=32, progress=False)
    assert any(w.startswith("focus_dist") for w in r.warnings), r.warnings
    assert not (r.focus_dist_stderr < 0.1 * r.focus_dist)


def test_single_plane_target_warns_about_the_combination(example):
    scene = example("single_plane", width=48, height=32, spp=32)
    target = builtin_target(scene, 3.0, 3.0, spp=512)
    r = tl.fit(scene, target, init=(3.3, 2.7), spp=32, progress=False)
    text = " ".join(r.warnings)
    assert "focus_dist" in text and "combination" in text, r.warnings
    assert not (r.focus_dist_stderr < 0.1 * r.focus_dist)
    # what is determined, is: the blur tan(a/2)|1 - f/z| at the plane's depth z = 5
    blur = lambda f, a: math.tan(math.radians(a) / 2) * abs(1 - f / 5.0)  # noqa: E731
    assert abs(blur(r.focus_dist, r.defocus_angle) / blur(3.0, 3.0) - 1) < 0.05


@pytest.fixture(scope="module")
def small():
    return tl.load_scene(example_path("tilted_plane"), width=32, height=24, spp=8)


def test_target_size_mismatch_names_both_sizes(small):
    with pytest.raises(ValueError, match=r"40x24.*32x24"):
        tl.fit(small, np.ones((24, 40, 3)), progress=False)


def test_constant_target_is_refused(small):
    with pytest.raises(ValueError, match="constant"):
        tl.fit(small, np.full((24, 32, 3), 0.3), progress=False)


@pytest.mark.parametrize("init, word", [((0.0, 1.0), "focus_dist"), ((3.0, 180.0), "defocus_angle"),
                                        ((3.0, 0.0), "defocus_angle"), ((math.nan, 1.0), "focus_dist"),
                                        (("a", 1.0), "init")])
def test_bad_init_is_refused(small, init, word):
    with pytest.raises(ValueError, match=word):
        tl.fit(small, np.random.default_rng(0).random((24, 32, 3)), init=init, progress=False)


def test_an_empty_mask_is_refused(small):
    with pytest.raises(ValueError, match="mask: selects 0 pixels"):
        tl.fit(small, np.random.default_rng(0).random((24, 32, 3)), mask=np.zeros((24, 32), bool), progress=False)


def test_unknown_solver_is_refused(small):
    with pytest.raises(ValueError, match="solver"):
        tl.fit(small, np.random.default_rng(0).random((24, 32, 3)), solver="adam", progress=False)


def test_a_target_with_other_channels_than_the_film_is_refused(small):
    with pytest.raises(ValueError, match="target: 8 channels, where the film renders 3"):
        tl.fit(small, np.random.default_rng(0).random((24, 32, 8)), progress=False)


def test_an_rgba_film_fits_as_its_rgb_film(small):
    """An RGBA film (and its RGBA target) gives the fit of the RGB film on the colour channels, bit for bit.

    It used to fail inside numpy: the one-trace Jacobian and its edge term are RGB, the film's renders RGBA.
    """
    from thinlens.camera import camera_dict, with_sensor
    rgba = with_sensor(small, camera_dict(small, film={"type": "hdrfilm", "width": 32, "height": 24,
                                                       "pixel_format": "rgba", "rfilter": {"type": "box"}}))
    target = builtin_target(rgba, 4.0, 3.0, spp=256)
    assert target.shape == (24, 32, 4)
    a = tl.fit(rgba, target, init=(4.2, 2.8), spp=8, progress=False, max_steps=5)
    b = tl.fit(small, target[..., :3], init=(4.2, 2.8), spp=8, progress=False, max_steps=5)
    assert (a.focus_dist, a.defocus_angle, a.focus_dist_stderr) == (b.focus_dist, b.defocus_angle, b.focus_dist_stderr)
    assert math.isfinite(a.focus_dist_stderr)


def test_nan_pixels_are_masked_with_a_warning(small):
    target = builtin_target(small, 4.0, 3.0, spp=256)
    target[3:6, 4:9] = np.nan
    r = tl.fit(small, target, init=(4.2, 2.8), spp=8, progress=False, max_steps=5)
    assert any("NaN" in w for w in r.warnings)
    assert math.isfinite(r.focus_dist) and math.isfinite(r.defocus_angle)


def test_result_fields_and_history(small, tmp_path):
    import json
    target = builtin_target(small, 4.0, 3.0, spp=256)
    r = tl.fit(small, target, init=(4.2, 2.8), spp=8, progress=False, max_steps=5)
    r.to_json(tmp_path / "r.json")
    d = json.loads((tmp_path / "r.json").read_text())
    assert list(d) == ["focus_dist", "defocus_angle", "focus_dist_stderr", "defocus_angle_stderr", "status",
                       "message", "warnings", "covariance", "gains", "blur_z", "corner_z", "loss", "precision",
                       "precision_met", "spp", "target_filter", "target_blur", "target_blur_stderr",
                       "filter_shape_z", "jacobian", "jacobian_trials", "weights", "weights_gap_z", "stages", "history",
                       "renders", "wall_time_s"]
    assert d["weights"] in ("noise", "flat") and (d["weights_gap_z"] is None or d["weights_gap_z"] >= 0)
    assert d["status"] in ("converged", "undetermined", "failed") and (d["status"] == "converged") == r.converged
    assert np.allclose(np.sqrt(np.diag(d["covariance"])), [r.focus_dist_stderr, r.defocus_angle_stderr])
    assert sum(st["renders"] for st in d["stages"]) == d["history"][-1]["renders"]
    assert d["renders"] == r.renders > 0 and d["history"][-1]["renders"] <= r.renders
    assert {"stage", "iteration", "kind", "params", "loss", "renders", "wall_time"} <= set(d["history"][0])
    stepped = [h for h in d["history"] if "estimate" in h]  # evaluations made by solver steps carry the estimate
    assert stepped and all(len(h["estimate"]) == 2 and all(map(math.isfinite, h["estimate"])) for h in stepped)
    assert not any("estimate" in h for h in d["history"] if h["stage"] in ("search", "corner"))


@pytest.mark.slow
@pytest.mark.parametrize("name,truth", [("spheres", (4.0, 2.0)), ("box_wall", (8.0, 2.0))])
def test_blind_fit_on_occlusion_scenes(name, truth):
    """Blind fits where occlusion edges carry the signal (spheres over a ground; a box before a wall).

    At this size (128x96, 256 spp) the fit's stderr was measured at
    0.05-0.18% (both parameters, both scenes, target seeds 4242 and 777;
    errors 0.01-0.23%); the test asks for what the fit reports: converged, the
    truth within 4 of its standard errors, and standard errors below 0.6%
    (3x the largest measured), so that a fit that lost its precision fails. box_wall at (8, 2) has a twin near (17, 0.55) across the box's
    depth: the blind search must not end there.
    """
    scene = tl.load_scene(example_path(name), width=128, height=96, spp=256)
    target = builtin_target(scene, *truth)
    r = tl.fit(scene, target, spp=256, progress=False)
    assert r.converged, r.message
    for v, se, t in ((r.focus_dist, r.focus_dist_stderr, truth[0]), (r.defocus_angle, r.defocus_angle_stderr, truth[1])):
        assert se < 0.006 * t, r.summary()
        assert abs(v - t) < 4 * se, r.summary()


def test_a_candidate_that_cannot_reach_the_best_loss_is_dropped():
    """hopeless: the loss its Newton model predicts must exceed the best by noise and by ratio."""
    from thinlens.fitting.stopping import hopeless
    best = (1.0e-4, 1e-12, 0.0)  # (loss, Monte Carlo variance, decrement)
    # far worse even after the predicted reduction: dropped
    drop = (tl.FitConfig().drop_ratio, tl.FitConfig().drop_se)
    assert hopeless((9e-4, 1e-12, 5e-4), best, *drop)
    # worse now, but its model reaches the best loss: kept
    assert not hopeless((9e-4, 1e-12, 8.5e-4), best, *drop)
    # a twin a few percent worse, with tiny noise: kept by the ratio
    assert not hopeless((1.03e-4, 1e-14, 0.0), best, *drop)
    # worse by the ratio but within noise: kept
    assert not hopeless((2e-4, 1e-8, 0.0), best, *drop)
    # a perfect fit (loss ~ 0): the noise test decides
    assert hopeless((5e-5, 1e-14, 0.0), (-1e-7, 1e-14, 0.0), *drop)
    assert not hopeless(None, best, *drop) and not hopeless((1.0, 0.0, 0.0), None, *drop)


def test_nelder_mead_stage_ends_when_its_simplex_has_shrunk_not_when_its_best_vertex_rests():
    """Started near the minimum, Nelder-Mead keeps its best vertex through the first contractions.

    A test of the iterate's step ended the stage there (at the start, 0.02
    away: "converged in 4 iterations"); on the fits' fixed-seed objective that
    left results up to 14 standard errors off (tilted_plane, from 15% off).
    The stage now ends when the whole simplex is within the step the test allows.
    """
    import jax.numpy as jnp

    from thinlens.fitting import Coords
    from thinlens.fitting.run import Run
    from thinlens.fitting.solve import moved_less_than, solve
    c = jnp.array([1.0, -3.0])

    def fn(z, args):  # a quantised quadratic, slightly tilted: near-plateaus, as the fixed-seed render has
        d = (z - c) * jnp.array([1.0, 3.0])
        q = jnp.sum(d * d) + 0.3 * d[0] * d[1]
        return jnp.floor(q * 2e4) / 2e4 + 1e-3 * q, None

    for z0 in ([1.01, -2.98], [0.99, -3.02], [1.02, -3.0]):
        run = Run(progress=False)
        z, ok, msg = solve("nelder-mead", fn, np.array(z0), None, max_steps=200, rtol=1e-4, atol=1e-7, run=run,
                            stage="t", coords=Coords(z_ref=1.0), settled=moved_less_than(1e-4))
        assert ok, msg
        assert np.max(np.abs(np.asarray(z) - np.asarray(c))) < 1e-3, (z0, z, msg)


class _FixedCovariance:
    """A stand-in for Run in within_noise: every evaluation has the same covariance."""

    def __init__(self, se):
        self.cov = np.diag(np.asarray(se, dtype=float) ** 2)

    def noise_covariance(self, level):
        return self.cov

    def pair_loss(self, level):
        return None


def test_paired_stage_stops_on_a_two_cycle_at_the_mean_of_its_two_points():
    from thinlens.fitting import Coords
    from thinlens.fitting.stopping import within_noise
    coords = Coords(z_ref=4.0)
    se = (0.01, 0.01)  # lens units: focus_dist, degrees
    settled = within_noise(_FixedCovariance(se), None, coords, frac=0.5)
    lens = lambda f, a: coords.to_internal(f, a)  # noqa: E731
    p, q = lens(4.0, 2.0), lens(4.03, 2.03)  # 3 standard errors apart
    path = [lens(3.9, 1.9), p, q, p + 1e-6]  # ... then back to p (within frac of two steps before)
    done = [settled(a, b) for a, b in zip(path[:-1], path[1:])]
    assert done == [False, False, True]
    assert np.allclose(settled.mean, 0.5 * (q + path[-1]))
    # a walk that keeps going is not a cycle
    settled = within_noise(_FixedCovariance(se), None, coords, frac=0.5)
    walk = [lens(4.0 + 0.03 * k, 2.0 + 0.03 * k) for k in range(4)]
    assert not any(settled(a, b) for a, b in zip(walk[:-1], walk[1:]))


def test_final_stage_ends_at_its_first_step_within_one_step_standard_errors():
    from thinlens.fitting import Coords
    from thinlens.fitting.stopping import within_noise
    coords = Coords(z_ref=4.0)
    settled = within_noise(_FixedCovariance((0.01, 0.01)), None, coords, frac=0.25, one_step=8.0)
    lens = lambda f, a: coords.to_internal(f, a)  # noqa: E731
    assert not settled(lens(4.0, 2.0), lens(4.2, 2.0))      # 20 standard errors: taken, tested again
    assert settled(lens(4.2, 2.0), lens(4.15, 2.02))        # 5 and 2: the one-step estimate
    assert settled.mean is None                              # the point reached is the result


def test_gains_of_one_render_and_of_a_pair():
    from thinlens.fitting import gains
    rng = np.random.default_rng(7)
    base = rng.random((40, 50, 3)) + 0.5
    weight = np.ones((40, 50, 1))
    weight[:5] = 0.0
    target = base * np.array([1.1, 0.9, 1.0])
    assert np.allclose(gains(base, target, weight), [1.1, 0.9, 1.0])
    assert np.allclose(gains(np.stack([base, base]), target, weight), [1.1, 0.9, 1.0])
    # a channel without signal keeps gain 1
    dark = base.copy()
    dark[..., 2] = 0.0
    assert gains(dark, target, weight)[2] == 1.0 and gains(np.stack([dark, dark]), target, weight)[2] == 1.0
    # noisy renders: the pair's cross product carries no noise variance; least squares on one render would
    # (sum I^2 = |E I|^2 + Var), a bias of Var / |E I|^2 = 0.3^2 / E[base^2] ~ 8% here
    sd = 0.3
    noisy = base[None] + sd * rng.standard_normal((2,) + base.shape)
    g_pair = gains(noisy, target, weight)
    se = sd * math.sqrt(2) / math.sqrt(weight.sum()) / np.sqrt(np.mean(base ** 2))  # ~0.003
    assert np.all(np.abs(g_pair / [1.1, 0.9, 1.0] - 1) < 5 * se), g_pair
    ls_one = np.sum(weight * noisy[0] * target, axis=(0, 1)) / np.sum(weight * noisy[0] ** 2, axis=(0, 1))
    assert np.all(ls_one / [1.1, 0.9, 1.0] < 1 - 0.04), ls_one



def test_the_lens_derivatives_with_the_exposure_profiled_out():
    """profile_gain: the derivatives of the residual w (g(θ) I(θ) - T) with g refitted at each θ (gains).

    Checked against central differences of that residual for a linear model I(θ) = B + θ D under noise
    weights, at a zero-residual target (the formula's only approximation drops a term times the residual).
    A derivative that only changes the level (D = I) is taken out whole; one that moves light about inside
    the mask (sum w I D = 0) is kept whole."""
    from thinlens.fitting import gains
    from thinlens.fitting.level import profile_gain
    rng = np.random.default_rng(3)
    B = rng.random((20, 24, 3)) + 0.5
    D = rng.standard_normal((20, 24, 3, 2))
    w = rng.random((20, 24, 1)) + 0.2
    w[:3] = 0.0
    theta = np.array([0.1, -0.2])
    image = lambda th: B + D @ th  # noqa: E731
    target = 1.3 * image(theta)
    g = gains(image(theta), target, w)
    h = 1e-5
    for pair in (True, False):  # a pair's gain (least squares) and one render's (a ratio of sums)
        gain = (lambda im: gains(np.stack([im, im]), target, w)) if pair else (lambda im: gains(im, target, w))
        resid = lambda th: w * (gain(image(th)) * image(th) - target)  # noqa: E731
        fd = np.stack([(resid(theta + h * e) - resid(theta - h * e)) / (2 * h) for e in np.eye(2)], axis=-1)
        prof_p = profile_gain(w[..., None] * g[:, None] * D, g * image(theta), w, pair=pair)
        assert np.allclose(prof_p, fd, rtol=1e-6, atol=1e-8), (pair, np.abs(prof_p - fd).max())
    prof = profile_gain(w[..., None] * g[:, None] * D, g * image(theta), w)
    assert np.allclose(profile_gain(prof, g * image(theta), w), prof)  # what is left has no level in it
    level = (w * g * image(theta))[..., None] * np.array([1.0, 2.0])  # dI/dθ ∝ I: the gain absorbs all of it
    assert np.allclose(profile_gain(level, g * image(theta), w), 0.0, atol=1e-12)
    moves = D - (np.einsum("hwc,hwck->ck", w * B, D) / np.sum(w * B * B, axis=(0, 1))[:, None]) * B[..., None]
    assert np.allclose(profile_gain(w[..., None] * moves, B, w), w[..., None] * moves)


def test_a_fitted_exposure_leaves_the_lens_no_better_determined_than_a_fixed_one():
    """Where defocus changes how much light the image holds (sky through a slit: a wider aperture lets in
    more), the fitted gain absorbs that change, and only the slit's profile is left to tell the angle.

    Fitting the exposure can only lose information on the lens. At 128 spp, seeds 0-3, the angle's stderr
    with exposure="fit" was 4.1-13x the fixed exposure's (0.93-1.33x when the gain's own derivative was
    left out of the covariance and Newton's matrix, the angle then 2.1-11.5 of those stderrs off;
    scripts/experiments/slit_exposure.py)."""
    from thinlens import suite
    scene = tl.load_scene(suite.slit(48, 32, 32))
    target = builtin_target(scene, 5.0, 8.0, spp=4096)
    kw = dict(init=(5.3, 12.8), spp=128, max_spp=128, progress=False, seed=0)
    fitted, fixed = (tl.fit(scene, target, exposure=e, **kw) for e in ("fit", "fixed"))
    assert fitted.defocus_angle_stderr > 2 * fixed.defocus_angle_stderr, (fitted.summary(), fixed.summary())
    assert abs(fixed.defocus_angle - 8.0) < 3 * fixed.defocus_angle_stderr, fixed.summary()

def test_exposure_is_a_nuisance_parameter_unless_fixed(example):
    """A target 10% brighter than the scene's renders (another renderer's exposure, a photo).

    With exposure="fit" the lens is what it is for the target itself (the gain
    estimates scale with the target; seeds 0, 1, 2 measured 0.0001, 0.04, 0.003
    standard errors apart); with exposure="fixed" the extra contrast is taken
    for less blur (measured 8.2, 5.8, 7.9 standard errors off).
    """
    scene = example("tilted_plane", width=64, height=48, spp=32)
    target = builtin_target(scene, 3.5, 2.5, spp=512)
    kw = dict(init=(3.8, 2.3), spp=32, progress=False)
    ref = tl.fit(scene, target, **kw)
    bright = tl.fit(scene, 1.1 * target, **kw)
    assert np.allclose(bright.gains, 1.1 * np.array(ref.gains), rtol=1e-3), (bright.gains, ref.gains)
    assert abs(bright.focus_dist - ref.focus_dist) < 0.1 * ref.focus_dist_stderr
    assert abs(bright.defocus_angle - ref.defocus_angle) < 0.1 * ref.defocus_angle_stderr
    fixed = tl.fit(scene, 1.1 * target, exposure="fixed", **kw)
    z = max(abs(fixed.focus_dist - 3.5) / fixed.focus_dist_stderr, abs(fixed.defocus_angle - 2.5) / fixed.defocus_angle_stderr)
    print(f"exposure fixed, target x1.1: {z:.1f} standard errors off")
    assert z > 4, fixed.summary()
    with pytest.raises(ValueError, match="exposure"):
        tl.fit(scene, target, exposure="auto", **kw)


def test_blur_score_test_is_null_on_noise_and_flags_a_depth_independent_blur():
    """thinlens.fitting.blur_misfit on synthetic pairs: a smooth image, two noisy renders of it.

    (With a real lens the defocus Jacobian takes up the part of the Laplacian that defocus can
    explain; on a single fronto-parallel plane that is all of it, and the test has no power.)

    Null: the target is the image itself (plus its own noise); |z| stays within 4 over 6 seeds
    (a standard normal: under 1e-4 beyond; measured -1.29..+0.73). A target blurred by a Gaussian of
    variance 0.3 px^2 (one explicit heat step): z far below -BLUR_Z (measured -13.8), and the
    one-step estimate of the variance near 0.3 (measured 0.300).
    """
    from thinlens.fitting.diagnostics import blur_misfit, laplacian
    BLUR_Z = tl.FitConfig().blur_z
    h, w = 96, 128
    y, x = np.mgrid[0:h, 0:w] / 1.7  # detail at a few pixels, as the examples' textures
    base = (1.0 + 0.5 * np.sin(x) * np.cos(1.3 * y) + 0.3 * np.sin(2.1 * x + 0.7 * y))[..., None] * [1.0, 0.8, 0.6]
    J = np.stack([np.gradient(base, axis=1), np.gradient(base, axis=0)], axis=-1)  # two directions, not the Laplacian's
    weight = np.ones((h, w, 1))
    zs = []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        Ia, Ib, T = (base + 0.02 * rng.standard_normal(base.shape) for _ in range(3))
        zs.append(blur_misfit(J, J, Ia - T, Ib - T, Ia, Ib, weight)[0])
    assert max(map(abs, zs)) < 4, zs
    s_true = 0.3
    blurred = base + 0.5 * s_true * laplacian(base)
    rng = np.random.default_rng(11)
    Ia, Ib = (base + 0.02 * rng.standard_normal(base.shape) for _ in range(2))
    T = blurred + 0.02 * rng.standard_normal(base.shape)
    z, s2 = blur_misfit(J, J, Ia - T, Ib - T, Ia, Ib, weight)
    assert z < -BLUR_Z and abs(s2 / s_true - 1) < 0.3, (z, s2)


def test_a_target_with_a_wider_pixel_filter_is_flagged():
    """box_wall at 128x96, the target rendered with a Gaussian pixel filter, the scene's is box.

    The fit takes the extra, depth-independent blur for defocus (+23% on the angle,
    scripts/experiments/target_mismatch.py); its score test must say so. Measured z: -7.6 blind
    (target_mismatch.py), -7.6 and -7.0 here (fit seeds 0 and 1); the box-filter target: -0.2, +0.3.
    """
    from thinlens.camera import camera_dict, with_sensor
    scene = tl.load_scene(example_path("box_wall"), width=128, height=96, spp=64)
    film = {"type": "hdrfilm", "width": 128, "height": 96, "rfilter": {"type": "gaussian"}}
    tl.set_lens(scene, focus_dist=8.0, defocus_angle=2.0)
    target = np.array(mi.render(with_sensor(scene, camera_dict(scene, "thinlens", film=film)), spp=1024, seed=5),
                      dtype=np.float32)
    r = tl.fit(scene, target, init=(8.5, 2.2), spp=64, progress=False)
    assert any(w.startswith("blur: the target is blurrier") for w in r.warnings), (r.warnings, r.message)
    ok = tl.fit(scene, builtin_target(scene, 8.0, 2.0, spp=1024, seed=5), init=(8.5, 2.2), spp=64, progress=False)
    assert not any(w.startswith("blur:") for w in ok.warnings), (ok.warnings, ok.message)


def test_noise_covariance_leaves_out_the_misfit_that_the_sandwich_carries():
    from thinlens.fitting.uncertainty import covariance_of_pair, monte_carlo_covariance
    rng = np.random.default_rng(3)
    h, w = 64, 64
    J = rng.normal(size=(h, w, 3, 2))
    noise = 0.01
    # far from the root: a systematic residual that varies from cluster to cluster
    systematic = np.sin(np.arange(h)[:, None, None] / 5.0) * np.ones((h, w, 3))
    covs = []
    for r_sys in (0.0 * systematic, systematic):
        ra = r_sys + noise * rng.normal(size=(h, w, 3))
        rb = r_sys + noise * rng.normal(size=(h, w, 3))
        Ja = J + 0.01 * rng.normal(size=J.shape)
        Jb = J + 0.01 * rng.normal(size=J.shape)
        covs.append((covariance_of_pair(Ja, Jb, ra, rb)[0], monte_carlo_covariance(Ja, Jb, ra, rb)))
    (sand0, noise0), (sand1, noise1) = covs
    # at the root the two agree; off it the sandwich grows by the misfit, the noise part barely.
    # Over seeds 0-7 of this set-up: noise0 / sand0 0.69-1.39, sand1 / sand0 5100-16300, and
    # noise1 / noise0 1.04-2.07 (the Jacobians' noise times the systematic residual is noise too)
    assert np.allclose(np.diag(noise0), np.diag(sand0), rtol=0.5)
    assert np.all(np.diag(sand1) > 100 * np.diag(sand0))
    assert np.all(np.diag(noise1) < 5 * np.diag(noise0))


def test_noise_weights_shrink_the_stderr_where_the_noise_is_uneven():
    """FitConfig(noise_weights=True) on the tilted plane (256x192, 64 spp, from init): the stderr over the
    flat fit's was 0.74-0.77 (focus_dist) and 0.79-0.81 (defocus_angle) over target seeds 4242 and 777 and
    fit seeds 0 and 1, each estimate within 1.8 of its stderrs; the bound 0.9 leaves that spread 5x."""
    scene = tl.load_scene(example_path("tilted_plane"), spp=64)  # 256x192: at 128x96 the ratio was 0.8-0.9
    truth = (3.5, 2.5)
    target = builtin_target(scene, *truth, spp=2048)
    flat = tl.fit(scene, target, init=(3.6, 2.4), progress=False, config=tl.FitConfig(precision=None))
    weighted = tl.fit(scene, target, init=(3.6, 2.4), progress=False,
                      config=tl.FitConfig(precision=None, noise_weights=True))
    assert flat.weights == "flat" and weighted.weights == "noise" and weighted.weights_gap_z is not None
    for r in (flat, weighted):
        assert r.status == "converged"
        assert abs(r.focus_dist - truth[0]) < 4 * r.focus_dist_stderr
        assert abs(r.defocus_angle - truth[1]) < 4 * r.defocus_angle_stderr
    assert weighted.focus_dist_stderr < 0.9 * flat.focus_dist_stderr
    assert weighted.defocus_angle_stderr < 0.9 * flat.defocus_angle_stderr


def test_final_stage_starts_at_the_fewest_spp_that_the_refinement_predicts_for_the_goal():
    """first_spp: spp/4 x 2^k below the fit's spp, the first whose predicted stderrs (the refinement's Monte Carlo
    variances, renders of spp/8, scaled as 1/spp) are within spp_margin of the goal; the fit's spp where spp was
    given, where nothing is predicted, or where no lower spp meets it."""
    from types import SimpleNamespace

    from thinlens.fitting.config import FitConfig
    from thinlens.fitting.stages import first_spp
    stages = SimpleNamespace(paired=True, blur=False)
    lens = np.array([4.0, 2.0])

    def at(rel_se_at_8, *, given=False, **cfg):
        p = SimpleNamespace(spp=64, spp_given=given, config=FitConfig(**cfg))
        return first_spp(p, stages, (lens, (np.asarray(rel_se_at_8) * lens) ** 2))
    # goal 0.5%, margin 0.7: 0.35%; a render of s spp has the variance of 8 spp x 8 / s
    assert at([0.001, 0.0045]) == 16           # 0.45% at 8 spp: 0.32% at 16
    assert at([0.001, 0.006]) == 32            # 0.42% at 16, 0.30% at 32
    assert at([0.009, 0.001]) == 64            # 0.45% at 32: not below the fit's spp
    assert at([0.001, 0.0045], given=True) == 64
    assert at([0.001, 0.0045], spp_margin=0.0) == 64
    assert at([0.001, 0.0045], precision=None) == 64
    assert first_spp(SimpleNamespace(spp=64, spp_given=False, config=FitConfig()), stages, None) == 64
    with pytest.raises(ValueError, match="spp_margin"):
        FitConfig(spp_margin=1.5)


def test_the_target_is_taken_for_the_limit_only_when_two_rounds_in_a_row_find_it():
    """_next_spp: a round whose stderr split puts the target's own noise above 3/4 of the variance sends the next
    round to 4x its spp; the fit stops there, with the warning, only if the round before found the same (one
    round's split is a difference of two estimates from one pair). Else the spp predicted for 0.9x the goal."""
    from types import SimpleNamespace

    from thinlens.fitting.config import FitConfig
    from thinlens.fitting.stages import _next_spp
    lens = np.array([4.0, 2.0])
    def at(mc_share, before, spp=256, rel=0.01):  # stderrs of 1%, against a goal of 0.5%
        var = (rel * lens) ** 2
        stages = SimpleNamespace(blur=False, coords=SimpleNamespace(to_lens_np=lambda z: lens))
        run = SimpleNamespace(pair_covariance=lambda full, at: (np.diag(var), None),
                              noise_covariance=lambda full: np.diag(mc_share * var))
        p = SimpleNamespace(config=FitConfig(precision=0.005), max_spp=4096, warnings=[])
        return _next_spp(None, None, stages, p, run, spp, before), p.warnings

    (nxt, limited), warned = at(0.1, before=False)
    assert (nxt, limited, warned) == (1024, True, [])
    (nxt, limited), warned = at(0.1, before=True)
    assert (nxt, limited) == (None, True)
    assert len(warned) == 1 and warned[0].startswith("precision: the target's own noise limits focus_dist"), warned
    # the renders' noise: the spp predicted for 0.9 x the goal, mc spp / (goal - own), 2x or 4x
    (nxt, limited), warned = at(0.9, before=True)  # 0.9 / (0.2025 - 0.1) = 8.8x: 4x
    assert (nxt, limited, warned) == (1024, False, [])
    (nxt, limited), _ = at(0.9, before=True, rel=0.006)  # 0.324 / (0.2025 - 0.036) = 1.95x: 2x
    assert (nxt, limited) == (512, False)
    (nxt, limited), _ = at(0.1, before=False, spp=4096)  # no room left under max_spp
    assert (nxt, limited) == (None, True)


def test_a_target_noisier_than_the_renders_stops_the_precision_rounds_with_a_warning():
    """A 4-spp target from the built-in thinlens (tilted plane, 48x32): more renders cannot bring the stderrs near
    the 0.5% goal. Over target seeds 4242 and 7 and fit seeds 0-2: two final rounds (64 and 256 spp), both finding
    the target the limit, then the warning; stderrs 4.5-5.7% / 6.3-8.3%, each estimate within 1.2 of its stderrs."""
    scene = tl.load_scene(example_path("tilted_plane"), width=48, height=32, spp=16)
    target = builtin_target(scene, 3.5, 2.5, spp=4)
    r = tl.fit(scene, target, init=(3.6, 2.4), progress=False, precision=0.005, max_spp=1024, seed=0)
    rounds = sorted({h["stage"] for h in r.history if h["stage"].startswith("final")})
    assert rounds == ["final", "final1"] and r.spp == 256, (rounds, r.spp)
    assert any(w.startswith("precision: the target's own noise limits") for w in r.warnings), r.warnings
    assert not r.precision_met and r.status == "converged"
    assert r.defocus_angle_stderr > 0.02 * r.defocus_angle  # the target's noise, reported, not hidden
    assert abs(r.focus_dist - 3.5) < 3 * r.focus_dist_stderr
    assert abs(r.defocus_angle - 2.5) < 3 * r.defocus_angle_stderr
