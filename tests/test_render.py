"""render(), jacobian(), load_scene() and their input checks."""
import math

import mitsuba as mi
import numpy as np
import pytest
from conftest import H, W

import thinlens as tl
from thinlens.scenes import example_path


def test_render_shape_dtype_and_determinism(example):
    s = example("tilted_plane", focus_dist=4.0, defocus_angle=2.0)
    a = tl.render(s, seed=5)
    assert a.shape == (H, W, 3) and a.dtype == np.float32
    assert np.array_equal(a, tl.render(s, seed=5))
    assert not np.array_equal(a, tl.render(s, seed=6))


def test_ad_jacobian_matches_central_differences(example):
    """method="ad": interior derivatives on the tilted plane (no occlusion edges) against CRN finite differences.

    With common random numbers the FD of the same estimator differs from its exact
    derivative only by truncation, which bilinear texture kinks make O(sqrt(h)) here.
    That error is measured by halving the step: the AD Jacobian must lie within
    3x the FD's own measured error (as relative L2 over pixels), and a Jacobian
    off by 5% would not.
    """
    s = example("tilted_plane", spp=32)
    f0, a0 = 4.0, 3.0
    R = lambda f, a, seed: tl.render(s, focus_dist=f, defocus_angle=a, seed=seed).astype(np.float64)
    for seed in (0, 1):
        img, J = tl.jacobian(s, focus_dist=f0, defocus_angle=a0, seed=seed, method="ad")
        assert J.shape == (H, W, 3, 2)
        for k, (x0, step) in enumerate([(f0, 1e-3 * f0), (a0, 1e-3 * a0)]):
            def fd(h):
                if k == 0:
                    return (R(f0 + h, a0, seed) - R(f0 - h, a0, seed)) / (2 * h)
                return (R(f0, a0 + h, seed) - R(f0, a0 - h, seed)) / (2 * h)
            d1, d2 = fd(step), fd(step / 2)
            fd_err = np.linalg.norm(d1 - d2) / np.linalg.norm(d2)
            err = np.linalg.norm(J[..., k] - d2) / np.linalg.norm(d2)
            assert err < 3 * fd_err + 1e-3, (seed, k, err, fd_err)
            assert 0.05 > 3 * fd_err + 1e-3  # the test can tell a 5% error


def test_jacobian_is_zero_mean_at_pinhole_for_angle(example):
    """At defocus_angle 0 no lens sample is drawn; d/d(angle) vanishes (blur is even in the radius)."""
    s = example("tilted_plane", spp=8)
    _, J = tl.jacobian(s, focus_dist=4.0, defocus_angle=0.0, seed=0)
    assert np.all(np.isfinite(J)) and np.abs(J[..., 1]).max() == 0.0


@pytest.mark.parametrize("kind", ["perspective", "thinlens", "dr_thinlens"])
def test_load_scene_converts_sensor_kinds(kind):
    f, a = 3.0, 4.0
    sensor = {"type": kind, "fov": 35.0, "fov_axis": "y", "id": "my_cam",
              "to_world": mi.ScalarTransform4f().look_at([1, 2, 0], [1, 2, 5], [0, 1, 0]),
              "film": {"type": "hdrfilm", "width": 24, "height": 16}, "sampler": {"type": "stratified", "sample_count": 4}}
    if kind == "thinlens":
        sensor.update(tl.builtin_thinlens_params(f, a))
    elif kind == "dr_thinlens":
        sensor.update(focus_dist=f, defocus_angle=a)
    scene = tl.load_scene({"type": "scene", "integrator": {"type": "direct"}, "sensor": sensor,
                           "s": {"type": "sphere", "center": [1, 2, 4]}, "e": {"type": "constant"}})
    s = tl.sensor_of(scene)
    got_f, got_a = tl.get_lens(scene)
    if kind == "perspective":
        assert got_a == 0.0
    else:
        assert math.isclose(got_f, f, rel_tol=1e-6) and math.isclose(got_a, a, rel_tol=1e-5)
    assert s.id() == "my_cam"
    assert tuple(s.film().size()) == (24, 16)
    assert s.sampler().sample_count() == 4 and s.sampler().class_name() == "StratifiedSampler"
    assert math.isclose(float(mi.traverse(s)["x_fov"][0]),
                        math.degrees(2 * math.atan(math.tan(math.radians(17.5)) * 1.5)), rel_tol=1e-5)
    assert np.allclose(np.array(s.to_world.matrix).reshape(4, 4)[:3, 3], [1, 2, 0])
    # overrides
    scene2 = tl.load_scene(scene, focus_dist=7.0, defocus_angle=1.5)
    assert tl.get_lens(scene2) == pytest.approx((7.0, 1.5))


