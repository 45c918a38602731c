"""fit(jacobian="auto"): the trial that picks the precision rounds' Jacobian (thinlens.fitting.choice)."""
import math

import numpy as np
import pytest

import thinlens as tl
from thinlens import suite
from thinlens.fitting.choice import BREAD_NOISE, JacobianTrial, best, bread_noise, first_order, revise


def test_first_order_is_unbiased_and_at_the_gauss_markov_bound_for_the_model_derivative():
    """With J = D and white noise of variance s, first_order is s (D^T D)^-1 (the bound); a J that misses part
    of D (its second parameter's signal on half the pixels, as AD misses a shadow's) is above it; from noisy
    pairs (each product of independent halves) the mean is the noise-free value within its Monte Carlo error."""
    rng = np.random.default_rng(0)
    D = rng.normal(size=(16, 12, 3, 2))
    s = np.full((16, 12, 3), 0.04)
    bound = 0.04 * np.linalg.inv(np.einsum("hwck,hwcl->kl", D, D))
    assert np.allclose(first_order((D, D), (D, D), s), bound)
    J = D.copy()
    J[:8, ..., 1] = 0.0
    missed = first_order((J, J), (D, D), s)
    # measured 2.09x the bound on the second parameter
    assert np.all(np.linalg.eigvalsh(missed - bound) > -1e-12) and missed[1, 1] > 1.5 * bound[1, 1]
    draws = []
    for _ in range(400):
        Ja, Jb, Da, Db = (x + rng.normal(scale=0.5, size=x.shape) for x in (J, J, D, D))
        draws.append(first_order((Ja, Jb), (Da, Db), s)[1, 1])
    # the ratio estimate A^-1 B A^-T is unbiased to first order: measured +0.03%, against 4 standard errors
    # of the 400 draws' mean (1.45%)
    assert abs(np.mean(draws) / missed[1, 1] - 1) < 4 * np.std(draws) / math.sqrt(len(draws)) / missed[1, 1]


def _trial(method, seconds, own, first, second):
    return JacobianTrial(method, 64, seconds, (own, own), (first, first), (second, second))


def test_the_sooner_to_the_goal_is_picked_and_a_goal_out_of_reach_goes_to_the_nearest():
    goal = 1e-5
    quiet = _trial("ad", 1.0, 0.0, 4e-5, 0.0)       # 4x its spp to the goal
    noisy = _trial("flow", 1.5, 0.0, 1e-6, 1.6e-4)  # 1/spp^2: 4x too (sqrt(1.6e-4 / 1e-5) ~ 4.1)
    assert quiet.spp_factor(goal) == pytest.approx(4.0)
    assert noisy.spp_factor(goal) == pytest.approx(4.1, abs=0.1)
    assert best([quiet, noisy], goal, 16) == 0                       # equal spp, quiet is cheaper a sample
    assert best([noisy, _trial("ad", 1.0, 0.0, 4e-4, 0.0)], goal, 16) == 0  # 40x: beyond the budget
    lossy = _trial("ad", 1.0, 2e-5, 1e-5, 0.0)                         # its target part alone misses the goal
    assert lossy.spp_factor(goal) == math.inf
    assert best([lossy, noisy], goal, 16) == 1
    far = _trial("flow", 1.0, 3e-5, 1e-5, 0.0)
    assert best([lossy, far], goal, 16) == 0                           # neither reaches it: the nearer
    assert best([_trial("ad", 1.0, 0.0, math.inf, 0.0), _trial("flow", 1.0, 0.0, math.inf, 0.0)], goal, 16) == 0
    assert quiet.spp_factor(1.0) == 1.0                                # met already: at least 1


