#!/usr/bin/env python3
"""Targets rendered with other pixel filters, fitted blind with that filter given (``target_filter``).

    python scripts/bench/filter_targets.py [--scenes tilted_plane spheres box_wall] [--width 128 --height 96]
                                           [--spp 64] [--target-spp 1024] [--out DIR]

For each scene (at ``thinlens.benchmarks.TRUTHS``) and each filter, the
target is Mitsuba's own ``thinlens`` with that film ``rfilter`` (box, tent,
gaussian, mitchell); Mitsuba has no Blackman-Harris, so that target is
``dr_thinlens`` with ``pixel_filter="blackman-harris:1.5"`` (Cycles' default)
at a seed of its own. Each is fitted blind with the filter given, and the
box target also without it (the plain fit: its stderr is the baseline the
others are compared with). Prints a table of errors, stderrs, error/stderr,
the stderr ratio to the plain box fit and the verdict: within max(0.5%,
3 stderr) and status ``converged``. Writes DIR/filters.md and .csv when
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["tilted_plane", "spheres", "box_wall"])
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--target-spp", type=int, default=1024)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    import thinlens as tl
    from thinlens.benchmarks import TRUTHS
    from thinlens.scenes import example_path

    keys = ["scene", "target_filter", "given", "focus_err", "angle_err", "focus_se", "angle_se", "focus_z", "angle_z",
            "se_ratio_focus", "se_ratio_angle", "status", "verdict"]
    rows = []
    for name in args.scenes:
        truth = TRUTHS[name]
        scene = tl.load_scene(example_path(name), width=args.width, height=args.height, spp=args.spp)
        tl.set_lens(scene, focus_dist=truth[0], defocus_angle=truth[1])
        plain = None
        # the box target once, fitted plain (no target_filter: the baseline) and with "box" given
        fits = [(rfilter, s) for rfilter, spec in FILTERS for s in ((None, spec) if spec == "box" else (spec,))]
        targets = {}
        for rfilter, spec in fits:
            key = spec or "box"
            if key not in targets:
                targets[key] = target_with(scene, rfilter, key, args.target_spp, seed=31337)
            r = tl.fit(scene, targets[key], target_filter=spec, progress=False)
            rel = [r.focus_dist / truth[0] - 1, r.defocus_angle / truth[1] - 1]
            se = [r.focus_dist_stderr / r.focus_dist, r.defocus_angle_stderr / r.defocus_angle]
            plain = plain or se
            ok = r.status == "converged" and all(abs(e) <= max(0.005, 3 * s) for e, s in zip(rel, se))
            row = dict(scene=name, target_filter=spec or "box", given="yes" if spec else "no (plain fit)",
                       focus_err=f"{100 * rel[0]:+.2f}%", angle_err=f"{100 * rel[1]:+.2f}%",
                       focus_se=f"{100 * se[0]:.2f}%", angle_se=f"{100 * se[1]:.2f}%",
                       focus_z=f"{rel[0] / se[0]:+.1f}", angle_z=f"{rel[1] / se[1]:+.1f}",
                       se_ratio_focus=f"{se[0] / plain[0]:.3f}", se_ratio_angle=f"{se[1] / plain[1]:.3f}",
                       status=r.status, verdict="pass" if ok else "fail")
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
