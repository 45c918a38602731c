#!/usr/bin/env python3
"""Targets formed otherwise than the scene's renders: another exposure (fitted), another pixel filter (not).

A target from another renderer, or a photo, rarely shares Mitsuba's exposure.
For each example and truth, a target from Mitsuba's built-in thinlens at
--target-spp is scaled by each of --gains (one factor for all channels, and
the last case a different factor per channel, as a white balance would) and
fitted blind with ``exposure="fit"`` (the default: one gain per channel, a
nuisance parameter) and ``exposure="fixed"``. Printed: the error of each
parameter in percent and in the fit's own standard errors, and the gains the
fit reports. First, what fitting the gain costs in precision: the lens
standard errors of the Gauss-Newton information J^T J with the gain
directions (the image, per channel) projected out of J, relative to J^T J
itself (one Jacobian at the truth, --target-spp/4 spp).

Last, targets rendered with each of --filters as the film's pixel filter
(the examples' is box; many renderers default to wider ones), fitted with
the defaults: a wider filter adds a blur that does not depend on depth, which
the fit can only take for defocus. The scene's film must match the target's
pixel reconstruction; the fit does not estimate it, but its score test for a
depth-independent blur (``thinlens.fitting.blur_misfit``, z in the fit's
message, a warning beyond BLUR_Z) should flag it. Its null distribution:
targets with the scene's own filter at --null-seeds target and fit seeds.

    python scripts/experiments/target_mismatch.py [--scenes tilted_plane spheres] [--width 128 --height 96] [--spp 64]
"""
import argparse
import math
import sys

from thinlens.benchmarks import TRUTHS  # a lens per example


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="*", default=["tilted_plane", "spheres"])
    ap.add_argument("--gains", nargs="*", type=float, default=[1.0, 0.95, 1.05, 1.2])
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--target-spp", type=int, default=1024)
    ap.add_argument("--filters", nargs="*", default=["box", "tent", "gaussian", "mitchell"])
    ap.add_argument("--null-seeds", type=int, default=8)
    args = ap.parse_args(argv)

    import mitsuba as mi
    import numpy as np

    import thinlens as tl
    BLUR_Z = tl.FitConfig().blur_z
    from thinlens.scenes import example_path
    from thinlens.camera import builtin_twin, camera_dict, with_sensor

    print("| scene (truth) | stderr ratio, gain fitted / fixed: focus_dist | defocus_angle |")
    print("|---|---|---|")
    for name in args.scenes:
        truth = TRUTHS.get(name, (3.5, 2.5))
        scene = tl.load_scene(example_path(name), width=args.width, height=args.height)
        img, jac = tl.jacobian(scene, focus_dist=truth[0], defocus_angle=truth[1], spp=args.target_spp // 4, seed=3)
        img, jac = img.astype(np.float64), jac.astype(np.float64)
        proj = jac.copy()
        for c in range(img.shape[-1]):
            d = img[..., c]
            proj[..., c, :] -= d[..., None] * (np.einsum("hw,hwk->k", d, jac[..., c, :]) / np.sum(d * d))
        var = lambda J: np.diag(np.linalg.inv(np.einsum("hwck,hwcl->kl", J, J)))  # noqa: E731
        ratio = np.sqrt(var(proj) / var(jac))
        print(f"| {name} ({truth[0]:g}, {truth[1]:g}) | {ratio[0]:.4f} | {ratio[1]:.4f} |", flush=True)
    print()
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
                g_r = (None if r.gains is None else np.array(r.gains))
                reported = "-" if g_r is None else "/".join(f"{x:.4f}" for x in g_r)
                print(f"| {name} ({truth[0]:g}, {truth[1]:g}) | {label} | {exposure} | {100 * ef:+.2f}% ({zf:+.1f}) | "
                      f"{100 * ea:+.2f}% ({za:+.1f}) | {reported} |", flush=True)

    def blur_z(r):
        z = r.blur_z
        return math.nan if z is None else z

    print()
    print("| scene (truth) | target's pixel filter | focus_dist error (in stderr) | defocus_angle error (in stderr) "
          f"| blur score z | warned (abs(z) > {BLUR_Z:g}) |")
    print("|---|---|---|---|---|---|")
    null = {}
    for name in args.scenes:
        truth = TRUTHS.get(name, (3.5, 2.5))
        scene = tl.load_scene(example_path(name), width=args.width, height=args.height)

        def target_with(filt, seed):
            tl.set_lens(scene, focus_dist=truth[0], defocus_angle=truth[1])
            film = {"type": "hdrfilm", "width": args.width, "height": args.height, "rfilter": {"type": filt}}
            other = with_sensor(scene, camera_dict(scene, "thinlens", film=film))
            return np.array(mi.render(other, spp=args.target_spp, seed=seed), dtype=np.float32)

        for filt in args.filters:
            r = tl.fit(scene, target_with(filt, 31337), spp=args.spp, progress=False)
            zf = (r.focus_dist - truth[0]) / r.focus_dist_stderr
            za = (r.defocus_angle - truth[1]) / r.defocus_angle_stderr
            warned = any(w.startswith("blur:") for w in r.warnings)
            print(f"| {name} ({truth[0]:g}, {truth[1]:g}) | {filt} | {100 * (r.focus_dist / truth[0] - 1):+.2f}% ({zf:+.1f}) | "
                  f"{100 * (r.defocus_angle / truth[1] - 1):+.2f}% ({za:+.1f}) | {blur_z(r):+.1f} | {warned} |", flush=True)
        null[name] = [blur_z(tl.fit(scene, target_with("box", 1000 + k), spp=args.spp, seed=k, progress=False))
                      for k in range(args.null_seeds)]
    print()
    print(f"Null (targets with the examples' box filter, {args.null_seeds} target and fit seeds each):")
    for name, zs in null.items():
        print(f"  {name}: z = " + ", ".join(f"{z:+.1f}" for z in zs) + f"; largest |z| {max(map(abs, zs)):.1f}")
    allz = np.array([z for zs in null.values() for z in zs])
    print(f"  all {len(allz)}: mean {allz.mean():+.2f}, sd {allz.std(ddof=1):.2f}, largest |z| {np.abs(allz).max():.1f}")
    return 0


if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
