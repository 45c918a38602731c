#!/usr/bin/env python3
"""Edges of the indirect light: the AD Jacobian against the flow one along the interior's ceiling crease.

``suite.interior`` (64x48, lens 2.6 / 4 deg) has a band of blocks along the ceiling-back-wall
crease where the AD Jacobian, edge term included, is off against finite differences and the
flow Jacobian is not (docs/edges.md, section 8). This runs both on the crease's pixel rows
(the sum of each row's inner columns, channels summed, mean and standard error over
``--seeds``) for four versions of the scene:

- ``path 6``: as it is (path, max_depth 6);
- ``direct``: no bounce: the crease is then a primary edge only, which the edge term traces;
- ``path 3``: fewer bounces;
- ``flush light``: path 6, the area light moved from 0.02 below the ceiling to 0.0005, so the
  walls' band above the light's plane (lit by no direct light) is gone.

Where the two agree under ``direct`` and not with bounces, the missing term is the indirect
light's own edges (a bounce ray crossing a crease or a shadow's border as its hit point moves),
which AD through the path does not carry.

    python scripts/experiments/indirect_edges.py [--seeds 4] [--spp 1024]
"""
import argparse
import os
import warnings

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")

LENS = (2.6, 4.0)
ROWS = range(3, 12)  # pixel rows of the 64x48 film around the crease (at row ~7.7)
COLS = slice(8, 56)


def variants():
    import mitsuba as mi

    from thinlens import suite
    T = mi.ScalarTransform4f

    def scene(integrator=None, light_y=None):
        d = suite.interior(w=64, h=48, spp=64)
        if integrator is not None:
            d["integrator"] = integrator
        if light_y is not None:
            d["light"]["to_world"] = T().translate([0, light_y, 1.6]).rotate([1, 0, 0], 90).scale(0.35)
        return d
    return {"path 6": scene(), "direct": scene({"type": "direct"}),
            "path 3": scene({"type": "path", "max_depth": 3}), "flush light": scene(light_y=1.9995)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--spp", type=int, default=1024, help="the AD Jacobian's; the flow one's is 4x")
    args = ap.parse_args(argv)
    import numpy as np

    import thinlens as tl
    warnings.simplefilter("ignore")
    f, a = LENS
    for name, d in variants().items():
        sc = tl.load_scene(d, focus_dist=f, defocus_angle=a)
        rows = {}
        for method, spp in (("flow", 4 * args.spp), ("ad", args.spp)):
            js = np.array([tl.jacobian(sc, focus_dist=f, defocus_angle=a, spp=spp, seed=900 + k, method=method)[1]
                           for k in range(args.seeds)], np.float64).sum(axis=3)
            rows[method] = js[:, list(ROWS)][:, :, COLS].sum(axis=2)  # (seeds, rows, 2)
        m = {k: v.mean(0) for k, v in rows.items()}
        se = np.sqrt(sum(v.var(0, ddof=1) / len(v) for v in rows.values()))
        z = (m["ad"] - m["flow"]) / se
        print(f"\n{name}: row sums of d/d focus_dist (flow, ad, se of the difference) | d/d angle; "
              f"chi2/row of ad - flow {np.mean(z[:, 0] ** 2):.1f} / {np.mean(z[:, 1] ** 2):.1f}")
        for i, r in enumerate(ROWS):
            print(f"  row {r:2d}: {m['flow'][i, 0]:8.3f} {m['ad'][i, 0]:8.3f} {se[i, 0]:6.3f} | "
                  f"{m['flow'][i, 1]:8.3f} {m['ad'][i, 1]:8.3f} {se[i, 1]:6.3f}", flush=True)


if __name__ == "__main__":
    main()
