#!/usr/bin/env python3
"""Error against wall time: forward rendering over an spp ladder, and lens fitting by each method.

    python scripts/bench/error_vs_time.py --out DIR [--quick | --tiny] [--skip-forward] [--skip-fit]

Forward. RMSE against a high-spp reference (Mitsuba's built-in thinlens,
independent sampler; its own noise is estimated by splitting it in halves and
reported) as a function of wall time, over an spp ladder, for
``dr_thinlens`` with the concentric and the rejection (the lesson's
``random_in_unit_disk``) apertures and for the built-in ``thinlens``, each
under Mitsuba's samplers independent, stratified, multijitter, ldsampler and
orthogonal. Sample counts are rounded up to what each sampler accepts
(squares; powers of 4 for ldsampler; squares of primes for orthogonal: see
``thinlens.baselines.valid_spp``). Each point: one warm-up render (kernels
compile on first use), then R renders with different seeds, the
configurations taking turns (round-robin) so that the shared machine's load
falls on all alike; ``seconds`` is the median of the R wall times
(``seconds_min`` the fastest; under heavy load the minimum catches random
quiet moments and is the noisier of the two), ``rmse`` the root mean square
of the R renders' RMSEs.
Writes DIR/forward.csv and DIR/forward.png (log-log).

Fit. Parameter error max(|df|/f, |da|/a) against wall time for the project's
solvers (``thinlens.fit``: Levenberg–Marquardt, Gauss–Newton, BFGS,
Nelder–Mead, all optimistix), a Mitsuba-style Adam loop (residual and
Jacobian from the same render, as Mitsuba's tutorials), the same loop with the
residual from an independent render ("adam-decorrelated", whose gradient is
unbiased by the render's variance) and a grid search (``thinlens.baselines``), all from the same uninformed start on the same
targets, rendered by Mitsuba's built-in thinlens at high spp; and, as
"levenberg-marquardt-blind", ``thinlens.fit`` with ``init=None``: its own
blind search over the scene's depth range, then Levenberg–Marquardt. Writes
DIR/fit.csv (every history entry of every run) and DIR/fit.png.

Headline ratios, printed and in DIR/summary.md, every one measured in this
run against its baseline: at equal wall time, RMSE of the default
(concentric aperture, the scene's independent sampler) and of the best
concentric configuration against the lesson's rejection sampler; for each
fitting method, the wall time to reach (and stay within) 0.5% parameter error
in render-equivalents (one render = a forward render at the fit's spp at a
new lens, timed in this run) and in renderer calls.

Kernel cache. Dr.Jit caches compiled kernels on disk (~/.drjit) and the lens
parameters are literals in them, so a rerun of a deterministic fit would find
every kernel compiled and look far faster than a first fit of a new target.
The script therefore runs itself with a fresh, private HOME (so an empty
kernel cache), and empties that cache (and Dr.Jit's in-memory one) before
each fitting method, so that no method profits from kernels compiled by an
earlier one at the same lens values; ``--shared-kernel-cache`` opts out of the
private HOME (the in-memory flush stays).

``--quick`` finishes in under 10 minutes on 2 cores; the default gives the
README's figures; ``--tiny`` is a smoke test.
"""
import argparse
import csv
import math
import os
import statistics
import sys
import time
from pathlib import Path

EXAMPLES = ("tilted_plane", "spheres", "single_plane")
SAMPLERS = ("independent", "stratified", "multijitter", "ldsampler", "orthogonal")
METHODS = (("dr_thinlens/concentric", "dr_thinlens", "concentric"),
           ("dr_thinlens/rejection", "dr_thinlens", "rejection"),
           ("builtin", "thinlens", "concentric"))
FIT_METHODS = ("levenberg-marquardt-blind", "levenberg-marquardt", "gauss-newton", "bfgs", "nelder-mead", "adam", "adam-decorrelated", "grid")
THRESHOLD = 0.005

