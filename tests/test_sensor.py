"""dr_thinlens against Mitsuba's built-in thinlens and perspective, and its geometry."""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from conftest import H, W, rmse

import thinlens as tl
import thinlens.scenes
from thinlens.scenes import example_path
from thinlens.camera import with_sensor

LENS = dict(focus_dist=4.0, defocus_angle=3.0)


def builtin_scene(name, sensor_type, fov_axis="x", spp=32, **sensor_kw):
    """The example with its sensor replaced by ``sensor_type`` (same film settings and pose)."""
    base = mi.load_file(str(example_path(name)), width=str(W), height=str(H), spp=str(spp))
    return with_sensor(base, {"type": sensor_type, "fov": 40.0, "fov_axis": fov_axis,
                              "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
                              "sampler": {"type": "independent", "sample_count": spp}, **sensor_kw})


def render_builtin(scene, seed):
    return np.array(mi.render(scene, seed=seed), dtype=np.float64)


@pytest.mark.parametrize("name", ["tilted_plane", "spheres"])
@pytest.mark.parametrize("fov_axis", ["x", "y"])
def test_matches_builtin_thinlens(name, fov_axis):
    ours = tl.load_scene(builtin_scene(name, "perspective", fov_axis), **LENS)
    ref = builtin_scene(name, "thinlens", fov_axis, **tl.builtin_thinlens_params(**LENS))
    # Same seed: same samples, same rays, same image up to float rounding.
    same = np.abs(tl.render(ours, seed=1) - render_builtin(ref, 1)).max()
    assert same < 1e-4
    # Different seeds: as far from the built-in as the built-in is from itself.
    # 1.25 allows the spread of an RMSE ratio over 48*32*3 pixels (about 2%) many times over.
    ratio = rmse(tl.render(ours, seed=7), render_builtin(ref, 8)) / rmse(render_builtin(ref, 8), render_builtin(ref, 9))
    assert 0.8 < ratio < 1.25, ratio


@pytest.mark.parametrize("fov_axis", ["x", "y", "diagonal", "smaller", "larger"])
def test_angle_zero_is_perspective(fov_axis):
    ref = builtin_scene("spheres", "perspective", fov_axis)
    ours = tl.load_scene(builtin_scene("spheres", "perspective", fov_axis), focus_dist=5.0, defocus_angle=0.0)
    assert not tl.sensor_of(ours).needs_aperture_sample()
    assert np.abs(tl.render(ours, seed=3) - render_builtin(ref, 3)).max() < 1e-5


def test_rejection_converges_to_concentric(example):
    conc = example("spheres", spp=64, **LENS)
    rej = example("spheres", spp=64, aperture="rejection", **LENS)
    assert tl.sensor_of(rej).aperture == "rejection"
    a, b, c = tl.render(rej, seed=1), tl.render(conc, seed=2), tl.render(conc, seed=3)
    assert rmse(a, c) / rmse(b, c) < 1.25
    # and the two differ sample by sample (it is another sampler, not the same one)
    assert np.abs(tl.render(rej, seed=2) - b).max() > 1e-3


def _sensor(**kw):
    d = {"type": "dr_thinlens", "film": {"type": "hdrfilm", "width": W, "height": H}, **kw}
    return mi.load_dict(d)


@pytest.mark.parametrize("aperture", ["concentric", "rejection"])
def test_rays_start_on_disk_and_pass_through_focal_point(aperture):
    f, a = 3.0, 20.0
    s = _sensor(focus_dist=f, defocus_angle=a, aperture=aperture, near_clip=1e-3)
    n = 4096
    rng = np.random.default_rng(0)
    pos = mi.Point2f(*rng.random((2, n)).astype(np.float32))
    lens = mi.Point2f(*rng.random((2, n)).astype(np.float32))
    ray, w = s.sample_ray(0.0, 0.5, pos, lens)
    o0 = np.array(ray.o) - np.array(ray.d) * (1e-3 / np.array(ray.d)[2])  # undo the near-clip offset
    r = f * math.tan(math.radians(a / 2))
    assert np.allclose(o0[2], 0, atol=1e-6)
    assert np.hypot(o0[0], o0[1]).max() <= r * (1 + 1e-5)
    assert np.hypot(o0[0], o0[1]).max() > 0.95 * r  # fills the disk
    # the focal-plane point does not depend on the lens sample
    pin = _sensor(focus_dist=f, defocus_angle=0.0)
    ray0, _ = pin.sample_ray(0.0, 0.5, pos, lens)
    t0, t = f / np.array(ray0.d)[2], (f - o0[2]) / np.array(ray.d)[2]
    p_pin = np.array(ray0.o) - np.array(ray0.d) * (1e-2 / np.array(ray0.d)[2]) + np.array(ray0.d) * t0
    p = o0 + np.array(ray.d) * t
    assert np.abs(p - p_pin).max() < 1e-4


def test_sample_direction_inverts_sample_ray():
    f, a = 3.0, 10.0
    s = _sensor(focus_dist=f, defocus_angle=a, fov=50.0)
    rng = np.random.default_rng(1)
    n = 2048
    pos = mi.Point2f(*rng.uniform(0.05, 0.95, (2, n)).astype(np.float32))
    lens = mi.Point2f(*rng.random((2, n)).astype(np.float32))
    ray, _ = s.sample_ray(0.0, 0.5, pos, lens)
    x = ray(mi.Float(rng.uniform(0.5, 8.0, n).astype(np.float32)))  # world points along the rays
    it = dr.zeros(mi.Interaction3f)
    it.p = x
    ds, weight = s.sample_direction(it, lens)
    uv = np.array(ds.uv) / np.array([[W], [H]])
    assert np.abs(uv - np.array(pos)).max() < 1e-4
    assert np.all(np.array(weight)[0] > 0) and not np.any(np.array(ds.delta))
    # the sampled lens point is the ray's origin on the disk
    assert np.abs(np.array(ds.p) - (np.array(ray.o) - np.array(ray.d) * (1e-2 / np.array(ray.d)[2]))).max() < 1e-4


