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

focus_dist has a second estimator (box filter): about the sample's own ray's point
at its pixel's depth z (the pivot, which the flow holds fixed), the lens domain O
of rays through it that stay in the pixel has the unit disk's rim moving at rate
1/f and the pixel box at rate g/f, g = z/(z − f); a chord of O gives two rays
through the pivot (:func:`chord_pair`), and

    f ∂I_p/∂f = E[g (1/|O|) Σ_k (L(b_k) − L) b_k·n / p(b_k)] + (1 − g) 2 (Ī_p^rim − Ī_p)

Where blur is large its two rays meet at the scene point the sample sees, where
the border pair's straddle the sharp scene a pixel apart. Per pixel the pair of
lower variance is taken, by a pilot of each (docs/jacobian.md §3).
"""
from __future__ import annotations

import functools
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .camera import pinhole_depths
from .emission import first_hit_emission
from .sensor import _matrix, _scalar

#: Most sample lanes (pixels x spp) traced in one pass; more spp go in several passes of their own seeds.
MAX_LANES = 1 << 22

_DEG = math.pi / 180.0


#: The largest |box rate| of a pivot pair; pixels beyond it (near the focal plane) take the border pair.
PIVOT_MAX_RATE = 2.0

#: A pixel's pair is chosen by two pilot passes of spp / PILOT_SHARE samples each (the cost: 2 / PILOT_SHARE).
PILOT_SHARE = 16
#: The pilot's variances are averaged over PILOT_SMOOTH x PILOT_SMOOTH pixels, and the pivot pair is taken
#: where its variance is under the border pair's by a factor PILOT_MARGIN: a pilot of few samples
#: underestimates a heavy-tailed variance (on a glossy path-traced scene a margin of 1 chose worse than
#: the border pair everywhere; docs/jacobian.md §3).
PILOT_SMOOTH = 5
PILOT_MARGIN = 2.0

#: The pairs flow_jacobian can take for focus_dist's film motion.
PAIRS = ("chosen", "border", "pivot")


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


def _radiance(scene, sensor, integrator, sampler, position, lens_u, time, wav_sample, spp, subtract=False):
    """The sample's radiance, and what the derivative terms take of it: the same, or with ``subtract`` the
    radiance less the area emission its camera ray hits first (:func:`.emission.first_hit_emission`)."""
    wav, wav_weight = sensor.sample_wavelengths(dr.zeros(mi.SurfaceInteraction3f), wav_sample, True)
    ray = sensor.lens_ray(position, lens_u, time, wav)
    ray.scale_differential(dr.rsqrt(float(spp)))
    if isinstance(integrator, mi.ad.integrators.common.ADIntegrator):  # prb & co.: their primal mode
        spec = integrator.sample(mode=dr.ADMode.Primal, scene=scene, sampler=sampler, ray=ray, depth=mi.UInt32(0),
                                 δL=None, δaovs=None, state_in=None, active=mi.Bool(True))[0]
    else:
        spec, _, _ = integrator.sample(scene, sampler, ray, sensor.get_medium(), True)
    L = spec * wav_weight
    return L, ((spec - first_hit_emission(scene, ray)) * wav_weight if subtract else L)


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


# ----------------------------------------------------------------------------------------------------
# the pivot pair: the lens domain O of the rays through a sample's pivot that stay in its pixel, its chords
# ----------------------------------------------------------------------------------------------------

def _disk_strip(c, ya, yb):
    """∫_ya^yb min(c, sqrt(1 − y²)) dy over the unit disk's chords, ya <= yb in [−1, 1]."""
    def F(y):  # ∫_0^y sqrt(1 − v²) dv
        return 0.5 * (y * dr.safe_sqrt(1.0 - y * y) + dr.safe_asin(y))
    ys = dr.select(c > 0, dr.safe_sqrt(1.0 - c * c), 1.0)  # for |y| <= ys, sqrt(1 − y²) >= c
    lo, hi = dr.clip(-ys, ya, yb), dr.clip(ys, ya, yb)
    return F(yb) - F(ya) - (F(hi) - F(lo)) + c * (hi - lo)


