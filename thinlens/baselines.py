"""Baselines the project is measured against: Mitsuba's built-in camera and non-project fitters.

``make_scene``
    The same scene (shapes, emitters, integrator, film, pose, field of view,
    clip planes) with either the project's ``dr_thinlens`` camera or Mitsuba's
    built-in C++ ``thinlens`` at ``aperture_radius = focus_dist * tan(defocus_angle/2)``,
    under any of Mitsuba's samplers. Used by ``scripts/compare_builtin.py`` and
    ``scripts/bench/error_vs_time.py``.
``render_builtin``, ``builtin_jacobian``
    Render such a built-in scene as :func:`thinlens.render` renders a dr_thinlens
    one; its lens Jacobian by Mitsuba's own AD through the C++ camera.
``valid_spp``
    The sample counts each of Mitsuba's samplers takes without rounding.
``occlusion_edge_mask``
    The pixels whose footprint sees more than one surface (where the interior
    derivative term is incomplete).
``adam_fit``
    A Mitsuba-style gradient loop: ``mi.ad.Adam`` (Dr.Jit's Adam) over the two
    lens parameters, fed the gradient of the L2 loss ``J^T r`` from
    :func:`thinlens.jacobian`, in the well-conditioned parameterisation of the
    project's fitter (u = 1/focus_dist, scaled by the start's focus distance, and
    v = log tan(defocus_angle/2)).
``grid_search``
    Exhaustive search of an n x n grid (uniform in u and v) for the lowest L2 loss.

Both fitters return a :class:`BaselineResult` with the fields of
``thinlens.FitResult`` (focus_dist, defocus_angle, their standard errors,
converged, message, warnings, history, renders, wall_time_s), so benchmark
scripts can treat them like the project's solvers. ``history`` has one entry
per iteration (Adam) or per evaluated grid point (grid search), each a dict
with ``params`` (focus_dist, defocus_angle), ``loss``, ``renders`` (renders so
far, a Jacobian counting as one) and ``wall_time`` (seconds since the start).
"""
from __future__ import annotations

import importlib
import math
import time
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from .fitting import FitResult
from . import ad as _ad
from .camera import camera_dict, set_builtin_lens, with_sensor
from .sensor import check_defocus_angle, check_focus_dist

_render = importlib.import_module("thinlens.render")  # the module (``thinlens.render`` is also the function)

SAMPLERS = ("independent", "stratified", "multijitter", "ldsampler", "orthogonal")


# --------------------------------------------------------------------------
# Scenes with either camera, under any sampler
# --------------------------------------------------------------------------

def _is_prime(n: int) -> bool:
    return n >= 2 and all(n % k for k in range(2, int(math.isqrt(n)) + 1))


def valid_spp(sampler: str, spp: int) -> int:
    """Smallest sample count >= ``spp`` that ``sampler`` accepts without rounding.

    As Mitsuba 3.9 rounds them (it warns and rounds up otherwise):
    ``independent`` any count; ``stratified`` and ``multijitter`` a square;
    ``ldsampler`` a power of 4 (a square power of two), at least 4; ``orthogonal`` the
    square of a prime (its orthogonal-array strata are p x p, p prime).
    """
    spp = int(spp)
    if spp < 1:
        raise ValueError(f"spp must be >= 1, got {spp}")
    if sampler == "independent":
        return spp
    if sampler in ("stratified", "multijitter"):
        r = math.isqrt(spp - 1) + 1 if spp > 1 else 1
        return r * r
    if sampler == "ldsampler":
        n = 4  # it rounds 1 up to 4 too
        while n < spp:
            n *= 4
        return n
    if sampler == "orthogonal":
        p = max(2, math.isqrt(spp - 1) + 1 if spp > 1 else 2)
        while not _is_prime(p):
            p += 1
        return p * p
    raise ValueError(f"sampler: unknown value {sampler!r}; expected one of {', '.join(SAMPLERS)}")


