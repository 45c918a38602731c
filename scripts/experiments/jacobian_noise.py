#!/usr/bin/env python3
"""Where the lens Jacobian's seed-to-seed noise lives: under its signal, or where the signal is ~0.

For each scene of ``thinlens.benchmarks.JACOBIAN_SCENES`` (64 px wide, its lens) and
each method (flow on the whole image: ``split_emission=False``), ``--seeds`` Jacobians at
``--spp`` and one reference at 16 x ``--spp`` (the method's own mean). Per parameter it
prints the noise over the reference's norm (pixels, channel sums; the reference's own noise
adds 1/16 of a run's variance to its square), and how signal (the reference squared) and variance are shared among the pixels ranked by signal:
the top 10%, and the bottom half (whose signal is ~0: flat shading, sky, texture far from
focus). Variance in the bottom half is not an edge's straddle under the derivative's
support: it is the paths' own noise (the rim twin's or the border pair's path
decorrelating from the sample's, a soft shadow's visibility) or a fine texture's, whose
derivative averages out over the pixel.

    python scripts/experiments/jacobian_noise.py [--scenes spheres,garden] [--spp 256] [--seeds 8]
"""
import argparse
import os
import warnings

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")


def location(js, ref):
    """(noise/norm, signal share of the top 10% of pixels, variance share there, signal share of the bottom
    half, variance share there); pixels ranked by the reference's mean squared."""
    import numpy as np
    v = js.var(axis=0, ddof=1).ravel()
    m2 = (ref ** 2).ravel()
    order = np.argsort(m2)[::-1]
    top, bottom = order[: max(1, len(m2) // 10)], order[len(m2) // 2:]
    return (float(np.sqrt(v.sum() / m2.sum())), float(m2[top].sum() / m2.sum()), float(v[top].sum() / v.sum()),
            float(m2[bottom].sum() / m2.sum()), float(v[bottom].sum() / v.sum()))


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
    print("scene        method param  noise/norm | top 10% of pixels: signal, variance | bottom half: signal, variance")
    for name in args.scenes.split(","):
        _, (f, a), _, _ = JACOBIAN_SCENES[name]
        sc = jacobian_scene(name, args.spp, 64)
        for method in args.methods.split(","):
            def jac(spp, seed):
                return np.asarray(tl.jacobian(sc, focus_dist=f, defocus_angle=a, spp=spp, seed=seed,
                                              method=method, split_emission=False)[1], np.float64).sum(axis=2)
            js = np.array([jac(args.spp, 1000 + 17 * k) for k in range(args.seeds)])
            ref = jac(16 * args.spp, 5)
            for p, pname in enumerate(("f", "angle")):
                r = location(js[..., p], ref[..., p])
                print(f"{name:12s} {method:6s} {pname:5s}  {r[0]:10.3f} | {r[1]:25.2f}, {r[2]:8.2f} | "
                      f"{r[3]:20.3f}, {r[4]:8.2f}", flush=True)


if __name__ == "__main__":
    main()
