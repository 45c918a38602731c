"""One entry per discontinuity: curves that two shapes share (coincident segments, circles and spheres) merged.

The boundary term samples each candidate curve and adds the radiance jump
across it: a curve listed twice adds the jump twice. Shapes that meet along a
border list it once each: a mesh split by material (Blender exports one mesh
per material), two ground meshes of two colours, a floor rectangle meeting a
wall's border, a cylinder capped by disks, a mesh decal on a rectangle's
border. Without the merge, the "ad" Jacobian on the Cycles scene
(``tests/data/cycles``: two ground meshes sharing their borders) is about
twice the finite differences (docs/edges.md, "Shared borders").

Segments (rows p0, p1, na, nb, flag of :class:`thinlens.edges.curves._Curves`)
are merged where they are collinear and overlap: each stretch covered by one
segment keeps that segment's row, each stretch covered by two or more becomes
one row with flag 1 (always a candidate: two or more surfaces meet there) and
no normals. Circles and spheres are merged where equal.
"""
from __future__ import annotations

import numpy as np

#: Two curves coincide where they lie within REL_TOL times the curves' extent of each other.
REL_TOL = 1e-6
#: The grouping's cell, relative (directions: absolute); candidates in a cell are then compared to REL_TOL.
CELL = 1e-4


def row_labels(keys: np.ndarray) -> np.ndarray:
    """Labels 0..m-1 of the distinct rows of the integer array ``keys`` (n, d), in their lexicographic order:
    ``np.unique(keys, axis=0, return_inverse=True)[1]``, by a lexsort of the columns (unique's structured
    sort was most of the merge's time on a 13k-segment scene: 0.065 s a call, 0.028 s with this)."""
    keys = np.asarray(keys).reshape(len(keys), -1)
    if len(keys) == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.lexsort(keys.T[::-1])
    ordered = keys[order]
    new = np.ones(len(keys), dtype=np.int64)
    new[1:] = np.any(ordered[1:] != ordered[:-1], axis=1)
    labels = np.empty(len(keys), dtype=np.int64)
    labels[order] = np.cumsum(new) - 1
    return labels


def _components(labels_a: np.ndarray, labels_b: np.ndarray) -> np.ndarray:
    """Connected components of items linked when they share a label in either labelling: (n,) component ids."""
    comp = np.arange(len(labels_a))
    while True:
        old = comp
        for lab in (labels_a, labels_b):
            low = np.full(lab.max() + 1, len(comp))
            np.minimum.at(low, lab, comp)
            comp = low[lab]
        comp = np.minimum(comp, comp[comp])
        if np.array_equal(comp, old):
            return np.unique(comp, return_inverse=True)[1].ravel()


def _near_groups(keys: np.ndarray, cell: np.ndarray) -> np.ndarray:
    """Group ids of rows of ``keys`` (n, d) whose values may lie within a tolerance far below ``cell``:
    the same cell of a grid, or of that grid shifted by half a cell (a pair that straddles one grid's cell
    border in some coordinate does not straddle the other's there)."""
    labs = [row_labels(np.floor(keys / cell + s).astype(np.int64)) for s in (0.0, 0.5)]
    return _components(*labs)


def _lines(p0: np.ndarray, p1: np.ndarray):
    """Each segment's unit direction (sign fixed by its largest component), the foot of its line nearest the
    origin, and its end parameters along that direction (lo <= hi)."""
    d = p1 - p0
    u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    big = np.argmax(np.abs(u), axis=1)
    u *= np.sign(u[np.arange(len(u)), big])[:, None]
    t0, t1 = np.einsum("ij,ij->i", p0, u), np.einsum("ij,ij->i", p1, u)
    foot = p0 - t0[:, None] * u
    return u, foot, np.minimum(t0, t1), np.maximum(t0, t1)


