#!/usr/bin/env python3
"""Targets rendered with other pixel filters, fitted blind with that filter given or estimated (``target_filter``).

    python scripts/bench/filter_targets.py [--scenes tilted_plane spheres box_wall] [--width 128 --height 96]
                                           [--spp 64] [--target-spp 1024] [--route given|estimate] [--out DIR]

For each scene (at ``thinlens.benchmarks.TRUTHS``) and each filter, the
target is Mitsuba's own ``thinlens`` with that film ``rfilter`` (box, tent,
gaussian, mitchell); Mitsuba has no Blackman-Harris, so that target is
``dr_thinlens`` with ``pixel_filter="blackman-harris:1.5"`` (Cycles' default)
at a seed of its own. Each is fitted blind with the filter given, and the
box target also without it (the plain fit: its stderr and wall time are the
baseline the others are compared with, in the same process). With ``--route estimate`` each
target is fitted with ``target_filter="estimate"`` instead (the filter not
told: a Gaussian blur of the box pixel fitted beside the lens), and the
table gives the estimated blur variance (px^2) beside the true filter's
excess over the box, Var k - 1/12. Prints a table of errors, stderrs, error/stderr,
the stderr ratio to the plain box fit and the verdict: within max(0.5%,
3 stderr) and status ``converged``; a failing row that warned of the bias
(the blur score test, or the estimate route's test of the kernel's shape,
``FitResult.filter_shape_z``) says so. Writes DIR/filters.md and .csv when
``--out`` is given. Exits 1 if a row fails.
"""
import argparse
import csv
import sys
from pathlib import Path

#: The target's filter: (Mitsuba rfilter or None, thinlens spec given to the fit).
FILTERS = (("box", "box"), ("tent", "tent"), ("gaussian", "gaussian"), ("mitchell", "mitchell"),
           (None, "blackman-harris:1.5"))


def target_with(scene, rfilter, spec, spp, seed):
    """The target: Mitsuba's thinlens with film rfilter ``rfilter``, or dr_thinlens with pixel_filter ``spec``."""
    import mitsuba as mi
    import numpy as np

    import thinlens as tl
    from thinlens.camera import camera_dict, film_size, with_sensor
    h, w = film_size(scene)
    if rfilter is not None:
        film = {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": rfilter}}
        other = with_sensor(scene, camera_dict(scene, "thinlens", film=film))
        return np.array(mi.render(other, spp=spp, seed=seed), dtype=np.float32)
    from thinlens.camera import with_target_filter
    return tl.render(with_target_filter(scene, spec), spp=spp, seed=seed).astype(np.float32)


def _warned(result) -> bool:
    """Whether the fit warned that its lens is biased by the target's filter: a score test beyond FitConfig.blur_z."""
    from thinlens import FitConfig
    limit = FitConfig().blur_z
    return any(z is not None and abs(z) > limit for z in (result.blur_z, result.filter_shape_z))


def excess_variance(spec) -> float:
    """Var k - 1/12 (px^2) of the filter ``spec``'s 1D kernel: what the estimate route should find."""
    from thinlens.filters import parse
    return parse(spec).variance - parse("box").variance


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["tilted_plane", "spheres", "box_wall"])
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--target-spp", type=int, default=1024)
    ap.add_argument("--route", choices=("given", "estimate"), default="given")
    ap.add_argument("--filters", nargs="+", default=None, metavar="SPEC",
                    help="only these target filters (of box, tent, gaussian, mitchell, blackman-harris:1.5)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    import thinlens as tl
    from thinlens.benchmarks import TRUTHS
    from thinlens.scenes import example_path

    keys = ["scene", "target_filter", "given", "focus_err", "angle_err", "focus_se", "angle_se", "focus_z", "angle_z",
            "se_ratio_focus", "se_ratio_angle", "time_ratio", "target_blur", "filter_excess", "shape_z", "status", "verdict"]
    rows = []
    for name in args.scenes:
        truth = TRUTHS[name]
        scene = tl.load_scene(example_path(name), width=args.width, height=args.height, spp=args.spp)
        tl.set_lens(scene, focus_dist=truth[0], defocus_angle=truth[1])
        plain = None
        # the box target once, fitted plain (no target_filter: the baseline) and with "box" given
        fits = [(rfilter, key, route) for rfilter, key in FILTERS
                for route in ((None, key) if key == "box" else (key,))
                if route is None or args.filters is None or key in args.filters]
        targets = {}
        for rfilter, key, spec in fits:
            if key not in targets:
                targets[key] = target_with(scene, rfilter, key, args.target_spp, seed=31337)
            if spec is not None and args.route == "estimate":
                spec = "estimate"
            r = tl.fit(scene, targets[key], target_filter=spec, progress=False)
            rel = [r.focus_dist / truth[0] - 1, r.defocus_angle / truth[1] - 1]
            se = [r.focus_dist_stderr / r.focus_dist, r.defocus_angle_stderr / r.defocus_angle]
            plain = plain or (se, r.wall_time_s)
            ok = r.status == "converged" and all(abs(e) <= max(0.005, 3 * s) for e, s in zip(rel, se))
            row = dict(scene=name, target_filter=key, given=spec or "no (plain fit)",
                       focus_err=f"{100 * rel[0]:+.2f}%", angle_err=f"{100 * rel[1]:+.2f}%",
                       focus_se=f"{100 * se[0]:.2f}%", angle_se=f"{100 * se[1]:.2f}%",
                       focus_z=f"{rel[0] / se[0]:+.1f}", angle_z=f"{rel[1] / se[1]:+.1f}",
                       se_ratio_focus=f"{se[0] / plain[0][0]:.3f}", se_ratio_angle=f"{se[1] / plain[0][1]:.3f}",
                       time_ratio=f"{r.wall_time_s / plain[1]:.2f}",
                       target_blur="" if r.target_blur is None else
                       f"{r.target_blur:.3f} ± {r.target_blur_stderr:.3f}",
                       filter_excess=f"{excess_variance(key):.3f}",
                       shape_z="" if r.filter_shape_z is None else f"{r.filter_shape_z:+.1f}",
                       status=r.status, verdict="pass" if ok else "fail, warned" if _warned(r) else "fail")
            rows.append(row)
            print(" ".join(f"{k}={row[k]}" for k in keys), flush=True)
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(r[k] for k in keys) + " |" for r in rows]
    print("\n".join(lines))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "filters.md").write_text("\n".join(lines) + "\n")
        with open(out / "filters.csv", "w", newline="") as fh:
            wr = csv.DictWriter(fh, keys)
            wr.writeheader()
            wr.writerows(rows)
    failed = [r for r in rows if r["verdict"] != "pass"]
    print(f"{len(rows) - len(failed)} passed, {len(failed)} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
