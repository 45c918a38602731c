"""Boundary (occlusion-edge) term of the lens Jacobian against finite differences.

Reference: central differences of Mitsuba's built-in ``thinlens`` with common
random numbers (:func:`thinlens.validation.fd_jacobian`), over several seeds; the
seed-to-seed spread gives its standard error. The Jacobian under test uses the
same seeds as the reference (common random numbers between the two as well: the
built-in thinlens and dr_thinlens draw the same samples for a seed), so the
combined standard error is that of the per-seed difference J_s - FD_s (its
spread over seeds, covariance included). A projection passes when

    |mean_s(J_s - FD_s)| <= max(5 % |mean(FD)|, 3 * se(J_s - FD_s)).

Lens: defocus_angle 6 degrees. A first version at 3 degrees (12 seeds x 512
spp, unpaired errors) could not tell the interior-only Jacobian from the
corrected one (within 1.5x and 1.0x of the tolerance); the boundary term's
share of a smooth projection grows with the circle of confusion, so the wider
aperture gives the comparison its power.

Noise note: the interior term (Dr.Jit AD) is heavy-tailed at grazing rays on
spheres (hit-point velocity ~ 1/cos): a single sample can carry ~20x a pixel's
usual derivative. With 12 seeds x 512 spp one such outlier put a spheres
projection at 1.13x its tolerance; the budget is therefore spread over more
seeds (24 x 256 spp, same total), which estimates the spread of such tails better.
"""
import math

import numpy as np
import pytest

import thinlens as tl
from thinlens import edges as E
from thinlens import camera as C  # noqa: E402
from thinlens import validation as V  # noqa: E402
from thinlens import suite as S  # noqa: E402
from thinlens.scenes import example_path as _example_path


def example_path(name):
    # box_wall.xml sits with the bundled examples (scenes.EXAMPLES does not list it)
    return _example_path("spheres").parent / f"{name}.xml"

W, H = 48, 32
SEEDS = 24
SPP = 256          # Jacobian and FD reference, per seed
N_SMOOTH = 4       # smooth random weight maps (plus the flat one)
FMAX = 5           # their cosines have 1..FMAX cycles per image

CASES = {
    # lens chosen from the scene layout (focus between near and far objects), not tuned
    "spheres": dict(focus_dist=6.5, defocus_angle=6.0),
    "box_wall": dict(focus_dist=8.0, defocus_angle=6.0),
}


def _tolerance(fd_mean, se):
    return np.maximum(0.05 * np.abs(fd_mean), 3.0 * se)


@pytest.fixture(scope="module")
def measured():
    out = {}
    for name, lens in CASES.items():
        sc = tl.load_scene(example_path(name), width=W, height=H, spp=SPP, **lens)
        twin = C.builtin_twin(sc)
        maps = V.smooth_weight_maps(H, W, N_SMOOTH, seed=7, FMAX=FMAX)
        fd, interior, full = [], [], []
        edge_spp = E.edge_spp(SPP)
        for s in range(SEEDS):
            fd.append(V.projections(V.fd_jacobian(twin, seed=s, spp=SPP, **lens), maps))
            _, j_int = tl.jacobian(sc, spp=SPP, seed=s, edges=False, **lens, method="ad")
            b = E.boundary_jacobian(sc, spp=edge_spp, seed=s)
            interior.append(V.projections(j_int, maps))
            full.append(V.projections(j_int + b, maps))
        out[name] = dict(sc=sc, lens=lens, maps=maps, fd=np.array(fd), interior=np.array(interior),
                         full=np.array(full), j_int0=j_int, b0=b, seed0=SEEDS - 1)
    return out


def _compare(est, fd):
    """Paired over seeds: mean difference and its tolerance, per (map, parameter)."""
    d = est - fd
    se = d.std(0, ddof=1) / np.sqrt(len(d))
    diff = d.mean(0)
    tol = _tolerance(fd.mean(0), se)
    return diff, tol


@pytest.mark.parametrize("name", list(CASES))
def test_jacobian_matches_fd(measured, name):
    m = measured[name]
    diff, tol = _compare(m["full"], m["fd"])
    bad = np.argwhere(np.abs(diff) > tol)
    print(f"\n{name}: corrected Jacobian, worst |J - FD| / tolerance = {np.max(np.abs(diff) / tol):.2f}")
    assert len(bad) == 0, (f"{name}: projections (map, param) {bad.tolist()} off: "
                           f"diff {diff[tuple(bad.T)]} tol {tol[tuple(bad.T)]}; FD {m['fd'].mean(0)}")


@pytest.mark.parametrize("name", list(CASES))
def test_interior_only_fails(measured, name):
    m = measured[name]
    diff, tol = _compare(m["interior"], m["fd"])
    worst = float(np.max(np.abs(diff) / tol))
    print(f"\n{name}: interior only, worst |J - FD| / tolerance = {worst:.2f}")
    # a clear margin: some projection is off by more than twice its tolerance
    assert worst > 2.0, f"{name}: interior-only Jacobian within {worst:.2f} x tolerance of FD"


