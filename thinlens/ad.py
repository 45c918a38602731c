"""The AD lens Jacobian (``jacobian(method="ad")``): forward-mode tangents through the integrator plus the edge term.

Dr.Jit's forward-mode AD differentiates each camera ray's radiance with its film
and lens samples held fixed (the interior term); :mod:`thinlens.edges` adds the
boundary term of primary visibility. With a box film the interior term is
computed per sample, radiance and both tangents in one kernel; other films go
through the integrator's own ``render``. docs/edges.md has the derivation and
the measurements.
"""
from __future__ import annotations

import warnings

import drjit as dr
import mitsuba as mi
import numpy as np

from . import edges as _edges
from .integrators import FiniteTangents, finite_tangent


def _numpy(img) -> np.ndarray:
    return np.array(img, dtype=np.float32, copy=True)


def forward_tangents(integrator, scene, sensor, variables, *, seed, spp, finite=False):
    """Render with ``integrator`` and push a unit tangent of each AD variable forward.

    Returns (image, [d image / d variable, ...]) as float32 numpy arrays. The
    integrator itself is called, not ``mi.render``: mi.render wraps it in a
    custom op that only differentiates SceneParameters passed to it, while here
    the variables (e.g. a sensor's own attached parameters) must stay on the
    AD graph. One kernel per tangent, each recomputing the primal. ``finite``:
    a sample whose derivative is not finite counts as 0 (:class:`.integrators.FiniteTangents`).
    """
    traced = FiniteTangents(integrator) if finite else integrator
    img, grads = _push_tangents(
        lambda: traced.render(scene, sensor, seed=int(seed), spp=int(spp or 0), develop=True, evaluate=False),
        variables, integrator)
    return _numpy(img), [_numpy(g) for g in grads]


def _push_tangents(trace, variables, integrator):
    """The primal and the tangent of each AD variable, evaluated: ``trace()`` builds the AD graph of the output.

    Dr.Jit 1.5 crashes (segfault in the AD traversal, CustomOp::forward) when a second
    forward traversal goes through the graph of a symbolic loop (Mitsuba's ``path``,
    ``volpath``, ...) after a first traversal from another variable. With ``direct`` (no loop)
    every tangent goes through one trace and the lot is one kernel; any other integrator is
    traced once per variable (``trace`` seeds alike each time: the same samples).
    """
    together = integrator.class_name() == "DirectIntegrator"
    out, grads = None, []
    for v in variables:
        if out is None or not together:
            out = trace()
        dr.forward_from(v, flags=dr.ADFlag.ClearVertices)
        grads.append(dr.grad(out))
        dr.clear_grad(out)
        if not together:
            out = dr.detach(out)
            dr.eval(out, grads[-1])
    out = dr.detach(out)
    dr.eval(out, grads)
    return out, grads


