"""Cost and noise of the lens Jacobian over one primal render at equal spp, one process per scene.

    .venv/bin/python scripts/bench/bench_jacobian.py --out DIR                    # every scene (~15 min, 2 cores)
    .venv/bin/python scripts/bench/bench_jacobian.py --scenes meshes,spheres --no-ad

Per scene, in a fresh process (its own kernel cache), after one warm-up call
each, interleaved rounds of: ``thinlens.render`` (primal), ``jacobian(method=
"flow")`` and ``jacobian(method="ad")`` (the AD interior term plus the edge
term); the fastest of ``--repeat`` rounds each, as a ratio to the render's.
Then each method's seed-to-seed noise (pixels, over the norm of the mean, from
``--seeds`` seeds) and its *efficiency*, 1 / (noise^2 x seconds): the cost of
the Jacobian to a given noise; printed as flow's over ad's. Writes
DIR/bench_jacobian.csv and .md.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")

import numpy as np  # noqa: E402

from thinlens.benchmarks import JACOBIAN_SCENES as ALL, jacobian_scene  # noqa: E402

HERE = Path(__file__).resolve()

#: The scenes timed by default (of ``thinlens.benchmarks.JACOBIAN_SCENES``, at their own sizes).
SCENES = ("spheres", "box_wall", "tilted_plane", "garden", "interior", "shapes", "shadow", "cover", "cycles", "meshes")


def _noise(js):
    js = np.asarray(js, np.float64)
    m = js.mean(0)
    return float(np.sqrt(js.var(0, ddof=1).sum() / (m ** 2).sum()))


def measure(name, spp, repeat, seeds, with_ad):
    """One scene, in this process: seconds and noise per method (a dict)."""
    import thinlens as tl
    sc = jacobian_scene(name, spp)
    f, a = ALL[name][1]
    fns = {"render": lambda s: tl.render(sc, spp=spp, seed=s, focus_dist=f, defocus_angle=a),
           "flow": lambda s: tl.jacobian(sc, focus_dist=f, defocus_angle=a, spp=spp, seed=s, method="flow")}
    if with_ad:
        fns["ad"] = lambda s: tl.jacobian(sc, focus_dist=f, defocus_angle=a, spp=spp, seed=s, method="ad")
    for fn in fns.values():
        fn(0)
    ts = {k: [] for k in fns}
    for r in range(repeat):
        for k, fn in fns.items():
            t = time.perf_counter()
            fn(1 + r)
            ts[k].append(time.perf_counter() - t)
    out = dict(scene=name, spp=spp, width=ALL[name][2][0], height=ALL[name][2][1],
               render_s=min(ts["render"]))
    for k in fns:
        if k == "render":
            continue
        js = [fns[k](100 + s)[1] for s in range(seeds)]
        out[f"{k}_ratio"] = min(ts[k]) / out["render_s"]
        out[f"{k}_noise_f"] = _noise([j[..., 0] for j in js])
        out[f"{k}_noise_a"] = _noise([j[..., 1] for j in js])
    if with_ad:
        for p in ("f", "a"):
            out[f"efficiency_{p}"] = ((out[f"ad_noise_{p}"] ** 2 * out["ad_ratio"])
                                      / (out[f"flow_noise_{p}"] ** 2 * out["flow_ratio"]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--no-ad", action="store_true", help="time the flow estimator only")
    ap.add_argument("--one", help=argparse.SUPPRESS)  # internal: measure one scene, print JSON
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    if a.one:
        print("RESULT " + json.dumps(measure(a.one, a.spp, a.repeat, a.seeds, not a.no_ad)))
        return
    rows = []
    for name in [s for s in a.scenes.split(",") if s]:
        if name not in ALL:
            ap.error(f"--scenes: unknown scene {name!r}; expected some of {', '.join(ALL)}")
        cmd = [sys.executable, str(HERE), "--one", name, "--spp", str(a.spp), "--repeat", str(a.repeat),
               "--seeds", str(a.seeds)] + (["--no-ad"] if a.no_ad else [])
        p = subprocess.run(cmd, capture_output=True, text=True)
        line = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")]
        if p.returncode or not line:
            print(f"{name}: failed: {(p.stderr or p.stdout).strip().splitlines()[-1:]}")
            continue
        r = json.loads(line[0][7:])
        rows.append(r)
        msg = (f"{name:12} {r['width']}x{r['height']} {r['spp']} spp: render {r['render_s']:.2f} s; flow "
               f"{r['flow_ratio']:.2f}x, noise/norm {r['flow_noise_f']:.3f} / {r['flow_noise_a']:.3f}")
        if "ad_ratio" in r:
            msg += (f"; ad {r['ad_ratio']:.2f}x, noise/norm {r['ad_noise_f']:.3f} / {r['ad_noise_a']:.3f}; "
                    f"flow's efficiency over ad's {r['efficiency_f']:.1f} / {r['efficiency_a']:.1f}")
        print(msg, flush=True)
    if a.out and rows:
        a.out.mkdir(parents=True, exist_ok=True)
        keys = sorted({k for r in rows for k in r}, key=lambda k: list(rows[0]).index(k) if k in rows[0] else 99)
        with open(a.out / "bench_jacobian.csv", "w", newline="") as fh:
            wr = csv.DictWriter(fh, fieldnames=keys)
            wr.writeheader()
            wr.writerows(rows)
        md = ["| scene | size, spp | flow / render | ad / render | noise/norm flow (f · angle) | "
              "noise/norm ad (f · angle) | flow's efficiency over ad's (f · angle) |", "|---|---|---|---|---|---|---|"]
        for r in rows:
            ad = "ad_ratio" in r
            md.append(f"| {r['scene']} | {r['width']}x{r['height']}, {r['spp']} | {r['flow_ratio']:.2f} | "
                      + (f"{r['ad_ratio']:.2f}" if ad else "–") + f" | {r['flow_noise_f']:.3f} · {r['flow_noise_a']:.3f} | "
                      + (f"{r['ad_noise_f']:.3f} · {r['ad_noise_a']:.3f} | {r['efficiency_f']:.1f} · {r['efficiency_a']:.1f} |"
                         if ad else "– | – |"))
        (a.out / "bench_jacobian.md").write_text("\n".join(md) + "\n")


if __name__ == "__main__":
    main()
