"""The film's projection and the lens (:class:`_Camera`), and where each curve may be seen: its visible
parameter range and on-screen length, the weights the estimator samples curves by."""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..sensor import _matrix
from .curves import _Curves

_DEG = math.pi / 180.0
#: How far outside the film (pixels, beyond the circle of confusion and the pixel filter's reach) a curve
#: point still counts as possibly seen.
MARGIN_PIX = 2.0


# Geometry shared by the sampling-weight table (numpy, float64) and the estimator (Dr.Jit,
# Float64): points and vectors are lists of three component arrays, ``xp`` names the array
# library's functions.

class _NP:
    sqrt, sin, cos, where = np.sqrt, np.sin, np.cos, np.where


class _DR:
    sqrt, sin, cos, where = dr.sqrt, dr.sin, dr.cos, dr.select


class _Camera:
    """The film's projection and the lens, as scalars (floats; :meth:`opaque` for Dr.Jit kernels)."""

    def __init__(self, sensor, f, a):
        film = sensor.film()
        self.W, self.H = (int(v) for v in film.crop_size())
        M = _matrix(sensor._camera_to_sample)
        if (np.abs(M[3] - [0, 0, 1, 0]).max() > 1e-6 or np.abs(M[:2, 3]).max() > 1e-9
                or abs(M[0, 1]) + abs(M[1, 0]) > 1e-9):
            raise ValueError("edges: unexpected camera projection")
        # film position in [0,1]^2 = A * P + b, P the normalised image position
        self.A = (float(M[0, 0]), float(M[1, 1]))
        self.b = (float(M[0, 2]), float(M[1, 2]))
        self.f, self.a = float(f), float(a)
        self.t = math.tan(a * _DEG / 2)
        self.dt_da = 0.5 * _DEG * (1 + self.t ** 2)
        self.near = float(sensor.near_clip)
        self.pix = (self.W * self.A[0], self.H * self.A[1])  # d(pixel)/dP
        # the pixel filter (dr_thinlens pixel_filter): an edge point up to its radius outside the
        # image still weighs on the border pixels
        pf = getattr(sensor, "pixel_filter", None)
        self.filter = None if pf is None or pf.is_identity else pf
        self.reach = 0.0 if self.filter is None else float(self.filter.radius)
        self.n_reach = int(math.ceil(self.reach))  # pixels the splat reaches on each side
        self.density = None if self.filter is None else _density_table(self.filter)

    def opaque(self) -> "_Camera":
        """A copy whose lens-dependent scalars are opaque Dr.Jit Float64 values: kernels traced
        with it are compiled once, not once per lens (literals would be baked into the kernel)."""
        c = object.__new__(_Camera)
        c.__dict__.update(self.__dict__)
        op = lambda v: dr.opaque(mi.Float64, v)  # noqa: E731
        c.A, c.b, c.pix = tuple(map(op, self.A)), tuple(map(op, self.b)), tuple(map(op, self.pix))
        c.f, c.t, c.dt_da, c.near = op(self.f), op(self.t), op(self.dt_da), op(self.near)
        # the filter as data, not literals: a filter of another width (the fit's estimated blur) reuses the kernel
        c.reach = op(self.reach)
        c.density = None if self.density is None else mi.Float64(self.density)
        return c

    def project(self, x, u):
        """Pixel position (px, py) of camera-space points x seen from lens points f t u."""
        s = self.t * (1 - self.f / x[2])
        return [(x[i] / x[2] + s * u[i]) * self.pix[i] + self.b[i] * (self.W, self.H)[i] for i in (0, 1)]

    def direction(self, p, o):
        """Direction (camera space, not normalised) of the ray from lens point o through pixel position p.

        The ray passes through the pixel position's point on the focal plane z = f.
        """
        q = [self.f * ((p[i] / (self.W, self.H)[i] - self.b[i]) / self.A[i]) for i in (0, 1)] + [self.f]
        return [q[i] - o[i] for i in range(3)]

    def possibly_visible(self, x, margin_pix=MARGIN_PIX):
        """numpy (n, 3) points that some lens point may see on the film (z > near, within CoC + margin + filter)."""
        margin_pix = margin_pix + self.reach
        z = x[:, 2]
        ok = z > self.near
        zs = np.where(ok, z, 1.0)
        p0 = np.stack(self.project([x[:, 0], x[:, 1], zs], [0.0, 0.0]), axis=1)
        coc = self.t * np.abs(1 - self.f / zs)[:, None] * np.abs(np.array(self.pix)) + margin_pix
        inside = np.all((p0 > -coc) & (p0 < np.array([self.W, self.H]) + coc), axis=1)
        return ok & inside


