"""thinlens.filters and dr_thinlens's pixel_filter: the importance-sampled pixel filter.

Noise: two Monte Carlo images a, b are compared by sum (a - b)^2 / sum (var_a +
var_b) over pixels and channels, each variance measured from two seeds of that
image (var of the two-seed mean = (A - B)^2 / 4). Images that agree in
expectation give ~1 (over ~1500 values: +-0.1); CHI2_BOUND is set from the
values measured on the agreeing pairs here (printed with -s), and each test
also shows that a wrong filter (a box) fails it.
"""
import math

import numpy as np
import pytest

import thinlens as tl
from thinlens import filters as F
from thinlens.scenes import example_path

W, H = 32, 24
LENS = dict(focus_dist=4.0, defocus_angle=1.0)
SCENE = example_path("tilted_plane")  # a smooth noise texture on a plane: no silhouettes
CHI2_BOUND = 1.6


def mean_z2(a, b):
    """sum (a - b)^2 / sum (var_a + var_b) over pixels of two (mean, var) pairs: ~1 when they agree.

    A ratio of sums, not the mean of per-pixel ratios: a two-seed variance is
    chi^2_1-distributed, and the mean of its inverse does not exist."""
    (ma, va), (mb, vb) = a, b
    return float(np.sum((ma - mb) ** 2) / np.sum(va + vb))


def two_seeds(scene, spp, seeds=(1, 2), **kw):
    """(mean, variance of the mean) of renders at two seeds."""
    x, y = (tl.render(scene, spp=spp, seed=s, **kw).astype(np.float64) for s in seeds)
    return 0.5 * (x + y), 0.25 * (x - y) ** 2


def supersampled_reference(pf, factor=8, spp=16, seeds=(3, 4)):
    """The filtered image from a box render at ``factor`` x the resolution: each low-res pixel the
    kernel-weighted mean (normalised discrete weights at the sub-pixel centres) of its neighbours.
    Border pixels within the filter's radius of the image's edge are left out (None)."""
    hi = tl.load_scene(SCENE, width=W * factor, height=H * factor, spp=spp, **LENS)
    m, v = two_seeds(hi, spp, seeds)
    n = int(math.ceil(pf.radius))
    centres = (np.arange(-n * factor, (n + 1) * factor) + 0.5) / factor - 0.5  # sub-pixel centre - pixel centre
    w1 = pf.kernel(centres)
    w2 = np.outer(w1, w1)
    w2 /= w2.sum()
    k = len(w1)
    out_m = np.zeros((H - 2 * n, W - 2 * n, m.shape[-1]))
    out_v = np.zeros_like(out_m)
    for yy in range(n, H - n):
        for xx in range(n, W - n):
            y0, x0 = (yy - n) * factor, (xx - n) * factor
            blk_m, blk_v = m[y0:y0 + k, x0:x0 + k], v[y0:y0 + k, x0:x0 + k]
            out_m[yy - n, xx - n] = np.tensordot(w2, blk_m, axes=([0, 1], [0, 1]))
            out_v[yy - n, xx - n] = np.tensordot(w2 ** 2, blk_v, axes=([0, 1], [0, 1]))
    return (out_m, out_v), n


def crop(pair, n):
    m, v = pair
    return (m[n:H - n, n:W - n], v[n:H - n, n:W - n])


# --------------------------------------------------------------------------
# Specs and tables
# --------------------------------------------------------------------------

@pytest.mark.parametrize("spec, radius", [("box", 0.5), ("box:1.5", 0.75), ("tent", 1.0), ("gaussian", 2.0),
                                          ("gaussian:0.3", 1.2), ("blackman-harris", 1.5),
                                          ("Blackman_Harris:1.5", 1.5), ("mitchell", 2.0), ("catmullrom", 2.0),
                                          ("lanczos", 3.0), ("lanczos:2", 2.0), ("blurred-box:0.25", 1.5)])
def test_parse(spec, radius):
    pf = F.parse(spec)
    assert pf.radius == pytest.approx(radius)
    assert F.parse(pf.spec) == pf
    assert pf.is_identity == (spec == "box")
    assert pf.signed == (pf.kind in ("mitchell", "catmullrom", "lanczos"))