@pytest.mark.parametrize("angle", [4.0, 0.0])
def test_sample_direction_pdf_zero_off_film_as_builtin(angle):
    """World points that land off the film (or behind the camera) get pdf 0 and weight 0, as
    Mitsuba's thinlens (angle 4) and perspective (angle 0, the pinhole) give; elsewhere the
    pdf and weight agree with the built-in to float32 rounding (measured 2.5e-7 relative)."""
    sc = tl.load_scene(example_path("spheres"), width=W, height=H, spp=4, focus_dist=6.5, defocus_angle=angle)
    twin = with_sensor(sc, thinlens.camera.camera_dict(sc, "thinlens" if angle else "perspective"))
    ours, ref = tl.sensor_of(sc), twin.sensors()[0]
    rng = np.random.default_rng(0)
    n = 8192
    m = np.array(ours.to_world.matrix, dtype=np.float64).reshape(4, 4)
    pw = rng.uniform([-8, -6, -1], [8, 6, 20], (n, 3)) @ m[:3, :3].T + m[:3, 3]
    it = dr.zeros(mi.Interaction3f, n)
    it.p = mi.Point3f(*pw.T.astype(np.float32))
    smp = mi.Point2f(*rng.random((2, n)).astype(np.float32))
    (ds1, w1), (ds2, w2) = ours.sample_direction(it, smp), ref.sample_direction(it, smp)
    p1, p2, w1, w2 = np.array(ds1.pdf), np.array(ds2.pdf), np.array(w1)[0], np.array(w2)[0]
    # the built-in gives a negative pdf and weight (not 0) where the ray from the lens point
    # runs backwards (a point just past the near plane, seen from the lens rim): 1 in 8192 here
    off = ~(p2 > 0)
    assert 0.3 < off.mean() < 0.9  # the draw has points on and off the film
    assert np.array_equal(p1 == 0, off) and np.array_equal(w1 == 0, off)
    assert np.allclose(p1[~off], p2[~off], rtol=1e-5) and np.allclose(w1[~off], w2[~off], rtol=1e-5)


def test_parameters_changed_recomputes_radius():
    s = _sensor(focus_dist=2.0, defocus_angle=10.0)
    p = mi.traverse(s)
    assert "focus_dist" in p and "defocus_angle" in p
    p["defocus_angle"] = mi.Float(30.0)
    p.update()
    assert abs(s.defocus_radius[0] - 2.0 * math.tan(math.radians(15.0))) < 1e-6
    assert s.needs_aperture_sample()
    p["defocus_angle"] = mi.Float(0.0)
    p.update()
    assert not s.needs_aperture_sample()


def test_bbox_covers_the_disk():
    s = _sensor(focus_dist=2.0, defocus_angle=90.0)
    b = s.bbox()
    assert abs(b.max[0] - 2.0) < 1e-5 and abs(b.min[1] + 2.0) < 1e-5


def test_ray_differentials_point_one_pixel_over():
    s = _sensor(focus_dist=3.0, defocus_angle=5.0)
    pos = mi.Point2f(0.3, 0.6)
    lens = mi.Point2f(0.2, 0.7)
    ray, _ = s.sample_ray_differential(0.0, 0.5, pos, lens)
    rx, _ = s.sample_ray(0.0, 0.5, mi.Point2f(0.3 + 1.0 / W, 0.6), lens)
    ry, _ = s.sample_ray(0.0, 0.5, mi.Point2f(0.3, 0.6 + 1.0 / H), lens)
    assert ray.has_differentials
    assert np.abs(np.array(ray.d_x) - np.array(rx.d)).max() < 1e-5
    assert np.abs(np.array(ray.d_y) - np.array(ry.d)).max() < 1e-5


def test_light_tracing_through_sample_direction(example):
    """ptracer connects light paths to the camera through sample_direction: its image must agree
    with direct's. Pinhole: identical to Mitsuba's perspective under ptracer; thin lens: equal
    means within 4 standard errors (per-pixel differences are independent with a box filter)."""
    s = example("tilted_plane", width=32, height=24, spp=64)
    pt = mi.load_dict({"type": "ptracer", "max_depth": 2})
    tl.set_lens(s, focus_dist=4.0, defocus_angle=0.0)
    persp = tl.camera.builtin_twin(s, "perspective")
    # (equal up to the order of ptracer's atomic float additions)
    assert np.allclose(tl.render(s, spp=256, integrator=pt), np.array(mi.render(persp, spp=256, integrator=pt)),
                       rtol=1e-4, atol=1e-6)
    for angle in (2.0, 10.0):
        ref = tl.render(s, focus_dist=4.0, defocus_angle=angle, spp=512).astype(np.float64)
        got = tl.render(s, focus_dist=4.0, defocus_angle=angle, spp=2048, integrator=pt).astype(np.float64)
        d = (got - ref).mean(-1).ravel()
        assert abs(d.mean()) < 4 * d.std(ddof=1) / math.sqrt(d.size), (angle, d.mean(), d.std())


def test_rendering_the_builtin_twin_leaves_the_scenes_sampler_alone(example):
    """mi.render(twin, spp=N) sets the twin's sampler count; a shared sampler made the scene's own
    spp (and fit()'s default) N for every later call."""
    import mitsuba as mi
    from thinlens.camera import builtin_twin
    scene = example("tilted_plane", spp=32)
    mi.render(builtin_twin(scene), spp=1024, seed=1)
    assert tl.sensor_of(scene).sampler().sample_count() == 32
