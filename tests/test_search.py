"""The fit's global stage (thinlens.fitting.search): windows, noise-corrected scores and their noise, the pass rule."""
import math

import numpy as np
import pytest

import thinlens as tl
from thinlens import suite
from thinlens.fitting.search import Scores, SearchConfig, choose_windows, grid_reach


def test_windows_equal_the_same_pixels_of_full_renders(example):
    """render_windows draws each pixel's own random numbers: the windows are crops of render() at one seed.

    Measured at 96x72, 8 spp: RMSE 2.7e-7 to 3.7e-7 against pixel values of ~0.1 (float rounding of the
    film position); a sample crossing a silhouette could differ, none did.
    """
    from thinlens.render import render_windows
    scene = example("box_wall", width=96, height=72, spp=8)
    lenses, wins = [(4.0, 2.0), (9.0, 0.5)], [(0, 0), (80, 56), (40, 30)]
    got = render_windows(scene, lenses, wins, (16, 16), spp=8, seed=3)
    for k, (f, a) in enumerate(lenses):
        full = tl.render(scene, focus_dist=f, defocus_angle=a, spp=8, seed=3)
        ref = np.stack([full[y:y + 16, x:x + 16] for x, y in wins])
        assert np.sqrt(np.mean((got[k] - ref) ** 2)) < 1e-5 * max(1.0, float(ref.std()) * 10)
        assert np.mean(np.abs(got[k] - ref) > 1e-4) < 2e-3
    with pytest.raises(ValueError, match="leaves"):
        render_windows(scene, lenses, [(90, 0)], (16, 16), spp=8)


def test_score_gap_is_a_standard_normal_where_two_lenses_fit_alike():
    """The difference's standard error from one pair: z of two equally good lenses, over 400 draws, sd ~1.

    Simulated residuals: a common misfit m, render noise sigma per pixel, with common random numbers
    (the two lenses' noise correlated 0.8). The formula's z had sd 0.99-1.05 over seeds 0-3; bound 0.8-1.25.
    """
    rng = np.random.default_rng(0)
    P, C, zs = 600, 3, []
    m = 0.05 * rng.normal(size=(P, C))
    for _ in range(400):
        base = rng.normal(size=(2, P, C))
        own = rng.normal(size=(2, 2, P, C))
        r = np.stack([m + 0.1 * (0.8 * base + 0.6 * own[i]) for i in range(2)])  # (lens, half, P, C)
        zs.append(Scores([(1, 1), (2, 2)], 4, r, P * C).gap(0, 1))
    assert 0.8 < np.std(zs) < 1.25 and abs(np.mean(zs)) < 0.2, (np.std(zs), np.mean(zs))


def test_windows_cover_every_depth_band_and_the_most_structure(example):
    scene = example("box_wall", width=128, height=96, spp=8)
    target = tl.render(scene, focus_dist=6.0, defocus_angle=2.0, spp=16).astype(np.float64)
    weight = np.ones(target.shape[:2] + (1,))
    wins, side = choose_windows(scene, target, weight, SearchConfig(window_fraction=0.25))
    assert side == 16 and len(wins) == round(0.25 * 48)
    assert all(0 <= x <= 128 - 16 and 0 <= y <= 96 - 16 for x, y in wins)
    weight[:, :64] = 0  # a mask: windows only where every pixel is used
    wins, _ = choose_windows(scene, target, weight, SearchConfig())
    assert all(x >= 64 for x, _ in wins)


def test_racing_reach_counts_grid_steps_from_the_best():
    shape = (4, 5)
    assert grid_reach([7], 7, shape) == 0
    assert grid_reach([6, 7, 12], 7, shape) == 1
    assert grid_reach([7, 19], 7, shape) == 2


def test_zoom_rounds_leave_out_a_start_that_noise_rules_out_but_hand_it_on():
    """A start whose best zoom point is beyond z standard errors of the best start's is not zoomed again.

    Windows of a linear image model I(lens) = T + (f - 4) P1 + (a - 2) P2 + noise (common random numbers:
    the noise depends on the seed, not the lens); one start near the truth, one far off.
    """
    from types import SimpleNamespace

    from thinlens.fitting import Coords
    from thinlens.fitting.search import SearchResult, Windows, _zoom
    rng = np.random.default_rng(0)
    side, n_win = 8, 4
    target = rng.uniform(0.2, 0.8, (n_win * side, side, 3))
    p1, p2 = rng.standard_normal((2, n_win, side, side, 3)) * 0.05

    def windows(lenses, origins, size, seed, spp):
        noise = np.random.default_rng(seed).standard_normal((n_win, side, side, 3)) * 0.01
        t = target.reshape(n_win, side, side, 3)
        return np.stack([t + (f - 4.0) * p1 + (a - 2.0) * p2 + noise for f, a in lenses])
    w = Windows(None, [(0, 0)] * n_win, side, target, np.ones(target.shape[:2] + (1,)), False,
                SimpleNamespace(windows=windows))
    coords, cfg = Coords(z_ref=4.0), SearchConfig()
    starts = [coords.to_internal(4.1, 2.1), coords.to_internal(12.0, 0.6)]
    result = SearchResult([], w, math.inf, cfg.spp)
    h = np.array([0.05, 0.2])
    out, live, _ = _zoom(w, starts, [True, True], h, coords, cfg, 7, None, result, "zoom")
    assert live == [True, False]
    out2, live2, _ = _zoom(w, out, live, h / 2, coords, cfg, 8, None, result, "zoom")
    assert [n for _, n, _ in result.rounds] == [50, 25]   # the far start's grid is not rendered again
    assert len(out2) == 2 and np.array_equal(out2[1], out[1]) and live2 == [True, False]
    f, a = coords.to_lens_np(out2[0])
    assert abs(f - 4.0) < 0.15 and abs(a - 2.0) < 0.15


def test_search_config_refuses_bad_values():
    with pytest.raises(ValueError, match="window_fraction"):
        SearchConfig(window_fraction=0)
    with pytest.raises(ValueError, match="max_spp"):
        SearchConfig(spp=8, max_spp=4)
    with pytest.raises(ValueError, match="precision"):
        tl.FitConfig(precision=2.0)


@pytest.mark.slow
def test_path_traced_scene_is_found_blind_and_converges():
    """The suite's garden (path depth 3, sky + sun) at 80x60: the fit that ended at the no-blur corner.

    At 160x120 the suite measured +0.01% / +0.23% (0.0 / 0.7 stderr). Here the pass rule itself:
    within max(0.5%, 3 stderr), status converged, never converged beyond 4 stderr.
    """
    c = suite.case("garden_path")
    scene, target, blur = suite.scene_and_target(c, scale=2, target_spp=1024)
    r = tl.fit(scene, target, progress=False, precision=0.02)
    assert r.status == "converged", r.summary()
    assert suite.verdict(c, r, 0.02) == "pass", r.summary()
    assert r.stages[0]["stage"] == "search" and r.corner_z > 3


def test_near_pinhole_target_is_undetermined_not_converged():
    c = suite.case("pinhole")
    scene, target, blur = suite.scene_and_target(c, scale=4, target_spp=512)
    assert blur < 0.1
    r = tl.fit(scene, target, progress=False, spp=16, precision=0)
    assert r.status == "undetermined", r.summary()
    assert any(w.startswith("focus_dist") for w in r.warnings), r.warnings