@pytest.mark.parametrize("spec, word", [("arnold", "unknown filter"), ("gaussian:-1", "stddev"),
                                        ("tent:x", "radius"), ("mitchell:2", "no parameter"),
                                        ("lanczos:2.5", "integer"), ("box:100", "16 px"), ("", "spec"),
                                        (3, "spec"), ("blackman-harris:nan", "width")])
def test_parse_rejects(spec, word):
    with pytest.raises(ValueError, match=word):
        F.parse(spec)


def test_sensor_rejects_bad_spec():
    with pytest.raises(Exception, match="unknown filter"):
        tl.load_scene(SCENE, width=W, height=H, pixel_filter="sinc")


@pytest.mark.parametrize("spec", ["blackman-harris:1.5", "gaussian:0.5", "tent:1", "mitchell", "lanczos:3",
                                  "blurred-box:0.3"])
def test_offsets_follow_the_kernel(spec):
    """Offsets from the table, binned: chi^2 against |k| integrated over each bin (40 bins, 4e5 draws;
    the 99.9 % point of chi^2_39 is 72)."""
    pf = F.parse(spec)
    u = np.random.default_rng(0).random(400_000)
    off = pf.offsets(u)
    assert off.min() >= -pf.radius and off.max() <= pf.radius
    bins = np.linspace(-pf.radius, pf.radius, 41)
    obs, _ = np.histogram(off, bins)
    fine = np.linspace(-pf.radius, pf.radius, 40 * 500 + 1)
    dens = np.abs(pf.kernel(0.5 * (fine[1:] + fine[:-1]))).reshape(40, 500).sum(1)
    exp = dens / dens.sum() * len(u)
    keep = exp > 20
    chi2 = float(np.sum((obs[keep] - exp[keep]) ** 2 / exp[keep]))
    assert chi2 < 72, chi2
    assert pf.discrete_kernel().sum() == pytest.approx(1.0)


@pytest.mark.parametrize("stddev", [0.05, 0.3, 1.0])
def test_blurred_box_is_box_convolved_with_gaussian(stddev):
    """The fit's unknown-filter model: variance 1/12 + S^2 (to 1e-3: the support ends at 1/2 + 4 S, which
    leaves out 3e-4 of a Gaussian's variance); the box convolved with the Gaussian numerically, to 5e-4 of the
    peak (measured 1.6e-5 to 1.0e-4: the box's edges on the 40001-point grid, an error of about one step)."""
    pf = F.parse(f"blurred-box:{stddev}")
    assert pf.variance == pytest.approx(1 / 12 + stddev ** 2, rel=1e-3)
    assert F.parse("box").variance == pytest.approx(1 / 12, rel=1e-9)
    x = np.linspace(-pf.radius, pf.radius, 40001)
    k = pf.kernel(x) / pf.integral
    dx = x[1] - x[0]
    gauss = np.exp(-0.5 * (x / stddev) ** 2) / (math.sqrt(2 * math.pi) * stddev)
    conv = np.convolve((np.abs(x) <= 0.5).astype(float), gauss, mode="same") * dx
    assert np.max(np.abs(conv - k)) < 5e-4 * k.max()


def test_blackman_harris_is_cycles():
    """Cycles' window: peak at 0, ~0 at +-W (its support is twice filter_width), symmetric."""
    pf = F.parse("blackman-harris:1.5")
    k = pf.kernel(np.array([0.0, 0.75, -0.75, 1.5, 1.6]))
    assert k[0] == pytest.approx(1.0, abs=1e-12) and k[1] == pytest.approx(k[2])
    assert abs(k[3]) < 1e-4 and k[4] == 0.0


# --------------------------------------------------------------------------
# Rendered
# --------------------------------------------------------------------------

