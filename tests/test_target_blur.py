"""target_filter="estimate": the target's unknown pixel filter, a Gaussian blur of the box pixel fitted beside the lens.

The joint step and its covariance are checked on a synthetic linear problem
(where the truth is known exactly and the noise can be redrawn); the whole
route on a rendered scene with depth, with Blender's default filter, through
the command line.
"""
import contextlib
import dataclasses
import io
import json
import math

import numpy as np
import pytest

import thinlens as tl
from thinlens.camera import with_target_filter
from thinlens.filters import parse
from thinlens.fitting.config import FitConfig
from thinlens.fitting.diagnostics import blur_columns, blur_step, laplacian, spectral_laplacian
from thinlens.fitting.target_blur import BORDER_PX, _inner, _next_blur, blurred_box, check_target_filter
from thinlens.scenes import example_path


def smooth_field(rng, h, w, c, k=3):
    """A random image smooth over ~k px (box-blurred white noise), so that its Laplacian is meaningful."""
    x = rng.standard_normal((h + 2 * k, w + 2 * k, c))
    for _ in range(2):
        x = sum(np.roll(x, d, axis=0) for d in range(-k, k + 1)) / (2 * k + 1)
        x = sum(np.roll(x, d, axis=1) for d in range(-k, k + 1)) / (2 * k + 1)
    return x[k:-k, k:-k]


def synthetic(rng, truth, noise=0.02, parallel=False, h=48, w=64, c=3):
    """Two noisy renders and Jacobians of a linear model, and a target at lens offset truth[:2] and blur truth[2]."""
    X = smooth_field(np.random.default_rng(1), h, w, c) + 1.0
    J = np.stack([smooth_field(np.random.default_rng(2), h, w, c), smooth_field(np.random.default_rng(3), h, w, c)], -1)
    D = 0.5 * spectral_laplacian(X)  # the derivative blur_columns computes
    if parallel:  # the blur direction a lens direction: a single depth
        J[..., 0] = D
    T = X + J @ np.asarray(truth[:2]) + truth[2] * D  # the target s blurrier, at lens offset truth[:2]
    imgs = [X + noise * rng.standard_normal(X.shape) for _ in range(2)]
    jacs = [J + noise * rng.standard_normal(J.shape) for _ in range(2)]
    weight = np.ones((h, w, 1))
    J3a, J3b = blur_columns(jacs[0], jacs[1], imgs[0], imgs[1], weight)
    return J3a, J3b, imgs[0] - T, imgs[1] - T


def test_spectral_laplacian_is_exact_where_the_stencil_falls_short():
    """cos(pi k (x + 1/2) / W) is even about both borders: its mirror extension is periodic and the spectral
    Laplacian exact (to rounding), at frequencies where the 5-point stencil is 10-40% low."""
    h, w = 24, 32
    y, x = np.mgrid[0:h, 0:w] + 0.5
    for ky, kx in ((3, 5), (10, 20)):
        f = (np.cos(np.pi * ky * y / h) * np.cos(np.pi * kx * x / w))[..., None]
        want = -((np.pi * ky / h) ** 2 + (np.pi * kx / w) ** 2) * f
        assert np.max(np.abs(spectral_laplacian(f) - want)) < 1e-9 * np.max(np.abs(want))
    stencil = np.vdot(laplacian(f)[2:-2, 2:-2], want[2:-2, 2:-2]) / np.vdot(want[2:-2, 2:-2], want[2:-2, 2:-2])
    assert 0.5 < stencil < 0.9, stencil


