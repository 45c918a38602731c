"""What the benchmark and experiment scripts share (``scripts/bench/``, ``scripts/experiments/``).

A lens per bundled example (the truths the cost and accuracy tables use),
the target a fit is given in those scripts (Mitsuba's own ``thinlens`` at the
scene's lens) and the render-equivalent: the seconds of one warm render at the
scene's own settings, the unit every fit cost is reported in.
"""
from __future__ import annotations

import time

import mitsuba as mi
import numpy as np

from .camera import builtin_twin
from .render import render

#: A lens per example, inside its depth range.
TRUTHS = {"tilted_plane": (3.5, 2.5), "spheres": (6.5, 3.0), "box_wall": (8.0, 2.0)}


def builtin_target(scene, *, spp: int, seed: int = 31337) -> np.ndarray:
    """Mitsuba's ``thinlens`` at the scene's current lens, same pose, film and integrator, as float32 (H, W, C)."""
    return np.array(mi.render(builtin_twin(scene), spp=int(spp), seed=int(seed)), dtype=np.float32)


def timed(fn) -> float:
    """Wall seconds of ``fn()``."""
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def render_seconds(scene, *, repeats: int = 3) -> float:
    """One render-equivalent (RE): the best of ``repeats`` warm renders at the scene's settings, after one to compile."""
    render(scene, seed=1)
    return min(timed(lambda k=k: render(scene, seed=2 + k)) for k in range(repeats))