CONFIGS = {
    # forward: scene, size, spp ladder, reference spp, repeats
    # fit: targets (scene, focus_dist, defocus_angle), size, fit spp, target spp, Adam iterations, grid n
    "tiny": dict(scene="tilted_plane", width=24, height=16, ladder=[1, 4], ref_spp=256, repeats=2,
                 samplers=("independent", "stratified"),
                 targets=[("tilted_plane", 4.5, 2.5)], fit_width=24, fit_height=16, fit_spp=4, target_spp=64,
                 adam_iters=3, grid_n=3, max_steps=2),
    "quick": dict(scene="tilted_plane", width=96, height=72, ladder=[4, 16, 64, 256], ref_spp=4096, repeats=7,
                  samplers=SAMPLERS,
                  targets=[("tilted_plane", 4.5, 2.5)], fit_width=128, fit_height=96, fit_spp=32,
                  target_spp=1024, adam_iters=40, grid_n=9, max_steps=40),
    "full": dict(scene="tilted_plane", width=128, height=96, ladder=[4, 16, 64, 256, 1024], ref_spp=16384,
                 repeats=9, samplers=SAMPLERS,
                 targets=[("tilted_plane", 4.5, 2.5), ("tilted_plane", 3.0, 4.0)], fit_width=128, fit_height=96,
                 fit_spp=32, target_spp=4096, adam_iters=100, grid_n=11, max_steps=40),
}
INIT = (8.0, 1.0)  # the same uninformed start for every method and target
FOCUS_RANGE, ANGLE_RANGE = (2.0, 12.0), (0.5, 8.0)  # grid search box (contains every target above)
FORWARD_LENS = (4.0, 3.0)

FORWARD_COLUMNS = ["method", "camera", "aperture", "sampler", "spp_requested", "spp", "seconds", "seconds_min", "rmse",
                   "rmse_sd", "repeats", "width", "height", "reference_spp", "reference_rmse"]
FIT_COLUMNS = ["target", "true_focus_dist", "true_defocus_angle", "method", "entry", "stage", "seconds",
               "renders", "focus_dist", "defocus_angle", "param_error", "loss", "final"]


def log(msg):
    print(msg, file=sys.stderr, flush=True)


def rms(x):
    return math.sqrt(sum(v * v for v in x) / len(x))


# --------------------------------------------------------------------------
# Forward
# --------------------------------------------------------------------------

