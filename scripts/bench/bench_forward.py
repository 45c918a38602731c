#!/usr/bin/env python3
"""Forward-render benchmark, measured in one process with alternating runs.

Prints, per example scene at equal spp and sampler:
- dr_thinlens / built-in thinlens forward time (goal <= 1.03);
- concentric vs rejection aperture: time ratio and RMSE against a high-spp
  reference at equal spp.

    python scripts/bench/bench_forward.py [--width 256 --height 192 --spp 64 --repeats 15]

Kernels are compiled (and cached on disk) by a warm-up run of each variant first;
timings are medians of alternating runs, reported as ratios.
"""
import argparse
import statistics
import sys
import time

import drjit as dr
import mitsuba as mi
import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="*", default=["tilted_plane", "spheres"])
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--focus-dist", type=float, default=5.0)
    ap.add_argument("--defocus-angle", type=float, default=2.0)
    args = ap.parse_args(argv)

    import thinlens as tl
    from thinlens.scenes import example_path
    from thinlens.camera import builtin_twin
    f, a = args.focus_dist, args.defocus_angle
    print(f"variant {mi.variant()}, {args.width}x{args.height}, {args.spp} spp, focus_dist={f}, defocus_angle={a}")
    rows = []
    for name in args.scenes:
        kw = dict(width=args.width, height=args.height, spp=args.spp)
        ours = tl.load_scene(str(example_path(name)), focus_dist=f, defocus_angle=a, **kw)
        rej = tl.load_scene(ours, aperture="rejection")
        builtin = builtin_twin(ours, "thinlens")
        cams = {"builtin": builtin, "concentric": ours, "rejection": rej}

        def timed(scene, seed):
            t = time.perf_counter()
            img = scene.integrator().render(scene, scene.sensors()[0], seed=seed, spp=args.spp)
            dr.eval(img)
            dr.sync_thread()
            return time.perf_counter() - t, np.array(img, dtype=np.float64)

        for scene in cams.values():  # warm-up: compile / load cached kernels
            timed(scene, 0)
        times = {k: [] for k in cams}
        imgs = {k: [] for k in cams}
        for r in range(args.repeats):
            order = list(cams) if r % 2 == 0 else list(cams)[::-1]
            for k in order:
                dt, img = timed(cams[k], 100 + r)
                times[k].append(dt)
                if r < 4:
                    imgs[k].append(img)
        ref = tl.render(ours, spp=args.spp * 32, seed=12345).astype(np.float64)
        err = {k: statistics.mean(float(np.sqrt(np.mean((im - ref) ** 2))) for im in imgs[k]) for k in cams}
        med = {k: statistics.median(v) for k, v in times.items()}
        row = dict(scene=name, t_builtin=med["builtin"], ratio_dr_builtin=med["concentric"] / med["builtin"],
                   ratio_rejection_concentric=med["rejection"] / med["concentric"],
                   rmse_concentric=err["concentric"], rmse_rejection=err["rejection"], rmse_builtin=err["builtin"],
                   rmse_ratio_rejection_concentric=err["rejection"] / err["concentric"])
        rows.append(row)

    print()
    print("| scene | built-in time (s) | dr_thinlens / built-in time | rejection / concentric time "
          "| RMSE concentric | RMSE rejection | RMSE rejection / concentric |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} | {r['t_builtin']:.4f} | {r['ratio_dr_builtin']:.3f} | {r['ratio_rejection_concentric']:.3f} "
              f"| {r['rmse_concentric']:.5f} | {r['rmse_rejection']:.5f} | {r['rmse_ratio_rejection_concentric']:.3f} |")
    return 0


if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
