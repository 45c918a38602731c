"""Fits on the slit scene (``thinlens.suite.slit``) with the exposure fitted and fixed: the angle's error and stderrs.

    .venv/bin/python scripts/experiments/slit_exposure.py [--width 48 --height 32] [--angle 8] [--spp 128] [--seeds 4]
    .venv/bin/python scripts/experiments/slit_exposure.py --width 96 --height 64 --angle 0.5 --blind --seeds 1

Target: Mitsuba's thinlens at (5, --angle), 4096 spp, seed 4242. Each fit starts at (5.3, 1.6 x angle)
(``--blind``: the global search, the fit's own spp, exposure fitted only) at --spp with max_spp --spp.
Prints per seed the estimates, their stderrs and z against the truth, and the angle's stderr ratio fitted /
fixed: fitting the gain can only lose information on the lens, so the ratio is at least about 1.
"""
import argparse

import thinlens as tl
from thinlens import suite
from thinlens.benchmarks import builtin_target


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--width", type=int, default=48)
    ap.add_argument("--height", type=int, default=32)
    ap.add_argument("--angle", type=float, default=8.0)
    ap.add_argument("--spp", type=int, default=128)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--blind", action="store_true")
    a = ap.parse_args(argv)
    scene = tl.load_scene(suite.slit(a.width, a.height, 64))
    tl.set_lens(scene, focus_dist=5.0, defocus_angle=a.angle)
    target = builtin_target(scene, spp=4096, seed=4242)
    kw = dict(progress=False) if a.blind else dict(init=(5.3, 1.6 * a.angle), spp=a.spp, max_spp=a.spp, progress=False)
    for seed in range(a.seeds):
        out = {}
        for ex in ("fit",) if a.blind else ("fit", "fixed"):
            r = tl.fit(scene, target, exposure=ex, seed=seed, **kw)
            out[ex] = r
            print(f"seed {seed} exposure={ex}: ({r.focus_dist:.4f} ± {r.focus_dist_stderr:.4f}, "
                  f"{r.defocus_angle:.3f} ± {r.defocus_angle_stderr:.3f}) z=({(r.focus_dist - 5) / r.focus_dist_stderr:+.1f}, "
                  f"{(r.defocus_angle - a.angle) / r.defocus_angle_stderr:+.1f}) {r.status}", flush=True)
        if "fixed" in out:
            print(f"seed {seed}: angle stderr fitted / fixed {out['fit'].defocus_angle_stderr / out['fixed'].defocus_angle_stderr:.2f}")


if __name__ == "__main__":
    main()
