"""Blind fits on scenes unlike the suite's, set up as a user's would be: the films' default rfilters, other
integrators and samplers, instances, an envmap, a spot light.

    .venv/bin/python scripts/experiments/user_scenes/run.py --out DIR [--scenes corridor,shelf,knot,glass]

| scene | what |
|---|---|
| corridor | ``direct``, box film, point light: hard shadows of four boxes receding in depth, focus behind them |
| shelf | ``path`` depth 5, hdrfilm's default (Gaussian) film, spot light + dim sky, rough gold sphere, cylinder, cube |
| knot | ``volpath`` depth 4, ``multijitter``, tent film, an envmap with a sun, three instances of a torus-knot mesh |
| glass | ``path`` depth 8, Gaussian film, a glass sphere before a textured wall, sky + sun, a visible area light |

Each target is Mitsuba's built-in ``thinlens`` at 4096 spp (seed 12345) from the scene's own XML; the fit is
``thinlens.fit`` with its defaults (blind, ``jacobian="ad"``). Writes DIR/SCENE.xml, the knot's mesh and
envmap, DIR/SCENE_target.exr and DIR/SCENE_fit.json, and prints a row per scene.
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

import thinlens as tl

HERE = Path(__file__).resolve().parent
TEXTURES = HERE.parents[2] / "examples" / "textures"
#: scene: (focus_dist, defocus_angle) of its target
LENSES = {"corridor": (7.5, 1.5), "shelf": (4.6, 2.0), "knot": (3.1, 2.5), "glass": (4.0, 2.2)}


def knot_assets(out: Path):
    """A (2, 3) torus-knot tube mesh (19200 triangles) and a latitude-longitude sky with a sun, into ``out``."""
    import mitsuba as mi
    n, m = 400, 24
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = np.cos(3 * t) + 2
    c = np.stack([r * np.cos(2 * t), r * np.sin(2 * t), -np.sin(3 * t)], 1) * 0.18
    tangent = np.gradient(c, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.cross(tangent, [0.0, 0.0, 1.0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    binormal = np.cross(tangent, normal)
    ph = np.linspace(0, 2 * np.pi, m, endpoint=False)[None, :, None]
    verts = (c[:, None] + 0.07 * (np.cos(ph) * normal[:, None] + np.sin(ph) * binormal[:, None])).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    a, b = i * m + j, i * m + (j + 1) % m
    cc, d = ((i + 1) % n) * m + j, ((i + 1) % n) * m + (j + 1) % m
    faces = np.concatenate([np.stack([a, cc, b], -1).reshape(-1, 3), np.stack([b, cc, d], -1).reshape(-1, 3)])
    mesh = mi.Mesh("knot", len(verts), len(faces))
    p = mi.traverse(mesh)
    p["vertex_positions"] = mi.Float(verts.astype(np.float32).ravel())
    p["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
    p.update()
    mesh.write_ply(str(out / "knot.ply"))
    h, w = 128, 256
    th = ((np.arange(h) + 0.5) / h * np.pi)[:, None, None]
    phi = ((np.arange(w) + 0.5) / w * 2 * np.pi)[None, :, None]
    up = th < np.pi / 2
    sky = np.where(up, (0.3 + 0.7 * np.clip(np.cos(th), 0, 1)) * np.array([0.5, 0.7, 1.0]), np.array([0.25, 0.2, 0.15]))
    sky = sky + 200 * np.exp(-((th - 0.7) ** 2 + (phi - 2.0) ** 2) / 0.003) * np.array([1.0, 0.9, 0.7])
    mi.Bitmap(sky.astype(np.float32)).write(str(out / "sky.exr"))


def target(xml: Path, lens, out: Path) -> np.ndarray:
    """The built-in thinlens's image of the scene at ``lens``, 4096 spp: the XML's sensor made a thinlens."""
    import mitsuba as mi
    f, a = lens
    radius = f * math.tan(math.radians(a) / 2)
    thin = out / f"_{xml.stem}_thinlens.xml"
    thin.write_text(xml.read_text().replace(
        '<sensor type="perspective">',
        f'<sensor type="thinlens"><float name="focus_distance" value="{f}"/>'
        f'<float name="aperture_radius" value="{radius}"/>'))
    img = np.array(mi.render(mi.load_file(str(thin)), spp=4096, seed=12345), dtype=np.float32)
    tl.write_exr(str(out / f"{xml.stem}_target.exr"), img)
    return img


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--scenes", default=",".join(LENSES))
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    names = [s for s in a.scenes.split(",") if s]
    for s in names:
        if s not in LENSES:
            ap.error(f"--scenes: unknown scene {s!r}")
    if "knot" in names:
        knot_assets(a.out)
    print("| scene | truth (f, angle) | estimate ± stderr | error / stderr | status | jacobian | spp | wall s |")
    print("|---|---|---|---|---|---|---|---|")
    for s in names:
        xml = a.out / f"{s}.xml"
        xml.write_text((HERE / f"{s}.xml").read_text().replace("../../../examples/textures", str(TEXTURES)))
        f, ang = LENSES[s]
        img = target(xml, (f, ang), a.out)
        t0 = time.perf_counter()
        r = tl.fit(tl.load_scene(str(xml)), img, progress=False)
        wall = time.perf_counter() - t0
        r.to_json(a.out / f"{s}_fit.json")
        zf, za = (r.focus_dist - f) / r.focus_dist_stderr, (r.defocus_angle - ang) / r.defocus_angle_stderr
        print(f"| {s} | ({f}, {ang}) | {r.focus_dist:.4f} ± {r.focus_dist_stderr:.4f}, {r.defocus_angle:.4f} ± "
              f"{r.defocus_angle_stderr:.4f} | {zf:+.2f}, {za:+.2f} | {r.status} | {r.jacobian} | {r.spp} | "
              f"{wall:.0f} |", flush=True)
        for w in r.warnings:
            print(f"  warning: {w}")


if __name__ == "__main__":
    main()
