"""Validate the lens Jacobian's edge term against finite differences of Mitsuba's thinlens.

    .venv/bin/python scripts/bench/validate_edges.py                  # full size, both scenes, ~ minutes
    .venv/bin/python scripts/bench/validate_edges.py --width 64 --height 48 --seeds 8 --spp 512
    .venv/bin/python scripts/bench/validate_edges.py --fit            # also the Gauss-Newton check

Regenerates the reference every run (nothing is cached): for each scene and
seed s, central differences of the built-in ``thinlens`` with common random
numbers (``validation.fd_jacobian``, seed s, same spp), and ``thinlens.jacobian``
with the same seed split into its interior (AD) and boundary
(``edges.boundary_jacobian`` at the default budget) terms. Prints, per weight
map (flat, then smooth random ones) and parameter: the FD mean and its
standard error over seeds, the interior and boundary terms, the corrected
Jacobian, its difference from FD in % and in paired standard errors (z), and
the same z for the interior term alone.

Then the boundary estimator's standard error against its edge sample budget
(edge spp), next to the interior term's at the Jacobian's spp.

``--fit``: Gauss-Newton on spheres.xml (small size) towards a target rendered
by the built-in thinlens at high spp at the true lens, from a wrong start,
with the corrected Jacobian and with the interior term only.
"""
from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

os.environ.setdefault("THINLENS_SKIP_PROBE", "1")

import numpy as np  # noqa: E402

import thinlens as tl  # noqa: E402
from thinlens import edges as E  # noqa: E402
from thinlens import camera as C  # noqa: E402
from thinlens import validation as V  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
LENSES = {"spheres": dict(focus_dist=6.5, defocus_angle=3.0),
          "box_wall": dict(focus_dist=8.0, defocus_angle=3.0)}
PNAMES = ("focus_dist", "angle")


def se(x):
    return x.std(0, ddof=1) / math.sqrt(len(x))


def compare(name, a):
    lens = dict(LENSES[name])
    if a.angle is not None:
        lens["defocus_angle"] = a.angle
    sc = tl.load_scene(EXAMPLES / f"{name}.xml", width=a.width, height=a.height, spp=a.spp, **lens)
    twin = C.builtin_twin(sc)
    H, W = tl.film_size(sc)
    maps = V.smooth_weight_maps(H, W, 4, seed=7, FMAX=5)
    edge_spp = E.edge_spp(a.spp)
    fd, itr, bd = [], [], []
    t_fd = t_j = t_b = 0.0
    for s in range(a.seeds):
        t = time.perf_counter()
        fd.append(V.projections(V.fd_jacobian(twin, seed=s, spp=a.spp, **lens), maps))
        t_fd += time.perf_counter() - t
        t = time.perf_counter()
        itr.append(V.projections(tl.jacobian(sc, spp=a.spp, seed=s, edges=False, **lens)[1], maps))
        t_j += time.perf_counter() - t
        t = time.perf_counter()
        bd.append(V.projections(E.boundary_jacobian(sc, spp=edge_spp, seed=s), maps))
        t_b += time.perf_counter() - t
    fd, itr, bd = map(np.array, (fd, itr, bd))
    full = itr + bd
    print(f"\n== {name} {W}x{H}, f={lens['focus_dist']} angle={lens['defocus_angle']}, {a.seeds} seeds, "
          f"spp {a.spp} (FD steps {V.FD_STEPS}), edge spp {edge_spp}; "
          f"time FD {t_fd:.0f}s interior {t_j:.0f}s boundary {t_b:.0f}s")
    print(f"{'map':>4} {'param':>10} {'FD':>16} {'interior':>16} {'boundary':>16} {'J (int+bd)':>10}"
          f" {'J-FD %':>8} {'z(J-FD)':>8} {'z(int-FD)':>9}")
    worst_full, worst_int = 0.0, 0.0
    for k in range(len(maps)):
        for p in range(2):
            dj, di = full[:, k, p] - fd[:, k, p], itr[:, k, p] - fd[:, k, p]
            zj = dj.mean() / (dj.std(ddof=1) / math.sqrt(len(dj)))
            zi = di.mean() / (di.std(ddof=1) / math.sqrt(len(di)))
            m_fd = fd[:, k, p].mean()
            tol_j = max(0.05 * abs(m_fd), 3 * dj.std(ddof=1) / math.sqrt(len(dj)))
            tol_i = max(0.05 * abs(m_fd), 3 * di.std(ddof=1) / math.sqrt(len(di)))
            worst_full = max(worst_full, abs(dj.mean()) / tol_j)
            worst_int = max(worst_int, abs(di.mean()) / tol_i)
            print(f"{'flat' if k == 0 else k:>4} {PNAMES[p]:>10} {m_fd:9.4f}±{se(fd)[k, p]:.4f}"
                  f" {itr[:, k, p].mean():9.4f}±{se(itr)[k, p]:.4f} {bd[:, k, p].mean():9.4f}±{se(bd)[k, p]:.4f}"
                  f" {full[:, k, p].mean():10.4f} {100 * dj.mean() / abs(m_fd):8.1f} {zj:8.2f} {zi:9.2f}")
    print(f"worst |J-FD| / tolerance (max(5%, 3 se)): corrected {worst_full:.2f}, interior only {worst_int:.2f}")
    return sc, lens, maps, itr


