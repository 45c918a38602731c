"""thinlens.lensterms: the lens in each renderer's terms, both ways, and the delta method."""
import math

import numpy as np
import pytest

from thinlens import lensterms as lt

LENS = (5.2, 2.2)
CAM = dict(lens_mm=50.0, sensor_width_mm=36.0)
COV = np.array([[4e-4, 1.5e-5], [1.5e-5, 9e-4]])


def test_radius_identity_one_home():
    import thinlens as tl
    f, a = LENS
    r = f * math.tan(math.radians(a) / 2)
    assert lt.aperture_radius(f, a) == pytest.approx(r, rel=1e-15)
    assert tl.defocus_radius(f, a) == pytest.approx(r, rel=1e-15)
    assert tl.builtin_thinlens_params(f, a)["aperture_radius"] == pytest.approx(r, rel=1e-15)
    assert np.allclose(lt.aperture_radius(np.array([f, 2 * f]), np.array([a, a])), [r, 2 * r], rtol=1e-15)


def test_blender_known_value():
    """Blender 50 mm f/2.8 at 5.2 m: aperture radius 0.05 / 5.6 = 0.00892857 m."""
    f, a = lt.lens_from_blender(5.2, 2.8, lens_mm=50)
    assert f == 5.2
    assert lt.aperture_radius(f, a) == pytest.approx(0.05 / 5.6, rel=1e-12)
    assert a == pytest.approx(math.degrees(2 * math.atan(0.00892857142857 / 5.2)), rel=1e-10)
    assert lt.format_report(lt.report(f, a, terms="blender", lens_mm=50)) == "f/2.8 at 5.2 m (50 mm lens)"


@pytest.mark.parametrize("terms", lt.TERMS)
def test_round_trip(terms):
    for f, a in [(5.2, 2.2), (0.3, 0.01), (40.0, 30.0)]:
        values, _ = lt.to_terms(terms, f, a, **CAM)
        (f2, a2), _ = lt.from_terms(terms, values, **CAM)
        assert (f2, a2) == pytest.approx((f, a), rel=1e-12)


@pytest.mark.parametrize("terms", lt.TERMS)
def test_delta_method_matches_finite_differences(terms):
    """cov' = J cov J^T with J from central differences of the map (step 1e-6 relative: error ~1e-9)."""
    f, a = LENS
    _, cov = lt.to_terms(terms, f, a, COV, **CAM)

    def vec(ff, aa):
        return np.array(list(lt.to_terms(terms, ff, aa, **CAM)[0].values()))
    h = np.array([f, a]) * 1e-6
    J = np.stack([(vec(f + h[0], a) - vec(f - h[0], a)) / (2 * h[0]),
                  (vec(f, a + h[1]) - vec(f, a - h[1])) / (2 * h[1])], axis=1)
    assert np.allclose(cov, J @ COV @ J.T, rtol=1e-6, atol=0)
    # and back: the inverse's covariance undoes the forward one
    values, _ = lt.to_terms(terms, f, a, **CAM)
    _, back = lt.from_terms(terms, values, cov, **CAM)
    assert np.allclose(back, COV, rtol=1e-9)


def test_report_structure_and_stderr():
    rep = lt.report(*LENS, COV, terms="physical", **CAM)
    assert rep["names"] == ["focus_distance_m", "f_number"]
    assert rep["stderr"]["focus_distance_m"] == pytest.approx(0.02)
    n = rep["values"]["f_number"]
    r = lt.aperture_radius(*LENS)
    assert n == pytest.approx(0.05 / (2 * r))
    assert rep["derived"]["image_distance_mm"] == pytest.approx(50 * 5200 / 5150)
    assert rep["derived"]["horizontal_fov_deg"] < lt.horizontal_fov(50, 36)  # focus breathing: v > F
    assert rep["text"].startswith(f"f/{n:.3g} ± ")
    mit = lt.report(*LENS, COV, terms="mitsuba")
    assert mit["text"].startswith("focus_distance = 5.2 ± 0.02, aperture_radius = ")
    assert lt.report(*LENS, terms="pbrt")["stderr"] == {"focaldistance": None, "lensradius": None}


def test_pinhole_has_no_fstop():
    rep = lt.report(5.0, 0.0, COV, terms="blender", lens_mm=50)
    assert rep["values"]["aperture_fstop"] is None and rep["stderr"]["aperture_fstop"] is None
    assert rep["text"].startswith("f/inf at 5 ")


@pytest.mark.parametrize("call, name", [
    (lambda: lt.to_terms("blender", 5.2, 2.2), "lens_mm"),
    (lambda: lt.to_terms("arnold", 5.2, 2.2), "arnold"),
    (lambda: lt.to_terms("mitsuba", -1.0, 2.2), "focus_dist"),
    (lambda: lt.to_terms("mitsuba", 5.2, 190.0), "defocus_angle"),
    (lambda: lt.to_terms("mitsuba", 5.2, float("nan")), "defocus_angle"),
    (lambda: lt.to_terms("blender", 5.2, 2.2, lens_mm=0), "lens_mm"),
    (lambda: lt.to_terms("blender", 5.2, 2.2, lens_mm=50, sensor_width="36"), "sensor_width"),
    (lambda: lt.lens_from_blender(5.2, 0.0, 50), "aperture_fstop"),
    (lambda: lt.lens_from_blender(5.2, "x", 50), "aperture_fstop"),
    (lambda: lt.lens_from_pbrt(5.2, -0.1), "lensradius"),
    (lambda: lt.lens_from_mitsuba(0.0, 0.1), "focus_distance"),
    (lambda: lt.from_terms("pbrt", {"focaldistance": 5.0}), "lensradius"),
    (lambda: lt.to_terms("mitsuba", 5.2, 2.2, cov=[[1, 0], [0]]), "cov"),
    (lambda: lt.to_terms("mitsuba", 5.2, 2.2, cov=[[1, 2], [0, 1]]), "cov"),
    (lambda: lt.image_distance_mm(50, 0.04), "focus distance"),
])
def test_bad_input_names_the_value(call, name):
    with pytest.raises(ValueError, match=name):
        call()
