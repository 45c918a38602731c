"""Twins: the lens that blurs the scene's depths alike, found on the blur profile and refined by the fit."""
import math

import mitsuba as mi
import numpy as np

import thinlens as tl
from thinlens.camera import builtin_twin
from thinlens.fitting.twins import blur_profile, twins
from thinlens.scenes import example_path


def test_two_depths_have_the_analytic_twin_and_back():
    """Depths 5 and 10, lens (8, 2 deg): blurs 0.6 t and 0.2 t (t = tan 1 deg). The V through them with its apex
    outside the depths: (1 - r) / (1/5 - r/10) = 20 with r = 3, aperture tan 0.2 t. The scan's step in inverse focus
    is 1.7e-4, 0.3% of 1/20: hence the 1% bound."""
    depths = np.r_[np.full(50, 5.0), np.full(50, 10.0)]
    (tw,) = twins(depths, 8.0, 2.0)
    assert abs(tw.focus_dist / 20.0 - 1) < 0.01, tw
    assert abs(math.tan(math.radians(tw.defocus_angle) / 2) / (0.2 * math.tan(math.radians(1.0))) - 1) < 0.01, tw
    assert tw.misfit < 0.01
    assert np.allclose(blur_profile([5.0, 10.0], tw.focus_dist, tw.defocus_angle),
                       blur_profile([5.0, 10.0], 8.0, 2.0), rtol=0.02)
    (back,) = twins(depths, tw.focus_dist, tw.defocus_angle)
    assert abs(back.focus_dist / 8.0 - 1) < 0.01 and abs(back.defocus_angle / 2.0 - 1) < 0.01, back


def test_a_spread_of_depths_or_a_single_one_has_no_twin():
    """A tilted plane's depths (1.4 to 10.6) determine the V: no other lens is within 20%. One depth determines
    only the V's height: every focus fits it exactly, so there is no minimum to name (the fit calls it undetermined)."""
    assert twins(np.linspace(1.4, 10.6, 500), 3.5, 2.5) == []
    assert twins(np.full(100, 5.0), 3.0, 3.0) == []


def test_a_fit_started_in_the_twin_basin_ends_at_the_truth():
    """box_wall, truth (8, 2), started at (16, 1) beside its twin near (17.4, 0.54) across the box: the twin's
    twin is refined too, and the corrected loss picks the truth. (Before twins were refined, this start ended at
    (17.07, 0.547), 'converged'.) At 96x72 and 64 spp, over target seeds 4242, 777 and 31337, the fit's stderr
    was 0.17% (focus_dist) and 0.40% (defocus_angle), its errors within 1.7 stderr, as the blind fit's from the
    same targets; the bound is 4 of the reported stderrs, the test of test_fit's occlusion scenes."""
    scene = tl.load_scene(example_path("box_wall"), width=96, height=72, spp=64)
    tl.set_lens(scene, focus_dist=8.0, defocus_angle=2.0)
    target = np.array(mi.render(builtin_twin(scene), spp=1024, seed=4242), dtype=np.float32)
    tl.set_lens(scene, focus_dist=10.0, defocus_angle=0.0)
    r = tl.fit(scene, target, init=(16.0, 1.0), spp=64, progress=False)
    assert r.status == "converged", r.summary()
    assert "twin" in [s["stage"] for s in r.stages], r.stages
    for v, se, t in ((r.focus_dist, r.focus_dist_stderr, 8.0), (r.defocus_angle, r.defocus_angle_stderr, 2.0)):
        assert abs(v - t) < 4 * se, r.summary()