def _extent(lo, hi, other_lo, other_hi):
    """The extent along one axis of O = unit disk ∩ box, the box [lo, hi] x [other_lo, other_hi]."""
    near = dr.clip(0.0, other_lo, other_hi)
    h = dr.safe_sqrt(1.0 - near * near)
    return dr.maximum(lo, -h), dr.minimum(hi, h)


def lens_domain(x0, x1, y0, y1):
    """O = unit disk ∩ [x0, x1] x [y0, y1] (non-empty): its x- and y-extents and its area."""
    xa, xb = _extent(x0, x1, y0, y1)
    ya, yb = _extent(y0, y1, x0, x1)
    return (xa, xb), (ya, yb), _disk_strip(x1, ya, yb) + _disk_strip(-x0, ya, yb)


def _chord_ends(lo, hi, w):
    """The two ends of O's chord along an axis (the box's range [lo, hi] on it) at coordinate ``w`` across:
    per end, (its coordinate along, b·n, n along, n across) with n O's outward normal there."""
    s = dr.safe_sqrt(1.0 - w * w)
    ends = []
    for x, on_box, sign, box_bn in ((dr.maximum(lo, -s), lo > -s, -1.0, -lo), (dr.minimum(hi, s), hi < s, 1.0, hi)):
        ends.append((x, dr.select(on_box, box_bn, 1.0), dr.select(on_box, sign, x), dr.select(on_box, 0.0, w)))
    return ends


def chord_pair(x0, x1, y0, y1, across_x, xi):
    """Two boundary points of O = unit disk ∩ box for the boundary integral ∮_∂O h(b) b·n dl ≈ Σ h(b_k) b·n / p(b_k).

    A chord of O along x (``across_x``) or y, at a uniform coordinate ``xi`` across; p(b) is the density with
    which either family's chords end at b (balance heuristic of the two, each chosen with probability 1/2):
    p = (|n_x| / W_y + |n_y| / W_x) / 2, W the extents. Returns ([(point, b·n, 1 / p)] x 2, area of O).
    """
    (xa, xb), (ya, yb), area = lens_domain(x0, x1, y0, y1)
    lo, hi = dr.select(across_x, x0, y0), dr.select(across_x, x1, y1)
    w_along, (ca, cb) = dr.select(across_x, xb - xa, yb - ya), (dr.select(across_x, ya, xa), dr.select(across_x, yb, xb))
    w = dr.fma(xi, cb - ca, ca)
    out = []
    for x, bn, n_along, n_across in _chord_ends(lo, hi, w):
        p = 0.5 * (dr.abs(n_along) / dr.maximum(cb - ca, 1e-30) + dr.abs(n_across) / dr.maximum(w_along, 1e-30))
        point = mi.Point2f(dr.select(across_x, x, w), dr.select(across_x, w, x))
        out.append((point, bn, dr.rcp(p)))
    return out, area


def _border_pair(sensor, pix, xi, ub, across_x, grad, S):
    """The pixel-border pair of each sample (any pixel filter): its two film positions (pixels) and the weight
    (S u) along the pair's axis, twice (each axis has half the samples), times the gradient's sign and mass."""
    a, g, off, w = _border_offsets(sensor, grad, xi)
    centre = pix + 0.5
    lo = centre + mi.Vector2f(dr.select(across_x, -a, off), dr.select(across_x, off, -a))
    hi = centre + mi.Vector2f(dr.select(across_x, a, off), dr.select(across_x, off, a))
    su = 2.0 * g * dr.select(across_x, S[0] * ub.x, S[1] * ub.y)
    return lo, hi, (su if w is None else su * w)


def _pivot_pair(pos, u, pix, st, g, across_x, xi):
    """The chord pair of each sample about its pivot (box filter): two (film position in pixels, lens point,
    b·n / p(b)) whose rays pass through the sample's ray's point at the pivot depth, and g / |O|.

    O: the lens points b whose ray through that point stays in the pixel, at film position
    p + (S t / g)(b − u): the unit disk ∩ the pixel box mapped about u, u + g (box − p) / (S t).
    With the lens, the disk scales at rate 1 and the box at rate g (:func:`chord_pair`).
    """
    scale = g / st
    lo, hi = -pos * scale, (1.0 - pos) * scale
    box_lo, box_hi = u + dr.minimum(lo, hi), u + dr.maximum(lo, hi)
    ends, area = chord_pair(box_lo.x, box_hi.x, box_lo.y, box_hi.y, across_x, xi)
    return [(pix + pos + (b - u) / scale, b, bn * inv_p) for b, bn, inv_p in ends], g / area


