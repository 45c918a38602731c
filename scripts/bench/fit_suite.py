#!/usr/bin/env python3
"""The fit suite: blind fits on scenes unlike the bundled examples (``thinlens.suite``), with a pass rule.

    python scripts/bench/fit_suite.py --out DIR [--cases a,b,...] [--scale K] [--target-spp N]
                                [--precision P] [--max-spp N] [--seed S] [--noise-weights auto|on|off]

Each case's target is Mitsuba's ``thinlens`` at the truth (``--target-spp``,
default the case's 2048); the fit starts blind at the scene's 64 spp. Writes
DIR/suite.csv and DIR/suite.md (and each case's FitResult as DIR/CASE.json): error, stderr, error/stderr, status,
render-equivalents (seconds over one render at 64 spp, timed in the same
process) and seconds per case, and the verdict of the pass rule: within
max(0.5%, 3 stderr) of the truth, status ``converged`` and stderrs within the
precision goal, or ``undetermined`` where the case expects it; never
``converged`` beyond 4 stderr. Exits 1 if a case fails the rule.
``--max-spp``: the final stage's budget for the goal, for every case (default: the case's, else the
fit's 16 x 64 = 1024; the cases whose goal needs more carry their own).
"""
import argparse
import csv
import sys
import time
from pathlib import Path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--cases", default=None, help="comma-separated case names (default: all)")
    ap.add_argument("--scale", type=int, default=1, help="divide every film's size by this (quick runs)")
    ap.add_argument("--target-spp", type=int, default=None)
    ap.add_argument("--precision", type=float, default=None, help="the goal for every case (default: each case's)")
    ap.add_argument("--max-spp", type=int, default=None, help="the precision goal's spp budget (default: the fit's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jacobian", default="ad", choices=("ad", "auto", "flow"), help="fit(jacobian=...) for every case")
    ap.add_argument("--noise-weights", default="auto", choices=("auto", "on", "off"),
                    help="FitConfig.noise_weights for every case (default: the fit's, auto)")
    args = ap.parse_args(argv)
    import thinlens as tl
    from thinlens import suite
    from thinlens.benchmarks import render_seconds
    from thinlens.commands.fit import WEIGHTS
    cases = [suite.case(n) for n in args.cases.split(",")] if args.cases else list(suite.CASES)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for c in cases:
        scene, target, blur = suite.scene_and_target(c, scale=args.scale, target_spp=args.target_spp)
        re_s = render_seconds(scene)
        t = time.perf_counter()
        try:
            goal = c.precision if args.precision is None else args.precision
            r = tl.fit(scene, target, precision=goal, max_spp=args.max_spp or c.max_spp, seed=args.seed, progress=False,
                       jacobian=args.jacobian,
                       target_filter=c.target_filter,
                       config=tl.FitConfig(noise_weights=WEIGHTS[args.noise_weights]))
        except Exception as e:  # recorded, the suite goes on
            rows.append(dict(case=c.name, note=c.note, blur_px=f"{blur:.2f}", status="error", verdict=str(e)[:120]))
            print(c.name, "error:", e, flush=True)
            continue
        sec = time.perf_counter() - t
        r.to_json(out / f"{c.name}.json")
        rel, z = suite.errors(r, c.truth)
        row = dict(case=c.name, note=c.note, goal=f"{100 * goal:g}%", truth=f"({c.truth[0]:g}, {c.truth[1]:g})", blur_px=f"{blur:.2f}",
                   focus_err=f"{100 * rel[0]:+.2f}%", angle_err=f"{100 * rel[1]:+.2f}%",
                   focus_se=f"{100 * r.focus_dist_stderr / r.focus_dist:.2f}%",
                   angle_se=f"{100 * r.defocus_angle_stderr / r.defocus_angle:.2f}%",
                   focus_z=f"{z[0]:+.1f}", angle_z=f"{z[1]:+.1f}", status=r.status, weights=r.weights,
                   jacobian=r.jacobian, spp=r.spp,
                   RE=f"{sec / re_s:.1f}", seconds=f"{sec:.1f}", verdict=suite.verdict(c, r, goal))
        rows.append(row)
        print(" ".join(f"{k}={v}" for k, v in row.items()), flush=True)
    keys = ["case", "note", "truth", "blur_px", "goal", "focus_err", "angle_err", "focus_se", "angle_se", "focus_z",
            "angle_z", "status", "weights", "jacobian", "spp", "RE", "seconds", "verdict"]
    with open(out / "suite.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(str(r.get(k, "")) for k in keys) + " |" for r in rows]
    (out / "suite.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    failed = [r["case"] for r in rows if r["verdict"] != "pass"]
    print(f"{len(rows) - len(failed)} passed, {len(failed)} failed" + (f": {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
