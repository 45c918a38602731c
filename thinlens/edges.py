"""Boundary (occlusion-edge) term of the lens Jacobian: ∂image/∂(focus_dist, defocus_angle).

Dr.Jit's forward-mode AD through the integrator (:func:`thinlens.render.jacobian`
with ``edges=False``) differentiates each camera ray's radiance with its film
sample s and lens sample u held fixed: the *interior* term. Where the radiance
is discontinuous in (s, u) -- at silhouettes, where one surface occludes
another, and at mesh creases -- the discontinuity curve moves across the film
as the lens changes, and the pixel integral gains a *boundary* term
(Reynolds transport theorem):

    ∂I_p/∂θ |_boundary = E_u [ ∮_{C(u)} k_p(s) (L⁻ - L⁺) (v_θ · n) dl ]

with u uniform on the unit disk, C(u) the discontinuity curves on the film
(pixel units) seen from lens point o = focus_dist·tan(angle/2)·u, n a unit
normal of the curve, L⁻/L⁺ the radiance on the side opposite to / along n,
v_θ the curve's velocity on the film and k_p the (box) pixel filter. The
derivation is in ``docs/edges.md``.

In camera space a point x seen from o lands at the normalised image position

    P(x; u) = x.xy / x.z + t (1 - f / x.z) u,     t = tan(angle / 2),

so for a point x fixed in the scene the film velocities are closed-form:

    ∂P/∂f = -t u / x.z,      ∂P/∂angle = (dt/dangle) (1 - f / x.z) u.

For a sharp edge (rectangle/disk border, mesh edge) the curve's points are
fixed in the scene. For a smooth silhouette (a sphere's rim from o) the rim
point slides along the surface as o moves, but that slide is along the image
curve (the tangent plane at a rim point contains the view ray), so the
normal velocity is again that of the fixed point.

Estimator (:func:`boundary_jacobian`): N samples; each draws a lens point u,
and a point on the scene's candidate discontinuity curves -- the rim circle of
each sphere from o, the border of each disk and rectangle, the non-flat,
seam and boundary edges of each triangle mesh (a smooth mesh edge only where
it is a silhouette from o) -- by a stratified 1D sample along all curves
together, weighted by their approximate on-screen length. The point is
projected to the film from o; the scene's integrator gives the radiance of
camera rays from o through the film points at ±ε and ±4ε pixel along the
normal, extrapolated to the edge on each side (2 L(ε) - L(4ε): next to a
smooth rim the radiance varies like √distance); occluded or
non-discontinuous points give L⁻ ≈ L⁺ and contribute nothing;
(L⁻ - L⁺)(v·n)/pdf is splatted to the pixel under the point.

Not handled (documented limits): intersection curves between interpenetrating
shapes, texture seams of meshes without per-vertex seam splits, shapes other
than sphere, disk, rectangle and triangle meshes (a ValueError says so).
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

#: Edge samples per pixel that :func:`boundary_jacobian` draws when called on its own.
DEFAULT_EDGE_SPP = 16
#: ``render.jacobian(edges=True)`` draws ``EDGE_SPP_RATIO * spp`` edge samples per pixel
#: (at least MIN_EDGE_SPP). Both standard errors fall as 1/sqrt(samples), so their ratio is
#: set by this constant; at 1/16 the edge term's SE measured 0.07-0.12 of the interior
#: term's on the projections of spheres.xml and box_wall.xml (docs/edges.md, "Budget"):
#: under 1.5 % of the Jacobian's variance.
EDGE_SPP_RATIO = 1.0 / 16.0
MIN_EDGE_SPP = 1
#: Offset of the radiance rays either side of an edge, in pixels (each side is extrapolated
#: from eps and 4 eps, see boundary_jacobian). It must be below the projected width of the
#: thinnest face next to a silhouette, or a crease next to it sees sky on one side (a bias,
#: measured on a 24x12 flat-shaded UV sphere: -0.149 at 1e-2, -0.078 at 1e-3, -0.062 at 1e-4
#: on one projection whose silhouette-only value is -0.031); and well above float32
#: resolution at a rim (at 1e-3 px, z = 10: 3e-5 units, ~30 ulp).
EPS_PIX = 1e-3

_DEG = math.pi / 180.0


# --------------------------------------------------------------------------
# Scene geometry in camera space
# --------------------------------------------------------------------------

def _np(x) -> np.ndarray:
    return np.array(x, dtype=np.float64)


def _mat(transform) -> np.ndarray:
    return np.array(transform.matrix, dtype=np.float64).reshape(4, 4)


def _xform(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ m[:3, :3].T + m[:3, 3]


class _Curves:
    """Candidate discontinuity curves of a scene, in camera space (float64 numpy)."""

    def __init__(self):
        self.spheres = []   # (centre (3,), radius)
        self.circles = []   # (centre, e1, e2): x(φ) = c + cos φ e1 + sin φ e2
        self.segs = []      # rows: p0, p1, na, nb, always (1 = always a discontinuity candidate)

    def add_mesh(self, V: np.ndarray, F: np.ndarray, has_normals: bool, lens_r: float):
        """Edges of a triangle mesh (camera-space vertices V, faces F) that can be discontinuities."""
        # Weld vertices by position: meshes split vertices at normal/uv seams (e.g. the cube).
        scale = max(1e-12, float(np.abs(V).max()))
        key = np.round(V / (scale * 1e-7)).astype(np.int64)
        _, weld = np.unique(key, axis=0, return_inverse=True)
        weld = weld.ravel()
        Fw = weld[F]
        e = np.concatenate([Fw[:, [0, 1]], Fw[:, [1, 2]], Fw[:, [2, 0]]])          # welded
        eo = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])            # original ids
        fid = np.tile(np.arange(len(F)), 3)
        swap = e[:, 0] > e[:, 1]
        e[swap] = e[swap][:, ::-1]
        eo[swap] = eo[swap][:, ::-1]
        order = np.lexsort((e[:, 1], e[:, 0]))
        e, eo, fid = e[order], eo[order], fid[order]
        new = np.ones(len(e), bool)
        new[1:] = np.any(e[1:] != e[:-1], axis=1)
        group = np.cumsum(new) - 1
        count = np.bincount(group)
        first = np.flatnonzero(new)
        Vw = np.zeros((weld.max() + 1, 3))
        Vw[weld] = V
        fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-30)
        # A closed mesh hides an edge whose two faces both face away from the viewer; orient
        # the normals outwards (signed volume) so that "front" means n.(x - o) < 0.
        closed = bool(np.all(count == 2))
        if closed:
            vol = np.sum(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])))
            if vol < 0:
                fn = -fn
        for g0, c in zip(first, count):
            p0, p1 = Vw[e[g0, 0]], Vw[e[g0, 1]]
            if c != 2:  # boundary edge (or non-manifold): always a candidate
                self.segs.append(np.concatenate([p0, p1, np.zeros(6), [1.0]]))
                continue
            na, nb = fn[fid[g0]], fn[fid[g0 + 1]]
            seam = np.any(eo[g0] != eo[g0 + 1])
            flat = float(np.dot(na, nb)) > 1.0 - 1e-6
            if flat and not seam:
                continue  # interior of a planar patch: nothing there
            # can the two faces face opposite ways from some lens point? (n·(x - o), |o| <= lens_r)
            sa, sb = float(np.dot(na, p0)), float(np.dot(nb, p0))
            ra, rb = lens_r * np.hypot(na[0], na[1]), lens_r * np.hypot(nb[0], nb[1])
            maybe_sil = not ((sa - ra > 0 and sb - rb > 0) or (sa + ra < 0 and sb + rb < 0))
            always = seam or (not has_normals and not flat)
            if always or maybe_sil:
                # flag: 0 = only where a silhouette from o, 1 = always, 2 = unless hidden
                # (both faces away from o, closed mesh)
                flag = (2.0 if closed else 1.0) if always else 0.0
                self.segs.append(np.concatenate([p0, p1, na, nb, [flag]]))


def _scene_curves(scene, w2c: np.ndarray, lens_r: float) -> _Curves:
    cv = _Curves()
    rects = []
    for sh in scene.shapes():
        st = sh.shape_type()
        p = mi.traverse(sh)
        if st == mi.ShapeType.Sphere:
            m = w2c @ _mat(p["to_world"])
            lin = m[:3, :3]
            radii = np.linalg.norm(lin, axis=0)
            if np.ptp(radii) > 1e-5 * radii.max():
                raise ValueError("edges: non-uniformly scaled sphere is not supported")
            cv.spheres.append((m[:3, 3].copy(), float(radii.mean())))
        elif st == mi.ShapeType.Disk:
            m = w2c @ _mat(p["to_world"])
            cv.circles.append((m[:3, 3].copy(), m[:3, 0].copy(), m[:3, 1].copy()))
        elif st == mi.ShapeType.Rectangle:
            m = w2c @ _mat(p["to_world"])
            c = _xform(m, np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float))
            for i in range(4):
                cv.segs.append(np.concatenate([c[i], c[(i + 1) % 4], np.zeros(6), [1.0]]))
        elif st == mi.ShapeType.Mesh:
            V = _np(sh.vertex_positions_buffer()).reshape(-1, 3)
            F = np.array(sh.faces_buffer(), dtype=np.int64).reshape(-1, 3)
            cv.add_mesh(_xform(w2c, V), F, bool(sh.has_vertex_normals()), lens_r)
        else:
            raise ValueError(f"edges: shape {sh.class_name()} ({st}) is not supported "
                             "(sphere, disk, rectangle, triangle meshes)")
        if st == mi.ShapeType.Rectangle:
            rects.append(c)
    # Where two rectangles cross (a ground meeting a wall), the crossing line is a
    # discontinuity too (fixed in the scene, like an edge).
    for i in range(len(rects)):
        for j in range(i + 1, len(rects)):
            seg = _polygon_crossing(rects[i], rects[j])
            if seg is not None:
                cv.segs.append(np.concatenate([seg[0], seg[1], np.zeros(6), [1.0]]))
    return cv


def _polygon_crossing(pa: np.ndarray, pb: np.ndarray):
    """Segment where two convex planar polygons (corner arrays) cross, or None."""
    def plane(p):
        n = np.cross(p[1] - p[0], p[2] - p[0])
        return n / np.linalg.norm(n), p[0]

    def cut(poly, n, c):  # points where the polygon's border crosses plane (n, c)
        d = (poly - c) @ n
        pts = []
        for k in range(len(poly)):
            d0, d1 = d[k], d[(k + 1) % len(poly)]
            if (d0 < 0) != (d1 < 0) and d0 != d1:
                pts.append(poly[k] + (d0 / (d0 - d1)) * (poly[(k + 1) % len(poly)] - poly[k]))
        return pts
    na, ca = plane(pa)
    nb, cb = plane(pb)
    line = np.cross(na, nb)
    if np.linalg.norm(line) < 1e-9:
        return None
    line /= np.linalg.norm(line)
    sa, sb = cut(pa, nb, cb), cut(pb, na, ca)
    if len(sa) < 2 or len(sb) < 2:
        return None
    ta = sorted(float(p @ line) for p in sa[:2])
    tb = sorted(float(p @ line) for p in sb[:2])
    lo, hi = max(ta[0], tb[0]), min(ta[1], tb[1])
    if hi <= lo:
        return None
    base = sa[0] - float(sa[0] @ line) * line
    return base + lo * line, base + hi * line


# --------------------------------------------------------------------------
# The estimator
# --------------------------------------------------------------------------

def _disk(xi: np.ndarray) -> np.ndarray:
    """Uniform unit-disk points from uniform 2D samples (polar map)."""
    r = np.sqrt(xi[:, 0])
    phi = 2 * np.pi * xi[:, 1]
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)


class _Camera:
    def __init__(self, sensor, f, a):
        film = sensor.film()
        self.W, self.H = (int(v) for v in film.crop_size())
        M = _mat(sensor._camera_to_sample)
        if (np.abs(M[3] - [0, 0, 1, 0]).max() > 1e-6 or np.abs(M[:2, 3]).max() > 1e-9
                or abs(M[0, 1]) + abs(M[1, 0]) > 1e-9):
            raise ValueError("edges: unexpected camera projection")
        # film position in [0,1]^2 = A * P + b, P the normalised image position
        self.A = np.array([M[0, 0], M[1, 1]])
        self.b = np.array([M[0, 2], M[1, 2]])
        self.f, self.a = f, a
        self.t = math.tan(a * _DEG / 2)
        self.dt_da = 0.5 * _DEG * (1 + self.t ** 2)
        self.near = sensor.near_clip
        self.pix = np.array([self.W, self.H], float) * self.A  # d(pixel)/dP

    def project(self, x, u):
        """Pixel position of camera-space points x seen from lens points f t u."""
        z = x[:, 2:3]
        P = x[:, :2] / z + self.t * (1 - self.f / z) * u
        return P * self.pix + self.b * [self.W, self.H]

    def possibly_visible(self, x, margin_pix=2.0):
        """Points that some lens point may see on the film (z > near, projection within CoC + margin)."""
        z = x[:, 2]
        ok = z > self.near
        zs = np.where(ok, z, 1.0)
        p0 = self.project(x, np.zeros((len(x), 2)))
        coc = self.t * np.abs(1 - self.f / zs)[:, None] * np.abs(self.pix) + margin_pix
        inside = np.all((p0 > -coc) & (p0 < np.array([self.W, self.H]) + coc), axis=1)
        return ok & inside


def _element_table(cv: _Curves, cam: _Camera, K=256):
    """Per curve: parameter range (segments clipped to where they can be seen) and sampling weight."""
    elems = []  # (kind, index, q0, q1, weight)
    qs = (np.arange(K) + 0.5) / K
    u0 = np.zeros((K, 2))
    for i, (c, R) in enumerate(cv.spheres):
        d = np.linalg.norm(c)
        if d <= R * (1 + 1e-6):
            continue
        x = _rim(c[None], R, np.zeros((1, 3)), qs)[0]
        elems.append(("sphere", i, 0.0, 1.0, _visible_length(x, cam, u0, closed=True)))
    for i, (c, e1, e2) in enumerate(cv.circles):
        phi = 2 * np.pi * qs[:, None]
        x = c + np.cos(phi) * e1 + np.sin(phi) * e2
        elems.append(("circle", i, 0.0, 1.0, _visible_length(x, cam, u0, closed=True)))
    dense = np.linspace(0.0, 1.0, 2049)
    for i, s in enumerate(cv.segs):
        p0, p1 = s[0:3], s[3:6]
        x = p0 + dense[:, None] * (p1 - p0)
        vis = np.flatnonzero(cam.possibly_visible(x))
        if len(vis) == 0:
            continue
        q0, q1 = dense[max(vis[0] - 1, 0)], dense[min(vis[-1] + 1, len(dense) - 1)]
        xq = p0 + (q0 + (q1 - q0) * np.linspace(0, 1, K))[:, None] * (p1 - p0)
        elems.append(("seg", i, q0, q1, _visible_length(xq, cam, u0[:K], closed=False)))
    if not elems:
        return elems
    w = np.array([e[4] for e in elems])
    floor = 1e-3 * max(w.sum(), 1e-12) / len(w)
    return [(k, i, q0, q1, max(wi, floor)) for (k, i, q0, q1, _), wi in zip(elems, w)]


def _visible_length(x, cam, u0, closed):
    vis = cam.possibly_visible(x, margin_pix=2.0)
    zsafe = np.where((x[:, 2] > cam.near)[:, None], x, np.array([0.0, 0.0, 1.0]))
    p = cam.project(zsafe, u0)
    if closed:
        seg = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)
        ok = vis & np.roll(vis, -1)
    else:
        seg = np.linalg.norm(p[1:] - p[:-1], axis=1)
        ok = vis[1:] & vis[:-1]
    return float(np.sum(seg[ok]))


def _rim(c, R, o, q):
    """Rim (silhouette circle) of spheres (c, R) seen from points o, at parameters q in [0,1).

    Returns x (n,3) and dx/dq (n,3). Rim: centre c - (R^2/d) w, radius R sqrt(1 - R^2/d^2),
    in the plane normal to w = (c - o)/d.
    """
    v = c - o
    d = np.linalg.norm(v, axis=-1, keepdims=True)
    w = v / d
    m = c - (R * R / d) * w
    rho = R * np.sqrt(np.maximum(1 - (R / d) ** 2, 0.0))
    # orthonormal frame (Duff et al.)
    sign = np.where(w[..., 2:3] >= 0, 1.0, -1.0)
    aa = -1.0 / (sign + w[..., 2:3])
    bb = w[..., 0:1] * w[..., 1:2] * aa
    e1 = np.concatenate([1 + sign * w[..., 0:1] ** 2 * aa, sign * bb, -sign * w[..., 0:1]], axis=-1)
    e2 = np.concatenate([bb, sign + w[..., 1:2] ** 2 * aa, -w[..., 1:2]], axis=-1)
    phi = 2 * np.pi * np.asarray(q)[..., None]
    x = m + rho * (np.cos(phi) * e1 + np.sin(phi) * e2)
    dx = 2 * np.pi * rho * (-np.sin(phi) * e1 + np.cos(phi) * e2)
    return x, dx


def _edge_samples(cv, cam, elems, n, rng):
    """Draw n edge samples: lens points, film points, normals and the two velocity weights."""
    w = np.array([e[4] for e in elems])
    cdf = np.concatenate([[0.0], np.cumsum(w)])
    total = cdf[-1]
    # stratified 1D sample along all curves, and an independent uniform lens point
    # in order along the curves (coherent rays), the lens points carry the randomness of the pairing
    xi = (np.arange(n) + rng.random(n)) / n * total
    k = np.clip(np.searchsorted(cdf, xi, side="right") - 1, 0, len(elems) - 1)
    qloc = np.clip((xi - cdf[k]) / w[k], 0.0, 1.0)
    prob = w[k] / total
    # jittered lens samples, randomly paired with the curve samples
    m = int(math.ceil(math.sqrt(n)))
    cell = rng.permutation(m * m)[:n]
    xu = np.stack([(cell // m + rng.random(n)) / m, (cell % m + rng.random(n)) / m], axis=1)
    u = _disk(xu)
    o = np.concatenate([cam.f * cam.t * u, np.zeros((n, 1))], axis=1)

    x = np.zeros((n, 3))
    dx = np.zeros((n, 3))
    active = np.ones(n, bool)
    kinds = np.array([e[0] for e in elems])
    idx = np.array([e[1] for e in elems])
    q0 = np.array([e[2] for e in elems])
    q1 = np.array([e[3] for e in elems])
    if cv.spheres:
        sel = kinds[k] == "sphere"
        C = np.array([s[0] for s in cv.spheres])[idx[k[sel]]]
        R = np.array([s[1] for s in cv.spheres])[idx[k[sel]]][:, None]
        x[sel], dx[sel] = _rim(C, R, o[sel], qloc[sel])
        active[sel] &= np.linalg.norm(C - o[sel], axis=1) > R[:, 0]
    if cv.circles:
        sel = kinds[k] == "circle"
        T = np.array([np.concatenate(c) for c in cv.circles])[idx[k[sel]]]
        phi = 2 * np.pi * qloc[sel][:, None]
        x[sel] = T[:, 0:3] + np.cos(phi) * T[:, 3:6] + np.sin(phi) * T[:, 6:9]
        dx[sel] = 2 * np.pi * (-np.sin(phi) * T[:, 3:6] + np.cos(phi) * T[:, 6:9])
    if cv.segs:
        sel = kinds[k] == "seg"
        S = np.array(cv.segs)[idx[k[sel]]]
        a, b = q0[k[sel]][:, None], q1[k[sel]][:, None]
        tau = a + (b - a) * qloc[sel][:, None]
        x[sel] = S[:, 0:3] + tau * (S[:, 3:6] - S[:, 0:3])
        dx[sel] = (b - a) * (S[:, 3:6] - S[:, 0:3])
        # a smooth mesh edge is a discontinuity only where it is a silhouette from o
        rel = S[:, 0:3] - o[sel]
        sa = np.sum(S[:, 6:9] * rel, axis=1)
        sb = np.sum(S[:, 9:12] * rel, axis=1)
        flag = S[:, 12]
        sil = sa * sb < 0
        hidden = (sa > 0) & (sb > 0)  # both faces away from o (flag 2: closed, outward normals)
        active[sel] &= sil | (flag == 1) | ((flag == 2) & ~hidden)

    z = x[:, 2]
    active &= z > cam.near
    zs = np.where(active, z, 1.0)[:, None]
    s_pix = cam.project(np.where(active[:, None], x, [0.0, 0.0, 1.0]), u)
    # image tangent (pixels per unit q) and film velocities (pixels per unit parameter)
    dP = (dx[:, :2] - (x[:, :2] - cam.f * cam.t * u) * dx[:, 2:3] / zs) / zs
    T = dP * cam.pix
    v_f = (-cam.t * u / zs) * cam.pix
    v_a = (cam.dt_da * (1 - cam.f / zs) * u) * cam.pix
    tl = np.linalg.norm(T, axis=1)
    active &= tl > 0
    active &= (s_pix[:, 0] >= 0) & (s_pix[:, 0] < cam.W) & (s_pix[:, 1] >= 0) & (s_pix[:, 1] < cam.H)
    nrm = np.stack([-T[:, 1], T[:, 0]], axis=1) / np.maximum(tl, 1e-30)[:, None]
    # (v . n) |T| / pdf, pdf = prob of the element (q uniform in [0,1] on it)
    g = np.stack([T[:, 0] * v_f[:, 1] - T[:, 1] * v_f[:, 0],
                  T[:, 0] * v_a[:, 1] - T[:, 1] * v_a[:, 0]], axis=1) / prob[:, None]
    keep = np.flatnonzero(active)
    return dict(o=o[keep], s_pix=s_pix[keep], n=nrm[keep], g=g[keep])


def _bucket(n: int) -> int:
    """n rounded up to one of four sizes per octave (at least 1024).

    Mitsuba's sampler bakes the wavefront size into the kernel: with a size of
    its own for every call (the number of edge samples varies), the radiance
    kernel would be compiled anew each time (~0.5 s); padded to these sizes it
    is compiled once per bucket.
    """
    if n <= 1024:
        return 1024
    step = 1 << (int(n).bit_length() - 3)
    return -(-int(n) // step) * step


def _jit_float(x: np.ndarray):
    """A Dr.Jit Float from a 1-D numpy array, via a 64-byte aligned copy.

    Dr.Jit compiles a load from an unaligned array differently from an aligned
    one: numpy's own alignment (which varies between allocations) would make a
    new kernel (a cache miss, ~0.5 s) whenever it changes.
    """
    buf = np.empty(x.size + 16, np.float32)
    off = (-buf.ctypes.data % 64) // 4
    out = buf[off: off + x.size]
    out[:] = x
    return mi.Float(out)


def _radiance(scene, sensor, integrator, cam, o, s_pix, seed):
    """Radiance of the camera rays from lens points o (camera space) through film points s_pix."""
    n = len(o)
    s01 = s_pix / [cam.W, cam.H]
    P = (s01 - cam.b) / cam.A
    q = np.concatenate([cam.f * P, np.full((n, 1), cam.f)], axis=1)
    d = q - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    m = _bucket(n)  # padded with copies of the first ray, whose results are dropped
    pad = np.zeros(m - n, dtype=np.int64)
    o, d = np.concatenate([o, o[pad]]), np.concatenate([d, d[pad]])
    lens_p = mi.Point3f(*[_jit_float(o[:, i]) for i in range(3)])
    dv = mi.Vector3f(*[_jit_float(d[:, i]) for i in range(3)])
    sampler = mi.load_dict({"type": "independent", "sample_count": 1})
    sampler.seed(dr.opaque(mi.UInt32, int(seed) & 0xFFFFFFFF), m)  # opaque: one kernel for every seed
    wav, _ = sensor.sample_wavelengths(dr.zeros(mi.SurfaceInteraction3f, m), sampler.next_1d(), True)
    ray = sensor._world_ray(lens_p, dv, mi.Float(0.0), wav)
    spec, _, _ = integrator.sample(scene, sampler, mi.RayDifferential3f(ray), None, True)
    return np.array(spec, dtype=np.float64).T[:n]


def boundary_jacobian(scene, sensor=None, focus_dist=None, defocus_angle=None, spp=DEFAULT_EDGE_SPP,
                      seed=0, integrator=None, max_batch=1 << 20):
    """Boundary term of ∂image/∂(focus_dist, defocus_angle): numpy (H, W, C, 2), float32.

    ``scene``: a scene loaded with :func:`thinlens.load_scene`; ``sensor`` its
    dr_thinlens sensor (default: the first); ``focus_dist``/``defocus_angle``
    set the lens first when given. ``spp``: edge samples per pixel (the
    estimator draws ``spp * W * H`` samples along the scene's discontinuity
    curves); ``seed`` fixes its random numbers. The radiance either side of
    an edge comes from ``integrator`` (default: the scene's). Add the result
    to the interior term of :func:`thinlens.render.jacobian` (which does so
    by default).
    """
    from .render import _check_spp, set_lens, sensor_of
    if sensor is None:
        sensor = sensor_of(scene)
    if focus_dist is not None or defocus_angle is not None:
        set_lens(scene, focus_dist=focus_dist, defocus_angle=defocus_angle)
    spp = _check_spp(spp)
    f = float(sensor.focus_dist[0])
    a = float(sensor.defocus_angle[0])
    integrator = integrator or scene.integrator()
    cam = _Camera(sensor, f, a)
    C = 3
    out = np.zeros((cam.H * cam.W, C, 2))
    if sensor.is_pinhole:  # every lens point is the centre: nothing moves to first order
        return out.reshape(cam.H, cam.W, C, 2).astype(np.float32)
    w2c = np.linalg.inv(_mat(sensor.to_world))
    cv = _scene_curves(scene, w2c, f * cam.t)
    elems = _element_table(cv, cam)
    if not elems:
        return out.reshape(cam.H, cam.W, C, 2).astype(np.float32)
    rng = np.random.default_rng([int(seed), 0x5EED])
    n_total = spp * cam.W * cam.H
    eps = EPS_PIX
    batch = 0
    with dr.suspend_grad():
        for start in range(0, n_total, max_batch):
            n = min(max_batch, n_total - start)
            smp = _edge_samples(cv, cam, elems, n, rng)
            if len(smp["o"]) == 0:
                continue
            rseed = int(mi.sample_tea_32(int(seed) & 0xFFFFFFFF, batch)[0])
            # Each side's limit value at the edge, extrapolated from offsets eps and 4 eps:
            # next to a smooth occluder's rim the image-space radiance varies like sqrt(distance)
            # (the surface is foreshortened to zero width there), so L(eps) = L(0) + c sqrt(eps)
            # + O(eps) and 2 L(eps) - L(4 eps) = L(0) + O(eps). All four rays use the same
            # random numbers (correlated: a low-variance difference).
            def side(sign):
                near = _radiance(scene, sensor, integrator, cam, smp["o"], smp["s_pix"] + sign * eps * smp["n"], rseed)
                far = _radiance(scene, sensor, integrator, cam, smp["o"], smp["s_pix"] + sign * 4 * eps * smp["n"], rseed)
                return 2.0 * near - far
            dL = (side(-1.0) - side(+1.0)) / n_total
            pix = (np.floor(smp["s_pix"][:, 1]).astype(np.int64) * cam.W
                   + np.floor(smp["s_pix"][:, 0]).astype(np.int64))
            for c in range(C):
                for j in range(2):
                    out[:, c, j] += np.bincount(pix, weights=dL[:, c] * smp["g"][:, j],
                                                minlength=cam.H * cam.W)
            batch += 1
    return out.reshape(cam.H, cam.W, C, 2).astype(np.float32)


# --------------------------------------------------------------------------
# Validation reference: finite differences of Mitsuba's built-in thinlens
# --------------------------------------------------------------------------

def builtin_twin(scene) -> mi.Scene:
    """The scene with Mitsuba's built-in ``thinlens`` (:func:`thinlens.scenes.builtin_twin`).

    A zero angle becomes 1e-3 degrees (the built-in has no pinhole); change the
    lens with :func:`set_twin_lens`.
    """
    from .render import get_lens
    from .scenes import camera_dict, with_sensor
    return with_sensor(scene, camera_dict(scene, "thinlens", defocus_angle=max(get_lens(scene)[1], 1e-3)))


def set_twin_lens(twin, focus_dist, defocus_angle):
    """:func:`thinlens.scenes.set_builtin_lens`."""
    from .scenes import set_builtin_lens
    set_builtin_lens(twin, focus_dist, defocus_angle)


#: Central-difference steps (focus_dist in world units, defocus_angle in degrees) of the reference.
FD_STEPS = (0.1, 0.2)


def fd_jacobian(twin, focus_dist, defocus_angle, spp, seed=0, steps=FD_STEPS) -> np.ndarray:
    """Central finite differences of the built-in thinlens with common random numbers: (H, W, C, 2).

    Both sides of a difference use the same seed, so the same film and lens samples:
    silhouettes that cross samples between the two renders carry the boundary term,
    the rest differences out to the interior term. Bias is O(step^2).
    """
    cols = []
    for j, hstep in enumerate(steps):
        df, da = (hstep, 0.0) if j == 0 else (0.0, hstep)
        set_twin_lens(twin, focus_dist + df, defocus_angle + da)
        plus = np.array(mi.render(twin, seed=int(seed), spp=int(spp)), dtype=np.float64)
        set_twin_lens(twin, focus_dist - df, defocus_angle - da)
        minus = np.array(mi.render(twin, seed=int(seed), spp=int(spp)), dtype=np.float64)
        cols.append((plus - minus) / (2 * hstep))
    set_twin_lens(twin, focus_dist, defocus_angle)
    return np.stack(cols, axis=-1)


def smooth_weight_maps(H, W, n, seed=0, FMAX=3) -> list:
    """A flat weight map and n smooth random ones (sums of low-frequency cosines), each (H, W)."""
    yy, xx = np.mgrid[0:H, 0:W] / np.array([H, W], float)[:, None, None]
    maps = [np.ones((H, W))]
    for k in range(n):
        r = np.random.default_rng([int(seed), k])
        w = np.zeros((H, W))
        for _ in range(6):
            fx, fy = r.integers(1, FMAX + 1, 2)
            ph = r.random(2) * 2 * np.pi
            w += r.normal() * np.cos(2 * np.pi * fx * xx + ph[0]) * np.cos(2 * np.pi * fy * yy + ph[1])
        maps.append(w)
    return maps


def projections(jac: np.ndarray, maps) -> np.ndarray:
    """Σ_pixels,channels w · ∂image/∂θ for each weight map: (len(maps), 2)."""
    j = np.asarray(jac, np.float64).sum(axis=2)
    return np.array([[float(np.sum(j[..., p] * w)) for p in range(2)] for w in maps])
