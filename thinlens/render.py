"""Rendering: scenes with a ``dr_thinlens`` camera, images and their lens Jacobian.

The data's way: :func:`load_scene` turns a Mitsuba scene (XML file or dict)
into one whose first sensor is ``dr_thinlens``; :func:`render` gives an image
for given lens parameters; :func:`jacobian` gives the image and its
derivatives with respect to ``focus_dist`` (per world unit) and
``defocus_angle`` (per degree), by Dr.Jit's forward-mode AD.
"""
from __future__ import annotations

import collections
import warnings
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
from tqdm import tqdm

from . import ad as _ad, backend, camera, emission as _emission, filters, flow as _flow, lensterms
from .camera import film_size, get_lens, is_dr_thinlens, pixel_format, sampler_seed, sensor_of, set_lens
from .integrators import ad_trace, integrator_name
from .mosaic import format_offsets
from .sensor import DEFAULTS, _matrix, _scalar, check_defocus_angle, check_focus_dist


class RenderError(RuntimeError):
    """The renderer failed inside a fit (a non-finite Jacobian, a crash in an integrator), in one line."""


PARAMS = ("focus_dist", "defocus_angle")


def builtin_thinlens_params(focus_dist: float, defocus_angle: float) -> dict:
    """Mitsuba ``thinlens`` parameters giving the same camera as dr_thinlens(focus_dist, defocus_angle)."""
    check_focus_dist(focus_dist), check_defocus_angle(defocus_angle)
    return lensterms.mitsuba_params(focus_dist, defocus_angle)


def lens_from_builtin(focus_distance: float, aperture_radius: float) -> dict:
    """Inverse of :func:`builtin_thinlens_params`."""
    f, a = lensterms.lens_from_mitsuba(focus_distance, aperture_radius)
    return dict(focus_dist=f, defocus_angle=a)


# --------------------------------------------------------------------------
# Scenes
# --------------------------------------------------------------------------

#: Mitsuba's sensor plugins (the first of a scene dict's is the one :func:`load_scene` replaces).
_SENSORS = ("perspective", "thinlens", "dr_thinlens", "orthographic", "radiancemeter", "irradiancemeter",
            "distant", "batch")


def _load_any(path_or_dict, xml_params: dict) -> mi.Scene:
    if isinstance(path_or_dict, mi.Scene):
        return path_or_dict
    if isinstance(path_or_dict, dict):
        try:
            return mi.load_dict(path_or_dict)
        except Exception as e:
            raise ValueError(f"scene dict cannot be loaded: {_first_line(e)}") from None
    path = Path(path_or_dict)
    if not path.is_file():
        raise ValueError(f"scene {str(path)!r}: no such file")
    try:
        return mi.load_file(str(path), **{k: str(v) for k, v in xml_params.items()})
    except Exception as e:
        raise ValueError(f"scene {str(path)!r} cannot be loaded: {_first_line(e)}") from None


def _first_line(e: Exception) -> str:
    s = str(e).strip().splitlines()
    return s[-1] if s else type(e).__name__


def _lens_of(sensor) -> dict:
    """focus_dist/defocus_angle and the projective settings of a perspective/thinlens/dr_thinlens sensor."""
    p = mi.traverse(sensor)
    if is_dr_thinlens(sensor):
        return dict(focus_dist=_scalar(p["focus_dist"]), defocus_angle=_scalar(p["defocus_angle"]),
                    aperture=sensor.aperture, pixel_filter=sensor.pixel_filter.spec, x_fov=_scalar(p["x_fov"]),
                    near_clip=sensor.near_clip, far_clip=sensor.far_clip)
    name = sensor.class_name()
    if name not in ("PerspectiveCamera", "ThinLensCamera"):
        raise ValueError(f"sensor: type {name!r} cannot become dr_thinlens "
                         "(expected perspective, thinlens or dr_thinlens)")
    out = dict(x_fov=_scalar(p["x_fov"]), near_clip=float(p["near_clip"]), far_clip=float(p["far_clip"]))
    if name == "PerspectiveCamera":
        for k in ("principal_point_offset_x", "principal_point_offset_y"):
            if k in p and abs(_scalar(p[k])) > 0:
                raise ValueError(f"sensor: perspective {k} = {_scalar(p[k])} is not supported by dr_thinlens")
        out.update(focus_dist=None, defocus_angle=0.0)
    elif name == "ThinLensCamera":
        out.update(lens_from_builtin(_scalar(p["focus_distance"]), _scalar(p["aperture_radius"])))
        # the built-in replaces a zero aperture by machine epsilon: that is a pinhole
        if _scalar(p["aperture_radius"]) <= 1e-6 * out["focus_dist"]:
            out["defocus_angle"] = 0.0
    return out