def _film_motion_pair(sensor, seed, lane, idx, spp, pix, pos, u, S, t, grad, pivot):
    """Per sample, focus_dist's pair: two (film position in pixels, lens point, weight), the two samplers
    that trace them, their time and wavelength sample, the lanes that take the pivot pair and there g.

    The pivot pair (where ``pivot``, per pixel, is finite) takes the sample's random numbers, so its
    L(b) − L are common-path differences; the border pair numbers of its own (drawn with the sample's,
    they would correlate with the rim term)."""
    border_seed = mi.sample_tea_32(seed, mi.UInt32(0x5bd1e995))[0]
    g = mi.Float(math.inf) if pivot is None else dr.gather(mi.Float, pivot, idx)
    use = dr.isfinite(g)
    sc, sd = _samplers(sensor, dr.select(use, seed, border_seed), dr.width(lane), spp, 2)
    xi, aperture_b, time_b, wav_b = _camera_numbers(sensor, (sc, sd))  # on pivot lanes: the sample's own
    ub = sensor._disk(aperture_b)
    first = mi.sample_tea_32(idx, border_seed)[0]
    across_x = ((lane - idx * spp + first) & 1) == 0
    lo, hi, su = _border_pair(sensor, pix, xi, ub, across_x, grad, S)
    pair = [(lo, ub, -su * t), (hi, ub, su * t)]
    if pivot is not None:
        chord_xi = mi.PCG32(dr.width(lane), mi.UInt64(border_seed), mi.UInt64(lane)).next_float32()
        g = dr.select(use, g, 1.0)
        ends, g_area = _pivot_pair(pos, u, pix, mi.Vector2f(S[0] * t, S[1] * t), g, across_x, chord_xi)
        pair = [(dr.select(use, pb, p), dr.select(use, b, ub0), dr.select(use, w * g_area, wb))
                for (pb, b, w), (p, ub0, wb) in zip(ends, pair)]
    return pair, (sc, sd), (time_b, wav_b), use, g


def _pass(scene, sensor, integrator, W, H, spp, seed, S, t, grad, pivot, subtract):
    """One pass of ``spp`` samples per pixel: per-pixel sums of L, L^rim − L and f ∂L/∂f's samples, and of
    the latter's square (channels summed). With ``subtract`` the two derivative terms take each path's
    radiance less the area emission its camera ray hits first (:func:`_radiance`); L is the sample's own.

    f ∂L/∂f: where ``pivot`` (per pixel, or None) is finite, (1 − g) 2 (L^rim − L) plus the pivot
    pair's g (1 / |O|) Σ_k (L(b_k) − L) b_k·n / p(b_k) (:func:`_pivot_pair`); elsewhere 2 (L^rim − L)
    plus the border pair's t (L(hi) − L(lo)) (S u). Alternate samples of a pixel take their pair
    along x and along y, from a random first one.
    """
    n = W * H * spp
    lane = dr.arange(mi.UInt32, n)
    idx = lane // spp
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
    L, L_d = _radiance(scene, sensor, integrator, sa, position, u, time, wav, spp, subtract)
    L_rim = _radiance(scene, sensor, integrator, sb, position, u_rim, time, wav, spp, subtract)[1]
    if weight is not None:
        L, L_d, L_rim = L * weight, L_d * weight, L_rim * weight

    pair, samplers, (time_b, wav_b), use, g = _film_motion_pair(sensor, seed, lane, idx, spp, pix, pos, u, S, t,
                                                                 grad, pivot)
    f_term = 2.0 * (L_rim - L_d) * dr.select(use, 1.0 - g, 1.0)
    for sampler, (p, b, w) in zip(samplers, pair):
        L_b = _radiance(scene, sensor, integrator, sampler, p * res, b, time_b, wav_b, spp, subtract)[1]
        f_term += dr.select(use, L_b - L_d, L_b) * w  # the border pair's weights are ±: its L's cancel

    f_sq = dr.sum(dr.square(f_term))
    lanes = (L, L_rim - L_d, f_term)
    dr.eval(lanes, f_sq)  # one kernel: the four paths of every sample
    out = tuple(_pixel_sum(x, spp) for x in lanes)
    out_sq = dr.block_reduce(dr.ReduceOp.Add, f_sq, spp)
    dr.eval(out, out_sq)
    return out + (out_sq,)


