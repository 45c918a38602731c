#!/usr/bin/env python3
"""Does the Mitsuba description (scene.xml) match the Cycles target (target.exr) at the truth, within noise?

    THINLENS_SKIP_PROBE=1 PYTHONPATH=. python tests/data/cycles/compare.py [--spp 1024] [--other OTHER_CYCLES.exr]

Renders scene.xml with thinlens at the truth of target.json (focus_dist,
defocus_angle; the pixel filter named there, Blender's Blackman-Harris 1.5 px
by default) at two seeds, fits one gain per channel (exposure: a nuisance)
and prints, in the target's units:

- ``rmse(cycles - g mitsuba)``: the mismatch, against the mean of the two
  Mitsuba renders;
- ``noise``: what that RMSE is if the two renderers agree, sqrt(s_m^2 + s_c^2):
  s_m the mean's noise, rmse(A - B)/2 (Mitsuba's seed-to-seed RMSE over 2),
  s_c Cycles' own (rmse of target - ``--other``, a second Cycles render with
  another seed, over sqrt 2; unknown, so left out, without ``--other``);
- the same RMSE with other pixel filters (a box; the Blackman-Harris window
  at half the width, i.e. without Cycles' doubling), to show what a mismatch
  looks like at this noise.
"""
import argparse
import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def gains(target, model):
    """Per-channel least-squares gains g minimising |target - g model|^2."""
    return np.array([np.sum(target[..., c] * model[..., c]) / np.sum(model[..., c] ** 2)
                     for c in range(target.shape[-1])])


def rmse(a, b):
    return float(np.sqrt(np.mean((np.asarray(a, np.float64) - b) ** 2)))


def mitsuba_pair(spec, truth, spp, seeds=(11, 12)):
    import thinlens as tl
    scene = tl.load_scene(str(HERE / "scene.xml"), focus_dist=truth["focus_dist"],
                          defocus_angle=truth["defocus_angle"], pixel_filter=spec)
    return [tl.render(scene, spp=spp, seed=s).astype(np.float64) for s in seeds]


def compare(target, spec, truth, spp, cycles_noise=None):
    a, b = mitsuba_pair(spec, truth, spp)
    mean = 0.5 * (a + b)
    g = gains(target, mean)
    s_m = rmse(a, b) / 2.0
    noise = float(np.hypot(s_m, cycles_noise or 0.0))
    return dict(spec=spec, gains=g.tolist(), rmse=rmse(target, g * mean), noise=noise, mitsuba_seed_rmse=rmse(a, b))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--target", default=str(HERE / "target.exr"))
    ap.add_argument("--spp", type=int, default=1024, help="Mitsuba samples per pixel of each of the two renders")
    ap.add_argument("--other", default=None, help="a second Cycles render of the scene (another seed): its noise")
    args = ap.parse_args(argv)
    import thinlens as tl
    target = tl.read_image(args.target).astype(np.float64)[..., :3]
    meta = json.loads(Path(args.target).with_suffix(".json").read_text())
    truth, spec = meta["thinlens"], meta["pixel_filter"]["thinlens_spec"]
    s_c = None
    if args.other:
        other = tl.read_image(args.other).astype(np.float64)[..., :3]
        s_c = rmse(target, other) / np.sqrt(2.0)
        print(f"cycles seed-to-seed rmse {rmse(target, other):.5f}: cycles noise {s_c:.5f}")
    width = meta["pixel_filter"]["filter_width_px"]
    specs = [spec, "box"] + ([f"blackman-harris:{width / 2:g}"] if spec.startswith("blackman") else [])
    print(f"target {args.target}: {target.shape[1]}x{target.shape[0]}, {meta['samples']} Cycles samples, "
          f"lens {truth['focus_dist']:.6g} / {truth['defocus_angle']:.6g} deg; Mitsuba {args.spp} spp x 2 seeds")
    for k, s in enumerate(specs):
        r = compare(target, s, truth, args.spp, s_c)
        tag = "target's filter" if k == 0 else "for contrast"
        print(f"{s:>22s} ({tag}): rmse(cycles - g mitsuba) {r['rmse']:.5f}  noise {r['noise']:.5f}  "
              f"ratio {r['rmse'] / r['noise']:.2f}  (mitsuba seed-to-seed rmse {r['mitsuba_seed_rmse']:.5f}; "
              f"gains {', '.join(f'{g:.4f}' for g in r['gains'])})")


if __name__ == "__main__":
    main()
