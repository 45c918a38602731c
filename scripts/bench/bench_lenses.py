#!/usr/bin/env python3
"""Many lenses in one launch (render_lenses) against one render per lens: agreement and time.

For each example, the lenses of a blind-fit-like grid (--lenses focus values x
aperture values over the example's depths) at the coarse size (--width x
--height, --spp), rendered

- one by one with ``thinlens.render`` at one seed (what the blind grid did), and
- at once with ``thinlens.render_lenses`` at the same seed (the mosaic),

printing how far the tiles are from the renders: the tiles draw the renders'
random numbers, and only float rounding of the film position differs, which
moves a sample by about 1e-7 of the image; the largest difference is where
that moves a sample across a silhouette (one sample of spp changes: up to the
edge's contrast / spp), so the script gives the fraction of pixel values that
differ by more than 1e-4, the largest difference elsewhere, and the RMSE of
the tiles against the renders next to the RMSE between two seeds of one render, and both times in
render-equivalents: one primal render at the example's own settings
(256x192, 64 spp), the fit's unit, timed in the same run (medians of --repeats).

    python scripts/bench/bench_lenses.py [--scenes tilted_plane spheres box_wall] [--integrator direct|path]
"""
import argparse
import statistics
import sys
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="*", default=["tilted_plane", "spheres", "box_wall"])
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--height", type=int, default=48)
    ap.add_argument("--spp", type=int, default=8)
    ap.add_argument("--lenses", type=int, nargs=2, default=[12, 8], metavar=("N_FOCUS", "N_APERTURE"))
    ap.add_argument("--integrator", default=None, help="an integrator type instead of the scene's (e.g. path)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)

    import mitsuba as mi
    import numpy as np

    import thinlens as tl
    from thinlens.fitting import scene_depths
    from thinlens.scenes import example_path

    integ = mi.load_dict({"type": args.integrator}) if args.integrator else None
    print("| scene | lenses | values off by > 1e-4 | largest difference of the others | RMSE tiles - renders "
          "| RMSE between two seeds | one by one (RE) | render_lenses (RE) |")
    print("|---|---|---|---|---|---|---|---|")
    for name in args.scenes:
        full = tl.load_scene(example_path(name))
        small = tl.load_scene(example_path(name), width=args.width, height=args.height, spp=args.spp)
        depths = scene_depths(small)
        z_lo, z_hi = float(np.percentile(depths, 2)), float(np.percentile(depths, 98))
        lenses = [(float(f), float(a)) for f in np.geomspace(0.5 * z_lo, 3 * z_hi, args.lenses[0])
                  for a in np.geomspace(0.05, 20.0, args.lenses[1])]

        def one_by_one(seed):
            return np.stack([tl.render(small, focus_dist=f, defocus_angle=a, spp=args.spp, seed=seed, integrator=integ)
                             for f, a in lenses])

        def timed(fn):
            t = time.perf_counter()
            out = fn()
            return time.perf_counter() - t, out

        one_by_one(1), tl.render_lenses(small, lenses, spp=args.spp, seed=1, integrator=integ)  # compile
        tl.render(full, seed=1)
        t_seq, t_mos, t_unit = [], [], []
        for r in range(args.repeats):
            dt, seq = timed(lambda: one_by_one(7 + r))
            t_seq.append(dt)
            dt, mos = timed(lambda: tl.render_lenses(small, lenses, spp=args.spp, seed=7 + r, integrator=integ))
            t_mos.append(dt)
            t_unit.append(timed(lambda: tl.render(full, seed=r))[0])
        other = one_by_one(99)
        unit = statistics.median(t_unit)
        diff = np.abs(mos.astype(np.float64) - seq)
        off = diff > 1e-4
        rest = float(diff[~off].max()) if (~off).any() else 0.0
        rmse_tiles = float(np.sqrt(np.mean(diff ** 2)))
        rmse_seeds = float(np.sqrt(np.mean((other.astype(np.float64) - seq) ** 2)))
        print(f"| {name} | {len(lenses)} at {args.width}x{args.height}, {args.spp} spp | {off.mean():.1e} | {rest:.1g} "
              f"| {rmse_tiles:.2g} | {rmse_seeds:.3g} | {statistics.median(t_seq) / unit:.2f} "
              f"| {statistics.median(t_mos) / unit:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
