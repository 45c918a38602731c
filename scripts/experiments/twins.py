#!/usr/bin/env python3
"""The blur-profile misfit of every local minimum of the twin scan, at each example's and fit-suite case's truth.

    python scripts/experiments/twins.py

For each scene (its pinhole depths, ``thinlens.fitting.scene_depths``) and
truth, the scan of ``thinlens.fitting.twins.misfit_scan`` and its local minima
away from the truth (more than 5% in inverse focus), with their misfits, and
the twins ``twins()`` names at the default ``FitConfig.twin_misfit``. What
docs/fit.md ("Twins") quotes.
"""
import numpy as np

import thinlens as tl
from thinlens import suite
from thinlens.benchmarks import TRUTHS
from thinlens.fitting import FitConfig
from thinlens.fitting.scene import scene_depths
from thinlens.fitting.twins import local_minima, misfit_scan, twins
from thinlens.scenes import example_path


def row(name, scene, truth):
    depths = scene_depths(scene)
    foci, angles, misfit = misfit_scan(depths, *truth)
    mins = [(foci[i], angles[i], misfit[i]) for i in local_minima(misfit) if abs(truth[0] / foci[i] - 1) > 0.05]
    named = twins(depths, *truth, max_misfit=FitConfig().twin_misfit)
    text = ", ".join(f"({f:.3g}, {a:.3g}) {m:.3f}" for f, a, m in sorted(mins, key=lambda x: x[2])[:3]) or "none"
    tw = ", ".join(f"({t.focus_dist:.3g}, {t.defocus_angle:.3g})" for t in named) or "none"
    print(f"| {name} | {truth} | {text} | {tw} |", flush=True)


def main():
    print("| scene | truth | local minima (focus, angle) misfit, best 3 | twins named |")
    print("|---|---|---|---|")
    for name, truth in TRUTHS.items():
        row(name, tl.load_scene(example_path(name)), truth)
    for c in suite.CASES:
        row(c.name, tl.load_scene(c.build()), tuple(float(x) for x in c.truth))


if __name__ == "__main__":
    main()
