"""The lens Jacobian as a flow of the sensor's sample space: primal radiance only, every scene.

A lens change moves no scene point: it only changes which ray a film and lens
sample (s, u) stands for. Each ray of the new lens is a ray of the old one at
other samples, ray(s, u; θ + dθ) = ray(s + V_s dθ, u + V_u dθ; θ), with the
velocity field (derivation: docs/jacobian.md)

    focus_dist:     V_u = u / f,   V_s = S t u / f     (S = d pixel / d normalised image position)
    defocus radius: V_u = u / t,   V_s = 0             (t = tan(defocus_angle / 2), f held)

The pixel value I_p = ∫ k_p(s) ∫_disk L(s, u) du/π ds then has the derivative
∫ k_p ∇L · V, and integrating by parts over the unit disk and the pixel
filter's support leaves radiance values only -- no derivative of L, so no
edge of any kind (silhouettes, shadows, textures, caustics, any shape,
any integrator) needs a term of its own:

    ∂I_p/∂t = (2/t) (Ī_p^rim − Ī_p)
    ∂I_p/∂f = (2/f) (Ī_p^rim − Ī_p) + (t/f) E[(L(right) − L(left)) (S u)_x + (L(below) − L(above)) (S u)_y]

with Ī^rim the pixel rendered with its lens points pushed radially onto the
disk's rim (the same film samples and random numbers) and L(right) − L(left)
the radiance at the pixel's two vertical borders (box filter), at one lens
point and with common random numbers. Pixel borders are where the box filter's
gradient lives; it is what a film position that moves with the lens (V_s)
integrates against. Another pixel filter k (``dr_thinlens`` ``pixel_filter``)
spreads that gradient over its support: the pair is then the points at ±a from
the centre, a drawn from |k'| on (0, radius] (:func:`gradient_table`), and the
other coordinate is drawn from k itself.
"""
from __future__ import annotations

import functools
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .sensor import _matrix, _scalar

#: Most sample lanes (pixels x spp) traced in one pass; more spp go in several passes of their own seeds.
MAX_LANES = 1 << 22

_DEG = math.pi / 180.0


#: Entries of the inverse-CDF table of a filter's gradient |k'| on (0, radius], and the cells it is built on.
GRADIENT_TABLE = 4096
_FINE = 1 << 16


@functools.lru_cache(maxsize=64)
def gradient_table(pf) -> tuple[np.ndarray, np.ndarray, float]:
    """(offsets a, signs, mass) for a pixel filter's gradient: ∫_0^R g(a) h(a) da ≈ mass · E[sign · h(a)].

    g = −k'/∫k on (0, R], the normalised kernel's slope, the jump at R (a box's
    border) included as a point mass; ``a`` = inverse CDF of |g| at
    GRADIENT_TABLE + 1 quantiles, ``signs`` the sign of g there.
    """
    x = np.concatenate([np.linspace(0.0, pf.radius, _FINE + 1), [pf.radius * (1 + 1e-9) + 1e-12]])
    k = np.asarray(pf.density(x[:-1]), dtype=np.float64)
    k = np.concatenate([k, [0.0]])
    m = -(k[1:] - k[:-1])  # the slope's mass over each cell, the border jump in the last
    cdf = np.concatenate([[0.0], np.cumsum(np.abs(m))])
    mass = float(cdf[-1])
    q = np.linspace(0.0, 1.0, GRADIENT_TABLE + 1)
    a = np.interp(q, cdf / mass, x)
    cell = np.clip(np.searchsorted(cdf / mass, q, side="right") - 1, 0, len(m) - 1)
    return a, np.sign(m[cell]), mass


def _pixel_scale(sensor) -> tuple[float, float]:
    """S: pixels per unit of normalised image position (x/z, y/z), along x and y."""
    film = sensor.film()
    W, H = (int(v) for v in film.crop_size())
    M = _matrix(sensor._camera_to_sample)
    return W * float(M[0, 0]), H * float(M[1, 1])


