"""Property tests of the dr_thinlens sensor on random valid inputs (issue 6).

Hypothesis draws lenses (focus_dist over 1e-3..1e4, defocus_angle over
[0, 170]), camera poses and samples; every test is derandomized (the same
examples on every run) and small. Checked, in camera space:

- ray origins (moved back from the near plane to z = 0) lie on the defocus
  disk of radius focus_dist * tan(defocus_angle / 2), and fill it;
- every ray of one film sample passes through that sample's focal-plane
  point, whatever its lens sample;
- no NaN/Inf from sample_ray, sample_ray_differential, sample_direction;
- as defocus_angle -> 0, images converge to the pinhole image, dI/df
  vanishes like tan(angle/2), and dI/dangle converges to a zero-mean limit.
"""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import thinlens as tl
from thinlens.scenes import example_path

SETTINGS = dict(derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])
N = 256  # rays per example

focus = st.floats(1e-3, 1e4).map(lambda x: float(np.float32(x)))
angle = st.one_of(st.just(0.0), st.floats(1e-6, 1.0), st.floats(1.0, 170.0))
coord = st.floats(-100.0, 100.0)


def make_sensor(f, a, origin=(0.0, 0.0, 0.0), target=(0.0, 0.0, 1.0), aperture="concentric", near_clip=1e-2):
    return mi.load_dict({
        "type": "dr_thinlens", "focus_dist": f, "defocus_angle": a, "fov": 40.0, "aperture": aperture,
        "near_clip": near_clip,
        "to_world": mi.ScalarTransform4f().look_at(origin=list(origin), target=list(target), up=[0, 1, 0]),
        "film": {"type": "hdrfilm", "width": 16, "height": 12}})


def to_camera(sensor):
    return np.linalg.inv(np.array(sensor.to_world.matrix, dtype=np.float64).reshape(4, 4))


def rays(sensor, s2, s3, differential=False):
    fn = sensor.sample_ray_differential if differential else sensor.sample_ray
    ray, w = fn(mi.Float(0.0), mi.Float(0.5), mi.Point2f(s2[:, 0], s2[:, 1]), mi.Point2f(s3[:, 0], s3[:, 1]))
    o = np.array(ray.o, dtype=np.float64).T.reshape(-1, 3)
    d = np.array(ray.d, dtype=np.float64).T.reshape(-1, 3)
    return ray, o, d, np.array(w)


def camera_space(sensor, o, d):
    m = to_camera(sensor)
    oc = o @ m[:3, :3].T + m[:3, 3]
    dc = d @ m[:3, :3].T
    return oc, dc


def pose(draw_origin, draw_dir):
    o = np.array(draw_origin)
    t = o + np.array(draw_dir)
    return tuple(o), tuple(t)


poses = st.tuples(st.tuples(coord, coord, coord),
                  st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(0.2, 1))).map(lambda p: pose(*p))


@settings(max_examples=40, **SETTINGS)
@given(f=focus, a=angle, p=poses, seed=st.integers(0, 2**31 - 1), aperture=st.sampled_from(["concentric", "rejection"]))
def test_origins_on_the_defocus_disk(f, a, p, seed, aperture):
    s = make_sensor(f, a, *p, aperture=aperture)
    rng = np.random.default_rng(seed)
    s2, s3 = rng.random((N, 2)).astype(np.float32), rng.random((N, 2)).astype(np.float32)
    _, o, d, w = rays(s, s2, s3)
    assert np.all(np.isfinite(o)) and np.all(np.isfinite(d)) and np.all(np.isfinite(w))
    oc, dc = camera_space(s, o, d)
    assert np.all(dc[:, 2] > 0)
    lens = oc - dc * (s.near_clip / dc[:, 2])[:, None]  # origins sit on the near plane along the ray
    r = f * math.tan(math.radians(a) / 2)
    slack = 1e-5 * (1 + np.abs(p[0]).max()) + 2e-6 * (f + r)  # float32 pose and ray arithmetic
    assert np.abs(lens[:, 2]).max() <= slack
    radius = np.hypot(lens[:, 0], lens[:, 1])
    assert radius.max() <= r * (1 + 1e-5) + slack
    if r > 100 * slack:  # the samples fill the disk: some land in its outer 10%, some near the centre
        assert radius.max() >= 0.9 * r
        assert radius.min() <= 0.3 * r


@settings(max_examples=40, **SETTINGS)
@given(f=focus, a=angle, p=poses, seed=st.integers(0, 2**31 - 1))
def test_rays_of_a_film_sample_meet_on_the_focal_plane(f, a, p, seed):
    s = make_sensor(f, a, *p)
    rng = np.random.default_rng(seed)
    s2 = np.repeat(rng.random((1, 2)), N, axis=0).astype(np.float32)  # one film sample ...
    s3 = rng.random((N, 2)).astype(np.float32)                          # ... many lens samples
    for differential in (False, True):
        _, o, d, _ = rays(s, s2, s3, differential)
        oc, dc = camera_space(s, o, d)
        t = (f - oc[:, 2]) / dc[:, 2]
        hit = oc + dc * t[:, None]
        with dr.suspend_grad():
            fp = s.focus_point(s.near_point(mi.Point2f(s2[:1, 0], s2[:1, 1])))
        expected = np.array(fp, dtype=np.float64).reshape(3)
        r = f * math.tan(math.radians(a) / 2)
        tol = 1e-5 * (1 + np.abs(p[0]).max()) * (1 + f) + 4e-6 * (f + r)
        assert np.abs(hit - expected).max() <= tol, (np.abs(hit - expected).max(), tol)


