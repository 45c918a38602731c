#!/usr/bin/env python3
"""The main job on a bundled example: a "photo" from Mitsuba's own thinlens, fitted blind.

1. Renders a target of ``examples/tilted_plane.xml`` with Mitsuba's built-in
   ``thinlens`` at known focus_dist/defocus_angle (standing in for a photo).
2. Fits it blind with ``thinlens.fit`` (grid search, Levenberg–Marquardt at a
   coarse level, then Newton on the unbiased estimating equation at full
   resolution), from the scene alone: no initial guess.
3. Prints truth against estimate ± stderr; writes target.exr, fit.exr,
   fit.json and fit.png under out/demo/.
"""
import argparse
import sys
import time
from pathlib import Path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="tilted_plane")
    ap.add_argument("--focus-dist", type=float, default=3.5)
    ap.add_argument("--defocus-angle", type=float, default=2.5)
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--target-spp", type=int, default=2048)
    ap.add_argument("--spp", type=int, default=64, help="final-stage spp of the fit")
    ap.add_argument("--out", default="out/demo")
    args = ap.parse_args(argv)

    import mitsuba as mi
    import numpy as np

    import thinlens as tl
    from thinlens.plots import plot_fit
    from thinlens.scenes import example_path
    from thinlens.camera import builtin_twin

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    scene = tl.load_scene(example_path(args.scene), width=args.width, height=args.height, spp=args.spp)
    tl.set_lens(scene, focus_dist=args.focus_dist, defocus_angle=args.defocus_angle)
    photo_cam = builtin_twin(scene, "thinlens")  # Mitsuba's C++ thinlens, same pose/fov/film
    target = np.array(mi.render(photo_cam, spp=args.target_spp, seed=2024), dtype=np.float32)
    tl.write_exr(out / "target.exr", target, dict(focus_dist=args.focus_dist, defocus_angle=args.defocus_angle,
                                                   spp=args.target_spp, seed=2024, renderer="mitsuba thinlens"))
    print(f"target: {args.scene} {args.width}x{args.height}, Mitsuba thinlens at focus_dist={args.focus_dist}, "
          f"defocus_angle={args.defocus_angle} deg, {args.target_spp} spp ({time.perf_counter() - t0:.1f} s)")

    tl.set_lens(scene, focus_dist=10.0, defocus_angle=0.0)  # forget the truth: the fit starts blind
    r = tl.fit(scene, tl.read_image(out / "target.exr"), spp=args.spp, progress=sys.stderr.isatty())
    r.to_json(out / "fit.json")
    tl.write_exr(out / "fit.exr", tl.render(scene, focus_dist=r.focus_dist, defocus_angle=r.defocus_angle,
                                            spp=256, seed=1),
                 dict(focus_dist=r.focus_dist, defocus_angle=r.defocus_angle, spp=256, seed=1))
    plot_fit(scene, target, r, out / "fit.png")
    print()
    print(f"{'':14s} {'truth':>10s} {'estimate':>12s} {'stderr':>9s} {'error':>8s}")
    for name, truth, est, se in (("focus_dist", args.focus_dist, r.focus_dist, r.focus_dist_stderr),
                                 ("defocus_angle", args.defocus_angle, r.defocus_angle, r.defocus_angle_stderr)):
        print(f"{name:14s} {truth:10.4f} {est:12.4f} {se:9.4f} {100 * (est / truth - 1):+7.2f}%")
    print(f"converged: {r.converged} ({r.message})")
    for w in r.warnings:
        print(f"warning: {w}")
    print(f"{r.renders} renderer calls, fit {r.wall_time_s:.1f} s, demo {time.perf_counter() - t0:.1f} s; "
          f"wrote {out}/target.exr, fit.exr, fit.json, fit.png")
    return 0 if r.converged else 1


if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