def _instanced(sensor):
    """Two instances of a shape group (a sphere) before a wall, under a constant sky, with ``sensor``."""
    T = mi.ScalarTransform4f
    return {"type": "scene", "integrator": {"type": "direct"}, "sensor": sensor, "sky": {"type": "constant"},
            "grp": {"type": "shapegroup", "ball": {"type": "sphere", "radius": 0.5}},
            "a": {"type": "instance", "shapegroup": {"type": "ref", "id": "grp"}, "to_world": T().translate([-0.6, 0, 4])},
            "b": {"type": "instance", "shapegroup": {"type": "ref", "id": "grp"}, "to_world": T().translate([0.7, 0, 7])},
            "wall": {"type": "rectangle", "to_world": T().translate([0, 0, 10]).scale(6).rotate([0, 1, 0], 180)}}


@pytest.mark.parametrize("source", ["dict", "xml"])
def test_load_scene_with_shape_group_instances(source, tmp_path):
    """Mitsuba 3.9 cannot host a loaded instance in a new scene; load_scene then loads the source again with
    dr_thinlens in the sensor's place: the image is the built-in thinlens's for the same seed."""
    f, a = 5.0, 3.0
    film = {"type": "hdrfilm", "width": 24, "height": 16, "rfilter": {"type": "box"}}
    T = mi.ScalarTransform4f
    sensor = {"type": "thinlens", "fov": 40.0, "to_world": T().look_at([0, 0, 0], [0, 0, 1], [0, 1, 0]),
              "film": film, "sampler": {"type": "independent", "sample_count": 4}, **tl.builtin_thinlens_params(f, a)}
    builtin = mi.load_dict(_instanced(sensor))
    if source == "dict":
        scene = tl.load_scene(_instanced(sensor))
    else:
        path = tmp_path / "instanced.xml"
        config = mi.parser.ParserConfig(mi.variant())
        mi.parser.write_file(mi.parser.parse_dict(config, _instanced(sensor)), str(path))
        scene = tl.load_scene(str(path))
    assert [s.class_name() for s in scene.shapes()].count("Instance") == 2
    assert tl.get_lens(scene) == pytest.approx((f, a), rel=1e-5)
    ours = tl.render(scene, spp=16, seed=3)
    # the same samples: measured max difference 1.2e-7 (float rounding), against 0.148 for another seed
    np.testing.assert_allclose(ours, np.array(mi.render(builtin, spp=16, seed=3)), atol=1e-5)


def test_builtin_params_round_trip():
    d = tl.builtin_thinlens_params(5.0, 10.0)
    assert math.isclose(d["aperture_radius"], 5.0 * math.tan(math.radians(5.0)))
    assert tl.lens_from_builtin(**d) == pytest.approx(dict(focus_dist=5.0, defocus_angle=10.0))


@pytest.mark.parametrize("bad", [dict(focus_dist=0.0), dict(focus_dist=-1.0), dict(focus_dist=math.inf),
                                 dict(focus_dist=math.nan), dict(defocus_angle=-0.1), dict(defocus_angle=180.0),
                                 dict(defocus_angle=math.nan), dict(defocus_angle=math.inf)])
def test_bad_lens_values_raise(example, bad):
    s = example("tilted_plane", spp=4, focus_dist=4.0, defocus_angle=1.0)
    name = next(iter(bad))
    with pytest.raises(ValueError, match=name):
        tl.render(s, **bad)
    with pytest.raises(ValueError, match=name):
        tl.load_scene(example_path("tilted_plane"), width=8, height=8, **bad)
    # nothing changed on failure
    assert tl.get_lens(s) == (4.0, 1.0)