def se_vs_budget(name, sc, lens, maps, itr, a):
    print(f"\n== {name}: boundary estimator standard error vs edge spp ({a.se_seeds} seeds), "
          f"next to the interior term's at spp {a.spp}")
    se_int = se(itr)
    print(f"{'edge spp':>8} {'time/s':>7}  median SE over projections (focus_dist, angle)   ratio to interior SE")
    for espp in a.edge_spps:
        t = time.perf_counter()
        b = np.array([V.projections(E.boundary_jacobian(sc, spp=espp, seed=100 + s), maps)
                      for s in range(a.se_seeds)])
        dt = (time.perf_counter() - t) / a.se_seeds
        s_b = se(b) * math.sqrt(a.se_seeds)  # one run's standard error
        s_i = se_int * math.sqrt(len(itr))
        print(f"{espp:8d} {dt:7.2f}  {np.median(s_b[:, 0]):10.4f} {np.median(s_b[:, 1]):10.4f}"
              f"                        {np.median(s_b[:, 0] / s_i[:, 0]):6.3f} {np.median(s_b[:, 1] / s_i[:, 1]):6.3f}")


def fit(a):
    import mitsuba as mi
    truth = dict(focus_dist=6.5, defocus_angle=3.0)
    start = dict(focus_dist=5.0, defocus_angle=4.5)
    W, H = 64, 48
    sc = tl.load_scene(EXAMPLES / "spheres.xml", width=W, height=H, spp=256, **truth)
    twin = C.builtin_twin(sc)
    C.set_builtin_lens(twin, **truth)
    target = np.array(mi.render(twin, seed=12345, spp=4096), dtype=np.float64)
    print(f"\n== Gauss-Newton on spheres.xml {W}x{H}: target = built-in thinlens at 4096 spp, truth {truth}; "
          f"start {start}; Jacobian and residual image at 256 spp, independent seeds, new per iteration")
    # First step from the start: Gauss-Newton steps and gradient directions of the loss
    # 0.5 |image - target|^2 with each Jacobian, next to those with the FD reference
    # (FD averaged over 4 seeds). The residual comes from an independent render: a
    # Jacobian and an image from the same samples are correlated, which biases J^T r.
    f0, a0 = start["focus_dist"], start["defocus_angle"]
    n_avg = 4
    J_int = np.mean([tl.jacobian(sc, spp=256, seed=s, edges=False, **start)[1] for s in range(n_avg)], axis=0)
    J_bd = np.mean([E.boundary_jacobian(sc, spp=E.edge_spp(256), seed=s)
                    for s in range(n_avg)], axis=0)
    J_fd = np.mean([V.fd_jacobian(twin, f0, a0, 256, seed=s) for s in range(n_avg)], axis=0)
    C.set_builtin_lens(twin, **truth)
    img = tl.render(sc, spp=1024, seed=777, **start)
    r = (img.astype(np.float64) - target).ravel()
    print(f"  at the start: Gauss-Newton step (d focus_dist, d angle) and gradient of 0.5|r|^2 "
          f"(Jacobians: mean of {n_avg} seeds x 256 spp; r from an independent 1024-spp render)")
    for label, J in (("FD reference", J_fd), ("edges=True", J_int + J_bd), ("edges=False", J_int)):
        Jm = J.reshape(-1, 2).astype(np.float64)
        step = np.linalg.lstsq(Jm, -r, rcond=None)[0]
        g = Jm.T @ r
        print(f"    {label:13}: GN step ({step[0]:+.3f}, {step[1]:+.3f})   gradient ({g[0]:+9.3f}, {g[1]:+9.3f})")
    for edges in (True, False):
        f, ang = start["focus_dist"], start["defocus_angle"]
        path = []
        for it in range(a.fit_iters):
            _, J = tl.jacobian(sc, focus_dist=f, defocus_angle=ang, spp=256, seed=1000 + it, edges=edges)
            img = tl.render(sc, focus_dist=f, defocus_angle=ang, spp=256, seed=5000 + it)  # independent of J
            r = (img.astype(np.float64) - target).ravel()
            Jm = J.reshape(-1, 2).astype(np.float64)
            step = np.linalg.lstsq(Jm, -r, rcond=None)[0]
            step *= min(1.0, 1.0 / max(abs(step[0]) / 1.0, abs(step[1]) / 1.0, 1e-12))  # trust region 1 unit
            f = min(max(f + step[0], 1.0), 20.0)
            ang = min(max(ang + step[1], 0.05), 20.0)
            path.append((f, ang, float(np.sqrt(np.mean(r ** 2)))))
        print(f"  edges={edges!s:5}: " + "  ".join(f"({p[0]:.3f}, {p[1]:.3f})" for p in path))
        print(f"           final f {f:.3f} ({100 * (f / truth['focus_dist'] - 1):+.1f}%), angle {ang:.3f} "
              f"({100 * (ang / truth['defocus_angle'] - 1):+.1f}%), last rmse {path[-1][2]:.4f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="*", default=["spheres", "box_wall"])
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--spp", type=int, default=128)
    ap.add_argument("--angle", type=float, default=None, help="override the defocus angle (degrees)")
    ap.add_argument("--edge-spps", dest="edge_spps", type=int, nargs="+", default=[2, 8, 32])
    ap.add_argument("--se-seeds", dest="se_seeds", type=int, default=4)
    ap.add_argument("--no-se", action="store_true", help="skip the SE-vs-budget table")
    ap.add_argument("--fit", action="store_true")
    ap.add_argument("--fit-iters", dest="fit_iters", type=int, default=8)
    a = ap.parse_args()
    t0 = time.perf_counter()
    for name in a.scenes:
        sc, lens, maps, itr = compare(name, a)
        if not a.no_se:
            se_vs_budget(name, sc, lens, maps, itr, a)
    if a.fit:
        fit(a)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
