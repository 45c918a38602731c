"""The lens stderrs with the exposure's own derivative in the Jacobian (``level.profile_gain``) over those without it.

    .venv/bin/python scripts/experiments/gain_profile.py [--scenes spheres,garden] [--seeds 3]

Per Jacobian scene (64 px wide, its lens): a target from Mitsuba's thinlens at
1024 spp, then per seed a pair of ``thinlens.jacobian`` at 64 spp at the lens;
the pair's cluster-jackknife covariance (``covariance_of_pair``) with the
gains fitted, from ``_pair_arrays`` (the profiled Jacobians), and from the same
arrays with the gains applied but not profiled. Prints the stderr ratios, their
mean over seeds and each seed's.
"""
import argparse
import os

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")

import numpy as np  # noqa: E402

import thinlens as tl  # noqa: E402
from thinlens.benchmarks import JACOBIAN_SCENES, builtin_target, jacobian_scene  # noqa: E402
from thinlens.fitting.level import gains  # noqa: E402
from thinlens.fitting.uncertainty import _pair_arrays, covariance_of_pair  # noqa: E402


def ratios(name, seeds):
    _, (f, a), (w0, h0), _ = JACOBIAN_SCENES[name]
    sc = jacobian_scene(name, 64, 64, int(round(64 * h0 / w0)))
    tl.set_lens(sc, focus_dist=f, defocus_angle=a)
    target = builtin_target(sc, spp=1024).astype(np.float64)
    weight = np.ones(target.shape[:2] + (1,))
    out = []
    for s in range(seeds):
        pair = [tl.jacobian(sc, focus_dist=f, defocus_angle=a, spp=64, seed=100 + 2 * s + k) for k in (0, 1)]
        imgs, jacs = np.stack([p[0] for p in pair]), np.stack([p[1] for p in pair])
        g = gains(imgs.astype(np.float64), target, weight)
        profiled = covariance_of_pair(*_pair_arrays(jacs, imgs, target, weight, gain=g))[0]
        # the gain applied by hand, as the fixed exposure's arrays: not profiled
        plain = covariance_of_pair(*_pair_arrays(jacs * g[:, None], imgs * g, target, weight))[0]
        out.append(np.sqrt(np.diag(profiled) / np.diag(plain)))
    return np.array(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default=",".join(JACOBIAN_SCENES))
    ap.add_argument("--seeds", type=int, default=3)
    a = ap.parse_args(argv)
    for name in a.scenes.split(","):
        r = ratios(name, a.seeds)
        print(f"{name:13s} stderr ratio profiled / not: focus_dist {r[:, 0].mean():.4f}, defocus_angle "
              f"{r[:, 1].mean():.4f} (seeds {np.round(r[:, 0], 4)}, {np.round(r[:, 1], 4)})", flush=True)


if __name__ == "__main__":
    main()
