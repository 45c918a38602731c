#!/usr/bin/env python3
"""Where the spp/4 refinement stops: refine_step against its cost and the fit's error, over blind fits.

The refinement at full resolution and spp/4 ends at its first Newton step
shorter than ``FitConfig.refine_step`` of its Monte Carlo standard
errors, taking the point that step reaches (the one-step estimator), or at a
step shorter than REFINE_FRAC (0.5) of them (``--steps 0``: that test alone).
A longer refine_step saves refinement evaluations; too long, and the final
stage (two full-spp renders with Jacobians, about 5 render-equivalents each)
starts too far from its root to end at its first step. For each example and
value this prints, over blind fits with ``--seeds`` seeds: the refinement
evaluations (every candidate's) and final-stage evaluations per fit, the fit
time in render-equivalents (one primal render at the example's settings,
timed in the same run), and the largest |error| / stderr of the two parameters.

    python scripts/experiments/refine_step.py [--steps 0 2 4 8] [--seeds 6] [--scenes tilted_plane spheres box_wall]
"""
import argparse
import statistics
import sys
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="*", default=["tilted_plane", "spheres", "box_wall"])
    ap.add_argument("--steps", nargs="*", type=float, default=[0.0, 2.0, 4.0, 8.0])
    ap.add_argument("--seeds", type=int, default=6, help="blind fits per value (seeds 1..N)")
    ap.add_argument("--target-spp", type=int, default=2048)
    args = ap.parse_args(argv)


    import thinlens as tl
    from thinlens.scenes import example_path
    from thinlens.benchmarks import TRUTHS, builtin_target

    chosen = tl.FitConfig().refine_step
    print("| scene | refine_step | refinement evaluations per fit | final evaluations | fit (RE), median (range) "
          "| largest abs(error) / stderr |")
    print("|---|---|---|---|---|---|")
    for name in args.scenes:
        truth = TRUTHS[name]
        scene = tl.load_scene(example_path(name))
        spp = int(tl.sensor_of(scene).sampler().sample_count())
        tl.set_lens(scene, focus_dist=truth[0], defocus_angle=truth[1])
        target = builtin_target(scene, spp=args.target_spp)
        tl.fit(scene, target, spp=spp, progress=False, seed=0)  # compile the solver steps and kernels

        def unit():
            t = time.perf_counter()
            tl.render(scene, focus_dist=truth[0], defocus_angle=truth[1], spp=spp, seed=1)
            return time.perf_counter() - t
        for step in args.steps:
            config = tl.FitConfig(refine_step=step)
            t_unit = statistics.median(unit() for _ in range(5))
            rows = []
            for seed in range(1, args.seeds + 1):
                r = tl.fit(scene, target, spp=spp, progress=False, seed=seed, config=config)
                n_ref = sum(1 for e in r.history if e["stage"].startswith("refine"))
                n_fin = sum(1 for e in r.history if e["stage"] == "final")
                err = max(abs(r.focus_dist - truth[0]) / r.focus_dist_stderr,
                          abs(r.defocus_angle - truth[1]) / r.defocus_angle_stderr)
                rows.append((n_ref, n_fin, r.wall_time_s / t_unit, err))
            ref, fin, re, err = zip(*rows)
            mark = " (used)" if step == chosen else ""
            print(f"| {name} | {step:g}{mark} | {statistics.mean(ref):.1f} ({min(ref)}-{max(ref)}) | "
                  f"{statistics.mean(fin):.2f} ({min(fin)}-{max(fin)}) | {statistics.median(re):.1f} "
                  f"({min(re):.1f}-{max(re):.1f}) | {max(err):.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