def test_a_round_noisier_than_its_trial_scales_the_trial_and_chooses_again():
    """A later round's measured variance above the trial's prediction at its spp scales the chosen method's
    trial up to it and the choice is made again. Up to TRIAL_ERROR the excess is taken as common (the other
    method's unmeasured trial scaled alike: interior_area's AD round at 256 spp measured 2.9x its trial, and
    without that the fit switched to flow for a round); beyond it the method's own (flow on shapes_huge:
    1248x at 1024 spp). A round within the prediction, or with no measurement, changes nothing."""
    goal = 1e-5
    ad = _trial("ad", 1.0, 0.0, 4e-5, 0.0)              # 4x its spp to the goal
    fast = _trial("flow", 0.5, 0.0, 1e-5, 1.6e-4)
    assert best([ad, fast], goal, 64) == 1               # flow chosen: 0.5 x ~4.5 against 1.0 x 4
    pred = fast.variance(16.0)
    m, up = revise([ad, fast], "flow", 1248.0 * pred, 16 * 64, goal, 64)
    assert m == "ad" and up.method == "flow" and up.scaled == pytest.approx(1248.0) and up.at_spp == 1024
    assert np.allclose(up.variance(16.0), 1248.0 * pred)
    assert revise([ad, fast], "flow", 13.0 * pred, 1024, goal, 64)[0] == "flow"  # 2.4x beyond the common 5.4
    assert revise([ad, fast], "flow", 0.9 * pred, 1024, goal, 64) == ("flow", None)
    assert revise([ad, fast], "flow", np.full(2, np.nan), 1024, goal, 64) == ("flow", None)
    near = _trial("flow", 1.1, 0.0, 4e-5, 0.0)          # 4.4 against ad's 4: ad chosen
    assert best([ad, near], goal, 64) == 0
    m, up = revise([ad, near], "ad", 2.9 * ad.variance(4.0), 256, goal, 64)
    assert m == "ad" and up.scaled == pytest.approx(2.9)
    # the newest trial of a method stands: a second round scales the scaled one, not the first
    m2, up2 = revise([ad, near, up], "ad", 2.0 * up.variance(16.0), 1024, goal, 64)
    assert up2.method == "ad" and up2.scaled == pytest.approx(5.8)
    inf = revise([ad, fast], "flow", np.array([np.inf, 1.0]), 256, goal, 64)
    assert inf[0] == "ad" and not math.isfinite(inf[1].spp_factor(goal))


def test_bread_noise_tells_a_known_gauss_newton_matrix_from_a_noisy_one_and_gates_the_choice():
    """A smooth Jacobian with little noise has a bread known to a few percent; one whose first column is mostly
    noise (flow's focus_dist on a blur of tens of px) is beyond BREAD_NOISE or not positive definite, and
    :func:`best` then keeps the first trial however fast the other's prediction. Measured at seeds 0-2: 0.005,
    0.012-0.017, and infinite (twice) or 32."""
    rng = np.random.default_rng(1)
    yy, xx = np.mgrid[0:48, 0:64] / 16.0
    D = np.stack([np.sin(xx + yy), np.cos(2 * xx - yy)], -1)[:, :, None, :].repeat(3, 2)  # (48, 64, 3, 2)
    quiet = [D + rng.normal(scale=0.1, size=D.shape) for _ in range(2)]
    assert bread_noise(*quiet) < 0.1
    noisier = [D + rng.normal(scale=0.4, size=D.shape) for _ in range(2)]
    assert bread_noise(*quiet) < bread_noise(*noisier) < BREAD_NOISE
    lost = [x.copy() for x in noisier]
    for x in lost:
        x[..., 0] = 0.05 * D[..., 0] + rng.normal(scale=1.0, size=D.shape[:-1])
    assert bread_noise(*lost) > BREAD_NOISE
    goal = 1e-5
    ad = _trial("ad", 1.0, 0.0, 4e-5, 0.0)
    fast = _trial("flow", 0.5, 0.0, 1e-5, 1.6e-4)
    assert best([ad, fast], goal, 64) == 1
    gated = JacobianTrial("flow", 64, 0.5, (0.0, 0.0), (1e-5, 1e-5), (1.6e-4, 1.6e-4), bread_noise=0.97)
    assert best([ad, gated], goal, 64) == 0
    slow_first = JacobianTrial("ad", 64, 9.0, (0.0, 0.0), (4e-5, 4e-5), (0.0, 0.0), bread_noise=math.inf)
    assert best([slow_first, fast], goal, 64) == 1       # the first is eligible whatever its bread, not chosen