@pytest.mark.parametrize("name", list(CASES))
def test_jacobian_edges_hook(measured, name):
    """render.jacobian(edges=True) is the interior term plus boundary_jacobian at the default budget."""
    m = measured[name]
    s = m["seed0"]
    _, j = tl.jacobian(m["sc"], spp=SPP, seed=s, **m["lens"], method="ad")
    expect = m["j_int0"] + m["b0"]
    assert np.allclose(j, expect, atol=1e-5 * max(1.0, float(np.abs(expect).max())))
    assert np.abs(m["b0"]).sum() > 0


def test_boundary_seed_and_budget():
    sc = tl.load_scene(example_path("spheres"), width=W, height=H, spp=4, focus_dist=6.5, defocus_angle=3.0)
    a = E.boundary_jacobian(sc, spp=4, seed=3)
    assert a.shape == (H, W, 3, 2) and a.dtype == np.float32
    assert np.array_equal(a, E.boundary_jacobian(sc, spp=4, seed=3))
    assert not np.array_equal(a, E.boundary_jacobian(sc, spp=4, seed=4))
    # pinhole: nothing moves to first order
    tl.set_lens(sc, defocus_angle=0.0)
    assert not np.any(E.boundary_jacobian(sc, spp=4, seed=3))


def test_fractional_budget_estimates_the_same_term():
    """Half an edge sample per pixel (the fit's spp/4 stage: spp 8 -> 0.5) estimates the same
    boundary term as a larger budget: weight-map projections agree within 4 combined standard
    errors (spreads measured over the seeds here)."""
    sc = tl.load_scene(example_path("spheres"), width=W, height=H, spp=4, focus_dist=6.5, defocus_angle=3.0)
    maps = V.smooth_weight_maps(H, W, 3)
    lo = np.array([V.projections(E.boundary_jacobian(sc, spp=0.5, seed=s), maps) for s in range(16)])
    hi = np.array([V.projections(E.boundary_jacobian(sc, spp=8, seed=100 + s), maps) for s in range(4)])
    se = np.sqrt(lo.var(0, ddof=1) / len(lo) + hi.var(0, ddof=1) / len(hi))
    assert np.all(np.abs(lo.mean(0) - hi.mean(0)) < 4 * se), (lo.mean(0), hi.mean(0), se)
    assert lo.std(0, ddof=1).mean() > hi.std(0, ddof=1).mean()  # fewer samples, more spread
    for bad in (0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="spp"):
            E.boundary_jacobian(sc, spp=bad)


def _full_vs_fd(scene_obj, lens, seeds=6, spp=256):
    """Projections of the full Jacobian and of the CRN finite differences over seeds, compared."""
    sc = tl.load_scene(scene_obj, **lens)
    twin = C.builtin_twin(sc)
    maps = V.smooth_weight_maps(H, W, N_SMOOTH, seed=7, FMAX=FMAX)
    fd, full = [], []
    for s in range(seeds):
        fd.append(V.projections(V.fd_jacobian(twin, seed=s, spp=spp, **lens), maps))
        full.append(V.projections(tl.jacobian(sc, spp=spp, seed=s, **lens, method="ad")[1], maps))
    return _compare(np.array(full), np.array(fd))


def test_pure_edge_scene_matches_fd():
    """Constant-albedo shapes (sphere, cube mesh, rectangle, disk) under a constant sky: the
    derivative is (almost) all boundary term, so the edge estimator is checked on its own."""
    import mitsuba as mi

    def diffuse(rgb, two=False):
        b = {"type": "diffuse", "reflectance": {"type": "rgb", "value": rgb}}
        return {"type": "twosided", "bsdf": b} if two else b
    T = mi.ScalarTransform4f
    d = {"type": "scene", "integrator": {"type": "direct"},
         "sensor": {"type": "perspective", "fov": 40.0,
                    "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": 64}},
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.2, 0.3, 0.4]}},
         "sphere": {"type": "sphere", "center": [-1.0, -0.5, 4.0], "radius": 0.5, "bsdf": diffuse([0.9, 0.5, 0.1])},
         "cube": {"type": "cube", "to_world": T().translate([0.3, 0.1, 7.0]).rotate([0.3, 1, 0.2], 35).scale(0.8),
                  "bsdf": diffuse([0.1, 0.8, 0.3])},
         "rect": {"type": "rectangle", "to_world": T().translate([1.2, -0.6, 3.5]).rotate([0, 1, 0], 30).scale(0.4),
                  "bsdf": diffuse([0.6, 0.6, 0.9], True)},
         "disk": {"type": "disk", "to_world": T().translate([-1.6, 0.6, 9.0]).rotate([1, 0, 0], 20).scale(0.8),
                  "bsdf": diffuse([0.8, 0.8, 0.2], True)}}
    diff, tol = _full_vs_fd(mi.load_dict(d), dict(focus_dist=5.5, defocus_angle=4.0))
    print(f"\npure-edge scene: worst |J - FD| / tolerance = {np.max(np.abs(diff) / tol):.2f}")
    assert np.all(np.abs(diff) <= tol), (diff, tol)


