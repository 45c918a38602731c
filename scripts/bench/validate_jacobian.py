"""The lens Jacobian against finite differences of Mitsuba's thinlens, on every kind of scene, in 8x8 blocks.

    .venv/bin/python scripts/bench/validate_jacobian.py --out DIR                 # every scene (~40 min, 2 cores)
    .venv/bin/python scripts/bench/validate_jacobian.py --scenes shadow,interior  # some
    .venv/bin/python scripts/bench/validate_jacobian.py --method ad               # the AD + edge-term estimator
    .venv/bin/python scripts/bench/validate_jacobian.py --method flow,ad --scenes interior --spps 1024 \
        --fd-seeds 16 --seeds 6                                                    # both against one reference
    .venv/bin/python scripts/bench/validate_jacobian.py --method ad --scenes interior --spps 1024 --fd-seeds 8 \
        --seeds 6 --edge-budget pilot                                              # its edge term at the fit's share
    .venv/bin/python scripts/bench/validate_jacobian.py --method flow,ad --scenes spheres,shapes --spps 1024 \
        --fd-seeds 4 --seeds 4 --pixel-filter gaussian:0.5                         # a pixel filter's
    .venv/bin/python scripts/bench/validate_jacobian.py --scenes interior --split off   # flow on the whole image
    .venv/bin/python scripts/bench/validate_jacobian.py --scenes "" --split on \
        --xml scripts/experiments/user_scenes/glass.xml:4.0,2.2 --spps 1024 --fd-seeds 8 --seeds 4  # a scene file

Per scene (64 px wide, the lens of its suite case or example):

- the reference: central differences of the built-in ``thinlens`` with common
  random numbers (``validation.fd_jacobian``), ``--fd-seeds`` seeds at
  ``--fd-spp`` spp, steps 2% of focus_dist and 4% of the angle;
- ``thinlens.jacobian(method=...)`` at ``--spps`` (256, 1024 and 4096), ``--seeds``
  seeds each (other seeds than the reference's).

Both are summed over 8x8-pixel blocks (and channels). A block agrees when
|J - FD| <= max(5% of |FD|, 3 sigma), sigma the two means' combined standard
error from their seeds. Printed per scene and parameter: blocks agreeing, the
worst |z|, chi^2 per block, the scale error (the regression of J - FD on FD
over the blocks: -100% is a term missing altogether) with its standard error; and the
Jacobian's seed-to-seed noise relative to its norm (pixels, and blocks) at each
spp with its slope against spp (1/sqrt(spp) is -0.5). Writes DIR/validate.csv
and DIR/validate.md.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")

import numpy as np  # noqa: E402

import thinlens as tl  # noqa: E402
from thinlens import camera as C, validation as V  # noqa: E402
from thinlens.benchmarks import BLOCK, JACOBIAN_SCENES, block_height, jacobian_scene  # noqa: E402
from thinlens.edges import edge_spp  # noqa: E402

SPPS = (256, 1024, 4096)
#: ``--split``: jacobian(split_emission=...) (thinlens.emission).
SPLIT = {"auto": None, "on": True, "off": False}
PARAMS = ("focus_dist", "angle")
SCENES = JACOBIAN_SCENES


def blocks(j: np.ndarray) -> np.ndarray:
    return V.block_sums(j, BLOCK)


def mean_se(xs):
    xs = np.asarray(xs, np.float64)
    return xs.mean(0), xs.std(0, ddof=1) / math.sqrt(len(xs))


def noise(js, ref):
    """Seed-to-seed standard deviation over the norm of ``ref`` (the best mean, from every spp), per parameter:
    (pixels, blocks). A mean over few seeds of its own would carry its noise into the norm."""
    js = np.asarray(js, np.float64)
    out = []
    for x, r in ((js.sum(axis=3), ref.sum(axis=2)), (np.array([blocks(j) for j in js]), blocks(ref))):
        m = x.mean(0)
        sd = np.sqrt(((x - m) ** 2).sum(0) / (len(x) - 1))  # per element
        axes = tuple(range(m.ndim - 1))
        out.append(np.sqrt((sd ** 2).sum(axes)) / np.sqrt((r ** 2).sum(axes)))
    return out


def scene_file(path, lens, width):
    """A scene file at ``width`` (its aspect, the height a multiple of BLOCK) and ``lens``, a Mitsuba rfilter
    rendered in the sensor on a box film (``camera.with_box_film``, as fit() does)."""
    h0, w0 = C.film_size(tl.load_scene(str(path)))
    return C.with_box_film(tl.load_scene(str(path), width=width, height=block_height(width, w0, h0), spp=64,
                                         focus_dist=lens[0], defocus_angle=lens[1]))


def reference(name, a):
    """The scene at the validation's size and its CRN central differences of the built-in thinlens (of
    dr_thinlens' own render where the sensor has a pixel filter), in blocks."""
    if name in a.files:
        path, (f, ang) = a.files[name]
        sc, what = scene_file(path, (f, ang), a.width), f"scene file {path}"
    else:
        _, (f, ang), _, what = SCENES[name]
        sc = jacobian_scene(name, 64, a.width)
    h, w = C.film_size(sc)
    if a.pixel_filter:
        sc = C.with_target_filter(sc, a.pixel_filter)
    # the built-in cannot render the sensor's filter: the reference differences dr_thinlens
    twin = sc if not C.sensor_of(sc).pixel_filter.is_identity else C.builtin_twin(sc)
    steps = (0.02 * f, 0.04 * ang)
    t0 = time.perf_counter()
    fd = [blocks(V.fd_jacobian(twin, f, ang, spp=a.fd_spp, seed=s, steps=steps)) for s in range(a.fd_seeds)]
    print(f"\n== {name} ({what}) {w}x{h}, lens ({f}, {ang}); FD {a.fd_seeds} x {a.fd_spp} spp "
          f"{time.perf_counter() - t0:.0f} s")
    return sc, (f, ang), fd


