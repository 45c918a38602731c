#!/usr/bin/env python3
"""Fit cost in render-equivalents, against Mitsuba-style Adam and Nelder–Mead, measured in one run.

For each example scene and truth, with a target from Mitsuba's built-in
thinlens at --target-spp, at the example's own film size and spp unless
--width/--height/--spp say otherwise:

- one primal render at the final settings (size, --spp) is timed (median of 5):
  the unit, a *render-equivalent*;
- thinlens's default fit (blind start, Levenberg–Marquardt at the coarse
  level, Newton on the unbiased estimating equation at full resolution) is
  timed first in the process (JAX compiles its solver steps: about four
  compilations, once per process) and again with --repeats other seeds (the
  compiled steps reused): fit time / render time (goal <= 25), with the
  render timed before and after the fits (the machine's load drifts);
- from each of --starts common starts (the lens scaled by (1 + o, 1 - o),
  (1 - o, 1 + o), (1 + o, 1 + o), (1 - o, 1 - o), o = --init-offset, in that
  order), thinlens (LM), Adam (``thinlens.baselines.adam_fit``: mi.ad.Adam on
  the same Jacobians) and Nelder–Mead (optimistix, noise-corrected loss) each
  run; the time after which each method's estimate (what it would return if
  stopped there: history's ``estimate``, Nelder–Mead's best vertex) stays
  within the final error of thinlens's run from that start (or 0.5%, the
  larger) is converted to render-equivalents. Goal: >= 5x fewer than either
  baseline, from every start. The table also gives the times to thinlens's
  own final error without the 0.5% floor (the issue's "stopped at the same
  final error" read literally; that error is partly luck within thinlens's
  standard error). One start is one sample of a method's path: whether a
  Nelder–Mead vertex or an Adam step happens to land near the truth depends
  on where it starts, hence several.

    python scripts/bench/bench_fit.py [--scenes tilted_plane] [--width 128 --height 96] [--spp 64] [--starts 4]
"""
import argparse
import statistics
import sys
import time

#: Directions of the common starts: signs of the offsets of (focus_dist, defocus_angle).
STARTS = ((1, -1), (-1, 1), (1, 1), (-1, -1))


def _err(params, truth):
    return max(abs(params[0] / truth[0] - 1), abs(params[1] / truth[1] - 1))


def time_to_error(history, truth, tol, result=None):
    """Wall time after which the method's running estimate stays within ``tol`` (None: never).

    The running estimate is, at each evaluation, the solver's estimate after
    that step (``estimate``; the evaluated point where there is none: Adam's
    iterates, the stages between solver runs) and, with ``result``
    (params, wall time), the returned estimate at the end: a final Newton step
    that is not evaluated again (the one-step estimator) is part of the run.
    """
    points = [(e.get("estimate", e["params"]), e["wall_time"]) for e in history
              if e.get("kind") != "corrected" and e.get("stage") != "blind"]
    if result is not None:
        points.append(result)
    reached = None
    for params, t in points:
        if _err(params, truth) <= tol:
            reached = t if reached is None else reached
        else:
            reached = None
    return reached