def _samplers(sensor, seed, n, spp, count):
    """``count`` clones of the sensor's sampler, seeded alike: they draw the same random numbers."""
    out = []
    for _ in range(count):
        s = sensor.sampler().clone()
        s.set_sample_count(spp)
        s.set_samples_per_wavefront(spp)
        s.seed(seed, n)
        out.append(s)
    return out


def _camera_numbers(sensor, samplers):
    """The sample's wavelength, 2D film and lens samples and time, drawn alike from every sampler (the
    sampler calls of Mitsuba's SamplingIntegrator.render, in its order)."""
    for k, sm in enumerate(samplers):
        pos = sm.next_2d()
        aperture = sm.next_2d() if sensor.needs_aperture_sample() else mi.Point2f(0.5)
        time = mi.Float(sensor.shutter_open())
        if sensor.shutter_open_time() > 0:
            time += sm.next_1d() * sensor.shutter_open_time()
        wav_sample = sm.next_1d() if mi.is_spectral else mi.Float(0.5)
        if k == 0:
            first = pos, aperture, time, wav_sample
    return first


def _radiance(scene, sensor, integrator, sampler, position, lens_u, time, wav_sample, spp):
    wav, wav_weight = sensor.sample_wavelengths(dr.zeros(mi.SurfaceInteraction3f), wav_sample, True)
    ray = sensor.lens_ray(position, lens_u, time, wav)
    ray.scale_differential(dr.rsqrt(float(spp)))
    if isinstance(integrator, mi.ad.integrators.common.ADIntegrator):  # prb & co.: their primal mode
        spec = integrator.sample(mode=dr.ADMode.Primal, scene=scene, sampler=sampler, ray=ray, depth=mi.UInt32(0),
                                 δL=None, δaovs=None, state_in=None, active=mi.Bool(True))[0]
    else:
        spec, _, _ = integrator.sample(scene, sampler, ray, sensor.get_medium(), True)
    return spec * wav_weight


def _pixel_sum(x, spp):
    return [dr.block_reduce(dr.ReduceOp.Add, x[c], spp) for c in range(3)]


def _border_offsets(sensor, grad, xi):
    """Per sample: the pair's offset a from the pixel centre across its axis, the gradient's signed mass g,
    the offset along the other axis (drawn from the filter) and its sign weight (None for kernels >= 0)."""
    if grad is None:  # the box: the pixel's borders, a uniform point along them
        return mi.Float(0.5), mi.Float(1.0), xi.y - 0.5, None
    a_tab, sign_tab, mass = grad
    t = xi.x * GRADIENT_TABLE
    i = mi.UInt32(dr.clip(dr.floor(t), 0, GRADIENT_TABLE - 1))
    lo, hi = dr.gather(mi.Float, a_tab, i), dr.gather(mi.Float, a_tab, i + 1)
    a = dr.fma(t - mi.Float(i), hi - lo, lo)
    g = dr.gather(mi.Float, sign_tab, i) * mass
    off, w = sensor._filter_offset(xi.y)
    return a, g, off, w