def make_scene(path_or_scene, *, camera="dr_thinlens", focus_dist=None, defocus_angle=None,
               aperture="concentric", sampler="independent", spp=None, **xml_params) -> mi.Scene:
    """A scene whose first sensor is ``dr_thinlens`` or Mitsuba's ``thinlens``, with a chosen sampler.

    ``path_or_scene`` is anything :func:`thinlens.load_scene` takes (``xml_params``
    go to it). Everything but the camera model and the sampler is taken from
    that scene (the film object itself is shared). ``camera="thinlens"`` gives
    the built-in at ``focus_distance = focus_dist`` and
    ``aperture_radius = focus_dist * tan(defocus_angle / 2)`` (``aperture`` is
    then ignored: the built-in always uses the concentric map). ``spp``
    defaults to the scene's sample count; it must be one the sampler accepts
    (see :func:`valid_spp`).
    """
    if camera not in ("dr_thinlens", "thinlens"):
        raise ValueError(f"camera: expected 'dr_thinlens' or 'thinlens', got {camera!r}")
    base = _render.load_scene(path_or_scene, focus_dist=focus_dist, defocus_angle=defocus_angle,
                              aperture=aperture, **xml_params)
    s = _render.sensor_of(base)
    spp = int(spp or s.sampler().sample_count())
    if valid_spp(sampler, spp) != spp:
        raise ValueError(f"sampler {sampler!r} does not take {spp} spp (next valid: {valid_spp(sampler, spp)})")
    sensor = camera_dict(base, "thinlens" if camera == "thinlens" else "dr_thinlens",
                         sampler={"type": sampler, "sample_count": spp})
    return with_sensor(base, sensor)


def render_builtin(scene, *, focus_dist=None, defocus_angle=None, spp=None, seed=0) -> np.ndarray:
    """Render a scene whose first sensor is the built-in ``thinlens``: numpy (H, W, C) float32."""
    s = scene.sensors()[0]
    if s.class_name() != "ThinLensCamera":
        raise ValueError(f"first sensor is {s.class_name()}, not Mitsuba's thinlens")
    if focus_dist is not None or defocus_angle is not None:
        if focus_dist is None or defocus_angle is None:
            raise ValueError("give both focus_dist and defocus_angle, or neither")
        set_builtin_lens(scene, focus_dist, defocus_angle)
    with dr.suspend_grad():
        img = scene.integrator().render(scene, s, seed=int(seed), spp=int(spp or 0), develop=True, evaluate=True)
    return np.array(img, dtype=np.float32, copy=True)


def render_any(scene, *, spp=None, seed=0) -> np.ndarray:
    """Render with whichever camera the scene's first sensor is, at its current lens."""
    if _render.is_dr_thinlens(scene.sensors()[0]):
        return _render.render(scene, spp=spp, seed=seed)
    return render_builtin(scene, spp=spp, seed=seed)


# --------------------------------------------------------------------------
# The fitting parameterisation: u = 1/focus_dist, v = log tan(defocus_angle/2)
# --------------------------------------------------------------------------

def to_uv(focus_dist: float, defocus_angle: float) -> np.ndarray:
    f = check_focus_dist(focus_dist)
    a = check_defocus_angle(defocus_angle)
    if a <= 0:
        raise ValueError("defocus_angle must be > 0 to fit (v = log tan(angle/2))")
    return np.array([1.0 / f, math.log(math.tan(math.radians(a) / 2.0))])


def from_uv(uv) -> tuple[float, float]:
    u, v = float(uv[0]), float(uv[1])
    return 1.0 / u, math.degrees(2.0 * math.atan(math.exp(v)))


def dparams_duv(focus_dist: float, defocus_angle: float) -> np.ndarray:
    """diag(d focus_dist/du, d defocus_angle[deg]/dv) at the given lens."""
    # f = 1/u: df/du = -f^2.  a_deg = (360/pi) atan(e^v): da/dv = (360/pi) t/(1+t^2) = (180/pi) sin(a)
    return np.array([-focus_dist ** 2, math.degrees(math.sin(math.radians(defocus_angle)))])


@dataclass
class BaselineResult(FitResult):
    """Result of a baseline fit: ``thinlens.FitResult``'s fields and the method's name."""
    method: str = ""

    def summary(self) -> str:
        return f"{self.method}: " + super().summary()


def _check_target(scene, target) -> np.ndarray:
    t = np.asarray(target, dtype=np.float64)
    h, w = _render.film_size(scene)
    if t.ndim != 3 or t.shape[:2] != (h, w):
        raise ValueError(f"target has shape {t.shape}; the scene renders (H, W, C) = ({h}, {w}, C)")
    if not np.all(np.isfinite(t)):
        raise ValueError("target has non-finite pixels")
    return t


