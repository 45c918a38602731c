#!/usr/bin/env python3
"""A short tour of the thinlens API: render a focus sweep, compare with Mitsuba's thinlens, differentiate.

    python examples/render_dof.py [--out out/render_dof]
"""
import argparse
from pathlib import Path

import mitsuba as mi
import numpy as np

import thinlens as tl
from thinlens.imageio import write_png
from thinlens.scenes import example_path
from thinlens.camera import builtin_twin

ap = argparse.ArgumentParser()
ap.add_argument("--out", default="out/render_dof")
args = ap.parse_args()
out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)

# 1. A scene whose perspective camera becomes dr_thinlens.
scene = tl.load_scene(example_path("spheres"), width=192, height=144, spp=64)

# 2. A focus sweep: the focal plane on each sphere in turn (depths 4, 6.5, 10).
for f in (4.0, 6.5, 10.0):
    img = tl.render(scene, focus_dist=f, defocus_angle=4.0, spp=128)
    write_png(out / f"focus_{f:g}.png", img)
    print(f"focus_dist={f:g}: wrote {out / f'focus_{f:g}.png'}")

# 3. The same camera in Mitsuba's built-in thinlens: same seed, same image.
tl.set_lens(scene, focus_dist=6.5, defocus_angle=4.0)
print("built-in parameters:", tl.builtin_thinlens_params(6.5, 4.0))
ours = tl.render(scene, spp=64, seed=7)
theirs = np.array(mi.render(builtin_twin(scene), spp=64, seed=7))
print(f"max |dr_thinlens - thinlens| at one seed: {np.abs(ours - theirs).max():.2e}")

# 4. Derivatives of the image with respect to the lens (Dr.Jit forward-mode AD).
img, jac = tl.jacobian(scene, focus_dist=6.5, defocus_angle=4.0, spp=64)
for k, name in enumerate(("d/d focus_dist", "d/d defocus_angle")):
    g = jac[..., k].mean(-1)
    lim = np.percentile(np.abs(g), 99) or 1.0
    write_png(out / f"jacobian_{k}.png", np.clip(0.5 + 0.5 * g / lim, 0, 1)[..., None])
    print(f"{name}: mean |J| = {np.abs(g).mean():.4g} per unit; wrote {out / f'jacobian_{k}.png'}")
tl.write_exr(out / "image.exr", img, dict(focus_dist=6.5, defocus_angle=4.0, spp=64))