def test_a_fit_that_meets_its_goal_at_once_measures_nothing_and_a_method_given_is_kept():
    scene = tl.load_scene(tl.scenes.example_path("tilted_plane"), width=32, height=24, spp=8)
    tl.set_lens(scene, focus_dist=4.0, defocus_angle=3.0)
    target = tl.render(scene, focus_dist=4.0, defocus_angle=3.0, spp=256, seed=5)
    r = tl.fit(scene, target, init=(4.2, 2.8), spp=8, precision=0, progress=False, max_steps=5, jacobian="auto")
    assert r.jacobian == "ad" and r.jacobian_trials == []
    r = tl.fit(scene, target, init=(4.2, 2.8), spp=8, precision=0, progress=False, max_steps=5, jacobian="flow")
    assert r.jacobian == "flow" and r.jacobian_trials == []
    with pytest.raises(ValueError, match="jacobian.*'fast'"):
        tl.fit(scene, target, jacobian="fast", progress=False)


@pytest.mark.slow
def test_on_hard_shadows_the_trial_picks_flow_which_carries_them():
    """The hard-shadow case of the suite (a point light, slats out of view: the ground's shadows carry most of
    the blur signal). The AD Jacobian has no shadow edges: the fit with it alone ended at 1024 spp (stderr
    0.43% / 0.40%), with flow at 256 (0.20% / 0.29%). The trial picked flow at seeds 0-3: the target's part
    of AD's variance was 1.2-42x flow's, and its renders' part 0.8-4x at the trial's 64 spp but 3-18x in the
    part that falls as 1/spp (flow's is mostly its Jacobian's noise times the renders', as 1/spp^2); each fit
    ended at 256 spp, |z| < 0.9."""
    scene, target, _ = suite.scene_and_target(suite.case("shadow_point"))
    r = tl.fit(scene, target, precision=0.005, seed=0, progress=False, jacobian="auto")
    by = {t["method"]: t for t in r.jacobian_trials}
    assert set(by) == {"ad", "flow"}, r.jacobian_trials
    assert all(t["seconds"] > 0 and all(map(math.isfinite, t["rel_own"] + t["rel_first"] + t["rel_second"]))
               for t in by.values()), r.jacobian_trials
    assert r.jacobian == "flow" and r.converged, (r.summary(), r.jacobian_trials)
    assert any(s["stage"] == "choose" and s["renders"] == 4 for s in r.stages), r.stages
    z = ((r.focus_dist - 3.5) / r.focus_dist_stderr, (r.defocus_angle - 2.5) / r.defocus_angle_stderr)
    assert max(map(abs, z)) < 4, (z, r.summary())


def test_on_a_blur_of_tens_of_pixels_flow_is_not_switched_to():
    """shapes_huge (20 deg: flow's focus_dist column mostly noise at the trial's spp): flow's pair does not know
    its Gauss-Newton matrix (bread noise beyond BREAD_NOISE or infinite), so the trial keeps ad whatever flow's
    predicted variance. At full size and 64 spp flow's bread noise measured inf, 21.8 and 0.97 over 3 pairs
    (scripts/experiments/bread_noise.py). Here, at half size, seeds 0-7: 8.6, inf, 18.0, 0.38, 1.04, inf, 1.17,
    1.32; at seed 3 (0.38) the trial picked flow: there the next round's check (:func:`revise`) is the guard."""
    from thinlens.fitting.choice import choose
    from thinlens.fitting.level import Level
    from thinlens.fitting.run import Run
    from thinlens.fitting.scene import choose_integrator
    c = suite.case("shapes_huge")
    scene, target, _ = suite.scene_and_target(c, scale=2, target_spp=1024)
    level = Level(scene, np.asarray(target, np.float64), np.ones(target.shape[:2] + (1,)), 1, True)
    integ, _ = choose_integrator(scene)
    method, trials = choose(level, c.truth, ("ad", "flow"), integrator=integ, edges=True, seed=0, spp=64,
                            run=Run(False), goal=(0.9 * c.precision) ** 2, max_factor=c.max_spp / 64)
    by = {t.method: t for t in trials}
    assert by["flow"].bread_noise > BREAD_NOISE, by["flow"]
    assert method == "ad"
