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
it is a silhouette from o), each border that shapes share listed once
(:mod:`.coincident`) -- by a stratified 1D sample along all curves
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
from .budget import budgeted_boundary_jacobian, edge_budget
from .curves import EdgeFallbackWarning
from .estimator import DEFAULT_EDGE_SPP, EDGE_SPP_RATIO, EPS_PIX, MIN_EDGE_SAMPLES, boundary_jacobian, edge_spp

__all__ = ["DEFAULT_EDGE_SPP", "EDGE_SPP_RATIO", "EPS_PIX", "MIN_EDGE_SAMPLES", "EdgeFallbackWarning",
           "boundary_jacobian", "budgeted_boundary_jacobian",
           "edge_budget", "edge_spp"]