def test_obj_mesh_silhouettes_match_fd(tmp_path):
    """A flat-shaded OBJ mesh (UV sphere, shared vertices, welded edges) under a constant sky:
    its silhouette edges change with the lens point; the derivative is all boundary term."""
    import mitsuba as mi
    nu, nv = 24, 12
    V = [[math.sin(math.pi * j / nv) * math.cos(2 * math.pi * i / nu), math.cos(math.pi * j / nv),
          math.sin(math.pi * j / nv) * math.sin(2 * math.pi * i / nu)] for j in range(nv + 1) for i in range(nu)]
    F = []
    for j in range(nv):
        for i in range(nu):
            a, b = j * nu + i, j * nu + (i + 1) % nu
            c, d = a + nu, b + nu
            F += [[a, b, c], [b, d, c]]
    obj = tmp_path / "ball.obj"
    obj.write_text("".join("v %f %f %f\n" % tuple(v) for v in V)
                   + "".join("f %d %d %d\n" % (f[0] + 1, f[1] + 1, f[2] + 1) for f in F))
    d = {"type": "scene", "integrator": {"type": "direct"},
         "sensor": {"type": "perspective", "fov": 40.0,
                    "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": 64}},
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.2, 0.3, 0.4]}},
         "ball": {"type": "obj", "filename": str(obj), "face_normals": True,
                  "to_world": mi.ScalarTransform4f().translate([-0.5, -0.2, 7.0]).scale(0.9),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.9, 0.5, 0.1]}}}}
    diff, tol = _full_vs_fd(mi.load_dict(d), dict(focus_dist=5.5, defocus_angle=4.0))
    print(f"\nOBJ mesh: worst |J - FD| / tolerance = {np.max(np.abs(diff) / tol):.2f}")
    assert np.all(np.abs(diff) <= tol), (diff, tol)


def _sky_scene(shapes, spp=64, camera="perspective"):
    d = {"type": "scene", "integrator": {"type": "direct"},
         "sensor": {"type": camera, "fov": 40.0,
                    "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": spp}},
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.2, 0.3, 0.4]}}}
    d.update(shapes)
    return d