def pivot_rates(scene, sensor, max_rate=PIVOT_MAX_RATE):
    """Per pixel, the pivot pair's box rate g = z / (z − f) (:func:`_pass`), z the depth (camera z) of the
    pinhole ray through the pixel's centre (infinite on a miss: g = 1), or inf where |g| > ``max_rate``:
    those pixels, near the focal plane, take the border pair. Deterministic: any rates keep the
    estimator unbiased; they set its variance (docs/jacobian.md §3)."""
    W, H = (int(v) for v in sensor.film().crop_size())
    y, x = np.divmod(np.arange(W * H), W)
    z = pinhole_depths(scene, np.stack([(x + 0.5) / W, (y + 0.5) / H], axis=1), sensor)
    f = float(_scalar(sensor.focus_dist))
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(np.isfinite(z), z / (z - f), 1.0)
    return mi.Float(np.where(np.abs(g) <= max_rate, g, np.inf).astype(np.float32))


def _sums(run, spp, seed, pivot, n_pixels):
    """``spp`` samples per pixel in passes of at most MAX_LANES lanes (one pass: the seed itself, so the image
    is render()'s; several: seeds drawn from it): per pixel, the sums of L, L^rim − L and the f-term
    (3, 3, pixels), and of the f-term's square."""
    per_pass = max(1, min(spp, MAX_LANES // n_pixels))
    passes = [per_pass] * (spp // per_pass) + ([spp % per_pass] if spp % per_pass else [])
    sums, sq = np.zeros((3, 3, n_pixels)), np.zeros(n_pixels)
    for k, n_spp in enumerate(passes):
        pass_seed = int(seed) & 0xFFFFFFFF if len(passes) == 1 else int(mi.sample_tea_32(int(seed), k)[0])
        out = run(n_spp, pass_seed, pivot)
        sums += np.array([[np.array(c, dtype=np.float64) for c in x] for x in out[:3]])
        sq += np.array(out[3], dtype=np.float64)
    return sums, sq


def _smooth(v, k=PILOT_SMOOTH):
    """k x k box mean, edges replicated."""
    p = np.pad(v, k // 2, mode="edge")
    H, W = v.shape
    return sum(p[i:i + H, j:j + W] for i in range(k) for j in range(k)) / (k * k)


def _pilot_choice(run, pivot, spp, seed, W, H):
    """The pivot rates ``pivot`` kept where a pilot says the pivot pair is the quieter one, inf elsewhere.

    Two pilot passes of spp / PILOT_SHARE samples (seeds of their own, so the choice is independent of the
    samples it is applied to and the estimator stays unbiased): per pixel, one f-term's variance with either
    pair (channels summed), smoothed over PILOT_SMOOTH^2 pixels; the pivot pair where its variance is under
    the border pair's by PILOT_MARGIN. Below 2 pilot samples, or with no pixel that could take the pivot
    pair (``pivot`` None or all inf), the border pair everywhere (None)."""
    n = spp // PILOT_SHARE
    g = None if pivot is None else np.array(pivot, dtype=np.float32)
    if n < 2 or g is None or not np.isfinite(g).any():
        return None
    base = int(mi.sample_tea_32(seed & 0xFFFFFFFF, 0x9E3779B9)[0])
    var = []
    for pass_seed, rates in ((base, pivot), (base ^ 0x5851F42D, None)):
        sums, sq = _sums(run, n, pass_seed, rates, W * H)
        var.append(_smooth(((sq - (sums[2] ** 2).sum(0) / n) / (n - 1)).reshape(H, W)))
    return mi.Float(np.where((PILOT_MARGIN * var[0] < var[1]).ravel(), g, np.inf).astype(np.float32))


def _runner(scene, sensor, integrator, subtract=False):
    """The pass of this sensor's lens and film, run(n_spp, seed, rates) -> :func:`_pass`'s sums, and
    (W, H, f, t, grad): the film size, focus_dist, tan(angle / 2) and the pixel filter's gradient table
    (None for the box)."""
    pf = sensor.pixel_filter
    grad = None
    if not pf.is_identity:
        a_tab, sign_tab, mass = gradient_table(pf)
        grad = (mi.Float(a_tab.astype(np.float32)), mi.Float(sign_tab.astype(np.float32)),
                dr.opaque(mi.Float, mass))
    W, H = (int(v) for v in sensor.film().crop_size())
    f, angle = _scalar(sensor.focus_dist), _scalar(sensor.defocus_angle)
    t = math.tan(angle * _DEG / 2)
    S = _pixel_scale(sensor)

    def run(n_spp, pass_seed, rates):
        return _pass(scene, sensor, integrator, W, H, n_spp, dr.opaque(mi.UInt32, pass_seed), S,
                     dr.opaque(mi.Float, t), grad, rates, subtract)
    return run, (W, H, f, t, grad)


def _candidates(scene, sensor, t, grad):
    """:func:`pivot_rates`, or None where no pixel can take the pivot pair (a pixel filter, or the pinhole)."""
    return pivot_rates(scene, sensor) if grad is None and t > 0 else None


def pair_choice(scene, sensor, integrator, spp: int, seed: int = 0, subtract_emission: bool = False):
    """Per pixel, the pivot rate g where ``flow_jacobian(pairs="chosen")`` at ``spp`` and ``seed`` takes the
    pivot pair and inf where it takes the border pair (a Float of W x H), or None: the border pair everywhere."""
    run, (W, H, _, t, grad) = _runner(scene, sensor, integrator, subtract_emission)
    with dr.suspend_grad():
        return _pilot_choice(run, _candidates(scene, sensor, t, grad), spp, int(seed), W, H)


def flow_jacobian(scene, sensor, integrator, spp: int, seed: int = 0, pairs: str = "chosen",
                  subtract_emission: bool = False):
    """Image (H, W, 3) and ∂image/∂(focus_dist, defocus_angle per degree) (H, W, 3, 2), float32.

    ``sensor``: the scene's dr_thinlens with the lens set (a box film; its ``pixel_filter`` any);
    ``integrator``: any of Mitsuba's ray-sampling integrators (its primal only: no AD through it).
    Costs four primal paths per sample: the sample, its rim twin and a pair for
    focus_dist's film motion. ``pairs``: that pair, per pixel: "border" (the pixel
    border pair), "pivot" (the pivot pair where |g| <= PIVOT_MAX_RATE, with a box
    pixel filter) or "chosen" (default: whichever of the two a pilot finds
    quieter there, :func:`pair_choice`, at 2 / PILOT_SHARE of the cost; docs/jacobian.md §3).
    ``subtract_emission``: the Jacobian of the image less the area emission camera rays hit first, I_rest
    (the image itself is the whole one; :mod:`thinlens.emission` adds the rest of the derivative).
    """
    if pairs not in PAIRS:
        raise ValueError(f"pairs: expected one of {', '.join(PAIRS)}, got {pairs!r}")
    run, (W, H, f, t, grad) = _runner(scene, sensor, integrator, subtract_emission)
    with dr.suspend_grad():
        pivot = None if pairs == "border" else _candidates(scene, sensor, t, grad)
        if pairs == "chosen":
            pivot = _pilot_choice(run, pivot, spp, int(seed), W, H)
        sums, _ = _sums(run, spp, seed, pivot, W * H)
    mean, rim, f_term = (sums[i].T.reshape(H, W, 3) / spp for i in range(3))
    jac = np.zeros((H, W, 3, 2))
    if t > 0:
        jac[..., 0] = f_term / f
        jac[..., 1] = (2.0 / t) * rim * (0.5 * _DEG * (1 + t * t))
    return mean.astype(np.float32), jac.astype(np.float32)