def ad_jacobian(scene, s, integ, n_spp, seed, edges=True, edge_spp=None):
    """Image (H, W, C) and lens Jacobian (H, W, C, 2) of ``method="ad"``: the interior term of ``integ`` (what
    :func:`.integrators.ad_trace` gives) at ``n_spp`` samples a pixel, and with ``edges`` the boundary term
    (``edge_spp`` edge samples a pixel, None: :func:`.edges.budgeted_boundary_jacobian`'s). ``s``: the scene's
    dr_thinlens, its lens set."""
    p = mi.traverse(s)
    f, a = p["focus_dist"], p["defocus_angle"]
    dr.enable_grad(f, a)
    p.update()
    film = s.film()
    rf = film.rfilter()
    # Fast path: with a box pixel filter each sample lands in its own pixel, so the image
    # is a per-pixel mean of the integrator's samples; radiance and both tangents are then
    # computed in one kernel (integ.render splats into the film, and the AD traversal of
    # that scatter/gather costs one kernel per tangent, each recomputing the primal).
    # Same sampler calls in the same order as Mitsuba's SamplingIntegrator.render, so the
    # image equals render()'s for the seed up to float summation order.
    fast = (rf.class_name() == "BoxFilter" and rf.radius() <= 0.5 + 1e-6 and not mi.is_spectral
            and film.base_channels_count() == 3 and dr.all(film.crop_size() == film.size())
            and not isinstance(integ, mi.ad.integrators.common.ADIntegrator) and s.get_medium() is None)
    try:
        if fast:
            W, H = (int(v) for v in film.crop_size())
            sampler = s.sampler()
            sampler.set_sample_count(n_spp)
            sampler.set_samples_per_wavefront(n_spp)
            n = W * H * n_spp

            def trace():
                """The radiance of every sample, on the AD graph (the sampler seeded alike each time)."""
                sampler.seed(dr.opaque(mi.UInt32, int(seed) & 0xFFFFFFFF), n)  # opaque: one kernel for every seed
                idx = dr.arange(mi.UInt32, n) // n_spp
                py = idx // W
                px = idx - py * W
                pos = mi.Vector2f(mi.Float(px), mi.Float(py)) + sampler.next_2d()
                adjusted = pos * mi.ScalarVector2f(1.0 / W, 1.0 / H)
                aperture = sampler.next_2d() if s.needs_aperture_sample() else mi.Point2f(0.5)
                t_shutter = mi.Float(s.shutter_open())
                if s.shutter_open_time() > 0:
                    t_shutter += sampler.next_1d() * s.shutter_open_time()
                ray, ray_weight = s.sample_ray_differential(t_shutter, mi.Float(0.0), adjusted, aperture)
                ray.scale_differential(dr.rsqrt(float(n_spp)))
                spec, _, _ = integ.sample(scene, sampler, ray, None, True)
                return finite_tangent(spec) * ray_weight

            radiance, grads = _push_tangents(trace, (f, a), integ)  # direct: one kernel for all three

            def pixel_mean(x):
                return np.stack([np.array(dr.block_reduce(dr.ReduceOp.Add, x[c], n_spp), dtype=np.float32)
                                 for c in range(3)], axis=-1).reshape(H, W, 3) / np.float32(n_spp)
            out = pixel_mean(radiance)
            jac = np.stack([pixel_mean(g) for g in grads], axis=-1)
            # the interior term's noise sizes the edge term where its budget is not given
            interior_var = _pixel_variance(grads, jac, n_spp, W, H) if edges and edge_spp is None else None
            del radiance, grads, sampler  # free the per-sample arrays before the edge term
        else:
            out, grads = forward_tangents(integ, scene, s, (f, a), seed=seed, spp=n_spp, finite=True)
            jac = np.stack(grads, axis=-1)
            interior_var = None
    finally:
        dr.disable_grad(f, a)
        p.update()
    if edges:
        if not s.pixel_filter.is_identity:
            # the kind, not the spec, in the message: Python shows a warning once per message, and the fit's
            # estimated filter (target_filter="estimate") takes a new width at every refit
            warnings.warn(f"jacobian: the edge term with a {s.pixel_filter.kind} pixel_filter weights edge points "
                          "by the filter's kernel (thinlens.edges.estimator._splat); unlike the box's, it is not yet "
                          "validated against finite differences (one of 4 pixel-level projections was 3.3 se "
                          "off on spheres.xml)", stacklevel=3)
        if edge_spp is None:
            jac = jac + _edges.budgeted_boundary_jacobian(scene, s, integ, n_spp, int(seed), jac, interior_var)
        else:
            jac = jac + _edges.boundary_jacobian(scene, s, spp=edge_spp, seed=int(seed), integrator=integ)
    return out, jac


def _pixel_variance(grads, jac, n_spp, W, H):
    """(H, W, 2) variance of each pixel's mean of the channel-summed tangents, from their samples' squares."""
    sq = np.stack([np.array(dr.block_reduce(dr.ReduceOp.Add, dr.square(g[0] + g[1] + g[2]), n_spp), dtype=np.float64)
                   for g in grads], axis=-1).reshape(H, W, 2)
    m = jac.sum(axis=2, dtype=np.float64)
    return np.maximum(sq / n_spp - m * m, 0.0) / max(n_spp - 1, 1)