def _twosided(rgb):
    return {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": rgb}}}


def test_cylinder_matches_fd():
    """Two open cylinders (one affinely scaled, seen into its opening): silhouette lines and rim
    circles. Measured at 6 seeds x 256 spp: worst |J - FD| = 0.60 x tolerance, the interior term
    alone 2.25 x, so the bound below (1.0, the tolerance itself) has room for the noise."""
    import mitsuba as mi
    T = mi.ScalarTransform4f
    d = _sky_scene({
        "cyl": {"type": "cylinder", "bsdf": _twosided([0.9, 0.5, 0.1]),
                "to_world": T().translate([-0.6, -0.3, 5.0]).rotate([1, 0.3, 0], 60).scale([0.5, 0.5, 1.4])},
        "cyl2": {"type": "cylinder", "p0": [0.8, -0.8, 7.0], "p1": [1.0, 0.9, 8.0], "radius": 0.35,
                 "bsdf": _twosided([0.1, 0.8, 0.3])}})
    diff, tol = _full_vs_fd(mi.load_dict(d), dict(focus_dist=5.5, defocus_angle=4.0))
    print(f"\ncylinders: worst |J - FD| / tolerance = {np.max(np.abs(diff) / tol):.2f}")
    assert np.all(np.abs(diff) <= tol), (diff, tol)


def test_untraced_shape_is_warned_not_refused(tmp_path):
    """A linear curve and an instance of a shape group are not traced by the edge term: the
    Jacobian is still computed (finite), one warning names both, and the sphere next to them
    keeps its boundary term (as large as without them, same seed: the curve and instance
    sit away from the sphere's rim)."""
    import mitsuba as mi
    curve = tmp_path / "curve.txt"
    curve.write_text("1.2 -0.8 6 0.06\n1.3 0 6 0.06\n1.7 0.4 6 0.06\n")
    sphere = {"type": "sphere", "center": [-0.8, 0.0, 5.0], "radius": 0.6, "bsdf": _twosided([0.9, 0.5, 0.1])}
    extra = {"crv": {"type": "linearcurve", "filename": str(curve), "bsdf": _twosided([0.1, 0.8, 0.3])},
             "grp": {"type": "shapegroup", "ball": {"type": "sphere", "radius": 0.3, "bsdf": _twosided([0.2, 0.2, 0.9])}},
             "inst": {"type": "instance", "shapegroup": {"type": "ref", "id": "grp"},
                      "to_world": mi.ScalarTransform4f().translate([0.9, 0.8, 8.0])}}
    lens = dict(focus_dist=5.5, defocus_angle=4.0)
    # dr_thinlens in the dict: load_scene keeps the scene (re-hosting an instance in a new
    # scene fails in Mitsuba: its shape group is not among scene.shapes())
    full = tl.load_scene(mi.load_dict(_sky_scene({"s": sphere, **extra}, spp=16, camera="dr_thinlens")), **lens)
    alone = tl.load_scene(mi.load_dict(_sky_scene({"s": sphere}, spp=16, camera="dr_thinlens")), **lens)
    with pytest.warns(E.EdgeFallbackWarning) as rec:
        img, jac = tl.jacobian(full, spp=16, seed=2, **lens, method="ad")
    msgs = [str(w.message) for w in rec if issubclass(w.category, E.EdgeFallbackWarning)]
    assert len(msgs) == 1 and "LinearCurve 'crv'" in msgs[0] and "Instance 'inst'" in msgs[0], msgs
    assert np.all(np.isfinite(jac)) and np.abs(jac).max() > 0
    b_full, b_alone = E.boundary_jacobian(full, spp=4, seed=3), E.boundary_jacobian(alone, spp=4, seed=3)
    left = np.s_[:, W // 2:]  # the sphere's half of the image (world -x is on the image's right)
    assert np.abs(b_full[left]).sum() > 0
    # same samples; only the direct integrator's shadow rays differ (the extra shapes hide a
    # little of the sky from the sphere): measured ratio 1.003
    ratio = np.abs(b_full[left]).sum() / np.abs(b_alone[left]).sum()
    assert abs(ratio - 1) < 0.02, ratio


def _cornell(w, h, spp):
    """A Cornell-like box: rectangles for walls, an area light below the ceiling (seen by the
    camera), a cube mesh resting on the floor and a sphere touching it; path max_depth 6."""
    import mitsuba as mi
    T = mi.ScalarTransform4f

    def dif(rgb):
        return {"type": "diffuse", "reflectance": {"type": "rgb", "value": rgb}}
    grey = dif([0.7, 0.7, 0.7])
    return {"type": "scene", "integrator": {"type": "path", "max_depth": 6},
            "sensor": {"type": "perspective", "fov": 55.0, "to_world": T().look_at([0, 1, 3.0], [0, 1.05, 0], [0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}},
                       "sampler": {"type": "independent", "sample_count": spp}},
            "floor": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90), "bsdf": grey},
            "ceil": {"type": "rectangle", "to_world": T().translate([0, 2, 0]).rotate([1, 0, 0], 90), "bsdf": grey},
            "back": {"type": "rectangle", "to_world": T().translate([0, 1, -1]), "bsdf": grey},
            "left": {"type": "rectangle", "to_world": T().translate([-1, 1, 0]).rotate([0, 1, 0], 90), "bsdf": dif([0.7, 0.1, 0.1])},
            "right": {"type": "rectangle", "to_world": T().translate([1, 1, 0]).rotate([0, 1, 0], -90), "bsdf": dif([0.1, 0.7, 0.1])},
            "light": {"type": "rectangle", "to_world": T().translate([0, 1.99, 0]).rotate([1, 0, 0], 90).scale(0.3),
                      "bsdf": dif([0, 0, 0]), "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [15, 15, 15]}}},
            "cube": {"type": "cube", "to_world": T().translate([0.35, 0.3, -0.2]).rotate([0, 1, 0], 20).scale(0.3), "bsdf": grey},
            "ball": {"type": "sphere", "center": [-0.4, 0.35, 0.3], "radius": 0.35, "bsdf": grey}}


def test_area_lit_interior_is_finite():
    """Area light seen directly, path tracing, rectangles meeting at the box's corners, a cube on
    the floor: the Jacobian (interior and boundary term) is finite at several lenses and seeds,
    its image is render()'s, and the boundary term is not empty (occlusion edges in view)."""
    import mitsuba as mi
    sc = tl.load_scene(mi.load_dict(_cornell(W, H, 16)))
    for f, a, seed in ((2.6, 4.0, 0), (2.6, 4.0, 1), (1.0, 12.0, 2), (6.0, 0.5, 3)):
        img, jac = tl.jacobian(sc, focus_dist=f, defocus_angle=a, spp=16, seed=seed, method="ad")
        assert np.all(np.isfinite(jac)) and img.max() > 5.0  # the light (radiance 15) in view; walls stay under 2
        assert np.abs(img - tl.render(sc, focus_dist=f, defocus_angle=a, spp=16, seed=seed)).max() < 1e-3
    b = E.boundary_jacobian(sc, spp=2, seed=0, focus_dist=2.6, defocus_angle=4.0)
    assert np.all(np.isfinite(b)) and np.abs(b).sum() > 0


_HEAD_ON_LIGHT = """<scene version="3.0.0">
    <integrator type="direct"/>
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world"><lookat origin="0, 1.2, -0.5" target="0, 0.7, 5" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
        <film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="48"/><rfilter type="%s"/></film>
    </sensor>
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.5" y="0.3"/><rotate y="1" angle="180"/><translate x="0.3" y="1.4" z="3"/></transform>
        <emitter type="area"><rgb name="radiance" value="12"/></emitter>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="8"/><rotate y="1" angle="180"/><translate z="6"/></transform>
    </shape>
</scene>"""


@pytest.mark.parametrize("rfilter", ["box", "gaussian"])
def test_an_area_light_seen_head_on_has_a_finite_jacobian_under_direct(rfilter):
    """A rectangle light turned to face the camera (an XML rotate of 180 degrees) under ``direct``: emitter
    sampling from a camera ray's hit on the light toward the light itself picks a direction in its plane
    (pdf ~1e19, the plane's rotation not exact) and overflows Dr.Jit's forward derivative: 84-320 NaN pixels
    in such scenes before, and a fit that died. Such a sample's derivative is the constant emission's, 0. The
    Jacobian is finite, and inside the light's outline (2 px in from it) the interior term is exactly 0; with
    the film's own Gaussian rfilter (Mitsuba's render splats the samples) as with a box film (the per-sample
    path), and its image is render()'s."""
    import mitsuba as mi
    from scipy.ndimage import binary_erosion
    sc = tl.load_scene(mi.load_string(_HEAD_ON_LIGHT % rfilter))
    light = binary_erosion(tl.render(sc, focus_dist=2.8, defocus_angle=0.0, spp=16).min(-1) > 11.99, iterations=2)
    assert light.sum() >= 20
    for seed in range(3):
        img, jac = tl.jacobian(sc, focus_dist=2.8, defocus_angle=1.6, spp=16, seed=seed, method="ad", edges=False)
        assert np.all(np.isfinite(jac)) and np.all(jac[light] == 0)
        assert np.abs(img - tl.render(sc, focus_dist=2.8, defocus_angle=1.6, spp=16, seed=seed)).max() < 1e-3
    _, jac = tl.jacobian(sc, focus_dist=2.8, defocus_angle=1.6, spp=16, seed=0, method="ad")
    assert np.all(np.isfinite(jac)) and np.abs(jac).max() > 0


def test_smooth_mesh_has_no_crease_term(tmp_path):
    """A smooth-shaded icosphere PLY (vertex normals) under a sun: its edges are candidates only
    where they are silhouettes from the sample's lens point, so the boundary term inside its
    outline (pixels 3 px or more from the rim) is exactly 0, while the same mesh loaded with
    face_normals (flat: every crease a radiance jump under the sun) has one there. The Jacobian
    is finite. (Its rim term is biased by the shading terminator: docs/edges.md, Limits.)"""
    import mitsuba as mi
    from scipy.ndimage import binary_erosion
    ply = S.icosphere_ply(tmp_path / "ico.ply", level=3)
    lens = dict(focus_dist=5.5, defocus_angle=4.0)

    def scene(flat):
        d = _sky_scene({"ball": {"type": "ply", "filename": str(ply), "face_normals": flat,
                                 "to_world": mi.ScalarTransform4f().translate([0.0, 0.0, 5.0]).scale(0.9),
                                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.9, 0.5, 0.1]}}},
                        "sun": {"type": "directional", "direction": [0.4, -0.6, 1.0],
                                "irradiance": {"type": "rgb", "value": [3.0, 3.0, 3.0]}}}, spp=16)
        return tl.load_scene(mi.load_dict(d), **lens)
    smooth, flat = scene(False), scene(True)
    assert smooth.shapes()[0].has_vertex_normals()
    sky = np.array([0.2, 0.3, 0.4])
    pin = tl.render(smooth, focus_dist=5.5, defocus_angle=0.0, spp=16)
    inside = binary_erosion(np.abs(pin - sky).max(-1) > 1e-4, iterations=3)
    assert inside.sum() > 50
    _, jac = tl.jacobian(smooth, spp=16, seed=1, **lens, method="ad")
    assert np.all(np.isfinite(jac))
    b_smooth = E.boundary_jacobian(smooth, spp=8, seed=1)
    b_flat = E.boundary_jacobian(flat, spp=8, seed=1)
    assert np.abs(b_smooth[~inside]).sum() > 0 and np.abs(b_flat[inside]).sum() > 0
    assert not np.any(b_smooth[inside])