@pytest.mark.parametrize("spec", ["blackman-harris:1.5", "mitchell"])
def test_warped_render_equals_supersampled_reference(spec):
    pf = F.parse(spec)
    ref, n = supersampled_reference(pf)
    sc = tl.load_scene(SCENE, width=W, height=H, spp=1024, pixel_filter=spec, **LENS)
    warped = crop(two_seeds(sc, 1024), n)
    z2 = mean_z2(warped, ref)
    box = crop(two_seeds(tl.load_scene(SCENE, width=W, height=H, spp=1024, **LENS), 1024), n)
    z2_box = mean_z2(box, ref)
    print(f"\n{spec}: mean z^2 vs reference {z2:.2f}; box render vs the same reference {z2_box:.2f}")
    assert z2 < CHI2_BOUND
    assert z2_box > 2 * CHI2_BOUND  # the comparison can tell the filter from a box


def test_warp_gaussian_equals_mitsuba_gaussian_rfilter():
    """Mitsuba's gaussian rfilter (splatting, normalised weights) and the warp's gaussian:0.5 agree in expectation."""
    sc = tl.load_scene(SCENE, width=W, height=H, spp=512, pixel_filter="gaussian:0.5", **LENS)
    warped = two_seeds(sc, 512)
    film = {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "gaussian", "stddev": 0.5},
            "pixel_format": "rgb"}
    from thinlens.camera import camera_dict, with_sensor
    mitsuba = two_seeds(with_sensor(sc, {**camera_dict(sc, film=film), "pixel_filter": "box"}), 512, seeds=(5, 6))
    n = 2  # Mitsuba's film at its border renormalises over the pixels it has: leave a radius out
    z2 = mean_z2(crop(warped, n), crop(mitsuba, n))
    box = two_seeds(tl.load_scene(SCENE, width=W, height=H, spp=512, **LENS), 512)
    z2_box = mean_z2(crop(box, n), crop(mitsuba, n))
    print(f"\ngaussian warp vs Mitsuba's rfilter: mean z^2 {z2:.2f}; box vs rfilter {z2_box:.2f}")
    assert z2 < CHI2_BOUND and z2_box > 2 * CHI2_BOUND


def test_mosaic_equals_single_renders_with_filter():
    sc = tl.load_scene(example_path("spheres"), width=W, height=H, spp=8, pixel_filter="blackman-harris:1.5")
    lenses = [(4.0, 3.0), (6.5, 1.0), (3.0, 0.5), (8.0, 5.0)]
    tiles = tl.render_lenses(sc, lenses, spp=8, seed=3)
    singles = np.stack([tl.render(sc, focus_dist=f, defocus_angle=a, spp=8, seed=3) for f, a in lenses])
    # the same samples, up to float rounding of the film position, which the inverse CDF amplifies in
    # the filter's tails (slope 1 / density). Measured: mean 8.7e-7, 99.9 % quantile 5.9e-5, max 1.9e-4
    # (image max 0.56). No pinhole tile: a single pinhole render draws no aperture sample and the
    # mosaic does, so their later random numbers differ (as with a box filter).
    diff = np.abs(tiles - singles)
    assert diff.mean() < 1e-5 and np.quantile(diff, 0.999) < 2e-4 and diff.max() < 1e-3
    box = tl.load_scene(example_path("spheres"), width=W, height=H, spp=8)
    far = np.abs(tl.render_lenses(box, lenses[:2], spp=8, seed=3)[1] - tiles[1]).mean()
    assert far > 100 * diff.mean()  # the filter changes the image far more than the mosaic does


def test_with_target_filter():
    from thinlens.camera import camera_dict, with_sensor, with_target_filter
    sc = tl.load_scene(SCENE, width=W, height=H, spp=4, **LENS)
    out = with_target_filter(sc, "blackman-harris:1.5")
    assert tl.sensor_of(out).pixel_filter.spec == "blackman-harris:1.5"
    assert tl.get_lens(out) == pytest.approx(tl.get_lens(sc))
    assert tl.sensor_of(sc).pixel_filter.is_identity  # the input is left alone
    with pytest.raises(ValueError, match="unknown filter"):
        with_target_filter(sc, "sinc")
    g = with_sensor(sc, camera_dict(sc, film={"type": "hdrfilm", "width": W, "height": H,
                                              "rfilter": {"type": "gaussian"}}))
    with pytest.raises(ValueError, match="rfilter"):
        with_target_filter(g, "gaussian")


