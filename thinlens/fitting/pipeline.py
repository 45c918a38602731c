"""fit(): the algorithm, one step a line; each step lives in its own module of this package."""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from tqdm import tqdm

from .. import bridge
from ..camera import film_size, get_lens, sensor_of, set_lens, with_box_film, with_target_filter
from ..integrators import integrator_name
from .checks import _Problem
from .choice import AUTO, JACOBIANS, candidates
from .config import FitConfig
from .coords import Coords
from .diagnostics import _identifiability
from .level import Level
from .result import FitResult
from .run import Run, stage_stats
from .scene import _max_blur_px, choose_integrator, scene_depths
from . import verdict
from .stages import _final, _refine_starts, _scale, _Stages, _starts, _uncertainty, _weighted, first_spp, warm_up
from .target_blur import ESTIMATE, estimate_target_filter


def fit(scene, target, *, init=None, spp=None, precision=None, max_spp=None, solver="levenberg-marquardt", mask=None,
        seed=0, progress=True, exposure="fit", target_filter=None, edges=True, jacobian="ad", unbiased=True,
        max_steps=40, rtol=1e-4, atol=1e-7, config: FitConfig | None = None) -> FitResult:
    """Recover (focus_dist, defocus_angle) of the scene's camera from ``target``.

    ``scene``: a scene from :func:`thinlens.load_scene` (geometry, materials,
    lights, pose and fov known); ``target``: linear (H, W, C) image of the
    film's size; ``init``: (focus_dist, defocus_angle) or None for the global
    search (:mod:`thinlens.fitting.search`); ``spp``: samples per pixel of each of the
    final stage's two renders (default: the scene's sampler, at least 64, or fewer where the
    refinement predicts the precision goal met with ``config.spp_margin`` to spare);
    ``precision``: the relative stderr wanted on both parameters (default
    ``config.precision``, 0.5%): the final stage raises its spp up to
    ``max_spp`` (default ``config.max_spp_factor`` x spp) to reach it, and says
    so where it cannot; ``solver``: one of :data:`SOLVERS` -- the
    least-squares solvers run the unbiased Newton refinement (with
    Levenberg-Marquardt as its fallback), BFGS and Nelder-Mead minimise the
    noise-corrected loss; ``mask``: optional (H, W) boolean of pixels to use;
    ``seed``: base Monte Carlo seed (runs are deterministic given it, but for ``jacobian="auto"``'s
    choice, which reads the clock: where the two methods' times to the goal are within its noise, pass
    the method ``FitResult.jacobian`` names for bit-identical reruns);
    ``exposure``: "fit" (default: one gain per colour channel between render
    and target, profiled out) or "fixed"; ``target_filter``: the target's
    pixel filter where known (a :mod:`thinlens.filters` spec, e.g.
    "blackman-harris:1.5", Blender Cycles' default), rendered by the fit, or
    "estimate" where it is not: a Gaussian blur of the box pixel is fitted
    beside the lens (:mod:`thinlens.fitting.target_blur`; a few fits' cost);
    ``edges``, ``jacobian``: passed to :func:`thinlens.jacobian` (its ``edges`` and ``method``): the
    fit's Jacobians weight its estimating equation, which is unbiased for any of them, so the choice
    trades precision per sample and cost (docs/fit.md, "Which Jacobian"): ``"ad"`` (default),
    ``"auto"`` (``"ad"`` up to the final stage's first round; where that round misses the precision
    goal, the later rounds with whichever of ``"ad"`` and ``"flow"`` a pair of each at its root finds
    the sooner to a given stderr, :mod:`thinlens.fitting.choice`; not the default: its gate on the
    trial's Gauss-Newton noise and its per-round check are measured on the suite at one seed), or
    ``"flow"``, whose derivative holds on every scene (hard shadows, any shape);
    ``unbiased=False``: plain L2 everywhere, for comparison only; ``config``:
    a :class:`FitConfig`.

    The result's ``status``: ``converged``; ``undetermined`` (the image does
    not determine a parameter: a near-pinhole image, where angle ~ 0 is the
    answer and focus_dist is free, or a single depth); ``failed``. Raises
    ValueError on bad input before any rendering, and
    :class:`thinlens.render.RenderError` (one line naming the call and lens)
    when the renderer fails.
    """
    if jacobian not in JACOBIANS:
        raise ValueError(f"jacobian: expected one of {', '.join(JACOBIANS)}, got {jacobian!r}")
    config = config or FitConfig()
    if precision is not None:
        config = dataclasses.replace(config, precision=precision)
    kw = dict(spp=spp, max_spp=max_spp, solver=solver, mask=mask, seed=seed, progress=progress, exposure=exposure,
              edges=edges, jacobian=jacobian, unbiased=unbiased, max_steps=max_steps, rtol=rtol, atol=atol)
    if target_filter == ESTIMATE:
        return estimate_target_filter(_fit, scene, target, init, config, kw)
    # the target's filter where given, else the film's own rendered by the sensor on a box film (same image
    # in expectation; each sample in its own pixel: flow, the AD Jacobian's one kernel and the mosaic apply)
    if target_filter is None:
        scene, kw["mask"] = _boxed(scene, mask)
    else:
        scene = with_target_filter(scene, target_filter)
    result, _ = _fit(scene, target, init, config, **kw)
    pf = sensor_of(scene).pixel_filter  # the given filter's spec, or the film's own where it was moved to the sensor
    result.target_filter = pf.spec if target_filter is not None or not pf.is_identity else None
    return result