class _Elements:
    """The curves the estimator samples: per element its kind (``_SPHERE`` ...), index among the curves of
    that kind, parameter range [q0, q1] and sampling weight (on-screen length, pixels), as numpy arrays."""

    def __init__(self, kind, index, q0, q1, weight):
        self.kind, self.index = np.asarray(kind, np.uint32), np.asarray(index, np.uint32)
        self.q0, self.q1, self.weight = (np.asarray(x, np.float64) for x in (q0, q1, weight))

    def __len__(self) -> int:
        return len(self.kind)


def _element_table(cv: _Curves, cam: _Camera, K=256) -> _Elements:
    """Per curve: parameter range (segments clipped to where they can be seen) and sampling weight."""
    rows = []  # (kind, index, q0, q1, weight) of the closed curves
    qs = (np.arange(K) + 0.5) / K
    for i, (c, R) in enumerate(cv.spheres):
        d = np.linalg.norm(c)
        if d <= R * (1 + 1e-6):
            continue
        x, _ = _rim(list(c), R, [0.0, 0.0, 0.0], qs, _NP)
        rows.append((_SPHERE, i, 0.0, 1.0, float(_visible_lengths(np.stack(x, axis=1)[None], cam, closed=True)[0])))
    for i, (c, e1, e2) in enumerate(cv.circles):
        phi = 2 * np.pi * qs[:, None]
        x = c + np.cos(phi) * e1 + np.sin(phi) * e2
        rows.append((_CIRCLE, i, 0.0, 1.0, float(_visible_lengths(x[None], cam, closed=True)[0])))
    for i, C in enumerate(cv.cylinders):
        rows.append((_CYL, i, 0.0, 1.0, _cylinder_weight(C, cam, qs)))
    cols = [np.array(c, dtype=np.float64) for c in zip(*rows)] if rows else [np.zeros(0)] * 5
    segs = np.asarray(cv.segs, dtype=np.float64).reshape(-1, 13)
    seen, q0, q1, w = _segment_ranges(segs[:, 0:3], segs[:, 3:6], cam)
    cols = [np.concatenate(x) for x in zip(cols, (np.full(len(seen), _SEG), seen, q0, q1, w))]
    if len(cols[0]):
        cols[4] = np.maximum(cols[4], 1e-3 * max(cols[4].sum(), 1e-12) / len(cols[4]))
    return _Elements(*cols)


