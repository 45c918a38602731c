"""focus_dist's film-motion pair in the flow Jacobian: the pixel-border pair, the pivot pair, the pilot's choice.

    .venv/bin/python scripts/experiments/flow_pairs.py [--scenes spheres,macro] [--spp 256] [--seeds 8]

Per scene (64 px wide, its lens, ``thinlens.benchmarks.JACOBIAN_SCENES``):
``thinlens.flow.flow_jacobian`` with ``pairs`` = border, pivot and chosen (the default), --seeds
seeds each, channels summed. Printed per pairs: focus_dist's noise/norm (the seed-to-seed spread over
the norm of the mean of every run) and seconds a call (warm); and the oracle: the noise if every
pixel took the pair of lower measured variance (the bound a per-pixel choice can reach). The angle's
column is the rim term alone, the same for every pairs (docs/jacobian.md §3).
"""
import argparse
import os
import time
import warnings

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")

import numpy as np  # noqa: E402

from thinlens import flow  # noqa: E402
from thinlens.benchmarks import JACOBIAN_SCENES, jacobian_scene  # noqa: E402
from thinlens.camera import set_lens  # noqa: E402

PAIRS = ("border", "pivot", "chosen")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="spheres,macro,subtle,garden,shadow,interior")
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--seeds", type=int, default=8)
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    print("scene      " + "  ".join(f"{p:>16s}" for p in PAIRS) + "   oracle  (focus_dist noise/norm, s/call)")
    for name in a.scenes.split(","):
        _, (f, ang), _, _ = JACOBIAN_SCENES[name]
        sc = jacobian_scene(name, a.spp, 64)
        s = set_lens(sc, focus_dist=f, defocus_angle=ang)
        runs, secs = {}, {}
        for pairs in PAIRS:
            flow.flow_jacobian(sc, s, sc.integrator(), a.spp, 1, pairs=pairs)  # compiles its kernels
            t0 = time.perf_counter()
            runs[pairs] = np.array([flow.flow_jacobian(sc, s, sc.integrator(), a.spp, 1000 + 17 * k, pairs=pairs)[1]
                                    for k in range(a.seeds)], np.float64).sum(axis=3)[..., 0]
            secs[pairs] = (time.perf_counter() - t0) / a.seeds
        norm2 = (np.concatenate(list(runs.values())).mean(0) ** 2).sum()
        var = {p: r.var(0, ddof=1) for p, r in runs.items()}
        oracle = np.sqrt(np.minimum(var["border"], var["pivot"]).sum() / norm2)
        print(f"{name:10s} " + "  ".join(f"{np.sqrt(var[p].sum() / norm2):8.3f} ({secs[p]:4.2f} s)" for p in PAIRS)
              + f"   {oracle:6.3f}", flush=True)


if __name__ == "__main__":
    main()