def _boxed(scene, mask):
    """The scene on a box film (:func:`thinlens.camera.with_box_film`) and the mask without the pixels where
    the two images differ: within the rfilter's radius of the border, where Mitsuba's film renormalises its
    splat weights over the samples it has (a film without a sample border)."""
    boxed = with_box_film(scene)
    film = sensor_of(scene).film()
    if boxed is scene or film.sample_border():
        return boxed, mask
    n = math.ceil(film.rfilter().radius() - 1e-6)
    h, w = film_size(scene)
    inner = np.zeros((h, w), dtype=bool)
    inner[n:h - n, n:w - n] = True
    if mask is None:
        return boxed, inner
    mask = np.asarray(mask)
    return boxed, (mask.astype(bool) & inner) if mask.shape == inner.shape else mask  # a wrong shape: _Problem says so


def _fit(scene, target, init, config, *, spp, max_spp, solver, mask, seed, progress, exposure, edges, jacobian,
         unbiased, max_steps, rtol, atol, blur=False):
    """:func:`fit` on a scene that renders the target's filter; returns the result and, with ``blur``, the
    final pair's :class:`BlurStep` (None without one)."""
    p = _Problem.make(scene, target, init=init, spp=spp, max_spp=max_spp, solver=solver, mask=mask, exposure=exposure,
                      config=config)
    f0, a0 = get_lens(p.scene)
    run = Run(progress, jackknife=config.jackknife)
    run.bar = tqdm(desc="fit", unit="it", disable=not progress, leave=False)
    try:
        integrator, integrator_note = choose_integrator(p.scene)
        depths = scene_depths(p.scene)
        if len(depths) < 16:
            raise ValueError("scene: the camera sees (almost) no geometry: nothing carries blur")
        z_lo, z_hi = float(np.percentile(depths, 2)), float(np.percentile(depths, 98))
        coords = Coords(z_ref=math.sqrt(z_lo * z_hi))
        full = Level(p.scene, p.target, p.weight, 1, p.fit_gain)
        warm = warm_up(full, coords, rtol, atol) if solver in ("levenberg-marquardt", "gauss-newton") and unbiased else None
        methods = (candidates(p.scene, integrator) if edges else ("ad",)) or ("ad",)
        method = methods[0] if jacobian == AUTO else _method(jacobian, methods, integrator, p.warnings)
        renderer = bridge.Renderer(p.scene, integrator=integrator, edges=edges, method=method)
        starts = _starts(p, full, coords, (z_lo, z_hi), renderer, seed, run)
        if warm is not None:
            warm.join()
        stages = _Stages(run=run, coords=coords, integrator=integrator, edges=edges, method=method,
                         methods=methods if jacobian == AUTO else (), seed=seed,
                         solver=solver, unbiased=unbiased, max_steps=max_steps, rtol=rtol, atol=atol, config=config, blur=blur,
                         scale=_scale(full, starts[0], coords, max(2, p.spp // 16), seed, run, renderer))
        z, mc_var = _refine_starts(full, starts, stages, p, seed, run, coords, renderer, depths)
        full = _weighted(full, z, coords, p, seed, run, renderer)
        def corner(level, z, spp):  # the no-blur test, where the estimate's blur is one the image can show
            lens = coords.to_lens_np(z)
            ok_blur = _max_blur_px(p.scene, lens, depths) >= 0.5
            return verdict.corner_gap(level, lens, p, spp, seed, run, renderer) if ok_blur else math.nan
        z, ok, msg, spp_used, corner_z, full = _final(full, z, stages, p, run, corner, first_spp(p, stages, mc_var))
        if stages.method != method:  # the precision rounds' Jacobian (:mod:`.choice`)
            renderer = bridge.Renderer(p.scene, integrator=integrator, edges=edges, method=stages.method)
        lens = coords.to_lens_np(z)
        if not all(math.isfinite(x) for x in lens):
            raise FloatingPointError("fit: the solver produced a non-finite estimate")
        final_pair = run.pair_loss(full) if ok else None
        unc = _uncertainty(full, lens, stages, ok, p, spp_used, seed, run, renderer)
        lens, se = unc["lens"], unc["se"]
        _identifiability(p.scene, lens, se, unc["cov"], unc["gram"], depths, p.warnings)
        if not unc["paired"]:
            p.warnings.append("uncertainty: from fresh Jacobians at the estimate (the final stage did not converge)")
        corner = corner_z if ok else math.nan
        status = verdict.status(ok, lens, se, _max_blur_px(p.scene, lens, depths), corner, config, p.warnings)
        precision_met = verdict.precision_met(lens, se, config.precision)
        if status == "converged" and not precision_met and config.precision:
            p.warnings.append(verdict.precision_warning(lens, se, config.precision, spp_used, p.max_spp))
    except Exception as e:
        err = bridge.take_error()
        if err is not None:
            raise err from e
        raise
    finally:
        run.bar.close()
        set_lens(p.scene, focus_dist=f0, defocus_angle=a0)
    result = FitResult(focus_dist=lens[0], defocus_angle=lens[1], focus_dist_stderr=float(se[0]),
                       defocus_angle_stderr=float(se[1]), status=status,
                       message=f"{msg}; rendered with {integrator_note}",
                       warnings=p.warnings, covariance=np.asarray(unc["cov"], dtype=float).tolist(),
                       gains=None if unc["gain"] is None or not p.fit_gain else [float(g) for g in unc["gain"]],
                       blur_z=unc["blur_z"], filter_shape_z=unc["shape_z"], weights=unc["weights"],
                       weights_gap_z=unc["gap_z"],
                       corner_z=None if math.isnan(corner) else float(corner),
                       loss=None if final_pair is None else float(final_pair[0]),
                       precision=config.precision, precision_met=precision_met, spp=int(spp_used),
                       jacobian=stages.method, jacobian_trials=[t.to_dict() for t in stages.trials],
                       stages=stage_stats(run), history=run.history, renders=run.renders,
                       wall_time_s=time.perf_counter() - run.t0)
    return result, unc["blur_step"]


def _method(jacobian, methods, integrator, warnings) -> str:
    """The Jacobian asked for where it applies to the scene, else the one that does, with a warning."""
    if jacobian in methods:
        return jacobian
    warnings.append(f"jacobian: {jacobian!r} does not apply to this scene (integrator {integrator_name(integrator)}: "
                    f"thinlens.integrators, thinlens.render.flow_applies); the fit uses {methods[0]!r}")
    return methods[0]