def run(name, method, sc, lens, fd, a):
    """One method's Jacobians at every spp against the reference ``fd``: a row per parameter."""
    f, ang = lens
    runs, t_j = {}, {}
    spps = a.spps
    for spp in spps:
        t0 = time.perf_counter()
        kw = {} if a.edge_budget == "chosen" else {"edge_spp": edge_spp(spp)}
        runs[spp] = [tl.jacobian(sc, focus_dist=f, defocus_angle=ang, spp=spp, seed=1000 + 17 * k, method=method,
                                 split_emission=SPLIT[a.split], **kw)[1]
                     for k in range(a.seeds)]
        t_j[spp] = (time.perf_counter() - t0) / a.seeds
    fd_m, fd_se = mean_se(fd)
    # the Jacobian's blocks: every run, weighted by its spp; its standard error from the seeds' variance at
    # each spp, pooled per unit spp
    jb = {spp: np.array([blocks(j) for j in runs[spp]]) for spp in spps}
    wsum = sum(spp * len(jb[spp]) for spp in spps)
    j_m = sum(spp * jb[spp].sum(0) for spp in spps) / wsum
    var1 = np.mean([jb[spp].var(0, ddof=1) * spp for spp in spps], axis=0)  # per-unit-spp variance, pooled
    j_se = np.sqrt(var1 / wsum)
    sig = np.sqrt(fd_se ** 2 + j_se ** 2)
    diff = j_m - fd_m
    ok = np.abs(diff) <= np.maximum(0.05 * np.abs(fd_m), 3 * sig)
    z = diff / np.where(sig > 0, sig, np.inf)
    scale, scale_se = V.scale_error(j_m, fd_m, fd_se, sig)
    best = sum(spp * np.sum(runs[spp], axis=0) for spp in spps) / wsum
    nz = {spp: noise(runs[spp], best) for spp in spps}
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(a.out / f"{name}_{method}.npz", fd=np.array(fd), **{f"j{spp}": jb[spp] for spp in spps})
    rows = []
    for p in range(2):
        pix = [nz[spp][0][p] for spp in spps]
        blk = [nz[spp][1][p] for spp in spps]
        slope = float(np.polyfit(np.log(spps), np.log(pix), 1)[0]) if len(spps) > 1 else math.nan
        rows.append(dict(scene=name, method=method, param=PARAMS[p], blocks=len(ok), agree=int(ok[:, p].sum()),
                         worst_z=float(np.max(np.abs(z[:, p]))), chi2=float(np.mean(z[:, p] ** 2)),
                         beyond3=int(np.sum(np.abs(z[:, p]) > 3)),
                         scale=float(scale[p]), scale_se=float(scale_se[p]),
                         **{f"noise_{spp}": x for spp, x in zip(spps, pix)},
                         **{f"block_noise_{spp}": x for spp, x in zip(spps, blk)}, slope=slope))
    print(f"  jacobian[{method}] s/call " + ", ".join(f"{spp}: {t_j[spp]:.1f}" for spp in spps))
    for r in rows:
        print(f"  {r['param']:>10}: {r['agree']}/{r['blocks']} blocks within max(5%, 3 sigma), worst |z| "
              f"{r['worst_z']:.2f} ({r['beyond3']} beyond 3), chi2/block {r['chi2']:.2f}, scale error {100 * r['scale']:+.2f} +- {100 * r['scale_se']:.2f}%; "
              f"noise/norm (pixels) " + " ".join(f"{r[f'noise_{spp}']:.3f}" for spp in spps)
              + " at " + "/".join(str(spp) for spp in spps) + f" spp, slope {r['slope']:+.2f}; blocks: "
              + " ".join(f"{r[f'block_noise_{spp}']:.4f}" for spp in spps))
    sys.stdout.flush()
    return rows