def test_segment_ranges_are_the_hull_of_what_may_be_seen(example):
    """_segment_ranges against the point test it solves: random segments (in front of, behind and across the
    near plane and the focal plane, on and off the film, at a wide lens), 4097 points each. Every point
    :meth:`_Camera.possibly_visible` passes lies in its segment's [q0, q1]; the range is that hull to one
    point's spacing, and the weight its on-screen length to a few parts in a thousand (the points' sum falls
    short by up to a spacing); a segment with no row has no such point."""
    from thinlens.camera import set_lens
    from thinlens.edges.table import _Camera, _segment_ranges
    s = set_lens(example("spheres", width=48, height=32), focus_dist=3.0, defocus_angle=20.0)
    cam = _Camera(s, 3.0, 20.0)
    rng = np.random.default_rng(0)
    mid = rng.uniform([-6, -4, -1], [6, 4, 12], (4000, 3))
    p0, p1 = mid + rng.normal(size=(2, 4000, 3)) * rng.choice([0.05, 0.5, 3.0], (2, 4000, 1))
    seen, q0, q1, w = _segment_ranges(p0, p1, cam)
    q = np.linspace(0.0, 1.0, 4097)
    x = p0[:, None] + q[:, None] * (p1 - p0)[:, None]
    vis = cam.possibly_visible(x.reshape(-1, 3)).reshape(4000, -1)
    row = np.full(4000, -1)
    row[seen] = np.arange(len(seen))
    assert not np.any(vis[row < 0])
    assert 300 < len(seen) < 3700 and np.count_nonzero(vis.all(axis=1)) > 300
    r = row[seen]
    lo, hi = np.where(vis[seen], q, 2.0).min(axis=1), np.where(vis[seen], q, -1.0).max(axis=1)
    found = hi >= lo
    # pieces shorter than a point's spacing: none of 1634 rows here; the points can miss a few
    assert np.count_nonzero(~found) < 0.01 * len(seen)
    step = q[1]
    assert np.all(q0[r][found] <= lo[found] + 1e-9) and np.all(q1[r][found] >= hi[found] - 1e-9)
    assert np.all(q0[r][found] >= lo[found] - step - 1e-6) and np.all(q1[r][found] <= hi[found] + step + 1e-6)
    p = np.stack(cam.project([x[..., 0], x[..., 1], np.where(x[..., 2] > cam.near, x[..., 2], 1.0)], [0.0, 0.0]),
                 axis=-1)[seen]
    both = vis[seen][:, 1:] & vis[seen][:, :-1]
    dense_w = np.where(both, np.linalg.norm(p[:, 1:] - p[:, :-1], axis=-1), 0.0).sum(axis=1)
    whole = vis[seen].all(axis=1)
    assert np.allclose(w[whole], dense_w[whole], rtol=1e-6)
    assert np.all(w[found] >= dense_w[found] * (1 - 1e-6))
    # measured: median 1.0003, 90th percentile 1.0019 (the points' sum stops up to a spacing short at each end)
    assert np.median(w[found & ~whole] / np.maximum(dense_w[found & ~whole], 1e-12)) < 1.003


