"""The boundary term's estimator: curve and lens samples, the radiance either side, the splat; one Dr.Jit kernel."""
from __future__ import annotations

import math
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np

from ..aperture import polar
from ..camera import sensor_of, set_lens
from ..sensor import _matrix
from .curves import EdgeFallbackWarning, _Curves, _scene_curves
from .table import _CIRCLE, _CYL, _DR, _SEG, _SPHERE, DENSITY_TABLE, _Camera, _cyl_silhouette, _element_table, _rim

#: Edge samples per pixel that :func:`boundary_jacobian` draws when called on its own.
DEFAULT_EDGE_SPP = 16
#: ``render.jacobian(edges=True)``'s pilot draws ``EDGE_SPP_RATIO * spp`` edge samples per pixel
#: (:func:`edge_spp`; fractions allowed, at least MIN_EDGE_SAMPLES in all), and more where its noise
#: against the interior term's says so (:mod:`.budget`). At 1/16 the edge term's SE measured 0.07-0.12
#: of the interior term's on the projections of spheres.xml and box_wall.xml (docs/edges.md, "Budget"):
#: under 1.5 % of the Jacobian's variance.
EDGE_SPP_RATIO = 1.0 / 16.0
MIN_EDGE_SAMPLES = 1024
#: Offset of the radiance rays either side of an edge, in pixels (each side is extrapolated
#: from eps and 4 eps, see boundary_jacobian). It must be below the projected width of the
#: thinnest face next to a silhouette, or a crease next to it sees sky on one side (a bias,
#: measured on a 24x12 flat-shaded UV sphere: -0.149 at 1e-2, -0.078 at 1e-3, -0.062 at 1e-4
#: on one projection whose silhouette-only value is -0.031); and well above float32
#: resolution at a rim (at 1e-3 px, z = 10: 3e-5 units, ~30 ulp).
EPS_PIX = 1e-3



def _aligned(x: np.ndarray, dtype):
    """A Dr.Jit array of ``dtype`` from a 1-D numpy array, via a 64-byte aligned copy.

    Dr.Jit compiles a load from an unaligned array differently from an aligned
    one: numpy's own alignment (which varies between allocations) would make a
    new kernel (a cache miss, ~0.5 s) whenever it changes.
    """
    np_dtype = np.uint32 if dtype is mi.UInt32 else np.float64
    buf = np.empty(x.size + 16, np_dtype)
    off = (-buf.ctypes.data % 64) // buf.itemsize
    out = buf[off: off + x.size]
    out[:] = x
    return dtype(out)


class _Tables:
    """The curves and their sampling table as Dr.Jit arrays, for gathers in the estimator's kernel.

    Tables are padded (at least two rows; the CDF to a power of two, so that the
    binary search's length, baked into the kernel, changes only when the
    number of visible curves crosses one).
    """

    def __init__(self, cv: _Curves, elems):
        def cols(rows, width):
            a = np.zeros((max(len(rows), 2), width))
            if rows:
                a[:len(rows)] = np.asarray(rows, dtype=np.float64).reshape(len(rows), width)
            return [_aligned(a[:, j], mi.Float64) for j in range(width)]
        w = elems.weight
        cdf = np.concatenate([[0.0], np.cumsum(w)])
        self.total = float(cdf[-1])
        self.size = 1 << int(len(cdf)).bit_length()
        pad = lambda a, v: np.concatenate([a, np.full(self.size - len(a), v, dtype=a.dtype)])  # noqa: E731
        self.cdf = _aligned(pad(cdf, np.inf), mi.Float64)
        self.w = _aligned(pad(w, 1.0), mi.Float64)
        self.q0 = _aligned(pad(elems.q0, 0.0), mi.Float64)
        self.q1 = _aligned(pad(elems.q1, 1.0), mi.Float64)
        self.kind = _aligned(pad(elems.kind, 0), mi.UInt32)
        self.idx = _aligned(pad(elems.index, 0), mi.UInt32)
        self.last = len(elems) - 1
        self.spheres = cols([np.concatenate([c, [R]]) for c, R in cv.spheres], 4) if cv.spheres else None
        self.circles = cols([np.concatenate(c) for c in cv.circles], 9) if cv.circles else None
        self.segs = cols(cv.segs, 13) if cv.segs else None
        self.cylinders = cols(cv.cylinders, 21) if cv.cylinders else None