def _segment_ranges(p0, p1, cam: _Camera, margin_pix=MARGIN_PIX):
    """The segments (camera-space endpoints (m, 3)) that may be seen: (their indices, q0, q1, on-screen length).

    [q0, q1] is the hull of the segment's points that :meth:`_Camera.possibly_visible` passes, solved, not
    sampled. The segment is cut at the near plane; the cut part projects from the lens centre to a segment
    P(lam), and along lam the inverse depth w is affine too, so the circle of confusion t |1 - f w| |pix| is
    affine on each side of the focal plane: on each of those two pieces, "P within the film widened by it
    and the margin" is four linear inequalities in lam. The weight is the on-screen length of the solved
    parts (pixels).
    """
    z0, z1 = p0[:, 2], p1[:, 2]
    near = cam.near
    dz = z1 - z0
    with np.errstate(divide="ignore", invalid="ignore"):
        qc = np.clip((near - z0) / dz, 0.0, 1.0)
    qa = np.where(z0 > near, 0.0, np.where(z1 > near, qc, 1.0))  # the part in front of the near plane
    qb = np.where(z1 > near, 1.0, np.where(z0 > near, qc, 0.0))
    front = qb > qa
    a = p0 + qa[:, None] * (p1 - p0)
    b = p0 + qb[:, None] * (p1 - p0)
    za, zb = (np.where(front, np.maximum(x[:, 2], near), 1.0) for x in (a, b))
    Pa, Pb = (np.stack(cam.project([x[:, 0], x[:, 1], z], [0.0, 0.0]), axis=1) for x, z in ((a, za), (b, zb)))
    wa, wb = 1.0 / za, 1.0 / zb
    d = Pb - Pa
    with np.errstate(divide="ignore", invalid="ignore"):
        lam_f = np.clip((1.0 / cam.f - wa) / (wb - wa), 0.0, 1.0)  # where the cut part crosses the focal plane
    lam_f = np.where(np.isfinite(lam_f), lam_f, 0.0)
    pix = np.abs(np.array(cam.pix))
    size = np.array([cam.W, cam.H], dtype=np.float64)
    m = margin_pix + cam.reach
    lo = np.full(len(p0), np.inf)
    hi = np.full(len(p0), -np.inf)
    length = np.zeros(len(p0))
    for s0, s1 in ((np.zeros(len(p0)), lam_f), (lam_f, np.ones(len(p0)))):
        sign = np.sign(1.0 - cam.f * (wa + 0.5 * (s0 + s1) * (wb - wa)))
        # coc(lam) = c0 + c1 lam on this piece, per axis
        c0 = (cam.t * sign * (1.0 - cam.f * wa))[:, None] * pix + m
        c1 = (-cam.t * sign * cam.f * (wb - wa))[:, None] * pix
        l0, l1 = s0.copy(), s1.copy()
        for alpha, beta in ((Pa + c0, d + c1), (size - Pa + c0, c1 - d)):  # alpha + beta lam > 0, both axes
            with np.errstate(divide="ignore", invalid="ignore"):
                root = -alpha / beta
            l0 = np.maximum(l0, np.where(beta > 0, root, np.where((beta == 0) & (alpha <= 0), np.inf, -np.inf)).max(1))
            l1 = np.minimum(l1, np.where(beta < 0, root, np.where((beta == 0) & (alpha <= 0), -np.inf, np.inf)).min(1))
        ok = front & (l1 > l0) & (s1 > s0)
        lo = np.where(ok, np.minimum(lo, l0), lo)
        hi = np.where(ok, np.maximum(hi, l1), hi)
        length += np.where(ok, (l1 - l0) * np.linalg.norm(d, axis=1), 0.0)
    seen = np.flatnonzero(hi > lo)
    lo, hi, za, zb, span = lo[seen], hi[seen], za[seen], zb[seen], (qb - qa)[seen]
    # lam (on screen) -> the parameter along the cut part (z is affine in it)
    mu0, mu1 = (lam * za / ((1 - lam) * zb + lam * za) for lam in (lo, hi))
    pad = 1e-7  # rounding: the range errs on the wide side
    q0 = np.clip(qa[seen] + mu0 * span - pad, 0.0, 1.0)
    q1 = np.clip(qa[seen] + mu1 * span + pad, 0.0, 1.0)
    return seen, q0, q1, length[seen]


def _cylinder_weight(C, cam, qs) -> float:
    """Mean on-screen length of a cylinder's silhouette lines from the lens centre and four
    rim points (from the centre alone they vanish when it lies inside the infinite cylinder)."""
    r = cam.f * cam.t
    lens = [(0.0, 0.0), (r, 0.0), (-r, 0.0), (0.0, r), (0.0, -r)]
    total = 0.0
    for ox, oy in lens:
        x, _, valid = _cyl_silhouette(list(C), [ox, oy, 0.0], qs, _NP)
        if not np.any(valid):
            continue
        pts = np.stack(np.broadcast_arrays(*x), axis=1)  # (K, 3): line 1 then line 2
        half = len(qs) // 2
        total += float(_visible_lengths(np.stack([pts[:half], pts[half:]]), cam, closed=False).sum())
    return total / len(lens)