def reference(path, cfg, f, a):
    """High-spp built-in render, and an estimate of its own RMSE from two independent halves."""
    import numpy as np
    from thinlens import baselines as B
    bi = B.make_scene(path, camera="thinlens", focus_dist=f, defocus_angle=a, width=cfg["width"],
                      height=cfg["height"], spp=1)
    chunk = min(256, cfg["ref_spp"] // 2)
    halves = []
    for h in range(2):
        n = cfg["ref_spp"] // 2 // chunk
        acc = sum(B.render_builtin(bi, spp=chunk, seed=900_000 + 1000 * h + k).astype(np.float64) for k in range(n))
        halves.append(acc / n)
    ref = (halves[0] + halves[1]) / 2
    # each half has variance 2 s^2 (s^2: the full reference's); their difference 4 s^2
    ref_rmse = float(np.sqrt(np.mean((halves[0] - halves[1]) ** 2)) / 2)
    return ref, ref_rmse


def forward(out, cfg):
    import numpy as np
    import thinlens as tl
    from thinlens import baselines as B
    from thinlens.scenes import example_path

    path = example_path(cfg["scene"])
    f, a = FORWARD_LENS
    t = time.perf_counter()
    ref, ref_rmse = reference(path, cfg, f, a)
    log(f"[forward] reference {cfg['ref_spp']} spp in {time.perf_counter() - t:.1f} s, its RMSE ~ {ref_rmse:.3g}")
    # every configuration is built first, then measured round-robin (each repeat visits every
    # configuration in turn), so a change of load on the shared machine hits them all alike
    configs = []
    for method, camera, aperture in METHODS:
        for sampler in cfg["samplers"]:
            spps = {}
            for req in cfg["ladder"]:
                spps.setdefault(B.valid_spp(sampler, req), req)  # counts rounded onto one are measured once
            scene = B.make_scene(path, camera=camera, focus_dist=f, defocus_angle=a, aperture=aperture,
                                 sampler=sampler, spp=min(spps), width=cfg["width"], height=cfg["height"])
            rend = (lambda spp, seed, sc=scene: tl.render(sc, spp=spp, seed=seed)) if camera == "dr_thinlens" \
                else (lambda spp, seed, sc=scene: B.render_builtin(sc, spp=spp, seed=seed))
            configs.append(dict(method=method, camera=camera, aperture=aperture, sampler=sampler, spps=spps,
                                render=rend))
    rows = []
    for rung, req in enumerate(cfg["ladder"]):
        todo = []
        for c in configs:
            spp = B.valid_spp(c["sampler"], req)
            if c["spps"][spp] == req:
                c["render"](spp, 0)  # warm-up: compiles this configuration's kernels
                todo.append((c, spp, [], []))
        for k in range(cfg["repeats"]):
            for c, spp, times, errs in todo:
                t = time.perf_counter()
                img = c["render"](spp, 1 + k)
                times.append(time.perf_counter() - t)
                errs.append(float(np.sqrt(np.mean((img.astype(np.float64) - ref) ** 2))))
        for c, spp, times, errs in todo:
            rows.append(dict(method=c["method"], camera=c["camera"],
                             aperture=c["aperture"] if c["camera"] == "dr_thinlens" else "concentric (C++)",
                             sampler=c["sampler"], spp_requested=req, spp=spp,
                             seconds=statistics.median(times), seconds_min=min(times), rmse=rms(errs),
                             rmse_sd=statistics.pstdev(errs), repeats=cfg["repeats"], width=cfg["width"],
                             height=cfg["height"], reference_spp=cfg["ref_spp"], reference_rmse=ref_rmse))
        log(f"[forward] rung {req} spp: " + ", ".join(
            f"{r['method']}/{r['sampler']} {r['spp']}: {r['rmse']:.3g} @ {1e3 * r['seconds']:.0f} ms"
            for r in rows[-len(todo):]))
    write_csv(out / "forward.csv", FORWARD_COLUMNS, rows)
    plot_forward(out / "forward.png", rows, cfg)
    return rows


def rmse_at(rows, t):
    """RMSE of one configuration at wall time t, by log-log interpolation of its ladder.

    Outside the measured times it is extrapolated from the nearest end point at the
    Monte Carlo rate RMSE ~ t^(-1/2), and flagged. Returns (rmse, extrapolated)."""
    pts = sorted((r["seconds"], r["rmse"]) for r in rows)
    lx = [math.log(p[0]) for p in pts]
    ly = [math.log(p[1]) for p in pts]
    x = math.log(t)
    if x < lx[0] or x > lx[-1] or len(pts) == 1:
        j = 0 if x < lx[0] else len(pts) - 1
        return math.exp(ly[j] - 0.5 * (x - lx[j])), True
    i = 0
    while i < len(lx) - 2 and x > lx[i + 1]:
        i += 1
    x0, x1, y0, y1 = lx[i], lx[i + 1], ly[i], ly[i + 1]
    y = y0 + (y1 - y0) * (x - x0) / (x1 - x0) if x1 != x0 else (y0 + y1) / 2
    return math.exp(y), False


def forward_headlines(rows, cfg):
    """Equal-time RMSE ratios against the lesson's sampler (rejection aperture, independent sampler).

    The common times t* are the lesson's own (median) times at its rungs of at least 16 spp (the
    smallest rung is overhead, not sampling); each configuration's RMSE is interpolated at each t*
    (log-log) and its ratio to the lesson's reported as the geometric mean over the t*."""
    def sel(method, sampler):
        return [r for r in rows if r["method"] == method and r["sampler"] == sampler]
    lesson = sorted(sel("dr_thinlens/rejection", "independent"), key=lambda r: r["spp"])
    rungs = [r for r in lesson if r["spp"] >= 16] or lesson[-1:]
    t_stars = [r["seconds"] for r in rungs]
    base = [rmse_at(lesson, t)[0] for t in t_stars]
    out = dict(t_stars=t_stars, t_star_spps=[r["spp"] for r in rungs], ratios=[])
    for method, _, _ in METHODS:
        for sampler in cfg["samplers"]:
            rs = sel(method, sampler)
            if rs:
                vals = [rmse_at(rs, t) for t in t_stars]
                ratios = [e / b for (e, _), b in zip(vals, base)]
                out["ratios"].append(dict(method=method, sampler=sampler,
                                          ratio=math.exp(sum(map(math.log, ratios)) / len(ratios)),
                                          lo=min(ratios), hi=max(ratios), extrapolated=any(x for _, x in vals)))
    conc = [r for r in out["ratios"] if r["method"] == "dr_thinlens/concentric"]
    out["default"] = next(r for r in conc if r["sampler"] == "independent")
    out["best_concentric"] = min(conc, key=lambda r: r["ratio"])
    return out


def forward_md(fw, cfg):
    ts = ", ".join(f"{1e3 * t:.0f} ms ({n} spp)" for t, n in zip(fw["t_stars"], fw["t_star_spps"]))
    lines = [f"## Forward ({cfg['scene']}, {cfg['width']}x{cfg['height']}, lens {FORWARD_LENS}, "
             f"reference {cfg['ref_spp']} spp)", "",
             f"Equal times t*: the lesson's sampler's (rejection aperture, independent sampler) median render "
             f"times at its rungs {ts}. Each ratio is the geometric mean over those t* of RMSE(configuration, "
             "interpolated at t*) / RMSE(lesson, t*); min-max over the t* in brackets.", "",
             f"- **default (concentric, independent) / lesson (rejection, independent), RMSE at equal time: "
             f"{fw['default']['ratio']:.3f}**",
             f"- **best concentric ({fw['best_concentric']['sampler']}) / lesson: "
             f"{fw['best_concentric']['ratio']:.3f}**", "",
             "| method | sampler | RMSE ratio to lesson at equal time | min-max over t* |", "|---|---|---|---|"]
    for r in fw["ratios"]:
        lines.append(f"| {r['method']} | {r['sampler']} | {r['ratio']:.3f}"
                     f"{' (extrapolated)' if r['extrapolated'] else ''} | {r['lo']:.3f}-{r['hi']:.3f} |")
    return lines + [""]


def plot_forward(path, rows, cfg):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    styles = {"dr_thinlens/concentric": "-", "dr_thinlens/rejection": "--", "builtin": ":"}
    markers = {"dr_thinlens/concentric": "o", "dr_thinlens/rejection": "s", "builtin": "^"}
    colors = dict(zip(SAMPLERS, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    ref_rmse = rows[0]["reference_rmse"]
    for ax, xkey, xlabel in ((axes[0], "spp", "samples per pixel"),
                             (axes[1], "seconds", "wall time per render (s, median of R)")):
        for method, _, _ in METHODS:
            for sampler in cfg["samplers"]:
                rs = sorted((r for r in rows if r["method"] == method and r["sampler"] == sampler),
                            key=lambda r: r["spp"])
                if rs:
                    ax.loglog([r[xkey] for r in rs], [r["rmse"] for r in rs], styles[method],
                              marker=markers[method], ms=3, lw=1, color=colors[sampler], label=f"{method}, {sampler}")
        ax.axhline(ref_rmse, color="gray", lw=0.8)
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel(xlabel)
        ax.grid(True, which="both", lw=0.3)
    axes[0].text(axes[0].get_xlim()[0], ref_rmse, " reference's own RMSE", fontsize=6, va="bottom", color="gray")
    axes[0].set_ylabel("RMSE against reference")
    axes[0].legend(fontsize=5, ncol=3, loc="lower left")
    fig.suptitle(f"{cfg['scene']} {cfg['width']}x{cfg['height']}, lens {FORWARD_LENS}: "
                 "dr_thinlens (concentric, rejection) and built-in thinlens under Mitsuba's samplers", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


# --------------------------------------------------------------------------
# Fit
# --------------------------------------------------------------------------

def param_error(f, a, f_true, a_true):
    return max(abs(f - f_true) / f_true, abs(a - a_true) / a_true)


def cold_kernels():
    """Forget every compiled kernel, in memory and (private cache only) on disk, so that each fitting
    method pays its own compilations and none profits from kernels an earlier method or target compiled
    at the same lens values (the same start, the same grid)."""
    import shutil
    import drjit as dr
    dr.flush_kernel_cache()
    if os.environ.get("_THINLENS_PRIVATE_CACHE"):
        shutil.rmtree(Path(os.environ["HOME"]) / ".drjit", ignore_errors=True)


def project_fit():
    """The project's ``fit`` function, from its module (``thinlens.fitting``; ``thinlens.fit`` in early trees,
    where importing the module shadowed the lazily exported function)."""
    import importlib
    for name in ("thinlens.fitting", "thinlens.fit"):
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError:
            continue
        if callable(getattr(mod, "fit", None)):
            return mod.fit
    raise ImportError("the project's fit() was not found in thinlens.fitting or thinlens.fit")


def run_method(method, scene, target, cfg, seed):
    import thinlens as tl
    from thinlens import baselines as B
    if method in ("adam", "adam-decorrelated"):
        return B.adam_fit(scene, target, init=INIT, spp=cfg["fit_spp"], seed=seed, max_iters=cfg["adam_iters"],
                          decorrelate=method == "adam-decorrelated")
    if method == "grid":
        return B.grid_search(scene, target, focus_range=FOCUS_RANGE, angle_range=ANGLE_RANGE, n=cfg["grid_n"],
                             spp=cfg["fit_spp"], seed=seed)
    if method == "levenberg-marquardt-blind":  # the project's own blind start (init=None) instead of INIT
        return project_fit()(scene, target, init=None, spp=cfg["fit_spp"], solver="levenberg-marquardt", seed=seed,
                             progress=False, max_steps=cfg["max_steps"])
    return project_fit()(scene, target, init=INIT, spp=cfg["fit_spp"], solver=method, seed=seed, progress=False,
                         max_steps=cfg["max_steps"])


def fit_bench(out, cfg):
    import numpy as np
    import thinlens as tl
    from thinlens import baselines as B
    from thinlens.scenes import example_path

    rows, unit, errors = [], {}, {}
    for scene_name, f_true, a_true in cfg["targets"]:
        name = target_label((scene_name, f_true, a_true))
        path = example_path(scene_name)
        size = dict(width=cfg["fit_width"], height=cfg["fit_height"])
        bi = B.make_scene(path, camera="thinlens", focus_dist=f_true, defocus_angle=a_true, spp=1, **size)
        chunk = min(256, cfg["target_spp"])
        n = cfg["target_spp"] // chunk
        target = (sum(B.render_builtin(bi, spp=chunk, seed=500_000 + k).astype(np.float64) for k in range(n))
                  / n).astype(np.float32)
        scene = tl.load_scene(path, focus_dist=INIT[0], defocus_angle=INIT[1], spp=cfg["fit_spp"], **size)
        # the unit of cost: a forward render at the fit's spp at a new lens each time (as a fitter needs),
        # and the same at an unchanged lens (warm kernels), both timed here
        cold_kernels()
        tl.render(scene, focus_dist=INIT[0], defocus_angle=INIT[1], spp=cfg["fit_spp"], seed=0)
        fresh, warm = [], []
        for k in range(3):
            t = time.perf_counter()
            tl.render(scene, focus_dist=INIT[0] * (1 + 0.013 * (k + 1)), defocus_angle=INIT[1], spp=cfg["fit_spp"],
                      seed=k)
            fresh.append(time.perf_counter() - t)
            t = time.perf_counter()
            tl.render(scene, focus_dist=INIT[0] * (1 + 0.013 * (k + 1)), defocus_angle=INIT[1], spp=cfg["fit_spp"],
                      seed=k + 10)
            warm.append(time.perf_counter() - t)
        unit[name] = dict(fresh=statistics.median(fresh), warm=statistics.median(warm))
        log(f"[fit] {name}: target {cfg['target_spp']} spp; one render at {cfg['fit_spp']} spp: "
            f"{1e3 * unit[name]['fresh']:.0f} ms at a new lens, {1e3 * unit[name]['warm']:.0f} ms warm")
        for method in FIT_METHODS:
            cold_kernels()
            t = time.perf_counter()
            try:
                res = run_method(method, scene, target, cfg, seed=0)
            except Exception as e:  # a method that fails is reported, not hidden
                lines = [ln for ln in str(e).strip().splitlines() if ln.strip()]
                errors[(name, method)] = f"{type(e).__name__}: {lines[-1] if lines else ''}"
                log(f"[fit] {name} {method}: FAILED {errors[(name, method)]}")
                continue
            wall = time.perf_counter() - t
            for k, h in enumerate(res.history):
                pf, pa = (float(x) for x in h["params"])
                rows.append(dict(target=name, true_focus_dist=f_true, true_defocus_angle=a_true, method=method,
                                 entry=k, stage=h.get("stage", ""), seconds=h["wall_time"], renders=h["renders"],
                                 focus_dist=pf, defocus_angle=pa, param_error=param_error(pf, pa, f_true, a_true),
                                 loss=h["loss"], final=False))
            rows.append(dict(target=name, true_focus_dist=f_true, true_defocus_angle=a_true, method=method,
                             entry=len(res.history), stage="result", seconds=res.wall_time_s or wall,
                             renders=res.renders, focus_dist=res.focus_dist, defocus_angle=res.defocus_angle,
                             param_error=param_error(res.focus_dist, res.defocus_angle, f_true, a_true),
                             loss="", final=True))
            log(f"[fit] {name} {method:20s} f={res.focus_dist:.4f} a={res.defocus_angle:.4f} "
                f"err={rows[-1]['param_error']:.2%} in {wall:.1f} s, {res.renders} renders")
    write_csv(out / "fit.csv", FIT_COLUMNS, rows)
    plot_fit(out / "fit.png", rows, cfg)
    return rows, unit, errors


def time_to_reach(rs, threshold=THRESHOLD):
    """First (seconds, renders) after which the error stays <= threshold, the result included; None if never."""
    rs = sorted(rs, key=lambda r: (r["final"], r["entry"]))
    if not rs or rs[-1]["param_error"] > threshold:
        return None
    k = len(rs) - 1
    while k > 0 and rs[k - 1]["param_error"] <= threshold:
        k -= 1
    return rs[k]["seconds"], rs[k]["renders"]


def target_label(t):
    return f"{t[0]} f={t[1]:g} a={t[2]:g}"


def fit_headlines(rows, unit, cfg):
    out = []
    for name in map(target_label, cfg["targets"]):
        for method in FIT_METHODS:
            rs = [r for r in rows if r["target"] == name and r["method"] == method]
            if not rs:
                continue
            final = next(r for r in rs if r["final"])
            reach = time_to_reach(rs)
            out.append(dict(target=name, method=method, final_error=final["param_error"], seconds=final["seconds"],
                            renders=final["renders"],
                            reach_seconds=reach[0] if reach else None, reach_renders=reach[1] if reach else None,
                            reach_equiv=reach[0] / unit[name]["fresh"] if reach else None,
                            reach_equiv_warm=reach[0] / unit[name]["warm"] if reach else None))
    return out


def plot_fit(path, rows, cfg):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = [target_label(t) for t in cfg["targets"]]
    fig, axes = plt.subplots(1, len(names), figsize=(5.2 * len(names), 3.8), squeeze=False)
    for ax, name in zip(axes[0], names):
        for method in FIT_METHODS:
            rs = sorted((r for r in rows if r["target"] == name and r["method"] == method),
                        key=lambda r: (r["final"], r["entry"]))
            if rs:
                ax.semilogy([max(r["seconds"], 1e-3) for r in rs], [min(max(r["param_error"], 1e-5), 10.0) for r in rs],
                            lw=1, marker=".", ms=2, label=method)
        ax.axhline(THRESHOLD, color="gray", lw=0.8, ls="--")
        ax.set_ylim(1e-4, 20)
        ax.set_xlabel("wall time (s)")
        ax.set_ylabel("max relative parameter error (clipped at 10)")
        ax.set_title(f"{name} ({cfg['fit_width']}x{cfg['fit_height']}, {cfg['fit_spp']} spp)", fontsize=9)
        ax.grid(True, which="both", lw=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# --------------------------------------------------------------------------

def write_csv(path, columns, rows):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns)
        w.writeheader()
        for r in rows:
            w.writerow(r)


def summary_md(mode, cfg, fw, fit_rows, errors, argv):
    import platform
    lines = [f"# Error against run time ({mode} configuration)", "",
             f"Command: `python scripts/bench/error_vs_time.py {' '.join(argv)}`", "",
             f"Machine: {machine()}; Python {platform.python_version()}.", ""]
    if fw:
        lines += forward_md(fw, cfg)
    if fit_rows is not None:
        rows, unit, heads = fit_rows
        lines += [f"## Fit (start {INIT}, levenberg-marquardt-blind: init=None; {cfg['fit_width']}x"
                  f"{cfg['fit_height']}, {cfg['fit_spp']} spp, targets by the built-in at {cfg['target_spp']} spp)", ""]
        for name, u in unit.items():
            lines.append(f"- {name}: one render = {u['fresh'] * 1e3:.0f} ms at a new lens "
                         f"({u['warm'] * 1e3:.0f} ms with warm kernels)")
        lines += ["", f"Time to reach and stay within {THRESHOLD:.1%} parameter error, in render-equivalents "
                  "(wall time / one render at a new lens; in brackets against a warm render), and renderer calls:", "",
                  "| target | method | final error | wall s | renders | render-equivalents to 0.5% | calls to 0.5% |",
                  "|---|---|---|---|---|---|---|"]
        for h in heads:
            eq = (f"{h['reach_equiv']:.0f} ({h['reach_equiv_warm']:.0f})" if h["reach_equiv"] is not None
                  else "not reached")
            lines.append(f"| {h['target']} | {h['method']} | {100 * h['final_error']:.3g}% | {h['seconds']:.1f} | "
                         f"{h['renders']} | {eq} | {h['reach_renders'] if h['reach_renders'] is not None else '-'} |")
        for (name, method), e in errors.items():
            lines.append(f"\n{name} / {method} failed: `{e}`")
        lines.append("")
    return "\n".join(lines)


def machine():
    import os
    model = "unknown CPU"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()} CPUs (nproc), {model}"


def replot(out, cfg):
    def num(v):
        try:
            return int(v)
        except ValueError:
            try:
                return float(v)
            except ValueError:
                return {"True": True, "False": False}.get(v, v)
    for name, plot in (("forward", plot_forward), ("fit", plot_fit)):
        if (out / f"{name}.csv").exists():
            with open(out / f"{name}.csv", newline="") as fh:
                rows = [{k: num(v) for k, v in r.items()} for r in csv.DictReader(fh)]
            if name == "forward" and rows and "seconds_median" in rows[0]:  # CSVs written before seconds = median
                for r in rows:
                    r["seconds_min"], r["seconds"] = r["seconds"], r.pop("seconds_median")
            plot(out / f"{name}.png", rows, cfg)
            log(f"redrew {out / name}.png from {name}.csv")
            if name == "forward":
                md = "\n".join(forward_md(forward_headlines(rows, cfg), cfg))
                (out / "forward_summary.md").write_text(md)
                print(md)
    return 0


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="under 10 minutes on 2 cores")
    g.add_argument("--tiny", action="store_true", help="a smoke test (seconds; figures meaningless)")
    ap.add_argument("--skip-forward", action="store_true")
    ap.add_argument("--skip-fit", action="store_true")
    ap.add_argument("--replot", action="store_true",
                    help="only redraw forward.png/fit.png from the CSVs already in --out (same mode flags), "
                         "and re-derive the forward headlines into forward_summary.md")
    ap.add_argument("--shared-kernel-cache", action="store_true",
                    help="use Dr.Jit's usual on-disk kernel cache (default: a fresh, private one; see below)")
    args = ap.parse_args(argv)
    if args.replot:
        return replot(Path(args.out), CONFIGS["tiny" if args.tiny else "quick" if args.quick else "full"])
    if not args.shared_kernel_cache and not os.environ.get("_THINLENS_PRIVATE_CACHE"):
        # Dr.Jit keeps compiled kernels in ~/.drjit, and the lens values are literals in the
        # kernels: a rerun of the same deterministic fit would load every kernel from disk and
        # look ~10x faster than any first fit of a new target. Run in a fresh HOME instead.
        import subprocess
        import tempfile
        with tempfile.TemporaryDirectory(prefix="thinlens-kernels-") as home:
            env = {**os.environ, "HOME": home, "_THINLENS_PRIVATE_CACHE": "1"}
            return subprocess.run([sys.executable, os.path.abspath(__file__), *argv], env=env).returncode
    mode = "tiny" if args.tiny else "quick" if args.quick else "full"
    cfg = CONFIGS[mode]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    import thinlens  # noqa: F401
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    fw = fit_rows = None
    errors = {}
    if not args.skip_forward:
        fw = forward_headlines(forward(out, cfg), cfg)
        log(f"[forward] done at {time.perf_counter() - t0:.0f} s")
    if not args.skip_fit:
        rows, unit, errors = fit_bench(out, cfg)
        fit_rows = (rows, unit, fit_headlines(rows, unit, cfg))
        log(f"[fit] done at {time.perf_counter() - t0:.0f} s")
    md = summary_md(mode, cfg, fw, fit_rows, errors, argv)
    md += (f"\nTotal run time: {time.perf_counter() - t0:.0f} s. Load average (1 min) at start {load0:.1f}, "
           f"at end {os.getloadavg()[0]:.1f}, on {os.cpu_count()} CPUs: absolute times vary with other users' "
           "load; forward configurations are timed round-robin so their ratios share it.\n")
    (out / "summary.md").write_text(md)
    print(md)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