def test_coincident_segments_are_listed_once():
    """Collinear rows that overlap are cut at every end: a stretch two rows cover becomes one always-row
    (flag 1, no normals), a stretch one row covers keeps that row; disjoint rows on one line, and
    near but distinct lines, are left alone."""
    from thinlens.edges.coincident import merge_segments

    def row(p0, p1, flag=0.0, n=(0, 0, 1)):
        return np.concatenate([p0, p1, n, n, [flag]]).astype(float)
    x = np.array([1.0, 0, 0])
    base = np.array([0.3, -0.2, 5.0])
    rows = np.array([row(base, base + 2 * x, 2.0),           # [0, 2]
                     row(base + 3 * x, base + 1 * x, 0.0),   # [1, 3], reversed
                     row(base + 4 * x, base + 5 * x, 1.0),   # [4, 5]: on the line, overlaps nothing
                     row(base + [0, 1e-3, 0], base + [2, 1e-3, 0], 1.0),  # a near, distinct line
                     row([0, 0, 7.0], [0, 1.0, 7.0], 1.0)])  # elsewhere
    out = merge_segments(rows, scale=10.0)
    on_line = out[np.all(np.abs(out[:, [1, 2, 4, 5]] - [-0.2, 5.0, -0.2, 5.0]) < 1e-9, axis=1)]
    spans = sorted((min(r[0], r[3]) - 0.3, max(r[0], r[3]) - 0.3, r[12]) for r in on_line)
    assert np.allclose([s[:2] for s in spans], [(0, 1), (1, 2), (2, 3), (4, 5)]), spans
    assert [s[2] for s in spans] == [2.0, 1.0, 0.0, 1.0]
    shared = on_line[np.isclose(np.minimum(on_line[:, 0], on_line[:, 3]), 1.3)][0]
    assert not np.any(shared[6:12])
    assert len(out) == len(on_line) + 2
    assert len(merge_segments(rows[:1], scale=10.0)) == 1


