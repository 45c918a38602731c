"""Cost of the lens Jacobian with the edge term, over one primal render at equal spp.

    .venv/bin/python scripts/bench/bench_edges.py [--scene spheres] [--width 256 --height 192 --spp 64]

Times, in one process and after one warm-up call each (kernel compilation is
cached), the fastest of --repeat calls (the CPUs are shared) of: thinlens.render (primal),
thinlens.jacobian(edges=False) (interior term only), edges.boundary_jacobian
at the default budget, and thinlens.jacobian(edges=True). Prints the ratios
to the primal render. Goal: jacobian(edges=True) / render <= 3 (at most 4).
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")

import numpy as np  # noqa: E402

import thinlens as tl  # noqa: E402
from thinlens import edges as E  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def timed(fns, repeat):
    """Interleaved timings: each round runs every function once (after one warm-up round)."""
    for fn in fns.values():
        fn()  # warm-up: compiles and caches the kernels
    ts = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            t = time.perf_counter()
            fn()
            ts[k].append(time.perf_counter() - t)
    return {k: np.array(v) for k, v in ts.items()}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="spheres")
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--focus-dist", type=float, default=6.5)
    ap.add_argument("--defocus-angle", type=float, default=3.0)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    lens = dict(focus_dist=a.focus_dist, defocus_angle=a.defocus_angle)
    sc = tl.load_scene(EXAMPLES / f"{a.scene}.xml", width=a.width, height=a.height, spp=a.spp, **lens)
    edge_spp = E.edge_spp(a.spp)
    ts = timed({
        "primal render": lambda: tl.render(sc, spp=a.spp, seed=1, **lens),
        "jacobian(edges=False)": lambda: tl.jacobian(sc, spp=a.spp, seed=1, edges=False, **lens),
        "boundary_jacobian": lambda: E.boundary_jacobian(sc, spp=edge_spp, seed=1),
        "jacobian(edges=True)": lambda: tl.jacobian(sc, spp=a.spp, seed=1, **lens),
    }, a.repeat)
    print(f"scene {a.scene} {a.width}x{a.height}, spp {a.spp}, edge spp {edge_spp} "
          f"(EDGE_SPP_RATIO {E.EDGE_SPP_RATIO}), lens f={a.focus_dist} angle={a.defocus_angle}, "
          f"{a.repeat} interleaved rounds")
    base = ts["primal render"]
    print(f"  {'':24} {'fastest/s':>9} {'ratio of fastest':>17} {'median of per-round ratios':>27}")
    for k, v in ts.items():
        print(f"  {k:24} {v.min():9.3f} {v.min() / base.min():17.2f} {np.median(v / base):27.2f}")
    print("  goal: jacobian(edges=True) / primal render <= 3 (at most 4)")


if __name__ == "__main__":
    main()
