"""Recover focus_dist and defocus_angle of a scene's camera from a target image.

    thinlens-fit (or python scripts/fit_focus.py) SCENE TARGET [--init F,A] [--spp N] [--precision P] [--max-spp N]
                                [--solver S] [--json OUT.json] [--plot OUT.png] [--seed S] [--no-edges] [--jacobian ad|auto|flow]
                                [--report mitsuba|blender|pbrt|physical [--lens-mm MM] [--sensor-width-mm MM]]

SCENE: Mitsuba XML whose first sensor is perspective, thinlens or dr_thinlens
(geometry, materials, lights, pose and fov known; its lens values are ignored).
TARGET: the image (EXR linear; PNG/JPEG decoded from sRGB) at the film's size.
Prints estimates ± stderr, the status, renders and seconds; the JSON holds
the FitResult fields (``status`` among them); the plot shows loss against
iteration and time, the parameter path, and target | fit | residual.
``--report TERMS`` also prints the estimate and its stderr in a renderer's
own terms (thinlens.lensterms: Mitsuba thinlens, Blender/Cycles, pbrt-v4, a
physical camera; Blender and physical need --lens-mm) and adds them to the
JSON under "report".

Exit codes: 0 converged; 1 failed (the fit did not converge, or the renderer
failed: one line on stderr naming the call and the lens); 3 undetermined (the
image does not determine a parameter, e.g. a near-pinhole target: a right
answer, not a failure); 2 bad input (one line, nothing written).
"""
import argparse
import sys
from pathlib import Path

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene")
    ap.add_argument("target")
    ap.add_argument("--init", default=None, help="F,A: start at focus_dist F, defocus_angle A (default: blind search)")
    ap.add_argument("--spp", type=int, default=None,
                    help="samples per pixel of the final stage (default: the scene's sampler, at least 64; "
                         "fewer where the refinement predicts the precision goal met with a margin)")
    ap.add_argument("--precision", type=float, default=None,
                    help="relative stderr wanted on both parameters (default 0.005); 0: one final stage")
    ap.add_argument("--max-spp", type=int, default=None,
                    help="most samples per pixel the final stage may raise to for the precision (default 16x spp)")
    ap.add_argument("--solver", default="levenberg-marquardt",
                    help="levenberg-marquardt, gauss-newton, bfgs or nelder-mead")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--exposure", default="fit",
                    help="fit (one gain per channel between render and target, a nuisance; default) or fixed")
    ap.add_argument("--noise-weights", default="auto", choices=("auto", "on", "off"),
                    help="weigh pixels by 1/sigma of the renders' local noise in the final stage: auto (default): in "
                         "the rounds after a first that misses the precision goal, while they beat every pixel alike; "
                         "on: always, from a pilot pair; off: never (docs/fit.md)")
    ap.add_argument("--json", default=None, help="write the FitResult here")
    ap.add_argument("--plot", default=None, help="write a figure here (PNG)")
    ap.add_argument("--no-edges", action="store_true", help="interior derivatives only (for comparison)")
    ap.add_argument("--jacobian", default="ad", choices=("ad", "auto", "flow"),
                    help="the Jacobians weighting the fit: ad (default), auto (the precision rounds' picked by a "
                         "trial at the first round's root), or flow, whose derivative holds on every scene (hard "
                         "shadows, any shape): docs/fit.md")
    ap.add_argument("--report", default=None, metavar="TERMS",
                    help="also give the lens in mitsuba, blender, pbrt or physical terms (stderr by the delta method)")
    ap.add_argument("--lens-mm", type=float, default=None,
                    help="focal length in mm (Blender camera.lens; the physical camera's F): --report blender|physical")
    ap.add_argument("--sensor-width-mm", type=float, default=None,
                    help="sensor width in mm (Blender camera.sensor_width): adds the field of view to the report")
    ap.add_argument("--target-filter", default=None, metavar="SPEC",
                    help="the target's pixel filter, rendered by the fit: box, tent:R, gaussian:S, mitchell, "
                         "catmullrom, lanczos:L, blackman-harris:W (Blender Cycles' default: blackman-harris:1.5); "
                         "or 'estimate' when it is not known (a Gaussian blur of the box pixel is fitted beside "
                         "the lens, at a few fits' cost)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("-D", dest="defines", action="append", default=[], metavar="NAME=VALUE",
                    help="set a $NAME parameter of the scene's XML (e.g. -D width=128), as Mitsuba's -D")
    args = ap.parse_args(argv)

    from thinlens.cli import UsageError, parse_defines, parse_pair
    init = parse_pair(args.init, "--init") if args.init else None
    for opt in (args.json, args.plot):
        if opt and not Path(opt).parent.exists():
            raise UsageError(f"output {opt!r}: directory {str(Path(opt).parent)!r} does not exist")

    from thinlens import lensterms
    camera = None
    if args.report is not None:
        if args.report not in lensterms.TERMS:
            raise UsageError(f"--report: unknown value {args.report!r}; expected one of {', '.join(lensterms.TERMS)}")
        if args.report in ("blender", "physical") and args.lens_mm is None:
            raise UsageError(f"--report {args.report} needs --lens-mm (the camera's focal length in mm)")
        camera = lensterms.Camera(lens_mm=args.lens_mm, sensor_width_mm=args.sensor_width_mm)
    elif args.lens_mm is not None or args.sensor_width_mm is not None:
        raise UsageError("--lens-mm/--sensor-width-mm go with --report blender|physical")

    import thinlens as tl
    from thinlens.fitting import EXPOSURES, SOLVERS
    from thinlens.fitting.checks import _check_init
    from thinlens.fitting.target_blur import check_target_filter
    if args.solver not in SOLVERS:
        raise UsageError(f"--solver: unknown value {args.solver!r}; expected one of {', '.join(SOLVERS)}")
    if args.exposure not in EXPOSURES:
        raise UsageError(f"--exposure: unknown value {args.exposure!r}; expected one of {', '.join(EXPOSURES)}")
    _check_init(init)
    if args.spp is not None and args.spp < 2:
        raise UsageError(f"--spp must be >= 2, got {args.spp}")
    if args.precision is not None and not (0 <= args.precision < 1):
        raise UsageError(f"--precision must be in [0, 1) (a relative stderr), got {args.precision}")
    if args.max_spp is not None and args.max_spp < (args.spp or 2):
        raise UsageError(f"--max-spp must be >= --spp, got {args.max_spp}")
    check_target_filter(args.target_filter)
    target = tl.read_image(args.target)
    scene = tl.load_scene(args.scene, **parse_defines(args.defines))
    kw = {"jacobian": args.jacobian} if not args.no_edges else {"edges": False}
    from thinlens.render import RenderError
    try:
        result = tl.fit(scene, target, init=init, spp=args.spp, precision=args.precision, max_spp=args.max_spp,
                        solver=args.solver, seed=args.seed, exposure=args.exposure, target_filter=args.target_filter,
                        progress=not args.quiet, config=tl.FitConfig(noise_weights=WEIGHTS[args.noise_weights]), **kw)
    except RenderError as e:
        print(f"error: the fit failed: {e}", file=sys.stderr)
        if args.json:
            write_json({"status": "failed", "error": str(e)}, args.json)
        return EXIT["failed"]
    print(result.summary())
    out = result.to_dict()
    if args.report is not None:
        cov = np.asarray(result.covariance, dtype=np.float64)
        rep = lensterms.report(result.focus_dist, result.defocus_angle, cov if np.all(np.isfinite(cov)) else None,
                               terms=args.report, camera=camera)
        print(f"{args.report}: {rep['text']}")
        out["report"] = rep
    if args.json:
        write_json(out, args.json)
    if args.plot:
        from thinlens.plots import plot_fit
        from thinlens.camera import with_target_filter
        shown = scene if result.target_filter is None else with_target_filter(scene, result.target_filter)
        plot_fit(shown, target, result, args.plot, exposure=args.exposure)
    return EXIT[result.status]


#: Exit code per FitResult.status (2 is bad input, from thinlens.cli.run).
EXIT = {"converged": 0, "failed": 1, "undetermined": 3}
WEIGHTS = {"auto": "auto", "on": True, "off": False}  # --noise-weights: FitConfig.noise_weights


def write_json(obj, path):
    """Write ``obj`` as JSON atomically (a temporary file in the same directory, then os.replace)."""
    import json
    import os
    import tempfile
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(obj, fh, indent=1)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def entry() -> None:
    """Console entry point (``thinlens-fit``): one line and an exit code for bad input, never a traceback."""
    from thinlens.cli import run
    sys.exit(run(main))
