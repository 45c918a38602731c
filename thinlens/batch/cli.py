"""thinlens-fit-batch MANIFEST --out DIR: fit_many from the command line.

Exit code 0: every job converged; 1: some did not (failed, undetermined, an
error); 2: bad input (one line on stderr, nothing run).
"""
from __future__ import annotations

import argparse
import sys


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="thinlens-fit-batch",
        description="Fit focus_dist and defocus_angle for every row of a manifest, on Ray "
                    "(local cores by default, a cluster with --address).",
        epilog="Manifest columns: scene, target, and optionally id, init (F,A), precision, mask, defines "
               "(NAME=VALUE ...). Relative paths are taken from the manifest's folder. A rerun skips the "
               "jobs whose result file exists.")
    ap.add_argument("manifest", help="CSV (with a header row) or JSONL")
    ap.add_argument("--out", required=True, help="output folder (results/, errors/, log.jsonl, summary.csv/.jsonl)")
    ap.add_argument("--address", default=None,
                    help="Ray cluster address (HOST:6379 or auto; default: RAY_ADDRESS, else a local instance)")
    ap.add_argument("--workers", type=int, default=None, help="worker actors (default: CPUs / --cpus-per-worker)")
    ap.add_argument("--cpus-per-worker", type=float, default=1.0, help="CPUs each worker reserves (default 1)")
    ap.add_argument("--threads", type=int, default=None,
                    help="Dr.Jit threads per worker (default: its CPU share)")
    ap.add_argument("--max-retries", type=int, default=2, help="retries of a job whose worker died (default 2)")
    ap.add_argument("--working-dir", default=None,
                    help="upload this folder to every worker (Ray runtime_env); job paths must lie inside it")
    ap.add_argument("--worker-logs", action="store_true", help="show the workers' output here")
    ap.add_argument("--precision", default=None, help="fit(precision=...) for jobs that do not set their own")
    ap.add_argument("--spp", type=int, default=None,
                    help="fit(spp=...): samples per pixel of the final stage (default: the scene's, at least 64; "
                         "fewer where the refinement predicts the precision goal met)")
    ap.add_argument("--solver", default=None, help="fit(solver=...)")
    ap.add_argument("--seed", type=int, default=None, help="fit(seed=...)")
    ap.add_argument("--exposure", default=None, help="fit(exposure=...): fit or fixed")
    ap.add_argument("--target-filter", default=None, metavar="SPEC",
                    help="fit(target_filter=...): the targets' pixel filter (e.g. blackman-harris:1.5), or "
                         "'estimate' when it is not known")
    ap.add_argument("-D", dest="defines", action="append", default=[], metavar="NAME=VALUE",
                    help="a scene $NAME value for every job (a job's own defines win)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return ap


def _main(argv=None) -> int:
    import dataclasses
    from ..cli import UsageError, parse_defines
    args = parser().parse_args(argv)
    from .engine import EngineConfig
    from .jobs import _precision, read_manifest
    from .many import fit_many
    if args.spp is not None and args.spp < 2:
        raise UsageError(f"--spp must be >= 2, got {args.spp}")
    jobs = read_manifest(args.manifest)
    common = parse_defines(args.defines)
    if common:
        jobs = [dataclasses.replace(j, defines=tuple({**common, **dict(j.defines)}.items())) for j in jobs]
    engine = EngineConfig(address=args.address, workers=args.workers, cpus_per_worker=args.cpus_per_worker,
                          threads_per_worker=args.threads, max_retries=args.max_retries,
                          log_to_driver=args.worker_logs, working_dir=args.working_dir)
    from ..fitting.target_blur import check_target_filter
    check_target_filter(args.target_filter)  # a bad spec is bad input, before Ray starts
    fit_kwargs = {k: v for k, v in dict(spp=args.spp, solver=args.solver, seed=args.seed, exposure=args.exposure,
                                        precision=_precision(args.precision), target_filter=args.target_filter).items()
                  if v is not None}
    report = fit_many(jobs, args.out, engine=engine, progress=not args.quiet, **fit_kwargs)
    n_ok = len(report.rows) - len(report.failed)
    print(f"{n_ok}/{len(report.rows)} converged ({report.computed} run, {len(report.rows) - report.computed} "
          f"resumed) in {report.wall_s:.1f} s, {report.images_per_minute:.1f} images/minute; "
          f"summary: {report.summary_csv}")
    for r in report.failed:
        print(f"  {r.id}: {r.status}{': ' + r.error if r.error else ''}")
    return report.exit_code


def main(argv=None) -> int:
    """Console entry point (``thinlens-fit-batch``): bad input is one line and exit code 2."""
    from ..cli import run
    return run(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
