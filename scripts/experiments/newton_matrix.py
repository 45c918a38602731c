#!/usr/bin/env python3
"""Newton's matrix against the estimating equation's derivative, and the stderrs each gives as the sandwich's bread.

The fit's final stage solves g = J_b^T r_a + J_a^T r_b = 0 with Newton's
matrix A = J_a^T J_b + J_b^T J_a, and its covariance is the sandwich
A^-1 V A^-1. The derivative of g is A only where the target is the renders'
own image; where it departs from them, the residual times the image's
curvature adds to it. For a case of ``thinlens.suite`` (its target filter
rendered where given), this script finds the root of g under one pair of
seeds (Newton with A, six steps from the truth), measures the derivative H
there by central differences of g under the same seeds (steps of 0.4% of
each parameter), and prints A, H and the stderrs from the fit's own sandwich
(cluster jackknife) with A, and with the bread H (H^-1 A cov A H^-1).

    python scripts/experiments/newton_matrix.py [--case cycles_bh] [--seed 0] [--spp 256]
"""
import argparse
import sys

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", default="cycles_bh")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--spp", type=int, default=256)
    args = ap.parse_args(argv)
    from thinlens import suite
    from thinlens.bridge import Renderer
    from thinlens.camera import with_target_filter
    from thinlens.fitting.checks import _Problem
    from thinlens.fitting.config import FitConfig
    from thinlens.fitting.level import Level
    from thinlens.fitting.scene import choose_integrator
    from thinlens.fitting.uncertainty import _pair_arrays, covariance_of_pair
    c = suite.case(args.case)
    scene, target, _ = suite.scene_and_target(c)
    if c.target_filter not in (None, "estimate"):
        scene = with_target_filter(scene, c.target_filter)
    p = _Problem.make(scene, target, init=None, spp=args.spp, max_spp=None, solver="levenberg-marquardt", mask=None,
                      exposure="fit", config=FitConfig())
    renderer = Renderer(p.scene, integrator=choose_integrator(p.scene)[0], edges=True, method="ad")
    level = Level(p.scene, p.target, p.weight, 1, True)

    def g_and_a(lens):
        (ia, ja), (ib, jb) = (renderer.jacobian(*lens, k + args.seed, args.spp) for k in (1000, 2000))
        imgs = np.stack([ia, ib])
        arrays = _pair_arrays(np.stack([ja, jb]), imgs, level.target, level.weight, gain=level.gain(imgs))
        Ja, Jb, ra, rb = arrays
        A = np.einsum("hwck,hwcl->kl", Ja, Jb)
        return np.einsum("hwck,hwc->k", Jb, ra) + np.einsum("hwck,hwc->k", Ja, rb), A + A.T, arrays

    lens = np.array(c.truth, dtype=np.float64)
    for _ in range(6):
        g, A, _ = g_and_a(lens)
        lens = lens - np.linalg.solve(A, g)
    g, A, arrays = g_and_a(lens)
    H = np.zeros((2, 2))
    for i in range(2):
        e = np.zeros(2)
        e[i] = 0.004 * lens[i]
        H[:, i] = (g_and_a(lens + e)[0] - g_and_a(lens - e)[0]) / (2 * e[i])
    cov, _ = covariance_of_pair(*arrays, step=np.zeros(2))
    M = np.linalg.solve(H, A)
    cov_h = M @ cov @ M.T
    print(f"{args.case}, seed {args.seed}, {args.spp} spp: root {lens.round(5).tolist()} (error "
          + " / ".join(f"{100 * (v / t - 1):+.3f}%" for v, t in zip(lens, c.truth)) + ")")
    print(f"  A = {A.round(1).tolist()}, H = {H.round(1).tolist()} (rows: focus_dist, defocus_angle)")
    print("  stderr with A: " + " / ".join(f"{100 * s / v:.3f}%" for s, v in zip(np.sqrt(np.diag(cov)), lens))
          + "; with H: " + " / ".join(f"{100 * s / v:.3f}%" for s, v in zip(np.sqrt(np.abs(np.diag(cov_h))), lens)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
