#!/usr/bin/env python3
"""Where the lens Jacobian's seed-to-seed noise lives: under its signal, or where the signal is ~0.

For each scene of ``thinlens.benchmarks.JACOBIAN_SCENES`` (64 px wide, its lens) and
each method, ``--seeds`` Jacobians at ``--spp`` and one reference at 16 x ``--spp`` (the
method's own mean). Per parameter it prints the noise over the reference's norm (pixels,
channel sums; the reference's own noise adds 1/16 of a run's variance to its square), and how the variance is spread:
the share of the signal (mean squared) in the top 10% of pixels, the share of the
variance in those pixels, and the share of the variance in pixels whose mean squared is
under 1% of the largest (flat shading, sky, texture far from focus). Noise there is not
an edge's straddle under the derivative's support: it is the paths' own noise (the rim
twin's or the border pair's path decorrelating from the sample's, a soft shadow's
visibility) or a fine texture's, whose derivative averages out over the pixel.

    python scripts/experiments/jacobian_noise.py [--scenes spheres,garden] [--spp 256] [--seeds 8]
"""
import argparse
import os
import warnings

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")


def location(js, ref):
    """(noise/norm, signal share in the top 10%, variance share there, variance share where mean^2 < 1% max)."""
    import numpy as np
    v = js.var(axis=0, ddof=1).ravel()
    m2 = (ref ** 2).ravel()
    top = np.argsort(m2)[::-1][: max(1, len(m2) // 10)]
    low = m2 < 0.01 * m2.max()
    return (float(np.sqrt(v.sum() / m2.sum())), float(m2[top].sum() / m2.sum()), float(v[top].sum() / v.sum()),
            float(v[low].sum() / v.sum()))


def main(argv=None):
    from thinlens.benchmarks import JACOBIAN_SCENES
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="spheres,tilted_plane,garden,interior,cycles,meshes")
    ap.add_argument("--methods", default="flow,ad")
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--seeds", type=int, default=8)
    args = ap.parse_args(argv)
    import numpy as np

    import thinlens as tl
    from thinlens.benchmarks import jacobian_scene
    warnings.simplefilter("ignore")  # the edge term's untraced-shape warning: the scenes are known
    print("scene        method param  noise/norm  signal in top 10%  variance there  variance where signal ~0")
    for name in args.scenes.split(","):
        _, (f, a), (w0, h0), _ = JACOBIAN_SCENES[name]
        w = 64
        h = max(8, int(round(w * h0 / w0 / 8)) * 8)
        sc = jacobian_scene(name, args.spp, w, h)
        for method in args.methods.split(","):
            def jac(spp, seed):
                return np.asarray(tl.jacobian(sc, focus_dist=f, defocus_angle=a, spp=spp, seed=seed,
                                              method=method)[1], np.float64).sum(axis=2)
            js = np.array([jac(args.spp, 1000 + 17 * k) for k in range(args.seeds)])
            ref = jac(16 * args.spp, 5)
            for p, pname in enumerate(("f", "angle")):
                r = location(js[..., p], ref[..., p])
                print(f"{name:12s} {method:6s} {pname:5s}  {r[0]:10.3f}  {r[1]:17.2f}  {r[2]:14.2f}  {r[3]:24.2f}",
                      flush=True)


if __name__ == "__main__":
    main()