def load_scene(path_or_dict, *, focus_dist=None, defocus_angle=None, aperture=None, pixel_filter=None,
               **xml_params) -> mi.Scene:
    """Load a scene whose first sensor becomes ``dr_thinlens``.

    ``path_or_dict``: a Mitsuba XML file (``xml_params`` fill its ``$name``
    defaults, e.g. ``width=64, spp=16``), a scene dict, or a loaded scene.
    The first sensor may be ``perspective``, ``thinlens`` (its
    focus_distance/aperture_radius are converted) or ``dr_thinlens``; pose, fov,
    clip planes, film and sampler are kept. ``focus_dist``/``defocus_angle``/
    ``aperture``/``pixel_filter`` (a :mod:`thinlens.filters` spec) override the
    sensor's values. Raises ValueError on bad input.
    """
    if pixel_filter is not None:
        pixel_filter = filters.parse(pixel_filter).spec
    if focus_dist is not None:
        check_focus_dist(focus_dist)
    if defocus_angle is not None:
        check_defocus_angle(defocus_angle)
    scene = _load_any(path_or_dict, xml_params)
    sensors = scene.sensors()
    if not sensors:
        raise ValueError("scene has no sensor")
    first = sensors[0]
    lens = _lens_of(first)
    if (is_dr_thinlens(first) and aperture in (None, first.aperture)
            and pixel_filter in (None, first.pixel_filter.spec)):
        if focus_dist is not None or defocus_angle is not None:
            set_lens(scene, focus_dist=focus_dist, defocus_angle=defocus_angle)
        return scene

    if focus_dist is None:
        focus_dist = lens["focus_dist"] if lens["focus_dist"] is not None else DEFAULTS["focus_dist"]
    if defocus_angle is None:
        defocus_angle = lens["defocus_angle"]
    p = mi.traverse(first)
    shutter_open = float(p["shutter_open"])
    sensor_dict = {
        "type": "dr_thinlens",
        "focus_dist": float(focus_dist), "defocus_angle": float(defocus_angle),
        "aperture": aperture or lens.get("aperture") or DEFAULTS["aperture"],
        "pixel_filter": pixel_filter or lens.get("pixel_filter") or DEFAULTS["pixel_filter"],
        "fov": lens["x_fov"], "fov_axis": "x",
        "near_clip": lens["near_clip"], "far_clip": lens["far_clip"],
        "to_world": mi.ScalarTransform4f(_matrix(p["to_world"]).astype(np.float32)),
        "shutter_open": shutter_open, "shutter_close": shutter_open + float(p["shutter_open_time"]),
        "film": first.film(), "sampler": first.sampler(),
    }
    if first.id():
        sensor_dict["id"] = first.id()
    if first.get_medium() is not None:
        sensor_dict["medium"] = first.get_medium()

    if camera.has_instances(scene) and not isinstance(path_or_dict, mi.Scene):
        return _load_with_sensor(path_or_dict, xml_params, sensor_dict)  # loaded again, the sensor replaced
    try:
        return camera.with_sensor(scene, sensor_dict)
    except Exception as e:
        raise ValueError(f"scene cannot take the dr_thinlens sensor: {_first_line(e)}") from None


