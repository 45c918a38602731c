"""Cost and noise of the lens Jacobian over one primal render at equal spp, one process per scene.

    .venv/bin/python scripts/bench/bench_jacobian.py --out DIR                    # every scene (~15 min, 2 cores)
    .venv/bin/python scripts/bench/bench_jacobian.py --scenes meshes,spheres --no-ad
    .venv/bin/python scripts/bench/bench_jacobian.py --scenes cycles,interior --ad-pilot --no-flow
    .venv/bin/python scripts/bench/bench_jacobian.py --scenes interior --whole --no-ad

Per scene, in a fresh process (its own kernel cache), after one warm-up call
each, interleaved rounds of: ``thinlens.render`` (primal), ``jacobian(method=
"flow")`` and ``jacobian(method="ad")`` (the AD interior term plus the edge
term); the fastest of ``--repeat`` rounds each, as a ratio to the render's.
Then each method's seed-to-seed noise (pixels, over the norm of the mean, from
``--seeds`` seeds) and its *efficiency*, 1 / (noise^2 x seconds): the cost of
the Jacobian to a given noise; printed as flow's over ad's. ``--ad-pilot``
adds ``jacobian(method="ad", edge_spp=edges.edge_spp(spp))``, the edge term
at its pilot's share (the fit's), and prints the chosen budget's efficiency
over it (docs/edges.md, "Budget"). ``--whole`` adds ``jacobian(method="flow",
split_emission=False)``: flow on the whole image where the default splits the
seen emission of area lights off (``thinlens.emission``), and prints the
default's efficiency over it. Writes DIR/bench_jacobian.csv and .md.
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


def measure(name, spp, repeat, seeds, with_ad, with_flow=True, with_pilot=False, with_whole=False):
    """One scene, in this process: seconds and noise per method (a dict)."""
    import thinlens as tl
    from thinlens.edges import edge_spp
    sc = jacobian_scene(name, spp)
    f, a = ALL[name][1]
    fns = {"render": lambda s: tl.render(sc, spp=spp, seed=s, focus_dist=f, defocus_angle=a)}
    if with_flow:
        fns["flow"] = lambda s: tl.jacobian(sc, focus_dist=f, defocus_angle=a, spp=spp, seed=s, method="flow")
    if with_whole:
        fns["whole"] = lambda s: tl.jacobian(sc, focus_dist=f, defocus_angle=a, spp=spp, seed=s, method="flow",
                                             split_emission=False)
    if with_ad:
        fns["ad"] = lambda s: tl.jacobian(sc, focus_dist=f, defocus_angle=a, spp=spp, seed=s, method="ad")
    if with_pilot:
        fns["adpilot"] = lambda s: tl.jacobian(sc, focus_dist=f, defocus_angle=a, spp=spp, seed=s, method="ad",
                                               edge_spp=edge_spp(spp))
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
    def efficiency(k, over, p):  # k's efficiency over ``over``'s
        return (out[f"{over}_noise_{p}"] ** 2 * out[f"{over}_ratio"]) / (out[f"{k}_noise_{p}"] ** 2 * out[f"{k}_ratio"])
    for p in ("f", "a"):
        if with_ad and with_flow:
            out[f"efficiency_{p}"] = efficiency("flow", "ad", p)
        if with_ad and with_pilot:
            out[f"budget_efficiency_{p}"] = efficiency("ad", "adpilot", p)
        if with_flow and with_whole:
            out[f"split_efficiency_{p}"] = efficiency("flow", "whole", p)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--no-ad", action="store_true", help="time the flow estimator only")
    ap.add_argument("--no-flow", action="store_true", help="leave the flow estimator out")
    ap.add_argument("--ad-pilot", action="store_true", help="also the ad Jacobian at its edge term's pilot share")
    ap.add_argument("--whole", action="store_true",
                    help="also flow on the whole image (split_emission=False), where the default splits it")
    ap.add_argument("--one", help=argparse.SUPPRESS)  # internal: measure one scene, print JSON
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    if a.one:
        print("RESULT " + json.dumps(measure(a.one, a.spp, a.repeat, a.seeds, not a.no_ad, not a.no_flow, a.ad_pilot,
                                                  a.whole)))
        return
    rows = []
    for name in [s for s in a.scenes.split(",") if s]:
        if name not in ALL:
            ap.error(f"--scenes: unknown scene {name!r}; expected some of {', '.join(ALL)}")
        cmd = [sys.executable, str(HERE), "--one", name, "--spp", str(a.spp), "--repeat", str(a.repeat),
               "--seeds", str(a.seeds)] + [flag for flag, on in (("--no-ad", a.no_ad), ("--no-flow", a.no_flow),
                                                                  ("--ad-pilot", a.ad_pilot), ("--whole", a.whole)) if on]
        p = subprocess.run(cmd, capture_output=True, text=True)
        line = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")]
        if p.returncode or not line:
            print(f"{name}: failed: {(p.stderr or p.stdout).strip().splitlines()[-1:]}")
            continue
        r = json.loads(line[0][7:])
        rows.append(r)
        msg = f"{name:12} {r['width']}x{r['height']} {r['spp']} spp: render {r['render_s']:.2f} s"
        for k in ("flow", "whole", "ad", "adpilot"):
            if f"{k}_ratio" in r:
                msg += f"; {k} {r[f'{k}_ratio']:.2f}x, noise/norm {r[f'{k}_noise_f']:.3f} / {r[f'{k}_noise_a']:.3f}"
        if "efficiency_f" in r:
            msg += f"; flow's efficiency over ad's {r['efficiency_f']:.1f} / {r['efficiency_a']:.1f}"
        if "split_efficiency_f" in r:
            msg += f"; flow's over the whole image's {r['split_efficiency_f']:.1f} / {r['split_efficiency_a']:.1f}"
        if "budget_efficiency_f" in r:
            msg += f"; ad's over its pilot budget's {r['budget_efficiency_f']:.1f} / {r['budget_efficiency_a']:.1f}"
        print(msg, flush=True)
    if a.out and rows:
        a.out.mkdir(parents=True, exist_ok=True)
        keys = sorted({k for r in rows for k in r}, key=lambda k: list(rows[0]).index(k) if k in rows[0] else 99)
        with open(a.out / "bench_jacobian.csv", "w", newline="") as fh:
            wr = csv.DictWriter(fh, fieldnames=keys)
            wr.writeheader()
            wr.writerows(rows)
        cols = [k for k in ("flow", "whole", "ad", "adpilot") if any(f"{k}_ratio" in r for r in rows)]
        eff = [(k, t) for k, t in (("efficiency", "flow's efficiency over ad's"),
                                   ("split_efficiency", "flow's efficiency over the whole image's"),
                                   ("budget_efficiency", "ad's efficiency over its pilot budget's"))
               if any(f"{k}_f" in r for r in rows)]
        md = ["| scene | size, spp | " + " | ".join(f"{k} / render" for k in cols) + " | "
              + " | ".join(f"noise/norm {k} (f · angle)" for k in cols)
              + "".join(f" | {t} (f · angle)" for _, t in eff) + " |",
              "|---|---|" + "---|" * (2 * len(cols) + len(eff))]

        def cell(r, key, fmt):
            return fmt.format(*[r[k] for k in key]) if all(k in r for k in key) else "–"
        for r in rows:
            md.append(f"| {r['scene']} | {r['width']}x{r['height']}, {r['spp']} | "
                      + " | ".join(cell(r, (f"{k}_ratio",), "{:.2f}") for k in cols) + " | "
                      + " | ".join(cell(r, (f"{k}_noise_f", f"{k}_noise_a"), "{:.3f} · {:.3f}") for k in cols)
                      + "".join(" | " + cell(r, (f"{k}_f", f"{k}_a"), "{:.1f} · {:.1f}") for k, _ in eff) + " |")
        (a.out / "bench_jacobian.md").write_text("\n".join(md) + "\n")


if __name__ == "__main__":
    main()
