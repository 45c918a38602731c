#!/usr/bin/env python3
"""The paired estimate's variance with noise weights against every pixel alike, at each scene's truth.

    python scripts/experiments/noise_weights.py [--cases a,b,...] [--spp 256] [--pairs 3] [--floors 0.1,0.3,1]

For each bundled example (its truth in ``thinlens.benchmarks.TRUTHS``) and
each fit-suite case with Mitsuba's target (2048 spp): a pilot pair at the
fit's spp/2 (32; ``--pilot-spp``) gives the weights of ``thinlens.fitting.weights`` at each
floor (radius ``FitConfig().noise_radius``); then ``--pairs`` independent
pairs of renders and flow Jacobians at ``--spp`` give the cluster-jackknife
covariance of the paired estimating equation (``covariance_pair``, as the
fit's final stage computes it) with each weighting. Printed: the flat
weighting's stderrs (% of the truth) and, per floor, the median over pairs
of each variance over the flat one (under 1: fewer samples for the same
stderr). What docs/fit.md ("Noise weights") quotes.
"""
import argparse
import time

import numpy as np

import thinlens as tl
from thinlens import suite
from thinlens.benchmarks import TRUTHS, builtin_target
from thinlens.fitting import FitConfig
from thinlens.fitting.checks import _check_target
from thinlens.fitting.uncertainty import covariance_pair
from thinlens.fitting.weights import noise_weights
from thinlens.scenes import example_path

DEFAULT = ",".join(list(TRUTHS) + [c.name for c in suite.CASES if c.target_file is None and c.expect == "converged"])


def scene_target_truth(name):
    if name in TRUTHS:
        scene = tl.load_scene(example_path(name))
        tl.set_lens(scene, focus_dist=TRUTHS[name][0], defocus_angle=TRUTHS[name][1])
        return scene, builtin_target(scene, spp=2048), TRUTHS[name]
    c = suite.case(name)
    scene, target, _ = suite.scene_and_target(c)
    return scene, target, c.truth


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default=DEFAULT)
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--floors", default="0.1,0.3,1")
    ap.add_argument("--pilot-spp", type=int, default=32, help="spp of each pilot render (the fit's: spp/2)")
    args = ap.parse_args()
    floors = [float(x) for x in args.floors.split(",")]
    radius = FitConfig().noise_radius
    print(f"| scene | flat stderr (focus, angle) at {args.spp} spp | "
          + " | ".join(f"variance / flat, floor {fl:g}" for fl in floors) + " | seconds |")
    print("|---|---|" + "---|" * len(floors) + "---|")
    for name in args.cases.split(","):
        t0 = time.perf_counter()
        scene, target, (f, a) = scene_target_truth(name)
        target, mask = _check_target(scene, target, None, [])  # the fit's hot-pixel and NaN mask
        pilot = np.stack([tl.render(scene, focus_dist=f, defocus_angle=a, spp=args.pilot_spp, seed=s)
                          for s in (901, 902)])
        weights = [mask] + [noise_weights(pilot, mask, radius=radius, floor=fl) for fl in floors]
        se = [[] for _ in weights]
        for k in range(args.pairs):
            pair = [tl.jacobian(scene, focus_dist=f, defocus_angle=a, spp=args.spp, seed=11 + 2 * k + i) for i in (0, 1)]
            imgs, jacs = (np.stack(x).astype(np.float64) for x in zip(*pair))
            for i, w in enumerate(weights):
                cov, _ = covariance_pair(jacs, imgs, np.asarray(target, np.float64) * (mask > 0), w)
                se[i].append(np.sqrt(np.diag(cov)) / np.array([f, a]))
        med = [np.median(s, axis=0) for s in se]
        ratios = " | ".join(f"{(m[0] / med[0][0]) ** 2:.2g}, {(m[1] / med[0][1]) ** 2:.2g}" for m in med[1:])
        print(f"| {name} | {100 * med[0][0]:.3f}%, {100 * med[0][1]:.3f}% | {ratios} | "
              f"{time.perf_counter() - t0:.0f} |", flush=True)


if __name__ == "__main__":
    main()