def stage_costs(result, t_render):
    """Render-equivalents per stage of a fit, from its history (a stage's time runs to its last evaluation)."""
    costs, t_prev = {}, 0.0
    for e in result.history:
        costs[e["stage"]] = costs.get(e["stage"], 0.0) + (e["wall_time"] - t_prev) / t_render
        t_prev = e["wall_time"]
    costs["after the last evaluation"] = (result.wall_time_s - t_prev) / t_render
    return ", ".join(f"{k} {v:.1f}" for k, v in costs.items())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="*", default=["tilted_plane"])
    ap.add_argument("--truth", default=None, help="focus_dist,defocus_angle (default: per scene, TRUTHS)")
    ap.add_argument("--width", type=int, default=None, help="film width (default: the example's)")
    ap.add_argument("--height", type=int, default=None, help="film height (default: the example's)")
    ap.add_argument("--spp", type=int, default=None, help="final spp of the fits (default: the example's sampler)")
    ap.add_argument("--target-spp", type=int, default=2048)
    ap.add_argument("--init-offset", type=float, default=0.15, help="relative offset of the common starts")
    ap.add_argument("--starts", type=int, default=4, choices=range(1, 5), metavar="{1..4}",
                    help="common starts per scene, the first N of the four offset directions")
    ap.add_argument("--adam-iters", type=int, default=150)
    ap.add_argument("--repeats", type=int, default=3, help="blind fits after the first (other seeds)")
    args = ap.parse_args(argv)
    import thinlens as tl
    from thinlens.baselines import adam_fit
    from thinlens.cli import parse_pair
    from thinlens.scenes import example_path
    from thinlens.benchmarks import TRUTHS, builtin_target

    rows = []
    for name in args.scenes:
        truth = parse_pair(args.truth, "--truth") if args.truth else TRUTHS.get(name, (3.5, 2.5))
        over = {k: v for k, v in (("width", args.width), ("height", args.height), ("spp", args.spp)) if v}
        scene = tl.load_scene(example_path(name), **over)
        spp = int(tl.sensor_of(scene).sampler().sample_count()) if args.spp is None else args.spp
        h, w = tl.film_size(scene)
        tl.set_lens(scene, focus_dist=truth[0], defocus_angle=truth[1])
        target = builtin_target(scene, spp=args.target_spp)
        def unit_renders(n=5):
            ts = []
            for k in range(n):
                t = time.perf_counter()
                tl.render(scene, focus_dist=truth[0] * (1 + 0.01 * k), defocus_angle=truth[1], spp=spp, seed=k)
                ts.append(time.perf_counter() - t)
            return ts

        unit_renders(1)  # compile
        before = unit_renders()
        blinds = []
        for label, seed in [("first in process" if not rows else "first of this scene", 0)] + \
                [(f"again, seed {s}", s) for s in range(1, args.repeats + 1)]:
            blinds.append((label, seed, tl.fit(scene, target, spp=spp, progress=False, seed=seed)))
        after = unit_renders()
        # The unit is timed before and after the blind fits (the machine's load drifts); the median of both.
        t_render = statistics.median(before + after)
        print(f"{name} {w}x{h} at {spp} spp: one render {t_render:.3f} s (median before {statistics.median(before):.3f}, "
              f"after {statistics.median(after):.3f})", flush=True)
        for label, seed, b in blinds:
            print(f"  blind thinlens fit ({label}): {b.wall_time_s:.1f} s = "
                  f"{b.wall_time_s / t_render:.1f} render-equivalents, {b.renders} renderer calls, "
                  f"error {100 * _err((b.focus_dist, b.defocus_angle), truth):.2f}%", flush=True)
        blinds = [b for _, _, b in blinds]
        print("  where the last blind fit's time went (RE): " + stage_costs(blinds[-1], t_render), flush=True)
        starts = []
        for sf, sa in STARTS[:args.starts]:
            init = (truth[0] * (1 + sf * args.init_offset), truth[1] * (1 + sa * args.init_offset))
            print(f"  from ({init[0]:.4g}, {init[1]:.4g}):", flush=True)
            runs = {
                "thinlens (LM)": tl.fit(scene, target, init=init, spp=spp, progress=False),
                "adam": adam_fit(scene, target, init=init, spp=spp, max_iters=args.adam_iters),
                "nelder-mead": tl.fit(scene, target, init=init, spp=spp, solver="nelder-mead", progress=False),
            }
            final = _err((runs["thinlens (LM)"].focus_dist, runs["thinlens (LM)"].defocus_angle), truth)
            tol = max(final, 0.005)
            reach, reach_own = {}, {}
            for method, r in runs.items():
                end = ((r.focus_dist, r.defocus_angle), r.wall_time_s)
                reach[method] = t = time_to_error(r.history, truth, tol, result=end)
                reach_own[method] = t_own = time_to_error(r.history, truth, final, result=end)
                err = _err((r.focus_dist, r.defocus_angle), truth)
                when = lambda t: "never" if t is None else f"{t:.1f} s = {t / t_render:.0f} RE"  # noqa: E731
                print(f"    {method:14s} final error {100 * err:.2f}%, {r.wall_time_s:.1f} s, {r.renders} renderer "
                      f"calls, reaches {100 * tol:.2f}% at {when(t)}, thinlens's {100 * final:.2f}% at {when(t_own)}",
                      flush=True)
            starts.append((init, reach, tol, reach_own, final))
        rows.append((name, f"{w}x{h}, {spp} spp, truth {truth[0]:g}, {truth[1]:g}", t_render, blinds, truth, starts))

    fmt = lambda x: "never" if x is None else f"{x:.0f}"  # noqa: E731
    print()
    print("| scene | settings | blind fit (RE): first / again, median (range) | largest error |")
    print("|---|---|---|---|")
    for name, settings, t_render, blinds, truth, _ in rows:
        again = [b.wall_time_s / t_render for b in blinds[1:]]
        worst = max(_err((b.focus_dist, b.defocus_angle), truth) for b in blinds)
        print(f"| {name} | {settings} | {blinds[0].wall_time_s / t_render:.0f} / "
              f"{statistics.median(again):.0f} ({min(again):.0f}-{max(again):.0f}) | {100 * worst:.2f}% |")
    print()
    print("| scene | start | to reach tol (RE): thinlens | Adam | Nelder–Mead | Adam / thinlens | NM / thinlens "
          "| to thinlens's own final error: thinlens, Adam, NM |")
    print("|---|---|---|---|---|---|---|---|")
    for name, _, t_render, _, _, starts in rows:
        for init, reach, tol, reach_own, final in starts:
            re = {k: (None if v is None else v / t_render) for k, v in reach.items()}
            own = {k: (None if v is None else v / t_render) for k, v in reach_own.items()}
            ratio = lambda k: ("inf" if re[k] is None else f"{re[k] / re['thinlens (LM)']:.1f}")  # noqa: E731
            print(f"| {name} | ({init[0]:.4g}, {init[1]:.4g}) | {fmt(re['thinlens (LM)'])} (tol {100 * tol:.2f}%) | "
                  f"{fmt(re['adam'])} | {fmt(re['nelder-mead'])} | {ratio('adam')} | {ratio('nelder-mead')} | "
                  f"{fmt(own['thinlens (LM)'])}, {fmt(own['adam'])}, {fmt(own['nelder-mead'])} ({100 * final:.2f}%) |")
    return 0


if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
