"""The flow estimator of the lens Jacobian (``thinlens.flow``, ``jacobian(method="flow")``, the default).

Reference: central differences with common random numbers of Mitsuba's built-in
``thinlens`` (or, with a pixel filter the built-in lacks, of dr_thinlens' own
render), over seeds. The flow Jacobian draws its own samples, so the two are
compared unpaired: per 8x8-pixel block sum (``validation.block_sums``, 24 blocks
at 48x32) z = (mean J - mean FD) / combined standard error over seeds, and the
Jacobian's scale error -- the regression of J - FD on FD over the blocks, with
its standard error (-100% is a term missing altogether).

A scene passes when |scale error| <= max(5%, 3 se) and the mean z^2 over its
blocks is below CHI2_BOUND. With 8 seeds each side a z is roughly t with ~12
degrees of freedom (mean z^2 ~ 1.2); the figures each test printed are in the
closing note of the commit that added them.
"""
import mitsuba as mi
import numpy as np
import pytest

import thinlens as tl
from thinlens import camera as C, flow as F, filters, suite as S, validation as V
from thinlens.scenes import example_path

W, H = 48, 32
SEEDS = 8
SPP = 256          # the Jacobian's, per seed
FD_SPP = 1024      # the reference's: CRN differences are the noisier side
STEPS = (0.05, 0.1)  # relative steps in focus_dist and angle: truncation ~ h^2/6, under 0.2% here
CHI2_BOUND = 3.0  # mean z^2 over 24 blocks of t_12-like z's: mean 1.2, P(> 3.0) = 0.1% (simulated)


def _stats(j_proj, fd_proj):
    jm, fm = j_proj.mean(0), fd_proj.mean(0)
    se = np.sqrt(j_proj.var(0, ddof=1) / len(j_proj) + fd_proj.var(0, ddof=1) / len(fd_proj))
    # blocks that see only a constant background have J = FD = 0 on every seed: z = 0 there
    z = np.divide(jm - fm, se, out=np.where(jm == fm, 0.0, np.inf), where=se > 0)
    scale, scale_se = V.scale_error(jm, fm, np.sqrt(fd_proj.var(0, ddof=1) / len(fd_proj)), se)
    return z, scale, scale_se


def _compare(sc, lens, *, method="flow", edges=True, fd_renders=None, pairs=None):
    f, a = lens
    if fd_renders is None:
        twin = C.builtin_twin(sc)
        fd = [V.fd_jacobian(twin, f, a, spp=FD_SPP, seed=s, steps=(STEPS[0] * f, STEPS[1] * a)) for s in range(SEEDS)]
    else:
        fd = [fd_renders(s) for s in range(SEEDS)]
    if pairs is None:
        js = [tl.jacobian(sc, focus_dist=f, defocus_angle=a, spp=SPP, seed=100 + s, method=method, edges=edges)[1]
              for s in range(SEEDS)]
    else:
        sensor = C.set_lens(sc, focus_dist=f, defocus_angle=a)
        js = [F.flow_jacobian(sc, sensor, sc.integrator(), SPP, 100 + s, pairs=pairs)[1] for s in range(SEEDS)]
    assert all(np.all(np.isfinite(j)) for j in js)
    return _stats(np.array([V.block_sums(j) for j in js]), np.array([V.block_sums(d) for d in fd]))


def _check(name, z, scale, scale_se):
    chi2 = float(np.mean(z ** 2))
    print(f"\n{name}: mean z^2 {chi2:.2f}, worst |z| {np.abs(z).max():.2f}, scale error "
          f"{100 * scale[0]:+.1f} +- {100 * scale_se[0]:.1f}% (focus_dist), {100 * scale[1]:+.1f} +- "
          f"{100 * scale_se[1]:.1f}% (angle)")
    assert chi2 < CHI2_BOUND, (name, chi2)
    assert np.all(np.abs(scale) <= np.maximum(0.05, 3 * scale_se)), (name, scale, scale_se)


def _self_fd(sc, lens):
    """CRN central differences of dr_thinlens' own render (for scenes the built-in cannot host)."""
    f, a = lens
    return lambda seed: V.fd_jacobian(sc, f, a, spp=FD_SPP, seed=seed, steps=(STEPS[0] * f, STEPS[1] * a))


def _suite_scene(builder, lens):
    return tl.load_scene(builder(w=W, h=H, spp=SPP), focus_dist=lens[0], defocus_angle=lens[1])


