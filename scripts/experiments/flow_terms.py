"""The flow Jacobian's focus_dist derivative with the pixel-border pair, split into its rim and border terms.

    .venv/bin/python scripts/experiments/flow_terms.py [--scenes macro,spheres] [--spp 1024] [--seeds 4]

∂I/∂f = (2/f)(Ī^rim − Ī) + (t/f)·border (docs/jacobian.md §2); the rim part is
(t/f) / (dt/dangle) times the angle's column. Per scene (64 px wide, its lens):
``thinlens.flow.flow_jacobian(pairs="border")`` (the border pair in every pixel) at --spp over --seeds seeds,
channels summed;
for each of the total, the rim part and the border part, the norm of the seeds'
mean and the norm of their seed-to-seed standard deviation (as
validate_jacobian.py's noise/norm), and the two parts' noise correlation.
"""
import argparse
import math
import os

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")

import numpy as np  # noqa: E402

from thinlens import flow  # noqa: E402
from thinlens.benchmarks import JACOBIAN_SCENES, jacobian_scene  # noqa: E402
from thinlens.camera import set_lens  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="macro,spheres,garden,subtle")
    ap.add_argument("--spp", type=int, default=1024)
    ap.add_argument("--seeds", type=int, default=4)
    a = ap.parse_args(argv)
    for name in a.scenes.split(","):
        _, (f, ang), (w0, h0), _ = JACOBIAN_SCENES[name]
        sc = jacobian_scene(name, 64, 64, int(round(64 * h0 / w0)))
        s = set_lens(sc, focus_dist=f, defocus_angle=ang)
        J = np.array([flow.flow_jacobian(sc, s, sc.integrator(), a.spp, 1000 + 17 * k, pairs="border")[1]
                      for k in range(a.seeds)], np.float64).sum(axis=3)  # (seeds, H, W, 2)
        t = math.tan(math.radians(ang) / 2)
        rim = J[..., 1] * (t / f) / (math.pi / 360 * (1 + t * t))
        parts = {"total": J[..., 0], "rim": rim, "border": J[..., 0] - rim}
        row = []
        for k, x in parts.items():
            m, sd = x.mean(0), x.std(0, ddof=1)
            row.append(f"{k} {np.linalg.norm(m):.3g} (noise {np.linalg.norm(sd):.3g})")
        dr, db = rim - rim.mean(0), parts["border"] - parts["border"].mean(0)
        corr = float((dr * db).sum() / math.sqrt((dr * dr).sum() * (db * db).sum()))
        print(f"{name:10s} focus_dist: " + ", ".join(row) + f"; noise correlation {corr:+.2f}", flush=True)


if __name__ == "__main__":
    main()