def _check_mask(mask, target):
    if mask is None:
        return None
    m = np.asarray(mask, dtype=np.float64)
    if m.shape == target.shape[:2]:
        m = m[..., None]
    if m.shape[:2] != target.shape[:2]:
        raise ValueError(f"mask has shape {np.shape(mask)}, target {target.shape}")
    return m


# --------------------------------------------------------------------------
# Adam, Mitsuba style
# --------------------------------------------------------------------------

def adam_fit(scene, target, *, init, spp, seed=0, lr=0.1, lr_final=0.002, max_iters=100, tol=1e-4,
             patience=5, mask=None, edges=None, method="ad", decorrelate=False, progress=False) -> BaselineResult:
    """Fit (focus_dist, defocus_angle) by Adam on the L2 loss, as a Mitsuba inverse-rendering loop.

    Each iteration renders the image and its lens Jacobian ``J`` at the current
    lens with :func:`thinlens.jacobian` (seed ``seed + iteration``: fresh noise
    each step, as in Mitsuba's tutorials), forms the gradient of
    ``L = mean(mask * (I - target)^2)`` as ``(2/N) J^T r`` chain-ruled to the
    optimisation variables, hands it to ``mi.ad.Adam`` (``drjit.opt.Adam``)
    through ``dr.set_grad`` and takes one step.

    Variables: ``u = z0 / focus_dist`` and ``v = log tan(defocus_angle / 2)``,
    the fitter's well-conditioned coordinates, with ``u`` scaled by the initial
    focus distance ``z0`` so both are O(1) and one learning rate serves both.
    The learning rate decays geometrically from ``lr`` to ``lr_final`` over
    ``max_iters`` (``lr_final=None``: constant). Stops after ``max_iters``, or
    when the relative step has stayed below ``tol`` for ``patience`` iterations
    (``converged=True``). Returns the last iterate.

    As in Mitsuba's loops, ``r`` and ``J`` come from the same samples, so the
    gradient's expectation includes that of the render's variance (which
    favours less blur at low spp). ``decorrelate=True`` takes ``r`` from an
    independent primal render instead (one more render per iteration), whose
    expected gradient is that of the noise-free loss.

    ``history[k]``: ``params`` and ``loss`` of the k-th iterate (loss of the
    image rendered there), ``renders`` (Jacobians and renders so far) and
    ``wall_time``. Adam gives no covariance: the stderr fields are NaN.
    ``edges`` (when given) and ``method`` (default ``"ad"``, as the fit's) are passed to
    :func:`thinlens.jacobian`.
    """
    t0 = time.perf_counter()
    tgt = _check_target(scene, target)
    m = _check_mask(mask, tgt)
    w = 1.0 if m is None else m
    f0, a0 = float(init[0]), float(init[1])
    z0 = check_focus_dist(f0)
    uv = to_uv(f0, a0) * np.array([z0, 1.0])
    opt = mi.ad.Adam(lr=lr)
    opt["u"] = mi.Float(uv[0])
    opt["v"] = mi.Float(uv[1])
    kw = dict(method=method) if edges is None else dict(edges=edges, method=method)
    decay = 1.0 if lr_final is None else (lr_final / lr) ** (1.0 / max(1, max_iters - 1))
    history, small, converged, msg, warnings, renders = [], 0, False, f"stopped after max_iters={max_iters}", [], 0
    it_bar = range(max_iters)
    if progress:
        from tqdm import tqdm
        it_bar = tqdm(it_bar, desc="adam", leave=False)
    for k in it_bar:
        u, v = float(opt["u"][0]), float(opt["v"][0])
        f, a = from_uv((u / z0, v))
        img, jac = _render.jacobian(scene, focus_dist=f, defocus_angle=a, spp=spp, seed=seed + k, **kw)
        renders += 1
        r = img.astype(np.float64) - tgt
        loss = float(np.mean(w * r * r))
        if decorrelate:
            r = _render.render(scene, focus_dist=f, defocus_angle=a, spp=spp,
                               seed=seed + 1_000_003 + k).astype(np.float64) - tgt
            renders += 1
        g_fa = 2.0 * np.einsum("hwc,hwcp->p", w * r, jac) / r.size
        g = g_fa * dparams_duv(f, a) * np.array([1.0 / z0, 1.0])
        history.append(dict(stage="adam", iteration=k, params=(f, a), loss=loss, renders=renders,
                            wall_time=time.perf_counter() - t0))
        if not np.all(np.isfinite(g)):
            warnings.append(f"non-finite gradient at iteration {k}; stopped")
            msg = "non-finite gradient"
            break
        opt.set_learning_rate(lr * decay ** k)
        dr.set_grad(opt["u"], mi.Float(g[0]))
        dr.set_grad(opt["v"], mi.Float(g[1]))
        opt.step()
        if float(opt["u"][0]) <= 1e-6 * z0:  # keep focus_dist finite and > 0
            opt["u"] = mi.Float(1e-6 * z0)
        new = np.array([float(opt["u"][0]), float(opt["v"][0])])
        step = np.abs(new - np.array([u, v])) / np.maximum(np.abs(new), 1e-12)
        small = small + 1 if np.all(step < tol) else 0
        if small >= patience:
            converged, msg = True, f"relative step < {tol:g} for {patience} iterations"
            break
    f, a = from_uv((float(opt["u"][0]) / z0, float(opt["v"][0])))
    return BaselineResult(focus_dist=f, defocus_angle=a, focus_dist_stderr=float("nan"),
                          defocus_angle_stderr=float("nan"), status="converged" if converged else "failed", message=msg,
                          warnings=warnings, history=history, renders=renders,
                          wall_time_s=time.perf_counter() - t0, method="adam")