def test_hard_shadows():
    """Hard shadows of a point light are the image's only structure (``suite.shadow``): the interior AD
    term sees none of their motion (scale error -100%), the flow all of it."""
    lens = (3.5, 2.5)
    sc = _suite_scene(S.shadow, lens)
    _check("shadow, flow", *_compare(sc, lens))
    z, scale, scale_se = _compare(sc, lens, method="ad", edges=False)
    print(f"shadow, AD interior only: scale error {100 * scale[0]:+.0f}%, {100 * scale[1]:+.0f}%")
    assert np.all(scale < -0.5), scale  # the test can tell a missing term


@pytest.mark.slow
def test_area_lit_path_traced_interior():
    """A Cornell-like room, area light, path depth 6, cube and sphere (``suite.interior``). By default the
    light's seen emission is split off (``thinlens.emission``): against the same differences as flow on the
    whole image, with the same image (render()'s) and a fraction of its seed-to-seed spread. Measured at
    64x48, 256 spp, 3 seeds: 0.096 / 0.118 of the norm against 0.620 / 0.839; at this size over 4 seeds,
    ratios of 0.14-0.27 (five seed sets): the bound 0.4 leaves room for the seeds' spread."""
    f, a = lens = (2.6, 4.0)
    sc = _suite_scene(S.interior, lens)
    fd = _self_fd(C.builtin_twin(sc), lens)
    fd = np.array([V.block_sums(fd(s)) for s in range(SEEDS)])
    runs = {split: [tl.jacobian(sc, focus_dist=f, defocus_angle=a, spp=SPP, seed=100 + s, split_emission=split)
                    for s in range(SEEDS)] for split in (None, False)}
    for split, out in runs.items():
        assert all(np.all(np.isfinite(j)) for _, j in out)
        _check(f"interior, split_emission={split}", *_stats(np.array([V.block_sums(j) for _, j in out]), fd))
    for (img_split, _), (img_whole, _) in zip(runs[None], runs[False]):
        np.testing.assert_array_equal(img_split, img_whole)
    np.testing.assert_allclose(runs[None][0][0], tl.render(sc, spp=SPP, seed=100), atol=1e-5)
    ratio = V.seed_spread([j for _, j in runs[None]]) / V.seed_spread([j for _, j in runs[False]])
    print(f"interior: the split's spread over the whole's {ratio[0]:.3f} (focus_dist), {ratio[1]:.3f} (angle)")
    assert np.all(ratio < 0.4), ratio


def test_the_split_is_chosen_where_a_uniform_area_light_is_seen(example):
    """The auto rule (``emission.split_choice``), and what a forced split does where it cannot stand."""
    from thinlens import emission as E
    lens = (2.6, 4.0)

    def choice(d, split=None, **kw):
        sc = tl.load_scene(d, focus_dist=lens[0], defocus_angle=lens[1], **kw)
        return E.split_choice(sc, C.sensor_of(sc), sc.integrator(), split)

    room = S.interior(w=W, h=H, spp=SPP)
    assert choice(room)
    assert not choice({**room, "integrator": {"type": "path", "max_depth": 6, "hide_emitters": True}})
    assert not choice(room, pixel_filter="gaussian:0.5")
    assert choice(room, split=True, pixel_filter="gaussian:0.5")  # the edge term warns for its filter
    checker = {**room["light"], "emitter": {"type": "area", "radiance": {"type": "checkerboard"}}}
    assert not choice({**room, "light": checker})
    assert choice({**room, "light": checker}, split=True)  # a textured light: the user's call
    group = {"type": "shapegroup", "b": {"type": "sphere", "radius": 0.2}}
    inst = {**room, "grp": group, "inst": {"type": "instance", "shapegroup": {"type": "ref", "id": "grp"},
                                           "to_world": mi.ScalarTransform4f().translate([0.3, 1.4, 2.0])}}
    assert not choice(inst)
    with pytest.raises(ValueError, match="Instance"):
        choice(inst, split=True)
    with pytest.raises(ValueError, match="method='ad'"):
        tl.jacobian(tl.load_scene(room, focus_dist=lens[0], defocus_angle=lens[1]), focus_dist=lens[0],
                    defocus_angle=lens[1], method="ad", split_emission=True)
    # no area light: a forced split subtracts nothing and adds an exact zero
    sc = example("spheres", spp=64, focus_dist=6.5, defocus_angle=3.0)
    assert not E.split_choice(sc, C.sensor_of(sc), sc.integrator(), None)
    (img_a, jac_a), (img_b, jac_b) = (tl.jacobian(sc, focus_dist=6.5, defocus_angle=3.0, seed=3, split_emission=x)
                                      for x in (True, False))
    np.testing.assert_array_equal(img_a, img_b)
    np.testing.assert_array_equal(jac_a, jac_b)


