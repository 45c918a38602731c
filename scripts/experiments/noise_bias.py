#!/usr/bin/env python3
"""The noise-bias experiment: plain L2 on a noisy render against thinlens's corrected fit.

A render at few spp has variance that grows with the aperture, so minimising
the plain L2 loss |I_spp(theta) - T|^2 prefers less blur. This script fits the
same nearly noise-free target (Mitsuba's built-in thinlens at --target-spp)
from a start near the truth, over several Monte Carlo seeds:

- before: ``fit(..., unbiased=False)``: Levenberg–Marquardt on the plain L2
  loss with the exact derivative of the noisy render;
- after: ``fit(...)`` (default): for least squares, Newton on the estimating
  equation J_b^T r_a + J_a^T r_b = 0 of two independent renders (each
  residual with the other's Jacobian); for BFGS, the corrected loss;

for each solver given, and prints the mean relative error of each parameter
with its standard error over seeds (a bias shows as a mean many standard
errors from zero).

    python scripts/experiments/noise_bias.py [--spp 64] [--seeds 6] [--width 96 --height 72]
"""
import argparse
import math
import sys
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="tilted_plane")
    ap.add_argument("--focus-dist", type=float, default=3.5)
    ap.add_argument("--defocus-angle", type=float, default=2.5)
    ap.add_argument("--width", type=int, default=96)
    ap.add_argument("--height", type=int, default=72)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--target-spp", type=int, default=4096)
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--solvers", nargs="*", default=["levenberg-marquardt", "bfgs"])
    args = ap.parse_args(argv)

    import mitsuba as mi
    import numpy as np

    import thinlens as tl
    from thinlens.scenes import example_path
    from thinlens.camera import builtin_twin

    truth = (args.focus_dist, args.defocus_angle)
    scene = tl.load_scene(example_path(args.scene), width=args.width, height=args.height, spp=args.spp)
    tl.set_lens(scene, focus_dist=truth[0], defocus_angle=truth[1])
    target = np.array(mi.render(builtin_twin(scene), spp=args.target_spp, seed=777), dtype=np.float32)
    init = (truth[0] * 1.08, truth[1] * 0.9)
    print(f"{args.scene} {args.width}x{args.height}, fit at {args.spp} spp, target: Mitsuba thinlens at "
          f"{args.target_spp} spp, truth focus_dist={truth[0]}, defocus_angle={truth[1]}, init={init}, "
          f"{args.seeds} seeds")
    rows = []
    for solver in args.solvers:
        for label, unbiased in (("before (plain L2)", False), ("after (thinlens)", True)):
            errs = []
            t0 = time.perf_counter()
            for s in range(args.seeds):
                r = tl.fit(scene, target, init=init, spp=args.spp, solver=solver, seed=1000 + s, progress=False,
                           unbiased=unbiased)
                errs.append((r.focus_dist / truth[0] - 1, r.defocus_angle / truth[1] - 1))
            dt = (time.perf_counter() - t0) / args.seeds
            e = np.array(errs) * 100
            mean, se = e.mean(0), e.std(0, ddof=1) / math.sqrt(len(e))
            rows.append((solver, label, mean, se, dt))
            print(f"  {solver:20s} {label:18s} focus_dist {mean[0]:+6.2f}% ± {se[0]:.2f}   "
                  f"defocus_angle {mean[1]:+6.2f}% ± {se[1]:.2f}   ({dt:.1f} s per fit)", flush=True)
    print()
    print("| solver | loss | focus_dist error (mean ± se over seeds) | defocus_angle error | s per fit |")
    print("|---|---|---|---|---|")
    for solver, label, mean, se, dt in rows:
        print(f"| {solver} | {label} | {mean[0]:+.2f}% ± {se[0]:.2f} | {mean[1]:+.2f}% ± {se[1]:.2f} | {dt:.1f} |")
    return 0


if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
