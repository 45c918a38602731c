"""What the benchmark and experiment scripts share (``scripts/bench/``, ``scripts/experiments/``).

A lens per bundled example (the truths the cost and accuracy tables use), the
scenes the lens Jacobian is validated and timed on, the target a fit is given in those scripts (Mitsuba's own ``thinlens`` at the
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

#: The lens Jacobian's scenes (``validate_jacobian.py``, ``bench_jacobian.py``): name -> (bundled example or
#: ``thinlens.suite`` builder, lens, full size (width, height), what it stands for).
JACOBIAN_SCENES = {
    "spheres": ("spheres", (6.5, 3.0), (256, 192), "example: spheres, silhouettes (direct)"),
    "box_wall": ("box_wall", (8.0, 3.0), (256, 192), "example: mesh cube before a wall (direct)"),
    "tilted_plane": ("tilted_plane", (5.0, 4.0), (256, 192), "example: textured plane at 50 deg"),
    "single_plane": ("single_plane", (3.0, 3.0), (256, 192), "example: one fronto-parallel plane"),
    "garden": ("garden", (4.2, 2.5), (160, 120), "path depth 3, sky + sun, spheres on the ground"),
    "cover": ("cover", (10.3, 0.6), (160, 90), "path depth 4, envmap, fov_y 20, rough conductor"),
    "interior": ("interior", (2.6, 4.0), (128, 96), "Cornell-like room, area light, path depth 6"),
    "shapes": ("shapes", (3.1, 3.0), (160, 120), "cylinder, smooth PLY torus, cube; point light"),
    "wide": ("wide", (2.3, 2.2), (128, 96), "fov 70, cubes and spheres"),
    "macro": ("garden", (0.93, 9.0), (160, 120), "garden, focus 0.93, 9 deg: blur of tens of px"),
    "subtle": ("garden", (5.3, 0.55), (160, 120), "garden, blur under 1 px"),
    "shadow": ("shadow", (3.5, 2.5), (128, 96), "hard shadows of a point light are the image's structure"),
    "cycles": ("cycles", (5.2, 2.2), (96, 72), "Blender scene: 61k-triangle meshes"),
    "meshes": ("meshes", (4.2, 2.5), (320, 240), "3 x 20k-triangle icospheres, 125k-triangle ground, path depth 2"),
}


#: Side of the blocks the Jacobian's validation sums (validate_jacobian.py): a height derived from a width is a multiple.
BLOCK = 8


def block_height(width: int, w0: int, h0: int) -> int:
    """The height at ``width`` of a w0 x h0 film's aspect, a multiple of :data:`BLOCK` (at least one block)."""
    return max(BLOCK, int(round(width * h0 / w0 / BLOCK)) * BLOCK)


def jacobian_scene(name: str, spp: int, width: int | None = None, height: int | None = None):
    """The :data:`JACOBIAN_SCENES` scene ``name`` at ``spp`` (and a size other than its own), its lens set.
    A ``width`` without a ``height``: the scene's aspect (:func:`block_height`)."""
    from . import suite
    from .render import load_scene
    from .scenes import EXAMPLES, example_path
    key, (f, a), (w0, h0), _ = JACOBIAN_SCENES[name]
    w = width or w0
    h = height or (block_height(w, w0, h0) if width else h0)
    if key in EXAMPLES:
        return load_scene(example_path(key), width=w, height=h, spp=spp, focus_dist=f, defocus_angle=a)
    d = getattr(suite, key)(w=w, h=h, spp=spp)
    if isinstance(d, dict):
        return load_scene(d, focus_dist=f, defocus_angle=a)
    return load_scene(d, width=w, height=h, spp=spp, focus_dist=f, defocus_angle=a)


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