def test_cylinder_torus_cube():
    """An open cylinder, a smooth-shaded PLY torus, a cube and a sphere under a point light (``suite.shapes``)."""
    lens = (3.1, 3.0)
    _check("shapes", *_compare(_suite_scene(S.shapes, lens), lens))


def test_shapes_the_edge_term_does_not_trace(tmp_path):
    """A linear curve and an instance of a shape group (the AD method's edge term skips them, with a
    warning): the flow needs no shape of its own, so it neither warns nor misses them."""
    curve = tmp_path / "curve.txt"
    curve.write_text("0.2 -0.6 4 0.08\n0.4 0 4 0.08\n0.9 0.4 4 0.08\n")
    two = lambda rgb: {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": rgb}}}  # noqa: E731
    d = {"type": "scene", "integrator": {"type": "direct"},
         "sensor": {"type": "dr_thinlens", "fov": 40.0,
                    "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": SPP}},
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.2, 0.3, 0.4]}},
         "wall": {"type": "rectangle", "bsdf": two([0.8, 0.8, 0.8]),
                  "to_world": mi.ScalarTransform4f().translate([0, 0, 9]).scale(6)},
         "crv": {"type": "linearcurve", "filename": str(curve), "bsdf": two([0.1, 0.8, 0.3])},
         "grp": {"type": "shapegroup", "ball": {"type": "sphere", "radius": 0.5, "bsdf": two([0.9, 0.3, 0.1])}},
         "inst": {"type": "instance", "shapegroup": {"type": "ref", "id": "grp"},
                  "to_world": mi.ScalarTransform4f().translate([-0.8, 0.2, 6.5])}}
    lens = (5.0, 4.0)
    sc = tl.load_scene(mi.load_dict(d), focus_dist=lens[0], defocus_angle=lens[1])
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        stats = _compare(sc, lens, fd_renders=_self_fd(sc, lens))
    _check("curve + instance", *stats)


def test_pixel_filter():
    """With a dr_thinlens pixel_filter (Blackman-Harris 1.5 px) the pair is drawn from the filter's
    gradient: against CRN differences of dr_thinlens' own renders with that filter."""
    lens = (6.5, 3.0)
    sc = tl.load_scene(example_path("spheres"), width=W, height=H, spp=SPP,
                       focus_dist=lens[0], defocus_angle=lens[1], pixel_filter="blackman-harris:1.5")
    _check("spheres, blackman-harris:1.5", *_compare(sc, lens, fd_renders=_self_fd(sc, lens)))


def test_the_pivot_pair_alone():
    """focus_dist's film motion through the pivot pair wherever |g| <= 2, on the spheres example, whose pixels
    see points in front of the focal plane (pivot rate g = z / (z - f) < 0) and beyond it (g > 1): unbiased by
    itself (the default picks a pair per pixel by a pilot's variance; the border pair alone is what the
    interior scene above takes, with no pixel at |g| <= 2)."""
    lens = (6.5, 3.0)
    sc = tl.load_scene(example_path("spheres"), width=W, height=H, spp=SPP, focus_dist=lens[0], defocus_angle=lens[1])
    g = np.array(F.pivot_rates(sc, C.set_lens(sc, focus_dist=lens[0], defocus_angle=lens[1])))
    g = g[np.isfinite(g)]
    assert (g < 0).sum() > 50 and (g > 1).sum() > 50, ((g < 0).sum(), (g > 1).sum())
    _check("spheres, pivot pair", *_compare(sc, lens, pairs="pivot"))


