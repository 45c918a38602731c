#!/usr/bin/env python3
"""How well ``fit(jacobian="auto")``'s trial predicts each Jacobian's stderr at more samples, and which it picks.

For each suite case (its truth as the root, its target), :func:`thinlens.fitting.choice.choose` runs its trial
at ``--spp`` (a pair of each method) and predicts the paired estimate's relative stderr at each of ``--spps``
(:meth:`JacobianTrial.variance`); ``--seeds`` pairs of each method at each of those spp measure it (the
mean of their cluster-jackknife variances, the fit's own covariance). Each method's spp and seconds to
the case's precision goal (0.9 x, as the fit's rounds aim), predicted by the trial and from the
measurements (their variance taken as a part that stays plus one falling as 1/spp, through the first and
last of ``--spps``; the seconds of a Jacobian at the last, on the trial's clock: CPU time on the CPU
backend), the method
:func:`~thinlens.fitting.choice.best` picks, and the one the measurements find faster.

    python scripts/experiments/jacobian_choice.py [--cases shadow_point,shapes_direct] [--spp 64] [--spps 256,1024]
"""
import argparse
import os
import warnings

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")

def problem(name):
    """(level, integrator, truth, precision) of a suite case."""
    from thinlens import suite
    from thinlens.camera import with_target_filter
    from thinlens.fitting.checks import _Problem
    from thinlens.fitting.config import FitConfig
    from thinlens.fitting.level import Level
    from thinlens.fitting.scene import choose_integrator
    c = suite.case(name)
    scene, target, _ = suite.scene_and_target(c)
    if c.target_filter is not None:
        scene = with_target_filter(scene, c.target_filter)
    p = _Problem.make(scene, target, init=None, spp=None, max_spp=c.max_spp, solver="levenberg-marquardt", mask=None,
                      exposure="fit", config=FitConfig())
    integ, _ = choose_integrator(p.scene)
    return Level(p.scene, p.target, p.weight, 1, p.fit_gain), integ, c.truth, c.precision, p.max_spp


def noise_weighted(level, integ, lens, spp):
    """``level`` with the fit's noise weights from a pair of renders at ``lens`` (as its rounds after a first
    that missed the goal: :func:`thinlens.fitting.stages._auto_weighted`)."""
    import numpy as np
    from thinlens.bridge import Renderer
    from thinlens.fitting.run import _seeds
    from thinlens.fitting.config import FitConfig
    from thinlens.fitting.stages import _noise_level
    r = Renderer(level.scene, integrator=integ)
    pair = np.stack([r.render(*lens, _seeds(900, i), spp) for i in (0, 1)]).astype(np.float64)
    return _noise_level(level, pair * level.gain(pair), FitConfig())


def measured(level, integ, lens, method, spp, seeds):
    """The mean over ``seeds`` pairs of the paired estimate's relative variance (cluster jackknife), and the
    mean seconds of work of a Jacobian (each pair's second; the trial's clock)."""
    import numpy as np
    from thinlens.bridge import Renderer
    from thinlens.fitting.choice import _pair
    from thinlens.fitting.run import Run, _seeds
    run = Run(False)
    r = Renderer(level.scene, integrator=integ, method=method, counter=run.counter(level))
    v, t = [], []
    for k in range(seeds):
        t.append(_pair(level, lens, r, (_seeds(1000 + k, 0), _seeds(1000 + k, 1)), spp, run)[0])
        cov = run.pair_covariance(level, at=np.asarray(lens))[0]
        v.append(np.diag(cov) / np.asarray(lens) ** 2)
    return np.mean(v, axis=0), float(np.mean(t))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="shadow_point,shapes_direct,garden_path,interior_area,cycles_bh")
    ap.add_argument("--spp", type=int, default=64, help="the trial's spp (the fit's first final round's)")
    ap.add_argument("--spps", default="256,1024")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--max-spp", type=int, default=None, help="the goal's spp budget (default: the case's, as the fit's)")
    ap.add_argument("--weights", default="noise", choices=("noise", "flat"),
                    help="the pixels' weights: the fit's noise weights from a pair at --spp (as its rounds after a "
                         "first that missed the goal), or flat")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    import numpy as np
    import thinlens  # noqa: F401  (sets the variant)
    from thinlens.fitting.choice import best, choose
    from thinlens.fitting.run import Run
    spps = [int(s) for s in args.spps.split(",")]
    print("| case | method | trial s | bread noise | predicted stderr f · angle at " + " · ".join(map(str, spps))
          + " spp | measured | spp to the goal: predicted · measured | seconds to it: predicted · measured | picked | faster |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in args.cases.split(","):
        level, integ, truth, precision, max_spp = problem(name)
        if args.weights == "noise":
            level = noise_weighted(level, integ, truth, args.spp)
        goal, max_factor = (0.9 * precision) ** 2, (args.max_spp or max_spp) / args.spp
        _, trials = choose(level, truth, ("ad", "flow"), integrator=integ, edges=True, seed=7, spp=args.spp,
                           run=Run(False), goal=goal, max_factor=max_factor)
        pick = trials[best(trials, goal, max_factor)].method
        rows = []
        for t in trials:
            pred = [t.variance(s / args.spp) for s in spps]
            meas = [measured(level, integ, truth, t.method, s, args.seeds) for s in spps]
            # the measured variance as own + c / spp through the first and last spp, per parameter
            v0, v1 = meas[0][0], meas[-1][0]
            c = (v0 - v1) / (1 / spps[0] - 1 / spps[-1])
            own = np.clip(v1 - c / spps[-1], 0, None)
            with np.errstate(all="ignore"):
                n_meas = float(np.max(np.where(own < goal, c / (goal - own), np.inf)))
            n_pred = t.spp_factor(goal) * args.spp
            sec = meas[-1][1] / spps[-1]  # seconds per spp at the largest spp
            rows.append((t, pred, meas, n_pred, n_meas, t.seconds * n_pred / args.spp, sec * n_meas))
        fastest = min(range(len(rows)), key=lambda i: rows[i][6])

        def se(v):
            return f"{100 * np.sqrt(v[0]):.2f}% {100 * np.sqrt(v[1]):.2f}%"

        def n(x):
            return "-" if not np.isfinite(x) else f"{x:.0f}"

        def s_(x):
            return "-" if not np.isfinite(x) else f"{x:.2f}"
        for i, (t, pred, meas, n_pred, n_meas, c_pred, c_meas) in enumerate(rows):
            print(f"| {name} | {t.method} | {t.seconds:.3f} | {t.bread_noise:.3g} | {' · '.join(se(v) for v in pred)} | "
                  f"{' · '.join(se(v) for v, _ in meas)} | {n(n_pred)} · {n(n_meas)} | {s_(c_pred)} · {s_(c_meas)} | "
                  f"{'yes' if t.method == pick else ''} | {'yes' if i == fastest else ''} |", flush=True)


if __name__ == "__main__":
    main()