def _edge_points(tabs: _Tables, cam: _Camera, n: int, sampler, perm_seed):
    """n edge samples (Dr.Jit): lens points o, film points, normals, velocity weights g and a mask.

    A stratified 1D sample along all curves together (in order along them:
    coherent rays), weighted by on-screen length, and a lens point from the
    polar map of a jittered m x m grid cell, cells randomly paired with the
    curve samples (a Kensler permutation).
    """
    F, U = mi.Float64, mi.UInt32
    i = dr.arange(U, n)
    total = dr.opaque(F, tabs.total)
    xi = (F(i) + F(sampler.next_1d())) * (total / n)
    count = dr.binary_search(0, tabs.size, lambda j: dr.gather(F, tabs.cdf, j) <= xi)
    k = dr.minimum(dr.maximum(count, 1) - 1, dr.opaque(U, tabs.last))
    w_k = dr.gather(F, tabs.w, k)
    qloc = dr.clip((xi - dr.gather(F, tabs.cdf, k)) / w_k, 0.0, 1.0)
    prob = w_k / total
    m = int(math.ceil(math.sqrt(n)))
    cell = mi.permute_kensler(i, m * m, perm_seed)
    jit = sampler.next_2d()
    u = polar(mi.Point2f((mi.Float(cell // m) + jit.x) / m, (mi.Float(cell % m) + jit.y) / m))
    u = [F(u.x), F(u.y)]
    o = [cam.f * cam.t * u[0], cam.f * cam.t * u[1], F(0.0)]

    kind, idx = dr.gather(U, tabs.kind, k), dr.gather(U, tabs.idx, k)
    x, dx = [F(0.0)] * 3, [F(0.0)] * 3
    active = mi.Bool(True)

    def take(sel, xs, dxs):
        return [dr.select(sel, a, b) for a, b in zip(xs, x)], [dr.select(sel, a, b) for a, b in zip(dxs, dx)]
    if tabs.spheres is not None:
        sel = kind == _SPHERE
        S = [dr.gather(F, col, idx, sel) for col in tabs.spheres]
        x, dx = take(sel, *_rim(S[0:3], S[3], o, qloc, _DR))
        d2 = sum((S[j] - o[j]) * (S[j] - o[j]) for j in range(3))
        active &= ~sel | (d2 > S[3] * S[3])
    if tabs.circles is not None:
        sel = kind == _CIRCLE
        T = [dr.gather(F, col, idx, sel) for col in tabs.circles]
        cp, sp = dr.cos(2 * math.pi * qloc), dr.sin(2 * math.pi * qloc)
        x, dx = take(sel, [T[j] + cp * T[3 + j] + sp * T[6 + j] for j in range(3)],
                     [2 * math.pi * (cp * T[6 + j] - sp * T[3 + j]) for j in range(3)])
    if tabs.cylinders is not None:
        sel = kind == _CYL
        C = [dr.gather(F, col, idx, sel) for col in tabs.cylinders]
        xc, dxc, valid = _cyl_silhouette(C, o, qloc, _DR)
        x, dx = take(sel, xc, dxc)
        active &= ~sel | valid
    if tabs.segs is not None:
        sel = kind == _SEG
        S = [dr.gather(F, col, idx, sel) for col in tabs.segs]
        a, b = dr.gather(F, tabs.q0, k), dr.gather(F, tabs.q1, k)
        tau = a + (b - a) * qloc
        x, dx = take(sel, [S[j] + tau * (S[3 + j] - S[j]) for j in range(3)],
                     [(b - a) * (S[3 + j] - S[j]) for j in range(3)])
        # a smooth mesh edge is a discontinuity only where it is a silhouette from o
        sa = sum(S[6 + j] * (S[j] - o[j]) for j in range(3))
        sb = sum(S[9 + j] * (S[j] - o[j]) for j in range(3))
        flag = S[12]
        sil = sa * sb < 0
        hidden = (sa > 0) & (sb > 0)  # both faces away from o (flag 2: closed, outward normals)
        active &= ~sel | sil | (flag == 1) | ((flag == 2) & ~hidden)

    active &= x[2] > cam.near
    zs = dr.select(active, x[2], 1.0)
    xs = [dr.select(active, x[0], 0.0), dr.select(active, x[1], 0.0), zs]
    s_pix = cam.project(xs, u)
    # image tangent (pixels per unit q) and film velocities (pixels per unit parameter)
    T = [(dx[j] - (xs[j] - cam.f * cam.t * u[j]) * dx[2] / zs) / zs * cam.pix[j] for j in (0, 1)]
    v_f = [(-cam.t * u[j] / zs) * cam.pix[j] for j in (0, 1)]
    v_a = [(cam.dt_da * (1 - cam.f / zs) * u[j]) * cam.pix[j] for j in (0, 1)]
    tl = dr.sqrt(T[0] * T[0] + T[1] * T[1])
    r = cam.reach
    active &= (tl > 0) & (s_pix[0] >= -r) & (s_pix[0] < cam.W + r) & (s_pix[1] >= -r) & (s_pix[1] < cam.H + r)
    inv = 1.0 / dr.maximum(tl, 1e-30)
    nrm = [-T[1] * inv, T[0] * inv]
    # (v . n) |T| / pdf, pdf = prob of the element (q uniform in [0,1] on it)
    g = [(T[0] * v[1] - T[1] * v[0]) / prob for v in (v_f, v_a)]
    return o, s_pix, nrm, g, active


def _radiance(scene, sensor, integrator, cam, o, p, n, seed, active):
    """Radiance (Color3f) of the camera rays from lens points o (camera space) through pixel positions p.

    The sampler is seeded alike on every call: rays of one sample share their random numbers.
    """
    sampler = mi.load_dict({"type": "independent", "sample_count": 1})
    sampler.seed(seed, n)
    d = cam.direction(p, o)
    wav, _ = sensor.sample_wavelengths(dr.zeros(mi.SurfaceInteraction3f, n), sampler.next_1d(), active)
    ray = sensor._world_ray(mi.Point3f(*[mi.Float(c) for c in o]),
                            dr.normalize(mi.Vector3f(*[mi.Float(c) for c in d])), mi.Float(0.0), wav)
    spec, _, _ = integrator.sample(scene, sampler, mi.RayDifferential3f(ray), None, active)
    return spec


def _filter_weight(cam, x):
    """The pixel filter's normalised 1D kernel at offsets x (px) from :meth:`_Camera.opaque`'s table; 0 outside."""
    t = (x + cam.reach) * (DENSITY_TABLE / (2.0 * cam.reach))
    i = mi.UInt32(dr.clip(dr.floor(t), 0, DENSITY_TABLE - 1))
    lo = dr.gather(mi.Float64, cam.density, i)
    hi = dr.gather(mi.Float64, cam.density, i + 1)
    w = dr.fma(t - mi.Float64(i), hi - lo, lo)
    return dr.select((t >= 0) & (t <= DENSITY_TABLE), w, 0.0)


def _splat(acc, values, p, active, cam, sq=None):
    """Add values[c][j] of edge points at pixel positions p to the pixels whose filter covers them.

    The boundary term weighs an edge point by the pixel's filter at that point,
    k_p(s): the box's indicator -- the pixel under the point -- or, with a
    dr_thinlens ``pixel_filter``, the normalised kernel k(s - c_q) (separable,
    x and y) of every pixel q whose centre c_q is within the filter's radius
    (:func:`_filter_weight`). ``cam``: :meth:`_Camera.opaque`'s copy. ``sq``
    (optional, per parameter j): accumulators of the squares of the channel
    sums, for the estimate's variance.
    """
    def add(w, pix, ok):
        for c, row in enumerate(values):
            for j, v in enumerate(row):
                dr.scatter_reduce(dr.ReduceOp.Add, acc[c][j], v if w is None else v * w, pix, ok)
        if sq is not None:
            for j in range(len(sq)):
                v = sum(row[j] for row in values)
                v = v if w is None else v * w
                dr.scatter_reduce(dr.ReduceOp.Add, sq[j], v * v, pix, ok)
    if cam.filter is None:
        add(None, mi.UInt32(dr.floor(p[1])) * cam.W + mi.UInt32(dr.floor(p[0])), active)
        return
    n = cam.n_reach
    base = [mi.Int32(dr.floor(p[i])) for i in (0, 1)]
    for dy in range(-n, n + 1):
        qy = base[1] + dy
        wy = _filter_weight(cam, p[1] - (mi.Float64(qy) + 0.5))
        for dx in range(-n, n + 1):
            qx = base[0] + dx
            w = _filter_weight(cam, p[0] - (mi.Float64(qx) + 0.5)) * wy
            ok = active & (qx >= 0) & (qx < cam.W) & (qy >= 0) & (qy < cam.H) & (w != 0)
            add(w, mi.UInt32(dr.select(ok, qy * cam.W + qx, 0)), ok)


def edge_spp(spp: int) -> float:
    """Edge samples per pixel of ``render.jacobian(edges=True)``'s pilot (and of the fit's Jacobians) at ``spp``."""
    return EDGE_SPP_RATIO * spp


def edge_samples(spp: float, W: int, H: int) -> int:
    """The edge samples :func:`boundary_jacobian` draws in all for ``spp`` a pixel on a W x H film."""
    return max(MIN_EDGE_SAMPLES, int(math.ceil(spp * W * H)))


def boundary_jacobian(scene, sensor=None, focus_dist=None, defocus_angle=None, spp=DEFAULT_EDGE_SPP,
                      seed=0, integrator=None, max_batch=1 << 20, variance=False):
    """Boundary term of ∂image/∂(focus_dist, defocus_angle): numpy (H, W, C, 2), float32.

    ``scene``: a scene loaded with :func:`thinlens.load_scene`; ``sensor`` its
    dr_thinlens sensor (default: the first); ``focus_dist``/``defocus_angle``
    set the lens first when given. ``spp``: edge samples per pixel, a positive
    number, fractions allowed (the estimator draws ``ceil(spp * W * H)``
    samples, at least MIN_EDGE_SAMPLES, along the scene's discontinuity
    curves); ``seed`` fixes its random numbers. The radiance either side of
    an edge comes from ``integrator`` (default: the scene's). Add the result
    to the interior term of :func:`thinlens.render.jacobian` (which does so
    by default).

    Sampling, the four radiance rays of each sample and the splat to pixels
    run in one Dr.Jit kernel per batch of ``max_batch`` samples; the lens enters it
    as opaque values, so one kernel serves every lens of a film size and budget.

    ``variance=True`` returns ``(jac, var)``: var (H, W, 2) float64, the
    estimated variance of each pixel's channel sum of jac (from the samples'
    squares, as if they were independent: the stratified lens and curve
    samples make it an upper bound).
    """
    if sensor is None:
        sensor = sensor_of(scene)
    if focus_dist is not None or defocus_angle is not None:
        set_lens(scene, focus_dist=focus_dist, defocus_angle=defocus_angle)
    if not (isinstance(spp, (int, float)) and math.isfinite(spp) and spp > 0):
        raise ValueError(f"spp: edge samples per pixel must be a positive number, got {spp!r}")
    f = float(sensor.focus_dist[0])
    a = float(sensor.defocus_angle[0])
    integrator = integrator or scene.integrator()
    cam = _Camera(sensor, f, a)
    C = 3
    out = np.zeros((cam.H * cam.W, C, 2))
    var = np.zeros((cam.H, cam.W, 2))

    def result():
        jac = out.reshape(cam.H, cam.W, C, 2).astype(np.float32)
        return (jac, var) if variance else jac
    if sensor.is_pinhole:  # every lens point is the centre: nothing moves to first order
        return result()
    w2c = np.linalg.inv(_matrix(sensor.to_world))
    cv, skipped = _scene_curves(scene, w2c, f * cam.t)
    if skipped:
        warnings.warn(f"edges: no boundary term for {', '.join(skipped)} (not traced: only sphere, disk, "
                      "cylinder, rectangle and triangle-mesh outlines are); the Jacobian has the "
                      "interior term only for their outlines, biased where they move across pixels",
                      EdgeFallbackWarning, stacklevel=3)
    elems = _element_table(cv, cam)
    if not elems:
        return result()
    tabs = _Tables(cv, elems)
    camo = cam.opaque()
    n_total = edge_samples(spp, cam.W, cam.H)
    eps = EPS_PIX
    with dr.suspend_grad():
        acc = [[dr.zeros(mi.Float64, cam.H * cam.W) for _ in range(2)] for _ in range(C)]
        sq = [dr.zeros(mi.Float64, cam.H * cam.W) for _ in range(2)] if variance else None
        for batch, start in enumerate(range(0, n_total, max_batch)):
            n = min(max_batch, n_total - start)
            seeds = [dr.opaque(mi.UInt32, int(mi.sample_tea_32(int(seed) & 0xFFFFFFFF, 3 * batch + j)[0]))
                     for j in range(3)]
            sampler = mi.load_dict({"type": "independent", "sample_count": 1})
            sampler.seed(seeds[0], n)
            o, p, nrm, g, active = _edge_points(tabs, camo, n, sampler, seeds[1])
            rseed = seeds[2]
            # Each side's limit value at the edge, extrapolated from offsets eps and 4 eps:
            # next to a smooth occluder's rim the image-space radiance varies like sqrt(distance)
            # (the surface is foreshortened to zero width there), so L(eps) = L(0) + c sqrt(eps)
            # + O(eps) and 2 L(eps) - L(4 eps) = L(0) + O(eps). All four rays use the same
            # random numbers (correlated: a low-variance difference).
            def L(offset):
                q = [p[j] + offset * nrm[j] for j in (0, 1)]
                return _radiance(scene, sensor, integrator, camo, o, q, n, rseed, active)
            dL = (2.0 * L(-eps) - L(-4 * eps)) - (2.0 * L(eps) - L(4 * eps))
            _splat(acc, [[mi.Float64(dL[c]) * g[j] / n_total for j in range(2)] for c in range(C)], p, active, camo,
                   sq)
            dr.eval(acc, sq)  # one kernel: samples, the four radiance rays, the splat
        for c in range(C):
            for j in range(2):
                out[:, c, j] = np.array(acc[c][j])
        if variance:  # each sample's term x_i / N: Var(sum) = N Var(x / N) ~ sum (x / N)^2 - sum^2 / N
            for j in range(2):
                var[..., j] = np.maximum(np.array(sq[j]) - out[:, :, j].sum(1) ** 2 / n_total, 0.0).reshape(cam.H, cam.W)
    return result()