def test_the_pilot_falls_back_to_the_border_pair():
    """Below 2 pilot samples (spp < 2 PILOT_SHARE), and on a scene with no pixel that could take the pivot pair
    (tilted_plane at (5, 4): every depth within (2f/3, 2f)), the chosen pairs are the border pair's, bit for bit;
    an unknown ``pairs`` is refused by name."""
    for name, lens, spp in (("spheres", (6.5, 3.0), 2 * F.PILOT_SHARE - 1), ("tilted_plane", (5.0, 4.0), 64)):
        sc = tl.load_scene(example_path(name), width=W, height=H, spp=spp, focus_dist=lens[0], defocus_angle=lens[1])
        sensor = C.set_lens(sc, focus_dist=lens[0], defocus_angle=lens[1])
        if name == "tilted_plane":
            assert not np.isfinite(np.array(F.pivot_rates(sc, sensor))).any()
        chosen, border = (F.flow_jacobian(sc, sensor, sc.integrator(), spp, 7, pairs=p)[1] for p in ("chosen", "border"))
        assert np.array_equal(chosen, border), name
    with pytest.raises(ValueError, match="'edge'"):
        F.flow_jacobian(sc, sensor, sc.integrator(), 8, 0, pairs="edge")


def test_the_pilot_picks_the_pivot_pair_where_blur_is_large():
    """The garden at the macro lens (0.93, 9 deg: blur of tens of px, every depth with |g| <= 2) and at the subtle
    one (5.3, 0.55 deg: under 1 px): the pilot's share of pivot pixels at 256 spp, seeds 0-2, measured 0.82-0.85
    and 0.016-0.025 (of 48% candidates); bounds 0.6 and 0.15."""
    shares = {}
    for lens in ((0.93, 9.0), (5.3, 0.55)):
        sc = tl.load_scene(S.garden(w=W, h=H, spp=SPP), focus_dist=lens[0], defocus_angle=lens[1])
        sensor = C.set_lens(sc, focus_dist=lens[0], defocus_angle=lens[1])
        for seed in range(3):
            chosen = F.pair_choice(sc, sensor, sc.integrator(), SPP, seed)
            shares.setdefault(lens, []).append(0.0 if chosen is None else float(np.isfinite(np.array(chosen)).mean()))
    print(f"\npivot pixels chosen: {shares}")
    assert min(shares[(0.93, 9.0)]) > 0.6 and max(shares[(5.3, 0.55)]) < 0.15, shares


