#!/usr/bin/env python3
"""A rack-focus shot through fit_sequence: frames of tilted_plane with focus_dist from 3.0 to 4.1.

Renders --frames targets with Mitsuba's built-in thinlens at 256 spp (one
seed each, defocus_angle fixed at 2.5), fits them with
``thinlens.batch.fit_sequence`` in --chunks chunks on local Ray, prints one
line per frame (truth, estimate ± stderr, how it started, renders, seconds)
and writes the figure (default docs/figures/sequence.png).

    python scripts/bench/sequence_demo.py [--frames 12] [--chunks 2] [--width 48 --height 36 --spp 16] [--out DIR]
"""
import argparse
import os
import shutil
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--chunks", type=int, default=2)
    ap.add_argument("--width", type=int, default=48)
    ap.add_argument("--height", type=int, default=36)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--out", default=None, help="output folder (default: a temporary one)")
    ap.add_argument("--figure", default=str(ROOT / "docs" / "figures" / "sequence.png"))
    args = ap.parse_args(argv)
    os.environ.setdefault("THINLENS_SKIP_PROBE", "1")
    import mitsuba as mi
    import numpy as np
    import thinlens as tl
    from thinlens.batch import fit_sequence
    from thinlens.scenes import example_path
    from thinlens.camera import builtin_twin
    scene = str(example_path("tilted_plane"))
    size = {"width": args.width, "height": args.height, "spp": args.spp}
    out = Path(args.out or tempfile.mkdtemp(prefix="sequence_demo."))
    out.mkdir(parents=True, exist_ok=True)
    truths = np.linspace(3.0, 4.1, args.frames)
    frames = []
    for i, f in enumerate(truths):
        s = tl.load_scene(scene, **size, focus_dist=float(f), defocus_angle=2.5)
        img = np.array(mi.render(builtin_twin(s), spp=256, seed=200 + i), dtype=np.float32)
        frames.append(str(tl.write_exr(out / f"frame{i:03d}.exr", img)))
    seq = fit_sequence(scene, frames, out / "fit", chunks=args.chunks, defines=size, spp=args.spp)
    print(f"{args.frames} frames, {args.chunks} chunks, {seq.wall_s:.1f} s in all")
    print("frame  truth  focus_dist          defocus_angle       start        renders  seconds")
    for f, t in zip(seq.frames, truths):
        print(f"{f.index:5d}  {t:5.2f}  {f.focus_dist:6.3f} ± {f.focus_dist_stderr:5.3f}    "
              f"{f.defocus_angle:6.3f} ± {f.defocus_angle_stderr:5.3f}    {f.start:11s}  {f.renders:7d}  {f.seconds:7.2f}")
    if seq.plot is not None and args.figure:
        shutil.copy(seq.plot, args.figure)
        print(f"figure: {args.figure}")


if __name__ == "__main__":
    main()
