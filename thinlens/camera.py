"""The camera of a scene: finding its dr_thinlens, reading and setting its lens, swapping it for another.

One home for what every layer asks of a scene's camera: :func:`sensor_of`,
:func:`film_size`, :func:`get_lens`/:func:`set_lens`; :func:`camera_dict` and
:func:`with_sensor` (the same camera as a dict, and a scene with another
sensor); :func:`builtin_twin` (Mitsuba's own ``thinlens`` or ``perspective``
in its place) and :func:`set_builtin_lens`; and :func:`printed` /
:func:`pixel_format` / :func:`sampler_seed`, the one place that reads a
Mitsuba object's settings from its printed form, for those its Python API
does not expose (a film's pixel format, a sampler's seed, an integrator's
sample counts).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from . import filters as _filters, sensor as _sensor
from .lensterms import mitsuba_params as builtin_thinlens_params
from .sensor import _matrix, _scalar, check_defocus_angle, check_focus_dist


def printed(obj, name: str):
    """The value of the setting ``name`` in a Mitsuba object's printed form (``name = value,``), or None.

    Mitsuba 3.9's Python API does not expose every plugin setting (hdrfilm's
    ``pixel_format``, independent's ``base_seed``, direct's
    ``emitter_samples``); their printed form has them, one per line.
    """
    for line in str(obj).splitlines():
        key, sep, value = line.strip().partition("=")
        if sep and key.strip() == name:
            return value.strip().rstrip(",").strip()
    return None


def is_dr_thinlens(s) -> bool:
    return isinstance(s, _sensor.DrThinLensSensor)


def sensor_of(scene: mi.Scene) -> "_sensor.DrThinLensSensor":
    """The scene's first sensor, which must be ``dr_thinlens`` (see :func:`load_scene`)."""
    s = scene.sensors()[0] if scene.sensors() else None
    if not is_dr_thinlens(s):
        raise ValueError(f"scene's first sensor is {type(s).__name__ if s else 'missing'}, not dr_thinlens; "
                         "load it with thinlens.load_scene()")
    return s


def film_size(scene) -> tuple[int, int]:
    """(H, W) of the images :func:`render` returns for this scene (the film's crop)."""
    w, h = sensor_of(scene).film().crop_size()
    return int(h), int(w)


def pinhole_depths(scene, positions, sensor=None) -> np.ndarray:
    """Camera-axis depth of the surface the pinhole ray through each film position sees (inf: a miss).

    ``positions``: (N, 2) in [0, 1]^2; ``sensor``: the scene's dr_thinlens (default :func:`sensor_of`)."""
    s = sensor or sensor_of(scene)
    p = np.asarray(positions, dtype=np.float32)
    with dr.suspend_grad():
        d = dr.normalize(mi.Vector3f(s.near_point(mi.Point2f(mi.Float(p[:, 0]), mi.Float(p[:, 1])))))
        si = scene.ray_intersect(mi.Ray3f(s.to_world @ mi.Point3f(0.0), s.to_world @ d))
        z = np.array(si.t * d.z, dtype=np.float64)
        z[~np.array(si.is_valid())] = np.inf
    return z


def get_lens(scene) -> tuple[float, float]:
    s = sensor_of(scene)
    return _scalar(s.focus_dist), _scalar(s.defocus_angle)


def set_lens(scene, *, focus_dist=None, defocus_angle=None) -> "_sensor.DrThinLensSensor":
    """Set the lens parameters of the scene's dr_thinlens sensor (validated)."""
    s = sensor_of(scene)
    if not dr.is_jit_v(mi.Float):
        # scalar variants: the lens values are Python floats, which mi.traverse cannot assign
        changed = [k for k, v in (("focus_dist", focus_dist), ("defocus_angle", defocus_angle)) if v is not None]
        if focus_dist is not None:
            s.focus_dist = check_focus_dist(focus_dist)
        if defocus_angle is not None:
            s.defocus_angle = check_defocus_angle(defocus_angle)
        s.parameters_changed(changed)
        return s
    p = mi.traverse(s)
    if focus_dist is not None:
        p["focus_dist"] = mi.Float(check_focus_dist(focus_dist))
    if defocus_angle is not None:
        p["defocus_angle"] = mi.Float(check_defocus_angle(defocus_angle))
    p.update()
    return s