def _visible_lengths(x, cam, closed):
    """On-screen length (pixels, seen from the lens centre) of the possibly visible parts of m polylines x (m, K, 3)."""
    m, K = x.shape[:2]
    flat = x.reshape(-1, 3)
    vis = cam.possibly_visible(flat).reshape(m, K)
    zsafe = np.where((flat[:, 2] > cam.near)[:, None], flat, np.array([0.0, 0.0, 1.0]))
    p = np.stack(cam.project([zsafe[:, 0], zsafe[:, 1], zsafe[:, 2]], [0.0, 0.0]), axis=1).reshape(m, K, 2)
    if closed:
        seg = np.linalg.norm(np.roll(p, -1, axis=1) - p, axis=2)
        ok = vis & np.roll(vis, -1, axis=1)
    else:
        seg = np.linalg.norm(p[:, 1:] - p[:, :-1], axis=2)
        ok = vis[:, 1:] & vis[:, :-1]
    return np.sum(np.where(ok, seg, 0.0), axis=1)


def _rim(c, R, o, q, xp):
    """Rim (silhouette circle) of spheres (c, R) seen from points o, at parameters q in [0,1).

    Returns x and dx/dq (component lists). Rim: centre c - (R^2/d) w, radius
    R sqrt(1 - R^2/d^2), in the plane normal to w = (c - o)/d.
    """
    v = [c[i] - o[i] for i in range(3)]
    d = xp.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    w = [vi / d for vi in v]
    m = [c[i] - (R * R / d) * w[i] for i in range(3)]
    r2 = (R / d) * (R / d)
    rho = R * xp.sqrt(xp.where(r2 < 1, 1 - r2, 0.0))
    # orthonormal frame (Duff et al.)
    sign = xp.where(w[2] >= 0, 1.0, -1.0)
    aa = -1.0 / (sign + w[2])
    bb = w[0] * w[1] * aa
    e1 = [1 + sign * w[0] * w[0] * aa, sign * bb, -sign * w[0]]
    e2 = [bb, sign + w[1] * w[1] * aa, -w[1]]
    phi = 2 * math.pi * q
    cp, sp = xp.cos(phi), xp.sin(phi)
    x = [m[i] + rho * (cp * e1[i] + sp * e2[i]) for i in range(3)]
    dx = [2 * math.pi * rho * (cp * e2[i] - sp * e1[i]) for i in range(3)]
    return x, dx


def _cyl_silhouette(C, o, q, xp):
    """Silhouette lines of cylinders C (21 columns: c, A by columns, A^-1 row-major) seen from o.

    q in [0, 0.5) walks one line from z = 0 to 1, [0.5, 1) the other. In object space the
    lines touch the unit circle where p.(ol - p) = 0, ol = A^-1 (o - c): p = ol/r^2 +- sqrt(1 -
    1/r^2) ol_perp/r (r = |ol.xy|; none when r <= 1, o inside the infinite cylinder). Like a
    sphere's rim they slide as o moves, along the view ray: the normal velocity is the fixed
    point's. Returns x, dx/dq (component lists) and the valid mask.
    """
    ol = [sum(C[12 + 3 * i + j] * (o[j] - C[j]) for j in range(3)) for i in range(2)]
    r2 = ol[0] * ol[0] + ol[1] * ol[1]
    valid = r2 > 1.0 + 1e-9
    r2s = xp.where(valid, r2, 2.0)
    sgn = xp.where(q < 0.5, 1.0, -1.0)
    z = xp.where(q < 0.5, 2.0 * q, 2.0 * q - 1.0)
    k = sgn * xp.sqrt(1.0 - 1.0 / r2s) / xp.sqrt(r2s)
    pl = [ol[0] / r2s - k * ol[1], ol[1] / r2s + k * ol[0], z]
    x = [C[i] + sum(C[3 + 3 * kk + i] * pl[kk] for kk in range(3)) for i in range(3)]
    dx = [2.0 * C[9 + i] for i in range(3)]
    return x, dx, valid


_SPHERE, _CIRCLE, _SEG, _CYL = 0, 1, 2, 3


#: Entries of the splat's table of the pixel filter's normalised 1D kernel over [-radius, radius]
#: (linear interpolation: within 1e-6 of the kernel for the smooth ones).
DENSITY_TABLE = 4096


def _density_table(pf) -> np.ndarray:
    """The normalised kernel k(x) / ∫k of ``pf`` at DENSITY_TABLE + 1 points evenly over [-radius, radius]."""
    return np.asarray(pf.density(np.linspace(-pf.radius, pf.radius, DENSITY_TABLE + 1)), dtype=np.float64)