def test_blur_step_is_unbiased_and_its_stderr_calibrated():
    """Over 200 noise draws the joint step's mean is the truth (within 3 standard errors of the mean) and the
    spread of its s component matches the reported stderr (within 20%: 200 draws give a stderr's spread ~5%)."""
    truth = (0.02, -0.01, 0.15)
    rng = np.random.default_rng(0)
    steps = [blur_step(*synthetic(rng, truth)) for _ in range(200)]
    d = np.array([s.step for s in steps])
    sd = d.std(axis=0)
    assert np.all(np.abs(d.mean(axis=0) - truth) < 3 * sd / math.sqrt(len(d))), (d.mean(axis=0), sd)
    se = np.mean([s.stderr for s in steps])
    assert 0.8 < sd[2] / se < 1.2, (sd[2], se)
    assert np.sqrt(np.mean([s.covariance[0, 0] for s in steps])) == pytest.approx(sd[0], rel=0.2)
    assert all(s.separable > 0.5 for s in steps)


def test_blur_step_knows_a_single_depth():
    """The blur direction equal to a lens direction: nothing left to separate, and the covariance says so."""
    s = blur_step(*synthetic(np.random.default_rng(0), (0.0, 0.0, 0.1), parallel=True))
    assert s.separable < 0.02
    assert not (s.stderr < 1.0)


def test_next_blur_secant_and_evidence():
    cfg = FitConfig()
    class Step:
        def __init__(self, ds, se):
            self.step, self.stderr = np.array([0.0, 0.0, ds]), se
    assert _next_blur(0.0, Step(0.03, 0.02), None, cfg) == 0.0  # under 2 stderr: stays the box
    assert _next_blur(0.0, Step(0.1, 0.02), None, cfg) == pytest.approx(0.1)
    # steps shrinking by a half each fit: the secant goes to the limit 0.1 + 0.05 / (1 - 0.5) = 0.2
    assert _next_blur(0.1, Step(0.05, 0.02), (0.0, 0.1), cfg) == pytest.approx(0.2)
    assert _next_blur(0.1, Step(-0.5, 0.02), None, cfg) == 0.0  # s >= 0
    assert blurred_box(0.0) == "box" and blurred_box(0.04) == "blurred-box:0.2"


def test_check_target_filter():
    assert check_target_filter(None) is None and check_target_filter("estimate") == "estimate"
    assert check_target_filter("blackman-harris:1.5") == "blackman-harris:1.5"
    with pytest.raises(ValueError, match="unknown filter 'sinc'"):
        check_target_filter("sinc")


def test_border_left_out():
    m = _inner(np.zeros((24, 32, 3)), None)
    assert m.sum() == (24 - 2 * BORDER_PX) * (32 - 2 * BORDER_PX) and not m[0].any() and m[BORDER_PX, BORDER_PX]
    with pytest.raises(ValueError, match="too small"):
        _inner(np.zeros((10, 10, 3)), None)


def test_estimate_refused_on_a_filtered_film(example):
    s = example("spheres")
    import mitsuba as mi
    d = {"type": "scene", "sensor": {"type": "dr_thinlens", "film": {"type": "hdrfilm", "width": 48, "height": 32,
                                                                        "rfilter": {"type": "gaussian"}}},
         **{f"shape_{i}": sh for i, sh in enumerate(s.shapes())}}
    with pytest.raises(ValueError, match="box film"):
        tl.fit(mi.load_dict(d), np.ones((32, 48, 3)), target_filter="estimate", progress=False)


