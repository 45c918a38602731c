#!/usr/bin/env python3
"""The one-step estimator of the final stage against the iterated root, in standard errors.

The fit's final stage starts from the spp/4 refinement, a few standard errors
from the root of its estimating equation, and ends at its first Newton step
shorter than ``FitConfig.one_step`` standard errors: the point that
step reaches is the result (the one-step estimator from the point before it).
This script checks that rule: it runs blind fits with the rule off
(``one_step = 0``: the final stage iterates until a step moves less than a
quarter of a standard error), and for each fit prints the length of the final
stage's first step, which step the rule would have ended at, and how far that
one-step estimate lies from the iterated result, in the result's standard
errors. A summary gives the largest and median difference, and how often the
first step was within the rule.

    python scripts/experiments/one_step.py [--seeds 6] [--cases tilted_plane:3.5,2.5 spheres:6.5,3 box_wall:8,2]
"""
import argparse
import sys

CASES = ["tilted_plane:3.5,2.5", "spheres:6.5,3", "box_wall:8,2", "spheres:4,2", "tilted_plane:2.2,4"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", nargs="*", default=CASES, help="SCENE:FOCUS,ANGLE (each at the example's size and spp)")
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--target-spp", type=int, default=2048)
    args = ap.parse_args(argv)

    import mitsuba as mi
    import numpy as np

    import thinlens as tl
    from thinlens.cli import parse_pair
    from thinlens.scenes import example_path
    from thinlens.camera import builtin_twin

    rule = tl.FitConfig().one_step
    iterate = tl.FitConfig(one_step=0.0, precision=0)  # iterate: the one-step estimate is the final stage's 2nd iterate
    rows = []
    for case in args.cases:
        name, _, pair = case.partition(":")
        truth = parse_pair(pair, "--cases")
        scene = tl.load_scene(example_path(name))
        spp = int(tl.sensor_of(scene).sampler().sample_count())
        tl.set_lens(scene, focus_dist=truth[0], defocus_angle=truth[1])
        target = np.array(mi.render(builtin_twin(scene), spp=args.target_spp, seed=31337), dtype=np.float32)
        for seed in range(args.seeds):
            r = tl.fit(scene, target, spp=spp, progress=False, seed=seed, config=iterate)
            final = [e for e in r.history if e["stage"] == "final"]
            se = np.array([r.focus_dist_stderr, r.defocus_angle_stderr])
            if len(final) < 2:
                print(f"{name} {truth} seed {seed}: the final stage settled at its first evaluation", flush=True)
                continue
            zs = [np.array(e["params"]) for e in final] + [np.array([r.focus_dist, r.defocus_angle])]
            steps = [float(np.max(np.abs((b - a) / se))) for a, b in zip(zs[:-1], zs[1:])]
            k = next((i for i, s in enumerate(steps) if s < rule), len(steps) - 1)  # the step the rule ends at
            diff = (zs[k + 1] - zs[-1]) / se
            rows.append((steps[0], k + 1, float(np.max(np.abs(diff)))))
            print(f"{name} {truth} seed {seed}: first step {steps[0]:.2f} se, the rule ends after step {k + 1}, "
                  f"one-step minus iterated {np.round(diff, 3)} se ({len(final)} evaluations)", flush=True)
    diffs = [d for _, _, d in rows]
    print()
    print(f"one_step = {rule:g} se: first step within it in {sum(s < rule for s, _, _ in rows)} of {len(rows)} fits, "
          f"the rule ends after step {', '.join(f'{k}: {sum(kk == k for _, kk, _ in rows)} fits' for k in sorted({kk for _, kk, _ in rows}))}; "
          f"one-step minus iterated: largest {max(diffs, default=float('nan')):.2f} se, "
          f"median {float(np.median(diffs)) if diffs else float('nan'):.2f} se")
    for s, k, d in sorted(rows, key=lambda x: -x[2])[:5]:
        print(f"  first step {s:.1f} se, ended after step {k}: differs from the iterated result by {d:.2f} se")
    return 0


if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
