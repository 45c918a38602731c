#!/usr/bin/env python3
"""How well a pair of each Jacobian knows the fit's Gauss-Newton matrix, per suite case: ``choice.bread_noise``.

``fit(jacobian="auto")`` switches only to a method whose pair knows its Gauss-Newton matrix
A = sym(J_a^T J_b) to within ``choice.BREAD_NOISE`` (its relative noise, from interleaved pixel groups):
beyond it the paired estimate is a ratio with a noisy denominator and the trial's first-order prediction
fails. For each case (its truth as the lens, its target, the fit's noise weights from a pilot pair as in
``jacobian_choice.py``), ``--seeds`` pairs of each method at each of ``--spps``: the bread noise of each,
and the diagonal of A with its standard error from the same groups (relative).

    python scripts/experiments/bread_noise.py [--cases shapes_huge,shadow_point] [--spps 64,256] [--seeds 3]
"""
import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="shapes_huge,shadow_point,garden_path,shapes_direct")
    ap.add_argument("--spps", default="64")
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args(argv)
    import numpy as np
    from jacobian_choice import noise_weighted, problem
    from thinlens.bridge import Renderer
    from thinlens.fitting.choice import BREAD_NOISE, _pair, bread_noise, group_sums
    from thinlens.fitting.run import Run, _seeds

    def diag_rel(Ja, Jb):
        x = np.einsum("hwck,hwck->hwk", Ja, Jb)
        a, g = x.sum((0, 1)), group_sums(x)
        se = np.sqrt(len(g) / (len(g) - 1) * ((g - a / len(g)) ** 2).sum(0))
        return se / np.abs(a)

    print(f"bread noise beyond {BREAD_NOISE}: not switched to\n")
    print("| case | spp | method | bread noise per pair | rel. se of A_ff · A_aa per pair |")
    print("|---|---|---|---|---|")
    for name in args.cases.split(","):
        level, integ, truth, _, _ = problem(name)
        level = noise_weighted(level, integ, truth, 64)
        lens = np.asarray(truth, dtype=np.float64)
        for spp in (int(s) for s in args.spps.split(",")):
            for method in ("ad", "flow"):
                eps, rel = [], []
                for k in range(args.seeds):
                    run = Run(False)
                    r = Renderer(level.scene, integrator=integ, method=method, counter=run.counter(level))
                    _pair(level, lens, r, (_seeds(500 + k, 0), _seeds(500 + k, 1)), spp, run)
                    Ja, Jb = run._pair(level)[:2]
                    eps.append(bread_noise(Ja, Jb))
                    rel.append(diag_rel(Ja, Jb))
                print(f"| {name} | {spp} | {method} | {' · '.join(f'{e:.3g}' for e in eps)} | "
                      f"{' · '.join(f'{a:.2f} {b:.2f}' for a, b in rel)} |", flush=True)


if __name__ == "__main__":
    main()
