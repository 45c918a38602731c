#!/usr/bin/env python3
"""Coverage of the fit's 95% intervals and its spread against the Cramér–Rao bound.

Over --draws independent noise draws of one target (Mitsuba's built-in
thinlens at --target-spp, seed k), fit each (from a start near the truth, at
--spp) and report:

- coverage: the fraction of draws whose interval estimate ± 1.96·stderr holds
  the truth (goal >= 90% for the nominal 95%);
- the spread (standard deviation) of the estimates against the mean reported
  stderr;
- the Cramér–Rao bound sigma^2 (J^T J)^-1 with J the noise-free Jacobian at the
  truth (rendered at --ref-spp) and sigma^2 the per-pixel variance of the fit's
  final residual at the truth (the mean of its two independent --spp renders,
  minus the target); the ratio spread / CRLB (>= 1; 1 is an efficient
  estimator for white noise).

    python scripts/experiments/coverage.py [--draws 20] [--width 64 --height 48] [--spp 64] [--target-spp 64] [--plain-sandwich]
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
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--height", type=int, default=48)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--target-spp", type=int, default=64)
    ap.add_argument("--ref-spp", type=int, default=1024)
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--solver", default="levenberg-marquardt")
    ap.add_argument("--plain-sandwich", action="store_true",
                    help="stderr from the plain cluster sandwich instead of the cluster jackknife (for comparison)")
    args = ap.parse_args(argv)

    import mitsuba as mi
    import numpy as np

    import thinlens as tl
    from thinlens.scenes import example_path
    from thinlens.camera import builtin_twin

    config = tl.FitConfig(jackknife=not args.plain_sandwich)

    truth = np.array([args.focus_dist, args.defocus_angle])
    scene = tl.load_scene(example_path(args.scene), width=args.width, height=args.height, spp=args.spp)
    tl.set_lens(scene, focus_dist=truth[0], defocus_angle=truth[1])
    twin = builtin_twin(scene)
    init = (truth[0] * 1.05, truth[1] * 0.95)
    print(f"{args.scene} {args.width}x{args.height}; targets: Mitsuba thinlens at {args.target_spp} spp; "
          f"fits at {args.spp} spp from {init}; {args.draws} draws; solver {args.solver}", flush=True)
    est, se, sig2 = [], [], []
    t0 = time.perf_counter()
    for k in range(args.draws):
        target = np.array(mi.render(twin, spp=args.target_spp, seed=10_000 + k), dtype=np.float64)
        r = tl.fit(scene, target, init=init, spp=args.spp, solver=args.solver, seed=20_000 + k, progress=False,
                   config=config)
        est.append((r.focus_dist, r.defocus_angle))
        se.append((r.focus_dist_stderr, r.defocus_angle_stderr))
        at_truth = 0.5 * sum(tl.render(scene, focus_dist=truth[0], defocus_angle=truth[1], spp=args.spp,
                                       seed=30_000 + 2 * k + j).astype(np.float64) for j in (0, 1))
        sig2.append(float(np.mean((at_truth - target) ** 2)))
        print(f"  draw {k:2d}: focus_dist {r.focus_dist:.4f} ± {r.focus_dist_stderr:.4f}, "
              f"defocus_angle {r.defocus_angle:.4f} ± {r.defocus_angle_stderr:.4f}"
              f"{'' if r.converged else ' (not converged)'}", flush=True)
    est, se = np.array(est), np.array(se)
    _, J = tl.jacobian(scene, focus_dist=truth[0], defocus_angle=truth[1], spp=args.ref_spp, seed=99)
    J = J.reshape(-1, 2).astype(np.float64)
    crlb = np.sqrt(np.diag(np.mean(sig2) * np.linalg.inv(J.T @ J)))
    covered = np.abs(est - truth) <= 1.96 * se
    spread = est.std(axis=0, ddof=1)
    print()
    print("| parameter | truth | mean estimate | bias / se(mean) | spread (sd) | mean stderr | CRLB | spread / CRLB "
          "| coverage of 95% intervals |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i, name in enumerate(("focus_dist", "defocus_angle")):
        bias_z = (est[:, i].mean() - truth[i]) / (spread[i] / math.sqrt(len(est)))
        print(f"| {name} | {truth[i]:g} | {est[:, i].mean():.4f} | {bias_z:+.2f} | {spread[i]:.4f} | "
              f"{se[:, i].mean():.4f} | {crlb[i]:.4f} | {spread[i] / crlb[i]:.2f} | "
              f"{100 * covered[:, i].mean():.0f}% ({int(covered[:, i].sum())}/{len(est)}) |")
    print(f"\n{len(est)} fits in {time.perf_counter() - t0:.0f} s")
    return 0 if covered.mean(axis=0).min() >= 0.9 else 1


if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