def _load_with_sensor(path_or_dict, xml_params, sensor_dict) -> mi.Scene:
    """The scene of a dict or XML file loaded with ``sensor_dict`` in place of its first sensor."""
    if isinstance(path_or_dict, dict):
        key = next((k for k, v in path_or_dict.items() if isinstance(v, mi.Sensor) or
                    (isinstance(v, dict) and v.get("type") in _SENSORS)), None)
        if key is None:
            raise ValueError("scene dict: no sensor among its top-level entries for dr_thinlens to replace")
        return mi.load_dict({**path_or_dict, key: sensor_dict})
    parser, variant = mi.parser, mi.variant()
    config = parser.ParserConfig(variant)
    resolver = mi.file_resolver()
    paths = [resolver[i] for i in range(len(resolver))]
    resolver.prepend(str(Path(path_or_dict).resolve().parent))  # as mi.load_file: the file's folder first
    try:
        state = parser.parse_file(config, str(path_or_dict), **{k: str(v) for k, v in xml_params.items()})
        props = next(n for n in state.nodes if n.type == mi.ObjectType.Sensor).props
        props.set_plugin_name("dr_thinlens")
        values = {k: sensor_dict[k] for k in ("focus_dist", "defocus_angle", "aperture", "pixel_filter", "fov",
                                              "fov_axis", "near_clip", "far_clip", "to_world", "shutter_open",
                                              "shutter_close")}
        for k in ("aperture_radius", "focus_distance", "focal_length", *values):  # the built-in's, and ours anew
            if k in props:
                del props[k]
        for k, v in values.items():
            props[k] = v
        parser.transform_all(config, state)
        return parser.instantiate(config, state)
    finally:
        resolver.clear()
        for p in paths:
            resolver.append(p)


def _check_spp(spp):
    if spp is None:
        return None
    if int(spp) != spp or int(spp) < 1:
        raise ValueError(f"spp must be a positive integer, got {spp!r}")
    return int(spp)


# --------------------------------------------------------------------------
# Images
# --------------------------------------------------------------------------

def _to_numpy(img) -> np.ndarray:
    return np.array(img, dtype=np.float32, copy=True)


def render(scene, *, focus_dist=None, defocus_angle=None, spp=None, seed=0, integrator=None) -> np.ndarray:
    """Render with the scene's integrator (or ``integrator``): numpy (H, W, C) float32."""
    set_lens(scene, focus_dist=focus_dist, defocus_angle=defocus_angle)
    s = sensor_of(scene)
    integ = integrator or scene.integrator()
    with dr.suspend_grad():
        img = integ.render(scene, s, seed=int(seed), spp=_check_spp(spp) or 0, develop=True, evaluate=True)
    out = _to_numpy(img)
    if not np.all(np.isfinite(out)):
        raise RenderError(f"render at lens {get_lens(scene)} produced {np.count_nonzero(~np.isfinite(out))} "
                          "non-finite pixels")
    return out


#: Most samples (pixels x spp) of one mosaic launch in :func:`render_lenses`; more lenses go in several.
MOSAIC_LANES = 1 << 26


