"""Heavy tails of the path-traced lens Jacobian: the flow estimator against the AD one, where they were seen.

    .venv/bin/python scripts/experiments/fireflies.py [--spp 1024] [--methods flow,ad]

The scene of the report (``suite.garden``: three spheres on a textured ground,
``path`` max_depth 3, constant sky and a directional sun, 160x120) at lens
(4.2, 2.5). For each method and seeds 9 and 10: the largest |d image / d
focus_dist| of any pixel (summed over channels), and the two seeds' difference
over the norm of their mean. The AD estimator differentiates every path vertex
(hit-point velocities ~ 1/cos at grazing secondary rays, the sampled
directions' pdfs), so single samples can carry a pixel's derivative many times
over; the flow estimator's samples are radiance differences, bounded by the
radiance's range times (2/t) or (t/f)|S u|.
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")

import numpy as np  # noqa: E402

import thinlens as tl  # noqa: E402
from thinlens import suite as S  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=1024)
    ap.add_argument("--methods", default="flow,ad")
    a = ap.parse_args()
    f, ang = 4.2, 2.5
    sc = tl.load_scene(S.garden(w=160, h=120, spp=a.spp), focus_dist=f, defocus_angle=ang)
    for m in a.methods.split(","):
        t = time.perf_counter()
        js = [tl.jacobian(sc, focus_dist=f, defocus_angle=ang, spp=a.spp, seed=s, method=m)[1].sum(axis=2)
              for s in (9, 10)]
        dt = (time.perf_counter() - t) / 2
        mean = 0.5 * (js[0] + js[1])
        for p, name in enumerate(("focus_dist", "angle")):
            rel = np.linalg.norm(js[0][..., p] - js[1][..., p]) / np.linalg.norm(mean[..., p])
            print(f"{m:5} {name:10}: largest |pixel| seed 9 {np.abs(js[0][..., p]).max():9.3f}, seed 10 "
                  f"{np.abs(js[1][..., p]).max():9.3f}; |J9 - J10| / |mean| {rel:7.3f}  ({dt:.1f} s a call)")


if __name__ == "__main__":
    main()