@settings(max_examples=30, **SETTINGS)
@given(f=focus, a=st.one_of(st.just(0.0), st.floats(1e-6, 179.9)), p=poses, seed=st.integers(0, 2**31 - 1))
def test_no_nan_anywhere(f, a, p, seed):
    s = make_sensor(f, a, *p)
    rng = np.random.default_rng(seed)
    s2, s3 = rng.random((N, 2)).astype(np.float32), rng.random((N, 2)).astype(np.float32)
    s2[:4] = [[0, 0], [1, 1], [0, 1], [1, 0]]  # film corners and lens-sample corners
    s3[:4] = [[0, 0], [1, 1], [0.5, 0.5], [1, 0]]
    for differential in (False, True):
        ray, o, d, w = rays(s, s2, s3, differential)
        assert np.all(np.isfinite(o)) and np.all(np.isfinite(d)) and np.all(np.isfinite(w))
        assert np.all(np.isfinite(np.array(ray.maxt)))
        if differential:
            for v in (ray.d_x, ray.d_y):
                assert np.all(np.isfinite(np.array(v)))
    # sample_direction from world points in front of the camera (inside the frustum or not)
    m = np.linalg.inv(to_camera(s))
    pc = np.stack([rng.uniform(-2, 2, N), rng.uniform(-2, 2, N), rng.uniform(0.05, 50, N)], axis=1) * max(f, 1e-2)
    pw = pc @ m[:3, :3].T + m[:3, 3]
    it = dr.zeros(mi.Interaction3f, N)
    it.p = mi.Point3f(*(pw.T.astype(np.float32)))
    ds, wt = s.sample_direction(it, mi.Point2f(s3[:, 0], s3[:, 1]))
    for v in (ds.uv, ds.p, ds.d, ds.dist, ds.pdf, wt):
        assert np.all(np.isfinite(np.array(v)))


@pytest.fixture(scope="module")
def plane():
    return tl.load_scene(example_path("tilted_plane"), width=16, height=12, spp=4)


def _jac(scene, f, a, seed):
    return tl.jacobian(scene, focus_dist=f, defocus_angle=a, spp=4, seed=seed, edges=False)


@settings(max_examples=12, **SETTINGS)
@given(f=st.floats(1.0, 12.0), k=st.floats(3.5, 6.0), seed=st.integers(0, 2**20))
def test_continuity_as_the_angle_goes_to_zero(plane, f, k, seed):
    a1, a2 = 10.0 ** -k, 10.0 ** -(k + 1.5)
    pin, j0 = _jac(plane, f, 0.0, seed)
    i1, j1 = _jac(plane, f, a1, seed)
    i2, j2 = _jac(plane, f, a2, seed)
    for x in (pin, j0, i1, j1, i2, j2):
        assert np.all(np.isfinite(x))
    # images -> the pinhole image (its light is deterministic given the film sample)
    d1, d2 = np.abs(i1 - pin).max(), np.abs(i2 - pin).max()
    assert d2 <= max(1e-6, d1)
    assert d1 <= 1e-3 * np.abs(pin).max() + 1e-6
    # at the pinhole nothing depends on focus_dist; near it, dI/df ~ tan(angle/2)
    assert np.abs(j0[..., 0]).max() <= 1e-6
    rms = lambda x: float(np.sqrt(np.mean(x.astype(np.float64) ** 2)))  # noqa: E731
    if rms(j1[..., 0]) > 1e-6:
        ratio = rms(j2[..., 0]) / rms(j1[..., 0])
        expect = math.tan(math.radians(a2) / 2) / math.tan(math.radians(a1) / 2)
        assert abs(ratio / expect - 1) < 0.1 or rms(j2[..., 0]) < 1e-6
    # dI/dangle has a limit as the angle -> 0 (same samples). Not everywhere: a bilinear texture's
    # derivative jumps at texel boundaries, and a sample whose hit point moves across one (with
    # probability ~ the hit point's move / texel size, ~1e-3 here) changes its pixel by O(1).
    ja1, ja2 = j1[..., 1].astype(np.float64), j2[..., 1].astype(np.float64)
    agree = np.abs(ja2 - ja1) <= 0.01 * rms(ja1) + 1e-7
    assert agree.mean() >= 0.95, agree.mean()
    # ... of zero mean: the blur is even in the lens radius, so E[dI/dangle] = 0 at angle 0
    # (the per-pixel values are means of zero-mean per-sample terms; their image mean is ~N(0, se))
    se = ja1.std() / math.sqrt(ja1.size)
    assert abs(ja1.mean()) <= 5 * se + 1e-9
