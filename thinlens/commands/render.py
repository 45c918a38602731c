"""Render a scene through dr_thinlens at given lens parameters.

    thinlens-render (or python scripts/render.py) SCENE --focus-dist F --defocus-angle A [--spp N] [--seed S]
                             [--aperture concentric|rejection] -o OUT.exr|OUT.png

SCENE is a Mitsuba XML file whose first sensor is perspective, thinlens or
dr_thinlens. EXR output is linear and carries the parameters in its header;
PNG is 8-bit sRGB. Bad input: one line on stderr, exit code 2, no file written.
"""
import argparse
import sys
from pathlib import Path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene")
    ap.add_argument("--focus-dist", type=float, required=True, help="world units, > 0")
    ap.add_argument("--defocus-angle", type=float, required=True, help="degrees, in [0, 180)")
    ap.add_argument("--spp", type=int, default=None, help="samples per pixel (default: the scene's sampler)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--aperture", default="concentric", help="concentric or rejection")
    ap.add_argument("-o", "--output", required=True, help="OUT.exr or OUT.png")
    ap.add_argument("-D", dest="defines", action="append", default=[], metavar="NAME=VALUE",
                    help="set a $NAME parameter of the scene's XML (e.g. -D width=128), as Mitsuba's -D")
    args = ap.parse_args(argv)

    from thinlens.cli import UsageError, parse_defines
    out = Path(args.output)
    if out.suffix.lower() not in (".exr", ".png"):
        raise UsageError(f"output {args.output!r}: expected a .exr or .png file name")
    if not out.parent.exists():
        raise UsageError(f"output {args.output!r}: directory {str(out.parent)!r} does not exist")

    import thinlens as tl
    from thinlens.aperture import check_aperture
    from thinlens.sensor import check_defocus_angle, check_focus_dist
    check_focus_dist(args.focus_dist)
    check_defocus_angle(args.defocus_angle)
    check_aperture(args.aperture)
    if args.spp is not None and args.spp < 1:
        raise UsageError(f"--spp must be >= 1, got {args.spp}")

    scene = tl.load_scene(args.scene, focus_dist=args.focus_dist, defocus_angle=args.defocus_angle,
                          aperture=args.aperture, **parse_defines(args.defines))
    spp = args.spp or tl.sensor_of(scene).sampler().sample_count()
    img = tl.render_progressive(scene, spp=spp, seed=args.seed)
    if out.suffix.lower() == ".exr":
        tl.write_exr(out, img, dict(focus_dist=args.focus_dist, defocus_angle=args.defocus_angle, spp=spp,
                                    seed=args.seed, aperture=args.aperture, scene=str(args.scene)))
    else:
        from thinlens.imageio import write_png
        write_png(out, img)
    print(f"wrote {out} ({img.shape[1]}x{img.shape[0]}, {spp} spp)")


def entry() -> None:
    """Console entry point (``thinlens-render``): one line and an exit code for bad input, never a traceback."""
    from thinlens.cli import run
    sys.exit(run(main))
