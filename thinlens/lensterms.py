"""The lens in each renderer's own terms: conversions both ways, with covariances by the delta method.

thinlens speaks the lesson's terms, ``focus_dist`` (world units) and
``defocus_angle`` (degrees, the apex angle of the cone from a focal-plane point
to the defocus disk). Every renderer here has the same thin-lens camera -- a
disk lens centred on the camera, a focal plane perpendicular to the view axis
at the focus distance -- and names it differently:

.. list-table::
   :header-rows: 1

   * - ``terms``
     - Names (units)
     - Map from (focus_dist f, defocus_angle a)
     - Camera values needed
   * - ``mitsuba``
     - ``focus_distance`` (scene units), ``aperture_radius`` (scene units)
     - f, r
     - none
   * - ``pbrt``
     - ``focaldistance`` (scene units), ``lensradius`` (scene units)
     - f, r
     - none
   * - ``blender``
     - ``dof.focus_distance`` (m), ``aperture_fstop`` (f-number)
     - f, lens_mm * 1e-3 / (2 r)
     - ``lens_mm`` (camera focal length, mm); ``sensor_width_mm`` (mm,
       optional: only the field of view depends on it)
   * - ``physical``
     - ``focus_distance_m`` (m, object distance from the lens), ``f_number`` N
     - f, focal_length_mm * 1e-3 / (2 r)
     - ``focal_length_mm`` (mm); ``sensor_width_mm`` (mm, optional)

with r = :func:`aperture_radius` (f, a) = f * tan(a / 2), the one place this
identity lives. Units: Mitsuba and pbrt values are in scene units; the
Blender and physical terms take **scene units to be metres** (Blender's
``unit_settings.scale_length = 1``) and focal lengths and sensor widths in
millimetres. Cycles' aperture radius is ``lens_mm * 1e-3 / (2 * aperture_fstop)``
scene units, its focal plane at ``dof.focus_distance`` (intern/cycles
blender/camera.cpp); a physical thin lens's entrance pupil has diameter F / N.

The physical camera also reports its image distance v (thin-lens equation
1/F = 1/s + 1/v, s the focus distance) and the horizontal field of view
2 atan(w / 2v) that its sensor width w gives when focused at s (Blender's
pinhole field of view, 2 atan(w / 2F), is the limit s -> inf): use these to
check that the scene's ``fov`` is the camera's. They are derived values, not
estimated independently.

Every map propagates a 2x2 covariance by the delta method, cov' = J cov J^T
with J the map's Jacobian at the point (:func:`to_terms`, :func:`from_terms`).
:func:`report` gives a structured dict of names, values and standard errors;
:func:`format_report` a line such as ``"f/2.8 at 5.2 m"``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TERMS = ("mitsuba", "pbrt", "blender", "physical")

_DEG = math.pi / 180.0


# --------------------------------------------------------------------------
# Checks
# --------------------------------------------------------------------------

def _positive(value, name: str) -> float:
    v = _number(value, name)
    if not v > 0.0:
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return v


def _number(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def check_lens(focus_dist, defocus_angle) -> tuple[float, float]:
    """(focus_dist, defocus_angle) as floats, or ValueError naming the bad one."""
    f = _positive(focus_dist, "focus_dist (world units)")
    a = _number(defocus_angle, "defocus_angle (degrees)")
    if not 0.0 <= a < 180.0:
        raise ValueError(f"defocus_angle must be in [0, 180) degrees, got {defocus_angle!r}")
    return f, a


def check_covariance(cov, name="cov") -> np.ndarray | None:
    """A symmetric positive semi-definite 2x2 matrix as float64, None for None; ValueError otherwise."""
    if cov is None:
        return None
    try:
        c = np.asarray(cov, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite 2x2 matrix, got {cov!r}") from None
    if c.shape != (2, 2) or not np.all(np.isfinite(c)):
        raise ValueError(f"{name} must be a finite 2x2 matrix, got {cov!r}")
    if abs(c[0, 1] - c[1, 0]) > 1e-9 * max(1e-300, float(np.abs(c).max())) or min(c[0, 0], c[1, 1]) < 0:
        raise ValueError(f"{name} must be symmetric with a non-negative diagonal, got {cov!r}")
    return c


# --------------------------------------------------------------------------
# The radius identity
# --------------------------------------------------------------------------

def aperture_radius(focus_dist, defocus_angle):
    """Defocus-disk (aperture) radius, world units: ``focus_dist * tan(defocus_angle / 2)``, angle in degrees.

    Works on Python floats, numpy arrays and Dr.Jit arrays alike (the sensor
    calls it on its AD-attached parameters); validate first with
    :func:`check_lens` where the input is the user's.
    """
    if _is_drjit(focus_dist) or _is_drjit(defocus_angle):  # Dr.Jit imported only for its arrays
        import drjit as dr
        return focus_dist * dr.tan(defocus_angle * (_DEG * 0.5))
    if np.ndim(focus_dist) or np.ndim(defocus_angle):
        return np.asarray(focus_dist) * np.tan(np.asarray(defocus_angle) * (_DEG * 0.5))
    return float(focus_dist) * math.tan(float(defocus_angle) * (_DEG * 0.5))


def _is_drjit(x) -> bool:
    return type(x).__module__.split(".")[0] == "drjit"


def defocus_angle_of(focus_dist, radius) -> float:
    """Inverse of :func:`aperture_radius`: ``2 atan(radius / focus_dist)`` in degrees (floats)."""
    f = _positive(focus_dist, "focus distance")
    r = _number(radius, "aperture radius")
    if r < 0:
        raise ValueError(f"aperture radius must be >= 0, got {radius!r}")
    return math.degrees(2.0 * math.atan(r / f))


def _radius_jacobian(f: float, a: float) -> np.ndarray:
    """d r / d (f, a) for r = f tan(a/2), a in degrees."""
    t = math.tan(a * _DEG * 0.5)
    return np.array([t, f * (1.0 + t * t) * 0.5 * _DEG])


# --------------------------------------------------------------------------
# Camera values the Blender and physical terms need
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class Camera:
    """Camera values a renderer's terms need beside the lens.

    .. list-table::
       :header-rows: 1

       * - Field
         - Units
         - Meaning
         - Default
       * - ``lens_mm``
         - mm, > 0
         - Focal length (Blender ``camera.lens``; the physical camera's F).
         - None
       * - ``sensor_width_mm``
         - mm, > 0
         - Sensor width (Blender ``camera.sensor_width``, fit AUTO/HORIZONTAL
           on a landscape film); only the reported field of view uses it.
         - None
    """

    lens_mm: float | None = None
    sensor_width_mm: float | None = None

    def __post_init__(self):
        if self.lens_mm is not None:
            object.__setattr__(self, "lens_mm", _positive(self.lens_mm, "lens_mm (focal length, mm)"))
        if self.sensor_width_mm is not None:
            object.__setattr__(self, "sensor_width_mm",
                               _positive(self.sensor_width_mm, "sensor_width_mm (sensor width, mm)"))

    def need_lens(self, terms: str) -> float:
        if self.lens_mm is None:
            raise ValueError(f"terms {terms!r} need the focal length: give lens_mm (mm)")
        return self.lens_mm


def _camera(terms: str, camera: Camera | None, kw: dict) -> Camera:
    if terms not in TERMS:
        raise ValueError(f"terms: unknown value {terms!r}; expected one of {', '.join(TERMS)}")
    aliases = {"focal_length_mm": "lens_mm"}
    kw = {aliases.get(k, k): v for k, v in kw.items() if v is not None}
    unknown = set(kw) - {"lens_mm", "sensor_width_mm"}
    if unknown:
        raise ValueError(f"unknown camera value(s) {', '.join(sorted(unknown))}; "
                         "expected lens_mm (alias focal_length_mm) and sensor_width_mm")
    if camera is not None and kw:
        raise ValueError("give a Camera or lens_mm/sensor_width_mm, not both")
    return camera if camera is not None else Camera(**kw)


# --------------------------------------------------------------------------
# Forward maps: (f, a) -> the terms' two estimated values, with Jacobian
# --------------------------------------------------------------------------

NAMES = {
    "mitsuba": ("focus_distance", "aperture_radius"),
    "pbrt": ("focaldistance", "lensradius"),
    "blender": ("dof.focus_distance", "aperture_fstop"),
    "physical": ("focus_distance_m", "f_number"),
}

UNITS = {
    "mitsuba": ("scene units", "scene units"),
    "pbrt": ("scene units", "scene units"),
    "blender": ("m", "f-number"),
    "physical": ("m", "f-number"),
}


def _forward(terms: str, f: float, a: float, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Values (2,) and Jacobian (2, 2) d values / d (f, a) of the terms' two estimated quantities."""
    r = aperture_radius(f, a)
    dr = _radius_jacobian(f, a)
    if terms in ("mitsuba", "pbrt"):
        return np.array([f, r]), np.array([[1.0, 0.0], dr])
    # blender / physical: N = L / (2 r), L the focal length in metres
    L = cam.need_lens(terms) * 1e-3
    if r == 0.0:  # a pinhole: infinite f-number, its derivative undefined
        return np.array([f, math.inf]), np.array([[1.0, 0.0], [math.nan, math.nan]])
    n = L / (2.0 * r)
    return np.array([f, n]), np.array([[1.0, 0.0], -n / r * dr])


def _inverse(terms: str, v0: float, v1: float, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(f, a) (2,) and Jacobian d (f, a) / d (v0, v1) from the terms' two values."""
    name0, name1 = NAMES[terms]
    f = _positive(v0, name0)
    if terms in ("mitsuba", "pbrt"):
        r = _number(v1, name1)
        if r < 0:
            raise ValueError(f"{name1} must be >= 0, got {v1!r}")
        d_r = np.array([0.0, 1.0])
    else:
        L = cam.need_lens(terms) * 1e-3
        n = _positive(v1, name1)  # math.inf is refused: pass a pinhole as defocus_angle 0 directly
        r = L / (2.0 * n)
        d_r = np.array([0.0, -r / n])
    a = defocus_angle_of(f, r)
    # a = 2 atan(r / f) (degrees): da/df = -2 r / (f^2 + r^2), da/dr = 2 f / (f^2 + r^2)
    s = 2.0 / (f * f + r * r) / _DEG
    da = np.array([-r * s, 0.0]) + f * s * d_r
    return np.array([f, a]), np.array([[1.0, 0.0], da])


def _propagate(jac: np.ndarray, cov: np.ndarray | None) -> np.ndarray | None:
    return None if cov is None else jac @ cov @ jac.T


def to_terms(terms: str, focus_dist, defocus_angle, cov=None, camera: Camera | None = None, **camera_kw):
    """The lens in ``terms``: (dict name -> value, covariance 2x2 in those names' order, or None).

    ``cov``: covariance of (focus_dist, defocus_angle) (world units, degrees),
    propagated by the delta method. ``camera`` or ``lens_mm``/``sensor_width_mm``:
    see :class:`Camera` (Blender and physical terms need ``lens_mm``).
    """
    cam = _camera(terms, camera, camera_kw)
    f, a = check_lens(focus_dist, defocus_angle)
    values, jac = _forward(terms, f, a, cam)
    return dict(zip(NAMES[terms], map(float, values))), _propagate(jac, check_covariance(cov))


def from_terms(terms: str, values: dict, cov=None, camera: Camera | None = None, **camera_kw):
    """Inverse of :func:`to_terms`: ((focus_dist, defocus_angle), covariance 2x2 of them, or None).

    ``values``: a dict with the two names of :data:`NAMES` [terms]; ``cov`` their
    covariance, in that order.
    """
    cam = _camera(terms, camera, camera_kw)
    names = NAMES[terms]
    missing = [n for n in names if n not in values]
    if missing:
        raise ValueError(f"terms {terms!r}: missing {', '.join(missing)} (expected {', '.join(names)})")
    lens, jac = _inverse(terms, values[names[0]], values[names[1]], cam)
    return (float(lens[0]), float(lens[1])), _propagate(jac, check_covariance(cov))


# Named conversions, for readability at call sites -----------------------------------------

def mitsuba_params(focus_dist, defocus_angle) -> dict:
    """Mitsuba ``thinlens``: {focus_distance, aperture_radius} (scene units)."""
    return to_terms("mitsuba", focus_dist, defocus_angle)[0]


def lens_from_mitsuba(focus_distance, aperture_radius) -> tuple[float, float]:
    """(focus_dist, defocus_angle) of a Mitsuba ``thinlens``."""
    return from_terms("mitsuba", {"focus_distance": focus_distance, "aperture_radius": aperture_radius})[0]


def pbrt_params(focus_dist, defocus_angle) -> dict:
    """pbrt-v4 ``perspective`` camera: {focaldistance, lensradius} (scene units)."""
    return to_terms("pbrt", focus_dist, defocus_angle)[0]


def lens_from_pbrt(focaldistance, lensradius) -> tuple[float, float]:
    return from_terms("pbrt", {"focaldistance": focaldistance, "lensradius": lensradius})[0]


def blender_params(focus_dist, defocus_angle, lens_mm) -> dict:
    """Blender/Cycles: {dof.focus_distance (m), aperture_fstop} for a camera of ``lens_mm``."""
    return to_terms("blender", focus_dist, defocus_angle, lens_mm=lens_mm)[0]


def lens_from_blender(focus_distance, aperture_fstop, lens_mm) -> tuple[float, float]:
    return from_terms("blender", {"dof.focus_distance": focus_distance, "aperture_fstop": aperture_fstop},
                      lens_mm=lens_mm)[0]


def physical_params(focus_dist, defocus_angle, focal_length_mm) -> dict:
    """A physical thin lens: {focus_distance_m, f_number} for focal length ``focal_length_mm``."""
    return to_terms("physical", focus_dist, defocus_angle, lens_mm=focal_length_mm)[0]


def lens_from_physical(focus_distance_m, f_number, focal_length_mm) -> tuple[float, float]:
    return from_terms("physical", {"focus_distance_m": focus_distance_m, "f_number": f_number},
                      lens_mm=focal_length_mm)[0]


def horizontal_fov(lens_mm, sensor_width_mm, focus_distance_m=math.inf) -> float:
    """Horizontal field of view (degrees) of a sensor ``sensor_width_mm`` behind a lens ``lens_mm``.

    Focused at ``focus_distance_m`` the sensor sits at the image distance
    v = F s / (s - F) (thin-lens equation); at infinity (Blender's pinhole
    model) v = F.
    """
    F = _positive(lens_mm, "lens_mm")
    w = _positive(sensor_width_mm, "sensor_width_mm")
    v = image_distance_mm(F, focus_distance_m)
    return math.degrees(2.0 * math.atan(w / (2.0 * v)))


def image_distance_mm(focal_length_mm, focus_distance_m=math.inf) -> float:
    """Lens-to-sensor distance (mm) of a thin lens of ``focal_length_mm`` focused at ``focus_distance_m``."""
    F = _positive(focal_length_mm, "focal_length_mm")
    if focus_distance_m == math.inf:
        return F
    s = _positive(focus_distance_m, "focus_distance_m") * 1e3
    if s <= F:
        raise ValueError(f"focus distance {focus_distance_m!r} m is inside the focal length {F} mm: "
                         "no real image")
    return F * s / (s - F)


# --------------------------------------------------------------------------
# Reports
# --------------------------------------------------------------------------

def report(focus_dist, defocus_angle, cov=None, terms: str = "blender", camera: Camera | None = None,
           **camera_kw) -> dict:
    """The estimate and its standard errors in ``terms``: a JSON-ready dict.

    Keys: ``terms``; ``names`` (the two estimated quantities); ``values``,
    ``stderr`` (dicts by name; stderr None without ``cov``; a non-finite value,
    the f-number of a pinhole, is None); ``units``; ``covariance`` (2x2 list in
    ``names`` order, or None); ``camera`` (the camera values used); for the
    physical camera with ``sensor_width_mm``, ``derived`` (image distance in
    mm, horizontal field of view in degrees, no stderr); ``text``
    (:func:`format_report`).
    """
    cam = _camera(terms, camera, camera_kw)
    values, c = to_terms(terms, focus_dist, defocus_angle, cov, camera=cam)
    names = NAMES[terms]
    se = None if c is None else [math.sqrt(x) if np.isfinite(x) and x >= 0 else None for x in np.diag(c)]
    out = {
        "terms": terms,
        "names": list(names),
        "values": {n: _finite_or_none(values[n]) for n in names},
        "stderr": {n: (None if se is None else se[i]) for i, n in enumerate(names)},
        "units": dict(zip(names, UNITS[terms])),
        "covariance": None if c is None else [[_finite_or_none(x) for x in row] for row in c.tolist()],
        "camera": {k: v for k, v in (("lens_mm", cam.lens_mm), ("sensor_width_mm", cam.sensor_width_mm))
                   if v is not None},
    }
    if cam.lens_mm is not None and cam.sensor_width_mm is not None and terms in ("blender", "physical"):
        s = values[names[0]] if terms == "physical" else math.inf
        out["derived"] = {"image_distance_mm": image_distance_mm(cam.lens_mm, s),
                          "horizontal_fov_deg": horizontal_fov(cam.lens_mm, cam.sensor_width_mm, s)}
    out["text"] = format_report(out)
    return out


def _finite_or_none(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _pm(value, se, unit="") -> str:
    if value is None:
        return "inf"
    text = f"{value:.3g}"
    if se is not None:
        text += f" ± {se:.2g}"
    return text + unit


def format_report(rep: dict) -> str:
    """One line of a :func:`report` dict, e.g. ``"f/2.8 ± 0.02 at 5.2 ± 0.01 m (50 mm lens)"``."""
    names = rep["names"]
    v, se = rep["values"], rep["stderr"]
    if rep["terms"] in ("blender", "physical"):
        what = "lens" if rep["terms"] == "blender" else "focal length"
        return (f"f/{_pm(v[names[1]], se[names[1]])} at {_pm(v[names[0]], se[names[0]], ' m')}"
                f" ({rep['camera']['lens_mm']:g} mm {what})")
    return ", ".join(f"{n} = {_pm(v[n], se[n])}" for n in names)