def test_blender_default_filter_estimated_through_the_cli(tmp_path):
    """A Blackman-Harris 1.5 target (Cycles' default) on the spheres (depth), through the command line: the lens
    within max(0.5%, 3 stderr), the filter's excess variance over the box (0.0893 px^2) within 3 stderr, and a
    history that starts with the box fit and ends with the filter it reports.

    No precision goal (one final stage at the scene's spp: the test's cost). Over fit seeds 0-3 on this target
    the errors were -2.1 to +0.4 stderr, the variance 0.085-0.101 (within 1.5 stderr). With the goal at 1%
    the stderrs shrink to where the blurred box's shape residue shows: the angle -0.6 to -0.9% (to -3.1
    stderr) against -0.3 to -0.45% with the filter given (docs/results.md has it at full size)."""
    truth = (6.5, 3.0)
    kw = dict(width=64, height=48, spp=32)
    scene = tl.load_scene(example_path("spheres"), **kw, focus_dist=truth[0], defocus_angle=truth[1])
    target = tl.render(with_target_filter(scene, "blackman-harris:1.5"), spp=1024, seed=7)
    path = tl.write_exr(tmp_path / "target.exr", target.astype(np.float32), {})
    out = tmp_path / "r.json"
    from thinlens.cli import run as cli_run
    from thinlens.commands.fit import main  # in-process: the same entry point as scripts/fit_focus.py
    with contextlib.redirect_stdout(io.StringIO()) as stdout:
        rc = cli_run(main, [str(example_path("spheres")), str(path), "-D", "width=64", "-D", "height=48",
                            "-D", "spp=32", "--target-filter", "estimate", "--precision", "0", "--json", str(out),
                            "--quiet"])
    assert rc == 0
    d = json.loads(out.read_text())
    assert d["status"] == "converged" and d["target_filter"].startswith("blurred-box:")
    assert "target filter: the box pixel blurred" in stdout.getvalue()
    for v, se, t in ((d["focus_dist"], d["focus_dist_stderr"], truth[0]),
                     (d["defocus_angle"], d["defocus_angle_stderr"], truth[1])):
        assert abs(v - t) <= max(0.005 * t, 3 * se), (v, se, t)
    excess = parse("blackman-harris:1.5").variance - parse("box").variance
    assert abs(d["target_blur"] - excess) <= 3 * d["target_blur_stderr"], (d["target_blur"], d["target_blur_stderr"])
    fits = sorted({(e["fit"], e["target_filter"]) for e in d["history"]})
    assert [k for k, _ in fits] == list(range(len(fits))) and len(fits) >= 2
    assert fits[0][1] == "box" and fits[-1][1] == d["target_filter"]


def test_the_goal_is_judged_at_the_lens_the_joint_step_reports():
    """The last fit met the goal narrowly (0.4995% on the angle); the joint step in (lens, s) lowers the angle by
    0.4%, and the same stderr is then 0.5015% of it: the result says the goal is missed, with the warning."""
    from thinlens.fitting.diagnostics import BlurStep
    from thinlens.fitting.result import FitResult
    from thinlens.fitting.target_blur import _combine
    a = 2.2
    last = FitResult(focus_dist=5.2, defocus_angle=a, focus_dist_stderr=0.005, defocus_angle_stderr=0.004995 * a,
                     status="converged", message="final", precision=0.005, precision_met=True, spp=1024)
    cfg = FitConfig()

    def combined(da, fit=last):
        step = BlurStep(step=np.array([0.0, da, 0.001]), stderr=0.001, covariance=np.eye(3), gram=np.eye(3),
                        separable=0.5)
        return _combine([(0.09, "blurred-box:0.3", fit, step)], True, cfg)
    moved = combined(-0.004 * a)
    assert moved.defocus_angle == pytest.approx(0.996 * a)
    assert not moved.precision_met and moved.status == "converged"
    assert any(w.startswith("precision: stderrs") and "0.5%" in w for w in moved.warnings), moved.warnings
    kept = combined(+0.004 * a)  # a larger angle: the same stderr is a smaller part of it
    assert kept.precision_met and not any(w.startswith("precision") for w in kept.warnings)
    # the other way: a fit that missed narrowly (with its warning) and a step that raises the angle
    missed = dataclasses.replace(last, defocus_angle_stderr=0.005005 * a, precision_met=False,
                                 warnings=["precision: stderrs 0.096% and 0.5% miss the goal of 0.5% at 1024 spp"])
    met = combined(+0.004 * a, missed)
    assert met.precision_met and not any(w.startswith("precision") for w in met.warnings), met.warnings
    assert not combined(-0.004 * a, missed).precision_met
    assert len([w for w in combined(-0.004 * a, missed).warnings if w.startswith("precision")]) == 1