def pixel_format(film) -> dict:
    """``{"pixel_format": ...}`` of an ``hdrfilm`` (its channels: rgb, rgba, luminance, ...), or {} for another film."""
    fmt = printed(film, "pixel_format") if film.class_name() == "HDRFilm" else None
    return {"pixel_format": fmt} if fmt else {}


def sampler_seed(sampler):
    """The seed offset of an ``independent`` sampler (None for another sampler)."""
    if sampler.class_name() != "IndependentSampler":
        return None
    seed = printed(sampler, "base_seed")
    return int(seed) if seed is not None else 0


def with_sensor(scene, sensor) -> "mi.Scene":
    """A new scene with ``scene``'s integrator, shapes and emitters and ``sensor`` first.

    ``sensor`` is a sensor dict or object; the scene's other sensors follow it.
    Shapes and emitters are shared, not copied.
    """
    d = {"type": "scene", "integrator": scene.integrator(), "sensor_0": sensor}
    for i, s in enumerate(scene.sensors()[1:], 1):
        d[f"sensor_{i}"] = s
    for i, sh in enumerate(scene.shapes()):
        d[f"shape_{i}"] = sh
    for i, e in enumerate(scene.emitters()):
        if e.get_shape() is None:  # area emitters come with their shape
            d[f"emitter_{i}"] = e
    return mi.load_dict(d)


def has_instances(scene) -> bool:
    """Whether the scene holds shape-group instances, which Mitsuba 3.9 cannot host in a new scene: its
    loader fails on a loaded instance (:func:`with_sensor` then raises)."""
    return any(sh.class_name() == "Instance" for sh in scene.shapes())


def camera_dict(scene, kind: str = "dr_thinlens", *, focus_dist=None, defocus_angle=None, film=None,
                sampler=None) -> dict:
    """A sensor dict with the pose, fov, clip planes, film, sampler and lens of the scene's dr_thinlens.

    ``kind``: ``dr_thinlens`` (its aperture map and pixel filter too), ``thinlens`` (Mitsuba's
    built-in, aperture_radius = focus_dist * tan(defocus_angle / 2)) or
    ``perspective`` (the pinhole). ``focus_dist``/``defocus_angle`` replace the
    scene's lens, ``film``/``sampler`` (dicts or objects) its film and sampler;
    otherwise the scene's film object is shared and its sampler cloned (same type and
    sample count: a seed gives the same samples).
    """
    s = sensor_of(scene)
    f0, a0 = get_lens(scene)
    f = f0 if focus_dist is None else focus_dist
    a = a0 if defocus_angle is None else defocus_angle
    d = {"type": kind, "fov": float(np.asarray(s.x_fov).ravel()[0]), "fov_axis": "x",
         "near_clip": s.near_clip, "far_clip": s.far_clip,
         "to_world": mi.ScalarTransform4f(_matrix(s.to_world).astype(np.float32)),
         # the sampler is cloned: mi.render(twin, spp=N) sets its sampler's sample count, which on a
         # shared sampler silently changed the scene's own spp (and fit()'s default) for later calls
         "film": s.film() if film is None else film, "sampler": s.sampler().clone() if sampler is None else sampler}
    if kind == "dr_thinlens":
        d.update(focus_dist=float(f), defocus_angle=float(a), aperture=s.aperture, pixel_filter=s.pixel_filter.spec)
    elif kind == "thinlens":
        d.update(builtin_thinlens_params(f, a))
    elif kind != "perspective":
        raise ValueError(f"kind: expected 'dr_thinlens', 'thinlens' or 'perspective', got {kind!r}")
    return d