def test_shapes_that_share_a_border_count_it_once(tmp_path):
    """Borders two shapes share are one discontinuity, not two: a backdrop of two rectangles of two
    colours side by side, a floor meeting it at its lower border, a cylinder capped by two disks, and
    a ball made of two OBJ halves of two colours (as a renderer's export splits a mesh by material),
    under a constant sky. Listed once each, the full Jacobian matches the finite differences; listed
    twice, the shared borders' jumps counted double and Blender's two-tone ground gave a Jacobian of
    about twice the finite differences (docs/edges.md, "Shared borders")."""
    import mitsuba as mi
    T = mi.ScalarTransform4f
    nu, nv = 24, 12
    verts = [[math.sin(math.pi * j / nv) * math.cos(2 * math.pi * i / nu), math.cos(math.pi * j / nv),
              math.sin(math.pi * j / nv) * math.sin(2 * math.pi * i / nu)] for j in range(nv + 1) for i in range(nu)]
    halves = {0: [], 1: []}
    for j in range(nv):
        for i in range(nu):
            a, b = j * nu + i, j * nu + (i + 1) % nu
            halves[int(j >= nv // 2)] += [[a, b, a + nu], [b, b + nu, a + nu]]
    shapes = {}
    for k, faces in halves.items():
        obj = tmp_path / f"half{k}.obj"
        obj.write_text("".join("v %f %f %f\n" % tuple(v) for v in verts)
                       + "".join("f %d %d %d\n" % (f[0] + 1, f[1] + 1, f[2] + 1) for f in faces))
        shapes[f"half{k}"] = {"type": "obj", "filename": str(obj), "face_normals": True,
                              "to_world": T().translate([-0.9, 0.35, 5.0]).rotate([1, 0, 0], 70).scale(0.6),
                              "bsdf": _twosided([0.9, 0.5, 0.1] if k else [0.2, 0.3, 0.9])}
    shapes.update({
        # the backdrop fills the view; the floor meets its lower border (a concave corner)
        "back_l": {"type": "rectangle", "to_world": T().translate([-3.5, 1.2, 9.0]).rotate([0, 1, 0], 180).scale([3.5, 2.0, 1]),
                   "bsdf": _twosided([0.8, 0.8, 0.8])},
        "back_r": {"type": "rectangle", "to_world": T().translate([3.5, 1.2, 9.0]).rotate([0, 1, 0], 180).scale([3.5, 2.0, 1]),
                   "bsdf": _twosided([0.15, 0.1, 0.1])},
        "floor": {"type": "rectangle", "to_world": T().translate([0.0, -0.8, 6.0]).rotate([1, 0, 0], -90).scale([7, 3, 1]),
                  "bsdf": _twosided([0.4, 0.6, 0.3])},
        "cyl": {"type": "cylinder", "p0": [0.9, -0.3, 4.5], "p1": [1.1, 0.5, 5.2], "radius": 0.3,
                "bsdf": _twosided([0.1, 0.8, 0.3])}})
    axis = np.array([0.2, 0.8, 0.7])
    for k, (c, n) in enumerate((([0.9, -0.3, 4.5], -axis), ([1.1, 0.5, 5.2], axis))):
        shapes[f"cap{k}"] = {"type": "disk", "bsdf": _twosided([0.9, 0.2, 0.6]),
                             "to_world": T().translate(c).look_at([0, 0, 0], n, [1, 0, 0] if k else [0, 0, 1]).scale(0.3)}
    sc = mi.load_dict(_sky_scene(shapes))
    from thinlens.edges.curves import _scene_curves
    from thinlens.sensor import _matrix
    lens = dict(focus_dist=5.5, defocus_angle=4.0)
    diff, tol = _full_vs_fd(sc, lens)
    print(f"\nshared borders: worst |J - FD| / tolerance = {np.max(np.abs(diff) / tol):.2f}")
    assert np.all(np.abs(diff) <= tol), (diff, tol)
    cv, _ = _scene_curves(tl.load_scene(sc, **lens), np.linalg.inv(_matrix(mi.ScalarTransform4f())), 0.2)
    assert len(cv.circles) == 2  # the cylinder's rims and its caps' borders: one circle each


def test_edge_budget_follows_the_two_terms_noise():
    """edges.edge_budget: the pilot where the edge term's noise is small beside the interior's, the cap
    where the interior term has none (an emission-only scene), levels pilot * 4^k in between at the
    count that minimises the noise per cost, n = spp sqrt(V_e / (V_i EDGE_COST))."""
    from thinlens.edges import budget as B
    spp, pilot = 64.0, 4.0
    jac = np.ones((4, 4, 3, 2))  # squared norm of the channel sums: 16 * 9 per parameter
    unit = np.full((4, 4, 2), 9.0 / 16)  # variance summed over pixels: 9 per parameter

    def budget(v_i, v_e):  # per-sample relative variances of the two terms
        return B.edge_budget(spp, unit * v_i / spp, unit * v_e / pilot, pilot, jac)
    assert budget(1.0, 0.0) == pilot
    assert budget(1.0, 1e-3) == pilot
    assert budget(0.0, 1.0) == B.MAX_EDGE_SPP_RATIO * spp
    assert budget(1.0, 1e6) == B.MAX_EDGE_SPP_RATIO * spp
    for level in (1, 2):  # the best count at a level, and a factor sqrt(4) either side of it, round to it
        v_e = B.EDGE_COST * (pilot * 4 ** level / spp) ** 2
        for k in (0.55, 1.0, 1.8):
            assert budget(1.0, v_e * k ** 2) == pilot * 4 ** level, (level, k)


def test_area_lit_interior_draws_more_edge_samples_and_stays_unbiased():
    """On the Cornell box the area light's border in view is a jump of 15 against walls under 2: the
    pilot's edge noise is most of the Jacobian's, so jacobian(method="ad") draws the edge term again
    at a higher budget. Measured (32x24, 16 spp, 8 seeds): its seed-to-seed spread is well under the
    pilot budget's (edge_spp=edges.edge_spp(spp)), and the two means agree within their errors."""
    import mitsuba as mi
    from thinlens.edges import budget as B
    chosen = []
    orig = B.edge_budget

    def spy(*a, **k):
        chosen.append(orig(*a, **k) / a[0])
        return chosen[-1] * a[0]
    sc = tl.load_scene(mi.load_dict(_cornell(32, 24, 16)))
    lens = dict(focus_dist=2.6, defocus_angle=4.0)
    B.edge_budget = spy
    try:
        adapt = np.array([tl.jacobian(sc, spp=16, seed=s, **lens, method="ad")[1] for s in range(8)]).sum(3)
    finally:
        B.edge_budget = orig
    pilot = np.array([tl.jacobian(sc, spp=16, seed=s, **lens, method="ad", edge_spp=E.edge_spp(16))[1]
                      for s in range(8)]).sum(3)
    assert min(chosen) > E.EDGE_SPP_RATIO
    spread = [np.sqrt(x.var(0, ddof=1).sum((0, 1))) for x in (adapt, pilot)]
    print(f"\nedge budget {sorted(set(chosen))} x spp; spread adaptive / pilot: {spread[0] / spread[1]}")
    # measured 0.29 / 0.32 (the budget is 16x the pilot's: the edge term's spread at most 1/4 of its own);
    # 0.6 leaves the 8-seed spreads' own uncertainty (about +-25% each) room
    assert np.all(spread[0] < 0.6 * spread[1])
    d = adapt.mean(0).sum((0, 1)) - pilot.mean(0).sum((0, 1))
    se = np.sqrt(adapt.sum((1, 2)).var(0, ddof=1) / 8 + pilot.sum((1, 2)).var(0, ddof=1) / 8)
    # 8 seeds a side: the z is t-like with ~7-14 degrees of freedom, P(|t_7| > 3.5) = 1%
    assert np.all(np.abs(d) <= 3.5 * se), (d, se)


def test_curves_are_kept_by_content_and_follow_a_changed_scene():
    """The edge term's curves are kept between calls (a mesh's welded edges, the scene's merged curves)
    by a digest of what they are built from: the same as built afresh at every lens, and new where the
    scene's geometry changes (a mesh's vertices moved through mi.traverse)."""
    import mitsuba as mi
    from thinlens.edges import curves as CV
    from thinlens.sensor import _matrix
    sc = tl.load_scene(example_path("box_wall"))
    w2c = np.linalg.inv(_matrix(C.sensor_of(sc).to_world))

    def curves(lens_r, fresh):
        if fresh:
            CV._MESHES.clear()
            CV._MERGED.clear()
        cv, _ = CV._scene_curves(sc, w2c, lens_r)
        return np.asarray(cv.segs), len(cv.spheres), len(cv.circles)

    def same(a, b):
        return a[1:] == b[1:] and a[0].shape == b[0].shape and np.array_equal(a[0], b[0])
    for lens_r in (0.3, 0.05, 0.3):
        assert same(curves(lens_r, False), curves(lens_r, True))
    before = curves(0.3, False)
    params = mi.traverse(sc)
    key = next(k for k in params.keys() if k.endswith("vertex_positions"))
    v = np.array(params[key]).reshape(-1, 3)
    params[key] = mi.Float((v + [0.4, 0.0, 0.0]).ravel())
    params.update()
    moved = curves(0.3, False)
    assert not same(moved, before)
    assert same(moved, curves(0.3, True))


def test_curve_caches_hold_at_most_their_byte_budget(monkeypatch):
    """The caches evict their least recently used entries beyond CACHE_BYTES (keeping the newest)."""
    from thinlens.edges import curves as CV
    monkeypatch.setattr(CV, "_MESHES", __import__("collections").OrderedDict())
    rng = np.random.default_rng(0)
    meshes = [(rng.normal(size=(30, 3)) + [0, 0, 5], rng.integers(0, 30, size=(40, 3))) for _ in range(4)]
    one = CV._nbytes(CV._MeshEdges(*meshes[0], False))
    monkeypatch.setattr(CV, "CACHE_BYTES", int(2.5 * one))
    for V, F in meshes:
        got = CV._mesh_edges(V, F, False)
        assert np.array_equal(got.all, CV._MeshEdges(V, F, False).all)
    total = sum(n for _, n in CV._MESHES.values())
    assert 1 <= len(CV._MESHES) <= 3 and (total <= CV.CACHE_BYTES or len(CV._MESHES) == 1)
    assert CV._mesh_edges(*meshes[-1], False) is next(reversed(CV._MESHES.values()))[0]