def test_lens_domain_and_its_chords():
    """The unit disk ∩ a box: its area against Monte Carlo and closed forms, and the chord pair's boundary
    estimator of ∮_∂O b·n dl = 2 |O| (the divergence of b is 2). Tolerances: 4 standard errors of the
    estimates (2^20 points; 2^16 chords per box)."""
    import drjit as dr
    rng = np.random.default_rng(3)
    boxes = [(-2, 2, -2, 2), (0, 2, -2, 2), (-0.3, 0.2, -0.1, 0.4), (0.5, 3, 0.5, 3), (-1.5, -0.6, -0.2, 0.9)]
    boxes += [tuple(np.sort(rng.uniform(-1.3, 1.3, 2)).tolist() + np.sort(rng.uniform(-1.3, 1.3, 2)).tolist())
              for _ in range(6)]
    pts = rng.uniform(-1, 1, (1 << 20, 2))
    disk = (pts ** 2).sum(1) <= 1
    closed = {0: np.pi, 1: np.pi / 2, 2: 0.5 * 0.5}
    n = 1 << 16
    for k, (x0, x1, y0, y1) in enumerate(boxes):
        inside = disk & (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
        mc, mc_se = 4 * inside.mean(), 4 * inside.std() / np.sqrt(len(pts))
        if mc == 0:
            continue
        area = F.lens_domain(*(mi.Float(v) for v in (x0, x1, y0, y1)))[2][0]
        assert abs(area - closed.get(k, mc)) <= (1e-5 if k in closed else 4 * mc_se), (k, area, mc)
        bx = [mi.Float(np.full(n, v, np.float32)) for v in (x0, x1, y0, y1)]
        across_x = mi.Bool((np.arange(n) & 1) == 0)
        ends, _ = F.chord_pair(*bx, across_x, mi.Float(rng.uniform(0, 1, n).astype(np.float32)))
        est = sum(np.array(bn * inv_p, np.float64) for _, bn, inv_p in ends) / 2
        for b, _, _ in ends:  # on the disk's rim, or inside it on the box
            assert np.all(np.array(dr.squared_norm(b)) <= 1 + 1e-5)
        assert abs(est.mean() - area) <= 4 * est.std() / np.sqrt(n) + 1e-6, (k, est.mean(), area)


@pytest.mark.parametrize("spec", ["box:2", "tent:1", "gaussian:0.5", "blurred-box:0.3", "mitchell", "lanczos:3"])
def test_gradient_table(spec):
    """mass * E[sign * a] = ∫_0^R -k'(a) a da / ∫k = 1/2 for every symmetric kernel (by parts), and the
    offsets lie in (0, radius]. The table's discretisation error, measured: <= 3e-6 for kernels >= 0,
    3.8e-4 (mitchell) and 5.3e-4 (lanczos:3, whose sign changes inside a quantile bin); bound 2e-3."""
    pf = filters.parse(spec)
    a, sign, mass = F.gradient_table(pf)
    mid = 0.5 * (a[1:] + a[:-1])  # the table's quantile bins, equally likely
    assert abs(mass * float(np.mean(sign[:-1] * mid)) - 0.5) < 2e-3, (spec, mass * np.mean(sign[:-1] * mid))
    assert a.min() >= 0 and a.max() <= pf.radius * (1 + 1e-6) + 1e-9


def test_image_is_renders_and_pinhole_is_zero():
    """The flow's image is render()'s for the seed (the same sampler calls), and at the pinhole every
    derivative is exactly 0 (nothing moves to first order: blur is even in the radius)."""
    sc = tl.load_scene(example_path("spheres"), width=W, height=H, spp=16, focus_dist=6.5, defocus_angle=3.0)
    img, jac = tl.jacobian(sc, focus_dist=6.5, defocus_angle=3.0, spp=16, seed=4)
    ref = tl.render(sc, focus_dist=6.5, defocus_angle=3.0, spp=16, seed=4)
    assert np.allclose(img, ref, rtol=1e-4, atol=1e-6), np.abs(img - ref).max()
    assert np.abs(jac).max() > 0
    _, jac0 = tl.jacobian(sc, focus_dist=6.5, defocus_angle=0.0, spp=16, seed=4)
    assert np.all(jac0 == 0)


def test_noise_falls_as_one_over_sqrt_spp():
    """Seed-to-seed spread of the flow Jacobian on the path-traced garden, pixels, over the norm of the best mean
    (every run, weighted by its spp: a 3-seed mean at 64 spp would carry its own noise into the norm): it
    halves for each 4x spp. The ratio's own spread over 3 seeds x 1728 pixels is a few %; bound 10%."""
    lens = (4.2, 2.5)
    sc = _suite_scene(S.garden, lens)
    spps = (64, 256, 1024)
    runs = {spp: np.array([tl.jacobian(sc, focus_dist=lens[0], defocus_angle=lens[1], spp=spp, seed=s)[1]
                           for s in range(3)]) for spp in spps}
    best = sum(spp * runs[spp].sum(0) for spp in spps) / (3 * sum(spps))
    rel = [float(np.sqrt(runs[spp].var(0, ddof=1).sum() / (best ** 2).sum())) for spp in spps]
    ratios = [rel[i] / rel[i + 1] for i in range(2)]
    print(f"\ngarden noise/norm at 64/256/1024 spp: {rel}; ratios {ratios}")
    assert all(abs(r - 2) < 0.2 for r in ratios), (rel, ratios)


def test_a_splatting_film_is_not_the_flows():
    """A film whose own rfilter splats (Mitsuba's default gaussian) is not the flow's pixel integral: jacobian()
    takes method="ad" there. The warning it gives and that Jacobian against finite differences are checked in
    test_render's path-integrator test on a gaussian film (one AD film kernel for the suite: the first AD
    Jacobian on a splatting film after a fit in the process compiled for 57-99 s here)."""
    from thinlens.render import flow_applies
    d = {"type": "scene", "integrator": {"type": "direct"},
         "sensor": {"type": "perspective", "fov": 40.0, "film": {"type": "hdrfilm", "width": 24, "height": 16},
                    "sampler": {"type": "independent", "sample_count": 8}},
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 0.5}},
         "ball": {"type": "sphere", "center": [0, 0, 5], "radius": 1.0}}
    assert not flow_applies(tl.load_scene(d, focus_dist=4.0, defocus_angle=3.0))
    d["sensor"]["film"]["rfilter"] = {"type": "box"}
    assert flow_applies(tl.load_scene(d, focus_dist=4.0, defocus_angle=3.0))
