#!/usr/bin/env python3
"""Throughput of fit_many (Ray workers) against a loop of scripts/fit_focus.py processes, same 8 jobs.

In one run, on the same 8 targets (tilted_plane at --width x --height, focus
3.0..3.7, from Mitsuba's thinlens at 256 spp), each fitted at --spp from the
blind search (or from 5% off the truth with --near):

- ``loop``: one ``python scripts/fit_focus.py`` process per job, one after
  the other (each pays imports, JAX's compilations and Dr.Jit's kernel
  builds; Dr.Jit uses all cores);
- ``ray WxT``: fit_many with W workers of T Dr.Jit threads each, a fresh
  local Ray per configuration (its start and the workers' cold start are in
  the wall time, as a user sees them). 2x1 is the default on two cores; 2x2
  is what Dr.Jit's default pool would do (oversubscribed), 1x2 one worker
  owning both cores.

Images/minute = 8 jobs / wall time. ``steady s/job``: the median of the
workers' per-job seconds after each worker's first job (what a long batch
pays per image); ``steady images/min`` = 60 x workers / that (the loop's:
its mean); ``CPU s/job``: the median CPU seconds (all threads) of those
jobs (of each fit_focus.py process for the loop): what a job costs on cores
of its own, which other users' load does not change. The load average is
printed: other users' processes take cores. Ray's per-task overhead: the round trip of a no-op actor
call, median of 200. The machine is shared: compare the ratios to the loop
measured in the same run, not the absolute numbers across runs.

    python scripts/bench/bench_batch.py [--width 48 --height 36 --spp 16] [--near] [--configs 1x1,2x1,2x2,1x2]
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FOCUS = [3.0 + 0.1 * i for i in range(8)]
ANGLE = 2.5


def targets(d: Path, size):
    import mitsuba as mi
    import numpy as np
    import thinlens as tl
    from thinlens.scenes import example_path
    from thinlens.camera import builtin_twin
    scene = str(example_path("tilted_plane"))
    out = []
    for i, f in enumerate(FOCUS):
        s = tl.load_scene(scene, **size, focus_dist=f, defocus_angle=ANGLE)
        img = np.array(mi.render(builtin_twin(s), spp=256, seed=100 + i), dtype=np.float32)
        out.append(str(tl.write_exr(d / f"t{i}.exr", img, {"focus_dist": f, "defocus_angle": ANGLE})))
    return scene, out


def run_loop(scene, paths, size, spp, near, d: Path):
    import resource
    t0 = time.perf_counter()
    rcs, cpu = [], []
    for i, p in enumerate(paths):
        cmd = [sys.executable, str(ROOT / "scripts" / "fit_focus.py"), scene, p, "--spp", str(spp), "--quiet",
               "--json", str(d / f"loop{i}.json")] + sum((["-D", f"{k}={v}"] for k, v in size.items()), [])
        if near:
            cmd += ["--init", f"{FOCUS[i] * 1.05},{ANGLE * 0.95}"]
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        rcs.append(subprocess.run(cmd, capture_output=True, text=True).returncode)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu.append(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
    wall = time.perf_counter() - t0
    ok = sum(json.loads((d / f"loop{i}.json").read_text())["status"] == "converged" for i in range(len(paths))
             if (d / f"loop{i}.json").exists())
    return dict(wall=wall, converged=ok, steady=wall / len(paths), cpu=statistics.median(cpu), rcs=rcs)


def run_ray(scene, paths, size, spp, near, workers, threads, d: Path):
    from thinlens.batch import EngineConfig, Job, fit_many
    jobs = [Job(id=f"t{i}", scene=scene, target=p, defines=tuple(size.items()),
                init=(FOCUS[i] * 1.05, ANGLE * 0.95) if near else None) for i, p in enumerate(paths)]
    t0 = time.perf_counter()
    report = fit_many(jobs, d / f"ray{workers}x{threads}", progress=False, spp=spp,
                      engine=EngineConfig(workers=workers, threads_per_worker=threads))
    wall = time.perf_counter() - t0
    by_worker = {}
    for r in report.rows:  # rows are in job order; a worker's first job in that order is its cold one
        by_worker.setdefault(r.worker, []).append((r.seconds, r.cpu_seconds))
    steady = [s for secs in by_worker.values() for s, _ in secs[1:]]
    cpu = [c for secs in by_worker.values() for _, c in secs[1:]]
    return dict(wall=wall, converged=sum(r.converged for r in report.rows),
                steady=statistics.median(steady) if steady else float("nan"),
                first=max(secs[0][0] for secs in by_worker.values()),
                cpu=statistics.median(cpu) if cpu else float("nan"),
                threads=[w["threads"] for w in report.workers])


def task_overhead(n=200):
    import ray
    from thinlens.batch.engine import EngineConfig, WorkerPool
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        (a,) = WorkerPool(EngineConfig(), 1).actors
        ray.get(a.info.remote())
        ts = []
        for _ in range(n):
            t = time.perf_counter()
            ray.get(a.info.remote())
            ts.append(time.perf_counter() - t)
        return statistics.median(ts)
    finally:
        ray.shutdown()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--width", type=int, default=48)
    ap.add_argument("--height", type=int, default=36)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--near", action="store_true", help="start 5%% off the truth instead of the blind search")
    ap.add_argument("--configs", default="1x1,2x1,2x2,1x2", help="WORKERSxTHREADS, comma-separated")
    ap.add_argument("--no-loop", action="store_true")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    os.environ.setdefault("THINLENS_SKIP_PROBE", "1")
    size = {"width": args.width, "height": args.height, "spp": args.spp}
    load0 = os.getloadavg()[0]
    d = Path(tempfile.mkdtemp(prefix="bench_batch."))
    scene, paths = targets(d, size)
    rows = {}
    if not args.no_loop:
        rows["loop"] = run_loop(scene, paths, size, args.spp, args.near, d)
        print("loop", rows["loop"], flush=True)
    for c in args.configs.split(","):
        w, t = (int(x) for x in c.split("x"))
        rows[f"ray {w}x{t}"] = run_ray(scene, paths, size, args.spp, args.near, w, t, d)
        print(c, rows[f"ray {w}x{t}"], flush=True)
    overhead = task_overhead()
    base = rows.get("loop") or rows.get("ray 1x1")
    print(f"\n{len(paths)} jobs, tilted_plane {args.width}x{args.height}, spp {args.spp}, "
          f"{'near start' if args.near else 'blind start'}; Ray per-task round trip {overhead * 1e3:.2f} ms\n")
    print(f"load average (1 min) at start {load0:.1f}, at end {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs\n")
    print("| run | wall s | images/min | x loop | steady s/job | steady images/min | CPU s/job | first job s "
          "| converged |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for k, r in rows.items():
        ipm = 60 * len(paths) / r["wall"]
        w = int(k.split()[1].split("x")[0]) if k != "loop" else 1
        print(f"| {k} | {r['wall']:.1f} | {ipm:.1f} | {base['wall'] / r['wall']:.2f} | {r['steady']:.2f} | "
              f"{60 * w / r['steady']:.1f} | {r['cpu']:.2f} | {r.get('first', float('nan')):.1f} | "
              f"{r['converged']}/{len(paths)} |")
    if args.json:
        Path(args.json).write_text(json.dumps(dict(rows=rows, overhead_s=overhead, size=size, near=args.near), indent=1))


if __name__ == "__main__":
    main()
