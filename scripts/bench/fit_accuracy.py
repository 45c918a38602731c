#!/usr/bin/env python3
"""Blind-fit accuracy on a bundled example: targets from Mitsuba's thinlens, fitted with no initial guess.

For each (focus_dist, defocus_angle) pair, renders the target with Mitsuba's
built-in thinlens at --target-spp, fits it blind with ``thinlens.fit`` and
prints the relative errors, the reported standard errors, renders and time.

    python scripts/bench/fit_accuracy.py [--scene tilted_plane] [--width 256 --height 192] [--spp 256]
                                   [--pairs 3.5,2.5 6,2 2.8,3 2.2,4]
"""
import argparse
import sys
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="tilted_plane")
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--target-spp", type=int, default=2048)
    ap.add_argument("--solver", default="levenberg-marquardt")
    ap.add_argument("--pairs", nargs="*", default=["3.5,2.5", "6,2", "2.8,3", "2.2,4"])
    ap.add_argument("--interior-too", action="store_true",
                    help="also fit each target with interior-only derivatives (edges=False), for comparison")
    args = ap.parse_args(argv)

    import mitsuba as mi
    import numpy as np

    import thinlens as tl
    from thinlens.cli import parse_pair
    from thinlens.scenes import example_path
    from thinlens.camera import builtin_twin

    pairs = [parse_pair(p, "--pairs") for p in args.pairs]
    scene = tl.load_scene(example_path(args.scene), width=args.width, height=args.height, spp=args.spp)
    print(f"{args.scene} {args.width}x{args.height}; targets: Mitsuba thinlens at {args.target_spp} spp; "
          f"blind fits at {args.spp} spp ({args.solver})", flush=True)
    rows = []
    for f, a in pairs:
        tl.set_lens(scene, focus_dist=f, defocus_angle=a)
        target = np.array(mi.render(builtin_twin(scene), spp=args.target_spp, seed=4242), dtype=np.float32)
        tl.set_lens(scene, focus_dist=10.0, defocus_angle=0.0)
        for edges in ((True, False) if args.interior_too else (True,)):
            t0 = time.perf_counter()
            r = tl.fit(scene, target, spp=args.spp, solver=args.solver, progress=False, edges=edges)
            rows.append((f, a, r, time.perf_counter() - t0, edges))
            print(f"  ({f:g}, {a:g}) {'full' if edges else 'interior only'}: focus_dist {100 * (r.focus_dist / f - 1):+.3f}% (stderr {100 * r.focus_dist_stderr / f:.3f}%), "
                  f"defocus_angle {100 * (r.defocus_angle / a - 1):+.3f}% (stderr {100 * r.defocus_angle_stderr / a:.3f}%), "
                  f"converged {r.converged}, {r.renders} renders, {rows[-1][3]:.0f} s", flush=True)
    print()
    print("| truth (focus_dist, defocus_angle) | derivatives | focus_dist error (stderr) | defocus_angle error (stderr) "
          "| converged | renders | seconds | warnings |")
    print("|---|---|---|---|---|---|---|---|")
    for f, a, r, dt, edges in rows:
        print(f"| ({f:g}, {a:g}) | {'with edges' if edges else 'interior only'} | {100 * (r.focus_dist / f - 1):+.2f}% ({100 * r.focus_dist_stderr / f:.2f}%) | "
              f"{100 * (r.defocus_angle / a - 1):+.2f}% ({100 * r.defocus_angle_stderr / a:.2f}%) | {r.converged} | "
              f"{r.renders} | {dt:.0f} | {len(r.warnings)} |")
    return 0


if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