def _pass(scene, sensor, integrator, W, H, spp, seed, S, grad):
    """One pass of ``spp`` samples per pixel: per-pixel sums of L, L^rim − L, and the border term."""
    n = W * H * spp
    idx = dr.arange(mi.UInt32, n) // spp
    py = idx // W
    px = idx - py * W
    pix = mi.Vector2f(mi.Float(px), mi.Float(py))
    res = mi.ScalarVector2f(1.0 / W, 1.0 / H)

    # main and rim: the same film sample, the lens point and its radial projection onto the rim
    sa, sb = _samplers(sensor, seed, n, spp, 2)
    pos, aperture, time, wav = _camera_numbers(sensor, (sa, sb))
    u = sensor._disk(aperture)
    u_rim = u * dr.rsqrt(dr.maximum(dr.squared_norm(u), 1e-30))
    position, weight = sensor.filter_position((pix + pos) * res)
    L = _radiance(scene, sensor, integrator, sa, position, u, time, wav, spp)
    L_rim = _radiance(scene, sensor, integrator, sb, position, u_rim, time, wav, spp)
    if weight is not None:
        L, L_rim = L * weight, L_rim * weight

    # pixel borders: alternate samples of a pixel take a pair across x (left, right) and across y (above,
    # below), from a random first one: each axis has probability 1/2 per sample (any spp), half of an even spp
    border_seed = mi.sample_tea_32(seed, mi.UInt32(0x5bd1e995))[0]
    sc, sd = _samplers(sensor, border_seed, n, spp, 2)
    xi, aperture_b, time_b, wav_b = _camera_numbers(sensor, (sc, sd))
    ub = sensor._disk(aperture_b)
    first = mi.sample_tea_32(idx, border_seed)[0]
    across_x = ((dr.arange(mi.UInt32, n) - idx * spp + first) & 1) == 0
    a, g, off, w = _border_offsets(sensor, grad, xi)
    centre = pix + 0.5
    lo = centre + mi.Vector2f(dr.select(across_x, -a, off), dr.select(across_x, off, -a))
    hi = centre + mi.Vector2f(dr.select(across_x, a, off), dr.select(across_x, off, a))
    L_lo = _radiance(scene, sensor, integrator, sc, lo * res, ub, time_b, wav_b, spp)
    L_hi = _radiance(scene, sensor, integrator, sd, hi * res, ub, time_b, wav_b, spp)
    # (S u) along the pair's axis, twice: each axis has half the samples; g: the gradient's sign and mass
    su = 2.0 * g * dr.select(across_x, S[0] * ub.x, S[1] * ub.y)
    if w is not None:
        su = su * w
    border = (L_hi - L_lo) * su

    lanes = (L, L_rim - L, border)
    dr.eval(lanes)  # one kernel: the four paths of every sample
    out = tuple(_pixel_sum(x, spp) for x in lanes)
    dr.eval(out)
    return out


def flow_jacobian(scene, sensor, integrator, spp: int, seed: int = 0):
    """Image (H, W, 3) and ∂image/∂(focus_dist, defocus_angle per degree) (H, W, 3, 2), float32.

    ``sensor``: the scene's dr_thinlens with the lens set and a box pixel filter;
    ``integrator``: any of Mitsuba's ray-sampling integrators (its primal only: no AD through it).
    Costs four primal paths per sample: the sample, its rim twin and a pixel
    border pair.
    """
    pf = sensor.pixel_filter
    grad = None
    if not pf.is_identity:
        a_tab, sign_tab, mass = gradient_table(pf)
        grad = (mi.Float(a_tab.astype(np.float32)), mi.Float(sign_tab.astype(np.float32)),
                dr.opaque(mi.Float, mass))
    film = sensor.film()
    W, H = (int(v) for v in film.crop_size())
    f, angle = _scalar(sensor.focus_dist), _scalar(sensor.defocus_angle)
    t = math.tan(angle * _DEG / 2)
    S = _pixel_scale(sensor)
    per_pass = max(1, min(spp, MAX_LANES // (W * H)))
    passes = [per_pass] * (spp // per_pass) + ([spp % per_pass] if spp % per_pass else [])
    sums = np.zeros((3, 3, H * W))
    with dr.suspend_grad():
        for k, n_spp in enumerate(passes):
            pass_seed = int(seed) & 0xFFFFFFFF if len(passes) == 1 else int(mi.sample_tea_32(int(seed), k)[0])
            out = _pass(scene, sensor, integrator, W, H, n_spp, dr.opaque(mi.UInt32, pass_seed), S, grad)
            for i in range(3):
                for c in range(3):
                    sums[i, c] += np.array(out[i][c], dtype=np.float64)
    mean, rim, border = (sums[i].T.reshape(H, W, 3) / spp for i in range(3))
    jac = np.zeros((H, W, 3, 2))
    if t > 0:
        jac[..., 0] = (2.0 / f) * rim + (t / f) * border
        jac[..., 1] = (2.0 / t) * rim * (0.5 * _DEG * (1 + t * t))
    return mean.astype(np.float32), jac.astype(np.float32)
