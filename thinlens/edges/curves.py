"""The scene's candidate discontinuity curves in camera space: sphere rims, disk, rectangle and cylinder
borders, a mesh's non-flat, seam and boundary edges (numpy, float64); borders shapes share, once."""
from __future__ import annotations

import collections
import hashlib
import threading

import mitsuba as mi
import numpy as np

from ..sensor import _matrix
from .coincident import merge_coincident, row_labels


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
        self.segs.extend(_mesh_edges(V, F, has_normals).rows(lens_r))


class _MeshEdges:
    """A mesh's welded edges in camera space, before the lens: seg-table rows (p0, p1, na, nb, flag), one per
    welded edge group, which are kept at every lens, and what the silhouette test from the lens needs
    (vectorised over the edges: a Python loop cost ~1 s per 20k triangles).

    flag: 0 = a candidate only where a silhouette from o, 1 = always, 2 = unless hidden (both
    faces away from o, closed mesh). Boundary (or non-manifold) edges: always.
    """

    def __init__(self, V: np.ndarray, F: np.ndarray, has_normals: bool):
        # Weld vertices by position: meshes split vertices at normal/uv seams (e.g. the cube).
        scale = max(1e-12, float(np.abs(V).max()))
        key = np.round(V / (scale * 1e-7)).astype(np.int64)
        weld = row_labels(key)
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
        count = np.bincount(np.cumsum(new) - 1)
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
        p0, p1 = Vw[e[first, 0]], Vw[e[first, 1]]
        second = np.minimum(first + 1, len(e) - 1)
        boundary = count != 2
        na, nb = fn[fid[first]], fn[fid[second]]
        seam = np.any(eo[first] != eo[second], axis=1)
        flat = np.einsum("ij,ij->i", na, nb) > 1.0 - 1e-6
        always = seam | (not has_normals) & ~flat
        inside = flat & ~seam  # a flat patch's inside: nothing
        flag = np.where(boundary, 1.0, np.where(always, 2.0 if closed else 1.0, 0.0))
        normals = np.where(boundary[:, None], 0.0, np.concatenate([na, nb], axis=1))
        self.all = np.concatenate([p0, p1, normals, flag[:, None]], axis=1)
        self.kept = boundary | (~inside & always)
        self.tested = ~self.kept & ~inside  # kept where the lens may see both faces' sides
        # n.(x - o) over |o| <= lens_r ranges over n.x -+ lens_r |n_xy|
        self.sa, self.sb = np.einsum("ij,ij->i", na, p0), np.einsum("ij,ij->i", nb, p0)
        self.ha, self.hb = np.hypot(na[:, 0], na[:, 1]), np.hypot(nb[:, 0], nb[:, 1])

    def rows(self, lens_r: float) -> list:
        """The rows that can be discontinuities from some lens point within ``lens_r`` of the centre."""
        ra, rb = lens_r * self.ha, lens_r * self.hb
        maybe_sil = ~(((self.sa - ra > 0) & (self.sb - rb > 0)) | ((self.sa + ra < 0) & (self.sb + rb < 0)))
        return list(self.all[self.kept | (self.tested & maybe_sil)])


#: Meshes' edge tables and scenes' merged curves kept, keyed by their content (a digest of the arrays
#: they are built from): a fit calls the edge term at one pose many times. Each cache holds at most
#: CACHE_BYTES of arrays (the four meshes of ``suite.meshes``, 185k triangles, take 37 MB), the least
#: recently used going first.
CACHE_BYTES = 256 << 20
_MESHES: collections.OrderedDict = collections.OrderedDict()
_MERGED: collections.OrderedDict = collections.OrderedDict()


def _digest(*arrays) -> bytes:
    h = hashlib.blake2b(digest_size=20)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype, a.shape)).encode())
        h.update(a.tobytes())
    return h.digest()


def _nbytes(value) -> int:
    """The bytes of the numpy arrays a cached value holds (directly, or in its lists and tuples)."""
    def size(x):
        if isinstance(x, np.ndarray):
            return x.nbytes
        if isinstance(x, (list, tuple)):
            return sum(size(y) for y in x)
        return 0
    return sum(size(v) for v in vars(value).values())


_LOCK = threading.Lock()  # the fit's renderer calls come on JAX's callback threads


def _cached(cache, key, build):
    with _LOCK:
        if key in cache:
            cache.move_to_end(key)
            return cache[key][0]
        value = build()
        cache[key] = (value, _nbytes(value))
        while len(cache) > 1 and sum(n for _, n in cache.values()) > CACHE_BYTES:
            cache.popitem(last=False)
        return value


def _mesh_edges(V: np.ndarray, F: np.ndarray, has_normals: bool) -> _MeshEdges:
    return _cached(_MESHES, _digest(V, F, np.array([has_normals])), lambda: _MeshEdges(V, F, has_normals))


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


def untraced_shapes(scene) -> list[str]:
    """The shapes :func:`_scene_curves` skips (their outlines get no boundary term), named, without building
    any curve."""
    T, eye = mi.ShapeType, np.eye(4)
    out = []
    for sh in scene.shapes():
        st = sh.shape_type()
        ok = (st in (T.Disk, T.Rectangle, T.Mesh) or (st == T.Sphere and _add_sphere(_Curves(), sh, eye))
              or (st == T.Cylinder and _add_cylinder(_Curves(), sh, eye)))
        if not ok:
            out.append(_shape_name(sh))
    return out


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
    return _merged(cv), skipped


def _merged(cv: _Curves) -> _Curves:
    """``cv`` with the borders shapes share listed once (:func:`merge_coincident`), kept by its content:
    the same object for the same curves (its readers do not change it)."""
    arrays = [np.asarray(cv.segs, dtype=np.float64).reshape(-1, 13),
              np.array([np.concatenate([c, [r]]) for c, r in cv.spheres]).reshape(-1, 4),
              np.array([np.concatenate(c) for c in cv.circles]).reshape(-1, 9),
              np.asarray(cv.cylinders, dtype=np.float64).reshape(-1, 21)]

    def build():
        merge_coincident(cv)  # shapes that meet along a border list it once each
        return cv
    return _cached(_MERGED, _digest(*arrays), build)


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