# --------------------------------------------------------------------------
# Grid search
# --------------------------------------------------------------------------

def grid_search(scene, target, *, focus_range, angle_range, n, spp, seed=0, mask=None,
                progress=False) -> BaselineResult:
    """Lowest-L2-loss point of an ``n`` x ``n`` grid over the lens.

    The grid is uniform in u = 1/focus_dist over ``focus_range`` = (f_min, f_max)
    and in v = log tan(angle/2) over ``angle_range`` = (a_min, a_max) degrees
    (a_min > 0), endpoints included. Every point is rendered with the same seed
    (common random numbers, so differences between points are not noise).
    ``history[k]`` is the incumbent after the k-th evaluation: ``params`` and
    ``loss`` the best so far, ``evaluated`` the point just rendered and
    ``eval_loss`` its loss. The stderr fields are half a grid step in each
    parameter (the resolution of the answer), not a statistical error;
    ``converged`` is False when the best point lies on the grid's border.
    """
    t0 = time.perf_counter()
    tgt = _check_target(scene, target)
    m = _check_mask(mask, tgt)
    n = int(n)
    if n < 2:
        raise ValueError(f"n must be >= 2, got {n}")
    (f0, f1), (a0, a1) = focus_range, angle_range
    uv0, uv1 = to_uv(f0, a0), to_uv(f1, a1)
    us = np.linspace(uv0[0], uv1[0], n)
    vs = np.linspace(uv0[1], uv1[1], n)
    history, best, best_ij = [], (math.inf, None), None
    pts = [(i, j) for i in range(n) for j in range(n)]
    if progress:
        from tqdm import tqdm
        pts = tqdm(pts, desc="grid", leave=False)
    for k, (i, j) in enumerate(pts):
        f, a = from_uv((us[i], vs[j]))
        img = _render.render(scene, focus_dist=f, defocus_angle=a, spp=spp, seed=seed)
        r = img.astype(np.float64) - tgt
        loss = float(np.mean((1.0 if m is None else m) * r * r))
        if loss < best[0]:
            best, best_ij = (loss, (f, a)), (i, j)
        history.append(dict(stage="grid", iteration=k, params=best[1], loss=best[0], evaluated=(f, a), eval_loss=loss,
                            renders=k + 1, wall_time=time.perf_counter() - t0))
    f, a = best[1]
    i, j = best_ij
    du, dv = abs(us[1] - us[0]) / 2, abs(vs[1] - vs[0]) / 2
    jac = np.abs(dparams_duv(f, a))
    on_border = i in (0, n - 1) or j in (0, n - 1)
    warnings = ["best grid point lies on the grid's border: the optimum may be outside the ranges"] if on_border else []
    return BaselineResult(focus_dist=f, defocus_angle=a, focus_dist_stderr=float(jac[0] * du),
                          defocus_angle_stderr=float(jac[1] * dv), status="failed" if on_border else "converged",
                          message=f"best of {n}x{n} grid points", warnings=warnings, history=history,
                          renders=len(history), wall_time_s=time.perf_counter() - t0, method="grid")


