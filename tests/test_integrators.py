"""The integrator the AD Jacobian traces for a scene's own (thinlens.integrators), and the fit's method where
AD has none."""
import mitsuba as mi
import numpy as np
import pytest

import thinlens as tl
from thinlens.fitting.choice import candidates
from thinlens.integrators import ad_trace

T = mi.ScalarTransform4f


def _scene(integrator, medium=False):
    """A sphere before a checkered wall under a constant sky, 24 x 18 px: small enough for a test."""
    d = {"type": "scene", "integrator": integrator,
         "sensor": {"type": "perspective", "fov": 40.0, "to_world": T().look_at([0, 0, 0], [0, 0, 1], [0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 24, "height": 18, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": 4}},
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
         "s": {"type": "sphere", "center": [0.3, 0, 4], "radius": 0.7},
         "w": {"type": "rectangle", "to_world": T().translate([0, 0, 9]).scale(8),
               "bsdf": {"type": "twosided", "b": {"type": "diffuse",
                                                  "reflectance": {"type": "checkerboard", "to_uv": T().scale(8)}}}}}
    if medium:
        d["fog"] = {"type": "homogeneous", "id": "fog", "sigma_t": 1.5, "albedo": 0.8}
        d["s"].update(bsdf={"type": "null"}, interior={"type": "ref", "id": "fog"})
    return tl.load_scene(d)


LENS = dict(focus_dist=5.0, defocus_angle=4.0, spp=8, seed=3)


@pytest.mark.parametrize("name", ["volpath", "volpathmis", "prb", "prb_projective", "prbvolpath"])
def test_ad_traces_path_where_the_integrator_renders_paths_image(name):
    """volpath & co. without media (Dr.Jit 1.5 aborts the process differentiating their loop) and the PRB
    path tracers (they detach the camera ray) are traced as ``path`` with their settings: the AD Jacobian
    is path's, to the bit, for the same seed; before, volpath killed the process and prb raised."""
    settings = dict(max_depth=3, rr_depth=2)
    ref_img, ref = tl.jacobian(_scene({"type": "path", **settings}), method="ad", **LENS)
    img, jac = tl.jacobian(_scene({"type": name, **settings}), method="ad", **LENS)
    assert np.abs(ref).max() > 0
    np.testing.assert_array_equal(jac, ref)
    np.testing.assert_array_equal(img, ref_img)


def test_prb_renders_paths_image():
    """The premise of the stand-in for prb: its image is path's, sample for sample (same seed)."""
    a = tl.render(_scene({"type": "prb", "max_depth": 3}), focus_dist=5.0, defocus_angle=4.0, spp=8, seed=3)
    b = tl.render(_scene({"type": "path", "max_depth": 3}), focus_dist=5.0, defocus_angle=4.0, spp=8, seed=3)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)


@pytest.mark.parametrize("name,medium", [("volpath", True), ("prb_basic", False)])
def test_no_ad_stand_in_leaves_flow(name, medium):
    """With a medium (no symbolic AD through volpath's loop) or for prb_basic (no emitter sampling: not
    path's image), AD has nothing to trace: jacobian(method="ad") raises ValueError naming the integrator,
    and the fit's only candidate is flow."""
    scene = _scene({"type": name, "max_depth": 3}, medium=medium)
    assert ad_trace(scene, scene.integrator()) is None
    assert candidates(scene, scene.integrator()) == ("flow",)
    with pytest.raises(ValueError, match="method='flow'"):
        tl.jacobian(scene, method="ad", **LENS)
    img, jac = tl.jacobian(scene, method="flow", **LENS)
    assert np.all(np.isfinite(jac)) and np.abs(jac).max() > 0


def test_the_fit_takes_the_method_that_applies():
    """fit(jacobian="ad") (the default) on a scene AD has nothing to trace for fits with flow and says so."""
    from thinlens.fitting.pipeline import _method
    scene = _scene({"type": "prb_basic", "max_depth": 3})
    said = []
    assert _method("ad", candidates(scene, scene.integrator()), scene.integrator(), said) == "flow"
    assert len(said) == 1 and "'ad' does not apply" in said[0] and "BasicPRBIntegrator" in said[0]
    said = []
    assert _method("ad", ("ad", "flow"), scene.integrator(), said) == "ad" and not said