def merge_segments(rows: np.ndarray, scale: float) -> np.ndarray:
    """Segment rows (n, 13) with every stretch that two or more rows cover listed once (see the module)."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 13)
    if len(rows) < 2:
        return rows
    tol = REL_TOL * scale
    u, foot, lo, hi = _lines(rows[:, 0:3], rows[:, 3:6])
    group = _near_groups(np.concatenate([u, foot / scale], axis=1), np.full(6, CELL))
    # Only groups where some interval starts before an earlier one (in the group) ends can overlap.
    order = np.lexsort((lo, group))
    g, l, h = group[order], lo[order], hi[order]
    span = np.ptp(np.concatenate([lo, hi])) + 1.0
    run = np.maximum.accumulate(h - lo.min() + g * 2 * span) - g * 2 * span + lo.min()  # running max per group
    overlap = np.zeros(len(g), bool)
    overlap[1:] = (g[1:] == g[:-1]) & (l[1:] < run[:-1] - tol)
    busy = np.unique(g[overlap])
    if len(busy) == 0:
        return rows
    touched = np.isin(group, busy)
    out = [rows[~touched]]
    for gid in busy:
        members = np.flatnonzero(group == gid)
        for line in _collinear(members, rows[:, 0:3], rows[:, 3:6], u, tol):
            out.append(_merge_line(rows[line], u[line[0]], tol))
    return np.concatenate(out, axis=0)


def _collinear(members: np.ndarray, p0, p1, u, tol) -> list:
    """``members`` split into sets on one line each (both ends within ``tol`` of the set's first segment's line):
    a grid cell may hold near, distinct lines."""
    sets, left = [], np.asarray(members)
    while len(left):
        ref = left[0]
        dist = np.maximum(*(np.linalg.norm(np.cross(p[left] - p0[ref], u[ref]), axis=1) for p in (p0, p1)))
        same = dist <= tol
        sets.append(left[same])
        left = left[~same]
    return sets


def _merge_line(rows, u, tol) -> np.ndarray:
    """Rows of collinear segments (along ``u``), with each stretch listed once: the stretches between the sorted,
    merged ends, each kept with its one covering row's data or, where covered twice or more, as a flag-1 row."""
    t0, t1 = rows[:, 0:3] @ u, rows[:, 3:6] @ u  # along one direction: rows that share an end share its t
    lo, hi = np.minimum(t0, t1), np.maximum(t0, t1)
    cuts = np.sort(np.concatenate([lo, hi]))
    cuts = cuts[np.concatenate([[True], np.diff(cuts) > tol])]
    pieces = []  # (a, b, owner: row index, or -1 for a shared stretch)
    for a, b in zip(cuts[:-1], cuts[1:]):
        cover = np.flatnonzero((lo <= a + tol) & (hi >= b - tol))
        if len(cover) == 0:
            continue
        owner = int(cover[0]) if len(cover) == 1 else -1
        if pieces and pieces[-1][2] == owner and abs(pieces[-1][1] - a) <= tol:
            pieces[-1][1] = b
        else:
            pieces.append([a, b, owner])
    out = []
    for a, b, owner in pieces:
        src = rows[owner if owner >= 0 else int(np.argmax(hi - lo))]
        p0, p1 = src[0:3], src[3:6]
        t0, t1 = float(p0 @ u), float(p1 @ u)
        at = lambda t: p0 + (t - t0) / (t1 - t0) * (p1 - p0)  # noqa: E731 (on the row's own segment)
        ends = (at(a), at(b)) if t0 < t1 else (at(b), at(a))
        row = src.copy() if owner >= 0 else np.concatenate([np.zeros(12), [1.0]])
        row[0:3], row[3:6] = ends
        out.append(row)
    return np.asarray(out).reshape(-1, 13)


def unique_rows(rows: np.ndarray, scale_cols: np.ndarray) -> np.ndarray:
    """Indices of ``rows`` (n, d) to keep: the first of each set equal to REL_TOL x ``scale_cols`` (d,)."""
    rows = np.asarray(rows, dtype=np.float64)
    if len(rows) < 2:
        return np.arange(len(rows))
    group = _near_groups(rows / scale_cols, np.full(rows.shape[1], CELL))
    keep = []
    for gid in np.unique(group):
        members = np.flatnonzero(group == gid)
        while len(members):
            ref = members[0]
            keep.append(ref)
            same = np.all(np.abs(rows[members] - rows[ref]) <= REL_TOL * scale_cols, axis=1)
            members = members[~same]
    return np.sort(np.asarray(keep, dtype=np.int64))


def _extent(cv) -> float:
    """The largest coordinate of ``cv``'s curves (camera space): the tolerances' scale."""
    pts = [np.abs(np.asarray(cv.segs)[:, :6]).max()] if len(cv.segs) else []
    pts += [np.abs(np.concatenate(c)).max() for c in cv.circles]
    pts += [np.abs(c).max() + r for c, r in cv.spheres]
    return max(pts + [1e-12])


def merge_coincident(cv) -> None:
    """Merge ``cv``'s (:class:`_Curves`) coincident segments, circles and spheres in place (see the module)."""
    scale = _extent(cv)
    if len(cv.segs) > 1:
        cv.segs = list(merge_segments(np.asarray(cv.segs), scale))
    if len(cv.circles) > 1:
        # A circle (centre c, axes e1, e2) is the set c + E^(1/2) S^1 with E = e1 e1^T + e2 e2^T: equal
        # circles have equal c and E, whatever their parametrisation's phase.
        keys = np.array([np.concatenate([c, np.outer(e1, e1).ravel() + np.outer(e2, e2).ravel()])
                         for c, e1, e2 in cv.circles])
        cols = np.concatenate([np.full(3, scale), np.full(9, scale * scale)])
        cv.circles = [cv.circles[i] for i in unique_rows(keys, cols)]
    if len(cv.spheres) > 1:
        keys = np.array([np.concatenate([c, [r]]) for c, r in cv.spheres])
        cv.spheres = [cv.spheres[i] for i in unique_rows(keys, np.full(4, scale))]