# --------------------------------------------------------------------------
# The built-in's own derivatives, and where occlusion edges are
# --------------------------------------------------------------------------

def builtin_jacobian(scene, *, focus_dist, defocus_angle, spp=None, seed=0):
    """Image and lens Jacobian of Mitsuba's built-in ``thinlens`` by its own (C++) AD.

    Enables gradients on the sensor's ``focus_distance`` and ``aperture_radius``
    (via ``mi.traverse``), renders with the scene's integrator
    (``develop=True, evaluate=False``) and propagates forward from each. As
    :func:`thinlens.jacobian`'s interior term, this differentiates each ray's
    hit point and misses occlusion edges. The result is chain-ruled from
    (focus_distance, aperture_radius) to (focus_dist per world unit,
    defocus_angle per degree) with aperture_radius = focus_dist * tan(angle/2):
    dI/df = dI/df|_r + tan(a/2) dI/dr and dI/da = dI/dr * f / (2 cos^2(a/2)) * pi/180.
    """
    s = scene.sensors()[0]
    if s.class_name() != "ThinLensCamera":
        raise ValueError(f"first sensor is {s.class_name()}, not Mitsuba's thinlens")
    set_builtin_lens(scene, focus_dist, defocus_angle)
    p = mi.traverse(s)
    fd, ar = p["focus_distance"], p["aperture_radius"]
    dr.enable_grad(fd, ar)
    p.update()
    try:
        out, grads = _ad.forward_tangents(scene.integrator(), scene, s, (fd, ar), seed=seed, spp=spp)
        g_f, g_r = (g.astype(np.float64) for g in grads)
    finally:
        dr.disable_grad(fd, ar)
        p.update()
    half = math.radians(defocus_angle) / 2.0
    jac = np.stack([g_f + math.tan(half) * g_r,
                    g_r * focus_dist / (2.0 * math.cos(half) ** 2) * (math.pi / 180.0)], axis=-1)
    return out, jac.astype(np.float32)


def occlusion_edge_mask(scene, *, lens_samples=64, seed=0, dilate=1) -> np.ndarray:
    """(H, W) bool: pixels whose footprint (pixel area x lens disk) sees more than one surface.

    Casts ``lens_samples`` rays per pixel through the scene's first sensor
    (random film position inside the pixel, random lens point) and marks a
    pixel when its rays hit different shapes (or some miss). These are the
    pixels where occlusion edges make an image's lens derivative differ from
    the interior term. ``dilate`` grows the mask by that many pixels (the
    footprint of a finite-difference step).
    """
    s = scene.sensors()[0]
    w, h = (int(x) for x in s.film().crop_size())
    k = int(lens_samples)
    idx = dr.arange(mi.UInt32, w * h * k)
    pix = idx // k
    px, py = mi.Float(pix % w), mi.Float(pix // w)
    sd = mi.UInt32(int(seed))
    pos = mi.Point2f((px + mi.sample_tea_float32(idx, sd)) / w, (py + mi.sample_tea_float32(idx, sd + 1)) / h)
    lens = mi.Point2f(mi.sample_tea_float32(idx, sd + 2), mi.sample_tea_float32(idx, sd + 3))
    with dr.suspend_grad():
        ray, _ = s.sample_ray(mi.Float(0.0), mi.Float(0.5), pos, lens)
        si = scene.ray_intersect(ray)
        sid = dr.select(si.is_valid(), dr.reinterpret_array(mi.UInt32, si.shape), mi.UInt32(0))
    ids = np.array(sid, dtype=np.uint64).reshape(h, w, k)
    mask = np.any(ids != ids[..., :1], axis=-1)
    for _ in range(int(dilate)):
        m = mask.copy()
        m[1:] |= mask[:-1]
        m[:-1] |= mask[1:]
        m[:, 1:] |= mask[:, :-1]
        m[:, :-1] |= mask[:, 1:]
        mask = m
    return mask
