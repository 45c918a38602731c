"""How many edge samples the AD Jacobian's boundary term draws: its noise against the interior term's.

The AD Jacobian is the sum of two independent estimates, the interior term
(``spp`` samples a pixel) and the boundary term (``n`` edge samples a pixel).
With per-sample variances V_i and V_e (summed over the pixels) and an edge
sample costing ``EDGE_COST`` interior samples, the noise V_i/spp + V_e/n at a
given cost is least at

    n = spp * sqrt(V_e / (V_i * EDGE_COST)).

:func:`edge_budget` reads V_i from the interior term's samples and V_e from
a pilot boundary term at ``EDGE_SPP_RATIO * spp``. The budget is the level
pilot * LEVEL^k nearest to n in log (the estimator compiles a kernel per
budget: a few levels keep them cached). Above the pilot's,
:func:`budgeted_boundary_jacobian` (what :func:`thinlens.render.jacobian`
calls) draws the boundary term again at it, from seeds of its own: the pilot
only decides, so the estimate stays unbiased. Scenes whose derivative lives
in their edges (flat colours, emitters, the Blender scene) get many more
edge samples; textured and shaded ones keep the pilot. Derivation and
measurements: docs/edges.md, "Budget".
"""
from __future__ import annotations

import math
import warnings

import mitsuba as mi
import numpy as np

from .curves import EdgeFallbackWarning
from .estimator import boundary_jacobian, edge_samples, edge_spp

#: An edge sample's cost in interior samples (four radiance rays against one path with two tangents):
#: measured 0.8-4.0 on the Jacobian scenes (docs/edges.md, "Budget"); the budget goes as its inverse root.
EDGE_COST = 2.0
#: The most edge samples a pixel, in multiples of spp.
MAX_EDGE_SPP_RATIO = 4.0
#: Budgets are the pilot's times a power of LEVEL.
LEVEL = 4.0


def relative_noise(var: np.ndarray, n: float, jac: np.ndarray) -> np.ndarray:
    """Per-sample variance over the squared norm, per parameter: var (H, W, 2) of pixel estimates from
    ``n`` samples a pixel, jac (H, W, C, 2)."""
    norm2 = (jac.sum(axis=2, dtype=np.float64) ** 2).sum(axis=(0, 1))
    return np.where(norm2 > 0, var.sum(axis=(0, 1)) * n / np.where(norm2 > 0, norm2, 1.0), 0.0)


def edge_budget(spp: float, interior_var: np.ndarray, pilot_var: np.ndarray, pilot_spp: float,
                jac: np.ndarray) -> float:
    """Edge samples a pixel for the boundary term: the pilot's ``pilot_spp``, or more where its noise says so.

    ``interior_var``, ``pilot_var``: (H, W, 2) variances of the pixels' channel sums of the interior term
    (``spp`` samples) and of the pilot boundary term; ``jac``: their sum, (H, W, C, 2), whose norm makes
    the two parameters' noises comparable.
    """
    v_i = relative_noise(interior_var, spp, jac).sum()
    v_e = relative_noise(pilot_var, pilot_spp, jac).sum()
    if v_e <= 0:
        return pilot_spp
    room = MAX_EDGE_SPP_RATIO * spp / pilot_spp
    cap = math.floor(math.log(room, LEVEL) + 1e-9) if room > 1 else 0
    k = cap if v_i <= 0 else math.floor(math.log(v_e / (v_i * EDGE_COST), LEVEL ** 2)
                                        + math.log(spp / pilot_spp, LEVEL) + 0.5)
    k = min(max(k, 0), cap)
    return pilot_spp * LEVEL ** k


def budgeted_boundary_jacobian(scene, sensor, integrator, spp: int, seed: int, interior: np.ndarray,
                               interior_var: np.ndarray | None) -> np.ndarray:
    """The boundary term for an interior term of ``spp`` samples a pixel: the pilot at :func:`edge_spp`, or,
    where its noise against the interior term's (``interior``, ``interior_var``; None: not known) calls for
    more, drawn anew at :func:`edge_budget`'s count from seeds of its own."""
    pilot_spp = edge_spp(spp)
    if interior_var is None:
        return boundary_jacobian(scene, sensor, spp=pilot_spp, seed=seed, integrator=integrator)
    pilot, pilot_var = boundary_jacobian(scene, sensor, spp=pilot_spp, seed=seed, integrator=integrator,
                                         variance=True)
    H, W = interior.shape[:2]
    pilot_spp = edge_samples(pilot_spp, W, H) / (W * H)  # what the pilot drew
    n = edge_budget(spp, interior_var, pilot_var, pilot_spp, interior + pilot)
    if n == pilot_spp:
        return pilot
    with warnings.catch_warnings():  # the pilot has said which shapes it does not trace
        warnings.simplefilter("ignore", EdgeFallbackWarning)
        return boundary_jacobian(scene, sensor, spp=n, seed=int(mi.sample_tea_32(seed & 0xFFFFFFFF, 0x0ED6E)[0]),
                                 integrator=integrator)