def write(rows, out: Path, a):
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "validate.csv", "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=list(rows[0]))
        wr.writeheader()
        wr.writerows(rows)
    budget = "" if a.edge_budget == "chosen" else ", edge term at its pilot share"
    lines = [f"Jacobian method(s) `{','.join(a.method)}`{budget}, {a.width} px wide; FD {a.fd_seeds} seeds x "
             f"{a.fd_spp} spp; {a.seeds} seeds per spp.", "",
             "| scene | method | param | blocks within max(5%, 3σ) | worst \\|z\\| | χ²/block | scale error | "
             f"noise/norm {' · '.join(str(spp) for spp in a.spps)} spp | slope |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['method']} | {r['param']} | {r['agree']}/{r['blocks']} | {r['worst_z']:.2f} | "
                     f"{r['chi2']:.2f} | {100 * r['scale']:+.2f} ± {100 * r['scale_se']:.2f}% | "
                     + " · ".join(f"{r[f'noise_{spp}']:.3f}" for spp in a.spps) + f" | {r['slope']:+.2f} |")
    (out / "validate.md").write_text("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", default=",".join(SCENES), help="comma-separated, of: " + ", ".join(SCENES))
    ap.add_argument("--method", default="flow",
                    help="flow, ad, or both (flow,ad): each against the same finite differences")
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--fd-spp", type=int, default=4096)
    ap.add_argument("--fd-seeds", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--spps", default=",".join(map(str, SPPS)), help="the Jacobian's spp, comma-separated")
    ap.add_argument("--edge-budget", default="chosen", choices=("chosen", "pilot"),
                    help="ad: the edge term at the budget its noise calls for, or at its pilot's share (the fit's)")
    ap.add_argument("--pixel-filter", default=None,
                    help="the sensor's pixel_filter (a thinlens.filters spec, e.g. gaussian:0.5, what fit() renders "
                         "for Mitsuba's default film); the reference is then dr_thinlens's own differences")
    ap.add_argument("--split", default="auto", choices=tuple(SPLIT),
                    help="flow: split an area light's seen emission off (jacobian(split_emission=...)): where it "
                         "applies (auto), always (on), never (off)")
    ap.add_argument("--xml", action="append", default=[], metavar="FILE:F,A",
                    help="also a scene file at the lens (focus_dist F, defocus_angle A), e.g. "
                         "scripts/experiments/user_scenes/glass.xml:4.0,2.2 (repeatable); named by its stem")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    a.files = {}
    for spec in a.xml:
        path, _, lens = spec.rpartition(":")
        try:
            f, ang = (float(x) for x in lens.split(","))
        except ValueError:
            ap.error(f"--xml: expected FILE:F,A, got {spec!r}")
        a.files[Path(path).stem] = (path, (f, ang))
    a.spps = tuple(int(x) for x in a.spps.split(",") if x)
    a.method = [m for m in a.method.split(",") if m]
    for m in a.method:
        if m not in ("flow", "ad"):
            ap.error(f"--method: expected flow, ad or flow,ad, got {m!r}")
    names = [s for s in a.scenes.split(",") if s] + list(a.files)
    for s in names:
        if s not in SCENES and s not in a.files:
            ap.error(f"--scenes: unknown scene {s!r}")
    rows = []
    for s in names:
        sc, lens, fd = reference(s, a)
        for m in a.method:
            rows += run(s, m, sc, lens, fd, a)
        if a.out:
            write(rows, a.out, a)
    bad = [r for r in rows if r["agree"] < r["blocks"]]
    print(f"\n{len(rows) - len(bad)}/{len(rows)} scene-parameters with every block within max(5%, 3 sigma)")


if __name__ == "__main__":
    main()