@pytest.mark.parametrize("kw, name", [(dict(aperture="square"), "aperture"), (dict(fov_axis="z"), "fov_axis"),
                                      (dict(fov=180.0), "fov"), (dict(focus_dist=-2.0), "focus_dist"),
                                      (dict(defocus_angle=200.0), "defocus_angle"),
                                      (dict(to_world=mi.ScalarTransform4f().scale(2.0)), "to_world")])
def test_bad_sensor_properties_raise(kw, name):
    with pytest.raises(Exception, match=name):
        mi.load_dict({"type": "dr_thinlens", "film": {"type": "hdrfilm", "width": 8, "height": 8}, **kw})


def test_bad_scene_inputs(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        tl.load_scene(tmp_path / "missing.xml")
    broken = tmp_path / "broken.xml"
    broken.write_text("<scene version='3.0.0'><shape type='nope'/></scene>")
    with pytest.raises(ValueError, match="broken.xml"):
        tl.load_scene(broken)
    with pytest.raises(ValueError, match="sensor"):
        tl.load_scene({"type": "scene", "sensor": {"type": "orthographic"}})
    with pytest.raises(ValueError, match="spp"):
        tl.render(tl.load_scene(example_path("tilted_plane"), width=8, height=8), spp=0)


def test_scalar_variant_renders_forward(tmp_path):
    """scalar_rgb works for forward renders (in a child process: variants are process-wide)."""
    import subprocess
    import sys
    code = ("import mitsuba as mi; mi.set_variant('scalar_rgb'); import thinlens as tl;"
            "from thinlens.scenes import example_path;"
            "s = tl.load_scene(example_path('spheres'), width=12, height=8, spp=2, focus_dist=6.0, defocus_angle=3.0);"
            "img = tl.render(s); print(img.shape, float(img.mean()) > 0);"
            "imgs = tl.render_lenses(s, [(6.0, 3.0), (4.0, 1.0)]); print(imgs.shape, bool((imgs[0] == img).all()))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "(8, 12, 3) True" in r.stdout
    assert "(2, 8, 12, 3) True" in r.stdout  # one lens at a time there: render() itself


@pytest.mark.parametrize("rfilter", ["box", "gaussian"])
def test_jacobian_through_the_path_integrator_matches_finite_differences(example, rfilter):
    """The path integrator's symbolic loop: a second forward traversal through its traced graph
    crashed Dr.Jit 1.5 (segfault); each tangent now has its own trace (same seed).

    The AD method (the gaussian film: from the default method, which cannot stand for a splatting
    film, with a warning) on the texture plane (no silhouettes), central differences at the same
    seed (common random numbers): measured relative |J - FD| 0.013 / 0.014 (box, 48x32, 32 spp)
    and 0.022 / 0.022 (gaussian, the film path, 24x16, 16 spp: its cost is compiling the AD path
    kernel, 84-144 s on two cores where Dr.Jit's cache lacks it, as in the full suite, 0.3 s
    where it has it); h = 4e-3.
    """
    import mitsuba as mi

    from thinlens.camera import camera_dict, with_sensor
    (w, h_px, spp) = (48, 32, 32) if rfilter == "box" else (24, 16, 16)
    scene = example("tilted_plane", width=w, height=h_px)
    if rfilter != "box":
        film = {"type": "hdrfilm", "width": w, "height": h_px, "rfilter": {"type": rfilter}}
        scene = tl.load_scene(with_sensor(scene, camera_dict(scene, film=film)))
    integ = mi.load_dict({"type": "path", "max_depth": 3})
    if rfilter == "box":
        _, J = tl.jacobian(scene, focus_dist=4, defocus_angle=3, spp=spp, seed=1, integrator=integ, edges=False)
    else:  # the default method on a splatting film: the flow cannot stand for it, "ad" with a warning
        with pytest.warns(UserWarning, match="cannot stand for this scene.*GaussianFilter.*using 'ad'"):
            _, J = tl.jacobian(scene, focus_dist=4, defocus_angle=3, spp=spp, seed=1, integrator=integ)

    def r(f, a):
        return tl.render(scene, focus_dist=f, defocus_angle=a, spp=spp, seed=1, integrator=integ)
    h = 4e-3
    for k, fd in enumerate(((r(4 + h, 3) - r(4 - h, 3)) / (2 * h), (r(4, 3 + h) - r(4, 3 - h)) / (2 * h))):
        assert np.linalg.norm(J[..., k] - fd) / np.linalg.norm(fd) < 0.05, k


LENSES = [(2.5, 1.0), (4.0, 3.0), (6.0, 0.5), (3.0, 6.0), (9.0, 2.0)]


@pytest.mark.parametrize("name,integrator", [("spheres", None), ("tilted_plane", {"type": "path", "max_depth": 3})])
def test_render_lenses_are_the_renders_at_the_same_seed(example, name, integrator):
    """The mosaic's tiles are render() at each lens with the same seed, up to float rounding of the film position.

    The rounding moves a sample by ~1e-7 of the image; where that carries it across a
    silhouette one sample of spp changes. ``python scripts/bench/bench_lenses.py`` (96 lenses,
    three examples, 64x48 at 8 spp, direct and path): RMSE(tiles - renders) at most 1/500
    of the RMSE between two seeds, and at most 4.2e-4 of the values off by more than 1e-4.
    Bounds: 1/100 and 2e-3 (about 5x those). Another seed must be off everywhere.
    """
    from thinlens.render import render_lenses
    s = example(name, spp=8)
    integ = None if integrator is None else mi.load_dict(integrator)
    tiles = render_lenses(s, LENSES, spp=8, seed=3, integrator=integ)
    assert tiles.shape == (len(LENSES), H, W, 3)
    ref = np.stack([tl.render(s, focus_dist=f, defocus_angle=a, spp=8, seed=3, integrator=integ) for f, a in LENSES])
    other = np.stack([tl.render(s, focus_dist=f, defocus_angle=a, spp=8, seed=4, integrator=integ) for f, a in LENSES])
    rms = lambda x: float(np.sqrt(np.mean(np.square(x, dtype=np.float64))))  # noqa: E731
    assert rms(tiles - ref) <= rms(other - ref) / 100
    assert np.mean(np.abs(tiles - ref) > 1e-4) <= 2e-3
    assert np.mean(np.abs(other - ref) > 1e-4) > 0.5


def test_render_lenses_falls_back_where_a_mosaic_cannot_stand_for_the_film(example):
    """A Gaussian pixel filter would splat across tile borders: the lenses are then rendered one by one.

    (Equal up to the order of the filter's atomic splats, which float addition notices.)
    """
    from thinlens.render import mosaic_film, render_lenses
    s = tl.load_scene(example_path("spheres"), width=W, height=H, spp=8)
    sensor_dict = tl.camera.camera_dict(s, film={"type": "hdrfilm", "width": W, "height": H})  # Gaussian filter
    g = tl.camera.with_sensor(s, sensor_dict)
    assert mosaic_film(tl.sensor_of(g).film()) is None
    tiles = render_lenses(g, LENSES[:2], spp=8, seed=3)
    for (f, a), tile in zip(LENSES[:2], tiles):
        assert np.abs(tile - tl.render(g, focus_dist=f, defocus_angle=a, spp=8, seed=3)).max() <= 1e-5


def test_mosaic_sensor_refuses_bad_tiles_and_lens_counts():
    import thinlens.mosaic  # noqa: F401  (registers dr_thinlens_mosaic)
    film = {"type": "hdrfilm", "width": 30, "height": 20, "rfilter": {"type": "box"}}
    with pytest.raises(Exception, match="tiles_x, tiles_y"):
        mi.load_dict({"type": "dr_thinlens_mosaic", "tiles_x": 4, "tiles_y": 2, "film": film})
    sensor = mi.load_dict({"type": "dr_thinlens_mosaic", "tiles_x": 3, "tiles_y": 2, "film": film})
    p = mi.traverse(sensor)
    p["focus_dist"] = mi.Float([1.0, 2.0])
    with pytest.raises(ValueError, match="focus_dist: 2 values for 6 tiles"):
        p.update()