def _mosaic_layout(n: int) -> tuple[int, int]:
    """Tiles (across, down) for n images: the fewest unused tiles, then the squarest."""
    return min(((nx, -(-n // nx)) for nx in range(1, n + 1)),
               key=lambda t: (t[0] * t[1] - n, abs(t[0] - t[1])))


def mosaic_film(film):
    """A film dict for a mosaic of ``film``'s images, or None where a mosaic cannot stand for it.

    A mosaic's tiles are the film's images only for an ``hdrfilm`` with a box pixel
    filter (a wider filter would splat samples across tile borders) and no crop
    window or sample border.
    """
    if film.class_name() != "HDRFilm" or film.rfilter().radius() > 0.5 + 1e-6:
        return None
    if tuple(film.crop_size()) != tuple(film.size()) or film.sample_border():
        return None
    return {"type": "hdrfilm", "rfilter": {"type": "box"}, **pixel_format(film)}


def _mosaic_ok(scene, integ) -> bool:
    """Whether a mosaic can stand for separate renders of this scene (see :func:`render_lenses`)."""
    s = sensor_of(scene)
    return (mosaic_film(s.film()) is not None and sampler_seed(s.sampler()) is not None
            and isinstance(integ, mi.SamplingIntegrator) and dr.is_jit_v(mi.Float))


#: Mosaic scenes kept for reuse (a new one per launch cost more than its render in a global search).
_MOSAICS: "collections.OrderedDict" = collections.OrderedDict()
_MOSAICS_KEPT = 4


def _mosaic_scene(scene, tile, tiles, spp, offsets):
    """The scene with a mosaic sensor of ``tiles`` tiles of ``tile`` px (and window ``offsets``), reused while the
    scene, its camera (pose, fov, clip planes, filter) and the layout stay the same."""
    s = sensor_of(scene)
    film, base_seed = mosaic_film(s.film()), sampler_seed(s.sampler())
    (w, h), (nx, ny) = tile, tiles
    text = format_offsets(offsets) if offsets is not None else ""
    key = (id(scene), w, h, nx, ny, spp, text, s.pixel_filter.spec, s.aperture, str(film), base_seed,
           float(np.asarray(s.x_fov).ravel()[0]), s.near_clip, s.far_clip, _matrix(s.to_world).tobytes())
    if key in _MOSAICS:
        _MOSAICS.move_to_end(key)
        return _MOSAICS[key][1]
    d = camera.camera_dict(scene, film={**film, "width": w * nx, "height": h * ny},
                           sampler={"type": "dr_mosaic_independent", "sample_count": spp, "seed": base_seed,
                                    "tile_width": w, "tile_height": h, "film_width": w * nx, "film_height": h * ny})
    d.update(type="dr_thinlens_mosaic", tiles_x=nx, tiles_y=ny)
    if offsets is not None:
        H, W = film_size(scene)
        d.update(image_width=W, image_height=H, tile_offsets=text)
        d["sampler"].update(image_width=W, tile_offsets=text)
    mosaic = camera.with_sensor(scene, d)
    _MOSAICS[key] = (scene, mosaic)  # the scene is kept too: its id stays its own while the entry lives
    while len(_MOSAICS) > _MOSAICS_KEPT:
        _MOSAICS.popitem(last=False)
    return mosaic


def _launch_mosaic(scene, integ, lenses, tile, spp, seed, windows=None) -> np.ndarray:
    """One mosaic render of tiles ``tile`` = (w, h) px, tile i at ``lenses[i]`` (and ``windows[i]``): (n, h, w, C)."""
    (w, h), n = tile, len(lenses)
    nx, ny = _mosaic_layout(n)
    pad = nx * ny - n  # unused tiles repeat the last lens (and window)
    lenses = list(lenses) + [lenses[-1]] * pad
    mosaic = _mosaic_scene(scene, tile, (nx, ny), spp, None if windows is None else list(windows) + [windows[-1]] * pad)
    sensor = mosaic.sensors()[0]
    p = mi.traverse(sensor)
    p["focus_dist"] = mi.Float(np.array([f for f, _ in lenses], dtype=np.float32))
    p["defocus_angle"] = mi.Float(np.array([a for _, a in lenses], dtype=np.float32))
    p.update()
    with dr.suspend_grad():
        img = _to_numpy(integ.render(mosaic, sensor, seed=int(seed), spp=spp, develop=True, evaluate=True))
    img = img.reshape(ny, h, nx, w, -1).transpose(0, 2, 1, 3, 4).reshape(nx * ny, h, w, -1)[:n]
    if not np.all(np.isfinite(img)):
        raise RenderError(f"render of {len(lenses)} lenses produced {np.count_nonzero(~np.isfinite(img))} "
                          "non-finite pixels")
    return img


def render_lenses(scene, lenses, *, spp=None, seed=0, integrator=None) -> np.ndarray:
    """Images (n, H, W, C) of the scene at each lens (focus_dist, defocus_angle) of ``lenses``, in one launch.

    The same images as n calls of :func:`render` with ``seed`` (up to float
    rounding of the film position), at the cost of about one render of their
    samples: the film becomes a mosaic of the n images (``thinlens.mosaic``),
    rendered at once, and each tile draws the random numbers of a single render
    at that seed (common random numbers across the lenses, as n renders with
    one seed). Scenes a mosaic cannot stand for (a sampler other than
    ``independent``, a film other than ``hdrfilm``, a pixel filter wider than a
    box, a crop window; an integrator that is not a ray-sampling one, such as a
    light tracer) are rendered one lens at a time.
    """
    lenses = [(check_focus_dist(f), check_defocus_angle(a)) for f, a in lenses]
    integ = integrator or scene.integrator()
    spp = _check_spp(spp) or int(sensor_of(scene).sampler().sample_count())
    if len(lenses) < 2 or not _mosaic_ok(scene, integ):
        return np.stack([render(scene, focus_dist=f, defocus_angle=a, spp=spp, seed=seed, integrator=integ)
                         for f, a in lenses]) if lenses else np.zeros((0,) + film_size(scene) + (0,), np.float32)
    h, w = film_size(scene)
    per_launch = max(1, MOSAIC_LANES // (h * w * spp))
    return np.concatenate([_launch_mosaic(scene, integ, lenses[i:i + per_launch], (w, h), spp, seed)
                           for i in range(0, len(lenses), per_launch)])


def render_windows(scene, lenses, windows, size, *, spp=None, seed=0, integrator=None) -> np.ndarray:
    """Windows of the image at each lens, in one launch: (n_lenses, n_windows, h, w, C).

    ``windows``: top-left pixels (x, y) of windows of ``size`` = (w, h) pixels
    inside the film. Each window holds the pixels of :func:`render`'s image at
    that lens and ``seed`` -- the same random numbers, pixel by pixel (up to float
    rounding of the film position) -- at the cost of rendering the windows alone:
    a global search can compare many lenses at full resolution where the image
    has structure. Scenes a mosaic cannot stand for are rendered whole and cut.
    """
    lenses = [(check_focus_dist(f), check_defocus_angle(a)) for f, a in lenses]
    windows = [(int(x), int(y)) for x, y in windows]
    (w, h), (H, W) = (int(size[0]), int(size[1])), film_size(scene)
    for x, y in windows:
        if not (0 <= x <= W - w and 0 <= y <= H - h):
            raise ValueError(f"windows: a {w}x{h} window at ({x}, {y}) leaves the {W}x{H} film")
    integ = integrator or scene.integrator()
    spp = _check_spp(spp) or int(sensor_of(scene).sampler().sample_count())
    if not lenses or not windows:
        return np.zeros((len(lenses), len(windows), h, w, 0), np.float32)
    if not _mosaic_ok(scene, integ):
        imgs = [render(scene, focus_dist=f, defocus_angle=a, spp=spp, seed=seed, integrator=integ) for f, a in lenses]
        return np.stack([np.stack([im[y:y + h, x:x + w] for x, y in windows]) for im in imgs])
    tiles = [(lens, win) for lens in lenses for win in windows]
    per_launch = max(1, MOSAIC_LANES // (h * w * spp))
    out = [_launch_mosaic(scene, integ, [t[0] for t in part], (w, h), spp, seed, [t[1] for t in part])
           for part in (tiles[i:i + per_launch] for i in range(0, len(tiles), per_launch))]
    return np.concatenate(out).reshape(len(lenses), len(windows), h, w, -1)


#: Lens Jacobian estimators of :func:`jacobian`.
METHODS = ("flow", "ad")


def flow_applies(scene, integrator=None) -> bool:
    """Whether :func:`jacobian`'s ``flow`` estimator can stand for this scene's images: an RGB variant, a
    ray-sampling integrator and an ``hdrfilm`` whose own rfilter is a box (a ``dr_thinlens`` pixel_filter is
    fine: it is the sensor's)."""
    s = sensor_of(scene)
    film, integ = s.film(), integrator or scene.integrator()
    rf = film.rfilter()
    return (not mi.is_spectral and isinstance(integ, mi.SamplingIntegrator) and film.class_name() == "HDRFilm"
            and rf.class_name() == "BoxFilter" and rf.radius() <= 0.5 + 1e-6 and film.base_channels_count() == 3)


def jacobian(scene, *, focus_dist, defocus_angle, spp=None, seed=0, integrator=None, method: str = "flow",
             edges: bool = True, edge_spp: float | None = None, split_emission: bool | None = None):
    """Image and its lens Jacobian.

    Returns ``(image, jac)``: image (H, W, C) float32, jac (H, W, C, 2) with
    ∂image/∂focus_dist (per world unit) and ∂image/∂defocus_angle (per degree).

    ``method="flow"`` (default): :func:`thinlens.flow.flow_jacobian`, the lens
    change as a flow of the sensor's sample space -- radiance values on the
    lens rim and the pixel filter's gradient, no derivative of the integrand,
    so every edge (silhouettes, shadows, texture and shading jumps) of every
    shape under any ray-sampling integrator is in it, with no AD through the
    integrator. About four primal paths a sample, and a pilot's 1/8 more that picks
    focus_dist's pair per pixel (docs/jacobian.md §3). Scenes it cannot stand for (see
    :func:`flow_applies`: a film whose own rfilter splats, a spectral variant,
    a light tracer) take ``"ad"``. ``split_emission``: the emission of area lights
    that camera rays hit first, apart (:mod:`thinlens.emission`): flow takes the
    rest of the image, the AD method that emission's derivative (its edge term at
    its own budget, whatever ``edge_spp``: its rays see one surface each), where a
    bright light's outline would be most of flow's noise; None (default): where an
    area light of uniform radiance is seen, the pixel filter is a box and the edge
    term traces every shape; True: always (ValueError where it cannot); False: never.

    ``method="ad"``: Dr.Jit's forward-mode AD plus the edge term, as follows.
    Two terms. The interior term (how each ray's hit point moves, film and lens
    samples held fixed) comes from Dr.Jit's forward-mode AD; it needs an AD
    variant and an integrator that carries camera derivatives: ``direct`` and
    ``path`` do; for ``prb``, ``prb_projective`` and a media-free ``volpath``
    it traces ``path`` with their settings, and for the others it raises
    ValueError (:mod:`thinlens.integrators`). With
    ``edges=True`` (default) the boundary term of primary visibility -- occlusion
    edges and creases moving across the pixels as the lens changes -- is added,
    estimated by :func:`thinlens.edges.boundary_jacobian` with the same
    integrator for the radiance either side of an edge (see docs/edges.md).
    ``edge_spp``: its edge samples per pixel; None (default): ``edges.edge_spp(spp)``, or more
    where that pilot's noise against the interior term's says so (:func:`thinlens.edges.budgeted_boundary_jacobian`;
    box-filtered films). ``edges=False`` (with either method) gives
    the AD interior term only, which is biased wherever silhouettes are visible.

    With a box pixel filter (as the examples) the interior term is computed per
    sample and averaged per pixel, radiance and both tangents in one kernel; the
    image is render()'s for the same seed up to float summation order. Other
    films go through ``integrator.render`` (slower: one kernel per tangent).
    """
    if method not in METHODS:
        raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    if split_emission and (method != "flow" or not edges):
        raise ValueError(f"split_emission=True: the flow method's (edges on), not method={method!r}, edges={edges!r}")
    s = set_lens(scene, focus_dist=focus_dist, defocus_angle=defocus_angle)
    integ = integrator or scene.integrator()
    if method == "flow" and edges:
        if flow_applies(scene, integ):
            n_spp = _check_spp(spp) or s.sampler().sample_count()
            split = _emission.split_choice(scene, s, integ, split_emission)
            out, jac = _flow.flow_jacobian(scene, s, integ, n_spp, int(seed), subtract_emission=split)
            if split:
                jac = jac + _emission.seen_jacobian(scene, s, n_spp, int(seed))
            _check_finite(out, jac, focus_dist, defocus_angle)
            return out, jac
        warnings.warn(f"jacobian: method 'flow' cannot stand for this scene (variant {mi.variant()}, integrator "
                      f"{integ.class_name()}, film rfilter {s.film().rfilter().class_name()}: it needs an RGB variant, "
                      "a ray-sampling integrator and a box film rfilter: thinlens.camera.with_box_film(scene) renders a "
                      "Mitsuba rfilter in the sensor on a box film, as fit() does); using 'ad', whose edge term has no "
                      "shadow edges and traces only some shapes (docs/edges.md)", stacklevel=2)
    if not backend.is_ad_variant():
        raise ValueError(f"jacobian(method='ad'): needs an AD variant (llvm_ad_rgb, cuda_ad_rgb), not {mi.variant()!r}")
    traced = ad_trace(scene, integ)
    if traced is None:
        raise ValueError(f"integrator {integrator_name(integ)}: jacobian(method='ad') has no integrator to trace for it "
                         "(thinlens.integrators: it detaches the camera ray, or Dr.Jit cannot differentiate its media); "
                         "use method='flow'")
    out, jac = _ad.ad_jacobian(scene, s, traced, _check_spp(spp) or s.sampler().sample_count(), seed, edges, edge_spp)
    _check_finite(out, jac, focus_dist, defocus_angle)
    return out, jac


def _check_finite(out, jac, focus_dist, defocus_angle):
    if not (np.all(np.isfinite(out)) and np.all(np.isfinite(jac))):
        raise RenderError(f"jacobian at lens (focus_dist={float(focus_dist):.6g}, defocus_angle="
                          f"{float(defocus_angle):.6g}) produced {np.count_nonzero(~np.isfinite(out))} non-finite "
                          f"pixels and {np.count_nonzero(~np.isfinite(jac))} non-finite derivatives")


def render_progressive(scene, *, focus_dist=None, defocus_angle=None, spp=None, seed=0, chunk=64,
                       progress=True, integrator=None) -> np.ndarray:
    """:func:`render` in passes of at most ``chunk`` spp, averaged, with a progress bar.

    Pass k uses the seed ``sample_tea_32(seed, k)``, so passes are independent
    and the average is an estimator of the same image. The bar shows only
    when a render takes more than a couple of seconds.
    """
    s = sensor_of(scene)
    total = _check_spp(spp) or s.sampler().sample_count()
    chunk = max(1, int(chunk))
    passes = [chunk] * (total // chunk) + ([total % chunk] if total % chunk else [])
    if len(passes) == 1:
        return render(scene, focus_dist=focus_dist, defocus_angle=defocus_angle, spp=total, seed=seed,
                      integrator=integrator)
    acc = None
    with tqdm(total=total, unit="spp", desc="render", delay=2.0, disable=not progress, leave=False) as bar:
        for k, n in enumerate(passes):
            pass_seed = int(mi.sample_tea_32(int(seed), k)[0])
            img = render(scene, focus_dist=focus_dist, defocus_angle=defocus_angle, spp=n, seed=pass_seed,
                         integrator=integrator).astype(np.float64) * n
            acc = img if acc is None else acc + img
            bar.update(n)
    return (acc / total).astype(np.float32)
