#!/usr/bin/env python3
"""The scatter of a fit over the renders' seeds, one target held fixed, against the stderr the fit reports.

For a case of ``thinlens.suite`` (its target: Mitsuba's ``thinlens`` at the
case's target spp, or another renderer's image), fits the same target at
render seeds 0 .. --seeds-1, from the truth (``--init``) or blind, at the
fit's defaults (the case's target filter, if any). The target's own noise is
the same in every fit, so the errors' spread over seeds is the renders' part
of the estimate's variance: a stderr that holds it should be at least as
large. Prints each fit (error, stderr, z, spp) and the errors' standard
deviation over the mean stderr, per parameter.

    python scripts/experiments/seed_scatter.py [--case cycles_bh] [--seeds 5] [--init]
"""
import argparse
import sys

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", default="cycles_bh")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--init", action="store_true", help="start every fit at the truth (default: blind)")
    args = ap.parse_args(argv)
    import thinlens as tl
    from thinlens import suite
    c = suite.case(args.case)
    scene, target, _ = suite.scene_and_target(c)
    rows = []
    for seed in range(args.seeds):
        r = tl.fit(scene, target, seed=seed, progress=False, target_filter=c.target_filter,
                   init=c.truth if args.init else None, precision=c.precision)
        est, se = (r.focus_dist, r.defocus_angle), (r.focus_dist_stderr, r.defocus_angle_stderr)
        err = [e / t - 1 for e, t in zip(est, c.truth)]
        rel = [s / e for s, e in zip(se, est)]
        rows.append(err + rel)
        print(f"seed {seed}: {r.status}, {r.spp} spp, weights {r.weights}: error "
              + " / ".join(f"{100 * e:+.3f}%" for e in err) + ", stderr "
              + " / ".join(f"{100 * s:.3f}%" for s in rel) + ", z "
              + " / ".join(f"{e / s:+.1f}" for e, s in zip(err, rel)), flush=True)
    a = np.array(rows)
    sd, se = a[:, :2].std(axis=0, ddof=1), a[:, 2:].mean(axis=0)
    print(f"{args.case} ({'from the truth' if args.init else 'blind'}, {args.seeds} seeds): sd of the errors "
          f"{100 * sd[0]:.3f}% / {100 * sd[1]:.3f}%, mean stderr {100 * se[0]:.3f}% / {100 * se[1]:.3f}%, "
          f"ratio {sd[0] / se[0]:.2f} / {sd[1] / se[1]:.2f} (focus_dist / defocus_angle; with n seeds the sd's own "
          f"relative error is about 1/sqrt(2(n-1)))")
    return 0


if __name__ == "__main__":
    sys.exit(main())