def test_light_tracing_refused_with_filter():
    import mitsuba as mi
    sc = tl.load_scene(SCENE, width=W, height=H, spp=4, pixel_filter="tent", **LENS)
    # sample_direction raises NotImplementedError naming pixel_filter; Mitsuba's render op re-raises it
    # as a RuntimeError ("error while performing a custom differentiable operation")
    with pytest.raises(RuntimeError):
        mi.render(sc, integrator=mi.load_dict({"type": "ptracer"}), spp=1)


def test_with_box_film_renders_the_films_rfilter_in_the_sensor():
    """A film's Mitsuba rfilter (hdrfilm's default is the Gaussian of stddev 0.5) becomes the sensor's
    pixel_filter on a box film, where flow and the mosaic apply (same image in expectation:
    test_warp_gaussian_equals_mitsuba_gaussian_rfilter); the fit leaves out the pixels within the
    filter's radius of the border, where Mitsuba's film renormalises its weights."""
    from thinlens.camera import camera_dict, with_box_film, with_sensor
    from thinlens.fitting.pipeline import _boxed
    from thinlens.render import flow_applies
    sc = tl.load_scene(SCENE, width=W, height=H, spp=4, **LENS)
    assert with_box_film(sc) is sc  # a box film already
    g = with_sensor(sc, camera_dict(sc, film={"type": "hdrfilm", "width": W, "height": H}))
    assert not flow_applies(g)
    out = with_box_film(g)
    assert tl.sensor_of(out).pixel_filter.spec == "gaussian:0.5" and flow_applies(out)
    assert tl.get_lens(out) == pytest.approx(tl.get_lens(g))
    assert with_box_film(out) is out  # compounding refused: the filter is the sensor's now
    _, mask = _boxed(g, None)
    assert mask.shape == (H, W) and mask[2:-2, 2:-2].all() and mask.sum() == (H - 4) * (W - 4)
    user = np.ones((H, W), dtype=bool)
    user[:, :W // 2] = False
    assert _boxed(g, user)[1].sum() == (H - 4) * (W // 2 - 2)
    assert _boxed(sc, user)[1] is user  # nothing converted: the user's mask as given


@pytest.mark.parametrize("rfilter, spec", [({"type": "gaussian", "stddev": 0.3}, "gaussian:0.3"),
                                           ({"type": "tent", "radius": 1.5}, "tent:1.5"),
                                           ({"type": "lanczos", "lobes": 2}, "lanczos:2"),
                                           ({"type": "mitchell"}, "mitchell"), ({"type": "catmullrom"}, "catmullrom"),
                                           ({"type": "mitchell", "B": 0.2, "C": 0.4}, None)])
def test_rfilter_spec(rfilter, spec):
    import mitsuba as mi
    rf = mi.load_dict(rfilter)
    assert F.rfilter_spec(rf) == spec
    if spec is not None:
        assert F.parse(spec).radius == pytest.approx(rf.radius(), rel=1e-6)


def test_fit_of_a_default_film_renders_its_gaussian():
    """A target of Mitsuba's built-in thinlens through hdrfilm's default (Gaussian) film, fitted on that scene:
    the fit renders gaussian:0.5 in the sensor on a box film (result.target_filter) and the lens is within
    3 stderr. No precision goal (one final stage at 32 spp: the test's cost); fit seeds 0-3 on this target
    gave errors of -1.47 to +0.69 stderr."""
    import mitsuba as mi
    from thinlens.camera import builtin_twin, camera_dict, with_sensor
    truth = (6.5, 3.0)
    scene = tl.load_scene(example_path("spheres"), width=64, height=48, spp=32, focus_dist=truth[0],
                          defocus_angle=truth[1])
    default_film = with_sensor(scene, camera_dict(scene, film={"type": "hdrfilm", "width": 64, "height": 48}))
    target = np.array(mi.render(builtin_twin(default_film), spp=1024, seed=7))
    r = tl.fit(default_film, target, precision=0, progress=False, seed=0)
    assert r.status == "converged" and r.target_filter == "gaussian:0.5"
    for v, se, t in ((r.focus_dist, r.focus_dist_stderr, truth[0]), (r.defocus_angle, r.defocus_angle_stderr, truth[1])):
        assert abs(v - t) <= 3 * se, (v, se, t)
