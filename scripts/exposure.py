#!/usr/bin/env python3
"""Targets of another exposure than the scene's renders: the fit with the exposure fitted and fixed.

A target from another renderer, or a photo, rarely shares Mitsuba's exposure.
For each example and truth, a target from Mitsuba's built-in thinlens at
--target-spp is scaled by each of --gains (one factor for all channels, and
the last case a different factor per channel, as a white balance would) and
fitted blind with ``exposure="fit"`` (the default: one gain per channel, a
nuisance parameter) and ``exposure="fixed"``. Printed: the error of each
parameter in percent and in the fit's own standard errors, and the gains the
fit reports.

    python scripts/exposure.py [--scenes tilted_plane spheres] [--width 128 --height 96] [--spp 64]
"""
import argparse
import sys

#: A lens per example (as in scripts/bench_fit.py).
TRUTHS = {"tilted_plane": (3.5, 2.5), "spheres": (6.5, 3.0), "box_wall": (8.0, 2.0)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="*", default=["tilted_plane", "spheres"])
    ap.add_argument("--gains", nargs="*", type=float, default=[1.0, 0.95, 1.05, 1.2])
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--target-spp", type=int, default=1024)
    args = ap.parse_args(argv)

    import mitsuba as mi
    import numpy as np

    import thinlens as tl
    from thinlens.scenes import builtin_twin, example_path

    print("| scene (truth) | target gain | exposure | focus_dist error (in stderr) | defocus_angle error (in stderr) "
          "| gains reported |")
    print("|---|---|---|---|---|---|")
    for name in args.scenes:
        truth = TRUTHS.get(name, (3.5, 2.5))
        scene = tl.load_scene(example_path(name), width=args.width, height=args.height)
        tl.set_lens(scene, focus_dist=truth[0], defocus_angle=truth[1])
        target = np.array(mi.render(builtin_twin(scene), spp=args.target_spp, seed=31337), dtype=np.float64)
        cases = [(f"{g:g}", np.full(target.shape[-1], g)) for g in args.gains]
        if target.shape[-1] == 3:
            cases.append(("1.1/1.0/0.9", np.array([1.1, 1.0, 0.9])))
        for label, g in cases:
            for exposure in ("fit", "fixed"):
                r = tl.fit(scene, (target * g).astype(np.float32), spp=args.spp, exposure=exposure, progress=False)
                ef, ea = r.focus_dist / truth[0] - 1, r.defocus_angle / truth[1] - 1
                zf = (r.focus_dist - truth[0]) / r.focus_dist_stderr
                za = (r.defocus_angle - truth[1]) / r.defocus_angle_stderr
                reported = r.message.split("render gain ")[1] if "render gain " in r.message else "-"
                print(f"| {name} ({truth[0]:g}, {truth[1]:g}) | {label} | {exposure} | {100 * ef:+.2f}% ({zf:+.1f}) | "
                      f"{100 * ea:+.2f}% ({za:+.1f}) | {reported} |", flush=True)
    return 0


if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
