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
v_θ the curve's velocity on the film and k_p the pixel filter (the box, or
the normalised kernel of dr_thinlens's ``pixel_filter``: :func:`_splat`). The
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
(L⁻ - L⁺)(v·n)/pdf is splatted to the pixel under the point. Sampling, the
four rays and the splat run in one Dr.Jit kernel (Float64 geometry, float32
rays), traced with the lens as opaque values: compiled once per film size and
sample budget, not per lens.

Not handled (documented limits): intersection curves between interpenetrating
shapes, texture seams of meshes without per-vertex seam splits. Shapes other
than sphere, disk, cylinder (its two silhouette lines and two rim circles),
rectangle and triangle meshes -- curves, ellipsoids, SDF grids, instances, a
non-uniformly scaled sphere -- are skipped with an :class:`EdgeFallbackWarning`
naming them: their outlines get the interior term only.
"""
from __future__ import annotations

import math
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np

from .aperture import polar
from .camera import sensor_of, set_lens
from .sensor import _matrix

#: Edge samples per pixel that :func:`boundary_jacobian` draws when called on its own.
DEFAULT_EDGE_SPP = 16
#: ``render.jacobian(edges=True)`` draws ``EDGE_SPP_RATIO * spp`` edge samples per pixel
#: (:func:`edge_spp`; fractions allowed, at least MIN_EDGE_SAMPLES in all). Both standard errors fall as 1/sqrt(samples), so their ratio is
#: set by this constant; at 1/16 the edge term's SE measured 0.07-0.12 of the interior
#: term's on the projections of spheres.xml and box_wall.xml (docs/edges.md, "Budget"):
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

_DEG = math.pi / 180.0


# --------------------------------------------------------------------------
# Scene geometry in camera space
# --------------------------------------------------------------------------

def _np(x) -> np.ndarray:
    return np.array(x, dtype=np.float64)


def _xform(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ m[:3, :3].T + m[:3, 3]


class _Curves:
    """Candidate discontinuity curves of a scene, in camera space (float64 numpy)."""

    def __init__(self):
        self.spheres = []   # (centre (3,), radius)
        self.circles = []   # (centre, e1, e2): x(φ) = c + cos φ e1 + sin φ e2
        self.segs = []      # rows: p0, p1, na, nb, always (1 = always a discontinuity candidate)
        self.cylinders = []  # rows: origin c, linear part A (row-major), A^-1: x = c + A (cos, sin, z)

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
        self.segs.extend(_mesh_edge_rows(Vw, e, eo, fid, fn, first, count, has_normals, closed, lens_r))


def _mesh_edge_rows(Vw, e, eo, fid, fn, first, count, has_normals, closed, lens_r):
    """Seg-table rows (p0, p1, na, nb, flag) of a mesh's candidate edges, one per welded edge group
    (vectorised over the edges: a Python loop cost ~1 s per 20k triangles).

    flag: 0 = a candidate only where a silhouette from o, 1 = always, 2 = unless hidden (both
    faces away from o, closed mesh). Boundary (or non-manifold) edges: always.
    """
    p0, p1 = Vw[e[first, 0]], Vw[e[first, 1]]
    second = np.minimum(first + 1, len(e) - 1)
    boundary = count != 2
    na, nb = fn[fid[first]], fn[fid[second]]
    seam = np.any(eo[first] != eo[second], axis=1)
    flat = np.einsum("ij,ij->i", na, nb) > 1.0 - 1e-6
    # can the two faces face opposite ways from some lens point? (n·(x - o), |o| <= lens_r)
    sa, sb = np.einsum("ij,ij->i", na, p0), np.einsum("ij,ij->i", nb, p0)
    ra, rb = lens_r * np.hypot(na[:, 0], na[:, 1]), lens_r * np.hypot(nb[:, 0], nb[:, 1])
    maybe_sil = ~(((sa - ra > 0) & (sb - rb > 0)) | ((sa + ra < 0) & (sb + rb < 0)))
    always = seam | (not has_normals) & ~flat
    keep = boundary | (~(flat & ~seam) & (always | maybe_sil))  # a flat patch's inside: nothing
    flag = np.where(boundary, 1.0, np.where(always, 2.0 if closed else 1.0, 0.0))
    normals = np.where(boundary[:, None], 0.0, np.concatenate([na, nb], axis=1))
    rows = np.concatenate([p0, p1, normals, flag[:, None]], axis=1)[keep]
    return list(rows)


class EdgeFallbackWarning(UserWarning):
    """A shape the boundary term does not trace: its silhouettes get the interior term only."""


def _shape_name(sh) -> str:
    return f"{sh.class_name()} {sh.id()!r}"


def _add_sphere(cv: _Curves, sh, w2c) -> bool:
    m = w2c @ _matrix(mi.traverse(sh)["to_world"])
    radii = np.linalg.norm(m[:3, :3], axis=0)
    if np.ptp(radii) > 1e-5 * radii.max():
        return False  # Mitsuba intersects a sphere of one radius: which rim, is not ours to guess
    cv.spheres.append((m[:3, 3].copy(), float(radii.mean())))
    return True


def _add_disk(cv: _Curves, sh, w2c) -> bool:
    m = w2c @ _matrix(mi.traverse(sh)["to_world"])
    cv.circles.append((m[:3, 3].copy(), m[:3, 0].copy(), m[:3, 1].copy()))
    return True


def _add_cylinder(cv: _Curves, sh, w2c) -> bool:
    """Mitsuba's cylinder: x^2 + y^2 = 1, 0 <= z <= 1 in object space, open at both ends
    (intersected through the inverse of to_world, so any affine map is exact)."""
    m = w2c @ _matrix(mi.traverse(sh)["to_world"])
    lin = m[:3, :3]
    if abs(np.linalg.det(lin)) < 1e-12 * max(1.0, float(np.abs(lin).max())) ** 3:
        return False
    c = m[:3, 3].copy()
    cv.cylinders.append(np.concatenate([c, lin.T.ravel(), np.linalg.inv(lin).ravel()]))
    for z in (0.0, 1.0):  # the two rim circles: borders of the open surface
        cv.circles.append((c + z * lin[:, 2], lin[:, 0].copy(), lin[:, 1].copy()))
    return True


def _add_rectangle(cv: _Curves, sh, w2c, rects) -> bool:
    m = w2c @ _matrix(mi.traverse(sh)["to_world"])
    c = _xform(m, np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float))
    for i in range(4):
        cv.segs.append(np.concatenate([c[i], c[(i + 1) % 4], np.zeros(6), [1.0]]))
    rects.append(c)
    return True


def _add_mesh(cv: _Curves, sh, w2c, lens_r) -> bool:
    V = _np(sh.vertex_positions_buffer()).reshape(-1, 3)
    F = np.array(sh.faces_buffer(), dtype=np.int64).reshape(-1, 3)
    if len(F) == 0:
        return True
    cv.add_mesh(_xform(w2c, V), F, bool(sh.has_vertex_normals()), lens_r)
    return True


def _scene_curves(scene, w2c: np.ndarray, lens_r: float):
    """The scene's candidate discontinuity curves and the names of the shapes it could not trace.

    A shape not traced (curves, ellipsoids, SDF grids, instances, a non-uniformly scaled
    sphere) still occludes and is seen by the radiance rays; only its own outline's
    boundary term is missing.
    """
    cv = _Curves()
    rects, skipped = [], []
    T = mi.ShapeType
    for sh in scene.shapes():
        st = sh.shape_type()
        if st == T.Sphere:
            ok = _add_sphere(cv, sh, w2c)
        elif st == T.Disk:
            ok = _add_disk(cv, sh, w2c)
        elif st == T.Cylinder:
            ok = _add_cylinder(cv, sh, w2c)
        elif st == T.Rectangle:
            ok = _add_rectangle(cv, sh, w2c, rects)
        elif st == T.Mesh:
            ok = _add_mesh(cv, sh, w2c, lens_r)
        else:
            ok = False
        if not ok:
            skipped.append(_shape_name(sh))
    # Where two rectangles cross (a ground meeting a wall), the crossing line is a
    # discontinuity too (fixed in the scene, like an edge).
    for i in range(len(rects)):
        for j in range(i + 1, len(rects)):
            seg = _polygon_crossing(rects[i], rects[j])
            if seg is not None:
                cv.segs.append(np.concatenate([seg[0], seg[1], np.zeros(6), [1.0]]))
    return cv, skipped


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

    def possibly_visible(self, x, margin_pix=2.0):
        """numpy (n, 3) points that some lens point may see on the film (z > near, within CoC + margin + filter)."""
        margin_pix = margin_pix + self.reach
        z = x[:, 2]
        ok = z > self.near
        zs = np.where(ok, z, 1.0)
        p0 = np.stack(self.project([x[:, 0], x[:, 1], zs], [0.0, 0.0]), axis=1)
        coc = self.t * np.abs(1 - self.f / zs)[:, None] * np.abs(np.array(self.pix)) + margin_pix
        inside = np.all((p0 > -coc) & (p0 < np.array([self.W, self.H]) + coc), axis=1)
        return ok & inside


def _element_table(cv: _Curves, cam: _Camera, K=256, chunk=256):
    """Per curve: parameter range (segments clipped to where they can be seen) and sampling weight."""
    elems = []  # (kind, index, q0, q1, weight)
    qs = (np.arange(K) + 0.5) / K
    for i, (c, R) in enumerate(cv.spheres):
        d = np.linalg.norm(c)
        if d <= R * (1 + 1e-6):
            continue
        x, _ = _rim(list(c), R, [0.0, 0.0, 0.0], qs, _NP)
        elems.append((_SPHERE, i, 0.0, 1.0, float(_visible_lengths(np.stack(x, axis=1)[None], cam, closed=True)[0])))
    for i, (c, e1, e2) in enumerate(cv.circles):
        phi = 2 * np.pi * qs[:, None]
        x = c + np.cos(phi) * e1 + np.sin(phi) * e2
        elems.append((_CIRCLE, i, 0.0, 1.0, float(_visible_lengths(x[None], cam, closed=True)[0])))
    for i, C in enumerate(cv.cylinders):
        elems.append((_CYL, i, 0.0, 1.0, _cylinder_weight(C, cam, qs)))
    elems += _segment_elements(np.asarray(cv.segs, dtype=np.float64).reshape(-1, 13), cam, K, chunk)
    if not elems:
        return elems
    w = np.array([e[4] for e in elems])
    floor = 1e-3 * max(w.sum(), 1e-12) / len(w)
    return [(k, i, q0, q1, max(wi, floor)) for (k, i, q0, q1, _), wi in zip(elems, w)]


def _segment_elements(segs, cam: _Camera, K, chunk):
    """Element rows (kind, index, q0, q1, weight) of the segments that may be seen, in index order.

    Most segments (a mesh's edges) lie wholly on or wholly off the film, and that is decided from their
    endpoints: the projection from the lens centre maps a segment in front of the camera to a segment,
    the film rectangle widened by the margin is convex, and the circle of confusion, convex in inverse
    depth, is largest at an endpoint. A segment wholly in view is seen over [0, 1] at its projected
    length; one wholly out is not seen. The others, ``chunk`` at a time: the visible part of each on a
    dense set of points, then its length from ``K`` points.
    """
    if len(segs) == 0:
        return []
    inside, outside = _segments_in_view(segs[:, 0:3], segs[:, 3:6], cam)
    rows = [(int(i), 0.0, 1.0, float(w)) for i, w in zip(np.flatnonzero(inside), _projected_lengths(segs[inside], cam))]
    dense = np.linspace(0.0, 1.0, 2049)
    lin = np.linspace(0.0, 1.0, K)
    rest = np.flatnonzero(~inside & ~outside)
    for s0 in range(0, len(rest), chunk):
        idx = rest[s0:s0 + chunk]
        p0, p1 = segs[idx, 0:3, None], segs[idx, 3:6, None]  # (m, 3, 1)
        x = np.swapaxes(p0 + dense * (p1 - p0), 1, 2)  # (m, dense, 3)
        vis = cam.possibly_visible(x.reshape(-1, 3)).reshape(len(x), -1)
        seen = np.flatnonzero(vis.any(axis=1))
        if len(seen) == 0:
            continue
        first = np.argmax(vis[seen], axis=1)
        last = len(dense) - 1 - np.argmax(vis[seen, ::-1], axis=1)
        q0, q1 = dense[np.maximum(first - 1, 0)], dense[np.minimum(last + 1, len(dense) - 1)]
        tau = q0[:, None] + (q1 - q0)[:, None] * lin  # (m', K)
        xq = np.swapaxes(p0[seen] + tau[:, None, :] * (p1[seen] - p0[seen]), 1, 2)
        rows += [(int(idx[i]), float(a), float(b), float(w))
                 for i, a, b, w in zip(seen, q0, q1, _visible_lengths(xq, cam, closed=False))]
    return [(_SEG, i, a, b, w) for i, a, b, w in sorted(rows)]


def _segments_in_view(p0, p1, cam: _Camera, margin_pix=2.0):
    """Per segment (camera-space endpoints (m, 3)): (every point possibly visible, none is), as
    :meth:`_Camera.possibly_visible` would find on its points; a segment neither goes to the dense test."""
    m = margin_pix + cam.reach
    z0, z1 = p0[:, 2], p1[:, 2]
    front = (z0 > cam.near) & (z1 > cam.near)
    P0, P1 = (np.stack(cam.project([p[:, 0], p[:, 1], np.where(front, p[:, 2], 1.0)], [0.0, 0.0]), axis=1)
              for p in (p0, p1))
    size = np.array([cam.W, cam.H], dtype=np.float64)
    inside = front & np.all((P0 > -m) & (P0 < size + m) & (P1 > -m) & (P1 < size + m), axis=1)
    with np.errstate(divide="ignore"):
        blur = cam.t * np.maximum(*(np.abs(1 - cam.f / np.where(front, z, 1.0)) for z in (z0, z1)))
    coc = blur[:, None] * np.abs(np.array(cam.pix)) + m
    lo, hi = np.minimum(P0, P1), np.maximum(P0, P1)
    off = front & np.any((hi <= -coc) | (lo >= size + coc), axis=1)
    return inside, off | ((z0 <= cam.near) & (z1 <= cam.near))


def _projected_lengths(segs, cam: _Camera) -> np.ndarray:
    """On-screen length (pixels, from the lens centre) of segments in front of the camera."""
    P0, P1 = (np.stack(cam.project([segs[:, k], segs[:, k + 1], segs[:, k + 2]], [0.0, 0.0]), axis=1) for k in (0, 3))
    return np.linalg.norm(P1 - P0, axis=1)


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
    vis = cam.possibly_visible(flat, margin_pix=2.0).reshape(m, K)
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
        w = np.array([e[4] for e in elems], dtype=np.float64)
        cdf = np.concatenate([[0.0], np.cumsum(w)])
        self.total = float(cdf[-1])
        self.size = 1 << int(len(cdf)).bit_length()
        pad = lambda a, v: np.concatenate([a, np.full(self.size - len(a), v)])  # noqa: E731
        self.cdf = _aligned(pad(cdf, np.inf), mi.Float64)
        self.w = _aligned(pad(w, 1.0), mi.Float64)
        self.q0 = _aligned(pad(np.array([e[2] for e in elems]), 0.0), mi.Float64)
        self.q1 = _aligned(pad(np.array([e[3] for e in elems]), 1.0), mi.Float64)
        self.kind = _aligned(pad(np.array([e[0] for e in elems], float), 0), mi.UInt32)
        self.idx = _aligned(pad(np.array([e[1] for e in elems], float), 0), mi.UInt32)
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


#: Entries of the splat's table of the pixel filter's normalised 1D kernel over [-radius, radius]
#: (linear interpolation: within 1e-6 of the kernel for the smooth ones).
DENSITY_TABLE = 4096


def _density_table(pf) -> np.ndarray:
    """The normalised kernel k(x) / ∫k of ``pf`` at DENSITY_TABLE + 1 points evenly over [-radius, radius]."""
    return np.asarray(pf.density(np.linspace(-pf.radius, pf.radius, DENSITY_TABLE + 1)), dtype=np.float64)


def _filter_weight(cam, x):
    """The pixel filter's normalised 1D kernel at offsets x (px) from :meth:`_Camera.opaque`'s table; 0 outside."""
    t = (x + cam.reach) * (DENSITY_TABLE / (2.0 * cam.reach))
    i = mi.UInt32(dr.clip(dr.floor(t), 0, DENSITY_TABLE - 1))
    lo = dr.gather(mi.Float64, cam.density, i)
    hi = dr.gather(mi.Float64, cam.density, i + 1)
    w = dr.fma(t - mi.Float64(i), hi - lo, lo)
    return dr.select((t >= 0) & (t <= DENSITY_TABLE), w, 0.0)


def _splat(acc, values, p, active, cam):
    """Add values[c][j] of edge points at pixel positions p to the pixels whose filter covers them.

    The boundary term weighs an edge point by the pixel's filter at that point,
    k_p(s): the box's indicator -- the pixel under the point -- or, with a
    dr_thinlens ``pixel_filter``, the normalised kernel k(s - c_q) (separable,
    x and y) of every pixel q whose centre c_q is within the filter's radius
    (:func:`_filter_weight`). ``cam``: :meth:`_Camera.opaque`'s copy.
    """
    if cam.filter is None:
        pix = mi.UInt32(dr.floor(p[1])) * cam.W + mi.UInt32(dr.floor(p[0]))
        for c, row in enumerate(values):
            for j, v in enumerate(row):
                dr.scatter_reduce(dr.ReduceOp.Add, acc[c][j], v, pix, active)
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
            pix = mi.UInt32(dr.select(ok, qy * cam.W + qx, 0))
            for c, row in enumerate(values):
                for j, v in enumerate(row):
                    dr.scatter_reduce(dr.ReduceOp.Add, acc[c][j], v * w, pix, ok)


def edge_spp(spp: int) -> float:
    """Edge samples per pixel that ``render.jacobian(edges=True)`` draws for ``spp`` primal samples."""
    return EDGE_SPP_RATIO * spp


def boundary_jacobian(scene, sensor=None, focus_dist=None, defocus_angle=None, spp=DEFAULT_EDGE_SPP,
                      seed=0, integrator=None, max_batch=1 << 20):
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
    if sensor.is_pinhole:  # every lens point is the centre: nothing moves to first order
        return out.reshape(cam.H, cam.W, C, 2).astype(np.float32)
    w2c = np.linalg.inv(_matrix(sensor.to_world))
    cv, skipped = _scene_curves(scene, w2c, f * cam.t)
    if skipped:
        warnings.warn(f"edges: no boundary term for {', '.join(skipped)} (not traced: only sphere, disk, "
                      "cylinder, rectangle and triangle-mesh outlines are); the Jacobian has the "
                      "interior term only for their outlines, biased where they move across pixels",
                      EdgeFallbackWarning, stacklevel=3)
    elems = _element_table(cv, cam)
    if not elems:
        return out.reshape(cam.H, cam.W, C, 2).astype(np.float32)
    tabs = _Tables(cv, elems)
    camo = cam.opaque()
    n_total = max(MIN_EDGE_SAMPLES, int(math.ceil(spp * cam.W * cam.H)))
    eps = EPS_PIX
    with dr.suspend_grad():
        acc = [[dr.zeros(mi.Float64, cam.H * cam.W) for _ in range(2)] for _ in range(C)]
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
            _splat(acc, [[mi.Float64(dL[c]) * g[j] / n_total for j in range(2)] for c in range(C)], p, active, camo)
            dr.eval(acc)  # one kernel: samples, the four radiance rays, the splat
        for c in range(C):
            for j in range(2):
                out[:, c, j] = np.array(acc[c][j])
    return out.reshape(cam.H, cam.W, C, 2).astype(np.float32)


