#!/usr/bin/env python3
"""Blind-fit cost in render-equivalents (RE): a process's first fit against its warm ones, per example.

    python scripts/bench/bench_first_fit.py [--scenes tilted_plane spheres box_wall] [--warm 3] [--precision P]

Each scene runs in a fresh Python process (as ``scripts/fit_focus.py`` does).
It imports ``thinlens.fitting`` (JAX) first, timed on its own, where
``fit_focus.py`` imports it, at its argument checks before the scene loads;
one render at the scene's settings is timed (best of 5, the RE), then the
process's first blind fit (JAX traces and compiles its solver steps then;
Dr.Jit's kernels come from its on-disk cache when this machine has rendered
the scene before), the same fit again warm (same seed: the same renders, so
the difference is what the process paid once), and ``--warm`` more at other
seeds. Targets: Mitsuba's ``thinlens`` at ``thinlens.benchmarks.TRUTHS`` and
1024 spp. Prints RE per fit, first / same fit warm, the warm median and
first / warm median.
"""
import argparse
import json
import statistics
import subprocess
import sys
import time


def one_scene(name: str, warm: int, precision) -> dict:
    import thinlens as tl
    t = time.perf_counter()
    import thinlens.fitting  # noqa: F401  (JAX, as fit_focus.py imports it before the fit)
    import_s = time.perf_counter() - t
    from thinlens.benchmarks import TRUTHS, builtin_target, render_seconds
    from thinlens.scenes import example_path
    truth = TRUTHS[name]
    scene = tl.load_scene(example_path(name))
    tl.set_lens(scene, focus_dist=truth[0], defocus_angle=truth[1])
    target = builtin_target(scene, spp=1024)
    unit = render_seconds(scene, repeats=5)
    fits = []
    for seed in [0] + list(range(warm + 1)):
        t = time.perf_counter()
        r = tl.fit(scene, target, seed=seed, progress=False, precision=precision)
        fits.append(dict(re=(time.perf_counter() - t) / unit, status=r.status,
                         err=[r.focus_dist / truth[0] - 1, r.defocus_angle / truth[1] - 1],
                         stages={s["stage"]: round(s["seconds"] / unit, 1) for s in r.stages}))
    return dict(scene=name, unit_s=unit, import_s=import_s, fits=fits)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["tilted_plane", "spheres", "box_wall"])
    ap.add_argument("--warm", type=int, default=3)
    ap.add_argument("--precision", type=float, default=None)
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(one_scene(args.child, args.warm, args.precision)))
        return 0
    print("| scene | first fit (RE) | same fit warm (RE) | first / same warm | warm fits, other seeds (RE) | "
          "first / warm median | statuses | largest abs error | import of thinlens.fitting before the fit (RE) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in args.scenes:
        cmd = [sys.executable, __file__, "--child", name, "--warm", str(args.warm)]
        if args.precision is not None:
            cmd += ["--precision", str(args.precision)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
        d = json.loads(out)
        res = [f["re"] for f in d["fits"]]
        med = statistics.median(res[1:])
        err = max(abs(e) for f in d["fits"] for e in f["err"])
        print(f"| {name} | {res[0]:.1f} | {res[1]:.1f} | {res[0] / res[1]:.2f} | {', '.join(f'{x:.1f}' for x in res[2:])} "
              f"(median of all warm {med:.1f}) | {res[0] / med:.2f} | "
              f"{', '.join(sorted({f['status'] for f in d['fits']}))} | {100 * err:.2f}% | "
              f"{d['import_s'] / d['unit_s']:.1f} ({d['import_s']:.2f} s) |", flush=True)
        print(f"|   stages (RE), first / same fit warm: | {d['fits'][0]['stages']} / {d['fits'][1]['stages']} ||||||||",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