def builtin_twin(scene, kind: str = "thinlens"):
    """The scene with Mitsuba's own camera (``thinlens`` or ``perspective``) in place of its dr_thinlens.

    Same pose, fov, clip planes and lens; the film object is shared and the
    sampler cloned, so for one seed both render the same image (concentric
    aperture), and rendering the twin at some spp leaves the scene's own alone.
    Change its lens with :func:`set_builtin_lens`.
    """
    if kind not in ("thinlens", "perspective"):
        raise ValueError(f"kind: expected 'thinlens' or 'perspective', got {kind!r}")
    return with_sensor(scene, camera_dict(scene, kind))


def set_builtin_lens(scene, focus_dist, defocus_angle):
    """Set the built-in ``thinlens`` first sensor of ``scene`` to the lens (focus_dist, defocus_angle)."""
    p = mi.traverse(scene.sensors()[0])
    for k, v in builtin_thinlens_params(focus_dist, defocus_angle).items():
        p[k] = v
    p.update()


def with_target_filter(scene, spec):
    """``scene`` (a thinlens scene: first sensor dr_thinlens) whose camera renders with the pixel filter ``spec``.

    Returns a new scene (shapes, emitters and integrator shared) whose
    dr_thinlens has ``pixel_filter = spec`` -- the importance-sampled warp --
    and a box film: for every filter, Mitsuba-native ones included. Mitsuba's
    own ``rfilter`` would give the same image in expectation (checked for the
    Gaussian in ``tests/test_filters.py``) but splats each sample into its
    neighbours: neighbouring pixels' noise is correlated, the film gets a
    sample border and ``render_lenses`` falls back to one render per lens.
    The warp keeps every sample in its own pixel. The scene's lens,
    pose, fov, clip planes, aperture map, film size and sampler are kept; a
    film whose rfilter is not a box is refused (the target's filter replaces
    the film's, it does not compound it).
    """
    pf = _filters.parse(spec)
    s = sensor_of(scene)
    film = s.film()
    rf = film.rfilter()
    if rf.class_name() != "BoxFilter" or rf.radius() > 0.5 + 1e-6:
        raise ValueError(f"with_target_filter: the scene's film already has the rfilter {rf.class_name()} "
                         f"(radius {rf.radius():g} px); give it a box film")
    d = camera_dict(scene)
    d["pixel_filter"] = pf.spec
    return with_sensor(scene, d)


def with_box_film(scene):
    """``scene`` (a thinlens scene) with its film's Mitsuba ``rfilter`` rendered as the dr_thinlens
    ``pixel_filter`` of the same kernel (:func:`thinlens.filters.rfilter_spec`) on a box film, or ``scene``
    itself where that does not apply: a box film already, a pixel_filter of its own (the two would compound),
    an rfilter without a spec, a crop window, a film other than ``hdrfilm``, shapes Mitsuba cannot host in
    a new scene (shape-group instances).

    The same image in expectation (see :func:`with_target_filter`; Mitsuba's ``hdrfilm`` default is the
    Gaussian of stddev 0.5), with each sample in its own pixel: the flow Jacobian, the AD Jacobian's
    one-kernel path and the mosaic of lenses all need that.
    """
    s = sensor_of(scene)
    film = s.film()
    rf = film.rfilter()
    if film.class_name() != "HDRFilm" or (rf.class_name() == "BoxFilter" and rf.radius() <= 0.5 + 1e-6):
        return scene
    spec = _filters.rfilter_spec(rf)
    if (spec is None or not s.pixel_filter.is_identity or tuple(film.crop_size()) != tuple(film.size())
            or has_instances(scene)):
        return scene
    w, h = (int(v) for v in film.size())
    d = camera_dict(scene, film={"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"},
                                 **pixel_format(film)})
    d["pixel_filter"] = _filters.parse(spec).spec
    return with_sensor(scene, d)
