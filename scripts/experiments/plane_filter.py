#!/usr/bin/env python3
"""A single fronto-parallel plane with its target's filter not told: defocus and a filter's blur are one image change.

    python scripts/experiments/plane_filter.py [--scale 2] [--filter blackman-harris:1.5]

The suite's ``single_plane`` case (one textured plane at one depth), its
target rendered by dr_thinlens with ``--filter`` at the truth (2048 spp),
fitted with ``target_filter="estimate"``. Prints the estimate, the status
and the warnings: the blur's part outside the lens directions is ~0, the
lens stderrs grow without bound, and the fit says why.
"""
import argparse
import sys


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scale", type=int, default=2)
    ap.add_argument("--filter", default="blackman-harris:1.5")
    args = ap.parse_args(argv)
    import thinlens as tl
    from thinlens.camera import with_target_filter
    from thinlens.suite import case, scene_and_target
    c = case("single_plane")
    scene, _, blur = scene_and_target(c, scale=args.scale)
    target = tl.render(with_target_filter(scene, args.filter), spp=2048, seed=1234)
    r = tl.fit(scene, target, target_filter="estimate", progress=False)
    print(f"truth {c.truth}, blur {blur:.2f} px, target filter {args.filter}")
    print(r.summary())
    return 0


if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
